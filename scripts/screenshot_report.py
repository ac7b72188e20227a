"""Render a report in headless Chromium and save a screenshot (how the report's look is
checked: the interactive 3-D view drawn by WebGL, the tables' colours).

    .venv/bin/python scripts/screenshot_report.py runs/demo/report/report.html \\
        reports/report_screenshot.png

Needs Chromium (Debian: apt-get install chromium); it is not a dependency of safelearn.
"""

import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--hide-scrollbars", "--window-size=1280,2600", "--virtual-time-budget=10000"]

if __name__ == "__main__":
    if len(sys.argv) != 3:
        sys.exit("usage: screenshot_report.py REPORT.html OUT.png")
    page, out = Path(sys.argv[1]).resolve(), Path(sys.argv[2]).resolve()
    browser = shutil.which("chromium") or shutil.which("chromium-browser")
    if browser is None:
        sys.exit("chromium not found (Debian: apt-get install chromium)")
    with tempfile.TemporaryDirectory() as profile:
        subprocess.run([browser, *FLAGS, f"--user-data-dir={profile}", f"--screenshot={out}",
                        page.as_uri()], check=True, capture_output=True, timeout=180)
    print(f"wrote {out}")  # noqa: T201
