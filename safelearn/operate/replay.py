"""The run's journal (OPS_DIR/journal.jsonl) and the simulated arm behind it: movements
journaled earlier are replayed with their readings, the others made and journaled."""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ..arm import Observation, mean_observation
from ..errors import InputError, SafelearnError
from ..journal import Appender, read_lines, write_header
from ..rundir import STOPPED
from ..sim.arm import SimulatedArm
from ..sim.faults import Fault, FaultyArm
from .options import FORMAT


class OpsJournal:
    """The movements of a run (OPS_DIR/journal.jsonl): a header, then one line per movement
    ``{m, q, position, rotation}``, each fsync'ed before the next command; a movement whose
    watch took the mean of several readings at rest also holds the others, ``rest``: a
    list of ``[x, y, z, r00, ..., r22]`` (m; the rotation row-major), in the order read."""

    def __init__(self, path: Path, header: dict, resume: bool) -> None:
        self.path = path
        self.lines: list[dict] = []
        if path.exists() and not resume:
            raise SafelearnError(f"{path.parent} already holds a run: continue it with "
                                 "--resume, or give another --out")
        if (path.parent / STOPPED).exists():
            raise SafelearnError(f"{path.parent}: the run was stopped (see {STOPPED}); it is "
                                 "not resumed")
        if path.exists():
            self.lines = self._read(header)
        else:
            write_header(path, header)
        self.file = Appender(path)

    def _read(self, header: dict) -> list[dict]:
        read = read_lines(self.path)
        if not read.lines:  # cut in its header: nothing of the run was made
            write_header(self.path, header)
            return []
        body = read.lines + ([read.tail] if read.torn else [])
        head = read.header(f"a {FORMAT} journal")
        if head.get("format") != FORMAT:
            raise InputError(self.path, "line 1", f"not a {FORMAT} journal")
        if head.get("version") != header["version"]:
            raise InputError(self.path, "header.version", f"a journal of version "
                             f"{head.get('version')}, this safelearn writes version "
                             f"{header['version']} (a waypoint's readings at rest): it is not "
                             "resumed, start the run again with another --out")
        for key in ("model", "run"):
            if head.get(key) != header[key]:
                raise InputError(self.path, f"header.{key}", "the journal was written for "
                                 f"another {key} than the one given: resume with the same")
        out: list[dict[str, np.ndarray]] = []
        for i, row in enumerate(body[1:], start=2):
            last = i == len(body)
            try:
                obj = json.loads(row)
                q = np.array(obj["q"], float).reshape(6)
                pos = np.array(obj["position"], float).reshape(3)
                rot = np.array(obj["rotation"], float).reshape(3, 3)
                rest = np.array(obj.get("rest", []), float).reshape(-1, 12)
                if obj["m"] != len(out) or not (np.isfinite(q).all() and np.isfinite(pos).all()
                                                and np.isfinite(rot).all()
                                                and np.isfinite(rest).all()):
                    raise ValueError
            except (ValueError, KeyError, TypeError, json.JSONDecodeError):
                if last and read.torn:  # the last line was being written: it never happened
                    break
                raise InputError(self.path, f"line {i}", "not a movement line of this "
                                 "journal (damaged): it is refused") from None
            out.append({"q": q, "position": pos, "rotation": rot, "rest": rest})
        # a torn tail whole but for its newline is kept; else it is cut off
        read.repair(keep_tail=len(out) + 1 == len(body))
        return out

    def append(self, m: int, obs: Observation, rest: Sequence[Observation] = ()) -> None:
        """Movement ``m``'s line: its reading ``obs`` and the ``rest`` read after it."""
        line = {"m": m, "q": [float(x) for x in obs.q],
                "position": [float(x) for x in obs.position],
                "rotation": [float(x) for x in np.asarray(obs.rotation).ravel()]}
        if rest:
            line["rest"] = [[float(x) for x in np.concatenate([r.position,
                                                               np.ravel(r.rotation)])]
                            for r in rest]
        self.file.write(line)

    def close(self) -> None:
        self.file.close()


class ReplayArm:
    """The simulated arm behind the journal: movements journaled earlier are replayed (their
    readings the journal's), the others made and journaled."""

    def __init__(self, sim: SimulatedArm, faults: list[Fault], journal: OpsJournal) -> None:
        self.sim, self.journal = sim, journal
        self.arm = FaultyArm(sim, faults) if faults else sim
        #: the readings of the last movement (its own, then those at rest), each checked
        #: against the others (operate.motions) before their mean is
        self.readings: list[Observation] = []

    @property
    def movements(self) -> int:
        return self.sim.movements

    def move(self, q: np.ndarray, reads: int = 1) -> Observation:
        """Move to ``q`` (6,) rad and read; with ``reads`` > 1 read reads - 1 times more at
        rest: -> the mean of the readings (arm.mean_observation), all of them journaled
        in the movement's line before the next command."""
        k = self.sim.movements
        if k < len(self.journal.lines):
            rec = self.journal.lines[k]
            if np.abs(rec["q"] - q).max() > 1e-9 or len(rec["rest"]) != reads - 1:
                raise InputError(self.journal.path, f"line {k + 2}", f"movement {k} went to "
                                 "other joints or was read another number of times than "
                                 "this run commands: the journal is of another run")
            self.sim.replay(q)
            self.sim.skip(reads - 1)  # the noise stream goes on as if read now
            q = np.asarray(q, float).copy()
            self.readings = [Observation(q, rec["position"], rec["rotation"], k)] + [
                Observation(q, r[:3], r[3:].reshape(3, 3), k) for r in rec["rest"]]
            return mean_observation(self.readings)
        obs = self.arm.move(q)
        rest = [self.arm.measure() for _ in range(reads - 1)]
        self.journal.append(k, obs, rest)
        self.readings = [obs, *rest]
        return mean_observation(self.readings)
