"""The one exception family of safelearn.

Every error a user can act on is a :class:`SafelearnError`; the CLI prints its
message on one line and exits 2. Anything else escaping the CLI is a bug.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any, Protocol


class Stop(Protocol):
    """What an error knows of a protective stop (safety.monitor.Stop): its text."""

    def text(self) -> str: ...


class SafelearnError(Exception):
    """Base class of all errors a user can act on."""

    def __reduce__(self) -> tuple[Callable[..., SafelearnError], tuple[Any, ...]]:
        """Pickled as its class, message and attributes (the subclasses' own ``__init__``
        arguments differ): an error raised on a study's worker arrives as itself."""
        return (_rebuilt, (type(self), str(self), dict(self.__dict__)))


def _rebuilt(cls: type[SafelearnError], message: str, state: dict[str, Any]) -> SafelearnError:
    exc = cls.__new__(cls)
    Exception.__init__(exc, message)
    exc.__dict__.update(state)
    return exc


class InputError(SafelearnError):
    """A file or argument is malformed.

    Attributes name the file (``path``) and the offending ``field`` so that the
    message can say exactly what to fix.
    """

    def __init__(self, path: str | Path | None, field: str | None, problem: str) -> None:
        self.path = None if path is None else str(path)
        self.field = field
        self.problem = problem
        where = self.path or "<input>"
        if field:
            where = f"{where}: {field}"
        super().__init__(f"{where}: {problem}")


class NotSphericalWrist(SafelearnError):
    """The last three joint axes of an arm do not cross at one point."""


class OutsideJointLimits(SafelearnError):
    """A commanded joint vector leaves the hardware limits."""

    def __init__(self, joint: int, value: float, lower: float, upper: float) -> None:
        self.joint, self.value, self.lower, self.upper = joint, value, lower, upper
        super().__init__(
            f"joint {joint + 1} = {value:.6g} rad is outside the hardware limits "
            f"[{lower:.6g}, {upper:.6g}] rad"
        )


class InvalidMotion(SafelearnError):
    """A motion command is malformed (wrong shape, NaN, ...)."""


class FitError(SafelearnError):
    """A model cannot be fitted from the data given (e.g. under-determined)."""


class SafetyStop(SafelearnError):
    """The arm's safety was at stake: the CLI exits 3 (not 2, bad input)."""


class SafetyViolation(SafetyStop):
    """The simulated real arm came within a margin: the run is reported, not trusted.
    ``summary`` is what the run wrote."""

    def __init__(self, message: str, summary: object = None) -> None:
        self.summary = summary
        super().__init__(message)


class ProtectiveStop(SafetyStop):
    """A reading disproved the belief the motions were certified with: the arm was stopped
    before the next command. ``stop`` (a :class:`~safelearn.safety.monitor.Stop`) says
    where and by how much; ``summary`` is what the run wrote; ``also``: what else the run
    found (the simulated real arm inside a margin before the stop), said after the stop.
    The CLI exits 3."""

    def __init__(self, stop: Stop, summary: object = None, also: str = "") -> None:
        self.stop = stop
        self.summary = summary
        super().__init__(stop.text() + (f"; {also}" if also else ""))


class NoisierThanDeclared(SafetyStop):
    """The readings show more noise than the scene declares for its sensor (the margins
    and the watches allow for the declared noise): nothing is learned from them. When it
    is raised out of a campaign, the CLI exits 3."""


class ModelDisagrees(SafetyStop):
    """A reading the arm returned that is no learning observation (a via point's, home at
    the end) disagrees with the learned model, measured again too: the arm is not what
    the model says (it changed during the campaign). Nothing is learned; the CLI exits 3."""


class OutlierReading(SafetyStop):
    """A reading disagrees with all the others (leave-one-out): nothing is learned from it
    before it is measured again. ``knot`` (its grid index), ``role`` (``theta``: a
    theta-grid reading; ``nu``: a nu-grid reading; ``theta0``: a reading at theta0 that
    Delta-X is fitted from; ``validation``: a validation pose's), ``record`` (its index in
    the campaign's records), ``residual_m`` and ``threshold_m`` say which and by how much,
    in ``unit`` (``m``: its position; ``rad``: its orientation, the figures then in rad);
    ``flagged`` the records of every reading beyond its threshold, worst first. When it
    is raised out of a campaign, the CLI exits 3."""

    def __init__(self, knot: int, residual_m: float, threshold_m: float, record: int = -1,
                 role: str = "theta", why: str = "measure it again before learning from it",
                 flagged: list[int] | None = None, unit: str = "m") -> None:
        self.knot, self.residual_m, self.threshold_m = knot, residual_m, threshold_m
        self.record, self.role, self.unit = record, role, unit
        self.flagged = [record] if flagged is None else list(flagged)
        what = f"{role} knot {knot}" if role in ("theta", "nu") else f"{role} reading {record}"
        if unit == "rad":
            by = (f"in orientation by {residual_m:.3g} rad (leave-one-out), more than the "
                  f"{threshold_m:.3g} rad")
        else:
            by = (f"by {residual_m * 1e3:.3g} mm (leave-one-out), more than the "
                  f"{threshold_m * 1e3:.3g} mm")
        super().__init__(f"the reading of {what} disagrees with the others {by} its noise "
                         f"allows: {why}")
