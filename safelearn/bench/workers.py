"""``safelearn bench workers``: one Monte-Carlo study run in this process and on N local
Dask workers; are the results the same, and how much faster is it?

The study is ``bench certify`` (clean, TRIALS drifts, the study's master seed): first with
``--workers 1`` (in this process, without Dask), then with ``--workers N`` (default: the
machine's cores). The two JSON results must be equal apart from their timings and where
they ran; the speed-up is given for the whole command (which makes the study's plan
first: on the workers, its clearances, motions and detours) and for its trials alone. Writes
reports/study_workers.json and reports/study_workers.md.
"""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Callable
from pathlib import Path

from ..errors import SafelearnError
from . import certify
from .study import StudyOptions

TIMINGS = ("bench_s", "plan_s", "trials_s", "ran_on")  # what may differ between the runs
TARGET_SPEEDUP = 1.6


def run(out: Path, say: Callable[[str], None], quick: bool = False,
        trials: int | None = None, workers: int | None = None, seed: int = 0) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    n = workers or (os.cpu_count() or 1)
    if n < 2:
        raise SafelearnError(f"bench workers compares --workers 1 with more: give --workers "
                             f"2 or more (this machine has {os.cpu_count()} cores)")
    K = trials if trials is not None else (2 if quick else 8)
    runs = {}
    with tempfile.TemporaryDirectory() as tmp:
        for w in dict.fromkeys((1, n)):
            say(f"  the study with --workers {w}:")
            runs[w] = certify.run(Path(tmp) / f"w{w}", say, quick=quick, trials=K,
                                  study=StudyOptions(workers=w, seed=seed))
    one, many = runs[1], runs[n]
    same = ({k: v for k, v in one.items() if k not in TIMINGS}
            == {k: v for k, v in many.items() if k not in TIMINGS})
    result = {"trials": K, "workers": n, "seed": seed, "quick": quick, "cpu_count": os.cpu_count(),
              "identical": same,
              "one": {k: one[k] for k in TIMINGS}, "many": {k: many[k] for k in TIMINGS},
              "speedup": one["bench_s"] / many["bench_s"],
              "speedup_trials": one["trials_s"] / many["trials_s"],
              "target_speedup": TARGET_SPEEDUP,
              "false_certificates": one["false_certificates"], "certified": one["certified"]}
    say(f"  identical results: {same}; {n} workers {result['speedup']:.2f}x faster in all, "
        f"{result['speedup_trials']:.2f}x on the trials" + _missed(result))
    (out / "study_workers.json").write_text(json.dumps(result, indent=1) + "\n")
    (out / "study_workers.md").write_text(markdown(result))
    return result


def _missed(r: dict) -> str:
    out = []
    if not r["identical"]:
        out.append("results differ")
    if r["speedup"] < r["target_speedup"]:
        out.append(f"speed-up {r['speedup']:.2f}x < {r['target_speedup']:g}x")
    return "" if not out else " (MISSED: " + "; ".join(out) + ")"


def markdown(r: dict) -> str:
    cmd = (f"safelearn bench workers --trials {r['trials']} --workers {r['workers']}"
           + (" --quick" if r["quick"] else "") + (f" --seed {r['seed']}" if r["seed"] else "")
           + " --out reports/")
    one, many = r["one"], r["many"]
    met = _missed(r)
    return "\n".join([
        "# One study, in this process and on local Dask workers", "",
        f"Reproduce with `{cmd}` (on a machine with {r['cpu_count']} cores). The study is "
        f"`safelearn bench certify --trials {r['trials']}`"
        + (" --quick" if r["quick"] else "") + ": the study's plan is made first (on the "
        "workers, its large batches of clearances and its motions and detours: the same "
        "plan), then the trials run as independent tasks. Timings vary here by about 30 % "
        "from run to run.", "",
        "| run | where | plan s | trials s | whole command s |", "|---|---|---|---|---|",
        f"| --workers 1 | {one['ran_on']} | {one['plan_s']:.1f} | {one['trials_s']:.1f} | "
        f"{one['bench_s']:.1f} |",
        f"| --workers {r['workers']} | {many['ran_on']} | {many['plan_s']:.1f} | "
        f"{many['trials_s']:.1f} | {many['bench_s']:.1f} |", "",
        f"- Results identical apart from timings: **{'yes' if r['identical'] else 'NO'}** "
        f"({r['certified']} tasks certified, {r['false_certificates']} false certificates).",
        f"- Speed-up of the whole command: **{r['speedup']:.2f}x**; of the trials alone: "
        f"{r['speedup_trials']:.2f}x.",
        f"- Target: identical results, >= {r['target_speedup']:g}x for the whole command"
        + (" **Missed" + met.replace(" (MISSED", "").rstrip(")") + ".**" if met else ": met."),
        ""])
