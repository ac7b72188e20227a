"""Make the CAD version of the station's card rack: scenes/station_rack_cad.glb.

The box rack that scenes/station_rack.yaml draws from its figures, written as a mesh file
of named bodies (back, top, bottom, side_left, side_right, guide_0 ... guide_8), which
scenes/station_rack_cad.yaml reads as the obstacles rack_back, ... instead of the boxes.

    .venv/bin/python scripts/make_rack_mesh.py
"""

from safelearn.safety.meshes import export_shapes
from safelearn.safety.scene import SCENES_DIR, load_scene

if __name__ == "__main__":
    rack = load_scene("station_rack").rack
    path = export_shapes(rack.boxes(), SCENES_DIR / "station_rack_cad.glb", prefix="rack_")
    print(f"wrote {path}")  # noqa: T201
