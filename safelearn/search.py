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

    dim_in: int
    dim_out: int

    def value(self, s: np.ndarray) -> np.ndarray:
        """(n, d) -> (n, m)."""

    def value_and_jacobian(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(n, d) -> (n, m), (n, m, d)."""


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
                        max_iter: int = 60, tol: float = 1e-14) -> MatchResult:
    """One LM run per query from ``s0`` (n, d), bounded to [lower, upper] by projection.

    target (n, k) on output ``components`` (k,) with ``weights`` (k,).
    Converged queries stop being evaluated (the batch shrinks as they finish).
    """
    s = np.clip(np.array(s0, dtype=float), lower, upper)
    n, d = s.shape
    lam = np.full(n, 1e-3)
    iters = np.zeros(n, dtype=int)
    f, J = fn.value_and_jacobian(s)
    r = (f[:, components] - target) * weights
    cost = np.einsum("nk,nk->n", r, r)
    active = np.ones(n, dtype=bool)
    eye = np.eye(d)
    for _ in range(max_iter):
        idx = np.flatnonzero(active)
        if idx.size == 0:
            break
        Jw = J[idx][:, components, :] * weights[None, :, None]
        g = np.einsum("nkd,nk->nd", Jw, r[idx])
        H = np.einsum("nkd,nke->nde", Jw, Jw)
        diag = np.einsum("ndd->nd", H)
        A = H + lam[idx, None, None] * (eye * np.maximum(diag, 1e-12)[:, None, :] + 1e-12 * eye)
        step = -np.linalg.solve(A, g[..., None])[..., 0]
        s_new = np.clip(s[idx] + step, lower, upper)
        f_new, J_new = fn.value_and_jacobian(s_new)
        r_new = (f_new[:, components] - target[idx]) * weights
        cost_new = np.einsum("nk,nk->n", r_new, r_new)
        better = cost_new < cost[idx]
        acc = idx[better]
        moved = np.abs(s_new[better] - s[acc]).max(axis=1) if acc.size else np.zeros(0)
        s[acc], f[acc], J[acc], r[acc], cost[acc] = (s_new[better], f_new[better], J_new[better],
                                                      r_new[better], cost_new[better])
        lam[acc] = np.maximum(lam[acc] / 5.0, 1e-9)
        rej = idx[~better]
        lam[rej] *= 10.0
        iters[idx] += 1
        done_acc = np.zeros(n, dtype=bool)
        done_acc[acc] = (moved < 1e-13) | (cost[acc] < tol * tol)
        stalled = np.zeros(n, dtype=bool)
        stalled[rej] = lam[rej] > 1e8
        active &= ~(done_acc | stalled)
    k = max(len(components), 1)
    return MatchResult(s=s, value=f, residual=np.sqrt(cost / k), iterations=iters)


def best_match(fn: KinematicFunction, target: np.ndarray, components: np.ndarray,
               weights: np.ndarray, seeds: np.ndarray, lower: np.ndarray, upper: np.ndarray,
               accept: float, max_iter: int = 60) -> MatchResult:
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
