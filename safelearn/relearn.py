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
from .campaign import read_journal
from .deformation import Deformation
from .errors import SafelearnError
from .fileio import write_atomic
from .ik import error_stats, pose_errors
from .learners.decomposed import DecomposedConfig
from .model_io import save_model
from .robot import Robot
from .safety.scene import Scene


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
    """Knots per axis of the decomposition: given, or the most the budget allows at 2 n^3 + 3
    movements (budget_plan then checks the real plan), or the fewest the basis needs."""
    if options.knots is not None and options.budget is not None:
        raise SafelearnError("give --knots or --budget, not both")
    minimum = 2 * options.degree + 1 if options.basis == "trig" else 2
    if options.knots is not None:
        return options.knots
    if options.budget is None:
        return max(minimum, 3)
    n = minimum
    while 2 * (n + 1) ** 3 + 3 <= options.budget:
        n += 1
    if 2 * n**3 + 3 > options.budget:
        raise SafelearnError(f"a budget of {options.budget} movements is too small: this method "
                             f"needs at least {2 * minimum**3 + 3}")
    return n


def relearn(robot: Robot, deformation: Deformation | None, options: RelearnOptions,
            run_dir: str | Path, scene: Scene | None = None, plan_path: str | Path | None = None,
            resume: bool = False, progress=None, n_check: int = 400) -> dict:  # noqa: ANN001
    """A relearning campaign on the simulated drifted arm: plan (or load a plan), execute it
    with the journal, fit, save RUN_DIR, and check the result in simulation."""
    from .campaign import execute_plan
    from .planning import learner_for, make_plan, mission_robot
    from .safety.audit import risk_zone_distances
    from .safety.scene import load_scene
    from .safety.traversal import load_plan

    run_dir = Path(run_dir)
    scene = load_scene("open") if scene is None else scene
    mrobot = mission_robot(robot, scene)
    t0 = time.perf_counter()
    own_plan = run_dir / "plan.json"
    if plan_path is not None:
        plan = load_plan(plan_path)
    elif resume and own_plan.exists():
        plan = load_plan(own_plan)
    else:
        if options.method != "decomposed":
            raise SafelearnError("a campaign plan is made for the decomposition; the direct "
                                 "(standard) method is a benchmark: `safelearn bench paper`")
        if (run_dir / "journal.jsonl").exists():
            raise SafelearnError(f"{run_dir / 'journal.jsonl'} exists: use --resume to continue "
                                 "it, or another --out")
        plan = budget_plan(robot, scene, options) if options.budget is not None else \
            make_plan(robot, scene, decomposed_config(options), options.seed,
                      auto_knots=options.knots is None)[0]
        run_dir.mkdir(parents=True, exist_ok=True)
        plan.save(own_plan)
    if plan.scene_digest != scene.digest:
        raise SafelearnError(f"the plan was made for another scene than {scene.name!r} "
                             "(digest mismatch)")
    t1 = time.perf_counter()
    arm = SimulatedArm(mrobot, deformation, Noise(position_mm=options.noise_mm),
                       rng=np.random.default_rng(options.seed))
    records = execute_plan(arm, plan, run_dir, resume=resume, progress=progress)
    t2 = time.perf_counter()
    learner = learner_for(plan, robot, scene)
    model = learner.fit(records)
    t3 = time.perf_counter()
    save_model(model, run_dir)
    cfg = learner.config
    summary = {
        "robot": robot.name, "scene": scene.name, "method": "decomposed", "basis": cfg.basis,
        "degree": cfg.degree, "residual": cfg.residual, "orientation": cfg.orientation,
        "knots_per_axis": {"theta": list(cfg.theta_counts), "nu": list(cfg.nu_counts)},
        "movements": len(plan.commands), "observations": len(records),
        "via_points": int(np.sum(plan.sample_of < 0)),
        "movements_this_run": arm.movements,
        "knots_left_out_or_filled": {"theta": len(model.missing_theta),
                                     "nu": len(model.missing_nu)},
        "plan": plan.summary, "noise_mm": options.noise_mm, "seed": options.seed,
        "plan_s": t1 - t0, "execute_s": t2 - t1, "fit_s": t3 - t2,
        "f_condition": getattr(model.f_learned, "condition", None),
        "g_condition": getattr(model.g_learned, "condition", None),
        "tolerances": {"position_mm": model.tolerances[0], "orientation": model.tolerances[1]},
    }
    if scene.risk_zones:  # what the journal proves (simulation: the true drift is known here)
        _, _, last, _ = read_journal(run_dir / "journal.jsonl")
        summary["risk_zones_true_arm"] = risk_zone_distances(mrobot, scene, deformation,
                                                             plan.commands[:last + 1])
    if n_check:
        from .learners.decomposed import nominal_ik

        summary["simulated_check"] = scene_check(model, arm, scene, n_check, options.seed)
        summary["nominal_check"] = scene_check(nominal_ik(mrobot), arm, scene, n_check,
                                               options.seed)
    write_atomic(run_dir / "summary.json", json.dumps(summary, indent=2) + "\n")
    return summary


def budget_plan(robot: Robot, scene: Scene, options: RelearnOptions):  # noqa: ANN201
    """The plan with the most knots per axis whose movements (observations, validation
    movements, via points, home) fit ``options.budget``."""
    from dataclasses import replace

    from .planning import make_plan

    n = knots_for(options)
    minimum = 2 * options.degree + 1 if options.basis == "trig" else 2
    while n >= minimum:
        try:
            plan, _ = make_plan(robot, scene, decomposed_config(replace(options, knots=n,
                                                                        budget=None)),
                                options.seed)
        except SafelearnError:
            plan = None  # e.g. too few safe knots for the fit: fewer knots will not help
            break
        if len(plan.commands) <= options.budget:
            return plan
        n -= 1
    raise SafelearnError(f"no plan fits a budget of {options.budget} movements in scene "
                         f"{scene.name!r}" + ("" if plan is None else
                                               f" (with {n + 1} knots per axis it needs "
                                               f"{len(plan.commands)})"))


def decomposed_config(options: RelearnOptions) -> DecomposedConfig:
    n = knots_for(options)
    return DecomposedConfig(n_theta=n, n_nu=n, basis=options.basis, degree=options.degree,
                            residual=options.residual, orientation=options.orientation)


def scene_check(model, arm: SimulatedArm, scene: Scene, n: int, seed: int) -> dict:  # noqa: ANN001
    """IK error on ``n`` random collision-free workspace poses of the true arm, and on those of
    them near the risk zones (within 0.15 m)."""
    from .safety.collision import CollisionModel

    robot = arm.robot
    cm = CollisionModel(robot, scene)
    rng = np.random.default_rng(seed + 1)
    keep = np.zeros((0, 6))
    while len(keep) < n:
        q = rng.uniform(robot.ws_lower, robot.ws_upper, (4 * n, 6))
        keep = np.vstack([keep, q[cm.clearance(q) > 0.0]])
    q = keep[:n]
    out = evaluate(model, arm, q)
    names = tuple(o for z in scene.risk_zones for o in z.obstacles)
    if names:
        near = cm.near_obstacle(q, names) < 0.15
        if near.any():
            out["near_risk_zones"] = {"poses": int(near.sum()),
                                      **{k: v for k, v in evaluate(model, arm, q[near]).items()
                                         if k.endswith(("mean_mm", "mean_rad", "max_mm",
                                                        "max_rad"))}}
    return out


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
