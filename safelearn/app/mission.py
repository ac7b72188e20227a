"""``demo``: the whole mission on the shipped default scenario, in a folder of its own."""

from __future__ import annotations

import shutil
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..certificates import CertificationResult
from ..deformation import load_deformation, sample_deformation
from ..errors import SafelearnError
from ..fileio import JsonResult, write_atomic
from ..planning import RelearnOptions
from ..progress import Progress
from ..resources import data_path
from ..robot import load_robot
from ..rundir import CERT, DEMO_FILES, DRIFT, REPORT, SIM
from ..safety.scene import load_scene
from ..scene_check import require_scene
from ..tasks import SimulationResult
from .certified import certify, report, simulate
from .relearning import relearn
from .summaries import RelearnSummary

Say = Callable[[str], None]

#: each shipped robot's station: the scene ``demo --robot NAME`` runs the mission in
DEMO_SCENES = {"puma560": "station_rack", "station_arm": "station_arm_rack"}

@dataclass(frozen=True)
class DemoResult(JsonResult):
    """The demo's results: the relearning summary, the certificates, the simulation of the
    certified tasks (None when none was certified) and the report page."""

    relearn: RelearnSummary
    certification: CertificationResult
    simulation: SimulationResult | None
    report: str




def clear_demo_dir(out: Path) -> None:
    """Make ``out`` ready for a demo: absent, empty, or a previous demo's folder (it holds
    only what a demo writes, DEMO_FILES and their temporary files, which are removed).
    Anything else is refused before anything is removed: a demo never deletes a user's
    files (``--out .`` or a folder of one's own)."""
    if not out.exists():
        return
    if not out.is_dir():
        raise SafelearnError(f"{out} exists and is not a folder: choose another --out")
    entries = list(out.iterdir())
    foreign = sorted(p.name for p in entries if p.name not in DEMO_FILES
                     and not (p.name.startswith(".") and p.name.endswith(".tmp")))
    if foreign:
        shown = ", ".join(foreign[:4]) + (f" and {len(foreign) - 4} more" if len(foreign) > 4
                                          else "")
        raise SafelearnError(f"{out} holds files a demo does not write ({shown}): choose "
                             "another --out (nothing was removed)")
    for p in entries:
        if p.is_dir() and not p.is_symlink():
            shutil.rmtree(p)
        else:
            p.unlink()


def demo(out: str | Path, seed: int = 0, say: Say = lambda _: None,
         progress: Progress | None = None,
         scene: str | Path | None = None, robot: str = "puma560", arm: str = "kinematic",
         physics: bool | None = None) -> DemoResult:
    """The whole mission on the shipped default scenario.

    A drifted PUMA 560 (drifts/puma560_drift_transmission.yaml: encoder offsets, gear
    error, DH deltas, its gripper 2 mm off) relearns its IK inside the station module of
    scenes/station_rack.yaml without going near the card rack; the learned IK (and the
    nominal one) is certified for the card tasks; the certified tasks insert and extract
    a card in every slot of the simulated arm; the report is written. ``say`` receives
    the lines to show. ``scene``: another scene with card tasks (a file or a shipped name;
    default the robot's station, DEMO_SCENES); ``robot``: another robot (shipped or a
    file), whose drift is then drawn from the deformation prior with ``seed`` (and written
    to OUT/drift.yaml). OUT may be a previous demo's folder (replaced); a folder with other
    files in it is refused (:func:`clear_demo_dir`). ``arm``: the arm the campaign runs on
    (arm.py: ``kinematic``, ``mujoco``, or a plug-in's); ``physics``: the certified tasks
    also played in MuJoCo (default: with the mujoco arm).
    """
    physics = (arm == "mujoco") if physics is None else physics
    out = Path(out)
    arm_robot = load_robot(robot)
    if scene is None:
        if arm_robot.name not in DEMO_SCENES:
            raise SafelearnError(f"no shipped station for robot {arm_robot.name!r} (there "
                                 f"are {sorted(DEMO_SCENES)}): give --scene")
        scene = DEMO_SCENES[arm_robot.name]
    station = load_scene(scene)
    if not station.has_tasks:
        raise SafelearnError(f"scene {station.name} has no card tasks: the mission needs a "
                             "rack with tasks")
    require_scene(arm_robot, station)
    clear_demo_dir(out)
    if arm_robot.name == "puma560":
        drift = load_deformation(data_path("drifts", "puma560_drift_transmission.yaml"))
    else:  # any other robot: a drift of the prior, kept with the run
        import yaml

        out.mkdir(parents=True, exist_ok=True)
        drawn = sample_deformation(np.random.default_rng(seed), tool=station.tcp)
        write_atomic(out / DRIFT, yaml.safe_dump(drawn.to_dict(), sort_keys=False))
        drift = load_deformation(out / DRIFT)
    assert drift.source is not None  # load_deformation keeps the file it read
    say(f"1/4 relearning {arm_robot.name} drifted by {drift.source.name} in scene "
        f"{station.name} (safe knots, certified motions) ...")
    summary = relearn(arm_robot, drift, RelearnOptions(seed=seed), out, scene=station,
                      progress=progress, arm=arm)
    _say_relearned(summary, say)
    say("2/4 certifying the card tasks ...")
    cert = certify(out, station, progress=progress)
    cert.save(out / CERT)
    s = cert.summary
    say(f"    learned IK: {s.learned_certified}/{s.tasks} tasks certified; nominal IK: "
        f"{s.nominal_certified}/{s.tasks}")
    say("3/4 inserting and extracting a card in every slot of the simulated drifted arm ...")
    done = [c.task for c in cert.of_model("learned") if c.certified]
    sim = simulate(out, station, drift, done, cert, progress=progress,
                   physics=physics) if done else None
    if sim:
        sim.save(out / SIM)
        m = sim.summary
        worst = max(r.lateral_mm for r in sim.results)
        say(f"    {m.succeeded}/{m.tasks} certified tasks succeeded (worst lateral error "
            f"{worst:.3g} mm), {m.false_certificates} false certificates")
        if sim.physics is not None:
            say("    " + sim.text().splitlines()[-2])  # the physics line
    else:
        say("    no task certified: nothing is sent near the rack")
    say("4/4 writing the report ...")
    page = report(out, out / REPORT, progress=progress,
                  command=f"safelearn demo --out {out} --seed {seed} --robot "
                          f"{arm_robot.name} --scene {station.name}"
                          + (f" --arm {arm}" if arm != "kinematic" else "")
                          + (" --physics" if physics and arm != "mujoco" else ""))
    say(f"results in {out}/ (model, plan, journal, summary, cert, sim); report: {page}")
    return DemoResult(summary, cert, sim, str(page))


def _say_relearned(summary: RelearnSummary, say: Say) -> None:
    """The demo's lines on the relearning: the probe, the movements, the closest the
    drifted arm came to each risk zone, the nominal and the relearned IK's errors."""
    p = summary.plan
    if summary.probe is not None:
        say(f"    {summary.probe.text()}")
    say(f"    {summary.movements} movements ({summary.probe_movements} probe, "
        f"{summary.observations} observations, {summary.via_points} via points); "
        f"{p.knots_unsafe} of {p.knots_total} knots unsafe, {p.detours} OMPL detours, "
        f"planned in {summary.plan_s:.0f} s")
    for zone, r in (summary.risk_zones_true_arm or {}).items():
        say(f"    closest the drifted arm came to the {zone}: {r.min_distance_m * 1e3:.1f} mm "
            f"(margin {r.margin_m * 1e3:.0f} mm, {r.violations} violations)")
    nominal, learned = summary.nominal_check, summary.simulated_check
    assert nominal is not None and learned is not None  # the demo's relearn checks both
    say(f"    nominal IK on the drifted arm:   position error mean {nominal.pos_mean_mm:.3f} "
        f"mm (max {nominal.pos_max_mm:.3f}), orientation {nominal.ori_mean_rad:.2e} rad")
    say(f"    relearned IK on the drifted arm: position error mean {learned.pos_mean_mm:.2e} "
        f"mm (max {learned.pos_max_mm:.2e}), orientation {learned.ori_mean_rad:.2e} rad "
        f"(max {learned.ori_max_rad:.2e}), {learned.unreachable} unreachable")
