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
tool). The wrist point, which the plan's wrist and forearm bodies were certified around
with a bound of their own (the same rule for the wrist, far tighter than the tool
point's under a probe's belief), is seen in every reading too, as X - R (t - w) with the
tool vector t the plan predicts with and w the wrist in the flange's frame (the last
link's a6, d6, alpha6: constant): it may be off its predicted place by at most

    b_wrist = drift_bound(wrist) + sigmas sqrt(tool^2 + 2 length^2 + twist^2 |w|^2)
              + reading noise + |t - w| sigmas sqrt(3) sigma_r

(the uncertainty of t - w: the tool's and the last link's, and the reading's position and
rotation noise, the rotation carrying t - w). A reading outside any bound disproves the
belief every motion was certified with: a **protective stop** before the next command.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..arm import Observation
from ..fileio import Fields, JsonResult
from ..robot import N_JOINTS, Robot
from ..rotation import geodesic
from .collision import drift_bound
from .scene import DriftPrior

#: the DH frame whose origin is the wrist point (a4 = a5 = d5 = 0: frames 4 and 5 share it)
WRIST_FRAME = 4


@dataclass(frozen=True)
class Envelope(JsonResult):
    """How far a reading may be from the nominal tool pose at the commanded joints:
    ``position_m`` (tool point) and ``orientation_rad`` (geodesic), from ``source``."""

    position_m: float
    orientation_rad: float
    source: str = "prior"
    wrist_m: float | None = field(default=None, metadata={"omit_none": True})

    @classmethod
    def from_prior(cls, robot: Robot, prior: DriftPrior) -> Envelope:
        """The bounds of the module docstring for the mission robot's tool point."""
        pos = drift_bound(robot, prior, N_JOINTS, np.asarray(robot.tool, float), 0.0, True)
        pos += prior.reading_noise
        ori = prior.sigmas * np.sqrt(N_JOINTS * (prior.encoder**2 + prior.twist**2))
        ori += N_JOINTS * prior.transmission
        w = wrist_in_flange(robot)
        lever = float(np.linalg.norm(np.asarray(robot.tool, float) - w))
        wrist = (drift_bound(robot, prior, WRIST_FRAME, np.zeros(3), 0.0, False)
                 + prior.sigmas * float(np.sqrt(prior.tool**2 + 2 * prior.length**2
                                                + prior.twist**2 * float(w @ w)))
                 + prior.reading_noise + lever * prior.sigmas * np.sqrt(3.0)
                 * prior.measurement_rad)
        return cls(float(pos), float(ori), prior.name, float(wrist))

    @classmethod
    def from_json(cls, f: Fields) -> Envelope:
        wrist = f.data.get("wrist_m")  # a plan made before the wrist was watched: none
        return cls(f.number("position_m", low=0.0), f.number("orientation_rad", low=0.0),
                   f.string("source"), None if wrist is None else f.number("wrist_m", low=0.0))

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
        F = robot.frames(q[None])[0]  # once: the tool pose and the wrist from it
        R6, o6 = F[N_JOINTS, :3, :3], F[N_JOINTS, :3, 3]
        dpos = float(np.linalg.norm(obs.position - (o6 + R6 @ np.asarray(robot.tool, float))))
        dori = float(geodesic(obs.rotation[None], R6[None])[0])
        reason = ""
        if not (dpos <= self.position_m):
            reason = (f"the tool point is {dpos * 1e3:.1f} mm from where the {self.source} "
                      f"allows at most {self.position_m * 1e3:.1f} mm")
        elif not (dori <= self.orientation_rad):
            reason = (f"the tool is turned {dori:.3g} rad from where the {self.source} allows "
                      f"at most {self.orientation_rad:.3g} rad")
        elif self.wrist_m is not None:
            wrist = F[WRIST_FRAME, :3, 3]
            seen = obs.position - obs.rotation @ (np.asarray(robot.tool, float)
                                                  - R6.T @ (wrist - o6))
            dw = float(np.linalg.norm(seen - wrist))
            if not (dw <= self.wrist_m):
                reason = (f"the wrist is {dw * 1e3:.1f} mm from where the {self.source} "
                          f"allows at most {self.wrist_m * 1e3:.1f} mm (the tool point "
                          f"{dpos * 1e3:.1f} mm, within its {self.position_m * 1e3:.1f} mm)")
                return Deviation(False, dw, self.wrist_m, dori, self.orientation_rad, reason)
        return Deviation(not reason, dpos, self.position_m, dori, self.orientation_rad, reason)


def wrist_in_flange(robot: Robot) -> np.ndarray:
    """The wrist point in DH frame 6 (3,) m: constant, the last link's a6, d6 and alpha6
    (the inverse of A6 applied to frame 5's origin, q6 aside)."""
    T = robot.frames(np.zeros((1, N_JOINTS)))[0]
    return T[N_JOINTS, :3, :3].T @ (T[WRIST_FRAME, :3, 3] - T[N_JOINTS, :3, 3])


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
