"""The MuJoCo model of a robot (with its drift), its tool and card and a scene
(safelearn/sim/physics.py): generated from the same files, it places every frame where the
project's forward kinematics does and measures the distances the collision model does."""

import json

import numpy as np
import pytest

from safelearn.deformation import load_deformation
from safelearn.resources import data_path
from safelearn.robot import load_robot
from safelearn.safety.collision import CollisionModel
from safelearn.safety.scene import load_scene
from safelearn.sim.audit import real_scene
from safelearn.sim.physics import PhysicsWorld, scene_xml

pytest.importorskip("mujoco")
DRIFT = load_deformation(data_path("drifts", "puma560_drift_transmission.yaml"))


@pytest.fixture(scope="module")
def station():
    scene = load_scene("station_rack")
    return scene.mission_robot(load_robot("puma560")), scene


@pytest.mark.parametrize("drift", [None, DRIFT], ids=["nominal", "drifted"])
def test_the_physics_model_places_the_frames_as_the_kinematics(station, drift):
    """At 30 random commanded joints: every DH frame and the tool pose of the MuJoCo model
    equal the drifted robot's forward kinematics (offsets, gear error, DH deltas, tool) to
    1e-9 (m and rotation elements), in the robot's base frame."""
    robot, scene = station
    world = PhysicsWorld(robot, scene, drift)
    real = robot if drift is None else drift.apply(robot)
    rng = np.random.default_rng(31)
    for q in rng.uniform(robot.lower, robot.upper, (30, 6)):
        world.place(q)
        qr = q if drift is None else drift.real_joints(q[None])[0]
        np.testing.assert_allclose(world.frames(), real.frames(qr[None])[0], atol=1e-9)
        np.testing.assert_allclose(world.tool_pose(), real.fk(qr[None])[0], atol=1e-9)


def test_the_physics_model_measures_the_collision_models_distances(station):
    """Every pair of a body (links, gripper, card) and an obstacle within 0.2 m, at random
    joints of the drifted arm: MuJoCo's distance equals coal's (the collision model of the
    real arm, no margin) to 1e-6 m where they are apart; where coal says they touch,
    MuJoCo says they overlap (its negative distance is the penetration)."""
    robot, scene = station
    world = PhysicsWorld(robot, scene, DRIFT)
    model = CollisionModel(DRIFT.apply(robot), real_scene(scene, DRIFT), self_collision=False)
    engine = model._coal
    rng = np.random.default_rng(32)
    checked = touching = 0
    for q in rng.uniform(robot.lower * 0.7, robot.upper * 0.7, (12, 6)):
        world.place(q)
        engine.place(DRIFT.real_joints(q[None])[0])
        for c, (i, k, _) in enumerate(model.obstacle_pairs):
            got = engine.distance(c)
            if got > 0.2:
                continue
            mj = world.distance(model.bodies[i].name, model.obstacles[k].name)
            if got > 0:
                assert mj == pytest.approx(got, abs=1e-6), (model.bodies[i].name, c)
                checked += 1
            else:
                assert mj <= 1e-9
                touching += 1
    assert checked > 20 and touching > 0


def test_the_physics_model_is_generated_from_the_files(station):
    """Every collision shape of the robot file and of the tool, and every primitive
    obstacle, is a geom of the model under its collision-model name; a mesh obstacle is
    left out (MuJoCo would collide its convex hull) and said so in the module."""
    import mujoco

    robot, scene = station
    world = PhysicsWorld(robot, scene)
    names = {mujoco.mj_id2name(world.model, mujoco.mjtObj.mjOBJ_GEOM, g)
             for g in range(world.model.ngeom)}
    want = {sh.name for sh in robot.shapes} | {f"tool_{t.name}" for t in scene.tool_shapes} \
        | {o.name for o in scene.obstacles if o.mesh is None}
    assert names == want
    cad = load_scene("station_rack_cad")
    meshes = {o.name for o in cad.obstacles if o.mesh is not None}
    assert meshes and not any(f'name="{n}"' in scene_xml(robot, cad) for n in meshes)


def test_a_card_on_the_true_path_seats_and_the_nominal_ik_jams(station):
    """Played with physics on the drifted arm: the insertion along joints that put the tool
    exactly on the task's poses seats the card with no force on the guides and touches
    nothing else; the nominal IK's joints (millimetres off on this arm) push the card into
    a guide and jam it short of its depth; its extraction drags along the guides."""
    from safelearn.learners.nominal import nominal_ik
    from safelearn.sim.card_physics import JAM_FORCE_N, exact_joints, play_task
    from safelearn.tasks import card_tasks

    robot, scene = station
    world = PhysicsWorld(robot, scene, DRIFT)
    insert, extract = card_tasks(scene)[4:6]
    nominal = nominal_ik(robot)
    for task in (insert, extract):
        q_nominal = nominal.solve(task.poses, q0=robot.home).q
        q_true = exact_joints(DRIFT, robot, task.poses, q_nominal)
        np.testing.assert_allclose(DRIFT.fk(robot, q_true), task.poses, atol=1e-10)
        good = play_task(world, task, q_true)
        assert good.peak_guide_force_n == 0 and good.other_contact_steps == 0
        assert abs(good.depth_mm - good.depth_goal_mm) < 0.05 and not good.jammed
        bad = play_task(world, task, q_nominal)
        assert bad.peak_guide_force_n > JAM_FORCE_N
        if task.kind == "insert":
            assert good.seated and bad.jammed and not bad.seated
            assert bad.depth_mm < bad.depth_goal_mm - 1.0


def test_simulate_plays_the_certified_tasks_with_physics(station_run, tmp_path, capsys):
    """simulate --physics: every certified task played in MuJoCo after the kinematic run,
    in SIM.json (read back as written) and in the text."""
    from safelearn.cli import main
    from safelearn.tasks import SimulationResult

    out = tmp_path / "sim.json"
    geometric = data_path("drifts", "puma560_drift_geometric.yaml")
    assert main(["simulate", str(station_run), "--scene", "station_rack", "--deformation",
                 str(geometric), "--task", "insert_slot2", "extract_slot2", "--physics",
                 "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "physics: 1/1 cards seated, 0 jammed, peak guide force 0 N" in text
    sim = SimulationResult.load(out)
    assert [p.task for p in sim.physics] == ["insert_slot2", "extract_slot2"]
    assert sim.physics[0].seated and sim.physics[0].series
    assert sim.to_json() == json.loads(out.read_text())
    # the report of a run with it: the section, its table and the force-depth figure
    import shutil

    run = tmp_path / "run"
    shutil.copytree(station_run, run)
    shutil.copy(out, run / "sim.json")
    assert main(["report", str(run), "--out", str(tmp_path / "report")]) == 0
    md = (tmp_path / "report" / "report.md").read_text()
    assert "## Card tasks with physics (MuJoCo" in md and "| insert_slot2 | 8" in md
    assert (tmp_path / "report" / "physics.png").stat().st_size > 10_000


def test_bench_physics_quick(tmp_path):
    """bench physics --quick: the demo's certified tasks seat with no force on the guides,
    the sweep covers its grid, every offset inside the certified bound seats; JSON, Markdown
    and the figure are written."""
    from safelearn.cli import main

    assert main(["bench", "physics", "--quick", "--out", str(tmp_path)]) == 0
    r = json.loads((tmp_path / "physics.json").read_text())
    assert r["certified"] == 16 and r["learned_seated"] == 8 and r["learned_jammed"] == 0
    assert r["learned_peak_guide_n"] == 0 and r["learned_other_contacts"] == 0
    (s,) = r["sweeps"]
    assert len(s["grid"]) == 15 and s["inside_bound"] >= 9  # its corners, sides, middle
    assert s["inside_bound_seated"] == s["inside_bound"]
    assert (tmp_path / "physics.png").stat().st_size > 10_000
    md = (tmp_path / "physics.md").read_text()
    assert "Reproduce with `safelearn bench physics --quick" in md


def test_a_certify_study_trial_with_physics(station_run, tmp_path):
    """bench certify --physics: a finished trial's certified tasks are played in MuJoCo too
    and its row says how many inserts seated, jammed, and the peak guide force."""
    from safelearn.bench.certify import study_stem, trial
    from safelearn.bench.certify_trials import TrialSpec

    geometric = load_deformation(data_path("drifts", "puma560_drift_geometric.yaml"))
    spec = TrialSpec(0, "inside_prior", 0, geometric)
    row = trial(spec, station_run.parent / "plan.json", load_robot("puma560"),
                load_scene("station_rack"), 0.0, tmp_path, 0, physics=True)
    assert row.certified == 16 and row.false_certificates == 0
    assert row.physics_inserts == 8 and row.physics_seated == 8 and row.physics_jammed == 0
    assert row.physics_peak_guide_n == 0 and row.physics_other_contacts == 0
    assert study_stem(False, 0.0, 0.0, True, physics=True) == "certify_soundness_physics_quick"
