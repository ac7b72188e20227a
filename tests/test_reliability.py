"""Every format mutated (a reduced run of the reliability bench), the CLI on bad input."""

import json

import pytest
from conftest import ROOT

from safelearn.cli import main


def test_mutated_inputs_are_refused_cleanly(tmp_path):
    assert main(["bench", "reliability", "--quick", "--out", str(tmp_path)]) == 0
    r = json.loads((tmp_path / "reliability.json").read_text())
    assert set(r["inputs"]) == {"robot", "deformation", "scene", "plan", "model", "joints_csv",
                                "poses_csv", "journal"}
    for name, c in r["inputs"].items():
        assert c["failures"] == [], name
        assert c["refused"] >= c["tried"] // 2, name  # the mutations mostly do harm


@pytest.fixture
def bad(tmp_path):
    (tmp_path / "bad.yaml").write_text("dh: [1, 2\n")
    (tmp_path / "bad.csv").write_text("q1_rad\n1\n")
    (tmp_path / "bad.json").write_text("{")
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "model.json").write_text("[]")
    (tmp_path / "run" / "summary.json").write_text("{}")
    return tmp_path


COMMANDS = [
    ["fk", "--robot", "{d}/bad.yaml", "--joints", "{d}/bad.csv", "--out", "{d}/o.csv"],
    ["fk", "--robot", "puma560", "--deformation", "{d}/bad.yaml", "--joints",
     str(ROOT / "tests" / "conftest.py"), "--out", "{d}/o.csv"],
    ["relearn", "--scene", "{d}/bad.yaml", "--out", "{d}/r"],
    ["relearn", "--plan", "{d}/bad.json", "--out", "{d}/r2"],
    ["relearn", "--noise-mm", "-1", "--out", "{d}/r3"],
    ["plan", "--scene", "{d}/bad.yaml", "--out", "{d}/p.json"],
    ["ik", "{d}/run", "--poses", "{d}/bad.csv", "--out", "{d}/s.csv"],
    ["certify", "{d}/run", "--scene", "station_rack", "--out", "{d}/c.json"],
    ["simulate", "{d}/run", "--scene", "station_rack", "--deformation", "{d}/bad.yaml",
     "--out", "{d}/s.json"],
    ["report", "{d}/run", "--out", "{d}/rep"],
    ["bench", "nonsense", "--out", "{d}/b"],
    ["urdf", "--robot", "{d}/bad.yaml"],
    ["fk", "--robot"],
]


@pytest.mark.parametrize("argv", COMMANDS, ids=lambda a: a[0])
def test_every_subcommand_refuses_bad_input_with_one_line(bad, capsys, argv):
    code = main([a.format(d=bad) for a in argv])
    err = capsys.readouterr().err
    assert code == 2
    assert err.count("\n") == 1 and "Traceback" not in err and "error:" in err


def test_an_internal_error_exits_1_and_says_it_is_a_bug(tmp_path, capsys, monkeypatch):
    import safelearn.csvio

    def broken(path):
        raise ZeroDivisionError("boom")

    monkeypatch.setattr(safelearn.csvio, "read_joints", broken)
    code = main(["fk", "--robot", "puma560", "--joints", "x.csv", "--out", "y.csv"])
    err = capsys.readouterr().err
    assert code == 1 and "internal error (a bug" in err and "ZeroDivisionError" in err
