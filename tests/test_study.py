"""Monte-Carlo studies (safelearn/bench/study.py): journaled trials, resume, and the same
results in process, on local Dask workers and on a Dask cluster reached by address."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from safelearn.bench.study import StudyOptions, digest, run_trials, trial_seed
from safelearn.cli import main
from safelearn.errors import InputError

IN_PROCESS = StudyOptions(workers=1)


def square(shared: dict, item: dict) -> dict:
    return {"trial": item["trial"], "value": shared["k"] * item["x"] ** 2}


def items(n: int) -> list[dict]:
    return [{"trial": i, "x": i + 1} for i in range(n)]


def sized(shared: dict, item: dict) -> dict:
    return {"trial": item["trial"], "value": len(shared) * 100 + item["x"]}


@pytest.mark.parametrize("shared", [{}, {"a": 1, "b": [2, 3]}])
def test_local_workers_give_the_in_process_results(tmp_path, shared):
    """Two local Dask workers: the same results as in process, whatever ``shared`` holds
    (an empty dict too), and the set-up map in order."""
    here = run_trials(sized, shared, items(5), tmp_path / "a.jsonl", IN_PROCESS,
                      lambda s: None, "toy")
    from safelearn.bench.study import Study

    with Study(StudyOptions(workers=2)) as study:
        there = study.run_trials(sized, shared, items(5), tmp_path / "b.jsonl", "toy")
        mapped = study.map(sized, shared, items(20))
    assert there == here
    assert [r["trial"] for r in mapped] == list(range(20))


def test_trial_seeds_are_stable_and_distinct():
    seeds = {trial_seed(m, s, i) for m in range(3) for s in range(3) for i in range(50)}
    assert len(seeds) == 3 * 3 * 50
    assert trial_seed(0, 1, 7) == trial_seed(0, 1, 7)


def test_results_in_item_order_and_journaled(tmp_path):
    said = []
    out = run_trials(square, {"k": 2}, items(4), tmp_path / "s.jsonl", IN_PROCESS, said.append,
                     "toy")
    assert [r["value"] for r in out] == [2, 8, 18, 32]
    lines = (tmp_path / "s.jsonl").read_text().splitlines()
    head = json.loads(lines[0])
    assert head["study"] == "toy" and head["digest"] == digest({"k": 2}, items(4), "toy")
    assert [json.loads(x)["trial"] for x in lines[1:]] == [0, 1, 2, 3]
    assert "[4/4," in said[-1] and "left" in said[-2]


def test_an_interrupted_study_resumes_without_losing_or_repeating_a_trial(tmp_path):
    journal = tmp_path / "s.jsonl"
    calls = []

    def flaky(shared: dict, item: dict) -> dict:
        calls.append(item["trial"])
        if item["trial"] == 2 and len(calls) == 3:
            raise KeyboardInterrupt  # the study stopped in the middle of trial 2
        return square(shared, item)

    with pytest.raises(KeyboardInterrupt):
        run_trials(flaky, {"k": 1}, items(5), journal, IN_PROCESS, lambda s: None, "toy")
    with open(journal, "a") as fh:  # and was killed in the middle of writing a line
        fh.write('{"trial": 2, "res')
    resumed = run_trials(flaky, {"k": 1}, items(5), journal, StudyOptions(workers=1,
                                                                         resume=True),
                         lambda s: None, "toy")
    assert calls == [0, 1, 2, 2, 3, 4]  # 0 and 1 were not run again
    reference = run_trials(square, {"k": 1}, items(5), tmp_path / "ref.jsonl", IN_PROCESS,
                           lambda s: None, "toy")
    assert resumed == reference
    assert [json.loads(x)["trial"] for x in journal.read_text().splitlines()[1:]] == \
        [0, 1, 2, 3, 4]


def test_a_journal_of_another_study_or_damaged_is_refused(tmp_path):
    journal = tmp_path / "s.jsonl"
    run_trials(square, {"k": 1}, items(3), journal, IN_PROCESS, lambda s: None, "toy")
    resume = StudyOptions(workers=1, resume=True)
    with pytest.raises(InputError, match="s.jsonl.*other options"):
        run_trials(square, {"k": 2}, items(3), journal, resume, lambda s: None, "toy")
    with pytest.raises(InputError, match="not a journal of the other study"):
        run_trials(square, {"k": 1}, items(3), journal, resume, lambda s: None, "other")
    lines = journal.read_text().splitlines()
    journal.write_text("\n".join([lines[0], "{oops", *lines[2:]]) + "\n")
    with pytest.raises(InputError, match="line 2: damaged"):
        run_trials(square, {"k": 1}, items(3), journal, resume, lambda s: None, "toy")
    journal.write_text("\n".join([lines[0], lines[1], lines[1]]) + "\n")
    with pytest.raises(InputError, match="journaled twice"):
        run_trials(square, {"k": 1}, items(3), journal, resume, lambda s: None, "toy")


@pytest.mark.parametrize("content", [b"", b'{"study": "toy", "dig'])
def test_a_journal_cut_in_its_header_starts_afresh(tmp_path, content):
    journal = tmp_path / "s.jsonl"
    journal.write_bytes(content)
    resume = StudyOptions(workers=1, resume=True)
    out = run_trials(square, {"k": 1}, items(3), journal, resume, lambda s: None, "toy")
    assert [r["value"] for r in out] == [1, 4, 9]
    again = run_trials(square, {"k": 1}, items(3), journal, resume, lambda s: None, "toy")
    assert again == out and len(journal.read_text().splitlines()) == 4


def test_errors_cross_to_and_from_workers_as_themselves():
    import pickle

    from safelearn.errors import OutlierReading, OutsideJointLimits, SafelearnError

    for exc in (InputError("f.yaml", "line 3", "bad"), OutsideJointLimits(2, 4.0, -1.0, 1.0),
                OutlierReading(3, 0.01, 0.002), SafelearnError("plain")):
        back = pickle.loads(pickle.dumps(exc))
        assert type(back) is type(exc) and str(back) == str(exc)
        assert back.__dict__ == exc.__dict__


def test_without_resume_the_old_journal_is_kept_aside(tmp_path):
    journal = tmp_path / "s.jsonl"
    run_trials(square, {"k": 1}, items(2), journal, IN_PROCESS, lambda s: None, "toy")
    old = journal.read_text()
    run_trials(square, {"k": 3}, items(2), journal, IN_PROCESS, lambda s: None, "toy")
    assert (tmp_path / "s.jsonl.previous").read_text() == old
    assert journal.read_text() != old


def test_bad_study_options_are_one_line_errors(tmp_path, capsys):
    assert main(["bench", "certify", "--quick", "--workers", "0", "--out", str(tmp_path)]) == 2
    assert "--workers must be at least 1" in capsys.readouterr().err
    for args in (["bench", "certify", "--seed", "-1"], ["plan", "--scene", "open", "--seed",
                                                       "x"],
                 ["bench", "workers", "--workers", "1"]):
        assert main([*args, "--out", str(tmp_path / "o")]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and ("--seed" in err[0] or "--workers 2 or more" in err[0])
    bad = tmp_path / "certify_faults_quick.trials.jsonl"
    bad.write_text("not json\n")
    assert main(["bench", "certify", "--faults", "--quick", "--trials", "1", "--workers", "1",
                 "--resume", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    assert "certify_faults_quick.trials.jsonl: line 1: not a study journal" in err[0]


def _wait_for(path: Path, seconds: float) -> None:
    deadline = time.monotonic() + seconds
    while not path.exists() or not path.read_text().strip():
        if time.monotonic() > deadline:
            raise TimeoutError(f"{path} not written in {seconds} s")
        time.sleep(0.2)


@pytest.fixture(scope="module")
def fault_study(tmp_path_factory) -> dict:
    """The quick fault study in this process (3 trials)."""
    out = tmp_path_factory.mktemp("faults")
    assert main(["bench", "certify", "--faults", "--quick", "--workers", "1", "--out",
                 str(out)]) == 0
    return {"json": json.loads((out / "certify_faults_quick.json").read_text()),
            "md": (out / "certify_faults_quick.md").read_text(), "out": out}


def test_fault_study_quick(fault_study):
    r = fault_study["json"]
    assert r["study"] == "faults" and r["trials"] == 3 and r["ran_on"] == "this process"
    assert r["false_certificates"] == 0 and r["violations"] == 0
    kinds = [x["kind"] for x in r["rows"]]
    assert kinds == ["named_drift", "outlier_random", "outlier_leverage"]
    assert r["rows"][0]["outcome"] == "stopped" and r["rows"][0]["stop_command"] == 0
    assert all(x["measured_again"] >= 1 for x in r["rows"][1:])  # 1-10 mm: each one found
    assert "bench certify --faults --quick --trials 2" in fault_study["md"]
    assert "Missed" not in fault_study["md"]


def test_an_interrupted_fault_study_resumes_with_its_plan(fault_study, tmp_path, capsys):
    """The study cut after its first trial (and in the middle of the next line) resumes
    with the plan it started with and gives the same rows, running only what is missing."""
    out = tmp_path / "resumed"
    out.mkdir()
    for name in ("certify_faults_quick.plan.json", "certify_faults_quick.trials.jsonl"):
        shutil.copy(fault_study["out"] / name, out / name)
    journal = out / "certify_faults_quick.trials.jsonl"
    lines = journal.read_text().splitlines()
    journal.write_text("\n".join(lines[:2]) + "\n" + lines[2][:40])
    capsys.readouterr()
    assert main(["bench", "certify", "--faults", "--quick", "--workers", "1", "--resume",
                 "--out", str(out)]) == 0
    said = capsys.readouterr().out
    assert "1 of 3 trials journaled" in said and "2 trials on this process" in said
    assert "planning" not in said
    r = json.loads((out / "certify_faults_quick.json").read_text())
    assert r["rows"] == fault_study["json"]["rows"]


def test_a_study_through_a_dask_scheduler_equals_the_in_process_one(tmp_path, fault_study):
    """A `dask scheduler` and one `dask worker` on 127.0.0.1 (started here, bounded in time,
    stopped at the end); a 2-trial fault study through --scheduler gives, bit for bit, the
    rows the in-process study gave for the same trials (its first two)."""
    dask = Path(sys.executable).with_name("dask")
    if not dask.exists():
        pytest.skip("the dask command is not installed next to this Python")
    info = tmp_path / "scheduler.json"
    env = dict(os.environ, OMP_NUM_THREADS="1")
    procs = []
    try:
        procs.append(subprocess.Popen(
            [str(dask), "scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
             "--scheduler-file", str(info)], stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL, env=env, start_new_session=True))
        _wait_for(info, 60)
        address = json.loads(info.read_text())["address"]
        procs.append(subprocess.Popen(
            [str(dask), "worker", address, "--nthreads", "1", "--nworkers", "1",
             "--no-dashboard"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env,
            start_new_session=True))
        assert main(["bench", "certify", "--faults", "--quick", "--trials", "1", "--scheduler",
                     address, "--out", str(tmp_path / "cluster")]) == 0
    finally:
        for p in procs:
            os.killpg(p.pid, signal.SIGTERM)
        for p in procs:
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
    a = json.loads((tmp_path / "cluster" / "certify_faults_quick.json").read_text())
    assert a["ran_on"].startswith("the Dask cluster at tcp://127.0.0.1")
    assert a["trials"] == 2 and a["rows"] == fault_study["json"]["rows"][:2]
    plans = [json.loads((d / "certify_faults_quick.plan.json").read_text())["digest"]
             for d in (tmp_path / "cluster", fault_study["out"])]
    assert plans[0] == plans[1]  # made on the cluster's worker, the same plan
    assert a["rows"][1]["outcome"] == "finished" and a["rows"][1]["measured_again"] >= 1


def test_a_missed_target_is_said():
    from safelearn.bench.certify import missed

    clean = {"study": "clean", "false_certificates": 0, "violations": 0, "coverage": 0.0,
             "nominal_certified": 0}
    assert missed(clean) == ["coverage 0.000 < 0.9"]
    assert missed({**clean, "coverage": 0.95}) == []
    faults = {**clean, "study": "faults", "coverage": None, "false_certificates": 1}
    assert missed(faults) == ["1 false certificates"]


def test_a_journal_has_no_size_limit_and_may_be_empty(tmp_path, monkeypatch):
    """A journal is not a user's input file: a long one is read (here with the input limit
    set to 10 bytes), an empty one is an empty journal, not an error of reading."""
    import safelearn.fileio as fileio
    from safelearn.journal import read_lines, write_header

    path = tmp_path / "j.jsonl"
    write_header(path, {"format": "x"})
    with open(path, "a", encoding="utf-8") as fh:
        fh.write('{"m": 0}\n{"m": 1')
    monkeypatch.setattr(fileio, "MAX_FILE_BYTES", 10)
    read = read_lines(path)
    assert read.header("x") == {"format": "x"} and read.lines[1:] == ['{"m": 0}']
    assert read.torn and read.tail == '{"m": 1'
    read.repair()
    assert path.read_text().endswith('{"m": 0}\n')
    path.write_text("")
    empty = read_lines(path)
    assert empty.lines == [] and not empty.torn


def test_the_new_fault_kinds_are_drawn_as_they_say():
    """grow_after_probe: link 2-4, 10-60 mm, from a movement after the probe's budget;
    slip_last: the plan's last command; slip_via: a via command; tool_shift: 0.3-1 mm."""
    from types import SimpleNamespace

    import numpy as np

    from safelearn.bench.certify_trials import fault_items, spec_of
    from safelearn.probe import PROBE_BUDGET
    from safelearn.safety.scene import load_scene

    # what spec_of reads of a plan: its commands and which are observations (-1: via)
    sample_of = np.where(np.arange(300) % 7 == 0, -1, np.arange(300))
    plan = SimpleNamespace(commands=np.zeros((300, 6)), sample_of=sample_of)
    scene = load_scene("station_rack")
    kinds = ("grow_after_probe", "slip_last", "slip_via", "tool_shift")
    items = fault_items(20, 3, named=0, kinds=kinds)
    assert [x["kind"] for x in items[:4]] == list(kinds)
    for item in items:
        spec = spec_of(item, plan, scene)
        if spec.kind == "tool_shift":
            assert not spec.faults and 0.3e-3 <= np.linalg.norm(spec.shift) <= 1e-3
            continue
        (f,) = spec.faults
        j = int(np.flatnonzero(f.value)[0])
        if spec.kind == "grow_after_probe":
            assert f.kind == "grow" and f.at >= PROBE_BUDGET and j in (1, 2, 3)
            assert 0.010 <= f.value[j] <= 0.060
        else:
            assert f.kind == "slip" and 0.5 <= abs(np.degrees(f.value[j])) <= 2.0
            if spec.kind == "slip_last":
                assert f.at == len(plan.commands) - 1
            else:
                assert plan.sample_of[f.at] < 0 and f.at > 0


def test_a_fault_study_of_chosen_kinds(tmp_path):
    """--kinds slip_last,tool_shift: no named drift, the kinds in turn; the slip on the last
    movement stops the campaign, the moved tool is stopped by the watch wherever it would
    leave a tolerance; the report's files and its command name the kinds."""
    assert main(["bench", "certify", "--faults", "--quick", "--kinds", "slip_last,tool_shift",
                 "--trials", "2", "--workers", "1", "--out", str(tmp_path)]) == 0
    stem = "certify_faults_slip_last_tool_shift_quick"
    r = json.loads((tmp_path / f"{stem}.json").read_text())
    assert [x["kind"] for x in r["rows"]] == ["slip_last", "tool_shift"]
    slip, shift = r["rows"]
    assert slip["outcome"] != "finished" and slip["violations"] == 0
    assert shift["outcome"] == "finished" and shift["shift_misses"] == 0
    md = (tmp_path / f"{stem}.md").read_text()
    assert "--kinds slip_last,tool_shift" in md and "Tools moved 0.3-1 mm" in md
    assert main(["bench", "certify", "--kinds", "slip_last", "--out", str(tmp_path)]) == 2
