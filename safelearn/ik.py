"""IK solutions and how their error is measured: geodesic angle and tool-point distance."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from .fileio import JsonResult
from .rotation import geodesic

#: status of a solved pose
OK, UNREACHABLE = "ok", "unreachable"


@dataclass(frozen=True, eq=False)
class IKSolution:
    """Joint solutions of n target poses.

    ``q`` (n, 6) rad (the best found, also where the status is not ok);
    ``status`` (n,) str: ``ok`` or ``unreachable`` (residual over tolerance);
    ``residual_mm`` (n,): distance between the target and the learned model's
    pose at ``q`` (wrist point for the decomposition, tool point for the direct
    learner); ``residual_ori`` (n,): norm of the orientation-element residual;
    ``branch`` (n, 2) int: sign of det dX*/dtheta and of sin(q5), the solution
    branch (paper, section 2.1).
    """

    q: np.ndarray
    status: np.ndarray
    residual_mm: np.ndarray
    residual_ori: np.ndarray
    branch: np.ndarray

    @property
    def ok(self) -> np.ndarray:
        return self.status == OK


class IKSolver(Protocol):
    """Anything that solves target tool poses T (n, 4, 4) m: ``solve(T) -> IKSolution``."""

    def solve(self, T: np.ndarray) -> IKSolution: ...


def pose_errors(T_target: np.ndarray, T_reached: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Position error (n,) mm and orientation error (n,) rad between pose batches."""
    pos = np.linalg.norm(T_target[:, :3, 3] - T_reached[:, :3, 3], axis=1) * 1e3
    return pos, geodesic(T_target[:, :3, :3], T_reached[:, :3, :3])


@dataclass(frozen=True)
class ErrorStats(JsonResult):
    """The paper's table columns over a set of queries, with the worst case beside each
    mean: position error (mm) and orientation error (rad)."""

    pos_mean_mm: float
    pos_std_mm: float
    ori_mean_rad: float
    ori_std_rad: float
    pos_max_mm: float
    ori_max_rad: float

    @classmethod
    def of(cls, pos_mm: np.ndarray, ori_rad: np.ndarray) -> ErrorStats:
        """From position errors (n,) mm and orientation errors (n,) rad."""
        return cls(pos_mean_mm=float(np.mean(pos_mm)), pos_std_mm=float(np.std(pos_mm)),
                   ori_mean_rad=float(np.mean(ori_rad)), ori_std_rad=float(np.std(ori_rad)),
                   pos_max_mm=float(np.max(pos_mm)), ori_max_rad=float(np.max(ori_rad)))
