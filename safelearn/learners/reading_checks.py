"""The checks of a fit's readings, and what one bad reading that passed them can do.

Every reading is checked against the fit of the others (leave-one-out): the theta-grid's
wrist points (:func:`check_readings`), the readings at theta0 Delta-X is fitted from
(:func:`check_offset_readings`), the orientations of both grids (:func:`check_rotations`)
and the repeated readings of a validation pose (:func:`check_repeats`); one beyond
OUTLIER_SIGMAS of its own sigma raises OutlierReading. Readings repeated at the same joints
show the sensor's noise whatever the model (:func:`repeated_noise`,
:func:`check_declared_noise`). The undetected errors (:func:`undetected_reading_error`,
:func:`undetected_rotation_error`) bound what an accepted bad reading moves the fit by.
Metres and radians.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.stats import chi2

from ..basis import TrigModel
from ..errors import NoisierThanDeclared, OutlierReading
from ..records import Record, stack
from ..rotation import geodesic, project_so3
from .config import DecomposedConfig
from .solving import POS_C

#: a leave-one-out residual beyond this many of its sigmas is a bad reading (the norm of
#: three normal components exceeds 6 sigma with probability ~1e-7)
OUTLIER_SIGMAS = 6.0
CHI3_MEDIAN = 1.538  # median of the norm of three standard normal components
#: 99.73 % quantile of the norm of three standard normal components (the "3 sigma" of a
#: 3-vector): what measurement noise can hide of a bad reading in its leave-one-out residual
CHI3_997 = 3.7625


#: the declared orientation noise of a reading (rad, per axis) where the configuration
#: names none (the scene's prior names one: ``measurement_mrad``)
MEASUREMENT_RAD = 1e-4
#: the least noise a reading is credited with (its resolution, per axis): the floor of the
#: noise the checks and the certificates measure from the readings
RESOLUTION_M, RESOLUTION_RAD = 1e-6, 1e-6
#: readings noisier than declared, beyond this risk of a false alarm, stop the campaign
RISK_NOISIER = 1e-3
#: Omega0's nine elements among F's outputs; G's nine
OMEGA0_C, ROT_C = np.arange(3, 12), np.arange(9)


def reading_sigma(leverage: np.ndarray, loo: np.ndarray, floor: float) -> float:
    """The position noise the readings show (m): the median of their studentized residuals
    (robust: one bad reading does not move it), at least the noise model ``floor``."""
    stud = loo * np.sqrt(np.maximum(1.0 - leverage, 1e-12))
    return max(floor, float(np.median(stud)) / CHI3_MEDIAN)


def _per_reading(h: np.ndarray, sigma: float, k: float) -> np.ndarray:
    """k sigma / sqrt(1 - h): k of a leave-one-out residual's noise at leverage ``h`` (N,)."""
    return k * sigma / np.sqrt(np.maximum(1.0 - np.asarray(h), 1e-12))


def _undetected(loo: np.ndarray, h: np.ndarray, sigma: float, k: float = CHI3_997,
                ) -> np.ndarray:
    """What a reading that passed its check can be off by (N,): its leave-one-out residual
    plus k (default CHI3_997) of the residual's noise."""
    return loo + _per_reading(h, sigma, k)


def _flag(loo: np.ndarray, h: np.ndarray, sigma: float, rows: np.ndarray, knots: np.ndarray,
          role: str, unit: str = "m") -> None:
    """Raise OutlierReading when a leave-one-out residual ``loo`` (N,) m exceeds
    OUTLIER_SIGMAS of its sigma (leverage ``h`` (N,)): for the reading furthest beyond,
    with every reading beyond in ``flagged`` (worst first: a bad reading also shows in the
    residuals of the readings the fit cannot tell it from)."""
    tau = _per_reading(h, sigma, OUTLIER_SIGMAS)
    order = np.argsort(-(loo / tau), kind="stable")
    bad = [int(i) for i in order if loo[i] > tau[i]]
    if bad:
        w = bad[0]
        raise OutlierReading(int(knots[w]), float(loo[w]), float(tau[w]), record=int(rows[w]),
                             role=role, flagged=[int(rows[i]) for i in bad], unit=unit)


def resolution(cfg: DecomposedConfig) -> tuple[float, float]:
    """The least noise a reading is credited with (m, rad per axis): the configuration's,
    else RESOLUTION_M / RESOLUTION_RAD."""
    return (RESOLUTION_M if cfg.resolution_m is None else cfg.resolution_m,
            RESOLUTION_RAD if cfg.resolution_rad is None else cfg.resolution_rad)


def repeated_noise(records: list[Record]) -> tuple[np.ndarray, int, float, int]:
    """The noise that readings repeated at the same joints show, whatever the model: the
    per-axis sums of squared deviations from their poses' means (3,) m^2 and their degrees
    of freedom (sum of m - 1 over poses read m >= 2 times), and the same for orientation
    (the squared angles to each pose's mean rotation, rad^2, 3 per reading's dof)."""
    groups: dict[tuple, list[Record]] = {}
    for r in records:
        groups.setdefault((r.role, r.knot, tuple(np.round(r.q, 12))), []).append(r)
    ss, ss_r, dof = np.zeros(3), 0.0, 0
    for g in groups.values():
        if len(g) < 2:
            continue
        X = np.array([r.position for r in g])
        R = np.array([r.rotation for r in g])
        mean_r = project_so3(R.mean(axis=0)[None])
        ss += np.sum((X - X.mean(axis=0)) ** 2, axis=0)
        ss_r += float(np.sum(geodesic(R, np.repeat(mean_r, len(g), axis=0)) ** 2))
        dof += len(g) - 1
    return ss, dof, ss_r, 3 * dof


def check_declared_noise(records: list[Record], declared_m: float | None,
                         declared_rad: float | None, risk: float = RISK_NOISIER) -> None:
    """Refuse readings that are noisier than the sensor was declared to be (the margins and
    the watches allow for the declared noise): NoisierThanDeclared when the lower
    confidence limit (at ``risk``) of the noise that repeated readings show
    (:func:`repeated_noise`: free of any model error) exceeds it, per axis for position."""
    ss, dof, ss_r, dof_r = repeated_noise(records)
    if dof == 0:
        return
    pos = float(np.sqrt(ss.max() / chi2.isf(risk / 3, dof)))
    rot = float(np.sqrt(ss_r / chi2.isf(risk, dof_r)))
    if declared_m is not None and pos > declared_m:
        raise NoisierThanDeclared(f"the readings are noisier than the scene declares: "
                                  f"repeated readings show a position noise of at least "
                                  f"{pos * 1e3:.3g} mm per axis, declared "
                                  f"{declared_m * 1e3:.3g} mm (drift_prior.measurement_mm): "
                                  "the margins and watches do not allow for it; check the "
                                  "sensor or declare its noise")
    if declared_rad is not None and rot > declared_rad:
        raise NoisierThanDeclared(f"the readings are noisier than the scene declares: "
                                  f"repeated readings show an orientation noise of at least "
                                  f"{rot * 1e3:.3g} mrad per axis, declared "
                                  f"{declared_rad * 1e3:.3g} mrad (drift_prior."
                                  "measurement_mrad): check the sensor or declare its noise")


def check_readings(f_model: TrigModel, theta: np.ndarray, F: np.ndarray, knots: np.ndarray,
                   floor: float, rows: np.ndarray | None = None,
                   ) -> tuple[float, np.ndarray]:
    """Every theta-grid reading against the fit of the others (leave-one-out, on the wrist
    point): one beyond OUTLIER_SIGMAS of its own sigma raises OutlierReading (``rows``
    (N,): the readings' indices in the campaign's records, for the re-measurement).
    Returns the reading sigma (m) and the leave-one-out residuals (N,) m. A knot of
    leverage near 1 cannot be checked this way (the fit passes through it whatever it
    reads): the plan reads such knots twice (planning.py)."""
    loo, h = f_model.leave_one_out(theta, F, POS_C)
    sigma = reading_sigma(h, loo, floor)
    _flag(loo, h, sigma, np.arange(len(loo)) if rows is None else rows, knots, "theta")
    return sigma, loo


def check_repeats(records: list[Record], sigma: float, sigma_rad: float | None = None,
                  ) -> None:
    """Readings repeated at the same joints (a validation pose's), each against the mean
    of the others at its pose: one further than OUTLIER_SIGMAS of what the noise allows
    (sigma (m) per axis, sqrt(1 + 1/(k - 1)) of it for k readings) raises OutlierReading
    (``record``: its index in ``records``); with ``sigma_rad`` (rad per axis) their
    orientations the same way (the angle to the others' mean rotation, projected on SO(3)).
    """
    groups: dict[tuple, list[int]] = {}
    for i, r in enumerate(records):
        if r.role == "validation":
            groups.setdefault((r.knot, tuple(np.round(r.q, 12))), []).append(i)
    rows, knots, loo, angle, h = [], [], [], [], []
    for (knot, _), idx in groups.items():
        if len(idx) < 2:
            continue
        X = np.array([records[i].position for i in idx])
        R = np.array([records[i].rotation for i in idx])
        for j, i in enumerate(idx):
            others = np.delete(X, j, axis=0).mean(axis=0)
            mean_r = project_so3(np.delete(R, j, axis=0).mean(axis=0)[None])
            rows.append(i)
            knots.append(knot)
            loo.append(float(np.linalg.norm(X[j] - others)))
            angle.append(float(geodesic(R[j][None], mean_r)[0]))
            h.append(1.0 - 1.0 / (1.0 + 1.0 / (len(idx) - 1)))  # 1/(1-h) = 1 + 1/(k-1)
    if rows:
        _flag(np.array(loo), np.array(h), sigma, np.array(rows), np.array(knots),
              "validation")
        if sigma_rad is not None:
            _flag(np.array(angle), np.array(h), sigma_rad, np.array(rows), np.array(knots),
                  "validation", "rad")


@dataclass(frozen=True)
class RotationCheck:
    """What the orientation check of the readings found: the orientation noise they show
    ``sigma_rad`` (per axis, at least the floor) and each reading's leave-one-out angle
    (rad): ``theta_loo_rad`` (N_theta,) of Omega0 at the theta-grid's readings,
    ``nu_loo_rad`` (N_nu,) of G at the nu-grid's (rows of the model's knots)."""

    sigma_rad: float
    theta_loo_rad: np.ndarray
    nu_loo_rad: np.ndarray


def rotation_loo(model: TrigModel, at: np.ndarray, y: np.ndarray, outputs: np.ndarray,
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Each reading's leave-one-out residual on the nine elements ``outputs`` of a rotation
    as an angle (rad: the element norm / sqrt(2), as ``error_estimate`` reads them), and
    the leverages. -> (N,), (N,)"""
    loo, h = model.leave_one_out(at, y, outputs)
    return loo / np.sqrt(2.0), h


def check_rotations(f_model: TrigModel, theta: np.ndarray, F: np.ndarray,
                    f_outputs: np.ndarray, th_knots: np.ndarray, th_rows: np.ndarray,
                    g_model: TrigModel, nu: np.ndarray, G: np.ndarray, nu_knots: np.ndarray,
                    nu_rows: np.ndarray, floor_rad: float,
                    reference: np.ndarray | None = None) -> RotationCheck:
    """The orientation of every reading against the fit of the others, as positions are
    (:func:`check_readings`): Omega0 at the theta-grid's readings (F's ``f_outputs``) and G
    at the nu-grid's. One beyond OUTLIER_SIGMAS of its sigma raises OutlierReading (role
    ``theta`` or ``nu``, ``record`` its row in the campaign's records), with every reading
    beyond in ``flagged``, worst first, except that a nu reading that is the reference
    (``reference`` (N_theta,): the row of ``nu`` each theta reading's Omega0 was taken
    against, -1 none) of two or more flagged theta readings comes first: a bad reference
    turns all their Omega0 alike, and they disagree with the others while it is the cause;
    the reference of a single flagged theta reading comes after the readings beyond. The
    noise is one sigma for both (the same sensor), from the readings of both, at least
    ``floor_rad``. A reading of leverage near 1 cannot be checked (the fit passes through
    it): the plan gives each grid more knots than coefficients, or reads such knots twice;
    the certificate's term for what an unchecked one can do is then unbounded."""
    lf, hf = rotation_loo(f_model, theta, F, f_outputs)
    lg, hg = rotation_loo(g_model, nu, G, ROT_C)
    sigma = reading_sigma(np.concatenate([hf, hg]), np.concatenate([lf, lg]), floor_rad)
    tf, tg = _per_reading(hf, sigma, OUTLIER_SIGMAS), _per_reading(hg, sigma, OUTLIER_SIGMAS)
    beyond = sorted([(lf[i] / tf[i], "theta", i) for i in np.flatnonzero(lf > tf)]
                    + [(lg[j] / tg[j], "nu", j) for j in np.flatnonzero(lg > tg)],
                    key=lambda x: -x[0])
    if beyond:
        refs = [] if reference is None else [int(reference[i]) for _, g, i in beyond
                                             if g == "theta" and reference[i] >= 0]
        shared = [j for j in dict.fromkeys(refs) if refs.count(j) >= 2]
        single = [j for j in dict.fromkeys(refs) if refs.count(j) == 1]
        order = ([("nu", j) for j in shared] + [(g, int(i)) for _, g, i in beyond
                                                if not (g == "nu" and i in shared)])
        order += [("nu", j) for j in single if ("nu", j) not in order]
        role, w = order[0]
        loo, tau, rows, knots = ((lf, tf, th_rows, th_knots) if role == "theta"
                                 else (lg, tg, nu_rows, nu_knots))
        raise OutlierReading(int(knots[w]), float(loo[w]), float(tau[w]),
                             record=int(rows[w]), role=role, unit="rad",
                             flagged=[int((th_rows if g == "theta" else nu_rows)[i])
                                      for g, i in order])
    return RotationCheck(sigma, lf, lg)


def undetected_rotation_error(f_model: TrigModel, theta: np.ndarray, theta_loo: np.ndarray,
                              g_model: TrigModel, nu: np.ndarray, nu_loo: np.ndarray,
                              reference: np.ndarray, sigma: float, q: np.ndarray,
                              k: float = CHI3_997) -> np.ndarray:
    """The most one bad orientation reading that passed :func:`check_rotations` can turn
    the model's Omega = Omega0(theta)^T G(nu) at ``q`` (n, 6) (rad, (n,)).

    A theta-grid reading i off by an angle d turns Omega0 at theta by at most
    |a_i(theta)| d (its influence); a nu-grid reading j turns G at nu by |b_j(nu)| d and,
    being the reference Omega(theta0, nu') of every theta reading at its wrist
    (``reference`` (N_theta,): the nu reading each theta reading's Omega0 was taken against,
    -1 for none that was checked), turns all their Omega0 readings by the same rotation,
    hence Omega0 at theta by |sum of their a_i(theta)| d. What each reading can be off by
    unseen is its leave-one-out angle + k sigma / sqrt(1 - h) (k: the quantile of that
    noise's norm, CHI3_997 by default). The bound is the worst single reading of either
    grid."""
    q = np.asarray(q, dtype=float).reshape(-1, 6)
    A = f_model.influence(q[:, :3], theta)  # (n, N_theta)
    B = g_model.influence(q[:, 3:], nu)  # (n, N_nu)
    if np.any(reference < 0):  # an Omega0 reference nobody checked
        return np.full(len(q), np.inf)
    d_th = _undetected(theta_loo, f_model.leverage(theta), sigma, k)
    d_nu = _undetected(nu_loo, g_model.leverage(nu), sigma, k)
    shared = np.zeros_like(B)  # (n, N_nu): the theta readings taken against each
    np.add.at(shared.T, reference, A.T)
    by_theta = (np.abs(A) * d_th[None, :]).max(axis=1, initial=0.0)
    by_nu = ((np.abs(B) + np.abs(shared)) * d_nu[None, :]).max(axis=1, initial=0.0)
    return np.maximum(by_theta, by_nu)


def undetected_reading_error(f_model: TrigModel, theta: np.ndarray, loo: np.ndarray,
                             sigma: float, s: np.ndarray) -> np.ndarray:
    """The most one bad reading that passed :func:`check_readings` can move the fitted wrist
    point at ``s`` (n, 3) (m, (n,)).

    A reading off by d moves the fit at s by a_i(s) d, a_i(s) = phi(s)^T (Phi^T Phi)^-1
    phi_i (the hat matrix's row); its leave-one-out residual is d plus the noise of the
    others' prediction (std sigma / sqrt(1 - h_i) per component), so an accepted reading
    is off by at most |loo_i| + CHI3_997 sigma / sqrt(1 - h_i). The bound is the largest
    |a_i(s)| times that over the readings ``theta`` (N, 3) with residuals ``loo`` (N,).
    """
    A = f_model.influence(s, theta)  # (n, N)
    h = f_model.leverage(theta)
    d = _undetected(loo, h, sigma)
    return (np.abs(A) * d[None, :]).max(axis=1, initial=0.0)


def check_offset_readings(records: list[Record], rows: np.ndarray, floor: float,
                          ) -> tuple[float, np.ndarray, int]:
    """The readings at theta0 that Delta-X is fitted from (X_i = X* + Omega_i v), each
    against the fit of the others (leave-one-out on the 3-vector); one beyond
    OUTLIER_SIGMAS of its sigma raises OutlierReading. Returns the most one accepted bad
    reading can move v (m), as for :func:`undetected_reading_error`, the per-axis sums of
    the squared residuals (3,) m^2 and their degrees of freedom (3 n - 6 over the axes:
    n - 2 per axis)."""
    _, X, R = stack(records)
    n = len(records)
    A = np.concatenate([np.tile(np.eye(3), (n, 1, 1)), R], axis=2)  # (n, 3, 6)
    M = np.linalg.pinv(A.reshape(-1, 6))  # (6, 3n)
    sol = M @ X.reshape(-1)
    e = X - A @ sol  # (n, 3)
    Mi = M.reshape(6, n, 3).transpose(1, 0, 2)  # (n, 6, 3): each reading's effect on (X*, v)
    H = A @ Mi  # (n, 3, 3) the hat matrix's diagonal blocks
    loo = np.linalg.norm(np.linalg.solve(np.eye(3) - H, e[:, :, None])[..., 0], axis=1)
    h = np.linalg.eigvalsh((H + np.swapaxes(H, 1, 2)) / 2)[:, -1]
    sigma = reading_sigma(h, loo, floor)
    _flag(loo, h, sigma, rows, np.array([r.knot for r in records]), "theta0")
    gain = np.linalg.norm(Mi[:, 3:, :], ord=2, axis=(1, 2))  # (n,) |dv| per |d|
    d = _undetected(loo, h, sigma)
    return float(np.max(gain * d, initial=0.0)), np.sum(e**2, axis=0), n - 2
