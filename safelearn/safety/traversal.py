"""Collision-free traversal of the learning knots (a :class:`TraversalPlan`).

The knots are ordered (nearest neighbour, then 2-opt, on the joint travel
weighted by how far each joint moves the bodies), every straight joint-space
segment between consecutive commands is certified free with the margin
(CollisionModel.validate_segment), and where one is not, a detour is planned
with OMPL RRTConnect in the 6-D joint space bounded by the hardware limits,
simplified, and certified again segment by segment. The plan starts and ends
at the home pose. It is JSON, deterministic for a seed, and carries a digest
over its commands, samples, envelope and metadata (:class:`PlanMeta`) and the robot and
scene it was made for.
"""

from __future__ import annotations

import hashlib
import json
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import ClassVar

import numpy as np

from ..errors import InputError, SafelearnError
from ..fileio import Fields, JsonResult, as_vector, load_json_object, write_atomic
from ..records import ROLES, Sample
from .collision import CollisionModel, SegmentCheck
from .monitor import Envelope
from .plan_meta import PlanMeta

FORMAT = "safelearn-plan"
VERSION = 2  # 2: the metadata inside the digest (a version-1 plan is planned again)


class PlanningFailed(SafelearnError):
    """No certified path was found between two commands."""


@dataclass(frozen=True)
class PlanSummary(JsonResult):
    """The figures of a plan (the ``summary`` of PLAN.json; m, rad, s).

    Traversal: ``detours`` (OMPL detours), ``via_points`` (commands that observe
    nothing, home excluded), ``min_clearance_m`` / ``min_surplus_m`` over every
    certified motion, the global ``margin_m`` and ``risk_margins_m`` per zone, the
    ``joint_travel_rad`` of the plan against the plain serpentine, ``commands``,
    ``planning_s``, ``max_step_rad`` between two checks. Grid plans (made by
    ``safelearn plan``) add ``knots_per_axis``, ``fit_condition`` (trig: per grid,
    None for a PSOM), ``knots_total``, ``knots_unsafe`` and ``wrist_changes``.
    """

    detours: int
    via_points: int
    min_clearance_m: float
    min_surplus_m: float
    margin_m: float
    risk_margins_m: dict
    joint_travel_rad: float
    joint_travel_serpentine_rad: float
    commands: int
    planning_s: float
    max_step_rad: float
    knots_per_axis: int | None = None
    fit_condition: dict | None = None
    knots_total: int | None = None
    knots_unsafe: int | None = None
    wrist_changes: int | None = None

    GRID_KEYS: ClassVar[tuple[str, ...]] = ("knots_per_axis", "fit_condition", "knots_total",
                                            "knots_unsafe", "wrist_changes")

    def to_json(self) -> dict:
        out = super().to_json()
        if self.knots_per_axis is None:  # a traversal of given samples, not a grid plan
            out = {k: v for k, v in out.items() if k not in self.GRID_KEYS}
        return out

    def text(self) -> str:
        """One line for the CLI."""
        knots = ("" if self.knots_total is None else
                 f"{self.knots_total} knots, {self.knots_unsafe} unsafe, {self.wrist_changes} "
                 "wrist changes, ")
        return (f"{knots}{self.detours} detours, {self.commands} commands, min clearance "
                f"{self.min_clearance_m * 1e3:.1f} mm, joint travel {self.joint_travel_rad:.1f} "
                f"rad (serpentine {self.joint_travel_serpentine_rad:.1f}), planned in "
                f"{self.planning_s:.1f} s")

    @classmethod
    def from_json(cls, f: Fields) -> PlanSummary:
        """Validated from the ``summary`` object of a plan file."""
        def num(key: str, low: float | None = None) -> float:
            return f.number(key, low=low)

        risk = f.sub("risk_margins_m")
        grid = {}
        if f.has("knots_per_axis"):
            fc = f.data.get("fit_condition")
            if fc is not None:
                fc_f = f.sub("fit_condition")
                fc = {k: fc_f.number(k, low=0) for k in fc_f.data}
            grid = {"knots_per_axis": int(num("knots_per_axis", 2)), "fit_condition": fc,
                    "knots_total": int(num("knots_total", 0)),
                    "knots_unsafe": int(num("knots_unsafe", 0)),
                    "wrist_changes": int(num("wrist_changes", 0))}
        return cls(detours=int(num("detours", 0)), via_points=int(num("via_points", 0)),
                   min_clearance_m=num("min_clearance_m"), min_surplus_m=num("min_surplus_m"),
                   margin_m=num("margin_m", 0),
                   risk_margins_m={k: risk.number(k, low=0) for k in risk.data},
                   joint_travel_rad=num("joint_travel_rad", 0),
                   joint_travel_serpentine_rad=num("joint_travel_serpentine_rad", 0),
                   commands=int(num("commands", 2)), planning_s=num("planning_s", 0),
                   max_step_rad=num("max_step_rad", 0), **grid)


# ------------------------------------------------------------------ ordering
def _cost(model: CollisionModel, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Weighted joint travel sum_j |b_j - a_j| R_j (m of body motion, an upper bound)."""
    return np.abs(b - a) @ model.max_lever


def order_knots(model: CollisionModel, start: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """Visiting order of Q (n, 6) from ``start``: nearest neighbour, improved by 2-opt."""
    n = len(Q)
    if n <= 2:
        return np.arange(n)
    todo = list(range(n))
    order = []
    cur = start
    while todo:
        d = _cost(model, cur[None], Q[todo])
        k = todo.pop(int(np.argmin(d)))
        order.append(k)
        cur = Q[k]
    pts = np.vstack([start[None], Q[order]])
    D = np.abs(pts[:, None, :] - pts[None, :, :]) @ model.max_lever  # (n+1, n+1)
    r = np.arange(n + 1)  # open path from the start (position 0 stays first)
    for _ in range(50):  # 2-opt passes: reverse r[i..j] when that shortens the path
        improved = False
        for i in range(1, n):
            j = np.arange(i + 1, n + 1)
            after = np.append(r[j[:-1] + 1], -1)  # r[j+1], or none at the end
            has = after >= 0
            new = D[r[i - 1], r[j]] + np.where(has, D[r[i], after], 0.0)
            old = D[r[i - 1], r[i]] + np.where(has, D[r[j], after], 0.0)
            gain = old - new
            k = int(np.argmax(gain))
            if gain[k] > 1e-12:
                r[i:j[k] + 1] = r[i:j[k] + 1][::-1].copy()
                improved = True
        if not improved:
            break
    return np.array(order)[r[1:] - 1]


def serpentine(n_per_axis: tuple[int, ...]) -> np.ndarray:
    """Boustrophedon (snake) order of the knots of a C-ordered grid: consecutive knots are
    grid neighbours. -> flat knot indices."""
    def snake(shape: tuple[int, ...]) -> list[tuple[int, ...]]:
        if len(shape) == 1:
            return [(i,) for i in range(shape[0])]
        sub = snake(shape[1:])
        out = []
        for i in range(shape[0]):
            out += [(i, *t) for t in (sub if i % 2 == 0 else sub[::-1])]
        return out

    return np.array([np.ravel_multi_index(t, n_per_axis) for t in snake(tuple(n_per_axis))])


def serpentine_samples(samples: list[Sample], shapes: dict[str, tuple]) -> list[np.ndarray]:
    """The samples' joint vectors in the plain order: the nu-grid then the theta-grid, each
    in boustrophedon order of its knot indices (``shapes``: grid shape per role), then the
    other samples (validation) as given."""
    out = []
    for role in ("nu", "theta"):
        group = {s.knot: s for s in samples if s.role == role}
        if not group:
            continue
        shape = shapes.get(role)
        order = serpentine(shape) if shape else np.array(sorted(group))
        out += [group[k].q for k in order if k in group]
    out += [s.q for s in samples if s.role not in ("nu", "theta")]  # e.g. validation
    return out


def travel(Q: np.ndarray) -> float:
    """Joint travel sum of |dq| (rad) along a command sequence (n, 6)."""
    return float(np.abs(np.diff(Q, axis=0)).sum())


# ------------------------------------------------------------------ detours
# RRTConnect's budget per attempt, in work, not seconds: about 7 s here (the station's
# detours take at most 700 iterations)
DETOUR_ITERATIONS = 2_000
DETOUR_CAP_S = 120.0  # s: a last-resort cap on one attempt's time


class _Budget:
    """OMPL's termination condition for a detour: ``n`` evaluations (one per iteration of
    the planner), so that whether a detour is found does not depend on how fast or how
    loaded the machine is; ``cap_s`` of wall-clock time stops a runaway attempt, and says
    so (``timed_out``)."""

    def __init__(self, n: int, cap_s: float) -> None:
        self.left, self.cap_s, self.timed_out = n, cap_s, False
        self.end = time.monotonic() + cap_s

    def __call__(self) -> bool:
        self.left -= 1
        if self.left < 0:
            return True
        if time.monotonic() > self.end:
            self.timed_out = True
            return True
        return False


def plan_detour(model: CollisionModel, qa: np.ndarray, qb: np.ndarray, seed: int,
                extra: float = 0.004) -> list[np.ndarray]:
    """Joint-space waypoints qa, ..., qb (RRTConnect + simplification) whose straight pieces
    are certified free; raises PlanningFailed. ``extra`` (m) is added to the clearance
    OMPL must keep, so that the continuous certification afterwards succeeds."""
    return certified_detour(model, qa, qb, seed, extra)[0]


def certified_detour(model: CollisionModel, qa: np.ndarray, qb: np.ndarray, seed: int,
                     extra: float = 0.004) -> tuple[list[np.ndarray], list[SegmentCheck]]:
    """:func:`plan_detour`'s waypoints and the certification of each straight piece as it
    is travelled (qa towards qb)."""
    from ompl import base as ob
    from ompl import geometric as og
    from ompl import util as ou

    robot = model.robot
    ou.setLogLevel(ou.LogLevel.LOG_NONE)
    ends = float(model.surplus(np.array([qa, qb])).min())
    if ends < 0:
        raise PlanningFailed("a detour must start and end at free configurations")
    # OMPL gives every generator it creates (the sampler, the simplifier's, the nearest-
    # neighbour structure's) a seed drawn from one process-wide sequence; re-seeding that
    # sequence here, before any of this detour's objects exist, makes the detour a function
    # of ``seed`` alone, whatever was planned before in this process (a study's worker).
    ou.RNG.setSeed(int(seed) + 1)
    pads = [min(p, ends / 2) for p in (extra, 2 * extra, 4 * extra)]
    for pad in dict.fromkeys(pads):  # each distinct pad once (near a tight end all are one)
        space = ob.RealVectorStateSpace(6)
        bounds = ob.RealVectorBounds(6)
        for j in range(6):
            bounds.setLow(j, float(robot.lower[j]))
            bounds.setHigh(j, float(robot.upper[j]))
        space.setBounds(bounds)
        ss = og.SimpleSetup(space)

        def valid(state, pad=pad) -> bool:  # noqa: ANN001
            q = np.array([state[j] for j in range(6)])
            return bool(model.is_free(q[None], pad)[0])

        ss.setStateValidityChecker(valid)
        si = ss.getSpaceInformation()
        si.setStateValidityCheckingResolution(0.002)
        start, goal = space.allocState(), space.allocState()
        start[0:6] = [float(x) for x in qa]
        goal[0:6] = [float(x) for x in qb]
        ss.setStartAndGoalStates(start, goal)
        ss.setPlanner(og.RRTConnect(si))
        budget = _Budget(DETOUR_ITERATIONS, DETOUR_CAP_S)
        solved = ss.solve(ob.PlannerTerminationCondition(budget))
        if budget.timed_out:  # the one way a detour could depend on the machine: said
            raise SafelearnError(f"a detour took more than {budget.cap_s:.0f} s "
                                 f"(its budget is {DETOUR_ITERATIONS} iterations): the "
                                 "machine is too loaded to plan reproducibly")
        if not solved or not ss.haveExactSolutionPath():
            continue
        ss.simplifySolution()  # no time limit: the same result however fast the machine
        path = og.PathGeometric(ss.getSolutionPath())
        pts = [np.array(list(s[0:6])) for s in path.getStates()]
        pts[0], pts[-1] = np.array(qa, float), np.array(qb, float)
        pts, checks = _shortcut(model, pts)
        if all(c.free for c in checks):
            return pts, checks
    raise PlanningFailed(f"no certified detour found between {np.round(qa, 3).tolist()} and "
                         f"{np.round(qb, 3).tolist()}")


def _shortcut(model: CollisionModel, pts: list[np.ndarray],
              ) -> tuple[list[np.ndarray], list[SegmentCheck]]:
    """The detour's waypoints with every one the arm can skip left out: from each kept
    waypoint, straight to the furthest later one whose straight motion is certified free
    (OMPL's simplification smooths its path with splines, which adds waypoints, and
    checks states at its own resolution; every via point is a movement of the plan), and
    the certification of each piece kept, as travelled; it stops at the first piece that
    is not free (the detour is then not certified)."""
    out, checks, i = [pts[0]], [], 0
    while i < len(pts) - 1:
        for j in range(len(pts) - 1, i, -1):
            check = model.validate_segment(pts[i], pts[j])
            if check.free or j == i + 1:
                break
        out.append(pts[j])
        checks.append(check)
        if not check.free:
            break
        i = j
    return out, checks


# ------------------------------------------------------------------ the plan
@dataclass(frozen=True, eq=False)
class PlanSegment:
    """One straight motion between commands ``start`` and ``end`` (indices into the plan's
    commands), its certification and whether it belongs to a detour."""

    start: int
    end: int
    detour: bool
    check: SegmentCheck


@dataclass(eq=False)
class TraversalPlan:
    """An ordered, certified command sequence for a campaign.

    ``commands`` (k, 6) rad: every joint vector sent to the arm, home first and
    last; ``sample_of`` (k,) int: index into ``samples`` of the learning sample a
    command observes, -1 for via points; ``segments``: the certification of
    each consecutive pair.
    """

    robot_name: str
    robot_digest: str
    scene_name: str
    scene_digest: str
    seed: int
    samples: list[Sample]
    commands: np.ndarray
    sample_of: np.ndarray
    segments: list[PlanSegment]
    summary: PlanSummary
    envelope: Envelope
    meta: PlanMeta = field(default_factory=PlanMeta)

    def digest(self) -> str:
        """SHA-256 over the commands, the samples, the envelope, the metadata and the robot
        and scene digests."""
        h = hashlib.sha256()
        h.update(f"{self.robot_digest}:{self.scene_digest}:".encode())
        e = self.envelope
        h.update(f"{e.position_m:.12g}:{e.orientation_rad:.12g}:{e.source}:".encode())
        h.update(np.ascontiguousarray(self.commands, dtype="<f8").tobytes())
        h.update(np.ascontiguousarray(self.sample_of, dtype="<i8").tobytes())
        for s in self.samples:
            h.update(f"{s.role}:{s.knot}:".encode())
            h.update(np.asarray(s.q, dtype="<f8").tobytes())
        h.update(self.meta.digest_text().encode())
        return h.hexdigest()

    def to_json(self) -> dict:
        return {
            "format": FORMAT, "version": VERSION,
            "robot": {"name": self.robot_name, "digest": self.robot_digest},
            "scene": {"name": self.scene_name, "digest": self.scene_digest},
            "seed": self.seed, "meta": self.meta.to_json(), "summary": self.summary.to_json(),
            "envelope": self.envelope.to_json(),
            "samples": [{"role": s.role, "knot": s.knot, "q": [float(x) for x in s.q]}
                        for s in self.samples],
            "commands": [[float(x) for x in q] for q in self.commands],
            "sample_of": [int(x) for x in self.sample_of],
            "segments": [{"start": g.start, "end": g.end, "detour": g.detour,
                          "free": g.check.free, "min_surplus_m": g.check.min_surplus,
                          "checks": g.check.checks, "max_step_rad": g.check.max_step}
                         for g in self.segments],
            "digest": self.digest(),
        }

    def save(self, path: str | Path) -> Path:
        return write_atomic(path, json.dumps(self.to_json(), indent=1) + "\n")


def _leg_piece(model: CollisionModel, leg: tuple,
               ) -> tuple[SegmentCheck, tuple[list, list] | None]:
    """The certification of the straight motion of ``leg`` (qa, qb, seed) and, where it is
    not free, a detour (:func:`_detour_piece`)."""
    check = model.validate_segment(leg[0], leg[1])
    return check, (None if check.free else _detour_piece(model, leg))


def _detour_piece(model: CollisionModel, leg: tuple) -> tuple[list, list] | None:
    """A detour for ``leg`` (qa, qb, seed) and the certification of each of its pieces as
    it is travelled, or None where no certified detour is found."""
    qa, qb, seed = leg
    try:
        return certified_detour(model, qa, qb, seed)
    except PlanningFailed:
        return None


def build_plan(model: CollisionModel, samples: list[Sample], home: np.ndarray, seed: int,
               scene_name: str, scene_digest: str, meta: PlanMeta | None = None,
               progress=None, grid_shapes: dict | None = None,  # noqa: ANN001
               pool=None) -> TraversalPlan:  # noqa: ANN001
    """Order the samples (nu-grid first, then theta-grid), certify every motion, detour
    where needed, from and back to ``home``. A sample no certified detour reaches is left
    out (listed in ``meta.unreached_samples``); the next one is tried from where the
    arm is. ``pool`` (a study's, bench/study.py) works out the motions and detours on its
    workers: the same plan."""
    t0 = time.perf_counter()
    robot = model.robot
    if not model.is_free(home[None])[0]:
        raise PlanningFailed("the home pose is not free with the margin")
    groups = [[i for i, s in enumerate(samples) if s.role not in ("theta", "validation")],
              [i for i, s in enumerate(samples) if s.role == "theta"],
              [i for i, s in enumerate(samples) if s.role == "validation"]]
    order, cur = [], home
    for g in groups:
        if not g:
            continue
        Q = np.array([samples[i].q for i in g])
        o = order_knots(model, cur, Q)
        order += [g[k] for k in o]
        cur = Q[o[-1]]
    targets = [home] + [samples[i].q for i in order] + [home]
    tags = [-1] + order + [-1]
    # Each straight motion from target k-1 to k, and a detour where it is not free, is a
    # function of its ends and seed alone: with a pool they are worked out up front on its
    # workers, then used below wherever the arm does start from target k-1.
    ahead: dict[int, tuple[SegmentCheck, tuple[list, list] | None]] = {}
    if pool is not None:
        legs = [(targets[k - 1], targets[k], seed + k) for k in range(1, len(targets))]
        ahead = dict(enumerate(pool.map(_leg_piece, model, legs), start=1))
    commands, sample_of, segments = [targets[0]], [-1], []
    detours, unreached = 0, []
    # (target index, postponed): a sample no detour reaches from where the arm is goes
    # last, before home, and is tried again from there; only then by way of home
    work = [(k, False) for k in range(1, len(targets))]
    while work:
        k, late = work.pop(0)
        qa, qb = commands[-1], targets[k]
        # worked out up front, where the arm does start from target k-1
        known = ahead.get(k) if not late and np.array_equal(qa, targets[k - 1]) else None
        check = known[0] if known else model.validate_segment(qa, qb)
        if check.free:
            commands.append(qb)
            sample_of.append(tags[k])
            segments.append(PlanSegment(len(commands) - 2, len(commands) - 1, False, check))
        else:
            route = known[1] if known else _detour_piece(
                model, (qa, qb, seed + k + (LATE_SEED if late else 0)))
            if route is None and tags[k] >= 0 and not late and len(work) > 1:
                work.insert(len(work) - 1, (k, True))
                continue
            if route is not None:
                pts, checks = route
            else:
                pts = _via_home(model, commands, qb, home, seed + k)
                checks = [] if pts is None else [  # every piece certified as travelled
                    model.validate_segment(a, b)
                    for a, b in zip(pts[:-1], pts[1:], strict=True)]
            if pts is None or not all(c.free for c in checks):
                if tags[k] < 0:  # home: the plan must end there
                    raise PlanningFailed(f"no certified path back home from "
                                         f"{np.round(qa, 3).tolist()}")
                unreached.append(tags[k])  # this sample is left out; the next one is tried
                continue
            detours += 1
            for j, (p, c) in enumerate(zip(pts[1:], checks, strict=True), start=1):
                commands.append(p)
                sample_of.append(tags[k] if j == len(pts) - 1 else -1)
                segments.append(PlanSegment(len(commands) - 2, len(commands) - 1, True, c))
        if progress is not None and not late:
            progress(k, len(targets) - 1)
    commands = np.array(commands)
    meta = replace(meta or PlanMeta(), unreached_samples=tuple(int(k) for k in unreached))
    summary = PlanSummary(
        detours=detours, via_points=int(np.sum(np.array(sample_of) < 0)) - 2,
        min_clearance_m=float(min(g.check.min_clearance for g in segments)),
        min_surplus_m=float(min(g.check.min_surplus for g in segments)),
        margin_m=model.scene.margin,
        risk_margins_m={z.name: z.margin for z in model.scene.risk_zones},
        joint_travel_rad=travel(commands),
        joint_travel_serpentine_rad=travel(np.vstack([home, *serpentine_samples(
            samples, grid_shapes or {}), home])),
        commands=len(commands), planning_s=time.perf_counter() - t0,
        max_step_rad=float(max(g.check.max_step for g in segments)))
    return TraversalPlan(robot_name=robot.name, robot_digest=robot.digest(),
                         scene_name=scene_name, scene_digest=scene_digest, seed=seed,
                         samples=list(samples), commands=commands,
                         sample_of=np.array(sample_of), segments=segments, summary=summary,
                         envelope=Envelope.from_prior(robot, model.scene.prior), meta=meta)


def _via_home(model: CollisionModel, commands: list[np.ndarray], qb: np.ndarray,
              home: np.ndarray, seed: int) -> list[np.ndarray] | None:
    """A certified path from the last command to qb by way of home, or None: what a target
    costs when no detour from where the arm is reaches it in time. Where no detour leads
    home either, the arm first retraces its own commands to one from which home is
    reached: at worst all the way, since the plan starts at home (build_plan certifies
    every piece again in the direction it is travelled). -> [last command, ..., qb]"""
    def leg(a: np.ndarray, b: np.ndarray, k: int, detour: bool = True,
            ) -> list[np.ndarray] | None:
        if np.allclose(a, b):
            return [a]
        if model.validate_segment(a, b).free:
            return [a, b]
        if not detour:
            return None
        try:
            return plan_detour(model, a, b, seed + k)
        except PlanningFailed:
            return None

    fwd = [home] if np.allclose(home, qb) else leg(home, qb, 0)
    if fwd is None:
        return None
    back = None
    for r in range(1, len(commands) + 1):  # commands[-r] to home; commands[0] is home
        back = leg(commands[-r], home, r, detour=r <= RETRACE)
        if back is not None:
            back = [np.array(c) for c in commands[-1:-r:-1]] + back
            break
    if back is None:
        return None
    return back + fwd[1:]


LATE_SEED = 1_000_003  # the seed of a postponed sample's detour: its own stream
RETRACE = 3  # retraced commands from which a detour home is tried (beyond: straight only)


def load_plan(path: str | Path) -> TraversalPlan:
    """Read and validate a plan JSON; the digest must match its contents."""
    path = Path(path)
    data = load_json_object(path)
    f = Fields(data, path)
    if f.string("format") != FORMAT:
        raise InputError(path, "format", f"not a {FORMAT} file")
    if f.number("version") != VERSION:
        raise InputError(path, "version", f"a {FORMAT} file of version {data.get('version')}, "
                         f"not {VERSION} (version 1 left its metadata outside the digest): "
                         "plan it again")
    rf, sf = f.sub("robot"), f.sub("scene")
    raw_samples = data.get("samples")
    if not isinstance(raw_samples, list) or not raw_samples:
        raise f.error("samples", "must be a non-empty list")
    samples = []
    for i, s in enumerate(raw_samples):
        sf_i = Fields(s if isinstance(s, dict) else {}, path, f"samples[{i}].")
        role = sf_i.string("role")
        if role not in ROLES:
            raise sf_i.error("role", f"unknown role {role!r}")
        knot = sf_i.number("knot", low=-1, high=1e7)
        samples.append(Sample(role, int(knot), sf_i.vector("q", 6, low=-20, high=20)))
    raw_cmd = data.get("commands")
    if not isinstance(raw_cmd, list) or len(raw_cmd) < 2:
        raise f.error("commands", "must be a list of at least 2 joint vectors")
    commands = np.array([as_vector(c, 6, path, f"commands[{i}]", low=-20, high=20)
                         for i, c in enumerate(raw_cmd)])
    so = data.get("sample_of")
    if not isinstance(so, list) or len(so) != len(commands) or not all(
            isinstance(x, int) and -1 <= x < len(samples) for x in so):
        raise f.error("sample_of", "must list, per command, a sample index or -1")
    segs = []
    raw_segs = data.get("segments")
    if not isinstance(raw_segs, list):
        raise f.error("segments", "must be a list of certified segments")
    meta = PlanMeta.from_json(data.get("meta"), path)
    summary = PlanSummary.from_json(f.sub("summary"))
    for i, g in enumerate(raw_segs):
        gf = Fields(g if isinstance(g, dict) else {}, path, f"segments[{i}].")
        check = SegmentCheck(bool(gf.data.get("free")), gf.number("min_surplus_m"),
                             int(gf.number("checks", low=0)), 1.0,
                             gf.number("max_step_rad", low=0))
        segs.append(PlanSegment(int(gf.number("start", low=0)), int(gf.number("end", low=0)),
                                bool(gf.data.get("detour")), check))
    plan = TraversalPlan(robot_name=rf.string("name"), robot_digest=rf.string("digest"),
                         scene_name=sf.string("name"), scene_digest=sf.string("digest"),
                         seed=int(f.number("seed")), samples=samples, commands=commands,
                         sample_of=np.array(so), segments=segs,
                         summary=summary, envelope=Envelope.from_json(f.sub("envelope")),
                         meta=meta)
    if f.string("digest") != plan.digest():
        raise f.error("digest", "the plan's contents do not match its digest (altered or "
                      "damaged)")
    if len(segs) != len(commands) - 1 or any(
            g.start != k or g.end != k + 1 or not g.check.free for k, g in enumerate(segs)):
        raise f.error("segments", "every consecutive pair of commands needs a certified segment")
    return plan
