"""``safelearn demo``: the main job on the shipped default scenario.

A drifted PUMA 560 (robots/puma560_drift_transmission.yaml: encoder offsets,
gear error, DH deltas, its gripper 2 mm off) relearns its IK inside the station
module of scenes/station_rack.yaml without going near the card rack: safe
knots, certified motions, journaled execution, trig basis of degree 2. The demo
then compares the nominal IK with the relearned one on collision-free poses of
the drifted arm, and reports how close the arm came to the rack.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

from .arm import SimulatedArm
from .campaign import print_progress
from .deformation import load_deformation
from .planning import mission_robot
from .relearn import RelearnOptions, relearn, scene_check
from .robot import ROBOTS_DIR, load_robot
from .safety.scene import load_scene


def run_demo(out: Path, seed: int = 0) -> int:
    """Relearn the drifted PUMA in the station and report nominal against relearned error."""
    from .learners.decomposed import nominal_ik

    robot = load_robot("puma560")
    scene = load_scene("station_rack")
    drift = load_deformation(ROBOTS_DIR / "puma560_drift_transmission.yaml")
    if out.exists():
        shutil.rmtree(out)
    print(f"relearning {robot.name} drifted by {drift.source.name} in scene {scene.name} "
          "(planning safe knots and certified motions, then moving) ...")
    summary = relearn(robot, drift, RelearnOptions(seed=seed), out, scene=scene,
                      progress=print_progress)
    mrobot = mission_robot(robot, scene)
    nominal = scene_check(nominal_ik(mrobot), SimulatedArm(mrobot, drift), scene, 400, seed)
    learned = summary["simulated_check"]
    (out / "demo.json").write_text(json.dumps({"nominal": nominal, "relearned": learned},
                                              indent=2) + "\n")
    plan = summary["plan"]
    print(f"movements: {summary['movements']} ({summary['observations']} observations, "
          f"{summary['via_points']} via points); {plan['knots_unsafe']} of {plan['knots_total']}"
          f" knots unsafe, {plan['detours']} OMPL detours, planned in {plan['planning_s']:.0f} s")
    for zone, r in summary.get("risk_zones_true_arm", {}).items():
        print(f"closest the drifted arm came to the {zone}: {r['min_distance_m'] * 1e3:.1f} mm "
              f"(margin {r['margin_m'] * 1e3:.0f} mm, {r['violations']} violations)")
    print(f"nominal IK on the drifted arm:   position error mean {nominal['pos_mean_mm']:.3f} mm,"
          f" orientation {nominal['ori_mean_rad']:.2e} rad")
    print(f"relearned IK on the drifted arm: position error mean {learned['pos_mean_mm']:.2e} mm,"
          f" orientation {learned['ori_mean_rad']:.2e} rad ({learned['unreachable']} of "
          f"{learned['poses']} unreachable)")
    print(f"results in {out}/ (model.json, model.npz, plan.json, journal.jsonl, summary.json, "
          "demo.json)")
    return 0
