"""Progress of long work, shown on stderr: each phase announced, its counter, time spent
and time left.

A :class:`Progress` is what the use cases (app/) and the planner take as
``progress``. ``with progress.phase("campaign", total=430, unit="movements") as tick:``
is a phase and ``tick(done)`` moves its counter. A phase that lasts more than ANNOUNCE_S
announces itself: on a terminal as a tqdm bar (``campaign: |#####     | 215/430
movements [00:31<00:30]``), otherwise (a log, a pipe, CI) as a line, then a line at each
quarter with the time spent and left. Off a terminal every phase that completes ends with
one line: what it did and the time it took (one that fails leaves the word to its error).
Calling the object itself,
``progress(done, total)``, moves the current phase's counter (a function of that form is
what the planner and the campaign call after every step).
"""

from __future__ import annotations

import sys
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import NotRequired, Protocol, TextIO, TypedDict

ANNOUNCE_S = 2.0  # s: a phase this long shows itself while it runs



class Tick(Protocol):
    """A phase's counter: ``tick(done)``, or ``tick(done, total)`` when the total is
    learned on the way."""

    def __call__(self, done: int, total_now: int | None = None, /) -> None: ...

class _PhaseState(TypedDict):
    """A phase's counter: its total, what is done, the last quarter shown, and whether the
    phase is over and has announced itself."""

    total: int | None
    done: int
    quarter: int
    over: NotRequired[bool]
    announced: NotRequired[bool]


def _clock(seconds: float) -> str:
    """1 min 05 s, 42 s, 3.1 s."""
    if seconds >= 60:
        return f"{int(seconds // 60)} min {int(seconds % 60):02d} s"
    return f"{seconds:.0f} s" if seconds >= 10 else f"{seconds:.1f} s"


class Progress:
    """Phases of a long job on ``stream`` (stderr), as bars on a terminal (``tty``: None
    asks the stream) or as lines."""

    def __init__(self, stream: TextIO | None = None, tty: bool | None = None) -> None:
        self.stream = stream if stream is not None else sys.stderr
        self.tty = self.stream.isatty() if tty is None else tty
        self._tick: Callable[[int, int | None], None] | None = None

    @contextmanager
    def phase(self, title: str, total: int | None = None,
              unit: str = "steps") -> Iterator[Tick]:
        """The phase ``title`` (of ``total`` ``unit``, when known); yields ``tick(done)``.
        Announced when it lasts, its end shown with the time it took."""
        t0 = time.perf_counter()
        state: _PhaseState = {"total": total, "done": 0, "quarter": 0}
        bar = None
        timer = None
        if self.tty:
            from tqdm import tqdm

            bar = tqdm(total=total, desc=f"  {title}", unit=f" {unit}", file=self.stream,
                       leave=True, dynamic_ncols=True, mininterval=0.2, delay=ANNOUNCE_S,
                       bar_format="{desc}: {bar} {n_fmt}/{total_fmt}{unit} "
                                  "[{elapsed}<{remaining}]" if total else None)
        else:
            def announce() -> None:
                if state.get("over"):
                    return  # the phase ended as the timer fired
                n = state["total"]
                size = f" ({state['done']}/{n} {unit} so far)" if n else ""
                state["announced"] = True
                self._line(f"  {title}{size} ...")

            timer = threading.Timer(ANNOUNCE_S, announce)
            timer.daemon = True
            timer.start()

        def tick(done: int, total_now: int | None = None) -> None:
            if total_now is not None and total_now != state["total"]:
                state["total"] = total_now
                if bar is not None:
                    bar.total = total_now
                    bar.refresh()
            step = done - state["done"]
            state["done"] = done
            if bar is not None:
                bar.update(step)
                return
            n = state["total"]
            if not n:
                return
            quarter = int(4 * done / n)
            if quarter > state["quarter"] and done < n and state.get("announced"):
                state["quarter"] = quarter
                spent = time.perf_counter() - t0
                left = spent * (n - done) / max(done, 1)
                self._line(f"  {title}: {done}/{n} {unit}, {_clock(spent)}, about "
                           f"{_clock(left)} left")

        previous, self._tick = self._tick, tick
        ok = False
        try:
            yield tick
            ok = True
        finally:
            self._tick = previous
            state["over"] = True
            if timer is not None:
                timer.cancel()
            spent = _clock(time.perf_counter() - t0)
            if bar is not None:
                bar.close()
            elif ok:  # a phase that fails leaves the word to its error (one line)
                done = state["done"]
                count = f"{done}/{state['total']} {unit}, " if state["total"] else ""
                self._line(f"  {title}: done, {count}{spent}")

    def __call__(self, done: int, total: int | None = None) -> None:
        """Move the current phase's counter (outside a phase: ignored)."""
        if self._tick is not None:
            self._tick(done, total)

    def _line(self, text: str) -> None:
        self.stream.write(text + "\n")
        self.stream.flush()


@contextmanager
def phase(progress: object, title: str, total: int | None = None,
          unit: str = "steps") -> Iterator[Tick]:
    """``progress.phase(...)`` when ``progress`` is a Progress; otherwise (None, or a plain
    ``f(done, total)``) a phase that shows nothing and passes the counter on to it."""
    if isinstance(progress, Progress):
        with progress.phase(title, total, unit) as shown:
            yield shown
        return

    def tick(done: int, total_now: int | None = None) -> None:
        if callable(progress):
            progress(done, total_now if total_now is not None else total)

    yield tick
