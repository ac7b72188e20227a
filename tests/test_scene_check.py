"""check-scene: can a robot do a scene's work, and what to move if not; every robot has a
station where it can."""

import re

import numpy as np
import pytest
import yaml
from conftest import ROOT

from safelearn.app import DEMO_SCENES
from safelearn.cli import main
from safelearn.robot import MM, load_robot
from safelearn.safety.scene import load_scene
from safelearn.scene_check import check_scene, rack_shifted


@pytest.mark.parametrize("robot", sorted(DEMO_SCENES))
def test_every_shipped_robot_has_a_station_where_it_can_work(robot, capsys):
    assert main(["check-scene", DEMO_SCENES[robot], "--robot", robot]) == 0
    out = capsys.readouterr().out
    assert "home ok" in out and "card tasks: 16/16 reachable" in out


def test_a_robot_in_a_station_not_its_own_is_refused_before_anything_moves(tmp_path, capsys):
    """station_arm in the PUMA's module: out of reach; plan refuses in one line and names
    check-scene, which lists every task and says what to move."""
    assert main(["plan", "--robot", "station_arm", "--scene", "station_rack", "--out",
                 str(tmp_path / "p.json")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "station_arm in scene station_rack" in err[0]
    assert "safelearn check-scene station_rack --robot station_arm" in err[0]
    assert not (tmp_path / "p.json").exists()


def test_what_to_move_is_a_shift_that_works(tmp_path):
    """The rack of station_arm_rack raised by 300 mm: tasks fail, and the shift the check
    proposes makes every task pass again."""
    spec = yaml.safe_load((ROOT / "scenes" / "station_arm_rack.yaml").read_text())
    spec["rack"]["front_mm"][2] += 300
    path = tmp_path / "high.yaml"
    path.write_text(yaml.safe_dump(spec))
    robot, scene = load_robot("station_arm"), load_scene(path)
    c = check_scene(robot, scene)
    assert not c.ok and c.home_ok and any(not t.ok for t in c.tasks)
    assert c.suggestion.startswith("move the rack ")
    mm, axis = c.suggestion.split()[3], c.suggestion.split()[6]
    shift = np.zeros(3)
    shift["xyz".index(axis)] = float(mm) * MM
    assert check_scene(robot, rack_shifted(scene, shift), suggest=False).ok


def test_demo_of_a_robot_without_a_station_needs_a_scene(tmp_path, capsys):
    spec = yaml.safe_load((ROOT / "robots" / "puma560.yaml").read_text())
    spec["name"] = "my_arm"
    path = tmp_path / "my_arm.yaml"
    path.write_text(yaml.safe_dump(spec))
    assert main(["demo", "--robot", str(path), "--out", str(tmp_path / "d")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no shipped station for robot 'my_arm'" in err[0]


@pytest.mark.slow
def test_the_station_arm_mission(tmp_path):
    """demo --robot station_arm: planned, relearned, every task certified and succeeded."""
    from safelearn import app

    r = app.demo(tmp_path / "sa", robot="station_arm")
    assert r.certification.summary.learned_certified == 16
    assert r.simulation.summary.succeeded == 16
    page = (tmp_path / "sa" / "report" / "report.html").read_text()
    assert "station_arm_rack: drag to turn" in page  # its own scene and knots in its report
    assert re.search(r"arm at \d+ of its \d+ learning knots", page)


def test_a_move_into_a_wall_is_never_advised_and_the_quick_reach_test_agrees():
    """The rack of station_rack stands 20 mm in front of the wall behind it: moved 50 mm
    back it would be in the wall (refused), moved 50 mm sideways it stays clear; the closed
    form's quick reach test says what the nominal IK says, shift by shift."""
    from safelearn.learners import nominal_ik
    from safelearn.scene_check import _placed, _reachable
    from safelearn.tasks import card_tasks

    robot = load_robot("puma560")
    scene = load_scene("station_rack")
    mrobot = scene.mission_robot(robot)
    assert _placed(scene, scene)
    assert not _placed(scene, rack_shifted(scene, np.array([0.0, 0.05, 0.0])))
    assert _placed(scene, rack_shifted(scene, np.array([0.05, 0.0, 0.0])))
    assert not _placed(scene, rack_shifted(scene, np.array([0.0, 0.01, 0.0])))  # deeper in
    assert _placed(scene, rack_shifted(scene, np.array([0.0, -0.01, 0.0])))  # away from it
    assert not _placed(scene, rack_shifted(scene, np.array([0.0, 0.4, 0.0])))  # out through
    ik = nominal_ik(mrobot)
    for dz in (0.0, 0.4, 0.75):
        moved = rack_shifted(scene, np.array([0.0, 0.0, dz]))
        T = np.concatenate([t.poses for t in card_tasks(moved)])
        sol = ik.solve(T)
        full = bool(sol.ok.all()) and bool(mrobot.within_limits(sol.q).all())
        assert _reachable(mrobot, moved, ik) == full, dz


def test_check_scene_for_scripts(tmp_path, capsys):
    """--json: stdout is the result's JSON alone (the obstacles' listing goes to stderr);
    --out also writes it to a file; --quiet: the summary line."""
    import json

    out = tmp_path / "check.json"
    assert main(["check-scene", "station_rack", "--json", "--out", str(out)]) == 0
    cap = capsys.readouterr()
    doc = json.loads(cap.out)
    assert doc == json.loads(out.read_text())
    assert doc["home_ok"] and len(doc["tasks"]) == 16 and all(t["ok"] for t in doc["tasks"])
    assert "obstacles of station_rack" in cap.err
    assert main(["check-scene", "station_rack", "--quiet"]) == 0
    assert capsys.readouterr().out.strip() == ("card tasks: 16/16 reachable inside the "
                                               "workspace box, away from singularities and "
                                               "collision-free")
