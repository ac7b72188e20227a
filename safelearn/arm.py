"""The ``Arm`` protocol (what a real driver implements) and observations.

The controller sees an arm only through this protocol; the simulated one is
``sim.arm.SimulatedArm``."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from .errors import InvalidMotion, OutsideJointLimits
from .robot import N_JOINTS, Robot


@dataclass(frozen=True, eq=False)
class Observation:
    """What the arm reports after one movement.

    ``q`` (6,) rad: the commanded joints; ``position`` (3,) m: tool point in the
    base frame; ``rotation`` (3, 3): tool orientation in the base frame;
    ``index``: 0-based movement number of the arm.
    """

    q: np.ndarray
    position: np.ndarray
    rotation: np.ndarray
    index: int = 0


@runtime_checkable
class Arm(Protocol):
    """A six-joint arm that can be commanded and observed.

    ``move(q)`` drives the arm to commanded joints ``q`` (6,) rad and returns the
    measured tool pose; ``movements`` counts every move made; ``robot`` is the
    nominal description (its hardware limits bound every command).
    """

    robot: Robot

    @property
    def movements(self) -> int: ...

    def move(self, q: np.ndarray) -> Observation: ...

    def read(self) -> Observation:
        """Where the arm is now (joints and tool pose), without moving it."""
        ...


def check_command(robot: Robot, q: np.ndarray) -> np.ndarray:
    """Validate a joint command: shape (6,), finite, within the hardware limits."""
    q = np.asarray(q, dtype=float)
    if q.shape != (N_JOINTS,):
        raise InvalidMotion(f"a joint command must have shape (6,), got {q.shape}")
    if not np.all(np.isfinite(q)):
        raise InvalidMotion(f"a joint command must be finite, got {q.tolist()}")
    for j in range(N_JOINTS):
        if not robot.lower[j] <= q[j] <= robot.upper[j]:
            raise OutsideJointLimits(j, float(q[j]), float(robot.lower[j]), float(robot.upper[j]))
    return q
