"""The nominal robot's own IK through the decomposition: its exact functions, no fit."""

from __future__ import annotations

import numpy as np

from ..robot import Robot
from .config import DecomposedConfig
from .functions import NominalNu, NominalTheta
from .solving import TOL_FLOOR, DecomposedIK


def nominal_ik(robot: Robot) -> DecomposedIK:
    """The nominal robot's own IK through the decomposition, built from its exact functions
    (F and G of the nominal kinematics with analytic Jacobians): no fit, no movement.
    theta0 and nu' are the centre of the workspace; v, the tool point in frame 6 seen
    from the wrist centre, R06^T (O6 - O4) + tool, is the same at every pose of a
    spherical wrist."""
    robot.check_spherical_wrist()
    mid = (robot.ws_lower + robot.ws_upper) / 2
    theta0, nu_prime = mid[:3].copy(), mid[3:].copy()
    F = robot.frames(mid[None])[0]
    v = F[6, :3, :3].T @ (F[6, :3, 3] - F[4, :3, 3]) + robot.tool
    return DecomposedIK(robot=robot, config=DecomposedConfig(3, 3, "trig", 1), theta0=theta0,
                        nu_prime=nu_prime, v=v,
                        f_learned=NominalTheta(robot, theta0), g_learned=NominalNu(robot, theta0),
                        knots_theta=np.zeros((0, 3)), knots_nu=np.zeros((0, 3)),
                        tolerances=TOL_FLOOR)
