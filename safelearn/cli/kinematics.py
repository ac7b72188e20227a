"""``safelearn fk``, ``ik`` and ``urdf``: the kinematics of the nominal, drifted and learned
arm, and the URDF of a robot YAML."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from ..errors import SafelearnError
from .base import RUN_DIR, command, out


def _cmd_fk(args: argparse.Namespace) -> int:
    from ..csvio import read_joints, write_poses
    from ..deformation import load_deformation
    from ..robot import load_robot
    from ..safety.scene import load_scene, tool_text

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
    from ..robot import ROBOTS_DIR, load_robot
    from ..urdf import write_urdf

    if args.all == bool(args.robot):
        raise SafelearnError("give either --robot R (with --out) or --all")
    if args.all:
        for path in sorted(ROBOTS_DIR.glob("*.yaml")):
            robot = load_robot(path)
            print(f"wrote {write_urdf(robot, path.with_suffix('.urdf'))}")
        return 0
    robot = load_robot(args.robot)
    assert robot.source is not None  # load_robot keeps the file it read
    out = Path(args.out) if args.out else robot.source.with_suffix(".urdf")
    print(f"wrote {write_urdf(robot, out)}")
    return 0


def _cmd_ik(args: argparse.Namespace) -> int:
    from ..csvio import read_pose_tool, read_poses, write_solutions
    from ..errors import InputError
    from ..ik import OK
    from ..model_io import load_model
    from ..robot import load_robot
    from ..safety.scene import TOOL_MATCH_M, load_scene, tool_text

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


def add(sub: argparse._SubParsersAction) -> None:
    """The kinematics commands."""
    p = command(sub, "fk", _cmd_fk, "forward kinematics of joint vectors (nominal or drifted arm)",
                "Tool poses of the joint vectors in a joint CSV. With --deformation, the poses "
                "of the drifted (real) arm at those commanded joints. The pose file's first "
                "line says which tool point they are of ('# tool_mm: x,y,z'), which "
                "`safelearn ik` checks against its model's.")
    p.add_argument("--robot", required=True, help="robot name or YAML path")
    p.add_argument("--scene", help="scene name or YAML: the poses of its tool point (default: "
                                   "the robot's own, the flange for the shipped robots)")
    p.add_argument("--deformation", help="deformation NAME or YAML (see below); its tool_mm, "
                                         "where it has one, is the real tool point")
    p.add_argument("--joints", required=True, help="input joint CSV (q1_rad..q6_rad)")
    out(p, "output pose CSV (x_m,y_m,z_m,qw,qx,qy,qz)")

    p = command(sub, "urdf", _cmd_urdf, "generate the URDF of robot YAML files",
                "Write the URDF of a robot YAML (the YAML is the source of truth; the "
                "committed URDFs are checked against it by tests).")
    p.add_argument("--robot", help="robot name or YAML path")
    p.add_argument("--out", help="output URDF (default: beside the YAML)")
    p.add_argument("--all", action="store_true", help="regenerate the URDF of every shipped robot")

    p = command(sub, "ik", _cmd_ik, "solve poses with a learned model",
                "Inverse kinematics of the poses in a pose CSV with the model of RUN_DIR. Rows "
                "that cannot be solved within the model's tolerance get status 'unreachable' "
                "and NaN joints. The poses must be of the tool point the model learned (a "
                "relearn in scene S: S's); a pose file whose first line says another "
                "('# tool_mm: x,y,z', as `safelearn fk` writes) is refused.", (RUN_DIR,))
    p.add_argument("--poses", required=True, help="pose CSV (x_m,y_m,z_m,qw,qx,qy,qz)")
    out(p, "solution CSV (q1_rad..q6_rad,status)")
    p.add_argument("--robot", help="robot the model must belong to (default: by its name)")
    p.add_argument("--scene", help="scene name or YAML whose tool point the poses are of: "
                                   "refused unless it is the model's")
