"""Executing learning movements on an ``Arm`` with an append-only, resumable journal.

RUN_DIR/journal.jsonl: a header line, then one line per observation, each
appended, flushed and fsync'ed before the next movement. A campaign resumed with
the same samples skips what the journal holds; a torn last line (the process
died while writing it) is dropped, so only the movement in flight is repeated.
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np

from .errors import InputError, SafelearnError
from .learners.records import ROLES, Record, Sample
from .robot import Robot

JOURNAL = "journal.jsonl"


def samples_digest(samples: list[Sample]) -> str:
    """SHA-256 over the roles, knots and joint vectors of a sample list."""
    h = hashlib.sha256()
    for s in samples:
        h.update(f"{s.role}:{s.knot}:".encode())
        h.update(np.asarray(s.q, dtype="<f8").tobytes())
    return h.hexdigest()


def _record_line(i: int, r: Record) -> str:
    return json.dumps({"type": "obs", "i": i, "role": r.role, "knot": r.knot,
                       "q": [float(x) for x in r.q], "position": [float(x) for x in r.position],
                       "rotation": [float(x) for x in r.rotation.ravel()]}) + "\n"


def read_journal(path: str | Path, robot: Robot | None = None,
                 samples: list[Sample] | None = None) -> tuple[dict, list[Record], bool]:
    """Validate a journal. -> (header, records, torn) where ``torn`` says a torn last line
    was dropped. With ``robot``/``samples``, refuses a journal of another robot or plan."""
    path = Path(path)
    if not path.exists():
        raise InputError(path, None, "file not found")
    try:
        text = path.read_bytes().decode("utf-8")
    except UnicodeDecodeError:
        raise InputError(path, None, "not UTF-8 text") from None
    lines = text.split("\n")
    torn = False
    if lines and lines[-1] != "":  # no final newline: the last write did not finish
        lines, torn = lines[:-1], True
    lines = [ln for ln in lines if ln != ""]
    if not lines:
        raise InputError(path, None, "empty journal (no header)")
    try:
        header = json.loads(lines[0])
    except json.JSONDecodeError:
        raise InputError(path, "line 1", "header is not valid JSON") from None
    if not isinstance(header, dict) or header.get("type") != "header":
        raise InputError(path, "line 1", "first line must be the journal header")
    if robot is not None and header.get("robot_digest") != robot.digest():
        raise InputError(path, "robot_digest", f"journal was written for another robot than "
                         f"{robot.name!r}")
    if samples is not None and header.get("samples_digest") != samples_digest(samples):
        raise InputError(path, "samples_digest", "journal was written for another plan")
    records: list[Record] = []
    for n, line in enumerate(lines[1:], start=2):
        try:
            obj = json.loads(line)
            rec = _parse_record(obj)
        except (json.JSONDecodeError, KeyError, TypeError, ValueError) as exc:
            raise InputError(path, f"line {n}", f"malformed observation ({exc})") from None
        if obj["i"] != len(records):
            raise InputError(path, f"line {n}", f"observation index {obj['i']} out of sequence "
                             f"(expected {len(records)})")
        if samples is not None:
            s = samples[len(records)] if len(records) < len(samples) else None
            if s is None or s.role != rec.role or s.knot != rec.knot or not np.array_equal(s.q,
                                                                                           rec.q):
                raise InputError(path, f"line {n}", "observation does not match the plan")
        records.append(rec)
    return header, records, torn


def _parse_record(obj: dict) -> Record:
    if obj.get("type") != "obs" or obj["role"] not in ROLES or not isinstance(obj["knot"], int):
        raise ValueError("bad type, role or knot")
    q = np.array(obj["q"], dtype=float)
    pos = np.array(obj["position"], dtype=float)
    rot = np.array(obj["rotation"], dtype=float)
    if q.shape != (6,) or pos.shape != (3,) or rot.shape != (9,):
        raise ValueError("q, position, rotation must have 6, 3, 9 numbers")
    if not (np.all(np.isfinite(q)) and np.all(np.isfinite(pos)) and np.all(np.isfinite(rot))):
        raise ValueError("non-finite numbers")
    return Record(obj["role"], obj["knot"], q, pos, rot.reshape(3, 3))


class Journal:
    """Append-only journal writer (flush + fsync per line)."""

    def __init__(self, path: Path, header: dict | None, truncate_to: int | None = None) -> None:
        self.path = path
        if header is not None:
            with open(path, "w", encoding="utf-8") as fh:
                fh.write(json.dumps(header) + "\n")
                fh.flush()
                os.fsync(fh.fileno())
        elif truncate_to is not None:  # drop a torn last line before appending
            with open(path, "r+b") as fh:
                fh.truncate(truncate_to)
        self._fh = open(path, "a", encoding="utf-8")  # noqa: SIM115 - closed in close()

    def append(self, i: int, record: Record) -> None:
        self._fh.write(_record_line(i, record))
        self._fh.flush()
        os.fsync(self._fh.fileno())

    def close(self) -> None:
        self._fh.close()


def run_campaign(arm, samples: list[Sample], run_dir: str | Path, resume: bool = False,  # noqa: ANN001
                 progress: Callable[[int, int], None] | None = None) -> list[Record]:
    """Execute ``samples`` on ``arm``, journaling each observation; returns all records.

    With ``resume``, continues an interrupted journal of the same robot and plan.
    An observation with non-finite numbers stops the campaign (SafelearnError);
    the journal up to it stays intact.
    """
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    path = run_dir / JOURNAL
    robot: Robot = arm.robot
    records: list[Record] = []
    if resume and path.exists():
        _, records, torn = read_journal(path, robot, samples)
        keep = len(path.read_bytes().rsplit(b"\n", 1)[0]) + 1 if torn else None
        journal = Journal(path, None, truncate_to=keep)
    else:
        if path.exists() and not resume:
            raise SafelearnError(f"{path} exists: use --resume to continue it, or another --out")
        header = {"type": "header", "format": "safelearn-journal", "version": 1,
                  "robot": robot.name, "robot_digest": robot.digest(),
                  "samples_digest": samples_digest(samples), "samples": len(samples)}
        journal = Journal(path, header)
    try:
        for i in range(len(records), len(samples)):
            s = samples[i]
            obs = arm.move(s.q)
            if not (np.all(np.isfinite(obs.position)) and np.all(np.isfinite(obs.rotation))):
                raise SafelearnError(f"the arm returned a non-finite observation at movement {i} "
                                     f"({s.role} knot {s.knot}); campaign stopped, journal intact")
            rec = Record.of(s, obs)
            journal.append(i, rec)
            records.append(rec)
            if progress is not None:
                progress(i + 1, len(samples))
    finally:
        journal.close()
    return records


def print_progress(done: int, total: int) -> None:
    """A one-line progress bar on stderr (a line per quarter when stderr is not a terminal)."""
    if not sys.stderr.isatty():
        if done == total or done % max(1, total // 4) == 0:
            sys.stderr.write(f"  movements {done}/{total}\n")
        return
    if done == total or done % max(1, total // 50) == 0:
        width = 30
        fill = int(width * done / total)
        sys.stderr.write(f"\r  movements [{'#' * fill}{'.' * (width - fill)}] {done}/{total}")
        if done == total:
            sys.stderr.write("\n")
        sys.stderr.flush()
