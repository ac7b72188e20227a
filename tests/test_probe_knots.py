"""The probe reads the campaign's own knots where they are free enough: the campaign does
not read them again and the fit takes them from the probe's journal; a bad one is
measured again like any other reading of the fit."""

import json

import numpy as np
import pytest

from safelearn.app import load_run, relearn
from safelearn.campaign import read_journal
from safelearn.deformation import load_deformation
from safelearn.planning import RelearnOptions
from safelearn.resources import data_path
from safelearn.robot import load_robot
from safelearn.safety.scene import load_scene
from safelearn.safety.traversal import load_plan

GEOMETRIC = data_path("drifts", "puma560_drift_geometric.yaml")


def _run(out, faults=None, resume=False):
    from safelearn.sim.faults import parse_fault

    return relearn(load_robot("puma560"), load_deformation(GEOMETRIC),
                   RelearnOptions(degree=1, knots=3), out, scene=load_scene("open"),
                   n_check=200, faults=[parse_fault(f) for f in faults or []],
                   resume=resume)


@pytest.fixture(scope="module")
def clean(tmp_path_factory):
    out = tmp_path_factory.mktemp("probe_knots") / "run"
    return out, _run(out)


def test_the_probe_reads_knots_the_campaign_does_not_repeat(clean):
    out, summary = clean
    pplan, plan = load_plan(out / "probe" / "plan.json"), load_plan(out / "plan.json")
    read = [pplan.samples[i] for i in sorted({int(i) for i in pplan.sample_of if i >= 0})]
    knots = [s for s in read if s.role in ("theta", "nu")]
    assert len(knots) >= 20  # most of the probe's poses are knots in the open
    probed = set(plan.meta.probed)
    assert probed == {(s.role, s.knot) for s in knots}
    visited = [plan.samples[i] for i in plan.sample_of if i >= 0]
    assert not probed & {(s.role, s.knot) for s in visited}  # none read twice (no tasks)
    # the campaign's joints of those knots are where the probe read them
    nu0 = np.array(plan.meta.theta0)
    for s in knots:
        assert s.role == "theta" or np.allclose(s.q[:3], nu0, atol=1e-12)
    # every knot read exactly once over probe and campaign: 27 + 27 for degree 1 on 3
    every = [(s.role, s.knot) for s in visited if s.role in ("theta", "nu")] + sorted(probed)
    assert len(every) == len(set(every)) == 54 == summary.observations
    assert summary.movements == summary.probe_movements + len(plan.commands)
    assert summary.movement_costs["from_probe"] == len(knots)
    # exact from 3 knots per axis (the geometric drift is of degree 1)
    assert summary.simulated_check.pos_max_mm < 1e-6
    model, _ = load_run(out, load_scene("open"))
    assert len(model.knots_theta) == 27 and len(model.knots_nu) == 27


def test_a_bad_probe_reading_of_a_knot_is_measured_again(tmp_path):
    """A 1 mm outlier on a nu knot the probe read (inside every envelope): the fit's check of
    the readings at theta0 flags it, the campaign measures it again after its plan (a
    remeasure line numbered after its own readings) and the model is exact; the resume of
    the finished run reads the same."""
    clean_out = tmp_path / "clean"
    _run(clean_out)
    pplan = load_plan(clean_out / "probe" / "plan.json")
    m = next(m for m, i in enumerate(pplan.sample_of) if i >= 0 and
             pplan.samples[i].role == "nu")
    out = tmp_path / "bad"
    summary = _run(out, [f"outlier:{m}:0,1,0"])
    assert summary.measured_again == 1
    j = read_journal(out / "journal.jsonl")
    assert [i for i, _ in j.remeasures] and all(i >= len(j.records) for i, _ in j.remeasures)
    assert summary.simulated_check.pos_max_mm < 1e-6
    s = json.loads((out / "summary.json").read_text())
    assert s["observations"] == 54
    # the resume of the finished run: no reading taken or measured again (the arm, left
    # at the knot measured again, only goes back to the plan's end along a certified motion)
    again = _run(out, [f"outlier:{m}:0,1,0"], resume=True)
    after = read_journal(out / "journal.jsonl")
    assert len(after.records) == len(j.records)
    assert [i for i, _ in after.remeasures] == [i for i, _ in j.remeasures]
    new = after.reentries[len(j.reentries):]  # the arm read where it rests, then moved
    assert new[0][2] and sum(not read for _, _, read in new) == again.movements_this_run
    assert again.measured_again == 1 and again.simulated_check.pos_max_mm < 1e-6


def test_a_budget_counts_the_probes_knots_once(clean, tmp_path):
    """A --budget the whole run fits is not refused for the movements the probe's knots
    would have cost the campaign (each is read once, by the probe)."""
    from safelearn.cli import main

    _, summary = clean
    out = tmp_path / "budget"
    assert main(["relearn", "--scene", "open", "--deformation", "puma560_drift_geometric",
                 "--degree", "1", "--budget", str(summary.movements), "--out", str(out)]) == 0
    got = json.loads((out / "summary.json").read_text())
    assert got["movements"] <= summary.movements and got["movement_costs"]["from_probe"] > 0


def test_a_malformed_probed_list_is_one_line(clean, tmp_path, capsys):
    import shutil

    from safelearn.cli import main

    out = tmp_path / "copy"
    shutil.copytree(clean[0], out)
    plan = json.loads((out / "plan.json").read_text())
    plan["meta"]["probed"] = [["nu"]]
    (out / "plan.json").write_text(json.dumps(plan))
    assert main(["relearn", "--scene", "open", "--deformation", "puma560_drift_geometric",
                 "--degree", "1", "--knots", "3", "--out", str(out), "--resume"]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and "movements" not in err  # refused before anything moves
    lines = [x for x in err.splitlines() if "error" in x]
    assert len(lines) == 1 and "meta.probed" in lines[0]
