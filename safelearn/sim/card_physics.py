"""Card tasks played in MuJoCo (sim/physics.py): the servoed arm follows a task's joint path,
the card meets the guides with friction, and what it met is measured.

The card is held rigidly by the gripper (a geom of the flange: no slip in the grasp). Each
waypoint of the path is reached in SEGMENT_S along the straight joint motion, the servos
following the commanded angles (the drift's joint map applied: PhysicsWorld.hinge_angles),
then the arm settles for SETTLE_S. Measured at every step: the normal forces of the card's
contacts with its slot's two guides, and of every other contact of the arm, the gripper or
the card with anything; at the end, how deep the card's front edge reached along the
slot's axis beside the task's own depth. A task **jams** when the card ends more than
JAM_SHORT short of the depth asked with a guide force above JAM_FORCE_N.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from ..deformation import Deformation
from ..robot import N_JOINTS, Robot
from ..tasks import CardPhysics, CardTask
from .physics import TIMESTEP, PhysicsWorld

SEGMENT_S = 0.05  # s from one waypoint to the next
SETTLE_S = 0.2  # s the arm is left to settle at the end
JAM_SHORT = 1e-3  # m: a card this much short of its depth with the force below is jammed
JAM_FORCE_N = 5.0  # N
SERIES_EVERY = 10  # steps between the samples of the time series kept


def play_task(world: PhysicsWorld, task: CardTask, q: np.ndarray) -> CardPhysics:
    """Play the joint path ``q`` (k, 6) rad (commanded joints, one per waypoint of
    ``task``) on ``world``'s servoed arm (the module docstring)."""
    import mujoco

    m, d = world.model, world.data
    q = np.asarray(q, dtype=float).reshape(-1, N_JOINTS)
    mujoco.mj_resetData(m, d)
    d.qpos[:N_JOINTS] = world.hinge_angles(q[0])
    d.ctrl[:N_JOINTS] = d.qpos[:N_JOINTS]
    mujoco.mj_forward(m, d)
    card = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "tool_card")
    guides = {mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, g) for g in task.guides}
    steps = max(1, int(round(SEGMENT_S / TIMESTEP)))
    settle = int(round(SETTLE_S / TIMESTEP))
    goal = task.poses[-1]
    axis = goal[:3, 2]  # the card goes in along the tool's z axis
    f6 = np.zeros(6)
    guide_peak = other_peak = guide_sum = 0.0
    guide_steps = other_steps = 0
    series: list[list[float]] = []
    plan = [(q[k] + (q[k + 1] - q[k]) * (j + 1) / steps) for k in range(len(q) - 1)
            for j in range(steps)] + [q[-1]] * settle
    depth = float("nan")
    for n, target in enumerate(plan):
        d.ctrl[:N_JOINTS] = world.hinge_angles(target)
        mujoco.mj_step(m, d)
        g_force = o_force = 0.0
        for i in range(d.ncon):
            c = d.contact[i]
            mujoco.mj_contactForce(m, d, i, f6)
            pair = {int(c.geom1), int(c.geom2)}
            if card in pair and pair & guides:
                g_force += abs(f6[0])
            else:
                o_force += abs(f6[0])
        if g_force > 0:
            guide_steps += 1
            guide_sum += g_force
        if o_force > 0:
            other_steps += 1
        guide_peak, other_peak = max(guide_peak, g_force), max(other_peak, o_force)
        tool = world.tool_pose()
        depth = float(task.depth[-1] + (tool[:3, 3] - goal[:3, 3]) @ axis)
        if n % SERIES_EVERY == 0:
            series.append([round((n + 1) * TIMESTEP, 4), round(depth * 1e3, 4),
                           round(g_force, 4)])
    short = task.depth[-1] - depth
    jammed = bool(short > JAM_SHORT and guide_peak > JAM_FORCE_N)
    return CardPhysics(task=task.name, depth_mm=depth * 1e3, depth_goal_mm=task.depth[-1] * 1e3,
                       peak_guide_force_n=guide_peak,
                       mean_guide_force_n=guide_sum / guide_steps if guide_steps else 0.0,
                       peak_other_force_n=other_peak, other_contact_steps=other_steps,
                       seated=bool(task.kind == "insert" and not jammed and short <= JAM_SHORT),
                       jammed=jammed, series=series)


def exact_joints(drift: Deformation | None, robot: Robot, T: np.ndarray, q0: np.ndarray,
                 iterations: int = 20) -> np.ndarray:
    """Commanded joints (k, 6) rad at which the drifted arm's tool is at ``T`` (k, 4, 4):
    Gauss-Newton on its forward kinematics (Deformation.fk; central differences) from
    ``q0`` (k, 6), the branch of ``q0``; simulation only (it knows the true drift). What a
    perfect IK would command, and with ``T`` offset, an IK off by that offset."""
    d = Deformation() if drift is None else drift

    def residual(q: np.ndarray) -> np.ndarray:
        Y = d.fk(robot, q)
        turn = Rotation.from_matrix(Y[:, :3, :3] @ np.swapaxes(T[:, :3, :3], 1, 2))
        return np.concatenate([Y[:, :3, 3] - T[:, :3, 3], turn.as_rotvec()], axis=1)

    q = np.array(q0, dtype=float).reshape(-1, N_JOINTS)
    h = 1e-7
    for _ in range(iterations):
        r = residual(q)
        if np.abs(r).max() < 1e-12:
            break
        J = np.stack([(residual(q + h * e) - residual(q - h * e)) / (2 * h)
                      for e in np.eye(N_JOINTS)], axis=2)
        q = q - np.linalg.solve(J, r[..., None])[..., 0]
    return q
