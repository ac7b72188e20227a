"""Scenes, the collision model, safe sample plans, certified traversal, the executor."""

import json
import subprocess
import sys

import numpy as np
import pytest
import yaml
from conftest import ROOT

from safelearn.campaign import UnsafePlan, execute_plan
from safelearn.deformation import load_deformation
from safelearn.errors import InputError
from safelearn.learners import DecomposedConfig
from safelearn.planning import learner_for, make_plan
from safelearn.records import Sample
from safelearn.robot import load_robot
from safelearn.safety.collision import CAP, CollisionModel
from safelearn.safety.scene import load_scene
from safelearn.safety.traversal import (
    build_plan,
    load_plan,
    order_knots,
    plan_detour,
    serpentine,
    travel,
)
from safelearn.sim.arm import SimulatedArm
from safelearn.sim.audit import executed_path, risk_zone_distances

STATION = yaml.safe_load((ROOT / "scenes" / "station_rack.yaml").read_text())


@pytest.fixture(scope="module")
def station_model():
    scene = load_scene("station_rack")
    robot = scene.mission_robot(load_robot("puma560"))
    return CollisionModel(robot, scene)


@pytest.fixture(scope="module")
def small_plan():
    scene = load_scene("station_rack")
    plan, sp = make_plan(load_robot("puma560"), scene,
                         DecomposedConfig(n_theta=4, n_nu=4, basis="trig", degree=1), seed=3)
    return plan, sp, scene


def brute_surplus(model, q):
    """Every pair evaluated by coal in one C++ call, no culling: the reference for the
    branch and bound."""
    import pinocchio as pin

    engine = model._coal
    pin.computeDistances(engine.model, engine.data, engine.geometry, engine.geometry_data, q)
    dist = [max(r.min_distance, 0.0) for r in engine.geometry_data.distanceResults]
    pairs = list(model.obstacle_pairs) + list(model.self_pairs)
    return min([CAP] + [dist[c] - r for c, (_, _, r) in enumerate(pairs)])


def test_surplus_equals_brute_force(station_model):
    rng = np.random.default_rng(0)
    robot = station_model.robot
    q = rng.uniform(robot.ws_lower, robot.ws_upper, (60, 6))
    fast = station_model.surplus(q)
    slow = np.array([brute_surplus(station_model, x) for x in q])
    assert np.allclose(fast, np.minimum(slow, CAP), atol=1e-12)
    assert (fast < 0).any() and (fast >= 0).any()  # both cases exercised
    for extra in (0.0, 0.01, 0.05):  # the sign-only evaluation decides as the full one
        assert np.array_equal(station_model.is_free(q, extra),
                              np.minimum(slow, CAP) - extra >= 0)


def test_drift_bounds_grow_along_the_chain(station_model):
    bounds = {b.name: b.bound for b in station_model.bodies}
    assert bounds["pedestal"] == 0.0
    assert bounds["shoulder"] < bounds["upper_arm"] < bounds["wrist"] < bounds["tool_card"]
    # the card at ~0.9 m with 0.58 deg (1 sigma) per joint: 3 sigma is tens of mm
    assert 0.03 < bounds["tool_card"] < 0.12


def test_risk_zone_margin_applies_to_the_rack(station_model):
    scene = station_model.scene
    assert scene.margin_of("rack_guide_3") == pytest.approx(0.04)
    assert scene.margin_of("deck") == pytest.approx(0.01)
    assert len(scene.rack.boxes()) >= 8 + 5
    assert scene.rack.slot_width == pytest.approx(0.004)  # 2 mm card, 1 mm each side


def test_certified_segments_are_free_at_ten_times_the_resolution(station_model):
    rng = np.random.default_rng(1)
    robot = station_model.robot
    q = rng.uniform(robot.ws_lower, robot.ws_upper, (400, 6))
    free = q[station_model.surplus(q) > 0.005]
    certified = 0
    for a, b in zip(free[:-1:2][:40], free[1::2][:40], strict=False):
        chk = station_model.validate_segment(a, b)
        if not chk.free:
            continue
        certified += 1
        n = int(np.ceil(np.abs(b - a).max() / (chk.max_step / 10))) + 1
        t = np.linspace(0, 1, n)[:, None]
        assert (station_model.surplus(a + t * (b - a)) >= 0).all()
    assert certified >= 5


def test_a_colliding_segment_is_refused(station_model):
    scene = station_model.scene
    robot = station_model.robot
    rng = np.random.default_rng(2)
    q = rng.uniform(robot.ws_lower, robot.ws_upper, (2000, 6))
    s = station_model.surplus(q)
    bad = q[s < -0.05][0]
    good = q[s > 0.01][:2]
    assert not station_model.validate_segment(good[0], bad).free
    assert scene.name == "station_rack"


class PicklingPool:
    """A pool that runs every piece in this process on pickled copies of its arguments."""

    size = 2

    def __init__(self):
        self.calls = 0

    def map(self, fn, shared, items):
        import pickle

        self.calls += 1
        return [fn(pickle.loads(pickle.dumps(shared)), pickle.loads(pickle.dumps(it)))
                for it in items]


def test_omPL_detour_when_the_straight_segment_collides(tmp_path):
    """A box between two free poses: the straight motion hits it, the plan goes around."""
    spec = yaml.safe_load((ROOT / "scenes" / "open.yaml").read_text())
    robot = load_robot("puma560")
    scene0 = load_scene(ROOT / "scenes" / "open.yaml")
    mrobot = scene0.mission_robot(robot)
    qa = np.radians([-120, -160, 20, 0, 30, 0])
    qb = np.radians([-40, -160, 20, 0, 30, 0])
    mid = mrobot.fk(np.radians([-80, -160, 20, 0, 30, 0]))[0, :3, 3]
    spec["obstacles"].append({"name": "post", "shape": "box", "size_mm": [120, 120, 120],
                              "xyz_mm": [float(x) for x in mid * 1000]})
    path = tmp_path / "post.yaml"
    path.write_text(yaml.safe_dump(spec))
    scene = load_scene(path)
    model = CollisionModel(scene.mission_robot(robot), scene)
    assert model.is_free(np.array([qa, qb])).all()
    assert not model.validate_segment(qa, qb).free
    samples = [Sample("nu", 0, qb)]
    plan = build_plan(model, samples, qa, seed=0, scene_name=scene.name,
                      scene_digest=scene.digest)
    assert plan.summary.detours >= 1 and len(plan.commands) > 3
    assert all(g.check.free for g in plan.segments)
    for a, b in zip(plan.commands[:-1], plan.commands[1:], strict=True):
        pts = executed_path(np.array([a, b]), step=0.005)
        assert (model.surplus(pts) >= 0).all()
    # with a pool (here one that pickles every piece, as a study's workers receive them)
    # the motions and detours are worked out up front, and the plan is the same
    pooled = build_plan(model, samples, qa, seed=0, scene_name=scene.name,
                        scene_digest=scene.digest, pool=PicklingPool())
    assert pooled.digest() == plan.digest()
    assert np.array_equal(pooled.commands, plan.commands)
    model.pool = PicklingPool()  # a batch of clearances split over the pool: the same values
    q = np.random.default_rng(1).uniform(robot.lower, robot.upper, (3000, 6))  # > SPLIT
    split = model.surplus(q)
    assert model.pool.calls == 1
    model.pool = None
    assert np.array_equal(split, model.surplus(q))
    # a detour is a function of its seed alone, whatever this process planned before it
    first = plan_detour(model, qa, qb, seed=11)
    other = plan_detour(model, qb, qa, seed=12)
    again = plan_detour(model, qa, qb, seed=11)
    assert len(first) == len(again) and all(np.array_equal(a, b) for a, b in
                                            zip(first, again, strict=True))
    assert len(other) >= 3
    # every via point is needed: skipping any one of them is not a certified motion (a via
    # point is a movement; OMPL's smoothing adds waypoints the arm does not need)
    for pts in (first, other):
        assert all(not model.validate_segment(a, b).free
                   for a, b in zip(pts[:-2], pts[2:], strict=True))


def test_small_station_plan(small_plan, station_model):
    plan, sp, scene = small_plan
    s = plan.summary.to_json()
    assert s["knots_total"] == 128 and s["knots_unsafe"] == 0  # moved, not dropped
    assert sp.moved("theta").size > 0
    assert s["wrist_changes"] + s["detours"] > 0
    for key in ("knots_total", "knots_unsafe", "detours", "min_clearance_m", "margin_m",
                "joint_travel_rad", "planning_s"):
        assert key in s
    assert s["joint_travel_rad"] <= s["joint_travel_serpentine_rad"] * 1.05 + 1.0
    # every motion free again at a ten times finer fixed resolution
    step = s["max_step_rad"] / 10
    pts = executed_path(plan.commands, step=step)
    assert (station_model.surplus(pts) >= 0).all()
    # every knot is visited where it went (a moved one at its new place, safe)
    went = {x.knot: x.q[:3] for x in plan.samples if x.role == "theta"}
    assert all(np.allclose(went[i], sp.theta_knots[i]) for i in went)
    assert {m["knot"] for m in plan.meta.moved_knots["theta"]} == set(sp.moved("theta"))
    # every theta knot's wrist is a nu knot observed at theta0
    nus = {tuple(np.round(x.q[3:], 12)) for x in plan.samples if x.role == "nu"}
    assert all(tuple(np.round(x.q[3:], 12)) in nus for x in plan.samples if x.role == "theta")


def test_plain_grid_at_a_fixed_wrist_would_hit_the_rack(station_model):
    from safelearn.grid import full_grid
    from safelearn.learners import DecomposedLearner

    scene = station_model.scene
    learner = DecomposedLearner(station_model.robot, DecomposedConfig(6, 6, "trig", 1))
    th = full_grid(learner.theta_nodes)
    Q = np.concatenate([th, np.tile(learner.nu_prime, (len(th), 1))], axis=1)
    d = station_model.near_obstacle(Q, scene.risk_zones[0].obstacles)
    assert (d <= 0).any()  # real contact with the rack, not only a margin violation


def test_plan_round_trip_and_tampering(small_plan, tmp_path):
    plan = small_plan[0]
    path = plan.save(tmp_path / "plan.json")
    back = load_plan(path)
    assert back.digest() == plan.digest() and np.array_equal(back.commands, plan.commands)
    data = json.loads(path.read_text())
    data["commands"][3][0] += 0.01
    (tmp_path / "bad.json").write_text(json.dumps(data))
    with pytest.raises(InputError, match="digest"):
        load_plan(tmp_path / "bad.json")
    data = json.loads(path.read_text())
    data["segments"][2]["free"] = False
    (tmp_path / "bad2.json").write_text(json.dumps(data))
    with pytest.raises(InputError, match="certified"):
        load_plan(tmp_path / "bad2.json")


#: for each field of a plan's meta, an edit of the right type (so that only the digest can
#: refuse it) and one of the wrong type (refused naming the field, digest or not)
META_EDITS = {
    "probe": (lambda v: not v, "yes"),
    "knots": (lambda v: {"theta0": [0.0, 0.1, 0.2], "grids": [4, 4]}, {"theta0": [0.0]}),
    "fit_condition": (lambda v: {**v, "theta": v["theta"] * 2}, {"theta": "big"}),
    "config": (lambda v: {**v, "degree": v["degree"] + 1}, [1, 2]),
    "theta0": (lambda v: [v[0] + 1e-9, v[1], v[2]], [0.0, 1.0]),
    "unsafe_theta": (lambda v: v + [63], [-1]),
    "unsafe_nu": (lambda v: v + [63], [1.5]),
    "read_twice_theta": (lambda v: v[1:] if v else [0], "0"),
    "read_twice_nu": (lambda v: v[1:] if v else [0], [True]),
    "probed": (lambda v: v + [["theta", 5]], [["nu"]]),
    "moved_knots": (lambda v: {**v, "theta": []}, []),
    "sample_plan": (lambda v: {**v, "knots_unsafe": v["knots_unsafe"] + 1}, 3),
    "unreached_samples": (lambda v: v + [2], {"k": 2}),
    "movements": (lambda v: {**v, "via_points": v["via_points"] - 1}, {"teleports": 1}),
    "belief": (lambda v: not v, 1),
}


def test_every_field_of_a_plans_meta_is_inside_its_digest(small_plan, tmp_path):
    """An edited plan.json meta (the learner's configuration, theta0, the probe's knots, the
    belief...) is refused like an edited command: by the digest where the edit is well-formed,
    by the field's own check (naming meta.KEY) where it is not, even with the digest made
    again; an unknown key is refused; every field of PlanMeta has its edit here."""
    from dataclasses import fields

    from safelearn.safety.plan_meta import PlanMeta
    from safelearn.safety.traversal import TraversalPlan

    plan = small_plan[0]
    path = plan.save(tmp_path / "plan.json")
    data = json.loads(path.read_text())
    assert set(data["meta"]) == {f.name for f in fields(PlanMeta)} == set(META_EDITS)
    assert load_plan(path).meta == plan.meta
    for key, (good, bad) in META_EDITS.items():
        edited = json.loads(path.read_text())
        edited["meta"][key] = good(edited["meta"][key])
        assert edited["meta"][key] != data["meta"][key], key
        (tmp_path / "e.json").write_text(json.dumps(edited))
        with pytest.raises(InputError, match="digest"):
            load_plan(tmp_path / "e.json")
        edited["meta"][key] = bad
        (tmp_path / "e.json").write_text(json.dumps(edited))
        with pytest.raises(InputError, match=f"meta.{key}"):
            load_plan(tmp_path / "e.json")
    # the digest made again over a well-formed edit: the plan loads, and says what it says
    edited = json.loads(path.read_text())
    edited["meta"]["belief"] = not edited["meta"]["belief"]
    again = TraversalPlan(**{**vars(load_plan(path)),
                             "meta": PlanMeta.from_json(edited["meta"])})
    assert again.digest() != plan.digest()
    assert load_plan(again.save(tmp_path / "again.json")).meta.belief == edited["meta"]["belief"]
    edited = json.loads(path.read_text())
    edited["meta"]["note"] = "hello"
    (tmp_path / "e.json").write_text(json.dumps(edited))
    with pytest.raises(InputError, match="meta.note"):
        load_plan(tmp_path / "e.json")
    old = json.loads(path.read_text())
    old["version"] = 1  # a plan whose meta was outside its digest: planned again
    (tmp_path / "old.json").write_text(json.dumps(old))
    with pytest.raises(InputError, match="plan it again"):
        load_plan(tmp_path / "old.json")


def test_executor_refuses_other_robot_and_uncertified_plans(small_plan, tmp_path):
    plan = small_plan[0]
    station = SimulatedArm(load_robot("station_arm"))
    with pytest.raises(UnsafePlan, match="another robot"):
        execute_plan(station, plan, tmp_path / "a")
    assert not (tmp_path / "a" / "journal.jsonl").exists()
    scene = small_plan[2]
    arm = SimulatedArm(scene.mission_robot(load_robot("puma560")))
    broken = load_plan(plan.save(tmp_path / "p.json"))
    broken.segments[5] = type(broken.segments[5])(5, 6, False, broken.segments[5].check.__class__(
        False, -0.01, 1, 0.0, 0.0))
    with pytest.raises(UnsafePlan, match="not certified"):
        execute_plan(arm, broken, tmp_path / "b")
    assert arm.movements == 0


def test_campaign_in_the_station_learns_and_keeps_away_from_the_rack(small_plan, tmp_path):
    plan, _, scene = small_plan
    robot = load_robot("puma560")
    drift = load_deformation(ROOT / "drifts" / "puma560_drift_geometric.yaml")
    mrobot = scene.mission_robot(robot)
    arm = SimulatedArm(mrobot, drift)
    records = execute_plan(arm, plan, tmp_path)
    assert arm.movements == len(plan.commands) and len(records) == len(plan.samples)
    model = learner_for(plan, robot, scene).fit(records)
    assert len(model.missing_theta) == plan.summary.knots_unsafe
    q = np.random.default_rng(4).uniform(robot.ws_lower, robot.ws_upper, (100, 6))
    T = arm.true_pose(q)
    sol = model.solve(T)
    err = np.linalg.norm(arm.true_pose(sol.q)[:, :3, 3] - T[:, :3, 3], axis=1)
    assert sol.ok.all() and err.max() < 1e-9  # degree 1 is exact for a geometric drift
    audit = risk_zone_distances(mrobot, scene, drift, plan.commands)
    assert audit["rack"].violations == 0
    assert audit["rack"].min_distance_m >= scene.margin_of("rack_back")


def test_plan_is_deterministic_for_a_seed(tmp_path):
    outs = []
    for k in range(2):
        out = tmp_path / f"p{k}.json"
        proc = subprocess.run([sys.executable, "-m", "safelearn.cli", "plan", "--scene",
                               "station_rack", "--knots", "4", "--degree", "1", "--seed", "5",
                               "--out", str(out)], capture_output=True, text=True)
        assert proc.returncode == 0, proc.stderr
        outs.append(json.loads(out.read_text()))
    assert outs[0]["digest"] == outs[1]["digest"]
    assert outs[0]["summary"]["detours"] >= 1  # the deterministic part includes OMPL


def test_ordering_beats_serpentine():
    scene = load_scene("open")
    model = CollisionModel(scene.mission_robot(load_robot("puma560")), scene)
    rng = np.random.default_rng(0)
    Q = rng.uniform(-1, 1, (60, 6))
    order = order_knots(model, np.zeros(6), Q)
    assert sorted(order.tolist()) == list(range(60))
    assert travel(np.vstack([np.zeros(6), Q[order]])) < travel(np.vstack([np.zeros(6), Q]))
    s = serpentine((3, 4, 2))
    idx = np.array(np.unravel_index(s, (3, 4, 2))).T
    assert sorted(s.tolist()) == list(range(24))
    assert np.abs(np.diff(idx, axis=0)).sum(axis=1).max() == 1


SCENE_CASES = [
    (["margin_mm"], -5, r"margin_mm: must be >= 0"),
    (["tool", "tcp_mm"], [0, 0], r"tool.tcp_mm: must have 3 entries"),
    (["obstacles", 0, "shape"], "blob", r"obstacles\[0\].shape: unknown shape"),
    (["obstacles", 1, "size_mm"], [1, 2, float("nan")], r"obstacles\[1\].size_mm\[2\]: must be "
                                                          "finite"),
    (["rack", "pitch_mm"], 3, r"rack.pitch_mm: slot pitch must exceed"),
    (["rack", "slots"], 2.5, r"rack.slots: must be an integer"),
    (["risk_zones", 0, "obstacles"], ["tank"], r"risk_zones\[0\].obstacles: 'tank' matches no"),
    (["home_deg", "puma560"], [0, 0], r"home_deg.puma560: must have 6 entries"),
    (["home_deg"], [0, 0], r"home_deg: must be a mapping"),
    (["rack", "colour"], "red", r"rack.colour: unknown key"),
]


@pytest.mark.parametrize("keys,value,message", SCENE_CASES)
def test_bad_scene_file(tmp_path, keys, value, message):
    spec = yaml.safe_load(yaml.safe_dump(STATION))
    node = spec
    for k in keys[:-1]:
        node = node[k]
    node[keys[-1]] = value
    path = tmp_path / "s.yaml"
    path.write_text(yaml.safe_dump(spec))
    with pytest.raises(InputError, match=r"s.yaml: " + message):
        load_scene(path)


class NaNArm(SimulatedArm):
    """A simulated arm whose sensor fails at one command."""

    fail_at: int = 10

    def move(self, q):
        obs = super().move(q)
        if self.movements - 1 == self.fail_at:
            return type(obs)(obs.q, obs.position * np.nan, obs.rotation, obs.index)
        return obs


def test_nan_observation_stops_the_campaign_with_intact_journal(small_plan, tmp_path):
    from safelearn.campaign import read_journal
    from safelearn.errors import SafelearnError

    plan, _, scene = small_plan
    arm = NaNArm(scene.mission_robot(load_robot("puma560")))
    k = next(i for i, s in enumerate(plan.sample_of) if s >= 0 and i > 10)
    arm.fail_at = k
    with pytest.raises(SafelearnError, match=f"protective stop at command {k}: the arm "
                                             "returned a non-finite observation"):
        execute_plan(arm, plan, tmp_path)
    j = read_journal(tmp_path / "journal.jsonl", plan.digest())
    records, last, torn = j.records, j.last, j.torn
    assert last == k - 1 and not torn
    assert len(records) == int(np.sum(plan.sample_of[:k] >= 0))


def test_random_scenes_never_let_an_executed_point_within_the_margin(tmp_path):
    """Random boxes around the arm; plan between random free poses; check every point."""
    from safelearn.bench.reliability import random_scene_invariant

    r = random_scene_invariant(4, 0, tmp_path)
    assert r["cases"] == 4 and r["planned"] >= 2 and r["points_checked"] > 1000
    assert r["violations"] == 0


def test_another_robot_plans_in_the_open_scene_with_its_own_home():
    scene = load_scene("open")
    station = load_robot("station_arm")
    assert scene.home_for("station_arm") is None and scene.home_for("puma560") is not None
    plan, _ = make_plan(station, scene, DecomposedConfig(3, 3, "trig", 1))
    assert np.allclose(plan.commands[0], station.home) and np.allclose(plan.commands[-1],
                                                                        station.home)
    assert plan.robot_name == "station_arm" and all(g.check.free for g in plan.segments)
