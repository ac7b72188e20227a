"""Faults rehearsed on a simulated arm (``--fault SPEC``, repeatable).

    outlier:CMD:DX,DY,DZ[:RX,RY,RZ]
                           the reading of movement CMD is off by (DX, DY, DZ) mm and, with
                           RX,RY,RZ, its orientation turned by that rotation vector (rad, in
                           the base frame)
    slip:CMD:JOINT:DEG     from movement CMD on, joint JOINT (1-6) really sits DEG off the
                           command (an encoder slip); readings report the command
    stall:CMD              the arm does not answer at movement CMD (nothing moves)
    grow:CMD:LINK:MM       from movement CMD on, link LINK's d (DH, 1-6) is MM longer: the
                           arm's geometry changes silently during the campaign (after the
                           probe, say), as no resume with --accept-changes would tell

CMD counts the movements of this run from 0: the probe's first (RUN_DIR/probe/), then the
campaign's (without the probe, or with --plan, the command index of a fresh campaign).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from dataclasses import replace as dc_replace
from typing import TYPE_CHECKING, Any

import numpy as np
from scipy.spatial.transform import Rotation

from ..arm import Observation
from ..deformation import Deformation
from ..errors import InputError, SafetyStop
from ..robot import DEG, MM, N_JOINTS

if TYPE_CHECKING:
    from .arm import SimulatedArm

KINDS = ("outlier", "slip", "stall", "grow")


class ArmStalled(SafetyStop):
    """The arm did not answer a command: nothing more is sent (the CLI exits 3); the
    campaign can be resumed later."""


@dataclass(frozen=True)
class Fault:
    """One fault: ``kind``, the movement ``at`` which it starts, and its ``value``: the
    reading offset (3,) m (outlier), the joint offset (6,) rad (slip) or the links' d change
    (6,) m (grow); ``turn`` (3,) rad:
    an outlier's rotation vector (base frame), applied to the reading's orientation."""

    kind: str
    at: int
    value: np.ndarray
    turn: np.ndarray = field(default_factory=lambda: np.zeros(3))


def parse_fault(spec: str) -> Fault:
    """``outlier:CMD:DX,DY,DZ[:RX,RY,RZ]`` | ``slip:CMD:JOINT:DEG`` | ``stall:CMD`` |
    ``grow:CMD:LINK:MM`` (see the module)."""
    parts = spec.split(":")
    kind = parts[0]
    shapes = {"outlier": (3, 4), "slip": (4,), "stall": (2,), "grow": (4,)}
    if kind not in KINDS or len(parts) not in shapes[kind]:
        raise InputError(None, "--fault", f"{spec!r}: expected outlier:CMD:DX,DY,DZ (mm) "
                         "[:RX,RY,RZ (rad)], slip:CMD:JOINT:DEG, stall:CMD or "
                         "grow:CMD:LINK:MM")
    turn = np.zeros(3)
    try:
        at = int(parts[1])
        if at < 0:
            raise ValueError
        if kind == "outlier":
            value = np.array([float(x) for x in parts[2].split(",")]) * MM
            if len(parts) == 4:
                turn = np.array([float(x) for x in parts[3].split(",")])
            if value.shape != (3,) or turn.shape != (3,) or not np.all(np.isfinite(value)) \
                    or not np.all(np.isfinite(turn)) or np.linalg.norm(turn) >= np.pi:
                raise ValueError
        elif kind in ("slip", "grow"):
            joint, amount = int(parts[2]), float(parts[3])
            if not 1 <= joint <= N_JOINTS or not np.isfinite(amount) or \
                    (kind == "grow" and abs(amount) > 1000):
                raise ValueError
            value = np.zeros(N_JOINTS)
            value[joint - 1] = amount * (DEG if kind == "slip" else MM)
        else:
            value = np.zeros(0)
    except ValueError:
        raise InputError(None, "--fault", f"{spec!r}: CMD must be a movement index >= 0, "
                         "offsets finite numbers (a rotation under pi rad), JOINT and LINK "
                         "1..6, a growth under 1000 mm") from None
    return Fault(kind, at, value, turn)


def stalled(faults: list[Fault], k: int) -> bool:
    """Does the arm fail to answer movement ``k``?"""
    return any(f.kind == "stall" and f.at == k for f in faults)


def slip(faults: list[Fault], k: int) -> np.ndarray:
    """How far the joints really sit off the command at movement ``k`` (6,) rad."""
    return sum((f.value for f in faults if f.kind == "slip" and k >= f.at),
               np.zeros(N_JOINTS))


def reading_offset(faults: list[Fault], k: int) -> np.ndarray:
    """How far the reading of movement ``k`` is off (3,) m."""
    return sum((f.value for f in faults if f.kind == "outlier" and f.at == k), np.zeros(3))


def reading_turn(faults: list[Fault], k: int) -> np.ndarray:
    """The rotation (3, 3) the reading of movement ``k``'s orientation is turned by (base
    frame: reading = turn @ true)."""
    vec = sum((f.turn for f in faults if f.kind == "outlier" and f.at == k), np.zeros(3))
    return Rotation.from_rotvec(vec).as_matrix()


def acting(faults: list[Fault], k: int) -> bool:
    """Does any fault act on movement ``k`` (a stall or an outlier there, a slip or a
    growth since)?"""
    return stalled(faults, k) or any(f.kind == "outlier" and f.at == k
                                     or f.kind in ("slip", "grow") and k >= f.at
                                     for f in faults)


class FaultyArm:
    """An arm (simulated) with faults injected; everything else is the inner arm's."""

    def __init__(self, arm: SimulatedArm, faults: list[Fault]) -> None:
        self.arm, self.faults = arm, list(faults)
        self.robot = arm.robot
        self._commanded: np.ndarray | None = None  # the joints last commanded (move)
        self._base = arm.deformation  # the drift before any grow fault
        self._grown = np.zeros(N_JOINTS)

    def __getattr__(self, name: str) -> Any:  # the inner arm's: movements, q, read, off_plan, ...
        return getattr(self.arm, name)

    def _grow(self, k: int) -> None:
        """From movement ``k`` on, the links' d of every grow fault started by then (the
        simulated arm's drift changed once, when the first such movement comes)."""
        dd = sum((f.value for f in self.faults if f.kind == "grow" and k >= f.at),
                 np.zeros(N_JOINTS))
        if not np.any(dd) or np.array_equal(dd, self._grown):
            return
        self._grown = dd
        drift = Deformation() if self._base is None else self._base
        self.arm.change_drift(dc_replace(drift, dd=np.asarray(drift.dd, float) + dd,
                                         source=None))

    def move(self, q: np.ndarray) -> Observation:
        k = self.arm.movements
        self._grow(k)
        if stalled(self.faults, k):
            raise ArmStalled(f"the arm did not answer command {k}: nothing more was sent "
                             "(resume when it answers)")
        q = np.asarray(q, dtype=float)
        real = np.clip(q + slip(self.faults, k), self.robot.lower, self.robot.upper)
        obs = self.arm.move(real)
        self._commanded = q.copy()
        position = obs.position + reading_offset(self.faults, k)
        rotation = reading_turn(self.faults, k) @ obs.rotation
        return Observation(q=q.copy(), position=position, rotation=rotation, index=obs.index)

    def read(self) -> Observation:
        """Where the arm rests, as a real arm whose joint slipped reports it: its encoders
        read the joints it was commanded to (the slip is what they do not see), the pose
        is the true one (no reading fault: those are of a movement's reading)."""
        return self._at_rest(self.arm.read)

    def measure(self) -> Observation:
        """One more reading where the arm rests (its sensor sampled again, with its noise),
        reported as :meth:`read` reports the rest: the joints commanded, the pose of the
        joints it really went to, no reading fault."""
        return self._at_rest(self.arm.measure)

    def _at_rest(self, reading: Callable[[], Observation]) -> Observation:
        """``reading`` of the arm as it is after the last movement (a grown link grown),
        with the joints last commanded: before any movement the arm rests where it was
        put, unslipped."""
        self._grow(max(self.arm.movements - 1, 0))
        obs = reading()
        q = obs.q if self._commanded is None else self._commanded.copy()
        return Observation(q=q, position=obs.position, rotation=obs.rotation, index=obs.index)
