"""Malformed robot, deformation and CSV files are refused with a message naming file and field."""

import argparse
import subprocess
import sys

import numpy as np
import pytest
import yaml
from conftest import ROOT
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from safelearn.cli import main
from safelearn.csvio import read_joints, read_poses, write_joints
from safelearn.deformation import load_deformation
from safelearn.errors import InputError, SafelearnError
from safelearn.robot import load_robot

PUMA = yaml.safe_load((ROOT / "robots" / "puma560.yaml").read_text())
DRIFT = yaml.safe_load((ROOT / "drifts" / "puma560_drift_transmission.yaml").read_text())


def write(tmp_path, name, data):
    path = tmp_path / name
    if isinstance(data, bytes):
        path.write_bytes(data)
    elif isinstance(data, str):
        path.write_text(data)
    else:
        path.write_text(yaml.safe_dump(data))
    return path


def mutate(spec, keys, value):
    spec = yaml.safe_load(yaml.safe_dump(spec))
    node = spec
    for k in keys[:-1]:
        node = node[k]
    if value is KeyError:
        del node[keys[-1]]
    else:
        node[keys[-1]] = value
    return spec


ROBOT_CASES = [
    (["dh", "a_mm"], KeyError, r"dh.a_mm: missing"),
    (["dh", "a_mm"], [0, 1, 2], r"dh.a_mm: must have 6 entries, got 3"),
    (["dh", "d_mm"], "tall", r"dh.d_mm: must be a list of 6 numbers"),
    (["dh", "alpha_deg"], [0, 0, float("nan"), 0, 0, 0], r"dh.alpha_deg\[2\]: must be finite"),
    (["dh", "a_mm"], [0, float("inf"), 0, 0, 0, 0], r"dh.a_mm\[1\]: must be finite"),
    (["dh", "a_mm"], [0, True, 0, 0, 0, 0], r"dh.a_mm\[1\]: must be a number"),
    (["dh", "a_mm"], [0, 1e9, 0, 0, 0, 0], r"dh.a_mm\[1\]: must be <="),
    (["limits_deg", "lower"], [0, 0, 0, 0, 0, 0, 0], r"limits_deg.lower: must have 6"),
    (["limits_deg", "upper"], [-170, 45, 225, 170, 100, 266], r"limits_deg.lower: lower >= upper"),
    (["workspace_deg", "upper"], [-10, -100, 80, 170, 100, 300], r"workspace_deg: .*inside"),
    (["name"], KeyError, r"name: missing"),
    (["convention"], "modified_dh", r"convention: only 'standard_dh'"),
    (["collision", 0, "shape"], "torus", r"collision\[0\].shape: unknown shape"),
    (["collision", 1, "radius_mm"], -3, r"collision\[1\].radius_mm: must be >="),
    (["dh", "thickness"], 3, r"dh.thickness: unknown key"),
    (["home_deg"], [0, 90, 0, 0, 0, 0], r"home_deg: home pose is outside"),
]


@pytest.mark.parametrize("keys,value,message", ROBOT_CASES)
def test_bad_robot_file(tmp_path, keys, value, message):
    path = write(tmp_path, "robot.yaml", mutate(PUMA, keys, value))
    with pytest.raises(InputError, match=r"robot.yaml: " + message):
        load_robot(path)


DRIFT_CASES = [
    (["joint_offsets_deg"], [0, 0], r"joint_offsets_deg: must have 6 entries"),
    (["transmission", "amplitude_deg"], [0, 0, 0, 0, 0, -1],
     r"transmission.amplitude_deg\[5\]: must be >= 0"),
    (["dh_delta", "a_mm"], [0, 0, 0, 0.5, 0, 0], r"dh_delta.a_mm\[3\]: .*crossing"),
    (["dh_delta", "alpha_deg"], [0, 0, "x", 0, 0, 0], r"dh_delta.alpha_deg\[2\]: must be a number"),
    (["tool_mm"], [0, 0, float("nan")], r"tool_mm\[2\]: must be finite"),
    (["tool_mm"], [0, 0], r"tool_mm: must have 3 entries"),
    (["transmission"], [1, 2], r"transmission: must be a mapping"),
    (["joint_offset_deg"], [0] * 6, r"joint_offset_deg: unknown key"),
]


@pytest.mark.parametrize("keys,value,message", DRIFT_CASES)
def test_bad_deformation_file(tmp_path, keys, value, message):
    path = write(tmp_path, "drift.yaml", mutate(DRIFT, keys, value))
    with pytest.raises(InputError, match=r"drift.yaml: " + message):
        load_deformation(path)


@pytest.mark.parametrize("content,message", [
    (b"", "file is empty"), (b"\xff\xfe\x00garbage", "not UTF-8"),
    (b"dh: [1, 2\n", "invalid YAML"), (b"- 1\n- 2\n", "top level must be a mapping"),
])
def test_unreadable_yaml(tmp_path, content, message):
    path = write(tmp_path, "x.yaml", content)
    for loader in (load_robot, load_deformation):
        with pytest.raises(InputError, match=message):
            loader(path)


def test_missing_file_and_unknown_robot_name(tmp_path):
    with pytest.raises(InputError, match="file not found"):
        load_deformation(tmp_path / "none.yaml")
    with pytest.raises(InputError, match=r"known robots: \['puma560', 'station_arm'\]"):
        load_robot("kuka")


JOINT_HEADER = "q1_rad,q2_rad,q3_rad,q4_rad,q5_rad,q6_rad\n"
POSE_HEADER = "x_m,y_m,z_m,qw,qx,qy,qz\n"


@pytest.mark.parametrize("content,message", [
    (JOINT_HEADER, "no data rows"),
    ("a,b,c,d,e,f\n1,2,3,4,5,6\n", "header: expected q1_rad"),
    (JOINT_HEADER + "1,2,3,4,5\n", "line 2: expected 6 values, got 5"),
    (JOINT_HEADER + "1,2,3,4,5,nan\n", "line 2, q6_rad: must be finite"),
    (JOINT_HEADER + "0,0,0,0,0,0\n1,2,x,4,5,6\n", "line 3, q3_rad: not a number"),
    ("", "file is empty"),
])
def test_bad_joint_csv(tmp_path, content, message):
    path = write(tmp_path, "q.csv", content)
    with pytest.raises(InputError, match=message):
        read_joints(path)


@pytest.mark.parametrize("content,message", [
    (POSE_HEADER + "0.1,0.2,0.3,0,0,0,0\n", r"quaternion norm is 0"),
    (POSE_HEADER + "0.1,0.2,0.3,2,0,0,0\n", r"quaternion norm is 2"),
    (POSE_HEADER + "0.1,0.2,inf,1,0,0,0\n", r"z_m: must be finite"),
])
def test_bad_pose_csv(tmp_path, content, message):
    path = write(tmp_path, "p.csv", content)
    with pytest.raises(InputError, match=message):
        read_poses(path)


def test_pose_csv_round_trip_full_precision(tmp_path, puma, rng):
    from safelearn.csvio import write_poses

    T = puma.fk(rng.uniform(puma.lower, puma.upper, (50, 6)))
    back = read_poses(write_poses(tmp_path / "p.csv", T))
    assert np.abs(back - T).max() < 1e-15


# ----- property-based: random mutations of valid files are refused cleanly, never crash
def _paths(spec, prefix=()):
    if isinstance(spec, dict):
        for k, v in spec.items():
            yield prefix + (k,)
            yield from _paths(v, prefix + (k,))
    elif isinstance(spec, list):
        for i, v in enumerate(spec):
            yield prefix + (i,)
            yield from _paths(v, prefix + (i,))


BAD_VALUES = st.sampled_from([None, "abc", float("nan"), float("inf"), -1e12, 1e12, [], [1.0],
                              {"k": 1}, True, KeyError])


@pytest.mark.parametrize("spec,loader", [(PUMA, load_robot), (DRIFT, load_deformation)],
                         ids=["robot", "deformation"])
@settings(max_examples=150, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_mutated_files_raise_safelearn_error_or_load(tmp_path, spec, loader, data):
    paths = list(_paths(spec))
    keys = data.draw(st.sampled_from(paths))
    value = data.draw(BAD_VALUES)
    path = write(tmp_path, "m.yaml", mutate(spec, list(keys), value))
    try:
        loader(path)
    except SafelearnError as exc:
        assert "m.yaml" in str(exc)


# ----- the CLI: one line, exit 2, no traceback
def test_cli_bad_input_one_line_exit_2(tmp_path, capsys):
    write(tmp_path, "q.csv", JOINT_HEADER + "1,2,3\n")
    code = main(["fk", "--robot", "puma560", "--joints", str(tmp_path / "q.csv"),
                 "--out", str(tmp_path / "p.csv")])
    err = capsys.readouterr().err
    assert code == 2
    assert err.count("\n") == 1 and "q.csv: line 2: expected 6 values" in err
    assert not (tmp_path / "p.csv").exists()


def test_console_script_exit_codes(tmp_path):
    write_joints(tmp_path / "q.csv", np.zeros((3, 6)))
    exe = [sys.executable, "-m", "safelearn.cli"]
    ok = subprocess.run(exe + ["fk", "--robot", "station_arm", "--joints", str(tmp_path / "q.csv"),
                               "--out", str(tmp_path / "p.csv")], capture_output=True, text=True)
    assert ok.returncode == 0, ok.stderr
    bad = subprocess.run(exe + ["fk", "--robot", "puma560", "--joints", str(tmp_path / "none.csv"),
                                "--out", str(tmp_path / "p.csv")], capture_output=True, text=True)
    assert bad.returncode == 2
    assert bad.stderr.strip().count("\n") == 0 and "none.csv: file not found" in bad.stderr
    assert "Traceback" not in bad.stderr
    usage = subprocess.run(exe + ["fk", "--robot"], capture_output=True, text=True)
    assert usage.returncode == 2 and usage.stderr.strip().count("\n") == 0


def test_help_explains_units_and_formats():
    for argv in (["--help"], ["fk", "--help"]):
        proc = subprocess.run([sys.executable, "-m", "safelearn.cli", *argv], capture_output=True,
                              text=True)
        assert proc.returncode == 0
        assert "x_m,y_m,z_m,qw,qx,qy,qz" in proc.stdout and "q1_rad" in proc.stdout
        from safelearn.resources import data_dir

        for drift in data_dir("drifts").glob("*.yaml"):  # every shipped drift is named
            assert drift.stem in proc.stdout


def test_every_command_describes_itself_and_the_version_is_shown(capsys):
    """Each subcommand's --help has a description beside its one-line summary; --version
    and ``python -m safelearn`` work; certify's and simulate's task flag is one name."""
    from safelearn import __version__
    from safelearn.cli import build_parser

    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    bare = [name for name, p in sub.choices.items() if not p.description]
    assert bare == []
    assert main(["--version"]) == 0
    assert capsys.readouterr().out.strip() == f"safelearn {__version__}"
    proc = subprocess.run([sys.executable, "-m", "safelearn", "--version"], capture_output=True,
                          text=True)
    assert proc.returncode == 0 and proc.stdout.strip() == f"safelearn {__version__}"
    for name in ("certify", "simulate"):
        flags = {s for a in sub.choices[name]._actions for s in a.option_strings}
        assert "--tasks" in flags, name


def test_the_api_takes_a_scene_by_name_as_load_scene_does(tmp_path):
    """``sl.certify(run, "station_rack")`` as ``sl.load_scene("station_rack")``: a name or a
    path is loaded (here refused for a folder that is no run, not for the scene's type)."""
    import safelearn as sl
    from safelearn.errors import SafelearnError

    with pytest.raises(SafelearnError) as err:
        sl.certify(tmp_path / "no_run", "station_rack")
    assert "no attribute" not in str(err.value)
    assert sl.check_scene and sl.certify_workspace and sl.Progress and sl.Figures
