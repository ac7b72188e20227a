"""``safelearn bench campaign``: what relearning costs inside the station, in the open and
in the paper's bare setting.

A drifted PUMA relearns through ``app.relearn`` (probe, plan, campaign, fit) in
scenes/station_rack.yaml, scenes/open.yaml and scenes/bare.yaml: the trig basis of
degree 2 (the knots per axis the fit needs on the safe knots), degree 1 on 3 knots for
a geometric drift (exact), the Local PSOM (residual), and the trig basis under
measurement noise. Each row gives the movements per part of the plan and the learned
IK's error on CHECK_POSES random collision-free workspace poses of the drifted arm (mean,
99th percentile, worst, unreachable). Also: the plan with 6 knots per axis in both
grids, re-checked at ten times its resolution. Writes reports/campaign.json and
reports/campaign.md.
"""

from __future__ import annotations

import json
import tempfile
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from .. import app
from ..deformation import load_deformation
from ..fileio import JsonResult
from ..learners import DecomposedConfig
from ..planning import RelearnOptions, make_plan
from ..robot import Robot, load_robot
from ..rundir import PLAN
from ..safety.collision import CollisionModel
from ..safety.scene import load_scene
from ..sim.audit import executed_path
from .study import StudyOptions, check_journal, run_trials


@dataclass(frozen=True)
class CampaignRow(JsonResult):
    """One campaign of the bench: scene, method, its movements and plan figures, the
    learned IK's error on the drifted arm (mean and worst, near the rack too) and how
    close the real arm came to the rack."""

    scene: str
    method: str
    drift: str
    noise_mm: float
    movements: int
    probe_movements: int
    costs: dict
    observations: int
    via_points: int
    knots_per_axis: dict
    knots_unsafe: int
    detours: int
    wrist_changes: int
    planning_s: float
    total_s: float
    pos_mean_mm: float
    ori_mean_rad: float
    pos_max_mm: float
    pos_p99_mm: float
    ori_max_rad: float
    poses: int
    unreachable: int
    near_risk_zones: dict | None
    risk_zones_true_arm: dict | None
    min_clearance_m: float

    @classmethod
    def of(cls, scene: str, method: str, drift: str, s: app.RelearnSummary, costs: dict,
           total_s: float) -> CampaignRow:
        c, p = s.simulated_check, s.plan
        # the bench's campaigns check their model (n_check) on a grid plan (make_plan)
        assert c is not None and c.pos_p99_mm is not None
        assert p.knots_unsafe is not None and p.wrist_changes is not None
        return cls(scene=scene, method=method, drift=drift, noise_mm=s.noise_mm,
                   movements=s.movements, probe_movements=s.probe_movements, costs=costs,
                   observations=s.observations, via_points=s.via_points,
                   knots_per_axis=s.knots_per_axis, knots_unsafe=p.knots_unsafe,
                   detours=p.detours, wrist_changes=p.wrist_changes, planning_s=p.planning_s,
                   total_s=total_s, pos_mean_mm=c.pos_mean_mm, ori_mean_rad=c.ori_mean_rad,
                   pos_max_mm=c.pos_max_mm, pos_p99_mm=c.pos_p99_mm, ori_max_rad=c.ori_max_rad,
                   poses=c.poses, unreachable=c.unreachable,
                   near_risk_zones=None if c.near_risk_zones is None
                   else c.near_risk_zones.to_json(),
                   risk_zones_true_arm=None if s.risk_zones_true_arm is None else
                   {k: v.to_json() for k, v in s.risk_zones_true_arm.items()},
                   min_clearance_m=p.min_clearance_m)


GEOMETRIC, TRANSMISSION = "puma560_drift_geometric", "puma560_drift_transmission"
CHECK_POSES = 1000
NOISE_MM = 0.02
#: (scene, label, drift, options, target): every campaign of the bench; a target is
#: (the most movements, the largest mean position error mm) or None
CAMPAIGNS = [
    ("station_rack", "trig2", TRANSMISSION, RelearnOptions(degree=2), (330, 1e-3)),
    ("station_rack", "trig1_k3", GEOMETRIC, RelearnOptions(degree=1, knots=3), (80, 1e-6)),
    ("open", "trig2", TRANSMISSION, RelearnOptions(degree=2), None),
    ("open", "trig1_k3", GEOMETRIC, RelearnOptions(degree=1, knots=3), (80, 1e-6)),
    ("bare", "trig1_k3", GEOMETRIC + "_flange", RelearnOptions(degree=1, knots=3), (60, 1e-6)),
    ("bare", "trig2_k5", TRANSMISSION + "_flange", RelearnOptions(degree=2, knots=5),
     (256, 1e-3)),
    ("bare", "psom_residual_k5", TRANSMISSION + "_flange",
     RelearnOptions(basis="psom", residual=True, knots=5), (None, 0.05)),
    ("station_rack", "psom_residual_n6", TRANSMISSION,
     RelearnOptions(basis="psom", residual=True, knots=6), None),
    ("open", "psom_residual_n6", TRANSMISSION,
     RelearnOptions(basis="psom", residual=True, knots=6), None),
    ("station_rack", "trig2_noise", TRANSMISSION, RelearnOptions(degree=2, noise_mm=NOISE_MM),
     None),
    ("open", "trig2_noise", TRANSMISSION, RelearnOptions(degree=2, noise_mm=NOISE_MM), None),
]
QUICK = {("station_rack", "trig2"), ("bare", "trig1_k3")}


def plan_check(robot: Robot) -> dict:
    """The issue's plan: 6 knots per axis in both grids in the station."""
    scene = load_scene("station_rack")
    plan, _ = make_plan(robot, scene, DecomposedConfig(6, 6, "trig", 1), seed=0)
    model = CollisionModel(scene.mission_robot(robot), scene)
    step = plan.summary.max_step_rad / 10
    pts = executed_path(plan.commands, step)
    t = time.perf_counter()
    bad = int(np.sum(model.surplus(pts) < 0))
    return dict(plan.summary.to_json(), recheck_points=len(pts), recheck_step_rad=step,
                recheck_violations=bad, recheck_s=time.perf_counter() - t)


def campaign_row(shared: dict, item: dict) -> dict:
    """One campaign of the bench (or the plan check), as a study task: relearn the drift
    in the scene through ``app.relearn`` and measure the learned IK."""
    robot = load_robot("puma560")
    if item["kind"] == "plan_n6":
        return {"plan_n6": plan_check(robot)}
    scene_name, name, drift_name, target = (item["scene"], item["name"], item["drift"],
                                            item["target"])
    opts = RelearnOptions(**item["options"])
    drift = load_deformation(drift_name)
    t = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        run_dir = Path(tmp) / f"{scene_name}_{name}"
        s = app.relearn(robot, drift, opts, run_dir, scene=load_scene(scene_name),
                        n_check=shared["check_poses"])
        costs = json.loads((run_dir / PLAN).read_text())["meta"]["movements"]
    row = CampaignRow.of(scene_name, name, drift_name, s, costs,
                         time.perf_counter() - t).to_json()
    row["target"] = None if target is None else {"movements": target[0],
                                                 "pos_mean_mm": target[1]}
    return row


def _line(row: dict) -> str:
    if "plan_n6" in row:
        p = row["plan_n6"]
        return (f"  plan n=6: {p['planning_s']:.1f} s, {p['knots_unsafe']} unsafe, "
                f"{p['wrist_changes']} wrist changes, {p['detours']} detours; re-check at "
                f"10x: {p['recheck_violations']} violations in {p['recheck_points']} points")
    return (f"  {row['scene']} {row['method']}: {row['movements']} movements, "
            f"{row['pos_mean_mm']:.3g} mm (99th percentile {row['pos_p99_mm']:.3g}, worst "
            f"{row['pos_max_mm']:.3g}), {row['ori_mean_rad']:.3g} rad{missed(row)}")


def run(out: Path, say: Callable[[str], None], quick: bool = False,
        study: StudyOptions | None = None) -> dict:
    """Every campaign of CAMPAIGNS (quick: those of QUICK, 100 check poses) and the plan
    check, as the trials of a study (bench/study.py: in process or on Dask workers,
    journaled in reports/campaign.trials.jsonl)."""
    study = study or StudyOptions()
    out.mkdir(parents=True, exist_ok=True)
    items = [{"trial": k, "kind": "campaign", "scene": scene_name, "name": name,
              "drift": drift_name, "options": asdict(opts), "target": target}
             for k, (scene_name, name, drift_name, opts, target) in enumerate(CAMPAIGNS)
             if not quick or (scene_name, name) in QUICK]
    if not quick:
        items.append({"trial": len(CAMPAIGNS), "kind": "plan_n6"})
    shared = {"check_poses": 100 if quick else CHECK_POSES}
    if study.resume:
        check_journal(out / "campaign.trials.jsonl", "campaign")
    results = run_trials(campaign_row, shared, items, out / "campaign.trials.jsonl", study,
                         say, label="campaign", line=_line)
    result = {"check_poses": shared["check_poses"], "ran_on": study.where(),
              "rows": [r for r in results if "plan_n6" not in r]}
    for r in results:
        if "plan_n6" in r:
            result["plan_n6"] = r["plan_n6"]
    (out / "campaign.json").write_text(json.dumps(result, indent=1) + "\n")
    (out / "campaign.md").write_text(markdown(result))
    return result


def missed(row: dict) -> str:
    """'' when the row meets its target (or has none), else what it misses."""
    t, out = row.get("target"), []
    if t and t["movements"] is not None and row["movements"] > t["movements"]:
        out.append(f"{row['movements']} movements > {t['movements']}")
    if t and row["pos_mean_mm"] > t["pos_mean_mm"]:
        out.append(f"mean {row['pos_mean_mm']:.3g} mm > {t['pos_mean_mm']:g}")
    if row["noise_mm"] > 0:
        sigma = row["noise_mm"]
        if row["pos_mean_mm"] > 2 * sigma:
            out.append(f"mean {row['pos_mean_mm'] / sigma:.1f} sigma > 2")
        if row["pos_p99_mm"] > 5 * sigma:
            out.append(f"99th percentile {row['pos_p99_mm'] / sigma:.1f} sigma > 5")
        if row["unreachable"] > 0.002 * row["poses"]:
            out.append(f"{row['unreachable']} unreachable > 0.2 %")
    return "" if not out else " (MISSED: " + "; ".join(out) + ")"


def markdown(result: dict) -> str:
    n = result.get("check_poses", CHECK_POSES)
    lines = ["# What relearning costs: inside the station, in the open, bare", "",
             "Reproduce with `safelearn bench campaign --out reports/`. Each campaign runs "
             "through `safelearn relearn` (the probe where the scene has obstacles, the plan "
             "for its belief, the campaign, the fit). Drifts: `drifts/puma560_drift_*.yaml` "
             "(geometric: encoder offsets, DH deltas, gripper; transmission: also gear "
             "error; `_flange`: the same with the bare flange as the tool point). Errors on "
             f"{n} random collision-free workspace poses of the drifted arm (simulation; an "
             "unreachable pose counts with the error of what the solver returned); 'near "
             "rack' = those within 0.15 m of the rack. Movements: probe + nu-grid + theta "
             "knots + their second readings + validation + via points + home (out and "
             "back); second readings and validation are made only where there are tasks to "
             "certify, and readings where the fit would spread the noise most only with "
             "--noise-mm (in 'again'); the knots the probe read count in its movements, not "
             "again in the campaign's.", "",
             "| scene | method | drift | noise mm | movements (probe + nu + theta + again + "
             "validation + via + home) | unsafe knots | pos mean mm | pos p99 mm | pos max mm "
             "| ori mean / max rad | unreachable | near rack pos / ori | closest the drifted "
             "arm came to the rack (margin) | target |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in result["rows"]:
        near = r.get("near_risk_zones")
        near_s = f"{near['pos_mean_mm']:.3g} / {near['ori_mean_rad']:.3g}" if near else "-"
        rz = (r.get("risk_zones_true_arm") or {}).get("rack")
        rz_s = f"{rz['min_distance_m'] * 1e3:.1f} mm ({rz['margin_m'] * 1e3:.0f} mm)" if rz else "-"
        c = r["costs"]
        parts = " + ".join(str(x) for x in (r["probe_movements"], c["nu"], c["theta"],
                                            c["theta_again"] + c.get("nu_again", 0),
                                            c["validation"],
                                            c["via_points"], c["home"]))
        t = r.get("target")
        goal = "-" if not t else ", ".join(x for x in (
            f"<= {t['movements']} movements" if t["movements"] else "",
            f"<= {t['pos_mean_mm']:g} mm" if t["pos_mean_mm"] else "") if x)
        if r["noise_mm"] > 0:
            goal = "mean <= 2 sigma, p99 <= 5 sigma, <= 0.2 % unreachable"
        m = missed(r)
        goal += " " + ("**" + m.strip(" ()") + "**" if m else "met")
        lines.append(f"| {r['scene']} | {r['method']} | {r['drift'].replace('puma560_drift_', '')}"
                     f" | {r['noise_mm']:g} | {r['movements']} ({parts}) | {r['knots_unsafe']} "
                     f"| {r['pos_mean_mm']:.3g} | {r['pos_p99_mm']:.3g} | {r['pos_max_mm']:.3g} "
                     f"| {r['ori_mean_rad']:.3g} / {r['ori_max_rad']:.3g} | {r['unreachable']} | "
                     f"{near_s} | {rz_s} | {goal} |")
    p = result.get("plan_n6")
    if p:
        lines += ["", "## The plan with 6 knots per axis in both grids (station_rack)", "",
                  f"- planned in {p['planning_s']:.1f} s; {p['knots_total']} knots, "
                  f"{p['knots_unsafe']} unsafe; {p['wrist_changes']} theta knots with a wrist "
                  f"change; {p['detours']} OMPL detours ({p['via_points']} via points)",
                  f"- joint travel {p['joint_travel_rad']:.1f} rad against "
                  f"{p['joint_travel_serpentine_rad']:.1f} rad for the plain serpentine",
                  f"- smallest clearance {p['min_clearance_m'] * 1e3:.1f} mm; margins "
                  f"{p['margin_m'] * 1e3:.0f} mm, rack {p['risk_margins_m']} m (plus the drift "
                  "bound of each body)",
                  f"- re-checked at ten times the resolution ({p['recheck_step_rad']:.4f} rad, "
                  f"{p['recheck_points']} points): {p['recheck_violations']} violations"]
    return "\n".join(lines) + "\n"
