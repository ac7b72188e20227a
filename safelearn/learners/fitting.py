"""Fitting the decomposition from the records of its movements (section 3 of the paper).

    Delta-X            v from observations at theta0 moving joints 5 and 6 (three, or the
                       whole nu-grid): X_i = X* + Omega_i v                 estimate_tool_offset
    Omega^0            Omega(theta0, nu') observed at each wrist nu' used by the theta-grid
    theta-grid         F(theta_i) = [X_i - Omega_i v, Omega^0 Omega_i^T]    DecomposedLearner.fit
    nu-grid            G(nu_j) = Omega(theta0, nu_j)                        DecomposedLearner.fit

Each of F and G is fitted as the configured representation (a Local PSOM on its
grid, unvisited knots filled by extrapolation, or a trig-basis least-squares fit on
the knots it has); with ``residual`` they learn the deviation from the nominal model.
The result is a :class:`~safelearn.learners.solving.DecomposedIK`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.stats import chi2

from ..basis import TrigModel
from ..errors import FitError, NoisierThanDeclared, OutlierReading
from ..grid import full_grid
from ..psom import LocalPSOM
from ..records import Record, Sample, stack
from ..robot import Robot
from ..rotation import components, geodesic, project_so3
from .config import DecomposedConfig
from .functions import NominalNu, NominalTheta, Residual, residual_forms
from .solving import POS_C, TOL_FLOOR, DecomposedIK


def _key(nu: np.ndarray) -> tuple:
    return tuple(np.round(np.asarray(nu, float), 9))


@dataclass(eq=False)
class DecomposedLearner:
    """Plans the learning movements of the decomposition and fits a :class:`DecomposedIK`.

    ``theta0`` (3,) rad: the arm pose of the nu-grid (default: centre of the
    workspace); ``nu_prime`` (3,) rad: the wrist pose of the theta-grid.
    """

    robot: Robot
    config: DecomposedConfig = field(default_factory=DecomposedConfig)
    theta0: np.ndarray | None = None
    nu_prime: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.robot.check_spherical_wrist()
        mid = (self.robot.ws_lower + self.robot.ws_upper) / 2
        self.theta0 = mid[:3].copy() if self.theta0 is None else np.asarray(self.theta0, float)
        self.nu_prime = mid[3:].copy() if self.nu_prime is None else np.asarray(self.nu_prime,
                                                                               float)

    @property
    def theta_nodes(self) -> tuple[np.ndarray, ...]:
        return self.config.theta_nodes(self.robot)

    @property
    def nu_nodes(self) -> tuple[np.ndarray, ...]:
        return self.config.nu_nodes(self.robot)

    def dx_wrists(self) -> list[np.ndarray]:
        """Wrist poses of the two extra Delta-X observations (joint 5, then joint 6 moved)."""
        lo, hi = self.robot.ws_lower[3:], self.robot.ws_upper[3:]
        out = []
        for j, step in ((1, 0.6), (2, 1.2)):
            nu = self.nu_prime.copy()
            nu[j] = nu[j] + step if nu[j] + step <= hi[j] else nu[j] - step
            out.append(np.clip(nu, lo, hi))
        return out

    def samples(self) -> list[Sample]:
        """Every learning movement, in visiting order: Omega^0, Delta-X, nu-grid, theta-grid."""
        th0, nup = self.theta0, self.nu_prime
        out = [Sample("omega0", -1, np.concatenate([th0, nup]))]
        out += [Sample("dx", i, np.concatenate([th0, nu])) for i, nu in enumerate(self.dx_wrists())]
        out += [Sample("nu", j, np.concatenate([th0, nu]))
                for j, nu in enumerate(full_grid(self.nu_nodes))]
        out += [Sample("theta", i, np.concatenate([th, nup]))
                for i, th in enumerate(full_grid(self.theta_nodes))]
        return out

    # ---------------------------------------------------------------- fit
    def fit(self, records: list[Record]) -> DecomposedIK:
        """Fit from the records of the movements (any order; all of samples() must be there)."""
        cfg = self.config
        dx_rows = [i for i, r in enumerate(records) if (r.role in ("omega0", "dx") or (
            cfg.dx == "grid" and r.role == "nu")) and np.allclose(r.q[:3], self.theta0,
                                                                   atol=1e-12)]
        dx_records = [records[i] for i in dx_rows]
        v = estimate_tool_offset(dx_records)
        # Omega(theta0, nu') at each wrist: a nu-grid reading where there is one (the last),
        # whose orientation G's check sees; else another reading at theta0 (an omega0 one,
        # or a theta knot at theta0)
        ref_row: dict[tuple, int] = {}
        for nu_last in (False, True):
            ref_row.update({_key(r.q[3:]): i for i, r in enumerate(records)
                            if (r.role == "nu") == nu_last
                            and np.allclose(r.q[:3], self.theta0, atol=1e-12)})
        omega_ref = {key: records[i].rotation for key, i in ref_row.items()}

        th_rows = sorted((i for i, r in enumerate(records) if r.role == "theta"),
                         key=lambda i: records[i].knot)
        th_rec = [records[i] for i in th_rows]
        nu_rec = sorted((r for r in records if r.role == "nu"), key=lambda r: r.knot)
        if not th_rec or not nu_rec:
            raise FitError("the decomposition needs records of both the theta- and the nu-grid")
        q_th, X, R = stack(th_rec)
        xstar = X - R @ v
        ref = []
        for r in th_rec:
            key = _key(r.q[3:])
            if key not in omega_ref:
                raise FitError(f"theta knot {r.knot} was visited with wrist {r.q[3:].tolist()} "
                               "but Omega(theta0, nu') was never observed at that wrist")
            ref.append(omega_ref[key])
        omega0 = np.array(ref) @ np.swapaxes(R, 1, 2)
        F = np.concatenate([xstar, omega0.reshape(-1, 9)], axis=1)
        q_nu, _, R_nu = stack(nu_rec)
        G = R_nu.reshape(-1, 9)
        theta, nu = q_th[:, :3], q_nu[:, 3:]
        nominal_F = NominalTheta(self.robot, self.theta0)
        nominal_G = NominalNu(self.robot, self.theta0)
        if cfg.residual:
            kf, kg = residual_forms(cfg.basis)
            F = Residual.deviation_values(nominal_F.value(theta), F, kf["rot_start"],
                                          s=theta if kf["base_turn"] else None)
            G = Residual.deviation_values(nominal_G.value(nu), G, kg["rot_start"])
        th_knots = np.array([r.knot for r in th_rec])
        nu_knots = np.array([r.knot for r in nu_rec])
        f_model = self._fit_function(theta, th_knots, F, self.theta_nodes)
        g_model = self._fit_function(nu, nu_knots, G, self.nu_nodes)
        sigma = loo = offset_bound = offset_ss = offset_dof = None
        ori: RotationCheck | None = None
        if cfg.basis == "trig" and cfg.measurement_m is not None:
            # the checks' noise: what the readings show, at least the declared noise (a
            # misfit of the model below it is not taken for a bad reading; the bound uses
            # the readings' own noise and their leave-one-out residuals, bounds.py)
            floor_m = max(cfg.measurement_m, resolution(cfg)[0])
            floor_rad = max(MEASUREMENT_RAD if cfg.measurement_rad is None
                            else cfg.measurement_rad, resolution(cfg)[1])
            offset_bound, offset_ss, offset_dof = check_offset_readings(
                dx_records, np.array(dx_rows), floor_m)
            sigma, loo = check_readings(f_model, theta, F, th_knots, floor_m,
                                        np.array(th_rows))
            nu_rows = np.array(sorted((i for i, r in enumerate(records) if r.role == "nu"),
                                      key=lambda i: records[i].knot))
            g_row = {int(i): j for j, i in enumerate(nu_rows)}
            reference = np.array([g_row.get(ref_row[_key(r.q[3:])], -1) for r in th_rec])
            ori = check_rotations(f_model, theta, F, OMEGA0_C, th_knots, np.array(th_rows),
                                  g_model, nu, G, nu_knots, nu_rows, floor_rad, reference)
        ik = DecomposedIK(robot=self.robot, config=cfg, theta0=self.theta0.copy(),
                          nu_prime=self.nu_prime.copy(), v=v, f_learned=f_model,
                          g_learned=g_model, knots_theta=theta, knots_nu=nu,
                          missing_theta=_missing(th_knots, self.theta_nodes),
                          missing_nu=_missing(nu_knots, self.nu_nodes),
                          reading_sigma_m=sigma, reading_loo_m=loo,
                          offset_reading_m=offset_bound,
                          reading_sigma_rad=None if ori is None else ori.sigma_rad,
                          reading_loo_rad=None if ori is None else ori.theta_loo_rad,
                          nu_loo_rad=None if ori is None else ori.nu_loo_rad,
                          reference_nu=None if ori is None else reference,
                          offset_ss_m2=offset_ss, offset_dof=offset_dof)
        ik.tolerances = calibrated_tolerances(ik)
        return ik

    def _fit_function(self, s: np.ndarray, knots: np.ndarray, y: np.ndarray,
                      nodes: tuple[np.ndarray, ...]):  # noqa: ANN202
        cfg = self.config
        lower = np.array([x[0] for x in nodes])
        upper = np.array([x[-1] for x in nodes])
        if cfg.basis == "trig":
            return TrigModel.fit(s, y, cfg.degree, lower, upper)
        shape = tuple(len(x) for x in nodes)
        n_total = int(np.prod(shape))
        if len(np.unique(knots)) != len(knots):
            raise FitError("a knot of a Local PSOM grid was observed twice")
        if len(knots) != n_total and not cfg.fill_missing:
            raise FitError(f"a Local PSOM needs every knot of its {shape} grid exactly once, "
                           f"got {len(np.unique(knots))} distinct of {n_total}")
        values = np.full((n_total, y.shape[1]), np.nan)
        values[knots] = y
        if len(knots) != n_total:
            present = np.zeros(n_total, dtype=bool)
            present[knots] = True
            values = fill_by_extrapolation(nodes, values, present)
        return LocalPSOM(nodes, values.reshape(shape + (y.shape[1],)), k=cfg.k)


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


def _missing(knots: np.ndarray, nodes: tuple[np.ndarray, ...]) -> np.ndarray:
    """Indices of the grid knots that were not observed."""
    n_total = int(np.prod([len(x) for x in nodes]))
    return np.setdiff1d(np.arange(n_total), knots)


def fill_by_extrapolation(nodes: tuple[np.ndarray, ...], values: np.ndarray,
                          present: np.ndarray) -> np.ndarray:
    """Complete a grid's missing knot values from their neighbours.

    Knots are filled in order of how many observed (or already filled) knots lie
    within two grid steps; each gets the value at it of a least-squares quadratic
    (or, with fewer than 15 neighbours, affine) polynomial through those
    neighbours. values (N, m) with NaN rows where ``present`` (N,) is False.
    """
    shape = tuple(len(x) for x in nodes)
    idx = np.array(np.unravel_index(np.arange(len(values)), shape)).T  # (N, d)
    X = full_grid(nodes)
    scale = np.array([x[-1] - x[0] for x in nodes])
    out, have = values.copy(), present.copy()
    while not have.all():
        todo = np.flatnonzero(~have)
        near = [np.flatnonzero(have & (np.abs(idx - idx[t]).max(axis=1) <= 2)) for t in todo]
        counts = np.array([len(n) for n in near])
        if counts.max() < 4:
            raise FitError("unsafe knots leave a part of the grid without neighbours to fill "
                           "it from; use the trig basis or more knots")
        pick = int(np.argmax(counts))
        t, nb = todo[pick], near[pick]
        u = (X[nb] - X[t]) / scale
        cols = [np.ones(len(nb))] + [u[:, j] for j in range(u.shape[1])]
        if len(nb) >= 15:
            cols += [u[:, a] * u[:, b] for a in range(u.shape[1]) for b in range(a, u.shape[1])]
        A = np.stack(cols, axis=1)
        coef, *_ = np.linalg.lstsq(A, out[nb], rcond=None)
        out[t] = coef[0]  # the polynomial at u = 0, the missing knot
        have[t] = True
    return out


def estimate_tool_offset(records: list[Record]) -> np.ndarray:
    """v (3,) m with X_i = X* + Omega_i v for records sharing theta (least squares).

    Needs at least three observations with rotations that differ about two axes.
    """
    if len(records) < 3:
        raise FitError(f"Delta-X needs at least 3 observations at theta0, got {len(records)}")
    _, X, R = stack(records)
    A = np.concatenate([np.tile(np.eye(3), (len(records), 1, 1)), R], axis=2).reshape(-1, 6)
    sv = np.linalg.svd(A, compute_uv=False)
    if sv[-1] < 1e-6 * sv[0]:
        raise FitError("Delta-X observations do not determine the tool offset (the wrist "
                       "rotations must differ about two axes)")
    sol, *_ = np.linalg.lstsq(A, X.reshape(-1), rcond=None)
    return sol[3:]


def calibrated_tolerances(ik: DecomposedIK) -> tuple[float, float]:
    """Residual tolerances of a fitted model (the configured ones where given).

    Position: TOL_FLOOR, or for a PSOM its estimated interpolation error.
    Orientation: at least 3x the 99th percentile of the orthonormality defect
    ||G G^T - I|| of the learned rotations over the nu box (a learned rotation
    that is not orthonormal cannot match a true one exactly; the defect is of
    the order of the model's error), and for a PSOM its interpolation error.
    Both are computed from the model alone, without movements.
    """
    cfg = ik.config
    comps = components(cfg.orientation)
    lo, hi = ik.nu_box
    nu = np.random.default_rng(0).uniform(lo, hi, (500, 3))
    G = ik.g.value(nu).reshape(-1, 3, 3)
    defect = np.linalg.norm(G @ np.swapaxes(G, 1, 2) - np.eye(3), axis=(1, 2))
    tol_mm, tol_ori = TOL_FLOOR[0], max(TOL_FLOOR[1], 3 * float(np.percentile(defect, 99)))
    if cfg.basis == "psom":
        tol_mm = max(tol_mm, ik.f_learned.interpolation_error(POS_C) * 1e3)
        tol_ori = max(tol_ori, ik.g_learned.interpolation_error(comps))
    return (tol_mm if cfg.tol_position_mm is None else cfg.tol_position_mm,
            tol_ori if cfg.tol_orientation is None else cfg.tol_orientation)


