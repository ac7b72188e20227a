"""The use cases of safelearn: what the command line, the demo and the benchmarks call.

    relearn    plan (or load a plan), execute it on the simulated drifted arm with the
               journal, fit, save RUN_DIR, check the result in simulation
    plan       a certified campaign plan for a robot in a scene
    certify    task certificates of a run's model and of the nominal model
    simulate   the certified joints of the tasks on the simulated drifted arm
    report     report.html / .md / .json of a run, from its files
    demo       all of it on the shipped default scenario

Each returns a typed result (a frozen dataclass with ``to_json()`` and ``text()``);
the files they write are those results' JSON.
"""

from __future__ import annotations

import json
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import NoReturn

import numpy as np

from .aim import aimed_readings
from .bounds import chi3, reading_noise
from .campaign import execute_plan, read_journal, remeasure
from .certificates import (
    Certificate,
    CertificationResult,
    certify_models,
    forward_pose,
    run_digests,
)
from .deformation import Deformation, load_deformation, sample_deformation
from .errors import (
    NoisierThanDeclared,
    OutlierReading,
    ProtectiveStop,
    SafelearnError,
    SafetyViolation,
)
from .fileio import JsonResult, load_json_object, write_atomic
from .learners import DecomposedConfig, DecomposedIK, nominal_ik
from .learners.fitting import check_declared_noise, check_repeats
from .model_io import load_model, save_model
from .planning import (
    Probed,
    RelearnOptions,
    campaign_plan,
    costs_text,
    learner_for,
    probe_candidates,
    probed_of,
)
from .probe import Belief, ProbeRefused, belief_of, probe_plan
from .progress import Progress, phase
from .records import Record
from .report.render import write_report
from .resources import data_path
from .robot import DEG, MM, Robot, load_robot
from .rundir import (
    BELIEF,
    CERT,
    DEMO_FILES,
    DRIFT,
    JOURNAL,
    PLAN,
    REPORT,
    SIM,
    STOPPED,
    SUMMARY,
    probe_dir,
)
from .safety.collision import CollisionModel
from .safety.monitor import Envelope, Stop
from .safety.plan_meta import ProbeKnots
from .safety.scene import Scene, load_scene
from .safety.traversal import PlanSummary, TraversalPlan, load_plan
from .scene_check import require_scene
from .sim.arm import Noise, SimulatedArm
from .sim.audit import ZoneDistance, zone_and_other_distances
from .sim.evaluation import ErrorCheck, workspace_check
from .sim.faults import Fault, FaultyArm
from .sim.tasks import simulate_task
from .tasks import CardTask, SimulationResult, TaskRun, Watch, card_tasks, select_tasks
from .workspace import WorkspaceResult, member_certificate
from .workspace import certify_workspace as workspace_certificates

Say = Callable[[str], None]
DEFAULT_SCENE = "open"  # the arm on its deck


@dataclass(frozen=True)
class RelearnSummary(JsonResult):
    """What a relearning run did and how good its model is (RUN_DIR/summary.json).

    Movements: ``movements`` commands in the plan (``observations`` learning samples +
    ``via_points``), ``movements_this_run`` sent by this process (less after a resume);
    knots per axis of each grid and those left out (trig) or filled (PSOM); the plan's
    figures; timings (s); the fitted functions' condition numbers (trig) and the IK's
    residual tolerances; ``measured_again``: readings that disagreed with the others and
    were measured again (each a movement, in ``movements_this_run``); ``read_again``:
    readings read again where the noise kept a card task's bound above its tolerance (aim.py;
    each a movement, in ``movements_this_run``); ``probe_movements``
    and the ``probe``'s :class:`~safelearn.probe.Belief` (``movements`` counts the probe's
    too). Simulation only:
    ``risk_zones_true_arm`` (how close the real arm, its tool and card came, per zone),
    ``others_true_arm`` (to the other obstacles and to itself), ``simulated_check`` and
    ``nominal_check`` (the learned and the nominal IK on random free poses of the drifted
    arm).
    """

    robot: str
    scene: str
    method: str
    basis: str
    degree: int
    residual: bool
    orientation: str
    knots_per_axis: dict
    movements: int
    observations: int
    via_points: int
    movements_this_run: int
    knots_left_out_or_filled: dict
    plan: PlanSummary
    noise_mm: float
    seed: int
    plan_s: float
    execute_s: float
    fit_s: float
    f_condition: float | None
    g_condition: float | None
    tolerances: dict
    measured_again: int = 0
    read_again: int = 0
    probe_movements: int = 0
    noise_rad: float = 0.0
    probe: Belief | None = field(default=None, metadata={"omit_none": True})
    movement_costs: dict | None = field(default=None, metadata={"omit_none": True})
    risk_zones_true_arm: dict[str, ZoneDistance] | None = field(
        default=None, metadata={"omit_none": True})
    others_true_arm: dict[str, ZoneDistance] | None = field(
        default=None, metadata={"omit_none": True})
    simulated_check: ErrorCheck | None = field(default=None, metadata={"omit_none": True})
    nominal_check: ErrorCheck | None = field(default=None, metadata={"omit_none": True})
    scene_file: str | None = field(default=None, metadata={"omit_none": True})
    scene_digest: str | None = field(default=None, metadata={"omit_none": True})

    def text(self) -> str:
        p = self.plan
        unsafe = "" if p.knots_total is None else \
            f", {p.knots_unsafe} of {p.knots_total} knots unsafe"
        lines = [f"{self.method} ({self.basis}) relearned {self.robot} in scene {self.scene} "
                 f"with {self.movements} movements ({self.observations} observations, "
                 f"{self.via_points} via points, {p.detours} detours{unsafe})"]
        if self.probe is not None:
            lines.append(f"{self.probe.text()} ({self.probe_movements} movements)")
        if self.movement_costs:
            lines.append(f"the plan's movements: {costs_text(self.movement_costs)}")
        if self.measured_again:
            lines.append(f"{self.measured_again} reading(s) disagreed with the others and "
                         "were measured again (the new reading agreed and replaced it)")
        if self.read_again:
            lines.append(f"{self.read_again} reading(s) of the knots that weigh most at the "
                         "card tasks were read again (the noise kept their bounds above the "
                         f"tolerance): {self.movements_this_run} movements sent in all")
        lines += [z.text(name) for name, z in (self.risk_zones_true_arm or {}).items()]
        lines += [z.text(name) for name, z in (self.others_true_arm or {}).items()
                  if z.violations]
        if self.simulated_check is not None:
            lines.append(f"check on {self.simulated_check.poses} simulated poses: "
                         f"{self.simulated_check.text()}")
        if self.nominal_check is not None:
            lines.append(f"the nominal IK on the same poses: {self.nominal_check.text()}")
        return "\n".join(lines)


@dataclass(frozen=True)
class StoppedSummary(JsonResult):
    """RUN_DIR/summary.json of a campaign ended by a protective stop: the plan's
    ``movements``, those sent by this process, the observations journaled, the
    ``stopped`` record and (simulation) how close the real arm came to the risk zones."""

    robot: str
    scene: str
    movements: int
    movements_this_run: int
    observations: int
    stopped: Stop
    risk_zones_true_arm: dict[str, ZoneDistance] | None = field(
        default=None, metadata={"omit_none": True})
    others_true_arm: dict[str, ZoneDistance] | None = field(
        default=None, metadata={"omit_none": True})

    def text(self) -> str:
        return self.stopped.text()


# ------------------------------------------------------------------ relearn
def relearn(robot: Robot, deformation: Deformation | None, options: RelearnOptions,
            run_dir: str | Path, scene: Scene | None = None, plan_path: str | Path | None = None,
            resume: bool = False, progress: Callable[[int, int], None] | None = None,
            n_check: int = 400, accept_changes: bool = False,
            arm_at: str = "journal", faults: list[Fault] | None = None) -> RelearnSummary:
    """A relearning campaign on the simulated drifted arm: plan (or load ``plan_path``, or
    with ``resume`` RUN_DIR/plan.json), execute it with the journal, fit, save RUN_DIR
    (model.json + model.npz, plan.json, journal.jsonl, summary.json), and check the
    model on ``n_check`` random free poses of the drifted arm (0: no check).

    ``robot``: the nominal robot; ``scene`` (default: the plan's, or ``open``) gives the
    tool and the obstacles; ``progress``: a :class:`~safelearn.progress.Progress` (each
    phase announced, with its counter and time left), or ``f(done, total)`` called after
    every command.
    A resume is refused with another drift, noise or seed than the journal's unless
    ``accept_changes``; the simulated arm rests where the journal left it (``arm_at``
    ``journal``) or at ``home`` (it was homed meanwhile), and is brought back onto the
    plan along a certified motion. ``faults`` (faults.py) are injected into the simulated
    arm, to rehearse what the campaign does with them.
    """
    if arm_at not in ("journal", "home"):
        raise SafelearnError(f"arm_at must be 'journal' or 'home', got {arm_at!r}")
    if plan_path is None and not resume and scene is not None:
        require_scene(robot, scene)  # can it do the scene's work at all? before anything
    run_dir = Path(run_dir)
    t0 = time.perf_counter()
    own_plan = run_dir / PLAN
    plan = None
    if plan_path is not None:
        plan = load_plan(plan_path)
    elif resume and own_plan.exists():
        plan = load_plan(own_plan)
    if scene is None:  # the scene the plan was made for, or the arm on its deck
        scene = load_scene(DEFAULT_SCENE if plan is None else plan.scene_name)
    mrobot = scene.mission_robot(robot)
    if plan is None and (run_dir / JOURNAL).exists():
        raise SafelearnError(f"{run_dir / JOURNAL} exists: use --resume to continue it, or "
                             "another --out")
    # a plan given by the user is run as certified (with the prior); our own starts with
    # the probe unless told not to, or unless there is nothing around the arm to probe for
    probing = plan_path is None and (options.probe and bool(scene.obstacles) if plan is None
                                     else plan.meta.belief)
    pdir, pplan = probe_dir(run_dir), None
    if resume and not probing and plan_path is None and (pdir / JOURNAL).exists():
        raise SafelearnError(f"{pdir} exists: this run started with the probe; resume it "
                             "without --no-probe")
    if probing:
        pplan = _probe_plan(pdir, robot, mrobot, scene, options, resume,
                            progress if isinstance(progress, Progress) else None,
                            check_budget=plan is None)
    main_j = read_journal(run_dir / JOURNAL) if resume and (run_dir / JOURNAL).exists() \
        else None
    probe_j = read_journal(pdir / JOURNAL) if probing and resume and \
        (pdir / JOURNAL).exists() else None
    at, skip = None, 0  # where the simulated arm rests, and the noise it drew already
    if main_j is not None:
        at, skip = main_j.rest(plan.commands), main_j.last + 1
        skip += len(pplan.commands) if probing else 0
    elif probe_j is not None:
        at, skip = probe_j.rest(pplan.commands), probe_j.last + 1
    if at is not None and arm_at == "home":
        at = mrobot.home
    arm = SimulatedArm(mrobot, deformation, Noise(position_mm=options.noise_mm,
                                                  orientation_rad=options.noise_rad),
                       rng=np.random.default_rng(options.seed), at=at)
    arm.skip(skip)  # the noise goes on as in the uninterrupted run
    if faults:
        arm = FaultyArm(arm, faults)
    camp = _Campaign(run_dir, robot, mrobot, scene, deformation, arm)
    run_info = {"deformation": None if deformation is None else deformation.digest(),
                "noise_mm": options.noise_mm, "seed": options.seed,
                **({"noise_rad": options.noise_rad} if options.noise_rad else {})}
    believed, bscene, belief = mrobot, scene, None
    if probing:
        camp.stages.append((pdir, pplan))
        if main_j is None:
            try:
                with phase(progress, "probe", len(pplan.commands), "movements") as tick:
                    precords = execute_plan(arm, pplan, pdir, resume=probe_j is not None,
                                            progress=tick, run_info=run_info,
                                            accept_changes=accept_changes,
                                            model=CollisionModel(mrobot, scene))
            except ProtectiveStop as stop:
                camp.halt(stop)
        else:
            precords = read_journal(pdir / JOURNAL, pplan.digest()).readings()
        try:
            believed, bscene, belief = belief_of(mrobot, scene, precords)
        except ProbeRefused as exc:  # a stop like any other: recorded first, never resumed
            stop = Stop(command=len(pplan.commands), reason=str(exc),
                        deviation_mm=exc.belief.envelope_mm,
                        bound_mm=exc.belief.prior_envelope_mm,
                        deviation_rad=exc.belief.envelope_rad,
                        bound_rad=exc.belief.prior_envelope_rad)
            write_atomic(pdir / STOPPED, json.dumps({"type": "stop", **stop.to_json()}) + "\n")
            camp.stopped(stop)
            raise
        write_atomic(pdir / BELIEF, json.dumps(belief.to_json(), indent=2) + "\n")
    if plan is None:
        plan = campaign_plan(robot, bscene, options, belief=believed if probing else None,
                             spent=0 if pplan is None else len(pplan.commands),
                             progress=progress if isinstance(progress, Progress) else None,
                             probed=None if pplan is None else probed_knots(pplan))
        plan.meta = replace(plan.meta, belief=probing)
        run_dir.mkdir(parents=True, exist_ok=True)
        plan.save(own_plan)
    _check_plan_belief(plan, scene, believed, bscene, probing)
    if plan_path is not None and not own_plan.exists():  # the run holds the plan it ran
        run_dir.mkdir(parents=True, exist_ok=True)
        plan.save(own_plan)
    camp.stages.append((run_dir, plan))
    t1 = time.perf_counter()
    collision = CollisionModel(believed, bscene)
    try:
        with phase(progress, "campaign", len(plan.commands), "movements") as tick:
            records = execute_plan(arm, plan, run_dir, resume=resume, progress=tick,
                                   run_info=run_info, accept_changes=accept_changes,
                                   model=collision, robot=believed)
    except ProtectiveStop as stop:
        camp.halt(stop)
    t2 = time.perf_counter()
    # the knots the probe read are readings of the campaign's fit too
    extra = [] if pplan is None else _probe_knot_readings(pplan, plan, precords)
    with phase(progress, "fitting the model (every reading checked against the others)"):
        model, remeasured = camp.fit(plan, records, collision, believed, extra)
    t3 = time.perf_counter()
    save_model(model, run_dir)
    cfg = model.config
    # what the journals prove (simulation: the true drift is known here)
    zones, others = zone_and_other_distances(mrobot, scene, deformation, camp.executed())
    zones = zones or None
    checks = {}
    if n_check:
        with phase(progress, f"checking the learned and the nominal IK on {n_check} free "
                   "poses of the drifted arm"):
            checks = {"simulated_check": workspace_check(model, arm, scene, n_check, options.seed),
                      "nominal_check": workspace_check(nominal_ik(mrobot), arm, scene, n_check,
                                                   options.seed)}
    summary = RelearnSummary(
        robot=robot.name, scene=scene.name, method="decomposed", basis=cfg.basis,
        degree=cfg.degree, residual=cfg.residual, orientation=cfg.orientation,
        knots_per_axis={"theta": list(cfg.theta_counts), "nu": list(cfg.nu_counts)},
        movements=camp.movements(), observations=len(records) + len(extra),
        via_points=int(np.sum(plan.sample_of < 0)), movements_this_run=arm.movements,
        knots_left_out_or_filled={"theta": len(model.missing_theta),
                                  "nu": len(model.missing_nu)},
        plan=plan.summary, noise_mm=options.noise_mm, noise_rad=options.noise_rad,
        seed=options.seed,
        plan_s=t1 - t0, execute_s=t2 - t1, fit_s=t3 - t2,
        f_condition=model.f_learned.diagnostics().get("condition"),
        g_condition=model.g_learned.diagnostics().get("condition"),
        tolerances={"position_mm": model.tolerances[0], "orientation": model.tolerances[1]},
        measured_again=remeasured, read_again=camp.read_again,
        probe_movements=0 if pplan is None else len(pplan.commands),
        movement_costs=plan.meta.movements,
        probe=belief, risk_zones_true_arm=zones, others_true_arm=others, **checks,
        scene_file=None if scene.source is None else str(Path(scene.source).resolve()),
        scene_digest=scene.digest)
    write_atomic(run_dir / SUMMARY, json.dumps(summary.to_json(), indent=2) + "\n")
    bad = {**(zones or {}), **others}
    worst = [f"{n} ({z.violations} points, closest {z.min_distance_m * 1e3:.1f} mm, margin "
             f"{z.margin_m * 1e3:.0f} mm)" for n, z in bad.items() if z.violations]
    if worst:
        raise SafetyViolation(f"the simulated real arm came within the margin of "
                              f"{'; '.join(worst)}: the campaign was not safe", summary)
    return summary


def _probe_plan(pdir: Path, robot: Robot, mrobot: Robot, scene: Scene,
                options: RelearnOptions, resume: bool,
                progress: Progress | None = None, check_budget: bool = True,
                ) -> TraversalPlan:
    """The probe's plan: RUN_DIR/probe/plan.json when resuming, else a new one (saved),
    which reads the knots of a trig campaign where they are free enough (planned for the
    prior: planning.probe_candidates). With ``check_budget``, a ``--budget`` the probe
    leaves too little of for the fewest knots is refused before anything is saved or moves
    (the knots the probe reads are movements the campaign does not make)."""
    if resume and (pdir / PLAN).exists():
        pplan = load_plan(pdir / PLAN)
    else:
        if (pdir / JOURNAL).exists():
            raise SafelearnError(f"{pdir / JOURNAL} exists: use --resume to continue it, or "
                                 "another --out")
        cand = probe_candidates(robot, scene, options, progress)
        pplan = probe_plan(mrobot, scene, options.seed,
                           knots=None if cand is None else list(cand.samples),
                           knots_meta=None if cand is None else ProbeKnots(
                               (float(cand.theta0[0]), float(cand.theta0[1]),
                                float(cand.theta0[2])), (int(cand.grids[0]), int(cand.grids[1]))))
        if options.budget is not None and check_budget:
            probed = probed_knots(pplan)
            spent = len(pplan.commands) - (0 if probed is None else len(probed.samples))
            replace(options, budget=options.budget - spent).knots_per_axis()
        pdir.mkdir(parents=True, exist_ok=True)
        pplan.save(pdir / PLAN)
    if pplan.scene_digest != scene.digest:
        raise SafelearnError(f"the probe was planned for another scene than {scene.name!r}")
    return pplan


def probed_knots(pplan: TraversalPlan) -> Probed | None:
    """The campaign's knots the probe's plan reads (None: it reads none)."""
    knots = pplan.meta.knots  # validated where the plan was read
    if knots is None:
        return None
    theta0, grids = np.array(knots.theta0, dtype=float), knots.grids
    seen = sorted({int(i) for i in pplan.sample_of if i >= 0})
    return Probed(theta0, tuple(pplan.samples[i] for i in seen
                                if pplan.samples[i].role in ("theta", "nu")), grids)


def _probe_knot_readings(pplan: TraversalPlan, plan: TraversalPlan,
                         precords: list[Record]) -> list[Record]:
    """The probe's readings of the knots the campaign's plan counts as read by it
    (``plan.meta.probed``), in the probe's order."""
    read = probed_of(plan)
    out = [r for r in precords if (r.role, r.knot) in read]
    if len(out) != len(read):
        raise SafelearnError("the campaign's plan counts knots as read by the probe that its "
                             "journal does not hold: plan the campaign again")
    return out


def _check_plan_belief(plan: TraversalPlan, scene: Scene, believed: Robot, bscene: Scene,
                       probing: bool) -> None:
    """The plan was made for this scene, for the belief in force (the probe's calibrated
    robot after a probe), and is watched no wider than that belief allows."""
    if plan.scene_digest != scene.digest:
        raise SafelearnError(f"the plan was made for another scene than {scene.name!r} "
                             "(digest mismatch)")
    if probing and plan.robot_digest != believed.digest():
        raise SafelearnError("the plan was not made for the robot the probe calibrated "
                             "(digest mismatch)")
    allowed = Envelope.from_prior(believed, bscene.prior)
    if plan.envelope.position_m > allowed.position_m * (1 + 1e-9) or \
            plan.envelope.orientation_rad > allowed.orientation_rad * (1 + 1e-9):
        raise SafelearnError(f"the plan's envelope ({plan.envelope.position_m * 1e3:.1f} mm, "
                             f"{plan.envelope.orientation_rad:.3g} rad) is wider than the "
                             f"{'probe' if probing else 'scene'}'s {bscene.prior.name} allows "
                             f"({allowed.position_m * 1e3:.1f} mm, "
                             f"{allowed.orientation_rad:.3g} rad)")


MAX_REMEASURES = 10  # readings measured again in one campaign before it stops instead


@dataclass(eq=False)
class _Campaign:
    """A relearning run in progress: where it writes, the nominal and mission robots, the
    scene, the simulated drift and arm, and the stages executed so far (the probe's and
    the campaign's directories and plans)."""

    run_dir: Path
    robot: Robot
    mrobot: Robot
    scene: Scene
    deformation: Deformation | None
    arm: object
    stages: list[tuple[Path, TraversalPlan]] = field(default_factory=list)
    read_again: int = 0  # readings read again for the tasks' bounds (aim.py)

    def movements(self) -> int:
        return sum(len(p.commands) for _, p in self.stages)

    def executed(self) -> list[np.ndarray]:
        """The motions made, over every stage journaled (Journal.executed)."""
        out: list[np.ndarray] = []
        for d, p in self.stages:
            if (d / JOURNAL).exists():
                out += read_journal(d / JOURNAL).executed(p.commands)
        return out

    def stopped(self, stop: Stop) -> StoppedSummary:
        """Write RUN_DIR/summary.json of a stopped campaign (with what the journals prove)."""
        zones, others = zone_and_other_distances(self.mrobot, self.scene, self.deformation,
                                                 self.executed())
        observations = sum(len(read_journal(d / JOURNAL).records) for d, _ in self.stages
                           if (d / JOURNAL).exists())
        stopped = StoppedSummary(robot=self.robot.name, scene=self.scene.name,
                                 movements=self.movements(),
                                 movements_this_run=self.arm.movements,
                                 observations=observations, stopped=stop,
                                 risk_zones_true_arm=zones or None, others_true_arm=others)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        write_atomic(self.run_dir / SUMMARY,
                     json.dumps(stopped.to_json(), indent=2) + "\n")
        return stopped

    def halt(self, stop: ProtectiveStop) -> NoReturn:
        """Re-raise a protective stop with the summary of the stopped campaign; the stop
        stands whatever goes wrong while reporting it."""
        stopped = None
        try:
            stopped = self.stopped(stop.stop)
        finally:
            raise ProtectiveStop(stop.stop, stopped) from None

    def check_noise(self, records: list[Record], cfg: DecomposedConfig) -> None:
        """Readings noisier than the scene declares stop the campaign (exit 3, no model):
        the margins and the watches allow for the declared noise only."""
        try:
            check_declared_noise(records, cfg.measurement_m, cfg.measurement_rad)
        except NoisierThanDeclared as exc:
            nan = float("nan")
            self.stopped(Stop(command=max(self.movements() - 1, 0), reason=str(exc),
                              deviation_mm=nan, bound_mm=nan, deviation_rad=nan,
                              bound_rad=nan))
            raise

    def fit(self, plan: TraversalPlan, records: list[Record], collision: CollisionModel,
            believed: Robot, extra: list[Record] | None = None) -> tuple[DecomposedIK, int]:
        """Fit the campaign's records; a reading that disagrees with the others is measured
        again (a motion certified with ``collision``, a movement, journaled) and replaces
        the old one (the worst first; the fit cannot always tell a bad reading from its
        partners, so each flagged one may be measured again in turn); when every flagged
        reading has been measured again and some still disagree, or after MAX_REMEASURES,
        the campaign stops (exit 3, no model). Where the noise keeps a card task's bound
        above its tolerance, the readings that weigh most there are read again, in rounds
        (aim.py; counted in ``read_again``), and the model fitted again with them. Returns
        the model and how many readings were measured again. ``extra``: the probe's
        readings of knots (after ``records`` in the fit's numbering), measured again the
        same way."""
        learner = learner_for(plan, self.robot, self.scene)
        journal = read_journal(self.run_dir / JOURNAL)
        done = {i for i, _ in journal.remeasures}
        extra = list(extra or [])
        n = len(records)
        records = list(records) + journal.readings(extra)[len(journal.records):]
        self.read_again = len(journal.agains)
        tasks = card_tasks(self.scene)
        while True:
            try:
                model = learner.fit(records)
                if model.reading_sigma_m is not None:  # the validation poses' repeats too
                    check_repeats(records, model.reading_sigma_m, model.reading_sigma_rad)
                    self.check_noise(records, learner.config)
                # readings aimed at the tasks whose bound the noise keeps above tolerance
                again = aimed_readings(model, records, tasks, self.read_again)
                if not again:
                    return model, len(done)
                for i in again:
                    try:
                        records.append(remeasure(self.arm, plan, self.run_dir, i, collision,
                                                 believed, extra, kind="again"))
                    except ProtectiveStop as stop:
                        self.halt(stop)
                    self.read_again += 1
                continue
            except OutlierReading as exc:
                todo = [i for i in exc.flagged if i not in done]
                if todo and len(done) < MAX_REMEASURES:  # the worst not yet measured again
                    try:
                        records[todo[0]] = remeasure(self.arm, plan, self.run_dir, todo[0],
                                                     collision, believed, extra)
                    except ProtectiveStop as stop:
                        self.halt(stop)
                    done.add(todo[0])
                    continue
                why = ("it still disagrees after it was measured again: the campaign stops"
                       if not todo else f"{len(done)} readings were measured again already: "
                       "the campaign stops")
                final = OutlierReading(exc.knot, exc.residual_m, exc.threshold_m, exc.record,
                                       exc.role, why, exc.flagged, exc.unit)
                m = (int(np.flatnonzero(plan.sample_of >= 0)[exc.record]) if exc.record < n
                     else len(plan.commands) - 1)  # a probe's reading: after the plan
                rad, nan = exc.unit == "rad", float("nan")
                self.stopped(Stop(command=m, reason=str(final),
                                  deviation_mm=nan if rad else exc.residual_m * 1e3,
                                  bound_mm=nan if rad else exc.threshold_m * 1e3,
                                  deviation_rad=exc.residual_m if rad else nan,
                                  bound_rad=exc.threshold_m if rad else nan))
                raise final from None


# ------------------------------------------------------------------ plan
def plan(robot: Robot, scene: Scene, options: RelearnOptions | None = None,
         progress: Callable[[int, int], None] | None = None) -> TraversalPlan:
    """A certified campaign plan (save it with ``.save(PATH)``; its figures are
    ``.summary``, a :class:`PlanSummary`): with ``options.budget`` the most knots that fit
    it; without ``options.knots`` the knots per axis grow from the fewest the basis needs
    until the trig fit on the safe knots is well determined."""
    options = RelearnOptions() if options is None else options
    require_scene(robot, scene)
    return campaign_plan(robot, scene, options, progress=progress)


# ------------------------------------------------------------------ certify / simulate
def load_run(run_dir: str | Path, scene: Scene) -> tuple[DecomposedIK, list[Record]]:
    """The learned model of RUN_DIR (checked to carry the scene's tool) and its validation
    records from the journal."""
    _check_campaign(Path(run_dir))
    model = load_model(run_dir)
    if model.method != "decomposed":
        raise SafelearnError("certification needs a decomposed model")
    if model.robot.tool is not None and abs(model.robot.tool - scene.tcp).max() > 1e-9:
        raise SafelearnError(f"the model was learned with another tool than scene "
                             f"{scene.name!r}'s")
    # a validation reading measured again is the new one (readings(): the remeasures)
    records = read_journal(Path(run_dir) / JOURNAL).readings()
    return model, [r for r in records if r.role == "validation"]


def _check_campaign(run_dir: Path) -> None:
    """A campaign that was stopped, or whose simulated real arm came inside a margin, is
    not a basis for certificates."""
    for d in (run_dir, probe_dir(run_dir)):
        if (d / STOPPED).exists():
            raise SafelearnError(f"{d}: the campaign was stopped (see {STOPPED}); its model "
                                 "is not certified")
    path = run_dir / SUMMARY
    if not path.exists():
        return
    summary = load_json_object(path)
    if "stopped" in summary:
        raise SafelearnError(f"{path}: the campaign was stopped; its model is not certified")
    for group in ("risk_zones_true_arm", "others_true_arm"):
        for name, d in (summary.get(group) or {}).items():
            if isinstance(d, dict) and d.get("violations"):
                raise SafelearnError(f"{path}: the simulated real arm came within the margin "
                                     f"of {name}; the campaign was not safe, its model is not "
                                     "certified")


def certify(run_dir: str | Path, scene: Scene, tasks: list[str] | None = None,
            progress: Progress | None = None,
            workspace: WorkspaceResult | None = None) -> CertificationResult:
    """Certificates of the run's learned model and of the nominal model for the scene's card
    tasks (all, or those named), with their joint paths and the digests of the files they
    were made from; ``.save(CERT.json)`` writes CERT.json and CERT.txt. With ``workspace``
    (a WS.json of this run and scene), a task whose every waypoint lies in its certified
    cells is certified by that membership; the others as before."""
    model, validation = load_run(run_dir, scene)
    robot = scene.mission_robot(load_robot(model.robot.name))
    chosen = select_tasks(scene, tasks)
    digests = run_digests(run_dir, scene, robot)
    membership = None
    if workspace is not None:
        workspace.check_digests(digests)

        def membership(name: str, m: DecomposedIK, task: CardTask) -> Certificate | None:
            return member_certificate(workspace, name, m, task)

    with phase(progress, "certifying the learned and the nominal IK", 2 * len(chosen),
               "tasks") as tick:
        return certify_models({"learned": model, "nominal": nominal_ik(robot)}, robot, scene,
                              chosen, validation, run_dir=str(run_dir), digests=digests,
                              progress=tick, membership=membership)


def certify_workspace(run_dir: str | Path, scene: Scene, offset_mm: float = 1.0,
                      angle_deg: float = 0.1, progress: Progress | None = None,
                      ) -> WorkspaceResult:
    """Region certificates of the run's learned model and of the nominal model over the
    scene's rack workspace (workspace.py): every slot's insertion line widened by
    ``offset_mm`` in x and z and ``angle_deg`` about each tool axis, in cells; with the
    digests of the files they were made from; ``.save(WS.json)``."""
    if not scene.has_tasks:
        raise SafelearnError(f"scene {scene.name} has no rack with tasks: no workspace to "
                             "certify")
    clearance = scene.rack.clearance / MM
    if not 0 <= offset_mm <= clearance or not 0 <= angle_deg <= 5:
        # further off, the card would cut into its own slot's guides, which a card task is
        # not checked against (its tolerances are meant to keep it clear of them)
        raise SafelearnError(f"--offset-mm must be within 0-{clearance:g} (the slot's "
                             "clearance) and --angle-deg within 0-5")
    model, validation = load_run(run_dir, scene)
    robot = scene.mission_robot(load_robot(model.robot.name))
    with phase(progress, "certifying the workspace (learned and nominal IK)",
               2 * scene.rack.slots, "slot regions") as tick:
        return workspace_certificates({"learned": model, "nominal": nominal_ik(robot)},
                                      robot, scene, validation, offset_mm * MM,
                                      angle_deg * DEG, run_dir=str(run_dir),
                                      digests=run_digests(run_dir, scene, robot),
                                      progress=tick)


def simulate(run_dir: str | Path, scene: Scene, deformation: Deformation | None,
             tasks: list[str] | None = None,
             certification: CertificationResult | None = None,
             faults: list[Fault] | None = None,
             progress: Progress | None = None) -> SimulationResult:
    """Run the learned joints of each task on the simulated drifted arm: exactly the joint
    paths of ``certification`` (refused when its digests are not those of the run, the
    scene and the robot given), or, without one, of certificates made now.

    Each reading is watched as an executor would: at every waypoint, against the learned
    model's prediction within the certificate's bound plus what a reading's noise may add
    (:func:`watch_noise`: the noise the campaign's readings showed);
    one outside stops that task before its next waypoint. ``faults`` (faults.py; CMD
    counts the waypoints sent, over the tasks in order) rehearse what that does."""
    model, validation = load_run(run_dir, scene)
    robot = scene.mission_robot(load_robot(model.robot.name))
    chosen = select_tasks(scene, tasks)
    if certification is not None:
        certification.check_digests(run_digests(run_dir, scene, robot))
    if certification is None:
        certification = certify_models({"learned": model}, robot, scene, chosen, validation)
    by_task = {c.task: c for c in certification.of_model("learned")}
    missing = [t.name for t in chosen if t.name not in by_task]
    if missing:
        raise SafelearnError(f"the certificates hold no learned certificate for {missing}: "
                             "certify those tasks first")
    results: list[_Simulated] = []
    sent = 0
    noise = watch_noise(model, scene)
    with phase(progress, "running the tasks on the simulated drifted arm", len(chosen),
               "tasks") as tick:
        for t in chosen:
            results.append(_simulated(t, by_task[t.name], model, robot, scene, deformation,
                                      faults, sent, noise))
            sent += results[-1].sent
            tick(len(results))
    source = None if deformation is None or deformation.source is None else \
        str(deformation.source)
    return SimulationResult.of(str(run_dir), scene.name, source,
                               [r.run for r in results])


#: the chance that a reading's noise alone takes it past simulate's watch (a stop, safe)
RISK_WATCH = 1e-4


def watch_noise(model: DecomposedIK, scene: Scene) -> float:
    """What a reading's noise may add to its distance from the certified model's prediction
    (m): the 3-D quantile at RISK_WATCH of the noise the campaign's readings showed (its
    upper confidence limit, bounds.reading_noise: the same sensor reads the tasks), so that
    the watch stops a tool that is off by more than the certificate's bound plus that
    noise; a model with no residual to show its noise (not a trig fit): the scene's
    declared sensor noise at the prior's sigmas."""
    noise = reading_noise(model)
    if noise is None or not np.isfinite(noise.position_m):
        return scene.prior.reading_noise
    return chi3(RISK_WATCH) * noise.position_m


@dataclass(frozen=True)
class _Simulated:
    run: TaskRun
    sent: int  # waypoints sent


def _simulated(t, cert, model, robot, scene, deformation, faults, sent,  # noqa: ANN001
               noise: float) -> _Simulated:
    """One task of :func:`simulate`, watched; the waypoints it sent."""
    if len(cert.q) != len(t.poses):
        raise SafelearnError(f"the certificate of {t.name} holds {len(cert.q)} joint "
                             f"vectors, the task has {len(t.poses)} waypoints")
    b_pos, b_ori = cert.figures.get("bound_pos_mm"), cert.figures.get("bound_ori_rad")
    watch = None
    if np.all(np.isfinite(cert.q)) and b_pos is not None and np.isfinite(b_pos) and \
            b_ori is not None and np.isfinite(b_ori):
        watch = Watch(forward_pose(model, cert.q), b_pos * 1e-3 + noise, b_ori)
    run = simulate_task(t, cert.q, robot, scene, deformation, faults=faults, start=sent,
                        watch=watch)
    # the waypoints sent: all, or up to the one the task stopped at (a stalled one was
    # sent too, it was not answered)
    return _Simulated(replace(run, certified=cert.certified),
                      len(cert.q) if run.stopped_at is None else run.stopped_at + 1)


# ------------------------------------------------------------------ report
def report(run_dir: str | Path, out: str | Path, scene: Scene | None = None,
           progress: Progress | None = None, command: str | None = None) -> Path:
    """report.html (figures embedded), report.md and report.json of a run in ``out``, from
    RUN_DIR's summary.json, journal, cert.json and (when present) sim.json; in ``scene``
    (default: the one the run was learned in, by the file it records, else by name),
    whose tool must be the model's; ``command``: what made it (shown in the report)."""
    with phase(progress, "writing the report (figures, the 3-D view)"):
        return write_report(run_dir, out, scene, command)


# ------------------------------------------------------------------ demo
#: each shipped robot's station: the scene ``demo --robot NAME`` runs the mission in
DEMO_SCENES = {"puma560": "station_rack", "station_arm": "station_arm_rack"}

@dataclass(frozen=True)
class DemoResult(JsonResult):
    """The demo's results: the relearning summary, the certificates, the simulation of the
    certified tasks (None when none was certified) and the report page."""

    relearn: RelearnSummary
    certification: CertificationResult
    simulation: SimulationResult | None
    report: str




def clear_demo_dir(out: Path) -> None:
    """Make ``out`` ready for a demo: absent, empty, or a previous demo's folder (it holds
    only what a demo writes, DEMO_FILES and their temporary files, which are removed).
    Anything else is refused before anything is removed: a demo never deletes a user's
    files (``--out .`` or a folder of one's own)."""
    if not out.exists():
        return
    if not out.is_dir():
        raise SafelearnError(f"{out} exists and is not a folder: choose another --out")
    entries = list(out.iterdir())
    foreign = sorted(p.name for p in entries if p.name not in DEMO_FILES
                     and not (p.name.startswith(".") and p.name.endswith(".tmp")))
    if foreign:
        shown = ", ".join(foreign[:4]) + (f" and {len(foreign) - 4} more" if len(foreign) > 4
                                          else "")
        raise SafelearnError(f"{out} holds files a demo does not write ({shown}): choose "
                             "another --out (nothing was removed)")
    for p in entries:
        if p.is_dir() and not p.is_symlink():
            shutil.rmtree(p)
        else:
            p.unlink()


def demo(out: str | Path, seed: int = 0, say: Say = lambda _: None,
         progress: Progress | None = None,
         scene: str | Path | None = None, robot: str = "puma560") -> DemoResult:
    """The whole mission on the shipped default scenario.

    A drifted PUMA 560 (drifts/puma560_drift_transmission.yaml: encoder offsets, gear
    error, DH deltas, its gripper 2 mm off) relearns its IK inside the station module of
    scenes/station_rack.yaml without going near the card rack; the learned IK (and the
    nominal one) is certified for the card tasks; the certified tasks insert and extract
    a card in every slot of the simulated arm; the report is written. ``say`` receives
    the lines to show. ``scene``: another scene with card tasks (a file or a shipped name;
    default the robot's station, DEMO_SCENES); ``robot``: another robot (shipped or a
    file), whose drift is then drawn from the deformation prior with ``seed`` (and written
    to OUT/drift.yaml). OUT may be a previous demo's folder (replaced); a folder with other
    files in it is refused (:func:`clear_demo_dir`).
    """
    out = Path(out)
    robot = load_robot(robot)
    if scene is None:
        if robot.name not in DEMO_SCENES:
            raise SafelearnError(f"no shipped station for robot {robot.name!r} (there are "
                                 f"{sorted(DEMO_SCENES)}): give --scene")
        scene = DEMO_SCENES[robot.name]
    scene = load_scene(scene)
    if not scene.has_tasks:
        raise SafelearnError(f"scene {scene.name} has no card tasks: the mission needs a rack "
                             "with tasks")
    require_scene(robot, scene)
    clear_demo_dir(out)
    if robot.name == "puma560":
        drift = load_deformation(data_path("drifts", "puma560_drift_transmission.yaml"))
    else:  # any other robot: a drift of the prior, kept with the run
        import yaml

        out.mkdir(parents=True, exist_ok=True)
        drawn = sample_deformation(np.random.default_rng(seed), tool=scene.tcp)
        write_atomic(out / DRIFT, yaml.safe_dump(drawn.to_dict(), sort_keys=False))
        drift = load_deformation(out / DRIFT)
    say(f"1/4 relearning {robot.name} drifted by {drift.source.name} in scene {scene.name} "
        "(safe knots, certified motions) ...")
    summary = relearn(robot, drift, RelearnOptions(seed=seed), out, scene=scene,
                      progress=progress)
    p = summary.plan
    if summary.probe is not None:
        say(f"    {summary.probe.text()}")
    say(f"    {summary.movements} movements ({summary.probe_movements} probe, "
        f"{summary.observations} observations, {summary.via_points} via points); "
        f"{p.knots_unsafe} of {p.knots_total} knots unsafe, {p.detours} OMPL detours, "
        f"planned in {summary.plan_s:.0f} s")
    for zone, r in (summary.risk_zones_true_arm or {}).items():
        say(f"    closest the drifted arm came to the {zone}: {r.min_distance_m * 1e3:.1f} mm "
            f"(margin {r.margin_m * 1e3:.0f} mm, {r.violations} violations)")
    nominal, learned = summary.nominal_check, summary.simulated_check
    say(f"    nominal IK on the drifted arm:   position error mean {nominal.pos_mean_mm:.3f} "
        f"mm (max {nominal.pos_max_mm:.3f}), orientation {nominal.ori_mean_rad:.2e} rad")
    say(f"    relearned IK on the drifted arm: position error mean {learned.pos_mean_mm:.2e} "
        f"mm (max {learned.pos_max_mm:.2e}), orientation {learned.ori_mean_rad:.2e} rad "
        f"(max {learned.ori_max_rad:.2e}), {learned.unreachable} unreachable")
    say("2/4 certifying the card tasks ...")
    cert = certify(out, scene, progress=progress)
    cert.save(out / CERT)
    s = cert.summary
    say(f"    learned IK: {s.learned_certified}/{s.tasks} tasks certified; nominal IK: "
        f"{s.nominal_certified}/{s.tasks}")
    say("3/4 inserting and extracting a card in every slot of the simulated drifted arm ...")
    done = [c.task for c in cert.of_model("learned") if c.certified]
    sim = simulate(out, scene, drift, done, cert, progress=progress) if done else None
    if sim:
        sim.save(out / SIM)
        m = sim.summary
        worst = max(r.lateral_mm for r in sim.results)
        say(f"    {m.succeeded}/{m.tasks} certified tasks succeeded (worst lateral error "
            f"{worst:.3g} mm), {m.false_certificates} false certificates")
    else:
        say("    no task certified: nothing is sent near the rack")
    say("4/4 writing the report ...")
    page = report(out, out / REPORT, progress=progress,
                  command=f"safelearn demo --out {out} --seed {seed} --robot {robot.name} "
                          f"--scene {scene.name}")
    say(f"results in {out}/ (model, plan, journal, summary, cert, sim); report: {page}")
    return DemoResult(summary, cert, sim, str(page))
