"""The layout of the folders a run writes: the one place that knows their file names.

RUN_DIR (``safelearn relearn`` / ``demo``): the campaign's plan, journal and model, the
probe's folder, the certificates, the task simulation and the report. OPS_DIR (``safelearn
operate``): its journal, summary, series, figure and report. See docs/architecture.md,
"File formats".
"""

from __future__ import annotations

from pathlib import Path

JOURNAL = "journal.jsonl"  # a campaign's (or operate's) journal
STOPPED = "STOPPED"  # written (atomically) before a journal's stop line: a stop is never lost
PLAN = "plan.json"
SUMMARY = "summary.json"
MODEL_JSON, MODEL_NPZ = "model.json", "model.npz"
PROBE = "probe"  # RUN_DIR/probe/: the probe's plan, journal and belief
BELIEF = "belief.json"
CERT, CERT_TXT = "cert.json", "cert.txt"
SIM = "sim.json"  # the task simulation on the true arm
WS = "ws.json"  # the region certificates
REPORT = "report"  # the report's folder (report.html, report.md, report.json)
REPORT_HTML, REPORT_MD, REPORT_JSON = "report.html", "report.md", "report.json"
DRIFT = "drift.yaml"  # the demo's drawn drift
SERIES, OPERATE_PNG = "series.npz", "operate.png"  # OPS_DIR's detector series and figure

#: what ``safelearn demo`` writes in its folder (anything else there is not the demo's)
DEMO_FILES = frozenset({MODEL_JSON, MODEL_NPZ, JOURNAL, SUMMARY, PLAN, PROBE, CERT, CERT_TXT,
                        SIM, REPORT, DRIFT})


def probe_dir(run_dir: str | Path) -> Path:
    """RUN_DIR/probe/: the probe's own run folder (a plan, a journal, its belief)."""
    return Path(run_dir) / PROBE
