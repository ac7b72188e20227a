"""``safelearn demo``: the whole mission on the shipped default scenario.

A drifted PUMA 560 (robots/puma560_drift_transmission.yaml: encoder offsets,
gear error, DH deltas, its gripper 2 mm off) relearns its IK inside the station
module of scenes/station_rack.yaml without going near the card rack (safe knots,
certified motions, journaled execution, trig basis of degree 2); the learned IK
is certified for the card tasks (and the nominal IK, for comparison); the
certified tasks insert and extract a card in every slot of the simulated arm;
the report is written.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

from .campaign import print_progress
from .deformation import load_deformation
from .fileio import write_atomic
from .mission import certify_run, simulate_run
from .relearn import RelearnOptions, relearn
from .report.render import write_report
from .robot import ROBOTS_DIR, load_robot
from .safety.scene import load_scene


def run_demo(out: Path, seed: int = 0) -> int:
    """Relearn, certify, rehearse the card tasks, report."""
    robot = load_robot("puma560")
    scene = load_scene("station_rack")
    drift = load_deformation(ROBOTS_DIR / "puma560_drift_transmission.yaml")
    if out.exists():
        shutil.rmtree(out)
    print(f"1/4 relearning {robot.name} drifted by {drift.source.name} in scene {scene.name} "
          "(safe knots, certified motions) ...")
    summary = relearn(robot, drift, RelearnOptions(seed=seed), out, scene=scene,
                      progress=print_progress)
    plan = summary["plan"]
    print(f"    {summary['movements']} movements ({summary['observations']} observations, "
          f"{summary['via_points']} via points); {plan['knots_unsafe']} of {plan['knots_total']}"
          f" knots unsafe, {plan['detours']} OMPL detours, planned in {plan['planning_s']:.0f} s")
    for zone, r in summary.get("risk_zones_true_arm", {}).items():
        print(f"    closest the drifted arm came to the {zone}: "
              f"{r['min_distance_m'] * 1e3:.1f} mm (margin {r['margin_m'] * 1e3:.0f} mm, "
              f"{r['violations']} violations)")
    nominal, learned = summary["nominal_check"], summary["simulated_check"]
    print(f"    nominal IK on the drifted arm:   position error mean "
          f"{nominal['pos_mean_mm']:.3f} mm, orientation {nominal['ori_mean_rad']:.2e} rad")
    print(f"    relearned IK on the drifted arm: position error mean "
          f"{learned['pos_mean_mm']:.2e} mm, orientation {learned['ori_mean_rad']:.2e} rad")
    print("2/4 certifying the card tasks ...")
    cert, certs = certify_run(out, scene)
    write_atomic(out / "cert.json", json.dumps(cert, indent=1) + "\n")
    write_atomic(out / "cert.txt", "\n".join(c.text() for c in certs) + "\n")
    s = cert["summary"]
    print(f"    learned IK: {s['learned_certified']}/{s['tasks']} tasks certified; nominal IK: "
          f"{s['nominal_certified']}/{s['tasks']}")
    print("3/4 inserting and extracting a card in every slot of the simulated drifted arm ...")
    done = [c.task for c in certs if c.model == "learned" and c.status == "certified"]
    sim = simulate_run(out, scene, drift, done or None, certs) if done else None
    if sim:
        write_atomic(out / "sim.json", json.dumps(sim, indent=1) + "\n")
        m = sim["summary"]
        worst = max(r["lateral_mm"] for r in sim["results"])
        print(f"    {m['succeeded']}/{m['tasks']} certified tasks succeeded (worst lateral "
              f"error {worst:.3g} mm), {m['false_certificates']} false certificates")
    print("4/4 writing the report ...")
    page = write_report(out, out / "report")
    print(f"results in {out}/ (model, plan, journal, summary, cert, sim); report: {page}")
    return 0
