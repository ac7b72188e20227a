"""The baselines: closed-form PUMA IK, pinocchio DLS, kinematic calibration."""

import numpy as np

from safelearn.analytic import analytic_ik
from safelearn.bench.dls import pinocchio_dls
from safelearn.calibration import calibrate
from safelearn.deformation import sample_deformation
from safelearn.records import Record, Sample
from safelearn.robot import load_robot
from safelearn.sim.arm import SimulatedArm

TOOL = np.array([0.01, -0.02, 0.12])


def test_analytic_ik_inverts_fk_on_the_workspace():
    robot = load_robot("puma560").replace(tool=TOOL)
    q = np.random.default_rng(0).uniform(robot.ws_lower, robot.ws_upper, (500, 6))
    T = robot.fk(q)
    sol, ok = analytic_ik(robot, T)
    assert ok.all()
    back = robot.fk(sol)
    assert np.abs(back[:, :3, 3] - T[:, :3, 3]).max() < 1e-12
    assert np.abs(back[:, :3, :3] - T[:, :3, :3]).max() < 1e-10
    assert robot.within_limits(sol, workspace=True).all()


def test_pinocchio_dls_converges(puma):
    q = np.random.default_rng(1).uniform(puma.ws_lower, puma.ws_upper, (20, 6))
    T = puma.fk(q)
    sol, conv = pinocchio_dls(puma, T, (puma.ws_lower + puma.ws_upper) / 2)
    assert conv.mean() >= 0.9
    assert np.abs(puma.fk(sol[conv])[:, :3, 3] - T[conv, :3, 3]).max() < 1e-9


def test_calibration_identifies_a_geometric_drift_exactly(puma):
    robot = puma.replace(tool=TOOL)
    drift = sample_deformation(np.random.default_rng(5), transmission=False, tool=TOOL)
    arm = SimulatedArm(robot, drift)
    q = np.random.default_rng(2).uniform(robot.ws_lower, robot.ws_upper, (40, 6))
    recs = [Record.of(Sample("validation", i, x), arm.move(x)) for i, x in enumerate(q)]
    cal, _, rms = calibrate(robot, recs)
    assert rms < 1e-9
    qt = np.random.default_rng(3).uniform(robot.ws_lower, robot.ws_upper, (100, 6))
    assert np.abs(cal.fk(qt)[:, :3, 3] - arm.true_pose(qt)[:, :3, 3]).max() < 1e-9


def test_calibration_cannot_absorb_gear_error(puma):
    robot = puma.replace(tool=TOOL)
    drift = sample_deformation(np.random.default_rng(6), transmission=True, tool=TOOL)
    arm = SimulatedArm(robot, drift)
    q = np.random.default_rng(2).uniform(robot.ws_lower, robot.ws_upper, (80, 6))
    recs = [Record.of(Sample("validation", i, x), arm.move(x)) for i, x in enumerate(q)]
    _, _, rms = calibrate(robot, recs)
    assert rms > 1e-5  # a geometric model leaves the cyclic error (tenths of a mm)
