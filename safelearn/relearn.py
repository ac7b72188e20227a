"""One relearning run: plan the learning movements, execute them, fit, save RUN_DIR.

RUN_DIR holds model.json + model.npz, journal.jsonl and summary.json.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .arm import Noise, SimulatedArm
from .campaign import run_campaign
from .deformation import Deformation
from .errors import SafelearnError
from .ik import error_stats, pose_errors
from .learners.decomposed import DecomposedConfig, DecomposedLearner
from .learners.standard import StandardLearner
from .model_io import save_model
from .robot import Robot


@dataclass(frozen=True)
class RelearnOptions:
    """What ``safelearn relearn`` is asked to do (see its --help)."""

    method: str = "decomposed"
    basis: str = "trig"
    degree: int = 2
    knots: int | None = None
    budget: int | None = None
    residual: bool = False
    orientation: str = "paper5"
    noise_mm: float = 0.0
    seed: int = 0


def knots_for(options: RelearnOptions) -> int:
    """Knots per axis: given, or the most the budget allows, or the fewest the basis needs."""
    if options.knots is not None and options.budget is not None:
        raise SafelearnError("give --knots or --budget, not both")
    minimum = 2 * options.degree + 1 if options.basis == "trig" else 2
    if options.method == "standard":
        minimum = 2
    if options.knots is not None:
        return options.knots
    if options.budget is None:
        return max(minimum, 3)
    extra = 0 if options.method == "standard" else 3
    power = 6 if options.method == "standard" else 3
    factor = 1 if options.method == "standard" else 2
    n = minimum
    while factor * (n + 1) ** power + extra <= options.budget:
        n += 1
    if factor * n**power + extra > options.budget:
        raise SafelearnError(f"a budget of {options.budget} movements is too small: this method "
                             f"needs at least {factor * minimum**power + extra}")
    return n


def make_learner(robot: Robot, options: RelearnOptions):  # noqa: ANN201
    n = knots_for(options)
    if options.method == "standard":
        return StandardLearner(robot, n=n, orientation=options.orientation)
    if options.method != "decomposed":
        raise SafelearnError(f"unknown method {options.method!r}; expected decomposed or standard")
    cfg = DecomposedConfig(n_theta=n, n_nu=n, basis=options.basis, degree=options.degree,
                           residual=options.residual, orientation=options.orientation,
                           dx="grid" if options.noise_mm > 0 else "three")
    return DecomposedLearner(robot, cfg)


def relearn(robot: Robot, deformation: Deformation | None, options: RelearnOptions,
            run_dir: str | Path, resume: bool = False, progress=None,  # noqa: ANN001
            n_check: int = 400) -> dict:
    """Relearn the IK of a simulated drifted arm in free space; returns the summary."""
    run_dir = Path(run_dir)
    learner = make_learner(robot, options)
    samples = learner.samples()
    arm = SimulatedArm(robot, deformation, Noise(position_mm=options.noise_mm),
                       rng=np.random.default_rng(options.seed))
    t0 = time.perf_counter()
    records = run_campaign(arm, samples, run_dir, resume=resume, progress=progress)
    t1 = time.perf_counter()
    model = learner.fit(records)
    t2 = time.perf_counter()
    save_model(model, run_dir)
    summary = {
        "robot": robot.name, "method": options.method, "basis": options.basis,
        "degree": options.degree, "residual": options.residual,
        "orientation": options.orientation, "knots_per_axis": knots_for(options),
        "movements": arm.movements, "planned_movements": len(samples),
        "grid_movements": sum(s.role in ("theta", "nu", "direct") for s in samples),
        "extra_movements": sum(s.role in ("omega0", "dx") for s in samples),
        "noise_mm": options.noise_mm, "seed": options.seed,
        "execute_s": t1 - t0, "fit_s": t2 - t1,
    }
    if hasattr(model, "f_learned"):
        for name in ("f", "g"):
            fn = getattr(model, f"{name}_learned")
            if hasattr(fn, "condition"):
                summary[f"{name}_condition"] = fn.condition
        summary["tolerances"] = {"position_mm": model.tolerances[0],
                                 "orientation": model.tolerances[1]}
    if n_check:
        summary["simulated_check"] = simulated_check(model, arm, n_check, options.seed)
    (run_dir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
    return summary


def simulated_check(model, arm: SimulatedArm, n: int, seed: int) -> dict:  # noqa: ANN001
    """Error of the learned IK on ``n`` random workspace poses of the simulated true arm
    (simulation only: uses the true drift, makes no movements)."""
    robot = arm.robot
    q = np.random.default_rng(seed + 1).uniform(robot.ws_lower, robot.ws_upper, (n, 6))
    return evaluate(model, arm, q)


def evaluate(model, arm: SimulatedArm, q_test: np.ndarray) -> dict:  # noqa: ANN001
    """Solve the true poses of commanded joints ``q_test`` (n, 6) and measure the error of
    the pose the arm really reaches at the solution (every query counts, ok or not)."""
    T = arm.true_pose(q_test)
    t = time.perf_counter()
    sol = model.solve(T)
    dt = time.perf_counter() - t
    pos, ori = pose_errors(T, arm.true_pose(sol.q))
    out = error_stats(pos, ori)
    out.update(poses=len(q_test), unreachable=int((~sol.ok).sum()), queries_per_s=len(q_test) / dt)
    return out
