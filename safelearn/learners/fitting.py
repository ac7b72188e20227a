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

from ..basis import TrigModel
from ..errors import FitError
from ..grid import full_grid
from ..psom import LocalPSOM
from ..records import Record, Sample, stack
from ..robot import Robot
from ..rotation import components
from .config import DecomposedConfig
from .functions import NominalNu, NominalTheta, Residual, residual_forms
from .reading_checks import (
    CHI3_997,
    MEASUREMENT_RAD,
    OMEGA0_C,
    OUTLIER_SIGMAS,
    RotationCheck,
    check_declared_noise,
    check_offset_readings,
    check_readings,
    check_repeats,
    check_rotations,
    reading_sigma,
    repeated_noise,
    resolution,
    undetected_reading_error,
    undetected_rotation_error,
)
from .solving import POS_C, TOL_FLOOR, DecomposedIK

#: the fit, and the checks of its readings (reading_checks.py) as they were named here
__all__ = ["CHI3_997", "OMEGA0_C", "OUTLIER_SIGMAS", "DecomposedLearner",
           "calibrated_tolerances", "check_declared_noise", "check_offset_readings",
           "check_readings", "check_repeats", "check_rotations", "estimate_tool_offset",
           "fill_by_extrapolation", "reading_sigma", "repeated_noise",
           "undetected_reading_error", "undetected_rotation_error"]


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

    def _poses(self) -> tuple[np.ndarray, np.ndarray]:
        """(theta0 (3,), nu_prime (3,)) rad, as __post_init__ set them."""
        assert self.theta0 is not None and self.nu_prime is not None  # __post_init__ sets them
        return self.theta0, self.nu_prime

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
            nu = self._poses()[1].copy()
            nu[j] = nu[j] + step if nu[j] + step <= hi[j] else nu[j] - step
            out.append(np.clip(nu, lo, hi))
        return out

    def samples(self) -> list[Sample]:
        """Every learning movement, in visiting order: Omega^0, Delta-X, nu-grid, theta-grid."""
        th0, nup = self._poses()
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
        theta0, nu_prime = self._poses()
        dx_rows = [i for i, r in enumerate(records) if (r.role in ("omega0", "dx") or (
            cfg.dx == "grid" and r.role == "nu")) and np.allclose(r.q[:3], theta0,
                                                                   atol=1e-12)]
        dx_records = [records[i] for i in dx_rows]
        v = estimate_tool_offset(dx_records)
        ref_row = self._reference_rows(records)
        omega_ref = {key: records[i].rotation for key, i in ref_row.items()}

        th_rows = sorted((i for i, r in enumerate(records) if r.role == "theta"),
                         key=lambda i: records[i].knot)
        th_rec = [records[i] for i in th_rows]
        nu_rec = sorted((r for r in records if r.role == "nu"), key=lambda r: r.knot)
        if not th_rec or not nu_rec:
            raise FitError("the decomposition needs records of both the theta- and the nu-grid")
        q_th, X, R = stack(th_rec)
        xstar = X - R @ v
        omega0 = _omega0_references(th_rec, omega_ref) @ np.swapaxes(R, 1, 2)
        F = np.concatenate([xstar, omega0.reshape(-1, 9)], axis=1)
        q_nu, _, R_nu = stack(nu_rec)
        G = R_nu.reshape(-1, 9)
        theta, nu = q_th[:, :3], q_nu[:, 3:]
        nominal_F = NominalTheta(self.robot, theta0)
        nominal_G = NominalNu(self.robot, theta0)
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
            assert isinstance(f_model, TrigModel) and isinstance(g_model, TrigModel)  # trig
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
        ik = DecomposedIK(robot=self.robot, config=cfg, theta0=theta0.copy(),
                          nu_prime=nu_prime.copy(), v=v, f_learned=f_model,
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

    def _reference_rows(self, records: list[Record]) -> dict[tuple, int]:
        """The record of Omega(theta0, nu') at each wrist nu' (keyed by _key): a nu-grid
        reading where there is one (the last), whose orientation G's check sees; else
        another reading at theta0 (an omega0 one, or a theta knot at theta0)."""
        theta0 = self._poses()[0]
        ref_row: dict[tuple, int] = {}
        for nu_last in (False, True):
            ref_row.update({_key(r.q[3:]): i for i, r in enumerate(records)
                            if (r.role == "nu") == nu_last
                            and np.allclose(r.q[:3], theta0, atol=1e-12)})
        return ref_row

    def _fit_function(self, s: np.ndarray, knots: np.ndarray, y: np.ndarray,
                      nodes: tuple[np.ndarray, ...]) -> TrigModel | LocalPSOM:
        """One of F or G as the configured representation, from its readings ``y`` (N, m)
        at ``s`` (N, 3) rad, the knots (N,) of its grid of ``nodes`` they were read at."""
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


def _omega0_references(th_rec: list[Record], omega_ref: dict[tuple, np.ndarray],
                       ) -> np.ndarray:
    """Omega(theta0, nu') (n, 3, 3) at the wrist of each theta-grid record, from
    ``omega_ref`` (keyed by _key); FitError where that wrist was never observed at theta0."""
    ref = []
    for r in th_rec:
        key = _key(r.q[3:])
        if key not in omega_ref:
            raise FitError(f"theta knot {r.knot} was visited with wrist {r.q[3:].tolist()} "
                           "but Omega(theta0, nu') was never observed at that wrist")
        ref.append(omega_ref[key])
    return np.array(ref)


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
        # a PSOM configuration's functions are Local PSOMs (the fit's, or model.json's)
        assert isinstance(ik.f_learned, LocalPSOM) and isinstance(ik.g_learned, LocalPSOM)
        tol_mm = max(tol_mm, ik.f_learned.interpolation_error(POS_C) * 1e3)
        tol_ori = max(tol_ori, ik.g_learned.interpolation_error(comps))
    return (tol_mm if cfg.tol_position_mm is None else cfg.tol_position_mm,
            tol_ori if cfg.tol_orientation is None else cfg.tol_orientation)


