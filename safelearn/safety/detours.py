"""Detours: where the straight joint motion between two commands is not free, OMPL's
RRTConnect in the 6-D joint space bounded by the hardware limits, simplified, cut to the
waypoints the arm cannot skip, each straight piece certified (CollisionModel.
validate_segment). A detour is a function of its ends and seed alone (joint angles in rad,
clearances in m).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..errors import SafelearnError
from .collision import CollisionModel, SegmentCheck


class PlanningFailed(SafelearnError):
    """No certified path was found between two commands."""


# RRTConnect's budget per attempt, in work, not seconds (the station's detours take at
# most 700 iterations): whether and which detour is found never depends on how fast or how
# loaded the machine is (there is no wall-clock limit: the work is bounded by this count)
DETOUR_ITERATIONS = 2_000


class _Budget:
    """OMPL's termination condition for a detour: ``n`` evaluations (one per iteration of
    the planner)."""

    def __init__(self, n: int) -> None:
        self.left = n

    def __call__(self) -> bool:
        self.left -= 1
        return self.left < 0


def plan_detour(model: CollisionModel, qa: np.ndarray, qb: np.ndarray, seed: int,
                extra: float = 0.004) -> list[np.ndarray]:
    """Joint-space waypoints qa, ..., qb (RRTConnect + simplification) whose straight pieces
    are certified free; raises PlanningFailed. ``extra`` (m) is added to the clearance
    OMPL must keep, so that the continuous certification afterwards succeeds."""
    return certified_detour(model, qa, qb, seed, extra)[0]


def leg_seed(qa: np.ndarray, qb: np.ndarray, seed: int) -> int:
    """The seed of the detour of the motion qa -> qb in a plan of ``seed``: a function of
    the motion's ends and the plan's seed alone (not of where the motion falls in the
    plan), so that a plan made again with one sample fewer asks for the same detours, and
    the model answers them from memory."""
    import hashlib

    h = hashlib.sha256(np.asarray(qa, float).tobytes() + np.asarray(qb, float).tobytes()
                       + str(int(seed)).encode()).digest()
    return int.from_bytes(h[:4], "little") % 2_000_000_000


def certified_detour(model: CollisionModel, qa: np.ndarray, qb: np.ndarray, seed: int,
                     extra: float = 0.004) -> tuple[list[np.ndarray], list[SegmentCheck]]:
    """:func:`plan_detour`'s waypoints and the certification of each straight piece as it
    is travelled (qa towards qb). Planned once per model: asked again (the same ends, seed
    and pad), the model's memory answers, the same detour or the same PlanningFailed."""
    qa, qb = np.asarray(qa, float), np.asarray(qb, float)
    key = (qa.tobytes(), qb.tobytes(), int(seed), float(extra))
    known = model.detours.get(key)
    if known is None:
        try:
            known = _planned_detour(model, qa, qb, seed, extra)
        except PlanningFailed as e:
            known = e
        model.detours[key] = known
    if isinstance(known, PlanningFailed):
        raise PlanningFailed(str(known))
    return list(known[0]), list(known[1])


def _planned_detour(model: CollisionModel, qa: np.ndarray, qb: np.ndarray, seed: int,
                    extra: float) -> tuple[list[np.ndarray], list[SegmentCheck]]:
    """:func:`certified_detour`, planned."""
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

        def valid(state: Any, pad: float = pad) -> bool:  # an OMPL state: q = state[0:6]
            return bool(model.is_free(np.array(state[0:6])[None], pad)[0])

        ss.setStateValidityChecker(valid)
        si = ss.getSpaceInformation()
        si.setStateValidityCheckingResolution(0.002)
        edges = _EdgeValidator(si, space, model, pad)  # kept alive while OMPL holds it
        si.setMotionValidator(edges)
        start, goal = space.allocState(), space.allocState()
        start[0:6] = [float(x) for x in qa]
        goal[0:6] = [float(x) for x in qb]
        ss.setStartAndGoalStates(start, goal)
        ss.setPlanner(og.RRTConnect(si))
        solved = ss.solve(ob.PlannerTerminationCondition(_Budget(DETOUR_ITERATIONS)))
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


def _edge_validator_base() -> type:
    from ompl import base as ob

    return ob.MotionValidator


class _EdgeValidator(_edge_validator_base()):  # type: ignore[misc]
    """OMPL's motion check of an edge, the states its DiscreteMotionValidator would check
    (s2 and the edge at 1/n, ..., (n-1)/n, n the space's valid segment count: the same
    answer, hence the same detour), in one batch instead of a call per state. (Certifying
    each edge by conservative advancement instead gave the same detours in the station
    at 1.8 times the time: the planner's edges are tried, not travelled; every piece the
    arm travels is certified continuously by the shortcut.)"""

    def __init__(self, si: Any, space: Any, model: CollisionModel, pad: float) -> None:
        super().__init__(si)
        self.space, self.model, self.pad = space, model, pad

    def checkMotion(self, s1: Any, s2: Any) -> bool:  # noqa: N802 (OMPL's name)
        a, b = np.array(s1[0:6]), np.array(s2[0:6])
        n = max(int(self.space.validSegmentCount(s1, s2)), 1)
        t = np.arange(1, n + 1)[:, None] / n
        return bool(self.model.is_free(a + t * (b - a), self.pad).all())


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
