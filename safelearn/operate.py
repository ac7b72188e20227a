"""``safelearn operate``: months of normal work, relearning on-line (online.py).

Each work cycle starts and ends at home and runs the scene's card tasks in order, each only
on a valid certificate. Every reading (at each waypoint and at every point of a motion
between tasks) is checked, in this order, before the next command:

1. against the prior's envelope around the nominal model (the scene's monitor): outside,
   the arm is beyond what the mission allows for at all: a protective stop (exit 3);
2. the innovation (the reading less the tracked model's prediction, whitened by the noise
   model) against the gate (online.GATE): beyond it, the reading is not absorbed;
3. at a task's waypoint, against the certified prediction within the certificate's bound
   plus the reading's noise (the watch of ``simulate``);
4. the CUSUM of the innovations against its calibrated threshold.

A reading that passes updates the tracked correction (unless ``--no-update``). One that
fails 2-4 is a *detection*: every certificate is withdrawn; the arm reads twice more where
it stands (the median of the three readings says how far off the model is there: one bad
reading does not decide it) and goes home: when the card is in a slot, out of it along the
shallower waypoints of the certified path it is on, then a motion home, each certified
with the certificate's bound plus that deviation (the card's own guides checked unless the
model, that far off, keeps it within the slot's play) and each reading held to it; where no
such motion is certified the arm stays where it is (a protective stop, exit 3). Then a
short targeted campaign runs: the probe's certified plan (RUN_DIR/probe/plan.json, far from
every obstacle, certified with the prior's bound), each pose read READS times, whose
readings fit the correction again (online.fit_correction: the repeats measure the noise, a
disagreeing reading or a lack of fit refuses it; the readings of its via points, checked by
the monitor like every reading, are not fitted: they may lie outside the grids the model
was learned on). When the fit explains them, every task is
certified again with the new correction (its own error term added) and the work goes on;
when it does not, the change is not an offset or a tool change: the tasks stay refused (a
full campaign, ``safelearn relearn``, is needed).

A task's certificate is also made again, before the task, when the tracked correction has
moved its predicted waypoints by more than REISSUE_M / REISSUE_RAD: a creeping drift is
followed by the commands, not only by the estimate. Motions between tasks are certified
with the task's bound plus twice the largest deviation of the last readings away from the
tasks' waypoints (the model's error there, seen), and every motion but a task's own path
(simulated with the task) is simulated on the real arm for contact.

The run journals every movement (OPS_DIR/journal.jsonl, fsync'ed) and resumes from it: the
readings journaled are replayed through the same logic (everything is a function of the
readings and the options), then the arm goes on. OPS_DIR/summary.json
(:class:`OperateSummary`), series.npz (per movement: the CUSUM statistic, the innovation's
size, the kind of movement) and operate.png (error and statistic against movements).
"""

from __future__ import annotations

import json
from collections import deque
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from .app import load_run
from .arm import Observation
from .bounds import validation_test
from .certificates import TOOL_EXTENT, Certificate, certify_task, run_digests
from .deformation import Deformation
from .errors import InputError, ProtectiveStop, SafelearnError
from .fileio import JsonResult, write_atomic
from .journal import Appender, read_lines, write_header
from .learners import DecomposedIK
from .online import (
    CUSUM_K,
    FALSE_ALARM_RATE,
    GATE,
    HIDE6,
    ORI_LEVER,
    WINDOW,
    Correction,
    Cusum,
    Tracker,
    calibrate,
    check_model,
    corrected,
    correction_bound,
    fit_correction,
    fit_tracker,
    jacobian,
    noise_scales,
    predict,
    prior_information,
    residuals,
    weak_directions,
)
from .probe import probe_plan
from .progress import Progress, phase
from .robot import DEG, Robot, load_robot
from .rotation import geodesic
from .rundir import JOURNAL, OPERATE_PNG, PLAN, REPORT_MD, SERIES, STOPPED, SUMMARY, probe_dir
from .safety.collision import CollisionModel
from .safety.monitor import Envelope, Stop
from .safety.scene import Scene
from .safety.traversal import PlanningFailed, load_plan, plan_detour
from .sim.arm import Noise, SimulatedArm
from .sim.audit import real_scene
from .sim.faults import Fault, FaultyArm, slip
from .sim.tasks import simulate_task
from .tasks import CardTask, TaskRun, Watch, card_tasks, task_collision_model

FORMAT = "safelearn-operate"
#: a task is certified again, before it runs, when the tracked correction has moved its
#: predicted tool point by more than this (m; the orientation by this over ORI_LEVER)
REISSUE_M = 2e-5
#: joint vectors this close (rad) are one place of the path (the retreat's loop erasure)
SAME_Q = 1e-6
#: the orientation's threshold of the same (rad)
REISSUE_RAD = 2e-5
#: each pose of the targeted campaign is read this many times (a bad reading then shows
#: against its twins, and each moves the fit a third as much)
READS = 3
#: readings at the ends of the motions between tasks (home, the tasks' first waypoints, via
#: points) whose deviations are the evidence such a motion is certified with (the last ones)
AWAY = 64
#: random joint vectors of the workspace box the model's error is measured at
EVAL_POSES = 500
KINDS = ("work", "transit", "retreat", "relearn")


@dataclass(frozen=True)
class OperateOptions:
    """What ``safelearn operate`` runs: ``cycles`` work cycles; the simulated arm's
    reading noise ``noise_mm`` (per position axis) and ``noise_rad`` (per rotation axis)
    and ``seed``; from cycle ``at_cycle`` on the arm is drifted
    by ``change`` (a jump); ``creep`` ((joint 0-5, rad per cycle), ...): that joint's
    encoder offset grows every cycle; ``faults`` rehearsed (CMD counts this run's
    movements); ``update``: absorb the readings of work (off: the correction changes only
    by the targeted campaigns)."""

    cycles: int
    noise_mm: float = 0.0
    noise_rad: float = 0.0
    seed: int = 0
    change: Deformation | None = None
    at_cycle: int | None = None
    creep: tuple[tuple[int, float], ...] = ()
    faults: tuple[Fault, ...] = ()
    update: bool = True

    def __post_init__(self) -> None:
        if self.cycles < 1:
            raise SafelearnError("--cycles must be at least 1")
        if (self.change is None) != (self.at_cycle is None):
            raise SafelearnError("--change and --at-cycle go together")
        if self.at_cycle is not None and not 0 <= self.at_cycle < self.cycles:
            raise SafelearnError(f"--at-cycle must be within 0-{self.cycles - 1}")
        for j, _ in self.creep:
            if not 0 <= j < 6:
                raise SafelearnError("--creep JOINT must be 1-6")

    def run(self, deformation: Deformation | None) -> dict:
        """What the journal's header holds of this run: a resume must be the same run."""
        return {"deformation": None if deformation is None else deformation.digest(),
                "change": None if self.change is None else self.change.digest(),
                "at_cycle": self.at_cycle, "creep": [[j, r] for j, r in self.creep],
                "noise_mm": self.noise_mm, "noise_rad": self.noise_rad, "seed": self.seed,
                "update": self.update,
                # the faults rehearsed, but a stall: the arm not answering is what a resume
                # waits past
                "faults": [[f.kind, f.at, [float(x) for x in f.value]] for f in self.faults
                           if f.kind != "stall"]}

    def drift_at(self, base: Deformation | None, cycle: int,
                 part: float = 0.0) -> Deformation | None:
        """The simulated arm's drift during ``cycle``, ``part`` (0-1) of the way through it
        (a creep grows steadily: by the task, not by the cycle)."""
        d = self.change if self.change is not None and cycle >= self.at_cycle else base
        t = cycle + part
        if not self.creep or t == 0:
            return d
        d = Deformation() if d is None else d
        offsets = d.joint_offsets.copy()
        for j, rate in self.creep:
            offsets[j] += rate * t
        return replace(d, joint_offsets=offsets)


@dataclass(frozen=True)
class Detection(JsonResult):
    """A flag: at ``movement`` (this run's count) in ``cycle``, by ``test`` (gate, watch or
    cusum) with its ``statistic`` (whitened: the innovation's size for the gate, the
    CUSUM's for cusum; the watch's distance over its bound); ``cause`` as the simulation
    knows it (change: the arm differs from what the model was last fitted to; fault: an
    injected fault acts; none: a false alarm) and ``readings_after_change`` (readings
    since the change began, None without one)."""

    movement: int
    cycle: int
    test: str
    statistic: float
    cause: str
    readings_after_change: int | None
    reason: str


@dataclass(frozen=True)
class OperateSummary(JsonResult):
    """OPS_DIR/summary.json (see the module docstring): counts, the detections, the model's
    error on the true arm over time (``error_over_time``: per cycle end and after each
    targeted campaign, mean and max position error (mm) at EVAL_POSES random joint vectors
    of the workspace and mean at the tasks' certified joints) and at the end."""

    run_dir: str
    scene: str
    cycles: int
    movements: int
    work_movements: int
    relearning_movements: int
    readings_absorbed: int
    detections: tuple[Detection, ...]
    false_alarms: int
    tasks_executed: int
    tasks_refused: int
    tasks_on_withdrawn_certificates: int
    tasks_stopped: int
    failed_tasks: int
    contacts: int
    contacts_between_tasks: int
    min_clearance_between_tasks_mm: float
    worst_lateral_mm: float
    final_error_mm: float
    final_error_max_mm: float
    final_task_error_mm: float
    error_over_time: tuple[dict, ...]
    certificates_withdrawn: int
    certificates_reissued: int
    targeted_campaigns: tuple[dict, ...]
    relearn_needed: str | None
    correction: dict
    cusum_threshold: float
    cusum_reference: float
    gate: float
    noise_model_mm: float
    design_false_alarms_per_1000: float
    options: dict = field(default_factory=dict)

    def text(self) -> str:
        d = self.detections
        first = (f"; first at movement {d[0].movement} (cycle {d[0].cycle}, {d[0].test}, "
                 f"{d[0].readings_after_change} readings after the change)"
                 if d and d[0].readings_after_change is not None else "")
        lines = [
            f"{self.cycles} work cycles in {self.scene}: {self.movements} movements "
            f"({self.work_movements} of work, {self.relearning_movements} retreating and "
            f"relearning)",
            f"tasks: {self.tasks_executed} executed, {self.tasks_refused} refused, "
            f"{self.tasks_stopped} stopped by a check, {self.failed_tasks} failed in simulation, "
            f"{self.tasks_on_withdrawn_certificates} on a withdrawn certificate; worst lateral "
            f"error {self.worst_lateral_mm:.3g} mm",
            f"detections: {len(d)} ({self.false_alarms} false alarms){first}",
            f"certificates withdrawn {self.certificates_withdrawn}, made again "
            f"{self.certificates_reissued}; targeted campaigns {len(self.targeted_campaigns)} "
            f"({sum(c['movements'] for c in self.targeted_campaigns)} movements)",
            f"model error on the true arm at the end: mean {self.final_error_mm:.3g} mm, max "
            f"{self.final_error_max_mm:.3g} mm over {EVAL_POSES} workspace poses; "
            f"{self.final_task_error_mm:.3g} mm at the tasks",
        ]
        if self.relearn_needed:
            lines.append(f"RELEARN NEEDED: {self.relearn_needed}")
        return "\n".join(lines)


class _Journal:
    """The movements of a run (OPS_DIR/journal.jsonl): a header, then one line per movement
    ``{m, q, position, rotation}``, each fsync'ed before the next command."""

    def __init__(self, path: Path, header: dict, resume: bool) -> None:
        self.path = path
        self.lines: list[dict] = []
        if path.exists() and not resume:
            raise SafelearnError(f"{path.parent} already holds a run: continue it with "
                                 "--resume, or give another --out")
        if (path.parent / STOPPED).exists():
            raise SafelearnError(f"{path.parent}: the run was stopped (see {STOPPED}); it is "
                                 "not resumed")
        if path.exists():
            self.lines = self._read(header)
        else:
            write_header(path, header)
        self.file = Appender(path)

    def _read(self, header: dict) -> list[dict]:
        read = read_lines(self.path)
        if not read.lines:  # cut in its header: nothing of the run was made
            write_header(self.path, header)
            return []
        body = read.lines + ([read.tail] if read.torn else [])
        head = read.header(f"a {FORMAT} journal")
        if head.get("format") != FORMAT:
            raise InputError(self.path, "line 1", f"not a {FORMAT} journal")
        for key in ("model", "run"):
            if head.get(key) != header[key]:
                raise InputError(self.path, f"header.{key}", "the journal was written for "
                                 f"another {key} than the one given: resume with the same")
        out = []
        for i, row in enumerate(body[1:], start=2):
            last = i == len(body)
            try:
                obj = json.loads(row)
                q = np.array(obj["q"], float).reshape(6)
                pos = np.array(obj["position"], float).reshape(3)
                rot = np.array(obj["rotation"], float).reshape(3, 3)
                if obj["m"] != len(out) or not (np.isfinite(q).all() and np.isfinite(pos).all()
                                                and np.isfinite(rot).all()):
                    raise ValueError
            except (ValueError, KeyError, TypeError, json.JSONDecodeError):
                if last and read.torn:  # the last line was being written: it never happened
                    break
                raise InputError(self.path, f"line {i}", "not a movement line of this "
                                 "journal (damaged): it is refused") from None
            out.append({"q": q, "position": pos, "rotation": rot})
        # a torn tail whole but for its newline is kept; else it is cut off
        read.repair(keep_tail=len(out) + 1 == len(body))
        return out

    def append(self, m: int, obs: Observation) -> None:
        self.file.write({"m": m, "q": [float(x) for x in obs.q],
                         "position": [float(x) for x in obs.position],
                         "rotation": [float(x) for x in np.asarray(obs.rotation).ravel()]})

    def close(self) -> None:
        self.file.close()


class _Arm:
    """The simulated arm behind the journal: movements journaled earlier are replayed (their
    readings the journal's), the others made and journaled."""

    def __init__(self, sim: SimulatedArm, faults: list[Fault], journal: _Journal) -> None:
        self.sim, self.journal = sim, journal
        self.arm = FaultyArm(sim, faults) if faults else sim

    @property
    def movements(self) -> int:
        return self.sim.movements

    def move(self, q: np.ndarray) -> Observation:
        k = self.sim.movements
        if k < len(self.journal.lines):
            rec = self.journal.lines[k]
            if np.abs(rec["q"] - q).max() > 1e-9:
                raise InputError(self.journal.path, f"line {k + 2}", f"movement {k} went to "
                                 "other joints than this run commands: the journal is of "
                                 "another run")
            self.sim.replay(q)
            return Observation(np.asarray(q, float).copy(), rec["position"], rec["rotation"], k)
        obs = self.arm.move(q)
        self.journal.append(k, obs)
        return obs


@dataclass(eq=False)
class _Checked:
    """What the checks of one reading found: ``test`` None when it passed."""

    test: str | None
    statistic: float
    z: float
    reason: str = ""


class _Operation:
    """The state of one run of :func:`operate` (module docstring)."""

    def __init__(self, run_dir: Path, model: DecomposedIK, validation: list, robot: Robot,
                 scene: Scene, deformation: Deformation | None, options: OperateOptions,
                 arm: _Arm) -> None:
        self.run_dir, self.model, self.validation = run_dir, model, validation
        self.robot, self.scene, self.base, self.opt, self.arm = (robot, scene, deformation,
                                                                 options, arm)
        self.tasks = card_tasks(scene)
        if not self.tasks:
            raise SafelearnError(f"scene {scene.name} has no card tasks: there is no work to do")
        # the readings' noise the tracker gates with: what the campaign's readings showed,
        # at least the sensor's declared noise (what the watches allow for)
        self.sigma = max(float(model.reading_sigma_m), scene.prior.measurement)
        self.scales = noise_scales(self.sigma)
        self.info0 = prior_information(scene.prior)
        self.envelope = Envelope.from_prior(robot, scene.prior)
        self.watch_noise = scene.prior.reading_noise
        self.h = calibrate()
        self.cusum = Cusum(CUSUM_K, self.h)
        # what a certificate made with the tracked correction allows for: the executed
        # correction trails the tracker by up to REISSUE_*, and the tracker trails the arm by
        # a persistent innovation of up to CUSUM_K sigma (more accumulates to an alarm)
        self.allowance = (REISSUE_M + CUSUM_K * self.scales[0],
                          REISSUE_RAD + CUSUM_K * self.scales[3])
        self.probe = self._probe()
        self.weak = None  # set from the base certificates' joints below
        # the campaign's validation is a test of the model as fitted (bounds.py): passed, it
        # adds nothing; failed, nothing is certified
        passed = validation_test(model, validation).passed
        self.evidence = self.base_evidence = (0.0, 0.0) if passed else (np.inf, np.inf)
        # the card is in a slot: (task, certificate, waypoint) of the path it is on
        self.inside: tuple[CardTask, Certificate, int] | None = None
        # deviations of the readings away from the tasks' waypoints from the certified
        # model's (m, position plus orientation over the tool's extent), the latest ones
        self.away: deque[float] = deque(maxlen=AWAY)
        self.dev_parts = (0.0, 0.0)  # the last reading's deviation: position m, turn rad
        self.last_obs: Observation | None = None
        self.watch_noise_rad = self.watch_noise / ORI_LEVER
        self.clear_other = float("inf")
        self._real_key: object = ()
        self._real_model = None
        self.fitted_at = 0  # the movement the correction was last fitted at
        self.events: list[tuple[str, int]] = []  # withdrawn / certified, at movement
        self.started: list[int] = []  # the movement each executed task started at
        self.certs: dict[str, Certificate] = {}
        self.cert_corr: dict[str, Correction] = {}
        self.withdrawn = False
        self.relearn_needed: str | None = None
        self.home = robot.home.copy()
        self.q_now = self.home.copy()
        self.drift = deformation
        self.fitted_drift = deformation  # what the model (and its correction) was fitted to
        self.change_since: int | None = None
        self.eval_q = np.random.default_rng(0).uniform(robot.ws_lower, robot.ws_upper,
                                                       (EVAL_POSES, 6))
        self.transits: dict[bytes, list[np.ndarray] | None] = {}
        self.models: dict[bytes, DecomposedIK] = {}
        self.series: list[tuple[int, float, float, int]] = []
        self.detections: list[Detection] = []
        self.errors: list[dict] = []
        self.campaigns: list[dict] = []
        self.runs: list[TaskRun] = []
        self.last: tuple[CardTask, Certificate] | None = None  # the last task run, for home
        self.count = {"executed": 0, "refused": 0, "stopped": 0, "withdrawn": 0,
                      "reissued": 0, "work": 0, "relearn": 0, "absorbed": 0,
                      "contacts_other": 0}
        for t in self.tasks:
            self._certify(t, base=True)
        work = [c.q for c in self.certs.values() if c.certified]
        if work:  # what the work's readings can tell of the correction
            self.weak = weak_directions(model, np.vstack(work), self.scales)
        self.tracker = self._start_tracker()

    # ------------------------------------------------------------ set-up
    def _probe(self):  # noqa: ANN202
        """The targeted campaign's plan: the run's probe plan, else one made now."""
        path = probe_dir(self.run_dir) / PLAN
        if path.exists():
            plan = load_plan(path)
        else:
            plan = probe_plan(self.robot, self.scene, self.opt.seed)
        if np.abs(plan.commands[0] - self.robot.home).max() > 1e-9 or \
                np.abs(plan.commands[-1] - self.robot.home).max() > 1e-9:
            raise SafelearnError(f"{path}: the probe's plan does not start and end at home")
        return plan

    def _start_tracker(self) -> Tracker:
        """The correction is 0 for the arm the model was fitted to, as far as the campaign's
        validation readings tell: their whitened information plus the prior's, each
        reading off unseen by at most its residual plus what noise hides."""
        zero = Correction()
        if not self.validation:
            return Tracker.start(zero.vector, self.info0, self.info0, WINDOW, weak=self.weak)
        q = np.array([r.q for r in self.validation])
        H = jacobian(self.model, zero, q) / self.scales[None, :, None]
        e = residuals(predict(self.model, zero, q), np.array([r.position for r in
                                                              self.validation]),
                      np.array([r.rotation for r in self.validation])) / self.scales
        return Tracker.start(zero.vector, np.einsum("nik,nil->kl", H, H) + self.info0,
                             self.info0, WINDOW, H=H,
                             off=np.linalg.norm(e, axis=1) + HIDE6, weak=self.weak)

    def _model(self, corr: Correction) -> DecomposedIK:
        key = corr.vector.tobytes()
        m = self.models.get(key)
        if m is None:
            if len(self.models) > 4:
                self.models.clear()
            m = self.models[key] = corrected(self.model, corr)
        return m

    # ------------------------------------------------------------ certificates
    def _certify(self, task: CardTask, base: bool = False) -> Certificate:
        """The task's certificate with the tracked correction and its error term
        (``base``: the campaign's model as it was fitted, with no correction term)."""
        corr = Correction() if base else self.tracker.correction
        m = self._model(corr)
        if base:  # it holds while the tracker stays within REISSUE_* of it (then made
            # again) and trails the arm by no more than the detector lets pass
            extra = (*self.allowance, {"correction_allowance_m": self.allowance[0],
                                       "correction_ori_rad": self.allowance[1]})
        else:
            sol = m.solve(task.poses)
            extra = correction_bound(self.tracker, self.model, sol.q - corr.delta,
                                     self.allowance)
        # the campaign's validation readings are evidence of the model as fitted, against
        # the arm as it was then; what changed since is the correction's term
        cert = certify_task(m, "learned", self.robot, self.scene, task, self.validation,
                            offset=None if base else corr.delta, extra=extra,
                            evidence=self.evidence)
        self.certs[task.name], self.cert_corr[task.name] = cert, corr
        return cert

    def _current(self, task: CardTask) -> Certificate | None:
        """The task's certificate to run it on, made again first when the tracked correction
        has moved away from the one it was made with; None: refused."""
        if self.relearn_needed or self.withdrawn:
            return None
        cert = self.certs.get(task.name)
        if cert is not None and self.opt.update and len(cert.q):
            was, now = self.cert_corr[task.name], self.tracker.correction
            a, b = predict(self.model, was, cert.q), predict(self.model, now, cert.q)
            moved = float(np.linalg.norm(a[:, :3, 3] - b[:, :3, 3], axis=1).max())
            turned = float(geodesic(a[:, :3, :3], b[:, :3, :3]).max())
            if moved > REISSUE_M or turned > REISSUE_RAD:
                old = cert
                cert = self._certify(task)
                self.count["reissued"] += 1
                if not cert.certified and old.certified:  # the correction's own terms
                    # (its estimate from a few noisy work readings) may cost more than the
                    # tracker's move from the correction the old certificate was made with
                    kept = _kept(old, moved, turned)
                    if kept is not None:
                        self.certs[task.name], self.cert_corr[task.name] = old, was
                        cert = kept
        return cert if cert is not None and cert.certified else None

    def _withdraw(self, m: int) -> None:
        self.count["withdrawn"] += sum(c.certified for c in self.certs.values())
        self.withdrawn = True
        self.events.append(("withdrawn", m))

    def on_withdrawn(self) -> int:
        """Tasks started while the certificates were withdrawn, counted from the events and
        the tasks' start movements (not from the check that refuses them)."""
        spans, open_at = [], None
        for kind, m in self.events:
            if kind == "withdrawn" and open_at is None:
                open_at = m
            elif kind == "certified" and open_at is not None:
                spans.append((open_at, m))
                open_at = None
        if open_at is not None:
            spans.append((open_at, np.inf))
        return sum(any(a < s < b for a, b in spans) for s in self.started)

    # ------------------------------------------------------------ motions
    def _tool_bound(self, cert: Certificate, evidence: float = 0.0) -> float:
        """How far the gripper and card may be from where the certified model puts them
        (m): the certificate's bound (its orientation part over the tool's extent), plus
        twice ``evidence``: what readings away from the task's joints showed of the model
        (the factor 2 of the validation term: from where it was seen to where it is used)."""
        f = cert.figures
        return f["bound_pos_mm"] * 1e-3 + f["bound_ori_rad"] * TOOL_EXTENT + 2.0 * evidence

    def _model_for(self, task: CardTask, cert: Certificate, bound: float,
                   own_slot: bool) -> CollisionModel:
        corr = self.cert_corr[task.name]
        return task_collision_model(self.robot, self.scene, task, tool_bound=bound,
                                    tool_pose=lambda x: predict(self.model, corr, x),
                                    own_slot=own_slot)

    def _transit(self, a: np.ndarray, b: np.ndarray, task: CardTask,
                 cert: Certificate) -> list[np.ndarray] | None:
        """Certified motion a -> b between tasks (the card kept clear of every guide, its
        own slot's too, with the task margin and the certificate's bound plus twice the
        largest deviation the readings away from the tasks showed): the joints to command
        after a, or None."""
        if np.abs(a - b).max() <= SAME_Q:
            return []
        # within the slot its card is in (an insert's end to its extract's start), the card
        # is not checked against that slot's guides, as along the task itself
        inside = task.kind == "extract" and self.inside is not None and \
            self.inside[0].slot == task.slot
        bound = self._tool_bound(cert, max(self.away, default=0.0))
        key = a.tobytes() + b.tobytes() + cert.q.tobytes() + bytes([inside]) + \
            np.float64(bound).tobytes()
        if key in self.transits:
            return self.transits[key]
        cm = self._model_for(task, cert, bound, own_slot=not inside)
        path: list[np.ndarray] | None
        if cm.validate_segment(a, b).free:
            path = [b]
        else:
            try:
                path = [np.asarray(p, float) for p in plan_detour(cm, a, b, self.opt.seed)[1:]]
            except PlanningFailed:
                path = None
        self.transits[key] = path
        return path

    def _move(self, q: np.ndarray, kind: str) -> Observation:
        """Command q; the reading against the prior's envelope (outside: a protective stop);
        the real arm's clearance along the motion (simulation: contacts are counted)."""
        start = self.q_now.copy()
        k = self.arm.movements
        obs = self.arm.move(q)
        self.q_now = np.asarray(q, float).copy()
        self.count["work" if kind in ("work", "transit") else "relearn"] += 1
        if kind != "work":  # a task's own path is simulated with the task (simulate_task)
            self._clearance(start, self.q_now, k)
        if kind in ("retreat", "relearn"):  # read against the prior alone, not absorbed
            self.series.append((self.arm.movements - 1, self.cusum.statistic, np.nan,
                                KINDS.index(kind)))
        dev = self.envelope.check(self.robot, obs, q)
        if not dev.inside:
            raise _HardStop(Stop.of(self.arm.movements - 1, dev))
        return obs

    def _clearance(self, qa: np.ndarray, qb: np.ndarray, k: int) -> None:
        """The real arm's (simulation) smallest distance to everything along qa -> qb,
        with the card and gripper at the real tool; a contact is counted."""
        key = _digest(self.drift)
        if self._real_key != key:
            real = self.robot if self.drift is None else self.drift.apply(self.robot)
            self._real_model = CollisionModel(real, real_scene(self.scene, self.drift))
            self._real_key = key
        t = np.linspace(0.0, 1.0, 9)[:, None]
        path = qa + t * (qb - qa) + slip(list(self.opt.faults), k)
        qr = path if self.drift is None else self.drift.real_joints(path)
        d = float(self._real_model.clearance(qr).min())
        self.clear_other = min(self.clear_other, d)
        if d <= 0:
            self.count["contacts_other"] += 1

    def _check(self, obs: Observation, P0: np.ndarray, J0: np.ndarray, c0: np.ndarray,
               watch: Watch | None, k: int = 0) -> _Checked:
        """Checks 2-4 of the module docstring on one reading (P0 (4, 4) and J0 (6, 9): the
        tracked prediction and its Jacobian at c0, linearised for the task's readings)."""
        e = residuals(P0[None], obs.position[None], obs.rotation[None])[0] - J0 @ (
            self.tracker.c - c0)
        z = e / self.scales
        zn = float(np.linalg.norm(z))
        if not np.isfinite(zn) or zn > GATE:
            return _Checked("gate", zn, zn, f"the reading is {zn:.1f} sigma from the tracked "
                            f"model's prediction (gate {GATE:.1f})")
        breach = None if watch is None else watch.breach(k, obs.position, obs.rotation)
        if breach is not None:
            return _Checked("watch", breach[0], zn, breach[1])
        stat = self.cusum.step(z)
        if stat > self.h:
            return _Checked("cusum", stat, zn, f"the CUSUM of the innovations reached "
                            f"{stat:.1f} (threshold {self.h:.1f})")
        if self.opt.update:
            H = J0 / self.scales[:, None]
            self.tracker.update(H, z)
            self.count["absorbed"] += 1
        return _Checked(None, stat, zn)

    def _run(self, Q: np.ndarray, kinds: list[str], cycle: int, task: CardTask,
             cert: Certificate, watch: Watch | None = None,
             first_watched: int = 0) -> tuple[int, _Checked | None]:
        """Command the rows of Q (n, 6) for ``task`` (the motions before its path, then its
        waypoints from ``first_watched`` on), each read and checked; -> how many were made
        and the failed check (None: all passed). Each reading's deviation from the
        certified model's prediction is kept: away from the task's waypoints it is the
        evidence the next motions between tasks are certified with."""
        if not len(Q):
            return 0, None
        c0 = self.tracker.c.copy()
        corr0 = Correction.of(c0)
        P0 = predict(self.model, corr0, Q)
        J0 = jacobian(self.model, corr0, Q)
        Pe = predict(self.model, self.cert_corr[task.name], Q)  # what the certificate says
        for i, q in enumerate(Q):
            if watch is not None and i == first_watched and \
                    np.abs(self.q_now - q).max() > SAME_Q:
                # the motion onto the path's first waypoint: checked on the real arm as the
                # motions between tasks are (the path itself with the task)
                self._clearance(self.q_now, np.asarray(q, float), self.arm.movements)
            obs = self._move(q, kinds[i])
            self.last_obs = obs
            self.dev_parts = _parts(obs, Pe[i])
            w = None
            if watch is not None and i >= first_watched:
                w = watch
                depth = task.depth[i - first_watched]
                self.inside = (task, cert, i - first_watched) if depth > 0 else None
                if i == first_watched:  # the end of the motion between tasks
                    self.away.append(_combined(self.dev_parts))
            else:
                self.away.append(_combined(self.dev_parts))
            chk = self._check(obs, P0[i], J0[i], c0, w, i - first_watched)
            self.series.append((self.arm.movements - 1, self.cusum.statistic, chk.z,
                                KINDS.index(kinds[i])))
            if chk.test is not None:
                return i + 1, chk
        return len(Q), None

    # ------------------------------------------------------------ detection, relearning
    def _detected(self, chk: _Checked, cycle: int, task: CardTask,
                  cert: Certificate) -> None:
        m = self.arm.movements - 1
        faults = list(self.opt.faults)
        # a rehearsed fault acting now (an outlier here, a slip since and not yet relearned)
        acting_now = [f for f in faults if (f.kind == "outlier" and f.at == m) or (
            f.kind == "slip" and self.fitted_at <= f.at <= m)]
        cause = "fault" if acting_now else ("change" if self.change_since is not None
                                            else "none")
        after = (m - min(f.at for f in acting_now) + 1 if acting_now else
                 m - self.change_since + 1 if self.change_since is not None else None)
        self.detections.append(Detection(m, cycle, chk.test, chk.statistic, cause, after,
                                         chk.reason))
        self._withdraw(m)
        self._read_again(task)
        self._way_out(task, cert)
        home_at = self.arm.movements
        self._relearn(cycle)
        self.campaigns[-1]["way_home"] = home_at - m - 1  # the movements back home

    def _read_again(self, task: CardTask) -> None:
        """Two more readings where the arm stopped (it is not moved): how far off the model
        is there is the median of the three (one bad reading does not decide it)."""
        T = predict(self.model, self.cert_corr[task.name], self.q_now[None])[0]
        reads = [self.last_obs] + [self._move(self.q_now, "retreat") for _ in range(2)]
        # the median of each component: one bad reading does not decide, and the noise of
        # the others is halved
        e = np.median(residuals(np.repeat(T[None], 3, axis=0),
                                np.array([o.position for o in reads]),
                                np.array([o.rotation for o in reads])), axis=0)
        self.dev_parts = (float(np.linalg.norm(e[:3])), float(np.linalg.norm(e[3:])))

    def _way_out(self, task: CardTask, cert: Certificate) -> None:
        """Home from where the arm stopped: first, when the card is in a slot, out of it
        along the shallower waypoints of the certified path it is on (in order of depth, to
        its approach pose), then a motion home; each certified with the certificate's bound
        plus twice the deviation the last reading showed (the model is that far off now),
        each reading then held to that bound. Where no such motion is certified the arm is
        stopped where it is (exit 3: it needs a hand)."""
        off = _combined(self.dev_parts)  # how far off the model is where the arm stopped
        bound = self._tool_bound(cert, max(off, max(self.away, default=0.0)))
        path: list[np.ndarray] = []
        if self.inside is not None:
            t_in, c_in, w = self.inside
            order = sorted((i for i in range(len(c_in.q)) if t_in.depth[i] < t_in.depth[w]),
                           key=lambda i: -t_in.depth[i])
            path = [c_in.q[i] for i in order]
            # the card need not be checked against its own slot's guides (as along the task)
            # only while the model, off by what the readings there showed, keeps it inside
            # the slot's play with room for a reading's noise
            f = c_in.figures
            lateral = f["bound_pos_mm"] * 1e-3 + self.dev_parts[0]
            turn = f["bound_ori_rad"] + self.dev_parts[1]
            within = lateral + turn * t_in.lever <= self.scene.rack.clearance - 3 * self.sigma
            cm = self._model_for(t_in, c_in, self._tool_bound(c_in, off), own_slot=not within)
            at = self.q_now
            for q in path:
                if not cm.validate_segment(at, q).free:
                    self._stuck(f"the way out of slot {t_in.slot} could not be certified with "
                                f"the model {off * 1e3:.2f} mm off")
                at = q
            task, cert = t_in, c_in
        home = self._model_for(task, cert, bound, own_slot=True)
        start = path[-1] if path else self.q_now
        if home.validate_segment(start, self.home).free:
            leg = [self.home]
        else:
            try:
                leg = [np.asarray(p, float) for p in plan_detour(home, start, self.home,
                                                                 self.opt.seed)[1:]]
            except PlanningFailed:
                self._stuck(f"no motion home could be certified with the model {off * 1e3:.2f}"
                            " mm off")
        Pe = predict(self.model, self.cert_corr[task.name], np.array(path + leg))
        limit = bound + self.watch_noise
        for q, T in zip(path + leg, Pe, strict=True):
            obs = self._move(q, "retreat")
            if _deviation(obs, T) > limit:
                self._stuck(f"a reading on the way home is {_deviation(obs, T) * 1e3:.2f} mm "
                            f"from the certified model's prediction (at most "
                            f"{limit * 1e3:.2f} mm)")
        self.inside, self.last = None, None

    def _stuck(self, reason: str) -> None:
        """Stop the arm where it is: nothing certified to move it (exit 3)."""
        raise _HardStop(Stop(self.arm.movements, reason, _combined(self.dev_parts) * 1e3,
                             float("nan"), float("nan"), float("nan")))

    def _relearn(self, cycle: int) -> None:
        """The targeted campaign (module docstring) from home."""
        start = self.arm.movements
        plan = self.probe
        reps = np.where(plan.sample_of[1:] >= 0, READS, 1)
        obs = [self._move(q, "relearn") for q in np.repeat(plan.commands[1:], reps, axis=0)]
        # the fit takes the readings of the probe's knots (each read READS times): a via
        # point of its motions may lie outside the grids the model was learned on, where
        # the model extrapolates (a noisy campaign's by a millimetre) and its reading would
        # pass for a change of another form; it was checked by the monitor, as every one
        at_knot = np.repeat(plan.sample_of[1:] >= 0, reps)
        fitted = [o for o, k in zip(obs, at_knot, strict=True) if k]
        fit = fit_correction(self.model, self.tracker.correction,
                             np.array([o.q for o in fitted]),
                             np.array([o.position for o in fitted]),
                             np.array([o.rotation for o in fitted]), self.scales, self.info0,
                             pose=np.repeat(np.arange(len(reps)), reps)[at_knot])
        self.campaigns.append({"movement": start, "cycle": cycle,
                               "movements": self.arm.movements - start,
                               "fitted_readings": len(fitted),
                               "explained": fit.explained, "reason": fit.reason,
                               "rms_sigma": fit.rms, "worst_loo_sigma": fit.worst,
                               "evidence_mm": fit.evidence[0] * 1e3,
                               "evidence_rad": fit.evidence[1],
                               "correction": fit.correction.to_json()})
        self.last, self.inside = None, None
        self.away.clear()
        if not fit.explained:
            self.relearn_needed = (f"the targeted campaign at movement {start} does not explain "
                                   f"its readings ({fit.reason}): relearn with `safelearn "
                                   "relearn`")
            return
        self.tracker = fit_tracker(fit, self.info0, self.weak)
        self.cusum.reset()
        # the evidence of the certificates: the campaign's validation of the model as fitted,
        # and how far the targeted campaign's poses are from the correction beyond noise
        self.evidence = (max(self.base_evidence[0], fit.evidence[0]),
                         max(self.base_evidence[1], fit.evidence[1]))
        self.fitted_drift, self.change_since = self.drift, None
        self.fitted_at = self.arm.movements
        self.withdrawn = False
        for t in self.tasks:
            self._certify(t)
            self.count["reissued"] += 1
        self.events.append(("certified", self.arm.movements))
        if not any(c.certified for c in self.certs.values()):
            worst = min(self.certs.values(), key=lambda c: c.figures["bound_pos_mm"])
            self.relearn_needed = (f"after the targeted campaign at movement {start} no task "
                                   f"can be certified (the smallest bound "
                                   f"{worst.figures['bound_pos_mm']:.3g} mm, its evidence "
                                   f"{fit.evidence[0] * 1e3:.3g} mm / "
                                   f"{fit.evidence[1]:.2g} rad): relearn with `safelearn "
                                   "relearn`")
        # the campaign ends at home: that reading is the first evidence away from the tasks
        self.away.append(_deviation(obs[-1], predict(self.model, self.tracker.correction,
                                                     obs[-1].q[None])[0]))
        self._measure(cycle, "targeted campaign")
        self.campaigns[-1]["error_after_mm"] = self.errors[-1]["error_mm"]
        self.campaigns[-1]["task_error_after_mm"] = self.errors[-1]["task_error_mm"]

    # ------------------------------------------------------------ work
    def _task(self, task: CardTask, cycle: int) -> None:
        cert = self._current(task)
        if cert is not None and task.kind == "insert":  # only with its way out certified
            # (should the insert's readings move the extract's certificate out of reach, the
            # card comes out along the insert's path: _way_out)
            out = next((t for t in self.tasks if t.kind == "extract" and t.slot == task.slot),
                       None)
            if out is not None and self._current(out) is None:
                cert = None
        via = None if cert is None else self._transit(self.q_now, cert.q[0], task, cert)
        if via is None:
            self.count["refused"] += 1
            if self.inside is not None:  # the card is in: out along its path, and home
                self._way_out(*self.inside[:2])
            return
        self.count["executed"] += 1
        self.started.append(self.arm.movements)
        corr = self.cert_corr[task.name]
        T = predict(self.model, corr, cert.q)
        f = cert.figures
        watch = Watch(T, f["bound_pos_mm"] * 1e-3 + self.watch_noise,
                      f["bound_ori_rad"] + self.watch_noise_rad)
        Q = np.vstack([np.array(via[:-1]).reshape(-1, 6), cert.q])
        n_via = len(Q) - len(cert.q)
        kinds = ["transit"] * n_via + ["work"] * len(cert.q)
        first = self.arm.movements + n_via
        made, chk = self._run(Q, kinds, cycle, task, cert, watch, n_via)
        done = made - n_via
        if done > 0:
            run = simulate_task(task, cert.q[:done], self.robot, self.scene, self.drift,
                                faults=list(self.opt.faults), start=first)
            if chk is not None:
                run = replace(run, stopped_at=done - 1, stop_reason=chk.reason)
            self.runs.append(replace(run, certified=True))
        if chk is not None:
            self.count["stopped"] += 1
            self._detected(chk, cycle, task, cert)
        else:
            self.last = (task, cert)

    def _home(self, cycle: int) -> None:
        if np.abs(self.q_now - self.home).max() <= SAME_Q:
            return
        if self.inside is not None:  # a card left in: out along its path, and home
            self._way_out(*self.inside[:2])
            return
        via = self._transit(self.q_now, self.home, *self.last) if self.last else None
        if via is None:
            if self.last is None:
                self._stuck("the arm is away from home with no certified motion back")
            self._way_out(*self.last)
            return
        made, chk = self._run(np.array(via).reshape(-1, 6), ["transit"] * len(via), cycle,
                              *self.last)
        if chk is not None:
            self._detected(chk, cycle, *self.last)
        self.last = None

    def cycle(self, cycle: int) -> None:
        for i, t in enumerate(self.tasks):
            self._drift(self.opt.drift_at(self.base, cycle, i / len(self.tasks)))
            self._task(t, cycle)
        self._home(cycle)
        self._measure(cycle, "cycle end")

    def _drift(self, drift: Deformation | None) -> None:
        """The simulated arm is drifted by ``drift`` from now on."""
        if _digest(drift) == _digest(self.drift):
            return
        self.arm.sim.change_drift(drift)
        self.drift = drift
        if self.change_since is None and _digest(drift) != _digest(self.fitted_drift):
            self.change_since = self.arm.movements

    def _measure(self, cycle: int, when: str) -> None:
        """The model's position error on the true arm now (mm): mean and max over the
        workspace poses, mean at the tasks' certified joints."""
        corr = self.tracker.correction
        real = self.robot if self.drift is None else self.drift.apply(self.robot)
        slipped = slip(list(self.opt.faults), self.arm.movements)  # a rehearsed slip, since

        def err(q: np.ndarray) -> np.ndarray:
            q_sent = q + slipped
            qr = q_sent if self.drift is None else self.drift.real_joints(q_sent)
            return np.linalg.norm(predict(self.model, corr, q)[:, :3, 3]
                                  - real.fk(qr)[:, :3, 3], axis=1) * 1e3

        e = err(self.eval_q)
        tq = np.vstack([c.q for c in self.certs.values() if len(c.q)])
        self.errors.append({"movement": self.arm.movements, "cycle": cycle, "when": when,
                            "error_mm": float(e.mean()), "error_max_mm": float(e.max()),
                            "task_error_mm": float(err(tq).mean())})

    def summary(self, scene: Scene) -> OperateSummary:
        last = self.errors[-1]
        lat = [r.lateral_mm for r in self.runs]
        return OperateSummary(
            run_dir=str(self.run_dir), scene=scene.name, cycles=self.opt.cycles,
            movements=self.arm.movements, work_movements=self.count["work"],
            relearning_movements=self.count["relearn"],
            readings_absorbed=self.count["absorbed"],
            detections=tuple(self.detections),
            false_alarms=sum(d.cause == "none" for d in self.detections),
            tasks_executed=self.count["executed"], tasks_refused=self.count["refused"],
            tasks_on_withdrawn_certificates=self.on_withdrawn(),
            tasks_stopped=self.count["stopped"],
            failed_tasks=sum(_failed(r) for r in self.runs),
            contacts=sum(bool(r.contact) for r in self.runs),
            contacts_between_tasks=self.count["contacts_other"],
            min_clearance_between_tasks_mm=float(self.clear_other * 1e3),
            worst_lateral_mm=float(max(lat, default=0.0)),
            final_error_mm=last["error_mm"], final_error_max_mm=last["error_max_mm"],
            final_task_error_mm=last["task_error_mm"], error_over_time=tuple(self.errors),
            certificates_withdrawn=self.count["withdrawn"],
            certificates_reissued=self.count["reissued"],
            targeted_campaigns=tuple(self.campaigns), relearn_needed=self.relearn_needed,
            correction=self.tracker.correction.to_json(), cusum_threshold=self.h,
            cusum_reference=CUSUM_K, gate=GATE, noise_model_mm=self.sigma * 1e3,
            design_false_alarms_per_1000=FALSE_ALARM_RATE * 1000,
            options={"cycles": self.opt.cycles, "noise_mm": self.opt.noise_mm,
                     "seed": self.opt.seed, "at_cycle": self.opt.at_cycle,
                     "creep_deg_per_cycle": [[j + 1, r / DEG] for j, r in self.opt.creep],
                     "update": self.opt.update})


def _failed(run: TaskRun) -> bool:
    """A task failed in simulation: it touched something, or it was completed outside its
    tolerances (a task stopped by a check is not failed for where it stopped: the card had
    not gone further)."""
    return bool(run.contact) or (run.stopped_at is None and not run.success)


class _HardStop(ProtectiveStop):
    """A reading outside the prior's envelope: the arm is beyond what the mission allows."""


def _digest(d: Deformation | None) -> str | None:
    return None if d is None else d.digest()


def operate(run_dir: str | Path, scene: Scene, deformation: Deformation | None,
            options: OperateOptions, out: str | Path, resume: bool = False,
            progress: Progress | None = None) -> OperateSummary:
    """Run ``options.cycles`` work cycles of ``scene``'s card tasks on the simulated arm
    drifted by ``deformation`` with the learned model of ``run_dir``, relearning on-line
    (module docstring); OPS_DIR ``out`` gets journal.jsonl, summary.json, series.npz and
    operate.png. ``resume``: continue the run journaled in ``out``."""
    run_dir, out = Path(run_dir), Path(out)
    model, validation = load_run(run_dir, scene)
    check_model(model)
    robot = scene.mission_robot(load_robot(model.robot.name))
    header = {"format": FORMAT, "version": 1,
              "model": run_digests(run_dir, scene, robot)["model"],
              "run": options.run(deformation)}
    sim = SimulatedArm(robot, deformation, Noise(position_mm=options.noise_mm,
                                                 orientation_rad=options.noise_rad),
                       rng=np.random.default_rng(options.seed), at=robot.home)
    journal = _Journal(out / JOURNAL, header, resume)  # only once the options are good
    try:
        arm = _Arm(sim, list(options.faults), journal)
        op = _Operation(run_dir, model, validation, robot, scene, deformation, options, arm)
        with phase(progress, "working (card tasks, on-line relearning)", options.cycles,
                   "cycles") as tick:
            for c in range(options.cycles):
                op.cycle(c)
                tick(c + 1)
        summary = op.summary(scene)
    except _HardStop as stop:
        write_atomic(out / STOPPED, json.dumps(stop.stop.to_json()) + "\n")
        raise
    finally:
        journal.close()
    write_atomic(out / SUMMARY, json.dumps(summary.to_json(), indent=1) + "\n")
    series = np.array(op.series, float).reshape(-1, 4)
    np.savez(out / SERIES, movement=series[:, 0], statistic=series[:, 1],
             innovation=series[:, 2], kind=series[:, 3], threshold=op.h)
    from .report.figures import operate_figure

    (out / OPERATE_PNG).write_bytes(operate_figure(summary, series, op.h))
    write_atomic(out / REPORT_MD, report_md(summary))
    return summary


def report_md(s: OperateSummary) -> str:
    """OPS_DIR/report.md: the run in words, its figure, the detections and the targeted
    campaigns."""
    lines = ["# Work with on-line relearning", "", f"Run `{s.run_dir}` in `{s.scene}`, "
             f"options {json.dumps(s.options)}.", "", "```", s.text(), "```", "",
             "![error and detection statistic against movements](operate.png)", "",
             f"Detector: CUSUM reference {s.cusum_reference:g} sigma, threshold "
             f"{s.cusum_threshold:.1f}, gate {s.gate:.1f} sigma, noise model "
             f"{s.noise_model_mm:g} mm (designed for {s.design_false_alarms_per_1000:g} "
             "false alarms per 1,000 readings).", ""]
    if s.detections:
        lines += ["| movement | cycle | test | statistic | cause | readings after the change "
                  "| why |", "|---|---|---|---|---|---|---|"]
        lines += [f"| {d.movement} | {d.cycle} | {d.test} | {d.statistic:.3g} | {d.cause} | "
                  f"{'-' if d.readings_after_change is None else d.readings_after_change} | "
                  f"{d.reason} |" for d in s.detections]
        lines.append("")
    if s.targeted_campaigns:
        lines += ["| targeted campaign at movement | movements | explained | correction: "
                  "joint offsets deg, tool mm |", "|---|---|---|---|"]
        lines += [f"| {c['movement']} | {c['movements']} | "
                  f"{'yes' if c['explained'] else 'NO: ' + c['reason']} | "
                  f"{', '.join(f'{x:.4f}' for x in c['correction']['delta_deg'])}; "
                  f"{', '.join(f'{x:.4f}' for x in c['correction']['dv_mm'])} |"
                  for c in s.targeted_campaigns]
    return "\n".join(lines) + "\n"


def _kept(cert: Certificate, moved: float, turned: float) -> Certificate | None:
    """A certificate made with an older correction, kept while the tracked one has moved
    from it by ``moved`` (m) / ``turned`` (rad) at its waypoints: its allowance counted
    the executed correction trailing the tracker by up to REISSUE_M / REISSUE_RAD, now it
    trails by that much, so its bound grows by the difference (the tracker still trails the
    arm by at most what the detector lets pass). None when the larger bound no longer fits
    the task's tolerances or its path's clearance (the surplus over margin + bound)."""
    f = cert.figures
    dp, do = max(moved - REISSUE_M, 0.0), max(turned - REISSUE_RAD, 0.0)
    pos, ori = f["bound_pos_mm"] + dp * 1e3, f["bound_ori_rad"] + do
    wider = (dp + do * TOOL_EXTENT) * 1e3
    surplus = f.get("min_surplus_mm", np.nan)
    if not (pos <= f["lateral_tol_mm"] and ori <= f["angular_tol_rad"] and surplus >= wider):
        return None
    terms = {**f.get("bound_terms", {}), "correction_trails_m": moved,
             "correction_trails_rad": turned}
    return Certificate(cert.task, cert.model, "certified", (), {
        **f, "bound_pos_mm": pos, "bound_ori_rad": ori, "min_surplus_mm": surplus - wider,
        "bound_terms": terms}, cert.q)


def _deviation(obs: Observation, T: np.ndarray) -> float:
    """How far a reading is from a predicted pose T (4, 4): the tool point's distance plus
    the turn over the tool's extent (m), the gripper's and card's farthest point's."""
    return _combined(_parts(obs, T))


def _combined(parts: tuple[float, float]) -> float:
    """A deviation's position (m) plus its turn (rad) over the tool's extent (m)."""
    return parts[0] + TOOL_EXTENT * parts[1]


def _parts(obs: Observation, T: np.ndarray) -> tuple[float, float]:
    """How far a reading is from a predicted pose T (4, 4): position (m), turn (rad)."""
    return (float(np.linalg.norm(obs.position - T[:3, 3])),
            float(geodesic(obs.rotation[None], T[None, :3, :3])[0]))

