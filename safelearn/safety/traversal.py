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
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InputError
from ..fileio import Fields, as_vector, load_json_object, write_atomic
from ..records import ROLES, Sample
from .collision import CollisionModel, SegmentCheck
from .detours import PlanningFailed, certified_detour, leg_seed, plan_detour
from .monitor import Envelope
from .plan_meta import PlanMeta
from .plan_summary import PlanSummary

FORMAT = "safelearn-plan"
VERSION = 2  # 2: the metadata inside the digest (a version-1 plan is planned again)


def _section(f: Fields, key: str) -> Fields:
    """The required mapping ``key`` of ``f`` (missing: the InputError of Fields.sub)."""
    sub = f.sub(key)
    assert sub is not None  # required: Fields.sub raises when it is missing
    return sub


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
        if e.wrist_m is not None:  # (a plan made before the wrist was watched has none)
            h.update(f"wrist:{e.wrist_m:.12g}:".encode())
        if e.band is not None:  # a plan made with a probe's belief: its band
            h.update(e.band.digest_text().encode())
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
               progress: Callable[..., object] | None = None,
               grid_shapes: dict | None = None, pool: Any = None) -> TraversalPlan:
    """Order the samples (nu-grid first, then theta-grid), certify every motion, detour
    where needed, from and back to ``home``. A sample no certified detour reaches is left
    out (listed in ``meta.unreached_samples``); the next one is tried from where the
    arm is. ``progress``: ``f(done, total)`` of the motions. ``pool`` (a study's,
    bench/study.py: its ``map(fn, shared, items)``) works out the motions and detours on
    its workers: the same plan."""
    t0 = time.perf_counter()
    robot = model.robot
    if not model.is_free(home[None])[0]:
        raise PlanningFailed("the home pose is not free with the margin")
    order = _visiting_order(model, samples, home)
    targets = [home] + [samples[i].q for i in order] + [home]
    tags = [-1] + order + [-1]
    # Each straight motion from target k-1 to k, and a detour where it is not free, is a
    # function of its ends and seed alone: with a pool they are worked out up front on its
    # workers, then used below wherever the arm does start from target k-1.
    ahead: dict[int, tuple[SegmentCheck, tuple[list, list] | None]] = {}
    if pool is not None:
        legs = [(targets[k - 1], targets[k], leg_seed(targets[k - 1], targets[k], seed))
                for k in range(1, len(targets))]
        ahead = dict(enumerate(pool.map(_leg_piece, model, legs), start=1))
    commands, sample_of, segments, detours, unreached = _traverse(
        model, targets, tags, ahead, home, seed, progress)
    cmds = np.array(commands)
    meta = replace(meta or PlanMeta(), unreached_samples=tuple(int(k) for k in unreached))
    summary = PlanSummary(
        detours=detours, via_points=int(np.sum(np.array(sample_of) < 0)) - 2,
        min_clearance_m=float(min(g.check.min_clearance for g in segments)),
        min_surplus_m=float(min(g.check.min_surplus for g in segments)),
        margin_m=model.scene.margin,
        risk_margins_m={z.name: z.margin for z in model.scene.risk_zones},
        joint_travel_rad=travel(cmds),
        joint_travel_serpentine_rad=travel(np.vstack([home, *serpentine_samples(
            samples, grid_shapes or {}), home])),
        commands=len(cmds), planning_s=time.perf_counter() - t0,
        max_step_rad=float(max(g.check.max_step for g in segments)))
    return TraversalPlan(robot_name=robot.name, robot_digest=robot.digest(),
                         scene_name=scene_name, scene_digest=scene_digest, seed=seed,
                         samples=list(samples), commands=cmds,
                         sample_of=np.array(sample_of), segments=segments, summary=summary,
                         envelope=Envelope.from_prior(robot, model.scene.prior), meta=meta)


def _visiting_order(model: CollisionModel, samples: list[Sample], home: np.ndarray,
                    ) -> list[int]:
    """Indices into ``samples``: the nu-grid's (and every role but theta and validation)
    first, then the theta-grid's, then the validation poses, each group ordered by
    :func:`order_knots` from where the previous one ended (from ``home`` (6,) rad)."""
    groups = [[i for i, s in enumerate(samples) if s.role not in ("theta", "validation")],
              [i for i, s in enumerate(samples) if s.role == "theta"],
              [i for i, s in enumerate(samples) if s.role == "validation"]]
    order: list[int] = []
    cur = home
    for g in groups:
        if not g:
            continue
        Q = np.array([samples[i].q for i in g])
        o = order_knots(model, cur, Q)
        order += [g[k] for k in o]
        cur = Q[o[-1]]
    return order


def _traverse(model: CollisionModel, targets: list[np.ndarray], tags: list[int],
              ahead: dict[int, tuple[SegmentCheck, tuple[list, list] | None]],
              home: np.ndarray, seed: int, progress: Callable[..., object] | None,
              ) -> tuple[list[np.ndarray], list[int], list[PlanSegment], int, list[int]]:
    """The certified commands through ``targets`` (k, 6) rad, from the first (home):
    straight where free, else by a detour (``ahead``'s where it was worked out for the
    motion the arm does make), else by way of home; ``tags``: each target's sample index
    (-1: home). -> (commands, their sample index or -1, segments, detours, the samples
    left out)."""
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
                model, (qa, qb, leg_seed(qa, qb, seed + (LATE_SEED if late else 0))))
            if route is None and tags[k] >= 0 and not late and len(work) > 1:
                work.insert(len(work) - 1, (k, True))
                continue
            pts: list[np.ndarray] | None
            if route is not None:
                pts, checks = route
            else:
                pts = _via_home(model, commands, qb, home, seed)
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
    return commands, sample_of, segments, detours, unreached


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
            return plan_detour(model, a, b, leg_seed(a, b, seed + k))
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
    rf, sf = _section(f, "robot"), _section(f, "scene")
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
    summary = PlanSummary.from_json(_section(f, "summary"))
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
                         summary=summary, envelope=Envelope.from_json(_section(f, "envelope")),
                         meta=meta)
    if f.string("digest") != plan.digest():
        raise f.error("digest", "the plan's contents do not match its digest (altered or "
                      "damaged)")
    if len(segs) != len(commands) - 1 or any(
            g.start != k or g.end != k + 1 or not g.check.free for k, g in enumerate(segs)):
        raise f.error("segments", "every consecutive pair of commands needs a certified segment")
    return plan
