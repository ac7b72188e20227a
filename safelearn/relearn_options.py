"""What a relearning campaign is asked for: :class:`RelearnOptions` (``safelearn relearn``
/ ``plan``), and the learner configuration they give."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import SafelearnError
from .learners import DecomposedConfig

METHODS = ("decomposed",)  # what a campaign can learn (the 6-D direct grid: bench paper)


@dataclass(frozen=True)
class RelearnOptions:
    """What a relearning campaign is asked for (see ``safelearn relearn --help``):
    ``basis`` psom | trig, trig ``degree``, ``knots`` per axis or a movement ``budget``
    (neither: the fewest the basis needs), ``residual`` learning, the ``orientation``
    elements, the simulated arm's position ``noise_mm`` and orientation ``noise_rad``
    (per axis), the ``seed``, and whether the
    campaign starts with the ``probe`` (probe.py)."""

    method: str = "decomposed"
    basis: str = "trig"
    degree: int = 2
    knots: int | None = None
    budget: int | None = None
    residual: bool = False
    orientation: str = "paper5"
    noise_mm: float = 0.0
    seed: int = 0
    probe: bool = True
    noise_rad: float = 0.0

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise SafelearnError(f"a campaign learns with the decomposition (method "
                                 f"{self.method!r} is not one of {list(METHODS)}; the direct "
                                 "6-D grid is the paper's control: `safelearn bench paper`)")
        if not np.isfinite(self.noise_mm) or self.noise_mm < 0:
            raise SafelearnError(f"--noise-mm must be finite and >= 0, got {self.noise_mm}")
        if not np.isfinite(self.noise_rad) or self.noise_rad < 0:
            raise SafelearnError(f"--noise-rad must be finite and >= 0, got {self.noise_rad}")
        if self.knots is not None and self.budget is not None:
            raise SafelearnError("give --knots or --budget, not both")

    @property
    def min_knots(self) -> int:
        """The fewest knots per axis the basis can fit (trig: 2 * degree + 1)."""
        return 2 * self.degree + 1 if self.basis == "trig" else 2

    def knots_per_axis(self) -> int:
        """Knots per axis: given, or the most the budget allows at 2 n^3 + 3 movements
        (budget_plan then checks the real plan), or the fewest the basis needs."""
        minimum = self.min_knots
        if self.knots is not None:
            return self.knots
        if self.budget is None:
            return max(minimum, 3)
        n = minimum
        while 2 * (n + 1) ** 3 + 3 <= self.budget:
            n += 1
        if 2 * n**3 + 3 > self.budget:
            raise SafelearnError(f"a budget of {self.budget} movements is too small: this "
                                 f"method needs at least {2 * minimum**3 + 3}")
        return n

    def learner_config(self, knots: int | None = None) -> DecomposedConfig:
        """The decomposed learner's configuration (``knots`` per axis overrides)."""
        n = self.knots_per_axis() if knots is None else knots
        return DecomposedConfig(n_theta=n, n_nu=n, basis=self.basis, degree=self.degree,
                                residual=self.residual, orientation=self.orientation,
                                spacing="fekete" if self.basis == "trig" else "equidistant")
