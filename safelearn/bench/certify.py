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
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .. import app
from ..arm import Noise, SimulatedArm
from ..campaign import execute_plan
from ..deformation import sample_deformation
from ..fileio import JsonResult
from ..learners import DecomposedConfig
from ..model_io import save_model
from ..planning import learner_for, make_plan
from ..robot import load_robot
from ..safety.scene import load_scene


@dataclass(frozen=True)
class SoundnessTrial(JsonResult):
    """One random drift: its seed, the movements of its campaign, and over the tasks how
    many were certified, succeeded in simulation, were certified but failed (false
    certificates), certified and succeeded, certified for the nominal IK; the worst
    lateral error (simulation) and the largest certified-or-not bound (mm)."""

    trial: int
    seed: int
    movements: int
    certified: int
    succeeded: int
    false_certificates: int
    certified_and_succeeded: int
    nominal_certified: int
    max_lateral_mm: float
    max_bound_mm: float

    def text(self, trials: int, tasks: int) -> str:
        return (f"  trial {self.trial + 1}/{trials}: {self.certified}/{tasks} certified, "
                f"{self.succeeded} succeeded, {self.false_certificates} false, nominal "
                f"{self.nominal_certified}")


def trial(i: int, plan, robot, scene, noise_mm: float,  # noqa: ANN001
          work: Path) -> SoundnessTrial:
    """Relearn one random drift with ``plan``, then certify and simulate every card task
    through the same use cases as ``safelearn certify`` and ``safelearn simulate``."""
    mrobot = scene.mission_robot(robot)
    drift = sample_deformation(np.random.default_rng(5000 + i), tool=scene.tcp)
    arm = SimulatedArm(mrobot, drift, Noise(position_mm=noise_mm),
                       rng=np.random.default_rng(9000 + i))
    run_dir = work / f"trial{i}"
    records = execute_plan(arm, plan, run_dir)
    save_model(learner_for(plan, robot, scene).fit(records), run_dir)
    cert = app.certify(run_dir, scene)
    sim = app.simulate(run_dir, scene, drift, certification=cert)
    learned = {c.task: c for c in cert.of_model("learned")}
    ok = [learned[r.task].certified for r in sim.results]
    good = [r.success for r in sim.results]
    return SoundnessTrial(
        trial=i, seed=5000 + i, movements=arm.movements, certified=sum(ok),
        succeeded=sum(good), false_certificates=sum(o and not g for o, g in zip(ok, good,
                                                                               strict=True)),
        certified_and_succeeded=sum(o and g for o, g in zip(ok, good, strict=True)),
        nominal_certified=cert.summary.nominal_certified,
        max_lateral_mm=max(0.0, *(r.lateral_mm for r in sim.results)),
        max_bound_mm=max(0.0, *(c.figures["bound_pos_mm"] for c in learned.values())))


def run(out: Path, say, quick: bool = False, trials: int | None = None,  # noqa: ANN001
        noise_mm: float = 0.0) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    K = trials if trials is not None else (2 if quick else 100)
    robot = load_robot("puma560")
    scene = load_scene("station_rack")
    t0 = time.perf_counter()
    # quick: degree 1 on 4 knots (a coarser model, larger bounds: still no false certificate)
    cfg = DecomposedConfig(4, 4, "trig", 1) if quick else DecomposedConfig(5, 5, "trig", 2)
    plan, _ = make_plan(robot, scene, cfg, seed=0, auto_knots=not quick)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(K):
            row = trial(i, plan, robot, scene, noise_mm, Path(tmp))
            rows.append(row)
            say(row.text(K, 2 * scene.rack.slots))
    succeeded = sum(r.succeeded for r in rows)
    result = {"trials": K, "tasks_per_trial": 2 * scene.rack.slots, "noise_mm": noise_mm,
              "false_certificates": sum(r.false_certificates for r in rows),
              "coverage": (sum(r.certified_and_succeeded for r in rows) / succeeded
                           if succeeded else None),
              "nominal_certified": sum(r.nominal_certified for r in rows),
              "certified": sum(r.certified for r in rows), "succeeded": succeeded,
              "plan_movements": len(plan.commands), "bench_s": time.perf_counter() - t0,
              "rows": [r.to_json() for r in rows]}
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
        "coverage | nominal IK certified | worst lateral error mm | largest bound mm |",
        "|---|---|---|---|---|---|---|---|---|",
        f"| {r['trials']} | {r['trials'] * r['tasks_per_trial']} | {r['certified']} | "
        f"{r['succeeded']} | {r['false_certificates']} | {cov} | {r['nominal_certified']} | "
        f"{max(x['max_lateral_mm'] for x in r['rows']):.3g} | "
        f"{max(x['max_bound_mm'] for x in r['rows']):.3g} |",
        "", "Targets: 0 false certificates, coverage >= 0.9, the nominal IK certified for no "
        "rack task." + ("" if r["false_certificates"] == 0 and (r["coverage"] or 0) >= 0.9
                        and r["nominal_certified"] == 0 else " **Missed.**"), ""])
