"""The on-line correction (safelearn/online.py): its exactness, the tracker, the CUSUM, the
targeted campaign's fit and the one-bad-reading term, on the nominal model (exact)."""

import numpy as np
import pytest

from safelearn.deformation import Deformation
from safelearn.learners import nominal_ik
from safelearn.online import (
    GATE,
    WINDOW,
    Correction,
    Cusum,
    Tracker,
    calibrate,
    cusum_run,
    fit_correction,
    jacobian,
    noise_scales,
    predict,
    prior_information,
    residuals,
)
from safelearn.robot import DEG, MM
from safelearn.safety.scene import DriftPrior
from safelearn.sim.arm import Noise, SimulatedArm

SIGMA = 0.1 * MM
SCALES = noise_scales(SIGMA)
INFO0 = prior_information(DriftPrior())


@pytest.fixture(scope="module")
def model(puma):
    return nominal_ik(puma)


def _poses(robot, rng, n):
    return rng.uniform(robot.ws_lower, robot.ws_upper, (n, 6))


def _drifted(robot, delta, dv):
    return Deformation(joint_offsets=np.asarray(delta, float),
                       tool=np.asarray(robot.tool, float) + dv)


def test_a_correction_is_exact_for_joint_offsets_and_a_tool_change(puma, model, rng):
    delta = rng.normal(0, 0.5 * DEG, 6)
    dv = rng.normal(0, 2 * MM, 3)
    q = _poses(puma, rng, 50)
    arm = SimulatedArm(puma, _drifted(puma, delta, dv))
    T = predict(model, Correction(delta, dv), q)
    true = arm.true_pose(q)
    assert np.abs(T[:, :3, 3] - true[:, :3, 3]).max() < 1e-12
    assert np.abs(T[:, :3, :3] - true[:, :3, :3]).max() < 1e-12
    # and the uncorrected model is millimetres off: the test can fail
    assert np.abs(predict(model, Correction(), q)[:, :3, 3] - true[:, :3, 3]).max() > 1e-3


def test_the_jacobian_is_the_derivative(puma, model, rng):
    corr = Correction(rng.normal(0, 0.3 * DEG, 6), rng.normal(0, 1 * MM, 3))
    q = _poses(puma, rng, 20)
    J = jacobian(model, corr, q)
    base = predict(model, corr, q)
    for _ in range(3):
        dc = rng.normal(0, 1e-5, 9)
        T = predict(model, Correction.of(corr.vector + dc), q)
        lin = J @ dc
        real = residuals(base, T[:, :3, 3], T[:, :3, :3])
        assert np.abs(real - lin).max() < 1e-3 * np.abs(lin).max()


def _readings(robot, drift, q, noise_mm=0.0, seed=0):
    arm = SimulatedArm(robot, drift, Noise(position_mm=noise_mm), np.random.default_rng(seed))
    obs = [arm.move(x) for x in q]
    return np.array([o.position for o in obs]), np.array([o.rotation for o in obs])


def _feed(tracker, model, q, X, R):
    """Absorb readings one at a time (each linearised at the tracker's correction)."""
    for i in range(len(q)):
        corr = tracker.correction
        H = jacobian(model, corr, q[i:i + 1])[0] / SCALES[:, None]
        e = residuals(predict(model, corr, q[i:i + 1]), X[i:i + 1], R[i:i + 1])[0] / SCALES
        tracker.update(H, e)


def test_the_tracker_finds_a_constant_offset(puma, model, rng):
    """What changed since the last fit (small: one reading's linearisation is then exact to
    the square of it)."""
    delta = np.array([0.0, 0.03, -0.02, 0.01, 0.0, 0.02]) * DEG
    dv = np.array([0.0, 0.0, 0.1]) * MM
    q = _poses(puma, rng, 300)
    X, R = _readings(puma, _drifted(puma, delta, dv), q)
    t = Tracker.start(np.zeros(9), INFO0, INFO0)  # started from the prior's knowledge
    _feed(t, model, q, X, R)
    assert np.abs(t.c - np.concatenate([delta, dv])).max() < 1e-8
    assert np.abs(t.rate).max() < 1e-9  # a constant is no creep


def test_the_tracker_follows_a_creep_without_the_lag_of_plain_forgetting(puma, model, rng):
    """A joint offset growing by r per reading: the trend state follows it; plain
    exponential forgetting would lag by about r * WINDOW."""
    r = 0.02 * DEG / 350  # 0.02 deg per work cycle of about 350 readings
    n = 3 * WINDOW
    q = _poses(puma, rng, n)
    t = Tracker.start(np.zeros(9), INFO0 * 1e3, INFO0)
    D = np.zeros((n, 6))
    D[:, 1] = r * np.arange(1, n + 1)
    T = puma.fk(q + D)  # reading i of the arm offset by D[i] (an encoder offset, exact)
    _feed(t, model, q, T[:, :3, 3], T[:, :3, :3])
    lag = abs(t.c[1] - r * n)
    assert lag < 0.02 * r * WINDOW
    assert t.rate[1] == pytest.approx(r, rel=0.02)


def test_what_the_work_does_not_excite_stays_where_it_was(puma, model, rng):
    """Readings at one small place excite few directions; with those held (``weak``) the
    noise of many readings there does not move the others."""
    from safelearn.online import weak_directions

    q0 = _poses(puma, rng, 1)
    q = q0 + rng.normal(0, 1e-3, (600, 6))
    weak = weak_directions(model, q, SCALES)
    assert 0 < weak.shape[1] < 9
    X, R = _readings(puma, None, q, noise_mm=0.1, seed=3)
    start_info = INFO0 + np.eye(9) * 1e10  # the start knew the correction well
    held = Tracker.start(np.zeros(9), start_info, INFO0, weak=weak)
    free = Tracker.start(np.zeros(9), start_info, INFO0)
    _feed(held, model, q, X, R)
    _feed(free, model, q, X, R)
    moved_held = np.abs(weak.T @ held.c).max()
    moved_free = np.abs(weak.T @ free.c).max()
    assert moved_held < 0.1 * moved_free


def _pair(model, q, X, R, start, bad, d):
    """Two trackers from ``start`` (a function making one) on the same readings but reading
    ``bad``, off by d (6,) (whitened) in the second."""
    a, b = start(), start()
    for i in range(len(q)):
        for t, extra in ((a, 0.0), (b, d if i == bad else 0.0)):
            corr = t.correction
            H = jacobian(model, corr, q[i:i + 1])[0] / SCALES[:, None]
            e = residuals(predict(model, corr, q[i:i + 1]), X[i:i + 1], R[i:i + 1])[0]
            t.update(H, e / SCALES + extra)
    return a, b


def _moved(model, a, b, qt):
    Ta, Tb = predict(model, a.correction, qt), predict(model, b.correction, qt)
    pos = np.linalg.norm(Ta[:, :3, 3] - Tb[:, :3, 3], axis=1).max()
    dR = np.swapaxes(Ta[:, :3, :3], 1, 2) @ Tb[:, :3, :3]
    ori = np.arccos(np.clip((np.trace(dR, axis1=1, axis2=2) - 1) / 2, -1, 1)).max()
    return pos, ori


def test_the_bad_reading_term_bounds_what_one_work_reading_does(puma, model, rng):
    """Two trackers on the same readings but one, off by the most a reading within the
    gate can hide (GATE + HIDE6) in random directions: their predictions at other joints
    differ by at most the term, in position and in orientation."""
    from safelearn.online import HIDE6

    q = _poses(puma, rng, 120)
    X, R = _readings(puma, None, q, noise_mm=0.1, seed=5)
    qt = _poses(puma, rng, 5)
    for bad in (10, 60, 119):
        u = rng.normal(size=6)
        d = u / np.linalg.norm(u) * (GATE + HIDE6)
        a, b = _pair(model, q, X, R, lambda: Tracker.start(np.zeros(9), INFO0 * 1e4, INFO0),
                     bad, d)
        pos, ori = b.bad_reading(jacobian(model, b.correction, qt))
        mp, mo = _moved(model, a, b, qt)
        assert 0 < mp <= pos * 1.01 and 0 < mo <= ori * 1.01


def test_the_bad_reading_term_covers_the_readings_the_start_was_fitted_from(puma, model,
                                                                            rng):
    """A targeted campaign's reading off by its leave-one-out residual plus what noise hides
    moves its fit; through the tracker started from it, the prediction at other joints
    moves by at most the term (the start's readings, ref_G and Wref)."""
    from safelearn.online import HIDE6, fit_tracker

    qf = _poses(puma, rng, 40)
    Xf, Rf = _readings(puma, None, qf, noise_mm=0.1, seed=7)
    good = fit_correction(model, Correction(), qf, Xf, Rf, SCALES, INFO0)
    k = 13
    u = rng.normal(size=3)
    Xb = Xf.copy()
    Xb[k] += u / np.linalg.norm(u) * (good.loo[k] + HIDE6) * SIGMA
    bad = fit_correction(model, Correction(), qf, Xb, Rf, SCALES, INFO0)
    q = _poses(puma, rng, 200)
    X, R = _readings(puma, None, q, noise_mm=0.1, seed=8)
    ta, tb = fit_tracker(good, INFO0), fit_tracker(bad, INFO0)
    for t in (ta, tb):
        _feed(t, model, q, X, R)
    qt = _poses(puma, rng, 5)
    pos, _ = tb.bad_reading(jacobian(model, tb.correction, qt))
    mp, _ = _moved(model, ta, tb, qt)
    assert 0 < mp <= pos * 1.01


def test_the_cusum_false_alarm_rate_is_what_it_was_calibrated_for():
    k = 0.25
    h = calibrate()
    assert h == calibrate()  # fixed seed: the same threshold every run
    z = np.random.default_rng(99).standard_normal((4000, 300, 6))  # not the calibration's
    peak = cusum_run(z, k)[200:].max(axis=0)
    # the share of chains with an alarm is the calibrated 1e-5 per reading x 3800 readings
    share = float(np.mean(peak > h))
    assert share <= 3 * 1e-5 * 3800
    # a persistent shift of one sigma (no noise) grows the statistic by 1 - k a reading
    shift = np.zeros(6)
    shift[0] = 1.0
    c = Cusum(k, h)
    n = next(i for i in range(1, 1000) if c.step(shift) > h)
    assert n == int(np.ceil(h / (1 - k) + 1e-9)) or n == int(np.ceil(h / (1 - k))) + 1


def _probe_like(robot, rng, n=30):
    return _poses(robot, rng, n)


def test_the_targeted_fit_recovers_the_correction(puma, model, rng):
    delta = np.array([0.1, 0.3, -0.2, 0.05, 0.0, 0.2]) * DEG
    dv = np.array([0.5, 0.0, 1.0]) * MM
    q = _probe_like(puma, rng)
    X, R = _readings(puma, _drifted(puma, delta, dv), q)
    fit = fit_correction(model, Correction(), q, X, R, SCALES, INFO0 * 1e-6)
    assert fit.explained
    assert np.abs(fit.correction.vector - np.concatenate([delta, dv])).max() < 1e-9


def test_the_targeted_fit_refuses_a_bad_reading_and_a_change_of_another_form(puma, model,
                                                                             rng):
    q = _probe_like(puma, rng)
    X, R = _readings(puma, None, q, noise_mm=0.05, seed=2)
    fit = fit_correction(model, Correction(), q, X, R, SCALES, INFO0)
    assert fit.explained, fit.reason
    Xb = X.copy()
    Xb[7] += [2 * MM, 0, 0]
    fit = fit_correction(model, Correction(), q, Xb, R, SCALES, INFO0)
    assert not fit.explained and "reading 7" in fit.reason
    bent = Deformation(da=np.array([0, 3, 0, 0, 0, 0]) * MM)  # a link 3 mm longer
    Xc, Rc = _readings(puma, bent, q, noise_mm=0.05, seed=2)
    fit = fit_correction(model, Correction(), q, Xc, Rc, SCALES, INFO0)
    assert not fit.explained


def test_the_evidence_against_a_reference_cancels_the_models_own_error():
    """The targeted campaign's evidence (online._excess): each pose read 3 times, its mean
    residual beyond the noise. A model error of 0.2 mm at the poses (the same before and
    after the change) is all evidence without a reference; against each pose's residual
    from an earlier reading (the probe's) it cancels, up to the noise of the difference;
    a change the correction did not explain (0.3 mm at one pose, now only) is still
    evidence, of about its size less the noise allowance."""
    from safelearn.learners.fitting import CHI3_997
    from safelearn.online import _excess

    rng = np.random.default_rng(11)
    poses, reads, sigma = 12, 3, 0.05 * MM
    own = rng.normal(size=(poses, 6)) * np.r_[np.full(3, 0.2 * MM), np.full(3, 1e-5)] / 2
    pose = np.repeat(np.arange(poses), reads)
    noise = np.r_[np.full(3, sigma), np.full(3, 1e-6)]
    now = own[pose] + rng.normal(size=(poses * reads, 6)) * noise
    before = own + rng.normal(size=(poses, 6)) * noise
    alone = _excess(now, pose)[0]
    against = _excess(now, pose, before)[0]
    assert alone > 0.05 * MM and against == 0.0
    changed = now.copy()
    changed[pose == 4, 0] += 0.3 * MM
    ev = _excess(changed, pose, before)[0]
    assert 0.3 * MM - CHI3_997 * 2 * sigma * 1.2 < ev < 0.3 * MM + 3 * sigma
    # a pose without a reference (NaN) counts as before, its mean alone: the others none
    partial = before.copy()
    partial[4] = np.nan
    only4 = _excess(changed[pose == 4], pose[pose == 4])[0]
    assert _excess(changed, pose, partial)[0] == pytest.approx(only4, rel=0.3)
