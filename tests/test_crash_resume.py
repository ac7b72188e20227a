"""A campaign killed with SIGKILL at random moments resumes without losing or repeating."""

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

TRIALS = int(os.environ.get("SAFELEARN_KILL_TRIALS", "20"))


@pytest.fixture(scope="module")
def plan_and_reference(tmp_path_factory):
    root = tmp_path_factory.mktemp("kill")
    plan = root / "plan.json"
    cli = [sys.executable, "-m", "safelearn.cli"]
    subprocess.run(cli + ["plan", "--scene", "open", "--knots", "4", "--degree", "1",
                          "--out", str(plan)], check=True, capture_output=True)
    ref = root / "ref"
    subprocess.run(cli + ["relearn", "--plan", str(plan), "--out", str(ref)], check=True,
                   capture_output=True)
    return plan, (ref / "journal.jsonl").read_text()


def _lines(path):
    try:
        return path.read_bytes().count(b"\n")
    except FileNotFoundError:
        return 0


def test_sigkill_at_random_moments_then_resume(plan_and_reference, tmp_path):
    plan, reference = plan_and_reference
    n_lines = reference.count("\n")
    rng = np.random.default_rng(2024)
    cli = [sys.executable, "-m", "safelearn.cli", "relearn", "--plan", str(plan)]
    killed_mid_campaign = 0
    for trial in range(TRIALS):
        out = tmp_path / f"t{trial}"
        journal = out / "journal.jsonl"
        target = int(rng.integers(1, n_lines))  # kill once the journal has this many lines
        proc = subprocess.Popen(cli + ["--out", str(out)], stdout=subprocess.DEVNULL,
                                stderr=subprocess.DEVNULL)
        deadline = time.monotonic() + 60
        while proc.poll() is None and _lines(journal) < target and time.monotonic() < deadline:
            time.sleep(0.0005)
        time.sleep(float(rng.uniform(0, 0.003)))  # sometimes in the middle of a write
        if proc.poll() is None:
            proc.send_signal(signal.SIGKILL)
            killed_mid_campaign += _lines(journal) < n_lines
        proc.wait()
        complete = _lines(journal)  # whole lines survive a kill; a torn tail is dropped
        done = subprocess.run(cli + ["--out", str(out), "--resume"], capture_output=True,
                              text=True)
        assert done.returncode == 0, done.stderr
        assert journal.read_text() == reference, f"trial {trial}: journal differs"
        summary = json.loads((out / "summary.json").read_text())
        assert summary["movements"] == n_lines - 1
        # the resumed run moved exactly what the journal did not hold: no observation lost
        # or duplicated, and only the command in flight (never journaled) moved twice
        journaled = max(complete - 1, 0)
        assert summary["movements_this_run"] == (n_lines - 1) - journaled
    assert killed_mid_campaign >= TRIALS // 2
