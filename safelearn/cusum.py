"""The detector of on-line relearning (online.py): Crosier's multivariate CUSUM on the
whitened innovations (:class:`Cusum`; :func:`cusum_run`, many chains at once) and its
threshold, calibrated by Monte-Carlo for a false-alarm rate per reading under the noise
model (:func:`calibrate`)."""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

#: the CUSUM's reference (sigmas of a whitened innovation): a persistent bias below it is
#: what the tracker is left to follow, one above it accumulates to an alarm
CUSUM_K = 0.25
#: false-alarm rate the threshold is calibrated for, per reading, under the noise model
FALSE_ALARM_RATE = 1e-5


@dataclass(eq=False)
class Cusum:
    """Crosier's multivariate CUSUM on whitened innovations z (6,): S = (S + z)(1 - k / C)
    when C = |S + z| > k, else 0; the statistic is |S|, an alarm when it exceeds ``h``."""

    k: float
    h: float
    S: np.ndarray = field(default_factory=lambda: np.zeros(6))

    @property
    def statistic(self) -> float:
        return float(np.linalg.norm(self.S))

    def step(self, z: np.ndarray) -> float:
        s = self.S + z
        c = float(np.linalg.norm(s))
        self.S = s * (1.0 - self.k / c) if c > self.k else np.zeros_like(s)
        return self.statistic

    def reset(self) -> None:
        self.S = np.zeros_like(self.S)


def cusum_run(z: np.ndarray, k: float) -> np.ndarray:
    """The statistic of :class:`Cusum` over many independent chains at once: z (steps,
    chains, d) -> (steps, chains)."""
    S = np.zeros(z.shape[1:])
    out = np.empty(z.shape[:2])
    for t in range(len(z)):
        s = S + z[t]
        c = np.linalg.norm(s, axis=1)
        S = np.where((c > k)[:, None], s * (1.0 - k / np.maximum(c, 1e-300))[:, None], 0.0)
        out[t] = np.linalg.norm(S, axis=1)
    return out


@lru_cache(maxsize=4)
def calibrate(k: float = CUSUM_K, rate: float = FALSE_ALARM_RATE, d: int = 6,
              chains: int = 400, steps: int = 5000, seed: int = 0) -> float:
    """The threshold h of :class:`Cusum` whose false-alarm rate per reading is ``rate``
    under the noise model (whitened innovations N(0, I_d)), by Monte-Carlo: the largest
    statistic of each of ``chains`` chains of ``steps`` readings (the first 200 dropped,
    the start), and h the quantile that leaves ``rate * steps`` of the chains above it
    (a chain's maximum exceeds h about ``rate * steps`` times as often as one reading).
    Fixed seed: the same h every run."""
    z = np.random.default_rng(seed).standard_normal((steps, chains, d))
    peak = cusum_run(z, k)[200:].max(axis=0)
    return float(np.quantile(peak, 1.0 - min(0.5, rate * (steps - 200))))
