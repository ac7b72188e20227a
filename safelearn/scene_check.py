"""Can this robot do this scene's work? ``safelearn check-scene SCENE --robot R``.

Before anything moves: the home pose is inside the limits and free with the scene's margin
(and the prior's drift bound), and every waypoint of every card task is reached by the
nominal IK inside the robot's workspace box (the box a campaign learns the IK over: a task
outside it cannot be certified), away from the singularities the certificates refuse, and
collision-free with the task margin for an exactly known tool (a certificate then adds
the learned model's bound). Where a task fails, the rack is tried shifted along x, y and z
(50 mm steps, up to 400 mm) and the smallest shift that makes every task pass is given as
what to move. ``plan`` and ``relearn`` run the check first (without the search).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from .analytic import ClosedForm, analytic_ik
from .certificates import MIN_SIN_Q5, MIN_WRIST_SV
from .errors import SafelearnError
from .fileio import JsonResult
from .learners.nominal import nominal_ik
from .learners.solving import DecomposedIK
from .progress import phase
from .robot import DEG, MM, Robot
from .safety.collision import CollisionModel, obstacle_bounds
from .safety.scene import Scene
from .safety.scene_parts import shape_bounds
from .tasks import CardTask, card_tasks, task_collision_model

SHIFTS_MM = (50, 100, 150, 200, 250, 300, 350, 400)


@dataclass(frozen=True)
class TaskCheck(JsonResult):
    """One task: ``ok``, or ``problem`` (the first thing that fails, in words)."""

    task: str
    ok: bool
    problem: str = ""


@dataclass(frozen=True)
class SceneCheck(JsonResult):
    """The check of a robot in a scene: ``home_ok`` / ``home_problem``, each task's
    :class:`TaskCheck`, and ``suggestion``: what to move (None when all is well or nothing
    was searched)."""

    scene: str
    robot: str
    home_ok: bool
    home_problem: str
    tasks: tuple[TaskCheck, ...]
    suggestion: str | None = None

    @property
    def ok(self) -> bool:
        return self.home_ok and all(t.ok for t in self.tasks)

    def text(self) -> str:
        lines = [f"{self.robot} in scene {self.scene}: home "
                 + ("ok" if self.home_ok else f"REFUSED: {self.home_problem}")]
        bad = [t for t in self.tasks if not t.ok]
        if self.tasks:
            lines.append(f"card tasks: {len(self.tasks) - len(bad)}/{len(self.tasks)} reachable "
                         "inside the workspace box, away from singularities and collision-free")
        lines += [f"  {t.task}: {t.problem}" for t in bad]
        if self.suggestion:
            lines.append(f"what to move: {self.suggestion}")
        return "\n".join(lines)

    def first_problem(self) -> str:
        if not self.home_ok:
            return f"the home pose of {self.robot}: {self.home_problem}"
        t = next(t for t in self.tasks if not t.ok)
        return f"{t.task}: {t.problem}"


def _home(robot: Robot, scene: Scene) -> tuple[bool, str]:
    home = robot.home
    if not robot.within_limits(home[None])[0]:
        return False, "outside the joint limits"
    model = CollisionModel(robot, scene)
    if model.is_free(home[None])[0]:
        return True, ""
    names = [o.name for o in scene.obstacles]
    dist = {n: float(model.near_obstacle(home[None], (n,))[0]) for n in names}
    near = min(dist, key=dist.__getitem__) if dist else None
    if near is not None and dist[near] < scene.margin_of(near) + 0.1:
        return False, (f"not free with the margin: {dist[near] * 1e3:.0f} mm from {near} "
                       "(choose another home_deg for this robot)")
    return False, "not free with the margin (the arm against itself): choose another home_deg"


def _task(robot: Robot, scene: Scene, task: CardTask, ik: DecomposedIK) -> TaskCheck:
    # where the closed form says a waypoint is out of reach it is (every branch; the IK's
    # search on the same nominal functions finds no other), in milliseconds
    reached = analytic_ik(robot, task.poses)[1] if ClosedForm.of(robot) is not None else None
    if reached is not None and not reached.all():
        bad = np.flatnonzero(~reached)
        return TaskCheck(task.name, False, f"{bad.size} of {len(reached)} waypoints unreachable "
                         f"inside the workspace box (first: waypoint {bad[0]})")
    sol = ik.solve(task.poses)
    q = sol.q
    bad = np.flatnonzero(~sol.ok)
    if bad.size:
        return TaskCheck(task.name, False, f"{bad.size} of {len(q)} waypoints unreachable inside "
                         f"the workspace box (first: waypoint {bad[0]})")
    if not robot.within_limits(q).all():
        return TaskCheck(task.name, False, "a waypoint is outside the joint limits")
    sin5 = float(np.abs(np.sin(q[:, 4])).min())
    if sin5 < MIN_SIN_Q5:
        return TaskCheck(task.name, False, f"near the wrist singularity (|sin q5| = {sin5:.3f})")
    _, J = ik.nominal_f.value_and_jacobian(q[:, :3], np.arange(3))
    sv = float(np.linalg.svd(J, compute_uv=False)[:, -1].min())
    if sv < MIN_WRIST_SV:
        return TaskCheck(task.name, False, f"near a shoulder/elbow singularity (sigma_min = "
                         f"{sv:.3f} m/rad)")
    cm = task_collision_model(robot, scene, task, tool_bound=0.0, tool_pose=robot.fk)
    checks = [cm.validate_segment(a, b) for a, b in zip(q[:-1], q[1:], strict=True)]
    if not all(c.free for c in checks):
        worst = min(c.min_surplus for c in checks)
        return TaskCheck(task.name, False, f"the path comes {-worst * 1e3:.1f} mm inside the task "
                         "margin (plus the links' drift bound) of the scene")
    return TaskCheck(task.name, True)


def _tasks(robot: Robot, scene: Scene) -> list[TaskCheck]:
    ik = nominal_ik(robot)
    return [_task(robot, scene, t, ik) for t in card_tasks(scene)]


def rack_shifted(scene: Scene, shift: np.ndarray) -> Scene:
    """The scene with its rack (boxes, or the rack_* obstacles) moved by ``shift`` (3,) m."""
    assert scene.rack is not None  # only a scene with a rack (and its tasks) moves it
    rack = replace(scene.rack, front=scene.rack.front + shift)
    moved = []
    for o in scene.obstacles:
        if o.name.startswith("rack_"):
            P = o.pose.copy()
            P[:3, 3] += shift
            o = replace(o, pose=P)
        moved.append(o)
    return replace(scene, rack=rack, obstacles=tuple(moved))


def check_scene(robot: Robot, scene: Scene, suggest: bool = True,
                progress: object = None) -> SceneCheck:
    """The check of the module docstring for the nominal ``robot`` (its own, not yet the
    scene's mission robot) in ``scene``; with ``suggest``, the search for what to move
    (``progress``: a :class:`~safelearn.progress.Progress` its phase is shown on)."""
    mrobot = scene.mission_robot(robot)
    home_ok, home_problem = _home(mrobot, scene)
    tasks = _tasks(mrobot, scene)
    suggestion = None
    if suggest and not all(t.ok for t in tasks):
        suggestion = _suggest(mrobot, scene, progress)
    return SceneCheck(scene.name, robot.name, home_ok, home_problem, tuple(tasks), suggestion)


def _suggest(robot: Robot, scene: Scene, progress: object = None) -> str:
    """The smallest shift of the rack along one axis that makes every task pass and keeps
    the rack clear of the other obstacles; each shift is first tried cheaply (every
    waypoint solved inside the limits, in one batch), then task by task, stopping at the
    first that fails."""
    ik = nominal_ik(robot)
    shifts = [(mm, axis, sign) for mm in SHIFTS_MM for axis in range(3) for sign in (1, -1)]
    with phase(progress, "searching where to move the rack", len(shifts), "shifts") as tick:
        for n, (mm, axis, sign) in enumerate(shifts):
            tick(n + 1)
            shift = np.zeros(3)
            shift[axis] = sign * mm * MM
            moved = rack_shifted(scene, shift)
            if not _placed(scene, moved) or not _reachable(robot, moved, ik):
                continue
            if all(_task(robot, moved, t, ik).ok for t in card_tasks(moved)):
                assert scene.rack is not None  # rack_shifted moved it
                to = (scene.rack.front + shift) / MM
                return (f"move the rack {sign * mm:+d} mm along {'xyz'[axis]} (front_mm "
                        f"[{to[0]:.0f}, {to[1]:.0f}, {to[2]:.0f}]): every task then passes, "
                        "and the rack stays clear of the other obstacles")
    mid = (robot.ws_lower + robot.ws_upper) / 2
    tip = (scene.base @ robot.fk(mid[None])[0])[:3, 3] / MM
    return (f"no shift of the rack up to {SHIFTS_MM[-1]} mm along one axis makes every task "
            f"pass with the rack clear of the other obstacles: place the slots where the arm "
            f"reaches inside its workspace box (its tool point at the box's middle, q = "
            f"{np.round(mid / DEG).astype(int).tolist()} deg, is at [{tip[0]:.0f}, "
            f"{tip[1]:.0f}, {tip[2]:.0f}] mm in the module)")


def _reachable(robot: Robot, scene: Scene, ik: DecomposedIK) -> bool:
    """Every waypoint of every task reached inside the workspace box and the joint limits
    (one batch: the cheap part of the task checks). Where the robot has a closed form it
    says so in milliseconds (every branch; the IK's search on the same nominal functions
    finds no other); else the nominal IK itself."""
    T = np.concatenate([t.poses for t in card_tasks(scene)])
    if ClosedForm.of(robot) is not None:
        q, ok = analytic_ik(robot, T)
        return bool(ok.all()) and bool(robot.within_limits(q).all())
    sol = ik.solve(T)
    return bool(sol.ok.all()) and bool(robot.within_limits(sol.q).all())


def _placed(scene: Scene, moved: Scene) -> bool:
    """The moved rack stays inside the module (the box around the other obstacles) and
    comes no deeper into any other obstacle's margin than where it was (a rack against a
    wall may stay against it, not go into it): by their axis-aligned boxes, so a move into
    a wall, or through one out of the module, is refused, never advised."""
    others = [obstacle_bounds(o) for o in scene.obstacles if not o.name.startswith("rack_")]

    def rack(sc: Scene) -> list[tuple[np.ndarray, np.ndarray]]:
        return [shape_bounds(o) for o in sc.obstacles if o.name.startswith("rack_")
                and o.kind in ("box", "mesh")]

    def depth(a: tuple[np.ndarray, np.ndarray], b: tuple[np.ndarray, np.ndarray]) -> float:
        m = scene.margin  # how far a comes into b's margin along its shallowest axis
        return float(max(0.0, np.min(np.minimum(a[1] + m, b[1]) - np.maximum(a[0] - m, b[0]))))

    before, after = rack(scene), rack(moved)
    if not after:
        return True
    lo = np.min([b[0] for b in others], axis=0) if others else -np.inf
    hi = np.max([b[1] for b in others], axis=0) if others else np.inf
    if any(np.any(a[0] < lo) or np.any(a[1] > hi) for a in after):
        return False
    return all(depth(a1, b) <= depth(a0, b) + 1e-9
               for a0, a1 in zip(before, after, strict=True) for b in others)


#: (robot digest, scene digest) of the checks require_scene passed in this process
_PASSED: set[tuple[str, str]] = set()


def require_scene(robot: Robot, scene: Scene) -> None:
    """Refuse (one line) a robot that cannot do the scene's work, before anything moves
    (once per robot and scene in a process: the demo's check is relearn's)."""
    key = (robot.digest(), scene.digest)
    if key in _PASSED:
        return
    c = check_scene(robot, scene, suggest=False)
    if c.ok:
        _PASSED.add(key)
    else:
        raise SafelearnError(f"{robot.name} in scene {scene.name}: {c.first_problem()} "
                             f"(`safelearn check-scene {scene.name} --robot {robot.name}` says "
                             "what to move)")
