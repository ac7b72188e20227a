"""Safe knot placement: unsafe knots are moved, not dropped, and the fit stays determined."""

from __future__ import annotations

import numpy as np
import pytest

from safelearn.learners import DecomposedConfig, DecomposedLearner
from safelearn.planning import MAX_PLAN_CONDITION, design_condition
from safelearn.robot import load_robot
from safelearn.safety.collision import CollisionModel
from safelearn.safety.sampling import KNOT_SLACK, plan_samples
from safelearn.safety.scene import load_scene


@pytest.fixture(scope="module")
def station():
    scene = load_scene("station_rack")
    model = CollisionModel(scene.mission_robot(load_robot("puma560")), scene)
    learner = DecomposedLearner(model.robot, DecomposedConfig(5, 5, "trig", 2))
    return model, learner


def test_unsafe_knots_are_moved_onto_safe_well_spread_positions(station):
    model, learner = station
    grid = plan_samples(learner.theta_nodes, learner.nu_nodes, model)  # a grid (PSOM)
    assert (~grid.theta_safe).sum() >= 20  # the q2 = -215 deg plane, with the card
    assert len(grid.moved("theta")) == 0
    lo, hi = model.robot.ws_lower[:3], model.robot.ws_upper[:3]
    assert design_condition(grid.theta_knots[grid.theta_safe], 2, lo, hi) > MAX_PLAN_CONDITION
    sp = plan_samples(learner.theta_nodes, learner.nu_nodes, model, degree=2)
    assert sp.theta_safe.all() and sp.nu_safe.all()
    moved = sp.moved("theta")
    assert len(moved) >= (~grid.theta_safe).sum()
    # every knot is safe where it went, with the wrist it is visited with
    q = np.concatenate([sp.theta_knots, sp.theta_wrist], axis=1)
    assert (model.surplus(q) >= KNOT_SLACK).all()
    assert np.allclose(model.surplus(q), sp.theta_surplus)
    # the wrist of every theta knot is a nu knot (Omega(theta0, nu') is observed)
    nus = {tuple(np.round(x, 12)) for x in sp.nu_knots}
    assert all(tuple(np.round(w, 12)) in nus for w in sp.theta_wrist)
    # inside the workspace, within two grid steps of where each knot was meant to be,
    # distinct, and the fit well determined on them
    steps = np.array([np.diff(x).min() for x in learner.theta_nodes])
    assert ((sp.theta_knots >= lo - 1e-12) & (sp.theta_knots <= hi + 1e-12)).all()
    assert (np.abs(sp.theta_knots - sp.theta_meant) <= 2 * steps + 1e-9).all()
    assert len(np.unique(np.round(sp.theta_knots, 9), axis=0)) == len(sp.theta_knots)
    assert design_condition(sp.theta_knots, 2, lo, hi) < MAX_PLAN_CONDITION
    # the respaced q2 = -215 deg plane: its knots go as far out as is safe, so that the fit
    # extrapolates as little as it can into what is free but not safe to learn in
    assert sp.theta_knots[:, 1].min() < lo[1] + steps[1] / 4
    # the plan's record of the moves: where each was meant to be and where it went
    moves = sp.moves()["theta"]
    assert [m["knot"] for m in moves] == [int(i) for i in moved]
    for m in moves:
        assert np.allclose(m["meant_rad"], sp.theta_meant[m["knot"]])
        assert np.allclose(m["went_rad"], sp.theta_knots[m["knot"]])


def test_a_move_is_the_most_informative_safe_candidate():
    from safelearn.safety.sampling import _place

    kept = np.array([[a, b, c] for a in (0.0, 1.0) for b in (0.0, 1.0) for c in (0.0, 1.0)])
    kept = kept[1:]  # degree 1 needs 8 distinct corners of a cube here; one is missing
    options = {0: np.array([[0.5, 0.0, 1.0], [0.02, 0.02, 0.0], [1.0, 1.0, 1.0]])}
    # the pick is the candidate that makes det(Phi^T Phi) largest (D-optimal); the
    # duplicate (1, 1, 1) adds least
    pick = _place(kept, options, 1)[0]
    from safelearn.basis import TrigModel

    def logdet(x):
        P = TrigModel.design(np.vstack([kept, x]), (1, 1, 1), np.zeros(3))[0]
        return np.linalg.slogdet(P.T @ P)[1]

    assert pick == int(np.argmax([logdet(c) for c in options[0]]))


def test_a_psom_grid_is_learned_over_its_safe_part_and_searched_over_the_workspace(tmp_path):
    """A PSOM needs a grid: where an end plane is mostly unsafe its box shrinks instead
    (the plan's config says where), the knots stay a tensor grid, and the solver still
    searches the whole workspace (the grid's polynomials extrapolate)."""
    from safelearn.errors import SafelearnError
    from safelearn.planning import RelearnOptions, learner_for, make_plan

    robot, scene = load_robot("puma560"), load_scene("open")
    opts = RelearnOptions(basis="psom", residual=True, knots=4)
    plan, sp = make_plan(robot, scene, opts.learner_config(), 0)
    box = np.array(plan.meta.config["theta_box"])
    ws = scene.mission_robot(robot)
    assert box[0, 1] > ws.ws_lower[1] + 0.05  # q2 = -215 deg is unsafe with the gripper
    assert np.allclose(box[:, [0, 2]], [ws.ws_lower[[0, 2]], ws.ws_upper[[0, 2]]])
    learner = learner_for(plan, robot, scene)
    nodes = learner.theta_nodes
    assert np.isclose(nodes[1][0], box[0, 1]) and np.isclose(nodes[1][-1], box[1, 1])
    grid = {tuple(np.round(k, 9)) for k in sp.theta_knots}
    assert all(tuple(np.round(s.q[:3], 9)) in grid for s in plan.samples if s.role == "theta")
    # learned from that plan, the model still solves a pose below the grid's q2
    from safelearn.app import relearn

    relearn(robot, None, opts, tmp_path / "run", scene=scene, plan_path=tmp_path / "plan.json"
            if plan.save(tmp_path / "plan.json") else None, n_check=0)
    from safelearn.model_io import load_model

    model = load_model(tmp_path / "run")
    q = np.array([[-0.8 * np.pi / 2, box[0, 1] - 0.08, 0.4, 0.3, 0.5, 0.2]])
    assert q[0, 1] > ws.ws_lower[1]
    sol = model.solve(ws.fk(q))
    assert sol.ok.all() and np.abs(ws.fk(sol.q)[:, :3, 3] - ws.fk(q)[:, :3, 3]).max() < 1e-3
    with pytest.raises(SafelearnError, match="theta_box"):
        DecomposedConfig(4, 4, "psom", theta_box=((0, 0, 0), (1, -1, 1)))


def test_no_two_moved_knots_in_one_place_and_an_axis_never_collapses():
    from safelearn.safety.sampling import _place, _respaced

    kept = np.array([[a, b, c] for a in (0.0, 1.0) for b in (0.0, 1.0) for c in (0.0, 1.0)])
    shared = np.array([[0.5, 0.5, 0.5]])
    options = {0: np.vstack([shared, [[0.2, 0.7, 0.4]]]),
               1: np.vstack([shared, [[0.8, 0.3, 0.6]]])}
    picks = _place(kept, options, 1)
    places = {tuple(options[i][k]) for i, k in picks.items()}
    assert len(places) == 2  # the shared place is taken once

    class Stub:  # free only for |q2| < 0.3 (in every wrist): both q2 end planes unsafe
        def surplus(self, q, extra=0.0):
            return np.where(np.abs(q[:, 1]) < 0.3, 1.0, -1.0)

        def product_surplus(self, pairs):
            return [self.surplus(np.repeat(t, len(n), axis=0)).reshape(len(t), len(n))
                    for t, n in pairs]

    nodes = tuple(np.linspace(-1.0, 1.0, 3) for _ in range(3))
    from safelearn.grid import full_grid

    theta, nu = full_grid(nodes), np.zeros((1, 3))
    S = Stub().surplus(np.concatenate([theta, np.zeros_like(theta)], axis=1))[:, None]
    out = _respaced(nodes, nu, S, Stub())
    assert np.array_equal(out[0], nodes[0]) and np.array_equal(out[2], nodes[2])
    assert np.all(np.diff(out[1]) > 0.4)  # both ends moved in by at most a step in all
    assert out[1][-1] - out[1][0] >= 1.0 - 1e-12
