"""A run's certificates (tasks, workspace), the tasks simulated on them with the watch, and
the run's report."""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from ..bounds import watch_noise
from ..campaign import read_journal
from ..certificates import (
    Certificate,
    CertificationResult,
    certify_models,
    forward_pose,
    run_digests,
)
from ..deformation import Deformation
from ..errors import SafelearnError
from ..fileio import load_json_object
from ..learners import DecomposedIK, nominal_ik
from ..model_io import load_model
from ..progress import Progress, phase
from ..records import Record
from ..region_map import WorkspaceResult, member_certificate
from ..region_map import certify_workspace as workspace_certificates
from ..report.render import learned_scene, write_report
from ..robot import DEG, MM, Robot
from ..rundir import JOURNAL, STOPPED, SUMMARY, probe_dir
from ..safety.scene import Scene, as_scene, scene_differences
from ..sim.card_physics import play_task
from ..sim.faults import Fault
from ..sim.physics import PhysicsWorld
from ..sim.tasks import simulate_task
from ..tasks import CardTask, SimulationResult, TaskRun, Watch, select_tasks


def load_run(run_dir: str | Path, scene: Scene) -> tuple[DecomposedIK, list[Record]]:
    """The learned model of RUN_DIR (checked to carry the scene's tool) and its validation
    records from the journal, then the other readings the arm returned (role ``via``)."""
    _check_campaign(Path(run_dir))
    model = load_model(run_dir)
    if model.method != "decomposed":
        raise SafelearnError("certification needs a decomposed model")
    assert isinstance(model, DecomposedIK)  # the method of a DecomposedIK
    if model.robot.tool is not None and abs(model.robot.tool - scene.tcp).max() > 1e-9:
        raise SafelearnError(f"the model was learned with another tool than scene "
                             f"{scene.name!r}'s")
    # a validation reading measured again is the new one (readings(): the remeasures);
    # every other reading the arm returned (via points, the motions back onto the plan,
    # home at the end) is tested with them (bounds.validation_test)
    journal = read_journal(Path(run_dir) / JOURNAL)
    return model, ([r for r in journal.readings() if r.role == "validation"]
                   + journal.via_readings())


def _check_campaign(run_dir: Path) -> None:
    """A campaign that was stopped, or whose simulated real arm came inside a margin, is
    not a basis for certificates."""
    for d in (run_dir, probe_dir(run_dir)):
        if (d / STOPPED).exists():
            raise SafelearnError(f"{d}: the campaign was stopped (see {STOPPED}); its model "
                                 "is not certified")
    path = run_dir / SUMMARY
    if not path.exists():
        return
    summary = load_json_object(path)
    if "stopped" in summary:
        raise SafelearnError(f"{path}: the campaign was stopped; its model is not certified")
    for group in ("risk_zones_true_arm", "others_true_arm"):
        for name, d in (summary.get(group) or {}).items():
            if isinstance(d, dict) and d.get("violations"):
                raise SafelearnError(f"{path}: the simulated real arm came within the margin "
                                     f"of {name}; the campaign was not safe, its model is not "
                                     "certified")


def certify(run_dir: str | Path, scene: Scene | str | Path, tasks: list[str] | None = None,
            progress: Progress | None = None,
            workspace: WorkspaceResult | None = None) -> CertificationResult:
    """Certificates of the run's learned model and of the nominal model for the scene's card
    tasks (all, or those named), with their joint paths and the digests of the files they
    were made from; ``.save(CERT.json)`` writes CERT.json and CERT.txt. With ``workspace``
    (a WS.json of this run and scene), a task whose every waypoint lies in its certified
    cells is certified by that membership; the others as before. ``scene``: a Scene, or a
    shipped name or a YAML path (as for every use case here)."""
    scene = as_scene(scene)
    model, validation = load_run(run_dir, scene)
    robot = scene.mission_robot(model.robot)
    chosen = select_tasks(scene, tasks)
    digests = run_digests(run_dir, scene, robot)
    membership = None
    if workspace is not None:
        workspace.check_digests(digests)

        def membership(name: str, m: DecomposedIK, task: CardTask) -> Certificate | None:
            return member_certificate(workspace, name, m, task)

    with phase(progress, "certifying the learned and the nominal IK", 2 * len(chosen),
               "tasks") as tick:
        result = certify_models({"learned": model, "nominal": nominal_ik(robot)}, robot,
                                scene, chosen, validation, run_dir=str(run_dir),
                                digests=digests, progress=tick, membership=membership)
    return replace(result, note=other_scene_note(Path(run_dir), scene))


def other_scene_note(run_dir: Path, scene: Scene) -> str | None:
    """Certificates made in another scene than the run was learned in: what differs, and
    why they still stand (None: the run's own scene, or a run that does not say)."""
    path = run_dir / SUMMARY
    summary = load_json_object(path) if path.exists() else {}
    if summary.get("scene_digest") in (None, scene.digest):
        return None
    try:
        differs = ", ".join(scene_differences(learned_scene(run_dir, summary), scene)) or (
            "the file the run was learned in has changed since, so what differs is not known")
    except SafelearnError:
        differs = "the scene it was learned in is not found, so what differs is not known"
    return (f"the run was learned in scene {summary.get('scene')!r}, these certificates are "
            f"for scene {scene.name!r} (it differs in: {differs}). They stand: the model's "
            "error bound is the arm's and its readings' alone (the same robot and tool, "
            "checked), and the tasks, their paths' clearances and margins are this scene's, "
            "checked now; the campaign's own safety was that of the scene it ran in")


def certify_workspace(run_dir: str | Path, scene: Scene | str | Path, offset_mm: float = 1.0,
                      angle_deg: float = 0.1, progress: Progress | None = None,
                      ) -> WorkspaceResult:
    """Region certificates of the run's learned model and of the nominal model over the
    scene's rack workspace (regions.py): every slot's insertion line widened by
    ``offset_mm`` in x and z and ``angle_deg`` about each tool axis, in cells; with the
    digests of the files they were made from; ``.save(WS.json)``."""
    scene = as_scene(scene)
    if not scene.has_tasks:
        raise SafelearnError(f"scene {scene.name} has no rack with tasks: no workspace to "
                             "certify")
    assert scene.rack is not None  # has_tasks: a rack
    clearance = scene.rack.clearance / MM
    if not 0 <= offset_mm <= clearance or not 0 <= angle_deg <= 5:
        # further off, the card would cut into its own slot's guides, which a card task is
        # not checked against (its tolerances are meant to keep it clear of them)
        raise SafelearnError(f"--offset-mm must be within 0-{clearance:g} (the slot's "
                             "clearance) and --angle-deg within 0-5")
    model, validation = load_run(run_dir, scene)
    robot = scene.mission_robot(model.robot)
    with phase(progress, "certifying the workspace (learned and nominal IK)",
               2 * scene.rack.slots, "slot regions") as tick:
        return workspace_certificates({"learned": model, "nominal": nominal_ik(robot)},
                                      robot, scene, validation, offset_mm * MM,
                                      angle_deg * DEG, run_dir=str(run_dir),
                                      digests=run_digests(run_dir, scene, robot),
                                      progress=tick)


def simulate(run_dir: str | Path, scene: Scene | str | Path, deformation: Deformation | None,
             tasks: list[str] | None = None,
             certification: CertificationResult | None = None,
             faults: list[Fault] | None = None,
             progress: Progress | None = None,
             noise: tuple[float, float] | None = None, seed: int | None = None,
             physics: bool = False) -> SimulationResult:
    """Run the learned joints of each task on the simulated drifted arm: exactly the joint
    paths of ``certification`` (refused when its digests are not those of the run, the
    scene and the robot given), or, without one, of certificates made now.

    Each reading is watched as an executor would: at every waypoint, against the learned
    model's prediction within the certificate's bound plus what a reading's noise may add
    (bounds.watch_noise: the noise the campaign's readings showed), and never more than
    the task's tolerance leaves after that noise (tasks.Watch.of_task);
    one outside stops that task before its next waypoint. ``faults`` (faults.py; CMD
    counts the waypoints sent, over the tasks in order) rehearse what that does. The
    readings carry ``noise`` (std mm of the position per axis, rad of the rotation per
    axis; default: the run's, RUN_DIR/summary.json: the sensor that read the campaign),
    drawn from ``seed`` (default the run's). With ``physics`` every certified task's joint
    path is played once more in MuJoCo (sim/card_physics.py: servos, the card rigidly held,
    contact and friction with the guides; the faults are not rehearsed there)."""
    scene = as_scene(scene)
    model, validation = load_run(run_dir, scene)
    ran = load_json_object(Path(run_dir) / SUMMARY) if (Path(run_dir) / SUMMARY).exists() \
        else {}
    noise = noise if noise is not None else (float(ran.get("noise_mm") or 0.0),
                                             float(ran.get("noise_rad") or 0.0))
    if not all(np.isfinite(x) and x >= 0 for x in noise):
        raise SafelearnError(f"the readings' noise must be finite and >= 0, got {noise}")
    # a stream of its own: the tasks' readings are not the campaign's
    rng = np.random.default_rng([int(ran.get("seed") or 0) if seed is None else seed, 11])
    sensor = (noise[0] * MM, noise[1])
    robot = scene.mission_robot(model.robot)
    chosen = select_tasks(scene, tasks)
    if certification is not None:
        certification.check_digests(run_digests(run_dir, scene, robot))
    if certification is None:
        certification = certify_models({"learned": model}, robot, scene, chosen, validation)
    by_task = {c.task: c for c in certification.of_model("learned")}
    missing = [t.name for t in chosen if t.name not in by_task]
    if missing:
        raise SafelearnError(f"the certificates hold no learned certificate for {missing}: "
                             "certify those tasks first")
    results: list[_Simulated] = []
    sent = 0
    watch_allows = watch_noise(model, scene.prior)
    with phase(progress, "running the tasks on the simulated drifted arm", len(chosen),
               "tasks") as tick:
        for t in chosen:
            results.append(_simulated(t, by_task[t.name], model, robot, scene, deformation,
                                      faults, sent, watch_allows, sensor, rng))
            sent += results[-1].sent
            tick(len(results))
    played = None
    if physics:
        world = PhysicsWorld(robot, scene, deformation)
        certified = [t for t in chosen if by_task[t.name].certified]
        with phase(progress, "playing the certified tasks with physics (MuJoCo)",
                   len(certified), "tasks") as tick:
            played = []
            for t in certified:
                played.append(play_task(world, t, by_task[t.name].q))
                tick(len(played))
    source = None if deformation is None or deformation.source is None else \
        str(deformation.source)
    return SimulationResult.of(str(run_dir), scene.name, source,
                               [r.run for r in results], played)


@dataclass(frozen=True)
class _Simulated:
    run: TaskRun
    sent: int  # waypoints sent


def _simulated(t: CardTask, cert: Certificate, model: DecomposedIK, robot: Robot,
               scene: Scene, deformation: Deformation | None, faults: list[Fault] | None,
               sent: int, noise: tuple[float, float], sensor: tuple[float, float],
               rng: np.random.Generator) -> _Simulated:
    """One task of :func:`simulate`, watched; the waypoints it sent."""
    if len(cert.q) != len(t.poses):
        raise SafelearnError(f"the certificate of {t.name} holds {len(cert.q)} joint "
                             f"vectors, the task has {len(t.poses)} waypoints")
    b_pos, b_ori = cert.figures.bound_pos_mm, cert.figures.bound_ori_rad
    watch = None
    if np.all(np.isfinite(cert.q)) and np.isfinite(b_pos) and np.isfinite(b_ori):
        watch = Watch.of_task(forward_pose(model, cert.q), t, b_pos * 1e-3, b_ori, *noise)
    run = simulate_task(t, cert.q, robot, scene, deformation, faults=faults, start=sent,
                        watch=watch, noise=sensor, rng=rng)
    # the waypoints sent: all, or up to the one the task stopped at (a stalled one was
    # sent too, it was not answered)
    return _Simulated(replace(run, certified=cert.certified),
                      len(cert.q) if run.stopped_at is None else run.stopped_at + 1)


# ------------------------------------------------------------------ report
def report(run_dir: str | Path, out: str | Path, scene: Scene | str | Path | None = None,
           progress: Progress | None = None, command: str | None = None,
           reports: str | Path | None = None) -> Path:
    """report.html (figures embedded), report.md and report.json of a run in ``out``, from
    RUN_DIR's summary.json, journal, cert.json and (when present) sim.json; in ``scene``
    (default: the one the run was learned in, by the file it records, else by name),
    whose tool must be the model's; ``command``: what made it (shown in the report);
    ``reports``: the benchmarks' folder the error figure's curves are read from (default:
    the source tree's reports/; without one the report says they are not drawn)."""
    with phase(progress, "writing the report (figures, the 3-D view)"):
        return write_report(run_dir, out, None if scene is None else as_scene(scene), command,
                            reports)
