"""Relearn a drifted arm's inverse kinematics, certify the card tasks, solve one pose.

A simulated PUMA 560 with a geometric drift (encoder offsets, DH deltas, tool off) relearns
its IK in the station module of the shipped scene ``station_rack`` (trig basis, degree 1 on
4 knots per axis: exact for a geometric drift; the probe stage skipped, ``probe=False``, to
keep it short); the learned and the nominal IK are certified for the rack's 16 card tasks,
the certified paths rehearsed on the simulated drifted arm, and the report written. About a
minute on one core:
    python examples/relearn_and_certify.py --out runs/example
The folder (absent or empty; default a new temporary one) receives the run (model.json,
journal.jsonl, summary.json, cert.json, sim.json) and report/ (report.html, report.json),
which ``python examples/read_report.py FOLDER`` summarises.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

import safelearn as sl
from safelearn.progress import Progress


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, help="the run's folder (default: a new temporary one)")
    args = parser.parse_args(argv)
    out: Path = args.out or Path(tempfile.mkdtemp(prefix="safelearn-example-"))

    robot = sl.load_robot("puma560")
    scene = sl.load_scene("station_rack")
    drift = sl.load_deformation("puma560_drift_geometric")
    options = sl.RelearnOptions(basis="trig", degree=1, knots=4, probe=False)
    print(f"[1/5] relearning {robot.name} in scene {scene.name} -> {out}", flush=True)
    summary = sl.relearn(robot, drift, options, out, scene=scene, n_check=100,
                         progress=Progress())
    print(summary.text())

    print("[2/5] certifying the learned and the nominal IK for the card tasks", flush=True)
    cert = sl.certify(out, scene)
    cert.save(out / "cert.json")  # and cert.txt, with every refusal's reasons
    for c in cert.of_model("learned"):
        print("  " + c.text())
    s = cert.summary
    print(f"  learned: {s.learned_certified}/{s.tasks} certified, nominal: "
          f"{s.nominal_certified}/{s.tasks} (reasons in {out / 'cert.txt'})")

    print("[3/5] rehearsing the certified joint paths on the simulated drifted arm", flush=True)
    sim = sl.simulate(out, scene, drift, certification=cert)
    sim.save(out / "sim.json")
    print(f"  {sim.summary.succeeded}/{sim.summary.tasks} tasks succeeded, "
          f"{sim.summary.false_certificates} false certificates")

    print("[4/5] writing the report", flush=True)
    page = sl.write_report(out, out / "report")
    print(f"  {page}")

    print("[5/5] solving one pose with the learned IK", flush=True)
    model = sl.load_model(out)
    arm = sl.SimulatedArm(scene.mission_robot(robot), drift)  # the real (drifted) arm
    q_real = np.radians([[-80.0, -160.0, 20.0, 30.0, 40.0, 10.0]])
    target = arm.true_pose(q_real)  # (1, 4, 4), base frame: where the real tool was
    sol = model.solve(target)
    reached = arm.true_pose(sol.q)
    miss_mm = 1e3 * float(np.linalg.norm(reached[0, :3, 3] - target[0, :3, 3]))
    print(f"  status {sol.status[0]}, joints {np.round(np.degrees(sol.q[0]), 4)} deg, "
          f"the real tool {miss_mm:.2g} mm from the target")
    print(f"done: results in {out}")
    return 0


if __name__ == "__main__":
    try:
        sys.exit(main())
    except sl.SafelearnError as exc:  # a bad input or a refused run: one line, exit 2
        print(f"error: {exc}", file=sys.stderr)
        sys.exit(2)
