"""Executing a certified traversal plan on an ``Arm`` with an append-only, resumable journal.

Only the plan's commands are sent, in order: each straight motion between two
consecutive commands was certified free with the margin when the plan was made,
and the plan's digest (over its commands and the robot and scene it was made
for) is checked before anything moves.

RUN_DIR/journal.jsonl: a header line, then one line per command executed
(``move`` for a via point, ``obs`` with the observation for a learning sample),
each appended, flushed and fsync'ed before the next command; after the plan, a
reading that disagrees with the others is measured again (``reentry`` lines for the
certified motion there, then a ``remeasure`` line with the new reading, which replaces
the old one), and a reading the certificates want more of is read again the same way
(an ``again`` line: a reading added to the fit's, of the same knot). ``--resume``
continues after the last journaled command; a torn last line (the process died
while writing it) is dropped, so only the command in flight is repeated.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from contextlib import nullcontext
from dataclasses import dataclass, field
from pathlib import Path
from typing import NoReturn, TextIO

import numpy as np

from .arm import Arm, Observation
from .errors import InputError, ProtectiveStop, SafelearnError
from .fileio import Fields, write_atomic
from .journal import Lines, append_text, read_lines
from .records import ROLES, VIA, Record, Sample
from .robot import Robot
from .rundir import JOURNAL, STOPPED
from .safety.collision import CollisionModel
from .safety.monitor import Deviation, Stop
from .safety.traversal import TraversalPlan, plan_detour


class UnsafePlan(SafelearnError):
    """A plan that is not certified, altered, or made for another robot."""


def check_plan(plan: TraversalPlan, robot_digest: str) -> None:
    """Refuse a plan made for another robot, or with an uncertified motion."""
    if plan.robot_digest != robot_digest:
        raise UnsafePlan("the plan was made for another robot (digest mismatch)")
    segs = plan.segments
    if len(segs) != len(plan.commands) - 1 or any(
            g.start != k or g.end != k + 1 or not g.check.free for k, g in enumerate(segs)):
        raise UnsafePlan("the plan has a motion that was not certified free")


def _line(m: int, i: int | None, r: Record | None, kind: str = "obs",
          obs: Observation | None = None) -> str:
    if r is None:  # a via point: its reading too (``obs``), checked as every one
        return json.dumps({"type": "move", "m": m, **_reading(obs)}) + "\n"
    return json.dumps({"type": kind, "m": m, "i": i, "role": r.role, "knot": r.knot,
                       **_reading(r)}) + "\n"


@dataclass(frozen=True, eq=False)
class Journal:
    """A validated journal: its ``header``, the ``records`` of the observations, the index
    of the ``last`` command journaled (-1: none), whether a ``torn`` last line (a write
    that did not finish) was dropped, and the protective ``stop`` that ended it, if any.
    ``via``: the readings the arm returned that are no learning observation (via points,
    the motions back onto the plan and the readings where the arm rested), role ``via``,
    knot the command they came after (a journal written before they were kept has none);
    ``via_again`` those measured again ((index into ``via``, the new reading))."""

    header: dict
    records: list[Record]
    last: int
    torn: bool
    stop: Stop | None = None
    reentries: list[tuple[int, np.ndarray, bool]] = field(default_factory=list)
    stop_q: np.ndarray | None = None
    remeasures: list[tuple[int, Record]] = field(default_factory=list)
    agains: list[tuple[int, Record]] = field(default_factory=list)
    via: list[Record] = field(default_factory=list)
    via_again: list[tuple[int, Record]] = field(default_factory=list)

    def readings(self, extra: list[Record] | None = None) -> list[Record]:
        """The records, then the ``extra`` readings the fit took from elsewhere (the knots
        the probe read, numbered after the records), then the readings read again (``again``
        lines, in order; with ``extra`` only, even an empty one: without it, only the
        records), each reading measured again replaced by its new reading (one of another
        knot than the reading it replaces, or read again of another: InputError)."""
        out = list(self.records) + list(extra or [])
        if extra is not None:
            for i, r in self.agains:
                if i >= len(out) or (r.role, r.knot) != (out[i].role, out[i].knot) or \
                        np.abs(r.q - out[i].q).max() > 1e-12:
                    raise InputError(JOURNAL, "again", f"reading {i} read again is not a "
                                     "reading of the fit's")
                out.append(r)
        for i, r in self.remeasures:
            if extra is None and i >= len(self.records):
                continue
            if i >= len(out) or (r.role, r.knot) != (out[i].role, out[i].knot) or \
                    np.abs(r.q - out[i].q).max() > 1e-12:
                raise InputError(JOURNAL, "remeasure", f"reading {i} measured again is not "
                                 "a reading of the fit's")
            out[i] = r
        return out

    def via_readings(self) -> list[Record]:
        """The via readings, each measured again replaced by its new reading."""
        out = list(self.via)
        for i, r in self.via_again:
            out[i] = r
        return out

    def rest(self, commands: np.ndarray) -> np.ndarray:
        """Where the arm was last sent (6,) rad: the last command journaled, or the end of
        the motions made after it (back onto the plan, or to measure a reading again)."""
        after = [q for m, q, _ in self.reentries if m == self.last]
        return after[-1] if after else commands[max(self.last, 0)]

    def executed(self, commands: np.ndarray) -> list[np.ndarray]:
        """The motions made, as pieces of joint vectors sent in order, (k, 6) rad each: the
        plan's ``commands`` up to the last one journaled, the motions back onto the plan
        (after a resume) where they were made, and the pose of the reading that stopped
        the campaign. A new piece starts where the arm was read after a restart (how it
        got there, e.g. homed by hand, was not a motion of the campaign)."""
        pieces, cur = [], []
        for m in range(self.last + 1):
            cur.append(commands[m])
            for after, q, read in self.reentries:
                if after == m:
                    if read:
                        pieces.append(cur)
                        cur = []
                    cur.append(q)
        if self.stop_q is not None and (not cur or np.abs(cur[-1] - self.stop_q).max() > 0):
            cur.append(self.stop_q)
        pieces.append(cur)
        return [np.array(p).reshape(-1, 6) for p in pieces if p]


def read_journal(path: str | Path, plan_digest: str | None = None) -> Journal:
    """Validate a journal. With ``plan_digest``, refuses a journal written for another
    plan. A ``stop`` line (a protective stop) can only be the last line."""
    read = read_lines(path)
    path, torn = read.path, read.torn
    if torn and read.tail.startswith('{"type": "stop"'):
        raise InputError(path, f"line {len(read.lines) + 1}", "a protective stop was being "
                         "recorded when the process died: the campaign was stopped; it is not "
                         "resumed")
    lines = [ln for ln in read.lines if ln != ""]
    read = Lines(path, lines, read.tail)
    header = read.header("a campaign journal")
    if header.get("type") != "header":
        raise InputError(path, "line 1", "first line must be the journal header")
    if plan_digest is not None and header.get("plan_digest") != plan_digest:
        raise InputError(path, "plan_digest", "journal was written for another plan")
    records: list[Record] = []
    reentries: list[tuple[int, np.ndarray, bool]] = []
    remeasures: list[tuple[int, Record]] = []
    agains: list[tuple[int, Record]] = []
    via: list[Record] = []
    via_again: list[tuple[int, Record]] = []
    last, stop, stop_q = -1, None, None
    for n, line in enumerate(lines[1:], start=2):
        try:
            obj = json.loads(line)
            if stop is not None:
                raise ValueError("an entry after the protective stop")
            if isinstance(obj, dict) and obj.get("type") == "stop":
                stop = _parse_stop(obj, last)
                q = obj.get("q")
                if isinstance(q, list) and len(q) == 6 and all(
                        isinstance(x, (int, float)) and np.isfinite(x) for x in q):
                    stop_q = np.array(q, dtype=float)  # where the arm was stopped
                continue
            if isinstance(obj, dict) and obj.get("type") == "reentry":  # back onto the plan
                q = np.array(obj.get("q"), dtype=float)
                if q.shape != (6,) or not np.all(np.isfinite(q)):
                    raise ValueError("a reentry line needs q (6 finite numbers)")
                reentries.append((last, q, bool(obj.get("read"))))
                if "position" in obj:
                    via.append(_parse_via(obj, last))
                continue
            if isinstance(obj, dict) and obj.get("type") == "via_again":
                i = obj.get("i")
                if obj.get("m") != last or isinstance(i, bool) or not isinstance(i, int) or \
                        not 0 <= i < len(via):
                    raise ValueError("a via_again line needs m (the last command) and i (a "
                                     "via reading before it)")
                rec = _parse_via(obj, via[i].knot)
                if np.abs(rec.q - via[i].q).max() > 1e-12:
                    raise ValueError(f"via reading {i} measured again is not of its joints")
                via_again.append((i, rec))
                continue
            if isinstance(obj, dict) and obj.get("type") in ("remeasure", "again"):
                kind, i = obj["type"], obj.get("i")  # a reading measured again / read again
                if obj.get("m") != last or last != header.get("commands", 0) - 1 or \
                        isinstance(i, bool) or not isinstance(i, int) or not 0 <= i:
                    raise ValueError(f"a {kind} line needs m (the plan's last command) and "
                                     "i (a reading of the fit's)")
                rec = _parse_record(obj)
                was = records[i] if i < len(records) else None  # else a probe's (readings)
                if was is not None and ((rec.role, rec.knot) != (was.role, was.knot) or
                                        np.abs(rec.q - was.q).max() > 1e-12):
                    raise ValueError(f"the {kind} of reading {i} is not of its knot")
                (remeasures if kind == "remeasure" else agains).append((i, rec))
                continue
            if not isinstance(obj, dict) or obj.get("type") not in ("move", "obs"):
                raise ValueError("unknown line type")
            m = obj["m"]
            if not isinstance(m, int) or m != last + 1:
                raise ValueError(f"command index {m} out of sequence (expected {last + 1})")
            if obj["type"] == "obs":
                if obj.get("i") != len(records):
                    raise ValueError("observation index out of sequence")
                records.append(_parse_record(obj))
            elif "position" in obj:
                via.append(_parse_via(obj, m))
        except (json.JSONDecodeError, KeyError, TypeError, ValueError, SafelearnError) as exc:
            raise InputError(path, f"line {n}", f"malformed entry ({exc})") from None
        last = m
    return Journal(header, records, last, torn, stop, reentries, stop_q, remeasures, agains,
                   via, via_again)


def _parse_via(obj: dict, m: int) -> Record:
    """A reading that is no learning observation (role ``via``, knot the command ``m``)."""
    return _parse_record({**obj, "role": VIA, "knot": m}, (VIA,))


def _parse_stop(obj: dict, last: int) -> Stop:
    f = Fields(obj, None)

    def num(key: str) -> float:  # null: the reading was not a number
        return float("nan") if obj.get(key, 0) is None else f.number(key)

    stop = Stop(command=int(f.number("command")), reason=f.string("reason"),
                deviation_mm=num("deviation_mm"), bound_mm=f.number("bound_mm", low=0),
                deviation_rad=num("deviation_rad"), bound_rad=f.number("bound_rad", low=0))
    if stop.command != last + 1:
        raise ValueError(f"the stop is at command {stop.command}, after command {last}")
    return stop


def _parse_record(obj: dict, roles: tuple[str, ...] = ROLES) -> Record:
    if obj["role"] not in roles or not isinstance(obj["knot"], int):
        raise ValueError("bad role or knot")
    q = np.array(obj["q"], dtype=float)
    pos = np.array(obj["position"], dtype=float)
    rot = np.array(obj["rotation"], dtype=float)
    if q.shape != (6,) or pos.shape != (3,) or rot.shape != (9,):
        raise ValueError("q, position, rotation must have 6, 3, 9 numbers")
    if not (np.all(np.isfinite(q)) and np.all(np.isfinite(pos)) and np.all(np.isfinite(rot))):
        raise ValueError("non-finite numbers")
    return Record(obj["role"], obj["knot"], q, pos, rot.reshape(3, 3))


def execute_plan(arm: Arm, plan: TraversalPlan, run_dir: str | Path, resume: bool = False,
                 progress: Callable[[int, int], None] | None = None,
                 run_info: dict | None = None, accept_changes: bool = False,
                 model: CollisionModel | None = None, robot: Robot | None = None,
                 ) -> list[Record]:
    """Send the plan's commands to ``arm`` in order, journaling each; returns the records.

    Every reading (via points too) is checked against the plan's envelope before the
    next command is sent (safety/monitor.py): one outside it is a protective stop, a
    ``stop`` line closes the journal and :class:`ProtectiveStop` is raised. A fresh
    campaign needs the arm at the plan's home (or at an unknown position of a freshly
    started simulator): its first command is home, so the first reading is taken before
    the arm moves. A reading that is not finite, not a rotation, or of other joints than
    commanded is a protective stop too. A stopped journal is not resumed.

    ``run_info`` (JSON, e.g. the simulated drift's digest, noise and seed) is written in
    the journal's header; a resume with other ``run_info`` is refused unless
    ``accept_changes``. A resume first reads where the arm is (``arm.read()``, checked
    against the envelope like any reading); an arm away from the journal's last pose is
    brought back to it along a motion certified with ``model`` (straight, or an OMPL
    detour), journaled as ``reentry`` lines, before the plan goes on.

    ``robot``: the robot the plan was made for and readings are predicted by, when it is
    not the arm's nominal one (the probe's calibrated robot, probe.py).
    """
    robot = arm.robot if robot is None else robot
    check_plan(plan, robot.digest())
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    path = run_dir / JOURNAL
    digest = plan.digest()
    records: list[Record] = []
    start = 0
    if (run_dir / STOPPED).exists():
        raise SafelearnError(f"{run_dir / STOPPED}: the campaign was stopped; it is not "
                             "resumed: find out why, then start a new run")
    if resume and path.exists():
        journal = read_journal(path, digest)
        if journal.stop is not None:
            raise SafelearnError(f"{path}: the campaign was stopped ({journal.stop.text()}); "
                                 "it is not resumed: find out why, then start a new run")
        records, last = journal.readings(), journal.last
        _check_run(path, journal.header.get("run"), run_info, accept_changes)
        if journal.torn:  # drop the torn line before appending
            read_lines(path).repair()
        start = last + 1
        if last >= 0:
            with open(path, "a", encoding="utf-8") as fh:
                _reenter(arm, plan, last, model, fh, robot)
    else:
        if path.exists():
            raise SafelearnError(f"{path} exists: use --resume to continue it, or another --out")
        q0 = getattr(arm, "q", None)
        if q0 is not None and np.abs(np.asarray(q0) - plan.commands[0]).max() > 1e-9:
            raise UnsafePlan("the arm is not at the plan's home pose; move it there first")
        header = {"type": "header", "format": "safelearn-journal", "version": 2,
                  "robot": plan.robot_name, "robot_digest": plan.robot_digest,
                  "scene": plan.scene_name, "plan_digest": digest,
                  "commands": len(plan.commands), "samples": len(plan.samples)}
        if run_info is not None:
            header["run"] = run_info
        with open(path, "w", encoding="utf-8") as fh:
            append_text(fh, json.dumps(header) + "\n")
    with open(path, "a", encoding="utf-8") as fh:
        for m in range(start, len(plan.commands)):
            obs = arm.move(plan.commands[m])
            deviation = _watch(plan, robot, obs, plan.commands[m])
            if not deviation.inside:
                _stop(fh, m, deviation, obs)
            k = int(plan.sample_of[m])
            rec = Record.of(plan.samples[k], obs) if k >= 0 else None
            append_text(fh, _line(m, len(records) if rec else None, rec, obs=obs))
            if rec is not None:
                records.append(rec)
            if progress is not None:
                progress(m + 1, len(plan.commands))
    return records


def _check_run(path: Path, was: dict | None, now: dict | None, accept: bool) -> None:
    """Refuse to resume a journal with another simulated arm, noise or seed than it was
    written with (unless told to accept the change)."""
    if accept or was is None or now is None or was == now:
        return
    diff = [f"{k} {was.get(k)!r} (now {now.get(k)!r})" for k in sorted(set(was) | set(now))
            if was.get(k) != now.get(k)]
    raise InputError(path, "header.run", f"the journal was written with {', '.join(diff)}: "
                     "resume with the same, or accept the change explicitly")


def _reenter(arm: Arm, plan: TraversalPlan, last: int, model: CollisionModel | None,
             fh: TextIO, robot: Robot, target: np.ndarray | None = None) -> None:
    """Read where the arm is; bring it to ``target`` (default: the journal's last pose,
    command ``last``) along a certified motion when it is elsewhere. Readings are watched
    as always."""
    target = plan.commands[last] if target is None else target
    obs = arm.read()
    deviation = _watch(plan, robot, obs, obs.q)
    if not deviation.inside:
        _stop(fh, last + 1, deviation, obs)
    if np.abs(obs.q - target).max() <= 1e-9:
        return
    if model is None:
        raise UnsafePlan("the arm is not where the journal left it, and there is no collision "
                         "model to certify a motion back")
    check = model.validate_segment(obs.q, target)
    # plan_detour returns only waypoints whose straight pieces are certified free
    path = [obs.q, target] if check.free else plan_detour(model, obs.q, target, plan.seed)
    append_text(fh, json.dumps({"type": "reentry", "q": _floats(obs.q), "read": True,
                                **_reading(obs)}) + "\n")
    off_plan = getattr(arm, "off_plan", None)  # a simulated arm keeps its noise stream
    with off_plan() if off_plan else nullcontext():
        for q in path[1:]:
            reading = arm.move(q)
            append_text(fh, json.dumps({"type": "reentry", **_reading(reading),
                                        "q": _floats(q)}) + "\n")  # as commanded
            deviation = _watch(plan, robot, reading, q)
            if not deviation.inside:
                _stop(fh, last + 1, deviation, reading)


def remeasure(arm: Arm, plan: TraversalPlan, run_dir: str | Path, index: int,
              model: CollisionModel, robot: Robot | None = None,
              extra: list[Record] | None = None, kind: str = "remeasure") -> Record:
    """Measure reading ``index`` of a finished campaign again (of its readings, then the
    ``extra`` ones the fit took from the probe, then those read again: Journal.readings):
    the arm is read, brought to the reading's joints along a motion certified with
    ``model`` (straight or an OMPL detour, journaled as ``reentry`` lines), and read there
    once more (a movement); the new reading is watched like any other and journaled as a
    ``remeasure`` line (it replaces the old one), or with ``kind`` ``again`` as an
    ``again`` line (it is added to the fit's), or with ``kind`` ``via_again``: ``index``
    is of the journal's via readings (Journal.via), measured again as a ``via_again``
    line (it replaces the old one). Its noise comes from a stream of its own (the plan's
    readings keep theirs)."""
    if kind not in ("remeasure", "again", "via_again"):
        raise SafelearnError(f"kind must be 'remeasure', 'again' or 'via_again', got {kind!r}")
    robot = arm.robot if robot is None else robot
    path = Path(run_dir) / JOURNAL
    journal = read_journal(path, plan.digest())
    if journal.stop is not None or journal.last != len(plan.commands) - 1:
        raise SafelearnError(f"{path}: a reading is measured again only after the whole plan")
    was = (journal.via if kind == "via_again" else
           journal.readings([] if extra is None else extra))[index]
    off_plan = getattr(arm, "off_plan", None)
    with open(path, "a", encoding="utf-8") as fh:
        _reenter(arm, plan, journal.last, model, fh, robot, target=was.q)
        with off_plan() if off_plan else nullcontext():
            obs = arm.move(was.q)
        deviation = _watch(plan, robot, obs, was.q)
        if not deviation.inside:
            _stop(fh, journal.last + 1, deviation, obs)
        rec = Record.of(Sample(was.role, was.knot, was.q), obs)
        append_text(fh, _line(journal.last, index, rec, kind))
    return rec


def _watch(plan: TraversalPlan, robot: Robot, obs: Observation, commanded: np.ndarray,
           ) -> Deviation:
    """The reading against the plan's envelope around ``robot``'s prediction; a check that
    cannot be made is outside."""
    try:
        return plan.envelope.check(robot, obs, commanded)
    except Exception as exc:  # noqa: BLE001 - any doubt about a reading stops the arm
        return Deviation(False, np.nan, plan.envelope.position_m, np.nan,
                         plan.envelope.orientation_rad,
                         f"the reading could not be checked ({type(exc).__name__})")


def _stop(fh: TextIO, m: int, deviation: Deviation, obs: Observation) -> NoReturn:
    """Record the stop durably (a STOPPED file, then the journal's last line), then stop.
    The arm receives nothing more whatever happens while recording."""
    stop = Stop.of(m, deviation)
    line = {"type": "stop", **stop.to_json(), "q": _safe_floats(obs.q),
            "position": _safe_floats(obs.position),
            "rotation": _safe_floats(np.asarray(obs.rotation).ravel())}
    try:
        write_atomic(Path(fh.name).with_name(STOPPED), json.dumps(line) + "\n")
        append_text(fh, json.dumps(line) + "\n")
    finally:
        raise ProtectiveStop(stop)


def _safe_floats(a: np.ndarray) -> list[float | None]:
    """Numbers for JSON: a non-finite value (a broken reading) is written as null."""
    try:
        return [float(x) if np.isfinite(x) else None for x in np.asarray(a, float).ravel()]
    except (TypeError, ValueError):
        return []


def _floats(a: np.ndarray) -> list[float]:
    return [float(x) for x in a]


def _reading(obs: Observation | Record | None) -> dict:
    """The journal's fields of a reading (an observation, or a record's): its joints,
    position and rotation ({} without one)."""
    if obs is None:
        return {}
    return {"q": _floats(obs.q), "position": _floats(obs.position),
            "rotation": _floats(np.asarray(obs.rotation).ravel())}


