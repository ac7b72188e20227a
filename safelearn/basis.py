"""Trigonometric tensor-product basis fitted by linear least squares (our step beyond the paper).

For a chain of rigid revolute joints every kinematic function is a trigonometric
polynomial of degree 1 in each joint angle (the observation behind Kinematic
Bézier Maps). A model is a tensor product over the d inputs of

    {1, cos(q - c), sin(q - c), ..., cos(D(q - c)), sin(D(q - c))}

(c: centre of the learned range; it only improves conditioning) with
coefficients fitted to scattered knots: exact from 3 knots per axis at degree 1,
a higher degree D captures transmission error, extra knots average noise, and
no complete grid is needed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import FitError
from .grid import row_outer
from .search import MatchResult, best_match

#: refuse fits whose design matrix is this badly conditioned (numerically rank deficient)
MAX_CONDITION = 1e10


def axis_features(u: np.ndarray, degree: int) -> tuple[np.ndarray, np.ndarray]:
    """1-D features and their derivatives. u (n,) rad -> (n, 2D+1), (n, 2D+1)."""
    cols, dcols = [np.ones_like(u)], [np.zeros_like(u)]
    for k in range(1, degree + 1):
        c, s = np.cos(k * u), np.sin(k * u)
        cols += [c, s]
        dcols += [-k * s, k * c]
    return np.stack(cols, axis=1), np.stack(dcols, axis=1)


@dataclass(frozen=True, eq=False)
class TrigModel:
    """A fitted tensor-product trigonometric model f: R^d -> R^m.

    ``degree`` (d,) per-axis degrees; ``center`` (d,) rad; ``coef`` (p, m);
    ``lower``/``upper`` (d,) the range the knots covered (the search stays in it);
    ``condition``: 2-norm condition number of the design matrix; ``rms_fit``
    (m,): RMS of the fit residual at the knots (0 for an interpolating fit);
    ``cov_factor`` (p, p): (Phi^T Phi)^-1, for propagating measurement noise.
    """

    degree: tuple[int, ...]
    center: np.ndarray
    coef: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    condition: float
    rms_fit: np.ndarray
    n_knots: int
    cov_factor: np.ndarray

    @property
    def dim_in(self) -> int:
        return len(self.degree)

    @property
    def dim_out(self) -> int:
        return self.coef.shape[1]

    @staticmethod
    def n_coefficients(degree: tuple[int, ...]) -> int:
        return int(np.prod([2 * d + 1 for d in degree]))

    @classmethod
    def design(cls, s: np.ndarray, degree: tuple[int, ...], center: np.ndarray,
               jacobian: bool = False) -> tuple[np.ndarray, list[np.ndarray] | None]:
        """Design matrix Phi (n, p) and, optionally, dPhi/ds_j (n, p) for each j."""
        s = np.asarray(s, dtype=float).reshape(-1, len(degree))
        F, dF = zip(*(axis_features(s[:, j] - center[j], degree[j]) for j in range(len(degree))),
                    strict=True)
        phi = row_outer(list(F))
        if not jacobian:
            return phi, None
        dphi = [row_outer([dF[i] if i == j else F[i] for i in range(len(degree))])
                for j in range(len(degree))]
        return phi, dphi

    @classmethod
    def fit(cls, s: np.ndarray, y: np.ndarray, degree: int | tuple[int, ...],
            lower: np.ndarray | None = None, upper: np.ndarray | None = None) -> TrigModel:
        """Least-squares fit to knots s (N, d) rad with values y (N, m).

        Refuses an under-determined or numerically rank-deficient fit (FitError
        with the counts and the condition number).
        """
        s = np.asarray(s, dtype=float)
        y = np.asarray(y, dtype=float).reshape(len(s), -1)
        d = s.shape[1]
        deg = (degree,) * d if isinstance(degree, int) else tuple(degree)
        p = cls.n_coefficients(deg)
        if len(s) < p:
            raise FitError(f"trig fit of degree {deg} needs at least {p} knots, got {len(s)} "
                           "(under-determined)")
        lower = s.min(axis=0) if lower is None else np.asarray(lower, float)
        upper = s.max(axis=0) if upper is None else np.asarray(upper, float)
        center = (lower + upper) / 2
        phi, _ = cls.design(s, deg, center)
        sv = np.linalg.svd(phi, compute_uv=False)
        condition = float(sv[0] / sv[-1]) if sv[-1] > 0 else float("inf")
        if condition > MAX_CONDITION:
            raise FitError(f"trig fit of degree {deg} on {len(s)} knots is rank deficient "
                           f"(condition number {condition:.3g}): add knots or lower the degree")
        coef, *_ = np.linalg.lstsq(phi, y, rcond=None)
        resid = phi @ coef - y
        rms = np.sqrt(np.mean(resid**2, axis=0))
        cov = np.linalg.inv(phi.T @ phi)
        return cls(degree=deg, center=center, coef=coef, lower=lower, upper=upper,
                   condition=condition, rms_fit=rms, n_knots=len(s), cov_factor=cov)

    def value(self, s: np.ndarray) -> np.ndarray:
        """(n, d) -> (n, m)."""
        phi, _ = self.design(s, self.degree, self.center)
        return phi @ self.coef

    def value_and_jacobian(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(n, d) -> (n, m), (n, m, d)."""
        phi, dphi = self.design(s, self.degree, self.center, jacobian=True)
        J = np.stack([dp @ self.coef for dp in dphi], axis=-1)
        return phi @ self.coef, J

    def prediction_std(self, s: np.ndarray, sigma: np.ndarray) -> np.ndarray:
        """Std of the fitted value due to i.i.d. noise of std ``sigma`` (m,) on the knot values.

        (n, d) -> (n, m): sigma * sqrt(phi^T (Phi^T Phi)^-1 phi).
        """
        phi, _ = self.design(s, self.degree, self.center)
        lev = np.sqrt(np.einsum("np,pq,nq->n", phi, self.cov_factor, phi))
        return lev[:, None] * np.asarray(sigma)[None, :]

    def best_match(self, target: np.ndarray, components: np.ndarray, weights: np.ndarray,
                   seeds: np.ndarray, accept: float, max_iter: int = 60) -> MatchResult:
        """Inverse search from seeds (n, r, d) inside the learned range."""
        return best_match(self, target, np.asarray(components), np.asarray(weights, float), seeds,
                          self.lower, self.upper, accept, max_iter)
