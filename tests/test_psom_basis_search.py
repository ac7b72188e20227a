"""The math of the function models: exact interpolation, Jacobians, the LM best match."""

import numpy as np
import pytest
from scipy.optimize import least_squares

from safelearn.basis import TrigModel
from safelearn.errors import FitError
from safelearn.grid import full_grid, grid_nodes
from safelearn.psom import LocalPSOM, lagrange_basis
from safelearn.search import levenberg_marquardt


def poly(X, degree):
    """A random-coefficient polynomial of degree `degree` per axis, 2 outputs."""
    rng = np.random.default_rng(degree)
    c = rng.normal(size=(degree + 1,) * 3 + (2,))
    out = np.zeros(X.shape[:-1] + (2,))
    for idx in np.ndindex(*c.shape[:3]):
        mono = np.prod([X[..., j] ** idx[j] for j in range(3)], axis=0)
        out += mono[..., None] * c[idx]
    return out


@pytest.mark.parametrize("k,spacing", [(2, "equidistant"), (3, "equidistant"), (4, "equidistant"),
                                       (4, "chebyshev"), (5, "equidistant")])
def test_psom_reproduces_polynomials_of_degree_below_k(k, spacing, rng):
    nodes = tuple(grid_nodes(-1.0, 0.5 + j, 6, spacing) for j in range(3))
    psom = LocalPSOM(nodes, poly(full_grid(nodes), k - 1).reshape(6, 6, 6, 2), k=k)
    s = rng.uniform(psom.lower, psom.upper, (500, 3))
    assert np.abs(psom.value(s) - poly(s, k - 1)).max() < 1e-10


def test_psom_does_not_reproduce_degree_k(rng):
    """The check above can fail: degree k is not reproduced by k-point patches."""
    nodes = tuple(grid_nodes(-1.0, 1.0, 6) for _ in range(3))
    psom = LocalPSOM(nodes, poly(full_grid(nodes), 4).reshape(6, 6, 6, 2), k=4)
    s = rng.uniform(-1, 1, (500, 3))
    assert np.abs(psom.value(s) - poly(s, 4)).max() > 1e-4


def test_lagrange_basis_partition_of_unity_and_derivative(rng):
    nodes = np.sort(rng.uniform(-2, 2, (50, 4)), axis=1)
    s = rng.uniform(-2, 2, 50)
    L, dL = lagrange_basis(nodes, s)
    assert np.allclose(L.sum(axis=1), 1, atol=1e-10)
    assert np.allclose(dL.sum(axis=1), 0, atol=1e-8)
    eps = 1e-6
    num = (lagrange_basis(nodes, s + eps)[0] - lagrange_basis(nodes, s - eps)[0]) / (2 * eps)
    assert np.allclose(dL, num, atol=1e-6)


@pytest.mark.parametrize("k", [3, 4])
def test_psom_jacobian_matches_finite_differences(k, rng):
    nodes = tuple(grid_nodes(-1.0, 1.0, 7) for _ in range(3))
    vals = np.sin(full_grid(nodes) @ rng.normal(size=(3, 4)))
    psom = LocalPSOM(nodes, vals.reshape(7, 7, 7, 4), k=k)
    s = rng.uniform(-0.95, 0.95, (200, 3))
    _, J = psom.value_and_jacobian(s)
    eps = 1e-7
    for j in range(3):
        d = np.zeros(3)
        d[j] = eps
        num = (psom.value(s + d) - psom.value(s - d)) / (2 * eps)
        # the sub-grid may switch between s-eps and s+eps: allow those few points
        close = np.all(np.abs(num - J[:, :, j]) < 1e-6, axis=1)
        assert close.mean() > 0.97


def test_psom_inverse_recovers_grid_points(rng):
    nodes = tuple(grid_nodes(-1.0, 1.0, 6) for _ in range(3))
    knots = full_grid(nodes)
    A = rng.normal(size=(3, 3)) + 3 * np.eye(3)
    vals = np.concatenate([knots @ A.T + 0.1 * np.sin(knots), knots], axis=1)  # m = 6
    psom = LocalPSOM(nodes, vals.reshape(6, 6, 6, 6), k=4)
    pick = rng.choice(len(knots), 50, replace=False)
    res = psom.best_match(vals[pick, :3], np.arange(3), np.ones(3), accept=1e-12)
    assert np.abs(res.s - knots[pick]).max() < 1e-9
    assert np.abs(res.value[:, 3:] - knots[pick]).max() < 1e-9  # the completed vector


def test_psom_refuses_bad_grids():
    nodes = (np.array([0.0, 1.0, 0.5]),)
    with pytest.raises(FitError, match="increasing"):
        LocalPSOM(nodes, np.zeros((3, 1)))
    with pytest.raises(FitError, match="shape"):
        LocalPSOM((np.arange(3.0),), np.zeros((4, 1)))
    with pytest.raises(FitError, match="finite"):
        LocalPSOM((np.arange(3.0),), np.array([[0.0], [np.nan], [1.0]]))


def trig_poly(X, degree, rng):
    """A random trigonometric polynomial of `degree` per axis, 3 outputs."""
    freq = np.array(list(np.ndindex(*(2 * degree + 1,) * 3))) - degree
    c = rng.normal(size=(len(freq), 3))
    ph = rng.uniform(0, 2 * np.pi, len(freq))
    return np.cos(X @ freq.T + ph) @ c


@pytest.mark.parametrize("degree", [1, 2])
def test_trig_fit_is_exact_from_2d_plus_1_knots(degree, rng):
    lo, hi = np.array([-2.6, -3.7, -0.6]), np.array([-0.2, -1.7, 1.4])
    nodes = tuple(np.linspace(lo[j], hi[j], 2 * degree + 1) for j in range(3))
    knots = full_grid(nodes)
    y = trig_poly(knots, degree, np.random.default_rng(1))
    model = TrigModel.fit(knots, y, degree, lo, hi)
    s = rng.uniform(lo, hi, (500, 3))
    assert np.abs(model.value(s) - trig_poly(s, degree, np.random.default_rng(1))).max() < 1e-9
    assert model.rms_fit.max() < 1e-12


def test_trig_fit_on_scattered_incomplete_knots(rng):
    lo, hi = -np.ones(3), np.ones(3)
    knots = full_grid(tuple(np.linspace(-1, 1, 4) for _ in range(3)))
    keep = rng.permutation(len(knots))[:50]  # 14 of 64 knots left out
    y = trig_poly(knots, 1, np.random.default_rng(2))
    model = TrigModel.fit(knots[keep], y[keep], 1, lo, hi)
    s = rng.uniform(lo, hi, (300, 3))
    assert np.abs(model.value(s) - trig_poly(s, 1, np.random.default_rng(2))).max() < 1e-9


def test_trig_fit_averages_noise(rng):
    lo, hi = -np.ones(3), np.ones(3)
    knots = full_grid(tuple(np.linspace(-1, 1, 9) for _ in range(3)))
    truth = trig_poly(knots, 1, np.random.default_rng(3))
    sigma = 1e-3
    model = TrigModel.fit(knots, truth + rng.normal(0, sigma, truth.shape), 1, lo, hi)
    s = rng.uniform(lo, hi, (2000, 3))
    err = model.value(s) - trig_poly(s, 1, np.random.default_rng(3))
    predicted = model.prediction_std(s, np.full(3, sigma))
    # 27 coefficients from 729 knots: the error is far below the noise, and the
    # propagated covariance predicts its size (ratio of RMS within 20 %)
    assert np.sqrt(np.mean(err**2)) < 0.4 * sigma
    assert abs(np.sqrt(np.mean(err**2)) / np.sqrt(np.mean(predicted**2)) - 1) < 0.2


def test_trig_refuses_underdetermined_and_rank_deficient_fits():
    knots = full_grid(tuple(np.linspace(-1, 1, 2) for _ in range(3)))
    with pytest.raises(FitError, match="needs at least 27 knots, got 8"):
        TrigModel.fit(knots, np.zeros((8, 1)), 1)
    flat = np.zeros((40, 3))
    flat[:, 0] = np.linspace(-1, 1, 40)  # all knots on one line: rank deficient
    with pytest.raises(FitError, match="rank deficient"):
        TrigModel.fit(flat, np.zeros((40, 1)), 1)


@pytest.mark.parametrize("degree", [1, 2, 3])
def test_trig_jacobian_matches_finite_differences(degree, rng):
    knots = full_grid(tuple(np.linspace(-2.5, 2.5, 2 * degree + 1) for _ in range(3)))
    y = np.concatenate([trig_poly(knots, degree, rng), trig_poly(knots, 1, rng)[:, :1]], axis=1)
    model = TrigModel.fit(knots, y, degree)
    s = rng.uniform(-2.5, 2.5, (100, 3))
    v, J = model.value_and_jacobian(s)
    assert np.allclose(v, model.value(s), atol=1e-12)
    v2, J2 = model.value_and_jacobian(s, np.array([1, 3]))
    assert np.allclose(v2, v[:, [1, 3]]) and np.allclose(J2, J[:, [1, 3]])
    eps = 1e-6
    for j in range(3):
        d = np.zeros(3)
        d[j] = eps
        num = (model.value(s + d) - model.value(s - d)) / (2 * eps)
        assert np.allclose(J[:, :, j], num, atol=1e-6 * max(1, np.abs(J).max()))


def test_batched_lm_agrees_with_scipy_least_squares(rng):
    knots = full_grid(tuple(np.linspace(-1.5, 1.5, 3) for _ in range(3)))
    truth = trig_poly(knots, 1, np.random.default_rng(4))
    model = TrigModel.fit(knots, truth, 1)
    s_true = rng.uniform(-1.2, 1.2, (40, 3))
    target = model.value(s_true)
    s0 = s_true + rng.normal(0, 0.05, s_true.shape)
    lo, hi = -1.5 * np.ones(3), 1.5 * np.ones(3)
    ours = levenberg_marquardt(model, target, np.arange(3), np.ones(3), s0, lo, hi)
    for i in range(len(s0)):
        ref = least_squares(lambda x, i=i: model.value(x[None])[0] - target[i], s0[i],
                            bounds=(lo, hi), xtol=1e-14, ftol=1e-14, gtol=1e-14)
        assert np.allclose(ours.s[i], ref.x, atol=1e-8)
        assert ours.residual[i] <= np.sqrt(np.mean(ref.fun**2)) + 1e-10


def test_every_representation_follows_the_protocol(puma):
    """LocalPSOM, TrigModel and the nominal functions are Representations; their error
    terms follow what certificates rely on."""
    from safelearn.learners.functions import NominalNu, NominalTheta
    from safelearn.representation import KINDS, Representation

    rng = np.random.default_rng(2)
    nodes = tuple(grid_nodes(-1.0, 1.0, 5) for _ in range(3))
    knots = full_grid(nodes)
    y = np.column_stack([np.sin(knots).sum(axis=1), np.cos(knots[:, 0]) * np.sin(knots[:, 1])])
    psom = LocalPSOM(nodes, y.reshape(5, 5, 5, 2), k=4)
    trig = TrigModel.fit(knots, y + rng.normal(0, 1e-3, y.shape), 1)
    theta0 = np.zeros(3)
    for fn in (psom, trig, NominalTheta(puma, theta0), NominalNu(puma, theta0)):
        assert isinstance(fn, Representation), type(fn).__name__
    assert set(KINDS) == {"psom", "trig"}
    s = rng.uniform(-1, 1, (7, 3))
    out = np.arange(2)
    # PSOM: its interpolation error, doubled when widened; no angle conversion
    e = psom.interpolation_error(out)
    assert e > 0 and np.allclose(psom.error_estimate(s, out), e)
    assert np.allclose(psom.error_estimate(s, out, rotation=True, widen=True), 2 * e)
    # trig: 3 sigma of the noise through the fit; an angle is the element norm / sqrt(2)
    sig = trig.noise_sigma(out)
    assert 5e-4 < sig < 2e-3  # the 1e-3 noise, estimated from the residual
    std = trig.prediction_std(s, np.full(2, sig))
    assert np.allclose(trig.error_estimate(s, out), 3 * np.linalg.norm(std, axis=1))
    assert np.allclose(trig.error_estimate(s, out, rotation=True),
                       3 * np.linalg.norm(std, axis=1) / np.sqrt(2))
    # touches: a PSOM query depends on the knots of its sub-grid only
    corner = np.array([[-1.0, -1.0, -1.0]])
    assert psom.touches(corner, [0])[0] and not psom.touches(corner, [124])[0]
    assert not trig.touches(corner, [0])[0]


def _trig_data(rng, n: int = 60, degree: int = 1):
    lo, hi = np.full(3, -1.5), np.full(3, 1.5)
    s = rng.uniform(lo, hi, (n, 3))
    truth = TrigModel.fit(rng.uniform(lo, hi, (200, 3)), rng.normal(size=(200, 12)), degree,
                          lo, hi)
    return s, truth.value(s), truth, lo, hi


def test_influence_is_the_change_of_the_fit_per_reading(rng):
    """The hat-matrix rows against refitting with one reading moved (finite difference)."""
    s, y, _, lo, hi = _trig_data(rng)
    fit = TrigModel.fit(s, y, 1, lo, hi)
    at = rng.uniform(lo, hi, (5, 3))
    A = fit.influence(at, s)
    for i in (0, 17, 59):
        y2 = y.copy()
        y2[i, 0] += 1e-3
        moved = (TrigModel.fit(s, y2, 1, lo, hi).value(at) - fit.value(at))[:, 0] / 1e-3
        assert np.allclose(moved, A[:, i], atol=1e-8)


def test_a_bad_reading_the_check_lets_pass_stays_inside_the_bound(rng):
    """One reading off by just under what the leave-one-out check detects, at every knot in
    turn: the fit moves by no more than undetected_reading_error, everywhere; just over, the
    check raises OutlierReading naming that reading."""
    from safelearn.errors import OutlierReading
    from safelearn.learners.fitting import (
        OUTLIER_SIGMAS,
        check_readings,
        undetected_reading_error,
    )

    s, y, truth, lo, hi = _trig_data(rng)
    floor = 1e-4
    clean = TrigModel.fit(s, y, 1, lo, hi)
    _, h = clean.leave_one_out(s, y, np.arange(3))
    at = rng.uniform(lo, hi, (300, 3))
    knots = np.arange(len(s))
    worst = 0.0
    for i in range(len(s)):
        d = rng.normal(size=3)
        d *= OUTLIER_SIGMAS * floor / np.sqrt(1 - h[i]) / np.linalg.norm(d)
        for scale, caught in ((0.99, False), (1.02, True)):
            y2 = y.copy()
            y2[i, :3] += scale * d
            fit = TrigModel.fit(s, y2, 1, lo, hi)
            if caught:
                with pytest.raises(OutlierReading) as info:
                    check_readings(fit, s, y2, knots, floor)
                assert info.value.record == i
                continue
            sigma, loo = check_readings(fit, s, y2, knots, floor)
            moved = np.linalg.norm(fit.value(at)[:, :3] - truth.value(at)[:, :3], axis=1)
            bound = undetected_reading_error(fit, s, loo, sigma, at)
            assert np.all(moved <= bound)
            worst = max(worst, float((moved / bound).max()))
    assert worst > 0.3  # the bound is not vacuous


def test_a_bad_reading_at_theta0_is_found_and_its_effect_bounded(puma, rng):
    """Delta-X from readings at theta0 (X_i = X* + Omega_i v): one reading 2 mm off is
    flagged with its record index; 0.3 mm off passes, and v moves less than the bound."""
    from safelearn.errors import OutlierReading
    from safelearn.learners.fitting import check_offset_readings, estimate_tool_offset
    from safelearn.records import Record

    q = np.zeros((30, 6))
    q[:, 3:] = rng.uniform(-1.5, 1.5, (30, 3))
    T = puma.fk(q)
    recs = [Record("nu", j, q[j], T[j, :3, 3].copy(), T[j, :3, :3].copy()) for j in range(30)]
    rows = np.arange(100, 130)
    v0 = estimate_tool_offset(recs)
    assert check_offset_readings(recs, rows, 1e-4)[0] > 0
    for size, caught in ((2e-3, True), (3e-4, False)):
        bad = list(recs)
        bad[7] = Record("nu", 7, q[7], T[7, :3, 3] + [size, 0, 0], T[7, :3, :3])
        if caught:
            with pytest.raises(OutlierReading) as info:
                check_offset_readings(bad, rows, 1e-4)
            assert info.value.record == 107 and info.value.role == "theta0"
        else:
            bound = check_offset_readings(bad, rows, 1e-4)[0]
            assert np.linalg.norm(estimate_tool_offset(bad) - v0) <= bound
