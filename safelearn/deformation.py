"""Drift model of the real arm: encoder offsets, cyclic transmission error, DH deltas, tool.

The real arm at commanded joints ``q_cmd`` has joints

    q_real = q_cmd + joint_offsets + amplitude · sin(q_cmd + phase)

and the standard-DH table of the robot plus ``dh_delta`` (``theta`` deltas act
like joint offsets); its tool point is ``tool`` (replacing the nominal one).
Deltas of a4, a5 or d5 are refused: they would break the crossing of the last
three axes on which the decomposition rests.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from .errors import InputError
from .fileio import Fields, load_yaml_mapping, resolve_named
from .resources import data_dir
from .robot import DEG, MM, N_JOINTS, Robot

DRIFTS_DIR = data_dir("drifts")  # the shipped drifts (deformation files)

#: 0-based (table, joint) entries whose delta would break the spherical wrist
WRIST_BREAKING = (("a_mm", 3), ("a_mm", 4), ("d_mm", 4))


def _zeros() -> np.ndarray:
    return np.zeros(N_JOINTS)


@dataclass(frozen=True, eq=False)
class Deformation:
    """A drift of the arm's geometry; all arrays (6,), SI units (rad, m).

    ``tool`` (3,) m replaces the robot's tool point when given.
    """

    joint_offsets: np.ndarray = field(default_factory=_zeros)
    amplitude: np.ndarray = field(default_factory=_zeros)
    phase: np.ndarray = field(default_factory=_zeros)
    da: np.ndarray = field(default_factory=_zeros)
    dd: np.ndarray = field(default_factory=_zeros)
    dalpha: np.ndarray = field(default_factory=_zeros)
    dtheta: np.ndarray = field(default_factory=_zeros)
    tool: np.ndarray | None = None
    source: Path | None = None

    def __post_init__(self) -> None:
        for table, j in WRIST_BREAKING:
            value = (self.da if table == "a_mm" else self.dd)[j]
            if abs(value) > 0.0:
                raise InputError(
                    self.source, f"dh_delta.{table}[{j}]",
                    f"a delta of {table[0]}{j + 1} ({value / MM:.6g} mm) would break the crossing "
                    "of the last three axes; it must be 0",
                )

    # -------------------------------------------------------------- effect
    @property
    def has_transmission(self) -> bool:
        return bool(np.any(self.amplitude != 0.0))

    def real_joints(self, q_cmd: np.ndarray) -> np.ndarray:
        """Joint angles the drifted arm really takes. (n, 6) rad -> (n, 6) rad."""
        q_cmd = np.asarray(q_cmd, dtype=float)
        return q_cmd + self.joint_offsets + self.amplitude * np.sin(q_cmd + self.phase)

    def apply(self, robot: Robot) -> Robot:
        """The robot with the DH deltas and tool applied (joint map not included)."""
        return robot.replace(
            a=robot.a + self.da, d=robot.d + self.dd, alpha=robot.alpha + self.dalpha,
            theta_offset=robot.theta_offset + self.dtheta,
            tool=robot.tool.copy() if self.tool is None else self.tool.copy(),
        )

    def fk(self, robot: Robot, q_cmd: np.ndarray) -> np.ndarray:
        """Tool pose of the drifted arm at commanded joints. (n, 6) -> (n, 4, 4)."""
        return self.apply(robot).fk(self.real_joints(q_cmd))

    # ------------------------------------------------------------------ io
    def to_dict(self) -> dict:
        """The YAML mapping of the deformation file format (mm and deg)."""
        deg = lambda v: [float(x) for x in np.degrees(v)]  # noqa: E731
        mm = lambda v: [float(x) for x in np.asarray(v) / MM]  # noqa: E731
        out = {
            "joint_offsets_deg": deg(self.joint_offsets),
            "transmission": {"amplitude_deg": deg(self.amplitude), "phase_deg": deg(self.phase)},
            "dh_delta": {"a_mm": mm(self.da), "d_mm": mm(self.dd),
                         "alpha_deg": deg(self.dalpha), "theta_deg": deg(self.dtheta)},
        }
        if self.tool is not None:
            out["tool_mm"] = mm(self.tool)
        return out

    def digest(self) -> str:
        """SHA-256 of the drift's parameters (identifies the simulated arm of a journal)."""
        import hashlib
        import json

        return hashlib.sha256(json.dumps(self.to_dict(), sort_keys=True).encode()).hexdigest()

    def save(self, path: str | Path) -> Path:
        path = Path(path)
        path.write_text(yaml.safe_dump(self.to_dict(), sort_keys=False), encoding="utf-8")
        return path


#: the drift parameters a calibration with a prior identifies (calibration.py, the probe's
#: belief), in this order: the 6 joint offsets, a of links BELIEF_A, d of links BELIEF_D
#: (0-based), the 6 twists and the 3 coordinates of the tool point (rad, m); a6 and d6 are
#: left out (they move the tool point as the tool does), a4, a5, d5 too (WRIST_BREAKING)
BELIEF_A = (0, 1, 2)
BELIEF_D = (0, 1, 2, 3)
BELIEF_PARAMETERS = 6 + len(BELIEF_A) + len(BELIEF_D) + 6 + 3


def parameter_deformation(tool: np.ndarray, x: np.ndarray, free_a: tuple[int, ...] = BELIEF_A,
                          free_d: tuple[int, ...] = BELIEF_D) -> Deformation:
    """The drift of parameter vector ``x`` (the layout of BELIEF_PARAMETERS with the links
    ``free_a``, ``free_d``) around a robot whose tool point is ``tool`` (3,) m."""
    n_a, n_d = len(free_a), len(free_d)
    da, dd = _zeros(), _zeros()
    da[list(free_a)] = x[6:6 + n_a]
    dd[list(free_d)] = x[6 + n_a:6 + n_a + n_d]
    k = 6 + n_a + n_d
    return Deformation(joint_offsets=np.asarray(x[:6], float), da=da, dd=dd,
                       dalpha=np.asarray(x[k:k + 6], float),
                       tool=np.asarray(tool, float) + x[k + 6:k + 9])


def parameter_jacobian(robot: Robot, q: np.ndarray, frames: np.ndarray | None = None,
                       ) -> tuple[np.ndarray, np.ndarray]:
    """How the tool pose of ``robot`` at joints ``q`` (n, 6) rad moves with the belief's
    parameters around it (BELIEF_PARAMETERS, at 0), to first order.

    -> (n, 3, P) m per unit of the tool point, (n, 3, P) rad per unit of the tool's
    rotation vector (base frame: R(x) = exp([w]) R(0)). In closed form (standard DH, frame
    i-1 to i: Rz(theta_i) Tz(d_i) Tx(a_i) Rx(alpha_i)): a joint offset of joint i turns
    everything after it about z_{i-1} through o_{i-1}; d_i moves it along z_{i-1}; a_i
    along x_i; alpha_i turns it about x_i through o_i; the tool point moves along the
    flange's axes (tests: against central differences of :meth:`Deformation.fk`).
    ``frames``: the robot's DH frames at ``q`` (n, 7, 4, 4), when the caller has them."""
    q = np.atleast_2d(np.asarray(q, dtype=float))
    F = robot.frames(q) if frames is None else np.asarray(frames).reshape(len(q), -1, 4, 4)
    p = F[:, N_JOINTS, :3, 3] + F[:, N_JOINTS, :3, :3] @ np.asarray(robot.tool, float)
    dX, dW = np.zeros((len(q), 3, BELIEF_PARAMETERS)), np.zeros((len(q), 3, BELIEF_PARAMETERS))
    z, o = F[:, :N_JOINTS, :3, 2], F[:, :N_JOINTS, :3, 3]  # joint i+1 about z_i through o_i
    dW[:, :, :6] = np.swapaxes(z, 1, 2)
    dX[:, :, :6] = np.swapaxes(np.cross(z, p[:, None] - o), 1, 2)
    k = 6
    for i in BELIEF_A:  # a_{i+1}: along x_{i+1}
        dX[:, :, k] = F[:, i + 1, :3, 0]
        k += 1
    for i in BELIEF_D:  # d_{i+1}: along z_i
        dX[:, :, k] = F[:, i, :3, 2]
        k += 1
    x, ox = F[:, 1:, :3, 0], F[:, 1:, :3, 3]  # alpha_{i+1}: about x_{i+1} through o_{i+1}
    dW[:, :, k:k + 6] = np.swapaxes(x, 1, 2)
    dX[:, :, k:k + 6] = np.swapaxes(np.cross(x, p[:, None] - ox), 1, 2)
    dX[:, :, k + 6:k + 9] = F[:, N_JOINTS, :3, :3]
    return dX, dW


def load_deformation(path: str | Path) -> Deformation:
    """Read and validate a deformation YAML file (all keys optional; the format is in
    docs/architecture.md). A NAME without a suffix is a shipped deformation file, e.g.
    ``puma560_drift_transmission``."""
    path = resolve_named(path, DRIFTS_DIR, "deformation")
    f = Fields(load_yaml_mapping(path), path)
    f.check_keys({"joint_offsets_deg", "transmission", "dh_delta", "tool_mm", "description"})
    zeros = [0.0] * N_JOINTS
    kw: dict = {"joint_offsets": f.vector("joint_offsets_deg", 6, zeros, low=-30, high=30) * DEG}
    tr = f.sub("transmission", required=False)
    if tr is not None:
        tr.check_keys({"amplitude_deg", "phase_deg"})
        kw["amplitude"] = tr.vector("amplitude_deg", 6, zeros, low=0, high=10) * DEG
        kw["phase"] = tr.vector("phase_deg", 6, zeros, low=-360, high=360) * DEG
    dh = f.sub("dh_delta", required=False)
    if dh is not None:
        dh.check_keys({"a_mm", "d_mm", "alpha_deg", "theta_deg"})
        kw["da"] = dh.vector("a_mm", 6, zeros, low=-100, high=100) * MM
        kw["dd"] = dh.vector("d_mm", 6, zeros, low=-100, high=100) * MM
        kw["dalpha"] = dh.vector("alpha_deg", 6, zeros, low=-30, high=30) * DEG
        kw["dtheta"] = dh.vector("theta_deg", 6, zeros, low=-30, high=30) * DEG
    if f.has("tool_mm"):
        kw["tool"] = f.vector("tool_mm", 3, low=-2000, high=2000) * MM
    return Deformation(source=path, **kw)


def sample_deformation(rng: np.random.Generator, scale: float = 1.0, *, transmission: bool = True,
                       tool: tuple[float, float, float] | np.ndarray | None = (0.0, 0.0, 0.0),
                       ) -> Deformation:
    """Draw a realistic drift for Monte-Carlo experiments.

    Standard deviations at ``scale = 1``: encoder offsets 0.5 deg, link lengths
    (a, d) 2 mm, twists (alpha) 0.3 deg; transmission amplitudes uniform in
    [0.05, 0.15] deg with uniform phases (when ``transmission``); tool point 2 mm
    per axis around ``tool`` (3,) m, the tool the arm carries (None: the robot's
    own tool, unchanged). The entries a4, a5, d5 stay 0 (spherical wrist).
    """
    da = rng.normal(0.0, 2.0 * MM * scale, N_JOINTS)
    dd = rng.normal(0.0, 2.0 * MM * scale, N_JOINTS)
    da[[3, 4]] = 0.0
    dd[4] = 0.0
    amplitude = rng.uniform(0.05, 0.15, N_JOINTS) * DEG * scale if transmission else _zeros()
    phase = rng.uniform(-np.pi, np.pi, N_JOINTS) if transmission else _zeros()
    return Deformation(
        joint_offsets=rng.normal(0.0, 0.5 * DEG * scale, N_JOINTS),
        amplitude=amplitude, phase=phase, da=da, dd=dd,
        dalpha=rng.normal(0.0, 0.3 * DEG * scale, N_JOINTS),
        tool=None if tool is None else np.asarray(tool, dtype=float)
        + rng.normal(0.0, 2.0 * MM * scale, 3),
    )
