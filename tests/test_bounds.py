"""The statistical model of the certificates' bound (safelearn/bounds.py), term by term, by
Monte-Carlo on synthetic least-squares fits: each term is exceeded at most at its stated
rate, and not vacuously so; a reading biased just past the detectable bias is flagged."""

import numpy as np
import pytest
from scipy.stats import binom

from safelearn.basis import TrigModel
from safelearn.bounds import (
    chi3,
    influence_angles,
    noise_and_reading,
    noise_upper_limit,
    tube_quantile,
)
from safelearn.errors import OutlierReading
from safelearn.grid import full_grid
from safelearn.learners.fitting import OUTLIER_SIGMAS, check_readings, reading_sigma

DRAWS = 10_000
RISK = 0.05  # the terms are tested at a risk the draws can resolve


def _most(rate: float, n: int = DRAWS, alpha: float = 1e-6) -> int:
    """The most exceedances of a term of stated ``rate`` in ``n`` draws (a binomial
    test of level ``alpha``: more, and the term does not hold its rate)."""
    return int(binom.ppf(1 - alpha, n, rate))


@pytest.fixture(scope="module")
def design():
    """A degree-1 trig fit in 3-D on a 4 x 4 x 4 grid (27 coefficients, 64 readings): the
    knots' design, the hat matrix, the influence at 40 query points and their leverage."""
    nodes = tuple(np.linspace(-0.6, 0.6, 4) for _ in range(3))
    knots = full_grid(nodes)
    deg, c = (1, 1, 1), np.zeros(3)
    phi, _ = TrigModel.design(knots, deg, c)
    cov = np.linalg.inv(phi.T @ phi)
    rng = np.random.default_rng(3)
    s = rng.uniform(-0.7, 0.7, (40, 3))
    ps, _ = TrigModel.design(s, deg, c)
    A = ps @ cov @ phi.T  # (40, 64)
    H = phi @ cov @ phi.T
    return {"phi": phi, "H": H, "hk": np.diag(H).copy(), "A": A,
            "h": np.einsum("np,pq,nq->n", ps, cov, ps), "dof": len(knots) - phi.shape[1]}


def _fit(design, Y):
    # Y (N, 3, draws) -> residuals, loo (N, draws)
    E = Y - np.einsum("ij,jkd->ikd", design["H"], Y)
    loo = np.linalg.norm(E, axis=1) / (1 - design["hk"])[:, None]
    return E, loo


def test_the_noise_upper_limit_holds_its_rate_and_no_more(design):
    """sigma_U from per-axis residual sums of squares: the largest axis's std exceeds it at
    most at the stated rate, for isotropic and for anisotropic noise; for noise in one
    axis alone close to the rate (the limit is no looser than it must be)."""
    rng = np.random.default_rng(0)
    N, dof = len(design["hk"]), design["dof"]
    for stds in ((1e-4, 1e-4, 1e-4), (1e-4, 3e-5, 1e-5)):
        Y = rng.normal(0.0, 1.0, (N, 3, DRAWS)) * np.array(stds)[None, :, None]
        E, _ = _fit(design, Y)
        ss = np.sum(E**2, axis=0)  # (3, draws)
        limits = np.array([noise_upper_limit(ss[:, d], dof, RISK) for d in range(DRAWS)])
        missed = int(np.sum(max(stds) > limits))
        assert missed <= _most(RISK)
        if stds[1] < stds[0] / 3:  # one axis carries the noise: its own limit binds
            assert missed >= int(binom.ppf(1e-6, DRAWS, RISK * 0.5))
    assert noise_upper_limit(np.ones(3), 0, RISK) == np.inf  # no residual, no estimate


def test_noise_and_one_bad_reading_hold_their_rate(design):
    """The position term of noise and one bad reading, max_i |a_i| l_i + k sigma
    sqrt(h + a_i^2 / (1 - h_i)): on draws with one reading biased by half to all of the
    size its check flags (those that pass the check), at the query point where the bad
    reading weighs most, the fit's error exceeds it at most at the stated rate; without
    the bad reading's leave-one-out share it does not hold. The noise alone exceeds
    k sigma sqrt(h) at close to the rate (the quantile is the 3-D Gaussian's, not looser).
    (The noise part's variance is checked exactly below.)"""
    rng = np.random.default_rng(1)
    N, sigma = len(design["hk"]), 1e-4
    A, h, hk = design["A"], design["h"], design["hk"]
    eps = rng.normal(0.0, sigma, (N, 3, DRAWS))
    bad = rng.integers(0, N, DRAWS)
    size = rng.uniform(0.5, 1.0, DRAWS) * OUTLIER_SIGMAS * sigma / np.sqrt(1 - hk[bad])
    direction = rng.normal(size=(3, DRAWS))
    bias = np.zeros_like(eps)
    bias[bad, :, np.arange(DRAWS)] = (direction / np.linalg.norm(direction, axis=0) * size).T
    Y = eps + bias
    _, loo = _fit(design, Y)
    err = np.linalg.norm(np.einsum("nj,jkd->nkd", A, Y), axis=1)  # (40, draws): f in span
    k = chi3(RISK)
    hkc = np.minimum(hk, 1 - 1e-12)

    def without_loo(A, h, hk, loo, slack, sigma, k):
        return (k * sigma * np.sqrt(h[:, None] + A**2 / (1 - hkc)[None, :])).max(axis=1)

    terms = {"exact": noise_and_reading, "without_loo": without_loo}
    missed = dict.fromkeys(terms, 0)
    passed = 0
    for d in range(DRAWS):
        tau = OUTLIER_SIGMAS * reading_sigma(hk, loo[:, d], 0.0) / np.sqrt(1 - hk)
        if np.any(loo[:, d] > tau):
            continue  # flagged: measured again, never learned from
        passed += 1
        w = int(np.argmax(np.abs(A[:, bad[d]])))  # where the bad reading weighs most
        for name, fn in terms.items():
            term = fn(A[w:w + 1], h[w:w + 1], hk, loo[:, d], 0.0, sigma, k)
            missed[name] += bool(err[w, d] > term[0])
    assert passed > DRAWS / 4
    assert missed["exact"] <= _most(RISK, passed)
    assert missed["without_loo"] > _most(RISK, passed)
    # the noise alone at one point, exactly at the quantile's rate
    e0 = np.linalg.norm(np.einsum("j,jkd->kd", A[0], eps), axis=0)
    rate = np.mean(e0 > chi3(RISK) * sigma * np.sqrt(h[0]))
    assert abs(rate - RISK) < 5 * np.sqrt(RISK / DRAWS)


def test_the_bad_readings_share_is_exact_for_a_linear_fit(design):
    """F(q) = F_-i(q) + a_i(q) l_i: the fit with a reading, less the fit without it, is its
    influence times its leave-one-out residual, whatever the readings; and the fit without
    it has the noise variance sigma^2 (h(q) + a_i(q)^2 / (1 - h_i)) (Sherman-Morrison)."""
    rng = np.random.default_rng(2)
    y = rng.normal(size=(len(design["hk"]), 3))
    phi, A = design["phi"], design["A"]
    E = y - design["H"] @ y
    i = 17
    l_i = E[i] / (1 - design["hk"][i])
    keep = np.delete(np.arange(len(y)), i)
    coef, *_ = np.linalg.lstsq(phi[keep], y[keep], rcond=None)
    rng_s = np.random.default_rng(3)
    s = rng_s.uniform(-0.7, 0.7, (40, 3))
    ps, _ = TrigModel.design(s, (1, 1, 1), np.zeros(3))
    assert np.allclose(A @ y, ps @ coef + A[:, i:i + 1] * l_i[None, :], atol=1e-12)
    h_without = np.einsum("np,pq,nq->n", ps, np.linalg.inv(phi[keep].T @ phi[keep]), ps)
    assert np.allclose(h_without, design["h"] + A[:, i] ** 2 / (1 - design["hk"][i]),
                       rtol=1e-10)


def _path(design, points: int = 60):
    """A task-like path: ``points`` query points in order along a 0.3 rad segment near a
    knot. -> its influence (points, N) and leverage (points,)"""
    t = np.linspace(0.0, 1.0, points)[:, None]
    s = np.array([-0.2, 0.2, 0.2]) + t * np.array([0.3, -0.1, 0.2])
    ps, _ = TrigModel.design(s, (1, 1, 1), np.zeros(3))
    A = ps @ np.linalg.inv(design["phi"].T @ design["phi"]) @ design["phi"].T
    return A, np.sum(A * A, axis=1)


def test_the_tube_quantile_holds_its_rate_over_a_path_and_is_tighter(design):
    """The largest standardised noise norm over a path's 60 points exceeds the tube
    quantile at most at its rate; the quantile is below Bonferroni's over the points, and
    the path's largest norm exceeds one point's quantile well past the rate (one point's
    quantile would not hold: the path's points are not one)."""
    rng = np.random.default_rng(6)
    A, h = _path(design)
    N = A.shape[1]
    eps = rng.normal(size=(N, 3, DRAWS))
    z = np.linalg.norm(np.einsum("nj,jkd->nkd", A, eps), axis=1) / np.sqrt(h)[:, None]
    worst = z.max(axis=0)
    k = float(tube_quantile(influence_angles(A), RISK, len(A)))
    assert k < chi3(RISK / len(A)) - 0.2
    assert np.sum(worst > k) <= _most(RISK)
    assert np.sum(worst > chi3(RISK)) > _most(RISK)
    # a single point: the tube and Bonferroni are both the point's own quantile
    assert np.isclose(float(tube_quantile(0.0, RISK, 1)), chi3(RISK), rtol=1e-9)
    # far apart points: never looser than Bonferroni
    assert float(tube_quantile(50.0, RISK, 10)) == pytest.approx(chi3(RISK / 10))


def test_one_bad_reading_over_a_path_holds_its_rate_with_the_tube_quantile(design):
    """The term of noise and one bad reading over the path, with each reading's own tube
    quantile (the angles of the fit without it): a reading of the largest weight on the
    path biased by up to its check's size, draws that pass the check; the fit's largest
    error over the path exceeds the term's largest at most at the rate. The angles of
    the fits without one reading follow from the fit's influence (the Gram identity)
    exactly as from the leave-one-out influence written out."""
    rng = np.random.default_rng(7)
    A, h = _path(design)
    H, hk = design["H"], design["hk"]
    N, sigma = A.shape[1], 1e-4
    angles = influence_angles(A, hk)
    for i in (0, 21, 40):
        c = A - A[:, i:i + 1] * (H[i] - np.eye(N)[i])[None, :] / (1 - hk[i])
        assert np.isclose(angles[i], influence_angles(c), rtol=1e-9, atol=1e-12)
    k = tube_quantile(angles, RISK, len(A))
    passed, missed = _one_bad_reading(design, A, h, k, rng, sigma, lambda E: np.full(DRAWS,
                                                                                    sigma))
    assert passed > DRAWS / 4
    assert missed <= _most(RISK, passed)


def _one_bad_reading(design, A, h, k, rng, sigma, sigma_of):
    """Draws of noise ``sigma`` with the reading of largest weight on the path biased by
    up to its check's size: of the draws that pass the check, how many have the fit's
    largest error over the path beyond the term of noise and one bad reading (at sigma
    ``sigma_of(residuals)`` per draw, quantiles ``k``). -> (passed, missed)"""
    hk, N = design["hk"], A.shape[1]
    bad = int(np.argmax(np.abs(A).max(axis=0)))
    eps = rng.normal(0.0, sigma, (N, 3, DRAWS))
    size = rng.uniform(0.5, 1.0, DRAWS) * OUTLIER_SIGMAS * sigma / np.sqrt(1 - hk[bad])
    direction = rng.normal(size=(3, DRAWS))
    Y = eps.copy()
    Y[bad] += direction / np.linalg.norm(direction, axis=0) * size
    E, loo = _fit(design, Y)
    s = sigma_of(E)
    err = np.linalg.norm(np.einsum("nj,jkd->nkd", A, Y), axis=1).max(axis=0)
    passed = missed = 0
    for d in range(DRAWS):
        tau = OUTLIER_SIGMAS * reading_sigma(hk, loo[:, d], 0.0) / np.sqrt(1 - hk)
        if np.any(loo[:, d] > tau):
            continue
        passed += 1
        missed += bool(err[d] > noise_and_reading(A, h, hk, loo[:, d], 0.0, s[d], k).max())
    return passed, missed


def test_the_shared_reference_noise_is_inside_the_orientation_term(design):
    """Omega0 readings all taken against one reference share its noise: the fit passes it
    on whole (c = sum of the weights = 1 for a basis holding the constants), and the
    residuals cannot show it. With it, the orientation noise term sqrt(h + c^2) holds its
    rate; without it (sqrt(h) alone), it does not."""
    rng = np.random.default_rng(4)
    N, sigma = len(design["hk"]), 1e-4
    A, h = design["A"], design["h"]
    own = rng.normal(0.0, sigma, (N, 3, DRAWS))
    ref = rng.normal(0.0, sigma, (3, DRAWS))
    err = np.linalg.norm(np.einsum("nj,jkd->nkd", A, own + ref[None]), axis=1)
    c = A.sum(axis=1)
    assert np.allclose(c, 1.0)
    k = chi3(RISK)
    with_ref = np.mean(err > (k * sigma * np.sqrt(h + c**2))[:, None], axis=1)
    without = np.mean(err > (k * sigma * np.sqrt(h))[:, None], axis=1)
    assert with_ref.max() <= _most(RISK) / DRAWS
    assert without.min() > 3 * RISK


def test_a_reading_biased_just_past_the_detectable_bias_is_flagged(design):
    """A theta reading off by 1.1 x the minimal detectable bias of the leave-one-out check
    ((OUTLIER_SIGMAS + the 3-D noise quantile at 1e-3) sigma / sqrt(1 - h): the check's
    threshold plus what noise can take from it) is flagged in at least 99.9 % of draws;
    at half the threshold, seldom."""
    rng = np.random.default_rng(5)
    nodes = tuple(np.linspace(-0.6, 0.6, 4) for _ in range(3))
    knots = full_grid(nodes)
    sigma = 5e-5
    truth = rng.normal(size=(27, 3)) * 1e-2
    phi, _ = TrigModel.design(knots, (1, 1, 1), np.zeros(3))
    hk = np.diag(phi @ np.linalg.inv(phi.T @ phi) @ phi.T)
    flagged = {1.1: 0, 0.5: 0}
    trials = 300
    for _ in range(trials):
        i = int(rng.integers(0, len(knots)))
        for scale in flagged:
            mdb = (OUTLIER_SIGMAS + chi3(1e-3)) * sigma / np.sqrt(1 - hk[i])
            d = rng.normal(size=3)
            y = phi @ truth + rng.normal(0.0, sigma, (len(knots), 3))
            y[i] += d / np.linalg.norm(d) * (mdb if scale > 1 else OUTLIER_SIGMAS * sigma
                                             / np.sqrt(1 - hk[i])) * scale
            F = np.concatenate([y, np.zeros((len(knots), 9))], axis=1)
            fit = TrigModel.fit(knots, F, 1)
            try:
                check_readings(fit, knots, F, np.arange(len(knots)), 1e-9)
            except OutlierReading as exc:
                flagged[scale] += exc.knot == i
    assert flagged[1.1] >= int(0.999 * trials)
    assert flagged[0.5] <= 0.05 * trials


def _campaign(puma, noise_mm: float = 0.0, seed: int = 0):
    """A degree-1 fit of the rigid PUMA on 4 knots per axis (more readings than
    coefficients: checked), Delta-X on the nu-grid, and 4 validation poses read 3 times,
    with ``noise_mm`` of position noise. -> (model, validation records, records, arm)"""
    from safelearn.learners import DecomposedConfig, DecomposedLearner
    from safelearn.records import Record, Sample
    from safelearn.sim.arm import Noise, SimulatedArm

    cfg = DecomposedConfig(4, 4, "trig", 1, dx="grid", measurement_m=1e-4)
    nus = full_grid(DecomposedLearner(puma, cfg).nu_nodes)  # the theta-grid's wrist on a knot of
    learner = DecomposedLearner(puma, cfg, nu_prime=nus[21])  # the nu-grid, as a plan's
    arm = SimulatedArm(puma, noise=Noise(noise_mm), rng=np.random.default_rng(seed))
    records = [Record.of(s, arm.move(s.q)) for s in learner.samples()]
    poses = np.random.default_rng(1).uniform(puma.ws_lower, puma.ws_upper, (4, 6))
    validation = [Record.of(Sample("validation", v, q), arm.move(q))
                  for v, q in enumerate(poses) for _ in range(3)]
    return learner.fit(records), validation, records + validation, arm


def test_validation_is_a_test_of_the_bound_not_a_term(puma):
    """Without noise the bound of an exact fit is small, finite and states its risk; its
    validation readings add nothing to it. Validation readings 1 mm off the arm (the model
    does not hold there) fail the test: the bound is infinite and says why."""
    from safelearn.bounds import RISK_TASK, error_bound, validation_test
    from safelearn.records import Record

    model, validation, _, _ = _campaign(puma)
    q = np.random.default_rng(2).uniform(puma.ws_lower, puma.ws_upper, (5, 6))
    b = error_bound(model, validation, q)
    assert b.terms["validation_passed"] and b.terms["risk"] == RISK_TASK
    assert 0 < b.position < 1e-4  # m: the resolution floor and the lever, no validation term
    off = [Record(r.role, r.knot, r.q, r.position + [1e-3, 0, 0], r.rotation)
           for r in validation]
    test = validation_test(model, off)
    assert not test.passed and test.misfit_pos_m == pytest.approx(1e-3, rel=1e-3)
    bad = error_bound(model, off, q)
    assert bad.position == np.inf and "fails its validation" in bad.terms["validation_reason"]
    assert not validation_test(model, []).passed  # no validation, no evidence


def test_the_bound_measures_the_noise_and_covers_the_true_error(puma):
    """With 0.05 mm of position noise the bound's sigma is the readings' (their upper
    limit over 102 degrees of freedom, below the declared 0.1 mm), and the true error of
    the fit at random joints stays inside the bound."""
    from safelearn.bounds import error_bound, forward_pose, reading_noise

    model, validation, _, arm = _campaign(puma, 0.05, seed=3)
    noise = reading_noise(model)
    assert 0.05e-3 < noise.position_m < 0.09e-3
    assert noise.fit_position_m == pytest.approx(0.05e-3, rel=0.2)
    q = np.random.default_rng(4).uniform(puma.ws_lower, puma.ws_upper, (200, 6))
    T, truth = forward_pose(model, q), arm.true_pose(q)
    err = np.linalg.norm(T[:, :3, 3] - truth[:, :3, 3], axis=1)
    bounds = np.array([error_bound(model, validation, q[i:i + 1]).position
                       for i in range(len(q))])
    assert np.all(err <= bounds) and np.median(bounds / err) < 20


def test_readings_noisier_than_declared_stop_the_campaign(puma):
    """Repeated readings (the validation poses') show the sensor's noise whatever the
    model: 0.05 mm passes a declared 0.1 mm; 0.3 mm does not (NoisierThanDeclared)."""
    from safelearn.errors import NoisierThanDeclared
    from safelearn.learners.fitting import check_declared_noise, repeated_noise

    _, _, records, _ = _campaign(puma, 0.05, seed=5)
    ss, dof, _, _ = repeated_noise(records)
    assert dof == 4 * 2 and np.sqrt(ss.max() / dof) < 0.15e-3
    check_declared_noise(records, 1e-4, None)
    _, _, loud, _ = _campaign(puma, 0.3, seed=5)
    with pytest.raises(NoisierThanDeclared, match="noisier than the scene declares"):
        check_declared_noise(loud, 1e-4, None)


def test_the_studentised_tube_quantile_holds_its_rate_with_sigma_estimated(design):
    """With sigma estimated from the same fit's residuals (the largest axis's sum of
    squares over its degrees of freedom), the path's largest norm exceeds the studentised
    quantile times the estimate at most at the rate, for isotropic and anisotropic noise;
    not vacuously (at most 20 times below it: the largest axis's estimate is
    conservative); and at the certificates' own risks the studentised quantile is well
    below the known-sigma quantile times sigma's upper confidence limit (what the bound
    paid before)."""
    from scipy.stats import chi2

    from safelearn.bounds import studentised_tube_quantile

    rng = np.random.default_rng(8)
    A, h = _path(design)
    H, dof = design["H"], design["dof"]
    N = A.shape[1]
    k = float(studentised_tube_quantile(influence_angles(A), RISK, len(A), dof))
    k_known = float(tube_quantile(influence_angles(A), RISK, len(A)))
    assert k > k_known
    for scale in (np.ones(3), np.array([1.0, 0.5, 0.2])):
        eps = rng.normal(size=(N, 3, DRAWS)) * scale[None, :, None]
        E = eps - np.einsum("ij,jkd->ikd", H, eps)
        sigma_hat = np.sqrt(np.sum(E**2, axis=0).max(axis=0) / dof)  # (DRAWS,)
        err = np.linalg.norm(np.einsum("nj,jkd->nkd", A, eps), axis=1)  # (n, DRAWS)
        worst = (err / np.sqrt(h)[:, None]).max(axis=0) / sigma_hat
        assert np.sum(worst > k) <= _most(RISK)
        assert np.sum(worst > k) > DRAWS * RISK / 20  # not vacuous
    # at the certificates' own risks: sigma's limit at RISK_SIGMA / 2, the path's 4e-4
    from safelearn.bounds import RISK_POSITION, RISK_SIGMA

    upper = np.sqrt(dof / chi2.ppf(RISK_SIGMA / 2, dof))
    length = influence_angles(A)
    assert (float(studentised_tube_quantile(length, RISK_POSITION, len(A), dof))
            < 0.8 * float(tube_quantile(length, RISK_POSITION, len(A))) * upper)


def test_one_bad_reading_holds_its_rate_with_sigma_estimated(design):
    """The term of noise and one bad reading with sigma estimated from the fit's
    residuals over dof - 1 and each reading's studentised quantile (``position_sigma``'s
    rule): a reading of the largest weight on the path biased by up to its check's size;
    of the draws that pass the check, the fit's largest error over the path exceeds the
    term at most at the rate."""
    from safelearn.bounds import studentised_tube_quantile

    rng = np.random.default_rng(9)
    A, h = _path(design)
    hk, dof = design["hk"], design["dof"]
    sigma = 1e-4
    k = studentised_tube_quantile(influence_angles(A, hk), RISK, len(A), dof - 1)
    passed, missed = _one_bad_reading(
        design, A, h, k, rng, sigma,
        lambda E: np.sqrt(np.sum(E**2, axis=0).max(axis=0) / (dof - 1)))
    assert passed > DRAWS / 4
    assert missed <= _most(RISK, passed)
