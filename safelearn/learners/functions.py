"""The decomposition's 3-D functions of the nominal model, and nominal + learned deviation.

theta-function  F(theta) = [X*(theta) (3, m), Omega0(theta) (9, row-major)]
nu-function     G(nu)    = Omega(theta0, nu) (9, row-major)

with Omega0(theta) = Omega(theta0, nu) Omega(theta, nu)^T = R03(theta0) R03(theta)^T
(independent of nu, section 2.2 of the paper).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import ClassVar

import numpy as np

from ..errors import SafelearnError
from ..robot import Robot
from ..search import KinematicFunction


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


class _Exact:
    """The representation protocol's error terms for an exact function: no error, no knots;
    it is rebuilt from its robot, not saved."""

    error_label: ClassVar[str] = "fit"  # the nominal IK's terms, as for a fit (all zero)

    def error_estimate(self, s: np.ndarray, outputs: np.ndarray, rotation: bool = False,
                       widen: bool = False, knots: np.ndarray | None = None) -> np.ndarray:
        return np.zeros(len(np.asarray(s).reshape(-1, 3)))

    def noise_sigma(self, outputs: np.ndarray) -> float:
        return 0.0

    def touches(self, s: np.ndarray, knots: np.ndarray) -> np.ndarray:
        return np.zeros(len(np.asarray(s).reshape(-1, 3)), dtype=bool)

    def seed_points(self) -> None:
        return None

    def diagnostics(self) -> dict:
        return {"exact": True}

    def to_arrays(self) -> tuple[dict, dict[str, np.ndarray]]:
        raise SafelearnError("the nominal model's functions are exact: it is rebuilt from "
                             "its robot (nominal_ik), not saved")


@dataclass(frozen=True, eq=False)
class NominalTheta(_Exact):
    """F(theta) of the nominal robot with analytic Jacobian, over the theta box of the
    robot's workspace (``lower``/``upper``)."""

    kind: ClassVar[str] = "nominal"
    robot: Robot
    theta0: np.ndarray
    dim_in: int = 3
    dim_out: int = 12

    @property
    def lower(self) -> np.ndarray:
        return self.robot.ws_lower[:3].copy()

    @property
    def upper(self) -> np.ndarray:
        return self.robot.ws_upper[:3].copy()

    @cached_property
    def _r03_theta0(self) -> np.ndarray:
        return self.robot.frames(_q(self.theta0[None], None, 1, self.theta0, np.zeros(3)))[0, 3,
                                                                                         :3, :3]

    def value_and_jacobian(self, theta: np.ndarray, outputs: np.ndarray | None = None,
                           ) -> tuple[np.ndarray, np.ndarray]:
        v, J = self._value_and_jacobian(theta)
        return (v, J) if outputs is None else (v[:, outputs], J[:, outputs])

    def _value_and_jacobian(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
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

    def value(self, theta: np.ndarray, outputs: np.ndarray | None = None) -> np.ndarray:
        return self.value_and_jacobian(theta, outputs)[0]


@dataclass(frozen=True, eq=False)
class NominalNu(_Exact):
    """G(nu) = Omega(theta0, nu) of the nominal robot with analytic Jacobian, over the nu
    box of the robot's workspace."""

    kind: ClassVar[str] = "nominal"
    robot: Robot
    theta0: np.ndarray
    dim_in: int = 3
    dim_out: int = 9

    @property
    def lower(self) -> np.ndarray:
        return self.robot.ws_lower[3:].copy()

    @property
    def upper(self) -> np.ndarray:
        return self.robot.ws_upper[3:].copy()

    def value_and_jacobian(self, nu: np.ndarray, outputs: np.ndarray | None = None,
                           ) -> tuple[np.ndarray, np.ndarray]:
        v, J = self._value_and_jacobian(nu)
        return (v, J) if outputs is None else (v[:, outputs], J[:, outputs])

    def _value_and_jacobian(self, nu: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        nu = np.asarray(nu, dtype=float).reshape(-1, 3)
        n = nu.shape[0]
        T = self.robot.frames(_q(None, nu, n, self.theta0, nu))
        R = T[:, 6, :3, :3]
        J = np.empty((n, 9, 3))
        for i in range(3):
            J[:, :, i] = (skew(T[:, 3 + i, :3, 2]) @ R).reshape(n, 9)
        return R.reshape(n, 9), J

    def value(self, nu: np.ndarray, outputs: np.ndarray | None = None) -> np.ndarray:
        return self.value_and_jacobian(nu, outputs)[0]


@dataclass(frozen=True, eq=False)
class Residual:
    """Nominal model corrected by a learned deviation (residual relearning).

    Without ``rot_start`` every output is nominal + deviation (the form for the
    trig basis: a sum of trigonometric polynomials of degree 1 stays one, so a
    geometric drift is still learned exactly). The structured form below suits
    polynomial patches (the PSOM), for which it is much smoother.

    Outputs before ``rot_start`` (positions) are nominal + deviation; with
    ``base_turn`` the position deviation is expressed in the frame turned by
    Rz(s_1) about the base axis (the nominal first joint), where a geometric
    drift does not depend on s_1 at all: X = X_nom + Rz(s_1) d(s). The nine
    outputs from ``rot_start`` are a rotation, corrected on the left:
    R = (I + D(s)) · R_nominal(s), where D = R_observed · R_nominal^T - I is what
    is learned. A left correction makes an encoder offset of the first joint of
    the chain a constant D (an additive one is not), so D is much smoother to
    interpolate than the difference of the matrices.
    """

    nominal: KinematicFunction
    deviation: KinematicFunction
    rot_start: int | None = None
    base_turn: bool = False

    @property
    def dim_in(self) -> int:
        return self.nominal.dim_in

    @property
    def dim_out(self) -> int:
        return self.nominal.dim_out

    @staticmethod
    def deviation_values(nominal: np.ndarray, observed: np.ndarray, rot_start: int | None,
                         s: np.ndarray | None = None) -> np.ndarray:
        """What the deviation model learns at knots ``s`` (N, d) (needed with base_turn).

        (N, m), (N, m) -> (N, m).
        """
        out = observed - nominal
        if s is not None:
            c, sn = np.cos(s[:, 0]), np.sin(s[:, 0])
            dx, dy = out[:, 0].copy(), out[:, 1].copy()
            out[:, 0], out[:, 1] = c * dx + sn * dy, -sn * dx + c * dy  # Rz(s1)^T d
        if rot_start is None:
            return out
        r = slice(rot_start, rot_start + 9)
        Rn, Ro = nominal[:, r].reshape(-1, 3, 3), observed[:, r].reshape(-1, 3, 3)
        out[:, r] = (Ro @ np.swapaxes(Rn, 1, 2) - np.eye(3)).reshape(-1, 9)
        return out

    def value_and_jacobian(self, s: np.ndarray, outputs: np.ndarray | None = None,
                           ) -> tuple[np.ndarray, np.ndarray]:
        v0, J0 = self.nominal.value_and_jacobian(s)
        v1, J1 = self.deviation.value_and_jacobian(s)
        v, J = v0 + v1, J0 + J1
        if self.base_turn:  # X = X_nom + Rz(s1) d, dX/ds_j = dX_nom + Rz dd + [s_j == s1] Rz' d
            s = np.asarray(s, dtype=float).reshape(-1, self.dim_in)
            c, sn = np.cos(s[:, 0]), np.sin(s[:, 0])
            dx, dy = v1[:, 0], v1[:, 1]
            v[:, 0] = v0[:, 0] + c * dx - sn * dy
            v[:, 1] = v0[:, 1] + sn * dx + c * dy
            jx, jy = J1[:, 0, :], J1[:, 1, :]
            J[:, 0, :] = J0[:, 0, :] + c[:, None] * jx - sn[:, None] * jy
            J[:, 1, :] = J0[:, 1, :] + sn[:, None] * jx + c[:, None] * jy
            J[:, 0, 0] += -sn * dx - c * dy
            J[:, 1, 0] += c * dx - sn * dy
        if self.rot_start is None:
            return (v, J) if outputs is None else (v[:, outputs], J[:, outputs])
        r = slice(self.rot_start, self.rot_start + 9)
        n, d = v0.shape[0], J0.shape[2]
        N, dN = v0[:, r].reshape(n, 3, 3), J0[:, r].reshape(n, 3, 3, d)
        L = v1[:, r].reshape(n, 3, 3) + np.eye(3)
        dL = J1[:, r].reshape(n, 3, 3, d)
        v[:, r] = (L @ N).reshape(n, 9)
        J[:, r] = (np.einsum("nijd,njk->nikd", dL, N)
                   + np.einsum("nij,njkd->nikd", L, dN)).reshape(n, 9, d)
        return (v, J) if outputs is None else (v[:, outputs], J[:, outputs])

    def value(self, s: np.ndarray, outputs: np.ndarray | None = None) -> np.ndarray:
        return self.value_and_jacobian(s, outputs)[0]


def residual_forms(basis: str) -> tuple[dict, dict]:
    """Form of the learned deviation of F and of G (see functions.Residual).

    trig: plain differences (trig polynomials stay exact); psom: the position
    deviation in the frame of the first joint and left rotation corrections.
    """
    if basis == "trig":
        return {"rot_start": None, "base_turn": False}, {"rot_start": None, "base_turn": False}
    return {"rot_start": 3, "base_turn": True}, {"rot_start": 0, "base_turn": False}
