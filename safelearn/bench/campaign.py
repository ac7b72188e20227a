"""``safelearn bench campaign``: relearning inside the station against relearning in the open.

A drifted PUMA (robots/puma560_drift_transmission.yaml) relearns in
scenes/station_rack.yaml and in scenes/open.yaml with the best basis (trig,
degree 2, knots chosen so that the fit on the safe knots is well determined)
and with the Local PSOM (residual, 6 knots per axis, k = 4). Also: the plan with
6 knots per axis in both grids, re-checked at ten times its resolution.
Writes reports/campaign.json and reports/campaign.md.
"""

from __future__ import annotations

import json
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .. import app
from ..deformation import load_deformation
from ..fileio import JsonResult
from ..learners import DecomposedConfig
from ..planning import RelearnOptions, make_plan
from ..robot import ROBOTS_DIR, load_robot
from ..safety.audit import executed_path
from ..safety.collision import CollisionModel
from ..safety.scene import load_scene


@dataclass(frozen=True)
class CampaignRow(JsonResult):
    """One campaign of the bench: scene, method, its movements and plan figures, the
    learned IK's error on the drifted arm (mean and worst, near the rack too) and how
    close the real arm came to the rack."""

    scene: str
    method: str
    movements: int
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
    unreachable: int
    near_risk_zones: dict | None
    risk_zones_true_arm: dict | None
    min_clearance_m: float

    @classmethod
    def of(cls, scene: str, method: str, s: app.RelearnSummary, total_s: float) -> CampaignRow:
        c, p = s.simulated_check, s.plan
        return cls(scene=scene, method=method, movements=s.movements,
                   observations=s.observations, via_points=s.via_points,
                   knots_per_axis=s.knots_per_axis, knots_unsafe=p.knots_unsafe,
                   detours=p.detours, wrist_changes=p.wrist_changes, planning_s=p.planning_s,
                   total_s=total_s, pos_mean_mm=c.pos_mean_mm, ori_mean_rad=c.ori_mean_rad,
                   pos_max_mm=c.pos_max_mm, unreachable=c.unreachable,
                   near_risk_zones=None if c.near_risk_zones is None
                   else c.near_risk_zones.to_json(),
                   risk_zones_true_arm=None if s.risk_zones_true_arm is None else
                   {k: v.to_json() for k, v in s.risk_zones_true_arm.items()},
                   min_clearance_m=p.min_clearance_m)


METHODS = {"trig2": RelearnOptions(basis="trig", degree=2),
           "psom_residual_n6": RelearnOptions(basis="psom", residual=True, knots=6)}


def plan_check(robot, say) -> dict:  # noqa: ANN001
    """The issue's plan: 6 knots per axis in both grids in the station."""
    scene = load_scene("station_rack")
    plan, _ = make_plan(robot, scene, DecomposedConfig(6, 6, "trig", 1), seed=0)
    model = CollisionModel(scene.mission_robot(robot), scene)
    step = plan.summary.max_step_rad / 10
    pts = executed_path(plan.commands, step)
    t = time.perf_counter()
    bad = int(np.sum(model.surplus(pts) < 0))
    out = dict(plan.summary.to_json(), recheck_points=len(pts), recheck_step_rad=step,
               recheck_violations=bad, recheck_s=time.perf_counter() - t)
    say(f"  plan n=6: {out['planning_s']:.1f} s, {out['knots_unsafe']} unsafe, "
        f"{out['wrist_changes']} wrist changes, {out['detours']} detours; re-check at 10x: "
        f"{bad} violations in {len(pts)} points")
    return out


def run(out: Path, say, quick: bool = False) -> dict:  # noqa: ANN001
    out.mkdir(parents=True, exist_ok=True)
    robot = load_robot("puma560")
    drift = load_deformation(ROBOTS_DIR / "puma560_drift_transmission.yaml")
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for scene_name in ("station_rack", "open"):
            scene = load_scene(scene_name)
            for name, opts in METHODS.items():
                if quick and name != "trig2":
                    continue
                t = time.perf_counter()
                s = app.relearn(robot, drift, opts, Path(tmp) / f"{scene_name}_{name}",
                                scene=scene, n_check=100 if quick else 400)
                row = CampaignRow.of(scene_name, name, s, time.perf_counter() - t)
                rows.append(row.to_json())
                say(f"  {scene_name} {name}: {row.movements} movements, {row.pos_mean_mm:.3g} "
                    f"mm (worst {row.pos_max_mm:.3g}), {row.ori_mean_rad:.3g} rad")
    result = {"drift": "robots/puma560_drift_transmission.yaml", "rows": rows}
    if not quick:
        result["plan_n6"] = plan_check(robot, say)
    (out / "campaign.json").write_text(json.dumps(result, indent=1) + "\n")
    (out / "campaign.md").write_text(markdown(result))
    return result


def markdown(result: dict) -> str:
    lines = ["# Relearning inside the station against relearning in the open", "",
             "Reproduce with `safelearn bench campaign --out reports/`. Drift: "
             f"`{result['drift']}` (encoder offsets, gear error, DH deltas, gripper). Errors on "
             "400 random collision-free workspace poses of the drifted arm (simulation); "
             "'near rack' = those within 0.15 m of the rack.", "",
             "| scene | method | knots/axis | movements (probe + observations + via "
             "points) | unsafe knots | detours | pos mean mm | pos max mm | ori mean rad | "
             "near rack pos / ori | closest the drifted arm came to the rack (margin) | "
             "planning s |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in result["rows"]:
        near = r.get("near_risk_zones")
        near_s = f"{near['pos_mean_mm']:.3g} / {near['ori_mean_rad']:.3g}" if near else "-"
        rz = (r.get("risk_zones_true_arm") or {}).get("rack")
        rz_s = f"{rz['min_distance_m'] * 1e3:.1f} mm ({rz['margin_m'] * 1e3:.0f} mm)" if rz else "-"
        kn = r["knots_per_axis"]
        probe = r["movements"] - r["observations"] - r["via_points"]  # the probe's
        lines.append(f"| {r['scene']} | {r['method']} | {kn['theta']} / {kn['nu']} | "
                     f"{r['movements']} ({probe} + {r['observations']} + {r['via_points']}) | "
                     f"{r['knots_unsafe']} | {r['detours']} | {r['pos_mean_mm']:.3g} | "
                     f"{r['pos_max_mm']:.3g} | {r['ori_mean_rad']:.3g} | {near_s} | {rz_s} | "
                     f"{r['planning_s']:.1f} |")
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
