"""Each drift term does what it says; the simulated arm checks every command."""

import numpy as np
import pytest
from conftest import ROOT

from safelearn.arm import Arm
from safelearn.deformation import Deformation, load_deformation, sample_deformation
from safelearn.errors import InputError, InvalidMotion, OutsideJointLimits
from safelearn.sim.arm import Noise, SimulatedArm

DEG = np.pi / 180


def q_in_workspace(robot, rng, n=200):
    return rng.uniform(robot.ws_lower, robot.ws_upper, (n, 6))


def test_zero_drift_equals_nominal(puma, rng):
    q = q_in_workspace(puma, rng)
    assert np.array_equal(Deformation().fk(puma, q), puma.fk(q))
    arm = SimulatedArm(puma, Deformation())
    assert np.array_equal(arm.true_pose(q), puma.fk(q))


def test_joint6_offset_turns_tool_about_its_axis_and_keeps_wrist(puma, rng):
    q = q_in_workspace(puma, rng)
    off = np.zeros(6)
    off[5] = 0.7 * DEG
    drift = Deformation(joint_offsets=off, tool=np.array([0.0, 0.0, 0.1]))
    real = drift.apply(puma)
    assert np.allclose(real.wrist_center(drift.real_joints(q)), puma.wrist_center(q), atol=1e-15)
    T0 = drift.apply(Deformation(tool=np.array([0.0, 0.0, 0.1])).apply(puma)).fk(q)
    T1 = drift.fk(puma, q)
    rel = np.swapaxes(T0[:, :3, :3], 1, 2) @ T1[:, :3, :3]  # rotation in the tool frame
    expected = np.array([[np.cos(off[5]), -np.sin(off[5]), 0], [np.sin(off[5]), np.cos(off[5]), 0],
                         [0, 0, 1]])
    assert np.allclose(rel, expected, atol=1e-12)
    # a tool on the joint-6 axis does not move when joint 6 turns
    assert np.allclose(T0[:, :3, 3], T1[:, :3, 3], atol=1e-12)


def test_tool_change_moves_tool_point_not_wrist(puma, rng):
    q = q_in_workspace(puma, rng)
    tool = np.array([0.01, -0.02, 0.12])
    drift = Deformation(tool=tool)
    T = drift.fk(puma, q)
    T6 = puma.frames(q)[:, 6]
    assert np.allclose(T[:, :3, 3], T6[:, :3, 3] + T6[:, :3, :3] @ tool, atol=1e-14)
    assert np.allclose(T[:, :3, :3], T6[:, :3, :3])
    assert np.array_equal(drift.apply(puma).wrist_center(q), puma.wrist_center(q))


def test_transmission_error_follows_its_formula(puma, rng):
    amp = rng.uniform(0.05, 0.15, 6) * DEG
    phase = rng.uniform(-np.pi, np.pi, 6)
    off = rng.normal(0, 0.5, 6) * DEG
    drift = Deformation(joint_offsets=off, amplitude=amp, phase=phase)
    q = q_in_workspace(puma, rng)
    assert np.allclose(drift.real_joints(q), q + off + amp * np.sin(q + phase), atol=0)
    assert np.allclose(drift.fk(puma, q), puma.fk(q + off + amp * np.sin(q + phase)))


def test_theta_delta_acts_like_joint_offset(puma, rng):
    q = q_in_workspace(puma, rng)
    off = rng.normal(0, 0.5, 6) * DEG
    a = Deformation(joint_offsets=off).fk(puma, q)
    b = Deformation(dtheta=off).fk(puma, q)
    assert np.allclose(a, b, atol=1e-14)


@pytest.mark.parametrize("index,table", [(3, "da"), (4, "da"), (4, "dd")])
def test_wrist_breaking_delta_is_refused(index, table):
    v = np.zeros(6)
    v[index] = 0.001
    with pytest.raises(InputError, match="crossing of the last three axes"):
        Deformation(**{table: v})


def test_wrist_breaking_delta_in_file_is_refused(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text("dh_delta:\n  d_mm: [0, 0, 0, 0, 1.0, 0]\n")
    with pytest.raises(InputError, match=r"bad.yaml: dh_delta.d_mm\[4\].*crossing"):
        load_deformation(path)


def test_shipped_deformations_load():
    g = load_deformation(ROOT / "drifts" / "puma560_drift_geometric.yaml")
    t = load_deformation(ROOT / "drifts" / "puma560_drift_transmission.yaml")
    assert not g.has_transmission and t.has_transmission
    assert g.tool is not None and t.tool is not None


def test_deformation_round_trip(tmp_path, rng):
    d = sample_deformation(rng)
    back = load_deformation(d.save(tmp_path / "d.yaml"))
    for name in ("joint_offsets", "amplitude", "phase", "da", "dd", "dalpha", "dtheta", "tool"):
        assert np.allclose(getattr(d, name), getattr(back, name), rtol=1e-12, atol=1e-15)


def test_sample_deformation_statistics():
    rng = np.random.default_rng(0)
    draws = [sample_deformation(rng) for _ in range(400)]
    offs = np.array([d.joint_offsets for d in draws])
    da = np.array([d.da for d in draws])
    dd = np.array([d.dd for d in draws])
    # spherical wrist kept
    assert np.all(da[:, 3:5] == 0) and np.all(dd[:, 4] == 0)
    # std of 2400 normal draws is within 10 % of its value with overwhelming probability
    assert abs(offs.std() / (0.5 * DEG) - 1) < 0.1
    assert abs(da[:, [0, 1, 2, 5]].std() / 2e-3 - 1) < 0.1
    amp = np.array([d.amplitude for d in draws])
    assert amp.min() >= 0.05 * DEG and amp.max() <= 0.15 * DEG
    nt = sample_deformation(rng, transmission=False)
    assert not nt.has_transmission


def test_simulated_arm_is_an_arm_and_counts(puma, rng):
    arm = SimulatedArm(puma, sample_deformation(rng))
    assert isinstance(arm, Arm)
    Q = q_in_workspace(puma, rng, 5)
    obs = arm.move_many(Q)
    assert arm.movements == 5 and [o.index for o in obs] == list(range(5))
    assert np.allclose(obs[2].position, arm.true_pose(Q[2])[0, :3, 3], atol=0)
    assert np.allclose(obs[2].rotation @ obs[2].rotation.T, np.eye(3), atol=1e-12)


@pytest.mark.parametrize("bad,error", [
    (np.zeros(5), InvalidMotion), (np.zeros((2, 6)), InvalidMotion),
    (np.array([0, 0, np.nan, 0, 0, 0]), InvalidMotion),
    (np.array([0, 0, 0, np.inf, 0, 0]), InvalidMotion),
    (np.array([0, -2.0, 0, 0, 0, 0]) + np.radians([170, 0, 0, 0, 0, 0]), OutsideJointLimits),
    (np.radians([0, -100, 0, 0, 101, 0]), OutsideJointLimits),
])
def test_simulated_arm_refuses_bad_commands(puma, bad, error):
    arm = SimulatedArm(puma)
    with pytest.raises(error):
        arm.move(bad)
    assert arm.movements == 0 and arm.q is None


def test_limit_error_names_joint_and_bounds(puma):
    with pytest.raises(OutsideJointLimits, match=r"joint 5 = 1.76278 rad .*\[-1.74533, 1.74533\]"):
        SimulatedArm(puma).move(np.radians([0, -100, 0, 0, 101, 0]))


def test_noise_has_the_stated_spread(puma):
    arm = SimulatedArm(puma, noise=Noise(position_mm=0.1, orientation_rad=0.002),
                       rng=np.random.default_rng(5))
    q = puma.home
    T = arm.true_pose(q)[0]
    obs = [arm.move(q) for _ in range(2000)]
    dp = np.array([o.position - T[:3, 3] for o in obs])
    from scipy.spatial.transform import Rotation
    dr = Rotation.from_matrix(np.array([o.rotation @ T[:3, :3].T for o in obs])).as_rotvec()
    # 6000 draws: sample std within 5 % of sigma (about 5 standard errors)
    assert abs(dp.std() / 1e-4 - 1) < 0.05
    assert abs(dr.std() / 0.002 - 1) < 0.05
    assert np.abs(dp.mean(axis=0)).max() < 5 * 1e-4 / np.sqrt(2000)


def test_readings_at_rest_are_fresh_noisy_readings_of_the_pose(puma):
    """measure(): no movement counted, the pose where the arm rests with a new draw of the
    noise each time (their mean converges on the true pose at sigma / sqrt(n)); a faulty
    arm's are of the joints it slipped to, reporting the commanded ones."""
    from safelearn.arm import mean_observation
    from safelearn.sim.faults import FaultyArm, parse_fault

    arm = SimulatedArm(puma, noise=Noise(position_mm=0.1, orientation_rad=0.002),
                       rng=np.random.default_rng(3), at=puma.home)
    q = puma.home + 0.1
    first = arm.move(q)
    rest = [arm.measure() for _ in range(399)]
    assert arm.movements == 1 and len(arm.trace) == 1
    assert len({tuple(r.position) for r in [first, *rest]}) == 400  # each a new draw
    T = arm.true_pose(q)[0]
    mean = mean_observation([first, *rest])
    # 4.4 standard errors of the mean per axis
    assert np.abs(mean.position - T[:3, 3]).max() < 4.4 * 1e-4 / np.sqrt(400)
    from scipy.spatial.transform import Rotation
    turn = Rotation.from_matrix(mean.rotation @ T[:3, :3].T).magnitude()
    assert turn < 4.4 * np.sqrt(3) * 0.002 / np.sqrt(400)
    assert np.array_equal(mean.q, q) and mean_observation([first]) is first
    slipped = FaultyArm(SimulatedArm(puma, at=puma.home), [parse_fault("slip:0:2:1.5")])
    moved = slipped.move(q)
    again = slipped.measure()
    assert np.array_equal(again.q, q) and np.allclose(again.position, moved.position, atol=1e-12)
    assert np.linalg.norm(again.position - puma.fk(q[None])[0][:3, 3]) > 1e-3


def test_noise_is_reproducible_from_seed(puma):
    a = SimulatedArm(puma, noise=Noise(0.05, 0.001), rng=np.random.default_rng(9))
    b = SimulatedArm(puma, noise=Noise(0.05, 0.001), rng=np.random.default_rng(9))
    assert np.array_equal(a.move(puma.home).position, b.move(puma.home).position)


def test_negative_noise_refused():
    with pytest.raises(InvalidMotion):
        Noise(position_mm=-1)


def test_a_slipped_joint_reads_as_a_real_encoder_that_slipped():
    """After a slip the arm's encoders still read the commanded joints (a resume's first
    reading, ``read()``, says the same as the movement's), while the pose is the slipped
    arm's: the simulated slip is rehearsed as a real one would be met."""
    from safelearn.robot import load_robot
    from safelearn.sim.arm import SimulatedArm
    from safelearn.sim.faults import FaultyArm, parse_fault

    robot = load_robot("puma560")
    arm = FaultyArm(SimulatedArm(robot, at=robot.home), [parse_fault("slip:1:2:1.5")])
    q = robot.home + np.radians([5.0, -3.0, 4.0, 2.0, 6.0, -1.0])
    arm.move(robot.home)
    moved = arm.move(q)
    rest = arm.read()
    assert np.allclose(rest.q, q, atol=1e-12) and np.allclose(moved.q, q, atol=1e-12)
    assert np.allclose(rest.position, moved.position, atol=1e-12)
    assert np.linalg.norm(rest.position - robot.fk(q[None])[0][:3, 3]) > 1e-3  # slipped
    # before any movement (a resume's first reading) no slip has happened yet, even one at
    # movement 0; next to a joint limit the reading is still the commanded joints
    fresh = FaultyArm(SimulatedArm(robot, at=robot.home), [parse_fault("slip:0:2:1.5")])
    assert np.allclose(fresh.read().q, robot.home, atol=1e-12)
    edge = robot.home.copy()
    edge[1] = robot.upper[1] - np.radians(0.1)
    fresh.move(edge)
    assert np.allclose(fresh.read().q, edge, atol=1e-12)


def test_a_link_that_grows_changes_the_arm_from_its_movement_on():
    """grow:CMD:LINK:MM: before movement CMD the arm is the drift it was given; from CMD on
    link LINK's d is MM longer (the wrist moves by that along the link's axis), the
    readings report the commanded joints; a resumed arm (read) is the grown one."""
    from safelearn.robot import load_robot
    from safelearn.sim.faults import FaultyArm, parse_fault

    robot = load_robot("puma560")
    drift = load_deformation("puma560_drift_geometric")
    arm = FaultyArm(SimulatedArm(robot, drift, at=robot.home), [parse_fault("grow:2:4:31")])
    plain = SimulatedArm(robot, drift, at=robot.home)
    q = robot.home + 0.1
    for k in range(4):
        a, b = arm.move(q), plain.move(q)
        gap = float(np.linalg.norm(a.position - b.position))
        assert (gap < 1e-12) if k < 2 else (0.03 < gap < 0.032), (k, gap)
        assert np.array_equal(a.q, q)
    assert float(np.linalg.norm(arm.read().position - plain.read().position)) > 0.03
    with pytest.raises(InputError):
        parse_fault("grow:2:7:31")
