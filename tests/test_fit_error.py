"""A trig fit's own error term: its Lebesgue function and its truncation estimate bound
the true error of the functions the decomposition learns, for drifts inside the prior
and far beyond it (what certificates rely on)."""

import numpy as np
import pytest

from safelearn.basis import TrigModel
from safelearn.deformation import sample_deformation
from safelearn.grid import full_grid, grid_nodes


def _grid(lo: np.ndarray, hi: np.ndarray, n: int = 5) -> np.ndarray:
    return full_grid(tuple(grid_nodes(a, b, n) for a, b in zip(lo, hi, strict=True)))


@pytest.mark.parametrize("degree,n", [(1, 40), (2, 125), (2, 300)])
def test_lebesgue_function_is_the_largest_move_of_a_fitted_value(degree, n, rng):
    """Lambda(s) is attained by knot values sign(w_i(s)) (each at most 1 in size), no other
    values of size <= 1 move the fit further, and sqrt(N h) bounds it."""
    lo, hi = np.full(3, -1.2), np.full(3, 1.4)
    knots = _grid(lo, hi) if n == 125 else rng.uniform(lo, hi, (n, 3))
    fit = TrigModel.fit(knots, rng.normal(size=(len(knots), 1)), degree, lo, hi)
    s = rng.uniform(lo, hi, (6, 3))
    lam = fit.lebesgue(s, knots)
    assert np.all(lam <= fit.lebesgue(s) + 1e-9)  # the Cauchy-Schwarz bound
    phik, _ = TrigModel.design(knots, fit.degree, fit.center)
    for i in range(len(s)):
        phi, _ = TrigModel.design(s[i:i + 1], fit.degree, fit.center)
        w = (phi @ np.linalg.pinv(phik))[0]
        worst = TrigModel.fit(knots, np.sign(w)[:, None], degree, lo, hi)
        assert worst.value(s[i:i + 1])[0, 0] == pytest.approx(lam[i], rel=1e-8)
        other = TrigModel.fit(knots, rng.uniform(-1, 1, (len(knots), 1)), degree, lo, hi)
        assert abs(other.value(s[i:i + 1])[0, 0]) <= lam[i] + 1e-9
    if n == 125 and degree == 2:  # an interpolation: at a knot, that knot's value alone
        assert np.allclose(fit.lebesgue(knots[:5], knots), 1.0)


def test_a_rigid_chain_has_no_truncation(puma):
    """The rotation of a rigid wrist is of degree 1 per angle: a degree-2 fit's harmonics
    2 are round-off, its truncation term is nothing, and so is its own error."""
    lo, hi = puma.ws_lower[3:], puma.ws_upper[3:]
    knots = _grid(lo, hi)
    q = np.zeros((len(knots), 6))
    q[:, 3:] = knots
    fit = TrigModel.fit(knots, puma.fk(q)[:, :3, :3].reshape(-1, 9), 2, lo, hi)
    assert np.max(fit.truncation(np.arange(9))) < 1e-20
    assert np.max(fit.error_estimate(knots[:10] + 0.01, np.arange(9), rotation=True,
                                     knots=knots)) < 1e-18


def test_a_geometric_tail_is_bounded(rng):
    """f(u) = sum_k r^k cos(k u + p_k) (harmonics beyond the basis, decaying as the
    estimate assumes): the degree-2 interpolation's error stays below its own term."""
    lo, hi = np.full(3, -1.7), np.full(3, 1.7)
    knots = _grid(lo, hi)
    s = rng.uniform(lo, hi, (4000, 3))
    for r in (1e-3, 0.05, 0.3):
        ph = rng.uniform(0, 2 * np.pi, 30)

        def f(x, ph=ph, r=r):
            return sum(r ** k * np.cos(k * x[:, 0] + ph[k]) * (1 + 0.5 * np.cos(x[:, 1]))
                       for k in range(1, 30))[:, None]

        fit = TrigModel.fit(knots, f(knots), 2, lo, hi)
        true = np.abs(fit.value(s) - f(s))[:, 0]
        est = fit.error_estimate(s, np.arange(1), knots=knots)
        assert np.all(true <= est), (r, (true / est).max())


def test_harmonics_that_do_not_decay_have_no_estimate(rng):
    """Harmonic 2 as large as harmonic 1: the basis is too small to tell what lies beyond,
    and the own error is infinite (a certificate is then refused)."""
    lo, hi = np.full(3, -1.5), np.full(3, 1.5)
    knots = _grid(lo, hi)
    y = (np.cos(knots[:, 0]) + np.cos(2 * knots[:, 0]) + np.sin(knots[:, 2]))[:, None]
    fit = TrigModel.fit(knots, y, 2, lo, hi)
    assert np.isinf(fit.truncation(np.arange(1))).all()
    assert np.isinf(fit.error_estimate(knots[:3], np.arange(1), knots=knots)).all()


@pytest.mark.parametrize("scale", [1.0, 10.0])
def test_own_error_bounds_the_drifted_arms_functions(puma, scale, rng):
    """F (wrist point, Omega0's elements) and G (the wrist's rotation) of drifted arms
    (transmission error, DH deltas; the prior and ten times it), fitted at degree 2 on 5
    knots per axis as a campaign does: the true error at random angles never exceeds the
    fit's own error term (noise-free readings: the truncation term alone)."""
    lo, hi = puma.ws_lower, puma.ws_upper
    mid = (lo + hi) / 2
    for _ in range(3):
        d = sample_deformation(rng, scale)
        real = d.apply(puma)

        def values(x, part, d=d, real=real):
            q = np.tile(mid, (len(x), 1))
            q[:, part] = x
            fr = real.frames(d.real_joints(q))
            if part == slice(0, 3):
                return np.concatenate([fr[:, 4, :3, 3], fr[:, 3, :3, :3].reshape(-1, 9)], 1)
            return fr[:, 6, :3, :3].reshape(-1, 9)

        for part, groups in ((slice(0, 3), (np.arange(3), np.arange(3, 12))),
                             (slice(3, 6), (np.arange(9),))):
            knots = _grid(lo[part], hi[part])
            fit = TrigModel.fit(knots, values(knots, part), 2, lo[part], hi[part])
            s = rng.uniform(lo[part], hi[part], (3000, 3))
            err = fit.value(s) - values(s, part)
            for out in groups:
                rot = len(out) == 9
                true = np.linalg.norm(err[:, out], axis=1) / (np.sqrt(2) if rot else 1)
                est = fit.error_estimate(s, out, rotation=rot, knots=knots)
                assert true.max() > 0 and np.all(true <= est), (scale, part, (true / est).max())


def test_noise_does_not_pass_for_truncation(puma, rng):
    """An over-determined fit of noisy readings: its coefficients carry the noise in large
    cancelling harmonics, which the truncation term leaves out (each coefficient less 3
    sigma of its noise): the own error stays the noise's order."""
    lo, hi = puma.ws_lower[:3], puma.ws_upper[:3]
    knots = rng.uniform(lo, hi, (229, 3))
    q = np.tile((puma.ws_lower + puma.ws_upper) / 2, (len(knots), 1))
    q[:, :3] = knots
    y = puma.frames(q)[:, 4, :3, 3] + rng.normal(0, 5e-5, (len(knots), 3))
    fit = TrigModel.fit(knots, y, 2, lo, hi)
    s = rng.uniform(lo, hi, (50, 3))
    out = np.arange(3)
    noise = 3 * fit.noise_sigma(out) * np.sqrt(fit.query_leverage(s) * 3)
    est = fit.error_estimate(s, out, knots=knots)
    assert np.all(est >= noise) and np.all(est <= 2 * noise)


def test_an_over_determined_fit_is_bounded_where_its_residual_is_not(rng):
    """Degree 2 on 6^3 knots (a knot per axis more than the coefficients need), noise-free
    harmonics 3 and 4: the residual's term alone is exceeded at many points (a systematic
    error is not noise); with the truncation term, nowhere."""
    lo, hi = np.full(3, -1.7), np.full(3, 1.7)
    knots = _grid(lo, hi, 6)

    def f(x):
        return (np.cos(x[:, 0]) + 0.05 * np.cos(2 * x[:, 0]) + 0.005 * np.cos(3 * x[:, 0] + 0.4)
                + 5e-4 * np.cos(4 * x[:, 1]) + 0.3 * np.sin(x[:, 2]))[:, None]

    fit = TrigModel.fit(knots, f(knots), 2, lo, hi)
    s = rng.uniform(lo, hi, (4000, 3))
    true = np.abs(fit.value(s) - f(s))[:, 0]
    sigma = fit.noise_sigma(np.arange(1))
    residual_only = 3 * sigma * np.sqrt(fit.query_leverage(s))
    assert np.mean(true > residual_only) > 0.05
    assert np.all(true <= fit.error_estimate(s, np.arange(1), knots=knots))


def test_knots_read_twice_leave_a_fit_interpolating(rng):
    """Every knot of a 5^3 grid read twice: 250 readings, but no more places than the 125
    coefficients: the residual shows only the repeats, the truncation term stays."""
    lo, hi = np.full(3, -1.7), np.full(3, 1.7)
    knots = _grid(lo, hi)
    twice = np.vstack([knots, knots])

    def f(x):
        return (np.cos(x[:, 0]) + 0.01 * np.cos(3 * x[:, 0] + 0.3) + 1e-4 * np.cos(
            4 * x[:, 1]) + 0.02 * np.cos(2 * x[:, 0]))[:, None]

    fit = TrigModel.fit(twice, f(twice), 2, lo, hi)
    s = rng.uniform(lo, hi, (2000, 3))
    true = np.abs(fit.value(s) - f(s))[:, 0]
    est = fit.error_estimate(s, np.arange(1), knots=twice)
    assert true.max() > 1e-4 and np.all(true <= est)


def test_an_interpolating_fit_of_degree_1_has_no_estimate(rng):
    """3 knots per axis at degree 1: exact for a rigid chain, but nothing in the readings
    tells whether the arm is one: the own error is infinite (no certificate rests on it)."""
    lo, hi = np.full(3, -1.0), np.full(3, 1.0)
    knots = _grid(lo, hi, 3)
    fit = TrigModel.fit(knots, np.cos(knots[:, :1]), 1, lo, hi)
    assert np.isinf(fit.error_estimate(knots[:2], np.arange(1), knots=knots)).all()
    over = _grid(lo, hi, 4)  # a knot per axis more: the residual speaks
    fit = TrigModel.fit(over, np.cos(over[:, :1]), 1, lo, hi)
    assert np.isfinite(fit.error_estimate(over[:2], np.arange(1), knots=over)).all()
