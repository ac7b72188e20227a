"""The ``safelearn`` command.

Exit codes: 0 success; 2 bad input (one line on stderr naming the file and the
problem); 1 internal error (a bug: the message says so).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence
from dataclasses import replace
from pathlib import Path

import numpy as np

from .errors import SafelearnError, SafetyStop

UNITS = """\
units and formats:
  lengths in metres and angles in radians inside files, unless a key names its
  unit (a_mm, offset_deg); human output shows mm and rad.
  joint CSV:    q1_rad,q2_rad,q3_rad,q4_rad,q5_rad,q6_rad
  pose CSV:     x_m,y_m,z_m,qw,qx,qy,qz   (tool point, unit quaternion scalar-first,
                base frame)
  solution CSV: q1_rad,...,q6_rad,status  (status ok, or a word saying why not)
  --robot NAME|PATH: a shipped robot (puma560, station_arm) or a robot YAML
  --scene NAME|PATH: a shipped scene (bare, open, station_rack, station_rack_cad,
                station_arm_rack) or a scene YAML
  --deformation NAME|PATH: a shipped drift (puma560_drift_geometric,
                puma560_drift_transmission) or a deformation YAML; its keys, all
                optional: joint_offsets_deg, transmission {amplitude_deg, phase_deg},
                dh_delta {a_mm, d_mm, alpha_deg, theta_deg}, tool_mm
exit status: 0 ok, 2 bad input (one line on stderr), 3 protective stop (a reading outside
  what the belief allows: the arm was stopped), 1 internal error (a bug)
"""


#: usage errors that deserve a pointer to what to use instead
HINTS = {"'standard'": "relearn always learns with the cross-point decomposition; the paper's "
                       "direct 6-D control is a benchmark: `safelearn bench paper`"}


class _Parser(argparse.ArgumentParser):
    """argparse that reports a usage error on one line and exits 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        hints = [h for key, h in HINTS.items() if key in message]
        extra = f" ({hints[0]})" if hints else ""
        sys.stderr.write(f"{self.prog}: error: {message}{extra} (see --help)\n")
        raise SystemExit(2)


def _formatter(prog: str) -> argparse.HelpFormatter:
    return argparse.RawDescriptionHelpFormatter(prog, max_help_position=32)


Command = Callable[[argparse.Namespace], int]


def _cmd_fk(args: argparse.Namespace) -> int:
    from .csvio import read_joints, write_poses
    from .deformation import load_deformation
    from .robot import load_robot
    from .safety.scene import load_scene, tool_text

    robot = load_robot(args.robot)
    robot.check_spherical_wrist()
    where = "the robot's own"
    if args.scene:
        robot = load_scene(args.scene).mission_robot(robot)
        where = f"scene {args.scene}"
    q = read_joints(args.joints)
    tool = robot.tool
    if args.deformation:
        drift = load_deformation(args.deformation)
        T = drift.fk(robot, q)
        if drift.tool is not None:
            tool, where = drift.tool, f"the real one of {args.deformation}"
    else:
        T = robot.fk(q)
    out = write_poses(args.out, T, tool)
    print(f"wrote {len(q)} poses of {robot.name}"
          f"{' (drifted by ' + str(args.deformation) + ')' if args.deformation else ''} to {out}"
          f"; tool point {tool_text(tool)} ({where}), written on its first line")
    return 0



def _cmd_urdf(args: argparse.Namespace) -> int:
    from .robot import ROBOTS_DIR, load_robot
    from .urdf import write_urdf

    if args.all == bool(args.robot):
        raise SafelearnError("give either --robot R (with --out) or --all")
    if args.all:
        for path in sorted(ROBOTS_DIR.glob("*.yaml")):
            robot = load_robot(path)
            print(f"wrote {write_urdf(robot, path.with_suffix('.urdf'))}")
        return 0
    robot = load_robot(args.robot)
    out = Path(args.out) if args.out else robot.source.with_suffix(".urdf")
    print(f"wrote {write_urdf(robot, out)}")
    return 0


def _cmd_relearn(args: argparse.Namespace) -> int:
    from . import app
    from .deformation import load_deformation
    from .planning import RelearnOptions
    from .progress import Progress
    from .robot import load_robot
    from .safety.scene import load_scene
    from .sim.faults import parse_fault

    robot = load_robot(args.robot)
    robot.check_spherical_wrist()
    drift = load_deformation(args.deformation) if args.deformation else None
    options = RelearnOptions(method=args.method, basis=args.basis, degree=args.degree,
                             knots=args.knots, budget=args.budget, residual=args.residual,
                             orientation=args.orientation, noise_mm=args.noise_mm,
                             noise_rad=args.noise_rad,
                             seed=args.seed, probe=not args.no_probe)
    scene = load_scene(args.scene) if args.scene else None  # default: the plan's, or open
    summary = app.relearn(robot, drift, options, args.out, scene=scene, plan_path=args.plan,
                          resume=args.resume, progress=Progress(),
                          accept_changes=args.accept_changes, arm_at=args.arm_at,
                          faults=[parse_fault(f) for f in args.fault or []])
    print(summary.text())
    print(f"model, journal and summary in {args.out}/")
    return 0


def _cmd_plan(args: argparse.Namespace) -> int:
    from . import app
    from .planning import RelearnOptions, costs_text
    from .progress import Progress
    from .robot import load_robot
    from .safety.scene import load_scene

    robot = load_robot(args.robot)
    robot.check_spherical_wrist()
    scene = load_scene(args.scene)
    options = RelearnOptions(basis=args.basis, degree=args.degree, knots=args.knots,
                             residual=args.residual, seed=args.seed)
    plan = app.plan(robot, scene, options, progress=Progress())
    plan.save(args.out)
    print(f"plan for {robot.name} in {scene.name}: {plan.summary.text()}")
    if plan.meta.movements:
        print(f"movements: {costs_text(plan.meta.movements)}")
    print(f"wrote {args.out}")
    return 0


def _cmd_certify(args: argparse.Namespace) -> int:
    from . import app
    from .errors import SafelearnError
    from .progress import Progress
    from .safety.scene import load_scene

    if args.workspace:
        if args.tasks or args.ws:
            raise SafelearnError("--workspace certifies the whole workspace: give no --tasks "
                                 "and no --ws")
        ws = app.certify_workspace(args.run_dir, load_scene(args.scene), progress=Progress(),
                                   offset_mm=args.offset_mm, angle_deg=args.angle_deg)
        ws.save(args.out)
        print(ws.text())
        print(f"wrote {args.out}")
        return 0
    ws = None
    if args.ws:
        from .workspace import load_workspace

        ws = load_workspace(args.ws)
    result = app.certify(args.run_dir, load_scene(args.scene), args.tasks, progress=Progress(),
                         workspace=ws)
    json_path, txt = result.save(args.out)
    print(result.text())
    print(f"wrote {json_path} and {txt}")
    return 0


def _cmd_simulate(args: argparse.Namespace) -> int:
    from . import app
    from .certificates import CertificationResult
    from .deformation import load_deformation
    from .progress import Progress
    from .safety.scene import load_scene
    from .sim.faults import parse_fault

    cert = CertificationResult.load(args.cert) if args.cert else None
    result = app.simulate(args.run_dir, load_scene(args.scene),
                          load_deformation(args.deformation), args.task, certification=cert,
                          faults=[parse_fault(f) for f in args.fault or []],
                          progress=Progress())
    result.save(args.out)
    print(result.text())
    print(f"wrote {args.out}")
    return 0


def _cmd_ik(args: argparse.Namespace) -> int:
    from .csvio import read_pose_tool, read_poses, write_solutions
    from .errors import InputError
    from .ik import OK
    from .model_io import load_model
    from .robot import load_robot
    from .safety.scene import TOOL_MATCH_M, load_scene, tool_text

    robot = load_robot(args.robot) if args.robot else None
    model = load_model(args.run_dir, robot)
    tool = np.asarray(model.robot.tool, float)
    if args.scene:  # the scene's tool point must be the one the model learned
        load_scene(args.scene).check_tool(tool, f"the model in {args.run_dir}")
    said = read_pose_tool(args.poses)
    if said is not None and np.abs(said - tool).max() >= TOOL_MATCH_M:
        raise InputError(args.poses, "line 1", f"poses of the tool point {tool_text(said)}, "
                         f"but the model in {args.run_dir} was learned for "
                         f"{tool_text(tool)}: make the poses for that tool (fk --scene) or "
                         "use a model learned with this one")
    T = read_poses(args.poses)
    sol = model.solve(T)
    q = np.where((sol.status == OK)[:, None], sol.q, np.nan)
    write_solutions(args.out, q, list(sol.status))
    told = "as the pose file says" if said is not None else \
        "the pose file does not say which: its poses are taken to be of it"
    print(f"solved {int(sol.ok.sum())}/{len(T)} poses ok; wrote {args.out}; the model's tool "
          f"point {tool_text(tool)} ({told})")
    return 0


def _seed(text: str) -> int:
    """A seed: an integer in [0, 2^31) (OMPL's and numpy's generators take it)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if not 0 <= value < 2**31:
        raise argparse.ArgumentTypeError(f"must be in [0, 2^31), got {value}")
    return value


def _study(args: argparse.Namespace):  # noqa: ANN202
    from .bench.study import StudyOptions

    if args.workers is not None and args.workers < 1:
        raise SafelearnError(f"--workers must be at least 1, not {args.workers}")
    return StudyOptions(workers=args.workers, scheduler=args.scheduler, seed=args.seed,
                        resume=args.resume)


def _cmd_bench(args: argparse.Namespace) -> int:
    from .bench import campaign, certify, compare, operate, paper, reliability, workers, workspace

    names = {"paper": paper.run, "compare": compare.run, "campaign": campaign.run,
             "certify": certify.run, "reliability": reliability.run, "workers": workers.run,
             "workspace": workspace.run, "operate": operate.run}
    if args.name == "all":  # each in a process of its own, as its "Reproduce with" command
        import subprocess

        for name in names:
            cmd = [sys.executable, "-m", "safelearn.cli", "bench", name, "--out", args.out]
            cmd += ["--quick"] if args.quick else []
            cmd += ["--seed", str(args.seed)] if args.seed else []
            cmd += ["--resume"] if args.resume else []
            cmd += ["--trials", str(args.trials)] if args.trials is not None else []
            cmd += ["--workers", str(args.workers)] if args.workers is not None else []
            cmd += ["--scheduler", args.scheduler] if args.scheduler else []
            if subprocess.run(cmd).returncode != 0:
                raise SafelearnError(f"bench {name} failed (its output is above)")
        print(f"reports in {args.out}")
        return 0
    todo = [args.name]
    for name in todo:
        if name not in names:
            raise SafelearnError(f"unknown benchmark {name!r}; expected one of "
                                 f"{sorted(names) + ['all']}")
        print(f"bench {name}:", flush=True)
        kwargs = {}
        if name == "certify":
            kwargs = {"trials": args.trials, "noise_mm": args.noise_mm,
                      "noise_rad": args.noise_rad, "faults": args.faults,
                      "study": _study(args)}
        elif name in ("campaign", "reliability"):
            kwargs = {"study": _study(args)}
        elif name == "compare":  # its figures are timings: in this process unless asked
            study = _study(args)
            if args.workers is None and args.scheduler is None:
                study = replace(study, workers=1)
            kwargs = {"study": study}
        elif name == "workers":
            kwargs = {"trials": args.trials, "workers": args.workers, "seed": args.seed}
        elif name == "workspace":
            kwargs = {"seed": args.seed}
        elif name == "operate":
            kwargs = {"seed": args.seed, "study": _study(args)}
        names[name](Path(args.out), say=print, quick=args.quick, **kwargs)
    print(f"reports in {args.out}")
    return 0


def _cmd_report(args: argparse.Namespace) -> int:
    from . import app
    from .progress import Progress

    scene = None
    if args.scene:
        from .safety.scene import load_scene

        scene = load_scene(args.scene)
    command = f"safelearn report {args.run_dir} --out {args.out}" + (
        f" --scene {args.scene}" if args.scene else "")
    page = app.report(args.run_dir, args.out, scene, progress=Progress(), command=command)
    print(f"wrote {page} (and report.md, report.json, figures) in {args.out}")
    return 0


def _cmd_demo(args: argparse.Namespace) -> int:
    from . import app
    from .progress import Progress

    app.demo(Path(args.out), seed=args.seed, say=print, scene=args.scene, robot=args.robot,
             progress=Progress())
    return 0


def _creep(spec: str) -> tuple[int, float]:
    """``JOINT:DEG_PER_CYCLE`` -> (0-based joint, rad per cycle)."""
    from .errors import InputError
    from .robot import DEG

    try:
        joint, rate = spec.split(":")
        j, r = int(joint), float(rate)
        if not 1 <= j <= 6 or not np.isfinite(r):
            raise ValueError
    except ValueError:
        raise InputError(None, "--creep", f"{spec!r}: expected JOINT:DEG_PER_CYCLE, JOINT "
                         "1-6 and a finite rate in degrees per cycle") from None
    return j - 1, r * DEG


def _cmd_operate(args: argparse.Namespace) -> int:
    from .deformation import load_deformation
    from .operate import OperateOptions, operate
    from .safety.scene import load_scene
    from .sim.faults import parse_fault

    options = OperateOptions(
        cycles=args.cycles, noise_mm=args.noise_mm, noise_rad=args.noise_rad, seed=args.seed,
        change=load_deformation(args.change) if args.change else None,
        at_cycle=args.at_cycle, creep=tuple(_creep(c) for c in args.creep or []),
        faults=tuple(parse_fault(f) for f in args.fault or []), update=not args.no_update)
    from .progress import Progress

    summary = operate(args.run_dir, load_scene(args.scene), load_deformation(args.deformation),
                      options, args.out, resume=args.resume, progress=Progress())
    print(summary.text())
    print(f"wrote {args.out}/summary.json, report.md, operate.png, series.npz and "
          "journal.jsonl")
    return 0


def _cmd_check_scene(args: argparse.Namespace) -> int:
    from .errors import SafelearnError
    from .robot import load_robot
    from .safety.scene import load_scene
    from .scene_check import check_scene

    robot = load_robot(args.robot)
    robot.check_spherical_wrist()
    result = check_scene(robot, load_scene(args.scene))
    print(result.text())
    if not result.ok:
        raise SafelearnError(f"{robot.name} cannot do the work of scene {args.scene} "
                             f"({result.first_problem()})")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="safelearn", formatter_class=_formatter,
        description="Relearn the inverse kinematics of a drifted 6-joint arm with a spherical "
                    "wrist, with few movements kept away from the hardware it could damage.",
        epilog=UNITS,
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)

    p = sub.add_parser("fk", help="forward kinematics of joint vectors (nominal or drifted arm)",
                       formatter_class=_formatter, epilog=UNITS,
                       description="Tool poses of the joint vectors in a joint CSV. With "
                                   "--deformation, the poses of the drifted (real) arm at those "
                                   "commanded joints. The pose file's first line says which "
                                   "tool point they are of ('# tool_mm: x,y,z'), which "
                                   "`safelearn ik` checks against its model's.")
    p.add_argument("--robot", required=True, help="robot name or YAML path")
    p.add_argument("--scene", help="scene name or YAML: the poses of its tool point (default: "
                                   "the robot's own, the flange for the shipped robots)")
    p.add_argument("--deformation", help="deformation NAME or YAML (see below); its tool_mm, "
                                         "where it has one, is the real tool point")
    p.add_argument("--joints", required=True, help="input joint CSV (q1_rad..q6_rad)")
    p.add_argument("--out", required=True, help="output pose CSV (x_m,y_m,z_m,qw,qx,qy,qz)")
    p.set_defaults(func=_cmd_fk)

    p = sub.add_parser("urdf", help="generate the URDF of robot YAML files",
                       formatter_class=_formatter, epilog=UNITS,
                       description="Write the URDF of a robot YAML (the YAML is the source of "
                                   "truth; the committed URDFs are checked against it by tests).")
    p.add_argument("--robot", help="robot name or YAML path")
    p.add_argument("--out", help="output URDF (default: beside the YAML)")
    p.add_argument("--all", action="store_true", help="regenerate the URDF of every shipped robot")
    p.set_defaults(func=_cmd_urdf)

    p = sub.add_parser("relearn", help="relearn the IK of a (simulated) drifted arm",
                       formatter_class=_formatter, epilog=UNITS,
                       description="Plan the learning movements, execute them on the simulated "
                                   "arm (drifted by --deformation) with a journal, fit the IK "
                                   "model and write RUN_DIR/{model.json,model.npz,journal.jsonl,"
                                   "summary.json}. Defaults: the decomposition with the trig "
                                   "basis of degree 2 on 5 knots per axis (exact for geometric "
                                   "drift, captures transmission error).")
    p.add_argument("--robot", default="puma560", help="robot name or YAML path (default puma560)")
    p.add_argument("--deformation", help="deformation NAME or YAML of the simulated arm "
                   "(default: none, the nominal arm)")
    p.add_argument("--scene", help="scene name or YAML (default: open, the arm on its deck; "
                   "station_rack: the module with the card rack; bare: the paper's setting, "
                   "the flange alone, with the _flange drift files)")
    p.add_argument("--plan", help="execute this plan (made earlier by `safelearn plan`)")
    p.add_argument("--method", default="decomposed", choices=["decomposed"],
                   help="the cross-point decomposition (the only method a campaign learns; "
                        "the paper's direct 6-D control is `safelearn bench paper`)")
    p.add_argument("--basis", default="trig", choices=["psom", "trig"],
                   help="function representation (default trig)")
    p.add_argument("--degree", type=int, default=2, help="trig degree per axis (default 2)")
    p.add_argument("--knots", type=int, help="knots per axis of each grid")
    p.add_argument("--budget", type=int, help="movement budget: the most knots that fit")
    p.add_argument("--residual", action="store_true",
                   help="learn only the deviations from the nominal kinematics")
    p.add_argument("--orientation", default="paper5", choices=["paper5", "matrix9"],
                   help="rotation elements used by the orientation search (default paper5)")
    p.add_argument("--noise-mm", type=float, default=0.0,
                   help="std of the simulated position measurement noise, mm (default 0); "
                        "with noise the plan reads again the theta knots where the fit "
                        "would spread it most (at most 30 readings)")
    p.add_argument("--noise-rad", type=float, default=0.0,
                   help="std of the simulated orientation measurement noise per axis, rad "
                        "(default 0)")
    p.add_argument("--seed", type=_seed, default=0, help="random seed (default 0)")
    p.add_argument("--out", required=True, help="RUN_DIR to write")
    p.add_argument("--resume", action="store_true",
                   help="continue an interrupted RUN_DIR: the arm is read first and brought "
                        "back onto the plan along a certified motion; another drift, noise "
                        "or seed than the journal's is refused")
    p.add_argument("--accept-changes", action="store_true",
                   help="with --resume: accept another drift, noise or seed than the journal's")
    p.add_argument("--fault", action="append", metavar="SPEC",
                   help="inject a fault into the simulated arm (repeatable): "
                        "outlier:CMD:DX,DY,DZ[:RX,RY,RZ] (the reading of movement CMD off by "
                        "that, mm, and turned by that rotation vector, rad), "
                        "slip:CMD:JOINT:DEG (joint JOINT really DEG off from movement CMD on),"
                        " stall:CMD (no answer at movement CMD)")
    p.add_argument("--arm-at", default="journal", choices=["journal", "home"],
                   help="with --resume (simulation): the arm rests where the journal left it "
                        "(default) or was homed meanwhile")
    p.add_argument("--no-probe", action="store_true",
                   help="plan the campaign with the scene's prior, without the probe (by "
                        "default about 30 movements far from every obstacle calibrate the "
                        "arm first, and the campaign is planned and watched with the bound "
                        "they support; RUN_DIR/probe/; a scene without obstacles, such as "
                        "bare, has no probe). A --plan is always run as planned")
    p.set_defaults(func=_cmd_relearn)

    p = sub.add_parser("plan", help="plan a safe relearning campaign in a scene",
                       formatter_class=_formatter, epilog=UNITS,
                       description="Choose the learning knots that are free with the margin "
                                   "(theta0 and one wrist pose per theta knot), order them and "
                                   "certify every joint-space motion, with OMPL detours where a "
                                   "straight motion is not free. Writes PLAN.json (deterministic "
                                   "for a seed).")
    p.add_argument("--robot", default="puma560", help="robot name or YAML path (default puma560)")
    p.add_argument("--scene", required=True, help="scene name or YAML path")
    p.add_argument("--knots", type=int, help="knots per axis of each grid (default: from "
                   "2*degree+1 up, one more in the theta grid of a scene with tasks, until "
                   "the trig fit on the safe knots is well determined)")
    p.add_argument("--basis", default="trig", choices=["psom", "trig"])
    p.add_argument("--degree", type=int, default=2, help="trig degree (default 2)")
    p.add_argument("--residual", action="store_true", help="learn deviations from nominal")
    p.add_argument("--seed", type=_seed, default=0, help="random seed (default 0)")
    p.add_argument("--out", required=True, help="PLAN.json to write")
    p.set_defaults(func=_cmd_plan)

    p = sub.add_parser("certify", help="certify a learned model for the card tasks",
                       formatter_class=_formatter, epilog=UNITS,
                       description="For every card task of the scene: solve its waypoints, "
                                   "check limits, singularities, continuity, the error bound "
                                   "against the tolerances and the clearance with the card "
                                   "attached; the nominal model is certified the same way. "
                                   "Writes CERT.json and CERT.txt.")
    p.add_argument("run_dir", help="RUN_DIR written by `safelearn relearn`")
    p.add_argument("--scene", required=True, help="scene name or YAML path")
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
    p.add_argument("--out", required=True, help="CERT.json (or WS.json) to write")
    p.set_defaults(func=_cmd_certify)

    p = sub.add_parser("simulate", help="rehearse card tasks on the simulated drifted arm",
                       formatter_class=_formatter, epilog=UNITS,
                       description="Send the learned joints of each task to the simulated "
                                   "arm with the true drift, check the card and the arm "
                                   "against the rack with fcl along the path, and compare "
                                   "lateral and angular errors with the tolerances. Every "
                                   "waypoint's reading is watched against the certified "
                                   "model's prediction (the certificate's bound plus the "
                                   "reading's noise): one outside stops that task.")
    p.add_argument("run_dir", help="RUN_DIR written by `safelearn relearn`")
    p.add_argument("--scene", required=True, help="scene name or YAML path")
    p.add_argument("--deformation", required=True, help="deformation NAME or YAML of the real arm")
    p.add_argument("--task", nargs="+", help="task names (default: all)")
    p.add_argument("--cert", help="CERT.json from `safelearn certify`: run exactly its joint "
                   "paths (refused if its digests are not those of RUN_DIR, the scene and the "
                   "robot); default: certify now")
    p.add_argument("--fault", action="append", metavar="SPEC",
                   help="inject a fault into the simulated arm (repeatable): "
                        "outlier:W:DX,DY,DZ[:RX,RY,RZ] (the reading of waypoint W off by that, "
                        "mm, and turned by that rotation vector, rad), "
                        "slip:W:JOINT:DEG (joint JOINT really DEG off from waypoint W on), "
                        "stall:W (no answer at waypoint W); W counts the waypoints sent "
                        "(a stalled one too), over the tasks in order")
    p.add_argument("--out", required=True, help="SIM.json to write")
    p.set_defaults(func=_cmd_simulate)

    p = sub.add_parser("ik", help="solve poses with a learned model",
                       formatter_class=_formatter, epilog=UNITS,
                       description="Inverse kinematics of the poses in a pose CSV with the model "
                                   "of RUN_DIR. Rows that cannot be solved within the model's "
                                   "tolerance get status 'unreachable' and NaN joints. The poses "
                                   "must be of the tool point the model learned (a relearn in "
                                   "scene S: S's); a pose file whose first line says another "
                                   "('# tool_mm: x,y,z', as `safelearn fk` writes) is refused.")
    p.add_argument("run_dir", help="RUN_DIR written by `safelearn relearn`")
    p.add_argument("--poses", required=True, help="pose CSV (x_m,y_m,z_m,qw,qx,qy,qz)")
    p.add_argument("--out", required=True, help="solution CSV (q1_rad..q6_rad,status)")
    p.add_argument("--robot", help="robot the model must belong to (default: by its name)")
    p.add_argument("--scene", help="scene name or YAML whose tool point the poses are of: "
                                   "refused unless it is the model's")
    p.set_defaults(func=_cmd_ik)

    p = sub.add_parser("report", help="write the HTML and Markdown report of a run",
                       formatter_class=_formatter, epilog=UNITS,
                       description="A self-contained report.html (figures embedded as PNG), "
                                   "report.md and report.json: the scene with the learning "
                                   "knots and task poses, error against movements, the "
                                   "certificate table, the campaign's figures, nominal against "
                                   "relearned error, and the task simulation when "
                                   "RUN_DIR/sim.json exists.")
    p.add_argument("run_dir", help="RUN_DIR written by `safelearn relearn --scene ...`")
    p.add_argument("--scene", help="scene name or YAML to report the run in (default: the one "
                                   "it was learned in, by the file the run records, else by "
                                   "name); its tool must be the model's, and cert.json and "
                                   "sim.json, when present, must be of it")
    p.add_argument("--out", required=True, help="REPORT_DIR to write")
    p.set_defaults(func=_cmd_report)

    p = sub.add_parser("bench", help="reproduce the paper's tables and compare learners",
                       formatter_class=_formatter, epilog=UNITS,
                       description="Benchmarks that write JSON, Markdown and figures under "
                                   "--out. paper: the paper's Tables 1 and 2, relearning tables "
                                   "and the targets on fresh drifts (a few minutes). campaign: "
                                   "relearning inside the station against the open scene. "
                                   "certify: soundness of the task certificates over random "
                                   "drifts (--faults: under faults). compare: calibration, "
                                   "pinocchio DLS and analytic IK against the learners. "
                                   "reliability: mutated inputs, killed campaigns, random "
                                   "scenes. workers: one certify study in this process and "
                                   "on --workers N Dask workers (same results? how much "
                                   "faster?). workspace: the rack's workspace certified for "
                                   "the demo's run, checked with random tasks and poses on "
                                   "the true arm. operate: work cycles with on-line "
                                   "relearning: no change, a slip, a tool change, a creep "
                                   "(with and without the update), false alarms under the "
                                   "noise model. Studies run their trials on Dask with "
                                   "--workers/--scheduler and resume with --resume.")
    p.add_argument("name", help="paper, compare, campaign, certify, reliability, workers, "
                                "workspace, operate, or all")
    p.add_argument("--trials", type=int, help="certify: number of random drifts (default "
                                              "100); workers: of its study (default 8)")
    p.add_argument("--faults", action="store_true",
                   help="certify: the fault study (named beyond-prior drifts, one reading "
                        "1-10 mm off at random or high-leverage knots, drifts 1.5-10x the "
                        "prior) instead of drifts inside the prior")
    p.add_argument("--noise-mm", type=float, default=0.0,
                   help="certify: position measurement noise of the arm, mm (default 0)")
    p.add_argument("--noise-rad", type=float, default=0.0,
                   help="certify: orientation measurement noise of the arm per axis, rad "
                        "(default 0)")
    p.add_argument("--seed", type=_seed, default=0,
                   help="the study's master seed: every trial's draws follow from it "
                        "(default 0)")
    p.add_argument("--workers", type=int,
                   help="trials in parallel on a local Dask cluster of N processes (default: "
                        "the machine's cores; 1: in this process, without Dask)")
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="run the trials on a running Dask cluster instead, e.g. "
                        "tcp://10.0.0.5:8786 (its workers need this safelearn installed)")
    p.add_argument("--resume", action="store_true",
                   help="continue the study journaled in REPORT.trials.jsonl (without it the "
                        "journal is moved aside and the study starts afresh)")
    p.add_argument("--out", default="reports", help="output folder (default reports/)")
    p.add_argument("--quick", action="store_true", help="a reduced run (for tests)")
    p.set_defaults(func=_cmd_bench)

    p = sub.add_parser("demo", help="run the main job on the shipped default scenario",
                       formatter_class=_formatter, epilog=UNITS)
    p.add_argument("--out", default="runs/demo", help="output folder (default runs/demo)")
    p.add_argument("--seed", type=_seed, default=0, help="random seed (default 0)")
    p.add_argument("--robot", default="puma560",
                   help="the arm (default puma560; station_arm: a floor-mounted arm with "
                        "offsets, in its own station; another robot file needs --scene, and "
                        "its drift is drawn from the prior with --seed)")
    p.add_argument("--scene", default=None,
                   help="the scene of the mission, with card tasks (default: the robot's "
                        "station, station_rack for puma560, station_arm_rack for station_arm; "
                        "station_rack_cad: the PUMA's rack from a CAD mesh)")
    p.set_defaults(func=_cmd_demo)

    p = sub.add_parser("operate", help="normal work with on-line relearning and drift-change "
                       "detection", formatter_class=_formatter, epilog=UNITS,
                       description="Run work cycles (each: the scene's card tasks, from home "
                                   "and back) on the simulated arm with the learned model of "
                                   "RUN_DIR, each task only on a valid certificate. Every "
                                   "reading is checked against the prior, the tracked model "
                                   "(a gate), the certificate (the watch) and a CUSUM of the "
                                   "innovations; one that passes updates the model's on-line "
                                   "correction (joint offsets and tool, recursive least "
                                   "squares with forgetting). A flag withdraws every "
                                   "certificate, brings the arm home the way it came and runs "
                                   "a short targeted campaign (the probe's certified poses) "
                                   "that fits the correction again and certifies the tasks "
                                   "again. Journaled; --resume continues an interrupted run.")
    p.add_argument("run_dir", help="RUN_DIR written by `safelearn relearn` (trig basis)")
    p.add_argument("--scene", required=True, help="scene name or YAML path (with card tasks)")
    p.add_argument("--deformation", required=True,
                   help="deformation NAME or YAML of the real arm at the start")
    p.add_argument("--cycles", type=int, required=True, help="work cycles to run")
    p.add_argument("--noise-mm", type=float, default=0.0,
                   help="std of the simulated position reading noise, mm (default 0)")
    p.add_argument("--noise-rad", type=float, default=0.0,
                   help="std of the simulated orientation reading noise per axis, rad "
                        "(default 0)")
    p.add_argument("--seed", type=_seed, default=0, help="random seed (default 0)")
    p.add_argument("--change", metavar="D2",
                   help="from --at-cycle on the arm is drifted by this deformation (a jump: "
                        "an encoder slip, a tool change)")
    p.add_argument("--at-cycle", type=int, metavar="K", help="the cycle of --change (0-based)")
    p.add_argument("--creep", action="append", metavar="JOINT:DEG_PER_CYCLE",
                   help="that joint's encoder offset grows this much every cycle (repeatable)")
    p.add_argument("--fault", action="append", metavar="SPEC",
                   help="inject a fault into the simulated arm (repeatable): "
                        "outlier:CMD:DX,DY,DZ[:RX,RY,RZ], slip:CMD:JOINT:DEG, stall:CMD; CMD "
                        "counts this "
                        "run's movements from 0")
    p.add_argument("--no-update", action="store_true",
                   help="do not absorb the readings of work (the correction changes only by "
                        "the targeted campaigns): what the detector alone does")
    p.add_argument("--resume", action="store_true",
                   help="continue the run journaled in OUT (its readings are replayed, then the "
                        "arm goes on); the same options are required")
    p.add_argument("--out", required=True, help="OPS_DIR to write")
    p.set_defaults(func=_cmd_operate)

    p = sub.add_parser("check-scene", help="can a robot do a scene's work? home and every "
                       "card task checked before anything moves, and what to move if not",
                       formatter_class=_formatter, epilog=UNITS)
    p.add_argument("scene", help="the scene (a shipped name or a YAML)")
    p.add_argument("--robot", default="puma560", help="the robot (default puma560)")
    p.set_defaults(func=_cmd_check_scene)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # usage errors (already printed on one line) and --help
        return int(exc.code or 0)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    np.seterr(all="ignore")
    try:
        return int(args.func(args) or 0)
    except SafetyStop as exc:
        sys.stderr.write(f"safelearn {args.command}: {' '.join(str(exc).split())}\n")
        return 3
    except SafelearnError as exc:
        msg = " ".join(str(exc).split())
        sys.stderr.write(f"safelearn {args.command}: error: {msg}\n")
        return 2
    except KeyboardInterrupt:
        sys.stderr.write(f"safelearn {args.command}: interrupted\n")
        return 130
    except Exception as exc:  # noqa: BLE001 - the last line of defence
        sys.stderr.write(f"safelearn {args.command}: internal error (a bug, please report it): "
                         f"{type(exc).__name__}: {' '.join(str(exc).split())}\n")
        return 1


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
