"""The ``Arm`` protocol (what a real driver implements), observations, and the arms found
by name.

The controller sees an arm only through this protocol; the simulated one is
``sim.arm.SimulatedArm``. Arms are plugged in through the Python entry-point group
``safelearn.arms`` (ARMS_GROUP): a package declares, in its pyproject.toml,

    [project.entry-points."safelearn.arms"]
    my_arm = "my_package.driver:MyArm"

and ``safelearn relearn --arm my_arm`` builds ``MyArm(robot, deformation, noise, rng=...,
at=...)``: ``robot`` the nominal mission robot (its limits bound every command),
``deformation`` and ``noise`` what a simulated arm stands for (a driver of real hardware
ignores them), ``rng`` the run's random stream, ``at`` where the journal says the arm rests
(None: unknown). It must implement :class:`Arm`: ``move`` (one movement: the commanded
joints and the measured tool pose), ``read`` (where it rests, without moving) and
``movements``; ``skip(n)`` and ``replay(q)`` when it can go on with an interrupted run's
noise and count; ``measure()`` (one more reading where it rests, with its sensor's noise,
no movement) for ``operate``, whose watch takes the mean of several readings at a
waypoint where one reading's noise leaves too little of a task's tolerance. Shipped:
``kinematic`` (the default) and ``mujoco`` (sim/physics_arm.py)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np
from scipy.spatial.transform import Rotation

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


def mean_observation(readings: list[Observation]) -> Observation:
    """The mean of readings at one rest (the first one's joints and index): the mean
    position (3,) m and the rotations' mean on SO(3) (scipy's chordal L2 mean)."""
    first = readings[0]
    if len(readings) == 1:
        return first
    position = np.mean([r.position for r in readings], axis=0)
    rotation = Rotation.from_matrix(np.array([r.rotation for r in readings])).mean().as_matrix()
    return Observation(first.q, position, rotation, first.index)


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


#: the entry-point group arms are found in (the module docstring)
ARMS_GROUP = "safelearn.arms"
#: the shipped arms (pyproject.toml declares them in ARMS_GROUP; these serve a source tree
#: that is not installed)
SHIPPED_ARMS = {"kinematic": "safelearn.sim.arm:SimulatedArm",
                "mujoco": "safelearn.sim.physics_arm:PhysicsArm"}


def _arms() -> dict[str, str]:
    """Every arm's name -> its ``module:Class`` (the installed entry points over the
    shipped table)."""
    from importlib.metadata import entry_points

    return {**SHIPPED_ARMS, **{ep.name: ep.value for ep in entry_points(group=ARMS_GROUP)}}


def arm_names() -> list[str]:
    """The names of the arms installed (ARMS_GROUP, and the shipped ones), sorted."""
    return sorted(_arms())


def arm_class(name: str) -> Any:
    """The arm registered as ``name`` (ARMS_GROUP), loaded; an unknown name is an
    InputError naming the arms installed."""
    import importlib

    from .errors import InputError

    where = _arms().get(name)
    if where is None:
        raise InputError(None, "--arm", f"no arm named {name!r} is installed (arms: "
                         f"{', '.join(arm_names())}; a package adds one through the "
                         f"entry-point group {ARMS_GROUP!r})")
    module, _, attr = where.partition(":")
    return getattr(importlib.import_module(module), attr)
