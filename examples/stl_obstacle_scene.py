"""A scene with an STL obstacle: write the mesh, load the scene, check it, measure clearances.

A 300 x 300 x 200 mm crate is written as an STL (in mm: a scene reads meshes in mm times
``scale``, default 1) beside a scene YAML (docs/scenes.md) that stands the PUMA 560 with a
gripper on a deck and makes the crate a risk zone with a 40 mm margin. The scene is loaded,
checked as ``safelearn check-scene`` does, and the collision model says, for a few joint
configurations, how close the arm is to the scene and to the crate and whether the margins
(plus each body's drift bound) hold. Seconds:
    python examples/stl_obstacle_scene.py --out runs/stl_scene
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np
import trimesh

import safelearn as sl
from safelearn.safety.collision import CAP, CollisionModel
from safelearn.scene_check import check_scene

SCENE = """\
name: crate_on_deck
home_deg:
  puma560: [-40, -150, -30, -20, 10, -10]
margin_mm: 10
tool:
  tcp_mm: [0, 0, 120]
  shapes:
    - {name: palm, shape: box, size_mm: [40, 90, 70], xyz_mm: [0, 0, 55]}
obstacles:
  - {name: deck, shape: box, size_mm: [2600, 2200, 50], xyz_mm: [0, 0, -695]}
  - {name: crate, shape: mesh, file: crate.stl, xyz_mm: [0, 800, -570]}  # on the deck
risk_zones:
  - {name: crate, obstacles: [crate], margin_mm: 40}
"""
#: joint configurations (deg): home, two poses above the crate, one down into it
POSES = {"home": [-40, -150, -30, -20, 10, -10], "above": [-80, -160, 20, 30, 40, 0],
         "reaching": [-90, -190, 60, 0, 60, 0], "into the crate": [-90, -200, 40, 0, 90, 0]}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, help="folder for the scene and its mesh "
                        "(default: a new temporary folder)")
    args = parser.parse_args(argv)
    out: Path = args.out or Path(tempfile.mkdtemp(prefix="safelearn-scene-"))
    out.mkdir(parents=True, exist_ok=True)

    trimesh.creation.box(extents=[300.0, 300.0, 200.0]).export(out / "crate.stl")
    (out / "crate_on_deck.yaml").write_text(SCENE)
    print(f"[1/3] wrote {out / 'crate.stl'} and {out / 'crate_on_deck.yaml'}")

    scene = sl.load_scene(out / "crate_on_deck.yaml")
    robot = sl.load_robot("puma560")
    crate = next(o for o in scene.obstacles if o.name == "crate")
    assert crate.mesh is not None
    solid = "closed: a solid" if crate.mesh.watertight else "open: a sheet"
    print(f"[2/3] loaded scene {scene.name}: {len(scene.obstacles)} obstacles; the crate a "
          f"mesh of {len(crate.mesh.faces)} triangles ({solid}), its zone's margin "
          f"{scene.margin_of('crate') * 1e3:.0f} mm")
    check = check_scene(robot, scene)
    print("  " + check.text().replace("\n", "\n  "))

    print(f"[3/3] clearances (mm; distances capped at {CAP * 1e3:.0f} mm)")
    model = CollisionModel(scene.mission_robot(robot), scene)
    q = np.radians(list(POSES.values()))
    clearance, surplus = model.clearance(q) * 1e3, model.surplus(q) * 1e3
    to_crate, free = model.near_obstacle(q, ("crate",)) * 1e3, model.is_free(q)
    for i, name in enumerate(POSES):
        print(f"  {name:<15} clearance {clearance[i]:6.1f}  to the crate {to_crate[i]:6.1f}  "
              f"surplus over margin + drift bound {surplus[i]:7.1f}  "
              + ("free" if free[i] else "NOT FREE"))
    return 0 if check.ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
