"""pinocchio view of a robot, loaded from its generated URDF (collision geometry included)."""

from __future__ import annotations

import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from .robot import N_JOINTS, Robot
from .urdf import robot_to_urdf


class PinocchioModel:
    """FK and Jacobians of ``robot`` through pinocchio.

    The URDF is the committed ``robots/NAME.urdf`` when it matches the YAML,
    otherwise it is generated into a temporary file (e.g. for a drifted robot).
    """

    def __init__(self, robot: Robot) -> None:
        import pinocchio as pin

        text = robot_to_urdf(robot)
        committed = robot.urdf_path
        if committed is not None and committed.exists() and committed.read_text() == text:
            self.model, self.collision_model, self.visual_model = pin.buildModelsFromUrdf(
                str(committed))
        else:
            with tempfile.TemporaryDirectory() as tmp:
                path = Path(tmp) / f"{robot.name}.urdf"
                path.write_text(text)
                self.model, self.collision_model, self.visual_model = pin.buildModelsFromUrdf(
                    str(path))
        self.data = self.model.createData()
        self.tool_frame = self.model.getFrameId("tool")
        self._pin = pin

    def fk(self, q: np.ndarray) -> np.ndarray:
        """Tool pose. q : (n, 6) rad -> (n, 4, 4), m. A Python loop (pinocchio has no batch FK)."""
        pin = self._pin
        q = np.asarray(q, dtype=float).reshape(-1, N_JOINTS)
        out = np.empty((q.shape[0], 4, 4))
        for k, qk in enumerate(q):
            pin.framesForwardKinematics(self.model, self.data, qk)
            out[k] = self.data.oMf[self.tool_frame].homogeneous
        return out

    def jacobian(self, q: np.ndarray) -> np.ndarray:
        """Tool Jacobian in the base-aligned frame, linear rows first. (n, 6) -> (n, 6, 6)."""
        pin = self._pin
        q = np.asarray(q, dtype=float).reshape(-1, N_JOINTS)
        out = np.empty((q.shape[0], 6, 6))
        for k, qk in enumerate(q):
            pin.computeJointJacobians(self.model, self.data, qk)
            pin.framesForwardKinematics(self.model, self.data, qk)
            out[k] = pin.getFrameJacobian(self.model, self.data, self.tool_frame,
                                          pin.LOCAL_WORLD_ALIGNED)
        return out


def dh_joint_model(robot: Robot) -> tuple[Any, np.ndarray]:
    """A pinocchio model of the DH chain built in code (no URDF), and where the DH frames
    sit on its joints.

    Joint i (1-based, revolute about its own z) is DH frame i-1 turned by
    Rz(q_i + theta_offset_i); DH frame i is joint i's frame times the fixed
    N_i = Tz(d_i) Tx(a_i) Rx(alpha_i). -> (pin.Model, N (6, 4, 4)): DH frame i = oMi[i] N_i.
    """
    import pinocchio as pin

    def rz(t: float) -> np.ndarray:
        c, s = np.cos(t), np.sin(t)
        M = np.eye(4)
        M[:2, :2] = [[c, -s], [s, c]]
        return M

    A0 = robot.link_transforms(-robot.theta_offset[None])[0]  # Tz Tx Rx of each link
    model = pin.Model()
    parent = 0
    for i in range(N_JOINTS):
        M = rz(robot.theta_offset[i]) if i == 0 else A0[i - 1] @ rz(robot.theta_offset[i])
        parent = model.addJoint(parent, pin.JointModelRZ(), pin.SE3(M[:3, :3], M[:3, 3]),
                                f"joint{i + 1}")
    return model, A0
