"""The parts a scene is made of: shapes (primitives and meshes), risk zones and their
workspaces, the drift prior, the card rack (expanded into boxes) and its tasks' spec.

Metres and radians; poses (4, 4) in their parent frame (the module frame, or DH frame 6
for tool shapes).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..robot import DEG, MM
from .meshes import Mesh


@dataclass(frozen=True, eq=False)
class Shape:
    """A primitive: ``kind`` box (size = x, y, z) | cylinder/capsule (radius, length along
    local z) | sphere (radius) | mesh (``mesh`` its triangles, size = its bounding box's
    extent); ``pose`` (4, 4) in its parent frame; metres."""

    name: str
    kind: str
    size: tuple[float, ...]
    pose: np.ndarray = field(repr=False)
    mesh: Mesh | None = field(default=None, repr=False)

    def text(self) -> str:
        """One line: its kind, its size in mm and where its centre is (mm, parent frame; a
        mesh's: its bounding box's)."""
        mm = [x * 1e3 for x in self.size]
        if self.kind == "sphere":
            size = f"radius {mm[0]:.0f} mm"
        elif self.kind in ("cylinder", "capsule"):
            size = f"radius {mm[0]:.0f} mm, length {mm[1]:.0f} mm"
        else:
            size = " x ".join(f"{x:.0f}" for x in mm) + " mm"
            if self.mesh is not None:
                size += f" ({len(self.mesh.faces)} triangles, bounding box)"
        centre = self.pose[:3, 3]
        if self.mesh is not None:
            v = self.mesh.vertices
            centre = self.pose[:3, :3] @ ((v.min(axis=0) + v.max(axis=0)) / 2) + centre
        at = ", ".join(f"{x * 1e3:.0f}" for x in centre)
        return f"{self.name}: {self.kind} {size}, centre at ({at}) mm"


@dataclass(frozen=True, eq=False)
class ZoneWorkspace:
    """Tool poses a risk zone's tasks may use, written in the scene: the tool point within
    the box ``size`` (3,) m about the pose ``center`` (4, 4, module frame), the tool turned
    by at most ``cone`` rad from the centre's orientation."""

    center: np.ndarray
    size: np.ndarray
    cone: float


@dataclass(frozen=True)
class RiskZone:
    """Obstacles (by name) that need ``margin`` (m) instead of the global one; optionally
    the ``workspace`` its tasks use (certify --workspace)."""

    name: str
    obstacles: tuple[str, ...]
    margin: float
    workspace: ZoneWorkspace | None = None


@dataclass(frozen=True)
class DriftPrior:
    """What the deformation prior allows (1 sigma unless stated), for the drift bound."""

    encoder: float = 0.5 * DEG
    twist: float = 0.3 * DEG
    length: float = 2.0 * MM
    transmission: float = 0.15 * DEG  # maximum amplitude, not a sigma
    tool: float = 2.0 * MM
    sigmas: float = 3.0
    measurement: float = 0.1 * MM  # std of a reading's tool point, per axis
    measurement_rad: float = 1e-4  # std of a reading's orientation, per axis (rad)
    name: str = "prior"  # what the bound is ("prior", or the probe's belief after it)
    #: a probe's belief only: the posterior covariance (P, P) of the calibrated parameters
    #: around the calibrated robot (deformation.BELIEF_PARAMETERS; calibration.py), from
    #: which the monitor predicts each reading (safety/monitor.py, Band)
    covariance: np.ndarray | None = field(default=None, compare=False, repr=False)

    @property
    def reading_noise(self) -> float:
        """The most a reading's position noise may move it at ``sigmas`` (m): the norm of
        three axes of the declared ``measurement``, sigmas x sqrt(3) x measurement."""
        return self.sigmas * np.sqrt(3.0) * self.measurement


@dataclass(frozen=True, eq=False)
class Rack:
    """A card rack: slots side by side along the module x axis, openings facing -y.

    ``front`` (3,) m: centre of the front face; slot k is centred at
    front + (x_k, 0, 0); cards (``card``: thickness, depth, height) slide in along
    +y. ``clearance``: free play on each side of a card in its slot.
    """

    front: np.ndarray
    slots: int
    pitch: float
    card: tuple[float, float, float]
    clearance: float
    depth: float
    height: float
    wall: float

    @property
    def slot_width(self) -> float:
        return self.card[0] + 2 * self.clearance

    def slot_x(self) -> np.ndarray:
        """x offsets of the slot centres from the rack centre. (slots,)"""
        return (np.arange(self.slots) - (self.slots - 1) / 2) * self.pitch

    def boxes(self) -> list[Shape]:
        """The rack as boxes in the module frame."""
        f, w, dpt, h = self.front, self.wall, self.depth, self.height
        width = self.slots * self.pitch
        out = []

        def box(name: str, size: tuple, center: np.ndarray) -> None:
            pose = np.eye(4)
            pose[:3, 3] = center
            out.append(Shape(name, "box", tuple(float(s) for s in size), pose))

        box("rack_back", (width + 2 * w, w, h + 2 * w), f + [0, dpt + w / 2, 0])
        box("rack_top", (width + 2 * w, dpt, w), f + [0, dpt / 2, h / 2 + w / 2])
        box("rack_bottom", (width + 2 * w, dpt, w), f + [0, dpt / 2, -h / 2 - w / 2])
        for side, sx in (("left", -1), ("right", 1)):
            box(f"rack_side_{side}", (w, dpt, h + 2 * w),
                f + [sx * (width / 2 + w / 2), dpt / 2, 0])
        xs = self.slot_x()
        guide = self.pitch - self.slot_width
        for k in range(self.slots + 1):  # guides between and outside the slots
            x = (xs[0] - self.pitch / 2) + k * self.pitch
            lo = max(x - guide / 2, -width / 2)
            hi = min(x + guide / 2, width / 2)
            if hi - lo > 1e-6:
                box(f"rack_guide_{k}", (hi - lo, dpt, h), f + [(lo + hi) / 2, dpt / 2, 0])
        return out


@dataclass(frozen=True)
class TaskSpec:
    """Card tasks of the rack: full insertion ``depth`` (m, card front edge inside the
    slot); ``margin`` (m): the clearance a task keeps from everything but its slot;
    ``lateral_tol`` (m) and ``angular_tol`` (rad); ``card_side``: +1 or -1, which way
    the card's thickness axis (tool x) points along the module x axis."""

    depth: float
    margin: float
    lateral_tol: float
    angular_tol: float
    card_side: int = 1


NO_TASKS = TaskSpec(0.0, 0.0, 0.0, 0.0)


def shape_bounds(o: Shape, pose: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The axis-aligned box (lower, upper) (3,) m around a box or a mesh shape at ``pose``
    (4, 4; default its own pose, in its parent frame): exact for both."""
    P = o.pose if pose is None else pose
    if o.kind == "mesh":
        assert o.mesh is not None  # a mesh shape holds its triangles
        v = o.mesh.vertices @ P[:3, :3].T + P[:3, 3]
        return v.min(axis=0), v.max(axis=0)
    if o.kind != "box":
        raise ValueError(f"shape_bounds takes boxes and meshes, not {o.kind}")
    half = np.abs(P[:3, :3]) @ (np.asarray(o.size, float) / 2)
    return P[:3, 3] - half, P[:3, 3] + half
