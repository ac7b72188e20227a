"""The trig campaign's design against measurement noise: Fekete nodes where an axis has as
many knots as the basis has functions, and readings added where the fit would spread the
readings' noise most."""

import numpy as np
import pytest

from safelearn.basis import TrigModel, fekete_nodes
from safelearn.learners import DecomposedLearner
from safelearn.planning import (
    NOISE_READS,
    NOISE_V99,
    RelearnOptions,
    campaign_config,
    read_for_noise,
)
from safelearn.robot import load_robot
from safelearn.safety.collision import CollisionModel
from safelearn.safety.sampling import plan_samples
from safelearn.safety.scene import load_scene


def _variance(nodes, s, degree):
    """phi(s)^T (Phi^T Phi)^-1 phi(s) of a 1-D or 3-D trig fit on ``nodes``."""
    d = (degree,) * nodes.shape[1]
    P = TrigModel.design(nodes, d, np.zeros(nodes.shape[1]))[0]
    Ps = TrigModel.design(s, d, np.zeros(nodes.shape[1]))[0]
    return np.einsum("ij,jk,ik->i", Ps, np.linalg.pinv(P.T @ P), Ps)


@pytest.mark.parametrize("width_deg", [60, 115, 200, 280])
def test_fekete_nodes_spread_no_reading_beyond_its_own(width_deg):
    lo, hi = -1.0, -1.0 + np.radians(width_deg)
    x = fekete_nodes(lo, hi, 5, 2)
    assert x[0] == lo and x[-1] == hi and np.all(np.diff(x) > 0)
    assert np.allclose(x - lo, (hi - x)[::-1], atol=1e-9)  # symmetric
    s = np.linspace(lo, hi, 4001)[:, None]
    # the Lagrange functions of the interpolation: each at most 1 in magnitude, and their
    # squares (the prediction variance in a reading's) sum to at most 1 in the interval
    P = TrigModel.design(x[:, None], (2,), np.zeros(1))[0]
    L = TrigModel.design(s, (2,), np.zeros(1))[0] @ np.linalg.inv(P)
    assert np.abs(L).max() <= 1 + 1e-6
    assert _variance(x[:, None], s, 2).max() <= 1 + 1e-6
    if width_deg <= 200:  # equidistant nodes spread more (1.2 to 1.5 times near the ends)
        assert _variance(np.linspace(lo, hi, 5)[:, None], s, 2).max() > 1.15
    # interpolation stays exact for any function of the basis
    c = np.random.default_rng(width_deg).normal(size=5)
    m = TrigModel.fit(x[:, None], (P @ c)[:, None], 2, np.array([lo]), np.array([hi]))
    assert np.allclose(m.value(s)[:, 0], TrigModel.design(s, (2,), np.zeros(1))[0] @ c,
                       atol=1e-9)
    # any other count of nodes: equidistant
    assert np.allclose(fekete_nodes(lo, hi, 6, 2), np.linspace(lo, hi, 6))


def test_noise_readings_where_the_fit_extrapolates():
    """In the open scene the knots cannot go where the arm folds onto its deck: the fit
    extrapolates there and spreads the readings' noise (99th percentile of its variance
    above NOISE_V99 times a reading's); the readings added bring it down to at most that
    (or the most that may be added), measured on other poses than the planner's."""
    robot = load_robot("puma560")
    cfg = campaign_config(RelearnOptions(degree=2, knots=5).learner_config())
    scene = load_scene("open")
    mrobot = scene.mission_robot(robot)
    model = CollisionModel(mrobot, scene)
    learner = DecomposedLearner(mrobot, cfg)
    sp = plan_samples(learner.theta_nodes, learner.nu_nodes, model, degree=2, respace=True)
    added = read_for_noise(sp, 2, model, seed=0, already=[])
    assert added and len(added) <= NOISE_READS and all(x.role == "theta" for x in added)
    rng = np.random.default_rng(99)
    q = rng.uniform(mrobot.ws_lower, mrobot.ws_upper, (6000, 6))
    s = q[model.clearance(q) > 0][:3000, :3]
    knots = np.array([x.q[:3] for x in sp.samples() if x.role == "theta"])
    before = np.percentile(_variance(knots, s, 2), 99)
    after = np.percentile(_variance(np.vstack([knots] + [x.q[None, :3] for x in added]),
                                    s, 2), 99)
    assert before > NOISE_V99 and after < 0.75 * before
    assert after <= 1.1 * NOISE_V99 or len(added) == NOISE_READS
