"""The paper's identities, the decomposed and direct learners, unreachable poses, model files."""

import json

import numpy as np
import pytest
from conftest import ROOT

from safelearn.deformation import load_deformation, sample_deformation
from safelearn.errors import FitError, InputError
from safelearn.ik import pose_errors
from safelearn.learners import DecomposedConfig, DecomposedLearner, estimate_tool_offset
from safelearn.learners.functions import NominalNu, NominalTheta
from safelearn.learners.standard import StandardLearner
from safelearn.model_io import load_model, save_model
from safelearn.records import run_samples
from safelearn.robot import load_robot
from safelearn.sim.arm import SimulatedArm


def learn(robot, drift, **cfg):
    arm = SimulatedArm(robot, drift)
    learner = DecomposedLearner(robot, DecomposedConfig(**cfg))
    records = run_samples(arm, learner.samples())
    return learner, learner.fit(records), arm


def workspace_poses(robot, arm, n=200, seed=3):
    q = np.random.default_rng(seed).uniform(robot.ws_lower, robot.ws_upper, (n, 6))
    return q, arm.true_pose(q)


def test_omega0_identity_on_random_poses(puma, rng):
    """Omega0(theta) Omega(theta, nu) = Omega(theta0, nu) for every nu (section 2.2)."""
    drift = sample_deformation(rng)
    real = drift.apply(puma)
    theta0 = rng.uniform(puma.ws_lower[:3], puma.ws_upper[:3])
    q = rng.uniform(puma.ws_lower, puma.ws_upper, (100, 6))
    F = NominalTheta(real, theta0).value(q[:, :3])
    omega0 = F[:, 3:].reshape(-1, 3, 3)
    R = real.fk(q)[:, :3, :3]
    q0 = q.copy()
    q0[:, :3] = theta0
    assert np.abs(omega0 @ R - real.fk(q0)[:, :3, :3]).max() < 1e-12
    assert np.abs(F[:, :3] - real.wrist_center(q)).max() < 1e-15
    assert np.abs(NominalNu(real, theta0).value(q[:, 3:]).reshape(-1, 3, 3)
                  - real.fk(q0)[:, :3, :3]).max() < 1e-15


@pytest.mark.parametrize("fn_class", [NominalTheta, NominalNu])
def test_nominal_function_jacobians(puma, rng, fn_class):
    fn = fn_class(puma, puma.home[:3])
    s = rng.uniform(puma.ws_lower[:3], puma.ws_upper[:3], (50, 3))
    _, J = fn.value_and_jacobian(s)
    eps = 1e-7
    for j in range(3):
        d = np.zeros(3)
        d[j] = eps
        num = (fn.value(s + d) - fn.value(s - d)) / (2 * eps)
        assert np.allclose(J[:, :, j], num, atol=1e-7)


def test_tool_offset_from_three_observations(puma, rng):
    """X = X* + Omega v (equation 1): three observations moving joints 5, 6 give v exactly."""
    drift = sample_deformation(rng, tool=(0.01, 0.02, 0.13))
    learner, _, arm = learn(puma, drift)
    recs = [r for r in run_samples(arm, learner.samples()) if r.role in ("omega0", "dx")]
    assert len(recs) == 3 and all(np.allclose(r.q[:4], recs[0].q[:4]) for r in recs)
    v = estimate_tool_offset(recs)
    real = drift.apply(puma)
    q = np.random.default_rng(0).uniform(puma.ws_lower, puma.ws_upper, (50, 6))
    T = real.fk(drift.real_joints(q))
    xstar = T[:, :3, 3] - T[:, :3, :3] @ v
    assert np.abs(xstar - real.wrist_center(drift.real_joints(q))).max() < 1e-12
    with pytest.raises(FitError, match="at least 3"):
        estimate_tool_offset(recs[:2])
    with pytest.raises(FitError, match="do not determine"):
        estimate_tool_offset([recs[0]] * 3)


def test_trig_degree1_exact_for_geometric_drift(puma, rng):
    drift = sample_deformation(rng, transmission=False, tool=(0.0, 0.0, 0.12))
    _, ik, arm = learn(puma, drift, n_theta=3, n_nu=3, basis="trig", degree=1)
    assert arm.movements == 2 * 27 + 3
    _, T = workspace_poses(puma, arm)
    sol = ik.solve(T)
    pos, ori = pose_errors(T, arm.true_pose(sol.q))
    assert sol.ok.all()
    # exact representation: only round-off and the search's stopping rule remain
    assert pos.max() < 1e-6 and ori.max() < 1e-8


def test_trig_degree2_captures_transmission_error(puma):
    drift = load_deformation(ROOT / "drifts" / "puma560_drift_transmission.yaml")
    _, ik1, arm = learn(puma, drift, n_theta=3, n_nu=3, basis="trig", degree=1)
    _, ik2, _ = learn(puma, drift, n_theta=5, n_nu=5, basis="trig", degree=2)
    _, T = workspace_poses(puma, arm)
    e1 = pose_errors(T, arm.true_pose(ik1.solve(T).q))[0].mean()
    e2 = pose_errors(T, arm.true_pose(ik2.solve(T).q))[0].mean()
    assert e2 < 1e-3 and e1 > 10 * e2


@pytest.mark.parametrize("basis", ["psom", "trig"])
def test_residual_mode_beats_plain_on_the_same_movements(puma, basis):
    drift = load_deformation(ROOT / "drifts" / "puma560_drift_geometric.yaml")
    kw = {"n_theta": 4, "n_nu": 4, "basis": basis, "degree": 1}
    _, plain, arm = learn(puma, drift, **kw)
    _, resid, _ = learn(puma, drift, residual=True, **kw)
    _, T = workspace_poses(puma, arm)
    e_plain = pose_errors(T, arm.true_pose(plain.solve(T).q))[0].mean()
    e_res = pose_errors(T, arm.true_pose(resid.solve(T).q))[0].mean()
    if basis == "psom":
        assert e_res < 0.2 * e_plain  # the deviation is far smoother than the kinematics
    else:
        assert e_res < 1e-6 and e_plain < 1e-6  # both exact


def test_psom_reproduces_paper_order_of_magnitude(puma):
    """n = 5 (250 grid movements): the paper reports 3.0 mm; within a factor of 2."""
    _, ik, arm = learn(puma, None, n_theta=5, n_nu=5, basis="psom")
    _, T = workspace_poses(puma, arm, n=200)
    pos, _ = pose_errors(T, arm.true_pose(ik.solve(T).q))
    assert 1.5 < pos.mean() < 6.0


def test_station_arm_learns_too(station, rng):
    drift = sample_deformation(rng, transmission=False)
    _, ik, arm = learn(station, drift, n_theta=3, n_nu=3, basis="trig", degree=1)
    _, T = workspace_poses(station, arm)
    sol = ik.solve(T)
    pos, ori = pose_errors(T, arm.true_pose(sol.q))
    assert sol.ok.all() and pos.max() < 1e-6 and ori.max() < 1e-8


def test_pose_beyond_reach_is_unreachable(puma):
    _, ik, arm = learn(puma, None, n_theta=3, n_nu=3)
    _, T = workspace_poses(puma, arm, n=50)
    far = T.copy()
    far[:, :3, 3] *= 3.0  # 2-3 m from the shoulder: no joint vector reaches it
    sol = ik.solve(far)
    assert not sol.ok.any()
    assert np.all(sol.residual_mm > 100)


def test_pose_outside_learned_joint_ranges_is_unreachable(puma, rng):
    _, ik, arm = learn(puma, None, n_theta=3, n_nu=3)
    q = rng.uniform(puma.ws_lower, puma.ws_upper, (60, 6))
    # within the hardware limits, 15-30 deg beyond the learned range of joint 1 or joint 2
    q[:30, 0] = puma.ws_upper[0] + rng.uniform(0.26, 0.52, 30)
    q[30:, 1] = puma.ws_upper[1] + rng.uniform(0.26, 0.52, 30)
    assert puma.within_limits(q).all() and not puma.within_limits(q, workspace=True).any()
    T = arm.true_pose(q)
    sol = ik.solve(T)
    pos, _ = pose_errors(T, arm.true_pose(sol.q))
    # refused, or solved by another joint vector inside the learned ranges that really works
    assert np.all(~sol.ok | (pos < 1e-6))
    assert (~sol.ok).sum() >= 50


def test_solution_branch_is_reported(puma):
    _, ik, arm = learn(puma, None, n_theta=3, n_nu=3)
    q, T = workspace_poses(puma, arm, n=100)
    sol = ik.solve(T)
    assert set(np.unique(sol.branch[:, 1])) <= {-1, 0, 1}
    same = np.abs(sol.q - q).max(axis=1) < 1e-6
    assert np.all(sol.branch[same, 1] == np.sign(np.sin(q[same, 4])))


def test_model_round_trip_and_refusals(tmp_path, puma, station):
    _, ik, arm = learn(puma, None, n_theta=4, n_nu=4, basis="psom", residual=True)
    save_model(ik, tmp_path / "run")
    back = load_model(tmp_path / "run")
    _, T = workspace_poses(puma, arm, n=50)
    assert np.array_equal(ik.solve(T).q, back.solve(T).q)
    with pytest.raises(InputError, match="made for robot 'puma560'"):
        load_model(tmp_path / "run", station)
    meta = json.loads((tmp_path / "run" / "model.json").read_text())
    meta["robot"]["digest"] = "0" * 64
    (tmp_path / "run" / "model.json").write_text(json.dumps(meta))
    with pytest.raises(InputError, match="made for robot"):
        load_model(tmp_path / "run")
    (tmp_path / "run" / "model.npz").write_bytes(b"PK\x03\x04 truncated")
    meta["robot"]["digest"] = puma.digest()
    (tmp_path / "run" / "model.json").write_text(json.dumps(meta))
    with pytest.raises(InputError, match="model.npz: (not a readable NPZ|does not match)"):
        load_model(tmp_path / "run")


def test_trig_model_round_trip(tmp_path, puma):
    _, ik, arm = learn(puma, None, n_theta=5, n_nu=5, basis="trig", degree=2)
    save_model(ik, tmp_path)
    back = load_model(tmp_path)
    _, T = workspace_poses(puma, arm, n=30)
    assert np.array_equal(ik.solve(T).q, back.solve(T).q)
    assert back.f_learned.condition == ik.f_learned.condition


def test_direct_learner_small_grid(puma, tmp_path):
    arm = SimulatedArm(puma)
    learner = StandardLearner(puma, n=3)
    ik = learner.fit(run_samples(arm, learner.samples()))
    assert arm.movements == 729
    _, T = workspace_poses(puma, arm, n=40)
    pos, _ = pose_errors(T, arm.true_pose(ik.solve(T).q))
    assert 20 < pos.mean() < 400  # the paper: 195 mm at 729 movements
    save_model(ik, tmp_path)
    assert np.array_equal(load_model(tmp_path).solve(T[:5]).q, ik.solve(T[:5]).q)


def test_psom_needs_complete_grid(puma):
    learner = DecomposedLearner(puma, DecomposedConfig(n_theta=3, n_nu=3, basis="psom"))
    recs = run_samples(SimulatedArm(puma), learner.samples())
    recs = [r for r in recs if not (r.role == "theta" and r.knot == 4)]
    with pytest.raises(FitError, match="every knot"):
        learner.fit(recs)


def test_station_and_puma_models_differ(puma, station):
    assert puma.digest() != station.digest()
    assert load_robot("puma560").digest() == puma.digest()


def test_altered_model_arrays_are_refused(tmp_path, puma):
    _, ik, _ = learn(puma, None, n_theta=3, n_nu=3, basis="trig", degree=1)
    save_model(ik, tmp_path)
    with np.load(tmp_path / "model.npz") as z:
        arrays = {k: z[k] for k in z.files}
    arrays["v"] = arrays["v"] + 1e-4  # a 0.1 mm change of the tool offset
    np.savez(tmp_path / "model.npz", **arrays)
    with pytest.raises(InputError, match="model.npz: does not match the digest"):
        load_model(tmp_path)


def test_direct_learner_flags_poses_beyond_reach(puma):
    arm = SimulatedArm(puma)
    learner = StandardLearner(puma, n=3)
    ik = learner.fit(run_samples(arm, learner.samples()))
    _, T = workspace_poses(puma, arm, n=40)
    far = T.copy()
    far[:, :3, 3] *= 3.0
    assert ik.solve(T).ok.mean() > 0.9 and ik.solve(far).ok.mean() < 0.5


@pytest.mark.parametrize("name", ["puma560", "station_arm"])
def test_nominal_ik_is_exact_on_the_nominal_arm(name):
    """The nominal IK is built from the nominal functions (no fit): where it answers ok, the
    answer reproduces the nominal pose; it agrees with a fit of the same functions."""
    from safelearn.learners import nominal_ik

    robot = load_robot(name).replace(tool=np.array([0.01, -0.02, 0.12]))
    q = np.random.default_rng(8).uniform(robot.ws_lower, robot.ws_upper, (200, 6))
    T = robot.fk(q)
    model = nominal_ik(robot)
    assert model.grid_movements == 0
    sol = model.solve(T)
    assert sol.ok.mean() > 0.9
    pos, ori = pose_errors(T[sol.ok], robot.fk(sol.q[sol.ok]))
    assert pos.max() < 1e-6 and ori.max() < 1e-8  # mm, rad
    learner = DecomposedLearner(robot, DecomposedConfig(3, 3, "trig", 1))
    fitted = learner.fit(run_samples(SimulatedArm(robot), learner.samples()))
    assert np.allclose(model.v, fitted.v, atol=1e-12)
    s = np.random.default_rng(9).uniform(robot.ws_lower, robot.ws_upper, (50, 6))
    assert np.allclose(model.f.value(s[:, :3]), fitted.f.value(s[:, :3]), atol=1e-10)
    assert np.allclose(model.g.value(s[:, 3:]), fitted.g.value(s[:, 3:]), atol=1e-10)
