"""Closed-form IK of the PUMA 560 (Fu, Gonzalez & Lee DH), vectorised: the speed limit.

For a1 = d1 = 0, alpha = (-90, 0, 90, -90, 90, 0) deg and a spherical wrist (the
layout of robots/puma560.yaml, any a2, a3, d2, d4, d6 and tool): the wrist centre
p = X - R (tool + d6 z) gives theta1 from px^2 + py^2 = r^2 + d2^2, theta3 from
|p|-type equation a3 c3 + d4 s3 = K, theta2 by a planar rotation, and
R36 = R03^T R gives the wrist (q5 from its (3,3) entry). All 8 branches are
computed; the first inside the given joint box is returned.
"""

from __future__ import annotations

import itertools

import numpy as np

from .errors import SafelearnError
from .robot import Robot


def _check_layout(robot: Robot) -> None:
    ok = (abs(robot.a[0]) < 1e-12 and abs(robot.d[0]) < 1e-12
          and np.allclose(np.degrees(robot.alpha), [-90, 0, 90, -90, 90, 0], atol=1e-9)
          and np.allclose(robot.theta_offset, 0) and abs(robot.a[5]) < 1e-12)
    if not ok:
        raise SafelearnError(f"the analytic IK is for the PUMA 560 layout; {robot.name!r} is not")


def analytic_ik(robot: Robot, T: np.ndarray, lower: np.ndarray | None = None,
                upper: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """T (n, 4, 4) -> q (n, 6), ok (n,): the first of the 8 branches inside [lower, upper]
    (default: the learning workspace)."""
    _check_layout(robot)
    lower = robot.ws_lower if lower is None else lower
    upper = robot.ws_upper if upper is None else upper
    T = np.asarray(T, float).reshape(-1, 4, 4)
    a2, a3, d2, d4, d6 = robot.a[1], robot.a[2], robot.d[1], robot.d[3], robot.d[5]
    R = T[:, :3, :3]
    p = T[:, :3, 3] - R @ (robot.tool + np.array([0, 0, d6]))
    px, py, pz = p.T
    n = len(T)
    best = np.full((n, 6), np.nan)
    found = np.zeros(n, dtype=bool)
    for arm, elbow, wrist in itertools.product((1, -1), (1, -1), (1, -1)):
        r = arm * np.sqrt(np.maximum(px**2 + py**2 - d2**2, 0.0))
        t1 = np.arctan2(py, px) - np.arctan2(d2, r)
        K = (r**2 + pz**2 - a2**2 - a3**2 - d4**2) / (2 * a2)
        rho = np.hypot(a3, d4)
        t3 = np.arctan2(d4, a3) + elbow * np.arccos(np.clip(K / rho, -1, 1))
        u = a2 + a3 * np.cos(t3) + d4 * np.sin(t3)
        w = a3 * np.sin(t3) - d4 * np.cos(t3)
        t2 = np.arctan2(-pz, r) - np.arctan2(w, u)
        q = np.zeros((n, 6))
        q[:, 0], q[:, 1], q[:, 2] = t1, t2, t3
        R03 = robot.frames(q)[:, 3, :3, :3]
        R36 = np.swapaxes(R03, 1, 2) @ R
        t5 = np.arctan2(wrist * np.hypot(R36[:, 0, 2], R36[:, 1, 2]), R36[:, 2, 2])
        s = wrist
        q[:, 3] = np.arctan2(s * R36[:, 1, 2], s * R36[:, 0, 2])
        q[:, 4] = t5
        q[:, 5] = np.arctan2(s * R36[:, 2, 1], -s * R36[:, 2, 0])
        # bring each joint into the box by multiples of 2 pi where possible
        span = 2 * np.pi
        q = q + span * np.round(((lower + upper) / 2 - q) / span)
        inside = np.all((q >= lower - 1e-9) & (q <= upper + 1e-9), axis=1) & (np.abs(K) <= rho)
        take = inside & ~found
        best[take] = q[take]
        found |= take
    return best, found
