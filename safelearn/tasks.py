"""Card insert/extract tasks of a scene's rack, the watch of their readings and the record
of a task run (their simulation on the drifted arm is ``sim.tasks``).

Each slot has an ``insert`` (from an approach pose in front of the slot, a straight
insertion to full depth) and an ``extract`` (the reverse), as sequences of tool
(finger-tip) poses every ``step`` along the slot axis. Tolerances come from the slot
clearance c: the card may be off by ``lateral`` at the tool point and turned by
``angular``, with lateral + angular * (card front lever) <= c, so that even its front
edge stays inside the play of the slot.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from .errors import SafelearnError
from .fileio import Fields, JsonResult, load_json_object, write_atomic
from .robot import Robot
from .rotation import geodesic
from .safety.collision import CollisionModel
from .safety.scene import NO_TASKS, Scene

APPROACH = 0.020  # m: card front edge this far before the slot face at the approach pose
STEP = 0.005  # m between waypoints


@dataclass(frozen=True, eq=False)
class CardTask:
    """``poses`` (k, 4, 4): tool poses in the robot base frame, in order; ``depth`` (k,) m:
    how far the card's front edge is inside the slot (negative: in front of it);
    ``lateral_tol`` m and ``angular_tol`` rad; ``lever`` m: card front edge ahead of the
    tool point; ``guides``: names of the two guides around the slot."""

    name: str
    slot: int
    kind: str
    poses: np.ndarray
    depth: np.ndarray
    lateral_tol: float
    angular_tol: float
    lever: float
    guides: tuple[str, str]


def card_lever(scene: Scene) -> float:
    """Distance from the tool point to the card's front edge along the tool z axis (m)."""
    card = next((s for s in scene.tool_shapes if s.name == "card"), None)
    if card is None:
        raise SafelearnError(f"scene {scene.name!r} has no tool shape named 'card'")
    return float(card.pose[2, 3] + card.size[2] / 2 - scene.tcp[2])


@dataclass(frozen=True)
class TaskRun(JsonResult):
    """A task's joints run on the simulated drifted arm: worst ``lateral_mm`` and
    ``angular_rad`` error of the card against the slot axis beside their tolerances, the
    smallest real distance of the card to its slot's guides and of the arm and gripper to
    everything (mm), ``success`` (no contact anywhere and both errors within the
    tolerances) and, when known, whether the task had been ``certified``; when the
    executor watched the readings, whether anything was touched (``contact``) and where
    and why it stopped the task (``stopped_at`` waypoint, ``stop_reason``)."""

    task: str
    success: bool
    lateral_mm: float
    angular_rad: float
    lateral_tol_mm: float
    angular_tol_rad: float
    card_to_guides_min_mm: float
    arm_min_clearance_mm: float
    certified: bool | None = field(default=None, metadata={"omit_none": True})
    stopped_at: int | None = field(default=None, metadata={"omit_none": True})
    stop_reason: str | None = field(default=None, metadata={"omit_none": True})
    contact: bool | None = field(default=None, metadata={"omit_none": True})
    faulted: bool | None = field(default=None, metadata={"omit_none": True})

    @property
    def touched(self) -> bool:
        """It touched something (without the watch: it failed)."""
        return self.contact if self.contact is not None else not self.success

    @property
    def false_certificate(self) -> bool:
        """Certified, yet it failed with no injected fault acting on it: it touched
        something, missed its tolerances, or a reading left its certified bound (the
        watch stopped it). What a rehearsed fault does is counted as ``contacts``."""
        return bool(self.certified) and not self.faulted and not self.success

    def text(self) -> str:
        cert = "" if self.certified is None else (", certified" if self.certified
                                                  else ", not certified")
        if self.stopped_at is not None:
            cert += f", STOPPED at waypoint {self.stopped_at}: {self.stop_reason}"
        return (f"{self.task:<16} {'success' if self.success else 'FAILURE':<8} lateral "
                f"{self.lateral_mm:.3g} mm (tol {self.lateral_tol_mm:.3g}), angular "
                f"{self.angular_rad:.2g} rad (tol {self.angular_tol_rad:.2g}), card to guides "
                f"{self.card_to_guides_min_mm:.3g} mm{cert}")


@dataclass(frozen=True)
class CardPhysics(JsonResult):
    """One task played with physics: the depth the card's front edge reached and the depth
    asked (mm), the peak and mean normal force on the slot's guides (N, the mean over the
    steps with contact), the peak force and the number of steps of any other contact (the
    arm, the gripper or the card against anything else), ``seated`` (an insert that reached
    its depth without jamming), ``jammed``, and the time series (s, depth mm, guide N)."""

    task: str
    depth_mm: float
    depth_goal_mm: float
    peak_guide_force_n: float
    mean_guide_force_n: float
    peak_other_force_n: float
    other_contact_steps: int
    seated: bool
    jammed: bool
    series: list = field(default_factory=list, repr=False)

    def text(self) -> str:
        reached = abs(self.depth_mm - self.depth_goal_mm) <= 1.0
        state = "JAMMED" if self.jammed else ("seated" if self.seated else
                                              "out" if reached and self.depth_goal_mm <= 0
                                              else "short")
        return (f"{self.task:<16} {state:<7} depth {self.depth_mm:.2f} mm (asked "
                f"{self.depth_goal_mm:.2f}), guides peak {self.peak_guide_force_n:.3g} N / "
                f"mean {self.mean_guide_force_n:.3g} N, other contacts "
                f"{self.other_contact_steps} steps (peak {self.peak_other_force_n:.3g} N)")

    @classmethod
    def from_json(cls, f: Fields) -> CardPhysics:
        nums = {k: f.number(k) for k in ("depth_mm", "depth_goal_mm")}
        nums.update({k: f.number(k, low=0) for k in ("peak_guide_force_n", "mean_guide_force_n",
                                                    "peak_other_force_n")})
        series = f.data.get("series", [])
        if not isinstance(series, list) or not all(
                isinstance(x, list) and len(x) == 3 for x in series):
            raise f.error("series", "must be a list of [s, depth mm, guide N]")
        return cls(task=f.string("task"), **nums,
                   other_contact_steps=int(f.number("other_contact_steps", low=0)),
                   seated=_flag(f, "seated"), jammed=_flag(f, "jammed"), series=series)


def physics_counts(played: Sequence[CardPhysics]) -> dict[str, Any]:
    """What tasks played with physics came to: the ``inserts`` among them, those
    ``seated``, the tasks ``jammed``, the ``peak_guide_n`` (N) and the tasks that
    ``touched`` anything but their guides."""
    inserts = [p for p in played if p.depth_goal_mm > 0]
    return {"inserts": len(inserts), "seated": sum(p.seated for p in inserts),
            "jammed": sum(p.jammed for p in played),
            "peak_guide_n": max((p.peak_guide_force_n for p in played), default=0.0),
            "touched": sum(p.other_contact_steps > 0 for p in played)}


@dataclass(frozen=True)
class SimulationSummary(JsonResult):
    """Counts over the simulated tasks: a false certificate is certified yet failed with no
    injected fault acting on it (TaskRun.false_certificate); ``contacts`` and ``stopped``
    count the tasks that touched something and those the watch stopped."""

    tasks: int
    succeeded: int
    certified: int
    false_certificates: int
    contacts: int = 0
    stopped: int = 0


@dataclass(frozen=True)
class SimulationResult(JsonResult):
    """What ``safelearn simulate`` writes (SIM.json): the run, the scene, the deformation
    file of the simulated arm, the counts and one :class:`TaskRun` per task."""

    run_dir: str
    scene: str
    deformation: str | None
    summary: SimulationSummary
    results: tuple[TaskRun, ...]
    #: the certified tasks played with physics (``simulate --physics``: sim/card_physics.py)
    physics: tuple[CardPhysics, ...] | None = field(default=None, metadata={"omit_none": True})

    @classmethod
    def of(cls, run_dir: str, scene: str, deformation: str | None,
           results: list[TaskRun], physics: list[CardPhysics] | None = None,
           ) -> SimulationResult:
        summary = SimulationSummary(
            tasks=len(results), succeeded=sum(r.success for r in results),
            certified=sum(bool(r.certified) for r in results),
            false_certificates=sum(r.false_certificate for r in results),
            contacts=sum(r.touched for r in results if r.contact is not None),
            stopped=sum(r.stopped_at is not None for r in results))
        return cls(run_dir, scene, deformation, summary, tuple(results),
                   None if physics is None else tuple(physics))

    def text(self) -> str:
        s = self.summary
        worst = max((r.lateral_mm for r in self.results), default=float("nan"))
        lines = [r.text() for r in self.results]
        if self.physics is not None:
            c = physics_counts(self.physics)
            lines += ["with physics (MuJoCo):"] + [f"  {p.text()}" for p in self.physics] + [
                f"physics: {c['seated']}/{c['inserts']} cards seated, {c['jammed']} jammed, "
                f"peak guide force {c['peak_guide_n']:.3g} N, {c['touched']} tasks touched "
                "something else"]
        return "\n".join(lines + [
            f"{s.succeeded}/{s.tasks} tasks succeeded on the drifted arm (worst lateral error "
            f"{worst:.3g} mm); {s.false_certificates} false certificates"
            + (f"; {s.stopped} stopped by the watch" if s.stopped else "")
            + (f"; {s.contacts} touched something" if s.contacts else "")])

    def save(self, path: str | Path) -> Path:
        return write_atomic(path, json.dumps(self.to_json(), indent=1) + "\n")

    @classmethod
    def load(cls, path: str | Path) -> SimulationResult:
        """Read and validate a SIM.json."""
        f = Fields(load_json_object(path), path)
        results = []
        for rf in f.mappings("results", "task results", required=True):
            nums = {k: rf.number(k, low=0) for k in ("lateral_mm", "angular_rad",
                                                     "lateral_tol_mm", "angular_tol_rad",
                                                     "card_to_guides_min_mm",
                                                     "arm_min_clearance_mm")}
            results.append(TaskRun(
                task=rf.string("task"), success=_flag(rf, "success"),
                certified=_flag(rf, "certified") if rf.has("certified") else None,
                stopped_at=int(rf.number("stopped_at", low=0)) if rf.has("stopped_at")
                else None, stop_reason=rf.string("stop_reason") if rf.has("stop_reason")
                else None, contact=_flag(rf, "contact") if rf.has("contact") else None,
                faulted=_flag(rf, "faulted") if rf.has("faulted") else None, **nums))
        deformation = f.data.get("deformation")
        if deformation is not None and not isinstance(deformation, str):
            raise f.error("deformation", "must be a path or null")
        run_dir = f.data.get("run_dir", "")
        if not isinstance(run_dir, str):
            raise f.error("run_dir", "must be a string")
        physics = None if f.data.get("physics") is None else [
            CardPhysics.from_json(pf) for pf in f.mappings("physics", "tasks played with physics")]
        return cls.of(run_dir, f.string("scene"), deformation, results, physics)


def _flag(f: Fields, key: str) -> bool:
    value = f.data.get(key)
    if not isinstance(value, bool):
        raise f.error(key, "must be true or false")
    return value


def select_tasks(scene: Scene, names: list[str] | None) -> list[CardTask]:
    """The scene's card tasks, or those named (refusing unknown names)."""
    tasks = card_tasks(scene)
    if not tasks:
        raise SafelearnError(f"scene {scene.name!r} defines no card tasks (no rack/tasks)")
    if not names:
        return tasks
    known = {t.name: t for t in tasks}
    missing = [n for n in names if n not in known]
    if missing:
        raise SafelearnError(f"unknown task(s) {missing}; the scene has {sorted(known)}")
    return [known[n] for n in names]


def card_tasks(scene: Scene) -> list[CardTask]:
    """Insert and extract tasks for every slot of the scene's rack."""
    rack = scene.rack
    if rack is None or scene.tasks is NO_TASKS:
        return []
    spec = scene.tasks
    lever = card_lever(scene)
    inv_base = np.linalg.inv(scene.base)
    sx = spec.card_side
    R = np.column_stack([[sx, 0, 0], [0, 0, -sx], [0, 1, 0]])  # tool z along +y (into the slot)
    depths = np.arange(-APPROACH, spec.depth + 1e-9, STEP)
    out = []
    for k, x in enumerate(rack.slot_x()):
        T = np.tile(np.eye(4), (len(depths), 1, 1))
        T[:, :3, :3] = R
        T[:, :3, 3] = rack.front + np.array([x, 0.0, 0.0]) + np.outer(depths - lever, [0, 1, 0])
        T = inv_base @ T
        guides = (f"rack_guide_{k}", f"rack_guide_{k + 1}")
        for kind, order in (("insert", slice(None)), ("extract", slice(None, None, -1))):
            out.append(CardTask(f"{kind}_slot{k}", k, kind, T[order].copy(), depths[order].copy(),
                                spec.lateral_tol, spec.angular_tol, lever, guides))
    return out


class Guided(Protocol):
    """What a task's collision model needs of it: the guides of the slot its card is in."""

    @property
    def guides(self) -> tuple[str, str]: ...


def task_collision_model(robot: Robot, scene: Scene, task: Guided, tool_bound: float,
                         tool_pose: Callable[[np.ndarray], np.ndarray] | None = None,
                         own_slot: bool = False) -> CollisionModel:
    """The collision model for a task: the task margin everywhere (the rack is the goal
    now); the arm's links where the nominal model puts them, with the prior's drift
    bound; the gripper and card where ``tool_pose`` (n, 6) -> (n, 4, 4) (the learned
    model's tool-point pose) puts them, with ``tool_bound``; and no check of the card
    against the guides of its own slot (with ``own_slot``, those too: a motion between
    tasks)."""
    tscene = replace(scene, margin=scene.tasks.margin,
                     risk_zones=tuple(replace(z, margin=scene.tasks.margin)
                                      for z in scene.risk_zones))
    exclude = frozenset() if own_slot else frozenset(("tool_card", g) for g in task.guides)
    frame6 = None
    if tool_pose is not None:
        to_flange = np.eye(4)
        to_flange[:3, 3] = -scene.tcp

        def frame6(q: np.ndarray) -> np.ndarray:
            return tool_pose(q) @ to_flange

    return CollisionModel(robot, tscene, tool_bound=tool_bound, exclude=exclude,
                          tool_frame=frame6)


#: the most readings a task's watch averages at a waypoint (Watch.of_task)
MAX_READS = 16


@dataclass(frozen=True, eq=False)
class Watch:
    """What the executor expects at each waypoint of a task: the ``predicted`` tool poses
    (k, 4, 4) (the certified model's forward kinematics at the certified joints) and how
    far a reading may be from them: ``position_m`` (the certificate's bound plus 3 sigma
    of a reading's noise) and ``orientation_rad``. The one check of a task's readings,
    for ``simulate`` and ``operate`` alike."""

    predicted: np.ndarray
    position_m: float
    orientation_rad: float
    why: str = ""  # what set the bounds, when it is not the certificate (said in a breach)
    reads: int = 1  # readings averaged at each waypoint (their mean is what is watched)

    @classmethod
    def of_task(cls, predicted: np.ndarray, task: CardTask, bound_pos: float,
                bound_ori: float, noise_pos: float, noise_ori: float = 0.0) -> Watch:
        """The watch of a certified ``task``: a reading may be off the ``predicted`` poses
        by the certificate's bound plus what its noise may add (``bound_pos`` + ``noise_pos``
        m, ``bound_ori`` + ``noise_ori`` rad), and never by more than the task's tolerance
        leaves after that noise (``lateral_tol - noise_pos``, ``angular_tol -
        noise_ori``): a reading inside the watch then shows the tool within the tolerance
        (the true tool is at most its noise from the reading), so a tool off by more than
        the tolerance is stopped whatever the certificate says. Where one reading's noise
        leaves less room than that (bound + 2 noise above the tolerance), the mean of
        ``reads`` readings at each waypoint is watched, its noise noise / sqrt(reads), the
        fewest that leave the room (at most MAX_READS); a noise that leaves no room even so
        stops the task at its first waypoint."""
        reads = 1
        for tol, b, n in ((task.lateral_tol, bound_pos, noise_pos),
                          (task.angular_tol, bound_ori, noise_ori)):
            if n > 0 and b + 2 * n > tol:
                need = MAX_READS if tol <= b else int(np.ceil((2 * n / (tol - b)) ** 2))
                reads = max(reads, min(need, MAX_READS))
        n_pos, n_ori = noise_pos / np.sqrt(reads), noise_ori / np.sqrt(reads)
        pos = min(bound_pos + n_pos, max(task.lateral_tol - n_pos, 0.0))
        ori = min(bound_ori + n_ori, max(task.angular_tol - n_ori, 0.0))
        why = []
        mean = f" (the mean of {reads} readings)" if reads > 1 else ""
        if pos < bound_pos + n_pos:
            why.append(f"the {task.lateral_tol * 1e3:.2f} mm tolerance less the reading's "
                       f"noise {n_pos * 1e3:.3f} mm{mean}")
        if ori < bound_ori + n_ori:
            why.append(f"the {task.angular_tol:.2g} rad tolerance less the reading's noise "
                       f"{n_ori:.2g} rad{mean}")
        return cls(predicted, pos, ori, "; ".join(why), reads)

    def breach(self, k: int, position: np.ndarray, rotation: np.ndarray, where: str = "",
               ) -> tuple[float, str] | None:
        """The reading at waypoint ``k`` (``position`` (3,) m, ``rotation`` (3, 3)) against
        the prediction there: None inside the watch's bounds, else how far outside (the
        larger of the two distances over its bound) and why (``where``: said after "the
        reading")."""
        dpos = float(np.linalg.norm(np.asarray(position) - self.predicted[k, :3, 3]))
        dori = float(geodesic(np.asarray(rotation)[None], self.predicted[k:k + 1, :3, :3])[0])
        if dpos <= self.position_m and dori <= self.orientation_rad:
            return None
        def over(d: float, b: float) -> float:  # a bound of 0 (no room): any reading
            return d / b if b > 0 else np.inf

        return (max(over(dpos, self.position_m), over(dori, self.orientation_rad)),
                f"the {'reading' if self.reads == 1 else f'mean of {self.reads} readings'}"
                f"{where} is {dpos * 1e3:.3f} mm / {dori:.2g} rad from the "
                f"certified model's prediction (at most {self.position_m * 1e3:.3f} mm / "
                f"{self.orientation_rad:.2g} rad{': ' + self.why if self.why else ''})")
