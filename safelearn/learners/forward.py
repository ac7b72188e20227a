"""The learned model's forward kinematics and its Jacobian: X = X*(theta) + Omega v with
Omega = Omega0(theta)^T G(nu), the model's own prediction of the tool pose (what its
certificates bound, what its readings are compared with)."""

from __future__ import annotations

from typing import Protocol

import numpy as np
from scipy.spatial.transform import Rotation

from ..rotation import project_so3


class _Function(Protocol):
    def value(self, s: np.ndarray) -> np.ndarray: ...


class DecomposedIK(Protocol):
    """What the forward model reads of a solving.DecomposedIK (which imports this module):
    the learned functions F (theta) and G (nu) and Omega's wrist vector v."""

    @property
    def f(self) -> _Function: ...

    @property
    def g(self) -> _Function: ...

    @property
    def v(self) -> np.ndarray: ...


def forward_pose(model: DecomposedIK, q: np.ndarray) -> np.ndarray:
    """The learned model's forward kinematics: X = X*(theta) + Omega v with
    Omega = Omega0(theta)^T G(nu). (n, 6) -> (n, 4, 4)."""
    q = np.asarray(q, dtype=float).reshape(-1, 6)
    F = model.f.value(q[:, :3])
    omega0 = project_so3(F[:, 3:12].reshape(-1, 3, 3))
    G = project_so3(model.g.value(q[:, 3:]).reshape(-1, 3, 3))
    R = np.swapaxes(omega0, 1, 2) @ G
    T = np.tile(np.eye(4), (len(q), 1, 1))
    T[:, :3, :3] = R
    T[:, :3, 3] = F[:, :3] + R @ model.v
    return T


def forward_jacobian(model: DecomposedIK, q: np.ndarray, step: float = 1e-6) -> np.ndarray:
    """The Jacobian of :func:`forward_pose` at q (n, 6) rad -> (n, 6, 6): the tool point's
    (m/rad) and the rotation vector's in the base frame (rad/rad) derivative per joint, by
    central differences of ``step`` rad (the learned functions are smooth trig sums:
    their error is of order step^2 times the third derivative, far below the model's
    own)."""
    q = np.asarray(q, dtype=float).reshape(-1, 6)
    J = np.empty((len(q), 6, 6))
    for j in range(6):
        dq = np.zeros(6)
        dq[j] = step
        Tp, Tm = forward_pose(model, q + dq), forward_pose(model, q - dq)
        J[:, :3, j] = (Tp[:, :3, 3] - Tm[:, :3, 3]) / (2 * step)
        turn = Rotation.from_matrix(Tp[:, :3, :3] @ np.swapaxes(Tm[:, :3, :3], 1, 2))
        J[:, 3:, j] = turn.as_rotvec() / (2 * step)
    return J
