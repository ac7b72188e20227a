"""Append-only JSON-lines journals: the one file type of the campaign's, operate's and the
studies' journals.

A journal is a header line, then one line per entry, each written whole, flushed and
fsync'ed before the work goes on, so that a crash loses at most the line being written.
A last line without its newline is *torn* (its write did not finish); what each journal
makes of it (dropped, kept when it is whole, or refused) is its reader's choice, and
:meth:`Lines.repair` cuts it off (or ends it) so that appends start on a fresh line. The
header is checked by each reader (its ``format`` and the digests it names).
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any, TextIO

from .errors import InputError
from .fileio import read_text, write_atomic


@dataclass(frozen=True)
class Lines:
    """The lines of a journal file: ``lines`` the complete ones (each was ended by a
    newline, without it), ``tail`` what follows the last newline ('' unless the last write
    did not finish)."""

    path: Path
    lines: list[str]
    tail: str

    @property
    def torn(self) -> bool:
        return self.tail != ""

    def header(self, what: str) -> dict[str, Any]:
        """The first line as a JSON object, or InputError saying the file is not ``what``."""
        if not self.lines:
            raise InputError(self.path, None, f"empty journal (no header): not {what}")
        try:
            head = json.loads(self.lines[0])
        except json.JSONDecodeError:
            raise InputError(self.path, "line 1", f"not {what} (its first line is not "
                             "JSON)") from None
        if not isinstance(head, dict):
            raise InputError(self.path, "line 1", f"not {what} (its first line is not a "
                             "JSON object)")
        return head

    def repair(self, keep_tail: bool = False) -> None:
        """Make the file end on a newline: cut the torn tail off, or with ``keep_tail`` (a
        tail that is a whole entry whose newline was not written) end it."""
        if not self.torn:
            return
        if keep_tail:
            with open(self.path, "a", encoding="utf-8") as fh:
                append_text(fh, "\n")
            return
        size = self.path.stat().st_size
        with open(self.path, "r+b") as fh:
            fh.truncate(size - len(self.tail.encode("utf-8")))
            fh.flush()
            os.fsync(fh.fileno())


def read_lines(path: str | Path) -> Lines:
    """The journal at ``path`` split into its complete lines and its torn tail (InputError
    if it is missing, not a file or not UTF-8). Unlike a user's input file it has no size
    limit (months of work make a long journal) and may be empty (cut before its header)."""
    path = Path(path)
    lines = read_text(path, limit=False, empty=True).split("\n")
    return Lines(path, lines[:-1], lines[-1])


def write_header(path: str | Path, header: dict[str, Any]) -> None:
    """A new journal at ``path`` holding ``header`` only (written atomically)."""
    write_atomic(path, json.dumps(header) + "\n")


def append_text(fh: TextIO, text: str) -> None:
    """Write ``text`` (whole lines) to the open journal, flush and fsync it."""
    fh.write(text)
    fh.flush()
    os.fsync(fh.fileno())


class Appender:
    """An open journal that entries are appended to, each one line, fsync'ed (a context
    manager; ``close`` when used without ``with``)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.fh: TextIO = open(self.path, "a", encoding="utf-8")  # noqa: SIM115 - closed by close

    def write(self, entry: dict[str, Any]) -> None:
        append_text(self.fh, json.dumps(entry) + "\n")

    def close(self) -> None:
        self.fh.close()

    def __enter__(self) -> Appender:
        return self

    def __exit__(self, kind: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()
