"""The envelope monitor: every reading is checked against what the belief predicts.

A plan is certified for the drift bound in force (the scene's prior): each body may
be off its nominal place by at most its bound. A reading is evidence of where the
tool really is. The monitor compares each reading with the nominal tool pose at the
commanded joints; under the prior the tool point can be off by at most

    b_pos = drift_bound(tool point) + sigmas * sqrt(3) * measurement

(the same rule the collision model uses for the tool bodies, plus the reading's own
noise) and the orientation by at most

    b_ori = sigmas * sqrt(6 (encoder^2 + twist^2)) + 6 * transmission

(small rotation errors of the six joints add, in quadrature for the random parts
and linearly for the bounded gear error; lengths and the tool do not turn the
tool). A reading outside either bound disproves the belief every motion was
certified with: a **protective stop** before the next command.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..arm import Observation
from ..fileio import Fields, JsonResult
from ..robot import N_JOINTS, Robot
from ..rotation import geodesic
from .collision import drift_bound
from .scene import DriftPrior


@dataclass(frozen=True)
class Envelope(JsonResult):
    """How far a reading may be from the nominal tool pose at the commanded joints:
    ``position_m`` (tool point) and ``orientation_rad`` (geodesic), from ``source``."""

    position_m: float
    orientation_rad: float
    source: str = "prior"

    @classmethod
    def from_prior(cls, robot: Robot, prior: DriftPrior) -> Envelope:
        """The bounds of the module docstring for the mission robot's tool point."""
        pos = drift_bound(robot, prior, N_JOINTS, np.asarray(robot.tool, float), 0.0, True)
        pos += prior.reading_noise
        ori = prior.sigmas * np.sqrt(N_JOINTS * (prior.encoder**2 + prior.twist**2))
        ori += N_JOINTS * prior.transmission
        return cls(float(pos), float(ori), prior.name)

    @classmethod
    def from_json(cls, f: Fields) -> Envelope:
        return cls(f.number("position_m", low=0.0), f.number("orientation_rad", low=0.0),
                   f.string("source"))

    def check(self, robot: Robot, obs: Observation,
              commanded: np.ndarray | None = None) -> Deviation:
        """How far the reading ``obs`` is from the nominal pose of ``robot`` at the
        ``commanded`` joints (default: the joints the reading reports), against the bounds.
        A reading that is not finite, whose rotation is not a rotation, or that reports
        other joints than commanded is outside, whatever its distance."""
        q = np.asarray(obs.q if commanded is None else commanded, dtype=float)
        bad = _malformed(obs, q)
        if bad:
            return Deviation(False, np.nan, self.position_m, np.nan, self.orientation_rad, bad)
        T = robot.fk(q)[0]
        dpos = float(np.linalg.norm(obs.position - T[:3, 3]))
        dori = float(geodesic(obs.rotation[None], T[None, :3, :3])[0])
        reason = ""
        if not (dpos <= self.position_m):
            reason = (f"the tool point is {dpos * 1e3:.1f} mm from where the {self.source} "
                      f"allows at most {self.position_m * 1e3:.1f} mm")
        elif not (dori <= self.orientation_rad):
            reason = (f"the tool is turned {dori:.3g} rad from where the {self.source} allows "
                      f"at most {self.orientation_rad:.3g} rad")
        return Deviation(not reason, dpos, self.position_m, dori, self.orientation_rad, reason)


def _malformed(obs: Observation, commanded: np.ndarray) -> str:
    """Why a reading cannot be trusted at all ('' when it can)."""
    q, X, R = (np.asarray(a, dtype=float) for a in (obs.q, obs.position, obs.rotation))
    if q.shape != (N_JOINTS,) or X.shape != (3,) or R.shape != (3, 3):
        return "the reading has the wrong shape"
    if not (np.all(np.isfinite(q)) and np.all(np.isfinite(X)) and np.all(np.isfinite(R))):
        return "the arm returned a non-finite observation"
    if np.abs(R.T @ R - np.eye(3)).max() > 1e-6 or np.linalg.det(R) < 0:
        return "the reading's orientation is not a rotation"
    if np.abs(q - commanded).max() > 1e-9:
        return "the arm reports other joints than were commanded"
    return ""


@dataclass(frozen=True)
class Deviation:
    """A reading against the envelope: ``inside``; position deviation and bound (m),
    orientation deviation and bound (rad); ``reason`` when outside."""

    inside: bool
    position_m: float
    position_bound_m: float
    orientation_rad: float
    orientation_bound_rad: float
    reason: str = ""


@dataclass(frozen=True)
class Stop(JsonResult):
    """A protective stop: at ``command`` (its reading was outside the envelope), why, and
    by how much (mm and rad, beside the bounds)."""

    command: int
    reason: str
    deviation_mm: float
    bound_mm: float
    deviation_rad: float
    bound_rad: float

    @classmethod
    def of(cls, command: int, d: Deviation) -> Stop:
        return cls(command, d.reason, d.position_m * 1e3, d.position_bound_m * 1e3,
                   d.orientation_rad, d.orientation_bound_rad)

    def to_json(self) -> dict:
        """Non-finite figures (a reading that was not a number) are written as null."""
        return {k: (None if isinstance(v, float) and not np.isfinite(v) else v)
                for k, v in super().to_json().items()}

    def text(self) -> str:
        return (f"protective stop at command {self.command}: {self.reason}; no further "
                "motion was sent")
