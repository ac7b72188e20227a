"""Robot description: standard Denavit–Hartenberg table, joint boxes, link shapes, batch FK.

Convention (Fu, Gonzalez & Lee; the paper's reference [1]): the transform from DH
frame i-1 to DH frame i is

    A_i = Rz(q_i + theta_offset_i) · Tz(d_i) · Tx(a_i) · Rx(alpha_i),

so the axis of joint i+1 is the z axis of frame i. The end-effector frame is DH
frame 6 translated by the tool vector (expressed in frame 6). SI units inside.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .errors import InputError, NotSphericalWrist
from .fileio import Fields, as_vector, load_yaml_mapping, resolve_named
from .resources import data_dir

MM = 1e-3
DEG = np.pi / 180.0
N_JOINTS = 6

#: Folder of the shipped robot and deformation files (``--robot NAME`` looks here).
ROBOTS_DIR = data_dir("robots")

SHAPE_KINDS = {"capsule": ("radius_mm", "length_mm"), "cylinder": ("radius_mm", "length_mm"),
               "box": ("size_mm",), "sphere": ("radius_mm",)}


def rpy_matrix(rpy: np.ndarray) -> np.ndarray:
    """Rotation Rz(yaw)·Ry(pitch)·Rx(roll) of URDF ``rpy = (roll, pitch, yaw)`` in rad."""
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                     [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                     [-sp, cp * sr, cp * cr]])


@dataclass(frozen=True)
class LinkShape:
    """A collision primitive rigidly attached to DH frame ``frame`` (0 = base, i = link i).

    ``size`` is (radius, length) for capsule/cylinder (length along the local z
    axis), (x, y, z) for a box, (radius,) for a sphere; metres. ``pose`` (4, 4) is
    the placement of the shape in its frame.
    """

    name: str
    frame: int
    kind: str
    size: tuple[float, ...]
    pose: np.ndarray = field(repr=False)
    xyz: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)


@dataclass(frozen=True, eq=False)
class Robot:
    """A 6-joint serial arm in standard DH (all lengths m, angles rad).

    Attributes are (6,) arrays unless stated: ``a``, ``d``, ``alpha``,
    ``theta_offset``; ``tool`` (3,) is the tool point in DH frame 6; ``lower`` /
    ``upper`` are the hardware limits; ``ws_lower`` / ``ws_upper`` the learning
    workspace; ``home`` a safe rest configuration; ``encoder_resolution`` (6,) rad or
    None: one count of each joint's encoder, when the robot file declares it (the servo
    holds a joint at the count nearest its command: :meth:`held_joints`).
    """

    name: str
    a: np.ndarray
    d: np.ndarray
    alpha: np.ndarray
    theta_offset: np.ndarray
    tool: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    ws_lower: np.ndarray
    ws_upper: np.ndarray
    home: np.ndarray
    shapes: tuple[LinkShape, ...] = ()
    self_collision_ignore: tuple[tuple[int, int], ...] = ()
    source: Path | None = None
    description: str = ""
    encoder_resolution: np.ndarray | None = None

    def held_joints(self, q: np.ndarray) -> np.ndarray:
        """The joints the servos hold for commands ``q`` (n, 6) rad: each at the count of
        its encoder nearest the command (off by at most half a count), the command itself
        without a declared resolution. -> (n, 6) rad (before any gear error)."""
        q = np.asarray(q, dtype=float)
        r = self.encoder_resolution
        return q if r is None else np.round(q / r) * r

    @property
    def quantisation(self) -> np.ndarray:
        """The most each held joint is off its command (rad, (6,)): half a count."""
        return np.zeros(N_JOINTS) if self.encoder_resolution is None else \
            self.encoder_resolution / 2.0

    # ------------------------------------------------------------------ FK
    def link_transforms(self, q: np.ndarray) -> np.ndarray:
        """DH link transforms A_i. q : (n, 6) rad -> (n, 6, 4, 4)."""
        q = np.asarray(q, dtype=float).reshape(-1, N_JOINTS)
        th = q + self.theta_offset
        ct, st = np.cos(th), np.sin(th)
        ca, sa = np.cos(self.alpha), np.sin(self.alpha)
        A = np.zeros(q.shape + (4, 4))
        A[..., 0, 0] = ct
        A[..., 0, 1] = -st * ca
        A[..., 0, 2] = st * sa
        A[..., 0, 3] = self.a * ct
        A[..., 1, 0] = st
        A[..., 1, 1] = ct * ca
        A[..., 1, 2] = -ct * sa
        A[..., 1, 3] = self.a * st
        A[..., 2, 1] = sa
        A[..., 2, 2] = ca
        A[..., 2, 3] = self.d
        A[..., 3, 3] = 1.0
        return A

    def frames(self, q: np.ndarray) -> np.ndarray:
        """Poses of DH frames 0..6 in the base frame. q : (n, 6) rad -> (n, 7, 4, 4)."""
        A = self.link_transforms(q)
        T = np.empty((A.shape[0], N_JOINTS + 1, 4, 4))
        T[:, 0] = np.eye(4)
        for i in range(N_JOINTS):
            T[:, i + 1] = T[:, i] @ A[:, i]
        return T

    def fk(self, q: np.ndarray) -> np.ndarray:
        """Tool pose in the base frame (vectorised numpy). q : (n, 6) rad -> (n, 4, 4), m."""
        T6 = self.frames(q)[:, N_JOINTS]
        T = T6.copy()
        T[:, :3, 3] = T6[:, :3, 3] + T6[:, :3, :3] @ self.tool
        return T

    def wrist_center(self, q: np.ndarray) -> np.ndarray:
        """Point where the last three axes cross. q : (n, 6) rad -> (n, 3) m.

        In standard DH with a4 = a5 = d5 = 0 it is the origin of frames 4 and 5;
        it depends on q1..q3 only.
        """
        return self.frames(q)[:, 4, :3, 3]

    # -------------------------------------------------------------- checks
    def check_spherical_wrist(self, tol: float = 1e-9) -> None:
        """Refuse an arm whose last three axes do not cross at one point.

        Joint axes 4, 5, 6 are z3, z4, z5. In standard DH the distance between
        z3 and z4 is |a4| and between z4 and z5 is |a5|; with both zero the axes
        meet at the origins of frames 4 and 5, which coincide iff d5 = 0. The axes
        must also not be parallel (sin alpha4, sin alpha5 != 0).
        """
        bad = []
        for name, value in (("a4", self.a[3]), ("a5", self.a[4]), ("d5", self.d[4])):
            if abs(value) > tol:
                bad.append(f"{name} = {value / MM:.6g} mm")
        for name, value in (("alpha4", self.alpha[3]), ("alpha5", self.alpha[4])):
            if abs(np.sin(value)) < 1e-6:
                bad.append(f"{name} = {np.degrees(value):.6g} deg makes two wrist axes parallel")
        if bad:
            raise NotSphericalWrist(
                f"robot {self.name!r}: the last three joint axes do not cross at one point "
                f"({'; '.join(bad)}); the cross-point decomposition needs a4 = a5 = d5 = 0"
            )

    def within_limits(self, q: np.ndarray, workspace: bool = False,
                      tol: float = 1e-12) -> np.ndarray:
        """(n, 6) rad -> (n,) bool: inside the hardware limits (or the learning workspace)."""
        q = np.asarray(q, dtype=float).reshape(-1, N_JOINTS)
        lo, hi = (self.ws_lower, self.ws_upper) if workspace else (self.lower, self.upper)
        return np.all((q >= lo - tol) & (q <= hi + tol), axis=1)

    def digest(self) -> str:
        """SHA-256 of the robot's kinematic parameters and limits (identifies it in models,
        plans and journals; formatting of the YAML does not change it)."""
        import hashlib
        import json

        payload: dict[str, object] = {"name": self.name}
        for key in ("a", "d", "alpha", "theta_offset", "tool", "lower", "upper", "ws_lower",
                    "ws_upper"):
            payload[key] = [float(f"{x:.12g}") for x in getattr(self, key)]
        payload["shapes"] = [[sh.name, sh.frame, sh.kind, [float(f"{x:.12g}") for x in sh.size],
                              [float(f"{x:.12g}") for x in sh.pose.ravel()]]
                             for sh in self.shapes]
        if self.encoder_resolution is not None:  # (a robot without one keeps its digest)
            payload["encoder_resolution"] = [float(f"{x:.12g}")
                                             for x in self.encoder_resolution]
        text = json.dumps(payload, sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()

    def replace(self, **changes: Any) -> Robot:
        """A copy with some attributes changed (used to apply a drift)."""
        return dataclasses.replace(self, **changes)

    @property
    def urdf_path(self) -> Path | None:
        return None if self.source is None else self.source.with_suffix(".urdf")


# ------------------------------------------------------------------ loading
def resolve_robot_path(name_or_path: str | Path) -> Path:
    """``puma560`` -> robots/puma560.yaml; an existing path is used as is."""
    return resolve_named(name_or_path, ROBOTS_DIR, "robot")


def load_robot(name_or_path: str | Path) -> Robot:
    """Load and validate a robot YAML file (see robots/puma560.yaml for the format)."""
    if Path(name_or_path).suffix.lower() == ".urdf":
        raise InputError(name_or_path, None, "a URDF is not read as a robot here: the "
                         "cross-point decomposition needs the arm's standard DH table and "
                         "joint boxes, a robot YAML (see robots/puma560.yaml); `safelearn "
                         "urdf` writes a URDF from a robot YAML, for other tools")
    path = resolve_robot_path(name_or_path)
    f = Fields(load_yaml_mapping(path), path)
    f.check_keys({"name", "description", "convention", "dh", "tool_mm", "limits_deg",
                  "workspace_deg", "home_deg", "collision", "self_collision_ignore",
                  "encoder_resolution_deg"})
    convention = f.string("convention", "standard_dh")
    if convention != "standard_dh":
        raise f.error("convention", f"only 'standard_dh' is supported, got {convention!r}")
    dh = f.sub("dh")
    dh.check_keys({"a_mm", "d_mm", "alpha_deg", "theta_offset_deg"})
    big = 1e5  # 100 m: anything beyond is a unit mistake
    a = dh.vector("a_mm", 6, low=-big, high=big) * MM
    d = dh.vector("d_mm", 6, low=-big, high=big) * MM
    alpha = dh.vector("alpha_deg", 6, low=-360, high=360) * DEG
    theta_offset = dh.vector("theta_offset_deg", 6, [0.0] * 6, low=-360, high=360) * DEG
    tool = f.vector("tool_mm", 3, [0.0] * 3, low=-big, high=big) * MM
    lower, upper = _joint_box(f, "limits_deg")
    ws_lower, ws_upper = _joint_box(f, "workspace_deg")
    if np.any(ws_lower < lower - 1e-12) or np.any(ws_upper > upper + 1e-12):
        raise f.error("workspace_deg", "the learning workspace must lie inside limits_deg")
    home = f.vector("home_deg", 6, np.degrees((lower + upper) / 2)) * DEG
    if np.any(home < lower) or np.any(home > upper):
        raise f.error("home_deg", "home pose is outside limits_deg")
    shapes = _shapes(f, path)
    ignore = _ignore_pairs(f)
    resolution = None
    if f.has("encoder_resolution_deg"):  # one count per joint (a number: the same for all)
        raw = f.data["encoder_resolution_deg"]
        resolution = (np.full(6, f.number("encoder_resolution_deg", low=1e-9, high=1.0))
                      if not isinstance(raw, list) else
                      f.vector("encoder_resolution_deg", 6, low=1e-9, high=1.0)) * DEG
    robot = Robot(name=f.string("name"), a=a, d=d, alpha=alpha, theta_offset=theta_offset,
                  tool=tool, lower=lower, upper=upper, ws_lower=ws_lower, ws_upper=ws_upper,
                  home=home, shapes=shapes, self_collision_ignore=ignore, source=path,
                  description=f.string("description", "-"), encoder_resolution=resolution)
    return robot


def _joint_box(f: Fields, key: str) -> tuple[np.ndarray, np.ndarray]:
    box = f.sub(key)
    box.check_keys({"lower", "upper"})
    lo = box.vector("lower", 6, low=-720, high=720) * DEG
    hi = box.vector("upper", 6, low=-720, high=720) * DEG
    bad = np.flatnonzero(lo >= hi)
    if bad.size:
        raise box.error("lower", f"lower >= upper for joint {bad[0] + 1}")
    return lo, hi


def _shapes(f: Fields, path: Path) -> tuple[LinkShape, ...]:
    shapes = []
    for i, s in enumerate(f.mappings("collision", "shapes")):
        kind = s.string("shape")
        if kind not in SHAPE_KINDS:
            raise s.error("shape", f"unknown shape {kind!r}; expected one of {sorted(SHAPE_KINDS)}")
        s.check_keys({"name", "link", "shape", "xyz_mm", "rpy_deg", *SHAPE_KINDS[kind]})
        frame = s.number("link", low=0, high=6)
        if frame != int(frame):
            raise s.error("link", "must be an integer frame index 0..6")
        if kind == "box":
            size = tuple(s.vector("size_mm", 3, low=1e-3, high=1e5) * MM)
        else:
            size = (s.number("radius_mm", low=1e-3, high=1e5) * MM,)
            if kind != "sphere":
                size += (s.number("length_mm", low=0.0, high=1e5) * MM,)
        xyz = s.vector("xyz_mm", 3, [0.0] * 3, low=-1e5, high=1e5) * MM
        rpy = s.vector("rpy_deg", 3, [0.0] * 3, low=-360, high=360) * DEG
        pose = np.eye(4)
        pose[:3, :3] = rpy_matrix(rpy)
        pose[:3, 3] = xyz
        shapes.append(LinkShape(name=s.string("name", f"shape{i}"), frame=int(frame), kind=kind,
                                size=size, pose=pose, xyz=tuple(xyz), rpy=tuple(rpy)))
    return tuple(shapes)


def _ignore_pairs(f: Fields) -> tuple[tuple[int, int], ...]:
    raw = f.data.get("self_collision_ignore") or []
    if not isinstance(raw, list):
        raise f.error("self_collision_ignore", "must be a list of [frame, frame] pairs")
    pairs = []
    for i, pair in enumerate(raw):
        v = as_vector(pair, 2, f.path, f"self_collision_ignore[{i}]", low=0, high=6)
        if np.any(v != np.round(v)):
            raise f.error(f"self_collision_ignore[{i}]", "frame indices must be integers 0..6")
        pairs.append((int(v[0]), int(v[1])))
    return tuple(pairs)
