"""How good an IK is on the simulated drifted arm (simulation only: the true drift is known).

Every query counts, ``ok`` or not: the error is that of the pose the arm really
reaches at the solution, against the pose asked for.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import numpy as np

from ..fileio import JsonResult
from ..ik import ErrorStats, IKSolver, pose_errors
from ..safety.collision import CollisionModel
from ..safety.scene import Scene
from .arm import SimulatedArm

NEAR_RISK_ZONE = 0.15  # m: poses this close to a risk zone are also evaluated apart


@dataclass(frozen=True)
class NearCheck(JsonResult):
    """The error on the evaluated poses near the risk zones (within NEAR_RISK_ZONE)."""

    poses: int
    pos_mean_mm: float
    ori_mean_rad: float
    pos_max_mm: float
    ori_max_rad: float


@dataclass(frozen=True)
class ErrorCheck(ErrorStats):
    """:class:`ErrorStats` of ``poses`` queries, of which ``unreachable`` were not solved,
    at ``queries_per_s``, with the 99th percentile of the position error ``pos_p99_mm``;
    ``near_risk_zones`` the same near the risk zones (when any)."""

    poses: int
    unreachable: int
    queries_per_s: float
    pos_p99_mm: float | None = field(default=None, metadata={"omit_none": True})
    near_risk_zones: NearCheck | None = field(default=None, metadata={"omit_none": True})

    def text(self) -> str:
        """One line: mean and worst case of both errors, and what was not solved."""
        p99 = "" if self.pos_p99_mm is None else f", 99th percentile {self.pos_p99_mm:.3g}"
        return (f"position error mean {self.pos_mean_mm:.3g} mm ({p99[2:] + ', ' if p99 else ''}"
                f"max {self.pos_max_mm:.3g}), "
                f"orientation error mean {self.ori_mean_rad:.3g} rad (max "
                f"{self.ori_max_rad:.3g}), {self.unreachable} of {self.poses} unreachable")


def evaluate(model: IKSolver, arm: SimulatedArm, q_test: np.ndarray) -> ErrorCheck:
    """Solve the true poses of commanded joints ``q_test`` (n, 6) and measure the error of
    the pose the arm really reaches at the solution (every query counts, ok or not).
    ``model``: anything with ``solve(T) -> IKSolution``."""
    T = arm.true_pose(q_test)
    t = time.perf_counter()
    sol = model.solve(T)
    dt = time.perf_counter() - t
    pos, ori = pose_errors(T, arm.true_pose(sol.q))
    stats = ErrorStats.of(pos, ori)
    return ErrorCheck(**stats.to_json(), poses=len(q_test), unreachable=int((~sol.ok).sum()),
                      queries_per_s=len(q_test) / dt, pos_p99_mm=float(np.percentile(pos, 99)))


def workspace_checks(models: list[IKSolver], arm: SimulatedArm, scene: Scene, n: int,
                     seed: int) -> list[ErrorCheck]:
    """Each of ``models``' IK error on ``n`` random collision-free workspace poses of the
    true arm, and on those of them near the risk zones (within NEAR_RISK_ZONE): the same
    poses for every model, drawn and sorted once."""
    robot = arm.robot
    cm = CollisionModel(robot, scene)
    rng = np.random.default_rng(seed + 1)
    keep = np.zeros((0, 6))
    while len(keep) < n:
        q = rng.uniform(robot.ws_lower, robot.ws_upper, (4 * n, 6))
        keep = np.vstack([keep, q[cm.clearance(q) > 0.0]])
    q = keep[:n]
    names = tuple(o for z in scene.risk_zones for o in z.obstacles)
    near = cm.near_obstacle(q, names) < NEAR_RISK_ZONE if names else np.zeros(len(q), bool)
    out = []
    for model in models:
        check = evaluate(model, arm, q)
        if near.any():
            e = evaluate(model, arm, q[near])
            check = replace(check, near_risk_zones=NearCheck(
                poses=int(near.sum()), pos_mean_mm=e.pos_mean_mm, ori_mean_rad=e.ori_mean_rad,
                pos_max_mm=e.pos_max_mm, ori_max_rad=e.ori_max_rad))
        out.append(check)
    return out
