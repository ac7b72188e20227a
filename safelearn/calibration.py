"""Kinematic calibration: least-squares identification of the DH deltas, joint offsets and
tool from readings (what a user would pick instead of learning, and the probe's belief:
probe.py, with the scene's drift prior as its regulariser)."""

from __future__ import annotations

import numpy as np
from scipy.optimize import OptimizeResult, least_squares
from scipy.spatial.transform import Rotation

from .deformation import BELIEF_A, BELIEF_D, Deformation, parameter_deformation
from .records import Record, stack
from .robot import Robot
from .safety.scene import DriftPrior


def calibrate(robot: Robot, records: list[Record], orientation_weight: float = 0.5,
              ) -> tuple[Robot, Deformation, float]:
    """Identify joint offsets (6), DH deltas (a, d, alpha; a4, a5, d5 kept 0) and the tool
    point from observed poses at commanded joints (scipy least_squares, orientation
    residuals weighted by ``orientation_weight`` m/rad). -> (calibrated robot with offsets
    folded into theta_offset, the deformation found, RMS position residual m)."""
    cal, d, sol, _ = _identify(robot, records, orientation_weight, None)
    pos = sol.fun[: 3 * len(records)].reshape(-1, 3)
    return cal, d, float(np.sqrt(np.mean(np.sum(pos**2, axis=1))))


def calibrate_with_prior(robot: Robot, records: list[Record], prior: DriftPrior,
                         orientation_weight: float = 0.5,
                         ) -> tuple[Robot, Deformation, dict[str, float], np.ndarray]:
    """Calibration of the robot's links for a collision model, not only of its poses: a6
    and d6 stay nominal (they move the tool point as the tool offset does), and each
    parameter is pulled to its nominal value by its prior sigma (a deviation of one sigma
    weighs as one reading's noise), so that combinations the poses cannot tell apart (d2
    against d3 on parallel axes) stay nominal instead of drifting apart.

    -> (calibrated robot, deformation found, posterior sigma per kind: ``encoder``,
    ``length``, ``twist``, ``tool``, each the largest over its parameters of the
    regularised Gauss-Newton covariance C = (J^T J / s^2 + prior^-2)^-1, the readings'
    noise s taken as the larger of the prior's and the RMS residual per axis, so that what
    the model cannot represent counts as noise; C itself (P, P), in the order of
    deformation.BELIEF_PARAMETERS). A combination the readings do not see keeps about its
    prior sigma."""
    cal, d, sol, scale = _identify(robot, records, orientation_weight, prior)
    assert scale is not None  # set with a prior
    n = len(records)
    pos = sol.fun[:3 * n].reshape(-1, 3)
    s = max(prior.measurement, float(np.sqrt(np.mean(np.sum(pos**2, axis=1)) / 3)))
    J = sol.jac[:6 * n]  # the readings' rows (the prior's rows follow)
    cov = np.linalg.inv(J.T @ J / s**2 + np.diag(1.0 / scale**2))
    sig = np.sqrt(np.diag(cov))
    k = len(scale) - 15  # the free lengths
    parts = {"encoder": sig[:6], "length": sig[6:6 + k], "twist": sig[6 + k:12 + k],
             "tool": sig[12 + k:]}
    return cal, d, {name: float(v.max()) for name, v in parts.items()}, cov


def _identify(robot: Robot, records: list[Record], orientation_weight: float,
              prior: DriftPrior | None,
              ) -> tuple[Robot, Deformation, OptimizeResult, np.ndarray | None]:
    """The least-squares identification of :func:`calibrate` (with a ``prior``: that of
    :func:`calibrate_with_prior`). -> (calibrated robot, deformation, the solver's result,
    the prior sigma of each parameter or None)."""
    q, X, R = stack(records)
    free_a = [0, 1, 2, 5] if prior is None else list(BELIEF_A)
    free_d = [0, 1, 2, 3, 5] if prior is None else list(BELIEF_D)
    n_a, n_d = len(free_a), len(free_d)
    scale = None
    if prior is not None:  # the sigma of each parameter, in the order of unpack
        scale = np.concatenate([np.full(6, prior.encoder), np.full(n_a + n_d, prior.length),
                                np.full(6, prior.twist), np.full(3, prior.tool)])

    def unpack(x: np.ndarray) -> Deformation:
        return parameter_deformation(robot.tool, x, tuple(free_a), tuple(free_d))

    rot_obs = Rotation.from_matrix(R)

    def residual(x: np.ndarray) -> np.ndarray:
        d = unpack(x)
        T = d.fk(robot, q)
        rv = (Rotation.from_matrix(T[:, :3, :3]).inv() * rot_obs).as_rotvec()
        out = [(T[:, :3, 3] - X).ravel(), orientation_weight * rv.ravel()]
        if scale is not None:
            assert prior is not None  # scale is set with a prior
            out.append(prior.measurement * x / scale)
        return np.concatenate(out)

    sol = least_squares(residual, np.zeros(15 + n_a + n_d), method="lm", xtol=1e-15, ftol=1e-15,
                        gtol=1e-15, max_nfev=2000)
    d = unpack(sol.x)
    cal = d.apply(robot).replace(theta_offset=robot.theta_offset + d.joint_offsets)
    return cal, d, sol, scale
