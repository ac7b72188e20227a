"""Orientation representations and errors (rotation matrices in, SI units).

The paper represents orientations "with five elements of the corresponding
rotation matrix that determine it univocally". We use the approach vector
(third column, R13 R23 R33) and the first two entries of the normal (first
column, R11 R21): given the unit approach vector a, the normal n is a unit
vector orthogonal to a, so (n_x, n_y) fix it up to the sign of n_z, which the
local search resolves (ambiguity only where a_z = 0). ``matrix9`` uses all nine
elements. Matrix elements are dimensionless; the decomposition never mixes them
with positions (tau searches positions, phi0 orientations); the direct learner
weighs them against millimetres (learners/standard.py, ORIENTATION_WEIGHT_MM).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

#: indices into the row-major flattened matrix (R11 R12 R13 R21 ... R33 = 0..8)
REPRESENTATIONS: dict[str, np.ndarray] = {
    "paper5": np.array([2, 5, 8, 0, 3]),
    "matrix9": np.arange(9),
}


def components(representation: str) -> np.ndarray:
    """Indices of the flattened rotation used by a representation."""
    from .errors import SafelearnError

    if representation not in REPRESENTATIONS:
        raise SafelearnError(f"unknown orientation representation {representation!r}; expected "
                             f"one of {sorted(REPRESENTATIONS)}")
    return REPRESENTATIONS[representation]


def project_so3(M: np.ndarray) -> np.ndarray:
    """Nearest rotation (polar decomposition). (n, 3, 3) -> (n, 3, 3)."""
    U, _, Vt = np.linalg.svd(M)
    D = np.ones(M.shape[:-1])
    D[..., -1] = np.sign(np.linalg.det(U @ Vt))
    return (U * D[..., None, :]) @ Vt


def nearest_rotation(M: np.ndarray, rounds: int = 2) -> np.ndarray:
    """Nearest rotation to M (n, 3, 3) close to one (departures of 1e-4 or less, as a
    learned Omega0): Newton's iteration for the polar factor, M <- (M + M^-T) / 2, which
    converges quadratically (two rounds take 1e-4 below rounding). The same as
    project_so3 there, at a tenth of an SVD's cost; learners/single.py runs it in
    floats. -> (n, 3, 3)"""
    M = np.asarray(M, dtype=float)
    for _ in range(rounds):
        r0, r1, r2 = M[..., 0, :], M[..., 1, :], M[..., 2, :]
        cof = np.stack([np.cross(r1, r2), np.cross(r2, r0), np.cross(r0, r1)], axis=-2)
        det = np.einsum("...i,...i->...", r0, cof[..., 0, :])
        M = (M + cof / det[..., None, None]) / 2
    return M


def geodesic(Ra: np.ndarray, Rb: np.ndarray) -> np.ndarray:
    """Angle of Ra^T Rb (rad). (n, 3, 3), (n, 3, 3) -> (n,)."""
    rel = np.swapaxes(Ra, -1, -2) @ Rb
    return np.linalg.norm(Rotation.from_matrix(rel.reshape(-1, 3, 3)).as_rotvec(), axis=-1)
