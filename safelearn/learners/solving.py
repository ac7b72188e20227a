"""Solving with the decomposition (section 2 of the paper): tau, then phi0.

    X* = X - DeltaX(Omega) = X - Omega v          (1)
    theta = tau(X*)                               (2)   best match on F = [X*, Omega0]
    nu = phi0(Omega0(theta) Omega)                (4)-(5) best match on G = Omega(theta0, .)

:class:`DecomposedIK` holds the fitted (or nominal) F and G as representations
(see representation.py) and solves batches of poses; the nominal robot's own IK, built
from its exact functions, is ``nominal.nominal_ik``.

Where the nominal robot has a closed form (analytic.py), (2) and (5) start from it: the
drift is small, so the nominal solution of X* (and of Omega0 R in the wrist) is within
millimetres of the learned one, and Gauss-Newton on the learned F (three position
equations) and G (the normal and approach columns of the rotation, six elements)
finishes it in two or three steps, every branch of the closed form at once. The
best-match search from ranked seeds is the fallback for the poses this leaves unsolved
(no closed form, a branch outside the learned box, a step that does not converge), so it
decides only what it decided before.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cached_property
from typing import TYPE_CHECKING, ClassVar

import numpy as np

from ..analytic import ClosedForm, wrap_into
from ..grid import full_grid, nearest_knots
from ..ik import OK, UNREACHABLE, IKSolution, as_poses
from ..representation import Representation
from ..robot import Robot
from ..rotation import components, nearest_rotation, project_so3
from ..search import KinematicFunction, MatchResult, best_match, levenberg_marquardt
from .config import DecomposedConfig
from .forward import forward_jacobian, forward_pose
from .functions import NominalNu, NominalTheta, Residual, residual_forms
from .newton import (
    POS_C,
    SMALL_STEP_THETA,
    START_SLACK,
    VALLEY,
    VALLEY_ORDER,
    VALLEY_SAMPLES,
    WRIST_C,
    gauss_newton,
)

if TYPE_CHECKING:
    from scipy.spatial import cKDTree

    from .single import SinglePose

#: floors of the residual tolerances (mm, orientation-element norm): an IK whose model
#: residual exceeds its tolerance is ``unreachable``. A PSOM's tolerance is raised to
#: its estimated interpolation error (LocalPSOM.interpolation_error): its patches interpolate
#: rotations that are not exactly orthonormal, so even a reachable pose leaves a residual
#: of the order of that error.
TOL_FLOOR = (1e-3, 1e-5)
POS_W = np.full(3, 1e3)  # the wrist point's components (POS_C), weighted to mm
ALL9 = np.arange(9)
ROT_C = np.arange(3, 12)  # Omega0's elements among the theta-function's outputs
SEED_TABLE_N = 9  # per axis: table of model values that ranks search seeds (no movements)
SEEDS = 3  # ranked seeds per search (restarts)
BRANCH_SEEDS = 8  # seeds tried on the other branch of tau when nu has no solution
#: rad: a solution this near a nominal branch's start is on that branch (the drifted arm's
#: joints differ from the nominal's by the drift, hundredths of a rad; branches by ~pi)
BRANCH_RADIUS = 0.3
@dataclass(eq=False)
class DecomposedIK:
    """A learned IK by the decomposition; ``solve`` applies equations (1), (2), (5).

    ``f_learned`` / ``g_learned``: the theta- and nu-functions (representations; with
    ``config.residual`` the learned deviations); ``v`` (3,) m the tool point in the
    wrist frame (Delta-X); ``knots_theta`` / ``knots_nu`` the knots observed;
    ``missing_*`` the grid knots left out (trig) or filled (PSOM); ``reading_sigma_m``
    the position noise (m) the theta-grid readings showed when they were checked against
    each other (leave-one-out), None when they were not; ``reading_loo_m`` (N,) m each
    theta-grid reading's leave-one-out residual (rows of ``knots_theta``) and
    ``offset_reading_m`` the most one accepted bad reading at theta0 can move v (m), for
    the certifier (fitting.py), None when unchecked; ``reading_sigma_rad`` the orientation
    noise (rad) the readings showed, ``reading_loo_rad`` (N_theta,) and ``nu_loo_rad``
    (N_nu,) rad each theta- and nu-grid reading's leave-one-out angle (rows of
    ``knots_theta`` / ``knots_nu``), None when their orientations were not checked;
    ``reference_nu`` (N_theta,) the row of ``knots_nu`` whose reading each theta-grid
    reading's Omega0 was taken against (-1: none of the nu-grid's); ``offset_ss_m2`` (3,)
    m^2 the per-axis sum of the squared residuals of the Delta-X fit and ``offset_dof`` its
    degrees of freedom (readings whose noise shows there too, bounds.py), None when
    unchecked.
    """

    method: ClassVar[str] = "decomposed"
    robot: Robot
    config: DecomposedConfig
    theta0: np.ndarray
    nu_prime: np.ndarray
    v: np.ndarray
    f_learned: Representation
    g_learned: Representation
    knots_theta: np.ndarray
    knots_nu: np.ndarray
    tolerances: tuple[float, float] = TOL_FLOOR
    missing_theta: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))
    missing_nu: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))
    reading_sigma_m: float | None = None
    reading_loo_m: np.ndarray | None = None
    offset_reading_m: float | None = None
    reading_sigma_rad: float | None = None
    reading_loo_rad: np.ndarray | None = None
    nu_loo_rad: np.ndarray | None = None
    reference_nu: np.ndarray | None = None
    offset_ss_m2: np.ndarray | None = None
    offset_dof: int | None = None

    @cached_property
    def nominal_f(self) -> NominalTheta:
        return NominalTheta(self.robot, self.theta0)

    @cached_property
    def nominal_g(self) -> NominalNu:
        return NominalNu(self.robot, self.theta0)

    @cached_property
    def f(self) -> Residual | Representation:
        """theta -> [X* (3) m, Omega0 (9)]: learned, or nominal + learned deviation."""
        if self.config.residual:
            return Residual(self.nominal_f, self.f_learned, **residual_forms(self.config.basis)[0])
        return self.f_learned

    @cached_property
    def g(self) -> Residual | Representation:
        """nu -> Omega(theta0, nu) (9)."""
        if self.config.residual:
            return Residual(self.nominal_g, self.g_learned, **residual_forms(self.config.basis)[1])
        return self.g_learned

    @property
    def theta_box(self) -> tuple[np.ndarray, np.ndarray]:
        """Where theta is searched: the learned box and the workspace (a grid learned over
        part of it extrapolates to the rest)."""
        return (np.minimum(self.f_learned.lower, self.robot.ws_lower[:3]),
                np.maximum(self.f_learned.upper, self.robot.ws_upper[:3]))

    @property
    def nu_box(self) -> tuple[np.ndarray, np.ndarray]:
        return self.g_learned.lower, self.g_learned.upper

    @staticmethod
    def _box_grid(box: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
        """SEED_TABLE_N knots per axis over a learned box. -> (N, 3)."""
        return full_grid(tuple(np.linspace(lo, hi, SEED_TABLE_N)
                               for lo, hi in zip(*box, strict=True)))

    def _table(self, fn: KinematicFunction, box: tuple[np.ndarray, np.ndarray],
               comps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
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

    def _seeds(self, fn: Residual | Representation, table: tuple[np.ndarray, np.ndarray],
               target: np.ndarray, rank_comps: np.ndarray, comps: np.ndarray,
               weights: np.ndarray, box: tuple[np.ndarray, np.ndarray],
               accept: float) -> np.ndarray:
        """Ranked seeds (n, r, d): nearest PSOM knots (the paper's best match), or nearest
        entries of a dense table of model values; residual mode starts from the nominal IK.

        ``target`` holds every output that ranks seeds (``rank_comps``: all nine
        rotation elements for nu, which are known even when the search uses five);
        ``comps``/``weights`` define the search objective.
        """
        sel = np.searchsorted(rank_comps, comps)
        if self.config.residual:
            points = None
        else:
            assert not isinstance(fn, Residual)  # f and g are the learned representations
            points = fn.seed_points()
        if points is not None:
            # the paper's best-matching knots: nearest on the search components only
            knots, vals = points
            key = ("knots", id(fn), comps.tobytes(), weights.tobytes())
            return nearest_knots(None, target[:, sel] * weights, knots, SEEDS,
                                 self._tree(key, lambda: vals[:, comps] * weights))
        scale = np.ones(len(rank_comps))
        scale[sel] = weights
        s_tab, v_tab = table
        seeds = nearest_knots(None, target * scale, s_tab, SEEDS,
                              self._tree((id(table), scale.tobytes()), lambda: v_tab * scale))
        if self.config.residual:  # start from the nominal IK
            assert isinstance(fn, Residual)  # f and g: nominal + learned deviation
            first = best_match(fn.nominal, target[:, sel], comps, weights, seeds, *box, accept)
            seeds = np.concatenate([first.s[:, None, :], seeds], axis=1)
        return seeds

    def fk(self, q: np.ndarray) -> np.ndarray:
        """The learned forward model: the tool pose X*(theta) + Omega v, Omega =
        Omega0(theta)^T G(nu), at joints q (n, 6) rad -> (n, 4, 4) m
        (learners.forward)."""
        return forward_pose(self, q)

    def jacobian(self, q: np.ndarray) -> np.ndarray:
        """The learned forward model's Jacobian at q (n, 6) -> (n, 6, 6): the tool point
        (m/rad, rows 0-2) and the rotation vector in the base frame (rad/rad, rows 3-5)
        per joint (learners.forward)."""
        return forward_jacobian(self, q)

    def solve(self, T: np.ndarray, q0: np.ndarray | None = None) -> IKSolution:
        """IK of target tool poses T (n, 4, 4) m (or pose objects with a ``homogeneous``
        matrix, pinocchio's SE3, one or a list: ik.as_poses) -> :class:`IKSolution`.

        X* by (1); theta by (2) and nu by (4)-(5), from the nominal closed form when the
        robot has one (its branches tried in the order of their start's distance from the
        middle of the workspace, or with ``q0`` (6,) or (n, 6) rad from ``q0``: the branch
        nearest the arm's present joints first; the first that converges within tolerance
        taken), else, and for the poses that leaves unsolved, by the best-match search
        (:meth:`_search`, which does not look at ``q0``).
        """
        T = as_poses(T)  # an array, or pose objects (pinocchio's SE3) as a batch
        if q0 is not None:
            q0 = np.broadcast_to(np.asarray(q0, dtype=float), (len(T), 6))
            if not np.isfinite(q0).all():
                raise ValueError("q0 must be finite joint angles (rad), (6,) or (n, 6)")
        fast = self._single  # the same algorithm for one pose, or compiled for all
        if q0 is not None:  # the fast paths rank branches from the middle: not these
            fast = None
        if fast is not None and len(T) == 1:
            one = fast.solve(T[0])
            if one is not None:
                return one
        xstar = T[:, :3, 3] - T[:, :3, :3] @ self.v                         # (1)
        if len(T) == 1 and q0 is None:
            sol = None
        elif fast is not None and fast.uses_c:
            sol = fast.solve_many(T)
        else:
            sol = self._from_closed_form(T, xstar, q0)
        if sol is None:
            return self._search(T, xstar)
        todo = np.flatnonzero(~sol.ok)
        if todo.size:
            retry = self._search(T[todo], xstar[todo])
            for name in ("q", "status", "residual_mm", "residual_ori", "branch"):
                getattr(sol, name)[todo] = getattr(retry, name)
        return sol

    def solve_branches(self, T: np.ndarray) -> list[IKSolution]:
        """Every branch: for each of the nominal closed form's branches (arm x elbow x
        wrist, in ClosedForm.solve's order), the learned IK's solution of T (n, 4, 4) on
        that branch: solved from it (``solve(T, q0=...)``), kept where it converged within
        BRANCH_RADIUS rad of it, else ``unreachable`` (outside the workspace box, or the
        branch not reached). Raises SafelearnError for a robot without a closed form."""
        from ..errors import SafelearnError

        T = as_poses(T)
        if self._closed is None:
            raise SafelearnError(f"every branch needs the closed form, which "
                                 f"{self.robot.name!r} (or the paper's own PSOM) has not")
        starts, reached = self._closed[0].solve(T)
        lo, hi = np.r_[self.theta_box[0], self.nu_box[0]], np.r_[self.theta_box[1],
                                                                   self.nu_box[1]]
        starts = wrap_into(starts, lo, hi)
        out = []
        for b in range(starts.shape[1]):
            q0 = np.where(np.isfinite(starts[:, b]), starts[:, b], (lo + hi) / 2)
            sol = self.solve(T, q0=q0)
            near = np.all(np.abs(sol.q - starts[:, b]) <= BRANCH_RADIUS, axis=1)
            inside = np.all((starts[:, b] >= lo - START_SLACK)
                            & (starts[:, b] <= hi + START_SLACK), axis=1)
            sol.status[~(near & reached[:, b] & inside)] = UNREACHABLE
            out.append(sol)
        return out

    @cached_property
    def _closed(self) -> tuple[ClosedForm, np.ndarray] | None:
        """The nominal robot's closed form and R03(theta0)^T (3, 3), or None: without one,
        and for the paper's own Local PSOM (basis psom, not residual), which keeps the
        paper's best match from its knots (its reproduction, ``bench paper``)."""
        if self.config.basis == "psom" and not self.config.residual:
            return None
        closed = ClosedForm.of(self.robot)
        if closed is None:
            return None
        return closed, closed.r03(self.theta0[None])[0].T

    @cached_property
    def _single(self) -> SinglePose | None:
        """The one-pose solver (learners/single.py), or None without a closed form."""
        from .single import SinglePose

        return SinglePose.of(self)

    @cached_property
    def _middle(self) -> tuple[np.ndarray, np.ndarray]:
        """Middle (6,) and half-width (6,) rad of the workspace: solutions are ranked by
        their normalised distance from it."""
        lo, hi = self.robot.ws_lower, self.robot.ws_upper
        return (lo + hi) / 2, np.maximum((hi - lo) / 2, 1e-9)

    def _from_closed_form(self, T: np.ndarray, xstar: np.ndarray,
                          q0: np.ndarray | None = None) -> IKSolution | None:
        """(2) and (5) by Gauss-Newton from the nominal closed form; None when the robot has
        none. Branches are tried in the order of their start's distance from the middle of
        the workspace (theta first, then the wrist), and the first that converges inside
        the boxes within tolerance is taken; poses none solves come back ``unreachable``
        (the caller searches them again)."""
        if self._closed is None:
            return None
        closed, _ = self._closed
        n = len(T)
        sol = IKSolution(q=np.full((n, 6), np.nan), status=np.full(n, UNREACHABLE),
                         residual_mm=np.full(n, np.inf), residual_ori=np.full(n, np.inf),
                         branch=np.zeros((n, 2), dtype=int))
        lo, hi = self.theta_box
        # a start the nominal arm cannot reach (at the edge of its reach, where the drifted
        # arm reaches a little farther) is the nearest one it can: still millimetres away
        start, order, usable = self._ranked(closed.position(xstar)[0], lo, hi, slice(0, 3),
                                            prefer=None if q0 is None else q0[:, :3])
        todo = np.arange(n)
        for b in range(start.shape[1]):
            idx = todo[usable[todo, b]]
            if idx.size:
                solved = self._finish(T, xstar, idx, start[idx, order[idx, b]], sol,
                                      None if q0 is None else q0[idx])
                todo = todo[~np.isin(todo, idx[solved])]
            if todo.size == 0:
                break
        return sol

    def _ranked(self, start: np.ndarray, lo: np.ndarray, hi: np.ndarray, joints: slice,
                by_score: bool = True, prefer: np.ndarray | None = None,
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Closed-form starts (n, b, 3) wrapped into [lo, hi] and clipped to it, their order
        by distance from the middle of the workspace's ``joints`` (n, b) (from ``prefer``
        (n, 3) rad when given; ``by_score`` False: in the order given) and whether the b-th
        in that order is within START_SLACK of the box (n, b)."""
        start = wrap_into(start, lo, hi)
        near = np.all((start >= lo - START_SLACK) & (start <= hi + START_SLACK), axis=2)
        mid, half = self._middle
        centre = mid[joints] if prefer is None else prefer[:, None, :]
        score = np.where(near, np.sum(((start - centre) / half[joints]) ** 2, axis=2),
                         np.inf)
        if not by_score:
            score = np.where(near, np.arange(start.shape[1], dtype=float), np.inf)
        order = np.argsort(score, axis=1, kind="stable")
        return (np.clip(start, lo, hi), order,
                np.isfinite(np.take_along_axis(score, order, axis=1)))

    def _along_valley(self, nu: np.ndarray) -> np.ndarray:
        """More wrist starts for nu (k, b, 3) near the wrist singularity (|sin t5| <
        VALLEY): each moved along its valley to VALLEY_SAMPLES splits, t4 evenly over its
        range -> (k, VALLEY_SAMPLES * b, 3) in the order they are tried (VALLEY_ORDER: the
        middle sample first, then outwards, each for every branch; the two branches'
        samples mirror each other, so distances from the middle would tie and rounding
        would decide), NaN (not tried) where not near or outside the box. At t5 = 0 only
        t4 + t6 (or t4 - t6, by the signs of alpha4 and alpha5) is seen: the nominal split
        can be tens of degrees from the drifted arm's, the valley is too flat to walk, and
        G's residual hardly tells the splits apart before the other two directions are
        fitted; Gauss-Newton from each does."""
        assert self._closed is not None  # called from _from_closed_form, which has one
        closed, _ = self._closed
        sig = closed.sigma[2] * closed.sigma[3]   # null direction (1, 0, sig) at t5 = 0
        lo, hi = self.nu_box
        k, b = nu.shape[:2]
        cand = np.repeat(nu[:, :, None, :], VALLEY_SAMPLES, axis=2)     # (k, b, S, 3)
        # t4 as the one-pose paths compute it, to the last bit
        cand[..., 0] = lo[0] + (hi[0] - lo[0]) * np.arange(VALLEY_SAMPLES) / (VALLEY_SAMPLES - 1)
        kept = sig * nu[..., 0] - nu[..., 2]          # what the valley keeps, modulo 2 pi
        cand[..., 2] = wrap_into(sig * cand[..., 0] - kept[..., None], lo[2], hi[2])
        far = np.abs(np.sin(nu[..., 1] + self.robot.theta_offset[4])) >= VALLEY
        cand[far] = np.nan
        cand[(cand[..., 2] < lo[2]) | (cand[..., 2] > hi[2])] = np.nan
        return np.swapaxes(cand[:, :, VALLEY_ORDER], 1, 2).reshape(k, VALLEY_SAMPLES * b, 3)

    def _finish(self, T: np.ndarray, xstar: np.ndarray, idx: np.ndarray, th0: np.ndarray,
                sol: IKSolution, q0: np.ndarray | None = None) -> np.ndarray:
        """Gauss-Newton for theta from th0 (k, 3) for the poses ``idx`` (k,), then nu from
        each wrist branch in turn (the one nearest ``q0`` (k, 6) first, when given); fills
        ``sol`` where both are found. -> solved (k,)."""
        assert self._closed is not None  # called from _from_closed_form, which has one
        closed, r03_0t = self._closed
        tol_mm, tol_ori = self.tolerances
        lo, hi = self.theta_box
        th, f_val, jac, res_m = gauss_newton(self.f, xstar[idx], POS_C, th0, lo, hi,
                                             SMALL_STEP_THETA)
        res_mm = res_m * 1e3
        ok = (res_mm <= tol_mm) & np.all((th >= lo - 1e-12) & (th <= hi + 1e-12), axis=1)
        solved = np.zeros(len(idx), dtype=bool)
        k = np.flatnonzero(ok)
        if k.size == 0:
            return solved
        omega0 = nearest_rotation(f_val[k][:, ROT_C].reshape(-1, 3, 3))       # Omega0(theta)
        target0 = (omega0 @ T[idx[k], :3, :3]).reshape(-1, 9)                 # (4)
        nlo, nhi = self.nu_box
        wrists = wrap_into(closed.wrist(r03_0t @ omega0 @ T[idx[k], :3, :3]), nlo, nhi)
        comps = self.orientation_components
        todo = np.arange(k.size)
        for tier in range(2):  # the nominal wrist branches, then near q5 = 0 their valleys
            rows = todo
            starts = wrists[rows] if tier == 0 else self._along_valley(wrists[rows])
            near = None if q0 is None or tier else q0[k[rows], 3:]
            wstart, worder, wusable = self._ranked(starts, nlo, nhi, slice(3, 6), tier == 0,
                                                   prefer=near)
            for b in range(wstart.shape[1]):
                r = np.flatnonzero(wusable[:, b] & np.isin(rows, todo))
                if r.size == 0:
                    continue
                j = rows[r]
                nu, g_val, _, res9 = gauss_newton(self.g, target0[j][:, WRIST_C], WRIST_C,
                                                  wstart[r, worder[r, b]], nlo, nhi)
                res_ori = np.linalg.norm(g_val[:, comps] - target0[j][:, comps], axis=1)
                inside = np.all((nu >= nlo - 1e-12) & (nu <= nhi + 1e-12), axis=1)
                good = (res_ori <= tol_ori) & np.isfinite(res9) & inside
                j, nu, res_ori = j[good], nu[good], res_ori[good]
                at, pose = k[j], idx[k[j]]
                sol.q[pose] = np.concatenate([th[at], nu], axis=1)
                sol.status[pose] = OK
                sol.residual_mm[pose], sol.residual_ori[pose] = res_mm[at], res_ori
                sol.branch[pose, 0] = np.sign(np.linalg.det(jac[at]))
                sol.branch[pose, 1] = np.sign(np.sin(nu[:, 1]))
                solved[at] = True
                todo = todo[~np.isin(todo, j)]
                if todo.size == 0:
                    return solved
        return solved

    def _search(self, T: np.ndarray, xstar: np.ndarray) -> IKSolution:
        """IK of T (n, 4, 4) with X* (n, 3) by the best-match search.

        theta by (1)-(2) from ranked seeds; then nu by (4)-(5). Where nu has no
        solution in the learned range for that theta, tau is tried on its other
        solution branch (section 2.1: the sign of det dX*/dtheta), seeded from
        the nearest table entries of that branch.
        """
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
            def branch_values(other: np.ndarray = other) -> np.ndarray:
                return v_tab[other] * POS_W

            seeds = nearest_knots(None, xstar[todo] * POS_W, s_tab[other], BRANCH_SEEDS,
                                  self._tree(("branch", sign), branch_values))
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
    def _trees(self) -> dict[tuple[object, ...], cKDTree]:
        """The k-d trees of the seed tables, built on first use and kept."""
        return {}

    def _tree(self, key: tuple[object, ...], values: Callable[[], np.ndarray]) -> cKDTree:
        """The k-d tree of the table ``values()`` (N, k) named ``key``."""
        from scipy.spatial import cKDTree

        if key not in self._trees:
            self._trees[key] = cKDTree(values())
        return self._trees[key]

    @cached_property
    def _branch_table(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Table of (theta, X*(theta), sign of det dX*/dtheta) over the learned range."""
        s = self._box_grid(self.theta_box)
        v, J = self.f.value_and_jacobian(s, POS_C)
        return s, v, np.sign(np.linalg.det(J)).astype(int)

    def _solve_nu(self, T: np.ndarray, th: MatchResult) -> IKSolution:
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
        res_ori = nu.residual * np.sqrt(len(comps))
        stuck = np.flatnonzero(res_ori > tol_ori)
        if stuck.size:  # the few elements searched can hold a false minimum: all nine decide
            s_nu = nu.s.copy()
            s_nu[stuck] = self._nine_elements(target0[stuck], nu.s[stuck], seeds[stuck], tol_ori)
            fixed = self._misfit(s_nu[stuck], tgt[stuck])
            better = fixed < res_ori[stuck]
            nu.s[stuck[better]], res_ori[stuck[better]] = s_nu[stuck[better]], fixed[better]
        res_mm = th.residual * np.sqrt(3)
        ok = (res_mm <= tol_mm) & (res_ori <= tol_ori)
        _, J = self.f.value_and_jacobian(th.s, POS_C)
        branch = np.stack([np.sign(np.linalg.det(J[:, :3, :])), np.sign(np.sin(nu.s[:, 1]))],
                          axis=1).astype(int)
        return IKSolution(q=np.concatenate([th.s, nu.s], axis=1),
                          status=np.where(ok, OK, UNREACHABLE), residual_mm=res_mm,
                          residual_ori=res_ori, branch=branch)

    def _misfit(self, nu: np.ndarray, target: np.ndarray) -> np.ndarray:
        """Norm of the searched orientation elements' residual at ``nu`` (n, 3). (n,)"""
        comps = self.orientation_components
        return np.linalg.norm(self.g.value(nu, comps) - target, axis=1)

    def _nine_elements(self, target0: np.ndarray, s: np.ndarray, seeds: np.ndarray,
                       tol: float) -> np.ndarray:
        """nu (n, 3) matching all nine elements of Omega0 R (n, 9): polished from ``s``, then,
        where that is not enough, searched again from the ranked ``seeds`` (n, r, 3). The
        five paper elements leave false minima (near q5 = 0 only q4 + q6 is seen, and a
        search stopped at a joint limit cannot slide along that valley)."""
        ones = np.ones(len(ALL9))
        comps = self.orientation_components
        run = levenberg_marquardt(self.g, target0, ALL9, ones, s, *self.nu_box)
        misfit = self._misfit(run.s, target0[:, comps])
        again = np.flatnonzero(misfit > tol)
        if again.size:
            more = best_match(self.g, target0[again], ALL9, ones, seeds[again], *self.nu_box,
                              tol / np.sqrt(len(ALL9)))  # accept: an RMS per element
            take = self._misfit(more.s, target0[again][:, comps]) < misfit[again]
            run.s[again[take]] = more.s[take]
        return run.s

    @property
    def grid_movements(self) -> int:
        return len(self.knots_theta) + len(self.knots_nu)
