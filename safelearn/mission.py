"""Certify a relearned run for the card tasks, and rehearse the tasks on the drifted arm."""

from __future__ import annotations

from pathlib import Path

from .campaign import read_journal
from .certify import Certificate, certify_task
from .deformation import Deformation
from .errors import SafelearnError
from .learners.decomposed import DecomposedIK, nominal_ik
from .model_io import load_model
from .planning import mission_robot
from .robot import load_robot
from .safety.scene import Scene
from .tasks import CardTask, card_tasks, simulate_task


def select_tasks(scene: Scene, names: list[str] | None) -> list[CardTask]:
    tasks = card_tasks(scene)
    if not tasks:
        raise SafelearnError(f"scene {scene.name!r} defines no card tasks (no rack/tasks)")
    if not names:
        return tasks
    known = {t.name: t for t in tasks}
    missing = [n for n in names if n not in known]
    if missing:
        raise SafelearnError(f"unknown task(s) {missing}; the scene has {sorted(known)}")
    return [known[n] for n in names]


def load_run(run_dir: str | Path, scene: Scene) -> tuple[DecomposedIK, list]:
    """The learned model of RUN_DIR (for the scene's mission robot) and its validation
    records from the journal."""
    model = load_model(run_dir)
    if not isinstance(model, DecomposedIK):
        raise SafelearnError("certification needs a decomposed model")
    if model.robot.tool is not None and abs(model.robot.tool - scene.tcp).max() > 1e-9:
        raise SafelearnError(f"the model was learned with another tool than scene "
                             f"{scene.name!r}'s")
    _, records, _, _ = read_journal(Path(run_dir) / "journal.jsonl")
    return model, [r for r in records if r.role == "validation"]


def certify_run(run_dir: str | Path, scene: Scene, names: list[str] | None = None,
                ) -> tuple[dict, list[Certificate]]:
    """Certificates of the learned model and of the nominal model for the tasks."""
    model, validation = load_run(run_dir, scene)
    robot = mission_robot(load_robot(model.robot.name), scene)
    tasks = select_tasks(scene, names)
    certs = []
    for name, m in (("learned", model), ("nominal", nominal_ik(robot))):
        certs += [certify_task(m, name, robot, scene, t, validation) for t in tasks]
    summary = {"tasks": len(tasks), "validation_moves": len(validation),
               **{f"{n}_certified": sum(c.status == "certified" for c in certs if c.model == n)
                  for n in ("learned", "nominal")}}
    doc = {"run_dir": str(run_dir), "scene": scene.name, "robot": robot.name,
           "summary": summary, "certificates": [c.to_json() for c in certs]}
    return doc, certs


def simulate_run(run_dir: str | Path, scene: Scene, deformation: Deformation | None,
                 names: list[str] | None = None, certificates: list[Certificate] | None = None,
                 ) -> dict:
    """Run the learned joints of each task on the simulated drifted arm."""
    model, validation = load_run(run_dir, scene)
    robot = mission_robot(load_robot(model.robot.name), scene)
    tasks = select_tasks(scene, names)
    by_task = {c.task: c for c in certificates or [] if c.model == "learned"}
    results = []
    for t in tasks:
        cert = by_task.get(t.name) or certify_task(model, "learned", robot, scene, t, validation)
        r = simulate_task(t, cert.q, robot, scene, deformation)
        r["certified"] = cert.status == "certified"
        results.append(r)
    return {"run_dir": str(run_dir), "scene": scene.name,
            "deformation": None if deformation is None or deformation.source is None
            else str(deformation.source),
            "summary": {"tasks": len(results), "succeeded": sum(r["success"] for r in results),
                        "certified": sum(r["certified"] for r in results),
                        "false_certificates": sum(r["certified"] and not r["success"]
                                                  for r in results)},
            "results": results}
