"""``safelearn bench certify``: are the certificates sound?

K random drifts from the deformation prior (sample_deformation, seeds 5000 + i,
the gripper 2 mm off on average); for each, the PUMA relearns in
scenes/station_rack.yaml (one plan, made once: it depends on the nominal robot
and the scene only), every card task is certified, then simulated on the
drifted arm. Writes reports/certify_soundness.json and .md with ``trials``,
``false_certificates`` (certified but failed in simulation), ``coverage``
(certified / would have succeeded) and ``nominal_certified`` (tasks the nominal
IK got certified).
"""

from __future__ import annotations

import json
import tempfile
import time
from pathlib import Path

import numpy as np

from ..arm import Noise, SimulatedArm
from ..campaign import execute_plan
from ..certify import certify_task
from ..deformation import sample_deformation
from ..learners.decomposed import DecomposedConfig, nominal_ik
from ..planning import learner_for, make_plan, mission_robot
from ..robot import load_robot
from ..safety.scene import load_scene
from ..tasks import card_tasks, simulate_task


def run(out: Path, say, quick: bool = False, trials: int | None = None,  # noqa: ANN001
        noise_mm: float = 0.0) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    K = trials if trials is not None else (2 if quick else 100)
    robot = load_robot("puma560")
    scene = load_scene("station_rack")
    mrobot = mission_robot(robot, scene)
    t0 = time.perf_counter()
    # quick: degree 1 on 4 knots (a coarser model, larger bounds: still no false certificate)
    cfg = DecomposedConfig(4, 4, "trig", 1) if quick else DecomposedConfig(5, 5, "trig", 2)
    plan, _ = make_plan(robot, scene, cfg, seed=0, auto_knots=not quick)
    tasks = card_tasks(scene)
    nominal = nominal_ik(mrobot)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(K):
            drift = sample_deformation(np.random.default_rng(5000 + i), tool=scene.tcp)
            arm = SimulatedArm(mrobot, drift, Noise(position_mm=noise_mm),
                               rng=np.random.default_rng(9000 + i))
            records = execute_plan(arm, plan, Path(tmp) / f"trial{i}")
            model = learner_for(plan, robot, scene).fit(records)
            validation = [r for r in records if r.role == "validation"]
            row = {"trial": i, "seed": 5000 + i, "movements": arm.movements, "certified": 0,
                   "succeeded": 0, "false_certificates": 0, "certified_and_succeeded": 0,
                   "nominal_certified": 0, "max_lateral_mm": 0.0, "max_bound_mm": 0.0}
            for task in tasks:
                cert = certify_task(model, "learned", mrobot, scene, task, validation)
                sim = simulate_task(task, cert.q, mrobot, scene, drift)
                ok, good = cert.status == "certified", sim["success"]
                row["certified"] += ok
                row["succeeded"] += good
                row["false_certificates"] += ok and not good
                row["certified_and_succeeded"] += ok and good
                row["max_lateral_mm"] = max(row["max_lateral_mm"], sim["lateral_mm"])
                row["max_bound_mm"] = max(row["max_bound_mm"], cert.figures["bound_pos_mm"])
                nom = certify_task(nominal, "nominal", mrobot, scene, task, validation)
                row["nominal_certified"] += nom.status == "certified"
            rows.append(row)
            say(f"  trial {i + 1}/{K}: {row['certified']}/{len(tasks)} certified, "
                f"{row['succeeded']} succeeded, {row['false_certificates']} false, nominal "
                f"{row['nominal_certified']}")
    succeeded = sum(r["succeeded"] for r in rows)
    result = {"trials": K, "tasks_per_trial": len(tasks), "noise_mm": noise_mm,
              "false_certificates": sum(r["false_certificates"] for r in rows),
              "coverage": (sum(r["certified_and_succeeded"] for r in rows) / succeeded
                           if succeeded else None),
              "nominal_certified": sum(r["nominal_certified"] for r in rows),
              "certified": sum(r["certified"] for r in rows), "succeeded": succeeded,
              "plan_movements": len(plan.commands), "bench_s": time.perf_counter() - t0,
              "rows": rows}
    stem = "certify_soundness" if not noise_mm else f"certify_soundness_noise{noise_mm:g}mm"
    (out / f"{stem}.json").write_text(json.dumps(result, indent=1) + "\n")
    (out / f"{stem}.md").write_text(markdown(result))
    return result


def markdown(r: dict) -> str:
    cov = "n/a" if r["coverage"] is None else f"{r['coverage']:.3f}"
    return "\n".join([
        "# Soundness of the task certificates", "",
        f"Reproduce with `safelearn bench certify --trials {r['trials']}"
        + (f" --noise-mm {r['noise_mm']:g}" if r.get("noise_mm") else "") + " --out reports/`. "
        f"{r['trials']} random drifts from the deformation prior"
        + (f", position measurement noise {r['noise_mm']:g} mm" if r.get("noise_mm") else "")
        + "; each relearns in "
        f"scenes/station_rack.yaml ({r['plan_movements']} movements), then certifies and "
        f"simulates the {r['tasks_per_trial']} card tasks.", "",
        "| trials | tasks | certified | succeeded in simulation | false certificates | "
        "coverage | nominal IK certified |", "|---|---|---|---|---|---|---|",
        f"| {r['trials']} | {r['trials'] * r['tasks_per_trial']} | {r['certified']} | "
        f"{r['succeeded']} | {r['false_certificates']} | {cov} | {r['nominal_certified']} |",
        "", "Targets: 0 false certificates, coverage >= 0.9, the nominal IK certified for no "
        "rack task.", ""])
