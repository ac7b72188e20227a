"""The belief's band (safety/monitor.py, Band): after a probe every reading is held to what
the calibrated robot predicts at its joints, within the calibration's own uncertainty, the
gear error and the reading's noise; a drift that changes after the probe is stopped at the
next reading."""

import json
from dataclasses import replace

import numpy as np
import pytest

from safelearn.arm import Observation
from safelearn.cli import main
from safelearn.deformation import BELIEF_PARAMETERS, parameter_jacobian, sample_deformation
from safelearn.errors import InputError
from safelearn.fileio import Fields
from safelearn.probe import belief_of
from safelearn.records import Record
from safelearn.robot import load_robot
from safelearn.safety.monitor import Band, Envelope
from safelearn.safety.scene import load_scene


@pytest.fixture(scope="module")
def mission():
    scene = load_scene("station_rack")
    return scene.mission_robot(load_robot("puma560")), scene


def _poses(robot, rng, n):
    return rng.uniform(robot.lower * 0.8, robot.upper * 0.8, (n, 6))


def _readings(drift, robot, q, rng, noise_m):
    T = drift.fk(robot, q)
    return [Record("probe", i, q[i], T[i, :3, 3] + rng.normal(0.0, noise_m, 3), T[i, :3, :3])
            for i in range(len(q))] if noise_m else \
        [Record("probe", i, q[i], T[i, :3, 3], T[i, :3, :3]) for i in range(len(q))]


def test_the_parameter_jacobian_is_the_drifts_derivative(mission, rng):
    """The closed form of parameter_jacobian against central differences of the drifted
    arm's forward kinematics (Deformation.fk of parameter_deformation) in every parameter."""
    from safelearn.deformation import parameter_deformation

    robot, _ = mission
    q = _poses(robot, rng, 5)
    dX, dW = parameter_jacobian(robot, q)
    assert dX.shape == dW.shape == (5, 3, BELIEF_PARAMETERS)
    h = 1e-6
    for k in range(BELIEF_PARAMETERS):
        x = np.zeros(BELIEF_PARAMETERS)
        x[k] = h
        Tp = parameter_deformation(robot.tool, x).fk(robot, q)
        Tm = parameter_deformation(robot.tool, -x).fk(robot, q)
        np.testing.assert_allclose(dX[:, :, k], (Tp[:, :3, 3] - Tm[:, :3, 3]) / (2 * h),
                                   atol=1e-8)
        D = (Tp[:, :3, :3] - Tm[:, :3, :3]) / (2 * h) @ np.swapaxes(robot.fk(q)[:, :3, :3], 1, 2)
        w = np.stack([D[:, 2, 1], D[:, 0, 2], D[:, 1, 0]], axis=1)  # [w] = dR R^T
        np.testing.assert_allclose(dW[:, :, k], w, atol=1e-8)


@pytest.mark.parametrize("noise_mm", [0.0, 0.05])
def test_the_band_holds_for_drifts_the_prior_allows(mission, noise_mm):
    """Drifts drawn from the prior (gear error included), a probe of 28 poses, readings of
    200 other poses: every one inside the band (and the band inside what the plan
    certified); the same arm with d4 10 mm longer after the probe leaves it everywhere."""
    robot, scene = mission
    rng = np.random.default_rng(34)
    inside = grown = total = 0
    for _ in range(6):
        drift = sample_deformation(rng, tool=robot.tool)
        probe = _readings(drift, robot, _poses(robot, rng, 28), rng, noise_mm * 1e-3)
        cal, bscene, _ = belief_of(robot, scene, probe)
        env = Envelope.from_prior(cal, bscene.prior)
        assert env.band is not None
        longer = replace(drift, dd=drift.dd + np.array([0, 0, 0, 0.010, 0, 0]))
        q = _poses(robot, rng, 200)
        for d, count in ((drift, True), (longer, False)):
            for r in _readings(d, robot, q, rng, noise_mm * 1e-3):
                dev = env.check(cal, Observation(r.q, r.position, r.rotation), r.q)
                assert dev.position_bound_m <= env.position_m
                if count:
                    inside += dev.inside
                    total += 1
                else:
                    grown += not dev.inside
    assert inside == total
    assert grown >= 0.95 * total


def test_a_change_after_the_probe_is_stopped_at_the_next_reading(tmp_path, capsys):
    """d4 10 mm longer from movement 45 (the probe took 32): the campaign stops at the
    reading of that movement (its command 13), before the next motion, on the belief's band
    (the worst-case envelope of the belief allows 46 mm); nothing came inside a margin."""
    run = tmp_path / "run"
    assert main(["relearn", "--scene", "open", "--deformation", "puma560_drift_transmission",
                 "--fault", "grow:45:4:10", "--out", str(run)]) == 3
    err = capsys.readouterr().err
    assert "protective stop at command 13" in err and "predicts" in err
    s = json.loads((run / "summary.json").read_text())
    assert s["stopped"]["command"] == 13
    assert s["stopped"]["deviation_mm"] > s["stopped"]["bound_mm"]
    assert all(z["violations"] == 0 for z in {**(s.get("risk_zones_true_arm") or {}),
                                               **(s.get("others_true_arm") or {})}.values())
    plan = json.loads((run / "plan.json").read_text())
    assert plan["envelope"]["band"]["quantile"] > 5
    assert plan["envelope"]["position_m"] > 4 * s["stopped"]["bound_mm"] * 1e-3


def test_a_band_is_validated_where_it_is_read(mission):
    robot, scene = mission
    prior = replace(scene.prior, covariance=np.eye(BELIEF_PARAMETERS) * 1e-8)
    band = Band.from_prior(prior)
    assert band is not None
    data = json.loads(json.dumps(band.to_json()))
    assert np.array_equal(Band.from_json(Fields(data, None)).covariance, band.covariance)
    data["covariance"][0][1] = 1.0  # not symmetric
    with pytest.raises(InputError, match="positive semi-definite"):
        Band.from_json(Fields(data, None))
    data["covariance"] = [[1.0]]
    with pytest.raises(InputError, match="22 x 22"):
        Band.from_json(Fields(data, None))
    data["covariance"] = [[1.0, 2.0], [3.0], "x"]  # ragged: refused, not a traceback
    with pytest.raises(InputError, match="22 x 22"):
        Band.from_json(Fields(data, None))
    assert Band.from_prior(scene.prior) is None  # a prior has no band


def test_the_audit_replays_what_the_arm_really_did(mission, rng):
    """A simulated arm keeps what it was really sent and under which drift (a slip, a grown
    link): the audit of its trace is that of each drift's motions, the motion into a new
    drift made by the new arm."""
    from safelearn.deformation import Deformation
    from safelearn.sim.arm import SimulatedArm
    from safelearn.sim.audit import merged, traced_distances, zone_and_other_distances

    robot, scene = mission
    base = Deformation(dd=np.array([0.002, 0, 0, 0, 0, 0]))
    grown = Deformation(dd=np.array([0.002, 0, 0, 0.050, 0, 0]))
    arm = SimulatedArm(robot, base, at=robot.home)
    q = robot.home + rng.uniform(-0.2, 0.2, (4, 6))
    arm.move(q[0])
    arm.move(q[1])
    arm.change_drift(grown)
    arm.move(q[2])
    arm.move(q[3])
    assert [d for _, d in arm.trace] == [base, base, grown, grown]
    got = traced_distances(robot, scene, arm.trace)
    a = zone_and_other_distances(robot, scene, base, q[:2])
    b = zone_and_other_distances(robot, scene, grown, q[1:])
    want = merged(a[0], b[0]), merged(a[1], b[1])
    assert got == want
    assert got[1]["other obstacles"].points == a[1]["other obstacles"].points + \
        b[1]["other obstacles"].points
