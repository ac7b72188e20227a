"""Card tasks run on the simulated drifted arm (simulation only: the true drift is known).

The card's real errors against the slot and its real distances to everything come from
the true arm; the watch of the readings is the controller's (:class:`~safelearn.tasks.Watch`).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from scipy.spatial.transform import Rotation

from ..deformation import Deformation
from ..robot import Robot
from ..rotation import geodesic
from ..safety.collision import CollisionModel
from ..safety.scene import Scene
from ..tasks import CardTask, TaskRun, Watch
from .audit import real_scene
from .faults import acting, reading_offset, reading_turn, slip, stalled

CAP_MM = 250.0  # what a clearance reads when nothing moved (the collision model's cap)




def simulate_task(task: CardTask, q: np.ndarray, robot: Robot, scene: Scene,
                  deformation: Deformation | None, substeps: int = 4,
                  faults: list | None = None, start: int = 0,
                  watch: Watch | None = None, noise: tuple[float, float] = (0.0, 0.0),
                  rng: np.random.Generator | None = None) -> TaskRun:
    """Run joint waypoints ``q`` (k, 6) on the simulated drifted arm.

    Returns the worst lateral and angular error of the card against the slot axis,
    the smallest real distance of the card to its slot's guides and of the arm and
    gripper to everything, and ``success``: no contact anywhere and both errors within
    the tolerances (a :class:`TaskRun`).

    With ``watch`` each waypoint's reading is compared with the prediction before the
    next waypoint is sent; one outside stops the task there (``stopped_at``), and only
    the motions made count. ``faults`` (faults.Fault; ``at`` counts the waypoints sent,
    this task's first being ``start``): ``slip`` (the joint really sits off from then
    on), ``outlier`` (that reading is off), ``stall`` (the arm does not answer: the
    task stops before that waypoint). ``noise``: each watched reading's noise, std of the
    position per axis (m) and of the rotation vector per axis (rad), drawn from ``rng``
    (as the campaign's sensor reads: sim/arm.py).
    """
    rng = np.random.default_rng(0) if rng is None else rng
    faults = faults or []
    real = robot if deformation is None else deformation.apply(robot)
    k_last, stop, reason = len(q) - 1, None, ""
    slips = np.zeros((len(q), 6))
    hits = {w for w in range(len(q)) if acting(faults, start + w)}
    for w in range(len(q)):
        g = start + w
        slips[w] = slip(faults, g)
        if stalled(faults, g):
            k_last, stop, reason = w - 1, w, f"the arm did not answer waypoint {w}"
            break
        if watch is None:
            continue
        qr = robot.held_joints(q[w:w + 1] + slips[w])
        qr = qr if deformation is None else deformation.real_joints(qr)
        T = real.fk(qr)[0]
        m = watch.reads  # the mean of m readings at the waypoint
        X = T[:3, 3] + (rng.normal(0.0, noise[0], (m, 3)).mean(axis=0) if noise[0] > 0
                        else 0.0)
        R = (Rotation.from_rotvec(rng.normal(0.0, noise[1], (m, 3)).mean(axis=0)).as_matrix()
             @ T[:3, :3] if noise[1] > 0 else T[:3, :3])
        breach = watch.breach(w, X + reading_offset(faults, g), reading_turn(faults, g) @ R,
                              f" at waypoint {w}")
        if breach is not None:
            k_last, stop, reason = w, w, breach[1]
            break
    qs, sl = q[:k_last + 1], slips[:k_last + 1]
    if len(qs) == 0:  # nothing moved
        return TaskRun(task=task.name, success=False, lateral_mm=0.0, angular_rad=0.0,
                       lateral_tol_mm=task.lateral_tol * 1e3, angular_tol_rad=task.angular_tol,
                       card_to_guides_min_mm=CAP_MM, arm_min_clearance_mm=CAP_MM,
                       stopped_at=stop, stop_reason=reason or None, contact=False,
                       faulted=(0 in hits) if faults else None)
    t = np.linspace(0, 1, substeps + 1)[:-1]
    qr = qs + sl  # where the joints really go (a slip moves them during the motion to it)
    path = np.vstack([a + t[:, None] * (b - a) for a, b in zip(qr[:-1], qr[1:], strict=True)]
                     + [qr[-1:]])
    path = robot.held_joints(path)
    q_real = path if deformation is None else deformation.real_joints(path)
    exact = real_scene(scene, deformation)  # the real gripper and card at the real tool
    everything = CollisionModel(real, exact, exclude=frozenset(("tool_card", g)
                                                                for g in task.guides))
    d_all = everything.clearance(q_real)
    guides = replace(exact, obstacles=tuple(o for o in scene.obstacles if o.name in task.guides))
    card_only = CollisionModel(real, guides)
    card = [i for i, b in enumerate(card_only.bodies) if b.name == "tool_card"]
    d_card = card_only.clearance(q_real, np.array(card))
    T_real = real.fk(q_real)  # the real tool point (the deformation's tool)
    n_goal = len(qs)
    T_goal = np.repeat(task.poses[:n_goal], [substeps] * (n_goal - 1) + [1], axis=0)
    lateral, angular = lateral_angular(T_goal, T_real, task.lever)
    contact = bool(d_all.min() <= 0 or d_card.min() <= 0)
    success = bool(stop is None and not contact and lateral.max() <= task.lateral_tol
                   and angular.max() <= task.angular_tol)
    return TaskRun(task=task.name, success=success, lateral_mm=float(lateral.max() * 1e3),
                   angular_rad=float(angular.max()), lateral_tol_mm=task.lateral_tol * 1e3,
                   angular_tol_rad=task.angular_tol,
                   card_to_guides_min_mm=float(d_card.min() * 1e3),
                   arm_min_clearance_mm=float(d_all.min() * 1e3), stopped_at=stop,
                   stop_reason=reason or None, contact=contact,
                   faulted=(bool(hits & set(range(k_last + 1))) if faults else None))


def lateral_angular(T_goal: np.ndarray, T_real: np.ndarray, lever: float,
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Lateral error (m) of the tool point across the slot (the goal's x axis, the card's
    thickness direction) and angular error (rad, geodesic). (n, 4, 4) x2 -> (n,), (n,)."""
    d = T_real[:, :3, 3] - T_goal[:, :3, 3]
    lateral = np.abs(np.einsum("ni,ni->n", d, T_goal[:, :3, 0]))
    return lateral, geodesic(T_goal[:, :3, :3], T_real[:, :3, :3])
