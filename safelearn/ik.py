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

    @property
    def joints(self) -> np.ndarray:
        """``q`` (n, 6) rad with NaN rows where the pose was not solved (as the CLI's
        solution CSV writes them): for a script that must not use a best-found guess."""
        return np.where(self.ok[:, None], self.q, np.nan)

    def __len__(self) -> int:
        return len(self.q)

    def __getitem__(self, index: int | slice | np.ndarray) -> IKSolution:
        """The solutions of some poses (an int gives the one pose's, as a batch of 1)."""
        if isinstance(index, (int, np.integer)):
            index = np.array([int(index)])
        return IKSolution(self.q[index], self.status[index], self.residual_mm[index],
                          self.residual_ori[index], self.branch[index])


def as_poses(T: object) -> np.ndarray:
    """Target poses as an (n, 4, 4) array (m): a (4, 4) or (n, 4, 4) array, or one or a list
    of pose objects with a ``homogeneous`` (4, 4) matrix (pinocchio's SE3, spatialmath's
    SE3 has ``A``) taken as a batch."""
    def matrix(x: object) -> np.ndarray:
        for name in ("homogeneous", "A"):
            if hasattr(x, name) and not isinstance(x, np.ndarray):
                return np.asarray(getattr(x, name), dtype=float)
        return np.asarray(x, dtype=float)

    if isinstance(T, (list, tuple)):
        return np.array([matrix(x) for x in T], dtype=float).reshape(-1, 4, 4)
    return matrix(T).reshape(-1, 4, 4)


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
