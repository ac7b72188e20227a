"""The arm, its tool and card and the scene in MuJoCo, generated from the same files.

The model (MJCF, made by :func:`scene_xml`, never written by hand) is the drifted robot of
a robot file and a deformation, standing at the scene's ``base`` in the module: a body per
DH link, each turning about its frame's z axis by a hinge, the fixed part of its link
(``Tz(d) Tx(a) Rx(alpha)``, the drift's deltas applied) as the next body's placement, the
joint offsets folded into the placement before each hinge; every collision shape of the
robot file on the body of its DH frame, the scene's tool shapes (gripper, card) on the
flange where the real tool point puts them (as the audit does: sim/audit.py), a site at
the tool point; the scene's obstacles (the rack's boxes and guides among them) fixed in
the world. A commanded joint vector is sent through the drift's joint map (offsets in the
placements; the cyclic gear error turns the hinge by ``amplitude sin(q + phase)``). Each
hinge has a position servo (SERVO_KP, torques within TORQUE_LIMIT), critically damped for
the largest inertia its joint carries; no gravity (the station is in orbit). These
dynamics are stand-ins: the robot file has no masses.

Meshes are left out of the contacts for now: MuJoCo collides a mesh by its convex hull,
which is not the obstacle the collision model checks (a concave rack part would be
filled). ``PhysicsWorld.distance`` answers for primitive pairs only.
"""

from __future__ import annotations

from xml.sax.saxutils import quoteattr

import numpy as np
from scipy.spatial.transform import Rotation

from ..deformation import Deformation
from ..errors import SafelearnError
from ..robot import N_JOINTS, Robot
from ..safety.scene import Scene
from .audit import real_scene

#: MuJoCo's name of each kind of primitive, and its size from the project's
KINDS = {"box": "box", "cylinder": "cylinder", "capsule": "capsule", "sphere": "sphere"}
TIMESTEP = 0.001  # s
#: each joint's position servo: stiffness (N m/rad) and torque limit (N m); the robot file
#: has no masses, so each link turns with LINK_INERTIA (kg m^2) about its hinge
SERVO_KP = 4.0e5
TORQUE_LIMIT = 300.0
LINK_INERTIA = 2.0
FRICTION = 0.3  # sliding friction between everything (aluminium on aluminium, dry: ~0.3)
#: the contacts' time constant (s): stiff metal parts (MuJoCo's default 0.02 s lets a card
#: sink 0.2 mm into a guide's face and slide in; 2 timesteps is the stiffest it allows)
CONTACT_TIME = 2 * TIMESTEP


def _mj_size(kind: str, size: tuple[float, ...]) -> list[float]:
    """MuJoCo's size of a primitive: half extents (box), radius and half length."""
    if kind == "box":
        return [s / 2 for s in size]
    if kind in ("cylinder", "capsule"):
        return [size[0], size[1] / 2]
    return [size[0]]


def _pose_attrs(T: np.ndarray) -> str:
    """``pos`` and ``quat`` (w x y z) of a homogeneous transform, for an MJCF element."""
    x, y, z, w = Rotation.from_matrix(T[:3, :3]).as_quat()
    p = [float(v) for v in T[:3, 3]]
    return (f'pos="{p[0]!r} {p[1]!r} {p[2]!r}" '
            f'quat="{float(w)!r} {float(x)!r} {float(y)!r} {float(z)!r}"')


def _fixed(robot: Robot, i: int) -> np.ndarray:
    """The fixed part of DH link i (0-based): Tz(d) Tx(a) Rx(alpha). (4, 4)"""
    ca, sa = np.cos(robot.alpha[i]), np.sin(robot.alpha[i])
    return np.array([[1.0, 0.0, 0.0, robot.a[i]], [0.0, ca, -sa, 0.0], [0.0, sa, ca, robot.d[i]],
                     [0.0, 0.0, 0.0, 1.0]])


def _rz(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])


def _geom(name: str, kind: str, size: tuple[float, ...], pose: np.ndarray, group: int,
          obstacle: bool = False) -> str:
    if kind not in KINDS:
        raise SafelearnError(f"{name}: a {kind} has no MuJoCo primitive here (meshes are "
                             "left out of the physics model: sim/physics.py)")
    sz = " ".join(repr(float(s)) for s in _mj_size(kind, size))
    touch = ' contype="2" conaffinity="1"' if obstacle else ""
    return (f'<geom name={quoteattr(name)} type="{KINDS[kind]}" size="{sz}" '
            f'{_pose_attrs(pose)} group="{group}"{touch}/>')


def scene_xml(robot: Robot, scene: Scene, deformation: Deformation | None = None) -> str:
    """The MJCF of the module docstring: ``robot`` drifted by ``deformation`` (the real
    arm) with its tool and card, in ``scene``. Geoms are named after the collision model's
    bodies (a link shape by its name, a tool shape ``tool_<name>``) and the obstacles. The
    arm's and tool's geoms touch the obstacles only (contype 1, conaffinity 2 against the
    obstacles' 2 and 1); each hinge has a position servo (SERVO_KP, critically damped for
    LINK_INERTIA, torques within TORQUE_LIMIT); no gravity (the station is in orbit)."""
    real = robot if deformation is None else deformation.apply(robot)
    offsets = np.zeros(N_JOINTS) if deformation is None else \
        np.asarray(deformation.joint_offsets, float)
    exact = real_scene(scene, deformation)  # the gripper and card at the real tool point
    # a shape of DH frame f (1-5) rides on the body of link f (frame f-1 turned by hinge f),
    # placed through link f's fixed part; frame 0's on the base, frame 6's on the flange
    shapes: dict[int, list[str]] = {f: [] for f in range(N_JOINTS + 1)}
    for sh in real.shapes:
        pose = sh.pose if sh.frame in (0, N_JOINTS) else _fixed(real, sh.frame - 1) @ sh.pose
        shapes[sh.frame].append(_geom(sh.name, sh.kind, sh.size, pose, 1))
    for ts in exact.tool_shapes:
        shapes[N_JOINTS].append(_geom(f"tool_{ts.name}", ts.kind, ts.size, ts.pose, 2))
    tcp = [float(v) for v in real.tool]
    body = ""  # built from the flange inwards
    for i in reversed(range(N_JOINTS)):
        inner = body if i < N_JOINTS - 1 else (
            f'<body name="flange" {_pose_attrs(_fixed(real, i))}>'
            + "".join(shapes[N_JOINTS])
            + f'<site name="tool_point" pos="{tcp[0]!r} {tcp[1]!r} {tcp[2]!r}"/></body>')
        place = (np.eye(4) if i == 0 else _fixed(real, i - 1)) @ _rz(
            float(real.theta_offset[i] + offsets[i]))
        geoms = "".join(shapes[i + 1]) if i < N_JOINTS - 1 else ""
        body = (f'<body name="link{i + 1}" {_pose_attrs(place)}>'
                f'<joint name="q{i + 1}" type="hinge" axis="0 0 1" limited="false"/>'
                f'<inertial pos="0 0 0" mass="1" diaginertia="{LINK_INERTIA!r} '
                f'{LINK_INERTIA!r} {LINK_INERTIA!r}"/>'
                + geoms + inner + "</body>")
    obstacles = "".join(_geom(o.name, o.kind, o.size, o.pose, 3, obstacle=True)
                        for o in exact.obstacles if o.mesh is None)
    kv = float(2.0 * np.sqrt(SERVO_KP * LINK_INERTIA))  # critical damping
    servos = "".join(f'<position name="servo{i + 1}" joint="q{i + 1}" kp="{SERVO_KP!r}" '
                     f'kv="{kv!r}" forcerange="{-TORQUE_LIMIT!r} {TORQUE_LIMIT!r}"/>'
                     for i in range(N_JOINTS))
    return (f'<mujoco model={quoteattr(f"{robot.name} in {scene.name}")}>'
            '<compiler angle="radian" autolimits="true"/>'
            f'<option timestep="{TIMESTEP!r}" gravity="0 0 0" integrator="implicitfast"/>'
            f'<default><geom contype="1" conaffinity="2" friction="{FRICTION!r} 0.005 '
            f'0.0001" solref="{CONTACT_TIME!r} 1" solimp="0.95 0.99 0.0001"/></default>'
            f'<worldbody>{obstacles}<body name="base" {_pose_attrs(scene.base)}>'
            + "".join(shapes[0]) + body + f"</body></worldbody><actuator>{servos}</actuator>"
            "</mujoco>")


class PhysicsWorld:
    """The MuJoCo model of :func:`scene_xml` and its data: the arm placed at commanded
    joints (:meth:`place`), its DH frames and tool pose in the robot's base frame, the
    distance between two geoms."""

    def __init__(self, robot: Robot, scene: Scene, deformation: Deformation | None = None,
                 ) -> None:
        import mujoco

        self._mj = mujoco
        self.robot, self.scene, self.deformation = robot, scene, deformation
        real = robot if deformation is None else deformation.apply(robot)
        self._fixed = [_fixed(real, i) for i in range(N_JOINTS)]  # each link's fixed part
        self.xml = scene_xml(robot, scene, deformation)
        self.model = mujoco.MjModel.from_xml_string(self.xml)
        self.data = mujoco.MjData(self.model)
        self._inv_base = np.linalg.inv(scene.base)
        self._links = [mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, f"link{i + 1}")
                       for i in range(N_JOINTS)]
        self._flange = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, "flange")
        self._tool = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_SITE, "tool_point")
        self._damp_servos()

    def _damp_servos(self) -> None:
        """Each servo critically damped for the largest inertia its joint carries (the arm
        beyond it, over poses across the joint boxes), not the one link's LINK_INERTIA: a
        first joint damped for its own link alone overshoots, and with its torque at the
        limit it circles its target."""
        mj = self._mj
        rng = np.random.default_rng(0)
        M = np.zeros((self.model.nv, self.model.nv))
        most = np.zeros(N_JOINTS)
        for q in rng.uniform(self.robot.lower, self.robot.upper, (16, N_JOINTS)):
            self.data.qpos[:N_JOINTS] = q
            mj.mj_forward(self.model, self.data)
            mj.mj_fullM(self.model, self.data, M)
            most = np.maximum(most, np.diag(M)[:N_JOINTS])
        self.model.actuator_biasprm[:N_JOINTS, 2] = -2.0 * np.sqrt(SERVO_KP * most)
        mj.mj_resetData(self.model, self.data)

    def hinge_angles(self, q_cmd: np.ndarray) -> np.ndarray:
        """The hinges' angles (6,) rad at commanded joints: the command and the cyclic gear
        error (the joint offsets are in the placements)."""
        q = self.robot.held_joints(np.asarray(q_cmd, float).reshape(N_JOINTS))
        d = self.deformation
        return q if d is None else d.real_joints(q) - d.joint_offsets

    def place(self, q_cmd: np.ndarray) -> None:
        """Put the arm at commanded joints ``q_cmd`` (6,) rad (kinematics only)."""
        self.data.qpos[:N_JOINTS] = self.hinge_angles(q_cmd)
        self._mj.mj_kinematics(self.model, self.data)

    def _pose(self, xpos: np.ndarray, xmat: np.ndarray) -> np.ndarray:
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = np.asarray(xmat).reshape(3, 3), xpos
        return self._inv_base @ T

    def frames(self) -> np.ndarray:
        """DH frames 0..6 in the robot's base frame (7, 4, 4): frame i (1-6) is the body
        of link i (frame i-1 turned by hinge i) through link i's fixed part."""
        out = np.empty((N_JOINTS + 1, 4, 4))
        out[0] = np.eye(4)
        for i, b in enumerate(self._links):
            T = self._pose(self.data.xpos[b], self.data.xmat[b])
            out[i + 1] = T @ self._fixed[i]  # frame i+1 = link body (after the hinge) x fixed
        return out

    def tool_pose(self) -> np.ndarray:
        """The tool point's pose in the robot's base frame (4, 4): the flange's rotation."""
        T = self._pose(self.data.xpos[self._flange], self.data.xmat[self._flange])
        T[:3, 3] = self._pose(self.data.site_xpos[self._tool], np.eye(3))[:3, 3]
        return T

    def distance(self, a: str, b: str, cap: float = 0.25) -> float:
        """The distance (m) between geoms ``a`` and ``b`` as MuJoCo measures it (up to
        ``cap``; negative: penetration)."""
        mj = self._mj
        ga = mj.mj_name2id(self.model, mj.mjtObj.mjOBJ_GEOM, a)
        gb = mj.mj_name2id(self.model, mj.mjtObj.mjOBJ_GEOM, b)
        if ga < 0 or gb < 0:
            raise SafelearnError(f"no geom named {a if ga < 0 else b!r} in the physics model")
        return float(mj.mj_geomDistance(self.model, self.data, ga, gb, cap, None))

