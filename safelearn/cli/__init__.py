"""The ``safelearn`` command: one module per group of commands (kinematics, learning, the
mission, the benchmarks), each declaring its parsers with the shared parents of
:mod:`safelearn.cli.base` and one small function per command.

Exit codes: 0 success; 2 bad input (one line on stderr naming the file and the
problem); 3 a protective stop; 1 internal error (a bug: the message says so).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

import numpy as np

from .. import __version__
from ..errors import SafelearnError, SafetyStop
from . import bench, kinematics, learning, mission
from .base import UNITS, _formatter, _Parser


def build_parser() -> argparse.ArgumentParser:
    """The ``safelearn`` parser with every command."""
    parser = _Parser(
        prog="safelearn", formatter_class=_formatter,
        description="Relearn the inverse kinematics of a drifted 6-joint arm with a spherical "
                    "wrist, with few movements kept away from the hardware it could damage.",
        epilog=UNITS,
    )
    parser.add_argument("--version", action="version", version=f"safelearn {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    kinematics.add(sub)
    learning.add(sub)
    mission.add(sub)
    bench.add(sub)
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
