"""The collision queries in C++ (coal through pinocchio's GeometryModel): the bodies where
the project's forward kinematics puts them, the distances those of an independent engine
(python-fcl) and of a numerical minimisation where the two engines disagree, the same
answers whatever the order of the queries; the batched certification of a segment as the
sequential advance decides, OMPL's edge check in one batch giving the same detour."""

import numpy as np
import pytest
from scipy.optimize import minimize, minimize_scalar

from safelearn.robot import load_robot
from safelearn.safety import detours
from safelearn.safety.coal_pairs import GJK_TOLERANCE
from safelearn.safety.collision import CAP, CollisionModel, SegmentCheck
from safelearn.safety.scene import load_scene

SCENES = [("puma560", "station_rack"), ("puma560", "station_rack_cad"), ("puma560", "open"),
          ("station_arm", "station_arm_rack")]


@pytest.fixture(scope="module", params=SCENES, ids=[s for _, s in SCENES])
def model(request):
    robot_name, scene_name = request.param
    scene = load_scene(scene_name)
    return CollisionModel(scene.mission_robot(load_robot(robot_name)), scene)


def _random(model, n, seed):
    r = model.robot
    return np.random.default_rng(seed).uniform(r.ws_lower, r.ws_upper, (n, 6))


def test_bodies_sit_where_the_forward_kinematics_puts_them(model):
    engine = model._coal
    for q in _random(model, 20, 0):
        engine.place(q)
        P = model.body_poses(q[None])[0]
        for i in range(len(model.bodies)):
            assert np.allclose(engine.geometry_data.oMg[i].homogeneous, P[i], atol=1e-12)


def _fcl_object(kind, size, mesh, T):
    import fcl

    if kind == "mesh":
        geom = fcl.BVHModel()
        geom.beginModel(len(mesh.vertices), len(mesh.faces))
        geom.addSubModel(np.ascontiguousarray(mesh.vertices, float),
                         np.ascontiguousarray(mesh.faces, np.int32))
        geom.endModel()
    else:
        geom = {"box": lambda s: fcl.Box(*s), "sphere": lambda s: fcl.Sphere(s[0]),
                "cylinder": lambda s: fcl.Cylinder(*s), "capsule": lambda s: fcl.Capsule(*s)
                }[kind](size)
    return fcl.CollisionObject(geom, fcl.Transform(T[:3, :3], T[:3, 3]))


def _fcl_distance(a, b):
    import fcl

    d = fcl.distance(a, b, fcl.DistanceRequest(), fcl.DistanceResult())
    return max(float(d), 0.0)


def _point_distance(kind, size, T, p):
    """Closed-form distance (m) of points ``p`` (n, 3) to a solid primitive at pose ``T``."""
    Ti = np.linalg.inv(T)
    x = p @ Ti[:3, :3].T + Ti[:3, 3]
    if kind == "box":
        return np.linalg.norm(np.maximum(np.abs(x) - np.asarray(size) / 2, 0.0), axis=1)
    if kind == "sphere":
        return np.maximum(np.linalg.norm(x, axis=1) - size[0], 0.0)
    if kind == "capsule":
        z = np.clip(x[:, 2], -size[1] / 2, size[1] / 2)
        return np.maximum(np.linalg.norm(x - np.c_[0 * z, 0 * z, z], axis=1) - size[0], 0.0)
    radial = np.maximum(np.hypot(x[:, 0], x[:, 1]) - size[0], 0.0)  # cylinder
    return np.hypot(radial, np.maximum(np.abs(x[:, 2]) - size[1] / 2, 0.0))


def _numeric(shape, other):
    """Distance (m) of a solid primitive ``shape`` (kind, size, T) to ``other`` (kind, size,
    T): the smallest closed-form distance of ``shape``'s points to ``other``, minimised
    over ``shape`` (a convex function of the point: a local minimum is the minimum), minus
    the radius of a sphere or a capsule."""
    kind, size, T = shape

    def at(p):
        return float(_point_distance(*other, np.atleast_2d(p))[0])

    if kind == "sphere":
        return at(T[:3, 3]) - size[0]
    if kind == "capsule":
        u, c = T[:3, 2], T[:3, 3]
        best = minimize_scalar(lambda t: at(c + t * u), bounds=(-size[1] / 2, size[1] / 2),
                               method="bounded", options={"xatol": 1e-13})
        return min(best.fun, at(c - u * size[1] / 2), at(c + u * size[1] / 2)) - size[0]
    if kind == "box":
        h = np.asarray(size) / 2
        best = minimize(lambda x: at(T[:3, 3] + T[:3, :3] @ x), np.zeros(3), method="L-BFGS-B",
                        bounds=list(zip(-h, h, strict=True)), options={"ftol": 1e-15,
                                                                      "gtol": 1e-12})
        return best.fun
    r, length = size  # a cylinder: its points in polar coordinates, from several starts

    def f(x):
        rho, th, z = r * np.clip(x[0], 0, 1), x[1], np.clip(x[2], -length / 2, length / 2)
        return at(T[:3, 3] + T[:3, :3] @ np.array([rho * np.cos(th), rho * np.sin(th), z]))

    opts = {"xatol": 1e-13, "fatol": 1e-15, "maxiter": 20000}
    return min(minimize(f, (1.0, th, z), method="Nelder-Mead", options=opts).fun
               for th in np.linspace(0, 2 * np.pi, 6, endpoint=False)
               for z in (-length / 2, length / 2))


ROUND_FIRST = {"sphere": 0, "capsule": 1, "box": 2, "cylinder": 3}


def test_distances_are_an_independent_engines(model):
    """Every pair at random configurations: coal's distance equals the one minimised
    numerically over the points of one of the two primitives (closed-form distances to
    the other) to 1e-7 m, and python-fcl's to a mesh to 1e-6 m. (python-fcl was found too
    large against primitives: by 1e-6 m for a capsule or a cylinder against a box, by up
    to 0.33 mm for a capsule against a cylinder.)"""
    engine = model._coal
    B = len(model.bodies)
    pairs = [(i, B + k) for i, k, _ in model.obstacle_pairs] + \
        [(i, j) for i, j, _ in model.self_pairs]
    checked = {"fcl": 0, "numeric": 0}
    for q in _random(model, 3, 1):
        engine.place(q)
        P = model.body_poses(q[None])[0]
        shapes = [(b.kind, b.size, None, P[i]) for i, b in enumerate(model.bodies)] + \
            [(o.kind, o.size, o.mesh, T) for o, T in zip(model.obstacles, model._obs_pose,
                                                         strict=True)]
        for c, (a, b) in enumerate(pairs):
            got = engine.distance(c)
            if got > CAP:
                continue
            sa, sb = shapes[a], shapes[b]
            if "mesh" in (sa[0], sb[0]):
                want, tol = _fcl_distance(_fcl_object(*sa), _fcl_object(*sb)), 1e-6
                checked["fcl"] += 1
            else:
                one, other = sorted((sa, sb), key=lambda s: ROUND_FIRST[s[0]])
                want, tol = _numeric((one[0], one[1], one[3]), (other[0], other[1], other[3])), 1e-7
                checked["numeric"] += 1
            assert got == pytest.approx(max(want, 0.0), abs=tol), (model.bodies[a].name, c)
    assert checked["numeric"] > 10
    assert checked["fcl"] > 0 or model.scene.name != "station_rack_cad"


def test_the_answers_do_not_depend_on_the_order_of_the_queries(model):
    q = _random(model, 400, 2)
    once = model.surplus(q)
    assert np.array_equal(once, model.surplus(q[::-1])[::-1])
    assert np.array_equal(once[:50], np.concatenate([model.surplus(x[None]) for x in q[:50]]))


def _advance(model, qa, qb, extra=0.0, max_checks=5000):
    """The sequential conservative advance (one check after the other, each as far as the
    last one's surplus allows): the reference for the batched certification."""
    D = float(np.sum(np.abs(qb - qa) * model.max_lever))
    t, checks = 0.0, 0
    while True:
        s = float(model.surplus((qa + t * (qb - qa))[None], extra)[0])
        checks += 1
        if s < 0.0 or checks >= max_checks:
            return False
        if t >= 1.0:
            return True
        step = s / (2.0 * D) if D else 1.0
        if step < 1e-6:
            return False
        t = min(1.0, t + step)


def test_a_segment_is_certified_as_the_sequential_advance_decides(model):
    q = _random(model, 600, 3)
    s = model.surplus(q)
    free = q[s >= 0.0]
    decided = {True: 0, False: 0}
    for a, b in zip(free[:-1:2][:40], free[1::2][:40], strict=False):
        check = model.validate_segment(a, b)
        assert isinstance(check, SegmentCheck)
        assert check.free == _advance(model, a, b)
        decided[check.free] += 1
        if check.free:  # the intervals its checks certify cover the motion: dense samples
            t = np.linspace(0, 1, 400)[:, None]
            assert (model.surplus(a + t * (b - a)) >= 0.0).all()
            assert check.reached == 1.0 and check.min_surplus >= 0.0
        else:
            assert 0.0 <= check.reached < 1.0
    assert decided[True] >= 3 and (decided[False] >= 3 or model.scene.name == "open")


def test_the_batched_edge_check_plans_ompls_own_detour(monkeypatch):
    """OMPL's edge check in one batch checks the states its own motion validator would:
    the detour is the same waypoint for waypoint."""
    scene = load_scene("station_rack")
    model = CollisionModel(scene.mission_robot(load_robot("puma560")), scene)
    q = _random(model, 3000, 4)
    free = q[model.surplus(q) > 0.02]
    pair = next((a, b) for a, b in zip(free[:-1], free[1:], strict=True)
                if not model.validate_segment(a, b).free)
    batched = detours.plan_detour(model, *pair, seed=5)

    class Discrete(detours._EdgeValidator):  # OMPL's DiscreteMotionValidator's states, one by one
        def checkMotion(self, s1, s2):  # noqa: N802
            a, b = np.array(s1[0:6]), np.array(s2[0:6])
            n = max(int(self.space.validSegmentCount(s1, s2)), 1)
            return all(bool(self.model.is_free((a + i / n * (b - a))[None], self.pad)[0])
                       for i in [n, *range(1, n)])

    monkeypatch.setattr(detours, "_EdgeValidator", Discrete)
    one_by_one = detours.plan_detour(model, *pair, seed=5)
    assert len(batched) == len(one_by_one) >= 3
    assert all(np.array_equal(x, y) for x, y in zip(batched, one_by_one, strict=True))


def test_bench_plan_reports_the_work_and_the_plan_it_makes(tmp_path, capsys):
    """`bench plan --quick` (the open scene): the plan it times is `safelearn plan`'s for
    the seed, its work counted; with this source tree as the baseline, the same plan."""
    import json

    from conftest import ROOT

    from safelearn.cli import main

    out = tmp_path / "reports"
    assert main(["bench", "plan", "--quick", "--out", str(out), "--baseline", str(ROOT)]) == 0
    r = json.loads((out / "plan.json").read_text())
    p = r["plans"]["open"]
    assert p["total"]["distances"] > 0 and p["total"]["configurations"] > 0
    assert sum(row["distances"] for row in p["phases"]) <= p["total"]["distances"]
    assert main(["plan", "--scene", "open", "--out", str(tmp_path / "plan.json")]) == 0
    assert json.loads((tmp_path / "plan.json").read_text())["digest"] == p["digest"]
    assert r["baseline"]["open"]["digest"] == p["digest"]
    assert "the same plan (digest equal)" in (out / "plan.md").read_text()
    capsys.readouterr()
    assert main(["bench", "plan", "--quick", "--out", str(out), "--baseline",
                 str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not a source tree of safelearn" in err[0]


def test_the_closest_point_of_a_path_is_the_clearances_minimum():
    """The audit's query (CollisionModel.closest) measures only the points that can be the
    nearest or within the margin: its two answers are those of every point measured."""
    from dataclasses import replace

    from safelearn.sim.audit import real_scene

    scene = load_scene("station_rack")
    robot = scene.mission_robot(load_robot("puma560"))
    exact = real_scene(scene, None)
    for only in (replace(exact, obstacles=tuple(o for o in exact.obstacles
                                                if o.name.startswith("rack"))),
                 replace(exact, obstacles=())):
        model = CollisionModel(robot, only, self_collision=not only.obstacles)
        q = _random(model, 3000, 6)
        d = model.clearance(q)
        for below in (0.0, 0.01, 0.05, 0.2):
            smallest, within = model.closest(q, below, chunk=64)
            assert smallest == float(d.min()) and within == int(np.sum(d < below))
        assert (d < 0.05).any()  # the count is exercised
    with pytest.raises(ValueError, match="require no clearance"):
        CollisionModel(robot, scene).closest(q, 0.01)


def test_the_pairs_lower_bounds_are_the_plain_formulas_and_below_every_distance(model):
    """The branch and bound's cheap bounds (computed a coordinate and a chunk at a time,
    for some pairs only when asked): to the last bit those of the plain norm formulas (a
    plan depends on them), and never above a pair's exact distance (to coal's tolerance)."""
    q = _random(model, 700, 7)  # more than one chunk
    P = model.body_poses(q)
    oi, ok = model._obs_arrays[0], model._obs_arrays[1]
    si, sj = model._self_arrays[0], model._self_arrays[1]
    c = P[:, :, :3, 3]
    d = np.abs(c[:, oi] - model._obs_center[ok]) - model._obs_half[ok]
    plain = np.concatenate([
        np.linalg.norm(np.maximum(d, 0.0), axis=2) - model._radii[oi],
        np.linalg.norm(c[:, si] - c[:, sj], axis=2) - model._radii[si] - model._radii[sj]],
        axis=1)
    lower = model._lower(P)
    assert np.array_equal(lower, plain)
    some = np.flatnonzero(np.random.default_rng(1).random(lower.shape[1]) < 0.4)
    assert np.array_equal(model._lower(P, some), plain[:, some])
    engine = model._coal
    for m in range(0, 700, 70):
        engine.place(q[m])
        exact = np.array([engine.distance(k) for k in range(lower.shape[1])])
        assert np.all(lower[m] <= exact + 10 * GJK_TOLERANCE)  # coal's own tolerance


_PLAN_AFTER = """
import sys, numpy as np
from safelearn.robot import load_robot
from safelearn.safety.scene import load_scene
from safelearn.safety.collision import CollisionModel
from safelearn.planning import campaign_plan
from safelearn.relearn_options import RelearnOptions
if sys.argv[1] == "after":  # coal's work on another model first, in this process
    so = load_scene("open"); ro = so.mission_robot(load_robot("puma560"))
    CollisionModel(ro, so).surplus(np.random.default_rng(0).uniform(ro.ws_lower, ro.ws_upper,
                                                                     (3000, 6)))
plan = campaign_plan(load_robot("station_arm"), load_scene("station_arm_rack"),
                     RelearnOptions(), None)
print(plan.digest())
"""


def test_a_plan_does_not_depend_on_what_the_process_computed_before():
    """coal's distances differ in their last digits (about 1e-12 m) with what coal computed
    before in the process: station_arm's plan, made after the open scene's queries, had 6
    other knots. Distances floored to whole nanometres make the plan the same."""
    import subprocess
    import sys

    runs = [subprocess.Popen([sys.executable, "-c", _PLAN_AFTER, mode], text=True,
                             stdout=subprocess.PIPE) for mode in ("alone", "after")]
    digests = [p.communicate(timeout=600)[0].strip() for p in runs]
    assert all(p.returncode == 0 for p in runs) and len(digests[0]) == 64
    assert digests[0] == digests[1]


def test_distances_are_floored_to_whole_nanometres(model):
    from safelearn.safety.coal_pairs import QUANTUM

    engine = model._coal
    for q in _random(model, 5, 3):
        engine.place(q)
        d = np.array([engine.distance(c) for c in range(len(engine._requests))])
        assert np.all(np.abs(d * QUANTUM - np.round(d * QUANTUM)) < 1e-3)
