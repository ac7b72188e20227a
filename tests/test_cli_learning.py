"""relearn, ik and bench on the command line; the journal; bad model files."""

import json

import numpy as np
import pytest
from conftest import ROOT

from safelearn.campaign import read_journal
from safelearn.cli import main
from safelearn.csvio import read_joints, write_joints, write_poses
from safelearn.deformation import load_deformation
from safelearn.robot import load_robot


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    assert main(["relearn", "--robot", "puma560", "--deformation",
                 str(ROOT / "drifts" / "puma560_drift_transmission.yaml"),
                 "--out", str(out / "r")]) == 0
    return out / "r"


def test_relearn_writes_run_dir(run_dir):
    for name in ("model.json", "model.npz", "journal.jsonl", "summary.json", "plan.json"):
        assert (run_dir / name).exists()
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["method"] == "decomposed" and summary["basis"] == "trig"
    assert summary["scene"] == "open"  # the default scene: the arm on its deck
    assert summary["simulated_check"]["pos_mean_mm"] < 1e-3
    j = read_journal(run_dir / "journal.jsonl")
    header, records, last, torn = j.header, j.records, j.last, j.torn
    # every command journaled once; one observation per sample
    probe = summary["probe_movements"]  # the probe's, journaled in RUN_DIR/probe/
    assert read_journal(run_dir / "probe" / "journal.jsonl").last + 1 == probe > 0
    assert last + 1 == summary["movements"] - probe == header["commands"] and not torn
    # the probe's readings of the campaign's knots are observations the campaign did not
    # repeat: the fit takes them from the probe's journal
    reused = summary["movement_costs"]["from_probe"]
    assert reused > 0 and len(records) + reused == summary["observations"]
    assert len(records) == header["samples"]
    assert summary["movements"] == len(records) + summary["via_points"] + probe


def test_ik_solves_drifted_poses(run_dir, tmp_path):
    robot = load_robot("puma560")
    drift = load_deformation(ROOT / "drifts" / "puma560_drift_transmission.yaml")
    q = np.random.default_rng(1).uniform(robot.ws_lower, robot.ws_upper, (50, 6))
    write_poses(tmp_path / "p.csv", drift.fk(robot, q))
    far = drift.fk(robot, q[:2])
    far[:, :3, 3] *= 4
    write_poses(tmp_path / "far.csv", far)
    assert main(["ik", str(run_dir), "--poses", str(tmp_path / "p.csv"),
                 "--out", str(tmp_path / "sol.csv")]) == 0
    lines = (tmp_path / "sol.csv").read_text().splitlines()
    assert lines[0] == "q1_rad,q2_rad,q3_rad,q4_rad,q5_rad,q6_rad,status"
    assert all(line.endswith(",ok") for line in lines[1:])
    qs = np.array([[float(x) for x in line.split(",")[:6]] for line in lines[1:]])
    T = drift.fk(robot, qs)
    assert np.abs(T[:, :3, 3] - drift.fk(robot, q)[:, :3, 3]).max() < 1e-5  # 0.01 mm
    assert main(["ik", str(run_dir), "--poses", str(tmp_path / "far.csv"),
                 "--out", str(tmp_path / "far_sol.csv")]) == 0
    rows = (tmp_path / "far_sol.csv").read_text().splitlines()[1:]
    assert all(r.endswith(",unreachable") and r.startswith("nan,") for r in rows)


def test_ik_refuses_model_of_other_robot(run_dir, tmp_path, capsys):
    write_poses(tmp_path / "p.csv", np.eye(4)[None])
    code = main(["ik", str(run_dir), "--robot", "station_arm", "--poses",
                 str(tmp_path / "p.csv"), "--out", str(tmp_path / "s.csv")])
    assert code == 2 and "made for robot 'puma560'" in capsys.readouterr().err


@pytest.mark.parametrize("damage", ["json_garbage", "missing_npz", "nan_array", "bad_basis"])
def test_damaged_model_refused(run_dir, tmp_path, capsys, damage):
    import shutil

    bad = tmp_path / "bad"
    shutil.copytree(run_dir, bad)
    if damage == "json_garbage":
        (bad / "model.json").write_text("{not json")
    elif damage == "missing_npz":
        (bad / "model.npz").unlink()
    elif damage == "nan_array":
        with np.load(bad / "model.npz") as z:
            arrays = {k: z[k] for k in z.files}
        arrays["v"] = np.array([np.nan, 0, 0])
        np.savez(bad / "model.npz", **arrays)
    else:
        meta = json.loads((bad / "model.json").read_text())
        meta["config"]["basis"] = "neural"
        (bad / "model.json").write_text(json.dumps(meta))
    write_poses(tmp_path / "p.csv", np.eye(4)[None])
    code = main(["ik", str(bad), "--poses", str(tmp_path / "p.csv"),
                 "--out", str(tmp_path / "s.csv")])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "model." in err


def test_relearn_refuses_existing_run_without_resume(run_dir, capsys):
    assert main(["relearn", "--out", str(run_dir)]) == 2
    assert "--resume" in capsys.readouterr().err


def test_relearn_resume_completes_a_truncated_journal(tmp_path):
    """(In the bare scene: the journal is the same in every scene, and a plan there is made
    in seconds; the probe's own journal is resumed in test_monitor.)"""
    out = tmp_path / "r"
    base = ["relearn", "--scene", "bare", "--deformation", "puma560_drift_geometric_flange",
            "--basis", "trig", "--degree", "1", "--knots", "3", "--out", str(out)]
    assert main(base) == 0
    full = (out / "journal.jsonl").read_text()
    lines = full.splitlines(keepends=True)
    (out / "journal.jsonl").write_text("".join(lines[:20]) + lines[20][:15])  # torn line
    assert main(base + ["--resume"]) == 0
    assert (out / "journal.jsonl").read_text() == full


def test_relearn_budget_and_standard(tmp_path, capsys):
    assert main(["relearn", "--basis", "psom", "--residual", "--budget", "180", "--out",
                 str(tmp_path / "a")]) == 0
    summary = json.loads((tmp_path / "a" / "summary.json").read_text())
    assert summary["knots_per_axis"] == {"theta": [4, 4, 4], "nu": [4, 4, 4]}
    assert summary["movements"] <= 180  # everything the arm did, the probe too, fits
    assert main(["relearn", "--method", "standard", "--knots", "2", "--out",
                 str(tmp_path / "b")]) == 2
    assert "bench paper" in capsys.readouterr().err
    assert main(["relearn", "--budget", "40", "--out", str(tmp_path / "c")]) == 2
    assert "too small" in capsys.readouterr().err
    assert not (tmp_path / "c" / "probe" / "journal.jsonl").exists()  # nothing moved


def test_relearn_in_the_bare_scene_is_the_papers_setting(tmp_path):
    """scenes/bare.yaml: the flange as the tool point, nothing around: no probe, no second
    readings, no validation (no task to certify), 27 + 27 knots + home and back, and the
    trig basis of degree 1 exact for a geometric drift."""
    out = tmp_path / "bare"
    assert main(["relearn", "--scene", "bare", "--deformation",
                 "puma560_drift_geometric_flange", "--degree", "1", "--knots", "3",
                 "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    plan = json.loads((out / "plan.json").read_text())
    assert summary["probe_movements"] == 0 and not (out / "probe").exists()
    assert plan["meta"]["movements"] == {"nu": 27, "nu_again": 0, "theta": 27, "theta_again": 0,
                                         "validation": 0, "via_points": 0, "home": 2,
                                         "from_probe": 0}
    assert summary["movements"] == sum(plan["meta"]["movements"].values()) == 56
    assert summary["simulated_check"]["unreachable"] == 0
    assert summary["simulated_check"]["pos_mean_mm"] < 1e-5  # exact up to the solver's tol
    # what it was made with, to make it again
    import platform

    assert summary["libraries"]["numpy"] == np.__version__
    assert summary["libraries"]["python"] == platform.python_version()
    # poses where the five paper elements hold a false minimum of the wrist search (near
    # q5 = 0 only q4 + q6 is seen; one search stops at the q4 limit): all nine decide
    from safelearn.model_io import load_model
    from safelearn.safety.scene import load_scene
    from safelearn.sim.arm import SimulatedArm

    model = load_model(out)
    robot = load_scene("bare").mission_robot(load_robot("puma560"))
    arm = SimulatedArm(robot, load_deformation(ROOT / "drifts" /
                                               "puma560_drift_geometric_flange.yaml"))
    q = np.radians([[-128.24, -146.69, 73.42, 153.38, 11.13, -57.57],
                    [-113.75, -194.16, 46.92, -34.85, -0.54, -92.37],
                    [-106.21, -109.11, -31.48, 153.16, 5.98, -42.9]])
    T = arm.true_pose(q)
    xstar = T[:, :3, 3] - T[:, :3, :3] @ model.v
    for sol in (model.solve(T), model._search(T, xstar)):  # the closed-form start, the search
        assert sol.ok.all()
        assert np.linalg.norm(arm.true_pose(sol.q)[:, :3, 3] - T[:, :3, 3], axis=1).max() < 1e-6
    # (these were false minima of the five elements for the model learned with python-fcl's
    # distances, whose nu-grid sat at another theta0; this model's five-element search
    # solves them, and 4,000 poses near q5 = 0 and the q4 limits: the nine stay the rule)
    # the gripper's drift file in the bare scene: its tool point is not the flange
    assert main(["relearn", "--scene", "bare", "--deformation", "puma560_drift_geometric",
                 "--degree", "1", "--knots", "3", "--out", str(tmp_path / "gripper")]) == 3


def test_bench_paper_quick(tmp_path):
    assert main(["bench", "paper", "--quick", "--out", str(tmp_path)]) == 0
    tables = json.loads((tmp_path / "paper_tables.json").read_text())
    for method in ("standard", "decomposed"):
        for row in tables[method]:
            assert set(row) >= {"movements", "pos_mean_mm", "pos_std_mm", "ori_mean_rad",
                                "ori_std_rad"}
    assert [r["movements"] for r in tables["decomposed"]] == [54, 128]
    md = (tmp_path / "paper_tables.md").read_text()
    assert f"{tables['decomposed'][0]['pos_mean_mm']:.3g} (57.7)" in md
    assert (tmp_path / "precision_vs_movements.png").stat().st_size > 10_000


def test_fk_and_ik_round_trip_via_files(run_dir, tmp_path):
    robot = load_robot("puma560")
    q = np.random.default_rng(5).uniform(robot.ws_lower, robot.ws_upper, (20, 6))
    write_joints(tmp_path / "q.csv", q)
    assert main(["fk", "--robot", "puma560", "--deformation",
                 str(ROOT / "drifts" / "puma560_drift_transmission.yaml"), "--joints",
                 str(tmp_path / "q.csv"), "--out", str(tmp_path / "p.csv")]) == 0
    assert main(["ik", str(run_dir), "--poses", str(tmp_path / "p.csv"),
                 "--out", str(tmp_path / "s.csv")]) == 0
    assert read_joints(tmp_path / "q.csv").shape == (20, 6)


def test_the_tool_trap_is_refused(run_dir, tmp_path, capsys):
    """Poses of the bare flange (fk without --scene) fed to a model learned with the
    120 mm gripper of the open scene are refused with one line, not solved 120 mm off;
    the gripper's poses (fk --scene open) are solved, and the tool is said both times."""
    robot = load_robot("puma560")
    q = np.random.default_rng(7).uniform(robot.ws_lower, robot.ws_upper, (10, 6))
    write_joints(tmp_path / "q.csv", q)
    assert main(["fk", "--robot", "puma560", "--joints", str(tmp_path / "q.csv"),
                 "--out", str(tmp_path / "flange.csv")]) == 0
    assert "(0, 0, 0) mm: the flange" in capsys.readouterr().out
    assert (tmp_path / "flange.csv").read_text().startswith("# tool_mm: 0,0,0\n")
    code = main(["ik", str(run_dir), "--poses", str(tmp_path / "flange.csv"),
                 "--out", str(tmp_path / "s.csv")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "flange.csv: line 1: poses of the tool point " \
        "(0, 0, 0) mm: the flange, but the model" in err[0] and "(0, 0, 120) mm" in err[0]
    assert not (tmp_path / "s.csv").exists()
    assert main(["fk", "--robot", "puma560", "--scene", "open", "--joints",
                 str(tmp_path / "q.csv"), "--out", str(tmp_path / "grip.csv")]) == 0
    assert "(0, 0, 120) mm from the flange (scene open)" in capsys.readouterr().out
    assert main(["ik", str(run_dir), "--poses", str(tmp_path / "grip.csv"), "--scene", "open",
                 "--out", str(tmp_path / "s.csv")]) == 0
    assert "as the pose file says" in capsys.readouterr().out
    code = main(["ik", str(run_dir), "--poses", str(tmp_path / "grip.csv"), "--scene", "bare",
                 "--out", str(tmp_path / "s2.csv")])
    assert code == 2 and "scene bare holds its tool at (0, 0, 0) mm" in capsys.readouterr().err
    # a pose file that says nothing is taken to be of the model's tool, and says so
    lines = (tmp_path / "grip.csv").read_text().splitlines()[1:]
    (tmp_path / "plain.csv").write_text("\n".join(lines) + "\n")
    assert main(["ik", str(run_dir), "--poses", str(tmp_path / "plain.csv"),
                 "--out", str(tmp_path / "s3.csv")]) == 0
    assert "does not say which" in capsys.readouterr().out
    (tmp_path / "bad.csv").write_text("# tool_mm: 1,2\n" + "\n".join(lines) + "\n")
    assert main(["ik", str(run_dir), "--poses", str(tmp_path / "bad.csv"),
                 "--out", str(tmp_path / "s4.csv")]) == 2
    assert "bad.csv: line 1: expected '# tool_mm: x,y,z'" in capsys.readouterr().err
