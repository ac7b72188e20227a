"""``safelearn operate``: normal work with on-line relearning, detection, the targeted
campaign, the journal and its resume, faults and bad input (safelearn/operate/)."""

import json
import shutil

import numpy as np
import pytest
from conftest import ROOT

from safelearn.cli import main
from safelearn.deformation import load_deformation
from safelearn.errors import InputError, ProtectiveStop, SafelearnError
from safelearn.operate import READS, OperateOptions, operate
from safelearn.probe import probe_plan
from safelearn.robot import DEG, load_robot
from safelearn.rundir import JOURNAL, probe_dir
from safelearn.safety.scene import load_scene
from safelearn.safety.traversal import load_plan
from safelearn.sim.faults import ArmStalled, parse_fault

GEOMETRIC = ROOT / "drifts" / "puma560_drift_geometric.yaml"


@pytest.fixture(scope="module")
def scene():
    return load_scene("station_rack")


@pytest.fixture(scope="module")
def run(station_run, tmp_path_factory, scene):
    """The small station campaign (conftest) with a probe plan for the targeted campaigns
    (the campaign ran with --plan, without a probe)."""
    root = tmp_path_factory.mktemp("operate") / "run"
    shutil.copytree(station_run, root)
    plan = probe_plan(scene.mission_robot(load_robot("puma560")), scene, 0)
    probe_dir(root).mkdir(exist_ok=True)
    plan.save(probe_dir(root) / "plan.json")
    return root


@pytest.fixture(scope="module")
def slipped(tmp_path_factory):
    """The geometric drift after a 0.3 deg encoder slip on joint 2."""
    d = load_deformation(GEOMETRIC)
    off = d.joint_offsets.copy()
    off[1] += 0.3 * DEG
    from dataclasses import replace

    path = tmp_path_factory.mktemp("drifts") / "slip2.yaml"
    replace(d, joint_offsets=off).save(path)
    return path


@pytest.fixture(scope="module")
def jump(run, scene, slipped, tmp_path_factory):
    """3 cycles, the slip from cycle 1 on."""
    out = tmp_path_factory.mktemp("ops") / "jump"
    opt = OperateOptions(cycles=3, seed=1, change=load_deformation(slipped), at_cycle=1)
    return operate(run, scene, load_deformation(GEOMETRIC), opt, out), out


def test_work_without_a_change(run, scene, tmp_path):
    out = tmp_path / "ops"
    s = operate(run, scene, load_deformation(GEOMETRIC), OperateOptions(cycles=2, seed=1,
                                                                        noise_mm=0.02), out)
    assert s.detections == () and s.false_alarms == 0
    assert s.tasks_executed == 32 and s.tasks_refused == 0 and s.failed_tasks == 0
    assert s.tasks_on_withdrawn_certificates == 0 and s.contacts == 0
    assert s.relearning_movements == 0 and s.readings_absorbed == s.work_movements
    lines = (out / JOURNAL).read_text().splitlines()
    assert json.loads(lines[0])["format"] == "safelearn-operate"
    assert [json.loads(x)["m"] for x in lines[1:]] == list(range(s.movements))
    # the declared sensor's noise (0.1 mm) leaves too little of the 0.5 mm tolerance for
    # one reading: the waypoints were read several times at rest, every reading journaled
    rest = [len(json.loads(x).get("rest", [])) for x in lines[1:]]
    assert s.readings_at_rest == sum(rest) > 0 and max(rest) <= 15
    doc = json.loads((out / "summary.json").read_text())
    assert doc["movements"] == s.movements and len(doc["error_over_time"]) == 2
    assert (out / "operate.png").stat().st_size > 10_000
    assert "0 false alarms" in (out / "report.md").read_text()
    assert np.load(out / "series.npz")["movement"].shape == (s.movements,)


def test_a_jump_is_detected_withdrawn_and_relearned(run, jump):
    s, _ = jump
    assert len(s.detections) == 1
    d = s.detections[0]
    assert d.cause == "change" and d.cycle == 1 and d.readings_after_change == 1
    assert d.test == "gate"  # the tracked model's gate, before the certificate's watch
    assert s.false_alarms == 0 and s.tasks_on_withdrawn_certificates == 0
    assert s.failed_tasks == 0 and s.contacts == 0
    assert s.certificates_withdrawn == 16 and s.certificates_reissued >= 16
    camp = s.targeted_campaigns[0]
    assert camp["explained"] and camp["movements"] + camp["way_home"] <= 150
    # fitted: the probe's knots, each read READS times; its via points' readings are not
    plan = load_plan(probe_dir(run) / "plan.json")
    knots = int(np.sum(plan.sample_of[1:] >= 0))
    assert camp["fitted_readings"] == READS * knots < camp["movements"]
    assert camp["error_after_mm"] <= 0.01
    # the slip is what the targeted campaign found, and the model is back
    assert camp["correction"]["delta_deg"][1] == pytest.approx(0.3, abs=1e-3)
    assert s.final_error_mm <= 0.01 and s.final_task_error_mm <= 0.01
    # the work went on after it: all but the stopped task ran, none refused
    assert s.tasks_stopped == 1 and s.tasks_executed == 48 - 1 and s.tasks_refused == 1


def test_tasks_are_not_run_on_withdrawn_certificates(jump):
    """Between the detection and the new certificates only the retreat and the targeted
    campaign move the arm (series kinds 2 and 3)."""
    s, out = jump
    series = np.load(out / "series.npz")
    d = s.detections[0].movement
    camp = s.targeted_campaigns[0]
    kinds = series["kind"][(series["movement"] > d)
                           & (series["movement"] < camp["movement"] + camp["movements"])]
    assert len(kinds) and set(kinds.tolist()) <= {2.0, 3.0}


def test_an_interrupted_run_resumes_without_losing_or_repeating(run, scene, slipped, jump,
                                                                 tmp_path):
    whole, _ = jump
    out = tmp_path / "ops"
    opt = OperateOptions(cycles=3, seed=1, change=load_deformation(slipped), at_cycle=1)
    stall = OperateOptions(cycles=3, seed=1, change=load_deformation(slipped), at_cycle=1,
                           faults=(parse_fault("stall:700"),))
    with pytest.raises(ArmStalled):
        operate(run, scene, load_deformation(GEOMETRIC), stall, out)
    with open(out / JOURNAL, "a") as fh:  # a torn last line: it never happened
        fh.write('{"m": 700, "q": [0.1, 0.2')
    with pytest.raises(SafelearnError, match="--resume"):
        operate(run, scene, load_deformation(GEOMETRIC), opt, out)
    s = operate(run, scene, load_deformation(GEOMETRIC), opt, out, resume=True)
    assert s.movements == whole.movements
    assert s.final_error_mm == pytest.approx(whole.final_error_mm, rel=1e-9)
    assert [d.movement for d in s.detections] == [d.movement for d in whole.detections]
    ms = [json.loads(x)["m"] for x in (out / JOURNAL).read_text().splitlines()[1:]]
    assert ms == list(range(s.movements))
    # another run's options are refused
    with pytest.raises(InputError, match="another run"):
        operate(run, scene, load_deformation(GEOMETRIC), OperateOptions(cycles=3, seed=2),
                out, resume=True)


def test_a_bad_reading_is_caught_and_never_certified(run, scene, tmp_path):
    """A 2 mm outlier in work is a detection (a fault), relearned, and the work goes on; one
    inside the targeted campaign makes its fit refuse: no task runs on it."""
    out = tmp_path / "a"
    opt = OperateOptions(cycles=2, seed=1, faults=(parse_fault("outlier:100:2,0,0"),))
    s = operate(run, scene, load_deformation(GEOMETRIC), opt, out)
    assert [d.cause for d in s.detections] == ["fault"] and s.detections[0].movement == 100
    assert s.targeted_campaigns[0]["explained"] and s.failed_tasks == 0
    assert s.relearn_needed is None and s.tasks_stopped == 1
    assert s.tasks_executed + s.tasks_refused == 32 and s.tasks_refused <= 1
    start = s.targeted_campaigns[0]["movement"]
    bad = OperateOptions(cycles=2, seed=1, faults=(parse_fault("outlier:100:2,0,0"),
                                                   parse_fault(f"outlier:{start + 10}:3,0,0")))
    s2 = operate(run, scene, load_deformation(GEOMETRIC), bad, tmp_path / "b")
    camp = s2.targeted_campaigns[0]
    assert not camp["explained"] and "reading" in camp["reason"]
    assert s2.relearn_needed and s2.failed_tasks == 0
    # nothing moved after that campaign: every later task refused
    assert s2.movements == camp["movement"] + camp["movements"]
    assert s2.tasks_executed + s2.tasks_refused == 32 and s2.tasks_refused >= 32 - 5


def test_a_change_beyond_the_prior_stops_the_arm(run, scene, tmp_path):
    d = load_deformation(GEOMETRIC)
    off = d.joint_offsets.copy()
    off[1] += 5 * DEG
    from dataclasses import replace

    path = tmp_path / "far.yaml"
    replace(d, joint_offsets=off).save(path)
    out = tmp_path / "ops"
    opt = OperateOptions(cycles=2, seed=1, change=load_deformation(path), at_cycle=1)
    with pytest.raises(ProtectiveStop):
        operate(run, scene, d, opt, out)
    assert (out / "STOPPED").exists()
    with pytest.raises(SafelearnError, match="stopped"):
        operate(run, scene, d, opt, out, resume=True)


def test_the_command_line(run, tmp_path, capsys, slipped):
    out = tmp_path / "ops"
    assert main(["operate", str(run), "--scene", "station_rack", "--deformation",
                 str(GEOMETRIC), "--cycles", "1", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "1 work cycles" in text and "detections: 0" in text
    bad = [
        ["--creep", "9:0.1"],  # no such joint
        ["--creep", "2:x"],
        ["--change", str(slipped)],  # without --at-cycle
        ["--change", str(slipped), "--at-cycle", "5"],  # beyond the cycles
        ["--fault", "slip:1"],
    ]
    for extra in bad:
        code = main(["operate", str(run), "--scene", "station_rack", "--deformation",
                     str(GEOMETRIC), "--cycles", "2", "--out", str(tmp_path / "x"), *extra])
        err = capsys.readouterr().err
        assert code == 2 and len(err.strip().splitlines()) == 1, (extra, err)
    # a damaged journal line is refused in one line
    lines = (out / JOURNAL).read_text().splitlines()
    lines[3] = "not json"
    (out / JOURNAL).write_text("\n".join(lines) + "\n")
    code = main(["operate", str(run), "--scene", "station_rack", "--deformation",
                 str(GEOMETRIC), "--cycles", "1", "--resume", "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 2 and "line 4" in err and len(err.strip().splitlines()) == 1


def test_the_bench_report_says_what_it_misses(jump):
    """bench operate's rows and targets, on the jump run (a slip): met; with a failed task
    or a late detection, MISSED where it is printed."""
    from safelearn.bench import operate as bench

    s, _ = jump
    r = {"name": "slip", "summary": bench.row(s), "command": "safelearn operate ...",
         "item": {}}
    assert bench.missed(r) == []
    result = {"quick": True, "seed": 0, "ran_on": "this process", "bases": [
        {"name": "clean", "movements": 1, "noise_mm": 0.0, "seed": 0}], "scenarios": [r]}
    assert "| slip |" in bench.markdown(result) and "MISSED" not in bench.markdown(result)
    bad = {**r, "summary": {**r["summary"], "failed_tasks": 1}}
    late = dict(r["summary"]["detections"][0], readings_after_change=21)
    late = {**r, "summary": {**r["summary"], "detections": [late]}}
    assert any("failed" in m for m in bench.missed(bad))
    assert any("after 21 readings" in m for m in bench.missed(late))
    assert "**MISSED" in bench.markdown({**result, "scenarios": [bad]})
    # on a noisy base: the slip detected and the work resumed; most tasks refused, missed
    noisy = {**r, "name": "slip_noisy05_base"}
    assert bench.missed(noisy) == []
    unseen = {**noisy, "summary": {**r["summary"], "detections": []}}
    assert "the change was not detected" in bench.missed(unseen)
    n = r["summary"]["tasks_executed"]
    refused = {**r, "name": "steady_noisy_base",
               "summary": {**r["summary"], "tasks_refused": n, "false_alarms": 0}}
    assert any("tasks run < 95%" in m for m in bench.missed(refused))


def test_a_small_slip_is_caught_by_the_cusum(run, scene, tmp_path):
    """0.02 deg on joint 2 moves the tool a few tenths of a millimetre: within the gate and
    the watch, but the CUSUM of the innovations flags it within a few dozen readings."""
    opt = OperateOptions(cycles=2, seed=1, faults=(parse_fault("slip:60:2:0.02"),),
                         update=False)  # the detector alone (the update would follow it)
    s = operate(run, scene, load_deformation(GEOMETRIC), opt, tmp_path / "ops")
    d = s.detections[0]
    assert d.test == "cusum" and d.cause == "fault" and d.readings_after_change <= 40
    assert s.failed_tasks == 0 and s.contacts == 0 and s.contacts_between_tasks == 0
    camp = s.targeted_campaigns[0]
    assert camp["explained"]
    assert camp["correction"]["delta_deg"][1] == pytest.approx(0.02, abs=2e-3)


def test_a_slip_inside_a_slot_stops_the_arm_there(run, scene, jump, tmp_path):
    """The way out of a slot is certified with the model as far off as the reading showed:
    4 mm off, the card's own guides are in the way, nothing is sent, exit 3."""
    series = np.load(jump[1] / "series.npz")  # its first cycle is a run without a change
    first = int(series["movement"][series["kind"] == 0][0])  # insert_slot0's first waypoint
    inside = first + 15  # 15 steps of 5 mm from 20 mm before the slot: 55 mm in
    out = tmp_path / "ops"
    bad = OperateOptions(cycles=1, seed=1, faults=(parse_fault(f"slip:{inside}:2:0.3"),))
    with pytest.raises(ProtectiveStop, match="way out of slot 0"):
        operate(run, scene, load_deformation(GEOMETRIC), bad, out)
    assert "way out" in (out / "STOPPED").read_text()
    rows = [json.loads(x) for x in (out / JOURNAL).read_text().splitlines()[1:]]
    # after the reading that flagged it, only two readings more where it stood: no motion
    assert len(rows) == inside + 3
    assert rows[-1]["q"] == rows[-2]["q"] == rows[-3]["q"]


def test_a_change_of_another_form_is_refused_not_relearned(run, scene, tmp_path):
    """A link's twist changed by 0.2 deg: no joint offset or tool change explains it, so the
    targeted campaign refuses it and no task runs after it (a full campaign is needed)."""
    from dataclasses import replace

    d = load_deformation(GEOMETRIC)
    bent = replace(d, dalpha=d.dalpha + np.array([0, 0, 0.2, 0, 0, 0]) * DEG)
    path = tmp_path / "bent.yaml"
    bent.save(path)
    opt = OperateOptions(cycles=2, seed=1, change=load_deformation(path), at_cycle=1)
    s = operate(run, scene, d, opt, tmp_path / "ops")
    assert s.detections[0].cause == "change"
    camp = s.targeted_campaigns[0]
    assert not camp["explained"] and s.relearn_needed
    assert s.movements == camp["movement"] + camp["movements"]  # nothing moved after it
    assert s.failed_tasks == 0 and s.contacts == 0 and s.contacts_between_tasks == 0


def test_a_certificate_kept_while_the_tracker_moves_grows_by_the_move():
    """A certificate made with an older correction, kept when the reissued one is refused:
    its bound grows by how far the tracker moved beyond REISSUE_M (and its clearance
    surplus shrinks by as much); a move that leaves the tolerance or the clearance, None."""
    from dataclasses import replace

    from safelearn.certificates import TOOL_EXTENT, Certificate, Figures
    from safelearn.operate import REISSUE_M, REISSUE_RAD
    from safelearn.operate.state import _kept

    figures = Figures(bound_pos_mm=0.40, bound_ori_rad=1e-3, lateral_tol_mm=0.5,
                      angular_tol_rad=5e-3, min_surplus_mm=2.0, bound_terms={})
    cert = Certificate("insert_slot0", "learned", "certified", (), figures, np.zeros((2, 6)))
    kept = _kept(cert, REISSUE_M + 3e-5, REISSUE_RAD + 1e-4)
    assert kept.certified and kept.figures.bound_pos_mm == pytest.approx(0.43)
    assert kept.figures.bound_ori_rad == pytest.approx(1.1e-3)
    wider = 0.03 + 1e-4 * TOOL_EXTENT * 1e3
    assert kept.figures.min_surplus_mm == pytest.approx(2.0 - wider)
    assert cert.figures.bound_pos_mm == 0.40  # the kept one is a copy
    assert _kept(cert, REISSUE_M / 2, 0.0).figures.bound_pos_mm == 0.40
    assert _kept(cert, REISSUE_M + 1.1e-4, 0.0) is None  # past the lateral tolerance
    tight = Certificate("x", "learned", "certified", (), replace(figures, min_surplus_mm=0.01),
                        np.zeros((2, 6)))
    assert _kept(tight, REISSUE_M + 3e-5, 0.0) is None  # the path's clearance


@pytest.mark.parametrize("noise_mm", [0.0, 0.05])
def test_a_moved_tool_is_stopped_before_the_card_enters(run, scene, tmp_path, noise_mm):
    """A tool moved 0.55 mm (beyond what the 0.5 mm tolerance leaves after a reading's
    noise) from the start: the watch, capped by the tolerance and on the mean of readings
    at rest, stops the first task at its first waypoint, before its card is in the slot
    (the gate lets 5.5 sigma pass; the CUSUM took 11-13 readings, the card in by then)."""
    from dataclasses import replace

    d = load_deformation(GEOMETRIC)
    tool = d.tool.copy()
    tool[0] += 0.55e-3
    opt = OperateOptions(cycles=1, seed=1, noise_mm=noise_mm,
                         change=replace(d, tool=tool, source=None), at_cycle=0)
    s = operate(run, scene, d, opt, tmp_path / "ops")
    first = s.detections[0]
    assert first.test == "watch" and first.movement == 0 and first.cause == "change"
    assert "the mean of 7 readings is 0.5" in first.reason
    assert s.failed_tasks == 0


def test_a_journal_of_an_earlier_version_is_refused(run, scene, tmp_path):
    out = tmp_path / "ops"
    opt = OperateOptions(cycles=1, seed=1, faults=(parse_fault("stall:30"),))
    with pytest.raises(ArmStalled):
        operate(run, scene, load_deformation(GEOMETRIC), opt, out)
    lines = (out / JOURNAL).read_text().splitlines()
    head = json.loads(lines[0])
    (out / JOURNAL).write_text("\n".join([json.dumps({**head, "version": 1}), *lines[1:]])
                               + "\n")
    with pytest.raises(InputError, match="version 1.*not resumed"):
        operate(run, scene, load_deformation(GEOMETRIC), OperateOptions(cycles=1, seed=1),
                out, resume=True)


def test_a_bad_reading_among_those_at_rest_is_caught_not_averaged_away(run, scene, tmp_path):
    """A 1.2 mm outlier on a waypoint's reading: the mean of the 7 readings there would be
    0.17 mm off, inside the watch and the gate; each reading is held to the others first,
    and this one is a detection (a fault) at its movement; a 0.3 mm one is within what the
    noise model's noise can do, and passes."""
    opt = OperateOptions(cycles=1, seed=1, noise_mm=0.02,
                         faults=(parse_fault("outlier:100:1.2,0,0"),))
    s = operate(run, scene, load_deformation(GEOMETRIC), opt, tmp_path / "a")
    first = s.detections[0]
    assert (first.movement, first.test, first.cause) == (100, "gate", "fault")
    assert "reading 1 of the 7 at this waypoint" in first.reason and s.failed_tasks == 0
    small = OperateOptions(cycles=1, seed=1, noise_mm=0.02,
                           faults=(parse_fault("outlier:100:0.3,0,0"),))
    assert operate(run, scene, load_deformation(GEOMETRIC), small, tmp_path / "b").detections == ()
