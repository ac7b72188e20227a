"""``safelearn bench``: the benchmarks and Monte-Carlo studies that write reports/."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING

from ..errors import SafelearnError
from .base import NOISE, command, seed

if TYPE_CHECKING:
    from ..bench.study import StudyOptions

#: the benchmarks, each a module of safelearn.bench with ``run(out, say, quick, ...)``
BENCHMARKS = ("paper", "compare", "campaign", "certify", "reliability", "workers", "workspace",
              "operate", "plan", "physics")


def _study(args: argparse.Namespace) -> StudyOptions:
    from ..bench.study import StudyOptions

    if args.workers is not None and args.workers < 1:
        raise SafelearnError(f"--workers must be at least 1, not {args.workers}")
    return StudyOptions(workers=args.workers, scheduler=args.scheduler, seed=args.seed,
                        resume=args.resume)


def _cmd_bench(args: argparse.Namespace) -> int:
    from ..bench import (
        campaign,
        certify,
        compare,
        operate,
        paper,
        reliability,
        workers,
        workspace,
    )
    from ..bench import physics as physics_bench
    from ..bench import plan as plan_bench

    names: dict[str, Callable[..., dict]] = {
        "paper": paper.run, "compare": compare.run, "campaign": campaign.run,
        "certify": certify.run, "reliability": reliability.run, "workers": workers.run,
        "workspace": workspace.run, "operate": operate.run, "plan": plan_bench.run,
        "physics": physics_bench.run}
    if args.name == "all":  # each in a process of its own, as its "Reproduce with" command
        import subprocess

        if args.robot or args.scene:
            raise SafelearnError("--robot and --scene choose the robot and scene of `bench "
                                 "certify` only, not of `bench all`")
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
        kwargs: dict[str, object] = {}
        if (args.robot or args.scene) and name != "certify":
            raise SafelearnError("--robot and --scene choose the robot and scene of `bench "
                                 "certify` only")
        if name == "certify":
            kwargs = {"trials": args.trials, "noise_mm": args.noise_mm,
                      "noise_rad": args.noise_rad, "faults": args.faults,
                      "study": _study(args),
                      "kinds": tuple(args.kinds.split(",")) if args.kinds else None,
                      "physics": args.physics}
            kwargs.update({k: v for k, v in (("robot_name", args.robot),
                                             ("scene_name", args.scene)) if v})
        elif name in ("campaign", "reliability"):
            kwargs = {"study": _study(args)}
        elif name == "compare":  # its figures are timings: in this process unless asked
            study = _study(args)
            if args.workers is None and args.scheduler is None:
                study = replace(study, workers=1)
            kwargs = {"study": study}
        elif name == "workers":
            kwargs = {"trials": args.trials, "workers": args.workers, "seed": args.seed}
        elif name in ("workspace", "physics"):
            kwargs = {"seed": args.seed}
        elif name == "operate":
            kwargs = {"seed": args.seed, "study": _study(args)}
        elif name == "plan":
            if args.baseline is not None and not (Path(args.baseline) / "safelearn").is_dir():
                raise SafelearnError(f"--baseline {args.baseline}: not a source tree of "
                                     "safelearn (no safelearn/ folder in it)")
            kwargs = {"baseline_dir": None if args.baseline is None else Path(args.baseline)}
        if args.baseline is not None and name != "plan":
            raise SafelearnError("--baseline is an option of `bench plan` only")
        names[name](Path(args.out), say=print, quick=args.quick, **kwargs)
    print(f"reports in {args.out}")
    return 0


def add(sub: argparse._SubParsersAction) -> None:
    """The benchmarks' command."""
    p = command(sub, "bench", _cmd_bench, "reproduce the paper's tables and compare learners",
                "Benchmarks that write JSON, Markdown and figures under --out. paper: the "
                "paper's Tables 1 and 2, relearning tables and the targets on fresh drifts (a "
                "few minutes). campaign: relearning inside the station against the open scene. "
                "certify: soundness of the task certificates over random drifts (--faults: "
                "under faults; --noise-mm/--noise-rad: the arm's reading noise). compare: "
                "calibration, pinocchio DLS and analytic IK against the learners. reliability: "
                "mutated inputs, killed campaigns, random scenes. workers: one certify study "
                "in this process and on --workers N Dask workers (same results? how much "
                "faster?). workspace: the rack's workspace certified for the demo's run, "
                "checked with random tasks and poses on the true arm. operate: work cycles "
                "with on-line relearning: no change, a slip, a tool change, a creep (with and "
                "without the update), false alarms under the noise model. plan: planning's "
                "time and collision work per phase in four scenes, relearn's planning and the "
                "demo's time (--baseline DIR: another code's plans beside). physics: the demo's "
                "card tasks played in MuJoCo, the learned and the nominal IK's, and where a "
                "card seats beside the certified bounds. Studies run their "
                "trials on Dask with --workers/--scheduler and resume with --resume.",
                (NOISE,))
    p.add_argument("name", help=", ".join(BENCHMARKS) + ", or all")
    p.add_argument("--trials", type=int, help="certify: number of random drifts (default "
                                              "100); workers: of its study (default 8)")
    p.add_argument("--faults", action="store_true",
                   help="certify: the fault study (named beyond-prior drifts, one reading "
                        "1-10 mm off at random or high-leverage knots, drifts 1.5-10x the "
                        "prior, a link grown after the probe, a joint slipped at the end or "
                        "at a via point, a moved tool) instead of drifts inside the prior")
    p.add_argument("--kinds", metavar="K1,K2",
                   help="certify --faults: only these kinds of trials, in turn, without the "
                        "named drifts (outlier_random, outlier_leverage, turn_random, "
                        "turn_leverage, beyond_prior, grow_after_probe, slip_last, slip_via, "
                        "tool_shift); its report files name them")
    p.add_argument("--physics", action="store_true",
                   help="certify: each finished trial's certified tasks also played in MuJoCo "
                        "(seated, jammed, guide forces); its report files end in _physics")
    p.add_argument("--seed", type=seed, default=0,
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
    p.add_argument("--robot", help="certify: the robot of the study (a shipped name or a "
                                   "YAML; default puma560)")
    p.add_argument("--scene", help="certify: the scene of the study, with card tasks (a "
                                   "shipped name or a YAML; default station_rack); its report "
                                   "files are named after both")
    p.add_argument("--baseline", metavar="DIR",
                   help="plan: a source tree of another safelearn (e.g. a git worktree of an "
                        "earlier commit) whose plans are made and timed beside")
    p.add_argument("--out", default="reports", help="output folder (default reports/)")
    p.add_argument("--quick", action="store_true",
                   help="a reduced run (for tests; certify: its report files end in _quick)")
