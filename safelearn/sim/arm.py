"""The simulated drifted arm: what stands in for the hardware (simulation only).

It knows the true drift (a :class:`Deformation`) and never tells it: the controller sees
it only through the :class:`~safelearn.arm.Arm` protocol, as it would a real arm.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from ..arm import Observation, check_command
from ..deformation import Deformation
from ..errors import InvalidMotion
from ..robot import N_JOINTS, Robot


@dataclass(frozen=True)
class Noise:
    """Gaussian measurement noise: ``position_mm`` per axis, ``orientation_rad`` per axis
    of a random rotation vector applied to the measured rotation."""

    position_mm: float = 0.0
    orientation_rad: float = 0.0

    def __post_init__(self) -> None:
        for name in ("position_mm", "orientation_rad"):
            value = getattr(self, name)
            if not np.isfinite(value) or value < 0:
                raise InvalidMotion(f"noise {name} must be finite and >= 0, got {value}")



@dataclass(eq=False)
class SimulatedArm:
    """A drifted arm simulated from a nominal robot and a :class:`Deformation`.

    ``rng`` seeds the measurement noise (reproducible runs); the true drift is
    never exposed to learners, only through observations. ``at`` (6,) rad: where the
    arm rests before its first command (None: unknown, as after a fresh start).
    """

    robot: Robot
    deformation: Deformation | None = None
    noise: Noise | None = None
    rng: np.random.Generator = field(default_factory=lambda: np.random.default_rng(0))
    at: np.ndarray | None = None
    _movements: int = 0
    _q: np.ndarray | None = None
    _aside: np.random.Generator | None = None
    #: what this arm really did, movement by movement: the joints it was sent (a faulty
    #: arm's with its slip) and the drift in force (a grown link's), for the audit
    trace: list[tuple[np.ndarray, Deformation | None]] = field(default_factory=list)

    def __post_init__(self) -> None:
        if self.at is not None:
            self._q = check_command(self.robot, self.at).copy()
        self._real = self.robot if self.deformation is None else self.deformation.apply(self.robot)
        self._real.check_spherical_wrist()

    @property
    def movements(self) -> int:
        return self._movements

    @property
    def q(self) -> np.ndarray | None:
        """Last commanded joints (None before the first move)."""
        return None if self._q is None else self._q.copy()

    def true_pose(self, q_cmd: np.ndarray) -> np.ndarray:
        """Noise-free tool pose of the drifted arm (simulation only). (n, 6) -> (n, 4, 4)."""
        q_cmd = np.asarray(q_cmd, dtype=float).reshape(-1, N_JOINTS)
        q_held = self.robot.held_joints(q_cmd)  # the encoders' counts nearest the command
        q_real = q_held if self.deformation is None else self.deformation.real_joints(q_held)
        return self._real.fk(q_real)

    def move(self, q: np.ndarray) -> Observation:
        """Move to commanded joints ``q`` (6,) rad and observe the tool pose."""
        q = check_command(self.robot, q)
        return self._observed(q, self.true_pose(q)[0])

    def _observed(self, q: np.ndarray, T: np.ndarray) -> Observation:
        """The movement to ``q`` made, its tool pose ``T`` (4, 4) read with the sensor's
        noise: counted, kept in the trace, the arm resting at ``q``."""
        position, rotation = self._noisy(T)
        obs = Observation(q=q.copy(), position=position, rotation=rotation, index=self._movements)
        self._movements += 1
        self._q = q.copy()
        self.trace.append((q.copy(), self.deformation))
        return obs

    def read(self) -> Observation:
        """The pose where the arm rests, without moving it (no movement counted; simulation:
        without measurement noise, so the noise of the movements stays one stream)."""
        if self._q is None:
            raise InvalidMotion("the simulated arm's position is unknown (no command yet)")
        T = self.true_pose(self._q)[0]
        return Observation(q=self._q.copy(), position=T[:3, 3].copy(),
                           rotation=T[:3, :3].copy(), index=self._movements)

    def measure(self) -> Observation:
        """One more reading where the arm rests, without moving it (no movement counted,
        none traced): the sensor's noise drawn from the stream as a movement's reading
        draws it, independent of the others (a real sensor sampled again at rest)."""
        if self._q is None:
            raise InvalidMotion("the simulated arm's position is unknown (no command yet)")
        position, rotation = self._noisy(self._resting_pose())
        return Observation(q=self._q.copy(), position=position, rotation=rotation,
                           index=self._movements - 1)

    def _resting_pose(self) -> np.ndarray:
        """The true tool pose (4, 4) where the arm rests (it has been commanded)."""
        assert self._q is not None
        return self.true_pose(self._q)[0]

    def _noisy(self, T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The tool pose ``T`` (4, 4) as the sensor reads it: position (3,) m and rotation
        (3, 3) with one draw of the noise stream (the aside one inside ``off_plan``)."""
        position, rotation = T[:3, 3].copy(), T[:3, :3].copy()
        dpos, rotvec = self._draw_noise(self.rng if self._aside is None else self._aside)
        if dpos is not None:
            position = position + dpos
        if rotvec is not None:
            rotation = Rotation.from_rotvec(rotvec).as_matrix() @ rotation
        return position, rotation

    @contextmanager
    def off_plan(self) -> Iterator[None]:
        """Movements made inside (a motion back onto a plan) draw their noise from a stream
        of their own, so the plan's readings keep the noise of an uninterrupted run."""
        self._aside = self.rng.spawn(1)[0]  # a child stream: the parent is not drawn from
        try:
            yield
        finally:
            self._aside = None

    def _draw_noise(self, rng: np.random.Generator,
                    ) -> tuple[np.ndarray | None, np.ndarray | None]:
        """One reading's noise: position offset (3,) m and rotation vector (3,) rad (None
        where that noise is off). Every reading draws exactly this."""
        n = self.noise
        dpos = rng.normal(0.0, n.position_mm * 1e-3, 3) if n and n.position_mm > 0 else None
        rotvec = rng.normal(0.0, n.orientation_rad, 3) if n and n.orientation_rad > 0 else None
        return dpos, rotvec

    def skip(self, n: int) -> None:
        """Advance the noise stream past ``n`` readings (a resumed campaign continues the
        uninterrupted run's noise)."""
        for _ in range(n):
            self._draw_noise(self.rng)

    def change_drift(self, deformation: Deformation | None) -> None:
        """From now on the arm is drifted by ``deformation`` (simulation: a jump or a creep
        of the real arm during its work; the noise stream and the movement count go on)."""
        real = self.robot if deformation is None else deformation.apply(self.robot)
        real.check_spherical_wrist()
        self.deformation, self._real = deformation, real

    def replay(self, q: np.ndarray) -> None:
        """Count a movement to ``q`` that an earlier run made and journaled (its reading is
        the journal's): the noise stream and the movement count advance as if it had been
        made now, and the arm rests there."""
        self._q = check_command(self.robot, q).copy()
        self._draw_noise(self.rng)
        self._movements += 1

    def move_many(self, Q: np.ndarray) -> list[Observation]:
        """Visit the rows of ``Q`` (n, 6) in order, one movement each."""
        return [self.move(q) for q in np.asarray(Q, dtype=float).reshape(-1, N_JOINTS)]
