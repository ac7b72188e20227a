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
