"""The README's figures made from the committed reports, not typed by hand.

A block of the README between ``<!-- figures:NAME -->`` and ``<!-- /figures:NAME -->`` is
the output of the generator NAME over the reports folder; ``python -m
safelearn.bench.readme`` writes every block anew, ``--check`` only says (exit 1) which
block differs from what the reports give (tests/test_readme.py runs the check).

Generators: ``certify`` (the soundness studies' table: reports/certify_soundness*.json of
the default robot and scene, one row per position noise, the worst case beside every
median, a median above the tightness target marked **missed**); ``changes`` (the fault
studies of an arm that changes: a link grown after the probe, a joint slipped at the end
or at a via point, a tool moved after certification; per study and kind).
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from collections.abc import Callable
from pathlib import Path

#: the soundness studies of the README's table, in its order: (report stem, row label)
CERTIFY_STUDIES = (("certify_soundness", "0"), ("certify_soundness_noise0.02mm", "0.02 mm"),
                   ("certify_soundness_noise0.05mm", "0.05 mm"),
                   ("certify_soundness_noise0.1mm", "0.1 mm"))


#: the tightness target: median bound / true error at most this
TIGHTNESS_TARGET = 5.0


def _count(n: int) -> str:
    return f"{n:,}"


def _worst(rows: list[dict], key: str) -> float:
    """The largest ``key`` over the trials' rows that have it (NaN: none)."""
    return max((float(r[key]) for r in rows if r.get(key) is not None), default=float("nan"))


def certify_table(reports: Path) -> str:
    """The soundness studies' table (Markdown) from their JSON reports; a study whose
    report is missing is left out."""
    head = ("| position noise | trials | tasks certified | false certificates | coverage | "
            "bound / true error: median (closest, loosest) | largest bound mm | "
            "worst lateral error mm | movements |\n|---|---|---|---|---|---|---|---|---|")
    rows = [head]
    for stem, label in CERTIFY_STUDIES:
        path = reports / f"{stem}.json"
        if not path.exists():
            continue
        d = json.loads(path.read_text(encoding="utf-8"))
        done = [r for r in d["rows"] if r.get("outcome") == "finished"]
        tasks = len(done) * int(d["tasks_per_trial"])
        t = d["tightness"]["position"]
        moves = sorted({int(r["movements"]) for r in done})
        span = (f"{moves[0]}" if len(moves) == 1 else f"{moves[0]}-{moves[-1]}") if moves \
            else "-"
        share = f"{100 * d['certified'] / tasks:.1f} %" if tasks else "-"
        bound = _worst(done, "max_bound_mm")
        lateral = _worst(done, "max_lateral_mm")
        rows.append(
            f"| {label} | {d['trials']} | {_count(d['certified'])} of {_count(tasks)} "
            f"({share}) | {d['false_certificates']} | {d['coverage']:.3f} | "
            f"{t['median']:.2f} ({t['smallest']:.2f}, {t['largest']:.3g})"
            f"{' **missed**' if t['median'] > TIGHTNESS_TARGET else ''} | "
            f"{bound:.3g} | {lateral:.3g} | "
            f"{span} |")
    return "\n".join(rows)


#: the fault studies of the arm that changes (after the probe, at the end, after
#: certification) in the README's table: (report stem, noise label)
CHANGE_STUDIES = (("certify_faults_grow_after_probe_slip_last_slip_via_tool_shift", "0"),
                  ("certify_faults_noise0.05mm_tool_shift", "0.05 mm"),
                  ("certify_faults_noise0.1mm_tool_shift", "0.1 mm"))


def changes_table(reports: Path) -> str:
    """The fault studies of an arm that changes (CHANGE_STUDIES): per study and kind the
    trials, how they ended, the motions inside a margin, the false certificates, a moved
    tool's tasks stopped and outside a tolerance, the closest approach to the rack (the
    worst case)."""
    rows = ["| noise | kind | trials | stopped | motions inside a margin | false certificates | "
            "moved tool: tasks stopped / outside a tolerance | closest to the rack mm |",
            "|---|---|---|---|---|---|---|---|"]
    for stem, label in CHANGE_STUDIES:
        path = reports / f"{stem}.json"
        if not path.exists():
            continue
        d = json.loads(path.read_text(encoding="utf-8"))
        for kind in dict.fromkeys(r["kind"] for r in d["rows"]):
            sub = [r for r in d["rows"] if r["kind"] == kind]
            moved = [r for r in sub if r.get("shift_misses") is not None]
            tool = (f"{sum(r['shift_stopped'] for r in moved)} / "
                    f"{sum(r['shift_misses'] for r in moved)}") if moved else "-"
            close = [r["closest_rack_mm"] for r in sub if r.get("closest_rack_mm") is not None]
            closest = f"{min(close):.1f}" if close else "-"
            rows.append(f"| {label} | {kind} | {len(sub)} | "
                        f"{sum(r['outcome'] != 'finished' for r in sub)} | "
                        f"{sum(r['violations'] for r in sub)} | "
                        f"{sum(r.get('false_certificates', 0) for r in sub)} | {tool} | "
                        f"{closest} |")
    return "\n".join(rows)


GENERATORS: dict[str, Callable[[Path], str]] = {"certify": certify_table,
                                                "changes": changes_table}
_BLOCK = re.compile(r"(<!-- figures:(\w+) -->\n)(.*?)(\n<!-- /figures:\2 -->)", re.S)


def render(text: str, reports: Path) -> str:
    """``text`` with every figures block made anew from ``reports``."""
    def block(m: re.Match[str]) -> str:
        name = m.group(2)
        if name not in GENERATORS:
            raise KeyError(f"unknown figures block {name!r}; known: {sorted(GENERATORS)}")
        return m.group(1) + GENERATORS[name](reports) + m.group(4)

    return _BLOCK.sub(block, text)


def stale(text: str, reports: Path) -> list[str]:
    """The names of the blocks of ``text`` that differ from what ``reports`` give."""
    return [m.group(2) for m in _BLOCK.finditer(text)
            if GENERATORS[m.group(2)](reports) != m.group(3)]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m safelearn.bench.readme",
                                description="Write the README's figures blocks from the "
                                            "reports (or --check them).")
    p.add_argument("readme", nargs="?", default="README.md")
    p.add_argument("--reports", default="reports")
    p.add_argument("--check", action="store_true",
                   help="write nothing; exit 1 naming the blocks that differ")
    args = p.parse_args(argv)
    path, reports = Path(args.readme), Path(args.reports)
    text = path.read_text(encoding="utf-8")
    if args.check:
        bad = stale(text, reports)
        if bad:
            sys.stderr.write(f"{path}: figures blocks {bad} differ from {reports}/ (run "
                             "`python -m safelearn.bench.readme` to write them)\n")
            return 1
        return 0
    path.write_text(render(text, reports), encoding="utf-8")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
