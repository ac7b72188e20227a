"""Safe choice of the learning poses (a :class:`SamplePlan`).

theta0 (the arm pose of the nu-grid) is the theta that keeps every nu knot free
with the largest clearance; each theta knot gets, among the nu knots, the wrist
pose nu' that keeps it freest (Omega(theta0, nu') is then already observed, and
by section 2.2 of the paper Omega0 does not depend on nu'). A knot that no wrist
pose makes free by at least KNOT_SLACK beyond its margin is unsafe and never
visited (the slack leaves room for certified motions into and out of the knot).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..grid import full_grid
from ..records import Sample
from .collision import CollisionModel

KNOT_SLACK = 0.002  # m beyond the required clearance for a knot to count as safe


@dataclass(frozen=True, eq=False)
class SamplePlan:
    """theta0 (3,); theta knots (N, 3) with their wrist ``theta_wrist`` (N, 3) (NaN where
    unsafe), ``theta_safe`` (N,), ``theta_surplus`` (N,) m; nu knots (M, 3) at theta0 with
    ``nu_safe`` (M,) and ``nu_surplus`` (M,) m."""

    theta0: np.ndarray
    theta_knots: np.ndarray
    theta_wrist: np.ndarray
    theta_safe: np.ndarray
    theta_surplus: np.ndarray
    nu_knots: np.ndarray
    nu_safe: np.ndarray
    nu_surplus: np.ndarray
    wrist_changes: int

    def samples(self) -> list[Sample]:
        """The safe learning movements: the nu-grid at theta0, then the theta-grid."""
        out = [Sample("nu", int(j), np.concatenate([self.theta0, nu]))
               for j, nu in enumerate(self.nu_knots) if self.nu_safe[j]]
        out += [Sample("theta", int(i), np.concatenate([th, self.theta_wrist[i]]))
                for i, th in enumerate(self.theta_knots) if self.theta_safe[i]]
        return out

    def summary(self) -> dict:
        return {"knots_total": int(len(self.theta_knots) + len(self.nu_knots)),
                "knots_unsafe": int((~self.theta_safe).sum() + (~self.nu_safe).sum()),
                "theta_unsafe": int((~self.theta_safe).sum()),
                "nu_unsafe": int((~self.nu_safe).sum()),
                "wrist_changes": self.wrist_changes,
                "theta0_rad": [float(x) for x in self.theta0]}


def plan_samples(theta_nodes: tuple[np.ndarray, ...], nu_nodes: tuple[np.ndarray, ...],
                 model: CollisionModel) -> SamplePlan:
    """Choose theta0 and the per-knot wrist poses (see the module docstring).

    ``theta_nodes`` / ``nu_nodes``: the node positions (rad) of each axis of the
    theta- and nu-grids a learner asks for; ``model``: the collision model of the
    mission robot (its workspace centre is a candidate theta0).
    """
    robot = model.robot
    theta = full_grid(theta_nodes)
    nu = full_grid(nu_nodes)
    centre = (robot.ws_lower[:3] + robot.ws_upper[:3]) / 2
    rows = np.vstack([theta, centre[None]])
    Q = np.concatenate([np.repeat(rows, len(nu), axis=0), np.tile(nu, (len(rows), 1))], axis=1)
    S = model.surplus(Q).reshape(len(rows), len(nu))  # surplus of (theta row, nu knot)
    free = S >= KNOT_SLACK
    # theta0: most nu knots free, then the largest smallest surplus over them
    score = [(int(free[r].sum()), float(S[r][free[r]].min()) if free[r].any() else -np.inf)
             for r in range(len(rows))]
    r0 = max(range(len(rows)), key=lambda r: score[r])
    theta0, nu_safe, nu_surplus = rows[r0], free[r0], S[r0]
    S_theta = np.where(nu_safe[None, :], S[:len(theta)], -np.inf)
    best = S_theta.argmax(axis=1)
    surplus = S_theta[np.arange(len(theta)), best]
    safe = surplus >= KNOT_SLACK
    wrist = np.where(safe[:, None], nu[best], np.nan)
    default = int(np.argmin(np.abs(nu - (robot.ws_lower[3:] + robot.ws_upper[3:]) / 2)
                            .sum(axis=1)))
    changes = int(np.sum(safe & (best != default)))
    return SamplePlan(theta0=theta0, theta_knots=theta, theta_wrist=wrist, theta_safe=safe,
                      theta_surplus=surplus, nu_knots=nu, nu_safe=nu_safe,
                      nu_surplus=nu_surplus, wrist_changes=changes)
