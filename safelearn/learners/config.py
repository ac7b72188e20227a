"""Options of the decomposed learner (what ``relearn --basis/--degree/--knots`` set)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..basis import fekete_nodes
from ..errors import FitError, SafelearnError
from ..grid import grid_nodes
from ..robot import Robot
from ..rotation import components

BASES = ("psom", "trig")
DX_MODES = ("three", "grid")
SPACINGS = ("equidistant", "chebyshev", "fekete")


@dataclass(frozen=True)
class DecomposedConfig:
    """Options of the decomposed learner.

    ``n_theta``/``n_nu``: knots per axis of the theta- and nu-grids (one count
    for all three axes, or one per axis); ``basis``:
    ``psom`` (the paper) or ``trig``; ``degree``: trig degree per axis; ``k``:
    PSOM sub-grid size; ``residual``: learn deviations from the nominal model;
    ``orientation``: ``paper5`` or ``matrix9`` (see rotation.py); ``dx``: ``three``
    (the paper's three observations) or ``grid`` (also every nu-grid observation,
    which shares theta0); ``spacing``: ``equidistant``, ``chebyshev`` or ``fekete``
    nodes (a trig basis's: its Fekete points where an axis has 2 degree + 1 knots,
    basis.fekete_nodes, else equidistant; a campaign's trig fit uses them);
    tolerances in mm and orientation-element norm (None: TOL_FLOOR, raised for a
    PSOM to its estimated interpolation error); ``fill_missing``: a PSOM grid with
    knots that were not visited (unsafe) is completed by extrapolation from the
    neighbours (a trig fit simply leaves them out); ``theta_box``: (lower (3), upper (3))
    rad of the theta grid where it is not the workspace (a PSOM's grid over the part of
    the workspace that is safe to learn in; the search still covers the workspace);
    ``measurement_m``: the declared std (m, per axis)
    of a reading's position: with it, a trig fit checks every reading against the others
    (leave-one-out: the theta-grid's wrist points and Omega0, the nu-grid's orientations,
    Delta-X's readings) at the noise they show, at least this, and refuses to learn from
    one that disagrees (a campaign also refuses readings noisier than declared,
    fitting.check_declared_noise); ``measurement_rad``: the declared std (rad, per axis)
    of a reading's orientation, the floor of the orientation checks (None:
    MEASUREMENT_RAD); ``resolution_m`` / ``resolution_rad``: the least noise a reading is
    credited with, the floor of the noise the certificates measure from the readings
    (bounds.py; None: fitting.RESOLUTION_M / RESOLUTION_RAD).
    """

    n_theta: int | tuple[int, int, int] = 3
    n_nu: int | tuple[int, int, int] = 3
    basis: str = "trig"
    degree: int = 1
    k: int = 4
    residual: bool = False
    orientation: str = "paper5"
    dx: str = "three"
    spacing: str = "equidistant"
    tol_position_mm: float | None = None
    tol_orientation: float | None = None
    fill_missing: bool = False
    measurement_m: float | None = None
    theta_box: tuple[tuple[float, float, float], tuple[float, float, float]] | None = None
    measurement_rad: float | None = None
    resolution_m: float | None = None
    resolution_rad: float | None = None

    @property
    def theta_counts(self) -> tuple[int, int, int]:
        return _counts(self.n_theta)

    @property
    def nu_counts(self) -> tuple[int, int, int]:
        return _counts(self.n_nu)

    def __post_init__(self) -> None:
        if self.basis not in BASES:
            raise SafelearnError(f"unknown basis {self.basis!r}; expected one of {BASES}")
        if self.spacing not in SPACINGS or (self.spacing == "fekete" and self.basis != "trig"):
            raise SafelearnError(f"unknown spacing {self.spacing!r} for basis {self.basis!r}; "
                                 f"expected one of {SPACINGS} (fekete: trig only)")
        if self.dx not in DX_MODES:
            raise SafelearnError(f"unknown dx mode {self.dx!r}; expected one of {DX_MODES}")
        components(self.orientation)
        for name in ("n_theta", "n_nu"):
            value = getattr(self, name)
            counts = (value,) * 3 if isinstance(value, int) else tuple(value)
            if len(counts) != 3 or not all(isinstance(c, int) for c in counts):
                raise SafelearnError(f"{name} must be an int or three ints, got {value!r}")
            object.__setattr__(self, name, value if isinstance(value, int) else counts)
        if self.theta_box is not None:
            try:
                box = np.array(self.theta_box, dtype=float)
            except (TypeError, ValueError):
                box = np.zeros(0)
            if box.shape != (2, 3) or not np.isfinite(box).all() or (box[1] <= box[0]).any():
                raise SafelearnError("theta_box must be (lower, upper), three finite angles "
                                     f"each with lower < upper, got {self.theta_box!r}")
            object.__setattr__(self, "theta_box", tuple(tuple(float(x) for x in b)
                                                        for b in box))
        if min(self.theta_counts + self.nu_counts) < 2:
            raise SafelearnError("each grid needs at least 2 knots per axis")
        if self.basis == "trig" and min(self.theta_counts + self.nu_counts) < 2 * self.degree + 1:
            raise FitError(f"a trig basis of degree {self.degree} needs at least "
                           f"{2 * self.degree + 1} knots per axis")

    def theta_nodes(self, robot: Robot) -> tuple[np.ndarray, ...]:
        """Node positions (rad) of each axis of the theta-grid over the robot's workspace
        (or ``theta_box``)."""
        lo, hi = (robot.ws_lower[:3], robot.ws_upper[:3]) if self.theta_box is None else \
            self.theta_box
        return tuple(self._nodes(lo[j], hi[j], self.theta_counts[j]) for j in range(3))

    def nu_nodes(self, robot: Robot) -> tuple[np.ndarray, ...]:
        """Node positions (rad) of each axis of the nu-grid over the robot's workspace."""
        return tuple(self._nodes(robot.ws_lower[j], robot.ws_upper[j], self.nu_counts[j - 3])
                     for j in range(3, 6))

    def _nodes(self, lower: float, upper: float, n: int) -> np.ndarray:
        if self.spacing == "fekete":  # the trig fit's best interpolation nodes
            return fekete_nodes(lower, upper, n, self.degree)
        return grid_nodes(lower, upper, n, self.spacing)


def _counts(n: int | tuple[int, int, int]) -> tuple[int, int, int]:
    return (n, n, n) if isinstance(n, int) else n  # __post_init__ made it a tuple of three
