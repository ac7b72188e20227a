"""``safelearn demo``: the main job on the shipped default scenario."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .csvio import write_joints, write_poses
from .deformation import load_deformation
from .robot import ROBOTS_DIR, load_robot


def run_demo(out: Path, seed: int = 0) -> int:
    """How far the drifted PUMA is from its nominal model over the learning workspace."""
    out.mkdir(parents=True, exist_ok=True)
    robot = load_robot("puma560")
    drift = load_deformation(ROBOTS_DIR / "puma560_drift_transmission.yaml")
    rng = np.random.default_rng(seed)
    q = rng.uniform(robot.ws_lower, robot.ws_upper, (400, 6))
    nominal, real = robot.fk(q), drift.fk(robot, q)
    write_joints(out / "joints.csv", q)
    write_poses(out / "poses_nominal.csv", nominal)
    write_poses(out / "poses_drifted.csv", real)
    err = np.linalg.norm(nominal[:, :3, 3] - real[:, :3, 3], axis=1) * 1e3
    print(f"drifted PUMA 560 vs its nominal model on 400 workspace poses: "
          f"position error mean {err.mean():.2f} mm, max {err.max():.2f} mm")
    print(f"results in {out}/ (joints.csv, poses_nominal.csv, poses_drifted.csv)")
    return 0
