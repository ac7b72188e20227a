"""On-line relearning during normal work (the end of section 3 of the paper), as a correction.

Every movement of normal work, at any (theta, nu), shows the tool pose. The learned
functions F and G are left as the campaign fitted them and what changes afterwards is
tracked as a *correction* of nine numbers: ``delta`` (6,) rad added to the commanded joints
before the learned functions (an encoder offset, a slip: what creeps or jumps in a joint)
and ``dv`` (3,) m added to the tool vector v (a tool change). With Omega = Omega0^T G the
learned model at commanded joints q then predicts

    T(q) = forward_pose(model with v + dv, q + delta)

A change of this form is exact for the decomposition: G absorbs the frame of theta0 and
F(theta + delta) is the arm's theta-function with that encoder offset (up to the gear error's
slope times delta). What it cannot represent (a bent link) shows in the residuals, which
the detector watches.

- :class:`Tracker`: recursive Gauss-Newton on the correction with exponential forgetting
  (an effective window of ``WINDOW`` readings) and the correction's rate in the state
  (a local linear trend, so that a steady creep is followed without lag), in information
  form, each reading whitened by the noise model (``noise_scales``); the forgetting is
  stabilised (Kulhavy's stabilised forgetting): the information never falls below the
  prior's, and in the directions the work hardly excites (``weak_directions``) below what
  the last campaign knew there, so those stay where it put them instead of winding up or
  wandering with the noise of the work's readings.
- :class:`Cusum`: Crosier's multivariate CUSUM on the whitened innovations (the reading
  less the tracker's prediction before the reading is absorbed), calibrated on the noise
  model (:func:`calibrate`): a persistent innovation larger than ``CUSUM_K`` sigma (what
  the tracker does not follow) raises it; a single innovation beyond ``GATE`` is not
  absorbed at all.
- :func:`fit_correction`: the batch fit of a short targeted campaign's readings, each
  checked against the fit of the others (leave-one-out), and whether the fit explains
  them (else the change is not of this form: a full campaign is needed); the misfit its
  repeated readings' noise does not explain is its evidence for the certificates.
- :func:`correction_bound`: what a correction may be off by at a task's joints, for its
  certificate (added to the learned model's own bound).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
from scipy.spatial.transform import Rotation
from scipy.stats import chi2

from .certificates import forward_pose
from .cusum import CUSUM_K, FALSE_ALARM_RATE, Cusum, calibrate, cusum_run
from .errors import SafelearnError
from .learners import DecomposedIK
from .learners.fitting import CHI3_997
from .safety.scene import DriftPrior

#: the correction, the tracker, the targeted campaign's fit and the certificate's term; the
#: CUSUM (cusum.py) as it was named here
__all__ = ["CUSUM_K", "EXCITED", "FALSE_ALARM_RATE", "FD_STEP", "GATE", "HIDE6", "HISTORY",
           "N_PARAMS", "ORI_FLOOR", "ORI_LEVER", "OUTLIER6", "POS_FLOOR", "RATE_READINGS",
           "WINDOW", "Correction", "CorrectionFit", "Cusum", "Tracker", "calibrate",
           "check_model", "corrected", "correction_bound", "cusum_run", "fit_correction",
           "fit_tracker", "jacobian", "noise_scales", "predict", "prior_information",
           "residuals", "weak_directions"]

N_PARAMS = 9
#: an orientation reading counts as two position readings this far apart (m): the
#: orientation's noise model is the position's over this lever
ORI_LEVER = 0.1
#: effective window of the forgetting (readings, a work cycle of the station is about 350):
#: the tracker estimates the correction and its rate from about this many readings, so a
#: steady creep is followed without lag and a change of rate within a few windows
WINDOW = 500
#: a single innovation beyond this (norm of the six whitened components) is not absorbed:
#: its probability under the noise model is 1e-9
GATE = float(np.sqrt(chi2.ppf(1.0 - 1e-9, 6)))
#: a leave-one-out residual of a targeted campaign's reading beyond this (whitened, norm
#: of six) is a bad reading (probability 1e-7 under the noise model, as OUTLIER_SIGMAS
#: for three components in learners/fitting.py)
OUTLIER6 = float(np.sqrt(chi2.ppf(1.0 - 1e-7, 6)))
#: 99.73 % quantile of the norm of six whitened components: what noise hides of a bad
#: reading in its residual
HIDE6 = float(np.sqrt(chi2.ppf(0.9973, 6)))
#: finite-difference step of the correction's Jacobian (rad, m)
FD_STEP = 1e-6


@dataclass(frozen=True, eq=False)
class Correction:
    """``delta`` (6,) rad added to the commanded joints, ``dv`` (3,) m added to the tool
    vector of a learned model (see the module docstring)."""

    delta: np.ndarray = field(default_factory=lambda: np.zeros(6))
    dv: np.ndarray = field(default_factory=lambda: np.zeros(3))

    @property
    def vector(self) -> np.ndarray:
        return np.concatenate([self.delta, self.dv])

    @classmethod
    def of(cls, c: np.ndarray) -> Correction:
        c = np.asarray(c, float)
        return cls(c[:6].copy(), c[6:9].copy())

    def to_json(self) -> dict:
        return {"delta_deg": np.degrees(self.delta).tolist(), "dv_mm": (self.dv * 1e3).tolist()}


def corrected(model: DecomposedIK, corr: Correction) -> DecomposedIK:
    """The learned model with the corrected tool vector (its joints are shifted by the
    caller: solve, then subtract ``corr.delta``; predict at ``q + corr.delta``)."""
    return replace(model, v=model.v + corr.dv)


def predict(model: DecomposedIK, corr: Correction, q: np.ndarray) -> np.ndarray:
    """The corrected model's tool pose at commanded joints q (n, 6) -> (n, 4, 4)."""
    q = np.asarray(q, float).reshape(-1, 6)
    return forward_pose(corrected(model, corr), q + corr.delta)


def residuals(T: np.ndarray, position: np.ndarray, rotation: np.ndarray) -> np.ndarray:
    """Readings less predictions: position (3) m, then the rotation vector (3) rad of
    R_read R_pred^T. T (n, 4, 4), position (n, 3), rotation (n, 3, 3) -> (n, 6)."""
    T = np.asarray(T).reshape(-1, 4, 4)
    dR = np.asarray(rotation).reshape(-1, 3, 3) @ np.swapaxes(T[:, :3, :3], 1, 2)
    return np.concatenate([np.asarray(position).reshape(-1, 3) - T[:, :3, 3],
                           Rotation.from_matrix(dR).as_rotvec()], axis=1)


def noise_scales(sigma_m: float) -> np.ndarray:
    """The noise model of a reading's six residual components: ``sigma_m`` (m) per
    position axis, sigma_m / ORI_LEVER (rad) per rotation axis. (6,)"""
    return np.concatenate([np.full(3, sigma_m), np.full(3, sigma_m / ORI_LEVER)])


def jacobian(model: DecomposedIK, corr: Correction, q: np.ndarray) -> np.ndarray:
    """d(prediction)/d(correction) at commanded joints q (n, 6), in the residual's
    components (position m, rotation vector rad), by central differences. -> (n, 6, 9)"""
    q = np.asarray(q, float).reshape(-1, 6)
    n, c0 = len(q), corr.vector
    steps = np.concatenate([np.eye(N_PARAMS), -np.eye(N_PARAMS)]) * FD_STEP
    Ts = []
    for dc in steps:  # 18 batched predictions
        Ts.append(predict(model, Correction.of(c0 + dc), q))
    base = predict(model, corr, q)
    J = np.empty((n, 6, N_PARAMS))
    for k in range(N_PARAMS):
        up = residuals(base, Ts[k][:, :3, 3], Ts[k][:, :3, :3])
        down = residuals(base, Ts[k + N_PARAMS][:, :3, 3], Ts[k + N_PARAMS][:, :3, :3])
        J[:, :, k] = (up - down) / (2 * FD_STEP)
    return J


def prior_information(prior: DriftPrior) -> np.ndarray:
    """The prior's information on the correction (the readings whitened, the correction in
    rad and m): an encoder's sigma for each joint offset, the tool's for dv. (9, 9)"""
    sig = np.concatenate([np.full(6, prior.encoder), np.full(3, prior.tool)])
    return np.diag(1.0 / sig**2)


#: readings whose influence the tracker keeps (each weighed by the forgetting since): older
#: ones are bounded together by the largest of them (their weight lambda^HISTORY ~ 0.2 %)
HISTORY = 6 * WINDOW
#: the prior on the correction's rate (per reading): the prior's sigma over this many readings
RATE_READINGS = 10_000


@dataclass(eq=False)
class Tracker:
    """Recursive Gauss-Newton estimate of the correction and of its rate (module
    docstring): the state ``x`` (18,) is the correction c now (9) and its change per
    reading (9), a local linear trend, so that a steady creep is followed without the lag
    of plain forgetting; ``info`` (18, 18) its information (the readings whitened), moved
    on by one reading before each one is absorbed (c += rate) and forgotten by the factor
    lambda = 1 - 1/window, stabilised by the prior's ``info0`` (18, 18) towards ``ref``
    (the last correction fitted from a campaign, rate 0). For the one-bad-reading term it
    keeps the last HISTORY work readings' whitened Jacobians ``H`` with their ages (each
    off by at most the gate, unseen), and the influence ``ref_G`` (n, 9, 6) of each reading
    the starting correction was fitted from on it, with how far each may be off unseen
    (``ref_off``: its leave-one-out residual plus what noise hides); ``Wref`` (18, 18) is
    the weight the estimate gives the starting point (d x / d ref = info^-1 Wref).

    Where the work does not tell (``weak`` (9, m): directions of c that the work's
    readings hardly excite), the stabilisation holds the estimate at the starting point
    with the information its own readings had there: the work then does not move what it
    cannot see (noise would, and spoil the model away from the work)."""

    x: np.ndarray
    info: np.ndarray
    info0: np.ndarray
    ref: np.ndarray
    window: int = WINDOW
    absorbed: int = 0
    H: list = field(default_factory=list)
    off: list = field(default_factory=list)
    born: list = field(default_factory=list)
    evicted: float = 0.0  # the largest ``off`` of the readings no longer kept
    ref_G: np.ndarray = field(default_factory=lambda: np.zeros((0, 9, 6)))
    ref_off: np.ndarray = field(default_factory=lambda: np.zeros(0))
    Wref: np.ndarray | None = None

    @classmethod
    def start(cls, c: np.ndarray, info: np.ndarray, info0: np.ndarray,
              window: int = WINDOW, H: np.ndarray | None = None,
              off: np.ndarray | None = None, weak: np.ndarray | None = None) -> Tracker:
        """From a correction ``c`` with information ``info`` (9, 9) (made of the readings of
        whitened Jacobians ``H`` (n, 6, 9), each off by at most ``off`` (n,) unseen), rate
        0 known as well as the prior knows it; ``info0`` (9, 9) the prior's on c, ``weak``
        (class docstring)."""
        info = np.asarray(info, float)
        z = np.zeros((N_PARAMS, N_PARAMS))
        hold = info0.copy()
        if weak is not None and weak.shape[1]:
            # what the starting readings knew of the weak directions (their marginal
            # information, lifted: never more than they had)
            P = np.linalg.inv(info)
            hold = hold + weak @ np.linalg.inv(weak.T @ P @ weak) @ weak.T
        rate0 = info0 * RATE_READINGS**2
        full0 = np.block([[hold, z], [z, rate0]])
        full = np.block([[info, z], [z, rate0]])
        x = np.concatenate([np.asarray(c, float), np.zeros(N_PARAMS)])
        t = cls(x, full, full0, x.copy(), window, Wref=full.copy())
        if H is not None and len(H):
            t.ref_G = np.linalg.inv(info) @ np.swapaxes(np.asarray(H, float), 1, 2)
            t.ref_off = np.asarray(off, float)
        return t

    @property
    def c(self) -> np.ndarray:
        return self.x[:N_PARAMS]

    @property
    def rate(self) -> np.ndarray:
        """The correction's change per reading (9,)."""
        return self.x[N_PARAMS:]

    @property
    def correction(self) -> Correction:
        return Correction.of(self.c)

    @property
    def lam(self) -> float:
        return 1.0 - 1.0 / self.window

    @property
    def cov(self) -> np.ndarray:
        """The covariance of c (9, 9)."""
        return np.linalg.inv(self.info)[:N_PARAMS, :N_PARAMS]

    def update(self, H: np.ndarray, e: np.ndarray) -> None:
        """Absorb one reading: H (6, 9) and the innovation e (6,) (at the correction before
        this reading's step), both whitened. A reading is absorbed only within the gate."""
        lam = self.lam
        Fi = np.eye(2 * N_PARAMS)
        Fi[:N_PARAMS, N_PARAMS:] = -np.eye(N_PARAMS)  # the inverse of one step's transition
        self.x = np.concatenate([self.c + self.rate, self.rate])
        self.ref = np.concatenate([self.ref[:N_PARAMS] + self.ref[N_PARAMS:],
                                   self.ref[N_PARAMS:]])
        Hx = np.concatenate([H, np.zeros_like(H)], axis=1)              # (6, 18)
        self.info = lam * (Fi.T @ self.info @ Fi) + (1.0 - lam) * self.info0 + Hx.T @ Hx
        assert self.Wref is not None  # Tracker.start sets it
        self.Wref = lam * (Fi.T @ self.Wref @ Fi) + (1.0 - lam) * self.info0
        e = e - H @ self.rate  # the innovation against the stepped prediction
        step = Hx.T @ e + (1.0 - lam) * self.info0 @ (self.ref - self.x)
        self.x = self.x + np.linalg.solve(self.info, step)
        self.absorbed += 1
        self.H.append(np.array(H, float))
        # within the gate a reading may hide up to the gate plus what the noise of a good
        # one takes of it
        self.off.append(GATE + HIDE6)
        self.born.append(self.absorbed)
        self._trim()

    def _trim(self) -> None:
        while len(self.H) > HISTORY:
            self.H.pop(0)
            self.born.pop(0)
            off = self.off.pop(0)
            self.evicted = max(self.evicted, float(off))

    def bad_reading(self, J: np.ndarray) -> tuple[float, float]:
        """The most one reading in the estimate, off by what it could be unseen, moves the
        prediction at joints whose prediction Jacobian is J (k, 6, 9) (position m,
        orientation rad). Reading i, k readings ago, moved the state by P lambda^k
        (F^-k)^T [H_i 0]^T d (the linearised least squares with forgetting; F the one-step
        transition), so c by the first nine rows: P_cc - k P_cr of H_i^T d."""
        P = np.linalg.inv(self.info)
        pos = ori = 0.0
        if self.H:
            Hs = np.array(self.H)                                       # (N, 6, 9)
            age = self.absorbed - np.array(self.born, float)            # (N,)
            M = P[:N_PARAMS, :N_PARAMS][None] - age[:, None, None] * P[:N_PARAMS,
                                                                         N_PARAMS:][None]
            w = self.lam ** age * np.array(self.off)
            B = (M @ np.swapaxes(Hs, 1, 2)) * w[:, None, None]          # (N, 9, 6)
            G = np.einsum("kai,nib->knab", J, B)                        # (k, N, 6, 6)
            # the Frobenius norm bounds the spectral one (and costs no SVD per pair)
            pos = float(np.sqrt((G[:, :, :3] ** 2).sum(axis=(2, 3))).max())
            ori = float(np.sqrt((G[:, :, 3:] ** 2).sum(axis=(2, 3))).max())
        if len(self.ref_G):  # the starting readings, through the weight on the start
            M = (P @ self.Wref)[:N_PARAMS, :N_PARAMS]
            B = (M @ self.ref_G) * self.ref_off[:, None, None]          # (n, 9, 6)
            G = np.einsum("kai,nib->knab", J, B)
            pos = max(pos, float(np.sqrt((G[:, :, :3] ** 2).sum(axis=(2, 3))).max()))
            ori = max(ori, float(np.sqrt((G[:, :, 3:] ** 2).sum(axis=(2, 3))).max()))
        if self.evicted:
            # a reading k readings ago has, in the information now, a weight of at least
            # lambda^k of its own (the forgetting is all that took it away), so it moves the
            # state by at most lambda^(k/2) d in the metric of the information: the
            # prediction by lambda^(k/2) d sqrt(lambda_max(J P_cc J^T)), k >= HISTORY
            tail = self.lam ** (HISTORY / 2) * self.evicted
            Pc = P[:N_PARAMS, :N_PARAMS]
            for part, rows in ((0, slice(0, 3)), (1, slice(3, 6))):
                Jr = J[:, rows]
                sd = float(np.sqrt(max(np.linalg.eigvalsh(Jr @ Pc @ np.swapaxes(Jr, 1, 2))[
                    :, -1].max(), 0.0)))
                if part == 0:
                    pos = max(pos, tail * sd)
                else:
                    ori = max(ori, tail * sd)
        return pos, ori


# ------------------------------------------------------------------ the batch fit
@dataclass(frozen=True, eq=False)
class CorrectionFit:
    """The correction fitted from a targeted campaign: ``correction``, ``info`` (9, 9) its
    information (whitened), ``rms`` the RMS of the whitened residuals, ``worst`` the
    largest whitened leave-one-out residual (norm of six), ``loo`` (n,) those residuals,
    ``H`` (n, 6, 9) the readings' whitened Jacobians, ``explained``: the fit accounts for
    the readings (else ``reason``); ``evidence`` (m, rad): how far the poses' mean readings
    are from the fit beyond what their noise explains (fit_correction)."""

    correction: Correction
    info: np.ndarray
    rms: float
    worst: float
    loo: np.ndarray
    H: np.ndarray
    explained: bool
    reason: str = ""
    evidence: tuple[float, float] = (0.0, 0.0)


def fit_correction(model: DecomposedIK, start: Correction, q: np.ndarray,
                   position: np.ndarray, rotation: np.ndarray, scales: np.ndarray,
                   info0: np.ndarray, pose: np.ndarray | None = None,
                   reference: np.ndarray | None = None,
                   iterations: int = 8) -> CorrectionFit:
    """Gauss-Newton fit of the correction to readings at commanded joints q (n, 6)
    (positions (n, 3), rotations (n, 3, 3)) from ``start``, with the prior's information
    ``info0`` as a weak pull towards ``start``. A reading whose leave-one-out residual is
    beyond OUTLIER6 of what the noise model explains, or residuals whose mean square is
    beyond the chi-square's 99.9 % quantile of it, mean the fit does not explain the
    readings (the change is not of the correction's form). What a smaller change of
    another form leaves is ``evidence``: with ``pose`` (n,) (the readings of one pose share
    its index, read several times) the noise is measured from the scatter of each pose's
    readings (at least POS_FLOOR / ORI_FLOOR), and the largest excess of a pose's mean
    residual over what that noise explains (CHI3_997 sigma) is the fit's evidence (m,
    rad), for the certificates (an encoder slip's approximation, the gear error's slope
    times the slip, stays below it; a link's twist does not). ``reference`` (poses, 6)
    (m, rad; NaN rows: none): each pose's residual from a reading taken before the change
    (the probe's, of the model as fitted): the evidence is then of each pose's mean
    residual less its reference's (:func:`_excess`)."""
    c = start.vector.copy()
    n = len(q)
    for _ in range(iterations):
        corr = Correction.of(c)
        H = jacobian(model, corr, q) / scales[None, :, None]              # (n, 6, 9)
        e = residuals(predict(model, corr, q), position, rotation) / scales  # (n, 6)
        A = np.einsum("nik,nil->kl", H, H) + info0
        g = np.einsum("nik,ni->k", H, e) + info0 @ (start.vector - c)
        dc = np.linalg.solve(A, g)
        c = c + dc
        if np.abs(dc).max() < 1e-12:
            break
    corr = Correction.of(c)
    H = jacobian(model, corr, q) / scales[None, :, None]
    e = residuals(predict(model, corr, q), position, rotation) / scales
    info = np.einsum("nik,nil->kl", H, H) + info0
    cov = np.linalg.inv(info)
    # leave-one-out residual of each reading (a 6-vector block): (I - H_i C H_i^T)^-1 e_i
    Hi = np.einsum("nik,kl->nil", H, cov)
    hat = np.einsum("nil,njl->nij", Hi, H)                                 # (n, 6, 6)
    loo_vec = np.linalg.solve(np.eye(6)[None] - hat, e[:, :, None])[..., 0]
    loo = np.linalg.norm(loo_vec, axis=1)
    rms = float(np.sqrt(np.mean(e**2)))
    limit_rms = float(np.sqrt(chi2.ppf(0.999, 6 * n - N_PARAMS) / (6 * n)))
    lev = np.linalg.eigvalsh((hat + np.swapaxes(hat, 1, 2)) / 2)[:, -1]
    tau = OUTLIER6 / np.sqrt(np.maximum(1.0 - lev, 1e-12))
    reason = ""
    evidence = (_excess(e * scales, np.asarray(pose), reference) if pose is not None
                else (0.0, 0.0))
    if (loo > tau).any():
        w = int(np.argmax(loo / tau))
        reason = (f"reading {w} is {loo[w]:.1f} sigma from the fit of the others (at most "
                  f"{tau[w]:.1f})")
    elif rms > limit_rms:
        reason = (f"the readings are {rms:.2f} sigma from the fit on average (at most "
                  f"{limit_rms:.2f} for noise): the change is not a joint offset or a tool "
                  "change")
    return CorrectionFit(corr, info, rms, float(loo.max(initial=0.0)), loo, H,
                         not reason, reason, evidence)


#: the least noise (per axis) a targeted campaign's repeated readings are taken to have:
#: what the learned model itself may be off by at a pose (m, rad), far below the noise model
POS_FLOOR, ORI_FLOOR = 1e-6, 1e-5


def _excess(e: np.ndarray, pose: np.ndarray, reference: np.ndarray | None = None,
            ) -> tuple[float, float]:
    """For residuals e (n, 6) (m, rad) of readings grouped by ``pose`` (integers 0..k-1):
    the largest excess (m, rad) of a pose's mean residual over CHI3_997 sigma of the noise
    the poses' own scatter shows (of the mean: sigma / sqrt(reads)).

    With ``reference`` (k, 6): a residual of the same pose from one earlier reading (the
    probe's, before the change, of the model as fitted; a NaN row: none). The model's own
    error at a pose is in both and cancels in their difference, which shows the change
    alone that the correction does not explain: that is the excess, over the noise of
    the difference (sigma sqrt(1 / reads + 1)). Without it a model off by 0.1 mm at the
    probe's poses (far from the grids it was learned on) counts as that much evidence
    against every correction."""
    keys, inv, counts = np.unique(pose, return_inverse=True, return_counts=True)
    means = np.zeros((len(keys), 6))
    np.add.at(means, inv, e)
    means /= counts[:, None]
    dev = e - means[inv]
    dof = max(int(len(e) - len(keys)), 1)
    sig_p = max(POS_FLOOR, float(np.sqrt((dev[:, :3] ** 2).sum() / (3 * dof))))
    sig_o = max(ORI_FLOOR, float(np.sqrt((dev[:, 3:] ** 2).sum() / (3 * dof))))
    spread = 1.0 / counts.astype(float)  # (k,) the variance of a mean, in sigma^2
    if reference is not None:
        ref = np.asarray(reference, float)[keys]
        known = np.all(np.isfinite(ref), axis=1)
        means = np.where(known[:, None], means - np.nan_to_num(ref), means)
        spread = spread + known
    ex_p = np.linalg.norm(means[:, :3], axis=1) - CHI3_997 * sig_p * np.sqrt(spread)
    ex_o = np.linalg.norm(means[:, 3:], axis=1) - CHI3_997 * sig_o * np.sqrt(spread)
    return (float(max(ex_p.max(initial=0.0), 0.0)), float(max(ex_o.max(initial=0.0), 0.0)))


def correction_bound(tracker: Tracker, model: DecomposedIK, q: np.ndarray,
                     allowance: tuple[float, float] = (0.0, 0.0),
                     ) -> tuple[float, float, dict]:
    """What the tracked correction may be off by at commanded joints q (k, 6), for a
    certificate: 3 sigma of its estimate (the tracker's information, whitened) through the
    prediction's Jacobian, plus the most one reading in it that was off unseen moves the
    prediction there (:meth:`Tracker.bad_reading`), plus ``allowance`` (m, rad): what the
    executed correction may trail the tracker by and the persistent innovation the
    detector lets pass. -> (position m, orientation rad, terms)."""
    J = jacobian(model, tracker.correction, q)                    # (k, 6, 9) m or rad per c
    cov = tracker.cov
    jp, jo = J[:, :3], J[:, 3:]
    var_p = np.linalg.eigvalsh(jp @ cov @ np.swapaxes(jp, 1, 2))[:, -1]
    var_o = np.linalg.eigvalsh(jo @ cov @ np.swapaxes(jo, 1, 2))[:, -1]
    stat_p = 3.0 * float(np.sqrt(max(var_p.max(), 0.0)))
    stat_o = 3.0 * float(np.sqrt(max(var_o.max(), 0.0)))
    read_p, read_o = tracker.bad_reading(J)
    # the arm goes on creeping while the task runs: the tracked rate over its readings
    dr = J @ tracker.rate * len(q)                                # (k, 6)
    rate_p = float(np.linalg.norm(dr[:, :3], axis=1).max())
    rate_o = float(np.linalg.norm(dr[:, 3:], axis=1).max())
    pos = stat_p + read_p + rate_p + allowance[0]
    ori = stat_o + read_o + rate_o + allowance[1]
    return pos, ori, {"correction_stat_pos_m": stat_p, "correction_reading_pos_m": read_p,
                      "correction_rate_pos_m": rate_p, "correction_allowance_m": allowance[0],
                      "correction_ori_rad": ori}


def fit_tracker(fit: CorrectionFit, info0: np.ndarray, weak: np.ndarray | None = None,
                window: int = WINDOW) -> Tracker:
    """A tracker started from a targeted campaign's fit: its readings are the estimate's,
    each off unseen by at most its leave-one-out residual plus what noise hides (HIDE6)."""
    return Tracker.start(fit.correction.vector, fit.info, info0, window, H=fit.H,
                         off=fit.loo + HIDE6, weak=weak)


#: a direction of the correction whose information per work reading is below this share of
#: the best excited one's is one the work hardly tells (Tracker's ``weak``)
EXCITED = 1e-3


def weak_directions(model: DecomposedIK, q: np.ndarray, scales: np.ndarray) -> np.ndarray:
    """The directions of the correction (9, m) that readings at the work's joints q (n, 6)
    hardly excite: eigenvectors of their whitened information below EXCITED of the
    largest."""
    H = jacobian(model, Correction(), q) / scales[None, :, None]
    w, V = np.linalg.eigh(np.einsum("nik,nil->kl", H, H))
    return V[:, w < EXCITED * w.max()]


def check_model(model: DecomposedIK) -> None:
    """Only a plain trig model (not residual, not a PSOM) is corrected on-line."""
    if model.config.basis != "trig" or model.config.residual:
        raise SafelearnError("on-line relearning corrects a plain trig model (relearn with "
                             "--basis trig, without --residual); a Local PSOM is "
                             "campaign-only")
    if model.reading_sigma_m is None:
        raise SafelearnError("the model's readings were not checked against each other: it "
                             "has no noise model to watch readings by")
