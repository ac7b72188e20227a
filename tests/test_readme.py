"""The README's Python example runs as written (in a fresh folder, as a user would)."""

import json
import re
import subprocess
import sys

from conftest import ROOT


def readme_example() -> str:
    text = (ROOT / "README.md").read_text()
    section = text[text.index("## From Python"):]
    return re.search(r"```python\n(.*?)```", section, re.S).group(1)


def test_readme_python_example_runs(tmp_path):
    code = readme_example()
    assert len(code.strip().splitlines()) <= 18  # a short example, not a program
    check = ("\nimport json\nprint(json.dumps({'status': list(sol.status), 'q': sol.q.tolist(),"
             " 'q0': q.tolist(), 'cert': cert.summary.to_json(), 'sim': sim.summary.to_json()}))"
             "\n")
    proc = subprocess.run([sys.executable, "-c", code + check], cwd=tmp_path,
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out["status"] == ["ok"]
    assert max(abs(a - b) for a, b in zip(out["q"][0], out["q0"][0], strict=True)) < 1e-9
    assert out["cert"]["learned_certified"] == out["cert"]["tasks"] == 16
    assert out["cert"]["nominal_certified"] == 0 and out["sim"]["false_certificates"] == 0
    report = tmp_path / "run" / "report"
    assert (report / "report.html").exists()
    numbers = json.loads((report / "report.json").read_text())
    assert numbers["certify_summary"]["learned_certified"] == 16  # read from run/cert.json
    assert numbers["simulation"]["succeeded"] == 16


def test_the_readmes_figures_blocks_are_the_reports(tmp_path):
    """Every figures block of the README is what the committed reports give
    (safelearn.bench.readme); a report that changes and a README that does not fail here.
    The check is not vacuous: a changed figure in a copy of the README is flagged, and
    writing the blocks anew mends it."""
    from safelearn.bench.readme import main, stale

    text = (ROOT / "README.md").read_text()
    assert "<!-- figures:certify -->" in text
    assert stale(text, ROOT / "reports") == []
    copy = tmp_path / "README.md"
    copy.write_text(text.replace("| 0.05 mm | 200 |", "| 0.05 mm | 199 |", 1))
    assert stale(copy.read_text(), ROOT / "reports") == ["certify"]
    assert main([str(copy), "--reports", str(ROOT / "reports"), "--check"]) == 1
    assert main([str(copy), "--reports", str(ROOT / "reports")]) == 0
    assert copy.read_text() == text
