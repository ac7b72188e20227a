"""Progress of long work: phases announced, counters, time spent and left, on a terminal
and in a log; the counters are the summary's."""

import io
import time

import pytest

from safelearn import progress as pg
from safelearn.progress import Progress, phase


def test_a_short_phase_is_one_line_in_a_log():
    out = io.StringIO()
    p = Progress(out, tty=False)
    with p.phase("campaign", 8, "movements") as tick:
        for k in range(1, 9):
            tick(k)
    lines = out.getvalue().splitlines()
    assert len(lines) == 1 and lines[0].startswith("  campaign: done, 8/8 movements, ")


def test_a_long_phase_announces_itself_and_says_the_time_left(monkeypatch):
    monkeypatch.setattr(pg, "ANNOUNCE_S", 0.05)
    out = io.StringIO()
    p = Progress(out, tty=False)
    with p.phase("planning", 40, "motions"):
        time.sleep(0.2)
        for k in range(1, 41):
            p(k, 40)  # the object itself moves the current phase's counter
    lines = out.getvalue().splitlines()
    assert lines[0] == "  planning (0/40 motions so far) ..."
    assert [ln.split(":")[1].split(",")[0] for ln in lines[1:4]] == [
        " 10/40 motions", " 20/40 motions", " 30/40 motions"]
    assert all("left" in ln for ln in lines[1:4])
    assert lines[-1].startswith("  planning: done, 40/40 motions, ")


def test_a_failed_phase_leaves_the_word_to_its_error():
    """The CLI's error stays the one line on stderr that says what is wrong."""
    out = io.StringIO()
    p = Progress(out, tty=False)
    with pytest.raises(RuntimeError), p.phase("campaign", 10, "movements") as tick:
        tick(3)
        raise RuntimeError("protective stop")
    assert out.getvalue() == ""


def test_on_a_terminal_a_bar_with_time_spent_and_left(monkeypatch):
    monkeypatch.setattr(pg, "ANNOUNCE_S", 0.0)
    out = io.StringIO()
    p = Progress(out, tty=True)
    with p.phase("campaign", 20, "movements") as tick:
        for k in range(1, 21):
            tick(k)
    text = out.getvalue()
    assert "campaign: " in text and "20/20 movements" in text and "<00:00]" in text


def test_without_a_progress_the_counter_goes_to_a_plain_function():
    seen = []
    with phase(lambda d, t: seen.append((d, t)), "x", 5) as tick:
        tick(2)
    with phase(None, "y", 5) as tick:
        tick(1)  # nothing to show: no error
    assert seen == [(2, 5)]


def test_the_counters_are_the_summarys(tmp_path):
    """relearn's phases, in a log: the campaign's counter ends at the summary's movements."""
    from safelearn.app import relearn
    from safelearn.planning import RelearnOptions
    from safelearn.robot import load_robot
    from safelearn.safety.scene import load_scene

    out = io.StringIO()
    s = relearn(load_robot("puma560"), None, RelearnOptions(degree=1, knots=3), tmp_path / "r",
                scene=load_scene("bare"), progress=Progress(out, tty=False), n_check=20)
    lines = out.getvalue().splitlines()
    # each phase's end (a phase that lasts is also announced: how long depends on the machine)
    titles = [ln.split(":")[0].strip() for ln in lines if ": done" in ln]
    assert titles[:3] == ["planning", "planning", "campaign"]
    campaign = next(ln for ln in lines if ln.startswith("  campaign:"))
    assert f"done, {s.movements}/{s.movements} movements" in campaign
    assert any(ln.startswith("  fitting the model") for ln in lines)
