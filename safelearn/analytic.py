"""Closed-form IK of the spherical-wrist family in standard DH, vectorised.

The family: alpha1 = +-90 deg, alpha2 = 0, alpha3 = +-90 deg (joints 2 and 3 parallel,
a planar two-link arm on a turret) and a spherical wrist with alpha4, alpha5 = +-90 deg
(a4 = a5 = d5 = 0); any a1, a2, a3, d1, d2, d3, d4, a6, d6, alpha6, joint offsets and
tool. robots/puma560.yaml and robots/station_arm.yaml are both in it.

Position (wrist centre p, sigma_i = sin alpha_i): the point (0, 0, d4) of frame 3 is,
in frame 1, (x1, y1, z1) with z1 = d2 + d3 and (x1, y1) = a2 (c2, s2) +
rho (cos(t2 + t3 + beta), sin(...)), rho = |(a3, sigma3 d4)|, beta = atan2(-sigma3 d4, a3);
in the base p = Rz(t1) (a1 + x1, -sigma1 z1, d1 + sigma1 y1). So a1 + x1 = +-sqrt(px^2 +
py^2 - z1^2) gives t1 (two arm branches), the two-link law of cosines t3 (two elbow
branches) and t2. Wrist: W = R03^T R Rx(alpha6)^T = Rz(t4) Rx(alpha4) Rz(t5) Rx(alpha5)
Rz(t6) has W e_z = (sigma5 s5 c4, sigma5 s5 s4, -sigma4 sigma5 c5) and e_z^T W =
sigma4 (s5 c6, -s5 s6, -sigma5 c5): two wrist branches (the sign of s5).

:class:`ClosedForm` gives all branches (the start of the learned IK's solver, see
learners/solving.py); :func:`analytic_ik` the first branch inside a joint box (the
speed limit in ``safelearn bench compare``).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from .errors import SafelearnError
from .robot import Robot

#: the (arm, elbow) branches of the position and the wrist branches, in the order tried
POSITION_BRANCHES = tuple(itertools.product((1, -1), (1, -1)))
WRIST_BRANCHES = (1, -1)
_RIGHT = 1e-9  # rad: how far from +-90 / 0 deg an alpha may be


def _sign_of_right_angle(alpha: float) -> int | None:
    """+1 / -1 for alpha = +-90 deg, None otherwise."""
    if abs(np.cos(alpha)) > _RIGHT:
        return None
    return 1 if np.sin(alpha) > 0 else -1


@dataclass(frozen=True, eq=False)
class ClosedForm:
    """The closed-form IK of one robot of the family (build it with :meth:`of`)."""

    robot: Robot
    sigma: tuple[int, int, int, int]  # sin alpha_1, alpha_3, alpha_4, alpha_5

    @classmethod
    def of(cls, robot: Robot) -> ClosedForm | None:
        """The closed form of ``robot``, or None when its layout is not of the family."""
        s1, s3, s4, s5 = (_sign_of_right_angle(robot.alpha[i]) for i in (0, 2, 3, 4))
        parallel = abs(np.sin(robot.alpha[1])) < _RIGHT and np.cos(robot.alpha[1]) > 0
        wrist = max(abs(robot.a[3]), abs(robot.a[4]), abs(robot.d[4])) < 1e-12
        if s1 is None or s3 is None or s4 is None or s5 is None or not parallel or not wrist:
            return None
        return cls(robot=robot, sigma=(s1, s3, s4, s5))

    @property
    def flange_offset(self) -> np.ndarray:
        """Frame 5's origin (the wrist centre) to the tool point, in frame 6: (3,) m."""
        r = self.robot
        ca, sa = np.cos(r.alpha[5]), np.sin(r.alpha[5])
        # O6 - O5 = R05 Rz(t6) (a6, 0, d6) = R06 Rx(alpha6)^T (a6, 0, d6)
        return r.tool + np.array([r.a[5], sa * r.d[5], ca * r.d[5]])

    def position(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Joints 1-3 that put the wrist centre at p (n, 3) m, one per (arm, elbow) branch
        of POSITION_BRANCHES. -> theta (n, 4, 3) rad (unwrapped), reached (n, 4) bool."""
        r = self.robot
        s1, s3 = self.sigma[0], self.sigma[1]
        a1, a2, a3 = r.a[0], r.a[1], r.a[2]
        d1, d4 = r.d[0], r.d[3]
        z1 = r.d[1] + r.d[2]
        rho = np.hypot(a3, d4)
        beta = np.arctan2(-s3 * d4, a3)
        p = np.asarray(p, dtype=float).reshape(-1, 3)
        px, py, pz = p[:, 0, None], p[:, 1, None], p[:, 2, None]
        arm = np.array([b[0] for b in POSITION_BRANCHES], dtype=float)
        elbow = np.array([b[1] for b in POSITION_BRANCHES], dtype=float)
        h2 = px**2 + py**2 - z1**2
        rr = arm * np.sqrt(np.maximum(h2, 0.0))                       # a1 + x1
        t1 = np.arctan2(py, px) - np.arctan2(-s1 * z1, rr)
        x1, y1 = rr - a1, (pz - d1) / s1 + 0.0 * rr
        cos_g = (x1**2 + y1**2 - a2**2 - rho**2) / (2 * a2 * rho)
        gamma = elbow * np.arccos(np.clip(cos_g, -1.0, 1.0))          # t3 + beta
        t3 = gamma - beta
        t2 = np.arctan2(y1, x1) - np.arctan2(rho * np.sin(gamma), a2 + rho * np.cos(gamma))
        theta = np.stack([t1, t2, t3], axis=-1) - r.theta_offset[:3]
        reached = (h2 >= 0) & (np.abs(cos_g) <= 1.0)
        return theta, reached

    def wrist(self, R36: np.ndarray) -> np.ndarray:
        """Joints 4-6 that give frame 6 the orientation R36 (n, 3, 3) in frame 3, one per
        wrist branch of WRIST_BRANCHES. -> nu (n, 2, 3) rad (unwrapped)."""
        r = self.robot
        s4, s5 = self.sigma[2], self.sigma[3]
        ca, sa = np.cos(r.alpha[5]), np.sin(r.alpha[5])
        rx6_t = np.array([[1.0, 0.0, 0.0], [0.0, ca, sa], [0.0, -sa, ca]])
        W = np.asarray(R36, dtype=float).reshape(-1, 3, 3) @ rx6_t
        w = np.array(WRIST_BRANCHES, dtype=float)[None, :]
        s5v = w * np.hypot(W[:, 0, 2], W[:, 1, 2])[:, None]              # sin t5 per branch
        t5 = np.arctan2(s5v, -s4 * s5 * W[:, 2, 2][:, None])
        t4 = np.arctan2(s5 * w * W[:, 1, 2][:, None], s5 * w * W[:, 0, 2][:, None])
        t6 = np.arctan2(-s4 * w * W[:, 2, 1][:, None], s4 * w * W[:, 2, 0][:, None])
        return np.stack([t4, t5, t6], axis=-1) - r.theta_offset[3:]

    # ------------------------------------------------------------- one pose
    # The same closed form in plain floats (math, not numpy): for one pose a numpy call
    # costs more than its arithmetic, and the single-pose IK (learners/single.py) is
    # timed in microseconds. tests/test_analytic.py checks it against the batch form.
    @cached_property
    def _constants(self) -> tuple[float, ...]:
        r = self.robot
        a3, d4 = float(r.a[2]), float(r.d[3])
        rho = math.hypot(a3, d4)
        return (float(r.a[0]), float(r.a[1]), float(r.d[0]), float(r.d[1] + r.d[2]), rho,
                math.atan2(-self.sigma[1] * d4, a3), *map(float, r.theta_offset),
                math.cos(float(r.alpha[5])), math.sin(float(r.alpha[5])))

    def position_one(self, px: float, py: float, pz: float) -> list[tuple[float, float, float]]:
        """:meth:`position` of one wrist centre (m), as floats: the four branches' theta
        (rad, unwrapped), in the order of POSITION_BRANCHES."""
        a1, a2, d1, z1, rho, beta, o1, o2, o3 = self._constants[:9]
        s1 = self.sigma[0]
        h = math.sqrt(max(px * px + py * py - z1 * z1, 0.0))
        az = math.atan2(py, px)
        y1 = (pz - d1) / s1
        out = []
        for arm, elbow in POSITION_BRANCHES:
            rr = arm * h
            t1 = az - math.atan2(-s1 * z1, rr)
            x1 = rr - a1
            cos_g = (x1 * x1 + y1 * y1 - a2 * a2 - rho * rho) / (2 * a2 * rho)
            gamma = elbow * math.acos(min(max(cos_g, -1.0), 1.0))
            t2 = math.atan2(y1, x1) - math.atan2(rho * math.sin(gamma),
                                                 a2 + rho * math.cos(gamma))
            out.append((t1 - o1, t2 - o2, gamma - beta - o3))
        return out

    def wrist_one(self, R36: list[list[float]]) -> list[tuple[float, float, float]]:
        """:meth:`wrist` of one orientation R36 (3 x 3 nested lists): the two branches'
        nu (rad, unwrapped), in the order of WRIST_BRANCHES."""
        s4, s5 = self.sigma[2], self.sigma[3]
        o4, o5, o6, ca, sa = self._constants[9:]
        # W = R36 Rx(alpha6)^T: only its third column and row are needed
        w02 = R36[0][1] * -sa + R36[0][2] * ca
        w12 = R36[1][1] * -sa + R36[1][2] * ca
        w22 = R36[2][1] * -sa + R36[2][2] * ca
        w20 = R36[2][0]
        w21 = R36[2][1] * ca + R36[2][2] * sa
        hyp = math.hypot(w02, w12)
        out = []
        for w in WRIST_BRANCHES:
            t5 = math.atan2(w * hyp, -s4 * s5 * w22)
            t4 = math.atan2(s5 * w * w12, s5 * w * w02)
            t6 = math.atan2(-s4 * w * w21, s4 * w * w20)
            out.append((t4 - o4, t5 - o5, t6 - o6))
        return out

    def r03(self, theta: np.ndarray) -> np.ndarray:
        """Orientation of frame 3 (n, 3, 3) at joints 1-3 ``theta`` (n, 3) rad."""
        theta = np.asarray(theta, dtype=float).reshape(-1, 3)
        q = np.zeros((len(theta), 6))
        q[:, :3] = theta
        return self.robot.frames(q)[:, 3, :3, :3]

    def solve(self, T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Every branch for the tool poses T (n, 4, 4) m: q (n, 8, 6) rad (unwrapped), in the
        order (arm, elbow) x wrist of POSITION_BRANCHES x WRIST_BRANCHES; reached (n, 8)."""
        T = np.asarray(T, dtype=float).reshape(-1, 4, 4)
        n = len(T)
        R = T[:, :3, :3]
        theta, reached = self.position(T[:, :3, 3] - R @ self.flange_offset)
        R03 = self.r03(theta.reshape(-1, 3)).reshape(n, 4, 3, 3)
        R36 = np.swapaxes(R03, -1, -2) @ R[:, None]
        nu = self.wrist(R36.reshape(-1, 3, 3)).reshape(n, 4, 2, 3)
        q = np.concatenate([np.broadcast_to(theta[:, :, None, :], (n, 4, 2, 3)), nu], axis=-1)
        return q.reshape(n, 8, 6), np.repeat(reached, 2, axis=1)


def wrap_into(q: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """q (..., k) rad moved by multiples of 2 pi towards the middle of [lower, upper] (k,)."""
    span = 2 * np.pi
    return q + span * np.round(((lower + upper) / 2 - q) / span)


def analytic_ik(robot: Robot, T: np.ndarray, lower: np.ndarray | None = None,
                upper: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """T (n, 4, 4) -> q (n, 6), ok (n,): the first branch (order of ClosedForm.solve) inside
    [lower, upper] (default: the learning workspace)."""
    closed = ClosedForm.of(robot)
    if closed is None:
        raise SafelearnError(f"the analytic IK is for arms with alpha = (+-90, 0, +-90, +-90, "
                             f"+-90, any) deg and a spherical wrist; {robot.name!r} is not one")
    lower = robot.ws_lower if lower is None else lower
    upper = robot.ws_upper if upper is None else upper
    q, reached = closed.solve(T)
    q = wrap_into(q, lower, upper)
    inside = np.all((q >= lower - 1e-9) & (q <= upper + 1e-9), axis=2) & reached
    first = np.argmax(inside, axis=1)
    found = inside.any(axis=1)
    best = np.where(found[:, None], q[np.arange(len(q)), first], np.nan)
    return best, found
