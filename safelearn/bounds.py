"""The error bound of a learned model at joints: one statistical model, each term once.

The model of a reading: the tool pose of the real arm plus noise, independent between
readings, of zero mean; in position of std at most ``sigma`` per axis, in orientation a
small rotation of std at most ``sigma_r`` per axis (isotropic); at most ONE reading of
the campaign is biased (a bad reading) by any amount its check let pass. The learned
functions are least-squares trig fits, linear in the readings: the value of F at theta
is sum_i a_i(theta) y_i (``a_i`` the hat matrix's row, ``TrigModel.influence``), its
noise variance sigma^2 h(theta) per axis (``h`` the leverage, ``query_leverage``).

Position, at each joint vector q of a task (the tool point, m):

    noise and one bad reading   max_i [ |a_i(q)| (l_i + s_i)
                                        + k_p sigma_i sqrt(h(q) + a_i(q)^2 / (1 - h_i)) ]
        exact for a linear fit: F(q) = F_-i(q) + a_i(q) l_i, with l_i reading i's
        leave-one-out residual (what the others' fit F_-i predicts there, minus the
        reading) and F_-i the fit without reading i, whose error at q is noise alone
        when i is the bad reading, of variance sigma^2 (h(q) + a_i^2 / (1 - h_i))
        (Sherman-Morrison). Whichever reading is the bad one (or none), its i is in the
        max; s_i = T (1 + Lambda(x_i) / (1 - h_i)) is what truncation can put into l_i.
        k_p: the quantile of the largest 3-D noise norm over the task's path at
        RISK_POSITION, for the fit without reading i (``tube_quantile``: Bonferroni
        over the path's points, or the tube bound of the path's correlated points),
        studentised: sigma_i is ESTIMATED (the fits' residual sum of squares over its
        degrees of freedom less one, ``position_sigma``), independent of the fit's noise
        for Gaussian least squares, and k_p integrates the quantile over the estimate's
        chi-square spread (``studentised_tube_quantile``) instead of multiplying a
        known-sigma quantile by sigma's upper confidence limit.
    Delta-X                     2 dv: the most one accepted bad reading of the Delta-X
                                readings moves v (it enters X* and X)
    truncation                  (1 + Lambda(q)) T: the harmonics above the fit's degree
                                (``TrigModel.truncation``, from the decay of the
                                coefficients) and what the fit makes of them at q
    lever                       |v| x the orientation bound (the rotation carries the tool)

Orientation (rad), Omega = Omega0(theta)^T G(nu):

    noise       k_o sigma_rU sqrt(h_G(nu) + h_F(theta) + sum_j (c_j^2 + 2 |c_j b_j(nu)|)):
                G's fit, Omega0's fit, and the reference readings Omega(theta0, nu') the
                Omega0 readings were taken against: a reference's noise is common to all
                the readings taken against it (the fit passes it on whole, c_j(theta) the
                sum of their weights, about 1 for a single reference; the residuals cannot
                show it), and it is a nu-grid reading, of weight b_j in G: one linear
                combination of independent readings' noise, its variance bounded so
    one bad reading   the worst single reading (``undetected_rotation_error``): what it
                can be off by unseen, its leave-one-out angle + k_o sigma_rU / sqrt(1 - h)
    truncation  of G and of Omega0 as for position

sigma_U, sigma_rU: the upper confidence limits of the noise the readings show (the
residuals of the fits: F's and Delta-X's for position, per axis, the largest of the three
(noise need not be isotropic); G's for orientation (its readings are the readings
themselves; Omega0's carry their reference's noise too); chi-square with
their degrees of freedom, at RISK_SIGMA), never less than the
resolution a reading is credited with (the configuration's, fitting.resolution). An
undetected bad reading or a truncation only inflates them. sigma_U serves the
orientation terms, the validation test's own noise and the watches; the position term
uses the estimate itself with its studentised quantile (above), which pays for the
estimate's spread once, at the path's own risk.

Validation is a test, not a term: at each validation pose the misfit of the mean of its
readings must lie within the bound there (its noise quantiles spread over the poses) plus
the noise of the readings' mean (at RISK_VALIDATION / 2 over the poses); a model that
fails it is certified for nothing (a good model fails with probability about 1.3e-3).

Risk: the bound of one task fails with probability at most RISK_TASK (the noise events
of position, orientation and the two sigmas, union bound), a campaign's certificates
together at most RISK_SIGMA + tasks x (RISK_TASK - RISK_SIGMA). Assumptions the risk does
not cover: the noise model above (independent, zero-mean, isotropic in orientation), at
most one bad reading, and the harmonics' decay of the truncation term.

A model whose functions are not trig fits (a Local PSOM, the nominal model) has no
residual to measure its noise by: its own error estimate (``error_estimate``) is used,
and its readings were not checked (its certificates are refused, certificates.py).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np
from scipy.special import erfc
from scipy.stats import chi2
from scipy.stats import f as f_dist

from .basis import TrigModel
from .learners import DecomposedIK
from .learners.fitting import resolution, undetected_rotation_error
from .learners.forward import forward_pose
from .records import VIA, Record, stack
from .robot import N_JOINTS, Robot
from .rotation import geodesic, project_so3
from .safety.scene import DriftPrior

#: per task, the probability that noise carries the true error past its bound
RISK_TASK = 1e-3
RISK_SIGMA = 2e-4  # the two noise estimates (position, orientation: half each); per campaign
RISK_POSITION = 4e-4  # position noise and one bad reading, over a task's waypoints
RISK_ORIENTATION = 2e-4  # orientation noise, over a task's waypoints
RISK_ORIENTATION_READING = 2e-4  # what one bad orientation reading can hide in its noise
#: false refusal of a good model by its validation, over the validation poses
RISK_VALIDATION = 1e-3

POS, OMEGA0, ALL9 = np.arange(3), np.arange(3, 12), np.arange(9)


def chi3(risk: float) -> float:
    """The norm of a 3-D standard Gaussian exceeds this with probability ``risk``."""
    return float(np.sqrt(chi2.isf(risk, 3)))


def tube_quantile(length: np.ndarray | float, risk: float, points: int) -> np.ndarray:
    """The quantile u of the largest 3-D noise norm over a path of ``points`` points (in
    units of each point's own std): P(max_p |Z_p| > u) <= risk, for Z_p = n_p . z with z
    three independent standard Gaussian vectors (one per axis) and unit vectors n_p whose
    consecutive angles sum to ``length`` (rad; any shape).

    Of two bounds the smaller: Bonferroni over the points, chi3(risk / points), and the
    tube bound (Hotelling-Naiman; a Rice upcrossing count): max_p |Z_p| > u only if
    |Z_1| > u or, between two consecutive points, |Z| crosses u upward; between n_p and
    n_p+1 the great-circle interpolation n(s) makes Z(s) a chi-3 process of
    s-rate theta_p whose expected upcrossings of u are theta_p u^2 exp(-u^2 / 2) / pi,
    so P <= P(chi3 > u) + length u^2 exp(-u^2 / 2) / pi. Near points (a task's dense
    path) are strongly correlated: the tube bound is then close to one point's quantile,
    where Bonferroni pays for every point as if independent."""
    length = np.asarray(length, dtype=float)
    lo = np.full(length.shape, chi3(risk))
    hi = np.full(length.shape, chi3(risk / max(1, points)))

    def excess(u: np.ndarray) -> np.ndarray:  # decreasing in u above sqrt(2)
        return chi2.sf(u * u, 3) + length * u * u * np.exp(-u * u / 2) / np.pi - risk

    bonferroni = excess(hi) > 0  # the tube bound is the looser one there
    for _ in range(60):  # bisection, all paths at once
        mid = 0.5 * (lo + hi)
        above = excess(mid) > 0
        lo, hi = np.where(above, mid, lo), np.where(above, hi, mid)
    return np.where(bonferroni, chi3(risk / max(1, points)), hi)


def chi3_sf(x: np.ndarray) -> np.ndarray:
    """P(|Z| > x) for a 3-D standard Gaussian Z, in closed form (any shape)."""
    x = np.asarray(x, dtype=float)
    return erfc(x / np.sqrt(2.0)) + np.sqrt(2.0 / np.pi) * x * np.exp(-x * x / 2.0)


#: the chi-square distribution of a noise estimate, cut into probability bins finer in
#: the lower tail (where a small estimate makes the studentised norm large)
_BIN_EDGES = np.concatenate([[0.0], np.logspace(-12, -2, 121)[:-1], np.linspace(0.01, 1, 397)])
#: the path lengths (rad) the studentised quantile is tabulated at (0, then geometric)
_LENGTHS = np.concatenate([[0.0], np.geomspace(1e-3, 1e3, 121)])


@lru_cache(maxsize=64)
def _studentised_table(risk: float, points: int, dof: int) -> tuple[np.ndarray, float]:
    """The quantiles of :func:`studentised_tube_quantile` at the lengths ``_LENGTHS``,
    and its Bonferroni quantile (for longer paths)."""
    points = max(1, points)
    bonf = float(np.sqrt(3.0 * f_dist.isf(risk / points, 3, dof)))
    # s = sigma_hat / sigma at the lower end of each probability bin: the conditional
    # risk decreases in s, so the sum over bins is an upper bound of the integral
    s = np.sqrt(chi2.ppf(_BIN_EDGES[:-1], dof) / dof)  # (M,)
    w = np.diff(_BIN_EDGES)
    L = _LENGTHS[:, None]

    def risk_at(u: np.ndarray) -> np.ndarray:  # (K,) -> (K,)
        x = u[:, None] * s[None, :]
        p1 = chi3_sf(x)
        cond = np.minimum(np.minimum(1.0, points * p1),
                          p1 + L * x * x * np.exp(-x * x / 2.0) / np.pi)
        return cond @ w

    lo = np.full(len(_LENGTHS), float(np.sqrt(3.0 * f_dist.isf(risk, 3, dof))))
    hi = np.full(len(_LENGTHS), bonf)
    for _ in range(48):  # bisection, all lengths at once
        mid = 0.5 * (lo + hi)
        above = risk_at(mid) > risk
        lo, hi = np.where(above, mid, lo), np.where(above, hi, mid)
    return np.minimum(hi, bonf), bonf


def studentised_tube_quantile(length: np.ndarray | float, risk: float, points: int,
                              dof: int) -> np.ndarray:
    """The quantile u of the largest 3-D noise norm over a path (:func:`tube_quantile`)
    in units of each point's std computed with the noise ESTIMATED from ``dof`` degrees
    of freedom of residuals independent of the path's noise (a least-squares fit's own,
    under Gaussian noise): P(max_p |Z_p| > u s) <= risk with s^2 = chi2_dof / dof.

    Conditionally on s, the risk is at most the smaller of Bonferroni and the tube bound
    at u s; it is integrated over s's distribution (bins of its probability, each taken
    at its lower end: an upper bound). The quantile is tabulated over path lengths and
    read at the next longer one (it grows with the length): conservative. This replaces
    a known-sigma quantile times an upper confidence limit of sigma, which pays for the
    estimate's spread twice (once at a fixed small risk, whatever the path)."""
    length = np.asarray(length, dtype=float)
    table, bonf = _studentised_table(float(risk), int(points), int(dof))
    i = np.searchsorted(_LENGTHS, length, side="left")
    return np.where(i < len(_LENGTHS), table[np.minimum(i, len(_LENGTHS) - 1)], bonf)


def influence_angles(A: np.ndarray, hk: np.ndarray | None = None) -> np.ndarray:
    """The sum of the angles between consecutive points' influence vectors (rad): of the
    fit, from ``A`` (n, N) its influence at n points in order; with the readings'
    leverages ``hk`` (N,), of each fit without one reading i (N,), whose influence
    c_i(q) = a(q) - a_i(q) (H_i - e_i) / (1 - h_i) has, for a least-squares fit (a H = a),
    the Gram c_i(q) . c_i(q') = a(q) . a(q') + a_i(q) a_i(q') / (1 - h_i)."""
    if len(A) < 2:
        return np.zeros(A.shape[1]) if hk is not None else np.zeros(())
    dot = np.sum(A[:-1] * A[1:], axis=1)  # (n - 1,)
    nn = np.sum(A * A, axis=1)  # (n,)
    if hk is None:
        cos = dot / np.sqrt(nn[:-1] * nn[1:] + 1e-300)
    else:
        w = 1.0 / (1.0 - np.minimum(hk, 1.0 - 1e-12))
        d = nn[:, None] + A**2 * w[None, :]  # (n, N)
        cos = (dot[:, None] + A[:-1] * A[1:] * w[None, :]) / np.sqrt(d[:-1] * d[1:] + 1e-300)
    return np.sum(np.arccos(np.clip(cos, -1.0, 1.0)), axis=0)


@dataclass(frozen=True)
class ErrorBound:
    """Bound of the IK error at a task: ``position`` (m, tool point), ``orientation``
    (rad), and the terms it was built from."""

    position: float
    orientation: float
    terms: dict = field(default_factory=dict)


@dataclass(frozen=True)
class ReadingNoise:
    """The noise the readings show: upper confidence limits ``position_m`` (per axis) and
    ``rotation_rad`` (per axis), the point estimates ``fit_*`` and their degrees of
    freedom. ``inf`` where a fit has no residual to show it (no more readings than
    coefficients)."""

    position_m: float
    rotation_rad: float
    fit_position_m: float
    fit_rotation_rad: float
    position_dof: int
    rotation_dof: int


def noise_upper_limit(ss: np.ndarray, dof: int, risk: float) -> float:
    """Upper confidence limit (at ``risk``) of the largest per-axis noise std, from the
    per-axis sums of squared residuals ``ss`` (k,) of ``dof`` degrees of freedom each:
    sqrt(max ss / chi2_dof(risk)). The largest true std exceeds it only if its own axis's
    limit fails (probability ``risk``), whichever axis it is; inf without a residual."""
    if dof <= 0:
        return np.inf
    return float(np.sqrt(np.max(ss) / chi2.ppf(risk, dof)))


def noise_and_reading(A: np.ndarray, h: np.ndarray, hk: np.ndarray, loo: np.ndarray,
                      slack: np.ndarray | float, sigma: float, k: float | np.ndarray,
                      ) -> np.ndarray:
    """The position term of noise and one bad reading at n points (m, (n,)): max over
    the readings i of |a_i| (l_i + s_i) + k sigma sqrt(h + a_i^2 / (1 - h_i)).

    ``A`` (n, N) the fit's influence of each reading at the points, ``h`` (n,) their
    leverage, ``hk`` (N,) the readings' leverages, ``loo`` (N,) their leave-one-out
    residuals (m), ``slack`` what truncation can add to them, ``sigma`` the noise std
    (per axis), ``k`` the quantile of the 3-D noise norm (one, or (N,) one per reading as
    the bad one: :func:`position_quantiles`)."""
    return reading_terms(A, h, hk, loo, slack, sigma, k).max(axis=1, initial=0.0)


def reading_terms(A: np.ndarray, h: np.ndarray, hk: np.ndarray, loo: np.ndarray,
                  slack: np.ndarray | float, sigma: float, k: float | np.ndarray,
                  ) -> np.ndarray:
    """The term of :func:`noise_and_reading` for each reading as the bad one (n, N) m."""
    hk = np.minimum(hk, 1.0 - 1e-12)
    return (np.abs(A) * (np.asarray(loo) + slack)[None, :]
            + k * sigma * np.sqrt(h[:, None] + A**2 / (1.0 - hk)[None, :]))


def reading_noise(model: DecomposedIK) -> ReadingNoise | None:
    """The noise of a trig model's readings from its fits' residuals (None: not trig)."""
    f, g = model.f_learned, model.g_learned
    if not (isinstance(f, TrigModel) and isinstance(g, TrigModel)):
        return None
    dof_f = f.n_knots - f.coef.shape[0]
    dof_g = g.n_knots - g.coef.shape[0]
    floor_m, floor_rad = resolution(model.config)
    pos = fit_pos = np.inf
    ss = f.rms_fit[POS] ** 2 * f.n_knots  # per axis: sigma^2 chi2(dof)
    dof_p = max(dof_f, 0)
    if model.offset_ss_m2 is not None and model.offset_dof:  # Delta-X's readings too
        ss, dof_p = ss + model.offset_ss_m2, dof_p + int(model.offset_dof)
    if dof_p > 0:
        fit_pos = float(np.sqrt(ss.max() / dof_p))
        pos = max(floor_m, noise_upper_limit(ss, dof_p, RISK_SIGMA / 2))
    rot = fit_rot = np.inf
    dof_r = 3 * max(dof_g, 0)
    if dof_g > 0:  # G's readings are the readings themselves (Omega0's carry their
        # reference's noise too); nine elements carry twice a rotation vector's norm^2
        ss = np.sum(g.rms_fit[ALL9] ** 2) * g.n_knots / 2
        fit_rot = float(np.sqrt(ss / dof_r))
        rot = max(floor_rad, noise_upper_limit(np.array([ss]), dof_r, RISK_SIGMA / 2))
    return ReadingNoise(pos, rot, fit_pos, fit_rot, dof_p, dof_r)


def orientations_checked(model: DecomposedIK) -> bool:
    """Were the orientations of the model's readings checked against each other (its
    one-bad-reading term for orientation known)?"""
    return (model.reading_sigma_rad is not None and model.reading_loo_rad is not None
            and model.nu_loo_rad is not None and model.reference_nu is not None)


def _trig_terms(model: DecomposedIK, q: np.ndarray, noise: ReadingNoise, points: int,
                ) -> dict[str, np.ndarray]:
    """Each term of the module docstring at joint vectors ``q`` (n, 6), the noise
    quantiles taken over ``points`` points. -> name -> (n,)"""
    f, g = model.f_learned, model.g_learned
    assert isinstance(f, TrigModel) and isinstance(g, TrigModel)  # as reading_noise found
    th, nu = q[:, :3], q[:, 3:]
    kt, kn = model.knots_theta, model.knots_nu
    k_o = chi3(RISK_ORIENTATION / points)
    sr = noise.rotation_rad
    checked = model.reading_loo_m is not None
    s, dof = position_sigma(model, noise, checked)
    # truncation: T everywhere it is not fitted, plus what the fit makes of it
    t_pos = f.truncation_error(th, POS, knots=kt)
    t_ori = (g.truncation_error(nu, ALL9, rotation=True, knots=kn)
             + f.truncation_error(th, OMEGA0, rotation=True, knots=kt))
    h = f.query_leverage(th)
    A = f.influence(th, kt)  # (n, N_theta)
    tube = points == len(q)  # the points are the path (else Bonferroni over ``points``)
    if model.reading_loo_m is not None:
        hk, slack = _reading_slack(f, kt)
        k_p = position_quantiles(A, hk, points, tube, dof)
        pos = noise_and_reading(A, h, hk, model.reading_loo_m, slack, s, k_p)
    else:
        k_p = position_quantiles(A, None, points, tube, dof)
        pos = k_p * s * np.sqrt(h)
    # orientation noise: G's fit, Omega0's fit, and the reference readings' noise that
    # every Omega0 reading taken against them shares (c_j the sum of their weights); a
    # reference is a nu-grid reading, so its weight in G (b_j) and c_j may add
    B = g.influence(nu, kn)  # (n, N_nu)
    ref = model.reference_nu
    if ref is not None and len(ref) == A.shape[1] and np.all(ref >= 0):
        shared = np.zeros((len(q), len(kn)))
        np.add.at(shared.T, ref, A.T)
    else:  # the references are not known: the worst, all Omega0 readings on the nu
        # reading of largest weight
        shared = np.zeros((len(q), len(kn)))
        shared[np.arange(len(q)), np.argmax(np.abs(B), axis=1)] = A.sum(axis=1)
    var = (g.query_leverage(nu) + h + np.sum(shared**2, axis=1)
           + 2 * np.sum(np.abs(shared) * np.abs(B), axis=1))
    o_noise = k_o * sr * np.sqrt(var)
    o_read = np.zeros(len(q))
    if orientations_checked(model):
        assert (model.reading_loo_rad is not None and model.nu_loo_rad is not None
                and model.reference_nu is not None)  # as orientations_checked found
        o_read = undetected_rotation_error(
            f, kt, model.reading_loo_rad, g, kn, model.nu_loo_rad, model.reference_nu, sr, q,
            k=chi3(RISK_ORIENTATION_READING / points))
    lever = float(np.linalg.norm(model.v))
    dv = 2 * (model.offset_reading_m or 0.0)
    ori = o_noise + o_read + t_ori
    return {"noise_and_reading_pos_m": pos, "truncation_pos_m": t_pos,
            "offset_reading_pos_m": np.full(len(q), dv),
            "noise_ori_rad": o_noise, "undetected_reading_ori_rad": o_read,
            "truncation_ori_rad": t_ori, "orientation_lever_pos_m": ori * lever,
            "position": pos + t_pos + dv + ori * lever, "orientation": ori}


def position_quantiles(A: np.ndarray, hk: np.ndarray | None, points: int,
                       tube: bool = True, dof: int | None = None) -> np.ndarray:
    """The position noise quantile k_p over the points of a path at RISK_POSITION: for
    each reading as the bad one (N,) (with its leverages ``hk``; the fit without it is
    the one whose noise the term counts), or for the fit itself (``hk`` None, a scalar
    array). ``A`` (n, N) the fit's influence at the path's points, in order;
    :func:`tube_quantile`, or Bonferroni over ``points`` alone if not ``tube``. With
    ``dof``, for a sigma estimated from that many degrees of freedom
    (:func:`studentised_tube_quantile`; Bonferroni alone as the length beyond any)."""
    if not tube:
        shape = () if hk is None else (A.shape[1],)
        if dof is not None:
            return studentised_tube_quantile(np.full(shape, np.inf), RISK_POSITION, points,
                                             dof)
        return np.full(shape, chi3(RISK_POSITION / max(1, points)))
    length = influence_angles(A, hk)
    if dof is not None:
        return studentised_tube_quantile(length, RISK_POSITION, points, dof)
    return tube_quantile(length, RISK_POSITION, points)


def position_sigma(model: DecomposedIK, noise: ReadingNoise, checked: bool,
                   ) -> tuple[float, int | None]:
    """The sigma (m, per axis) the position term multiplies, and the degrees of freedom
    it was estimated from (None: an upper confidence limit, the quantile then that of a
    known sigma).

    The estimate from the fits' residuals (F's and Delta-X's, the largest axis) is
    independent of the fit's noise at any point (Gaussian least squares), so the term's
    quantile is the studentised one and no confidence limit of sigma is paid for. With
    the readings ``checked`` (one of them maybe the bad one), the noise counted is that
    of the fit without reading i, whose residuals' sum of squares is at most the fit's
    (it loses (1 - h_i) l_i^2 >= 0) on one degree of freedom less: sigma is the fit's sum
    of squares over dof - 1, at least the resolution a reading is credited with. A bad
    reading or a truncation in the residuals only makes it larger."""
    dof = noise.position_dof - (1 if checked else 0)
    if dof < 1 or not np.isfinite(noise.fit_position_m):
        return noise.position_m, None
    floor_m, _ = resolution(model.config)
    s = noise.fit_position_m * np.sqrt(noise.position_dof / dof)
    return max(floor_m, float(s)), dof


def _reading_slack(f: TrigModel, kt: np.ndarray) -> tuple[np.ndarray, np.ndarray | float]:
    """The theta readings' leverages (N,) (below 1) and what truncation can put into each
    one's leave-one-out residual, s_i = T (1 + Lambda(x_i) / (1 - h_i)) (m; 0 without a
    truncation term)."""
    hk = np.minimum(f.leverage(kt), 1.0 - 1e-12)
    T = float(np.linalg.norm(f.truncation(POS))) if min(f.degree) >= 2 else 0.0
    return hk, (T * (1.0 + f.lebesgue(kt, kt) / (1.0 - hk)) if T > 0 else 0.0)


def position_reading_terms(model: DecomposedIK, q: np.ndarray) -> np.ndarray | None:
    """The position term of noise and one bad reading at joint vectors ``q`` (n, 6) for
    each theta reading (rows of the model's knots) as the bad one, (n, N) m (the noise
    quantile over the n points); None for a model whose readings were not checked."""
    noise = reading_noise(model)
    if noise is None or model.reading_loo_m is None:
        return None
    f, kt = model.f_learned, model.knots_theta
    assert isinstance(f, TrigModel)  # as reading_noise found
    q = np.asarray(q, dtype=float).reshape(-1, 6)
    hk, slack = _reading_slack(f, kt)
    A = f.influence(q[:, :3], kt)
    s, dof = position_sigma(model, noise, True)
    return reading_terms(A, f.query_leverage(q[:, :3]), hk, model.reading_loo_m, slack,
                         s, position_quantiles(A, hk, len(q), dof=dof))


def _other_terms(model: DecomposedIK, q: np.ndarray) -> dict[str, np.ndarray]:
    """A model that is no trig fit: its functions' own error estimates (their
    interpolation error; 0 for the nominal model)."""
    f, g = model.f_learned, model.g_learned
    near = bool(f.touches(q[:, :3], model.missing_theta).any()
                or g.touches(q[:, 3:], model.missing_nu).any())
    kt, kn = model.knots_theta, model.knots_nu
    own_p = f.error_estimate(q[:, :3], POS, widen=near, knots=kt)
    own_o = (g.error_estimate(q[:, 3:], ALL9, rotation=True, widen=near, knots=kn)
             + f.error_estimate(q[:, :3], OMEGA0, rotation=True, widen=near, knots=kt))
    lever = own_o * float(np.linalg.norm(model.v))
    return {f"{f.error_label}_pos_m": own_p, f"{g.error_label}_ori_rad": own_o,
            "orientation_lever_pos_m": lever, "position": own_p + lever,
            "orientation": own_o}


def pointwise_bound(model: DecomposedIK, q: np.ndarray, points: int | None = None,
                    ) -> dict[str, np.ndarray]:
    """The terms of the bound at each joint vector ``q`` (n, 6) (``position`` m and
    ``orientation`` rad their sums), the noise quantiles over ``points`` (default n)
    points. -> name -> (n,)"""
    q = np.asarray(q, dtype=float).reshape(-1, 6)
    noise = reading_noise(model)
    if noise is None:
        return _other_terms(model, q)
    return _trig_terms(model, q, noise, max(1, len(q) if points is None else points))


def _poses(validation: list[Record]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Joints (V, 6), mean position (V, 3), mean rotation (V, 3, 3) (projected on SO(3))
    and number of readings (V,) of each validation pose."""
    groups: dict[int, list[Record]] = {}
    for r in validation:
        groups.setdefault(r.knot, []).append(r)
    q = np.array([g[0].q for g in groups.values()])
    X = np.array([np.mean([r.position for r in g], axis=0) for g in groups.values()])
    R = project_so3(np.array([np.mean([r.rotation for r in g], axis=0) for g in groups.values()]))
    return q, X, R, np.array([len(g) for g in groups.values()])


@dataclass(frozen=True)
class ValidationTest:
    """The test of a model at its validation poses: ``passed``; the worst pose's
    ``misfit`` and what its bound and the noise of its mean ``allow`` (position m,
    orientation rad), ``ratio`` the largest misfit / allowed of either; ``poses``;
    ``via`` the other readings tested (via points...), ``worst_via`` the movement the
    worst pose's reading came after when it is one of those (None: a validation pose) and
    ``worst_via_index`` its index among them."""

    passed: bool
    misfit_pos_m: float
    allowed_pos_m: float
    misfit_ori_rad: float
    allowed_ori_rad: float
    ratio: float
    poses: int
    via: int = 0
    worst_via: int | None = None
    worst_via_index: int | None = None

    def reason(self) -> str:
        if self.worst_via is not None:
            return (f"the arm's reading after movement {self.worst_via} (a via point, no "
                    f"learning observation) is {self.misfit_pos_m * 1e3:.3g} mm / "
                    f"{self.misfit_ori_rad:.2g} rad from the learned model, where its bound "
                    f"and the reading's noise allow {self.allowed_pos_m * 1e3:.3g} mm / "
                    f"{self.allowed_ori_rad:.2g} rad: the model is not the arm's (did the arm "
                    "change during the campaign?); relearn")
        return (f"the model fails its validation: at a validation pose it is off by "
                f"{self.misfit_pos_m * 1e3:.3g} mm / {self.misfit_ori_rad:.2g} rad where its "
                f"bound and its readings' noise allow {self.allowed_pos_m * 1e3:.3g} mm / "
                f"{self.allowed_ori_rad:.2g} rad: its bound does not hold; relearn")


def quantisation_error(robot: Robot, q: np.ndarray, slack: float = 0.0,
                       ) -> tuple[np.ndarray, float]:
    """The most the tool can be off where the commands ``q`` (n, 6) rad put it when each
    joint is held up to half an encoder count u_j off (``robot.quantisation``): position
    sum_j u_j (|z_j x (p - o_j)| + ``slack`` + U |p - o_j|) m at each q (n,), each joint's
    turn through its lever (the nominal robot's, ``slack`` m added for how far the real
    arm's points may be from it, and U = sum u_k for the levers' change under the others'
    turns), and orientation sum_j u_j rad (rotations compose to at most the sum of their
    angles). Zero for a robot that declares no resolution."""
    q = np.asarray(q, dtype=float).reshape(-1, N_JOINTS)
    u = robot.quantisation
    if not np.any(u):
        return np.zeros(len(q)), 0.0
    F = robot.frames(q)
    p = robot.fk(q)[:, :3, 3]
    z, o = F[:, :N_JOINTS, :3, 2], F[:, :N_JOINTS, :3, 3]
    arm = p[:, None] - o
    lever = np.linalg.norm(np.cross(z, arm), axis=2) + slack + u.sum() * np.linalg.norm(
        arm, axis=2)
    return lever @ u, float(u.sum())


def validation_test(model: DecomposedIK, validation: list[Record]) -> ValidationTest:
    """Each validation pose's misfit against the bound there (its noise terms at
    RISK_VALIDATION over the poses) plus the noise of its readings' mean. Readings of role
    ``via`` among them (the other readings the arm returned: via points, the motions back
    onto the plan) are poses of one reading each, tested alike: every reading the arm
    returned must agree with the model, or the model is not the arm's (a slip on the last
    movement, a drift that changed after the readings the model was fitted from). No
    validation readings: failed (no evidence)."""
    poses = [r for r in validation if r.role != VIA]
    via = [r for r in validation if r.role == VIA]
    if not poses:
        return ValidationTest(False, np.inf, 0.0, np.inf, 0.0, np.inf, 0, len(via))
    q, X, R, m = _poses(poses)
    if via:
        qv, Xv, Rv = stack(via)
        q, X = np.vstack([q, qv]), np.vstack([X, Xv])
        R, m = np.concatenate([R, Rv]), np.concatenate([m, np.ones(len(via), int)])
    T = forward_pose(model, q)
    mis_p = np.linalg.norm(X - T[:, :3, 3], axis=1)
    mis_o = geodesic(R, T[:, :3, :3])
    noise = reading_noise(model)
    b = pointwise_bound(model, q)  # its noise quantiles over the poses
    k = chi3(RISK_VALIDATION / 4 / len(q))
    s = 0.0 if noise is None else noise.position_m
    sr = 0.0 if noise is None else noise.rotation_rad
    # a reading of an arm that declares its encoders' counts is of the held joints: what
    # half a count does is allowed too (the nominal levers: a refusal, never a pass, is
    # what their difference from the real arm's could cause)
    held_p, held_o = quantisation_error(model.robot, q)
    allow_p = b["position"] + k * s / np.sqrt(m) + held_p
    allow_o = b["orientation"] + k * sr / np.sqrt(m) + held_o
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.maximum(np.where(mis_p > 0, mis_p / allow_p, 0.0),
                           np.where(mis_o > 0, mis_o / allow_o, 0.0))
    w = int(np.argmax(ratio))
    n = len(q) - len(via)
    return ValidationTest(bool(ratio.max() <= 1.0), float(mis_p[w]), float(allow_p[w]),
                          float(mis_o[w]), float(allow_o[w]), float(ratio.max()), n,
                          len(via), via[w - n].knot if w >= n else None,
                          w - n if w >= n else None)


def error_bound(model: DecomposedIK, validation: list[Record], q: np.ndarray,
                evidence: tuple[float, float] | None = None) -> ErrorBound:
    """The bound of the module docstring over the joint vectors ``q`` (k, 6) of one task
    (its largest value over them).

    Without ``evidence`` the model is tested at its ``validation`` readings
    (:func:`validation_test`); one that fails it gets an infinite bound
    (``validation_passed`` false). ``evidence`` (m, rad): what readings a correction was
    fitted from showed beyond their noise (online.py): instead of the test, twice it is
    added (from those poses to the task's)."""
    q = np.asarray(q, dtype=float).reshape(-1, 6)
    terms = pointwise_bound(model, q)
    pos, ori = (float(np.max(terms.pop(k), initial=0.0)) for k in ("position", "orientation"))
    out: dict = {k: float(np.max(v, initial=0.0)) for k, v in terms.items()}
    noise = reading_noise(model)
    checked = [r for r in validation if r.role != VIA]
    out.update({"validation_moves": len(checked),
                "validation_poses": len({r.knot for r in checked}),
                "via_readings": len(validation) - len(checked),
                "readings_checked": model.reading_loo_m is not None,
                "orientations_checked": orientations_checked(model),
                "risk": RISK_TASK if noise is not None else None})
    if noise is not None:
        out.update({"noise_sigma_pos_m": noise.position_m, "noise_sigma_ori_rad":
                    noise.rotation_rad, "fit_sigma_pos_m": noise.fit_position_m,
                    "fit_sigma_ori_rad": noise.fit_rotation_rad})
    if evidence is None:
        test = validation_test(model, validation)
        out.update({"validation_passed": test.passed, "validation_pos_m": test.misfit_pos_m,
                    "validation_ori_rad": test.misfit_ori_rad,
                    "validation_ratio": test.ratio})
        if not test.passed:
            out["validation_reason"] = test.reason()
            return ErrorBound(np.inf, np.inf, out)
    else:
        out.update({"evidence_pos_m": evidence[0], "evidence_ori_rad": evidence[1]})
        pos, ori = pos + 2 * evidence[0], ori + 2 * evidence[1]
    return ErrorBound(pos, ori, out)


#: the chance that a reading's noise alone takes it past a task's watch (simulate,
#: operate): a stop, safe
RISK_WATCH = 1e-4


def watch_noise(model: DecomposedIK, prior: DriftPrior) -> tuple[float, float]:
    """What a reading's noise may add to its distance from the certified model's prediction
    (m, rad): the 3-D quantiles at RISK_WATCH of the noise the campaign's readings showed
    (its upper confidence limits, :func:`reading_noise`: the same sensor reads the tasks),
    so that the watch stops a tool that is off by more than the certificate's bound plus
    that noise, or than the task's tolerance less it (tasks.Watch.of_task); a model with
    no residual to show its noise (not a trig fit): the scene's declared sensor noise at
    the prior's sigmas."""
    declared = (prior.reading_noise, prior.sigmas * np.sqrt(3.0) * prior.measurement_rad)
    noise = reading_noise(model)
    if noise is None:
        return declared
    k = chi3(RISK_WATCH)
    return (k * noise.position_m if np.isfinite(noise.position_m) else declared[0],
            k * noise.rotation_rad if np.isfinite(noise.rotation_rad) else declared[1])
