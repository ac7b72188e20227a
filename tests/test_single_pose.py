"""The closed-form start of the learned IK, its one-pose path, and no false unreachable."""


import numpy as np
import pytest

from safelearn import basis
from safelearn.analytic import ClosedForm, analytic_ik, wrap_into
from safelearn.basis import TrigModel
from safelearn.bench.peers import dh_fk
from safelearn.deformation import load_deformation, sample_deformation
from safelearn.errors import SafelearnError
from safelearn.ik import pose_errors
from safelearn.learners import DecomposedConfig, DecomposedLearner, nominal_ik, single, solving
from safelearn.records import run_samples
from safelearn.robot import load_robot
from safelearn.rotation import nearest_rotation, project_so3
from safelearn.sim.arm import SimulatedArm

TOOL = np.array([0.0, 0.0, 0.12])


@pytest.fixture(scope="module")
def drifted():
    """A relearned PUMA (trig degree 2, 5 knots per axis, gear-error drift) and its arm."""
    robot = load_robot("puma560").replace(tool=TOOL.copy())
    arm = SimulatedArm(robot, load_deformation("puma560_drift_transmission"))
    learner = DecomposedLearner(robot, DecomposedConfig(5, 5, "trig", 2))
    return learner.fit(run_samples(arm, learner.samples())), arm


@pytest.mark.parametrize("name", ["puma560", "station_arm"])
def test_closed_form_gives_every_branch_of_both_robots(name):
    robot = load_robot(name).replace(tool=np.array([0.01, -0.02, 0.12]))
    q = np.random.default_rng(0).uniform(robot.ws_lower, robot.ws_upper, (400, 6))
    T = robot.fk(q)
    closed = ClosedForm.of(robot)
    Q, reached = closed.solve(T)
    back = robot.fk(Q.reshape(-1, 6)).reshape(len(q), 8, 4, 4)
    err = np.abs(back - T[:, None]).max(axis=(2, 3))
    assert err[reached].max() < 1e-10          # every branch it reaches is a solution
    assert reached.any(axis=1).all()
    wrapped = wrap_into(Q, robot.ws_lower, robot.ws_upper)
    assert np.abs(wrapped - q[:, None]).max(axis=2).min(axis=1).max() < 1e-9  # q among them
    sol, ok = analytic_ik(robot, T)
    assert ok.all() and np.abs(robot.fk(sol) - T).max() < 1e-10
    assert np.abs(dh_fk(robot, q) - T).max() < 1e-12  # the bench's written-out check


@pytest.mark.parametrize("name", ["puma560", "station_arm"])
def test_one_pose_closed_form_equals_the_batch_form(name):
    robot = load_robot(name)
    closed = ClosedForm.of(robot)
    p = np.random.default_rng(1).normal(0.0, 0.5, (100, 3))
    theta, _ = closed.position(p)
    assert np.abs(theta - np.array([closed.position_one(*x) for x in p])).max() < 1e-12
    q = np.random.default_rng(2).uniform(robot.ws_lower, robot.ws_upper, (100, 6))
    F = robot.frames(q)
    R36 = np.swapaxes(F[:, 3, :3, :3], 1, 2) @ F[:, 6, :3, :3]
    nu = np.array([closed.wrist_one(x.tolist()) for x in R36])
    assert np.abs(closed.wrist(R36) - nu).max() < 1e-12


def test_other_layouts_have_no_closed_form(puma):
    bent = puma.replace(alpha=puma.alpha + np.array([0, 1e-3, 0, 0, 0, 0]))
    assert ClosedForm.of(bent) is None
    with pytest.raises(SafelearnError, match="spherical wrist"):
        analytic_ik(bent, puma.fk(puma.home))


@pytest.mark.parametrize("n", [1, 3, 16, 17, 40])
def test_trig_evaluations_agree_at_every_batch_size(n):
    rng = np.random.default_rng(n)
    s = rng.uniform(-2, 2, (60, 3))
    model = TrigModel.fit(s, rng.normal(size=(60, 12)), 1)  # 27 coefficients, 60 knots
    x = rng.uniform(-2, 2, (n, 3))
    ref_phi, dphi = TrigModel.design(x, model.degree, model.center, jacobian=True)
    ref_v = ref_phi @ model.coef
    ref_J = np.stack([d @ model.coef for d in dphi], axis=-1)
    for outputs in (None, np.array([2, 5, 8, 0, 3])):
        sel = slice(None) if outputs is None else outputs
        v, J = model.value_and_jacobian(x, outputs)
        assert np.abs(v - ref_v[:, sel]).max() < 1e-12
        assert np.abs(J - ref_J[:, sel]).max() < 1e-12
        assert np.abs(model.value(x, outputs) - ref_v[:, sel]).max() < 1e-12
        jet = model.point_jet(x[0], outputs)
        assert np.abs(jet[[0, 4, 2, 1]] - np.vstack([ref_v[0, sel], ref_J[0, sel].T])).max() \
            < 1e-12


def test_large_batches_are_evaluated_in_chunks_alike(monkeypatch):
    rng = np.random.default_rng(4)
    model = TrigModel.fit(rng.uniform(-2, 2, (150, 3)), rng.normal(size=(150, 9)), 2)
    x = rng.uniform(-2, 2, (50, 3))
    whole = model.value_and_jacobian(x), model.value(x)
    monkeypatch.setattr(basis, "CHUNK", 7)
    parts = model.value_and_jacobian(x), model.value(x)
    assert np.abs(whole[0][0] - parts[0][0]).max() < 1e-12
    assert np.abs(whole[0][1] - parts[0][1]).max() < 1e-12
    assert np.abs(whole[1] - parts[1]).max() < 1e-12


def test_float_algebra_matches_numpy():
    rng = np.random.default_rng(3)
    A, b = rng.normal(size=(3, 3)), rng.normal(size=3)
    assert np.allclose(single._solve3(A.tolist(), b.tolist()), np.linalg.solve(A, b),
                       atol=1e-12)
    R = project_so3(rng.normal(size=(20, 3, 3)))
    M = R + 1e-4 * rng.normal(size=(20, 3, 3))
    assert np.abs(nearest_rotation(M) - project_so3(M)).max() < 1e-12
    assert np.abs(np.array(single._polar(M[0].tolist())) - project_so3(M[:1])[0]).max() < 1e-12


def test_the_three_implementations_give_the_same_solutions(drifted):
    """The numpy batch (_from_closed_form), the one-pose Python path and the compiled one
    (_single.c, one pose and many): the same starts, steps and tests, so the same q to
    rounding, the same branches, and the same poses left to the search."""
    model, arm = drifted
    r = model.robot
    q = np.random.default_rng(5).uniform(r.ws_lower, r.ws_upper, (500, 6))
    q[:200, 4] = np.random.default_rng(6).uniform(-0.03, 0.03, 200)  # near the singularity
    T = arm.true_pose(q)
    xstar = T[:, :3, 3] - T[:, :3, :3] @ model.v
    batch = model._from_closed_form(T, xstar)
    fast = model._single
    assert fast.uses_c, "the compiled one-pose IK (setup.py) did not build"
    python = [fast.solve_python(x) for x in T]
    compiled = [fast.solve(x) for x in T]
    many = fast.solve_many(T)
    assert [p is not None for p in python] == list(batch.ok) == list(many.ok)
    assert [c is not None for c in compiled] == list(batch.ok)
    assert batch.ok.mean() > 0.95
    ok = np.flatnonzero(batch.ok)
    for sols in ([python[i] for i in ok], [compiled[i] for i in ok]):
        assert np.abs(np.concatenate([s.q for s in sols]) - batch.q[ok]).max() < 1e-9
        assert (np.concatenate([s.branch for s in sols]) == batch.branch[ok]).all()
        assert np.abs(np.concatenate([s.residual_mm for s in sols])
                      - batch.residual_mm[ok]).max() < 1e-9
    assert np.abs(many.q[ok] - batch.q[ok]).max() < 1e-9
    sol = model.solve(T)  # and what is left is searched
    assert sol.ok.all()
    assert pose_errors(T, arm.true_pose(sol.q))[0].max() < 1e-3


def test_an_empty_batch_is_an_empty_answer(drifted, puma):
    model, _ = drifted
    for ik in (model, nominal_ik(puma)):
        sol = ik.solve(np.zeros((0, 4, 4)))
        assert sol.q.shape == (0, 6) and sol.status.shape == (0,)


def test_other_models_take_the_python_path(puma):
    """A PSOM (or residual, or nominal) model has no compiled path; solve() still starts
    from the closed form, in Python for one pose."""
    ik = nominal_ik(puma)
    assert ik._single is not None and not ik._single.uses_c
    q = np.random.default_rng(3).uniform(puma.ws_lower, puma.ws_upper, (50, 6))
    T = puma.fk(q)
    one = [ik.solve(T[i:i + 1]) for i in range(len(T))]
    assert all(o.ok[0] for o in one)
    assert pose_errors(T, puma.fk(np.concatenate([o.q for o in one])))[0].max() < 1e-6


def test_no_false_unreachable_and_every_solution_within_a_micrometre(drifted):
    """A reduced version of the bench's 100,000-pose study (reports/benchmarks.md)."""
    model, arm = drifted
    r = model.robot
    q = np.random.default_rng(100).uniform(r.ws_lower, r.ws_upper, (3000, 6))
    T = arm.true_pose(q)
    sol = model.solve(T)
    assert sol.ok.all()
    real = arm._real
    pos, ori = pose_errors(T, dh_fk(real, arm.deformation.real_joints(sol.q)))
    assert pos.max() <= 1e-3 and ori.max() < 1e-5
    far = T[:200].copy()
    far[:, :3, 3] *= 2.0 / np.linalg.norm(far[:, :3, 3], axis=1, keepdims=True)
    assert not model.solve(far).ok.any()
    assert not any(model.solve(far[i:i + 1]).ok[0] for i in range(20))


def test_the_pose_that_stalled_the_wrist_search_is_solved(puma):
    """q from the issue: the five-element wrist search stopped at q6 = -42.4 deg with an
    orientation residual of 1.04e-4."""
    q = np.radians([[-44.04, -159.84, 62.24, 122.87, -36.77, -35.28]])
    ik = nominal_ik(puma)
    for sol in (ik.solve(puma.fk(q)), ik._search(puma.fk(q), puma.wrist_center(q))):
        assert sol.ok.all()
        pos, _ = pose_errors(puma.fk(q), puma.fk(sol.q))
        assert pos.max() < 1e-6


def test_near_the_wrist_singularity_valley_starts_leave_fewer_poses_to_search(drifted,
                                                                               monkeypatch):
    """With |q5| < 3 deg the nominal split of q4 and q6 can be tens of degrees off: the
    starts moved along the valley solve more of those poses without the search, and
    every pose is solved in the end."""
    model, arm = drifted
    r = model.robot
    q = np.random.default_rng(21).uniform(r.ws_lower, r.ws_upper, (600, 6))
    q[:, 4] = np.random.default_rng(22).uniform(-0.05, 0.05, len(q))
    T = arm.true_pose(q)
    xstar = T[:, :3, 3] - T[:, :3, :3] @ model.v
    with_valley = model._from_closed_form(T, xstar).ok.sum()
    monkeypatch.setattr(solving, "VALLEY", 0.0)
    without = model._from_closed_form(T, xstar).ok.sum()
    assert with_valley > without
    monkeypatch.undo()
    sol = model.solve(T)
    assert sol.ok.all()
    assert pose_errors(T, arm.true_pose(sol.q))[0].max() < 1e-3


def test_a_robot_without_closed_form_is_solved_by_the_search(puma):
    bent = puma.replace(alpha=puma.alpha + np.array([0, 2e-3, 0, 0, 0, 0]))
    ik = nominal_ik(bent)
    assert ik._closed is None and ik._single is None
    q = np.random.default_rng(8).uniform(bent.ws_lower, bent.ws_upper, (30, 6))
    sol = ik.solve(bent.fk(q))
    assert sol.ok.mean() > 0.95
    pos, _ = pose_errors(bent.fk(q)[sol.ok], bent.fk(sol.q[sol.ok]))
    assert pos.max() < 1e-6


def test_random_drifts_solve_without_the_search(puma):
    """Three random geometric drifts, learned exactly (degree 1, 3 knots per axis): at most
    a few poses in a thousand leave the closed-form start to the search, and all are
    solved."""
    for seed in (1, 2, 3):
        robot = puma.replace(tool=TOOL.copy())
        arm = SimulatedArm(robot, sample_deformation(np.random.default_rng(seed),
                                                      transmission=False, tool=TOOL))
        learner = DecomposedLearner(robot, DecomposedConfig(3, 3, "trig", 1))
        model = learner.fit(run_samples(arm, learner.samples()))
        q = np.random.default_rng(seed).uniform(robot.ws_lower, robot.ws_upper, (1000, 6))
        T = arm.true_pose(q)
        xstar = T[:, :3, 3] - T[:, :3, :3] @ model.v
        fast = model._from_closed_form(T, xstar)
        assert fast.ok.mean() >= 0.995
        assert model.solve(T).ok.all()


def test_the_pose_near_q5_0_that_the_search_leaves_at_a_joint_limit(puma):
    """From the 100,000-pose study (geometric drift, trig degree 2): q5 = -0.49 deg, the
    nominal q4/q6 split 100 deg off; the search stops at the q4 limit (residual 4e-5 >
    1e-5); the valley starts find it, in a batch and one pose at a time."""
    robot = puma.replace(tool=TOOL.copy())
    arm = SimulatedArm(robot, load_deformation("puma560_drift_geometric"))
    learner = DecomposedLearner(robot, DecomposedConfig(5, 5, "trig", 2))
    model = learner.fit(run_samples(arm, learner.samples()))
    q = np.radians([[-54.71, -155.093, 33.537, -74.549, -0.493, -84.667]])
    T = arm.true_pose(q)
    for sol in (model.solve(T), model.solve(np.concatenate([T, T]))):
        assert sol.ok.all()
        assert pose_errors(T, arm.true_pose(sol.q[:1]))[0][0] < 1e-6


def test_the_compiled_path_refuses_wrong_arrays(drifted):
    model, arm = drifted
    consts, *coef = model._single.compiled
    T = np.eye(4)
    from safelearn.learners._single import solve, solve_many

    with pytest.raises(ValueError, match="consts"):
        solve(consts[:-1], *coef, T)
    with pytest.raises(ValueError, match="g coefficients"):
        solve(consts, *coef[:3], coef[3][:-1], T)
    with pytest.raises(ValueError, match="T"):
        solve(consts, *coef, np.eye(3))
    bad = consts.copy()
    bad[95] = 10  # more valley samples than the C file's fixed arrays hold
    with pytest.raises(ValueError, match="samples"):
        solve(bad, *coef, T)
    with pytest.raises(ValueError, match="out"):
        solve_many(consts, *coef, np.stack([T, T]), np.empty((1, 11)))
    out = np.empty((2, 11))
    solve_many(consts, *coef, np.stack([T, T]), out)  # the identity: no solution in the box
    assert (out[:, 10] == 0).all()
