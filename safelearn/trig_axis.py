"""The trigonometric basis along one axis: its features {1, cos u, sin u, ..., cos Du,
sin Du} with their derivatives (``axis_features``; the tensor basis of basis.py is their
product over the axes), and the interval's Fekete nodes for it (``fekete_nodes``). Radians.
"""

from __future__ import annotations

import functools

import numpy as np
from scipy import optimize


def axis_features(u: np.ndarray, degree: int) -> tuple[np.ndarray, np.ndarray]:
    """1-D features and their derivatives. u (n,) rad -> (n, 2D+1), (n, 2D+1)."""
    n = u.shape[0]
    F = np.empty((n, 2 * degree + 1))
    dF = np.empty((n, 2 * degree + 1))
    F[:, 0], dF[:, 0] = 1.0, 0.0
    c1, s1 = np.cos(u), np.sin(u)
    c, s = c1, s1
    for k in range(1, degree + 1):
        if k > 1:  # angle addition instead of new cos/sin calls
            c, s = c * c1 - s * s1, s * c1 + c * s1
        F[:, 2 * k - 1], F[:, 2 * k] = c, s
        dF[:, 2 * k - 1], dF[:, 2 * k] = -k * s, k * c
    return F, dF


@functools.lru_cache(maxsize=64)
def _fekete_unit(n: int, degree: int, width: float) -> tuple[float, ...]:
    """fekete_nodes on [0, 1] for an interval ``width`` rad wide (cached)."""
    def design(t: np.ndarray) -> np.ndarray:  # (n, n): the basis at the nodes
        return axis_features(width * (t - 0.5), degree)[0]

    half = (n - 2) // 2  # the interior nodes come in mirrored pairs (and the middle one)

    def nodes(z: np.ndarray) -> np.ndarray:
        inner = np.sort(np.clip(z, 1e-6, 0.5 - 1e-6))
        mid = [0.5] if n % 2 else []
        return np.concatenate([[0.0], inner, mid, 1.0 - inner[::-1], [1.0]])

    def cost(z: np.ndarray) -> float:
        sign, logdet = np.linalg.slogdet(design(nodes(z)))
        return -logdet if sign != 0 else 1e9

    z0 = np.linspace(0.0, 1.0, n)[1:1 + half]
    if half:
        z0 = optimize.minimize(cost, z0, method="Nelder-Mead",
                               options={"xatol": 1e-12, "fatol": 1e-14, "maxiter": 4000}).x
    return tuple(float(x) for x in nodes(np.asarray(z0)))


def fekete_nodes(lower: float, upper: float, n: int, degree: int) -> np.ndarray:
    """The n = 2 degree + 1 nodes on [lower, upper] rad (ends included) that interpolate
    the trig basis of ``degree`` with the largest determinant among those with both ends
    (Fekete points of the interval): on intervals up to 280 deg (every axis of the shipped
    arms) their Lagrange functions do not exceed 1 in magnitude for degree 2, so an
    interpolating fit spreads no reading's noise beyond its own anywhere in the interval
    (equidistant nodes reach 1.4 times its variance near the ends of a 115 deg axis, three
    times at a box's corner); on wider intervals the ends cost that (degree 2 at 320 deg:
    1.2).
    Any other n: equidistant (a least-squares fit on more nodes spreads its readings
    well enough evenly spaced). -> (n,) rad, increasing."""
    if n != 2 * degree + 1 or n < 3:
        return np.linspace(lower, upper, n)
    t = np.array(_fekete_unit(n, degree, round(float(upper - lower), 12)))
    return lower + (upper - lower) * t
