"""Batched Levenberg–Marquardt best-match search on a learned (or nominal) function.

Given a function ``f: R^d -> R^m`` with its Jacobian, targets ``y`` on selected
components and weights ``w``, find for every query the parameter ``s`` in a box
that minimises ``|| w * (f(s)[comp] - y) ||^2``. This is the PSOM "best match"
of Walter & Ritter, used for every inversion in safelearn (PSOM or trig basis).

Hand-written rather than scipy.optimize.least_squares because it is batched:
one numpy call advances all queries by one step (scipy solves one problem per
call, ~1 ms each; here 400 queries take about as long as one). The test suite
checks it against scipy's solver.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np


class KinematicFunction(Protocol):
    """A smooth map from d parameters (joint angles, rad) to m outputs."""

    @property
    def dim_in(self) -> int: ...

    @property
    def dim_out(self) -> int: ...

    def value(self, s: np.ndarray) -> np.ndarray:
        """(n, d) -> (n, m)."""

    def value_and_jacobian(self, s: np.ndarray, outputs: np.ndarray | None = None,
                           ) -> tuple[np.ndarray, np.ndarray]:
        """(n, d) -> (n, m), (n, m, d); only the ``outputs`` columns when given."""


@dataclass(frozen=True)
class MatchResult:
    """Result of a best-match search.

    ``s`` (n, d): parameters found; ``value`` (n, m): the completed vector f(s);
    ``residual`` (n,): RMS of the weighted residual over the selected components;
    ``iterations`` (n,): LM iterations used by the accepted run.
    """

    s: np.ndarray
    value: np.ndarray
    residual: np.ndarray
    iterations: np.ndarray


def levenberg_marquardt(fn: KinematicFunction, target: np.ndarray, components: np.ndarray,
                        weights: np.ndarray, s0: np.ndarray, lower: np.ndarray, upper: np.ndarray,
                        max_iter: int = 25, xtol: float = 1e-12) -> MatchResult:
    """One LM run per query from ``s0`` (n, d), bounded to [lower, upper] by projection.

    target (n, k) on output ``components`` (k,) with ``weights`` (k,). A query
    stops when its (projected) step is below ``xtol`` or its damping blows up;
    finished queries leave the batch, so late iterations are cheap.
    """
    s = np.clip(np.array(s0, dtype=float), lower, upper)
    n, d = s.shape
    lam = np.full(n, 1e-4)
    iters = np.zeros(n, dtype=int)
    f, J = fn.value_and_jacobian(s, components)  # only the searched outputs
    r = (f - target) * weights
    cost = np.einsum("nk,nk->n", r, r)
    active = np.arange(n)
    eye = np.eye(d)
    for _ in range(max_iter):
        if active.size == 0:
            break
        Jw = J[active] * weights[None, :, None]
        g = np.einsum("nkd,nk->nd", Jw, r[active])
        H = np.einsum("nkd,nke->nde", Jw, Jw)
        diag = np.maximum(np.einsum("ndd->nd", H), 1e-12)
        A = H + lam[active, None, None] * (eye * diag[:, None, :])
        step = -np.linalg.solve(A, g[..., None])[..., 0]
        s_new = np.clip(s[active] + step, lower, upper)
        moved = np.abs(s_new - s[active]).max(axis=1)
        iters[active] += 1
        go = moved >= xtol
        active, s_new = active[go], s_new[go]
        if active.size == 0:
            break
        f_new, J_new = fn.value_and_jacobian(s_new, components)
        r_new = (f_new - target[active]) * weights
        cost_new = np.einsum("nk,nk->n", r_new, r_new)
        better = cost_new < cost[active]
        acc = active[better]
        s[acc], J[acc], r[acc], cost[acc] = (s_new[better], J_new[better], r_new[better],
                                             cost_new[better])
        lam[acc] = np.maximum(lam[acc] / 10.0, 1e-12)
        rej = active[~better]
        lam[rej] *= 10.0
        active = active[better | (lam[active] <= 1e6)]
    k = max(len(components), 1)
    return MatchResult(s=s, value=fn.value(s), residual=np.sqrt(cost / k), iterations=iters)


def best_match(fn: KinematicFunction, target: np.ndarray, components: np.ndarray,
               weights: np.ndarray, seeds: np.ndarray, lower: np.ndarray, upper: np.ndarray,
               accept: float, max_iter: int = 25) -> MatchResult:
    """LM from ranked seeds (n, r, d): restart from the next seed while residual > ``accept``.

    Returns the best run per query (lowest residual).
    """
    seeds = np.asarray(seeds, dtype=float)
    n, n_seeds, _ = seeds.shape
    best = levenberg_marquardt(fn, target, components, weights, seeds[:, 0], lower, upper,
                               max_iter)
    s, value, res, iters = (best.s.copy(), best.value.copy(), best.residual.copy(),
                            best.iterations.copy())
    for j in range(1, n_seeds):
        todo = np.flatnonzero(res > accept)
        if todo.size == 0:
            break
        run = levenberg_marquardt(fn, target[todo], components, weights, seeds[todo, j], lower,
                                  upper, max_iter)
        better = run.residual < res[todo]
        t = todo[better]
        s[t], value[t], res[t], iters[t] = (run.s[better], run.value[better],
                                            run.residual[better], run.iterations[better])
    return MatchResult(s=s, value=value, residual=res, iterations=iters)
