"""Encoder quantisation declared in a robot file: the servos hold each joint at the count
nearest its command, the simulated arm is that arm, and the certificates bound what the
half count can do (bounds.quantisation_error; the monitor's band allows it too)."""

from dataclasses import replace

import numpy as np
import pytest
from conftest import ROOT
from scipy.spatial.transform import Rotation

from safelearn.bounds import quantisation_error
from safelearn.errors import InputError
from safelearn.robot import DEG, load_robot
from safelearn.sim.arm import SimulatedArm

PUMA = ROOT / "safelearn" / "data" / "robots" / "puma560.yaml"


def _robot_file(tmp_path, line):
    path = tmp_path / "puma_encoders.yaml"
    path.write_text(PUMA.read_text() + line + "\n")
    return path


def test_the_robot_file_declares_its_encoders(tmp_path):
    puma = load_robot("puma560")
    assert puma.encoder_resolution is None and np.all(puma.quantisation == 0)
    one = load_robot(_robot_file(tmp_path, "encoder_resolution_deg: 0.01"))
    assert np.allclose(one.encoder_resolution, 0.01 * DEG) and one.digest() != puma.digest()
    each = load_robot(_robot_file(tmp_path, "encoder_resolution_deg: [0.01, 0.01, 0.02, "
                                            "0.01, 0.01, 0.03]"))
    assert np.allclose(each.quantisation, np.array([1, 1, 2, 1, 1, 3]) * 0.005 * DEG)
    for bad, why in (("-0.01", ">= 1e-09"), ("[0.01, 0.02]", "6 entries"), ("2", "<= 1")):
        with pytest.raises(InputError, match=why):
            load_robot(_robot_file(tmp_path, f"encoder_resolution_deg: {bad}"))


def test_the_simulated_arm_is_held_at_the_counts(rng):
    robot = replace(load_robot("puma560"), encoder_resolution=np.full(6, 0.01 * DEG))
    q = rng.uniform(robot.ws_lower, robot.ws_upper, (200, 6))
    held = robot.held_joints(q)
    assert np.all(np.abs(held - q) <= robot.quantisation + 1e-15)
    counts = held / robot.encoder_resolution
    assert np.allclose(counts, np.round(counts), atol=1e-9)
    assert np.array_equal(SimulatedArm(robot).true_pose(q), robot.fk(held))
    assert np.array_equal(load_robot("puma560").held_joints(q), q)  # none declared


def test_the_quantisation_bound_holds_for_every_offset_within_half_a_count(rng):
    """For random joints and random offsets within half a count of every joint (not only
    the rounding's: any the servo may hold), the tool point moves at most the position
    bound and turns at most the orientation bound; the bound is not loose by more than
    the worst offsets' corners show (within a factor 2)."""
    robot = replace(load_robot("puma560"), encoder_resolution=np.full(6, 0.05 * DEG))
    u = robot.quantisation
    q = rng.uniform(robot.ws_lower, robot.ws_upper, (50, 6))
    worst = 0.0
    for qi in q:
        b_p, b_o = quantisation_error(robot, qi[None], 0.0)
        b_p = float(b_p[0])
        corners = rng.choice([-1.0, 1.0], (64, 6)) * u
        offsets = np.vstack([corners, rng.uniform(-u, u, (64, 6))])
        T0, T = robot.fk(qi[None])[0], robot.fk(qi + offsets)
        moved = np.linalg.norm(T[:, :3, 3] - T0[:3, 3], axis=1)
        turned = Rotation.from_matrix(T[:, :3, :3] @ T0[:3, :3].T).magnitude()
        assert moved.max() <= b_p and turned.max() <= b_o + 1e-15
        worst = max(worst, moved.max() / b_p)
    assert worst > 0.5


def test_a_campaign_on_held_joints_certifies_soundly(tmp_path):
    """A campaign of one's own robot file (the PUMA with coarse encoders, 0.005 deg: up to
    0.1 mm at the tool) in the station: the model records the file and certify and simulate
    use it (not the shipped robot of its name); every certificate's bound carries the
    quantisation term, and every certified task's true error on the held arm is within its
    bound. Without the file the run is refused (the shipped robot's digest differs)."""
    from safelearn.app import certify, relearn, simulate
    from safelearn.deformation import load_deformation
    from safelearn.learners import DecomposedConfig
    from safelearn.model_io import load_model
    from safelearn.planning import RelearnOptions, make_plan
    from safelearn.safety.scene import load_scene

    scene = load_scene("station_rack")
    robot = load_robot(_robot_file(tmp_path, "encoder_resolution_deg: 0.005"))
    drift = load_deformation(ROOT / "drifts" / "puma560_drift_geometric.yaml")
    plan, _ = make_plan(robot, scene, DecomposedConfig(4, 4, "trig", 1), seed=1)
    plan.save(tmp_path / "plan.json")
    run = tmp_path / "run"
    relearn(robot, drift, RelearnOptions(basis="trig", degree=1, knots=4), run, scene=scene,
            plan_path=tmp_path / "plan.json", n_check=0)
    assert np.allclose(load_model(run).robot.encoder_resolution, 0.005 * DEG)
    result = certify(run, scene)
    certs = {c.task: c for c in result.of_model("learned")}
    runs = {r.task: r for r in simulate(run, scene, drift, certification=result).results}
    certified = 0
    for name, c in certs.items():
        terms = c.figures.bound_terms
        assert terms["quantisation_pos_m"] > 1e-5 and terms["quantisation_ori_rad"] > 1e-4
        if not c.certified:
            continue
        certified += 1
        assert runs[name].lateral_mm <= c.figures.bound_pos_mm
        assert runs[name].angular_rad <= c.figures.bound_ori_rad
    assert certified >= 12
    (tmp_path / "puma_encoders.yaml").unlink()
    with pytest.raises(InputError, match="digest"):
        load_model(run)
