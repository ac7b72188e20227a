"""The simulated drifted arm in MuJoCo: readings from the engine after the servos settle.

``PhysicsArm`` is the kinematic simulated arm (sim/arm.py: its noise stream, its movement
count, its resting pose) whose every reading comes from MuJoCo instead (sim/physics.py):
each command is sent to the joints' position servos along a time law (the targets move
along a smooth step at most JOINT_SPEED fast), the engine steps until the arm settles
(joint speeds below SETTLED_RAD_S, at most SETTLE_MAX_S more), and the reading is the tool
point site's pose then, plus the sensor's noise. The campaign, the probe and every
check see it through the ``Arm`` protocol only (``--arm mujoco``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..arm import Observation, check_command
from ..robot import N_JOINTS
from .arm import SimulatedArm
from .physics import TIMESTEP, PhysicsWorld

SETTLED_RAD_S = 1e-7  # joint speed below which the arm has settled
JOINT_SPEED = 1.0  # rad/s: the fastest a servo's target moves (the time law of a movement)
SETTLE_MAX_S = 2.0  # the longest a movement may take to settle (simulated seconds)
STEP_CHUNK = 20  # steps between the checks of settling


@dataclass(eq=False)
class PhysicsArm(SimulatedArm):
    """SimulatedArm whose readings come from MuJoCo (the module docstring). ``world``: the
    physics model of the drifted arm in its scene (default: the arm alone, no obstacles);
    ``settle_steps``: the engine's steps of the last movement."""

    name = "mujoco"  # the name it is registered under (pyproject.toml, safelearn.arms)
    world: Any = None
    #: the scene the engine's arm moves in (its obstacles touch the arm): default none
    scene: Any = None
    settle_steps: int = field(default=0, init=False)
    #: every contact the engine reported of the arm, its tool or card with an obstacle:
    #: (movement, the two geoms' names, the largest normal force N over its steps)
    contacts: list = field(default_factory=list, init=False)

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.world is None:
            from ..safety.scene import load_scene

            self.world = PhysicsWorld(self.robot, self.scene if self.scene is not None
                                      else load_scene("bare"), self.deformation)
        if self._q is not None:
            self._rest_at(self._q)

    def _rest_at(self, q: np.ndarray) -> None:
        import mujoco

        w = self.world
        mujoco.mj_resetData(w.model, w.data)
        w.data.qpos[:N_JOINTS] = w.hinge_angles(q)
        w.data.ctrl[:N_JOINTS] = w.data.qpos[:N_JOINTS]
        mujoco.mj_forward(w.model, w.data)

    def move(self, q: np.ndarray) -> Observation:
        """Servo to commanded joints ``q`` (6,) rad, let the arm settle, read the engine."""
        import mujoco

        q = check_command(self.robot, q)
        w = self.world
        if self._q is None:  # a freshly started arm is put at its first command
            self._rest_at(q)
        # the time law: the servos' targets move from where they are to the command along a
        # smooth step at most JOINT_SPEED fast, so that no torque saturates on the way
        start, goal = w.data.ctrl[:N_JOINTS].copy(), w.hinge_angles(q)
        n = max(1, int(np.ceil(np.abs(goal - start).max() / JOINT_SPEED / TIMESTEP * 1.5)))
        touched: dict[tuple[str, str], float] = {}
        for k in range(1, n + 1):
            t = k / n
            w.data.ctrl[:N_JOINTS] = start + (3 * t * t - 2 * t ** 3) * (goal - start)
            mujoco.mj_step(w.model, w.data)
            self._touching(touched)
        steps, most = n, n + int(SETTLE_MAX_S / TIMESTEP)
        while steps < most:
            mujoco.mj_step(w.model, w.data, STEP_CHUNK)
            steps += STEP_CHUNK
            self._touching(touched)
            if np.abs(w.data.qvel[:N_JOINTS]).max() < SETTLED_RAD_S and np.abs(
                    w.data.qpos[:N_JOINTS] - w.data.ctrl[:N_JOINTS]).max() < 1e-9:
                break
        self.settle_steps = steps
        self.contacts += [(self._movements, a, b, f) for (a, b), f in sorted(touched.items())]
        return self._observed(q, w.tool_pose())

    def _resting_pose(self) -> np.ndarray:
        """The engine's tool pose (4, 4) where the arm has settled."""
        return self.world.tool_pose()

    def _touching(self, touched: dict[tuple[str, str], float]) -> None:
        """The engine's contacts now (the arm's geoms touch only obstacles): per pair of
        geom names the largest normal force, into ``touched``."""
        import mujoco

        m, d = self.world.model, self.world.data
        f6 = np.zeros(6)
        for i in range(d.ncon):
            c = d.contact[i]
            mujoco.mj_contactForce(m, d, i, f6)
            key = tuple(sorted((mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, int(c.geom1)),
                                mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, int(c.geom2)))))
            touched[key] = max(touched.get(key, 0.0), abs(float(f6[0])))

    def change_drift(self, deformation: Any) -> None:
        """The arm's drift changes (a grown link): the physics model is made anew for it."""
        super().change_drift(deformation)
        self.world = PhysicsWorld(self.robot, self.world.scene, deformation)
        if self._q is not None:
            self._rest_at(self._q)

    def replay(self, q: np.ndarray) -> None:
        """A movement an earlier run made: counted as the kinematic arm does, the engine's
        arm put where it rests."""
        super().replay(q)
        assert self._q is not None
        self._rest_at(self._q)
