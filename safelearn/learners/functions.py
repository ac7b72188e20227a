"""The decomposition's 3-D functions of the nominal model, and nominal + learned deviation.

theta-function  F(theta) = [X*(theta) (3, m), Omega0(theta) (9, row-major)]
nu-function     G(nu)    = Omega(theta0, nu) (9, row-major)

with Omega0(theta) = Omega(theta0, nu) Omega(theta, nu)^T = R03(theta0) R03(theta)^T
(independent of nu, section 2.2 of the paper).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from ..robot import Robot


def skew(v: np.ndarray) -> np.ndarray:
    """(n, 3) -> (n, 3, 3) cross-product matrices."""
    z = np.zeros(v.shape[0])
    return np.stack([np.stack([z, -v[:, 2], v[:, 1]], -1), np.stack([v[:, 2], z, -v[:, 0]], -1),
                     np.stack([-v[:, 1], v[:, 0], z], -1)], axis=1)


def _q(theta: np.ndarray | None, nu: np.ndarray | None, n: int, theta0: np.ndarray,
       nu_ref: np.ndarray) -> np.ndarray:
    q = np.empty((n, 6))
    q[:, :3] = theta0 if theta is None else theta
    q[:, 3:] = nu_ref if nu is None else nu
    return q


@dataclass(frozen=True, eq=False)
class NominalTheta:
    """F(theta) of the nominal robot with analytic Jacobian."""

    robot: Robot
    theta0: np.ndarray
    dim_in: int = 3
    dim_out: int = 12

    @cached_property
    def _r03_theta0(self) -> np.ndarray:
        return self.robot.frames(_q(self.theta0[None], None, 1, self.theta0, np.zeros(3)))[0, 3,
                                                                                         :3, :3]

    def value_and_jacobian(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        theta = np.asarray(theta, dtype=float).reshape(-1, 3)
        n = theta.shape[0]
        T = self.robot.frames(_q(theta, None, n, self.theta0, np.zeros(3)))
        R03_0 = self._r03_theta0
        R03 = T[:, 3, :3, :3]
        wc = T[:, 4, :3, 3]
        omega0 = R03_0 @ np.swapaxes(R03, 1, 2)
        value = np.concatenate([wc, omega0.reshape(n, 9)], axis=1)
        J = np.empty((n, 12, 3))
        for i in range(3):
            z, o = T[:, i, :3, 2], T[:, i, :3, 3]
            J[:, :3, i] = np.cross(z, wc - o)
            J[:, 3:, i] = -(omega0 @ skew(z)).reshape(n, 9)
        return value, J

    def value(self, theta: np.ndarray) -> np.ndarray:
        return self.value_and_jacobian(theta)[0]


@dataclass(frozen=True, eq=False)
class NominalNu:
    """G(nu) = Omega(theta0, nu) of the nominal robot with analytic Jacobian."""

    robot: Robot
    theta0: np.ndarray
    dim_in: int = 3
    dim_out: int = 9

    def value_and_jacobian(self, nu: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        nu = np.asarray(nu, dtype=float).reshape(-1, 3)
        n = nu.shape[0]
        T = self.robot.frames(_q(None, nu, n, self.theta0, nu))
        R = T[:, 6, :3, :3]
        J = np.empty((n, 9, 3))
        for i in range(3):
            J[:, :, i] = (skew(T[:, 3 + i, :3, 2]) @ R).reshape(n, 9)
        return R.reshape(n, 9), J

    def value(self, nu: np.ndarray) -> np.ndarray:
        return self.value_and_jacobian(nu)[0]


@dataclass(frozen=True, eq=False)
class Sum:
    """nominal + learned deviation (residual relearning)."""

    nominal: object
    deviation: object

    @property
    def dim_in(self) -> int:
        return self.nominal.dim_in

    @property
    def dim_out(self) -> int:
        return self.nominal.dim_out

    def value_and_jacobian(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        v0, J0 = self.nominal.value_and_jacobian(s)
        v1, J1 = self.deviation.value_and_jacobian(s)
        return v0 + v1, J0 + J1

    def value(self, s: np.ndarray) -> np.ndarray:
        return self.nominal.value(s) + self.deviation.value(s)
