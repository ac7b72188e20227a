"""``safelearn certify``, ``simulate``, ``report``, ``demo``, ``operate`` and
``check-scene``: the mission around a learned model."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from ..errors import SafelearnError
from .base import (
    NOISE,
    REAL_ARM,
    ROBOT,
    RUN_DIR,
    SCENE,
    SCRIPT,
    SEED,
    command,
    creep,
    faults,
    out,
    say,
    show_obstacles,
)


def _cmd_certify(args: argparse.Namespace) -> int:
    from .. import app
    from ..progress import Progress
    from ..safety.scene import load_scene

    if args.workspace:
        if args.tasks or args.ws:
            raise SafelearnError("--workspace certifies the whole workspace: give no --tasks "
                                 "and no --ws")
        whole = app.certify_workspace(args.run_dir, load_scene(args.scene), progress=Progress(),
                                      offset_mm=args.offset_mm, angle_deg=args.angle_deg)
        whole.save(args.out)
        say(args, whole.text(), whole.to_json(), f"wrote {args.out}")
        return 0
    ws = None
    if args.ws:
        from ..region_map import load_workspace

        ws = load_workspace(args.ws)
    result = app.certify(args.run_dir, load_scene(args.scene), args.tasks, progress=Progress(),
                         workspace=ws)
    json_path, txt = result.save(args.out)
    say(args, result.text(), result.to_json(), f"wrote {json_path} and {txt}")
    return 0


def _cmd_simulate(args: argparse.Namespace) -> int:
    from .. import app
    from ..certificates import CertificationResult
    from ..deformation import load_deformation
    from ..progress import Progress
    from ..safety.scene import load_scene
    from ..sim.faults import parse_fault

    cert = CertificationResult.load(args.cert) if args.cert else None
    result = app.simulate(args.run_dir, load_scene(args.scene),
                          load_deformation(args.deformation), args.task, certification=cert,
                          faults=[parse_fault(f) for f in args.fault or []],
                          progress=Progress(),
                          noise=None if args.noise_mm is None and args.noise_rad is None else
                          (args.noise_mm or 0.0, args.noise_rad or 0.0), physics=args.physics)
    result.save(args.out)
    say(args, result.text(), result.to_json(), f"wrote {args.out}")
    return 0


def _cmd_report(args: argparse.Namespace) -> int:
    from .. import app
    from ..progress import Progress

    scene = None
    if args.scene:
        from ..safety.scene import load_scene

        scene = load_scene(args.scene)
    command = f"safelearn report {args.run_dir} --out {args.out}" + (
        f" --scene {args.scene}" if args.scene else "") + (
        f" --reports {args.reports}" if args.reports else "")
    page = app.report(args.run_dir, args.out, scene, progress=Progress(), command=command,
                      reports=args.reports)
    print(f"wrote {page} (and report.md, report.json, figures) in {args.out}")
    return 0


def _cmd_demo(args: argparse.Namespace) -> int:
    from .. import app
    from ..progress import Progress

    app.demo(Path(args.out), seed=args.seed, say=print, scene=args.scene, robot=args.robot,
             progress=Progress(), arm=args.arm, physics=True if args.physics else None)
    return 0


def _cmd_operate(args: argparse.Namespace) -> int:
    from ..deformation import load_deformation
    from ..operate import OperateOptions, operate
    from ..safety.scene import load_scene
    from ..sim.faults import parse_fault

    options = OperateOptions(
        cycles=args.cycles, noise_mm=args.noise_mm, noise_rad=args.noise_rad, seed=args.seed,
        change=load_deformation(args.change) if args.change else None,
        at_cycle=args.at_cycle, creep=tuple(creep(c) for c in args.creep or []),
        faults=tuple(parse_fault(f) for f in args.fault or []), update=not args.no_update)
    from ..progress import Progress

    summary = operate(args.run_dir, load_scene(args.scene), load_deformation(args.deformation),
                      options, args.out, resume=args.resume, progress=Progress())
    print(summary.text())
    print(f"wrote {args.out}/summary.json, report.md, operate.png, series.npz and "
          "journal.jsonl")
    return 0


def _cmd_check_scene(args: argparse.Namespace) -> int:
    from ..fileio import write_atomic
    from ..progress import Progress
    from ..robot import load_robot
    from ..safety.scene import load_scene
    from ..scene_check import check_scene

    robot = load_robot(args.robot)
    robot.check_spherical_wrist()
    scene = load_scene(args.scene)
    scripted = args.json or args.quiet  # stdout is the result's alone
    show_obstacles(scene, sys.stderr if scripted else None)
    result = check_scene(robot, scene, progress=Progress())
    if args.out:
        write_atomic(args.out, json.dumps(result.to_json(), indent=2) + "\n")
    if args.out or scripted:
        say(args, result.text(), result.to_json(), f"wrote {args.out}")
    else:
        print(result.text())
    if not result.ok:
        raise SafelearnError(f"{robot.name} cannot do the work of scene {args.scene} "
                             f"({result.first_problem()})")
    return 0


def add(sub: argparse._SubParsersAction) -> None:
    """The mission's commands."""
    _add_certify(sub)
    p = command(sub, "simulate", _cmd_simulate, "rehearse card tasks on the simulated drifted arm",
                "Send the learned joints of each task to the simulated arm with the true "
                "drift, check the card and the arm against the rack with coal along the path, "
                "and compare lateral and angular errors with the tolerances. Every waypoint's "
                "reading is watched against the certified model's prediction (the "
                "certificate's bound plus the reading's noise, never more than the task's "
                "tolerance less that noise): one outside stops that task. The readings carry "
                "the noise the run was learned with (its summary.json) unless told.",
                (RUN_DIR, SCENE, REAL_ARM, SCRIPT))
    p.add_argument("--physics", action="store_true",
                   help="also play every certified task in MuJoCo: joint servos, the card "
                        "held rigidly, contact and friction with the guides; per task the "
                        "depth reached, the guide forces, jamming (SIM.json 'physics')")
    p.add_argument("--noise-mm", type=float, metavar="MM",
                   help="std of the readings' position noise per axis, mm (default: the "
                        "run's)")
    p.add_argument("--noise-rad", type=float, metavar="RAD",
                   help="std of the readings' rotation noise per axis, rad (default: the "
                        "run's)")
    p.add_argument("--tasks", "--task", dest="task", nargs="+",
                   help="task names (default: all), e.g. insert_slot3")
    p.add_argument("--cert", help="CERT.json from `safelearn certify`: run exactly its joint "
                   "paths (refused if its digests are not those of RUN_DIR, the scene and the "
                   "robot); default: certify now")
    faults(p, "the waypoints sent (a stalled one too), over the tasks in order", "W")
    out(p, "SIM.json")

    p = command(sub, "report", _cmd_report, "write the HTML and Markdown report of a run",
                "A self-contained report.html (figures embedded as PNG), report.md and "
                "report.json: the scene with the learning knots and task poses, error against "
                "movements, the certificate table, the campaign's figures, nominal against "
                "relearned error, and the task simulation when RUN_DIR/sim.json exists.",
                (RUN_DIR,))
    p.add_argument("--scene", help="scene name or YAML to report the run in (default: the one "
                                   "it was learned in, by the file the run records, else by "
                                   "name); its tool must be the model's, and cert.json and "
                                   "sim.json, when present, must be of it")
    p.add_argument("--reports", metavar="DIR",
                   help="the benchmarks' reports folder the error figure's curves are read "
                        "from (paper_tables.json of `safelearn bench paper`; default: the "
                        "source tree's reports/; without it the report says they are not drawn)")
    out(p, "REPORT_DIR")

    p = command(sub, "demo", _cmd_demo, "run the main job on the shipped default scenario",
                "The whole mission on the shipped default scenario: a drifted PUMA 560 "
                "relearns its IK in the station module without going near the card rack "
                "(probe, safe knots, certified motions), the learned and the nominal IK are "
                "certified for the card tasks, the certified tasks run on the simulated "
                "drifted arm, and the report is written. OUT may be a previous demo's folder "
                "(replaced); a folder holding anything else is refused.", (SEED,))
    p.add_argument("--out", default="runs/demo", help="output folder (default runs/demo)")
    p.add_argument("--arm", default="kinematic", metavar="NAME",
                   help="the arm the campaign runs on (safelearn.arms entry points: "
                        "kinematic, the default; mujoco: readings from MuJoCo, and the "
                        "certified tasks played with physics)")
    p.add_argument("--physics", action="store_true",
                   help="also play the certified card tasks in MuJoCo (on with --arm mujoco)")
    p.add_argument("--robot", default="puma560",
                   help="the arm (default puma560; station_arm: a floor-mounted arm with "
                        "offsets, in its own station; another robot file needs --scene, and "
                        "its drift is drawn from the prior with --seed)")
    p.add_argument("--scene", default=None,
                   help="the scene of the mission, with card tasks (default: the robot's "
                        "station, station_rack for puma560, station_arm_rack for station_arm; "
                        "station_rack_cad: the PUMA's rack from a CAD mesh)")
    _add_operate(sub)
    p = command(sub, "check-scene", _cmd_check_scene, "can a robot do a scene's work? home and "
                "every card task checked before anything moves, and what to move if not",
                "Before anything moves: is the robot's home inside its limits and free, and is "
                "every waypoint of every card task reached by the nominal IK inside the "
                "workspace box, away from the singularities and clear with the task margin? "
                "Where a task fails, the smallest shift of the rack (50 mm steps, up to 400 "
                "mm) that makes every task pass is given. Exit 2 when the work cannot be "
                "done.", (ROBOT, SCRIPT))
    p.add_argument("scene", help="the scene (a shipped name or a YAML)")
    p.add_argument("--out", help="also write the result (JSON: each check and task, the "
                                 "advice) to this file")


def _add_certify(sub: argparse._SubParsersAction) -> None:
    p = command(sub, "certify", _cmd_certify, "certify a learned model for the card tasks",
                "For every card task of the scene: solve its waypoints, check limits, "
                "singularities, continuity, the error bound against the tolerances and the "
                "clearance with the card attached; the nominal model is certified the same "
                "way. Writes CERT.json and CERT.txt.", (RUN_DIR, SCENE, SCRIPT))
    p.add_argument("--tasks", nargs="+", help="task names (default: all), e.g. insert_slot3")
    p.add_argument("--workspace", action="store_true",
                   help="certify the rack's whole workspace instead, cell by cell: every "
                        "slot's insertion line widened by --offset-mm and --angle-deg "
                        "(writes WS.json)")
    p.add_argument("--offset-mm", type=float, default=1.0,
                   help="with --workspace: how far off a slot may be, in x and z (default 1)")
    p.add_argument("--angle-deg", type=float, default=0.1,
                   help="with --workspace: how far the tool may turn about each axis "
                        "(default 0.1)")
    p.add_argument("--ws", help="WS.json of this run (certify --workspace): a task whose "
                                "every waypoint lies in its certified cells is certified by "
                                "that membership (each certificate says which way)")
    out(p, "CERT.json (or WS.json)")


def _add_operate(sub: argparse._SubParsersAction) -> None:
    p = command(sub, "operate", _cmd_operate, "normal work with on-line relearning and "
                "drift-change detection",
                "Run work cycles (each: the scene's card tasks, from home and back) on the "
                "simulated arm with the learned model of RUN_DIR (trig basis), each task only "
                "on a valid certificate. Every reading is checked against the prior, the "
                "tracked model (a gate), the certificate (the watch) and a CUSUM of the "
                "innovations; one that passes updates the model's on-line correction (joint "
                "offsets and tool, recursive least squares with forgetting). A flag withdraws "
                "every certificate, brings the arm home the way it came and runs a short "
                "targeted campaign (the probe's certified poses) that fits the correction "
                "again and certifies the tasks again. Journaled; --resume continues an "
                "interrupted run. --deformation is the real arm at the start.",
                (RUN_DIR, SCENE, REAL_ARM, NOISE, SEED))
    p.add_argument("--cycles", type=int, required=True, help="work cycles to run")
    p.add_argument("--change", metavar="D2",
                   help="from --at-cycle on the arm is drifted by this deformation (a jump: "
                        "an encoder slip, a tool change)")
    p.add_argument("--at-cycle", type=int, metavar="K", help="the cycle of --change (0-based)")
    p.add_argument("--creep", action="append", metavar="JOINT:DEG_PER_CYCLE",
                   help="that joint's encoder offset grows this much every cycle (repeatable)")
    faults(p, "this run's movements from 0")
    p.add_argument("--no-update", action="store_true",
                   help="do not absorb the readings of work (the correction changes only by "
                        "the targeted campaigns): what the detector alone does")
    p.add_argument("--resume", action="store_true",
                   help="continue the run journaled in OUT (its readings are replayed, then the "
                        "arm goes on); the same options are required")
    out(p, "OPS_DIR")
