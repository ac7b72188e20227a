"""Knot grids and small tensor helpers shared by the PSOM and the trig basis."""

from __future__ import annotations

import itertools
from typing import TYPE_CHECKING

import numpy as np

from .errors import FitError

if TYPE_CHECKING:
    from scipy.spatial import cKDTree


def grid_nodes(lower: float, upper: float, n: int, spacing: str = "equidistant") -> np.ndarray:
    """n node positions on [lower, upper]: equidistant, or Chebyshev–Lobatto (ends included)."""
    if n < 2:
        raise FitError(f"a grid axis needs at least 2 knots, got {n}")
    if spacing == "equidistant":
        return np.linspace(lower, upper, n)
    if spacing == "chebyshev":
        x = -np.cos(np.pi * np.arange(n) / (n - 1))
        return lower + (upper - lower) * (x + 1) / 2
    raise FitError(f"unknown grid spacing {spacing!r}; expected 'equidistant' or 'chebyshev'")


def full_grid(nodes: tuple[np.ndarray, ...]) -> np.ndarray:
    """All knots of the grid with these per-axis nodes, in C order. -> (prod n_j, d)."""
    return np.array(list(itertools.product(*nodes)), dtype=float).reshape(-1, len(nodes))


def row_outer(factors: list[np.ndarray]) -> np.ndarray:
    """Row-wise tensor product of (n, k_j) factors -> (n, prod k_j), C order."""
    out = factors[0]
    for f in factors[1:]:
        out = (out[:, :, None] * f[:, None, :]).reshape(out.shape[0], -1)
    return out


def nearest_knots(knot_values: np.ndarray | None, targets: np.ndarray, knots: np.ndarray,
                  count: int, tree: cKDTree | None = None) -> np.ndarray:
    """Ranked seeds: the ``count`` knots whose (weighted) values are nearest each target.

    knot_values (N, k), targets (n, k), knots (N, d) -> (n, count, d). ``tree``: a
    scipy cKDTree of knot_values built before (a solver keeps one per table), else one
    is built here.
    """
    from scipy.spatial import cKDTree

    count = min(count, len(knots))
    tree = cKDTree(knot_values) if tree is None else tree
    _, idx = tree.query(targets, k=count)
    return knots[np.asarray(idx).reshape(len(targets), count)]
