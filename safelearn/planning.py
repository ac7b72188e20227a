"""From a robot, a scene and a learner configuration to a certified campaign plan."""

from __future__ import annotations

import time
from dataclasses import asdict, replace

import numpy as np

from .basis import TrigModel
from .errors import SafelearnError
from .learners.decomposed import DecomposedConfig, DecomposedLearner
from .learners.records import Sample
from .robot import Robot
from .safety.collision import CollisionModel
from .safety.sampling import KNOT_SLACK, SamplePlan, plan_samples
from .safety.scene import Scene
from .safety.traversal import TraversalPlan, build_plan

VALIDATION_REPEATS = 3  # readings per validation pose (noise of their mean: sigma / sqrt(3))
MAX_PLAN_CONDITION = 1e8  # a fit this ill-conditioned would amplify noise 1e8-fold


def mission_robot(robot: Robot, scene: Scene) -> Robot:
    """The nominal robot as the mission uses it: the scene's tool point and home pose."""
    home = scene.home_for(robot.name)
    home = robot.home if home is None else np.asarray(home, float)
    if not robot.within_limits(home)[0]:
        raise SafelearnError(f"scene {scene.name!r}: the home pose of {robot.name!r} is outside "
                             "its hardware limits")
    return robot.replace(tool=scene.tcp.copy(), home=home)


def campaign_config(config: DecomposedConfig) -> DecomposedConfig:
    """A campaign's learner: Delta-X from every observation at theta0 (the nu-grid), and a
    PSOM completes its unsafe knots by extrapolation."""
    return replace(config, dx="grid", fill_missing=True)


def trig_condition(sp: SamplePlan, degree: int, lower: np.ndarray, upper: np.ndarray,
                   grid: str) -> float:
    """Condition number of the trig design matrix on the safe knots of a grid (inf when there
    are fewer knots than coefficients): the fit's conditioning, known before any move."""
    knots = sp.theta_knots[sp.theta_safe] if grid == "theta" else sp.nu_knots[sp.nu_safe]
    deg = (degree,) * 3
    if len(knots) < TrigModel.n_coefficients(deg):
        return float("inf")
    phi, _ = TrigModel.design(knots, deg, (lower + upper) / 2)
    sv = np.linalg.svd(phi, compute_uv=False)
    return float(sv[0] / sv[-1]) if sv[-1] > 0 else float("inf")


def validation_samples(model: CollisionModel, count: int, seed: int,
                       repeats: int = VALIDATION_REPEATS) -> list[Sample]:
    """``count`` validation poses, each visited ``repeats`` times in a row (a movement
    each, so that the certifier can average the readings): random workspace poses free
    with the margin (and the knots' slack), evidence of the learned model's error."""
    robot = model.robot
    rng = np.random.default_rng(seed + 12345)
    out: list[np.ndarray] = []
    for _ in range(50):
        q = rng.uniform(robot.ws_lower, robot.ws_upper, (8 * count, 6))
        out += list(q[model.surplus(q) >= KNOT_SLACK])
        if len(out) >= count:
            break
    return [Sample("validation", i, x) for i, x in enumerate(out[:count]) for _ in range(repeats)]


def make_plan(robot: Robot, scene: Scene, config: DecomposedConfig, seed: int = 0,
              progress=None, auto_knots: bool = False,  # noqa: ANN001
              max_knots: int = 8, validation: int = 8) -> tuple[TraversalPlan, SamplePlan]:
    """Choose safe samples (and ``validation`` validation movements) and certify their
    traversal (robot: the nominal robot).

    With the trig basis the fit must stay well determined on the safe knots alone
    (condition number <= MAX_PLAN_CONDITION); with ``auto_knots`` the knots per
    axis grow until it is, otherwise a plan that is not is refused.
    """
    t0 = time.perf_counter()
    mrobot = mission_robot(robot, scene)
    mrobot.check_spherical_wrist()
    cfg = campaign_config(config)
    model = CollisionModel(mrobot, scene)
    while True:
        learner = DecomposedLearner(mrobot, cfg)
        sp = plan_samples(learner, model)
        if cfg.basis != "trig":
            break
        lo, hi = mrobot.ws_lower, mrobot.ws_upper
        conds = {g: trig_condition(sp, cfg.degree, lo[sl], hi[sl], g)
                 for g, sl in (("theta", slice(0, 3)), ("nu", slice(3, 6)))}
        if max(conds.values()) <= MAX_PLAN_CONDITION:
            break
        n = max(cfg.theta_counts + cfg.nu_counts)
        if not auto_knots or n >= max_knots:
            raise SafelearnError(
                f"with {n} knots per axis the unsafe knots leave the trig fit of degree "
                f"{cfg.degree} ill-determined (condition numbers theta {conds['theta']:.3g}, "
                f"nu {conds['nu']:.3g}): use more knots or a lower degree")
        cfg = replace(cfg, n_theta=n + 1, n_nu=n + 1)
    samples = sp.samples() + validation_samples(model, validation, seed)
    if not any(s.role == "nu" for s in samples) or not any(s.role == "theta" for s in samples):
        raise SafelearnError("no safe knot left in one of the grids: the scene leaves the "
                             "workspace no room to learn")
    fit_cond = ({g: trig_condition(sp, cfg.degree, mrobot.ws_lower[sl], mrobot.ws_upper[sl], g)
                 for g, sl in (("theta", slice(0, 3)), ("nu", slice(3, 6)))}
                if cfg.basis == "trig" else None)
    meta = {"fit_condition": fit_cond, "config": {k: (list(v) if isinstance(v, tuple) else v)
                       for k, v in asdict(cfg).items()},
            "theta0": [float(x) for x in sp.theta0],
            "unsafe_theta": [int(i) for i in np.flatnonzero(~sp.theta_safe)],
            "unsafe_nu": [int(i) for i in np.flatnonzero(~sp.nu_safe)],
            "sample_plan": sp.summary()}
    shapes = {"nu": cfg.nu_counts, "theta": cfg.theta_counts}
    plan = build_plan(model, samples, mrobot.home, seed, scene.name, scene.digest, meta,
                      progress=progress, grid_shapes=shapes)
    plan.summary.update(planning_s=time.perf_counter() - t0,  # samples and traversal
                        knots_per_axis=max(cfg.theta_counts + cfg.nu_counts),
                        fit_condition=fit_cond, knots_total=sp.summary()["knots_total"],
                        knots_unsafe=sp.summary()["knots_unsafe"],
                        wrist_changes=sp.wrist_changes)
    return plan, sp


def learner_for(plan: TraversalPlan, robot: Robot, scene: Scene) -> DecomposedLearner:
    """The learner that fits the records of ``plan``."""
    raw = dict(plan.meta.get("config") or {})
    for k in ("n_theta", "n_nu"):
        if isinstance(raw.get(k), list):
            raw[k] = tuple(raw[k])
    try:
        cfg = DecomposedConfig(**raw)
    except TypeError as exc:
        raise SafelearnError(f"the plan's learner configuration is not valid: {exc}") from None
    return DecomposedLearner(mission_robot(robot, scene), cfg,
                             theta0=np.array(plan.meta["theta0"], float))
