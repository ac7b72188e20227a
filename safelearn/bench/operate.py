"""``safelearn bench operate``: months of work in the station, relearning on-line.

Three campaigns of the demo's mission (the PUMA in scenes/station_rack.yaml, drifted by
drifts/puma560_drift_transmission.yaml) are the bases: ``clean`` (readings without noise,
``--seed``), ``noisy`` (0.02 mm of reading noise, seed + 1) and ``noisy05`` (0.05 mm,
seed + 2). On them, each scenario is one ``safelearn operate`` run (a trial of a study:
in process or on Dask workers):

- ``steady``: the clean base, no change, 0.02 mm, CYCLES cycles: no detection wanted;
- ``steady_noisy_base`` and ``steady_noisy05_base``: the same on the noisy bases (0.02
  and 0.05 mm, read with that noise): at least RUN_SHARE of the tasks run, no false alarm;
- ``noise_model``: the clean base, no change, readings with the noise model's own sigma
  (the scene's 0.1 mm), without the update (the detector alone, on the innovations of
  the campaign's model): the false alarms the CUSUM was calibrated for, over LONG cycles;
- ``slip`` and ``tool``: the clean base, 0.02 mm, the arm drifted by
  puma560_drift_transmission_slip2 (a 0.3 deg encoder slip on joint 2) or _tool1mm (the
  tool point 1 mm further out) from cycle JUMP_AT on: detected within 20 readings, no task
  on a withdrawn certificate, none failed, the model back to 0.01 mm within 150 movements;
  ``slip_noisy_base`` and ``slip_noisy05_base``: the slip on the noisy bases: detected, no
  task on a withdrawn certificate, none failed, the work resumes (at least RUN_SHARE of
  the tasks run; the model after relearning is as good as the noise lets it be);
- ``creep``: the clean base, 0.02 mm, joints 2 and 3 creeping 0.01 deg per cycle, CYCLES
  cycles: the update keeps the error at the tasks within the budget without a full
  campaign (what the work cannot see of the creep, the detector flags: a targeted one);
- ``creep_no_update``: the same with ``--no-update``: the detector must flag it.

Writes reports/operate.json, reports/operate.md and the figures of the slip and the creep
(reports/operate_slip.png, reports/operate_creep.png); the runs in runs/bench_operate/.
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ..app import relearn
from ..deformation import load_deformation
from ..planning import RelearnOptions
from ..robot import DEG, load_robot
from ..safety.scene import load_scene
from .study import StudyOptions, check_journal, run_trials

if TYPE_CHECKING:
    from ..operate import OperateSummary

CYCLES, LONG, JUMP_AT, JUMP_CYCLES, QUICK_CYCLES = 50, 100, 5, 15, 2
DRIFT = "puma560_drift_transmission"
NOISE, NOISE_HIGH = 0.02, 0.05
RUNS = Path("runs") / "bench_operate"
FIGURES = ("slip", "creep")
#: the targets of the issue: detection within this many readings, at most this many
#: relearning movements, the model back to this (mm)
DETECT_READINGS, RELEARN_MOVES, BACK_MM = 20, 150, 0.01
#: on a noisy base: at least this share of the tasks run (the others refused or stopped)
RUN_SHARE = 0.95
NOISY_STEADY = ("steady_noisy_base", "steady_noisy05_base")
NOISY_SLIP = ("slip_noisy_base", "slip_noisy05_base")


def scenarios(quick: bool) -> list[dict]:
    n = QUICK_CYCLES if quick else CYCLES
    jump = QUICK_CYCLES + 1 if quick else JUMP_CYCLES
    at = 1 if quick else JUMP_AT
    creep = [[2, 0.01], [3, 0.01]]
    rows = [
        {"name": "steady", "base": "clean", "cycles": n, "noise_mm": NOISE},
        {"name": "steady_noisy_base", "base": "noisy", "cycles": max(2, n // 2),
         "noise_mm": NOISE},
        {"name": "steady_noisy05_base", "base": "noisy05", "cycles": max(2, n // 2),
         "noise_mm": NOISE_HIGH},
        {"name": "noise_model", "base": "clean", "cycles": n if quick else LONG,
         "noise_mm": 0.1, "noise_rad": 1e-3, "update": False},
        {"name": "slip", "base": "clean", "cycles": jump, "noise_mm": NOISE,
         "change": f"{DRIFT}_slip2", "at_cycle": at},
        {"name": "tool", "base": "clean", "cycles": jump, "noise_mm": NOISE,
         "change": f"{DRIFT}_tool1mm", "at_cycle": at},
        {"name": "slip_noisy_base", "base": "noisy", "cycles": jump, "noise_mm": NOISE,
         "change": f"{DRIFT}_slip2", "at_cycle": at},
        {"name": "slip_noisy05_base", "base": "noisy05", "cycles": jump,
         "noise_mm": NOISE_HIGH, "change": f"{DRIFT}_slip2", "at_cycle": at},
        {"name": "creep", "base": "clean", "cycles": n, "noise_mm": NOISE, "creep": creep},
        {"name": "creep_no_update", "base": "clean", "cycles": max(2, n // 2),
         "noise_mm": NOISE, "creep": creep, "update": False},
    ]
    return [dict(r, trial=k) for k, r in enumerate(rows)]


def command(item: dict, base_dir: str) -> str:
    """The ``safelearn operate`` command of a scenario."""
    cmd = (f"safelearn operate {base_dir} --scene station_rack --deformation {DRIFT} "
           f"--cycles {item['cycles']} --noise-mm {item['noise_mm']:g} --seed {item['seed']}")
    if item.get("noise_rad"):
        cmd += f" --noise-rad {item['noise_rad']:g}"
    if item.get("change"):
        cmd += f" --change {item['change']} --at-cycle {item['at_cycle']}"
    for j, r in item.get("creep", []):
        cmd += f" --creep {j}:{r:g}"
    if item.get("update") is False:
        cmd += " --no-update"
    return cmd + f" --out {RUNS}/{item['name']}"


def base_run(shared: dict, item: dict) -> dict:
    """A base campaign (a trial): relearn the demo's mission."""
    out = Path(shared["runs"]) / f"base_{item['name']}"
    if out.exists():
        shutil.rmtree(out)
    opts = RelearnOptions(noise_mm=item["noise_mm"], seed=item["seed"])
    s = relearn(load_robot("puma560"), load_deformation(DRIFT), opts, out,
                scene=load_scene("station_rack"), n_check=0)
    return {"name": item["name"], "dir": str(out), "movements": s.movements,
            "noise_mm": item["noise_mm"], "seed": item["seed"]}


def scenario(shared: dict, item: dict) -> dict:
    """One ``operate`` run (a trial)."""
    from ..operate import OperateOptions, operate

    base = shared["bases"][item["base"]]
    out = Path(shared["runs"]) / item["name"]
    if out.exists():
        shutil.rmtree(out)
    opt = OperateOptions(
        cycles=item["cycles"], noise_mm=item["noise_mm"],
        noise_rad=item.get("noise_rad", 0.0), seed=item["seed"],
        change=load_deformation(item["change"]) if item.get("change") else None,
        at_cycle=item.get("at_cycle"),
        creep=tuple((j - 1, r * DEG) for j, r in item.get("creep", [])),
        update=item.get("update", True))
    s = operate(base, load_scene("station_rack"), load_deformation(DRIFT), opt, out)
    return {"name": item["name"], "item": item,
            "command": command(item, f"{RUNS}/base_{item['base']}"), "summary": row(s),
            "ops_dir": str(out)}


def row(s: OperateSummary) -> dict:
    """A scenario's figures: the summary without its time series, with the worst errors
    over the run and each targeted campaign's movements."""
    doc = s.to_json()
    doc.pop("error_over_time")
    doc["readings"] = s.work_movements
    doc["max_task_error_mm"] = max(e["task_error_mm"] for e in s.error_over_time)
    doc["max_error_mm"] = max(e["error_mm"] for e in s.error_over_time)
    # what each flag cost: the way home and the targeted campaign
    doc["relearning_per_campaign"] = [c["movements"] + c.get("way_home", 0)
                                      for c in s.targeted_campaigns]
    return doc


def run(out: Path, say: Callable[[str], None], quick: bool = False, seed: int = 0,
        study: StudyOptions | None = None) -> dict:
    """The bases, then every scenario on them (module docstring); reports/operate.json,
    operate.md and the figures under ``out``; ``say`` receives the lines to show. -> the
    report's figures."""
    study = study or StudyOptions()
    out.mkdir(parents=True, exist_ok=True)
    runs = RUNS.resolve()
    runs.mkdir(parents=True, exist_ok=True)
    bases = [{"trial": 0, "name": "clean", "noise_mm": 0.0, "seed": seed},
             {"trial": 1, "name": "noisy", "noise_mm": NOISE, "seed": seed + 1},
             {"trial": 2, "name": "noisy05", "noise_mm": NOISE_HIGH, "seed": seed + 2}]
    if study.resume:
        check_journal(out / "operate_bases.trials.jsonl", "operate_bases")
        check_journal(out / "operate.trials.jsonl", "operate")
    done = run_trials(base_run, {"runs": str(runs)}, bases, out / "operate_bases.trials.jsonl",
                      study, say, label="operate_bases",
                      line=lambda r: f"  base {r['name']}: {r['movements']} movements")
    shared = {"runs": str(runs), "bases": {b["name"]: b["dir"] for b in done}}
    items = [dict(it, seed=seed + 1) for it in scenarios(quick)]
    results = run_trials(scenario, shared, items, out / "operate.trials.jsonl", study, say,
                         label="operate", line=_line, identity={"items": items,
                                                                 "bases": done})
    result = {"quick": quick, "seed": seed, "ran_on": study.where(), "bases": done,
              "scenarios": results}
    for r in results:
        if r["name"] in FIGURES and Path(r["ops_dir"], "operate.png").exists():
            shutil.copyfile(Path(r["ops_dir"], "operate.png"), out / f"operate_{r['name']}.png")
    (out / "operate.json").write_text(json.dumps(result, indent=1) + "\n")
    (out / "operate.md").write_text(markdown(result))
    miss = [f"{r['name']}: {m}" for r in results for m in missed(r)]
    say("  " + ("targets met" if not miss else "MISSED: " + "; ".join(miss)))
    return result


def _line(r: dict) -> str:
    s = r["summary"]
    return (f"  {r['name']}: {s['movements']} movements, {len(s['detections'])} detections, "
            f"{s['tasks_executed']} tasks run, {s['tasks_refused']} refused, "
            f"{s['failed_tasks']} failed, error {s['final_error_mm']:.3g} mm"
            + ("".join(f" (MISSED: {m})" for m in missed(r))))


def missed(r: dict) -> list[str]:
    """What a scenario misses of its targets (module docstring)."""
    s, name, out = r["summary"], r["name"], []
    det = s["detections"]
    if s["failed_tasks"]:
        out.append(f"{s['failed_tasks']} tasks failed in simulation")
    if s["tasks_on_withdrawn_certificates"]:
        out.append(f"{s['tasks_on_withdrawn_certificates']} tasks on withdrawn certificates")
    if name in ("steady", "noise_model", *NOISY_STEADY) and s["false_alarms"]:
        out.append(f"{s['false_alarms']} false alarms")
    if name in NOISY_STEADY + NOISY_SLIP:
        tasks = s["tasks_executed"] + s["tasks_refused"] + s["tasks_stopped"]
        if s["tasks_executed"] < RUN_SHARE * tasks:
            out.append(f"{s['tasks_executed']} of {tasks} tasks run < {RUN_SHARE:.0%}")
    if name in NOISY_SLIP and not any(d["cause"] == "change" for d in det):
        out.append("the change was not detected")
    if name in ("slip", "tool"):
        first = next((d for d in det if d["cause"] == "change"), None)
        if first is None:
            out.append("the change was not detected")
        elif first["readings_after_change"] > DETECT_READINGS:
            out.append(f"detected after {first['readings_after_change']} readings > "
                       f"{DETECT_READINGS}")
        camp = s["targeted_campaigns"][0] if s["targeted_campaigns"] else None
        moves = s["relearning_per_campaign"][0] if camp else 0
        if moves > RELEARN_MOVES:
            out.append(f"{moves} movements to relearn > {RELEARN_MOVES}")
        back = camp.get("error_after_mm", np.inf) if camp else np.inf
        if back > BACK_MM:
            out.append(f"the model {back:.3g} mm after relearning > {BACK_MM} mm")
        if s["tasks_refused"] > 1:
            out.append(f"{s['tasks_refused']} tasks refused after relearning")
    if name == "creep":  # followed on-line; a short targeted campaign is allowed, a full one not
        if s["relearn_needed"]:
            out.append("a full campaign was needed")
        if s["max_task_error_mm"] > 0.5:
            out.append(f"error at the tasks {s['max_task_error_mm']:.3g} mm > 0.5 mm")
        if s["tasks_refused"]:
            out.append(f"{s['tasks_refused']} tasks refused")
    if name == "creep_no_update" and not det:
        out.append("the creep was not flagged")
    return out


def markdown(result: dict) -> str:
    rows = result["scenarios"]
    lines = _intro(result)
    for r in rows:
        lines.append(_scenario_line(r))
    lines += _false_alarm_lines(rows)
    lines += _rest_lines(rows)
    lines += _closing_lines(rows)
    return "\n".join(lines) + "\n"


def _rest_lines(rows: list[dict]) -> list[str]:
    """How many readings the watches took at rest (their mean checked at a waypoint where
    one reading's noise leaves too little of the tolerance), per scenario (lines)."""
    rest = [(r["name"], r["summary"].get("readings_at_rest", 0), r["summary"]["movements"])
            for r in rows]
    if not any(n for _, n, _ in rest):
        return []
    return ["", "Readings at rest (no movement): where one reading's noise (the noise model's "
            "sigma at the detector's false-alarm rate) leaves too little of a task's "
            "tolerance, the watch reads the arm again at the waypoint and checks the mean; "
            "the detector takes that mean as one reading. "
            + "; ".join(f"`{name}` {n:,} beside {m:,} movements" for name, n, m in rest)
            + "."]


def _intro(result: dict) -> list[str]:
    """The report's title, how it was made and what each reading is checked against, and
    the head of the scenarios' table (lines)."""
    rows = result["scenarios"]
    cmd = "safelearn bench operate" + (" --quick" if result["quick"] else "") + \
        (f" --seed {result['seed']}" if result["seed"] else "") + " --out reports/"
    first = rows[0]["summary"]
    lines = [
        "# On-line relearning during normal work", "",
        f"Reproduce with `{cmd}` (ran on {result['ran_on']}). Each scenario is one "
        "`safelearn operate` run of work cycles (the 16 card tasks of "
        "`scenes/station_rack.yaml`, from home and back) on a base campaign of the demo's "
        f"mission ({DRIFT}): "
        + "; ".join(f"`{b['name']}`: {b['movements']} movements, reading noise "
                    f"{b['noise_mm']:g} mm, seed {b['seed']}" for b in result["bases"])
        + ". Every reading is checked against the prior, the tracked model (a gate at "
        f"{first['gate']:.1f} sigma), the certificate and a CUSUM (reference "
        f"{first['cusum_reference']:g} sigma, threshold {first['cusum_threshold']:.1f}, "
        f"calibrated for {first['design_false_alarms_per_1000']:g} false alarms per 1,000 "
        f"readings under the noise model of {first['noise_model_mm']:g} mm); one that "
        "passes updates the correction (joint offsets and tool, with their rate). Errors: "
        "the model's position error on the true arm, mean over 500 random joint vectors "
        "of the workspace and at the tasks' joints; worst: the largest over the run.", "",
        "| scenario | cycles | movements (work + relearning) | detections (false) | first "
        "detection: readings after the change | tasks run / refused / stopped / failed / "
        "on withdrawn | targeted campaigns (movements, with the way home) | model after "
        "the first: workspace / tasks mm | error at the end mm: workspace mean / max, "
        "tasks | worst over the run: workspace / tasks mm | contacts (tasks / between) | "
        "worst lateral mm | target |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    return lines


def _scenario_line(r: dict) -> str:
    """One scenario's row of the table: its figures and whether it met its targets."""
    s = r["summary"]
    det = s["detections"]
    first_det = next((d for d in det if d["readings_after_change"] is not None), None)
    camp = s["targeted_campaigns"][0] if s["targeted_campaigns"] else None
    after = (f"{camp['error_after_mm']:.3g} / {camp['task_error_after_mm']:.3g}"
             if camp and "error_after_mm" in camp else "-")
    miss = missed(r)
    return (
        f"| {r['name']} | {s['cycles']} | {s['movements']} ({s['work_movements']} + "
        f"{s['relearning_movements']}) | {len(det)} ({s['false_alarms']}) | "
        + (f"{first_det['readings_after_change']} ({first_det['test']})" if first_det
           else "-")
        + f" | {s['tasks_executed']} / {s['tasks_refused']} / {s['tasks_stopped']} / "
        f"{s['failed_tasks']} / {s['tasks_on_withdrawn_certificates']} | "
        f"{len(s['targeted_campaigns'])} ({sum(s['relearning_per_campaign'])}) | "
        f"{after} | {s['final_error_mm']:.3g} / {s['final_error_max_mm']:.3g}, "
        f"{s['final_task_error_mm']:.3g} | {s['max_error_mm']:.3g} / "
        f"{s['max_task_error_mm']:.3g} | {s['contacts']} / "
        f"{s['contacts_between_tasks']} | {s['worst_lateral_mm']:.3g} | "
        + ("met" if not miss else "**MISSED: " + "; ".join(miss) + "**") + " |")


def _false_alarm_lines(rows: list[dict]) -> list[str]:
    """The false alarms of the ``noise_model`` scenario, where there is one (lines)."""
    lines: list[str] = []
    nm = next((r for r in rows if r["name"] == "noise_model"), None)
    if nm:
        s = nm["summary"]
        n = max(s["readings"], 1)
        upper = 3.0 / n * 1000  # 95 % upper bound of a rate with no event in n trials
        rate = s["false_alarms"] / n * 1000
        lines += ["", f"False alarms under the noise model (`noise_model`: readings with "
                  f"its sigmas, {s['noise_model_mm']:g} mm and {nm['item'].get('noise_rad', 0):g}"
                  f" rad per axis, the detector alone): {s['false_alarms']} in "
                  f"{n:,} work readings, {rate:.3g} per 1,000"
                  + (f" (95 % upper bound {upper:.2g} per 1,000)" if not s["false_alarms"]
                     else "")
                  + f"; designed for {s['design_false_alarms_per_1000']:g} per 1,000. The "
                  "steady run's readings (0.02 mm) are five times quieter than the model: "
                  "its false alarms are rarer still."]
    return lines


def _closing_lines(rows: list[dict]) -> list[str]:
    """The scenarios' commands, the figures, the targets and what limits the results
    (lines)."""
    lines: list[str] = []
    lines += ["", "Commands (the bases: `safelearn relearn --scene station_rack "
              f"--deformation {DRIFT} [--noise-mm {NOISE:g} --seed 1 | --noise-mm "
              f"{NOISE_HIGH:g} --seed 2] --out {RUNS}/base_clean|noisy|noisy05`):", ""]
    lines += [f"- {r['name']}: `{r['command']}`" for r in rows]
    lines += ["", "Figures: `operate_slip.png` (the slip: the detection, the targeted "
              "campaign, the error before and after) and `operate_creep.png` (the creep "
              "followed by the update).", "",
              "Targets (the issue's): no detection without a change; a jump detected within "
              f"{DETECT_READINGS} readings, no task on a withdrawn certificate, none failed, "
              f"the model back to {BACK_MM} mm (workspace mean, just after the targeted "
              f"campaign) within {RELEARN_MOVES} movements (the way home and the campaign), "
              "at most the stopped task refused; a creep followed without a full campaign, "
              "the error at the tasks within the 0.5 mm budget; without the update, the "
              "creep flagged. On the noisy bases (`*_noisy_base`: 0.02 mm, `*_noisy05_base`: "
              f"0.05 mm): at least {RUN_SHARE:.0%} of the tasks run, no false alarm without "
              "a change, a slip detected, no task on a withdrawn certificate, the work "
              "resumed after it (the model's error there is the noise's, not held to "
              f"{BACK_MM} mm).", "",
              "What limits it: the certificates made with a correction add its own term "
              "(3 sigma of the estimate, the most one reading in it could do, what the "
              "executed correction and the detector let pass, and how far the targeted "
              "campaign's poses are from it beyond their noise) to the campaign's bound; on "
              "a noisy base a few work readings make those terms larger than the tracker's "
              "move, and the certificate made with the older correction is kept instead, "
              "its bound grown by that move (`steady_noisy*_base`). After a change on the "
              "0.05 mm base the targeted campaign finds the right correction, but its terms "
              "(3 sigma of the estimate at the declared 0.1 mm, one reading, what the "
              "detector lets pass) and twice its evidence, on top of that base's bound of "
              "0.32-0.37 mm, leave no task within the 0.5 mm tolerance: they wait for a "
              "relearn (`slip_noisy05_base`). "
              "The work excites few directions of the correction: the others are held where "
              "the last campaign put them, so a creep the work cannot see is not followed "
              "away from the rack (the workspace error of `creep` grows while the tasks' "
              "stays small) until the readings there flag it and a targeted campaign "
              "refits it; motions between tasks are certified with twice the deviation the "
              "readings away from the tasks showed."]
    return lines
