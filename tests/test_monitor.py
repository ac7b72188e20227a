"""The envelope monitor and protective stops, attacked with faults: drifts beyond the prior,
an outlier mid-campaign, absurd noise; honest distances of the true arm."""

import json
from dataclasses import replace

import numpy as np
import pytest
import yaml
from conftest import ROOT

from safelearn.arm import Observation
from safelearn.campaign import execute_plan, read_journal
from safelearn.cli import main
from safelearn.deformation import load_deformation
from safelearn.errors import ProtectiveStop
from safelearn.learners import DecomposedConfig
from safelearn.planning import make_plan
from safelearn.robot import load_robot
from safelearn.safety.collision import drift_bound
from safelearn.safety.monitor import Envelope
from safelearn.safety.scene import load_scene
from safelearn.sim.arm import SimulatedArm
from safelearn.sim.audit import real_scene, true_distances


@pytest.fixture(scope="module")
def station():
    scene = load_scene("station_rack")
    return scene, scene.mission_robot(load_robot("puma560"))


@pytest.fixture(scope="module")
def plan_path(tmp_path_factory, station):
    scene, _ = station
    plan, _ = make_plan(load_robot("puma560"), scene, DecomposedConfig(4, 4, "trig", 1), seed=2)
    return plan.save(tmp_path_factory.mktemp("plan") / "plan.json")


def test_envelope_is_the_tool_drift_bound_of_the_prior(station):
    scene, robot = station
    env = Envelope.from_prior(robot, scene.prior)
    p = scene.prior
    tool = drift_bound(robot, p, 6, robot.tool, 0.0, True)
    assert env.position_m == pytest.approx(tool + p.sigmas * np.sqrt(3) * p.measurement)
    assert env.orientation_rad == pytest.approx(
        p.sigmas * np.sqrt(6 * (p.encoder**2 + p.twist**2)) + 6 * p.transmission)
    q = robot.home
    T = robot.fk(q)[0]
    assert env.check(robot, Observation(q, T[:3, 3], T[:3, :3])).inside
    tool_only = replace(env, wrist_m=None)  # (the wrist's own bound: the next test)
    for d, inside in ((0.99, True), (1.01, False)):  # just inside, just outside
        pos = T[:3, 3] + np.array([0.0, 0.0, d * env.position_m])
        assert tool_only.check(robot, Observation(q, pos, T[:3, :3])).inside is inside
    a = 1.01 * env.orientation_rad
    R = T[:3, :3] @ np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    dev = env.check(robot, Observation(q, T[:3, 3], R))
    assert not dev.inside and dev.orientation_rad == pytest.approx(a) and "turned" in dev.reason


def test_the_wrist_is_watched_with_its_own_bound(station):
    """The wrist point, seen in a reading as X - R (t - w), has a bound of its own, below the
    tool point's: a reading shifted between the two keeps the tool point inside and puts
    the wrist outside (a stop naming the wrist); the wrist seen in an exact reading is the
    robot's own; a plan's envelope keeps it through its JSON and its digest."""
    from safelearn.fileio import Fields
    from safelearn.safety.monitor import wrist_in_flange

    scene, robot = station
    env = Envelope.from_prior(robot, scene.prior)
    assert env.wrist_m is not None and env.wrist_m < env.position_m
    q = robot.home
    T = robot.fk(q[None])[0]
    seen = T[:3, 3] - T[:3, :3] @ (robot.tool - wrist_in_flange(robot))
    assert np.allclose(seen, robot.wrist_center(q[None])[0], atol=1e-12)
    shift = 0.5 * (env.wrist_m + env.position_m)
    dev = env.check(robot, Observation(q, T[:3, 3] + [shift, 0, 0], T[:3, :3]))
    assert not dev.inside and "the wrist is" in dev.reason
    assert env.check(robot, Observation(q, T[:3, 3] + [0.9 * env.wrist_m, 0, 0],
                                        T[:3, :3])).inside
    again = Envelope.from_json(Fields(env.to_json(), None))
    assert again == env
    old = Envelope.from_json(Fields({k: v for k, v in env.to_json().items()
                                     if k != "wrist_m"}, None))
    assert old.wrist_m is None and old.check(
        robot, Observation(q, T[:3, 3] + [shift, 0, 0], T[:3, :3])).inside


def test_every_drift_inside_the_prior_passes_the_envelope(station):
    """No false stop: random drifts drawn from the prior keep every reading inside."""
    from safelearn.deformation import sample_deformation

    scene, robot = station
    env = Envelope.from_prior(robot, scene.prior)
    q = np.random.default_rng(1).uniform(robot.ws_lower, robot.ws_upper, (200, 6))
    for i in range(20):
        arm = SimulatedArm(robot, sample_deformation(np.random.default_rng(5000 + i),
                                                     tool=scene.tcp))
        assert all(env.check(robot, o).inside for o in arm.move_many(q))


@pytest.mark.parametrize("offsets", [[0, 5, 5, 0, 0, 0], [0, 3, 3, 0, 0, 0],
                                     [30, 0, 0, 0, 0, 0]])
def test_beyond_prior_drift_stops_before_the_arm_moves(tmp_path, plan_path, capsys, offsets):
    drift = tmp_path / "drift.yaml"
    drift.write_text(yaml.safe_dump({"joint_offsets_deg": offsets,
                                     "dh_delta": {"a_mm": [10, 10, 10, 0, 0, 0]},
                                     "tool_mm": [0, 0, 128]}))
    run = tmp_path / "run"
    code = main(["relearn", "--plan", str(plan_path), "--deformation", str(drift), "--out",
                 str(run)])
    err = capsys.readouterr().err
    assert code == 3 and err.count("\n") == 1 and "protective stop at command 0" in err
    s = json.loads((run / "summary.json").read_text())
    assert s["stopped"]["command"] == 0 and s["movements_this_run"] == 1  # the home reading
    assert s["stopped"]["deviation_mm"] > s["stopped"]["bound_mm"] or \
        s["stopped"]["deviation_rad"] > s["stopped"]["bound_rad"]
    for d in (*s["risk_zones_true_arm"].values(), *s["others_true_arm"].values()):
        assert d["violations"] == 0
    j = read_journal(run / "journal.jsonl")
    assert j.stop is not None and j.last == -1 and not j.records
    code = main(["relearn", "--plan", str(plan_path), "--deformation", str(drift), "--out",
                 str(run), "--resume"])
    assert code == 2 and "was stopped" in capsys.readouterr().err


class OutlierArm(SimulatedArm):
    """A reading off by ``offset`` (m) at command ``fault_at``."""

    fault_at: int = 0
    offset: np.ndarray = np.zeros(3)

    def move(self, q):
        obs = super().move(q)
        if obs.index == self.fault_at:
            return Observation(obs.q, obs.position + self.offset, obs.rotation, obs.index)
        return obs


def test_an_outlier_mid_campaign_is_a_protective_stop(tmp_path, plan_path, station):
    from safelearn.safety.traversal import load_plan

    scene, robot = station
    plan = load_plan(plan_path)
    arm = OutlierArm(robot, load_deformation(ROOT / "drifts" / "puma560_drift_geometric.yaml"))
    arm.fault_at = int(np.flatnonzero(plan.sample_of >= 0)[20])
    arm.offset = np.array([0.0, 1.2 * plan.envelope.position_m, 0.0])
    with pytest.raises(ProtectiveStop) as info:
        execute_plan(arm, plan, tmp_path)
    k = arm.fault_at
    assert info.value.stop.command == k and arm.movements == k + 1  # nothing more was sent
    j = read_journal(tmp_path / "journal.jsonl", plan.digest())
    assert j.last == k - 1 and j.stop.command == k
    assert len(j.records) == int(np.sum(plan.sample_of[:k] >= 0))


def test_absurd_noise_is_a_protective_stop(tmp_path, plan_path, capsys):
    code = main(["relearn", "--plan", str(plan_path), "--noise-mm", "100", "--out",
                 str(tmp_path / "r")])
    assert code == 3 and "protective stop" in capsys.readouterr().err


def test_distances_are_honest(station, plan_path):
    """The rack distance is to the rack only (not the arm to itself), the card sits at the
    real tool point, and the other obstacles and self-collision are reported apart."""
    from safelearn.safety.traversal import load_plan

    scene, robot = station
    plan = load_plan(plan_path)
    d = true_distances(robot, scene, None, plan.commands)
    assert set(d) == {"rack", "other obstacles", "self"}
    assert d["rack"].min_distance_m > d["self"].min_distance_m  # self no longer counts
    drift = load_deformation(ROOT / "drifts" / "puma560_drift_transmission.yaml")
    shift = drift.tool - scene.tcp
    assert np.abs(shift).max() > 1e-3  # this drift moves the tool point
    for a, b in zip(real_scene(scene, drift).tool_shapes, scene.tool_shapes, strict=True):
        assert np.allclose(a.pose[:3, 3], b.pose[:3, 3] + shift)
    assert real_scene(scene, drift).margin == 0.0


def test_a_scene_without_obstacles_plans(tmp_path):
    spec = yaml.safe_load((ROOT / "scenes" / "open.yaml").read_text())
    spec["obstacles"] = []
    path = tmp_path / "empty.yaml"
    path.write_text(yaml.safe_dump(spec))
    assert main(["plan", "--scene", str(path), "--knots", "4", "--degree", "1", "--out",
                 str(tmp_path / "p.json")]) == 0


def _truncate(journal, keep: int) -> None:
    lines = journal.read_text().splitlines(keepends=True)
    journal.write_text("".join(lines[:keep]))


@pytest.fixture(scope="module")
def noisy_run(tmp_path_factory):
    """A finished campaign with measurement noise, and its journal (planned with the
    prior: the resume across the probe is tested below, with a stall)."""
    run = tmp_path_factory.mktemp("noisy") / "run"
    assert main(["relearn", "--scene", "station_rack", "--knots", "4", "--degree", "1",
                 "--deformation", "puma560_drift_geometric", "--noise-mm", "0.02",
                 "--no-probe", "--out", str(run)]) == 0
    return run, (run / "journal.jsonl").read_text()


def test_resume_refuses_another_drift_noise_or_seed(noisy_run, tmp_path, capsys):
    import shutil

    run, full = noisy_run
    copy = tmp_path / "run"
    shutil.copytree(run, copy)
    _truncate(copy / "journal.jsonl", 40)
    base = ["relearn", "--out", str(copy), "--resume"]
    for other in (["--noise-mm", "0.05", "--deformation", "puma560_drift_geometric"],
                  ["--noise-mm", "0.02", "--deformation", "puma560_drift_transmission"],
                  ["--noise-mm", "0.02", "--deformation", "puma560_drift_geometric",
                   "--seed", "1"]):
        capsys.readouterr()
        assert main(base + other) == 2
        assert "header.run: the journal was written with" in capsys.readouterr().err
    assert (copy / "journal.jsonl").read_text().count("\n") == 40  # nothing was sent
    assert main(base + ["--noise-mm", "0.05", "--deformation", "puma560_drift_geometric",
                        "--accept-changes"]) == 0


@pytest.mark.parametrize("arm_at", ["journal", "home"])
def test_resume_brings_the_arm_back_and_continues_the_noise(noisy_run, tmp_path, arm_at):
    """Killed after 60 commands, resumed with the arm where it was left or homed: the
    journal ends as the uninterrupted one (same noise on every reading), the motion back
    onto the plan is certified and journaled, and the real arm kept every margin."""
    import shutil

    run, full = noisy_run
    copy = tmp_path / "run"
    shutil.copytree(run, copy)
    (copy / "summary.json").unlink()
    _truncate(copy / "journal.jsonl", 61)
    assert main(["relearn", "--out", str(copy), "--resume", "--noise-mm", "0.02",
                 "--deformation", "puma560_drift_geometric", "--arm-at", arm_at]) == 0
    lines = (copy / "journal.jsonl").read_text().splitlines(keepends=True)
    back = [ln for ln in lines if '"reentry"' in ln]
    assert "".join(ln for ln in lines if '"reentry"' not in ln) == full
    assert bool(back) == (arm_at == "home")
    s = json.loads((copy / "summary.json").read_text())
    for d in (*s["risk_zones_true_arm"].values(), *s["others_true_arm"].values()):
        assert d["violations"] == 0
    j = read_journal(copy / "journal.jsonl")
    pieces = j.executed(np.zeros((j.last + 1, 6)))
    assert len(pieces) == (2 if arm_at == "home" else 1)  # the homing was not our motion


class BrokenArm(SimulatedArm):
    """Readings broken at movement ``fault_at``: ``kind`` rotation (a reflection), joints
    (other joints than commanded), turn (the tool turned beyond the envelope)."""

    fault_at: int = 0
    kind: str = "rotation"

    def move(self, q):
        obs = super().move(q)
        if obs.index != self.fault_at:
            return obs
        if self.kind == "rotation":
            return Observation(obs.q, obs.position, -obs.rotation, obs.index)
        if self.kind == "joints":
            return Observation(obs.q + 0.01, obs.position, obs.rotation, obs.index)
        a = 0.2  # rad, beyond the 0.09 rad envelope; the tool point stays in place
        R = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
        return Observation(obs.q, obs.position, obs.rotation @ R, obs.index)


@pytest.mark.parametrize("kind", ["rotation", "joints", "turn"])
def test_broken_readings_at_a_via_point_stop_the_arm(tmp_path, plan_path, station, kind):
    from safelearn.safety.traversal import load_plan

    scene, robot = station
    plan = load_plan(plan_path)
    arm = BrokenArm(robot)
    arm.kind = kind
    arm.fault_at = int(np.flatnonzero(plan.sample_of < 0)[3])  # a via point, not a knot
    with pytest.raises(ProtectiveStop) as info:
        execute_plan(arm, plan, tmp_path)
    assert info.value.stop.command == arm.fault_at and arm.movements == arm.fault_at + 1
    assert (tmp_path / "STOPPED").exists()
    assert read_journal(tmp_path / "journal.jsonl").stop.command == arm.fault_at


def test_a_stop_whose_line_was_torn_is_still_a_stop(tmp_path, plan_path, station):
    """The process dies while writing the stop line: the resume refuses all the same."""
    from safelearn.errors import SafelearnError
    from safelearn.safety.traversal import load_plan

    scene, robot = station
    plan = load_plan(plan_path)
    arm = BrokenArm(robot)
    arm.fault_at = 12
    with pytest.raises(ProtectiveStop):
        execute_plan(arm, plan, tmp_path)
    journal = tmp_path / "journal.jsonl"
    journal.write_bytes(journal.read_bytes()[:-30])  # the stop line torn
    with pytest.raises(SafelearnError, match="stopped"):
        read_journal(journal)
    (tmp_path / "STOPPED").unlink()  # even without the marker
    with pytest.raises(SafelearnError, match="stopped"):
        execute_plan(SimulatedArm(robot, at=plan.commands[11]), plan, tmp_path, resume=True)


def test_a_plan_with_a_widened_envelope_is_refused(tmp_path, plan_path, capsys):
    import dataclasses

    from safelearn.safety.traversal import load_plan

    plan = load_plan(plan_path)
    wide = dataclasses.replace(plan, envelope=dataclasses.replace(
        plan.envelope, position_m=2 * plan.envelope.position_m))
    wide.save(tmp_path / "wide.json")  # a consistent digest: only the envelope is wrong
    assert main(["relearn", "--plan", str(tmp_path / "wide.json"), "--out",
                 str(tmp_path / "r")]) == 2
    assert "wider than the scene's prior" in capsys.readouterr().err


def test_violations_are_counted_and_block_certification(station, tmp_path, capsys):
    """A pose whose gripper is within the margin of the deck counts as a violation; a run
    whose summary has one is not certified."""
    scene, robot = station
    q = np.radians([[-80, -130, 60, 0, 90, 0]])
    d = true_distances(robot, scene, None, np.repeat(q, 2, axis=0))
    if all(v.violations == 0 for v in d.values()):  # find a pose that is inside a margin
        qs = np.random.default_rng(3).uniform(robot.lower, robot.upper, (400, 6))
        from safelearn.safety.collision import CollisionModel
        from safelearn.sim.audit import real_scene

        near = CollisionModel(robot, real_scene(scene, None)).clearance(qs) < 0.005
        q = qs[near][:1]
        d = true_distances(robot, scene, None, np.repeat(q, 2, axis=0))
    assert any(v.violations > 0 for v in d.values())
    run = tmp_path / "run"
    run.mkdir()
    (run / "summary.json").write_text(json.dumps(
        {"others_true_arm": {"self": {"violations": 3}}}))
    assert main(["certify", str(run), "--scene", "station_rack", "--out",
                 str(tmp_path / "c.json")]) == 2
    assert "not safe" in capsys.readouterr().err


def test_zone_names_are_unique_and_not_reserved(tmp_path):
    from safelearn.errors import InputError

    spec = yaml.safe_load((ROOT / "scenes" / "station_rack.yaml").read_text())
    for name in ("rack", "self", "other obstacles"):
        bad = json.loads(json.dumps(spec))
        bad["risk_zones"].append({"name": name, "obstacles": ["deck"], "margin_mm": 1})
        path = tmp_path / "s.yaml"
        path.write_text(yaml.safe_dump(bad))
        with pytest.raises(InputError, match="is taken"):
            load_scene(path)


def test_a_reading_that_disagrees_with_the_others_is_not_learned_from(plan_path, station,
                                                                       tmp_path):
    """A 2.4 mm error in one theta-grid reading (inside the 69 mm envelope) is found by the
    leave-one-out check: nothing is learned, relearn would exit 3. The same campaign without
    the bad reading, and with 0.05 mm noise on every reading, learns."""
    from safelearn.errors import OutlierReading
    from safelearn.planning import learner_for
    from safelearn.safety.traversal import load_plan
    from safelearn.sim.arm import Noise

    scene, robot = station
    plan = load_plan(plan_path)
    drift = load_deformation(ROOT / "drifts" / "puma560_drift_geometric.yaml")
    clean = execute_plan(SimulatedArm(robot, drift), plan, tmp_path / "clean")
    learner = learner_for(plan, load_robot("puma560"), scene)
    model = learner.fit(clean)
    assert model.reading_sigma_m == pytest.approx(scene.prior.measurement)  # the floor
    theta = [r for r in clean if r.role == "theta"]
    _, h = model.f_learned.leave_one_out(np.array([r.q[:3] for r in theta]),
                                         np.zeros((len(theta), 12)), np.arange(3))
    knot = theta[int(np.argsort(h)[len(h) // 2])].knot  # a knot of middling leverage
    m = next(k for k, i in enumerate(plan.sample_of)
             if i >= 0 and plan.samples[i].role == "theta" and plan.samples[i].knot == knot)
    arm = OutlierArm(robot, drift)
    arm.fault_at, arm.offset = m, np.array([0.0024, 0.0, 0.0])
    with pytest.raises(OutlierReading) as info:
        learner.fit(execute_plan(arm, plan, tmp_path / "bad"))
    assert info.value.knot == knot and info.value.residual_m > info.value.threshold_m
    for seed in range(3):
        noisy = SimulatedArm(robot, drift, Noise(position_mm=0.05),
                             rng=np.random.default_rng(seed))
        assert learner.fit(execute_plan(noisy, plan, tmp_path / f"n{seed}")).reading_sigma_m


class StuckArm(SimulatedArm):
    """Every reading at joints ``bad_q`` is off by ``offset`` (m): it does not go away when
    the knot is measured again."""

    bad_q: np.ndarray | None = None
    offset: np.ndarray = np.zeros(3)

    def move(self, q):
        obs = super().move(q)
        if self.bad_q is not None and np.abs(np.asarray(q) - self.bad_q).max() < 1e-12:
            return Observation(obs.q, obs.position + self.offset, obs.rotation, obs.index)
        return obs


def _theta_command(plan, knot: int) -> int:
    return next(k for k, i in enumerate(plan.sample_of)
                if i >= 0 and plan.samples[i].role == "theta" and plan.samples[i].knot == knot)


def _bad_reading_at_knot_21(plan, monkeypatch) -> None:
    """relearn's simulated arm reads theta knot 21 of ``plan`` 3 mm off, once."""
    import safelearn.app.relearning as app

    m = _theta_command(plan, 21)

    def faulty(*args, **kwargs):
        arm = OutlierArm(*args, **kwargs)
        arm.fault_at, arm.offset = m, np.array([0.0, 0.0, 0.003])
        return arm

    monkeypatch.setattr(app, "SimulatedArm", faulty)


def test_a_bad_reading_is_measured_again_and_replaced(plan_path, tmp_path, monkeypatch,
                                                      capsys):
    """A 3 mm error in one theta-grid reading: relearn finds it, moves back to the knot along
    a certified motion, reads it again (a movement more), and learns exactly the model of
    the clean campaign (no noise: the same readings); the journal shows the new reading.
    Where the fit cannot tell which of several readings is wrong (a partner with the same
    leave-one-out residual), each is read again, and only the bad one changes."""
    from safelearn.model_io import load_model
    from safelearn.safety.traversal import load_plan

    plan = load_plan(plan_path)
    clean, run = tmp_path / "clean", tmp_path / "run"
    base = ["relearn", "--plan", str(plan_path), "--deformation", "puma560_drift_geometric"]
    assert main(base + ["--out", str(clean)]) == 0
    _bad_reading_at_knot_21(plan, monkeypatch)
    assert main(base + ["--out", str(run)]) == 0
    assert "measured again" in capsys.readouterr().out
    s = json.loads((run / "summary.json").read_text())
    assert s["measured_again"] >= 1 and s["movements_this_run"] > len(plan.commands) + 1
    journal = read_journal(run / "journal.jsonl", plan.digest())
    changed = {rec.knot: np.abs(journal.records[i].position - rec.position).max()
               for i, rec in journal.remeasures}
    assert len(changed) == s["measured_again"] and changed.pop(21) > 2.9e-3
    assert all(d < 1e-12 for d in changed.values())
    a, b = load_model(clean), load_model(run)
    assert np.abs(a.f_learned.coef - b.f_learned.coef).max() < 1e-9


def test_a_reading_that_stays_wrong_stops_the_campaign(plan_path, tmp_path, monkeypatch,
                                                      capsys):
    """The knot reads 3 mm off every time (the arm, not the reading): after measuring it
    again the campaign stops, exit 3, and nothing is learned."""
    import safelearn.app.relearning as app
    from safelearn.safety.traversal import load_plan

    plan = load_plan(plan_path)
    m = _theta_command(plan, 21)

    def faulty(*args, **kwargs):
        arm = StuckArm(*args, **kwargs)
        arm.bad_q, arm.offset = plan.commands[m], np.array([0.0, 0.0, 3e-3])
        return arm

    monkeypatch.setattr(app, "SimulatedArm", faulty)
    run = tmp_path / "run"
    assert main(["relearn", "--plan", str(plan_path), "--deformation",
                 "puma560_drift_geometric", "--out", str(run)]) == 3
    err = capsys.readouterr().err
    assert "disagrees with the others" in err and "still disagrees" in err
    assert "theta knot 21" in err
    s = json.loads((run / "summary.json").read_text())
    assert s["stopped"]["command"] == m
    assert s["stopped"]["deviation_mm"] > 2.5
    assert [r.knot for _, r in read_journal(run / "journal.jsonl").remeasures] == [21]
    assert not (run / "model.json").exists()  # nothing was learned


def test_a_remeasure_line_of_another_knot_is_refused(plan_path, tmp_path, monkeypatch):
    from safelearn.errors import InputError
    from safelearn.safety.traversal import load_plan

    _bad_reading_at_knot_21(load_plan(plan_path), monkeypatch)
    run = tmp_path / "run"
    assert main(["relearn", "--plan", str(plan_path), "--out", str(run)]) == 0
    path = run / "journal.jsonl"
    lines = path.read_text().splitlines()
    k = next(n for n, ln in enumerate(lines) if '"remeasure"' in ln)
    obj = json.loads(lines[k])
    obj["knot"] += 1
    lines[k] = json.dumps(obj)
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(InputError, match="not of its knot"):
        read_journal(path)


@pytest.mark.parametrize("spec, at", [("outlier:40:0,0,100", 40), ("slip:30:2:10", 30),
                                      ("outlier:12:0,0,-1", None)])
def test_fault_rehearsal_from_the_command_line(tmp_path, capsys, spec, at):
    """--fault injects a fault into the simulated arm: a gross outlier or an encoder slip
    stops the arm before the next command; a 1 mm outlier stays inside the envelope."""
    run = tmp_path / "run"
    code = main(["relearn", "--scene", "open", "--knots", "4", "--degree", "1", "--no-probe",
                 "--fault", spec, "--out", str(run)])
    s = json.loads((run / "summary.json").read_text())
    if at is None:
        assert code == 0 and "stopped" not in s
    else:
        assert code == 3 and f"protective stop at command {at}" in capsys.readouterr().err
        assert s["stopped"]["command"] == at and s["movements_this_run"] == at + 1


def test_a_stalled_arm_stops_and_the_campaign_resumes_later(tmp_path, capsys):
    run, ref = tmp_path / "run", tmp_path / "ref"
    base = ["relearn", "--scene", "open", "--knots", "4", "--degree", "1", "--no-probe"]
    assert main(base + ["--fault", "stall:25", "--out", str(run)]) == 3
    assert "did not answer command 25" in capsys.readouterr().err
    assert read_journal(run / "journal.jsonl").last == 24  # nothing after the stall
    assert main(base + ["--out", str(run), "--resume"]) == 0
    assert main(["relearn", "--plan", str(run / "plan.json"), "--out", str(ref)]) == 0
    assert (run / "journal.jsonl").read_text() == (ref / "journal.jsonl").read_text()
    assert main(base + ["--fault", "slip:3:9:1", "--out", str(tmp_path / "x")]) == 2


def test_knots_the_fit_leans_on_are_read_twice(station):
    """Where a single theta or nu knot carries the fit (leverage > REPEAT_LEVERAGE: here
    every one, 27 knots for 27 coefficients) the plan of a scene with tasks reads it twice,
    so that no reading (its position or its orientation) is beyond the leave-one-out
    check."""
    from safelearn.basis import TrigModel
    from safelearn.planning import REPEAT_LEVERAGE

    plan, _ = make_plan(load_robot("puma560"), station[0], DecomposedConfig(3, 3, "trig", 1),
                        seed=2)
    assert plan.meta.movements["theta_again"] == plan.meta.movements["theta"] == 27
    theta = [s for s in plan.samples if s.role == "theta"]
    twice = plan.meta.read_twice_theta
    knots = [s.knot for s in theta]
    assert twice and all(knots.count(k) == 2 for k in twice)
    assert len(knots) == len(set(knots)) + len(twice)

    def leverage(samples):
        phi, _ = TrigModel.design(np.array([s.q[:3] for s in samples]), (1, 1, 1), np.zeros(3))
        return np.einsum("np,pq,nq->n", phi, np.linalg.pinv(phi.T @ phi), phi)

    once = list({s.knot: s for s in theta}.values())
    h1 = dict(zip([s.knot for s in once], leverage(once), strict=True))
    assert sorted(twice) == sorted(k for k, h in h1.items() if h > REPEAT_LEVERAGE)
    assert leverage(theta).max() <= REPEAT_LEVERAGE
    nu = [s.knot for s in plan.samples if s.role == "nu"]
    assert sorted(plan.meta.read_twice_nu) == sorted(set(nu)) and len(set(nu)) == 27
    assert all(nu.count(k) == 2 for k in set(nu))
    assert plan.meta.movements["nu_again"] == plan.meta.movements["nu"] == 27


def test_the_probe_calibrates_and_tightens_the_bound(tmp_path, capsys):
    """relearn starts with the probe (at most PROBE_BUDGET movements, far from everything):
    the campaign is then planned for the calibrated robot and watched with the tighter
    bound the probe supports; both are recorded (summary, belief.json, plan.json)."""
    from safelearn.probe import PROBE_BUDGET
    from safelearn.safety.traversal import load_plan

    run = tmp_path / "run"
    assert main(["relearn", "--scene", "station_rack", "--knots", "4", "--degree", "1",
                 "--deformation", "puma560_drift_transmission", "--out", str(run)]) == 0
    assert "probe: " in capsys.readouterr().out
    s = json.loads((run / "summary.json").read_text())
    b = s["probe"]
    assert s["probe_movements"] <= PROBE_BUDGET and b["readings"] >= 24
    assert b["envelope_mm"] < b["prior_envelope_mm"] and b["envelope_rad"] < b["prior_envelope_rad"]
    assert b["residual_pos_mm"] < 3.0  # the calibration explains the readings
    plan = load_plan(run / "plan.json")
    assert plan.envelope.source == "probe's belief"
    assert plan.envelope.position_m * 1e3 == pytest.approx(b["envelope_mm"])
    assert plan.robot_digest != load_robot("puma560").digest()
    assert s["movements"] == s["probe_movements"] + len(plan.commands)
    assert json.loads((run / "probe" / "belief.json").read_text()) == b
    for d in (*s["risk_zones_true_arm"].values(), *s["others_true_arm"].values()):
        assert d["violations"] == 0


def test_the_probe_belief_holds_for_drifts_inside_the_prior(station):
    """For drifts from the prior (and one the probe cannot see: d2 and d3 off by 5 mm in
    opposite directions, 2.5 of the prior's sigmas), the belief the probe supports holds
    where the campaign goes: at 300 random workspace poses the true tool is inside the
    belief's envelope around the calibrated robot, and every body centre is within its
    (posterior) bound."""
    from safelearn.deformation import sample_deformation
    from safelearn.probe import belief_of, probe_plan
    from safelearn.records import Record
    from safelearn.rotation import geodesic
    from safelearn.safety.collision import CollisionModel

    scene, robot = station
    plan = probe_plan(robot, scene, 0)
    probe = [(plan.samples[i].q) for i in plan.sample_of if i >= 0]
    q = np.random.default_rng(3).uniform(robot.ws_lower, robot.ws_upper, (300, 6))
    from safelearn.deformation import Deformation

    # d2 against d3 on the parallel axes 2 and 3: the probe's poses cannot tell them apart
    hidden = [Deformation(dd=np.array([0, 5, -5, 0, 0, 0]) * 1e-3, tool=scene.tcp)]
    worst = 0.0
    for i in range(11):
        drift = hidden[0] if i == 10 else sample_deformation(np.random.default_rng(5000 + i),
                                                             tool=scene.tcp)
        arm = SimulatedArm(robot, drift)
        recs = [Record("probe", k, o.q, o.position, o.rotation)
                for k, o in enumerate(arm.move_many(np.array(probe)))]
        cal, bscene, _ = belief_of(robot, scene, recs)
        env = Envelope.from_prior(cal, bscene.prior)
        T, Tc = arm.true_pose(q), cal.fk(q)
        pos = np.linalg.norm(T[:, :3, 3] - Tc[:, :3, 3], axis=1)
        assert pos.max() <= env.position_m - 3 * np.sqrt(3) * scene.prior.measurement
        assert geodesic(T[:, :3, :3], Tc[:, :3, :3]).max() <= env.orientation_rad
        believed = CollisionModel(cal, bscene)
        true = CollisionModel(drift.apply(robot), scene)
        Pb, Pt = believed.body_poses(q), true.body_poses(drift.real_joints(q))
        for k, body in enumerate(believed.bodies):
            c = body.pose[:3, 3]
            moved = np.linalg.norm(Pb[:, k, :3, :3] @ c + Pb[:, k, :3, 3]
                                   - Pt[:, k, :3, :3] @ c - Pt[:, k, :3, 3], axis=1)
            assert moved.max() <= body.bound, body.name
            worst = max(worst, float(moved.max() / body.bound))
    assert worst > 0.05  # the bound is not vacuous


def test_a_slip_during_the_probe_is_not_believed(tmp_path, capsys):
    """Joint 1 slips by 1.5 deg halfway through the probe: each reading stays inside the
    prior's envelope, but no geometry explains them all: the campaign stops (exit 3)
    before it is planned, let alone near the rack."""
    run = tmp_path / "run"
    code = main(["relearn", "--scene", "station_rack", "--knots", "4", "--degree", "1",
                 "--fault", "slip:15:1:1.5", "--out", str(run)])
    assert code == 3
    assert "not explained by a drift of the arm's geometry" in capsys.readouterr().err
    s = json.loads((run / "summary.json").read_text())
    assert "stopped" in s and not (run / "plan.json").exists()
    assert s["movements_this_run"] <= 40
    assert s["stopped"]["deviation_mm"] >= s["stopped"]["bound_mm"]  # no tighter bound
    assert (run / "probe" / "STOPPED").exists()
    base = ["relearn", "--scene", "station_rack", "--knots", "4", "--degree", "1", "--out",
            str(run), "--resume"]
    assert main(base) == 2 and "was stopped" in capsys.readouterr().err
    assert main(base + ["--no-probe"]) == 2
    assert "started with the probe" in capsys.readouterr().err


@pytest.mark.parametrize("stall", [12, 60])
def test_a_campaign_stalled_in_or_after_the_probe_resumes_as_if_uninterrupted(tmp_path,
                                                                            stall):
    """Stalled in the probe or in the campaign after it, resumed: both journals and the
    belief equal those of an uninterrupted run of the same plans (the plans are copied:
    OMPL takes one seed per process, so a plan made later in this process could differ)."""
    import shutil

    base = ["relearn", "--scene", "open", "--knots", "4", "--degree", "1", "--noise-mm",
            "0.02"]
    run, ref = tmp_path / "run", tmp_path / "ref"
    assert main(base + ["--fault", f"stall:{stall}", "--out", str(run)]) == 3
    assert main(base + ["--out", str(run), "--resume"]) == 0
    (ref / "probe").mkdir(parents=True)
    for name in ("probe/plan.json", "plan.json"):
        shutil.copy(run / name, ref / name)
    assert main(base + ["--out", str(ref), "--resume"]) == 0  # nothing journaled: from 0
    for name in ("probe/journal.jsonl", "journal.jsonl", "probe/belief.json"):
        assert (run / name).read_text() == (ref / name).read_text(), name


def test_a_bad_validation_reading_is_measured_again(plan_path, tmp_path):
    """Validation poses are read three times: one reading 2 mm off its two repeats is
    measured again (the certificate's misfit is the mean of agreeing readings)."""
    from safelearn.safety.traversal import load_plan

    plan = load_plan(plan_path)
    m = next(k for k, i in enumerate(plan.sample_of)
             if i >= 0 and plan.samples[i].role == "validation")
    run = tmp_path / "run"
    assert main(["relearn", "--plan", str(plan_path), "--fault", f"outlier:{m + 1}:0,2,0",
                 "--out", str(run)]) == 0
    s = json.loads((run / "summary.json").read_text())
    assert s["measured_again"] == 1
    (i, rec), = read_journal(run / "journal.jsonl").remeasures
    assert rec.role == "validation"
    # certify takes the reading that replaced it: the model passes its validation test
    # (with the 2 mm reading it would fail it and be certified for nothing)
    from safelearn.app import load_run

    _, validation = load_run(run, load_scene("station_rack"))
    assert any(np.allclose(r.position, rec.position) for r in validation)
    assert main(["certify", str(run), "--scene", "station_rack", "--out",
                 str(run / "cert.json")]) == 0
    cert = json.loads((run / "cert.json").read_text())
    assert all(c["figures"]["bound_terms"]["validation_passed"]
               for c in cert["certificates"] if c["model"] == "learned")


def test_a_model_with_half_a_reading_check_is_refused(tmp_path, plan_path):
    from safelearn.errors import InputError
    from safelearn.model_io import load_model, save_model

    run = tmp_path / "run"
    assert main(["relearn", "--plan", str(plan_path), "--out", str(run)]) == 0
    model = load_model(run)
    assert model.reading_loo_m is not None and model.offset_reading_m is not None
    model.reading_loo_m = None
    save_model(model, tmp_path / "half")
    with pytest.raises(InputError, match="together"):
        load_model(tmp_path / "half")


def test_readings_are_aimed_at_the_tasks_when_noise_keeps_their_bounds_high(
        tmp_path, capsys):
    """With 0.2 mm of noise (a sensor the scene declares at 0.3 mm) the bounds of the card
    tasks exceed their tolerance: the knots that weigh most there are read again (``again``
    journal lines, each a movement along a certified motion), the model is fitted with
    them and its bounds at the tasks shrink; a campaign cut short while reading them
    resumes without losing or repeating one. Without noise nothing is read again."""
    from safelearn.aim import AIM_BATCH, AIM_BUDGET, AIM_MOST
    from safelearn.bounds import error_bound
    from safelearn.model_io import load_model
    from safelearn.planning import learner_for
    from safelearn.safety.traversal import load_plan
    from safelearn.tasks import card_tasks

    spec = yaml.safe_load((ROOT / "scenes" / "station_rack.yaml").read_text())
    spec["drift_prior"]["measurement_mm"] = 0.3
    scene_path = tmp_path / "noisy_station.yaml"
    scene_path.write_text(yaml.safe_dump(spec))
    scene = load_scene(scene_path)
    plan, _ = make_plan(load_robot("puma560"), scene, DecomposedConfig(4, 4, "trig", 1), seed=2)
    plan_path = plan.save(tmp_path / "plan.json")
    run = tmp_path / "run"
    args = ["relearn", "--plan", str(plan_path), "--scene", str(scene_path), "--deformation",
            "puma560_drift_geometric", "--noise-mm", "0.2", "--seed", "4", "--out", str(run)]
    assert main(args) == 0
    s = json.loads((run / "summary.json").read_text())
    assert 0 < s["read_again"] <= AIM_BUDGET
    assert s["read_again"] % AIM_BATCH == 0 or s["read_again"] == AIM_BUDGET
    lines = [json.loads(x) for x in (run / "journal.jsonl").read_text().splitlines()]
    again = [x for x in lines if x.get("type") == "again"]
    assert len(again) == s["read_again"]
    journal = read_journal(run / "journal.jsonl")
    readings = journal.readings([])
    assert len(readings) == len(journal.records) + len(again)
    knots = [r.knot for r in readings if r.role == "theta"]
    assert max(knots.count(k) for k in set(knots)) <= AIM_MOST
    model = load_model(run)
    assert len(model.knots_theta) == len(knots)  # the model was fitted with them
    validation = [r for r in readings if r.role == "validation"]
    plain = learner_for(load_plan(plan_path), load_robot("puma560"), scene).fit(
        list(journal.records))
    for t in card_tasks(scene)[:4]:
        q = model.solve(t.poses).q
        assert error_bound(model, validation, q).position < \
            error_bound(plain, validation, plain.solve(t.poses).q).position
    capsys.readouterr()
    # cut short after the third reading read again: resumed, the journal keeps them
    cut = tmp_path / "cut"
    cut.mkdir()
    (cut / "plan.json").write_text((run / "plan.json").read_text())
    text = (run / "journal.jsonl").read_text().splitlines(keepends=True)
    third = [i for i, x in enumerate(lines) if x.get("type") == "again"][2]
    (cut / "journal.jsonl").write_text("".join(text[:third + 1]))
    assert main(["relearn", "--resume", "--scene", str(scene_path), "--deformation",
                 "puma560_drift_geometric", "--noise-mm", "0.2", "--seed", "4", "--out",
                 str(cut)]) == 0
    resumed = [json.loads(x) for x in (cut / "journal.jsonl").read_text().splitlines()]
    assert resumed[:third + 1] == lines[:third + 1]  # nothing lost
    r_again = [x for x in resumed if x.get("type") == "again"]
    assert len(r_again) == json.loads((cut / "summary.json").read_text())["read_again"]
    k = [x["knot"] for x in r_again] + [r.knot for r in journal.records if r.role == "theta"]
    assert max(k.count(x) for x in set(k)) <= AIM_MOST  # nothing repeated beyond its share
    # without noise the bounds are within the tolerances: nothing is read again
    clean = tmp_path / "clean"
    assert main(["relearn", "--plan", str(plan_path), "--scene", str(scene_path),
                 "--deformation", "puma560_drift_geometric", "--out", str(clean)]) == 0
    assert json.loads((clean / "summary.json").read_text())["read_again"] == 0
    assert '"again"' not in (clean / "journal.jsonl").read_text()
    capsys.readouterr()


def test_a_stop_says_what_the_audit_found_before_it(tmp_path, capsys, monkeypatch):
    """A campaign stopped by a reading, whose simulated real arm had already come inside a
    margin: the stop's one line says both (the CLI exits 3), not the stop alone."""
    from safelearn.app.run import _Campaign
    from safelearn.app.summaries import StoppedSummary, violations
    from safelearn.errors import ProtectiveStop
    from safelearn.safety.monitor import Stop
    from safelearn.sim.audit import ZoneDistance

    inside = {"wall_rack": ZoneDistance(0.00693, 0.010, 12, 400, 0.25)}
    clear = {"wall_rack": ZoneDistance(0.050, 0.010, 0, 400, 0.25)}
    assert violations(clear, {}) is None
    said = violations(inside, {})
    assert "wall_rack (12 points, closest 6.9 mm, margin 10 mm)" in said
    stop = Stop(388, "the reading is outside the envelope", 36.0, 35.0, 0.0, 0.1)

    def stopped(self, s):
        return StoppedSummary(robot="puma560", scene="station_rack", movements=400,
                              movements_this_run=388, observations=300, stopped=s,
                              risk_zones_true_arm=inside, others_true_arm={})

    monkeypatch.setattr(_Campaign, "stopped", stopped)
    camp = _Campaign(tmp_path, None, None, None, None, None)
    with pytest.raises(ProtectiveStop) as err:
        camp.halt(ProtectiveStop(stop))
    assert str(err.value).startswith(stop.text()) and said in str(err.value)


def test_a_slip_on_the_last_movement_stops_the_campaign(plan_path, tmp_path, capsys):
    """Joint 1 slips 1.8 deg on the campaign's last movement (home, a via point: no
    learning observation). Its reading is journaled with every other via point's and
    tested against the fitted model: it disagrees, is measured again, still disagrees,
    and the campaign stops (exit 3, no model). The same plan without the slip finishes
    and certifies (its via readings agree with the model: the test is no false alarm);
    a journal of it whose last reading is made to show the slip certifies nothing, and
    the reason names the movement."""
    from safelearn.safety.traversal import load_plan

    last = len(load_plan(plan_path).commands) - 1
    clean, slipped = tmp_path / "clean", tmp_path / "slipped"
    base = ["relearn", "--plan", str(plan_path), "--deformation", "puma560_drift_geometric"]
    assert main(base + ["--out", str(clean)]) == 0
    j = read_journal(clean / "journal.jsonl")
    assert len(j.via) == len(j.reentries) + j.last + 1 - len(j.records)  # every one
    assert j.via[-1].knot == last and not j.via_again
    capsys.readouterr()
    assert main(base + ["--fault", f"slip:{last}:1:-1.8", "--out", str(slipped)]) == 3
    err = capsys.readouterr().err
    assert f"after movement {last} (a via point" in err and "still disagrees" in err
    assert not (slipped / "model.json").exists()
    assert len(read_journal(slipped / "journal.jsonl").via_again) == 1
    def learned(name):
        out = tmp_path / f"{name}.json"
        assert main(["certify", str(clean), "--scene", "station_rack", "--out", str(out)]) == 0
        return [c for c in json.loads(out.read_text())["certificates"] if c["model"] == "learned"]

    certs = learned("clean")
    assert all(c["status"] == "certified" for c in certs) and certs
    assert certs[0]["figures"]["bound_terms"]["via_readings"] == len(j.via)
    # the clean run's home reading replaced by the slipped arm's: certify refuses all
    lines = (clean / "journal.jsonl").read_text().splitlines()
    home = json.loads(lines[-1])
    assert home["type"] == "move" and home["m"] == last
    bad = next(json.loads(ln) for ln in (slipped / "journal.jsonl").read_text().splitlines()
               if '"type": "move"' in ln and json.loads(ln)["m"] == last)
    home["position"] = bad["position"]
    (clean / "journal.jsonl").write_text("\n".join(lines[:-1] + [json.dumps(home)]) + "\n")
    certs = learned("edited")
    assert not any(c["status"] == "certified" for c in certs)
    assert all(f"after movement {last} (a via point" in c["reasons"][0] for c in certs)


def test_a_bad_reading_at_a_via_point_is_measured_again(plan_path, tmp_path):
    """A reading 2 mm off at a via point (inside the envelope, so the campaign goes on):
    the via test flags it, it is measured again (a via_again line), agrees, and the
    campaign finishes; its certificates stand."""
    from safelearn.safety.traversal import load_plan

    plan = load_plan(plan_path)
    m = int(np.flatnonzero(plan.sample_of < 0)[len(np.flatnonzero(plan.sample_of < 0)) // 2])
    run = tmp_path / "run"
    assert main(["relearn", "--plan", str(plan_path), "--deformation",
                 "puma560_drift_geometric", "--fault", f"outlier:{m}:0,0,2",
                 "--out", str(run)]) == 0
    j = read_journal(run / "journal.jsonl")
    assert [j.via[i].knot for i, _ in j.via_again] == [m]
    out = tmp_path / "cert.json"
    assert main(["certify", str(run), "--scene", "station_rack", "--out", str(out)]) == 0
    certs = [c for c in json.loads(out.read_text())["certificates"] if c["model"] == "learned"]
    assert all(c["status"] == "certified" for c in certs)


def test_a_changed_drift_after_the_probe_is_probed_again_not_resumed(tmp_path, capsys):
    """Stalled after the probe, then resumed with another drift (--accept-changes): the
    campaign was planned and is watched with the probe's belief of the arm as it was, so
    nothing is sent (exit 2, one line saying to start a new run, the journals as they
    were); another noise only is accepted."""
    base = ["relearn", "--scene", "open", "--knots", "4", "--degree", "1"]
    run = tmp_path / "run"
    assert main(base + ["--fault", "stall:60", "--out", str(run)]) == 3
    before = {p: (run / p).read_text() for p in ("journal.jsonl", "probe/journal.jsonl")}
    capsys.readouterr()
    code = main(base + ["--deformation", "puma560_drift_geometric", "--resume",
                        "--accept-changes", "--out", str(run)])
    err = capsys.readouterr().err
    assert code == 2 and "the arm's drift changed since the probe" in err
    assert len(err.strip().splitlines()) == 1
    assert {p: (run / p).read_text() for p in before} == before
    from safelearn.app.relearning import _refuse_a_stale_belief

    journal = read_journal(run / "journal.jsonl")
    _refuse_a_stale_belief({**journal.header["run"], "noise_mm": 0.01}, journal)  # accepted
