"""Damped-least-squares IK on the nominal model through pinocchio: what a user would pick
instead of learning, the speed and accuracy baseline of ``safelearn bench compare`` and
``speed``."""

from __future__ import annotations

import numpy as np

from ..pinocchio_model import PinocchioModel
from ..robot import Robot


def pinocchio_dls(robot: Robot | PinocchioModel, T: np.ndarray, q0: np.ndarray, max_iter: int = 200,
                  tol: float = 1e-10, damping: float = 1e-6) -> tuple[np.ndarray, np.ndarray]:
    """Damped-least-squares IK through pinocchio, one query at a time (pinocchio has no batch
    API): q <- q + J^T (J J^T + lambda I)^-1 log(T_cur^-1 T), local frame.
    T (n, 4, 4), q0 (6,) -> q (n, 6), converged (n,). Pass a :class:`PinocchioModel` to
    reuse one (building it from the URDF is not part of a query)."""
    import pinocchio as pin

    pm = robot if isinstance(robot, PinocchioModel) else PinocchioModel(robot)
    model, data, fid = pm.model, pm.data, pm.tool_frame
    out = np.empty((len(T), 6))
    conv = np.zeros(len(T), dtype=bool)
    for k, Tk in enumerate(np.asarray(T).reshape(-1, 4, 4)):
        target = pin.SE3(Tk[:3, :3], Tk[:3, 3])
        q = np.array(q0, dtype=float)
        for _ in range(max_iter):
            pin.framesForwardKinematics(model, data, q)
            err = pin.log6(data.oMf[fid].actInv(target)).vector
            if err @ err < tol * tol:
                conv[k] = True
                break
            J = pin.computeFrameJacobian(model, data, q, fid, pin.LOCAL)
            q = q + J.T @ np.linalg.solve(J @ J.T + damping * np.eye(6), err)
        out[k] = q
    return out, conv
