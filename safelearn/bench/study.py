"""Monte-Carlo studies: independent trials run in process or on Dask distributed, each
result journaled as it lands so that an interrupted study resumes where it stopped.

A study is ``fn(shared, item) -> dict`` over a list of items. ``fn`` is a module-level
function of the package (a Dask worker imports it by name), ``shared`` is what every trial
needs (JSON-able: names, options, a plan's text) and each item says what its trial varies
(JSON-able, with a unique ``"trial"`` index, its seeds drawn by :func:`trial_seed`). A
trial is a pure function of the two: results are the same, bit for bit apart from the
timings they carry, whatever runs them, in which order, on how many workers.

Where it runs (:class:`StudyOptions`): ``workers=1`` in this process without Dask;
``workers=N`` on a ``LocalCluster`` of N processes with one thread each (default: the
machine's cores); ``scheduler="tcp://HOST:8786"`` on a running cluster (``dask scheduler``
and ``dask worker ADDRESS --nthreads 1`` on the machines, each with this version of
safelearn installed).

The journal (``JOURNAL.jsonl``): a header line (the study's label and a digest over its
identity, ``shared`` or what stands for it, the items and safelearn's version), then one
line per finished trial (``{"trial": i, "result": {...}}``), flushed and fsync'ed as the
trial lands. With ``resume`` the trials it holds are kept and only the others run (a torn
last line is dropped); a journal of another study is refused. Without ``resume`` an
existing journal is moved aside to ``JOURNAL.jsonl.previous`` and the study starts afresh.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .. import __version__
from ..errors import InputError, SafelearnError
from ..journal import Appender, read_lines, write_header

if TYPE_CHECKING:
    from distributed import Client, Future, LocalCluster
    from threadpoolctl import threadpool_limits


@dataclass(frozen=True)
class StudyOptions:
    """Where and how a study runs: ``workers`` (None: the machine's cores; 1: in this
    process), ``scheduler`` (address of a running Dask cluster; then ``workers`` is
    ignored), the study's master ``seed`` and ``resume`` (continue its journal)."""

    workers: int | None = None
    scheduler: str | None = None
    seed: int = 0
    resume: bool = False

    def where(self) -> str:
        if self.scheduler:
            return f"the Dask cluster at {self.scheduler}"
        n = self.n_workers()
        return "this process" if n == 1 else f"{n} local worker processes (Dask)"

    def n_workers(self) -> int:
        if self.workers is not None and self.workers < 1:
            raise SafelearnError(f"--workers must be at least 1, not {self.workers}")
        return self.workers or (os.cpu_count() or 1)


def trial_seed(master: int, stream: int, trial: int) -> int:
    """The seed of ``trial`` in a study of master seed ``master``; ``stream`` separates the
    random draws a trial makes for different purposes (the drift, the fault, the noise).
    Independent streams for distinct (master, stream, trial), from numpy's SeedSequence."""
    state = np.random.SeedSequence([int(master) % 2**63, int(stream), int(trial)])
    return int(state.generate_state(1, np.uint32)[0])


@lru_cache(maxsize=1)
def source_digest() -> str:
    """sha256 over safelearn's own files (its code and shipped data): two installs of one
    version but of different code are different studies."""
    root = Path(__file__).resolve().parents[1]
    h = hashlib.sha256()
    for path in sorted(root.rglob("*")):
        if path.is_file() and path.suffix in (".py", ".c", ".yaml", ".urdf"):
            h.update(str(path.relative_to(root)).encode() + b"\0" + path.read_bytes())
    return h.hexdigest()


def digest(shared: Any, items: list[dict], label: str) -> str:
    """sha256 over the study's label, safelearn's version and source, ``shared`` and the
    items."""
    blob = json.dumps([label, __version__, source_digest(), shared, items], sort_keys=True,
                      default=str)
    return hashlib.sha256(blob.encode()).hexdigest()


def _duration(s: float) -> str:
    s = max(0.0, s)
    if s < 60:
        return f"{s:.0f} s"
    if s < 3600:
        return f"{int(s // 60)} min {int(s % 60):02d} s"
    return f"{int(s // 3600)} h {int(s % 3600 // 60):02d} min"


class Journal:
    """The study's JSONL journal (module docstring)."""

    def __init__(self, path: Path, label: str, study_digest: str | None = None,
                 trials: set[int] | None = None) -> None:
        self.path, self.label, self.digest, self.trials = Path(path), label, study_digest, trials

    def read(self, repair: bool = True) -> dict[int, dict]:
        """The results it holds, by trial; refuses another study's journal or a damaged
        line (a torn last line, from an interruption mid-write, is dropped, and with
        ``repair`` cut off the file). Without a digest and trials (``check``) only the
        form is checked."""
        if self.path.stat().st_size == 0 or b"\n" not in self.path.read_bytes():
            if repair:  # empty, or cut in its header line: nothing to keep
                self.start()
            return {}
        read = read_lines(self.path)
        head = read.header("a study journal")
        if head.get("study") != self.label:
            raise InputError(self.path, "line 1", f"not a journal of the {self.label} study")
        if self.digest is not None and head.get("digest") != self.digest:
            raise InputError(self.path, "line 1", "written by a study with other options, "
                             "seed or safelearn code: run without --resume to start afresh")
        out: dict[int, dict] = {}
        for n, line in enumerate(read.lines[1:], start=2):
            try:
                row = json.loads(line)
            except json.JSONDecodeError:
                raise InputError(self.path, f"line {n}", "damaged line (not JSON)") from None
            if (not isinstance(row, dict) or not isinstance(row.get("trial"), int)
                    or (self.trials is not None and row["trial"] not in self.trials)
                    or not isinstance(row.get("result"), dict)):
                raise InputError(self.path, f"line {n}", 'expected {"trial": index of a '
                                 'trial of this study, "result": {...}}')
            if row["trial"] in out:
                raise InputError(self.path, f"line {n}", f"trial {row['trial']} journaled twice")
            out[row["trial"]] = row["result"]
        if repair:  # cut the torn tail off so that appends start on a fresh line
            read.repair()
        return out

    def start(self) -> None:
        """A new journal holding the header only."""
        write_header(self.path, {"study": self.label, "digest": self.digest,
                                 "safelearn": __version__})

    def append(self, trial: int, result: dict) -> None:
        with Appender(self.path) as fh:
            fh.write({"trial": trial, "result": result})


def check_journal(path: Path, label: str) -> None:
    """Refuse at once, before a study's set-up, a journal to resume that is not one of
    ``label``'s or is damaged (its digest is checked when the study starts)."""
    if Path(path).exists():
        Journal(path, label).read(repair=False)


def _warm(module: str) -> None:
    """Import ``module`` on a worker (its first task, so that the next start at once)."""
    import importlib

    importlib.import_module(module)


def _task(fn: Callable[[Any, Any], Any], shared: Any, item: Any) -> Any:
    """``fn(shared, item)`` with the BLAS on one thread, wherever it runs: its sums then
    come out in one order, so results are the same bit for bit in this process and on
    any worker."""
    return _chunk(fn, shared, [item])[0]


def _chunk(fn: Callable[[Any, Any], Any], shared: Any, items: list) -> list:
    """:func:`_task` over a list of items."""
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1):
        return [fn(shared, it) for it in items]


class Study:
    """Where a study's work runs, open for the study's duration (``with Study(options,
    say) as study``): the Dask cluster is started (or reached) on entry, its workers
    importing safelearn while the caller prepares (a plan, say), and closed on exit.

    ``map(fn, shared, items)`` runs independent pieces of the study's set-up (a plan's
    detours, say) and returns their results in order; ``run_trials`` the journaled
    trials (module docstring). In this process both run with the BLAS on one thread."""

    def __init__(self, options: StudyOptions, say: Callable[[str], None] = lambda _: None,
                 ) -> None:
        self.options, self.say = options, say
        self.client: Client | None = None
        self._cluster: LocalCluster | None = None
        self._limits: threadpool_limits | None = None
        self._warming: list[Future] = []
        self._scattered: dict[int, tuple[Any, Any]] = {}  # id -> (object, its future)

    @property
    def parallel(self) -> bool:
        return self.client is not None

    def __enter__(self) -> Study:
        from threadpoolctl import threadpool_limits

        self._limits = threadpool_limits(limits=1)
        if self.options.scheduler is None and self.options.n_workers() == 1:
            return self
        try:
            self._connect()
        except BaseException:
            self.__exit__(None, None, None)
            raise
        return self

    def _connect(self) -> None:
        import logging

        import dask
        from distributed import Client, LocalCluster

        # the workers' statistical profiler samples the task's stack every 10 ms under the
        # GIL: a third slower trials here, for a dashboard a study does not open
        dask.config.set({"distributed.worker.profile.enabled": False})

        if self.options.scheduler:
            try:
                self.client = Client(self.options.scheduler, timeout="20s")
            except (OSError, TimeoutError, ValueError) as exc:  # ValueError: a bad address
                raise SafelearnError(f"cannot reach the Dask scheduler at "
                                     f"{self.options.scheduler}: {exc}") from None
            if not self.client.scheduler_info().get("workers"):
                self.say(f"  no worker at {self.options.scheduler} yet: the trials wait "
                         "for one")
        else:
            self._cluster = LocalCluster(n_workers=self.options.n_workers(),
                                         threads_per_worker=1, processes=True,
                                         dashboard_address=None, silence_logs=logging.ERROR)
            self.client = Client(self._cluster)
        # the workers import safelearn now, while the caller prepares (not waited for)
        self._warming = [self.client.submit(_warm, "safelearn.app", workers=[w], pure=False)
                         for w in self.client.scheduler_info().get("workers", {})]

    def __exit__(self, *exc: object) -> None:
        try:
            if self.client is not None:
                self.client.close()
            if self._cluster is not None:
                self._cluster.close()
        finally:
            self.client = self._cluster = None
            self._warming, self._scattered = [], {}
            if self._limits is not None:
                self._limits.unregister()
                self._limits = None

    def _sent(self, shared: Any) -> Any:
        """``shared`` on every worker, sent once for as long as the study is open (a plan's
        collision model goes to many maps)."""
        assert self.client is not None  # sent only while parallel
        got = self._scattered.get(id(shared))
        if got is None or got[0] is not shared:
            # in a list: a dict given alone would be scattered as one future per key
            got = (shared, self.client.scatter([shared], broadcast=True, hash=False)[0])
            self._scattered[id(shared)] = got
        return got[1]

    @property
    def size(self) -> int:
        """The number of workers (1 in this process)."""
        if not self.parallel:
            return 1
        assert self.client is not None  # parallel
        return max(1, len(self.client.scheduler_info().get("workers", {})))

    def map(self, fn: Callable[[Any, Any], Any], shared: Any, items: list) -> list:
        """``[fn(shared, item) for item in items]``, on the workers when there are any
        (``shared`` sent to each once; the items dealt out to up to 8 tasks per worker,
        so that many small pieces do not wait on the scheduler one by one)."""
        if not self.parallel or len(items) < 2:
            return _chunk(fn, shared, items)
        assert self.client is not None  # parallel
        shared_f = self._sent(shared)
        n = min(len(items), 8 * self.size)
        chunks = [items[i::n] for i in range(n)]  # interleaved: the hard ones spread out
        futures = self.client.map(_chunk, [fn] * n, [shared_f] * n, chunks, pure=False)
        out: list = [None] * len(items)
        for i, part in enumerate(self.client.gather(futures)):
            out[i::n] = part
        return out

    def run_trials(self, fn: Callable[[Any, dict], dict], shared: Any, items: list[dict],
                   journal: Path, label: str, line: Callable[[dict], str] | None = None,
                   identity: Any = None) -> list[dict]:
        """Run ``fn(shared, item)`` for every item (module docstring); return the results
        in the items' order. ``identity`` (default ``shared``) is what the journal's
        digest is taken over: what makes two studies the same (a plan's digest, say, not
        its text with the time it took to make). ``say`` gets one line per finished trial
        (``line(result)``, or the trial's index) with trials done / total, time spent and
        time left; a trial that raises stops the study (what landed stays journaled):
        a SafelearnError as itself, anything else raised on a worker as a SafelearnError
        naming the trial, in this process as it was raised."""
        options, say = self.options, self.say
        keys = [int(it["trial"]) for it in items]
        if len(set(keys)) != len(keys):
            raise ValueError("items need distinct 'trial' indices")
        jr = Journal(journal, label,
                     digest(shared if identity is None else identity, items, label), set(keys))
        journal.parent.mkdir(parents=True, exist_ok=True)
        done: dict[int, dict] = {}
        if options.resume and journal.exists():
            done = jr.read()
            say(f"  resuming {journal}: {len(done)} of {len(items)} trials journaled")
        else:
            if journal.exists():
                os.replace(journal, journal.with_name(journal.name + ".previous"))
            jr.start()
        todo = [it for it in items if int(it["trial"]) not in done]
        total, t0, ran = len(items), time.perf_counter(), 0

        def landed(trial: int, result: dict) -> None:
            nonlocal ran
            jr.append(trial, result)
            done[trial] = result
            ran += 1
            spent = time.perf_counter() - t0
            left = spent / ran * (len(todo) - ran)
            text = line(result) if line else f"  trial {trial}"
            say(f"{text}  [{len(done)}/{total}, {_duration(spent)}"
                + (f", about {_duration(left)} left]" if ran < len(todo) else "]"))

        if todo:
            say(f"  {len(todo)} trials on {options.where()}")
            if not self.parallel:
                for it in todo:
                    landed(int(it["trial"]), _task(fn, shared, it))
            else:
                self._on_dask(fn, shared, todo, landed)
        return [done[k] for k in keys]

    def _on_dask(self, fn: Callable[[Any, dict], dict], shared: Any, todo: list[dict],
                 landed: Callable[[int, dict], None]) -> None:
        """The trials as Dask tasks; results handed to ``landed`` as they finish."""
        from distributed import as_completed

        client = self.client
        assert client is not None  # run on Dask only while parallel
        shared_f = self._sent(shared)
        futures = {client.submit(_task, fn, shared_f, it, pure=False,  # in their order
                                 priority=len(todo) - k): int(it["trial"])
                   for k, it in enumerate(todo)}
        for fut in as_completed(futures):
            trial = futures[fut]
            try:
                result = fut.result()
            except Exception as exc:  # noqa: BLE001 - a worker's failure, named
                for f in futures:
                    f.cancel()
                if isinstance(exc, SafelearnError):
                    raise
                raise SafelearnError(f"trial {trial} failed on a worker: "
                                     f"{type(exc).__name__}: {exc}") from None
            landed(trial, result)


def run_trials(fn: Callable[[Any, dict], dict], shared: Any, items: list[dict],
               journal: Path, options: StudyOptions, say: Callable[[str], None],
               label: str, line: Callable[[dict], str] | None = None,
               identity: Any = None) -> list[dict]:
    """:meth:`Study.run_trials` in a study opened for this one call."""
    with Study(options, say) as study:
        return study.run_trials(fn, shared, items, journal, label, line, identity)
