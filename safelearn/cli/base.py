"""What every ``safelearn`` command shares: the one-line usage errors, the help layout, the
units text, and the parent parsers of the arguments several commands take (``--robot``,
``--scene``, RUN_DIR, ``--seed``, the reading noise, the learner's grids) with their
argument types."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from typing import TYPE_CHECKING, TextIO

import numpy as np

if TYPE_CHECKING:
    from ..safety.scene import Scene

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
  --deformation NAME|PATH: a shipped drift or a deformation YAML; its keys, all
                optional: joint_offsets_deg, transmission {amplitude_deg, phase_deg},
                dh_delta {a_mm, d_mm, alpha_deg, theta_deg}, tool_mm; the shipped ones:
{drifts}
exit status: 0 ok, 2 bad input (one line on stderr), 3 protective stop (a reading outside
  what the belief allows: the arm was stopped), 1 internal error (a bug)
"""


def _drifts() -> str:
    """The shipped drifts' names, wrapped under the units text's --deformation."""
    from textwrap import wrap

    from ..resources import data_dir

    names = sorted(p.stem for p in data_dir("drifts").glob("*.yaml"))
    return "\n".join(wrap(", ".join(names), 84, initial_indent=" " * 16,
                          subsequent_indent=" " * 16))


UNITS = UNITS.replace("{drifts}", _drifts())

#: usage errors that deserve a pointer to what to use instead
HINTS = {"'standard'": "relearn always learns with the cross-point decomposition; the paper's "
                       "direct 6-D control is a benchmark: `safelearn bench paper`"}

Command = Callable[[argparse.Namespace], int]


class _Parser(argparse.ArgumentParser):
    """argparse that reports a usage error on one line and exits 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        hints = [h for key, h in HINTS.items() if key in message]
        extra = f" ({hints[0]})" if hints else ""
        sys.stderr.write(f"{self.prog}: error: {message}{extra} (see --help)\n")
        raise SystemExit(2)


def _formatter(prog: str) -> argparse.HelpFormatter:
    return argparse.RawDescriptionHelpFormatter(prog, max_help_position=32)


def command(sub: argparse._SubParsersAction, name: str, func: Command, help: str,
            description: str | None = None,
            parents: tuple[argparse.ArgumentParser, ...] = ()) -> argparse.ArgumentParser:
    """A subcommand ``name`` running ``func``, with the shared help layout and units text
    and the arguments of ``parents``."""
    p = sub.add_parser(name, help=help, description=description, formatter_class=_formatter,
                       epilog=UNITS, parents=list(parents))
    p.set_defaults(func=func)
    return p


def seed(text: str) -> int:
    """A seed: an integer in [0, 2^31) (OMPL's and numpy's generators take it)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if not 0 <= value < 2**31:
        raise argparse.ArgumentTypeError(f"must be in [0, 2^31), got {value}")
    return value


def creep(spec: str) -> tuple[int, float]:
    """``JOINT:DEG_PER_CYCLE`` -> (0-based joint, rad per cycle)."""
    from ..errors import InputError
    from ..robot import DEG

    try:
        joint, rate = spec.split(":")
        j, r = int(joint), float(rate)
        if not 1 <= j <= 6 or not np.isfinite(r):
            raise ValueError
    except ValueError:
        raise InputError(None, "--creep", f"{spec!r}: expected JOINT:DEG_PER_CYCLE, JOINT "
                         "1-6 and a finite rate in degrees per cycle") from None
    return j - 1, r * DEG


def _parent() -> argparse.ArgumentParser:
    return argparse.ArgumentParser(add_help=False)


ROBOT = _parent()
ROBOT.add_argument("--robot", default="puma560",
                   help="robot name or YAML path (default puma560)")

SCENE = _parent()
SCENE.add_argument("--scene", required=True, help="scene name or YAML path")

RUN_DIR = _parent()
RUN_DIR.add_argument("run_dir", help="RUN_DIR written by `safelearn relearn`")

SEED = _parent()
SEED.add_argument("--seed", type=seed, default=0, help="random seed (default 0)")

REAL_ARM = _parent()
REAL_ARM.add_argument("--deformation", required=True,
                      help="deformation NAME or YAML of the real arm")

NOISE = _parent()
NOISE.add_argument("--noise-mm", type=float, default=0.0,
                   help="std of the simulated position reading noise, mm (default 0)")
NOISE.add_argument("--noise-rad", type=float, default=0.0,
                   help="std of the simulated orientation reading noise per axis, rad "
                        "(default 0)")

SCRIPT = _parent()
SCRIPT.add_argument("--json", action="store_true",
                    help="print the result's JSON document on stdout instead of its text "
                         "(the file written holds the same; progress stays on stderr)")
SCRIPT.add_argument("--quiet", action="store_true",
                    help="print only the result's last line (its summary)")


def say(args: argparse.Namespace, text: str, doc: dict, wrote: str) -> None:
    """A command's result on stdout: its ``text`` and where it ``wrote`` it, or with
    ``--json`` the JSON ``doc``, or with ``--quiet`` the text's last line."""
    import json

    if getattr(args, "json", False):
        print(json.dumps(doc, indent=2, default=str))  # as the file: Infinity where unbounded
    elif getattr(args, "quiet", False):
        print(text.rstrip().splitlines()[-1] if text.strip() else wrote)
    else:
        print(text)
        print(wrote)


GRIDS = _parent()
GRIDS.add_argument("--basis", default="trig", choices=["psom", "trig"],
                   help="function representation (default trig)")
GRIDS.add_argument("--degree", type=int, default=2, help="trig degree per axis (default 2)")
GRIDS.add_argument("--knots", type=int,
                   help="knots per axis of each grid (default: from 2*degree+1 up, one more "
                        "in the theta grid of a scene with tasks, until the trig fit on the "
                        "safe knots is well determined)")
GRIDS.add_argument("--residual", action="store_true",
                   help="learn only the deviations from the nominal kinematics")


def show_obstacles(scene: Scene, file: TextIO | None = None) -> None:
    """Print every obstacle of ``scene`` with its size and centre as read (a wrong unit
    shows before anything is planned), on stdout or ``file``."""
    print(f"obstacles of {scene.name} (sizes as read: check the units):", file=file)
    print("\n".join(f"  {o.text()}" for o in scene.obstacles), file=file)


def out(p: argparse.ArgumentParser, what: str) -> None:
    """The required ``--out``: ``what`` it writes."""
    p.add_argument("--out", required=True, help=f"{what} to write")


def faults(p: argparse.ArgumentParser, counts: str, letter: str = "CMD") -> None:
    """``--fault SPEC`` (repeatable): a fault injected into the simulated arm; ``letter``
    names the count ``counts`` describes."""
    p.add_argument("--fault", action="append", metavar="SPEC",
                   help=f"inject a fault into the simulated arm (repeatable): "
                        f"outlier:{letter}:DX,DY,DZ[:RX,RY,RZ] (the reading at {letter} off by "
                        f"that, mm, and turned by that rotation vector, rad), "
                        f"slip:{letter}:JOINT:DEG (joint JOINT really DEG off from {letter} "
                        f"on), stall:{letter} (no answer at {letter}), grow:{letter}:LINK:MM "
                        f"(link LINK's d really MM longer from {letter} on: the arm changes "
                        f"silently); {letter} counts {counts}")
