"""Summarise a run's report.json: the campaign, the IK's errors, the certified tasks.

report.json holds every number a run's report shows (docs/architecture.md, File formats);
``safelearn report RUN_DIR --out RUN_DIR/report``, the demo and
``examples/relearn_and_certify.py`` write it. Every bound is shown in mm with the worst
case beside the mean. Run:
    python examples/read_report.py runs/example      # RUN_DIR, RUN_DIR/report or the file
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from statistics import fmean


def find_report(path: Path) -> Path:
    """report.json given, or in the folder, or in its report/ folder."""
    for p in (path, path / "report.json", path / "report" / "report.json"):
        if p.is_file():
            return p
    raise SystemExit(f"error: no report.json in {path} (write one with `safelearn report "
                     f"{path} --out {path / 'report'}`)")


def mean_worst(values: list[float], unit: str, digits: int = 4) -> str:
    return f"mean {fmean(values):.{digits}g} {unit}, worst {max(values):.{digits}g} {unit}"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", type=Path, help="the run folder (or its report.json)")
    path = find_report(parser.parse_args(argv).run)
    r = json.loads(path.read_text())
    print(f"report {path}: {r['robot']} in scene {r['scene']}, made {r['made']['date']} "
          f"by safelearn {r['made']['version']}")
    c = r["campaign"]
    print(f"campaign: {c['movements']} movements ({c['observations']} readings, "
          f"{c['via_points']} via points, {c['detours']} detours)")
    for name, z in (r.get("risk_zones_true_arm") or {}).items():
        print(f"  risk zone {name}: the real arm stayed {z['min_distance_m'] * 1e3:.1f} mm "
              f"away (margin {z['margin_m'] * 1e3:.0f} mm, {z['violations']} violations)")
    for label, key in (("learned", "relearned"), ("nominal", "nominal")):
        if not (e := r.get(key)):
            continue  # a run relearned without its check on free poses
        print(f"{label} IK on {e['poses']} poses: position error mean {e['pos_mean_mm']:.3g} "
              f"mm, worst {e['pos_max_mm']:.3g} mm")

    certs = r.get("certificates") or []
    if not certs:
        print("no certificates (certify the run, then write the report again)")
        return 0
    for model in ("learned", "nominal"):
        mine = [x for x in certs if x["model"] == model]
        ok = [x for x in mine if x["status"] == "certified"]
        print(f"{model}: {len(ok)}/{len(mine)} tasks certified")
        if ok:
            pos = [x["figures"]["bound_pos_mm"] for x in ok]
            ori = [x["figures"]["bound_ori_rad"] * 1e3 for x in ok]
            print(f"  position bound: {mean_worst(pos, 'mm')} "
                  f"(tolerance {ok[0]['figures']['lateral_tol_mm']:g} mm)")
            print(f"  orientation bound: {mean_worst(ori, 'mrad')}")
        refused = [x["task"] for x in mine if x["status"] != "certified"]
        if ok and refused:
            print("  refused: " + ", ".join(refused))
    sims = r.get("simulation_results")
    if sims:
        s = r["simulation"]
        print(f"rehearsed on the simulated arm: {s['succeeded']}/{s['tasks']} succeeded, "
              f"{s['false_certificates']} false certificates, {s['contacts']} contacts")
        print(f"  lateral error: {mean_worst([x['lateral_mm'] for x in sims], 'mm')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
