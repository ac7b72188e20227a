"""Card tasks, certificates, their simulation, the soundness bench and the report."""

import json
import re

import numpy as np
import pytest
import yaml
from conftest import ROOT

from safelearn.cli import main
from safelearn.deformation import load_deformation
from safelearn.errors import InputError, SafelearnError
from safelearn.robot import load_robot
from safelearn.safety.scene import load_scene
from safelearn.tasks import card_tasks

GEOMETRIC = ROOT / "drifts" / "puma560_drift_geometric.yaml"


@pytest.fixture(scope="module")
def run(station_run):
    """A small campaign in the station (conftest.station_run)."""
    return station_run


def test_tasks_of_the_rack():
    scene = load_scene("station_rack")
    tasks = card_tasks(scene)
    assert len(tasks) == 2 * scene.rack.slots
    ins = tasks[0]
    assert ins.name == "insert_slot0" and tasks[1].name == "extract_slot0"
    step = np.diff(ins.poses[:, :3, 3], axis=0)
    assert np.allclose(step, [0, 0.005, 0], atol=1e-12)  # straight along the slot axis (+y)
    assert np.allclose(ins.poses[:, :3, 2], [0, 1, 0])  # tool z into the slot
    assert ins.depth[0] < 0 < ins.depth[-1] == pytest.approx(0.085)
    assert np.array_equal(tasks[1].poses, ins.poses[::-1])
    # the tolerances share the slot's play: lateral + angular x lever <= clearance
    assert ins.lateral_tol + ins.angular_tol * ins.lever <= scene.rack.clearance + 1e-12


def test_certificates_learned_certified_nominal_refused(run, tmp_path, capsys):
    out = tmp_path / "cert.json"
    assert main(["certify", str(run), "--scene", "station_rack", "--out", str(out)]) == 0
    doc = json.loads(out.read_text())
    s = doc["summary"]
    assert s["tasks"] == 16 and s["learned_certified"] == 16 and s["nominal_certified"] == 0
    assert s["validation_moves"] == 24  # 8 poses, 3 readings each
    for c in doc["certificates"]:
        f = c["figures"]
        if c["model"] == "learned":
            assert c["status"] == "certified" and not c["reasons"]
            assert f["bound_pos_mm"] <= f["lateral_tol_mm"] and f["min_surplus_mm"] >= 0
        else:
            assert c["status"] == "refused"
            assert any("exceeds the lateral tolerance" in r for r in c["reasons"])
    text = (tmp_path / "cert.txt").read_text()
    assert "insert_slot3" in text and "REFUSED" in text and "CERTIFIED" in text


def test_scripts_get_json_on_stdout_and_quiet_gives_one_line(run, tmp_path, capsys):
    """certify --json prints the document it writes (progress on stderr only); --quiet the
    summary line alone; simulate --json likewise."""
    out = tmp_path / "cert.json"
    capsys.readouterr()
    assert main(["certify", str(run), "--scene", "station_rack", "--tasks", "insert_slot1",
                 "--out", str(out), "--json"]) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed == json.loads(out.read_text())
    assert main(["certify", str(run), "--scene", "station_rack", "--tasks", "insert_slot1",
                 "--out", str(out), "--quiet"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 1 and "learned model: 1/1 tasks certified" in lines[0]
    sim = tmp_path / "sim.json"
    assert main(["simulate", str(run), "--scene", "station_rack", "--deformation",
                 str(GEOMETRIC), "--tasks", "insert_slot1", "--out", str(sim), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["summary"]["succeeded"] == 1


def test_simulation_on_the_drifted_arm(run, tmp_path):
    out = tmp_path / "sim.json"
    assert main(["simulate", str(run), "--scene", "station_rack", "--deformation",
                 str(GEOMETRIC), "--task", "insert_slot2", "extract_slot2", "--out",
                 str(out)]) == 0
    doc = json.loads(out.read_text())
    assert doc["summary"] == {"tasks": 2, "succeeded": 2, "certified": 2,
                              "false_certificates": 0, "contacts": 0, "stopped": 0}
    for r in doc["results"]:
        assert r["lateral_mm"] <= r["lateral_tol_mm"] and r["card_to_guides_min_mm"] > 0


def test_unknown_task_is_a_clear_error(run, tmp_path, capsys):
    code = main(["simulate", str(run), "--scene", "station_rack", "--deformation",
                 str(GEOMETRIC), "--task", "insert_slot99", "--out", str(tmp_path / "s.json")])
    assert code == 2 and "unknown task(s) ['insert_slot99']" in capsys.readouterr().err


def test_a_drift_the_model_never_saw_fails_in_simulation_and_is_not_certified(run, tmp_path):
    """Simulating with another arm than the one that was learned: tasks fail, and the
    certificates of that run say nothing about this arm (the case a false certificate
    would be); the check below shows the simulation can fail."""
    other = ROOT / "drifts" / "puma560_drift_transmission.yaml"
    out = tmp_path / "sim.json"
    assert main(["simulate", str(run), "--scene", "station_rack", "--deformation", str(other),
                 "--task", "insert_slot0", "--out", str(out)]) == 0
    r = json.loads(out.read_text())["results"][0]
    assert not r["success"] and r["lateral_mm"] > r["lateral_tol_mm"]


def test_soundness_bench_quick(tmp_path):
    assert main(["bench", "certify", "--quick", "--out", str(tmp_path)]) == 0
    # a reduced run never writes over the full study's report
    assert not (tmp_path / "certify_soundness.json").exists()
    r = json.loads((tmp_path / "certify_soundness_quick.json").read_text())
    for key in ("trials", "false_certificates", "coverage", "nominal_certified"):
        assert key in r
    assert r["trials"] == 2 and r["false_certificates"] == 0 and r["nominal_certified"] == 0
    assert "| 2 | 2 | 0 | 0 |" in (tmp_path / "certify_soundness_quick.md").read_text()
    assert r["robot"] == "puma560" and r["scene"] == "station_rack"


def test_a_certify_study_of_ones_own_robot_and_scene_is_named_after_them(tmp_path, capsys):
    """``bench certify --robot R --scene S``: its files are named after both; a scene
    without card tasks, a robot that cannot do the scene's work, or --robot for another
    benchmark are refused in one line before anything runs."""
    from safelearn.bench.certify import study_stem

    assert study_stem(False, 0.0, 0.0, False) == "certify_soundness"
    assert study_stem(True, 0.05, 0.0, True, "station_arm", "station_arm_rack") == \
        "certify_faults_noise0.05mm_station_arm_station_arm_rack_quick"
    for argv in (["--scene", "open"], ["--robot", "station_arm"]):  # no tasks; not its station
        assert main(["bench", "certify", "--quick", *argv, "--out", str(tmp_path)]) == 2
        assert len(capsys.readouterr().err.strip().splitlines()) == 1
    assert main(["bench", "campaign", "--robot", "station_arm", "--out", str(tmp_path)]) == 2
    assert "certify` only" in capsys.readouterr().err
    assert not list(tmp_path.iterdir())


def test_report_numbers_equal_the_json(run, tmp_path):
    assert main(["certify", str(run), "--scene", "station_rack", "--out",
                 str(run / "cert.json")]) == 0  # the report shows the run's certificates
    out = tmp_path / "report"
    assert main(["report", str(run), "--out", str(out)]) == 0
    numbers = json.loads((out / "report.json").read_text())
    summary = json.loads((run / "summary.json").read_text())
    md = (out / "report.md").read_text()
    c = numbers["campaign"]
    assert c["movements"] == summary["movements"] and c["detours"] == summary["plan"]["detours"]
    row = re.search(r"^\| (\d+) \| (\d+) \| (\d+) \| (\d+) \| (\d+) \|", md, re.M)
    assert [int(x) for x in row.groups()] == [c["movements"], c["observations"],
                                              c["via_points"], c["knots_total"],
                                              c["knots_unsafe"]]
    rl = numbers["relearned"]
    assert f"| relearned | {rl['pos_mean_mm']:.4g} | {rl['ori_mean_rad']:.4g} |" in md
    assert rl["pos_mean_mm"] == summary["simulated_check"]["pos_mean_mm"]
    nominal = [c for c in numbers["certificates"] if c["model"] == "nominal"]
    assert nominal and not any(c["status"] == "certified" for c in nominal)
    for cert in numbers["certificates"]:
        row = f"| {cert['task']} | {cert['model']} | {cert['status']} | " \
              f"{cert['figures']['bound_pos_mm']:.3g} |"
        assert (row in md) == (cert["model"] == "learned")  # the nominal refusals: one row
    assert md.count(f"| all {len(nominal)} tasks | nominal | refused ({len(nominal)}) |") == 1
    assert re.search(r"^Made \d{4}-\d\d-\d\d \d\d:\d\d UTC by safelearn [\d.]+: "
                     rf"`safelearn report {re.escape(str(run))} --out ", md, re.M)
    v = numbers["verdict"]  # the verdict first: from the certificates, the audit, the digests
    learned = [c for c in numbers["certificates"] if c["model"] == "learned"]
    assert v["certified"] == sum(c["status"] == "certified" for c in learned) > 0
    assert v["go"] and v["inside_a_margin"] == [] and v["digests"] == json.loads(
        (run / "cert.json").read_text())["digests"]
    assert md.index("## Verdict") < md.index("## Campaign")
    # each learned bound split into its terms: each the largest along the task's path, the
    # bound the largest of their sum, so at most their sum (operate's correction: none here)
    assert "term by term" in md
    for cert in learned:
        f, t = cert["figures"], cert["figures"]["bound_terms"]
        pos = sum(t[k] for k in ("noise_and_reading_pos_m", "truncation_pos_m",
                                 "offset_reading_pos_m", "orientation_lever_pos_m",
                                 "path_pos_m", "quantisation_pos_m") if k in t)
        assert f["bound_pos_mm"] <= pos * 1e3 * (1 + 1e-12) < 1.1 * f["bound_pos_mm"]
        ori = sum(t[k] for k in ("noise_ori_rad", "undetected_reading_ori_rad",
                                 "truncation_ori_rad", "path_ori_rad", "quantisation_ori_rad")
                  if k in t)
        assert f["bound_ori_rad"] <= ori * (1 + 1e-12) < 1.1 * f["bound_ori_rad"]
        assert f"| {cert['task']} | {t['noise_and_reading_pos_m'] * 1e3:.3g} | " in md
    assert f"**GO**: the learned IK is certified for {v['certified']} of {v['tasks']}" in md
    assert all(d in md for d in v["digests"].values())
    page = (out / "report.html").read_text()
    assert '<b class="pass verdict">GO</b>' in page
    assert page.count("<figure><img") == 2 and "<table>" in page
    # the interactive view opens offline: plotly.js inlined, no script fetched from anywhere
    assert "Plotly.newPlot" in page and "<script src=" not in page and len(page) > 3e6
    assert 'class="pass">certified' in page and 'class="fail">refused' in page
    assert "learning knots" in page
    if c["knots_left_out_or_filled"] == {"theta": 0, "nu": 0}:  # the view counts as the table
        assert f"of its {c['knots_total']} learning knots" in page
    assert (run / "plan.json").exists()  # the run holds the plan it ran, given or its own
    assert ("tool point along the OMPL detours" in page) == (c["detours"] > 0)


def test_the_report_says_where_its_benchmark_curves_come_from_or_that_there_are_none(tmp_path):
    """An installed package has no reports/ beside it: the error figure's curves are read
    from the folder given, and their absence is said, never silently dropped."""
    from safelearn.report.render import CURVES, benchmark_curves

    key = next(iter(CURVES))
    (tmp_path / "paper_tables.json").write_text(json.dumps(
        {key: [{"movements": 30, "pos_mean_mm": 1.5}, {"movements": 90, "pos_mean_mm": 0.2}]}))
    curves, source = benchmark_curves(tmp_path)
    assert curves == {CURVES[key]: [(30, 1.5), (90, 0.2)]}
    assert source == {"from": str(tmp_path / "paper_tables.json")}
    curves, source = benchmark_curves(tmp_path / "nowhere")
    assert curves == {} and source["from"] is None and "bench paper" in source["why"]
    line = [x for x in markdown_lines(source) if "benchmark curves" in x]
    assert line and "no paper_tables.json" in line[0]


def test_the_verdict_says_no_go_and_why():
    """No task certified, a margin entered, a false certificate in rehearsal: each is a
    no-go, said with its reason; a run without certificates is not certified yet."""
    from safelearn.report.render import _verdict_md

    v = {"go": False, "certified": 0, "tasks": 2, "inside_a_margin": ["wall_rack"],
         "false_certificates": 1, "margin_mm": 10.0, "zone_margins_mm": {"rack": 40.0},
         "tolerances": [(0.5, 0.0055)], "probe_envelope_mm": None, "digests": {},
         "per_task": [{"task": "insert_slot0", "go": False, "why": "the bound is 0.6 mm"},
                      {"task": "extract_slot0", "go": False, "why": "near the singularity"}]}
    text = "\n".join(_verdict_md({"verdict": v}))
    assert "**NO-GO**" in text and "no task is certified" in text
    assert "inside the margin of wall_rack" in text and "1 certified tasks failed" in text
    assert "| insert_slot0 | no-go | the bound is 0.6 mm |" in text
    assert "**NOT CERTIFIED YET**" in "\n".join(_verdict_md({"verdict": {**v, "tasks": 0}}))


def markdown_lines(source: dict) -> list[str]:
    """The report's Markdown of a minimal run with ``source`` as its curves' origin."""
    from safelearn.report.render import markdown

    e = {"pos_mean_mm": 0.1, "ori_mean_rad": 1e-4, "pos_max_mm": 0.2, "ori_max_rad": 2e-4,
         "poses": 10}
    n = {"robot": "r", "scene": "s", "run_dir": "run", "campaign": {
        "movements": 1, "observations": 1, "via_points": 0, "knots_total": 1, "knots_unsafe": 0,
        "knots_left_out_or_filled": {"theta": 0, "nu": 0}, "detours": 0, "wrist_changes": 0,
        "min_clearance_mm": 1.0, "planning_s": 1.0}, "risk_zones_true_arm": {},
        "others_true_arm": {}, "relearned": e, "nominal": e, "certify_summary": None,
        "simulation": None, "benchmark_curves": source}
    return markdown(n).splitlines()


def test_any_run_reported_in_the_scene_it_was_learned_in_or_another(run, tmp_path, capsys):
    """The run records its scene's file and digest: a run learned in a scene file outside
    scenes/ is reported from it; --scene reports it in another scene with the same tool,
    and a scene with another tool is refused in one line."""
    import shutil

    summary = json.loads((run / "summary.json").read_text())
    assert summary["scene_digest"] == load_scene("station_rack").digest
    assert summary["scene_file"].endswith("station_rack.yaml")
    spec = yaml.safe_load((ROOT / "scenes" / "station_rack.yaml").read_text())
    spec["name"] = "my_station"
    mine = tmp_path / "elsewhere" / "my_station.yaml"
    mine.parent.mkdir()
    mine.write_text(yaml.safe_dump(spec))
    copy = tmp_path / "run"
    shutil.copytree(run, copy)
    for name in ("cert.json", "cert.txt", "sim.json"):
        (copy / name).unlink(missing_ok=True)
    doc = json.loads((copy / "summary.json").read_text())
    doc.update(scene="my_station", scene_file=str(mine), scene_digest=load_scene(mine).digest)
    (copy / "summary.json").write_text(json.dumps(doc))
    assert main(["report", str(copy), "--out", str(tmp_path / "r1")]) == 0
    assert json.loads((tmp_path / "r1" / "report.json").read_text())["scene"] == "my_station"
    mine.unlink()  # moved away: the run says where to look
    capsys.readouterr()
    assert main(["report", str(copy), "--out", str(tmp_path / "r2")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "give it with --scene" in err[0]
    assert main(["report", str(copy), "--scene", "station_rack", "--out",
                 str(tmp_path / "r3")]) == 0
    capsys.readouterr()
    assert main(["report", str(copy), "--scene", "bare", "--out", str(tmp_path / "r4")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "scene bare holds its tool at (0, 0, 0) mm" in err[0]


def test_bad_tasks_section_refused(tmp_path):
    spec = yaml.safe_load((ROOT / "scenes" / "station_rack.yaml").read_text())
    spec["tasks"]["lateral_tol_mm"] = 0.9  # 0.9 mm + 0.318 deg x 90 mm > 1 mm of play
    path = tmp_path / "s.yaml"
    path.write_text(yaml.safe_dump(spec))
    with pytest.raises(InputError, match=r"tasks.lateral_tol_mm: .*exceed the slot clearance"):
        load_scene(path)


@pytest.mark.parametrize("name, damage", [
    ("cert.json", lambda d: d["certificates"][0]["q_rad"].__setitem__(0, [1.0, 2.0])),
    ("cert.json", lambda d: d["certificates"][1]["figures"].update(bound_pos_mm="x")),
    ("cert.json", lambda d: d.update(scene="open")),
    ("sim.json", lambda d: d["results"][0].update(success="yes")),
])
def test_report_refuses_damaged_certificates_and_simulations(run, tmp_path, capsys, name,
                                                             damage):
    """The report reads cert.json and sim.json; a damaged one is one clear line, exit 2."""
    import shutil

    copy = tmp_path / "run"
    shutil.copytree(run, copy)
    if not (copy / "cert.json").exists():
        assert main(["certify", str(copy), "--scene", "station_rack", "--out",
                     str(copy / "cert.json")]) == 0
    assert main(["simulate", str(copy), "--scene", "station_rack", "--deformation",
                 str(GEOMETRIC), "--task", "insert_slot1", "--out", str(copy / "sim.json")]) == 0
    doc = json.loads((copy / name).read_text())
    damage(doc)
    (copy / name).write_text(json.dumps(doc))
    capsys.readouterr()
    assert main(["report", str(copy), "--out", str(tmp_path / "rep")]) == 2
    err = capsys.readouterr().err
    assert name in err and err.count("\n") == 1


def test_simulate_runs_the_certified_joints_and_refuses_other_files(run, tmp_path, capsys):
    """cert.json carries the joint paths and the digests of model, journal, scene and robot;
    simulate runs exactly those joints, and refuses a certificate made for other files."""
    import shutil

    copy = tmp_path / "run"
    shutil.copytree(run, copy)
    cert = tmp_path / "cert.json"
    assert main(["certify", str(copy), "--scene", "station_rack", "--tasks", "insert_slot4",
                 "--out", str(cert)]) == 0
    doc = json.loads(cert.read_text())
    assert set(doc["digests"]) == {"model", "journal", "scene", "robot"}
    learned = next(c for c in doc["certificates"] if c["model"] == "learned")
    assert np.array(learned["q_rad"]).shape == (22, 6)
    out = tmp_path / "sim.json"
    assert main(["simulate", str(copy), "--scene", "station_rack", "--deformation",
                 str(GEOMETRIC), "--task", "insert_slot4", "--cert", str(cert), "--out",
                 str(out)]) == 0
    # the joints run are the certificate's: the same result as simulating them directly
    from safelearn.sim.tasks import simulate_task

    scene = load_scene("station_rack")
    task = next(t for t in card_tasks(scene) if t.name == "insert_slot4")
    direct = simulate_task(task, np.array(learned["q_rad"]),
                           scene.mission_robot(load_robot("puma560")), scene,
                           load_deformation(GEOMETRIC))
    r = json.loads(out.read_text())["results"][0]
    assert r["lateral_mm"] == direct.lateral_mm and r["success"] == direct.success
    # an edited certificate (one joint moved) is refused, not run
    learned["q_rad"][-1][0] += 0.01
    cert.write_text(json.dumps(doc))
    capsys.readouterr()
    assert main(["simulate", str(copy), "--scene", "station_rack", "--deformation",
                 str(GEOMETRIC), "--task", "insert_slot4", "--cert", str(cert), "--out",
                 str(out)]) == 2
    assert "do not match their digest" in capsys.readouterr().err
    doc["certificates"] = [c for c in doc["certificates"] if c["task"] != "insert_slot4"]
    learned["q_rad"][-1][0] -= 0.01
    assert main(["certify", str(copy), "--scene", "station_rack", "--tasks", "insert_slot4",
                 "--out", str(cert)]) == 0
    model = json.loads((copy / "model.json").read_text())
    model["tolerances"][0] *= 2  # another model than the one certified
    (copy / "model.json").write_text(json.dumps(model))
    capsys.readouterr()
    assert main(["simulate", str(copy), "--scene", "station_rack", "--deformation",
                 str(GEOMETRIC), "--task", "insert_slot4", "--cert", str(cert), "--out",
                 str(out)]) == 2
    assert "another model" in capsys.readouterr().err


def test_simulate_watches_every_reading_and_rehearses_faults(run, tmp_path, capsys):
    """The executor compares each waypoint's reading with the certified model: a clean run
    is never stopped; an encoder slip or a bad reading (0.3 mm off will do: the watch
    allows the bound plus the noise the campaign's readings showed) stops that task at the
    waypoint where it shows (no contact, so not a false certificate); a stall stops the
    task before anything moves; the other tasks run."""
    base = ["simulate", str(run), "--scene", "station_rack", "--deformation", str(GEOMETRIC),
            "--task", "insert_slot2", "insert_slot3"]
    out = tmp_path / "sim.json"
    assert main(base + ["--out", str(out)]) == 0
    clean = json.loads(out.read_text())
    assert all("stopped_at" not in r and r["success"] for r in clean["results"])
    n0 = len(card_tasks(load_scene("station_rack"))[4].poses)  # insert_slot2: waypoints
    # a reading 0.3 mm off: inside the tolerance's room once the declared 0.1 mm sensor's
    # 0.52 mm is allowed, but not the noise the campaign's readings showed
    for spec, task, at in ((f"slip:{n0 + 2}:2:0.5", 1, 2), (f"outlier:{n0 + 3}:0,1.5,0", 1, 3),
                           (f"outlier:{n0 + 1}:0,0,0.3", 1, 1), ("stall:0", 0, 0)):
        assert main(base + ["--fault", spec, "--out", str(out)]) == 0
        r = json.loads(out.read_text())
        hit, other = r["results"][task], r["results"][1 - task]
        assert hit["stopped_at"] == at and not hit["success"] and not hit["contact"]
        assert hit["faulted"] and not other["faulted"]
        assert other["success"] and "stopped_at" not in other
        assert r["summary"]["false_certificates"] == 0 and r["summary"]["stopped"] == 1
    assert "STOPPED at waypoint" in capsys.readouterr().out


def test_a_model_whose_readings_were_not_checked_is_certified_for_nothing(run):
    """One bad reading must not become a certificate: a learned model without the check of
    its readings against each other (a Local PSOM has no redundancy for it) is refused."""
    from safelearn.app import load_run
    from safelearn.certificates import certify_task

    scene = load_scene("station_rack")
    model, validation = load_run(run, scene)
    robot = scene.mission_robot(load_robot("puma560"))
    task = card_tasks(scene)[4]
    assert certify_task(model, "learned", robot, scene, task, validation).certified
    model.reading_loo_m = None
    cert = certify_task(model, "learned", robot, scene, task, validation)
    assert not cert.certified and any("not checked against each other" in r
                                      for r in cert.reasons)


def _stl_rack_scene(tmp_path):
    """station_rack with its rack as one STL per part (written with trimesh): the scene
    file lists each part as a mesh obstacle named as the box it replaces."""
    import trimesh

    spec = yaml.safe_load((ROOT / "scenes" / "station_rack.yaml").read_text())
    spec["name"] = "stl_rack"
    spec["rack"]["geometry"] = "obstacles"
    (tmp_path / "cad").mkdir()
    for b in load_scene("station_rack").rack.boxes():  # drawn in mm, as CAD files are
        T = b.pose.copy()
        T[:3, 3] *= 1e3
        trimesh.creation.box(extents=np.array(b.size) * 1e3, transform=T).export(
            tmp_path / "cad" / f"{b.name}.stl")
        spec["obstacles"].append({"name": b.name, "shape": "mesh", "file": f"cad/{b.name}.stl"})
    path = tmp_path / "stl_rack.yaml"
    path.write_text(yaml.safe_dump(spec))
    return path


def test_a_rack_from_stl_files_certifies_as_the_box_rack(run, tmp_path):
    """The run learned beside the box rack, certified, simulated and reported beside the same
    rack made of STL meshes: the same certificates, their bounds equal and their
    clearances within the meshes' float32 storage (1e-3 mm)."""
    from safelearn import app

    path = _stl_rack_scene(tmp_path)
    stl = load_scene(path)
    assert all(o.kind == "mesh" for o in stl.obstacles if o.name.startswith("rack_"))
    boxes = app.certify(run, load_scene("station_rack"))
    mesh = app.certify(run, stl)
    assert mesh.summary.learned_certified == boxes.summary.learned_certified > 0
    # certified in another scene than it was learned in: said, with what differs and why
    assert boxes.note is None
    assert "learned in scene 'station_rack'" in mesh.note and "obstacles" in mesh.note
    assert mesh.text().startswith("NOTE: the run was learned in scene")
    for a, b in zip(boxes.certificates, mesh.certificates, strict=True):
        assert (a.task, a.model, a.status) == (b.task, b.model, b.status)
        assert a.figures.bound_pos_mm == b.figures.bound_pos_mm
        if np.isfinite(a.figures.min_surplus_mm):
            assert abs(a.figures.min_surplus_mm - b.figures.min_surplus_mm) < 1e-3
    sim = app.simulate(run, stl, load_deformation(GEOMETRIC), certification=mesh)
    assert sim.summary.succeeded == sum(c.certified for c in mesh.of_model("learned"))
    import shutil

    copy = tmp_path / "run"  # reported beside the STL rack, with its certificates
    shutil.copytree(run, copy)
    (copy / "sim.json").unlink(missing_ok=True)
    mesh = app.certify(copy, stl)
    mesh.save(copy / "cert.json")
    from safelearn.certificates import CertificationResult

    assert CertificationResult.load(copy / "cert.json").note == mesh.note
    assert main(["report", str(copy), "--scene", str(path), "--out", str(tmp_path / "r")]) == 0
    assert "**Note**: the run was learned in scene" in (tmp_path / "r" / "report.md").read_text()


def test_the_demo_needs_a_scene_with_card_tasks(tmp_path, capsys):
    assert main(["demo", "--scene", "open", "--out", str(tmp_path / "d")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "scene open has no card tasks" in err[0]
    assert not (tmp_path / "d").exists()


@pytest.mark.slow
def test_the_mission_beside_the_cad_rack(tmp_path):
    """The whole demo beside the rack from CAD: planned, relearned, every task certified
    and succeeded, the true arm outside every margin (make bench measures it too)."""
    from safelearn import app

    result = app.demo(tmp_path / "cad", scene="station_rack_cad", progress=None)
    assert result.certification.summary.learned_certified == 16
    assert result.simulation.summary.succeeded == 16
    assert all(r.violations == 0 for r in result.relearn.risk_zones_true_arm.values())


def test_the_certify_study_reports_tightness_and_a_bound_that_failed():
    """The soundness study's tightness: bound / true error per task (median, loosest,
    closest), and a task whose true error exceeded its bound is a missed target even
    when the task succeeded (the bound must hold, not only the tolerance)."""
    from safelearn.bench.certify import SoundnessTrial, missed, tightness

    row = SoundnessTrial(trial=0, kind="inside_prior", seed=1, detail="", outcome="finished",
                         stop_command=None, movements=1, measured_again=0, violations=0,
                         closest_rack_mm=None, certified=2, succeeded=2,
                         certified_and_succeeded=2,
                         bound_true=[[0.4, 0.1, 1e-3, 1e-4], [0.2, 0.25, 1e-3, 2e-4]])
    t = tightness([row])
    assert t["tightness"]["tasks"] == 2 and t["tightness"]["held"] == 1
    assert t["tightness"]["position"]["median"] == pytest.approx((4.0 + 0.8) / 2)
    assert t["tightness"]["position"]["smallest"] == pytest.approx(0.8)
    r = {"study": "clean", "false_certificates": 0, "violations": 0, "coverage": 1.0,
         "nominal_certified": 0, "rows": [row.to_json()], **t}
    assert "the bound failed at 1 of 2 tasks" in missed(r)
    assert tightness([])["tightness"] is None


def test_the_demo_never_removes_a_users_files(tmp_path, capsys):
    """`demo --out DIR` on a folder of one's own (or `.`): refused in one line, exit 2,
    nothing removed; a previous demo's folder (only what a demo writes) is cleared."""
    from safelearn.app import clear_demo_dir
    from safelearn.rundir import DEMO_FILES

    mine = tmp_path / "X"
    (mine / "my_thesis").mkdir(parents=True)
    (mine / "my_thesis" / "chapter1.tex").write_text("keep me")
    (mine / "summary.json").write_text("{}")
    code = main(["demo", "--out", str(mine)])
    err = capsys.readouterr().err
    assert code == 2 and "my_thesis" in err and "nothing was removed" in err
    assert len(err.strip().splitlines()) == 1
    assert (mine / "my_thesis" / "chapter1.tex").read_text() == "keep me"
    assert (mine / "summary.json").exists()
    old = tmp_path / "demo"
    (old / "probe").mkdir(parents=True)
    (old / "probe" / "plan.json").write_text("{}")
    for name in ("model.json", "cert.txt", ".sim.json.tmp"):
        (old / name).write_text("{}")
    assert {"model.json", "cert.txt", "probe"} <= DEMO_FILES
    clear_demo_dir(old)
    assert old.is_dir() and not any(old.iterdir())
    clear_demo_dir(tmp_path / "absent")  # nothing to clear
    (tmp_path / "file").write_text("x")
    with pytest.raises(SafelearnError, match="not a folder"):
        clear_demo_dir(tmp_path / "file")


def test_the_api_gives_the_learned_forward_model_and_takes_pose_objects(run):
    """The learned model's forward kinematics and Jacobian (model.fk, model.jacobian) equal
    the drifted arm's (the degree-1 fit is exact for this geometric drift); an IKSolution
    has a length and is indexed; ``joints`` is NaN where a pose was not solved; pose
    objects with a ``homogeneous`` matrix (pinocchio's SE3) are taken, one or a list; a
    URDF given as a robot says what to give instead."""
    import safelearn as sl
    from safelearn.sim.arm import SimulatedArm

    model = sl.load_model(run)
    scene = load_scene("station_rack")
    arm = SimulatedArm(scene.mission_robot(load_robot("puma560")), load_deformation(GEOMETRIC))
    rng = np.random.default_rng(4)
    lo, hi = model.robot.ws_lower, model.robot.ws_upper
    q = rng.uniform(lo + 0.1 * (hi - lo), hi - 0.1 * (hi - lo), (5, 6))
    T = model.fk(q)
    assert np.abs(T - arm.true_pose(q)).max() < 1e-7
    J = model.jacobian(q)
    h = 1e-6
    for j in range(6):
        dq = np.zeros(6)
        dq[j] = h
        fd = (arm.true_pose(q + dq)[:, :3, 3] - arm.true_pose(q - dq)[:, :3, 3]) / (2 * h)
        assert np.abs(J[:, :3, j] - fd).max() < 1e-5
    far = T[:2].copy()
    far[1, :3, 3] += [5.0, 0, 0]  # 5 m away: unreachable
    sol = model.solve(far)
    assert len(sol) == 2 and len(sol[0]) == 1 and list(sol[1:].ok) == [False]
    assert np.isfinite(sol.joints[0]).all() and np.isnan(sol.joints[1]).all()

    class SE3:  # the shape of pinocchio's: a homogeneous matrix
        def __init__(self, M):
            self.homogeneous = M

    one, batch = model.solve(SE3(T[0])), model.solve([SE3(M) for M in T[:3]])
    assert len(one) == 1 and len(batch) == 3
    assert np.allclose(one.q, model.solve(T[0]).q) and np.allclose(batch.q, model.solve(T[:3]).q)
    with pytest.raises(InputError, match="a URDF is not read as a robot"):
        load_robot("robots/puma560.urdf")
    # q0: the branch nearest the arm's present joints: from each nominal branch of a pose,
    # the learned IK's solution of that branch (the drifted arm reaches the pose there)
    from safelearn.analytic import ClosedForm, wrap_into

    qb, reached = ClosedForm.of(model.robot).solve(T)
    qb = wrap_into(qb, lo, hi)
    inside = reached & np.all((qb >= lo + 0.05) & (qb <= hi - 0.05), axis=2)
    found = []
    for i, b in zip(*np.nonzero(inside), strict=True):
        got = model.solve(T[i], q0=qb[i, b])
        assert got.ok[0] and np.abs(arm.true_pose(got.q)[0, :3, 3] - T[i, :3, 3]).max() < 1e-6
        assert np.abs(got.q[0] - qb[i, b]).max() < 0.1  # that branch, not another
        found.append((i, tuple(np.round(got.q[0], 3))))
    # (this learning workspace holds one branch of each pose: the default answer is it)
    assert len(found) >= 3
    assert all(np.allclose(model.solve(T[i]).q[0], q, atol=1e-3) for i, q in found)
    with pytest.raises(ValueError, match="q0 must be finite"):
        model.solve(T[0], q0=np.full(6, np.nan))
    # every branch: one solution per nominal branch, solved on it where it is inside
    branches = model.solve_branches(T)
    assert len(branches) == qb.shape[1]
    for b, sol in enumerate(branches):
        assert sol.ok[inside[:, b]].all()  # the branches inside the box: each solved there
        if sol.ok.any():
            good = sol.ok
            assert np.abs(arm.true_pose(sol.q[good])[:, :3, 3] - T[good, :3, 3]).max() < 1e-6
            assert np.abs(sol.q[good] - qb[good, b]).max() <= 0.3


def test_a_tasks_watch_never_allows_more_than_the_tolerance_leaves():
    """The watch allows the certificate's bound plus the reading's noise, and never more than
    the tolerance less that noise (a reading inside it shows the true tool, at most its
    noise away, inside the tolerance); where one reading leaves too little room, the mean
    of the fewest readings that leave it is watched; a bound at the tolerance leaves none."""
    from safelearn.tasks import MAX_READS, Watch

    task = card_tasks(load_scene("station_rack"))[4]
    tol = task.lateral_tol
    T = np.repeat(np.eye(4)[None], len(task.poses), axis=0)
    w = Watch.of_task(T, task, 0.06e-3, 1e-4, 0.05e-3)
    assert np.isclose(w.position_m, 0.11e-3) and w.why == "" and w.reads == 1
    w = Watch.of_task(T, task, 0.06e-3, 1e-4, 0.2e-3)  # 0.06 + 2 x 0.2 <= 0.5: one reading
    assert w.reads == 1 and np.isclose(w.position_m, 0.26e-3)
    w = Watch.of_task(T, task, 0.3e-3, 1e-4, 0.2e-3)  # 0.3 + 2 x 0.2 > 0.5: 4 readings
    assert w.reads == 4 and np.isclose(w.position_m, tol - 0.1e-3)  # = 0.3 + 0.2 / 2
    assert w.breach(0, np.array([0.0, tol - 0.09e-3, 0.0]), np.eye(3)) is not None
    assert w.breach(0, np.array([0.0, tol - 0.11e-3, 0.0]), np.eye(3)) is None
    # the declared 0.1 mm sensor at 3 sigma: 0.52 mm, more than the tolerance
    w = Watch.of_task(T, task, 0.06e-3, 1e-4, 0.52e-3)
    n = 0.52e-3 / np.sqrt(6)  # ceil((2 x 0.52 / 0.44)^2) = 6 readings
    assert w.reads == 6 and np.isclose(w.position_m, min(0.06e-3 + n, tol - n))
    assert w.position_m + n <= tol
    w = Watch.of_task(T, task, tol, 1e-4, 0.52e-3)  # the bound at the tolerance: capped
    assert w.reads == MAX_READS and w.position_m + 0.52e-3 / np.sqrt(MAX_READS) <= tol
    assert "tolerance less the reading's noise" in w.why
    w = Watch.of_task(T, task, 0.06e-3, 1e-4, 10 * tol)  # no room at all
    assert w.position_m == 0.0
    _, why = w.breach(0, np.zeros(3) + 1e-9, np.eye(3))
    assert f"the mean of {MAX_READS} readings" in why


@pytest.mark.parametrize("shift_mm", [0.3, 0.6, 1.0])
def test_a_shifted_tool_is_stopped_before_it_misses_the_tolerance(run, tmp_path, shift_mm):
    """The real tool 0.3-1 mm off what the campaign learned (simulate's arm has another tool
    point): every task the watch lets run is within its lateral tolerance; a shift beyond
    what the tolerance leaves is stopped at the task's first waypoint."""
    drift = yaml.safe_load(GEOMETRIC.read_text())
    drift["tool_mm"] = [drift["tool_mm"][0] + shift_mm, *drift["tool_mm"][1:]]
    path = tmp_path / "shifted.yaml"
    path.write_text(yaml.safe_dump(drift))
    out = tmp_path / "sim.json"
    assert main(["simulate", str(run), "--scene", "station_rack", "--deformation", str(path),
                 "--task", "insert_slot2", "extract_slot3", "--out", str(out)]) == 0
    for r in json.loads(out.read_text())["results"]:
        ran = "stopped_at" not in r
        assert not ran or r["lateral_mm"] <= r["lateral_tol_mm"], r
        if shift_mm > 0.5:
            assert r["stopped_at"] == 0, r
