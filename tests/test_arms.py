"""Arms behind one interface (safelearn/arm.py): found by name in the entry-point group
``safelearn.arms``; the MuJoCo arm (sim/physics_arm.py) and one from another package run a
campaign through the Arm protocol alone."""

import json
import textwrap

import numpy as np
from conftest import ROOT

from safelearn.arm import arm_class, arm_names
from safelearn.cli import main

GEOMETRIC = ROOT / "drifts" / "puma560_drift_geometric.yaml"


def _relearn(plan, out, *extra):
    return main(["relearn", "--plan", str(plan), "--degree", "1", "--knots", "4",
                 "--deformation", str(GEOMETRIC), "--out", str(out), "--quiet", *extra])


def test_the_shipped_arms_are_found_by_name():
    from safelearn.sim.arm import SimulatedArm
    from safelearn.sim.physics_arm import PhysicsArm

    assert {"kinematic", "mujoco"} <= set(arm_names())
    assert arm_class("kinematic") is SimulatedArm and arm_class("mujoco") is PhysicsArm


def test_an_unknown_arm_is_refused_before_anything_moves(station_run, tmp_path, capsys):
    assert _relearn(station_run.parent / "plan.json", tmp_path / "run", "--arm", "nope") == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no arm named 'nope'" in err[0] and "kinematic" in err[0]
    assert not (tmp_path / "run" / "journal.jsonl").exists()


def test_the_mujoco_arm_reads_what_the_kinematics_predicts(station_run):
    """After its servos settle, the MuJoCo arm's reading of each of a plan's first commands
    equals the kinematic simulated arm's to 1e-8 m."""
    from safelearn.deformation import load_deformation
    from safelearn.robot import load_robot
    from safelearn.safety.scene import load_scene
    from safelearn.safety.traversal import load_plan
    from safelearn.sim.arm import SimulatedArm
    from safelearn.sim.physics_arm import PhysicsArm

    robot = load_scene("station_rack").mission_robot(load_robot("puma560"))
    drift = load_deformation(GEOMETRIC)
    mj, kin = PhysicsArm(robot, drift), SimulatedArm(robot, drift)
    for q in load_plan(station_run.parent / "plan.json").commands[:25]:
        a, b = mj.move(q), kin.move(q)
        assert np.linalg.norm(a.position - b.position) < 1e-8
        assert np.abs(a.rotation - b.rotation).max() < 1e-8
    assert mj.movements == 25


def test_a_campaign_on_the_mujoco_arm(station_run, tmp_path):
    """relearn --arm mujoco: the whole campaign through the Arm protocol on the engine's
    readings; the model is as good as the readings (servos settled to 1e-9 m); the journal
    says which arm it was."""
    run = tmp_path / "run"
    assert _relearn(station_run.parent / "plan.json", run, "--arm", "mujoco") == 0
    s = json.loads((run / "summary.json").read_text())
    assert s["simulated_check"]["pos_max_mm"] < 1e-4
    header = json.loads((run / "journal.jsonl").read_text().splitlines()[0])
    assert header["run"]["arm"] == "mujoco"
    # the engine's arm moved among the scene's obstacles and touched none of them
    assert s["arm"] == "mujoco" and s["engine_contacts"] == []


def test_the_mujoco_arm_reports_what_it_touches():
    """Sent into an obstacle of the module, the engine's arm reports the contact (movement,
    the two geoms, the force): what the campaign's audit on the engine counts."""
    from safelearn.robot import load_robot
    from safelearn.safety.collision import CollisionModel
    from safelearn.safety.scene import load_scene
    from safelearn.sim.audit import real_scene
    from safelearn.sim.physics_arm import PhysicsArm

    scene = load_scene("station_rack")
    robot = scene.mission_robot(load_robot("puma560"))
    model = CollisionModel(robot, real_scene(scene, None), self_collision=False)
    rng = np.random.default_rng(5)
    q = rng.uniform(robot.lower, robot.upper, (400, 6))
    hit = q[np.argmax(model.clearance(q) <= 0)]
    assert model.clearance(hit[None])[0] <= 0  # inside an obstacle
    arm = PhysicsArm(robot, None, scene=scene, at=robot.home)
    arm.move(hit)
    assert arm.contacts and all(c[0] == 0 and c[3] > 0 for c in arm.contacts)


def test_an_arm_from_another_package_runs_a_campaign(station_run, tmp_path, monkeypatch):
    """A package that declares an arm in the entry-point group (here a distribution written
    into a folder on sys.path) is found by name, and a campaign runs through it."""
    pkg = tmp_path / "site"
    (pkg / "loud_arm").mkdir(parents=True)
    (pkg / "loud_arm" / "__init__.py").write_text(textwrap.dedent('''
        from safelearn.sim.arm import SimulatedArm

        MOVES = []

        class LoudArm(SimulatedArm):
            """A driver of another package: every command it is sent, kept."""

            def move(self, q):
                MOVES.append(q.copy())
                return super().move(q)
    '''))
    info = pkg / "loud_arm-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: loud-arm\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text("[safelearn.arms]\nloud = loud_arm:LoudArm\n")
    monkeypatch.syspath_prepend(str(pkg))
    assert "loud" in arm_names()
    run = tmp_path / "run"
    assert _relearn(station_run.parent / "plan.json", run, "--arm", "loud") == 0
    import loud_arm

    plan = json.loads((station_run.parent / "plan.json").read_text())
    assert len(loud_arm.MOVES) >= len(plan["commands"])
    assert json.loads((run / "journal.jsonl").read_text().splitlines()[0])["run"]["arm"] == \
        "loud"
