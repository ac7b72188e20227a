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
from functools import cached_property
from typing import ClassVar

import numpy as np
from scipy.stats import norm

from .errors import FitError
from .fileio import Fields, NpzArrays
from .grid import row_outer
from .trig_axis import axis_features
from .trig_axis import fekete_nodes as fekete_nodes  # basis.fekete_nodes, as before

#: refuse fits whose design matrix is this badly conditioned (numerically rank deficient)
MAX_CONDITION = 1e10
#: batches up to this size are evaluated by the stacked design (fewer numpy calls: the
#: single-pose IK's cost is numpy's per-call overhead, not arithmetic); larger ones by the
#: axis-by-axis contraction, which allocates far less
SMALL_BATCH = 16
#: larger batches are evaluated this many points at a time: the temporaries then stay
#: in the allocator's reuse (about a third faster at 10,000 points than in one piece)
CHUNK = 2048


#: the chance that noise alone passes one of a fit's coefficients off as a harmonic
MASK_RISK = 1e-3


@dataclass(frozen=True, eq=False)
class TrigModel:
    """A fitted tensor-product trigonometric model f: R^d -> R^m.

    ``degree`` (d,) per-axis degrees; ``center`` (d,) rad; ``coef`` (p, m);
    ``lower``/``upper`` (d,) the range the knots covered (the search stays in it);
    ``condition``: 2-norm condition number of the design matrix; ``rms_fit``
    (m,): RMS of the fit residual at the knots (0 for an interpolating fit);
    ``cov_factor`` (p, p): (Phi^T Phi)^-1, for propagating measurement noise.

    Implements :class:`safelearn.representation.Representation`.
    """

    kind: ClassVar[str] = "trig"
    error_label: ClassVar[str] = "fit"  # names its term in a certificate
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

    def value(self, s: np.ndarray, outputs: np.ndarray | None = None) -> np.ndarray:
        """(n, d) -> (n, m) (or only the ``outputs`` columns)."""
        s = np.asarray(s, dtype=float).reshape(-1, self.dim_in)
        if s.shape[0] <= SMALL_BATCH and self._uniform_3d:
            return self._small_value(s, outputs)
        coef = self.coef if outputs is None else self.coef[:, outputs]
        out = np.empty((s.shape[0], coef.shape[1]))
        for i in range(0, s.shape[0], CHUNK):
            phi, _ = self.design(s[i:i + CHUNK], self.degree, self.center)
            out[i:i + CHUNK] = phi @ coef
        return out

    def value_and_jacobian(self, s: np.ndarray, outputs: np.ndarray | None = None,
                           ) -> tuple[np.ndarray, np.ndarray]:
        """(n, d) -> (n, m), (n, m, d), optionally only for the ``outputs`` columns.

        The tensor product is contracted one axis at a time (value and the d
        derivatives share the partial sums) instead of forming the (n, p)
        design matrix and its d derivatives: about twice as fast.
        """
        s = np.asarray(s, dtype=float).reshape(-1, self.dim_in)
        if s.shape[0] <= SMALL_BATCH and self._uniform_3d:
            return self._small_value_and_jacobian(s, outputs)
        coef = self.coef if outputs is None else self.coef[:, outputs]
        if s.shape[0] > CHUNK:
            v, J = np.empty((len(s), coef.shape[1])), np.empty((len(s), coef.shape[1], len(s[0])))
            for i in range(0, len(s), CHUNK):
                v[i:i + CHUNK], J[i:i + CHUNK] = self._contracted(s[i:i + CHUNK], coef)
            return v, J
        return self._contracted(s, coef)

    def _contracted(self, s: np.ndarray, coef: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """value_and_jacobian of the coefficients ``coef`` (p, m) at s (n, d)."""
        d, m, n = self.dim_in, coef.shape[1], s.shape[0]
        sizes = [2 * k + 1 for k in self.degree]
        F, dF = zip(*(axis_features(s[:, j] - self.center[j], self.degree[j]) for j in range(d)),
                    strict=True)
        # coefficients as (m, p_1, ..., p_d): each contraction is then a (batched) product
        # with the last axis, the fastest layout for numpy's matmul
        Ct = coef.T.reshape(m, -1, sizes[-1])  # (m, p_1..p_{d-1}, p_d)
        V = (F[-1] @ Ct.reshape(-1, sizes[-1]).T)  # (n, m * p_1..p_{d-1})
        D = {d - 1: dF[-1] @ Ct.reshape(-1, sizes[-1]).T}

        def contract(A: np.ndarray, f: np.ndarray) -> np.ndarray:
            return np.matmul(A.reshape(n, -1, f.shape[1]), f[:, :, None])[..., 0]

        for j in range(d - 2, -1, -1):
            for k in D:
                D[k] = contract(D[k], F[j])
            D[j] = contract(V, dF[j])
            V = contract(V, F[j])
        return V, np.stack([D[j] for j in range(d)], axis=-1)

    @cached_property
    def _weights(self) -> dict[bytes, np.ndarray]:
        """The fit's weights of the knot values, by knot set (see :meth:`lebesgue`)."""
        return {}

    @cached_property
    def _uniform_3d(self) -> bool:
        return self.dim_in == 3 and len(set(self.degree)) == 1

    @cached_property
    def _phases(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Feature j of axis features and derivatives as A cos(K u - P): frequencies K (2, p),
        phases P (2, p), amplitudes A (2, p) (row 0 the features, row 1 their derivatives:
        cos(k u - pi/2) = sin(k u), d/du cos(k u - P) = k cos(k u - P + pi/2)); and the
        coefficients as (p, p^2 m) for the first contraction."""
        D = self.degree[0]
        K = np.repeat(np.arange(D + 1.0), 2)[1:]                   # 0, 1, 1, 2, 2, ...
        P = np.concatenate([[0.0], np.tile([0.0, np.pi / 2], D)])  # 0, 0, pi/2, 0, pi/2, ...
        p = 2 * D + 1
        return (np.stack([K, K]), np.stack([P, P - np.pi / 2]), np.stack([np.ones(p), K]),
                self.coef.reshape(p, -1))

    @cached_property
    def _output_coef(self) -> dict[bytes, np.ndarray]:
        """The coefficients of the output subsets asked for, as (p, p^2 m), by subset."""
        return {}

    def _coef_for(self, outputs: np.ndarray | None) -> np.ndarray:
        """The coefficients of ``outputs`` (all when None) as (p, p^2 m), kept by subset."""
        if outputs is None:
            return self._phases[3]
        outputs = np.asarray(outputs, dtype=np.int64)
        key = outputs.tobytes()
        C = self._output_coef.get(key)
        if C is None:
            C = self._output_coef[key] = self.coef[:, outputs].reshape(self.coef.shape[0] // (
                2 * self.degree[0] + 1) ** 2, -1)
        return C

    def point_jet(self, s: np.ndarray, outputs: np.ndarray | None = None) -> np.ndarray | None:
        """Value and first derivatives at one point s (3,) of a 3-D model of one degree, as
        rows (8, m) of the ``outputs`` (all when None): row 0 the value, rows 4, 2 and 1
        the derivatives along s_0, s_1 and s_2 (the others are mixed derivatives, unused);
        None for other models (the one-pose IK then uses value_and_jacobian)."""
        return self._small_jet(s[None], outputs)[0] if self._uniform_3d else None

    def _small_value(self, s: np.ndarray, outputs: np.ndarray | None) -> np.ndarray:
        """value for a few points (n, 3) of a 3-D model of one degree, contracted one axis
        at a time (see _small_jet). -> (n, m)"""
        n = s.shape[0]
        K, P, _, _ = self._phases
        C = self._coef_for(outputs)
        p = K.shape[1]
        F = np.cos((s - self.center)[:, :, None] * K[0] - P[0])[:, :, None]   # (n, 3, 1, p)
        Y = (F[:, 0] @ C).reshape(n, p, -1)                                 # (n, j, k m)
        Z = (F[:, 1] @ Y).reshape(n, p, -1)                                 # (n, k, m)
        return (F[:, 2] @ Z)[:, 0]

    def _small_jet(self, s: np.ndarray, outputs: np.ndarray | None) -> np.ndarray:
        """Values and derivatives at a few points (n, 3) of a 3-D model of one degree: the
        features and derivatives of all axes by one cosine, then one product per axis
        (values and derivatives together), so that one point costs a dozen numpy calls.
        -> (n, 8, m), row a b c (binary) derived along the axes whose bit is set."""
        n = s.shape[0]
        K, P, A, _ = self._phases
        C = self._coef_for(outputs)
        p = K.shape[1]
        m = C.shape[1] // (p * p)
        Fd = A * np.cos((s - self.center)[:, :, None, None] * K - P)     # (n, 3, 2, p)
        Y = (Fd[:, 0] @ C).reshape(n, 2, p, p * m)                       # (n, a, j, k m)
        Z = (Fd[:, 1, None] @ Y).reshape(n, 4, p, m)                     # (n, a b, k, m)
        return (Fd[:, 2, None] @ Z).reshape(n, 8, m)                     # (n, a b c, m)

    def _small_value_and_jacobian(self, s: np.ndarray, outputs: np.ndarray | None,
                                  ) -> tuple[np.ndarray, np.ndarray]:
        """value_and_jacobian for a few points (n, 3) of a 3-D model of one degree."""
        W = self._small_jet(s, outputs)
        return W[:, 0], np.swapaxes(W[:, [4, 2, 1]], 1, 2)

    def prediction_std(self, s: np.ndarray, sigma: np.ndarray) -> np.ndarray:
        """Std of the fitted value due to i.i.d. noise of std ``sigma`` (m,) on the knot values.

        (n, d) -> (n, m): sigma * sqrt(phi^T (Phi^T Phi)^-1 phi).
        """
        return np.sqrt(self.query_leverage(s))[:, None] * np.asarray(sigma)[None, :]

    def query_leverage(self, s: np.ndarray) -> np.ndarray:
        """h(s) = phi(s)^T (Phi^T Phi)^-1 phi(s) at queries s (n, d) (the hat matrix's
        diagonal extended off the knots). -> (n,)"""
        s = np.asarray(s, dtype=float).reshape(-1, self.dim_in)
        out = np.empty(len(s))
        for i in range(0, len(s), CHUNK):
            phi, _ = self.design(s[i:i + CHUNK], self.degree, self.center)
            out[i:i + CHUNK] = np.einsum("np,pq,nq->n", phi, self.cov_factor, phi)
        return out

    def lebesgue(self, s: np.ndarray, knots: np.ndarray | None = None) -> np.ndarray:
        """Lambda(s): the sum of the absolute weights the fit gives the knot values at
        queries s (n, d) (its Lebesgue function: the most an error of 1 at every knot moves
        the fitted value). Exact from the ``knots`` (N, d) the fit was made from; without
        them (or when they are not the fit's: another count), the Cauchy-Schwarz bound
        sqrt(N h(s)) (h the leverage). -> (n,)"""
        s = np.asarray(s, dtype=float).reshape(-1, self.dim_in)
        if knots is None or len(knots) != self.n_knots:
            return np.sqrt(self.n_knots * self.query_leverage(s))
        knots = np.ascontiguousarray(knots, float)
        W = self._weights.get(knots.tobytes())
        if W is None:  # (p, N): fitted value at s = phi(s) W y (by SVD: the normal
            # equations' inverse would lose condition^2 x eps); kept per knot set
            phik, _ = self.design(knots, self.degree, self.center)
            W = self._weights[knots.tobytes()] = np.linalg.pinv(phik)
        out = np.empty(len(s))
        for i in range(0, len(s), CHUNK):
            phi, _ = self.design(s[i:i + CHUNK], self.degree, self.center)
            out[i:i + CHUNK] = np.abs(phi @ W).sum(axis=1)
        return out

    def truncation(self, outputs: np.ndarray) -> np.ndarray:
        """Estimate of the largest value, over all angles, of the part of each output that
        the basis cannot represent (harmonics above the degree of an axis). -> (k,)

        Along an axis of degree D >= 2 the harmonics of the function are taken to decay
        geometrically: the ratio rho of the sizes (l1 norms of the coefficients, summed
        over ``outputs``) of harmonics D and D - 1 along that axis, and the tail of
        harmonics D + 1, D + 2, ... of an output is then at most its harmonic D times
        rho / (1 - rho); the axes' tails add up. For the drifts this project models it
        holds with room: a rigid chain has no harmonic above 1 (the tail is 0), and a
        transmission error of amplitude a (rad) makes harmonic k about (a / 2)^(k - 1),
        so the ratio of harmonics 2 and 1 (a / 2) overstates that of 3 and 2. ``inf``
        when the harmonics do not decay (rho >= 1/2: the basis is too small to tell);
        0 along axes of degree 1 (see :meth:`error_estimate`). Each coefficient counts
        less k sigma of its noise, k the two-sided normal quantile at MASK_RISK over all
        the coefficients counted (a fit of 125 coefficients has hundreds: at a fixed 3
        sigma about one of them would pass on noise alone, and on a box smaller than the
        period a coefficient's noise is large).
        """
        outputs = np.asarray(outputs)
        sizes = [2 * k + 1 for k in self.degree]
        # each coefficient less k sigma of its noise (the fit's residual through its
        # covariance): what noise puts into the coefficients (large, cancelling harmonics
        # on a box smaller than the period) is not the function's; 0 for an interpolation
        k = float(norm.isf(MASK_RISK / 2 / (self.coef.shape[0] * len(outputs))))
        noise = k * self.noise_sigma(outputs) * np.sqrt(np.clip(np.diag(self.cov_factor), 0,
                                                                None))
        C = np.clip(np.abs(self.coef[:, outputs]) - noise[:, None], 0, None)
        C = C.reshape(*sizes, len(outputs))
        tail = np.zeros(len(outputs))
        for j, D in enumerate(self.degree):
            if D < 2:
                continue
            Cj = np.moveaxis(C, j, 0)
            top = Cj[2 * D - 1:2 * D + 1].reshape(2, -1, len(outputs)).sum(axis=(0, 1))
            below = Cj[2 * D - 3:2 * D - 1].reshape(2, -1, len(outputs)).sum(axis=(0, 1))
            if top.sum() == 0.0:
                continue
            rho = top.sum() / below.sum() if below.sum() > 0 else np.inf
            if rho >= 0.5:
                return np.full(len(outputs), np.inf)
            tail += top * rho / (1.0 - rho)
        return tail

    # ------------------------------------------------- the representation protocol
    def noise_sigma(self, outputs: np.ndarray) -> float:
        """Measurement-noise std estimated from the fit residual on ``outputs`` (unbiased:
        RMS x sqrt(N / (N - p))); 0 for an interpolating fit (N <= p)."""
        extra = self.n_knots - self.coef.shape[0]
        if extra <= 0:
            return 0.0
        return float(np.sqrt(np.mean(self.rms_fit[outputs] ** 2) * self.n_knots / extra))

    def error_estimate(self, s: np.ndarray, outputs: np.ndarray, rotation: bool = False,
                       widen: bool = False, knots: np.ndarray | None = None) -> np.ndarray:
        """Own error bound at ``s`` (n, d) on ``outputs`` (norm over the outputs), the sum of

        - noise: 3 sigma of the measurement noise propagated through the fit (sigma from
          the fit residual; 0 for an interpolating fit, whose residual is 0);
        - truncation: what the fit makes of the part of the function beyond its degrees,
          of size at most T (:meth:`truncation`, from the coefficients less their noise)
          everywhere: T where it is not fitted, plus what it puts into the fit at ``s``,
          at most Lambda(s) T with Lambda(s) the Lebesgue function of the fit
          (:meth:`lebesgue`: exact from the fit's ``knots`` (N, d), else its bound
          sqrt(N h(s)) with h the leverage). The residual of an over-determined fit
          shows its truncation only on average (a systematic error is not noise), hence
          the term for every fit. A fit with an axis of degree 1 has no decay to go by:
          an interpolating one (no more distinct knots than coefficients) gets an
          infinite term, an over-determined one the residual's alone.

        With ``rotation`` (the outputs are a rotation's nine elements) the error moves the
        fitted rotation by a small rotation, whose angle is the element norm / sqrt(2).
        ``widen`` is ignored: a fit has no filled knots. -> (n,). A rigid arm's functions
        are represented exactly and without noise the estimate is 0: the evidence
        (validation) then carries the bound."""
        outputs = np.asarray(outputs)
        sigma = self.noise_sigma(outputs)
        s = np.asarray(s, dtype=float).reshape(-1, self.dim_in)
        trunc = self.truncation_error(s, outputs, rotation, knots)
        if sigma == 0.0:
            return trunc
        noise = 3 * sigma * np.sqrt(self.query_leverage(s) * len(outputs))
        return noise / (np.sqrt(2) if rotation else 1.0) + trunc

    def truncation_error(self, s: np.ndarray, outputs: np.ndarray, rotation: bool = False,
                         knots: np.ndarray | None = None) -> np.ndarray:
        """The truncation term of :meth:`error_estimate` alone at ``s`` (n, d): (1 +
        Lambda(s)) T, T the norm over ``outputs`` of :meth:`truncation` (an axis of degree
        1: 0 when there are more distinct knots than coefficients, else inf). -> (n,)"""
        outputs = np.asarray(outputs)
        s = np.asarray(s, dtype=float).reshape(-1, self.dim_in)
        if min(self.degree) >= 2:
            tail = float(np.linalg.norm(self.truncation(outputs)))
        else:  # a degree-1 axis shows no decay to go by: only a residual can show it, when
            # there are more distinct knots than coefficients (a knot read twice adds a
            # reading, not a place where the basis could be seen to miss)
            distinct = self.n_knots if knots is None else len(np.unique(
                np.round(np.asarray(knots, float), 12), axis=0))
            tail = np.inf if distinct <= self.coef.shape[0] else 0.0
        if tail == 0.0:
            return np.zeros(len(s))
        return (1.0 + self.lebesgue(s, knots)) * tail / (np.sqrt(2) if rotation else 1.0)

    def leave_one_out(self, at: np.ndarray, y: np.ndarray, outputs: np.ndarray,
                      ) -> tuple[np.ndarray, np.ndarray]:
        """For the knots ``at`` (N, d) the fit was made from, with their values ``y`` (N, m):
        the norm over ``outputs`` of each knot's leave-one-out residual, e_i / (1 - h_i)
        (what the fit of the other knots predicts there, minus the reading), and the
        leverages h_i. -> (N,), (N,)."""
        phi, _ = self.design(at, self.degree, self.center)
        h = np.einsum("np,pq,nq->n", phi, self.cov_factor, phi)
        e = phi @ self.coef[:, outputs] - np.asarray(y)[:, outputs]
        return np.linalg.norm(e, axis=1) / np.maximum(1.0 - h, 1e-12), h

    def leverage(self, at: np.ndarray) -> np.ndarray:
        """The hat matrix's diagonal at the knots ``at`` (N, d) the fit was made from. (N,)"""
        phi, _ = self.design(np.asarray(at, dtype=float).reshape(-1, self.dim_in),
                             self.degree, self.center)
        return np.einsum("np,pq,nq->n", phi, self.cov_factor, phi)

    @classmethod
    def design_leverage(cls, at: np.ndarray, degree: tuple[int, ...]) -> np.ndarray:
        """Leverages (the hat matrix's diagonal) of a fit of ``degree`` on the knots ``at``
        (N, d), known before any reading (the basis spans the same space whatever its
        centre). (N,)"""
        phi, _ = cls.design(at, degree, np.zeros(at.shape[1]))
        u, sv, _ = np.linalg.svd(phi, full_matrices=False)
        return np.sum(u[:, sv > sv[0] * 1e-12] ** 2, axis=1)

    def influence(self, s: np.ndarray, at: np.ndarray) -> np.ndarray:
        """How much the fitted value at ``s`` (n, d) moves per unit change of the reading at
        each knot ``at`` (N, d) the fit was made from: the hat matrix's rows,
        phi(s)^T (Phi^T Phi)^-1 phi(at_i). -> (n, N)."""
        ps, _ = self.design(np.asarray(s, dtype=float).reshape(-1, self.dim_in), self.degree,
                            self.center)
        pk, _ = self.design(np.asarray(at, dtype=float).reshape(-1, self.dim_in), self.degree,
                            self.center)
        return ps @ self.cov_factor @ pk.T

    def touches(self, s: np.ndarray, knots: np.ndarray) -> np.ndarray:
        """A least-squares fit has no local support, and knots left out of it contribute
        nothing: no query depends on a knot that was not observed. -> (n,) False."""
        return np.zeros(len(np.asarray(s).reshape(-1, self.dim_in)), dtype=bool)

    def seed_points(self) -> None:
        """No knots to start a search from (a table of model values is used)."""
        return None

    def diagnostics(self) -> dict:
        """Figures a summary shows: degree, knots fitted, condition number."""
        return {"degree": list(self.degree), "n_knots": self.n_knots,
                "condition": self.condition}

    def to_arrays(self) -> tuple[dict, dict[str, np.ndarray]]:
        """(JSON metadata, named arrays) of the model file."""
        meta = {"kind": self.kind, "degree": list(self.degree), "condition": self.condition,
                "n_knots": self.n_knots}
        arrays = {"center": self.center, "coef": self.coef, "lower": self.lower,
                  "upper": self.upper, "rms_fit": self.rms_fit, "cov_factor": self.cov_factor}
        return meta, arrays

    @classmethod
    def from_arrays(cls, meta: Fields, arrays: NpzArrays, prefix: str,
                    dim_in: int) -> TrigModel:
        """Inverse of :meth:`to_arrays` (arrays named ``{prefix}_{name}``), validated."""
        degree = tuple(int(x) for x in meta.vector("degree", dim_in, low=0, high=20))
        p = cls.n_coefficients(degree)
        coef = arrays.get(f"{prefix}_coef", (p, None))
        m = coef.shape[1]
        return cls(degree=degree, center=arrays.get(f"{prefix}_center", (dim_in,)), coef=coef,
                   lower=arrays.get(f"{prefix}_lower", (dim_in,)),
                   upper=arrays.get(f"{prefix}_upper", (dim_in,)),
                   condition=meta.number("condition", low=1.0), rms_fit=arrays.get(
                       f"{prefix}_rms_fit", (m,)),
                   n_knots=int(meta.number("n_knots", low=1)),
                   cov_factor=arrays.get(f"{prefix}_cov_factor", (p, p)))
