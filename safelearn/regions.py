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

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from scipy.spatial.transform import Rotation

from .certificates import (
    MAX_JOINT_STEP,
    MIN_SIN_Q5,
    MIN_WRIST_SV,
    TOOL_EXTENT,
    Certificate,
    Figures,
    _content_digest,
    check_digests,
    error_bound,
    forward_pose,
    orientations_checked,
)
from .fileio import JsonResult, write_atomic
from .learners import DecomposedIK
from .records import Record
from .robot import DEG, MM, Robot
from .safety.scene import Scene
from .tasks import STEP, CardTask, card_tasks, task_collision_model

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
        cm = task_collision_model(robot, scene, task,  # type: ignore[arg-type]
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


@dataclass(frozen=True, eq=False)
class WorkspaceResult(JsonResult):
    """What ``certify --workspace`` writes (WS.json): per model, the cells of every region
    and the certified fraction per region and per zone; the regions' definition; digests
    of the files it was made from (as task certificates)."""

    run_dir: str
    scene: str
    robot: str
    offset_mm: float
    angle_deg: float
    regions: list
    cells: dict
    fractions: dict
    seconds: float
    digests: dict = field(default_factory=dict)

    def to_json(self) -> dict:
        out = super().to_json()
        out["digest"] = _content_digest(out)
        return out

    def check_digests(self, current: dict, where: str = "WS.json") -> None:
        """Refuse them when made for other files (model, journal, scene, robot)."""
        check_digests(self.digests, current, where)

    def save(self, path: str | Path) -> None:
        import json

        write_atomic(path, json.dumps(self.to_json(), indent=1) + "\n")

    def text(self) -> str:
        lines = []
        for name, f in self.fractions.items():
            zones = ", ".join(f"{z} {100 * v:.1f}%" for z, v in f["zones"].items())
            cells = self.cells[name]
            good = sum(c["status"] == "certified" for c in cells)
            lines.append(f"{name} IK: {zones} of the workspace certified ({good} of "
                         f"{len(cells)} cells)")
        return "\n".join(lines)


def load_workspace(path: str | Path) -> WorkspaceResult:
    """Read and validate a WS.json (refused when it does not match its digest)."""
    from .fileio import Fields, load_json_object

    f = Fields(load_json_object(path), path)
    if f.string("digest") != _content_digest(f.data):
        raise f.error("digest", "the workspace certificates do not match their digest "
                      "(altered or damaged): certify the workspace again")
    regions = []
    for rf in f.mappings("regions", "regions", required=True):
        mats = {}
        for key, shape in (("center", (4, 4)), ("axes", (3, 3))):
            try:
                m = np.array(rf.data.get(key), dtype=float)
            except (TypeError, ValueError):
                m = np.zeros(0)
            if m.shape != shape or not np.isfinite(m).all():
                raise rf.error(key, f"must be a {shape[0]} x {shape[1]} matrix")
            mats[key] = m.tolist()
        regions.append({"name": rf.string("name"), "zone": rf.string("zone"),
                        "slot": int(rf.number("slot", low=-1, high=64)), **mats,
                        "half": rf.vector("half", 6, low=0, high=1).tolist()})
    cf = f.sub("cells")
    cells: dict[str, list[dict]] = {}
    for model in cf.data:
        rows = []
        for c in cf.mappings(model, "cells", required=True):
            if c.string("status") not in ("certified", "refused"):
                raise c.error("status", "must be 'certified' or 'refused'")
            lo, hi = c.vector("lo", 6, low=-1, high=1), c.vector("hi", 6, low=-1, high=1)
            if np.any(lo > hi):
                raise c.error("lo", "must not exceed hi")
            row = dict(c.data)
            if c.string("region") not in {r["name"] for r in regions}:
                raise c.error("region", f"names no region of the file ({row['region']!r})")
            if row["status"] == "certified":
                row["bound_pos_mm"] = c.number("bound_pos_mm", low=0)
                row["bound_ori_rad"] = c.number("bound_ori_rad", low=0)
                row["surplus_mm"] = c.number("surplus_mm", low=0)
            rows.append(row)
        cells[model] = rows
    digests = {}
    if f.has("digests"):
        df = f.sub("digests")
        digests = {k: df.string(k) for k in df.data}
    fractions = {m: _fractions(regions, rows) for m, rows in cells.items()}  # not trusted
    return WorkspaceResult(f.data.get("run_dir", ""), f.string("scene"), f.string("robot"),
                           f.number("offset_mm", low=0), f.number("angle_deg", low=0),
                           regions, cells, fractions, f.number("seconds", low=0), digests)


def _fractions(regions: list[dict], cells: list[dict]) -> dict:
    """The certified share of each region (cells' volumes) and its mean per zone."""
    per = {}
    for spec in regions:
        half = np.array(spec["half"])
        per[spec["name"]] = float(sum(
            Cell(c["region"], c["lo"], c["hi"], c["status"], [], 0.0, 0.0, 0.0, 0).volume(half)
            for c in cells if c["region"] == spec["name"] and c["status"] == "certified"))
    zones: dict[str, list] = {}
    for spec in regions:
        zones.setdefault(spec["zone"], []).append(per[spec["name"]])
    return {"regions": per, "zones": {z: float(np.mean(v)) for z, v in zones.items()}}


def region_of(spec: dict) -> Region:
    """A region of a WS.json (its geometry; tolerances and guides are the scene's)."""
    return Region(spec["name"], spec["zone"], spec["slot"], np.array(spec["center"]),
                  np.array(spec["half"]), np.array(spec["axes"]), 0.0, 0.0, ("", ""))


def cells_holding(ws: WorkspaceResult, model: str, poses: np.ndarray,
                  slot: int | None = None) -> list[dict | None]:
    """For each tool pose (n, 4, 4) of the base frame: the certified cell of ``model`` that
    holds it (in the regions of ``slot`` and of the zones' own workspaces; any region when
    None), or None."""
    out: list[dict | None] = [None] * len(poses)
    for spec in ws.regions:
        if slot is not None and spec["slot"] not in (slot, -1):
            continue  # another slot's cells left out other guides
        r = region_of(spec)
        cells = [c for c in ws.cells.get(model, []) if c["region"] == r.name and
                 c["status"] == "certified"]
        for i, u in enumerate(r.local(poses)):
            if out[i] is None:
                out[i] = next((c for c in cells if np.all(u >= np.array(c["lo"]) - 1e-9)
                               and np.all(u <= np.array(c["hi"]) + 1e-9)), None)
    return out


def certify_workspace(models: dict[str, DecomposedIK], robot: Robot, scene: Scene,
                      validation: list[Record], offset: float = OFFSET, angle: float = ANGLE,
                      run_dir: str = "", digests: dict | None = None,
                      progress: Callable[[int], None] | None = None) -> WorkspaceResult:
    """The region certificates of each named model over the scene's default workspace;
    ``progress(done)`` after each region."""
    t0 = time.perf_counter()
    regions = default_regions(scene, offset, angle) + scene_regions(scene)
    spec = [{"name": r.name, "zone": r.zone, "slot": r.slot, "center": r.center.tolist(),
             "axes": r.axes.tolist(), "half": r.half.tolist()} for r in regions]
    cells: dict[str, list[dict]] = {}
    fractions: dict[str, dict] = {}
    done = 0
    for name, model in models.items():
        cells[name] = []
        for r in regions:
            cells[name] += [c.to_json() for c in certify_region(model, robot, scene, r,
                                                                validation)]
            done += 1
            if progress is not None:
                progress(done)
        fractions[name] = _fractions(spec, cells[name])
    return WorkspaceResult(run_dir, scene.name, robot.name, offset / MM, angle / DEG, spec,
                           cells, fractions, time.perf_counter() - t0, dict(digests or {}))


def member_certificate(ws: WorkspaceResult, name: str, model: DecomposedIK, task: CardTask,
                       ) -> Certificate | None:
    """The certificate of ``task`` for the model ``name`` by membership: every waypoint in a
    certified cell of the workspace, solved, and its joint path continuous on one branch;
    its bound the largest of its cells'. None when it is not (certify it on its own)."""
    holding = cells_holding(ws, name, task.poses, task.slot)
    held = [c for c in holding if c is not None]
    if len(held) < len(holding) or any(
            c["bound_pos_mm"] > task.lateral_tol * 1e3 or c["bound_ori_rad"] > task.angular_tol
            for c in held):
        return None
    sol = model.solve(task.poses)
    q = sol.q
    step = float(np.abs(np.diff(q, axis=0)).max()) if len(q) > 1 else 0.0
    if not sol.ok.all() or step > MAX_JOINT_STEP or len(np.unique(sol.branch, axis=0)) > 1:
        return None
    figures = Figures(max(c["bound_pos_mm"] for c in held),
                      max(c["bound_ori_rad"] for c in held), task.lateral_tol * 1e3,
                      task.angular_tol, min(c["surplus_mm"] for c in held),
                      max_joint_step_rad=step,
                      cells=len({(c["region"], tuple(c["lo"])) for c in held}),
                      certified_by="workspace")
    return Certificate(task.name, name, "certified", (), figures, q)


def certified_map(ws: WorkspaceResult, model: str, bins: int = 21) -> tuple[list, np.ndarray]:
    """The certified fraction of each slot's region in ``bins`` slabs along its insertion
    line (the share of the slab's volume in certified cells): (region names, (regions,
    bins) array), for the report's map."""
    names, rows = [], []
    for spec in ws.regions:
        half = np.array(spec["half"])
        edges = np.linspace(-half[1], half[1], bins + 1)
        row = np.zeros(bins)
        for c in ws.cells.get(model, []):
            if c["region"] != spec["name"] or c["status"] != "certified":
                continue
            lo, hi = np.array(c["lo"]), np.array(c["hi"])
            rest = np.prod(np.delete(hi - lo, 1) / np.delete(2 * half, 1))
            overlap = np.clip(np.minimum(hi[1], edges[1:]) - np.maximum(lo[1], edges[:-1]),
                              0, None)
            row += rest * overlap / np.diff(edges)
        names.append(spec["name"])
        rows.append(np.clip(row, 0, 1))
    return names, np.array(rows)
