"""A campaign killed with SIGKILL at random moments resumes without losing or repeating."""

import os

from safelearn.bench.reliability import kill_and_resume

TRIALS = int(os.environ.get("SAFELEARN_KILL_TRIALS", "20"))


def test_sigkill_at_random_moments_then_resume(tmp_path):
    r = kill_and_resume(TRIALS, 2024, tmp_path)
    assert r["failures"] == []
    # every final journal equals the uninterrupted run's: nothing lost, nothing duplicated
    assert r["identical_journals"] == TRIALS
    # the resumed run moved exactly what the journal did not hold: only the command in
    # flight (never journaled) was sent twice
    assert r["exact_remaining_moves"] == TRIALS
    assert r["killed_mid_campaign"] >= TRIALS // 2
