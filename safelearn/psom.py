"""Local parametrized self-organizing map (Walter & Ritter), as used by the paper.

A d-dimensional grid of knots (per-axis node positions), each holding an
m-component reference vector. The manifold w(s) is the tensor product of 1-D
Lagrange polynomials on a sub-grid of k knots per axis chosen around s (the
"local" PSOM); the sub-grid is re-chosen wherever w is evaluated, so it follows
a best-match search as it moves. Inversion (best match) is
:func:`safelearn.search.best_match` started from the best-matching knots.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from typing import ClassVar, Literal, overload

import numpy as np

from .errors import FitError, InputError
from .fileio import Fields, NpzArrays
from .grid import full_grid, nearest_knots, row_outer
from .search import MatchResult, best_match


def lagrange_basis(nodes: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Lagrange basis on window nodes. nodes (n, k), s (n,) -> values (n, k), derivatives (n, k)."""
    n, k = nodes.shape
    diff = s[:, None] - nodes  # (n, k)
    L = np.ones((n, k))
    dL = np.zeros((n, k))
    for i in range(k):
        for j in range(k):
            if j == i:
                continue
            den = nodes[:, i] - nodes[:, j]
            # derivative by the product rule, accumulated before L is updated
            dL[:, i] = dL[:, i] * diff[:, j] / den + L[:, i] / den
            L[:, i] = L[:, i] * diff[:, j] / den
    return L, dL


@dataclass(frozen=True, eq=False)
class LocalPSOM:
    """A Local PSOM on a complete grid.

    ``nodes``: d arrays of increasing node positions (n_j,); ``values``:
    (n_1, ..., n_d, m) reference vectors; ``k``: sub-grid size per axis
    (capped at n_j). Outputs are ``m`` components; inputs are grid parameters
    (joint angles, rad, in safelearn).

    Implements :class:`safelearn.representation.Representation`.
    """

    kind: ClassVar[str] = "psom"
    error_label: ClassVar[str] = "interp"  # names its term in a certificate
    nodes: tuple[np.ndarray, ...]
    values: np.ndarray
    k: int = 4

    def __post_init__(self) -> None:
        shape = tuple(len(x) for x in self.nodes)
        if self.values.shape[:-1] != shape:
            raise FitError(f"PSOM values have shape {self.values.shape}, expected {shape} + (m,)")
        if self.k < 2:
            raise FitError(f"PSOM sub-grid size k must be >= 2, got {self.k}")
        for x in self.nodes:
            if np.any(np.diff(x) <= 0):
                raise FitError("PSOM node positions must be strictly increasing")
        if not np.all(np.isfinite(self.values)):
            raise FitError("PSOM reference vectors must be finite")

    @property
    def dim_in(self) -> int:
        return len(self.nodes)

    @property
    def dim_out(self) -> int:
        return self.values.shape[-1]

    @property
    def shape(self) -> tuple[int, ...]:
        return self.values.shape[:-1]

    @property
    def lower(self) -> np.ndarray:
        return np.array([x[0] for x in self.nodes])

    @property
    def upper(self) -> np.ndarray:
        return np.array([x[-1] for x in self.nodes])

    def knots(self) -> np.ndarray:
        """All knot positions in C order. -> (N, d)."""
        return full_grid(self.nodes)

    def window_starts(self, s: np.ndarray) -> list[np.ndarray]:
        """First node index, per axis, of the sub-grid used at each query. (n, d) -> d x (n,)."""
        return self._window_starts(np.asarray(s, dtype=float).reshape(-1, self.dim_in))

    def _window_starts(self, s: np.ndarray) -> list[np.ndarray]:
        starts = []
        for j, x in enumerate(self.nodes):
            k = min(self.k, len(x))
            if k % 2 == 0:  # even k: the interval holding s in the middle
                start = np.searchsorted(x, s[:, j], side="right") - k // 2
            else:  # odd k: the nearest node in the middle
                near = np.abs(s[:, j, None] - x[None, :]).argmin(axis=1)
                start = near - k // 2
            starts.append(np.clip(start, 0, len(x) - k))
        return starts

    @overload
    def value_and_jacobian(self, s: np.ndarray, outputs: np.ndarray | None = None,
                           jacobian: Literal[True] = True) -> tuple[np.ndarray, np.ndarray]: ...

    @overload
    def value_and_jacobian(self, s: np.ndarray, outputs: np.ndarray | None,
                           jacobian: Literal[False]) -> tuple[np.ndarray, None]: ...

    @overload
    def value_and_jacobian(self, s: np.ndarray, outputs: np.ndarray | None = None, *,
                           jacobian: Literal[False]) -> tuple[np.ndarray, None]: ...

    def value_and_jacobian(self, s: np.ndarray, outputs: np.ndarray | None = None,
                           jacobian: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
        """w(s) and dw/ds. s (n, d) -> (n, m), (n, m, d); only ``outputs`` when given.

        Queries are processed in chunks so that the gathered sub-grids stay
        below ~16 MB (a 6-D sub-grid of k = 4 has 4096 knots).
        """
        s = np.asarray(s, dtype=float).reshape(-1, self.dim_in)
        flat = self.values.reshape(-1, self.dim_out)
        if outputs is not None:
            flat = flat[:, outputs]
        m_out = flat.shape[1]
        window = int(np.prod([min(self.k, len(x)) for x in self.nodes]))
        chunk = max(1, 2_000_000 // (window * m_out))
        if s.shape[0] > chunk:
            parts = [self._evaluate(s[i:i + chunk], flat, jacobian)
                     for i in range(0, s.shape[0], chunk)]
            return (np.concatenate([p[0] for p in parts]),
                    np.concatenate([p[1] for p in parts]) if jacobian else None)
        return self._evaluate(s, flat, jacobian)

    def _evaluate(self, s: np.ndarray, flat: np.ndarray,
                  jacobian: bool) -> tuple[np.ndarray, np.ndarray | None]:
        n, d = s.shape
        strides = np.cumprod((self.shape[1:] + (1,))[::-1])[::-1]
        ks = [min(self.k, len(x)) for x in self.nodes]
        starts = self._window_starts(s)
        base = np.sum([st * strides[j] for j, st in enumerate(starts)], axis=0)  # (n,)
        offsets = np.array([sum(o[j] * strides[j] for j in range(d))
                            for o in itertools.product(*[range(k) for k in ks])])
        W = flat[base[:, None] + offsets[None, :]]  # (n, K, m)
        Ls, dLs = [], []
        for j, x in enumerate(self.nodes):
            win = x[starts[j][:, None] + np.arange(ks[j])[None, :]]
            L, dL = lagrange_basis(win, s[:, j])
            Ls.append(L)
            dLs.append(dL)
        weights = row_outer(Ls)  # (n, K)
        value = np.einsum("nK,nKm->nm", weights, W)
        if not jacobian:
            return value, None
        J = np.empty((n, flat.shape[1], d))
        for j in range(d):
            factors = [dLs[i] if i == j else Ls[i] for i in range(d)]
            J[:, :, j] = np.einsum("nK,nKm->nm", row_outer(factors), W)
        return value, J

    def value(self, s: np.ndarray, outputs: np.ndarray | None = None) -> np.ndarray:
        """w(s). (n, d) -> (n, m)."""
        return self.value_and_jacobian(s, outputs, jacobian=False)[0]

    def best_match(self, target: np.ndarray, components: np.ndarray, weights: np.ndarray,
                   accept: float, restarts: int = 3, max_iter: int = 25) -> MatchResult:
        """Inverse search: targets (n, k) on ``components`` from the ``restarts`` best knots."""
        target = np.asarray(target, dtype=float).reshape(-1, len(components))
        seeds = nearest_knots(self.values.reshape(-1, self.dim_out)[:, components] * weights,
                              target * weights, self.knots(), restarts)
        return best_match(self, target, np.asarray(components), np.asarray(weights, float), seeds,
                          self.lower, self.upper, accept, max_iter)

    # ------------------------------------------------- the representation protocol
    def interpolation_error(self, outputs: np.ndarray, n: int = 500,
                            weights: np.ndarray | None = None) -> float:
        """Estimated interpolation error on output components ``outputs``.

        The 95th percentile, over fixed pseudo-random points of its box, of the norm
        of the difference to the same grid interpolated with k - 1 knots per axis: a
        conservative (larger) proxy of its own error, computed without movements
        (0 when k <= 2: no coarser sub-grid to compare with).
        """
        k_eff = min(self.k, min(self.shape))
        if k_eff <= 2:
            return 0.0
        coarse = LocalPSOM(self.nodes, self.values, k=k_eff - 1)
        s = np.random.default_rng(0).uniform(self.lower, self.upper, (n, self.dim_in))
        diff = (self.value(s) - coarse.value(s))[:, outputs]
        if weights is not None:
            diff = diff * weights
        return float(np.percentile(np.linalg.norm(diff, axis=1), 95))

    def error_estimate(self, s: np.ndarray, outputs: np.ndarray, rotation: bool = False,
                       widen: bool = False, knots: np.ndarray | None = None) -> np.ndarray:
        """Own error bound at ``s`` (n, d) on ``outputs``: the interpolation error estimate,
        doubled with ``widen`` (the query depends on knots that were filled, not
        observed). An interpolation difference need not be a rotation, so with
        ``rotation`` the element norm is kept as the angle bound (conservative). -> (n,)."""
        s = np.asarray(s, dtype=float).reshape(-1, self.dim_in)
        return np.full(len(s), self.interpolation_error(outputs) * (2.0 if widen else 1.0))

    def noise_sigma(self, outputs: np.ndarray) -> float:
        """An interpolating grid shows no fit residual to estimate noise from: 0."""
        return 0.0

    def touches(self, s: np.ndarray, knots: np.ndarray) -> np.ndarray:
        """Whether the value at each query ``s`` (n, d) depends on one of the grid ``knots``
        (flat C-order indices): the knot lies in the query's sub-grid. -> (n,) bool."""
        s = np.asarray(s, dtype=float).reshape(-1, self.dim_in)
        knots = np.asarray(knots, dtype=int).reshape(-1)
        if knots.size == 0:
            return np.zeros(len(s), dtype=bool)
        idx = np.array(np.unravel_index(knots, self.shape)).T  # (f, d)
        starts = np.array(self._window_starts(s)).T  # (n, d)
        k = np.array([min(self.k, n) for n in self.shape])
        inside = (idx[None] >= starts[:, None]) & (idx[None] < starts[:, None] + k)
        return np.any(np.all(inside, axis=2), axis=1)

    def diagnostics(self) -> dict:
        """Figures a summary shows: sub-grid size, grid shape, filled knots."""
        return {"k": self.k, "shape": list(self.shape)}

    def to_arrays(self) -> tuple[dict, dict[str, np.ndarray]]:
        """(JSON metadata, named arrays) of the model file (filled knots are stored by the
        model that owns the grid)."""
        arrays = {"values": self.values}
        arrays.update({f"nodes{j}": x for j, x in enumerate(self.nodes)})
        return {"kind": self.kind, "k": self.k, "shape": list(self.shape)}, arrays

    @classmethod
    def from_arrays(cls, meta: Fields, arrays: NpzArrays, prefix: str,
                    dim_in: int) -> LocalPSOM:
        """Inverse of :meth:`to_arrays` (arrays named ``{prefix}_{name}``), validated."""
        shape = tuple(int(x) for x in meta.vector("shape", dim_in, low=2, high=1000))
        nodes = tuple(arrays.get(f"{prefix}_nodes{j}", (shape[j],)) for j in range(dim_in))
        values = arrays.get(f"{prefix}_values", shape + (None,))
        try:
            return cls(nodes, values, k=int(meta.number("k", low=2, high=20)))
        except FitError as exc:  # the constructor's own checks
            raise InputError(arrays.path, f"{prefix}_values", str(exc)) from None

    def seed_points(self) -> tuple[np.ndarray, np.ndarray]:
        """The knots (N, d) and their reference vectors (N, m): the paper's best match starts
        from the best-matching knots."""
        return self.knots(), self.values.reshape(-1, self.dim_out)
