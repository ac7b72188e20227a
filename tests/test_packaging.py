"""The package as a user installs it: a wheel built from the source tree, installed into a
fresh venv (no editable install), run from a folder that is not the source tree."""

import json
import os
import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest
from conftest import ROOT

IGNORE = shutil.ignore_patterns(".venv", ".git", "runs", "build", "dist", "*.egg-info",
                                "__pycache__", ".pytest_cache", ".ruff_cache")


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """(python of a fresh venv holding only the safelearn wheel, a folder to run in)."""
    root = tmp_path_factory.mktemp("wheel")
    src = root / "src"
    shutil.copytree(ROOT, src, symlinks=True, ignore=IGNORE)
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation",
                    "-q", "-w", str(root / "dist"), str(src)], check=True, capture_output=True)
    wheel = next((root / "dist").glob("safelearn-*.whl"))
    venv = root / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True)
    py = venv / "bin" / "python"
    subprocess.run([sys.executable, "-m", "pip", "--python", str(py), "install", "--no-deps",
                    "-q", str(wheel)], check=True, capture_output=True)
    # the dependencies (numpy, pinocchio, ompl, ...) come from this interpreter's
    # site-packages, appended after the fresh venv's own (plain path lines: its .pth
    # files, among them the editable install of the source tree, are not run; pinocchio's
    # prefix, which one of them adds, is given as a path of its own)
    site = Path(subprocess.run([str(py), "-c", "import sysconfig; print(sysconfig."
                                "get_paths()['purelib'])"], check=True, capture_output=True,
                               text=True).stdout.strip())
    import pinocchio  # installed by `pin` under its own prefix, which a .pth file adds

    paths = [sysconfig.get_paths()["purelib"], str(Path(pinocchio.__file__).parents[1])]
    (site / "deps.pth").write_text("\n".join(paths) + "\n")
    work = root / "elsewhere"
    work.mkdir()
    return py, work


def run(installed, *args: str) -> subprocess.CompletedProcess:
    py, work = installed
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH",)}
    return subprocess.run([str(py), *args], cwd=work, capture_output=True, text=True, env=env)


def test_the_wheel_ships_the_data_and_the_api(installed):
    py, work = installed
    proc = run(installed, "-c", "import json, safelearn; print(json.dumps([safelearn.__file__, "
               "safelearn.__version__, safelearn.__all__]))")
    assert proc.returncode == 0, proc.stderr
    path, version, names = json.loads(proc.stdout)
    assert str(py.parent.parent) in path  # the installed copy, not the source tree
    assert version == "0.1.0"
    for name in ("load_robot", "load_scene", "load_deformation", "SimulatedArm", "relearn",
                 "plan", "load_model", "certify", "simulate", "write_report"):
        assert name in names
    proc = run(installed, "-c", "from safelearn.resources import data_dir; "
               "print(sorted(p.name for p in data_dir('robots').iterdir())); "
               "print(sorted(p.name for p in data_dir('scenes').iterdir())); "
               "print(sorted(p.name for p in data_dir('drifts').iterdir()))")
    assert proc.returncode == 0, proc.stderr
    assert "puma560.yaml" in proc.stdout and "station_rack.yaml" in proc.stdout
    assert "puma560_drift_transmission.yaml" in proc.stdout


def test_the_installed_command_relearns_from_another_folder(installed):
    py, work = installed
    script = py.parent / "safelearn"
    # the bare scene: planned in seconds (the demo below runs the station's planner)
    proc = subprocess.run([str(script), "relearn", "--scene", "bare", "--knots", "3",
                           "--degree", "1", "--deformation", "puma560_drift_geometric_flange",
                           "--out", "run"], cwd=work, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    summary = json.loads((work / "run" / "summary.json").read_text())
    assert summary["scene"] == "bare" and summary["simulated_check"]["pos_max_mm"] < 1e-6


def test_the_installed_demo_runs_from_another_folder(installed):
    py, work = installed
    proc = subprocess.run([str(py.parent / "safelearn"), "demo", "--out", "demo"], cwd=work,
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert (work / "demo" / "report" / "report.html").exists()
    assert json.loads((work / "demo" / "cert.json").read_text())["summary"]["tasks"] == 16


def test_the_constraints_are_the_installed_libraries():
    """constraints.txt (what `make demo`/`make test` install with) names the versions this
    environment runs: a run is made again with the same libraries."""
    from importlib.metadata import version

    pins = [ln.split("==") for ln in (ROOT / "constraints.txt").read_text().splitlines()
            if ln.strip() and not ln.startswith("#")]
    assert len(pins) >= 15 and all(len(p) == 2 for p in pins)
    for name, pinned in pins:
        assert version(name) == pinned, name
    assert "-c constraints.txt" in (ROOT / "Makefile").read_text()
