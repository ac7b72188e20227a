"""``relearn``: probe, plan, campaign, fit and check on the simulated drifted arm, in named
stages; ``plan``: a certified campaign plan alone."""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from ..arm import arm_class
from ..campaign import Journal, execute_plan, read_journal
from ..deformation import Deformation
from ..errors import ProtectiveStop, SafelearnError, SafetyViolation
from ..fileio import write_atomic
from ..learners import DecomposedIK, nominal_ik
from ..model_io import save_model
from ..planning import RelearnOptions, campaign_plan
from ..probe import Belief
from ..progress import Progress, phase
from ..records import Record
from ..resources import library_versions
from ..robot import Robot
from ..rundir import JOURNAL, PLAN, SUMMARY, probe_dir
from ..safety.collision import CollisionModel
from ..safety.scene import Scene, as_scene, load_scene
from ..safety.traversal import TraversalPlan, load_plan
from ..scene_check import require_scene
from ..sim.arm import Noise, SimulatedArm
from ..sim.evaluation import workspace_checks
from ..sim.faults import Fault, FaultyArm
from .probing import _check_plan_belief, _probe_knot_readings, _probe_plan, probed_knots
from .run import _Campaign
from .summaries import RelearnSummary, violations

DEFAULT_SCENE = "open"  # the arm on its deck


def relearn(robot: Robot, deformation: Deformation | None, options: RelearnOptions,
            run_dir: str | Path, scene: Scene | str | Path | None = None,
            plan_path: str | Path | None = None,
            resume: bool = False, progress: Callable[[int, int], None] | None = None,
            n_check: int = 400, accept_changes: bool = False,
            arm_at: str = "journal", faults: list[Fault] | None = None,
            arm: str = "kinematic") -> RelearnSummary:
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
    arm, to rehearse what the campaign does with them. ``arm``: the name of the arm the
    campaign runs on (arm.py's entry points: ``kinematic``, ``mujoco``, or a plug-in's).
    """
    if arm_at not in ("journal", "home"):
        raise SafelearnError(f"arm_at must be 'journal' or 'home', got {arm_at!r}")
    scene = None if scene is None else as_scene(scene)
    if plan_path is None and not resume and scene is not None:
        require_scene(robot, scene)  # can it do the scene's work at all? before anything
    run_dir = Path(run_dir)
    t0 = time.perf_counter()
    plan, scene = _given_plan(run_dir, scene, plan_path, resume)
    mrobot = scene.mission_robot(robot)
    probing = _probing(run_dir, plan, scene, options, plan_path, resume)
    tracker = progress if isinstance(progress, Progress) else None
    pdir, pplan = probe_dir(run_dir), None
    if probing:
        pplan = _probe_plan(pdir, robot, mrobot, scene, options, resume, tracker,
                            check_budget=plan is None)
    main_j = read_journal(run_dir / JOURNAL) if resume and (run_dir / JOURNAL).exists() \
        else None
    probe_j = read_journal(pdir / JOURNAL) if probing and resume and \
        (pdir / JOURNAL).exists() else None
    run_info = {"deformation": None if deformation is None else deformation.digest(),
                "noise_mm": options.noise_mm, "seed": options.seed,
                **({"noise_rad": options.noise_rad} if options.noise_rad else {}),
                **({"arm": arm} if arm != "kinematic" else {})}
    # an unknown name: refused before anything moves (the default is this module's own)
    arm_type = SimulatedArm if arm == "kinematic" else arm_class(arm)
    if probing and accept_changes:
        _refuse_a_stale_belief(run_info, main_j, probe_j)
    sim_arm = _simulated_arm(mrobot, deformation, options, faults, arm_at, main_j, probe_j,
                             plan, pplan, arm_type, scene)
    camp = _Campaign(run_dir, robot, mrobot, scene, deformation, sim_arm)
    belief: Belief | None
    precords: list[Record]
    believed, bscene, belief, precords = mrobot, scene, None, []
    if pplan is not None:
        believed, bscene, belief, precords = camp.probe(
            pplan, main_j is None, probe_j is not None, progress, run_info, accept_changes)
    plan = _campaign_plan(run_dir, plan, robot, scene, options, believed, bscene, pplan,
                          plan_path, tracker)
    camp.stages.append((run_dir, plan))
    t1 = time.perf_counter()
    collision = CollisionModel(believed, bscene)
    try:
        with phase(progress, "campaign", len(plan.commands), "movements") as tick:
            records = execute_plan(sim_arm, plan, run_dir, resume=resume,
                                   # tick(done, total): progress.phase types it tick(done)
                                   progress=tick,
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
    summary = _summary(camp, plan, pplan, model, options, records, extra, remeasured, belief,
                       n_check, progress, (t1 - t0, t2 - t1, t3 - t2))
    write_atomic(run_dir / SUMMARY, json.dumps(summary.to_json(), indent=2) + "\n")
    _refuse_unsafe(summary)
    return summary


def _refuse_a_stale_belief(run_info: dict, *journals: Journal | None) -> None:
    """A resume with another drift than a probed campaign's journals were written with:
    the campaign was planned and is watched with the probe's belief of the arm as it was,
    which no longer holds (a drift that grows after the probe stays inside the belief's
    envelope and takes the wrist inside a margin): nothing is sent, the arm is probed
    again in a new run. Another noise or seed is accepted (the belief still holds)."""
    for j in (j for j in journals if j is not None):
        if (j.header.get("run") or {}).get("deformation") != run_info.get("deformation"):
            raise SafelearnError(
                "the arm's drift changed since the probe (--accept-changes with another "
                "--deformation): the campaign was planned and is watched with the probe's "
                "belief of the arm as it was, which no longer holds; nothing was sent: start "
                "a new run, which probes the arm again (safelearn relearn --out NEW ...)")


def _given_plan(run_dir: Path, scene: Scene | None, plan_path: str | Path | None,
                resume: bool) -> tuple[TraversalPlan | None, Scene]:
    """The plan given (``plan_path``, or with ``resume`` RUN_DIR/plan.json; None: one is
    made) and the scene: the one given, else the plan's, else the arm on its deck."""
    own_plan = run_dir / PLAN
    plan = None
    if plan_path is not None:
        plan = load_plan(plan_path)
    elif resume and own_plan.exists():
        plan = load_plan(own_plan)
    if scene is None:  # the scene the plan was made for, or the arm on its deck
        scene = load_scene(DEFAULT_SCENE if plan is None else plan.scene_name)
    if plan is None and (run_dir / JOURNAL).exists():
        raise SafelearnError(f"{run_dir / JOURNAL} exists: use --resume to continue it, or "
                             "another --out")
    return plan, scene


def _probing(run_dir: Path, plan: TraversalPlan | None, scene: Scene,
             options: RelearnOptions, plan_path: str | Path | None, resume: bool) -> bool:
    """Does the run start with the probe? A plan given by the user is run as certified
    (with the prior); our own starts with the probe unless told not to, or unless there is
    nothing around the arm to probe for; a resumed one as it was planned."""
    probing = plan_path is None and (options.probe and bool(scene.obstacles) if plan is None
                                     else plan.meta.belief)
    pdir = probe_dir(run_dir)
    if resume and not probing and plan_path is None and (pdir / JOURNAL).exists():
        raise SafelearnError(f"{pdir} exists: this run started with the probe; resume it "
                             "without --no-probe")
    return probing


def _simulated_arm(mrobot: Robot, deformation: Deformation | None, options: RelearnOptions,
                   faults: list[Fault] | None, arm_at: str, main_j: Journal | None,
                   probe_j: Journal | None, plan: TraversalPlan | None,
                   pplan: TraversalPlan | None, arm_type: Any = SimulatedArm,
                   scene: Scene | None = None) -> SimulatedArm | FaultyArm:
    """The simulated drifted arm (``arm_type``: its class, arm.py; given ``scene`` when it
    takes one: an engine's arm moves among the obstacles), resting where the journals left
    it (or at home) and with the noise it drew already skipped: the run goes on as the
    uninterrupted one would."""
    at, skip = None, 0  # where the simulated arm rests, and the noise it drew already
    if main_j is not None:
        assert plan is not None  # a journal without a plan was refused (_given_plan)
        at, skip = main_j.rest(plan.commands), main_j.last + 1
        skip += len(pplan.commands) if pplan is not None else 0
    elif probe_j is not None:
        assert pplan is not None
        at, skip = probe_j.rest(pplan.commands), probe_j.last + 1
    if at is not None and arm_at == "home":
        at = mrobot.home
    import inspect

    where = {"scene": scene} if "scene" in inspect.signature(arm_type).parameters else {}
    arm = arm_type(mrobot, deformation, Noise(position_mm=options.noise_mm,
                                              orientation_rad=options.noise_rad),
                   rng=np.random.default_rng(options.seed), at=at, **where)
    if skip and hasattr(arm, "skip"):
        arm.skip(skip)  # the noise goes on as in the uninterrupted run
    return FaultyArm(arm, faults) if faults else arm


def _campaign_plan(run_dir: Path, plan: TraversalPlan | None, robot: Robot, scene: Scene,
                   options: RelearnOptions, believed: Robot, bscene: Scene,
                   pplan: TraversalPlan | None, plan_path: str | Path | None,
                   progress: Progress | None) -> TraversalPlan:
    """The campaign's plan: the one given, or one made now for the belief in force (the
    probe's calibrated robot, or the prior), checked against that belief; saved in
    RUN_DIR (the run holds the plan it ran)."""
    own_plan = run_dir / PLAN
    probing = pplan is not None
    if plan is None:
        plan = campaign_plan(robot, bscene, options, belief=believed if probing else None,
                             spent=0 if pplan is None else len(pplan.commands),
                             progress=progress,
                             probed=None if pplan is None else probed_knots(pplan))
        plan.meta = replace(plan.meta, belief=probing)
        run_dir.mkdir(parents=True, exist_ok=True)
        plan.save(own_plan)
    _check_plan_belief(plan, scene, believed, bscene, probing)
    if plan_path is not None and not own_plan.exists():  # the run holds the plan it ran
        run_dir.mkdir(parents=True, exist_ok=True)
        plan.save(own_plan)
    return plan


def _summary(camp: _Campaign, plan: TraversalPlan, pplan: TraversalPlan | None,
             model: DecomposedIK, options: RelearnOptions, records: list[Record],
             extra: list[Record], remeasured: int, belief: Belief | None, n_check: int,
             progress: Callable[[int, int], None] | None,
             times: tuple[float, float, float]) -> RelearnSummary:
    """RUN_DIR/summary.json: what the run did, what the journals prove of the true arm
    (simulation: the true drift is known here) and the model checked on ``n_check`` free
    poses of the drifted arm; ``times`` (s): planning, execution, fit."""
    robot, mrobot, scene, arm = camp.robot, camp.mrobot, camp.scene, camp.arm
    # the true arm (a FaultyArm's faults are in its readings; its truth is its inner arm's)
    truth = arm.arm if isinstance(arm, FaultyArm) else arm
    engine = getattr(truth, "contacts", None)
    cfg = model.config
    zones, others = camp.audit()
    checks = {}
    if n_check:
        with phase(progress, f"checking the learned and the nominal IK on {n_check} free "
                   "poses of the drifted arm"):
            learned, nominal = workspace_checks([model, nominal_ik(mrobot)], truth, scene,
                                                n_check, options.seed)
            checks = {"simulated_check": learned, "nominal_check": nominal}
    return RelearnSummary(
        robot=robot.name, scene=scene.name, method="decomposed", basis=cfg.basis,
        degree=cfg.degree, residual=cfg.residual, orientation=cfg.orientation,
        knots_per_axis={"theta": list(cfg.theta_counts), "nu": list(cfg.nu_counts)},
        movements=camp.movements(), observations=len(records) + len(extra),
        via_points=int(np.sum(plan.sample_of < 0)), movements_this_run=arm.movements,
        knots_left_out_or_filled={"theta": len(model.missing_theta),
                                  "nu": len(model.missing_nu)},
        plan=plan.summary, noise_mm=options.noise_mm, noise_rad=options.noise_rad,
        seed=options.seed,
        plan_s=times[0], execute_s=times[1], fit_s=times[2],
        f_condition=model.f_learned.diagnostics().get("condition"),
        g_condition=model.g_learned.diagnostics().get("condition"),
        tolerances={"position_mm": model.tolerances[0], "orientation": model.tolerances[1]},
        measured_again=remeasured, read_again=camp.read_again,
        probe_movements=0 if pplan is None else len(pplan.commands),
        movement_costs=plan.meta.movements,
        probe=belief, risk_zones_true_arm=zones or None, others_true_arm=others, **checks,
        scene_file=None if scene.source is None else str(Path(scene.source).resolve()),
        scene_digest=scene.digest, libraries=library_versions(),
        # an engine's arm: its name and the contacts its engine reported
        arm=None if engine is None else getattr(truth, "name", type(truth).__name__),
        engine_contacts=None if engine is None else [list(c) for c in engine])


def _refuse_unsafe(summary: RelearnSummary) -> None:
    """A campaign whose simulated real arm came within a margin was not safe: its summary
    is written, the run raises SafetyViolation (exit 3)."""
    said = violations(summary.risk_zones_true_arm, summary.others_true_arm)
    if summary.engine_contacts:
        first = summary.engine_contacts[0]
        said = (f"{said}; " if said else "") + (
            f"the {summary.arm} arm's engine reported {len(summary.engine_contacts)} contacts "
            f"(the first at movement {first[0]}: {first[1]} with {first[2]})")
    if said:
        raise SafetyViolation(f"{said}: the campaign was not safe", summary)


def plan(robot: Robot, scene: Scene | str | Path, options: RelearnOptions | None = None,
         progress: Callable[[int, int], None] | None = None) -> TraversalPlan:
    """A certified campaign plan (save it with ``.save(PATH)``; its figures are
    ``.summary``, a :class:`PlanSummary`): with ``options.budget`` the most knots that fit
    it; without ``options.knots`` the knots per axis grow from the fewest the basis needs
    until the trig fit on the safe knots is well determined."""
    options = RelearnOptions() if options is None else options
    scene = as_scene(scene)
    require_scene(robot, scene)
    return campaign_plan(robot, scene, options, progress=progress)
