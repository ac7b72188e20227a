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

After a probe the belief is sharper than any such rule: the calibrated robot predicts each
reading, and the calibration's posterior covariance C (calibration.py, around the
calibrated robot, its parameters deformation.BELIEF_PARAMETERS) says how well. Each reading
at joints q is then also held to the belief's **band** (:class:`Band`) there, for the tool
point, its orientation and the wrist seen from it:

    b_point(q) = k sqrt(lambda_max(J(q) C J(q)^T)) + transmission sum_j |z_j x (p - o_j)|
                 + reading noise
    b_ori(q)   = k sqrt(lambda_max(J_w(q) C J_w(q)^T)) + 6 transmission + rotation noise

with J the point's Jacobian in the calibrated parameters, k the 3-D Gaussian quantile at
BAND_RISK, the gear error (not calibrated: a bounded amplitude, not a sigma) at its worst
through each joint's real lever at q (z_j, o_j: the axis of joint j), and the wrist's noise
its own plus the rotation noise over |t - w|. The calibration takes what its model cannot
represent (the gear error it absorbed) as noise of the residuals' RMS; that is the band's
one assumption beyond the prior's (tests/test_belief_band.py: every reading of drifts drawn
from the prior inside the band). Each band is at most the bound the plan certified a body
with (``position_m``, ``wrist_m``): a reading inside it shows the tool point and the wrist
where the plan's bodies were certified to be. Bodies on the links before the wrist are not
seen by a reading of the tool; a change that moves them and leaves the tool and the wrist
where the belief predicts at every pose is beyond any reading (the plan's bounds cover it to
the belief's sigma, which keeps the prior's for the combinations the probe cannot see).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.stats import chi2

from ..arm import Observation
from ..deformation import BELIEF_PARAMETERS, parameter_jacobian
from ..fileio import Fields, JsonResult
from ..robot import N_JOINTS, Robot
from ..rotation import geodesic
from .collision import drift_bound
from .scene import DriftPrior

#: the DH frame whose origin is the wrist point (a4 = a5 = d5 = 0: frames 4 and 5 share it)
WRIST_FRAME = 4
#: the chance that a reading of an arm the belief describes falls outside its band, per
#: reading and check (a protective stop: safe, and rare over a campaign's 500 readings)
BAND_RISK = 1e-6


@dataclass(frozen=True)
class Band(JsonResult):
    """The belief's band around the calibrated robot's prediction of each reading (the
    module docstring): the calibrated parameters' posterior ``covariance`` (P, P), the gear
    error's amplitude ``transmission_rad``, the Gaussian ``quantile`` k, and the reading's
    noise allowances ``noise_m`` (position) and ``noise_rad`` (orientation)."""

    covariance: np.ndarray
    transmission_rad: float
    quantile: float
    noise_m: float
    noise_rad: float

    @classmethod
    def from_prior(cls, prior: DriftPrior) -> Band | None:
        """The band of a probe's belief (a prior with a covariance), else None."""
        if prior.covariance is None:
            return None
        return cls(np.asarray(prior.covariance, float), float(prior.transmission),
                   float(np.sqrt(chi2.isf(BAND_RISK, 3))), float(prior.reading_noise),
                   float(prior.sigmas * np.sqrt(3.0) * prior.measurement_rad))

    @classmethod
    def from_json(cls, f: Fields) -> Band:
        try:
            cov = np.asarray(f.data.get("covariance"), dtype=float) \
                if isinstance(f.data.get("covariance"), list) else np.zeros(0)
        except (TypeError, ValueError):  # ragged rows, or not numbers
            cov = np.zeros(0)
        if cov.shape != (BELIEF_PARAMETERS, BELIEF_PARAMETERS) or \
                not np.all(np.isfinite(cov)) or np.abs(cov - cov.T).max() > 1e-12 * max(
                    np.abs(cov).max(), 1e-300) or np.linalg.eigvalsh(cov).min() < -1e-12 * \
                np.abs(cov).max():
            raise f.error("covariance", f"must be a symmetric positive semi-definite "
                          f"{BELIEF_PARAMETERS} x {BELIEF_PARAMETERS} matrix")
        return cls(cov, f.number("transmission_rad", low=0.0), f.number("quantile", low=0.0),
                   f.number("noise_m", low=0.0), f.number("noise_rad", low=0.0))

    def digest_text(self) -> str:
        """What the plan's digest holds of the band."""
        import hashlib

        c = hashlib.sha256(np.ascontiguousarray(self.covariance, "<f8").tobytes()).hexdigest()
        return (f"band:{c}:{self.transmission_rad:.12g}:{self.quantile:.12g}:"
                f"{self.noise_m:.12g}:{self.noise_rad:.12g}:")

    def limits(self, robot: Robot, q: np.ndarray, F: np.ndarray, lever: float,
               ) -> tuple[float, float, float]:
        """The band at joints ``q`` (6,) of the calibrated ``robot`` (its frames ``F``
        (7, 4, 4) there; ``lever`` |t - w| m) -> (tool point m, orientation rad, wrist
        seen from the reading m)."""
        dX, dW = parameter_jacobian(robot, q, F[None])
        dX, dW = dX[0], dW[0]
        R6, o6 = F[N_JOINTS, :3, :3], F[N_JOINTS, :3, 3]
        p = o6 + R6 @ np.asarray(robot.tool, float)
        arm = p - (F[WRIST_FRAME, :3, 3])  # the seen wrist is X - R (t - w): its Jacobian
        dS = dX - np.cross(dW.T, arm).T  # d(R (t - w)) = dw x R (t - w)
        C = self.covariance

        def spread(J: np.ndarray) -> float:
            return float(np.sqrt(max(np.linalg.eigvalsh(J @ C @ J.T)[-1], 0.0)))

        # each joint's angle may be off what the belief predicts by the gear error and, with
        # a declared encoder resolution, half a count (Robot.held_joints)
        off = self.transmission_rad + robot.quantisation

        def gear(point: np.ndarray) -> float:  # those errors through each joint's lever
            z, o = F[:N_JOINTS, :3, 2], F[:N_JOINTS, :3, 3]
            return float(off @ np.linalg.norm(np.cross(z, point - o), axis=1))

        k = self.quantile
        return (k * spread(dX) + gear(p) + self.noise_m,
                k * spread(dW) + float(off.sum()) + self.noise_rad,
                k * spread(dS) + gear(F[WRIST_FRAME, :3, 3]) + self.noise_m
                + lever * self.noise_rad)


@dataclass(frozen=True)
class Envelope(JsonResult):
    """How far a reading may be from the nominal tool pose at the commanded joints:
    ``position_m`` (tool point) and ``orientation_rad`` (geodesic), from ``source``."""

    position_m: float
    orientation_rad: float
    source: str = "prior"
    wrist_m: float | None = field(default=None, metadata={"omit_none": True})
    band: Band | None = field(default=None, metadata={"omit_none": True})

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
        return cls(float(pos), float(ori), prior.name, float(wrist), Band.from_prior(prior))

    @classmethod
    def from_json(cls, f: Fields) -> Envelope:
        wrist = f.data.get("wrist_m")  # a plan made before the wrist was watched: none
        band = None if f.data.get("band") is None else Band.from_json(f.sub("band"))
        return cls(f.number("position_m", low=0.0), f.number("orientation_rad", low=0.0),
                   f.string("source"), None if wrist is None else f.number("wrist_m", low=0.0),
                   band)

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
        if reason:
            return Deviation(False, dpos, self.position_m, dori, self.orientation_rad, reason)
        wrist = F[WRIST_FRAME, :3, 3]
        t_w = np.asarray(robot.tool, float) - R6.T @ (wrist - o6)  # t - w, flange frame
        dw = float(np.linalg.norm(obs.position - obs.rotation @ t_w - wrist))
        if self.wrist_m is not None and not (dw <= self.wrist_m):
            reason = (f"the wrist is {dw * 1e3:.1f} mm from where the {self.source} "
                      f"allows at most {self.wrist_m * 1e3:.1f} mm (the tool point "
                      f"{dpos * 1e3:.1f} mm, within its {self.position_m * 1e3:.1f} mm)")
            return Deviation(False, dw, self.wrist_m, dori, self.orientation_rad, reason)
        if self.band is not None:
            return self._in_band(robot, q, F, dpos, dori, dw, float(np.linalg.norm(t_w)))
        return Deviation(True, dpos, self.position_m, dori, self.orientation_rad)

    def _in_band(self, robot: Robot, q: np.ndarray, F: np.ndarray, dpos: float, dori: float,
                 dw: float, lever: float) -> Deviation:
        """The reading's deviations (tool point, orientation, wrist) against the belief's
        band at ``q``, each at most the bound the plan certified (module docstring)."""
        assert self.band is not None
        b_pos, b_ori, b_w = self.band.limits(robot, q, F, lever)
        b_pos, b_ori = min(b_pos, self.position_m), min(b_ori, self.orientation_rad)
        b_w = b_w if self.wrist_m is None else min(b_w, self.wrist_m)
        said = f"where the {self.source} predicts it at these joints, at most"
        if not (dpos <= b_pos):
            return Deviation(False, dpos, b_pos, dori, b_ori,
                             f"the tool point is {dpos * 1e3:.2f} mm from {said} "
                             f"{b_pos * 1e3:.2f} mm (the calibration's band there)")
        if not (dori <= b_ori):
            return Deviation(False, dpos, b_pos, dori, b_ori,
                             f"the tool is turned {dori:.3g} rad from {said} {b_ori:.3g} rad "
                             "(the calibration's band there)")
        if not (dw <= b_w):
            return Deviation(False, dw, b_w, dori, b_ori,
                             f"the wrist is {dw * 1e3:.2f} mm from {said} {b_w * 1e3:.2f} mm "
                             f"(the calibration's band there; the tool point {dpos * 1e3:.2f}"
                             f" mm, within its {b_pos * 1e3:.2f} mm)")
        return Deviation(True, dpos, b_pos, dori, b_ori)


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
