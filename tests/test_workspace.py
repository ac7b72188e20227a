"""Region certificates: the rack's workspace in cells, each certified over its whole
volume; the bounds hold at random poses inside, the sweep covers the bodies' motion."""

import json

import numpy as np
import pytest
from conftest import ROOT

from safelearn import app
from safelearn.cli import main
from safelearn.deformation import load_deformation
from safelearn.learners.nominal import nominal_ik
from safelearn.regions import (
    _RegionTask,
    certify_region,
    check_cell,
    default_regions,
    swept_reach,
)
from safelearn.robot import load_robot
from safelearn.rotation import geodesic
from safelearn.safety.scene import load_scene
from safelearn.tasks import card_tasks, task_collision_model

GEOMETRIC = ROOT / "drifts" / "puma560_drift_geometric.yaml"


@pytest.fixture(scope="module")
def learned(station_run):
    scene = load_scene("station_rack")
    model, validation = app.load_run(station_run, scene)
    return model, validation, scene.mission_robot(load_robot("puma560")), scene


def test_every_task_of_a_slot_lies_in_its_region():
    scene = load_scene("station_rack")
    regions = {r.slot: r for r in default_regions(scene)}
    assert len(regions) == scene.rack.slots
    for t in card_tasks(scene):
        r = regions[t.slot]
        u = r.local(t.poses)
        assert np.all(np.abs(u) <= r.half + 1e-9), t.name
        assert np.allclose(r.poses(u), t.poses, atol=1e-12)  # coordinates and back


def test_learned_cells_certified_nominal_refused_without_splitting(learned):
    model, validation, robot, scene = learned
    region = default_regions(scene)[2]
    cells = certify_region(model, robot, scene, region, validation)
    assert all(c.certified for c in cells)
    assert sum(c.volume(region.half) for c in cells) == pytest.approx(1.0)
    nominal = certify_region(nominal_ik(robot), robot, scene, region, validation)
    assert not any(c.certified for c in nominal)
    assert all(c.split == 0 for c in nominal)  # its bound is the validation's: no cure
    assert "position bound" in nominal[0].reasons[0]


def test_a_cells_bound_holds_at_random_poses_inside_it(learned, rng):
    """The true error of the IK's answers (the drifted arm's pose at the answer's joints
    against the pose asked for) at random poses of certified cells is within their bound."""
    model, validation, robot, scene = learned
    drift = load_deformation(GEOMETRIC)
    for region in default_regions(scene)[::3]:
        for cell in certify_region(model, robot, scene, region, validation)[::4]:
            assert cell.certified
            u = rng.uniform(cell.lo, cell.hi, (40, 6))
            T = region.poses(u)
            sol = model.solve(T)
            true = drift.fk(robot, sol.q)
            pos = np.linalg.norm(true[:, :3, 3] - T[:, :3, 3], axis=1)
            ori = geodesic(true[:, :3, :3], T[:, :3, :3])
            assert pos.max() * 1e3 <= cell.bound_pos_mm and ori.max() <= cell.bound_ori_rad


def test_the_sweep_covers_every_body_inside_the_cell(learned, rng):
    """No body's bounding sphere gets farther from where it is at the cell's centre than
    swept_reach says, at random poses inside the cell."""
    model, validation, robot, scene = learned
    region = default_regions(scene)[5]
    lo, hi = -region.half.copy(), region.half.copy()
    lo[1], hi[1] = 0.01, 0.015
    mid = (lo + hi) / 2
    corners = np.vstack([mid, mid + np.array(np.meshgrid(*[[-1, 1]] * 6, indexing="ij"))
                         .reshape(6, -1).T * (hi - lo) / 2])
    q = model.solve(region.poses(corners)).q
    cm = task_collision_model(robot, scene, _RegionTask(region.guides), 0.0)
    reach = swept_reach(cm, q)
    qi = model.solve(region.poses(rng.uniform(lo, hi, (200, 6)))).q
    P0, P = cm.body_poses(q[:1])[0], cm.body_poses(qi)
    move = np.linalg.norm(P[:, :, :3, 3] - P0[None, :, :3, 3], axis=2)
    turn = geodesic(P[:, :, :3, :3].reshape(-1, 3, 3),
                    np.broadcast_to(P0[None, :, :3, :3], P[:, :, :3, :3].shape).reshape(-1, 3, 3)
                    ).reshape(move.shape)
    assert np.all(move + turn * cm._radii[None] <= reach) and reach < 0.02


def test_a_cell_too_close_to_the_rack_is_split_then_certified_or_refused(learned):
    """A cell whose sweep fails is split (up to the depth) while its centre passes."""
    model, validation, robot, scene = learned
    region = default_regions(scene, offset=0.004, angle=0.004)[4]
    cells = certify_region(model, robot, scene, region, validation, step=0.03, depth=2)
    assert max(c.split for c in cells) >= 1
    for c in cells:
        if not c.certified:
            assert c.reasons


def test_certify_workspace_from_the_command_line(station_run, tmp_path, capsys):
    out = tmp_path / "ws.json"
    assert main(["certify", str(station_run), "--scene", "station_rack", "--workspace",
                 "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "learned IK: rack 100.0% of the workspace certified" in text
    assert "nominal IK: rack 0.0%" in text
    doc = json.loads(out.read_text())
    assert doc["digests"]["scene"] == load_scene("station_rack").digest
    assert {c["status"] for c in doc["cells"]["learned"]} == {"certified"}
    assert main(["certify", str(station_run), "--scene", "station_rack", "--workspace",
                 "--tasks", "insert_slot0", "--out", str(out)]) == 2
    assert main(["certify", str(station_run), "--scene", "station_rack", "--workspace",
                 "--offset-mm", "1.5", "--out", str(out)]) == 2  # beyond the slot's play
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and "--offset-mm must be within 0-1 (the slot's clearance)" in err[1]


def test_a_model_whose_readings_nothing_checked_certifies_no_cell(learned):
    """As for tasks (a Local PSOM has no redundancy to check its readings by)."""
    from dataclasses import replace

    model, validation, robot, scene = learned
    region = default_regions(scene)[0]
    lo, hi = -region.half, region.half.copy()
    hi[1] = lo[1] + 0.005
    cell = check_cell(replace(model, reading_loo_m=None), robot, scene, region, validation,
                      lo, hi)
    assert not cell.certified and "not checked against each other" in " ".join(cell.reasons)


def test_ws_json_read_back_and_its_damage_refused(station_run, tmp_path, capsys):
    from safelearn.errors import InputError
    from safelearn.region_map import load_workspace

    out = tmp_path / "ws.json"
    assert main(["certify", str(station_run), "--scene", "station_rack", "--workspace",
                 "--out", str(out)]) == 0
    ws = load_workspace(out)
    assert ws.fractions["learned"]["zones"]["rack"] == 1.0
    doc = json.loads(out.read_text())
    doc["cells"]["nominal"][0]["status"] = "certified"  # an edited cell
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(doc))
    with pytest.raises(InputError, match="do not match their digest"):
        load_workspace(bad)
    doc = json.loads(out.read_text())
    doc["regions"][0]["center"] = [[1, 0], [0, 1]]
    from safelearn.certificates import _content_digest

    doc["digest"] = _content_digest(doc)
    bad.write_text(json.dumps(doc))
    with pytest.raises(InputError, match=r"regions\[0\].center: must be a 4 x 4 matrix"):
        load_workspace(bad)


def test_tasks_certified_by_membership_and_the_report_map(station_run, tmp_path, capsys):
    """With the run's WS.json, every card task lies in certified cells and is certified by
    that membership (its bound the cells'); the nominal IK's are certified on their own
    (refused); another scene's WS.json is refused; the report draws the map."""
    import shutil

    run = tmp_path / "run"
    shutil.copytree(station_run, run)
    for name in ("cert.json", "cert.txt", "sim.json"):
        (run / name).unlink(missing_ok=True)
    ws = run / "ws.json"
    assert main(["certify", str(run), "--scene", "station_rack", "--workspace", "--out",
                 str(ws)]) == 0
    assert main(["certify", str(run), "--scene", "station_rack", "--ws", str(ws), "--out",
                 str(run / "cert.json")]) == 0
    certs = json.loads((run / "cert.json").read_text())["certificates"]
    learned = [c for c in certs if c["model"] == "learned"]
    assert all(c["status"] == "certified" and c["figures"]["certified_by"] == "workspace"
               for c in learned)
    assert all(c["figures"]["bound_pos_mm"] <= c["figures"]["lateral_tol_mm"] for c in learned)
    assert all(c["figures"]["certified_by"] == "task" and c["status"] == "refused"
               for c in certs if c["model"] == "nominal")
    assert "CERTIFIED BY THE WORKSPACE" in capsys.readouterr().out
    assert main(["certify", str(run), "--scene", "station_rack_cad", "--ws", str(ws),
                 "--out", str(tmp_path / "c.json")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "WS.json was made for another" in err[0]
    assert main(["report", str(run), "--out", str(tmp_path / "r")]) == 0
    md = (tmp_path / "r" / "report.md").read_text()
    assert "| learned | 100.0% certified |" in md and "| nominal | 0.0% certified |" in md
    assert (tmp_path / "r" / "workspace.png").exists()
    assert "The rack's workspace, certified" in (tmp_path / "r" / "report.html").read_text()


def test_a_workspace_written_in_the_scene_is_certified_beside_the_slots(learned, tmp_path):
    """A risk zone's own workspace (a box of tool points before slot 3, the tool turned
    within 0.2 deg) becomes a region of the zone, certified cell by cell; one without the
    tasks' tolerances, or with a key misspelled, is refused in one line."""
    import yaml

    from safelearn.errors import InputError
    from safelearn.region_map import certify_workspace
    from safelearn.regions import scene_regions

    model, validation, robot, _ = learned
    spec = yaml.safe_load((ROOT / "scenes" / "station_rack.yaml").read_text())
    scene0 = load_scene("station_rack")
    t = next(t for t in card_tasks(scene0) if t.name == "insert_slot3")
    p = (scene0.base @ t.poses[0])[:3, 3] * 1e3 - np.array([0, 30, 0])
    spec["risk_zones"][0]["workspace"] = {"xyz_mm": p.tolist(), "size_mm": [10, 10, 10],
                                          "rpy_deg": [-90, 0, 0], "cone_deg": 0.2}
    path = tmp_path / "s.yaml"
    path.write_text(yaml.safe_dump(spec))
    scene = load_scene(path)
    (region,) = scene_regions(scene)
    assert region.name == "rack_workspace" and np.allclose(
        region.poses(np.zeros((1, 6)))[0, :3, :3], t.poses[0, :3, :3], atol=1e-12)
    ws = certify_workspace({"learned": model}, robot, scene, validation)
    assert ws.fractions["learned"]["regions"]["rack_workspace"] == pytest.approx(1.0)
    assert len(ws.regions) == scene.rack.slots + 1
    from safelearn.region_map import load_workspace

    ws.save(tmp_path / "ws.json")  # read back, the zone's own region (slot -1) too
    assert load_workspace(tmp_path / "ws.json").fractions == ws.fractions
    spec["risk_zones"][0]["workspace"]["cone"] = 1
    path.write_text(yaml.safe_dump(spec))
    with pytest.raises(InputError, match=r"risk_zones\[0\].workspace.cone: unknown key"):
        load_scene(path)
    del spec["risk_zones"][0]["workspace"]["cone"], spec["tasks"]
    path.write_text(yaml.safe_dump(spec))
    with pytest.raises(InputError, match="needs a rack with tasks"):
        load_scene(path)
