"""The C++ IK solvers a user would pick instead, as peers for ``safelearn bench compare``.

roboticstoolbox-python's ``ETS.ik_LM`` (Levenberg-Marquardt in C++, from a random seed
with restarts, or from a seed near the answer) on a DH model built from the robot file,
and TRAC-IK (``pytracik``) on the robot's shipped URDF. Both are optional: ``pip install
-e '.[bench]'`` (``make bench`` does) installs them; without them the bench says which is
missing and goes on. Each peer solves one pose per call (that is their API), so its batch
rate and its single-pose latency are the same measurement. Every solution is checked by
:func:`dh_fk`, a DH product written out here, not the solver's own FK.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from ..robot import Robot

#: a peer's one-pose IK: (T (4, 4) m, seed (6,) rad or None) -> (q (6,) rad, solved)
OnePose = Callable[[np.ndarray, np.ndarray | None], tuple[np.ndarray, bool]]


def dh_fk(robot: Robot, q: np.ndarray) -> np.ndarray:
    """Tool poses (n, 4, 4) m at q (n, 6) rad: the product of Rz(q + offset) Tz(d) Tx(a)
    Rx(alpha), written out independently of Robot.fk, then the tool point."""
    q = np.asarray(q, dtype=float).reshape(-1, 6)
    T = np.tile(np.eye(4), (len(q), 1, 1))
    for i in range(6):
        th = q[:, i] + robot.theta_offset[i]
        ct, st = np.cos(th), np.sin(th)
        ca, sa = np.cos(robot.alpha[i]), np.sin(robot.alpha[i])
        A = np.zeros((len(q), 4, 4))
        A[:, 0, 0], A[:, 0, 1], A[:, 0, 2], A[:, 0, 3] = ct, -st * ca, st * sa, robot.a[i] * ct
        A[:, 1, 0], A[:, 1, 1], A[:, 1, 2], A[:, 1, 3] = st, ct * ca, -ct * sa, robot.a[i] * st
        A[:, 2, 1], A[:, 2, 2], A[:, 2, 3] = sa, ca, robot.d[i]
        A[:, 3, 3] = 1.0
        T = T @ A
    T[:, :3, 3] += T[:, :3, :3] @ robot.tool
    return T


@dataclass(frozen=True)
class Peer:
    """A peer solver: its ``name`` and its one-pose IK ``solve``."""

    name: str
    solve: OnePose


def rtb_ik_lm(robot: Robot, seed: str, tol: float = 1e-12) -> Peer | str:
    """roboticstoolbox-python's C++ ``ik_LM`` on the robot's DH model (hardware limits
    enforced); ``seed`` 'random' (its default: random starts, up to 100 restarts of 30
    iterations) or 'near' (the seed passed to solve). A str saying why when missing."""
    try:
        import roboticstoolbox as rtb
        from spatialmath import SE3
    except ImportError:
        return "roboticstoolbox-python is not installed (pip install -e '.[bench]')"
    links = [rtb.RevoluteDH(a=robot.a[i], d=robot.d[i], alpha=robot.alpha[i],
                            offset=robot.theta_offset[i], qlim=[robot.lower[i], robot.upper[i]])
             for i in range(6)]
    ets = rtb.DHRobot(links, tool=SE3.Trans(*robot.tool), name=robot.name).ets()

    def solve(T: np.ndarray, q0: np.ndarray | None) -> tuple[np.ndarray, bool]:
        sol = ets.ik_LM(T, q0=q0 if seed == "near" else None, ilimit=30, slimit=100, tol=tol)
        return np.asarray(sol.q, dtype=float), bool(sol.success)

    return Peer(f"rtb_ik_LM_{seed}", solve)


def trac_ik(robot: Robot, timeout_s: float = 0.005, eps: float = 1e-6) -> Peer | str:
    """TRAC-IK (pytracik, Speed mode, its default 5 ms time-out, a tolerance ``eps`` m
    that meets the 1e-3 mm of the bench) on the robot's shipped URDF, from the zero seed
    or the seed passed to solve. The URDF's last link may sit off the tool point by a fixed
    transform: it is measured once at the workspace's middle and applied to every target.
    A str saying why when missing."""
    try:
        import pytracik
    except ImportError:
        return "pytracik (TRAC-IK) is not installed (pip install -e '.[bench]')"
    path = robot.urdf_path
    if path is None or not path.exists():
        return f"robot {robot.name!r} has no shipped URDF for TRAC-IK"
    solver = pytracik.TRAC_IK("base_link", "link6", path.read_text(), timeout_s, eps,
                              pytracik.SolveType.Speed)
    mid = (robot.ws_lower + robot.ws_upper) / 2
    tip = np.asarray(pytracik.fk(solver, mid), dtype=float).reshape(4, 4)
    offset = np.linalg.inv(tip) @ dh_fk(robot, mid)[0]   # link6 -> tool point, constant

    def solve(T: np.ndarray, q0: np.ndarray | None) -> tuple[np.ndarray, bool]:
        target = T @ np.linalg.inv(offset)
        x, y, z = target[:3, 3]
        qx, qy, qz, qw = Rotation.from_matrix(target[:3, :3]).as_quat()
        out = pytracik.ik(solver, np.zeros(6) if q0 is None else q0, x, y, z, qx, qy, qz, qw)
        return np.asarray(out[1:], dtype=float), bool(out[0] > 0)

    return Peer("trac_ik", solve)
