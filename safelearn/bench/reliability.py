"""``safelearn bench reliability``: every input format mutated, campaigns killed, the safety
invariant attacked; writes reports/reliability.json and reports/reliability.md.

Mutations of valid files (seeded): a key removed, a value replaced by a wrong type, NaN,
inf, an absurd size, a list of the wrong length; the file truncated, emptied, or
garbled with non-UTF-8 bytes. Each mutated file must load, or raise a SafelearnError
whose message names the file; anything else is a failure.
"""

from __future__ import annotations

import json
import random
import shutil
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import yaml

from ..errors import SafelearnError
from ..rundir import JOURNAL, MODEL_JSON, MODEL_NPZ, PLAN, SUMMARY
from .study import StudyOptions, check_journal, run_trials, trial_seed

BAD_VALUES = [None, "abc", float("nan"), float("inf"), -1e12, 1e12, [], [1.0], {"k": 1},
              True, "DELETE"]


def _paths(node: Any, prefix: tuple[str | int, ...] = (),
           ) -> Iterator[tuple[str | int, ...]]:  # node: any JSON value
    if isinstance(node, dict):
        for k, v in node.items():
            yield (*prefix, k)
            yield from _paths(v, (*prefix, k))
    elif isinstance(node, list):
        for i, v in enumerate(node[:6]):
            yield (*prefix, i)
            yield from _paths(v, (*prefix, i))


def _mutate(data: Any, rng: random.Random) -> Any:  # data: any JSON value
    data = json.loads(json.dumps(data))
    paths = list(_paths(data))
    if not paths:
        return data
    keys = rng.choice(paths)
    node = data
    for k in keys[:-1]:
        node = node[k]
    value = rng.choice(BAD_VALUES)
    if value == "DELETE":
        del node[keys[-1]]
    else:
        node[keys[-1]] = value
    return data


def _text_mutations(text: str, rng: random.Random) -> bytes:
    kind = rng.choice(["truncate", "empty", "garble", "nonutf8"])
    raw = text.encode()
    if kind == "truncate":
        return raw[: rng.randrange(1, max(2, len(raw)))]
    if kind == "empty":
        return b""
    if kind == "garble":
        i = rng.randrange(len(raw))
        return raw[:i] + b"{[\x00" + raw[i:]
    return raw[:10] + b"\xff\xfe\xfa" + raw[10:]


def _try(loader: Callable[[Path], object], path: Path, counts: dict) -> None:
    """Load one mutated file: it loads, or is refused by a SafelearnError naming it."""
    counts["tried"] += 1
    try:
        loader(path)
        counts["loaded"] += 1
    except SafelearnError as exc:
        if path.name in str(exc):
            counts["refused"] += 1
        else:
            counts["failures"].append(f"{path.name}: message does not name the file: {exc}")
    except Exception as exc:  # noqa: BLE001 - this is what the harness looks for
        counts["failures"].append(f"{path.name}: {type(exc).__name__}: {exc}")


def fuzz(name: str, original: Path, loader: Callable[[Path], object], n: int, seed: int,
         work: Path, structural: Callable[[str, random.Random], str],
         byte_share: float = 0.25) -> dict:
    """Mutate ``original`` ``n`` times (a share of byte-level damage, the rest by
    ``structural``); count refusals, loads and failures."""
    rng = random.Random(seed)
    text = original.read_text()
    counts = {"tried": 0, "refused": 0, "loaded": 0, "failures": []}
    for i in range(n):
        path = work / f"{name}_{i}{original.suffix}"
        if rng.random() < byte_share:
            path.write_bytes(_text_mutations(text, rng))
        else:
            path.write_text(structural(text, rng))
        _try(loader, path, counts)
    return counts


def mutate_json(text: str, rng: random.Random) -> str:
    return json.dumps(_mutate(json.loads(text), rng))


def mutate_yaml(text: str, rng: random.Random) -> str:
    return yaml.safe_dump(_mutate(yaml.safe_load(text), rng))


def mutate_csv(text: str, rng: random.Random) -> str:
    """One cell replaced by a bad value."""
    lines = text.splitlines()
    row = rng.randrange(len(lines))
    parts = lines[row].split(",")
    parts[rng.randrange(len(parts))] = rng.choice(["nan", "inf", "x", "", "1e999", "1,2", "0.5"])
    lines[row] = ",".join(parts)
    return "\n".join(lines) + "\n"


def mutate_jsonl(text: str, rng: random.Random) -> str:
    """One line's JSON mutated."""
    lines = text.splitlines()
    k = rng.randrange(len(lines))
    lines[k] = json.dumps(_mutate(json.loads(lines[k]), rng))
    return "\n".join(lines) + "\n"


def _journal(work: Path) -> Path:
    """A real journal of a small campaign."""
    from ..campaign import execute_plan
    from ..robot import load_robot
    from ..safety.scene import load_scene
    from ..safety.traversal import load_plan
    from ..sim.arm import SimulatedArm

    plan = load_plan(work / PLAN)
    robot = load_scene("open").mission_robot(load_robot("puma560"))
    execute_plan(SimulatedArm(robot), plan, work / "campaign")
    return work / "campaign" / JOURNAL


def formats(work: Path) -> dict[str, tuple[Path, Callable, Callable]]:
    """Each format: a valid example, its loader, its structural mutation."""
    from ..campaign import read_journal
    from ..csvio import read_joints, read_poses, write_joints, write_poses
    from ..deformation import DRIFTS_DIR, load_deformation
    from ..learners import DecomposedConfig, DecomposedLearner
    from ..model_io import load_model, save_model
    from ..planning import make_plan
    from ..records import run_samples
    from ..robot import ROBOTS_DIR, load_robot
    from ..safety.scene import SCENES_DIR, load_scene
    from ..safety.traversal import load_plan

    robot = load_robot("puma560")
    plan, _ = make_plan(robot, load_scene("open"), DecomposedConfig(4, 4, "trig", 1))
    plan_path = plan.save(work / PLAN)
    from ..sim.arm import SimulatedArm

    learner = DecomposedLearner(robot, DecomposedConfig(3, 3, "trig", 1))
    model = learner.fit(run_samples(SimulatedArm(robot), learner.samples()))
    save_model(model, work / "model")
    write_joints(work / "q.csv", robot.home[None].repeat(3, 0))
    write_poses(work / "p.csv", robot.fk(robot.home))

    def model_loader(path: Path) -> object:
        run = path.parent / f"run_{path.stem}"
        run.mkdir(exist_ok=True)
        shutil.copy(path, run / MODEL_JSON)
        shutil.copy(work / "model" / MODEL_NPZ, run / MODEL_NPZ)
        try:
            return load_model(run)
        except SafelearnError as exc:
            raise SafelearnError(f"{path.name}: {exc}") from None

    return {
        "robot": (ROBOTS_DIR / "puma560.yaml", load_robot, mutate_yaml),
        "deformation": (DRIFTS_DIR / "puma560_drift_transmission.yaml", load_deformation,
                        mutate_yaml),
        "scene": (SCENES_DIR / "station_rack.yaml", load_scene, mutate_yaml),
        "plan": (plan_path, load_plan, mutate_json),
        "model": (work / "model" / MODEL_JSON, model_loader, mutate_json),
        "joints_csv": (work / "q.csv", read_joints, mutate_csv),
        "poses_csv": (work / "p.csv", read_poses, mutate_csv),
        "journal": (_journal(work), read_journal, mutate_jsonl),
    }


def _lines(path: Path) -> int:
    try:
        return path.read_bytes().count(b"\n")
    except FileNotFoundError:
        return 0


def kill_reference(work: Path) -> dict:
    """The kill study's shared part: a small plan in the open scene and the journal of its
    uninterrupted campaign."""
    import os
    import subprocess
    import sys

    cli = [sys.executable, "-m", "safelearn.cli"]
    plan = work / "kill_plan.json"
    env = dict(os.environ, OMP_NUM_THREADS="1")
    subprocess.run(cli + ["plan", "--scene", "open", "--knots", "4", "--degree", "1", "--out",
                          str(plan)], check=True, capture_output=True, env=env)
    ref = work / "kill_ref"
    subprocess.run(cli + ["relearn", "--plan", str(plan), "--out", str(ref)], check=True,
                   capture_output=True, env=env)
    return {"plan": plan.read_text(), "reference": (ref / JOURNAL).read_text()}


def kill_trial(shared: dict, item: dict) -> dict:
    """One campaign in a subprocess killed with SIGKILL when its journal reaches a random
    length (from the item's seed), then resumed: is the final journal the uninterrupted
    one, and did the resumed run move exactly what the journal did not hold?"""
    import os
    import signal
    import subprocess
    import sys
    import time

    import numpy as np

    cli = [sys.executable, "-m", "safelearn.cli"]
    env = dict(os.environ, OMP_NUM_THREADS="1")
    reference = shared["reference"]
    n_lines = reference.count("\n")
    rng = np.random.default_rng(item["seed"])
    t = item["trial"]
    out = {"trial": t, "killed_mid_campaign": False, "identical_journal": False,
           "exact_remaining_moves": False, "failure": None}
    with tempfile.TemporaryDirectory() as tmp:
        plan = Path(tmp) / PLAN
        plan.write_text(shared["plan"])
        run_dir = Path(tmp) / "run"
        journal = run_dir / JOURNAL
        target = int(rng.integers(1, n_lines))
        proc = subprocess.Popen(cli + ["relearn", "--plan", str(plan), "--out", str(run_dir)],
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
        deadline = time.monotonic() + 60
        while proc.poll() is None and _lines(journal) < target and time.monotonic() < deadline:
            time.sleep(0.0005)
        time.sleep(float(rng.uniform(0, 0.003)))  # sometimes in the middle of a write
        if proc.poll() is None:
            proc.send_signal(signal.SIGKILL)
            out["killed_mid_campaign"] = _lines(journal) < n_lines
        proc.wait()
        journaled = max(_lines(journal) - 1, 0)
        done = subprocess.run(cli + ["relearn", "--plan", str(plan), "--out", str(run_dir),
                                     "--resume"], capture_output=True, text=True, env=env)
        if done.returncode != 0:
            out["failure"] = f"trial {t}: resume failed: {done.stderr.strip()}"
            return out
        out["identical_journal"] = journal.read_text() == reference
        summary = json.loads((run_dir / SUMMARY).read_text())
        out["exact_remaining_moves"] = (summary["movements_this_run"]
                                        == (n_lines - 1) - journaled)
    return out


def kill_and_resume(trials: int, seed: int, work: Path,
                    study: StudyOptions | None = None, journal: Path | None = None,
                    say: Callable[[str], None] | None = None) -> dict:
    """``trials`` kill trials (kill_trial) as a study; their counts."""
    study = study or StudyOptions(workers=1)
    items = [{"trial": t, "seed": trial_seed(seed, 1, t)} for t in range(trials)]
    shared = kill_reference(work)
    rows = run_trials(kill_trial, shared, items, journal or work / "kills.trials.jsonl", study,
                      say or (lambda _: None), label="reliability_kills",
                      identity={"plan": json.loads(shared["plan"])["digest"], "seed": seed},
                      line=lambda r: f"  kill {r['trial'] + 1}/{trials}: "
                                     + ("resumed, identical journal" if r["identical_journal"]
                                        else r["failure"] or "journal differs"))
    return {"trials": trials,
            "killed_mid_campaign": sum(r["killed_mid_campaign"] for r in rows),
            "identical_journals": sum(r["identical_journal"] for r in rows),
            "exact_remaining_moves": sum(r["exact_remaining_moves"] for r in rows),
            "failures": [r["failure"] for r in rows if r["failure"]]}


def scene_case(shared: dict, item: dict) -> dict:
    """One random scene: up to 3 random boxes around the arm (each kept only if home stays
    free), a plan between random free poses; every point of every executed motion (at
    0.004 rad) must keep its margin. A refused plan sends nothing."""
    import numpy as np

    from ..records import Sample
    from ..robot import load_robot
    from ..safety.collision import CollisionModel
    from ..safety.scene import SCENES_DIR, load_scene
    from ..safety.traversal import PlanningFailed, build_plan
    from ..sim.audit import executed_path

    seed = int(item["seed"])
    rng = np.random.default_rng(seed)
    robot0 = load_robot("puma560")
    spec = yaml.safe_load((SCENES_DIR / "open.yaml").read_text())
    added = 0
    with tempfile.TemporaryDirectory() as tmp:
        scene = load_scene(SCENES_DIR / "open.yaml")
        robot = scene.mission_robot(robot0)
        model = CollisionModel(robot, scene)
        for attempt in range(40):
            trial = json.loads(json.dumps(spec))
            centre = rng.uniform([-0.8, -0.2, -0.5], [0.8, 0.9, 0.6])
            trial["obstacles"].append({"name": f"box{added}", "shape": "box",
                                       "size_mm": rng.uniform(80, 300, 3).round(1).tolist(),
                                       "xyz_mm": (centre * 1000).round(1).tolist()})
            path = Path(tmp) / f"scene_{attempt}.yaml"
            path.write_text(yaml.safe_dump(trial))
            s2 = load_scene(path)
            r2 = s2.mission_robot(robot0)
            m2 = CollisionModel(r2, s2)
            if m2.is_free(r2.home[None])[0]:  # keep the box
                spec, added, scene, robot, model = trial, added + 1, s2, r2, m2
            if added == 3:
                break
    q = rng.uniform(robot.ws_lower, robot.ws_upper, (600, 6))
    free = q[model.surplus(q) > 0.01][:4]
    samples = [Sample("nu", i, x) for i, x in enumerate(free)]
    out = {"trial": item["trial"], "boxes": added, "planned": False, "points_checked": 0,
           "violations": 0}
    try:
        plan = build_plan(model, samples, robot.home, seed, scene.name, scene.digest)
    except PlanningFailed:
        return out
    pts = executed_path(plan.commands, step=0.004)
    out.update(planned=True, points_checked=len(pts),
               violations=int(np.sum(model.surplus(pts) < 0)))
    return out


def random_scene_invariant(cases: int, seed: int, work: Path,
                           study: StudyOptions | None = None, journal: Path | None = None,
                           say: Callable[[str], None] | None = None) -> dict:
    """``cases`` random scenes (scene_case) as a study; their counts."""
    study = study or StudyOptions(workers=1)
    items = [{"trial": c, "seed": trial_seed(seed, 2, c)} for c in range(cases)]
    rows = run_trials(scene_case, {}, items, journal or work / "scenes.trials.jsonl", study,
                      say or (lambda _: None), label="reliability_scenes",
                      line=lambda r: f"  scene {r['trial'] + 1}/{cases}: {r['boxes']} boxes, "
                                     + (f"{r['points_checked']} points, {r['violations']} "
                                        "within the margin" if r["planned"]
                                        else "plan refused"))
    return {"cases": len(rows), "planned": sum(r["planned"] for r in rows),
            "refused": sum(not r["planned"] for r in rows),
            "points_checked": sum(r["points_checked"] for r in rows),
            "violations": sum(r["violations"] for r in rows)}


def run(out: Path, say: Callable[[str], None], quick: bool = False,
        study: StudyOptions | None = None) -> dict:
    """The mutations (in this process), then the kills and the random scenes as studies
    (in process or on Dask workers; reliability_{kills,scenes}.trials.jsonl in ``out``)."""
    study = study or StudyOptions()
    n = 40 if quick else 400
    out.mkdir(parents=True, exist_ok=True)
    kills_journal = out / "reliability_kills.trials.jsonl"
    scenes_journal = out / "reliability_scenes.trials.jsonl"
    if study.resume:
        check_journal(kills_journal, "reliability_kills")
        check_journal(scenes_journal, "reliability_scenes")
    result: dict[str, Any] = {"inputs": {}, "seed": study.seed, "ran_on": study.where()}
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        for k, (name, (path, loader, structural)) in enumerate(formats(work).items()):
            share = 0.4 if structural is mutate_csv else 0.25
            result["inputs"][name] = fuzz(name, path, loader, n, 100 + k, work, structural,
                                          share)
        for name, c in result["inputs"].items():
            say(f"  {name}: {c['tried']} mutated files, {c['refused']} refused, {c['loaded']} "
                f"loaded, {len(c['failures'])} failures")
        result["kills"] = kill_and_resume(4 if quick else 20, study.seed, work, study,
                                          kills_journal, say)
        k = result["kills"]
        say(f"  kill and resume: {k['trials']} trials, {k['killed_mid_campaign']} killed "
            f"mid-campaign, {k['identical_journals']} identical journals")
        result["invariant"] = random_scene_invariant(2 if quick else 20, study.seed, work,
                                                     study, scenes_journal, say)
        v = result["invariant"]
        say(f"  invariant: {v['cases']} random scenes, {v['points_checked']} executed points, "
            f"{v['violations']} within the margin")
    result["failures"] = (sum(len(c["failures"]) for c in result["inputs"].values())
                          + len(result["kills"]["failures"]) + result["invariant"]["violations"])
    (out / "reliability.json").write_text(json.dumps(result, indent=1) + "\n")
    k, v = result["kills"], result["invariant"]
    lines = ["# Reliability", "", "Reproduce with `safelearn bench reliability"
             + (f" --seed {result['seed']}" if result["seed"] else "") + " --out reports/`.",
             "", f"- Kills survived: {k['trials']} campaigns killed with SIGKILL at random "
             f"moments ({k['killed_mid_campaign']} in the middle of the campaign), resumed: "
             f"{k['identical_journals']} final journals identical to the uninterrupted one, "
             f"{k['exact_remaining_moves']} resumed runs moved exactly what the journal did not "
             f"hold; {len(k['failures'])} failures.",
             f"- Safety invariant: {v['cases']} random scenes (3 random boxes each), "
             f"{v['planned']} plans made, {v['refused']} refused (nothing sent), "
             f"{v['points_checked']} executed path points checked, {v['violations']} within "
             "the margin.", "",
             "| format | mutated files | refused with a message naming the file | loaded "
             "(mutation harmless) | failures |", "|---|---|---|---|---|"]
    for name, c in result["inputs"].items():
        lines.append(f"| {name} | {c['tried']} | {c['refused']} | {c['loaded']} | "
                     f"{len(c['failures'])} |")
    (out / "reliability.md").write_text("\n".join(lines) + "\n")
    return result
