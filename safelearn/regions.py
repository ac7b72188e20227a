"""Region certificates: the learned IK certified over a risk zone's whole workspace, cell by
cell, not only at the listed tasks. ``safelearn certify RUN --scene S --workspace``.

The workspace of the rack (its risk zone) is every tool pose a card task of one of its
slots can use: the slot's insertion line, from the approach pose to full depth (the tool
point moving along +y), widened by ``offset`` in x and z (a slot a millimetre off) and by
``angle`` about every axis of the tool (a rotation vector r, the pose R0 exp(r)); beside
it, any region a risk zone writes in the scene (``workspace:``, :func:`scene_regions`).
Each region is covered by cells, boxes in the six local coordinates (dx, dy, dz in the
module's axes, m; r, rad), first about STEP long along each position axis.

A cell is certified when, at its samples (its 64 corners and its centre):

- every pose is solved (status ok), inside the joint limits, away from the singularities
  the task certificates refuse, on one branch;
- the task certificate's error bound (certificates.error_bound) at the samples' joints,
  plus its spread over the cell (the largest bound minus the centre's, once more: the
  bound is a smooth function of the joints, which move little inside a cell) is within
  the tasks' tolerances; and
- the swept cell is clear: at the centre's joints, the task collision model (the task
  margin, the bound for the gripper and card, the prior's for the links, no check of the
  card against its own slot's guides) keeps its clearance plus D, the farthest any body
  point gets over the cell from where it is at the centre (:func:`swept_reach`), and the
  arm keeps its clearance from itself plus 2 D (two of its bodies closing in).

A cell that fails is split along its widest coordinate (scaled by the region's extent)
up to ``depth`` times; the certified fraction of a region is the certified cells'
volume over the region's. The bound of a cell is for the IK's answers there: the error
of an answer is the forward error of the model at its joints.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import TYPE_CHECKING

import numpy as np
from scipy.spatial.transform import Rotation

from .certificates import (
    MIN_SIN_Q5,
    MIN_WRIST_SV,
    TOOL_EXTENT,
    error_bound,
    forward_pose,
    orientations_checked,
)
from .fileio import JsonResult
from .learners import DecomposedIK
from .records import Record
from .robot import DEG, MM, Robot
from .safety.scene import Scene
from .tasks import STEP, card_tasks, task_collision_model

if TYPE_CHECKING:
    from .safety.collision import CollisionModel

OFFSET = 1.0 * MM  # m: a slot this far off in x and z is in the default workspace
ANGLE = 0.1 * DEG  # rad: and the tool turned this much about any of its axes
DEPTH = 3  # times a failing cell may be split
CORNERS = np.array(np.meshgrid(*[[-1.0, 1.0]] * 6, indexing="ij")).reshape(6, -1).T


@dataclass(frozen=True, eq=False)
class Region:
    """The workspace of one slot: the pose ``center`` (4, 4) in the robot's base frame (the
    tool pose at the middle of the insertion line), ``half`` (6,) the half extents of the
    local coordinates (dx, dy, dz m in the module's axes, r rad), ``axes`` (3, 3) the
    module's axes in the base frame; the task's tolerances, its guides and its zone."""

    name: str
    zone: str
    slot: int
    center: np.ndarray
    half: np.ndarray
    axes: np.ndarray
    lateral_tol: float
    angular_tol: float
    guides: tuple[str, str]

    def poses(self, u: np.ndarray) -> np.ndarray:
        """Tool poses at local coordinates u (n, 6). -> (n, 4, 4), base frame."""
        u = np.atleast_2d(u)
        T = np.tile(np.eye(4), (len(u), 1, 1))
        T[:, :3, :3] = self.center[:3, :3] @ Rotation.from_rotvec(u[:, 3:]).as_matrix()
        T[:, :3, 3] = self.center[:3, 3] + u[:, :3] @ self.axes.T
        return T

    def local(self, T: np.ndarray) -> np.ndarray:
        """Local coordinates of tool poses T (n, 4, 4). -> (n, 6)"""
        T = np.asarray(T).reshape(-1, 4, 4)
        d = (T[:, :3, 3] - self.center[:3, 3]) @ self.axes
        r = Rotation.from_matrix(np.swapaxes(self.center[:3, :3], -1, -2) @ T[:, :3, :3])
        return np.hstack([d, r.as_rotvec()])


def default_regions(scene: Scene, offset: float = OFFSET, angle: float = ANGLE,
                    ) -> list[Region]:
    """One region per slot of the scene's rack (its risk zone): the insertion line of the
    slot's card task, widened by ``offset`` (m) and ``angle`` (rad)."""
    tasks = [t for t in card_tasks(scene) if t.kind == "insert"]
    zone = next((z.name for z in scene.risk_zones
                 if any(o.startswith("rack_") for o in z.obstacles)), "rack")
    axes = np.linalg.inv(scene.base)[:3, :3]  # module axes in the base frame
    out = []
    for t in tasks:
        first, last = t.poses[0], t.poses[-1]
        center = first.copy()
        center[:3, 3] = (first[:3, 3] + last[:3, 3]) / 2
        length = float(np.linalg.norm(last[:3, 3] - first[:3, 3]))
        half = np.array([offset, length / 2, offset, angle, angle, angle])
        out.append(Region(f"slot{t.slot}", zone, t.slot, center, half, axes, t.lateral_tol,
                          t.angular_tol, t.guides))
    return out


def scene_regions(scene: Scene) -> list[Region]:
    """The workspaces the scene's risk zones write (``workspace:``), as regions: the
    tool point in the box, the tool turned within the cone (a box of rotation vectors
    that holds it), the card tasks' tolerances, every obstacle checked."""
    inv = np.linalg.inv(scene.base)
    out = []
    for z in scene.risk_zones:
        w = z.workspace
        if w is None:
            continue
        half = np.concatenate([w.size / 2, [w.cone] * 3])
        out.append(Region(f"{z.name}_workspace", z.name, -1, inv @ w.center, half,
                          inv[:3, :3], scene.tasks.lateral_tol, scene.tasks.angular_tol,
                          ("", "")))
    return out


@dataclass(frozen=True)
class Cell(JsonResult):
    """A box [lo, hi] (6,) of a region's local coordinates, its status (``certified`` or
    ``refused``), the reasons, the bound over it (mm, rad), the smallest clearance surplus
    of its swept volume (mm) and how many times it was split."""

    region: str
    lo: list
    hi: list
    status: str
    reasons: list
    bound_pos_mm: float
    bound_ori_rad: float
    surplus_mm: float
    split: int

    @property
    def certified(self) -> bool:
        return self.status == "certified"

    def volume(self, half: np.ndarray) -> float:
        """Its volume as a fraction of its region's (whose box is [-half, half]; over the
        coordinates the region is wide in)."""
        wide = np.asarray(half) > 0
        return float(np.prod(((np.array(self.hi) - np.array(self.lo)) / (2 * half))[wide]))


def _samples(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """The corners and the centre of a cell. -> (65, 6)"""
    mid, half = (lo + hi) / 2, (hi - lo) / 2
    return np.vstack([mid, mid + CORNERS * half])


def check_cell(model: DecomposedIK, robot: Robot, scene: Scene, region: Region,
               validation: list[Record], lo: np.ndarray, hi: np.ndarray,
               split: int = 0) -> Cell:
    """The conditions of the module docstring for the cell [lo, hi] of ``region``."""
    u = _samples(lo, hi)
    sol = model.solve(region.poses(u))
    q = sol.q
    reasons = []
    nan = float("nan")
    if not sol.ok.all():
        reasons.append(f"{int((~sol.ok).sum())} of {len(q)} samples unreachable for the model")
        return Cell(region.name, lo.tolist(), hi.tolist(), "refused", reasons, nan, nan, nan,
                    split)
    if not robot.within_limits(q).all():
        reasons.append("a sample is outside the joint limits")
    sin5 = float(np.abs(np.sin(q[:, 4])).min())
    if sin5 < MIN_SIN_Q5:
        reasons.append(f"near the wrist singularity (|sin q5| = {sin5:.3f})")
    _, J = model.nominal_f.value_and_jacobian(q[:, :3], np.arange(3))
    if float(np.linalg.svd(J, compute_uv=False)[:, -1].min()) < MIN_WRIST_SV:
        reasons.append("near a shoulder/elbow singularity")
    if len(np.unique(sol.branch, axis=0)) > 1:
        reasons.append("the cell spans two branches of the IK")
    if model.reading_loo_m is None and model.f_learned.kind != "nominal":
        reasons.append("the model's readings were not checked against each other: one bad "
                       "reading could be in it unseen; relearn with the trig basis")
    elif not orientations_checked(model) and model.f_learned.kind != "nominal":
        reasons.append("the orientations of the model's readings were not checked against "
                       "each other: relearn")
    every = error_bound(model, validation, q)
    centre = error_bound(model, validation, q[:1])
    pos = every.position + (every.position - centre.position)
    ori = every.orientation + (every.orientation - centre.orientation)
    if not pos <= region.lateral_tol:
        reasons.append(f"position bound {pos * 1e3:.3g} mm exceeds the lateral tolerance "
                       f"{region.lateral_tol * 1e3:.3g} mm")
    if not ori <= region.angular_tol:
        reasons.append(f"orientation bound {ori:.3g} rad exceeds the angular tolerance "
                       f"{region.angular_tol:.3g} rad")
    surplus = nan
    if np.isfinite(pos) and np.isfinite(ori):
        task = _RegionTask(region.guides)
        # task_collision_model reads only the task's guides; tasks.py types it a CardTask
        cm = task_collision_model(robot, scene, task,
                                  tool_bound=pos + ori * TOOL_EXTENT,
                                  tool_pose=lambda x: forward_pose(model, x))
        sweep = swept_reach(cm, q)
        surplus = float(cm.surplus(q[:1], extra=sweep)[0])
        # twice for the arm against itself: two of its bodies may each move that far
        # towards the other (the scene's obstacles stand still)
        alone = _self_model(robot, scene)
        if alone.self_pairs:
            surplus = min(surplus, float(alone.surplus(q[:1], extra=2 * sweep)[0]))
        if surplus < 0:
            reasons.append(f"the swept cell comes closer than margin + bound to the scene "
                           f"(surplus {surplus * 1e3:.2f} mm with a sweep of {sweep * 1e3:.2f} "
                           "mm)")
    return Cell(region.name, lo.tolist(), hi.tolist(), "refused" if reasons else "certified",
                reasons, pos * 1e3, ori, surplus * 1e3, split)


def swept_reach(cm: CollisionModel, q: np.ndarray) -> float:
    """How far any body point gets, over a cell, from where it is at the cell's centre:
    q (m, 6) the joints at the centre (row 0) and the corners. Each body's bounding
    sphere is moved by its centre's displacement plus its radius times its rotation, the
    largest over the corners (a body's pose is, to first order, affine in the joints over
    a cell this small, so its extremes are at the corners), plus the second-order term
    R (sum_j dq_j)^2 / 8 with R the largest lever (m)."""
    P = cm.body_poses(q)  # (m, B, 4, 4)
    d = np.linalg.norm(P[:, :, :3, 3] - P[:1, :, :3, 3], axis=2)  # (m, B)
    cos = (np.einsum("mbij,bij->mb", P[:, :, :3, :3], P[0, :, :3, :3]) - 1) / 2
    turn = np.arccos(np.clip(cos, -1.0, 1.0))
    move = d + turn * cm._radii[None]
    dq = float(np.sum(q.max(axis=0) - q.min(axis=0)))
    return float(move.max() + cm.max_lever.max() * dq**2 / 8)


@lru_cache(maxsize=4)
def _self_model(robot: Robot, scene: Scene) -> CollisionModel:
    """The arm against itself only (the scene without its obstacles), with the task margin;
    one per robot and scene (they are compared by identity), not one per cell."""
    from dataclasses import replace

    from .safety.collision import CollisionModel

    return CollisionModel(robot, replace(scene, obstacles=(), margin=scene.tasks.margin))


@dataclass(frozen=True)
class _RegionTask:
    """What task_collision_model needs of a task: the guides its card may touch."""

    guides: tuple[str, str]


def _curable(model: DecomposedIK, robot: Robot, scene: Scene, region: Region,
             validation: list[Record], lo: np.ndarray, hi: np.ndarray) -> bool:
    """Whether smaller cells could pass: the cell's centre alone passes (a cell of no size)."""
    mid = (lo + hi) / 2
    return check_cell(model, robot, scene, region, validation, mid, mid).certified


def _split(lo: np.ndarray, hi: np.ndarray, half: np.ndarray,
           ) -> tuple[tuple[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]:
    """The two halves of a cell along the coordinate that moves the card most over it (its
    width in m, a rotation's times TOOL_EXTENT), among those the region is wide in."""
    reach = (hi - lo) * np.array([1.0, 1.0, 1.0, TOOL_EXTENT, TOOL_EXTENT, TOOL_EXTENT])
    reach[half <= 0] = -1.0
    k = int(np.argmax(reach))
    mid = (lo[k] + hi[k]) / 2
    hi_a, lo_b = hi.copy(), lo.copy()
    hi_a[k], lo_b[k] = mid, mid
    return (lo, hi_a), (lo_b, hi)


def certify_region(model: DecomposedIK, robot: Robot, scene: Scene, region: Region,
                   validation: list[Record], step: float = STEP, depth: int = DEPTH,
                   ) -> list[Cell]:
    """The region's cells: first about ``step`` (m) long along each position axis (for a
    slot, one per step of its insertion line), each failing one split up to ``depth``
    times."""
    counts = [max(1, int(np.ceil(2 * h / step - 1e-9))) for h in region.half[:3]]
    todo = []
    for index in np.ndindex(*counts):  # cells of about ``step`` along each position axis
        lo, hi = -region.half.copy(), region.half.copy()
        for k, (i, n) in enumerate(zip(index, counts, strict=True)):
            edges = np.linspace(-region.half[k], region.half[k], n + 1)
            lo[k], hi[k] = edges[i], edges[i + 1]
        todo.append((lo, hi, 0))
    out = []
    while todo:
        lo, hi, k = todo.pop(0)
        cell = check_cell(model, robot, scene, region, validation, lo, hi, k)
        if cell.certified or k >= depth or not _curable(model, robot, scene, region,
                                                         validation, lo, hi):
            out.append(cell)
            continue
        for a, b in _split(lo, hi, region.half):
            todo.append((a, b, k + 1))
    return out
