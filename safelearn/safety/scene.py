"""Scene files: the module around the arm, the card rack, the tool, risk zones.

Everything is in the module frame (m, rad inside; mm/deg in the file). The
robot's DH frame 0 sits at ``base`` in the module. The rack is described by
parameters and expanded into boxes (back panel, side walls, top and bottom
plates, one guide plate between neighbouring slots), named ``rack_*``; its card
slots give the insert/extract tasks.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import InputError, SafelearnError
from ..fileio import Fields, load_yaml_mapping, resolve_named
from ..resources import data_dir
from ..robot import DEG, MM, Robot, rpy_matrix
from .meshes import load_mesh_parts
from .scene_parts import (
    NO_TASKS,
    DriftPrior,
    Rack,
    RiskZone,
    Shape,
    TaskSpec,
    ZoneWorkspace,
    shape_bounds,
)

#: Folder of the shipped scene files (``--scene NAME`` looks here).
SCENES_DIR = data_dir("scenes")
OBSTACLE_SHAPES = ("box", "cylinder", "capsule", "sphere", "mesh")
TOOL_SHAPES = ("box", "cylinder", "capsule", "sphere")
#: every key a scene file may hold, by section (docs/scenes.md documents each one; a test
#: holds the two to the same keys); ``shape`` is any shape of ``tool.shapes`` or
#: ``obstacles``, with its kind's own size keys in ``shape:<kind>``
SCENE_KEYS: dict[str, frozenset[str]] = {
    "scene": frozenset({"name", "description", "base", "margin_mm", "drift_prior", "tool",
                        "obstacles", "rack", "risk_zones", "home_deg", "tasks"}),
    "base": frozenset({"xyz_mm", "rpy_deg"}),
    "drift_prior": frozenset({"encoder_deg", "twist_deg", "length_mm", "transmission_deg",
                              "tool_mm", "sigmas", "measurement_mm", "measurement_mrad"}),
    "tool": frozenset({"tcp_mm", "shapes"}),
    "shape": frozenset({"name", "shape", "xyz_mm", "rpy_deg"}),
    "shape:box": frozenset({"size_mm"}),
    "shape:sphere": frozenset({"radius_mm"}),
    "shape:cylinder": frozenset({"radius_mm", "length_mm"}),
    "shape:capsule": frozenset({"radius_mm", "length_mm"}),
    "shape:mesh": frozenset({"file", "scale"}),
    "rack": frozenset({"front_mm", "slots", "pitch_mm", "card_mm", "clearance_mm", "depth_mm",
                       "height_mm", "wall_mm", "geometry"}),
    "tasks": frozenset({"depth_mm", "margin_mm", "lateral_tol_mm", "angular_tol_deg",
                        "card_side"}),
    "risk_zones": frozenset({"name", "obstacles", "margin_mm", "workspace"}),
    "workspace": frozenset({"xyz_mm", "size_mm", "rpy_deg", "cone_deg"}),
}


@dataclass(frozen=True, eq=False)
class Scene:
    """A validated scene. Obstacles are in the module frame; ``base`` (4, 4) is the pose
    of the robot's DH frame 0 in it; tool shapes are in DH frame 6; ``tcp`` (3,) m is
    the tool point in DH frame 6 (the nominal tool of the mission); ``homes`` robot name
    -> (6,) rad: the rest pose campaigns start and end at, per robot (a robot not listed
    uses its own)."""

    name: str
    base: np.ndarray
    margin: float
    obstacles: tuple[Shape, ...]
    tool_shapes: tuple[Shape, ...]
    tcp: np.ndarray
    risk_zones: tuple[RiskZone, ...]
    prior: DriftPrior
    rack: Rack | None
    homes: dict = field(default_factory=dict)
    tasks: TaskSpec = NO_TASKS
    source: Path | None = None
    digest: str = ""

    @property
    def has_tasks(self) -> bool:
        """Whether the scene has card tasks to certify (a rack with tasks)."""
        return self.rack is not None and self.tasks is not NO_TASKS

    def home_for(self, robot_name: str) -> np.ndarray | None:
        """The scene's rest pose for this robot, or None (use the robot's own)."""
        return self.homes.get(robot_name)

    def mission_robot(self, robot: Robot) -> Robot:
        """The nominal robot as this scene's mission uses it: the scene's tool point and
        its home pose for that robot (the robot's own where the scene lists none)."""
        home = self.home_for(robot.name)
        home = robot.home if home is None else np.asarray(home, float)
        if not robot.within_limits(home)[0]:
            raise InputError(self.source or self.name, "home_deg",
                             f"the home pose of {robot.name!r} is outside its hardware limits")
        return robot.replace(tool=self.tcp.copy(), home=home)

    def check_tool(self, tool: np.ndarray, what: str) -> None:
        """Refuse (one line) a tool point (3,) m that is not this scene's: ``what`` (a
        model, say) was made with another tool, 10 mm or more from the scene's (TOOL_MATCH_M;
        closer, it is the same tool drifted)."""
        tool = np.asarray(tool, float)
        if np.abs(tool - self.tcp).max() >= TOOL_MATCH_M:
            raise SafelearnError(f"scene {self.name} holds its tool at {tool_text(self.tcp)}, "
                                 f"but {what} was made for {tool_text(tool)}")

    def margin_of(self, obstacle: str) -> float:
        """Required clearance to an obstacle: the global margin or its risk zone's."""
        m = self.margin
        for z in self.risk_zones:
            if obstacle in z.obstacles:
                m = max(m, z.margin)
        return m


def resolve_scene_path(name_or_path: str | Path) -> Path:
    """``station_rack`` -> scenes/station_rack.yaml; an existing path is used as is."""
    return resolve_named(name_or_path, SCENES_DIR, "scene")


def _shapes(item: object, path: Path, where: str, kinds: tuple[str, ...] = OBSTACLE_SHAPES,
            ) -> list[Shape]:
    """The shape of one entry (a mesh file of several named bodies: one per body)."""
    if not isinstance(item, dict):
        raise InputError(path, where, "must be a mapping")
    s = Fields(item, path, f"{where}.")
    kind = s.string("shape")
    if kind not in kinds:
        raise s.error("shape", f"unknown shape {kind!r}; expected one of {list(kinds)}")
    s.check_keys(set(SCENE_KEYS["shape"] | SCENE_KEYS[f"shape:{kind}"]))
    pose = np.eye(4)
    pose[:3, :3] = rpy_matrix(s.vector("rpy_deg", 3, [0, 0, 0], low=-360, high=360) * DEG)
    pose[:3, 3] = s.vector("xyz_mm", 3, [0, 0, 0], low=-1e5, high=1e5) * MM
    name = s.string("name")
    if kind == "mesh":
        parts = load_mesh_parts(s.string("file"), path, f"{where}.file",
                                s.number("scale", low=1e-6, high=1e6) if s.has("scale")
                                else None)
        return [Shape(name if part is None else f"{name}_{part}", "mesh",
                      tuple(float(x) for x in m.extent), pose, m) for part, m in parts]
    return [_primitive(s, kind, name, pose)]


def _primitive(s: Fields, kind: str, name: str, pose: np.ndarray) -> Shape:
    if kind == "box":
        size = tuple(s.vector("size_mm", 3, low=0.1, high=1e5) * MM)
    elif kind == "sphere":
        size = (s.number("radius_mm", low=0.1, high=1e5) * MM,)
    else:
        size = (s.number("radius_mm", low=0.1, high=1e5) * MM,
                s.number("length_mm", low=0.0, high=1e5) * MM)
    return Shape(name, kind, size, pose)


# m: a tool point this far from another is another tool (a gripper against the bare
# flange: 120 mm); closer, it is the same tool drifted (a real tool point, as a
# deformation's tool_mm gives it, is a few mm from the nominal one a model records)
TOOL_MATCH_M = 0.01


def tool_text(tool: np.ndarray) -> str:
    """A tool point (3,) m in words: '(0, 0, 120) mm from the flange'."""
    mm = ", ".join(f"{x * 1e3:.6g}" for x in np.asarray(tool, float))
    return f"({mm}) mm" + (": the flange" if not np.any(tool) else " from the flange")


def as_scene(scene: Scene | str | Path) -> Scene:
    """A scene, or the scene file (a shipped name or a YAML path) loaded: what every use
    case of the API takes."""
    return scene if isinstance(scene, Scene) else load_scene(scene)


def load_scene(name_or_path: str | Path) -> Scene:
    """Read and validate a scene YAML (docs/scenes.md; scenes/station_rack.yaml is an
    example)."""
    path = resolve_scene_path(name_or_path)
    data = load_yaml_mapping(path)
    f = Fields(data, path)
    f.check_keys(set(SCENE_KEYS["scene"]))
    homes = _read_homes(f)
    base = _read_base(f)
    margin = f.number("margin_mm", 10.0, low=0.0, high=1000.0) * MM
    prior = _read_prior(f)
    t = f.sub("tool")
    assert t is not None  # required: sub raises when it is missing
    t.check_keys(set(SCENE_KEYS["tool"]))
    tcp = t.vector("tcp_mm", 3, low=-2000, high=2000) * MM
    tool_raw = t.data.get("shapes") or []
    if not isinstance(tool_raw, list):
        raise t.error("shapes", "must be a list of shapes")
    tool_shapes = tuple(sh for i, x in enumerate(tool_raw)
                        for sh in _shapes(x, path, f"tool.shapes[{i}]", TOOL_SHAPES))
    raw = f.data.get("obstacles") or []
    if not isinstance(raw, list):
        raise f.error("obstacles", "must be a list of shapes")
    obstacles = [sh for i, x in enumerate(raw) for sh in _shapes(x, path, f"obstacles[{i}]")]
    rack = _read_rack(f, obstacles)
    tasks = _read_tasks(f, rack, tool_shapes, tcp)
    names = [o.name for o in obstacles]
    dup = {n for n in names if names.count(n) > 1}
    if dup:
        raise f.error("obstacles", f"duplicate obstacle names {sorted(dup)}")
    zones = _read_zones(f, names, tasks)
    digest = _scene_digest(path, obstacles)
    return Scene(name=f.string("name"), base=base, margin=margin, obstacles=tuple(obstacles),
                 tool_shapes=tool_shapes, tcp=tcp, risk_zones=tuple(zones), prior=prior,
                 rack=rack, homes=homes, tasks=tasks, source=path, digest=digest)


def _read_homes(f: Fields) -> dict[str, np.ndarray]:
    """``home_deg``: robot name -> its rest pose (6,) rad (empty where the file has none)."""
    homes = {}
    hf = f.sub("home_deg", required=False)
    if hf is not None:  # robot name -> joint vector in deg
        for name in hf.data:
            homes[str(name)] = hf.vector(str(name), 6, low=-720, high=720) * DEG
    return homes


def _read_base(f: Fields) -> np.ndarray:
    """``base``: the pose (4, 4) of the robot's DH frame 0 in the module (m); identity
    where the file has none."""
    base = np.eye(4)
    b = f.sub("base", required=False)
    if b is not None:
        b.check_keys(set(SCENE_KEYS["base"]))
        base[:3, :3] = rpy_matrix(b.vector("rpy_deg", 3, [0, 0, 0], low=-360, high=360) * DEG)
        base[:3, 3] = b.vector("xyz_mm", 3, [0, 0, 0], low=-1e5, high=1e5) * MM
    return base


def _read_prior(f: Fields) -> DriftPrior:
    """``drift_prior`` in rad and m (the defaults where the file has none)."""
    prior = DriftPrior()
    p = f.sub("drift_prior", required=False)
    if p is not None:
        p.check_keys(set(SCENE_KEYS["drift_prior"]))
        prior = DriftPrior(encoder=p.number("encoder_deg", 0.5, low=0, high=10) * DEG,
                           twist=p.number("twist_deg", 0.3, low=0, high=10) * DEG,
                           length=p.number("length_mm", 2.0, low=0, high=100) * MM,
                           transmission=p.number("transmission_deg", 0.15, low=0, high=10) * DEG,
                           tool=p.number("tool_mm", 2.0, low=0, high=100) * MM,
                           sigmas=p.number("sigmas", 3.0, low=0, high=10),
                           measurement=p.number("measurement_mm", 0.1, low=0, high=100) * MM,
                           measurement_rad=p.number("measurement_mrad", 0.1, low=0,
                                                    high=100) * 1e-3)
    return prior


def _read_rack(f: Fields, obstacles: list[Shape]) -> Rack | None:
    """``rack`` (None where the file has none). With ``geometry: boxes`` its boxes are
    appended to ``obstacles`` (in place); with ``obstacles`` its guides must be among them."""
    r = f.sub("rack", required=False)
    if r is None:
        return None
    r.check_keys(set(SCENE_KEYS["rack"]))
    slots = r.number("slots", low=1, high=64)
    if slots != int(slots):
        raise r.error("slots", "must be an integer")
    card = tuple(r.vector("card_mm", 3, low=0.1, high=2000) * MM)
    rack = Rack(front=r.vector("front_mm", 3, low=-1e5, high=1e5) * MM, slots=int(slots),
                pitch=r.number("pitch_mm", low=0.1, high=1000) * MM, card=card,
                clearance=r.number("clearance_mm", low=0.0, high=100) * MM,
                depth=r.number("depth_mm", low=1, high=2000) * MM,
                height=r.number("height_mm", low=1, high=2000) * MM,
                wall=r.number("wall_mm", 10, low=0.5, high=200) * MM)
    if rack.slot_width >= rack.pitch:
        raise r.error("pitch_mm", "slot pitch must exceed the slot width (card + 2 clearance)")
    if card[1] > rack.depth or card[2] > rack.height:
        raise r.error("card_mm", "the card must fit the rack's depth and height")
    geometry = r.string("geometry", "boxes")
    if geometry not in ("boxes", "obstacles"):
        raise r.error("geometry", "must be 'boxes' (the rack drawn from these figures) or "
                      "'obstacles' (its parts are among the obstacles, named rack_*)")
    if geometry == "boxes":
        obstacles += rack.boxes()
    else:
        _check_rack_parts(r, rack, obstacles)
    return rack


def _check_rack_parts(r: Fields, rack: Rack, obstacles: list[Shape]) -> None:
    """A CAD rack: the guides a card task may touch must be among the ``obstacles`` by
    their names, boxes or meshes within half the clearance (m) of the rack's figures."""
    have = {o.name for o in obstacles}
    need = [b.name for b in rack.boxes() if b.name.startswith("rack_guide_")]
    missing = [n for n in need if n not in have]
    if missing:
        raise r.error("geometry", f"the rack's parts come from the obstacles, but "
                      f"{', '.join(missing[:3])}{' ...' if len(missing) > 3 else ''} "
                      f"(the guides beside the {rack.slots} slots) are not among them")
    # a card task is not checked against its slot's guides: they must be where the
    # rack's figures (which place the tasks) put them
    by_name = {o.name: o for o in obstacles}
    for b in rack.boxes():
        if b.name in need:
            if by_name[b.name].kind not in ("box", "mesh"):
                raise r.error("geometry", f"obstacle {b.name} must be a box or a mesh "
                              "(a guide of the rack)")
            lo, hi = shape_bounds(by_name[b.name])
            want_lo, want_hi = shape_bounds(b)
            off = float(max(np.abs(lo - want_lo).max(), np.abs(hi - want_hi).max()))
            if off > rack.clearance / 2:
                raise r.error("geometry", f"obstacle {b.name} is {off / MM:.3g} mm "
                              "from where the rack's figures (front_mm, pitch_mm, "
                              "card_mm, clearance_mm, ...) put that guide: the slots' "
                              "tasks would not match the rack")


def _read_tasks(f: Fields, rack: Rack | None, tool_shapes: tuple[Shape, ...],
                tcp: np.ndarray) -> TaskSpec:
    """``tasks``: the card tasks' depth, margin and tolerances (m, rad; NO_TASKS where the
    file has none); the tolerances default to what the slot's clearance leaves at the card
    tool's front edge (``tcp`` (3,) m, the tool point)."""
    tasks = NO_TASKS
    tf = f.sub("tasks", required=False)
    if tf is not None:
        if rack is None:
            raise f.error("tasks", "card tasks need a rack")
        tf.check_keys(set(SCENE_KEYS["tasks"]))
        card_tool = next((t for t in tool_shapes if t.name == "card"), None)
        if card_tool is None:
            raise f.error("tasks", "card tasks need a tool shape named 'card'")
        lever = float(card_tool.pose[2, 3] + card_tool.size[2] / 2 - tcp[2])
        lat = tf.number("lateral_tol_mm", rack.clearance / 2 / MM, low=0, high=100) * MM
        ang = tf.number("angular_tol_deg", np.degrees((rack.clearance - lat) / lever),
                        low=0, high=10) * DEG
        if lat + ang * lever > rack.clearance + 1e-12:
            raise tf.error("lateral_tol_mm", "lateral + angular tolerance at the card's front "
                           f"edge exceed the slot clearance ({rack.clearance / MM} mm)")
        side = tf.number("card_side", 1, low=-1, high=1)
        if side not in (-1, 1):
            raise tf.error("card_side", "must be 1 or -1")
        tasks = TaskSpec(depth=tf.number("depth_mm", low=1, high=rack.depth / MM) * MM,
                         margin=tf.number("margin_mm", 2, low=0, high=100) * MM,
                         lateral_tol=lat, angular_tol=ang, card_side=int(side))
    return tasks


def _read_zones(f: Fields, names: list[str], tasks: TaskSpec) -> list[RiskZone]:
    """``risk_zones``: each zone's obstacles (of ``names``, a trailing * a prefix), margin
    (m) and optional workspace (which needs the card tasks' tolerances)."""
    zones: list[RiskZone] = []
    for zf in f.mappings("risk_zones", "zones"):
        zf.check_keys(set(SCENE_KEYS["risk_zones"]))
        members = zf.data.get("obstacles")
        if not isinstance(members, list) or not all(isinstance(m, str) for m in members):
            raise zf.error("obstacles", "must be a list of obstacle names (a trailing * matches "
                           "a prefix)")
        chosen = []
        for m in members:
            hits = [n for n in names if (n.startswith(m[:-1]) if m.endswith("*") else n == m)]
            if not hits:
                raise zf.error("obstacles", f"{m!r} matches no obstacle")
            chosen += hits
        zname = zf.string("name")
        if zname in {z.name for z in zones} or zname in ("self", "other obstacles"):
            raise zf.error("name", f"{zname!r} is taken (zone names are unique, and 'self' "
                           "and 'other obstacles' name the rest of the scene in reports)")
        ws = None
        wf = zf.sub("workspace", required=False)
        if wf is not None:
            if tasks is NO_TASKS:
                raise wf.error("xyz_mm", "a zone's workspace takes the card tasks' "
                               "tolerances: the scene needs a rack with tasks")
            wf.check_keys(set(SCENE_KEYS["workspace"]))
            center = np.eye(4)
            center[:3, :3] = rpy_matrix(wf.vector("rpy_deg", 3, low=-360, high=360) * DEG)
            center[:3, 3] = wf.vector("xyz_mm", 3, low=-1e5, high=1e5) * MM
            ws = ZoneWorkspace(center, wf.vector("size_mm", 3, low=0.0, high=2000) * MM,
                               wf.number("cone_deg", 0.0, low=0.0, high=10.0) * DEG)
        zones.append(RiskZone(zname, tuple(chosen),
                              zf.number("margin_mm", low=0.0, high=1000.0) * MM, ws))
    return zones


def scene_differences(a: Scene, b: Scene) -> list[str]:
    """What differs between scenes ``a`` and ``b`` ([] when they are the same scene, by
    digest): the top-level keys of their files whose values differ (``obstacles``,
    ``rack``, ``prior``, ...), or that their meshes' triangles differ; a scene without a
    file is compared by its digest alone."""
    if a.digest == b.digest:
        return []
    if a.source is None or b.source is None:
        return ["the scenes differ (one has no file to compare)"]
    da, db = load_yaml_mapping(a.source), load_yaml_mapping(b.source)
    keys = [k for k in sorted(SCENE_KEYS["scene"]) if k != "name" and da.get(k) != db.get(k)]
    return keys or ["the triangles of their mesh files"]


def _scene_digest(path: Path, obstacles: list[Shape]) -> str:
    """sha256 of the scene file and of its meshes' triangles (a mesh file changed is
    another scene)."""
    h = hashlib.sha256(path.read_bytes())
    for o in obstacles:  # a mesh file changed is another scene
        if o.mesh is not None:
            h.update(np.ascontiguousarray(o.mesh.vertices).tobytes())
            h.update(np.ascontiguousarray(o.mesh.faces).tobytes())
    return h.hexdigest()
