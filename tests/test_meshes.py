"""Mesh obstacles: read and checked from CAD files, measured by fcl as trimesh measures
them, solids whose inside is contact, and refused in one line when wrong."""

import numpy as np
import pytest
import trimesh
import yaml
from conftest import ROOT

from safelearn.cli import main
from safelearn.errors import InputError
from safelearn.safety.collision import CollisionModel
from safelearn.safety.meshes import Mesh, load_mesh_parts, winding
from safelearn.safety.scene import load_scene

BASE = yaml.safe_load((ROOT / "scenes" / "station_rack.yaml").read_text())


def _scene(tmp_path, obstacles, rack=None, name="meshes"):
    spec = {k: v for k, v in BASE.items() if k not in ("rack", "tasks", "risk_zones")}
    spec["name"] = name
    spec["obstacles"] = obstacles
    if rack is not None:
        spec["rack"] = rack
    path = tmp_path / f"{name}.yaml"
    path.write_text(yaml.safe_dump(spec))
    return path


def _mesh(m: trimesh.Trimesh) -> Mesh:
    return Mesh(np.asarray(m.vertices, float), np.asarray(m.faces), bool(m.is_watertight), "t")


def test_coal_distance_to_a_mesh_is_trimeshs(rng):
    """A sphere against a torus-like mesh (non-convex): coal's distance on the mesh's BVH
    (the collision model's, safety/coal_pairs.py) equals the distance trimesh finds to the
    nearest surface point, minus the radius."""
    import coal

    from safelearn.safety.coal_pairs import coal_geometry

    m = trimesh.creation.annulus(r_min=0.1, r_max=0.25, height=0.08)
    bvh = coal_geometry("mesh", (), _mesh(m))
    r = 0.02
    sphere = coal.Sphere(r)
    points = rng.uniform(-0.5, 0.5, (40, 3))
    near, dist, _ = trimesh.proximity.closest_point_naive(m, points)
    assert np.allclose(np.linalg.norm(points - near, axis=1), dist)
    want = dist - r
    at = coal.Transform3s(np.eye(3), np.zeros(3))
    checked = 0
    for p, w in zip(points, want, strict=True):
        if w <= 1e-3:
            continue  # touching
        got = coal.distance(sphere, coal.Transform3s(np.eye(3), p), bvh, at,
                            coal.DistanceRequest(), coal.DistanceResult())
        assert got == pytest.approx(w, abs=1e-6)
        checked += 1
    assert checked > 20


def test_winding_number_tells_inside_from_outside(rng):
    m = _mesh(trimesh.creation.icosphere(subdivisions=3, radius=0.3))
    p = rng.uniform(-0.5, 0.5, (300, 3))
    r = np.linalg.norm(p, axis=1)
    w = winding(m, p)
    far = np.abs(r - 0.3) > 0.01  # the tessellation is within 4 mm of the sphere
    assert np.allclose(w[far], (r[far] < 0.3).astype(float), atol=1e-6)


def test_a_body_inside_a_closed_mesh_touches_it(tmp_path, puma):
    """fcl measures to the surface; a closed mesh is a solid: a configuration whose body
    lies wholly inside one is in contact (clearance 0), as inside the box it replaces;
    an open mesh (a sheet) has no inside."""
    q = np.radians([[-40, -150, -30, -20, 10, -10]])
    model = CollisionModel(puma.replace(tool=np.array(BASE["tool"]["tcp_mm"]) * 1e-3),
                           load_scene(_scene(tmp_path, [])))
    card = [i for i, b in enumerate(model.bodies) if b.name == "tool_card"][0]
    centre = model.body_poses(q)[0, card, :3, 3] * 1e3  # the card's centre, mm
    solid = trimesh.creation.box(extents=(600, 600, 600))
    solid.export(tmp_path / "solid.stl")
    sheet = trimesh.creation.box(extents=(600, 600, 600))
    sheet.update_faces(np.arange(len(sheet.faces)) > 1)  # one side open
    sheet.export(tmp_path / "sheet.stl")
    out = {}
    for name in ("solid", "sheet"):
        scene = load_scene(_scene(tmp_path, [{"name": name, "shape": "mesh",
                                              "file": f"{name}.stl",
                                              "xyz_mm": [float(x) for x in centre]}], name=name))
        assert scene.obstacles[0].mesh.watertight == (name == "solid")
        cm = CollisionModel(puma.replace(tool=scene.tcp), scene, self_collision=False)
        card = [i for i, b in enumerate(cm.bodies) if b.name == "tool_card"]
        out[name] = cm.clearance(q, bodies=card)[0]
    assert out["solid"] == 0.0 and out["sheet"] > 0.05
    inverted = trimesh.creation.box(extents=(600, 600, 600))  # faces turned inwards
    inverted.invert()
    inverted.export(tmp_path / "inverted.stl")
    scene = load_scene(_scene(tmp_path, [{"name": "inverted", "shape": "mesh",
                                          "file": "inverted.stl",
                                          "xyz_mm": [float(x) for x in centre]}],
                              name="inverted"))
    cm = CollisionModel(puma.replace(tool=scene.tcp), scene, self_collision=False)
    assert cm.clearance(q, bodies=[card])[0] == 0.0


def test_named_bodies_become_obstacles_and_the_cad_rack_is_the_box_rack(puma, rng):
    """The shipped CAD rack (a GLB of named bodies) gives the obstacles rack_back, ...,
    rack_guide_8 and every surplus of the box rack to within the float32 it is stored in."""
    boxes, cad = load_scene("station_rack"), load_scene("station_rack_cad")
    assert sorted(o.name for o in boxes.obstacles) == sorted(o.name for o in cad.obstacles)
    assert {o.kind for o in cad.obstacles if o.name.startswith("rack_")} == {"mesh"}
    assert cad.digest != boxes.digest
    robot = puma.replace(tool=boxes.tcp)
    q = rng.uniform(robot.ws_lower, robot.ws_upper, (400, 6))
    a = CollisionModel(robot, boxes).surplus(q)
    b = CollisionModel(robot, cad).surplus(q)
    assert (a < 0).any() and np.abs(a - b).max() < 2e-6


def test_a_mesh_file_changed_is_another_scene(tmp_path):
    trimesh.creation.box(extents=(100, 100, 100)).export(tmp_path / "m.stl")
    path = _scene(tmp_path, [{"name": "m", "shape": "mesh", "file": "m.stl",
                              "xyz_mm": [800, 0, 0]}])
    before = load_scene(path).digest
    trimesh.creation.box(extents=(100, 100, 120)).export(tmp_path / "m.stl")
    assert load_scene(path).digest != before


@pytest.mark.parametrize("case,message", [
    ("missing", "mesh file 'm.stl' not found"),
    ("suffix", "expected one of .stl"),
    ("garbage", "mesh file 'm.stl' (cannot be read|holds no triangle)"),
    ("metres", r"0.1 mm across with scale 1 .*drawn in metres\? set scale: 1000"),
    ("huge", "drawn in other units"),
    ("tool", "unknown shape 'mesh'"),
    ("guides", "rack_guide_0, rack_guide_1, rack_guide_2 ... .*are not among them"),
    ("misplaced", "obstacle rack_guide_0 is 10 mm from where the rack's figures"),
])
def test_bad_meshes_are_refused_in_one_line(tmp_path, capsys, case, message):
    ob = {"name": "m", "shape": "mesh", "file": "m.stl", "xyz_mm": [800, 0, 0]}
    rack = None
    if case != "missing":
        trimesh.creation.box(extents=(100, 100, 100)).export(tmp_path / "m.stl")
    if case == "suffix":
        ob["file"] = "m.step"
    if case == "garbage":
        (tmp_path / "m.stl").write_bytes(b"solid x\n facet nonsense\n" * 3)
    if case == "metres":
        ob["scale"] = 0.001
        message = message.replace("scale 1 ", "scale 0.001 ")
    if case == "huge":
        ob["scale"] = 1000
    obstacles = [ob]
    if case in ("guides", "misplaced"):
        rack = dict(yaml.safe_load((ROOT / "scenes" / "station_rack.yaml").read_text())["rack"],
                    geometry="obstacles")
    if case == "misplaced":  # the CAD rack, its figures 10 mm off along x
        obstacles = [{"name": "rack", "shape": "mesh", "file": str(
            ROOT / "scenes" / "station_rack_cad.glb"), "scale": 1000}]
        rack["front_mm"] = [rack["front_mm"][0] + 10, *rack["front_mm"][1:]]
    path = _scene(tmp_path, obstacles, rack=rack)
    if case == "tool":
        spec = yaml.safe_load(path.read_text())
        spec["tool"]["shapes"].append(ob)
        spec["obstacles"] = []
        path.write_text(yaml.safe_dump(spec))
    with pytest.raises(InputError, match=message):
        load_scene(path)
    capsys.readouterr()
    assert main(["plan", "--scene", str(path), "--out", str(tmp_path / "plan.json")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "meshes.yaml" in err[0], err


def test_a_file_of_one_body_is_one_obstacle(tmp_path):
    # a GLB is in metres (its units say so): no scale needed
    trimesh.creation.box(extents=(0.01, 0.02, 0.03)).export(tmp_path / "one.glb")
    parts = load_mesh_parts("one.glb", tmp_path / "scene.yaml", "obstacles[0].file")
    assert len(parts) == 1 and parts[0][0] is None
    assert np.allclose(sorted(parts[0][1].extent), [0.01, 0.02, 0.03])


def test_a_mesh_in_metres_is_not_taken_for_millimetres(tmp_path):
    """A 1.5 x 0.05 x 1.0 m panel drawn in metres, in a file that states no units and with
    no scale, would be a 1.5 mm obstacle: refused, naming the fix; with scale 1000 it is
    1.5 m. A GLB states metres: read as such without a scale, and a scale that contradicts
    it is refused."""
    panel = trimesh.creation.box(extents=(1.5, 0.05, 1.0))
    panel.export(tmp_path / "panel.stl")
    ob = {"name": "panel", "shape": "mesh", "file": "panel.stl", "xyz_mm": [900, 0, 0]}
    with pytest.raises(InputError, match=r"1.5 mm across .*states no units.*scale: 1000"):
        load_scene(_scene(tmp_path, [ob]))
    scene = load_scene(_scene(tmp_path, [{**ob, "scale": 1000}]))
    assert np.allclose(sorted(scene.obstacles[-1].size), sorted((1.5, 0.05, 1.0)))
    panel.export(tmp_path / "panel.glb")
    glb = {**ob, "file": "panel.glb"}
    scene = load_scene(_scene(tmp_path, [glb]))
    assert np.allclose(sorted(scene.obstacles[-1].size), sorted((1.5, 0.05, 1.0)))
    with pytest.raises(InputError, match=r"states its units as meters .* scale is 1\b"):
        load_scene(_scene(tmp_path, [{**glb, "scale": 1}]))
    small = trimesh.creation.box(extents=(5, 5, 5))  # a 5 mm part, meant: scale: 1 says so
    small.export(tmp_path / "small.stl")
    tiny = {"name": "tiny", "shape": "mesh", "file": "small.stl", "xyz_mm": [900, 0, 0]}
    with pytest.raises(InputError, match="states no units"):
        load_scene(_scene(tmp_path, [tiny]))
    assert load_scene(_scene(tmp_path, [{**tiny, "scale": 1}])).obstacles[-1].size[0] == \
        pytest.approx(0.005)


def test_check_scene_prints_every_obstacle_with_its_size(tmp_path, capsys):
    """What a mesh's size was read as is shown before anything else: a wrong unit is seen."""
    from safelearn.cli import main

    trimesh.creation.box(extents=(300, 300, 200)).export(tmp_path / "crate.stl")
    ob = {"name": "crate", "shape": "mesh", "file": "crate.stl", "xyz_mm": [900, 0, -400]}
    main(["check-scene", str(_scene(tmp_path, [ob]))])
    out = capsys.readouterr().out
    assert "crate: mesh 300 x 300 x 200 mm (12 triangles, bounding box), centre at (900, 0, " \
           "-400) mm" in out


def test_the_unit_check_of_a_file_is_of_the_file_not_of_each_body(tmp_path):
    """A millimetre file of a 300 mm frame and a 5 mm pin passes without a scale (the file
    is 300 mm across); the pin alone would not."""
    from safelearn.safety.meshes import _looks_like_mm

    def part(size_mm: float, at_mm: float) -> tuple[None, Mesh]:
        b = trimesh.creation.box(extents=(size_mm,) * 3)
        b.apply_translation((at_mm, 0, 0))
        return None, _mesh(b.apply_scale(1e-3))

    _looks_like_mm([part(300, 0), part(5, 400)], False, tmp_path / "s.yaml", "o", "f.obj")
    with pytest.raises(InputError, match="5 mm across"):
        _looks_like_mm([part(5, 400)], False, tmp_path / "s.yaml", "o", "f.obj")
    _looks_like_mm([part(5, 400)], True, tmp_path / "s.yaml", "o", "f.obj")  # scale given
