"""The certified workspace of a run: every region of a scene certified for each model
(``certify_workspace``), the WS.json it writes (``WorkspaceResult``, read and validated by
``load_workspace``), and what it says of given poses and tasks (``cells_holding``,
``member_certificate``, ``certified_map``)."""


from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .certificates import (
    MAX_JOINT_STEP,
    Certificate,
    Figures,
    _content_digest,
    check_digests,
)
from .fileio import JsonResult, write_atomic
from .learners import DecomposedIK
from .records import Record
from .regions import (
    ANGLE,
    OFFSET,
    Cell,
    Region,
    certify_region,
    default_regions,
    scene_regions,
)
from .robot import DEG, MM, Robot
from .safety.scene import Scene
from .tasks import CardTask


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
