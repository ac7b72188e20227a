"""The ``safelearn`` command.

Exit codes: 0 success; 2 bad input (one line on stderr naming the file and the
problem); 1 internal error (a bug: the message says so).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from .errors import SafelearnError

UNITS = """\
units and formats:
  lengths in metres and angles in radians inside files, unless a key names its
  unit (a_mm, offset_deg); human output shows mm and rad.
  joint CSV:    q1_rad,q2_rad,q3_rad,q4_rad,q5_rad,q6_rad
  pose CSV:     x_m,y_m,z_m,qw,qx,qy,qz   (tool point, unit quaternion scalar-first,
                base frame)
  solution CSV: q1_rad,...,q6_rad,status  (status ok, or a word saying why not)
  --robot NAME|PATH: NAME is a file stem in robots/ (puma560, station_arm)
exit status: 0 ok, 2 bad input (one line on stderr), 1 internal error (a bug)
"""


class _Parser(argparse.ArgumentParser):
    """argparse that reports a usage error on one line and exits 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        sys.stderr.write(f"{self.prog}: error: {message} (see --help)\n")
        raise SystemExit(2)


def _formatter(prog: str) -> argparse.HelpFormatter:
    return argparse.RawDescriptionHelpFormatter(prog, max_help_position=32)


Command = Callable[[argparse.Namespace], int]


def _cmd_fk(args: argparse.Namespace) -> int:
    from .csvio import read_joints, write_poses
    from .deformation import load_deformation
    from .robot import load_robot

    robot = load_robot(args.robot)
    robot.check_spherical_wrist()
    q = read_joints(args.joints)
    if args.deformation:
        T = load_deformation(args.deformation).fk(robot, q)
    else:
        T = robot.fk(q)
    out = write_poses(args.out, T)
    print(f"wrote {len(q)} poses of {robot.name}"
          f"{' (drifted by ' + str(args.deformation) + ')' if args.deformation else ''} to {out}")
    return 0


def _cmd_urdf(args: argparse.Namespace) -> int:
    from .robot import ROBOTS_DIR, load_robot
    from .urdf import write_urdf

    if args.all == bool(args.robot):
        raise SafelearnError("give either --robot R (with --out) or --all")
    if args.all:
        for path in sorted(ROBOTS_DIR.glob("*.yaml")):
            text = path.read_text(encoding="utf-8")
            if "dh:" not in text:  # deformation files live here too
                continue
            robot = load_robot(path)
            print(f"wrote {write_urdf(robot, path.with_suffix('.urdf'))}")
        return 0
    robot = load_robot(args.robot)
    out = Path(args.out) if args.out else robot.source.with_suffix(".urdf")
    print(f"wrote {write_urdf(robot, out)}")
    return 0


def _cmd_demo(args: argparse.Namespace) -> int:
    from .demo import run_demo

    return run_demo(Path(args.out), seed=args.seed)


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
                                   "commanded joints.")
    p.add_argument("--robot", required=True, help="robot name or YAML path")
    p.add_argument("--deformation", help="deformation YAML (design.md format)")
    p.add_argument("--joints", required=True, help="input joint CSV (q1_rad..q6_rad)")
    p.add_argument("--out", required=True, help="output pose CSV (x_m,y_m,z_m,qw,qx,qy,qz)")
    p.set_defaults(func=_cmd_fk)

    p = sub.add_parser("urdf", help="generate robots/*.urdf from the robot YAML files",
                       formatter_class=_formatter, epilog=UNITS,
                       description="Write the URDF of a robot YAML (the YAML is the source of "
                                   "truth; the committed URDFs are checked against it by tests).")
    p.add_argument("--robot", help="robot name or YAML path")
    p.add_argument("--out", help="output URDF (default: beside the YAML)")
    p.add_argument("--all", action="store_true", help="regenerate every robot in robots/")
    p.set_defaults(func=_cmd_urdf)

    p = sub.add_parser("demo", help="run the main job on the shipped default scenario",
                       formatter_class=_formatter, epilog=UNITS)
    p.add_argument("--out", default="runs/demo", help="output folder (default runs/demo)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.set_defaults(func=_cmd_demo)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    np.seterr(all="ignore")
    try:
        return int(args.func(args) or 0)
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
