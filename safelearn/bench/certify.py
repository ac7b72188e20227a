"""``safelearn bench certify``: are the certificates sound, with and without faults?

Clean study (default): K random drifts from the deformation prior
(sample_deformation, the gripper 2 mm off on average; trial i's seed from
``trial_seed(--seed, 1, i)``); for each,
the PUMA relearns in scenes/station_rack.yaml through ``app.relearn`` (one plan,
made once: it depends on the nominal robot and the scene only), every card task is
certified, then simulated on the drifted arm. Writes
reports/certify_soundness.json and .md with ``trials``, ``false_certificates``
(certified but failed in simulation), ``coverage`` (certified / would have
succeeded), ``nominal_certified`` (tasks the nominal IK got certified) and
``tightness`` (each task's bound over the true arm's error along its certified path:
median, closest and loosest, and how many bounds held; target median <= TIGHT_MEDIAN).

Fault study (``--faults``, reports/certify_faults.*): the same campaign rehearsed
with what the prior does not cover. First the named beyond-prior drifts, then
trial i (the same seeds) takes in turn:

    outlier_random     a drift inside the prior; the reading of one observation
                       command, drawn at random, off by 1-10 mm in a random direction
    outlier_leverage   the same at one of the EIGHT theta-grid readings the fit leans
                       on most (hat-matrix leverage)
    turn_random        a drift inside the prior; the orientation of one observation
                       command, drawn at random, turned by 1e-4 to 1e-2 rad (log-uniform)
                       about a random axis, its position untouched
    turn_leverage      the same at one of the EIGHT highest-leverage theta readings
    beyond_prior       a drift of the prior's form scaled by 1.5-10, no fault
    grow_after_probe   a drift inside the prior; from a movement after the probe on,
                       the d of link 2, 3 or 4 is 10-60 mm longer (the arm changes
                       silently after the belief was formed)
    slip_last          a drift inside the prior; a joint slips 0.5-2 deg on the last
                       movement (home)
    slip_via           the same from a via point on, drawn at random
    tool_shift         a drift inside the prior, a clean campaign; the certified tasks
                       run once more on the arm with its tool point moved 0.3-1 mm in a
                       random direction: how many went outside a tolerance after their
                       first waypoint (the watch must stop them before)

The drifts (named, beyond_prior and grow_after_probe) run the whole campaign as
``safelearn relearn`` does: the probe, a plan for the belief it supports, the campaign
(the plan is made in the trial: slower); the outliers run the study's fixed plan (made with the
prior). Each trial ends finished (then certified and simulated), with a protective
stop (the probe refuses too), or stopped by a reading that still disagrees after
it was measured again; every
motion is checked on the true arm (the audit of ``relearn``: each risk zone, the
other obstacles, self-collision, the real tool; a slipped joint or a grown link as
the arm really moved). Targets: 0 false certificates, 0 motions inside a margin, no
moved tool outside a tolerance after a task's first waypoint.

The trials run as a study (``bench/study.py``: in process, on local Dask workers or on a
cluster), each journaled as it lands in ``<report>.trials.jsonl`` beside the study's plan
(``<report>.plan.json``); ``--resume`` continues both.
"""

from __future__ import annotations

import json
import os
import tempfile
import time
from collections.abc import Callable
from dataclasses import replace
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np

from .. import app
from ..bounds import RISK_TASK
from ..certificates import joint_path, path_deviation
from ..errors import SafelearnError, SafetyStop
from ..learners import DecomposedConfig
from ..planning import RelearnOptions, make_plan
from ..robot import Robot, load_robot
from ..rundir import PLAN, SUMMARY
from ..safety.scene import Scene, load_scene
from ..safety.traversal import TraversalPlan, load_plan
from ..scene_check import require_scene
from ..sim.arm import SimulatedArm
from ..tasks import card_tasks, physics_counts
from .certify_report import markdown, missed, tightness
from .certify_trials import (
    KINDS,
    PROBED,
    STREAM_RUN,
    SoundnessTrial,
    TrialSpec,
    clean_items,
    detectable_turn,
    fault_items,
    spec_of,
)
from .study import Study, StudyOptions, check_journal, trial_seed


def trial(spec: TrialSpec, plan_path: Path | None, robot: Robot, scene: Scene,
          noise_mm: float, work: Path, run_seed: int, noise_rad: float = 0.0,
          physics: bool = False) -> SoundnessTrial:
    """Relearn ``spec.drift`` (with the plan, or for a drift the probe and a plan of its
    own) through the use case of ``safelearn relearn``
    (faults injected, readings measured again, the true arm audited); when it finishes,
    certify and simulate every card task as ``safelearn certify`` / ``simulate`` do.
    ``run_seed`` seeds the run (its measurement noise); ``physics``: the certified tasks are
    also played in MuJoCo (simulate --physics)."""
    run_dir = work / f"trial{spec.trial}"
    options = RelearnOptions(noise_mm=noise_mm, noise_rad=noise_rad, seed=run_seed)
    if spec.kind in PROBED:  # the probe, and a plan of its own
        plan_path = None
    outcome, stop = "finished", None
    try:
        app.relearn(robot, spec.drift, options, run_dir, scene, plan_path=plan_path, n_check=0,
                    faults=spec.faults)
    except SafetyStop as exc:  # a protective stop, a reading that stays wrong, a violation
        outcome = "violation" if type(exc).__name__ == "SafetyViolation" else \
            "outlier" if type(exc).__name__ == "OutlierReading" else "stopped"
    summary = json.loads((run_dir / SUMMARY).read_text())
    distances = {**(summary.get("risk_zones_true_arm") or {}),
                 **(summary.get("others_true_arm") or {})}
    rack = (summary.get("risk_zones_true_arm") or {}).get("rack")
    if outcome != "finished" and "stopped" in summary:
        stop = int(summary["stopped"]["command"])
    row: dict[str, Any] = dict(trial=spec.trial, kind=spec.kind, seed=spec.seed, detail=spec.detail,
               outcome=outcome, stop_command=stop,
               movements=int(summary["movements_this_run"]),
               measured_again=int(summary.get("measured_again", 0)),
               violations=sum(int(d["violations"]) for d in distances.values()),
               # to 1e-4 mm: coal's GJK answer moves by up to 1e-11 m with the last bits of
               # its input, which numpy can compute differently in another process
               closest_rack_mm=None if rack is None else round(rack["min_distance_m"] * 1e3, 4))
    turns = [f for f in spec.faults if np.any(f.turn)]
    if turns and plan_path is not None:  # how large it was beside what the check must flag
        row.update(turn_rad=float(np.linalg.norm(turns[0].turn)), detectable_rad=detectable_turn(
            load_plan(plan_path), turns[0].at, max(scene.prior.measurement_rad, noise_rad)))
    if row["outcome"] != "finished":
        return SoundnessTrial(**row)
    cert = app.certify(run_dir, scene)
    # the arm the tasks meet: as it ended the campaign (a grown link, a slipped joint)
    grown = sum((f.value for f in spec.faults if f.kind == "grow"), np.zeros(6))
    slipped = sum((f.value for f in spec.faults if f.kind == "slip"), np.zeros(6))
    drift = spec.drift if not (np.any(grown) or np.any(slipped)) else replace(
        spec.drift, dd=np.asarray(spec.drift.dd, float) + grown, source=None,
        joint_offsets=np.asarray(spec.drift.joint_offsets, float) + slipped)
    sim = app.simulate(run_dir, scene, drift, certification=cert, physics=physics)
    if sim.physics is not None:
        played = physics_counts(sim.physics)
        row.update(physics_inserts=played["inserts"], physics_seated=played["seated"],
                   physics_jammed=played["jammed"], physics_peak_guide_n=played["peak_guide_n"],
                   physics_other_contacts=played["touched"])
    learned = {c.task: c for c in cert.of_model("learned")}
    ok = [learned[r.task].certified for r in sim.results]
    good = [r.success for r in sim.results]
    pairs = list(zip(ok, good, strict=True))
    if spec.shift is not None:  # the tasks once more, on the arm with its tool moved
        assert drift.tool is not None  # sample_deformation draws a tool
        moved = app.simulate(run_dir, scene, replace(drift, tool=drift.tool + spec.shift,
                                                     source=None), certification=cert)
        runs = [r for r in moved.results if learned[r.task].certified]
        row.update(shift_stopped=sum(r.stopped_at is not None for r in runs),
                   shift_misses=sum(r.stopped_at != 0 and (r.lateral_mm > r.lateral_tol_mm or
                                                           r.angular_rad > r.angular_tol_rad)
                                    for r in runs))
    truth = SimulatedArm(scene.mission_robot(robot), drift)  # noise-free, the true arm
    poses = {t.name: t.poses for t in card_tasks(scene)}
    bound_true = []
    for c in learned.values():
        if c.q.size:
            e_p, e_o = path_deviation(truth.true_pose(joint_path(c.q)), poses[c.task])
            bound_true.append([c.figures.bound_pos_mm, e_p * 1e3, c.figures.bound_ori_rad,
                               e_o])
    return SoundnessTrial(
        **row, certified=sum(ok), succeeded=sum(good), bound_true=bound_true,
        false_certificates=sum(o and not g for o, g in pairs),
        certified_and_succeeded=sum(o and g for o, g in pairs),
        nominal_certified=cert.summary.nominal_certified,
        max_lateral_mm=max(0.0, *(r.lateral_mm for r in sim.results)),
        max_bound_mm=max(0.0, *(c.figures.bound_pos_mm for c in learned.values())))


@lru_cache(maxsize=2)
def _loaded(robot_name: str, scene_name: str, scene_digest: str, plan_text: str,
            ) -> tuple[Robot, Scene, TraversalPlan]:
    """The study's robot, scene and plan in this process (a worker loads them once)."""
    robot, scene = load_robot(robot_name), load_scene(scene_name)
    if scene.digest != scene_digest:
        raise SafelearnError(f"this worker's scene {scene_name!r} differs from the study's "
                             "(another safelearn version installed on it?)")
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / PLAN
        path.write_text(plan_text)
        plan = load_plan(path)
    return robot, scene, plan


def study_trial(shared: dict, item: dict) -> dict:
    """One trial of the study, as a study task: a pure function of ``shared`` (robot, scene
    and its digest, the plan's text, the noise, the master seed) and ``item``."""
    robot, scene, plan = _loaded(shared["robot"], shared["scene"], shared["scene_digest"],
                                 shared["plan"])
    spec = spec_of(item, plan, scene)
    with tempfile.TemporaryDirectory() as tmp:
        plan_path = Path(tmp) / PLAN
        plan_path.write_text(shared["plan"])
        run_seed = trial_seed(shared["seed"], STREAM_RUN, spec.trial)
        return trial(spec, plan_path, robot, scene, shared["noise_mm"], Path(tmp),
                     run_seed, shared.get("noise_rad", 0.0),
                     bool(shared.get("physics"))).to_json()


#: the robot and the scene a study is of unless it is given others
ROBOT, SCENE = "puma560", "station_rack"


def study_stem(faults: bool, noise_mm: float, noise_rad: float, quick: bool,
               robot: str = ROBOT, scene: str = SCENE, kinds: tuple[str, ...] | None = None,
               physics: bool = False) -> str:
    """The name of a study's files under ``out``: its kind, its noise, its robot and scene
    when they are not the default ones, the fault kinds when not all, and ``_quick`` for a
    reduced run (so that it never overwrites the full study's report)."""
    noise = (f"_noise{noise_mm:g}mm" if noise_mm else "") + (
        f"_{noise_rad:g}rad" if noise_rad else "")
    where = "" if (robot, scene) == (ROBOT, SCENE) else f"_{robot}_{scene}"
    some = "" if not kinds or tuple(kinds) == KINDS else "_" + "_".join(kinds)
    return (("certify_faults" if faults else "certify_soundness") + noise + where + some
            + ("_physics" if physics else "") + ("_quick" if quick else ""))


def run(out: Path, say: Callable[[str], None], quick: bool = False,
        trials: int | None = None, noise_mm: float = 0.0, faults: bool = False,
        noise_rad: float = 0.0, study: StudyOptions | None = None,
        robot_name: str = ROBOT, scene_name: str = SCENE,
        kinds: tuple[str, ...] | None = None, physics: bool = False) -> dict:
    """The study (module docstring) of ``robot_name`` in ``scene_name`` (shipped names or
    files; a scene with card tasks): its trials, then REPORT.json and REPORT.md under
    ``out``; ``say`` receives the lines to show; ``kinds``: the fault study's trials cycle
    through these kinds only (default all, KINDS), after the named drifts; ``physics``: each
    finished trial's certified tasks also played in MuJoCo. -> the report's figures."""
    study = study or StudyOptions()
    unknown = sorted(set(kinds or ()) - set(KINDS))
    if unknown or (kinds and not faults):
        raise SafelearnError(f"--kinds {unknown or list(kinds or ())}: the fault study's kinds "
                             f"are {', '.join(KINDS)} (with --faults)")
    robot = load_robot(robot_name)
    scene = load_scene(scene_name)
    if not scene.has_tasks:
        raise SafelearnError(f"scene {scene.name} has no card tasks: a certify study needs "
                             "a rack with tasks")
    require_scene(robot, scene)
    out.mkdir(parents=True, exist_ok=True)
    K = trials if trials is not None else (2 if quick else 100)
    # a robot file of one's own named as a shipped robot (its scene's home poses apply) is
    # named by its file: its study does not overwrite the shipped robot's
    label = robot.name if robot.source is None or robot.source.stem == robot.name \
        else robot.source.stem
    stem = study_stem(faults, noise_mm, noise_rad, quick, label, scene.name, kinds,
                      physics)
    journal = out / f"{stem}.trials.jsonl"
    if study.resume:
        check_journal(journal, stem)
    t0 = time.perf_counter()
    # quick: degree 1 on 4 knots (a coarser model, larger bounds: still no false certificate)
    cfg = DecomposedConfig(4, 4, "trig", 1) if quick else DecomposedConfig(5, 5, "trig", 2)
    plan_file = out / f"{stem}.plan.json"  # kept beside the journal: a resumed study
    with Study(study, say) as runner:
        if study.resume and plan_file.exists() and journal.exists():  # goes on with its plan
            # (the journal's digest covers the plan's: another plan is refused with it)
            plan = load_plan(plan_file)
            say(f"  the study's plan: {plan_file}")
        else:
            say(f"  planning the study's campaign (seed {study.seed})"
                + (f" on {study.where()}" if runner.parallel else ""))
            plan, _ = make_plan(robot, scene, cfg, seed=study.seed, auto_knots=not quick,
                                pool=runner if runner.parallel else None)
            if plan_file.exists():  # kept aside with the journal it belongs to
                os.replace(plan_file, plan_file.with_name(plan_file.name + ".previous"))
            plan.save(plan_file)
        items = (fault_items(K, study.seed, named=0 if kinds else 1 if quick else 4,
                             kinds=kinds or KINDS) if faults else clean_items(K, study.seed))
        plan_text = plan_file.read_text()
        shared = {"robot": str(robot_name), "scene": str(scene_name),
                  "scene_digest": scene.digest,
                  "plan": plan_text, "noise_mm": noise_mm, "seed": study.seed, "quick": quick,
                  **({"noise_rad": noise_rad} if noise_rad else {}),
                  **({"physics": True} if physics else {})}
        assert scene.rack is not None  # a scene with tasks has its rack
        tasks = 2 * scene.rack.slots
        t_trials = time.perf_counter()
        rows = [SoundnessTrial(**r) for r in runner.run_trials(
            study_trial, shared, items, journal, label=stem,
            line=lambda r: SoundnessTrial(**r).text(len(items), tasks),
            identity={**shared, "plan": plan.digest()})]
    finished = [r for r in rows if r.outcome == "finished"]
    succeeded = sum(r.succeeded for r in finished)
    result = {"study": "faults" if faults else "clean", "trials": len(rows), "trials_asked": K,
              "seed": study.seed, "robot": robot.name, "scene": scene.name,
              "robot_arg": str(robot_name), "scene_arg": str(scene_name),
              "tasks_per_trial": tasks, "noise_mm": noise_mm, "noise_rad": noise_rad,
              "quick": quick, **({"kinds": list(kinds)} if kinds else {}),
              **({"physics": True} if physics else {}),
              "finished": len(finished), "stopped": sum(r.outcome == "stopped" for r in rows),
              "outlier_stops": sum(r.outcome == "outlier" for r in rows),
              "measured_again": sum(r.measured_again for r in rows),
              "violations": sum(r.violations for r in rows),
              "false_certificates": sum(r.false_certificates for r in rows),
              "coverage": (sum(r.certified_and_succeeded for r in rows) / succeeded
                           if succeeded else None),
              "nominal_certified": sum(r.nominal_certified for r in rows),
              "certified": sum(r.certified for r in rows), "succeeded": succeeded,
              **tightness(rows), "risk_per_task": RISK_TASK,
              "plan_movements": len(plan.commands), "bench_s": time.perf_counter() - t0,
              "plan_s": t_trials - t0, "trials_s": time.perf_counter() - t_trials,
              "ran_on": study.where(), "rows": [r.to_json() for r in rows]}
    (out / f"{stem}.json").write_text(json.dumps(result, indent=1) + "\n")
    (out / f"{stem}.md").write_text(markdown(result))
    cov = "n/a" if result["coverage"] is None else f"{result['coverage']:.3f}"
    miss = missed(result)
    say(f"  {result['trials']} trials: {result['certified']} tasks certified, "
        f"{result['false_certificates']} false certificates, coverage {cov}, "
        f"{result['violations']} motions inside a margin"
        + (f" (MISSED: {'; '.join(miss)})" if miss else " (targets met)"))
    return result

