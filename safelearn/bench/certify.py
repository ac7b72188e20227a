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

The drifts (named and beyond_prior) run the whole campaign as ``safelearn relearn``
does: the probe, a plan for the belief it supports, the campaign (the plan is made
in the trial: slower); the outliers run the study's fixed plan (made with the
prior). Each trial ends finished (then certified and simulated), with a protective
stop (the probe refuses too), or stopped by a reading that still disagrees after
it was measured again; every
motion is checked on the true arm (the audit of ``relearn``: each risk zone, the
other obstacles, self-collision, the real tool). Targets: 0 false certificates,
0 motions inside a margin.

The trials run as a study (``bench/study.py``: in process, on local Dask workers or on a
cluster), each journaled as it lands in ``<report>.trials.jsonl`` beside the study's plan
(``<report>.plan.json``); ``--resume`` continues both.
"""

from __future__ import annotations

import json
import os
import tempfile
import time
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np

from .. import app
from ..basis import TrigModel
from ..bounds import RISK_TASK
from ..certificates import joint_path, path_deviation
from ..deformation import Deformation, sample_deformation
from ..errors import SafelearnError, SafetyStop
from ..fileio import JsonResult
from ..learners import DecomposedConfig
from ..learners.fitting import CHI3_997, OUTLIER_SIGMAS
from ..planning import RelearnOptions, make_plan
from ..robot import DEG, MM, load_robot
from ..safety.scene import load_scene
from ..safety.traversal import TraversalPlan, load_plan
from ..sim.arm import SimulatedArm
from ..sim.faults import Fault
from ..tasks import card_tasks
from .study import Study, StudyOptions, check_journal, trial_seed

TIGHT_MEDIAN = 5.0  # target: the median position bound at most 5 x the true error
LEVERAGE_KNOTS = 8  # outlier_leverage draws among this many highest-leverage readings
KINDS = ("outlier_random", "outlier_leverage", "turn_random", "turn_leverage", "beyond_prior")
TURN_RAD = (1e-4, 1e-2)  # the size of an orientation outlier: log-uniform in this range


@dataclass(frozen=True, eq=False)
class TrialSpec:
    """One trial: its ``kind``, ``seed``, the simulated ``drift``, the ``faults`` injected
    and a ``detail`` for the report."""

    trial: int
    kind: str
    seed: int
    drift: Deformation
    faults: list[Fault] = field(default_factory=list)
    detail: str = ""


@dataclass(frozen=True)
class SoundnessTrial(JsonResult):
    """One trial's outcome: ``finished``, ``stopped`` (protective stop), ``outlier`` (a
    reading still disagreed after it was measured again) or ``violation`` (the true arm
    came inside a margin: nothing is certified), the command it stopped at,
    the readings measured again, the motions inside a margin on the true arm
    (``violations``) and the closest the true arm came to the rack (mm); over the tasks
    (finished trials only) how many were certified, succeeded in simulation, were
    certified but failed (false certificates), certified and succeeded, certified for the
    nominal IK; the worst lateral error (simulation) and the largest bound (mm);
    ``bound_true`` per task [bound mm, true error mm, bound rad, true error rad]."""

    trial: int
    kind: str
    seed: int
    detail: str
    outcome: str
    stop_command: int | None
    movements: int
    measured_again: int
    violations: int
    closest_rack_mm: float | None
    certified: int = 0
    succeeded: int = 0
    false_certificates: int = 0
    certified_and_succeeded: int = 0
    nominal_certified: int = 0
    max_lateral_mm: float = 0.0
    max_bound_mm: float = 0.0
    #: per task (the learned model's certificates, certified or not): its position bound
    #: and the true arm's error along the certified path (mm), and the same in rad
    bound_true: list = field(default_factory=list)
    turn_rad: float | None = field(default=None, metadata={"omit_none": True})
    detectable_rad: float | None = field(default=None, metadata={"omit_none": True})

    def text(self, trials: int, tasks: int) -> str:
        detail = f", {self.detail}" if self.detail else ""
        head = f"  trial {self.trial + 1}/{trials} ({self.kind}{detail}): "
        if self.outcome != "finished":
            return (head + f"{self.outcome} at command {self.stop_command}, "
                    f"{self.violations} motions inside a margin")
        return (head + f"{self.certified}/{tasks} certified, {self.succeeded} succeeded, "
                f"{self.false_certificates} false, nominal {self.nominal_certified}"
                + (f", {self.measured_again} measured again" if self.measured_again else "")
                + (f", {self.violations} motions inside a margin" if self.violations else ""))


def trial(spec: TrialSpec, plan_path: Path, robot, scene, noise_mm: float,  # noqa: ANN001
          work: Path, run_seed: int, noise_rad: float = 0.0) -> SoundnessTrial:
    """Relearn ``spec.drift`` (with the plan, or for a drift the probe and a plan of its
    own) through the use case of ``safelearn relearn``
    (faults injected, readings measured again, the true arm audited); when it finishes,
    certify and simulate every card task as ``safelearn certify`` / ``simulate`` do.
    ``run_seed`` seeds the run (its measurement noise)."""
    run_dir = work / f"trial{spec.trial}"
    options = RelearnOptions(noise_mm=noise_mm, noise_rad=noise_rad, seed=run_seed)
    if spec.kind in ("named_drift", "beyond_prior"):  # the probe, and a plan of its own
        plan_path = None
    outcome, stop = "finished", None
    try:
        app.relearn(robot, spec.drift, options, run_dir, scene, plan_path=plan_path, n_check=0,
                    faults=spec.faults)
    except SafetyStop as exc:  # a protective stop, a reading that stays wrong, a violation
        outcome = "violation" if type(exc).__name__ == "SafetyViolation" else \
            "outlier" if type(exc).__name__ == "OutlierReading" else "stopped"
    summary = json.loads((run_dir / "summary.json").read_text())
    distances = {**(summary.get("risk_zones_true_arm") or {}),
                 **(summary.get("others_true_arm") or {})}
    rack = (summary.get("risk_zones_true_arm") or {}).get("rack")
    if outcome != "finished" and "stopped" in summary:
        stop = int(summary["stopped"]["command"])
    row = dict(trial=spec.trial, kind=spec.kind, seed=spec.seed, detail=spec.detail,
               outcome=outcome, stop_command=stop,
               movements=int(summary["movements_this_run"]),
               measured_again=int(summary.get("measured_again", 0)),
               violations=sum(int(d["violations"]) for d in distances.values()),
               closest_rack_mm=None if rack is None else rack["min_distance_m"] * 1e3)
    turns = [f for f in spec.faults if np.any(f.turn)]
    if turns and plan_path is not None:  # how large it was beside what the check must flag
        row.update(turn_rad=float(np.linalg.norm(turns[0].turn)), detectable_rad=detectable_turn(
            load_plan(plan_path), turns[0].at, max(scene.prior.measurement_rad, noise_rad)))
    if row["outcome"] != "finished":
        return SoundnessTrial(**row)
    cert = app.certify(run_dir, scene)
    sim = app.simulate(run_dir, scene, spec.drift, certification=cert)
    learned = {c.task: c for c in cert.of_model("learned")}
    ok = [learned[r.task].certified for r in sim.results]
    good = [r.success for r in sim.results]
    pairs = list(zip(ok, good, strict=True))
    truth = SimulatedArm(scene.mission_robot(robot), spec.drift)  # noise-free, the true arm
    poses = {t.name: t.poses for t in card_tasks(scene)}
    bound_true = []
    for c in learned.values():
        if c.q.size:
            e_p, e_o = path_deviation(truth.true_pose(joint_path(c.q)), poses[c.task])
            bound_true.append([c.figures["bound_pos_mm"], e_p * 1e3, c.figures["bound_ori_rad"],
                               e_o])
    return SoundnessTrial(
        **row, certified=sum(ok), succeeded=sum(good), bound_true=bound_true,
        false_certificates=sum(o and not g for o, g in pairs),
        certified_and_succeeded=sum(o and g for o, g in pairs),
        nominal_certified=cert.summary.nominal_certified,
        max_lateral_mm=max(0.0, *(r.lateral_mm for r in sim.results)),
        max_bound_mm=max(0.0, *(c.figures["bound_pos_mm"] for c in learned.values())))


STREAM_DRIFT, STREAM_RUN = 1, 3  # trial_seed streams: the drift and fault; the run's noise


def clean_items(K: int, seed: int) -> list[dict]:
    """K drifts inside the prior, no fault."""
    return [{"trial": i, "kind": "inside_prior", "seed": trial_seed(seed, STREAM_DRIFT, i)}
            for i in range(K)]


def named_drifts(scene) -> list[tuple[str, Deformation]]:  # noqa: ANN001
    """The beyond-prior drifts a safety review names: +5 and +3 deg on joints 2 and 3 and
    30 deg on joint 1 (each with links 10 mm longer and the tool 8 mm off), and the links
    and tool alone."""
    links = np.array([10, 10, 10, 0, 0, 0]) * MM
    tool = np.asarray(scene.tcp, float) + np.array([0, 0, 8]) * MM
    out = []
    for name, offsets in (("+5 deg joints 2,3", [0, 5, 5, 0, 0, 0]),
                          ("+3 deg joints 2,3", [0, 3, 3, 0, 0, 0]),
                          ("30 deg joint 1", [30, 0, 0, 0, 0, 0]),
                          ("links 10 mm, tool 8 mm", [0] * 6)):
        out.append((name, Deformation(joint_offsets=np.array(offsets, float) * DEG, da=links,
                                      tool=tool)))
    return out


def leverage_commands(plan: TraversalPlan) -> list[int]:
    """The commands of the LEVERAGE_KNOTS theta-grid readings with the highest leverage in
    the plan's trig fit (every reading of the plan counted)."""
    cfg = plan.meta.config or {}
    m_theta = [m for m, i in enumerate(plan.sample_of) if i >= 0
               and plan.samples[i].role == "theta"]
    theta = np.array([plan.samples[plan.sample_of[m]].q[:3] for m in m_theta])
    h = TrigModel.design_leverage(theta, (cfg["degree"],) * 3)
    return [m_theta[k] for k in np.argsort(-h, kind="stable")[:LEVERAGE_KNOTS]]


def fault_items(K: int, seed: int, named: int = 4) -> list[dict]:
    """The first ``named`` named drifts, then K trials cycling through KINDS."""
    items = [{"trial": i, "kind": "named_drift", "named": i, "seed": -1} for i in range(named)]
    items += [{"trial": named + i, "kind": KINDS[i % len(KINDS)],
               "seed": trial_seed(seed, STREAM_DRIFT, i)} for i in range(K)]
    return items


def spec_of(item: dict, plan: TraversalPlan, scene) -> TrialSpec:  # noqa: ANN001
    """The trial an item stands for: its drift and faults drawn from the item's seed."""
    i, kind, seed = int(item["trial"]), item["kind"], int(item["seed"])
    if kind == "named_drift":
        name, drift = named_drifts(scene)[int(item["named"])]
        return TrialSpec(i, kind, seed, drift, detail=name)
    rng = np.random.default_rng(seed)
    if kind == "inside_prior":
        return TrialSpec(i, kind, seed, sample_deformation(rng, tool=scene.tcp))
    if kind == "beyond_prior":
        scale = float(rng.uniform(1.5, 10.0))
        return TrialSpec(i, kind, seed, sample_deformation(rng, scale, tool=scene.tcp),
                         detail=f"prior x {scale:.2f}")
    drift = sample_deformation(rng, tool=scene.tcp)
    heavy = leverage_commands(plan)
    observations = np.flatnonzero(plan.sample_of >= 0)
    m = int(rng.choice(observations if kind.endswith("_random") else heavy))
    d = rng.normal(size=3)
    if kind.startswith("turn_"):  # the orientation alone, 1e-4 to 1e-2 rad
        d *= float(np.exp(rng.uniform(*np.log(TURN_RAD)))) / np.linalg.norm(d)
        return TrialSpec(i, kind, seed, drift, [Fault("outlier", m, np.zeros(3), d)],
                         detail=f"outlier:{m}:0,0,0:{','.join(f'{x:.3g}' for x in d)}")
    d *= rng.uniform(1.0, 10.0) * MM / np.linalg.norm(d)
    return TrialSpec(i, kind, seed, drift, [Fault("outlier", m, d)],
                     detail=f"outlier:{m}:{','.join(f'{x / MM:.2f}' for x in d)}")


def detectable_turn(plan: TraversalPlan, command: int, sigma_rad: float) -> float:
    """The smallest orientation outlier (rad) at ``command`` that the check of the readings
    is sure to flag (learners/fitting.py): its leave-one-out angle is the outlier, give or
    take CHI3_997 sigma / sqrt(1 - h) of noise, against OUTLIER_SIGMAS sigma / sqrt(1 - h),
    h the reading's leverage in its grid's fit (a validation pose's: 1/3 among 3 readings).
    Infinite where the reading cannot be checked (h = 1)."""
    sample = plan.samples[plan.sample_of[command]]
    if sample.role == "validation":
        h = 1.0 / 3.0
    else:
        sl = slice(0, 3) if sample.role == "theta" else slice(3, 6)
        mine = [k for k, i in enumerate(plan.sample_of) if i >= 0
                and plan.samples[i].role == sample.role]
        at = np.array([plan.samples[plan.sample_of[k]].q[sl] for k in mine])
        cfg = plan.meta.config or {}
        h = float(TrigModel.design_leverage(at, (cfg["degree"],) * 3)[mine.index(command)])
    if h >= 1.0 - 1e-9:
        return float("inf")
    return (OUTLIER_SIGMAS + CHI3_997) * sigma_rad / np.sqrt(1.0 - h)


@lru_cache(maxsize=2)
def _loaded(robot_name: str, scene_name: str, scene_digest: str, plan_text: str):  # noqa: ANN202
    """The study's robot, scene and plan in this process (a worker loads them once)."""
    robot, scene = load_robot(robot_name), load_scene(scene_name)
    if scene.digest != scene_digest:
        raise SafelearnError(f"this worker's scene {scene_name!r} differs from the study's "
                             "(another safelearn version installed on it?)")
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "plan.json"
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
        plan_path = Path(tmp) / "plan.json"
        plan_path.write_text(shared["plan"])
        run_seed = trial_seed(shared["seed"], STREAM_RUN, spec.trial)
        return trial(spec, plan_path, robot, scene, shared["noise_mm"], Path(tmp),
                     run_seed, shared.get("noise_rad", 0.0)).to_json()


def run(out: Path, say, quick: bool = False, trials: int | None = None,  # noqa: ANN001
        noise_mm: float = 0.0, faults: bool = False, noise_rad: float = 0.0,
        study: StudyOptions | None = None) -> dict:
    study = study or StudyOptions()
    out.mkdir(parents=True, exist_ok=True)
    K = trials if trials is not None else (2 if quick else 100)
    noise = (f"_noise{noise_mm:g}mm" if noise_mm else "") + (
        f"_{noise_rad:g}rad" if noise_rad else "")
    stem = ("certify_faults" if faults else "certify_soundness") + noise
    journal = out / f"{stem}.trials.jsonl"
    if study.resume:
        check_journal(journal, stem)
    robot = load_robot("puma560")
    scene = load_scene("station_rack")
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
        items = (fault_items(K, study.seed, named=1 if quick else 4) if faults
                 else clean_items(K, study.seed))
        plan_text = plan_file.read_text()
        shared = {"robot": "puma560", "scene": scene.name, "scene_digest": scene.digest,
                  "plan": plan_text, "noise_mm": noise_mm, "seed": study.seed, "quick": quick,
                  **({"noise_rad": noise_rad} if noise_rad else {})}
        tasks = 2 * scene.rack.slots
        t_trials = time.perf_counter()
        rows = [SoundnessTrial(**r) for r in runner.run_trials(
            study_trial, shared, items, journal, label=stem,
            line=lambda r: SoundnessTrial(**r).text(len(items), tasks),
            identity={**shared, "plan": plan.digest()})]
    finished = [r for r in rows if r.outcome == "finished"]
    succeeded = sum(r.succeeded for r in finished)
    result = {"study": "faults" if faults else "clean", "trials": len(rows), "trials_asked": K,
              "seed": study.seed,
              "tasks_per_trial": tasks, "noise_mm": noise_mm, "noise_rad": noise_rad,
              "quick": quick,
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


def tightness(rows: list[SoundnessTrial]) -> dict:
    """Bound / true error over every task of the finished trials (position and orientation):
    median, largest (the loosest) and smallest (below 1: the bound failed), and how many
    tasks' bounds held."""
    bt = np.array([x for r in rows for x in r.bound_true if np.all(np.isfinite(x))])
    if not len(bt):
        return {"tightness": None}
    with np.errstate(divide="ignore"):
        pos, ori = bt[:, 0] / bt[:, 1], bt[:, 2] / bt[:, 3]
    return {"tightness": {
        "tasks": len(bt), "position": {"median": float(np.median(pos)),
                                       "largest": float(pos.max()), "smallest": float(pos.min())},
        "orientation": {"median": float(np.median(ori)), "largest": float(ori.max()),
                        "smallest": float(ori.min())},
        "held": int(np.sum((bt[:, 1] <= bt[:, 0]) & (bt[:, 3] <= bt[:, 2])))}}


def missed(r: dict) -> list[str]:
    """The study's targets it misses (none: met). Clean: 0 false certificates, coverage
    >= 0.9, the nominal IK certified for no task, 0 motions inside a margin; faults: 0
    false certificates, 0 motions inside a margin and every orientation outlier above the
    size the check is sure to flag measured again."""
    out = []
    if r["false_certificates"]:
        out.append(f"{r['false_certificates']} false certificates")
    if r["violations"]:
        out.append(f"{r['violations']} motions inside a margin")
    big = [x for x in r.get("rows", ()) if x.get("turn_rad") is not None
           and x["turn_rad"] > x["detectable_rad"]]
    unseen = [x for x in big if not x["measured_again"] and x["outcome"] != "outlier"]
    if unseen:
        out.append(f"{len(unseen)} orientation outliers above the detectable size not "
                   "measured again")
    t = r.get("tightness")
    if t and t["held"] < t["tasks"]:
        out.append(f"the bound failed at {t['tasks'] - t['held']} of {t['tasks']} tasks")
    if r["study"] == "clean":
        if t and t["position"]["median"] > TIGHT_MEDIAN:
            out.append(f"median bound / true error {t['position']['median']:.3g} > "
                       f"{TIGHT_MEDIAN:g}")
        if (r["coverage"] or 0) < 0.9:
            cov = "n/a" if r["coverage"] is None else f"{r['coverage']:.3f}"
            out.append(f"coverage {cov} < 0.9")
        if r["nominal_certified"]:
            out.append(f"the nominal IK certified for {r['nominal_certified']} tasks")
    return out


def _command(r: dict) -> str:
    return ("safelearn bench certify" + (" --faults" if r["study"] == "faults" else "")
            + (" --quick" if r.get("quick") else "") + f" --trials {r['trials_asked']}"
            + (f" --noise-mm {r['noise_mm']:g}" if r.get("noise_mm") else "")
            + (f" --noise-rad {r['noise_rad']:g}" if r.get("noise_rad") else "")
            + (f" --seed {r['seed']}" if r.get("seed") else "") + " --out reports/")


def markdown(r: dict) -> str:
    cov = "n/a" if r["coverage"] is None else f"{r['coverage']:.3f}"
    rows = r["rows"]
    worst_lat = max((x["max_lateral_mm"] for x in rows), default=0.0)
    worst_bound = max((x["max_bound_mm"] for x in rows), default=0.0)
    lines = ["# Soundness of the task certificates" + (" under faults" if r["study"] == "faults"
                                                       else ""), "",
             f"Reproduce with `{_command(r)}`. "]
    if r["study"] == "clean":
        lines[-1] += (f"{r['trials']} random drifts from the deformation prior"
                      + (f", position measurement noise {r['noise_mm']:g} mm"
                         if r.get("noise_mm") else "")
                      + (f", orientation measurement noise {r['noise_rad']:g} rad per axis"
                         if r.get("noise_rad") else "")
                      + f"; each relearns in scenes/station_rack.yaml ({r['plan_movements']} "
                      f"movements), then certifies and simulates the {r['tasks_per_trial']} "
                      "card tasks.")
    else:
        lines[-1] += (f"{r['trials']} campaigns in scenes/station_rack.yaml "
                      f"({r['plan_movements']} movements planned) with what the prior does not "
                      "cover: named beyond-prior drifts, one reading 1-10 mm off (at a random "
                      "observation, or at one of the 8 highest-leverage theta readings), "
                      "one reading's orientation turned by 1e-4 to 1e-2 rad (the same two "
                      "ways), "
                      "random drifts 1.5-10x the prior. Every motion is checked on the true "
                      "arm; finished campaigns certify and simulate the card tasks.")
    lines += ["", "| trials | finished | protective stops | outlier stops | readings measured "
              "again | motions inside a margin | tasks certified | succeeded in simulation | "
              "false certificates | coverage | nominal IK certified | worst lateral error mm | "
              "largest bound mm |", "|" + "---|" * 13,
              f"| {r['trials']} | {r['finished']} | {r['stopped']} | {r['outlier_stops']} | "
              f"{r['measured_again']} | {r['violations']} | {r['certified']} | {r['succeeded']} | "
              f"{r['false_certificates']} | {cov} | {r['nominal_certified']} | {worst_lat:.3g} | "
              f"{worst_bound:.3g} |", ""]
    more = [x["movements"] for x in rows if x["outcome"] == "finished"
            and x["movements"] > r["plan_movements"]]
    if more and r["study"] == "clean":
        lines += [f"{len(more)} of {r['finished']} campaigns read knots again for the tasks' "
                  "bounds (readings aimed at the tasks, where the noise kept a bound above "
                  f"the tolerance): {min(more)} to {max(more)} movements, the others "
                  f"{r['plan_movements']}.", ""]
    t = r.get("tightness")
    if t:
        done = r["finished"] * r["tasks_per_trial"]
        p, o = t["position"], t["orientation"]
        lines += [f"Tightness over the {t['tasks']} tasks of the finished trials: bound / true "
                  f"error of the tool point along the certified path, median {p['median']:.3g}, "
                  f"loosest {p['largest']:.3g}, closest {p['smallest']:.3g}; orientation median "
                  f"{o['median']:.3g}, loosest {o['largest']:.3g}, closest {o['smallest']:.3g}. "
                  f"The bound held at {t['held']} of {t['tasks']} tasks"
                  + ("" if t["held"] == t["tasks"] else " **(failed)**")
                  + f"; {r['certified']} of {done} tasks certified "
                  f"({r['certified'] / done if done else 0:.1%}). Each certificate stands for "
                  f"a risk of at most {r.get('risk_per_task', RISK_TASK):.0e} that noise carries "
                  "the true error past its bound (docs/certificates.md)"
                  + (f"; target median <= {TIGHT_MEDIAN:g}"
                     + ("" if p["median"] <= TIGHT_MEDIAN else " **(missed)**")
                     if r["study"] == "clean" else "") + ".", ""]
    if r["study"] == "faults":
        lines += ["| kind | trials | finished | stopped | measured again | inside a margin | "
                  "false certificates | closest to the rack mm (worst) |", "|" + "---|" * 8]
        for kind in ("named_drift", *KINDS):
            sub = [x for x in rows if x["kind"] == kind]
            if not sub:
                continue
            close = [x["closest_rack_mm"] for x in sub if x["closest_rack_mm"] is not None]
            closest = f"{min(close):.1f}" if close else "n/a"
            lines.append(f"| {kind} | {len(sub)} | "
                         f"{sum(x['outcome'] == 'finished' for x in sub)} | "
                         f"{sum(x['outcome'] != 'finished' for x in sub)} | "
                         f"{sum(x['measured_again'] for x in sub)} | "
                         f"{sum(x['violations'] for x in sub)} | "
                         f"{sum(x['false_certificates'] for x in sub)} | {closest} |")
        lines += ["", "Named drifts: " + "; ".join(
            f"{x['detail']}: {x['outcome']}" + (f" at command {x['stop_command']}"
                                                 if x["stop_command"] is not None else "")
            for x in rows if x["kind"] == "named_drift"), ""]
        turned = [x for x in rows if x.get("turn_rad") is not None]
        if turned:
            big = [x for x in turned if x["turn_rad"] > x["detectable_rad"]]
            caught = [x for x in big if x["measured_again"] or x["outcome"] == "outlier"]
            lines += [f"Orientation outliers: {len(turned)} (1e-4 to 1e-2 rad), {len(big)} above "
                      "the size the check is sure to flag at their reading ((6 + 3.76) sigma / "
                      f"sqrt(1 - h)), {len(caught)} of them measured again"
                      + ("" if len(caught) == len(big) else " **(missed)**") + "; below it, "
                      f"{sum(x['measured_again'] > 0 for x in turned if x not in big)} of "
                      f"{len(turned) - len(big)} measured again, the others held by the "
                      "certificates' one-bad-reading term.", ""]
        met = not missed(r)
        lines += ["Targets: 0 false certificates, 0 motions inside a margin on the true arm."
                  + ("" if met else f" **Missed: {'; '.join(missed(r))}.**"), ""]
    else:
        met = not missed(r)
        lines += ["Targets: 0 false certificates, coverage >= 0.9, the nominal IK certified for "
                  "no rack task, 0 motions inside a margin, every bound holding, median bound "
                  f"/ true error <= {TIGHT_MEDIAN:g}."
                  + ("" if met else f" **Missed: {'; '.join(missed(r))}.**"), ""]
    return "\n".join(lines)
