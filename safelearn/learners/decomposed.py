"""The cross-point decomposition of the paper (sections 2 and 3).

    X* = X - DeltaX(Omega)                 (1)   DeltaX(Omega) = Omega v, v fixed in frame 6
    theta = tau(X*)                        (2)   best match on the theta-function F
    nu = phi0(Omega0(theta) Omega)         (4)-(5) best match on the nu-function G

Learning (section 3): v from three observations at theta0 moving joints 5 and 6
only; F = [X*, Omega0] from a theta-grid traversed with the wrist held at nu',
with Omega0(theta_i) = Omega^0 Omega_i^T and Omega^0 = Omega(theta0, nu')
observed once; G(nu) = Omega(theta0, nu) from a nu-grid at theta0. Each of F
and G is a Local PSOM on its grid or a trig-basis least-squares model; with
``residual`` they learn the deviation from the nominal model.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from ..basis import TrigModel
from ..errors import FitError, SafelearnError
from ..grid import full_grid, grid_nodes, nearest_knots
from ..ik import OK, UNREACHABLE, IKSolution
from ..psom import LocalPSOM
from ..robot import Robot
from ..rotation import components, project_so3
from ..search import best_match, levenberg_marquardt
from .functions import NominalNu, NominalTheta, Residual
from .records import Record, Sample, stack

BASES = ("psom", "trig")
DX_MODES = ("three", "grid")
#: floors of the residual tolerances (mm, orientation-element norm): an IK whose model
#: residual exceeds its tolerance is ``unreachable``. A PSOM's tolerance is raised to
#: its estimated interpolation error (see psom_error_scale): its patches interpolate
#: rotations that are not exactly orthonormal, so even a reachable pose leaves a residual
#: of the order of that error.
TOL_FLOOR = (1e-3, 1e-5)
POS_C, POS_W = np.arange(3), np.full(3, 1e3)  # wrist-point components, weighted to mm
ALL9 = np.arange(9)
SEED_TABLE_N = 9  # per axis: table of model values that ranks search seeds (no movements)
SEEDS = 3  # ranked seeds per search (restarts)
BRANCH_SEEDS = 8  # seeds tried on the other branch of tau when nu has no solution


@dataclass(frozen=True)
class DecomposedConfig:
    """Options of the decomposed learner.

    ``n_theta``/``n_nu``: knots per axis of the theta- and nu-grids (one count
    for all three axes, or one per axis); ``basis``:
    ``psom`` (the paper) or ``trig``; ``degree``: trig degree per axis; ``k``:
    PSOM sub-grid size; ``residual``: learn deviations from the nominal model;
    ``orientation``: ``paper5`` or ``matrix9`` (see rotation.py); ``dx``: ``three``
    (the paper's three observations) or ``grid`` (also every nu-grid observation,
    which shares theta0); ``spacing``: ``equidistant`` or ``chebyshev`` nodes;
    tolerances in mm and orientation-element norm (None: TOL_FLOOR, raised for a
    PSOM to its estimated interpolation error); ``fill_missing``: a PSOM grid with
    knots that were not visited (unsafe) is completed by extrapolation from the
    neighbours (a trig fit simply leaves them out).
    """

    n_theta: int | tuple[int, int, int] = 3
    n_nu: int | tuple[int, int, int] = 3
    basis: str = "trig"
    degree: int = 1
    k: int = 4
    residual: bool = False
    orientation: str = "paper5"
    dx: str = "three"
    spacing: str = "equidistant"
    tol_position_mm: float | None = None
    tol_orientation: float | None = None
    fill_missing: bool = False

    @property
    def theta_counts(self) -> tuple[int, int, int]:
        return _counts(self.n_theta)

    @property
    def nu_counts(self) -> tuple[int, int, int]:
        return _counts(self.n_nu)

    def __post_init__(self) -> None:
        if self.basis not in BASES:
            raise SafelearnError(f"unknown basis {self.basis!r}; expected one of {BASES}")
        if self.dx not in DX_MODES:
            raise SafelearnError(f"unknown dx mode {self.dx!r}; expected one of {DX_MODES}")
        components(self.orientation)
        for name in ("n_theta", "n_nu"):
            value = getattr(self, name)
            counts = (value,) * 3 if isinstance(value, int) else tuple(value)
            if len(counts) != 3 or not all(isinstance(c, int) for c in counts):
                raise SafelearnError(f"{name} must be an int or three ints, got {value!r}")
            object.__setattr__(self, name, value if isinstance(value, int) else counts)
        if min(self.theta_counts + self.nu_counts) < 2:
            raise SafelearnError("each grid needs at least 2 knots per axis")
        if self.basis == "trig" and min(self.theta_counts + self.nu_counts) < 2 * self.degree + 1:
            raise FitError(f"a trig basis of degree {self.degree} needs at least "
                           f"{2 * self.degree + 1} knots per axis")



def _counts(n: int | tuple[int, int, int]) -> tuple[int, int, int]:
    return (n, n, n) if isinstance(n, int) else tuple(n)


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
        r, c = self.robot, self.config
        return tuple(grid_nodes(r.ws_lower[j], r.ws_upper[j], c.theta_counts[j], c.spacing)
                     for j in range(3))

    @property
    def nu_nodes(self) -> tuple[np.ndarray, ...]:
        r, c = self.robot, self.config
        return tuple(grid_nodes(r.ws_lower[j], r.ws_upper[j], c.nu_counts[j - 3], c.spacing)
                     for j in range(3, 6))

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
        at_theta0 = [r for r in records if np.allclose(r.q[:3], self.theta0, atol=1e-12)]
        dx_records = [r for r in at_theta0 if r.role in ("omega0", "dx")
                      or (cfg.dx == "grid" and r.role == "nu")]
        v = estimate_tool_offset(dx_records)
        omega_ref = {_key(r.q[3:]): r.rotation for r in at_theta0}

        th_rec = sorted((r for r in records if r.role == "theta"), key=lambda r: r.knot)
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
        ik = DecomposedIK(robot=self.robot, config=cfg, theta0=self.theta0.copy(),
                          nu_prime=self.nu_prime.copy(), v=v, f_learned=f_model,
                          g_learned=g_model, knots_theta=theta, knots_nu=nu,
                          missing_theta=_missing(th_knots, self.theta_nodes),
                          missing_nu=_missing(nu_knots, self.nu_nodes))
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


def nominal_ik(robot: Robot) -> DecomposedIK:
    """The nominal model's own IK, exact: degree 1 fitted to the nominal kinematics at
    3 knots per axis (a computation on the model, no movement of any arm)."""
    from ..arm import SimulatedArm
    from .records import run_samples

    learner = DecomposedLearner(robot, DecomposedConfig(3, 3, "trig", 1))
    return learner.fit(run_samples(SimulatedArm(robot), learner.samples()))


def residual_forms(basis: str) -> tuple[dict, dict]:
    """Form of the learned deviation of F and of G (see functions.Residual).

    trig: plain differences (trig polynomials stay exact); psom: the position
    deviation in the frame of the first joint and left rotation corrections.
    """
    if basis == "trig":
        return {"rot_start": None, "base_turn": False}, {"rot_start": None, "base_turn": False}
    return {"rot_start": 3, "base_turn": True}, {"rot_start": 0, "base_turn": False}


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
        tol_mm = max(tol_mm, psom_error_scale(ik.f_learned, np.arange(3)) * 1e3)
        tol_ori = max(tol_ori, psom_error_scale(ik.g_learned, comps))
    return (tol_mm if cfg.tol_position_mm is None else cfg.tol_position_mm,
            tol_ori if cfg.tol_orientation is None else cfg.tol_orientation)


def psom_error_scale(model: LocalPSOM, comps: np.ndarray, n: int = 500) -> float:
    """Estimated interpolation error of a Local PSOM on output components ``comps``.

    The 95th percentile, over fixed pseudo-random points of its box, of the norm
    of the difference to the same grid interpolated with k - 1 knots per axis: a
    conservative (larger) proxy of its own error, computed without movements.
    """
    k_eff = min(model.k, min(model.shape))
    if k_eff <= 2:
        return 0.0
    coarse = LocalPSOM(model.nodes, model.values, k=k_eff - 1)
    s = np.random.default_rng(0).uniform(model.lower, model.upper, (n, model.dim_in))
    diff = (model.value(s) - coarse.value(s))[:, comps]
    return float(np.percentile(np.linalg.norm(diff, axis=1), 95))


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


@dataclass(eq=False)
class DecomposedIK:
    """A learned IK by the decomposition; ``solve`` applies equations (1), (2), (5)."""

    robot: Robot
    config: DecomposedConfig
    theta0: np.ndarray
    nu_prime: np.ndarray
    v: np.ndarray
    f_learned: object
    g_learned: object
    knots_theta: np.ndarray
    knots_nu: np.ndarray
    tolerances: tuple[float, float] = TOL_FLOOR
    missing_theta: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))
    missing_nu: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))

    @cached_property
    def nominal_f(self) -> NominalTheta:
        return NominalTheta(self.robot, self.theta0)

    @cached_property
    def nominal_g(self) -> NominalNu:
        return NominalNu(self.robot, self.theta0)

    @cached_property
    def f(self):  # noqa: ANN201
        """theta -> [X* (3) m, Omega0 (9)]: learned, or nominal + learned deviation."""
        if self.config.residual:
            return Residual(self.nominal_f, self.f_learned, **residual_forms(self.config.basis)[0])
        return self.f_learned

    @cached_property
    def g(self):  # noqa: ANN201
        """nu -> Omega(theta0, nu) (9)."""
        if self.config.residual:
            return Residual(self.nominal_g, self.g_learned, **residual_forms(self.config.basis)[1])
        return self.g_learned

    @property
    def theta_box(self) -> tuple[np.ndarray, np.ndarray]:
        return self.f_learned.lower, self.f_learned.upper

    @property
    def nu_box(self) -> tuple[np.ndarray, np.ndarray]:
        return self.g_learned.lower, self.g_learned.upper

    @staticmethod
    def _box_grid(box: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
        """SEED_TABLE_N knots per axis over a learned box. -> (N, 3)."""
        return full_grid(tuple(np.linspace(lo, hi, SEED_TABLE_N)
                               for lo, hi in zip(*box, strict=True)))

    def _table(self, fn, box, comps) -> tuple[np.ndarray, np.ndarray]:  # noqa: ANN001
        s = self._box_grid(box)
        return s, fn.value(s)[:, comps]

    @cached_property
    def _theta_seed_table(self) -> tuple[np.ndarray, np.ndarray]:
        fn = self.nominal_f if self.config.residual else self.f
        return self._table(fn, self.theta_box, np.arange(3))

    @cached_property
    def _nu_seed_table(self) -> tuple[np.ndarray, np.ndarray]:
        fn = self.nominal_g if self.config.residual else self.g
        return self._table(fn, self.nu_box, ALL9)

    @property
    def orientation_components(self) -> np.ndarray:
        return components(self.config.orientation)

    def _seeds(self, fn, table, target, rank_comps, comps, weights, box,  # noqa: ANN001, ANN202
               accept):
        """Ranked seeds (n, r, d): nearest PSOM knots (the paper's best match), or nearest
        entries of a dense table of model values; residual mode starts from the nominal IK.

        ``target`` holds every output that ranks seeds (``rank_comps``: all nine
        rotation elements for nu, which are known even when the search uses five);
        ``comps``/``weights`` define the search objective.
        """
        sel = np.searchsorted(rank_comps, comps)
        if self.config.basis == "psom" and not self.config.residual:
            # the paper's best-matching knots: nearest on the search components only
            knots = full_grid(fn.nodes)
            vals = fn.values.reshape(-1, fn.dim_out)[:, comps]
            return nearest_knots(vals * weights, target[:, sel] * weights, knots, SEEDS)
        scale = np.ones(len(rank_comps))
        scale[sel] = weights
        s_tab, v_tab = table
        seeds = nearest_knots(v_tab * scale, target * scale, s_tab, SEEDS)
        if self.config.residual:  # start from the nominal IK
            first = best_match(fn.nominal, target[:, sel], comps, weights, seeds, *box, accept)
            seeds = np.concatenate([first.s[:, None, :], seeds], axis=1)
        return seeds

    def solve(self, T: np.ndarray) -> IKSolution:
        """IK of target tool poses T (n, 4, 4) m -> :class:`IKSolution`.

        theta by (1)-(2) from ranked seeds; then nu by (4)-(5). Where nu has no
        solution in the learned range for that theta, tau is tried on its other
        solution branch (section 2.1: the sign of det dX*/dtheta), seeded from
        the nearest table entries of that branch.
        """
        T = np.asarray(T, dtype=float).reshape(-1, 4, 4)
        xstar = T[:, :3, 3] - T[:, :3, :3] @ self.v                         # (1)
        accept = TOL_FLOOR[0] / np.sqrt(3)  # restart while above the floor, not the tolerance
        seeds = self._seeds(self.f, self._theta_seed_table, xstar, POS_C, POS_C, POS_W,
                            self.theta_box, accept)
        th = best_match(self.f, xstar, POS_C, POS_W, seeds, *self.theta_box, accept)
        sol = self._solve_nu(T, th)
        s_tab, v_tab, sign_tab = self._branch_table
        for sign in (-1, 1):
            todo = np.flatnonzero(~sol.ok & (sol.branch[:, 0] == sign))
            other = sign_tab == -sign
            if todo.size == 0 or not other.any():
                continue
            seeds = nearest_knots(v_tab[other] * POS_W, xstar[todo] * POS_W, s_tab[other],
                                  BRANCH_SEEDS)
            for j in range(seeds.shape[1]):  # one LM run per seed: every run reaches X*,
                if todo.size == 0:           # but only one on the other branch may fit nu
                    break
                alt = levenberg_marquardt(self.f, xstar[todo], POS_C, POS_W, seeds[:, j],
                                          *self.theta_box)
                retry = self._solve_nu(T[todo], alt)
                take = todo[retry.ok]
                for name in ("q", "status", "residual_mm", "residual_ori", "branch"):
                    getattr(sol, name)[take] = getattr(retry, name)[retry.ok]
                seeds, todo = seeds[~retry.ok], todo[~retry.ok]
        return sol

    @cached_property
    def _branch_table(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Table of (theta, X*(theta), sign of det dX*/dtheta) over the learned range."""
        s = self._box_grid(self.theta_box)
        v, J = self.f.value_and_jacobian(s, POS_C)
        return s, v, np.sign(np.linalg.det(J)).astype(int)

    def _solve_nu(self, T: np.ndarray, th) -> IKSolution:  # noqa: ANN001
        """nu for the theta found (equations 4 and 5), and the status of the whole pose."""
        tol_mm, tol_ori = self.tolerances
        omega0 = project_so3(th.value[:, 3:12].reshape(-1, 3, 3))          # Omega0(theta)
        target0 = (omega0 @ T[:, :3, :3]).reshape(-1, 9)                    # (4)
        comps = self.orientation_components
        ori_w = np.ones(len(comps))
        tgt = target0[:, comps]
        accept = TOL_FLOOR[1] / np.sqrt(len(comps))
        seeds = self._seeds(self.g, self._nu_seed_table, target0, ALL9, comps, ori_w, self.nu_box,
                            accept)
        nu = best_match(self.g, tgt, comps, ori_w, seeds, *self.nu_box, accept)   # (5)
        res_mm = th.residual * np.sqrt(3)
        res_ori = nu.residual * np.sqrt(len(comps))
        ok = (res_mm <= tol_mm) & (res_ori <= tol_ori)
        _, J = self.f.value_and_jacobian(th.s, POS_C)
        branch = np.stack([np.sign(np.linalg.det(J[:, :3, :])), np.sign(np.sin(nu.s[:, 1]))],
                          axis=1).astype(int)
        return IKSolution(q=np.concatenate([th.s, nu.s], axis=1),
                          status=np.where(ok, OK, UNREACHABLE), residual_mm=res_mm,
                          residual_ori=res_ori, branch=branch)

    @property
    def grid_movements(self) -> int:
        return len(self.knots_theta) + len(self.knots_nu)
