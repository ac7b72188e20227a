"""The scripts in examples/ run as a user would start them, and say what they should."""

import json
import re
import subprocess
import sys
from statistics import fmean

import pytest
import trimesh
from conftest import ROOT

EXAMPLES = ROOT / "examples"


def run(script: str, *args: str, cwd=None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(EXAMPLES / script), *map(str, args)],
                          capture_output=True, text=True, cwd=cwd, timeout=600)


def test_relearn_and_certify_then_read_the_report(tmp_path):
    """examples/relearn_and_certify.py (about 40 s; one test, so that pytest -n never runs it
    twice), then examples/read_report.py on its folder."""
    out = tmp_path / "run"
    proc = run("relearn_and_certify.py", "--out", out)
    assert proc.returncode == 0, proc.stderr
    stdout = proc.stdout
    for name in ("model.json", "model.npz", "journal.jsonl", "summary.json", "cert.json",
                 "cert.txt", "sim.json", "report/report.html", "report/report.json"):
        assert (out / name).is_file(), name
    cert = json.loads((out / "cert.json").read_text())["summary"]
    assert cert["learned_certified"] == cert["tasks"] == 16 and cert["nominal_certified"] == 0
    lines = re.findall(r"^  (\w+_slot\d) +learned +CERTIFIED +bound ([\d.e-]+) mm", stdout, re.M)
    assert len(lines) == 16 and all(float(b) < 0.5 for _, b in lines)
    assert "learned: 16/16 certified, nominal: 0/16" in stdout
    assert "16/16 tasks succeeded, 0 false certificates" in stdout
    miss = re.search(r"status ok, joints .* deg, the real tool ([\d.e+-]+) mm from the target",
                     stdout)
    assert miss and float(miss.group(1)) < 1e-6  # degree 1 is exact for a geometric drift
    # the same folder again: refused in one line, nothing replaced
    again = run("relearn_and_certify.py", "--out", out)
    assert again.returncode == 2 and "journal.jsonl exists" in again.stderr

    proc = run("read_report.py", out)
    assert proc.returncode == 0, proc.stderr
    report = json.loads((out / "report" / "report.json").read_text())
    learned = [c for c in report["certificates"] if c["model"] == "learned"]
    ok = [c["figures"]["bound_pos_mm"] for c in learned if c["status"] == "certified"]
    assert f"learned: {len(ok)}/{len(learned)} tasks certified" in proc.stdout
    assert f"campaign: {report['campaign']['movements']} movements" in proc.stdout
    mean, worst = map(float, re.search(r"position bound: mean ([\d.e-]+) mm, worst ([\d.e-]+) "
                                       r"mm", proc.stdout).groups())
    assert mean == pytest.approx(fmean(ok), rel=1e-3)
    assert worst == pytest.approx(max(ok), rel=1e-3) and mean <= worst < 0.5
    assert "16/16 succeeded, 0 false certificates, 0 contacts" in proc.stdout
    # a folder without a report: told what to run, not a traceback
    proc = run("read_report.py", tmp_path / "empty")
    assert proc.returncode != 0 and "no report.json" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_stl_obstacle_scene(tmp_path):
    proc = run("stl_obstacle_scene.py", "--out", tmp_path / "scene")
    assert proc.returncode == 0, proc.stderr
    mesh = trimesh.load(tmp_path / "scene" / "crate.stl")
    assert len(mesh.faces) == 12 and mesh.extents.tolist() == pytest.approx([300, 300, 200])
    assert (tmp_path / "scene" / "crate_on_deck.yaml").is_file()
    assert "12 triangles (closed: a solid)" in proc.stdout and "home ok" in proc.stdout
    rows = dict(re.findall(r"^  (home|above|reaching|into the crate) +clearance .* (free|NOT "
                           r"FREE)$", proc.stdout, re.M))
    assert rows == {"home": "free", "above": "free", "reaching": "NOT FREE",
                    "into the crate": "NOT FREE"}
    into = re.search(r"into the crate +clearance +([\d.]+) +to the crate +([\d.]+)", proc.stdout)
    assert into and float(into.group(1)) == float(into.group(2)) == 0.0  # inside the solid
