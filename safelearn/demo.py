"""``safelearn demo``: the main job on the shipped default scenario.

A drifted PUMA 560 (robots/puma560_drift_transmission.yaml: encoder offsets,
gear error, DH deltas, a 120 mm gripper) relearns its IK with the decomposition
(trig basis, degree 2, 253 movements) in free space; the demo compares the
nominal IK with the relearned one on 400 workspace poses of the drifted arm.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np

from .arm import SimulatedArm
from .campaign import print_progress
from .deformation import load_deformation
from .relearn import RelearnOptions, evaluate, relearn
from .robot import ROBOTS_DIR, load_robot


def run_demo(out: Path, seed: int = 0) -> int:
    """Relearn the drifted PUMA and report nominal against relearned error."""
    from .bench.paper import nominal_ik

    robot = load_robot("puma560")
    drift = load_deformation(ROBOTS_DIR / "puma560_drift_transmission.yaml")
    if out.exists():
        shutil.rmtree(out)
    print(f"relearning {robot.name} drifted by {drift.source.name} ...")
    summary = relearn(robot, drift, RelearnOptions(seed=seed), out, progress=print_progress)
    q = np.random.default_rng(seed + 1).uniform(robot.ws_lower, robot.ws_upper, (400, 6))
    nominal = evaluate(nominal_ik(robot), SimulatedArm(robot, drift), q)
    learned = summary["simulated_check"]
    (out / "demo.json").write_text(json.dumps({"nominal": nominal, "relearned": learned},
                                              indent=2) + "\n")
    print(f"movements: {summary['movements']} ({summary['grid_movements']} grid + "
          f"{summary['extra_movements']} for Delta-X and Omega^0)")
    print(f"nominal IK on the drifted arm:  position error mean {nominal['pos_mean_mm']:.3f} mm, "
          f"orientation {nominal['ori_mean_rad']:.2e} rad")
    print(f"relearned IK on the drifted arm: position error mean {learned['pos_mean_mm']:.2e} mm,"
          f" orientation {learned['ori_mean_rad']:.2e} rad ({learned['unreachable']} unreachable)")
    print(f"results in {out}/ (model.json, model.npz, journal.jsonl, summary.json, demo.json)")
    return 0
