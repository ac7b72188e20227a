"""``safelearn bench workspace``: the rack's workspace certified for the demo's run, and
checked on the true arm.

The demo's campaign (the PUMA in scenes/station_rack.yaml, robots/
puma560_drift_transmission.yaml, ``--seed``) relearns; then ``certify --workspace``
(timed) certifies every slot's region for the learned and the nominal IK. Two checks on
the simulated true arm, inside the learned IK's certified cells only:

- TASKS random card tasks: a random slot, shifted by a random offset in x and z (the rack
  moved with it in the simulation), the tool turned by a random rotation inside the
  region, inserted to a random depth; every waypoint must lie in certified cells (the
  tasks are certified by that membership) and each is simulated: a false certificate is
  one that fails;
- POSES random poses inside certified cells (each cell drawn by its volume): the true
  error of the IK's answer (the drifted arm's tool pose at the answer's joints against the
  pose asked for) against the cell's bound.

Writes reports/workspace.json and reports/workspace.md. Targets: >= 95% of the workspace
certified for the learned IK, 0% for the nominal one, 0 false certificates, no true error
above its cell's bound, certification <= 5 minutes.
"""

from __future__ import annotations

import json
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from .. import app
from ..deformation import load_deformation
from ..planning import RelearnOptions
from ..region_map import WorkspaceResult, cells_holding
from ..regions import Region, default_regions
from ..resources import data_path
from ..robot import load_robot
from ..rotation import geodesic
from ..safety.scene import Scene, load_scene
from ..scene_check import rack_shifted
from ..sim.tasks import simulate_task
from ..tasks import STEP, CardTask, card_lever

TARGET_FRACTION, TARGET_S = 0.95, 300.0


def _cells(ws: WorkspaceResult, name: str) -> dict[str, list[dict]]:
    out: dict[str, list[dict]] = {}
    for c in ws.cells[name]:
        if c["status"] == "certified":
            out.setdefault(c["region"], []).append(c)
    return out


def random_tasks(regions: list[Region], ws: WorkspaceResult, scene: Scene,
                 rng: np.random.Generator, n: int, lever: float,
                 ) -> list[tuple[Region, np.ndarray, CardTask]]:
    """``n`` random insertions inside the learned IK's certified cells of ``ws`` (those a
    task is certified by membership in): (region, shift (3,) m in the module, CardTask)
    each. The shift moves the slot (and the task); the tool's rotation and the depth are
    drawn inside the region."""
    spec = scene.tasks
    out: list[tuple[Region, np.ndarray, CardTask]] = []
    while len(out) < n:
        r = regions[int(rng.integers(len(regions)))]
        d = np.array([rng.uniform(-r.half[0], r.half[0]), 0.0,
                      rng.uniform(-r.half[2], r.half[2])])
        rot = rng.uniform(-r.half[3:], r.half[3:])
        depth = rng.uniform(0.2, 1.0) * spec.depth
        # waypoints from the approach to the depth drawn, along the region's line
        y0 = -r.half[1]
        count = int(np.floor((depth + 0.020) / STEP + 1e-9)) + 1
        u = np.zeros((count, 6))
        u[:, 0], u[:, 2] = d[0], d[2]
        u[:, 1] = y0 + np.arange(count) * STEP
        u[:, 3:] = rot
        if any(c is None for c in cells_holding(ws, "learned", r.poses(u), r.slot)):
            continue  # only tasks the certified cells hold
        depths = -0.020 + np.arange(count) * STEP
        task = CardTask(f"random_slot{r.slot}", r.slot, "insert", r.poses(u), depths,
                        r.lateral_tol, r.angular_tol, lever, r.guides)
        out.append((r, d, task))
    return out


def run(out: Path, say: Callable[[str], None], quick: bool = False, seed: int = 0) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    tasks_n, poses_n = (50, 500) if quick else (1000, 10000)
    robot = load_robot("puma560")
    scene = load_scene("station_rack")
    drift = load_deformation(data_path("drifts", "puma560_drift_transmission.yaml"))
    rng = np.random.default_rng(seed + 17)
    with tempfile.TemporaryDirectory() as tmp:
        run_dir = Path(tmp) / "run"
        say("  relearning as the demo does ...")
        summary = app.relearn(robot, drift, RelearnOptions(seed=seed), run_dir, scene=scene,
                              n_check=0)
        t0 = time.perf_counter()
        ws = app.certify_workspace(run_dir, scene)
        ws_s = time.perf_counter() - t0
        say(f"  {ws.text()} ({ws_s:.1f} s)".replace("\n", "\n  "))
        model, _ = app.load_run(run_dir, scene)
    mrobot = scene.mission_robot(robot)
    regions = default_regions(scene)
    by_name = {r.name: r for r in regions}
    cells = _cells(ws, "learned")
    # random tasks inside certified cells, on the true arm
    failed, worst_lat = [], 0.0
    chosen = random_tasks(regions, ws, scene, rng, tasks_n, card_lever(scene))
    for k, (_, shift, task) in enumerate(chosen):
        moved = rack_shifted(scene, shift)
        sol = model.solve(task.poses)
        if not sol.ok.all():
            failed.append(f"task {k}: unreachable")
            continue
        res = simulate_task(task, sol.q, mrobot, moved, drift)
        worst_lat = max(worst_lat, res.lateral_mm)
        if not res.success:
            failed.append(f"task {k} ({task.name}, shift {np.round(shift * 1e3, 3).tolist()} "
                          f"mm): lateral {res.lateral_mm:.3g} mm, angular {res.angular_rad:.2g}")
    say(f"  {len(chosen)} random tasks inside certified cells: {len(failed)} failed "
        f"(worst lateral error {worst_lat:.3g} mm)")
    # random poses inside certified cells against their bounds
    flat = [(by_name[name], c) for name, cs in cells.items() for c in cs]
    vol = np.array([np.prod(np.array(c["hi"]) - np.array(c["lo"])) for _, c in flat])
    pick = rng.choice(len(flat), poses_n, p=vol / vol.sum()) if flat else np.zeros(0, int)
    over, ratio_p, ratio_o = 0, 0.0, 0.0
    for k in np.unique(pick):
        r, c = flat[k]
        m = int(np.sum(pick == k))
        u = rng.uniform(c["lo"], c["hi"], (m, 6))
        T = r.poses(u)
        sol = model.solve(T)
        true = drift.fk(mrobot, mrobot.held_joints(sol.q))
        pos = np.linalg.norm(true[:, :3, 3] - T[:, :3, 3], axis=1) * 1e3
        ori = geodesic(true[:, :3, :3], T[:, :3, :3])
        over += int(np.sum((pos > c["bound_pos_mm"]) | (ori > c["bound_ori_rad"]) | ~sol.ok))
        ratio_p = max(ratio_p, float(pos.max() / c["bound_pos_mm"]))
        ratio_o = max(ratio_o, float(ori.max() / c["bound_ori_rad"]))
    say(f"  {poses_n} random poses inside certified cells: {over} with a true error above "
        f"the cell's bound (largest true / bound: position {ratio_p:.3g}, orientation "
        f"{ratio_o:.3g})")
    fr = ws.fractions
    result = {"seed": seed, "quick": quick, "movements": summary.movements,
              "offset_mm": ws.offset_mm, "angle_deg": ws.angle_deg,
              "learned_fraction": fr["learned"]["zones"]["rack"],
              "nominal_fraction": fr["nominal"]["zones"]["rack"],
              "cells_learned": len(ws.cells["learned"]),
              "certified_cells_learned": sum(len(v) for v in cells.values()),
              "workspace_s": ws_s, "tasks": len(chosen), "false_certificates": len(failed),
              "failures": failed[:20], "worst_lateral_mm": worst_lat, "poses": poses_n,
              "poses_above_bound": over, "max_true_over_bound_pos": ratio_p,
              "max_true_over_bound_ori": ratio_o,
              "bound_pos_mm": [min(c["bound_pos_mm"] for _, c in flat),
                               max(c["bound_pos_mm"] for _, c in flat)] if flat else None}
    miss = missed(result)
    say("  " + ("targets met" if not miss else "MISSED: " + "; ".join(miss)))
    (out / "workspace.json").write_text(json.dumps(result, indent=1) + "\n")
    (out / "workspace.md").write_text(markdown(result))
    return result


def missed(r: dict) -> list[str]:
    out = []
    if r["learned_fraction"] < TARGET_FRACTION:
        out.append(f"learned IK certified on {100 * r['learned_fraction']:.1f}% < 95%")
    if r["nominal_fraction"] > 0:
        out.append(f"nominal IK certified on {100 * r['nominal_fraction']:.1f}% > 0%")
    if r["false_certificates"]:
        out.append(f"{r['false_certificates']} false certificates")
    if r["poses_above_bound"]:
        out.append(f"{r['poses_above_bound']} poses above their cell's bound")
    if r["workspace_s"] > TARGET_S:
        out.append(f"certification took {r['workspace_s']:.0f} s > 300 s")
    return out


def markdown(r: dict) -> str:
    miss = missed(r)
    cmd = "safelearn bench workspace" + (" --quick" if r["quick"] else "") + \
        (f" --seed {r['seed']}" if r["seed"] else "") + " --out reports/"
    lines = ["# Region certificates: the rack's workspace", "",
             f"Reproduce with `{cmd}`. The demo's campaign ({r['movements']} movements), then "
             f"`certify --workspace`: every slot's insertion line widened by "
             f"{r['offset_mm']:g} mm in x and z and {r['angle_deg']:g} deg about each tool "
             "axis, in cells.", "",
             "| IK | workspace certified | cells (certified) | certification s |",
             "|---|---|---|---|",
             f"| learned | {100 * r['learned_fraction']:.1f}% | {r['cells_learned']} "
             f"({r['certified_cells_learned']}) | {r['workspace_s']:.1f} |",
             f"| nominal | {100 * r['nominal_fraction']:.1f}% | - | - |", "",
             f"On the simulated true arm, inside the learned IK's certified cells: "
             f"{r['tasks']} random card tasks (random slot offset, tool rotation and depth), "
             f"{r['false_certificates']} failed (worst lateral error "
             f"{r['worst_lateral_mm']:.3g} mm, tolerance 0.5 mm); {r['poses']} random poses, "
             f"{r['poses_above_bound']} with a true error above their cell's bound (the "
             f"largest true error over the bound: {r['max_true_over_bound_pos']:.3g} in "
             f"position, {r['max_true_over_bound_ori']:.3g} in orientation). The cells' "
             f"position bounds: {r['bound_pos_mm'][0]:.3g} to {r['bound_pos_mm'][1]:.3g} mm."
             if r["bound_pos_mm"] else "No certified cell.", "",
             "Targets: >= 95% of the workspace certified for the learned IK, 0% for the "
             "nominal one, 0 false certificates, no true error above its cell's bound, "
             "certification <= 5 minutes: " + ("met." if not miss else
                                                "**MISSED: " + "; ".join(miss) + ".**")]
    return "\n".join(lines) + "\n"
