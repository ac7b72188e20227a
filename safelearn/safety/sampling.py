"""Safe choice of the learning poses (a :class:`SamplePlan`).

theta0 (the arm pose of the nu-grid) is the theta that keeps every nu knot free
with the largest clearance; each theta knot gets, among the nu knots, the wrist
pose nu' that keeps it freest (Omega(theta0, nu') is then already observed, and
by section 2.2 of the paper Omega0 does not depend on nu'). A knot that no wrist
pose makes free by at least KNOT_SLACK beyond its margin is unsafe and never
visited (the slack leaves room for certified motions into and out of the knot).

For a trig basis (``degree`` given) a knot need not sit on a grid. An end plane of the
theta grid that is mostly unsafe (the arm folded onto its deck with the card, say) is
moved inward first, by the fewest eighths of a step that make most of it safe, and the
axis's knots are spaced evenly over what is left. A knot still unsafe is then moved,
within its cell (a lattice of quarter steps up to half a step along each axis) or along
its grid lines (up to seven eighths of a step), or else within a step around it, to
the safe candidate that adds most to the fit's information: the largest prediction
variance phi^T (Phi^T Phi + eps I)^-1 phi given every other knot (the D-optimal
choice, greedy then exchange passes), which keeps the design matrix well conditioned.
The plan records where each knot was meant to be and where it went. A knot with no
safe candidate is left out as before.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..basis import TrigModel
from ..grid import full_grid
from ..records import Sample
from .collision import CollisionModel

KNOT_SLACK = 0.002  # m beyond the required clearance for a knot to count as safe
TIE_M = 1e-4  # m: surpluses that differ by less are a tie in the choice of theta0
#: a knot moved by the planner (or an end plane respaced) must keep this much more: its
#: place is chosen at the edge of what is safe, and a certified motion has to get into it
#: and out again
MOVED_SLACK = 0.008


@dataclass(frozen=True, eq=False)
class SamplePlan:
    """theta0 (3,); theta knots (N, 3) with their wrist ``theta_wrist`` (N, 3) (NaN where
    unsafe), ``theta_safe`` (N,), ``theta_surplus`` (N,) m; nu knots (M, 3) at theta0 with
    ``nu_safe`` (M,) and ``nu_surplus`` (M,) m. ``theta_meant`` (N, 3) / ``nu_meant``
    (M, 3): the grid positions the knots were meant to have (``theta_knots`` /
    ``nu_knots``: where they went; they differ for moved knots)."""

    theta0: np.ndarray
    theta_knots: np.ndarray
    theta_wrist: np.ndarray
    theta_safe: np.ndarray
    theta_surplus: np.ndarray
    nu_knots: np.ndarray
    nu_safe: np.ndarray
    nu_surplus: np.ndarray
    wrist_changes: int
    theta_meant: np.ndarray | None = None
    nu_meant: np.ndarray | None = None

    @property
    def theta_box(self) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
        """(lower, upper) rad of the theta knots, per axis: the box of a respaced grid."""
        lo, hi = self.theta_knots.min(axis=0), self.theta_knots.max(axis=0)
        return ((float(lo[0]), float(lo[1]), float(lo[2])),
                (float(hi[0]), float(hi[1]), float(hi[2])))

    def _went_and_meant(self, grid: str) -> tuple[np.ndarray, np.ndarray | None]:
        return ((self.theta_knots, self.theta_meant) if grid == "theta" else
                (self.nu_knots, self.nu_meant))

    def moved(self, grid: str) -> np.ndarray:
        """Indices of the knots of ``grid`` (theta | nu) moved off their grid position."""
        knots, meant = self._went_and_meant(grid)
        if meant is None:
            return np.zeros(0, dtype=int)
        return np.flatnonzero(np.abs(knots - meant).max(axis=1) > 1e-12)

    def moves(self) -> dict:
        """Every moved knot: {grid: [{knot, meant_rad, went_rad}, ...]} (for plan.json)."""
        out = {}
        for grid in ("theta", "nu"):
            knots, meant = self._went_and_meant(grid)
            moved = self.moved(grid)  # none where nothing was meant
            out[grid] = [] if meant is None else [
                {"knot": int(i), "meant_rad": [float(x) for x in meant[i]],
                 "went_rad": [float(x) for x in knots[i]]} for i in moved]
        return out

    def samples(self) -> list[Sample]:
        """The safe learning movements: the nu-grid at theta0, then the theta-grid."""
        out = [Sample("nu", int(j), np.concatenate([self.theta0, nu]))
               for j, nu in enumerate(self.nu_knots) if self.nu_safe[j]]
        out += [Sample("theta", int(i), np.concatenate([th, self.theta_wrist[i]]))
                for i, th in enumerate(self.theta_knots) if self.theta_safe[i]]
        return out

    def summary(self) -> dict:
        return {"knots_total": int(len(self.theta_knots) + len(self.nu_knots)),
                "knots_unsafe": int((~self.theta_safe).sum() + (~self.nu_safe).sum()),
                "theta_unsafe": int((~self.theta_safe).sum()),
                "nu_unsafe": int((~self.nu_safe).sum()),
                "theta_moved": int(len(self.moved("theta"))),
                "nu_moved": int(len(self.moved("nu"))),
                "wrist_changes": self.wrist_changes,
                "theta0_rad": [float(x) for x in self.theta0]}


def plan_samples(theta_nodes: tuple[np.ndarray, ...], nu_nodes: tuple[np.ndarray, ...],
                 model: CollisionModel, degree: int | None = None,
                 respace: bool | None = None, theta0: np.ndarray | None = None,
                 ) -> SamplePlan:
    """Choose theta0 and the per-knot wrist poses (see the module docstring).

    ``theta_nodes`` / ``nu_nodes``: the node positions (rad) of each axis of the
    theta- and nu-grids a learner asks for; ``model``: the collision model of the
    mission robot (its workspace centre is a candidate theta0); ``degree``: the trig
    degree of the fit (unsafe knots are then moved, see the module docstring; None:
    a grid that must stay a grid, e.g. a PSOM's); ``respace`` (default: with a
    ``degree``): move a mostly unsafe end plane of the theta grid inward first (a grid
    stays a grid: its box shrinks, see ``theta_box``); ``theta0`` (3,) rad: the arm pose
    of the nu-grid when it is already decided (the probe read knots there, probe.py).
    """
    robot = model.robot
    theta = full_grid(theta_nodes)
    nu = full_grid(nu_nodes)
    theta0, nu_safe, nu_surplus, S_theta = _choose_theta0(model, theta, nu, theta0)
    theta_meant, nu_meant = theta.copy(), nu.copy()
    nodes = theta_nodes
    if degree is not None if respace is None else respace:  # an end plane mostly unsafe
        nodes = _respaced(theta_nodes, nu, np.where(nu_safe[None, :], S_theta, -np.inf),
                          model)
        if any(not np.array_equal(a, b) for a, b in zip(nodes, theta_nodes, strict=True)):
            theta = full_grid(nodes)
            S_theta = _pair_surplus(model, theta, nu)
    if degree is not None and not nu_safe.all():
        nu = _move_nu_knots(model, nu, nu_nodes, nu_safe, nu_surplus, theta0, degree)
        moved = np.flatnonzero(np.abs(nu - nu_meant).max(axis=1) > 0)
        if len(moved):  # the theta knots' surplus with the moved wrists
            S_theta = S_theta.copy()
            S_theta[:, moved] = _pair_surplus(model, theta, nu[moved])
    S_theta = np.where(nu_safe[None, :], S_theta, -np.inf)
    best = S_theta.argmax(axis=1)
    surplus = S_theta[np.arange(len(theta)), best]
    safe = surplus >= KNOT_SLACK
    wrist = np.where(safe[:, None], nu[best], np.nan)
    edge = _respaced_edges(theta, theta_nodes, nodes)
    if degree is not None and (not safe.all() or edge):
        theta = _move_theta_knots(model, theta, theta_nodes, nu, nu_safe, S_theta,
                                  (safe, surplus, best, wrist), edge, degree)
    default = int(np.argmin(np.abs(nu - (robot.ws_lower[3:] + robot.ws_upper[3:]) / 2)
                            .sum(axis=1)))
    changes = int(np.sum(safe & (best != default)))
    return SamplePlan(theta0=theta0, theta_knots=theta, theta_wrist=wrist, theta_safe=safe,
                      theta_surplus=surplus, nu_knots=nu, nu_safe=nu_safe,
                      nu_surplus=nu_surplus, wrist_changes=changes, theta_meant=theta_meant,
                      nu_meant=nu_meant)


def _choose_theta0(model: CollisionModel, theta: np.ndarray, nu: np.ndarray,
                   theta0: np.ndarray | None,
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """theta0 (3,) rad: the given one, else among the theta knots (N, 3) and the
    workspace's centre the one with most nu knots (M, 3) free, then the largest smallest
    surplus over them. -> (theta0, nu_safe (M,), nu_surplus (M,) m, S_theta (N, M) m: the
    surplus of every theta knot with every nu knot); nu_safe, nu_surplus and S_theta are
    views of one array."""
    robot = model.robot
    centre = (robot.ws_lower[:3] + robot.ws_upper[:3]) / 2
    rows = np.vstack([theta, (centre if theta0 is None else np.asarray(theta0, float))[None]])
    S = _pair_surplus(model, rows, nu)  # surplus of (theta row, nu knot)
    free = S >= KNOT_SLACK
    # theta0: most nu knots free, then the largest smallest surplus over them, counted in
    # steps of TIE_M (rows within a step are a tie, won by the first: many theta knots
    # leave the same nu knot the closest, and which wins must not turn on the last digits
    # of a distance)
    score = [(int(free[r].sum()), float(np.floor(S[r][free[r]].min() / TIE_M))
              if free[r].any() else -np.inf) for r in range(len(rows))]
    r0 = (max(range(len(rows)), key=lambda r: score[r]) if theta0 is None
          else len(rows) - 1)
    return rows[r0], free[r0], S[r0], S[:len(theta)]


def _move_nu_knots(model: CollisionModel, nu: np.ndarray, nu_nodes: tuple[np.ndarray, ...],
                   nu_safe: np.ndarray, nu_surplus: np.ndarray, theta0: np.ndarray,
                   degree: int) -> np.ndarray:
    """Each unsafe nu knot of ``nu`` (M, 3) rad moved within its cell, at ``theta0`` (3,),
    to the D-optimal safe candidate (MOVED_SLACK). -> the moved knots (M, 3) (a copy);
    ``nu_safe`` (M,) and ``nu_surplus`` (M,) m are updated in place."""
    robot = model.robot
    nu = nu.copy()
    lo, hi = robot.ws_lower[3:], robot.ws_upper[3:]
    options = {}
    steps = np.array([np.diff(x).min() for x in nu_nodes])
    cands = {int(j): _cell_candidates(nu[j], steps, lo, hi) for j in np.flatnonzero(~nu_safe)}
    found = _pair_surplus_each(model, {j: (theta0[None], c) for j, c in cands.items()})
    for j, cand in cands.items():  # every knot's candidates in one batch
        sj = found[j][0]
        ok = sj >= MOVED_SLACK
        if ok.any():
            options[j] = (cand[ok], sj[ok])
    for j, k in _place(nu[nu_safe], {j: c for j, (c, _) in options.items()},
                       degree).items():
        nu[j], nu_safe[j], nu_surplus[j] = options[j][0][k], True, options[j][1][k]
    return nu


#: a moved theta knot's options: its candidates (k, 3) rad, their surplus (k,) m and
#: the index of the wrist (nu knot) that gives it (k,)
_ThetaOptions = dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]]


def _move_theta_knots(model: CollisionModel, theta: np.ndarray,
                      theta_nodes: tuple[np.ndarray, ...], nu: np.ndarray, nu_safe: np.ndarray,
                      S_theta: np.ndarray,
                      chosen: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
                      edge: dict[int, np.ndarray], degree: int) -> np.ndarray:
    """Each unsafe theta knot of ``theta`` (N, 3) rad moved (its cell and grid lines, else
    a step around it) and each knot of a respaced end plane taken back out as far as is
    safe (``edge``, _respaced_edges), to the D-optimal safe candidates with the wrists
    ``nu`` (M, 3) observed at theta0 (``nu_safe`` (M,)); ``S_theta`` (N, M) m: the
    surplus of every knot with every wrist (-inf for an unobserved one). ``chosen``: the
    knots' (safe (N,), surplus (N,) m, best wrist (N,), wrist (N, 3) rad), updated in
    place. -> the moved knots (N, 3) (a copy)."""
    safe, surplus, best, wrist = chosen
    theta = theta.copy()
    robot = model.robot
    lo, hi = robot.ws_lower[:3], robot.ws_upper[:3]
    steps = np.array([np.diff(x).min() for x in theta_nodes])
    ranked = np.argsort(-S_theta, axis=1)[:, :min(WRISTS_TRIED, int(nu_safe.sum()))]
    wrists = {}
    for u in np.flatnonzero(~safe):
        near = np.flatnonzero(safe & (np.abs(theta - theta[u]) <=
                                      steps * 1.001).all(axis=1))
        widx = np.unique(np.concatenate([ranked[u], best[near]]))  # its own, neighbours'
        wrists[int(u)] = widx[nu_safe[widx]]  # wrists observed at theta0 only
    options = _unsafe_options(model, theta, nu, wrists, steps, lo, hi)
    found = _pair_surplus_each(model, {i: (cand, nu[ranked[i]]) for i, cand in edge.items()})
    for i, cand in edge.items():  # a respaced plane's knot: as far out as is safe
        widx = ranked[i]
        sw = found[i]
        ok = sw.max(axis=1) >= MOVED_SLACK
        if safe[i] and ok.any():  # its respaced place, or one further out
            options[i] = (np.vstack([theta[i], cand[ok]]),
                          np.append(surplus[i], sw[ok].max(axis=1)),
                          np.append(best[i], widx[sw[ok].argmax(axis=1)]))
    kept = safe.copy()
    kept[list(options)] = False
    for i, k in _place(theta[kept], {i: c for i, (c, _, _) in options.items()},
                       degree).items():
        c, si, wi = options[i]
        theta[i], safe[i], surplus[i], best[i] = c[k], True, si[k], wi[k]
        wrist[i] = nu[wi[k]]
    return theta


def _unsafe_options(model: CollisionModel, theta: np.ndarray, nu: np.ndarray,
                    wrists: dict[int, np.ndarray], steps: np.ndarray, lo: np.ndarray,
                    hi: np.ndarray) -> _ThetaOptions:
    """The safe candidates (MOVED_SLACK) of each unsafe knot i of ``theta`` (N, 3) rad
    with its ``wrists[i]`` (indices into ``nu`` (M, 3)): within its cell and along its
    grid lines (``steps`` (3,) rad), else within a step around it, inside the box
    ``lo``..``hi`` (3,); a knot with none is left out. Keyed in the order of ``wrists``."""
    options: _ThetaOptions = {}
    pending = list(wrists)
    for reach in (0.5, 1.0):  # its cell and grid lines, else a step around
        cands = {i: _cell_candidates(theta[i], steps, lo, hi, reach) for i in pending}
        found = _pair_surplus_each(model, {i: (cands[i], nu[wrists[i]]) for i in pending})
        for i in pending:  # every knot's candidates in one batch, in the knots' order
            sw = found[i]
            ok = sw.max(axis=1) >= MOVED_SLACK if sw.size else np.zeros(len(sw), bool)
            if ok.any():
                options[i] = (cands[i][ok], sw[ok].max(axis=1),
                              wrists[i][sw[ok].argmax(axis=1)])
        pending = [i for i in pending if i not in options]
    return {i: options[i] for i in wrists if i in options}


WRISTS_TRIED = 4  # a moved theta knot tries the wrists that kept it freest, and its neighbours'
EPS_INFORMATION = 1e-8  # regularises Phi^T Phi of a design that does not determine the fit


def _pair_surplus_each(model: CollisionModel, pairs: dict) -> dict[int, np.ndarray]:
    """The surplus (m) of every arm pose ``theta_i`` (n_i, 3) with every wrist ``nu_i``
    (m_i, 3), for every ``pairs[i] = (theta_i, nu_i)`` (CollisionModel.product_surplus:
    in two batches, split over the model's pool when it has one). -> {i: (n_i, m_i)}"""
    return dict(zip(pairs, model.product_surplus(list(pairs.values())), strict=True))


def _pair_surplus(model: CollisionModel, theta: np.ndarray, nu: np.ndarray) -> np.ndarray:
    """Surplus (m) of every arm pose ``theta`` (n, 3) with every wrist ``nu`` (m, 3). (n, m)"""
    return _pair_surplus_each(model, {0: (theta, nu)})[0]


def _respaced(nodes: tuple[np.ndarray, ...], nu: np.ndarray, S: np.ndarray,
              model: CollisionModel) -> tuple[np.ndarray, ...]:
    """The theta nodes with each end plane that is mostly unsafe (S (N, M): surplus of
    each knot with each wrist) moved inward, by the fewest eighths of a step (at most
    one) that make most of that plane safe with the wrists that kept it and its
    neighbour plane freest; the axis's nodes are mapped onto the new range."""
    shape = tuple(len(x) for x in nodes)
    idx = np.array(np.unravel_index(np.arange(S.shape[0]), shape)).T
    safe = S.max(axis=1) >= KNOT_SLACK
    usable = np.isfinite(S).any(axis=0)  # wrists observed at theta0
    out = [x.copy() for x in nodes]
    for j in range(3):
        step = float(np.diff(nodes[j]).min())
        ends = [nodes[j][0], nodes[j][-1]]
        budget = 1.0  # both ends together move inward by at most a step: the axis keeps
        for e, (at, nxt, sign) in enumerate(((0, 1, 1.0), (shape[j] - 1, shape[j] - 2, -1.0))):
            plane = np.flatnonzero(idx[:, j] == at)  # its range, and its knots stay apart
            if safe[plane].mean() >= 0.5 or shape[j] < 3:
                continue
            near = np.flatnonzero(idx[:, j] == nxt)
            widx = np.unique(np.argsort(-S[np.concatenate([plane, near])], axis=1)
                             [:, :WRISTS_TRIED])
            widx = widx[usable[widx]]
            pts = full_grid(tuple(out[k] if k != j else nodes[j][[at]] for k in range(3)))
            for t in np.arange(0, int(budget * 8) + 1) / 8:  # t = 0: the earlier axes' moves
                th = pts.copy()                              # may have made it safe already
                th[:, j] = nodes[j][at] + sign * t * step
                slack = KNOT_SLACK if t == 0 else MOVED_SLACK
                ok = _pair_surplus(model, th, nu[widx]).max(axis=1) >= slack
                if ok.mean() >= 0.5:
                    ends[e], budget = th[0, j], budget - t
                    break
        x = nodes[j]  # the same spacing over the new range
        out[j] = ends[0] + (x - x[0]) * (ends[1] - ends[0]) / (x[-1] - x[0])
    return tuple(out)


def _respaced_edges(theta: np.ndarray, meant: tuple[np.ndarray, ...],
                    nodes: tuple[np.ndarray, ...]) -> dict[int, np.ndarray]:
    """For each knot of a respaced end plane (``nodes`` against the ``meant`` ones), the
    places further out along its axis, back towards the meant end, in eighths of the
    meant step, nearest first. -> {knot: (k, 3)}"""
    out: dict[int, list[np.ndarray]] = {}
    for j in range(3):
        step = float(np.diff(meant[j]).min())
        for end, sign in ((0, -1.0), (-1, 1.0)):
            gap = abs(float(nodes[j][end] - meant[j][end]))
            if gap < 1e-12:
                continue
            for i in np.flatnonzero(np.isclose(theta[:, j], nodes[j][end], atol=1e-12)):
                c = np.tile(theta[i], (int(gap / (step / 8) + 1e-9), 1))
                c[:, j] = theta[i, j] + sign * step / 8 * np.arange(1, len(c) + 1)
                out.setdefault(int(i), []).append(c)
    return {i: np.vstack(c) for i, c in out.items()}


def _cell_candidates(knot: np.ndarray, steps: np.ndarray, lower: np.ndarray,
                     upper: np.ndarray, reach: float = 0.5) -> np.ndarray:
    """Where a knot (3,) may be moved, nearest first (the knot itself excluded): a lattice
    of quarter grid steps (``steps`` (3,) rad) within ``reach`` steps of it along each
    axis, and eighth steps along its three grid lines up to seven eighths of a step,
    inside the box."""
    k = int(round(reach * 4))
    cell = np.array(np.meshgrid(*[np.arange(-k, k + 1) / 4] * 3, indexing="ij")).reshape(3, -1).T
    line = np.concatenate([np.eye(3) * t for t in np.arange(-7, 8) / 8])
    offs = np.vstack([cell, line])
    cand = np.unique(np.round(np.clip(knot + offs * steps, lower, upper), 12), axis=0)
    d = np.abs((cand - knot) / np.where(steps > 0, steps, 1.0)).sum(axis=1)
    order = np.argsort(d, kind="stable")
    return cand[order][d[order] > 1e-9]


def _key(x: np.ndarray) -> tuple[float, ...]:
    """A point's key for telling duplicates (rounded to 1e-9)."""
    return tuple(np.round(np.asarray(x, float), 9).tolist())


def _place(kept: np.ndarray, options: dict[int, np.ndarray], degree: int) -> dict[int, int]:
    """For each moved knot i, which of its safe candidates ``options[i]`` (k_i, 3) to take,
    with the ``kept`` knots (n, 3) fixed: the D-optimal choice for a trig fit of
    ``degree`` (each pick the candidate of largest prediction variance phi^T (M + eps I)^-1
    phi given every other knot, ties to the nearest, first listed), greedy first, then
    exchange passes until no pick changes. -> {i: candidate index}."""
    deg = (degree,) * 3

    def phi(x: np.ndarray) -> np.ndarray:
        return TrigModel.design(x.reshape(-1, 3), deg, np.zeros(3))[0]

    P = {i: phi(c) for i, c in options.items()}
    fixed = phi(kept)
    M = fixed.T @ fixed
    eps = EPS_INFORMATION * max(1.0, float(np.trace(M)) / len(M)) * np.eye(len(M))
    chosen: dict[int, int] = {}
    taken: set[tuple[float, ...]] = {_key(x) for x in kept.reshape(-1, 3)}
    for _ in range(5):
        changed = False
        for i, Pi in P.items():
            if i in chosen:
                M = M - np.outer(Pi[chosen[i]], Pi[chosen[i]])
                taken.discard(_key(options[i][chosen[i]]))
            d = np.einsum("ij,ij->i", Pi, np.linalg.solve(M + eps, Pi.T).T)
            d[[_key(x) in taken for x in options[i]]] = -1.0  # no duplicate
            k = int(np.argmax(d >= d.max() * (1 - 1e-9)))
            taken.add(tuple(np.round(options[i][k], 9)))
            changed |= chosen.get(i) != k
            chosen[i] = k
            M = M + np.outer(Pi[k], Pi[k])
        if not changed:
            break
    return chosen
