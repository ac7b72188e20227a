"""The paper's "standard" control: one Local PSOM over the 6-D joint grid.

Each knot of an n^6 grid over the workspace is one movement; its reference
vector is (tool position (3) m, rotation (9)). IK is the best match on the
position and the orientation elements, weighted to millimetres
(ORIENTATION_WEIGHT_MM), from the best-matching knots.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from ..errors import FitError
from ..grid import full_grid, grid_nodes, nearest_knots
from ..ik import OK, UNREACHABLE, IKSolution
from ..psom import LocalPSOM
from ..records import Record, Sample, stack
from ..robot import Robot
from ..rotation import components
from ..search import best_match

TOL_FLOOR_MM = 1e-3
#: mm per unit of a rotation-matrix element in the direct best match. The paper does not
#: give its weighting; 1500 mm reproduces the balance of its Table 1 between position
#: and orientation error (with 500 the position error halves and the orientation error
#: grows by half).
ORIENTATION_WEIGHT_MM = 1500.0


@dataclass(eq=False)
class StandardLearner:
    """n knots per joint over the robot's workspace; ``k`` the PSOM sub-grid size."""

    robot: Robot
    n: int = 3
    k: int = 4
    orientation: str = "paper5"
    spacing: str = "equidistant"

    @property
    def nodes(self) -> tuple[np.ndarray, ...]:
        r = self.robot
        return tuple(grid_nodes(r.ws_lower[j], r.ws_upper[j], self.n, self.spacing)
                     for j in range(6))

    def samples(self) -> list[Sample]:
        return [Sample("direct", i, q) for i, q in enumerate(full_grid(self.nodes))]

    def fit(self, records: list[Record]) -> StandardIK:
        rec = sorted((r for r in records if r.role == "direct"), key=lambda r: r.knot)
        total = self.n**6
        knots = np.array([r.knot for r in rec])
        if len(rec) != total or len(np.unique(knots)) != total:
            raise FitError(f"the direct learner needs all {total} knots of its grid exactly once, "
                           f"got {len(np.unique(knots))}")
        _, X, R = stack(rec)
        values = np.concatenate([X, R.reshape(-1, 9)], axis=1)
        psom = LocalPSOM(self.nodes, values.reshape((self.n,) * 6 + (12,)), k=self.k)
        ik = StandardIK(robot=self.robot, psom=psom, orientation=self.orientation)
        ik.tolerance_mm = max(TOL_FLOOR_MM, ik.error_scale_mm())
        return ik


@dataclass(eq=False)
class StandardIK:
    """Learned direct IK; ``tolerance_mm`` on the weighted residual (mm-equivalent), set at
    fit time to the PSOM's estimated interpolation error (a query whose residual exceeds it
    is ``unreachable``)."""

    method: ClassVar[str] = "standard"
    robot: Robot
    psom: LocalPSOM
    orientation: str = "paper5"
    tolerance_mm: float | None = None

    def error_scale_mm(self, n: int = 300) -> float:
        """Estimated interpolation error of the PSOM in the weighted search components
        (mm-equivalent): 95th percentile of the difference to the same grid with k - 1
        knots per axis at fixed pseudo-random points (no movements). With k = 2 (no coarser
        grid) half the largest change between neighbouring knots."""
        if min(self.psom.k, min(self.psom.shape)) <= 2:
            v = self.psom.values[..., self.components] * self.weights
            steps = [np.linalg.norm(np.diff(v, axis=a), axis=-1).max() for a in range(6)]
            return 0.5 * float(max(steps))
        return self.psom.interpolation_error(self.components, n, self.weights)

    @property
    def components(self) -> np.ndarray:
        return np.concatenate([np.arange(3), 3 + components(self.orientation)])

    @property
    def weights(self) -> np.ndarray:
        n_ori = len(components(self.orientation))
        return np.concatenate([np.full(3, 1e3), np.full(n_ori, ORIENTATION_WEIGHT_MM)])

    def solve(self, T: np.ndarray) -> IKSolution:
        """IK of target poses T (n, 4, 4) -> :class:`IKSolution` (residuals in mm-equivalent)."""
        T = np.asarray(T, dtype=float).reshape(-1, 4, 4)
        comps, w = self.components, self.weights
        target = np.concatenate([T[:, :3, 3], T[:, :3, :3].reshape(-1, 9)], axis=1)[:, comps]
        knot_values = self.psom.values.reshape(-1, 12)[:, comps]
        seeds = nearest_knots(knot_values * w, target * w, self.psom.knots(), 3)
        accept = TOL_FLOOR_MM / np.sqrt(len(comps))
        res = best_match(self.psom, target, comps, w, seeds, self.psom.lower, self.psom.upper,
                         accept)
        resid = (res.value[:, comps] - target) * w
        pos = np.linalg.norm(resid[:, :3], axis=1)
        ori = np.linalg.norm(resid[:, 3:], axis=1) / ORIENTATION_WEIGHT_MM
        tol = self.tolerance_mm if self.tolerance_mm is not None else np.inf
        ok = np.linalg.norm(resid, axis=1) <= tol
        branch = np.zeros((len(T), 2), dtype=int)
        return IKSolution(q=res.s, status=np.where(ok, OK, UNREACHABLE), residual_mm=pos,
                          residual_ori=ori, branch=branch)
