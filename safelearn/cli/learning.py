"""``safelearn relearn`` and ``plan``: a relearning campaign on the simulated drifted arm,
and a certified campaign plan alone."""

from __future__ import annotations

import argparse

from .base import (
    GRIDS,
    NOISE,
    ROBOT,
    SCENE,
    SCRIPT,
    SEED,
    command,
    faults,
    out,
    say,
    show_obstacles,
)


def _cmd_relearn(args: argparse.Namespace) -> int:
    from .. import app
    from ..deformation import load_deformation
    from ..planning import RelearnOptions
    from ..progress import Progress
    from ..robot import load_robot
    from ..safety.scene import load_scene
    from ..sim.faults import parse_fault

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
                          faults=[parse_fault(f) for f in args.fault or []], arm=args.arm)
    say(args, summary.text(), summary.to_json(), f"model, journal and summary in {args.out}/")
    return 0


def _cmd_plan(args: argparse.Namespace) -> int:
    from .. import app
    from ..planning import RelearnOptions, costs_text
    from ..progress import Progress
    from ..robot import load_robot
    from ..safety.scene import load_scene

    robot = load_robot(args.robot)
    robot.check_spherical_wrist()
    scene = load_scene(args.scene)
    options = RelearnOptions(basis=args.basis, degree=args.degree, knots=args.knots,
                             residual=args.residual, seed=args.seed)
    show_obstacles(scene)
    plan = app.plan(robot, scene, options, progress=Progress())
    plan.save(args.out)
    print(f"plan for {robot.name} in {scene.name}: {plan.summary.text()}")
    if plan.meta.movements:
        print(f"movements: {costs_text(plan.meta.movements)}")
    print(f"wrote {args.out}")
    return 0


def add(sub: argparse._SubParsersAction) -> None:
    """The learning commands."""
    p = command(sub, "relearn", _cmd_relearn, "relearn the IK of a (simulated) drifted arm",
                "Plan the learning movements, execute them on the simulated arm (drifted by "
                "--deformation) with a journal, fit the IK model and write "
                "RUN_DIR/{model.json,model.npz,journal.jsonl,summary.json}. Defaults: the "
                "decomposition with the trig basis of degree 2 on 5 knots per axis (exact for "
                "geometric drift, captures transmission error). With reading noise the plan "
                "reads again the theta knots where the fit would spread it most (at most 30 "
                "readings).", (ROBOT, GRIDS, NOISE, SEED, SCRIPT))
    p.add_argument("--deformation", help="deformation NAME or YAML of the simulated arm "
                   "(default: none, the nominal arm)")
    p.add_argument("--scene", help="scene name or YAML (default: open, the arm on its deck; "
                   "station_rack: the module with the card rack; bare: the paper's setting, "
                   "the flange alone, with the _flange drift files)")
    p.add_argument("--plan", help="execute this plan (made earlier by `safelearn plan`)")
    p.add_argument("--method", default="decomposed", choices=["decomposed"],
                   help="the cross-point decomposition (the only method a campaign learns; "
                        "the paper's direct 6-D control is `safelearn bench paper`)")
    p.add_argument("--budget", type=int, help="movement budget: the most knots that fit")
    p.add_argument("--orientation", default="paper5", choices=["paper5", "matrix9"],
                   help="rotation elements used by the orientation search (default paper5)")
    out(p, "RUN_DIR")
    p.add_argument("--resume", action="store_true",
                   help="continue an interrupted RUN_DIR: the arm is read first and brought "
                        "back onto the plan along a certified motion; another drift, noise "
                        "or seed than the journal's is refused")
    p.add_argument("--accept-changes", action="store_true",
                   help="with --resume: accept another drift, noise or seed than the journal's")
    faults(p, "the movements of the run from 0 (the probe's first)")
    p.add_argument("--arm", default="kinematic", metavar="NAME",
                   help="the arm the campaign runs on, found by name in the entry-point group "
                        "safelearn.arms (safelearn/arm.py): kinematic (default: the "
                        "simulated drifted arm), mujoco (its readings from MuJoCo after the "
                        "servos settle), or an arm another package installs")
    p.add_argument("--arm-at", default="journal", choices=["journal", "home"],
                   help="with --resume (simulation): the arm rests where the journal left it "
                        "(default) or was homed meanwhile")
    p.add_argument("--no-probe", action="store_true",
                   help="plan the campaign with the scene's prior, without the probe (by "
                        "default about 30 movements far from every obstacle calibrate the "
                        "arm first, and the campaign is planned and watched with the bound "
                        "they support; RUN_DIR/probe/; a scene without obstacles, such as "
                        "bare, has no probe). A --plan is always run as planned")

    p = command(sub, "plan", _cmd_plan, "plan a safe relearning campaign in a scene",
                "Choose the learning knots that are free with the margin (theta0 and one wrist "
                "pose per theta knot), order them and certify every joint-space motion, with "
                "OMPL detours where a straight motion is not free. Writes PLAN.json "
                "(deterministic for a seed).", (ROBOT, SCENE, GRIDS, SEED))
    out(p, "PLAN.json")
