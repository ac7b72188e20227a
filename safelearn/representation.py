"""The one protocol of a learned 3-D (or 6-D) function, and the registry of its kinds.

A representation is a function f: R^d -> R^m over a box of joint angles (rad),
learned from knots. The decomposition (learners/), the model files (model_io.py)
and the certificates (certificates.py) use only this protocol, so a new kind is one
module that implements it plus one line in :data:`KINDS`.

Shipped kinds: ``psom`` (:class:`~safelearn.psom.LocalPSOM`, the paper's Local
PSOM) and ``trig`` (:class:`~safelearn.basis.TrigModel`, the trigonometric basis).
"""

from __future__ import annotations

from typing import ClassVar, Protocol, runtime_checkable

import numpy as np

from .basis import TrigModel
from .fileio import Fields, NpzArrays
from .psom import LocalPSOM


@runtime_checkable
class Representation(Protocol):
    """What every function representation provides.

    - ``value(s, outputs)``: (n, d) rad -> (n, m) (or the ``outputs`` columns);
    - ``value_and_jacobian(s, outputs)``: also d value / d s, (n, m, d);
    - ``lower`` / ``upper`` (d,): the box it was learned on (searches stay in it);
    - ``error_estimate(s, outputs, rotation, widen, knots)``: its own error bound at
      each query, norm over ``outputs``, (n,) (interpolation error for the PSOM, doubled
      with ``widen``; for the trig basis 3 sigma of the propagated measurement noise plus
      its truncation term, exact with the ``knots`` it was fitted on); with
      ``rotation`` the outputs are a rotation's nine elements and the bound is an angle;
    - ``noise_sigma(outputs)``: the measurement-noise std its fit residual shows (0 for
      an interpolating representation);
    - ``touches(s, knots)``: whether the value at each query depends on one of the
      given grid knots (flat indices), (n,) bool;
    - ``error_label``: names that term in a certificate (``interp``, ``fit``);
    - ``seed_points()``: (knots (N, d), values (N, m)) a best match may start from, or
      None (a table of model values is used);
    - ``diagnostics()``: small JSON figures for summaries;
    - ``to_arrays()`` / ``from_arrays(meta, arrays, prefix, dim_in)``: the model file
      (JSON metadata with ``kind``, and named arrays).
    """

    kind: ClassVar[str]
    error_label: ClassVar[str]
    @property
    def lower(self) -> np.ndarray: ...

    @property
    def upper(self) -> np.ndarray: ...

    @property
    def dim_in(self) -> int: ...

    @property
    def dim_out(self) -> int: ...

    def value(self, s: np.ndarray, outputs: np.ndarray | None = None) -> np.ndarray: ...

    def value_and_jacobian(self, s: np.ndarray, outputs: np.ndarray | None = None,
                           ) -> tuple[np.ndarray, np.ndarray]: ...

    def error_estimate(self, s: np.ndarray, outputs: np.ndarray, rotation: bool = False,
                       widen: bool = False, knots: np.ndarray | None = None) -> np.ndarray: ...

    def noise_sigma(self, outputs: np.ndarray) -> float: ...

    def touches(self, s: np.ndarray, knots: np.ndarray) -> np.ndarray: ...

    def seed_points(self) -> tuple[np.ndarray, np.ndarray] | None: ...

    def diagnostics(self) -> dict: ...

    def to_arrays(self) -> tuple[dict, dict[str, np.ndarray]]: ...


#: kind name -> class (each with a ``from_arrays`` class method)
KINDS: dict[str, type[LocalPSOM] | type[TrigModel]] = {
    cls.kind: cls for cls in (LocalPSOM, TrigModel)}


def function_to_file(prefix: str, fn: Representation) -> tuple[dict, dict[str, np.ndarray]]:
    """(metadata, arrays named ``{prefix}_{name}``) of a representation for a model file."""
    meta, arrays = fn.to_arrays()
    return meta, {f"{prefix}_{k}": v for k, v in arrays.items()}


def function_from_file(meta: Fields, arrays: NpzArrays, prefix: str,
                       dim_in: int) -> Representation:
    """Read the representation whose metadata is ``meta`` (its ``kind`` picks the class)."""
    kind = meta.string("kind")
    if kind not in KINDS:
        raise meta.error("kind", f"unknown function kind {kind!r}; expected one of "
                         f"{sorted(KINDS)}")
    return KINDS[kind].from_arrays(meta, arrays, prefix, dim_in)
