"""Mesh obstacles: triangle meshes from CAD files (STL, OBJ, PLY, GLB) through trimesh.

A scene obstacle ``{shape: mesh, file: PATH, scale: S}`` is read here (the path relative
to the scene file; the file's coordinates are millimetres times ``scale``, so a mesh
drawn in metres takes ``scale: 1000``; without ``scale``, the units the file states (a GLB
is in metres) give it, and a file that states none is read as millimetres), checked
(readable, triangles, finite, a size between MIN_EXTENT and MAX_EXTENT, which catches a
wrong unit; a file that states no units and has no ``scale`` must be at least
UNSTATED_MIN_EXTENT across read as millimetres: a panel drawn in metres would be a few
millimetres; a ``scale`` that contradicts the file's units is refused), and kept as
vertices and faces in metres. A file holding several named bodies (a GLB scene, an OBJ with objects)
gives one obstacle per body, named ``<name>_<body>``: a CAD rack exported with its parts
named ``back``, ``guide_3``, ... becomes the obstacles ``rack_back``, ``rack_guide_3``.

coal measures distances to a mesh's surface: a body wholly inside a closed mesh would be
at a positive distance. For a watertight mesh the collision model therefore also asks
whether a body's centre lies inside (the generalised winding number, :func:`winding`),
and counts that as contact.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ..errors import InputError
from ..robot import MM

if TYPE_CHECKING:
    import trimesh

MESH_SUFFIXES = (".stl", ".obj", ".ply", ".glb", ".gltf", ".off")
MIN_EXTENT = 1.0 * MM  # m: a mesh smaller than this is in other units than assumed
#: m: without a scale or units in the file, a mesh smaller than this read as millimetres is
#: taken to be drawn in other units (a 1.5 m panel drawn in metres reads 1.5 mm)
UNSTATED_MIN_EXTENT = 20.0 * MM
#: millimetres per unit, for the units trimesh reads from a file
UNIT_MM = {"meters": 1000.0, "meter": 1000.0, "m": 1000.0, "millimeters": 1.0,
           "millimeter": 1.0, "mm": 1.0, "centimeters": 10.0, "cm": 10.0, "inches": 25.4,
           "inch": 25.4, "in": 25.4}
MAX_EXTENT = 50.0  # m
MAX_FACES = 200_000


@dataclass(frozen=True, eq=False)
class Mesh:
    """A triangle mesh in its obstacle's frame: ``vertices`` (V, 3) m, ``faces`` (F, 3)
    vertex indices; ``watertight``: closed and consistently oriented (a solid whose
    inside counts as contact); ``source``: the file it came from."""

    vertices: np.ndarray = field(repr=False)
    faces: np.ndarray = field(repr=False)
    watertight: bool
    source: str

    @property
    def extent(self) -> np.ndarray:
        """Size of its axis-aligned bounding box (3,) m."""
        return self.vertices.max(axis=0) - self.vertices.min(axis=0)


def winding(mesh: Mesh, points: np.ndarray) -> np.ndarray:
    """Generalised winding number of a closed mesh at ``points`` (n, 3) (in the mesh's
    frame): about 1 inside, 0 outside (the solid angles of the triangles seen from the
    point, over 4 pi; Jacobson et al. 2013). -> (n,)"""
    points = np.asarray(points, float).reshape(-1, 3)
    tri = mesh.vertices[mesh.faces]  # (F, 3, 3)
    out = np.empty(len(points))
    for i, p in enumerate(points):
        a, b, c = (tri[:, k] - p for k in range(3))
        la, lb, lc = (np.linalg.norm(x, axis=1) for x in (a, b, c))
        det = np.einsum("ij,ij->i", a, np.cross(b, c))
        den = (la * lb * lc + np.einsum("ij,ij->i", a, b) * lc
               + np.einsum("ij,ij->i", b, c) * la + np.einsum("ij,ij->i", c, a) * lb)
        out[i] = np.sum(2 * np.arctan2(det, den)) / (4 * np.pi)
    return out


def _checked(m: trimesh.Trimesh, path: Path, where: str, scale: float, label: str) -> Mesh:
    """A trimesh.Trimesh checked and turned into a Mesh in metres (errors name the scene
    file ``path`` and its entry ``where``)."""
    v = np.asarray(m.vertices, float) * scale * MM
    f = np.asarray(m.faces, np.int64)
    if len(f) == 0 or len(v) < 3:
        raise InputError(path, where, f"{label} holds no triangles")
    if not np.isfinite(v).all():
        raise InputError(path, where, f"{label} has vertices that are not finite")
    if len(f) > MAX_FACES:
        raise InputError(path, where, f"{label} has {len(f)} triangles (at most {MAX_FACES}: "
                         "simplify it)")
    size = float((v.max(axis=0) - v.min(axis=0)).max())
    if size < MIN_EXTENT:
        raise InputError(path, where, f"{label} is {size / MM:.3g} mm across with scale "
                         f"{scale:g} (coordinates read as mm x scale): drawn in metres? set "
                         "scale: 1000")
    if size > MAX_EXTENT:
        raise InputError(path, where, f"{label} is {size:.3g} m across with scale {scale:g} "
                         "(coordinates read as mm x scale): drawn in other units? set scale")
    return Mesh(v, f, bool(m.is_watertight and m.is_winding_consistent), str(label))


def load_mesh_parts(file: str, scene_file: Path, where: str, scale: float | None = None,
                    ) -> list[tuple[str | None, Mesh]]:
    """The bodies of a mesh file ``file`` (relative to the scene file's folder; errors
    name ``scene_file`` and its entry ``where``), its coordinates millimetres times
    ``scale`` (None: from the units the file states, else millimetres): [(None, mesh)]
    for a single body, [(body name, mesh), ...] for a file of named bodies (each placed
    where the file puts it). Every failure is an InputError naming the file."""
    import trimesh

    path = Path(file) if Path(file).is_absolute() else Path(scene_file).parent / file
    if path.suffix.lower() not in MESH_SUFFIXES:
        raise InputError(scene_file, where, f"mesh file {file!r}: expected one of "
                         f"{', '.join(MESH_SUFFIXES)}")
    if not path.is_file():
        raise InputError(scene_file, where, f"mesh file {file!r} not found (looked for {path})")
    try:
        loaded = trimesh.load(path, process=True)
    except Exception as exc:  # noqa: BLE001 - trimesh raises many kinds: one line for all
        raise InputError(scene_file, where, f"mesh file {file!r} cannot be read: "
                         f"{str(exc).splitlines()[0] if str(exc) else type(exc).__name__}"
                         ) from None
    scale, stated = _scale(loaded, scale, scene_file, where, file)
    if isinstance(loaded, trimesh.Scene):
        parts: list[tuple[str | None, Mesh]] = []
        for node in loaded.graph.nodes_geometry:
            T, gname = loaded.graph[node]
            g = loaded.geometry[gname]
            if not isinstance(g, trimesh.Trimesh):
                continue
            parts.append((str(node), _checked(g.copy().apply_transform(T), scene_file, where, scale,
                                              f"body {node!r} of {file!r}")))
        if not parts:
            raise InputError(scene_file, where, f"mesh file {file!r} holds no triangle mesh")
        names = [n for n, _ in parts]
        if len(set(names)) != len(names):
            raise InputError(scene_file, where, f"mesh file {file!r} names two bodies alike")
        _looks_like_mm(parts, stated, scene_file, where, file)
        return parts if len(parts) > 1 else [(None, parts[0][1])]
    if not isinstance(loaded, trimesh.Trimesh):
        raise InputError(scene_file, where, f"mesh file {file!r} holds no triangle mesh")
    one: list[tuple[str | None, Mesh]] = [
        (None, _checked(loaded, scene_file, where, scale, f"mesh {file!r}"))]
    _looks_like_mm(one, stated, scene_file, where, file)
    return one


def _looks_like_mm(parts: list[tuple[str | None, Mesh]], stated: bool, scene_file: Path,
                   where: str, file: str) -> None:
    """A file that states no units, read as millimetres without a scale, must be at least
    UNSTATED_MIN_EXTENT across as a whole (its bodies together): a panel drawn in metres
    would read a few millimetres."""
    if stated:
        return
    v = np.vstack([m.vertices for _, m in parts])
    size = float((v.max(axis=0) - v.min(axis=0)).max())
    if size < UNSTATED_MIN_EXTENT:
        raise InputError(scene_file, where, f"mesh file {file!r} is {size / MM:.3g} mm across "
                         "if its numbers are millimetres, and it states no units: drawn in "
                         "metres? set scale: 1000 (or scale: 1 if it really is that small)")


def _scale(loaded: object, scale: float | None, scene_file: Path, where: str,
           file: str) -> tuple[float, bool]:
    """The millimetres per unit of a loaded mesh file: the scene's ``scale``, checked
    against the units the file states; else those units; else 1 (millimetres, not
    stated). -> (scale, stated)."""
    units = getattr(loaded, "units", None)
    per = UNIT_MM.get(str(units).lower()) if units else None
    if units and per is None and scale is None:
        raise InputError(scene_file, where, f"mesh file {file!r} states its units as "
                         f"{units!r}, which are not known: give scale (millimetres per unit)")
    if scale is None:
        return (per, True) if per is not None else (1.0, False)
    if per is not None and abs(scale - per) > 1e-9 * per:
        raise InputError(scene_file, where, f"mesh file {file!r} states its units as {units} "
                         f"({per:g} mm each) but the scene's scale is {scale:g}: set scale: "
                         f"{per:g}, or leave it out")
    return scale, True


def export_shapes(shapes: list, path: str | Path, prefix: str = "") -> Path:
    """Write box shapes (scene.Shape, module frame) as one mesh file of named bodies (GLB:
    metres, so a scene reads it with ``scale: 1000``), each body named after its shape
    without ``prefix``: how the shipped CAD rack was made from the box rack
    (scripts/make_rack_mesh.py)."""
    import trimesh

    out = trimesh.Scene()
    for sh in shapes:
        if sh.kind != "box":
            raise ValueError(f"only boxes are exported, not {sh.kind} ({sh.name})")
        name = sh.name.removeprefix(prefix)
        out.add_geometry(trimesh.creation.box(extents=sh.size, transform=sh.pose),
                         node_name=name, geom_name=name)
    path = Path(path)
    out.export(path)
    return path
