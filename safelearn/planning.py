"""From a robot, a scene and the options of a campaign to a certified campaign plan.

:class:`RelearnOptions` are what ``safelearn relearn`` / ``plan`` are asked for;
:func:`campaign_plan` turns them into the learner configuration (knots given, the
most a movement budget allows, or the fewest the basis needs) and a plan;
:func:`make_plan` chooses the safe samples for a configuration and certifies their
traversal; :func:`learner_for` is the learner that fits a plan's records.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, replace
from typing import Any

import numpy as np

from .basis import TrigModel
from .errors import SafelearnError
from .learners import DecomposedConfig, DecomposedLearner
from .progress import Progress, phase
from .records import Sample
from .relearn_options import RelearnOptions
from .robot import Robot
from .safety.collision import CollisionModel
from .safety.plan_meta import PlanMeta
from .safety.sampling import KNOT_SLACK, SamplePlan, plan_samples
from .safety.scene import Scene
from .safety.traversal import TraversalPlan, build_plan

#: what reports a plan's progress: a Progress, a plain ``f(done, total)``, or None
ProgressArg = Progress | Callable[[int, int], object] | None
VALIDATION_REPEATS = 3  # readings per validation pose (noise of their mean: sigma / sqrt(3))
#: a theta knot the trig fit leans on this much (hat-matrix leverage) is read twice: the
#: fit of the others cannot check a reading of leverage near 1 (it passes through it),
#: a second reading can (two readings of leverage h each have h / (1 + h) <= 1/2)
REPEAT_LEVERAGE = 0.9
MAX_PLAN_CONDITION = 1e8  # a fit this ill-conditioned would amplify noise 1e8-fold
MAX_KNOTS = 8  # per axis: the most an automatic grid grows to


def campaign_config(config: DecomposedConfig) -> DecomposedConfig:
    """A campaign's learner: Delta-X from every observation at theta0 (the nu-grid), and a
    PSOM completes its unsafe knots by extrapolation."""
    return replace(config, dx="grid", fill_missing=True)


def trig_condition(sp: SamplePlan, degree: int, lower: np.ndarray, upper: np.ndarray,
                   grid: str) -> float:
    """Condition number of the trig design matrix on the safe knots of a grid (inf when there
    are fewer knots than coefficients): the fit's conditioning, known before any move."""
    knots = sp.theta_knots[sp.theta_safe] if grid == "theta" else sp.nu_knots[sp.nu_safe]
    return design_condition(knots, degree, lower, upper)


def design_condition(knots: np.ndarray, degree: int, lower: np.ndarray,
                     upper: np.ndarray) -> float:
    """Condition number of the trig design matrix of degree ``degree`` on ``knots`` (n, 3)
    (inf when there are fewer knots than coefficients)."""
    deg = (degree,) * 3
    if len(knots) < TrigModel.n_coefficients(deg):
        return float("inf")
    phi, _ = TrigModel.design(knots, deg, (lower + upper) / 2)
    sv = np.linalg.svd(phi, compute_uv=False)
    return float(sv[0] / sv[-1]) if sv[-1] > 0 else float("inf")


def read_twice(sp: SamplePlan, degree: int) -> list[Sample]:
    """A second reading of each safe theta knot and of each safe nu knot whose leverage in
    its grid's trig fit of degree ``degree`` exceeds REPEAT_LEVERAGE (known from the knots
    alone, before any move): every reading's position and orientation can then be checked
    by the others (learners/fitting.py). An automatic grid has a knot per axis more than
    the fit needs (:func:`_auto_grids`), which leaves few or none to read twice."""
    out = []
    for role, sl in (("theta", slice(0, 3)), ("nu", slice(3, 6))):
        samples = [s for s in sp.samples() if s.role == role]
        if len(samples) < TrigModel.n_coefficients((degree,) * 3):
            continue
        h = TrigModel.design_leverage(np.array([s.q[sl] for s in samples]), (degree,) * 3)
        out += [s for s, lev in zip(samples, h, strict=True) if lev > REPEAT_LEVERAGE]
    return out


#: the theta fit's noise over the workspace: readings are added (each a second reading of
#: a knot) until the 99th percentile of its prediction variance over NOISE_POSES random
#: free workspace poses is at most NOISE_V99 times a reading's (its noise at most twice a
#: reading's there: where the knots could not go, next to the unsafe parts, the fit
#: extrapolates and spreads their noise), at most NOISE_READS of them
NOISE_V99 = 4.0
NOISE_POSES = 2000
NOISE_READS = 30


def read_for_noise(sp: SamplePlan, degree: int, model: CollisionModel, seed: int,
                   already: list[Sample]) -> list[Sample]:
    """Readings of theta knots added (greedily, the knot that lowers the prediction
    variance most where it is largest: the top 2 % of the poses) until the 99th percentile
    of the trig fit's prediction variance phi^T (Phi^T Phi)^-1 phi over NOISE_POSES random
    free workspace poses is at most NOISE_V99, at most NOISE_READS; ``already``: the
    second readings planned for other reasons. Known from the knots alone, before any move.
    """
    theta = [s for s in sp.samples() if s.role == "theta"]
    deg = (degree,) * 3
    if len(theta) < TrigModel.n_coefficients(deg):
        return []
    pts = _free_poses(model, np.random.default_rng(seed + 4242), NOISE_POSES,
                      2 * NOISE_POSES, 20, lambda q: model.clearance(q) > 0.0)
    P = TrigModel.design(np.array([s.q[:3] for s in theta]), deg, np.zeros(3))[0]
    Ps = TrigModel.design(pts[:, :3], deg, np.zeros(3))[0]
    where = {s.knot: i for i, s in enumerate(theta)}
    w = np.ones(len(theta))
    for s in already:
        if s.role == "theta" and s.knot in where:
            w[where[s.knot]] += 1
    out: list[Sample] = []
    while len(out) < NOISE_READS:
        M = np.linalg.pinv((P * w[:, None]).T @ P)
        v = np.einsum("ij,jk,ik->i", Ps, M, Ps)
        if np.percentile(v, 99) <= NOISE_V99:
            break
        top = np.argsort(-v)[:max(1, len(v) // 50)]
        A = Ps[top] @ M @ P.T  # each reading's influence at those poses
        h = np.einsum("ij,jk,ik->i", P, M, P)
        i = int(np.argmax((A**2 / (1.0 + h[None, :])).sum(axis=0)))  # a reading more at i
        w[i] += 1
        out.append(theta[i])
    return out


def _free_poses(model: CollisionModel, rng: np.random.Generator, count: int, batch: int,
                rounds: int, free: Callable[[np.ndarray], np.ndarray]) -> np.ndarray:
    """Up to ``count`` random workspace poses (k, 6) rad that ``free(q) -> (n,) bool``
    keeps, drawn ``batch`` at a time for at most ``rounds`` draws."""
    robot = model.robot
    out = np.zeros((0, 6))
    for _ in range(rounds):
        q = rng.uniform(robot.ws_lower, robot.ws_upper, (batch, 6))
        out = np.vstack([out, q[free(q)]])
        if len(out) >= count:
            break
    return out[:count]


def validation_samples(model: CollisionModel, count: int, seed: int,
                       repeats: int = VALIDATION_REPEATS) -> list[Sample]:
    """``count`` validation poses, each visited ``repeats`` times in a row (a movement
    each, so that the certifier can average the readings): random workspace poses free
    with the margin (and the knots' slack), evidence of the learned model's error."""
    out = _free_poses(model, np.random.default_rng(seed + 12345), count, 8 * count, 50,
                      lambda q: model.surplus(q) >= KNOT_SLACK)
    return [Sample("validation", i, x) for i, x in enumerate(out) for _ in range(repeats)]


def make_plan(robot: Robot, scene: Scene, config: DecomposedConfig, seed: int = 0,
              progress: ProgressArg = None, auto_knots: bool = False,
              max_knots: int = MAX_KNOTS, validation: int = 8, belief: Robot | None = None,
              pool: Any = None, probed: Probed | None = None,
              noisy: bool = False) -> tuple[TraversalPlan, SamplePlan]:
    """Choose safe samples (and ``validation`` validation movements) and certify their
    traversal (robot: the nominal robot).

    What a certificate needs is paid for only in a scene with tasks to certify: the
    validation movements and the second reading of each theta knot of leverage >
    REPEAT_LEVERAGE (elsewhere a reading the others cannot check leaves the model
    certified for nothing, certificates.py). ``plan.meta.movements`` says what each
    part costs.

    With the trig basis the fit must stay well determined on the safe knots alone
    (condition number <= MAX_PLAN_CONDITION); with ``auto_knots`` the knots per
    axis grow until it is, otherwise a plan that is not is refused. ``belief``: the
    mission robot to plan for when it is known better than nominal (the probe's
    calibrated robot, probe.py; its bound is then ``scene.prior``). ``pool``: a study's
    (bench/study.py), whose workers compute the large batches of clearances and the
    motions and detours: the same plan, sooner. ``probed``: the knots the probe read
    already (:class:`Probed`): the nu-grid is planned at its theta0, they are not visited
    again (a trig fit takes each where the probe read it), and ``plan.meta.probed``
    lists them for the fit. ``noisy``: the arm's readings are noisy (``--noise-mm``):
    readings are added where the trig fit would spread their noise most
    (:func:`read_for_noise`).
    """
    if auto_knots:
        config = _auto_grids(config, scene, max_knots)
    return _make_plan(robot, scene, config, seed, progress, auto_knots, max_knots,
                      validation, belief, pool, probed, noisy)


def _auto_grids(config: DecomposedConfig, scene: Scene, max_knots: int) -> DecomposedConfig:
    """The automatic grids of a trig fit in a scene with tasks: a knot more per axis than
    the fit needs, in the theta-grid and in the nu-grid (fewer readings than reading every
    knot twice, when there are as many knots as coefficients, so that every reading's
    position and orientation is checked by the others, and a tighter bound on what one bad
    reading that passed the check can do)."""
    if config.basis == "trig" and scene.has_tasks:
        return replace(config, n_theta=min(max(config.theta_counts) + 1, max_knots),
                       n_nu=min(max(config.nu_counts) + 1, max_knots))
    return config


def _safe_knots(mrobot: Robot, cfg: DecomposedConfig, model: CollisionModel,
                auto_knots: bool, max_knots: int, probed: Probed | None = None,
                ) -> tuple[SamplePlan, DecomposedConfig]:
    """The safe samples of the campaign's grids, and the configuration they were planned
    for (grown where unsafe knots would leave a trig fit ill-determined, with
    ``auto_knots``); the knots ``probed`` read already in their places."""
    theta0 = None if probed is None else probed.theta0
    while True:
        learner = DecomposedLearner(mrobot, cfg)
        sp = plan_samples(learner.theta_nodes, learner.nu_nodes, model,
                          degree=cfg.degree if cfg.basis == "trig" else None, respace=True,
                          theta0=theta0)
        if probed is not None and cfg.basis == "trig":
            sp = probed.placed(sp)
        if cfg.basis != "trig":
            if len(sp.moved("theta")):  # a PSOM's grid respaced: learned over its new box
                cfg = replace(cfg, theta_box=sp.theta_box)
                learner = DecomposedLearner(mrobot, cfg)
                sp = plan_samples(learner.theta_nodes, learner.nu_nodes, model,
                                  respace=False, theta0=theta0)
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
        cfg = _grown(cfg, conds)
    return sp, cfg


def _make_plan(robot: Robot, scene: Scene, config: DecomposedConfig, seed: int,
               progress: ProgressArg, auto_knots: bool, max_knots: int, validation: int,
               belief: Robot | None, pool: Any = None, probed: Probed | None = None,
               noisy: bool = False) -> tuple[TraversalPlan, SamplePlan]:
    """make_plan once its configuration is chosen (grown here where the fit would be
    ill-determined, with ``auto_knots``)."""
    t0 = time.perf_counter()
    mrobot = scene.mission_robot(robot) if belief is None else belief
    mrobot.check_spherical_wrist()
    cfg = campaign_config(config)
    model = CollisionModel(mrobot, scene)
    model.pool = pool
    with phase(progress, "planning: choosing safe knots"):
        sp, cfg = _safe_knots(mrobot, cfg, model, auto_knots, max_knots, probed)
    certifying = scene.has_tasks
    twice = read_twice(sp, cfg.degree) if cfg.basis == "trig" and certifying else []
    if cfg.basis == "trig" and noisy:  # where the fit would spread their noise most
        twice += read_for_noise(sp, cfg.degree, model, seed, twice)
    read = set() if probed is None else probed.read(sp)  # by the probe: not visited again
    planned = sp.samples()
    done = [s for s in planned if (s.role, s.knot) in read]
    samples = [s for s in planned if (s.role, s.knot) not in read] + twice + (
        validation_samples(model, validation, seed) if certifying else [])
    if not any(s.role == "nu" for s in samples + done) or \
            not any(s.role == "theta" for s in samples + done):
        raise SafelearnError("no safe knot left in one of the grids: the scene leaves the "
                             "workspace no room to learn")
    fit_cond = ({g: trig_condition(sp, cfg.degree, mrobot.ws_lower[sl], mrobot.ws_upper[sl], g)
                 for g, sl in (("theta", slice(0, 3)), ("nu", slice(3, 6)))}
                if cfg.basis == "trig" else None)
    meta = _plan_meta(cfg, sp, fit_cond, twice, done)
    shapes = {"nu": cfg.nu_counts, "theta": cfg.theta_counts}
    with phase(progress, "planning: certifying every motion (conservative advancement, "
               "OMPL detours)", len(samples) + 1, "motions") as tick:
        plan = build_plan(model, samples, mrobot.home, seed, scene.name, scene.digest, meta,
                          progress=tick, grid_shapes=shapes, pool=pool)
    seen = {int(i) for i in plan.sample_of if i >= 0}
    observed = [samples[i] for i in sorted(seen)] + done  # the probe's knots too
    if plan.meta.unreached_samples:  # every theta knot's wrist observed at theta0?
        _check_wrists(observed)
    if plan.meta.unreached_samples and cfg.basis == "trig":  # still well determined?
        lo, hi = mrobot.ws_lower, mrobot.ws_upper
        for g, sl in (("theta", slice(0, 3)), ("nu", slice(3, 6))):
            knots = np.array([s.q[sl] for s in observed if s.role == g])
            cond = design_condition(knots.reshape(-1, 3), cfg.degree, lo[sl], hi[sl])
            if cond > MAX_PLAN_CONDITION:
                n = max(cfg.theta_counts + cfg.nu_counts)
                if auto_knots and n < max_knots:  # more knots, as for unsafe ones
                    grown = _grown(cfg, {"theta": cond if g == "theta" else 0.0,
                                         "nu": cond if g == "nu" else 0.0})
                    return _make_plan(robot, scene, replace(
                        config, n_theta=grown.n_theta, n_nu=grown.n_nu), seed, progress,
                        auto_knots, max_knots, validation, belief, pool, probed, noisy)
                raise SafelearnError(
                    f"{len(plan.meta.unreached_samples)} knots no certified motion reaches "
                    f"leave the trig fit of the {g}-grid ill-determined (condition number "
                    f"{cond:.3g}): use other knots or another seed")
    plan.meta = replace(plan.meta, movements={  # from_probe: read by the probe, not commands
        **movement_costs(plan), "from_probe": len(done)})
    plan.summary = replace(plan.summary, planning_s=time.perf_counter() - t0,  # both parts
                           knots_per_axis=max(cfg.theta_counts + cfg.nu_counts),
                           fit_condition=fit_cond, knots_total=sp.summary()["knots_total"],
                           knots_unsafe=sp.summary()["knots_unsafe"],
                           wrist_changes=sp.wrist_changes)
    return plan, sp


def _plan_meta(cfg: DecomposedConfig, sp: SamplePlan, fit_cond: dict[str, float] | None,
               twice: list[Sample], done: list[Sample]) -> PlanMeta:
    """What the plan says of itself: the fit's condition numbers per grid (trig), the
    learner's configuration and theta0 (rad), the unsafe knots, the knots read twice, the
    ``done`` ones the probe read, and where the knots were moved."""
    return PlanMeta(
        fit_condition=None if fit_cond is None else {g: float(c) for g, c in fit_cond.items()},
        config={k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(cfg).items()},
        theta0=(float(sp.theta0[0]), float(sp.theta0[1]), float(sp.theta0[2])),
        unsafe_theta=tuple(int(i) for i in np.flatnonzero(~sp.theta_safe)),
        unsafe_nu=tuple(int(i) for i in np.flatnonzero(~sp.nu_safe)),
        read_twice_theta=tuple(int(s.knot) for s in twice if s.role == "theta"),
        read_twice_nu=tuple(int(s.knot) for s in twice if s.role == "nu"),
        probed=tuple((s.role, int(s.knot)) for s in done),
        moved_knots=sp.moves(), sample_plan=sp.summary())


def _check_wrists(observed: list[Sample]) -> None:
    """Refuse a plan where a theta knot reached has a wrist no nu knot reached observed at
    theta0 (its Omega^0 could not be learned)."""
    wrists = {tuple(np.round(s.q[3:], 9)) for s in observed if s.role == "nu"}
    if any(tuple(np.round(s.q[3:], 9)) not in wrists for s in observed
           if s.role == "theta"):
        raise SafelearnError("a nu knot no certified motion reaches is the wrist of theta "
                             "knots that were reached: their Omega^0 cannot be learned; "
                             "use other knots or another seed")


def _grown(cfg: DecomposedConfig, conds: dict) -> DecomposedConfig:
    """A knot more per axis in each grid whose fit is ill-determined (condition numbers
    ``conds`` per grid)."""
    out = cfg
    if conds["theta"] > MAX_PLAN_CONDITION:
        out = replace(out, n_theta=max(cfg.theta_counts) + 1)
    if conds["nu"] > MAX_PLAN_CONDITION:
        out = replace(out, n_nu=max(cfg.nu_counts) + 1)
    return out


def movement_costs(plan: TraversalPlan) -> dict:
    """What each part of a plan costs in movements: {nu, nu_again, theta, theta_again
    (second readings), validation, via_points, home (out and back)}; they add up to its
    commands (make_plan adds ``from_probe``: the knots the probe read, which the plan does
    not visit; they are the probe's movements)."""
    seen = [plan.samples[i] for i in plan.sample_of if i >= 0]
    probed = probed_of(plan)
    out = {}
    for grid, roles in (("nu", ("nu", "omega0", "dx")), ("theta", ("theta",))):
        mine = [s for s in seen if s.role in roles]
        first = len({(s.role, s.knot) for s in mine} - probed)  # first readings
        out[grid], out[f"{grid}_again"] = first, len(mine) - first
    return {"nu": out["nu"], "nu_again": out["nu_again"], "theta": out["theta"],
            "theta_again": out["theta_again"],
            "validation": sum(s.role == "validation" for s in seen),
            "via_points": int(np.sum(plan.sample_of < 0)) - 2, "home": 2}


def probed_of(plan: TraversalPlan) -> set[tuple[str, int]]:
    """The knots ``plan`` counts as read by the probe (``meta.probed``: (role, knot) pairs,
    role theta or nu, validated where the plan was read)."""
    return set(plan.meta.probed)


def costs_text(costs: dict) -> str:
    """One line of what each part of a plan costs (``movement_costs``)."""
    again = f" (+{costs['theta_again']} read again)" if costs.get("theta_again") else ""
    nu_again = f" (+{costs['nu_again']} read again)" if costs.get("nu_again") else ""
    probe = (f"; {costs['from_probe']} knots read by the probe" if costs.get("from_probe")
             else "")
    return (f"nu-grid {costs['nu']}{nu_again}, theta-grid {costs['theta']}{again}, validation "
            f"{costs['validation']}, via points {costs['via_points']}, home and back "
            f"{costs['home']}{probe}")


def learner_for(plan: TraversalPlan, robot: Robot, scene: Scene) -> DecomposedLearner:
    """The learner that fits the records of ``plan``."""
    if plan.meta.config is None or plan.meta.theta0 is None:
        raise SafelearnError("the plan names no learner configuration and theta0 (meta.config, "
                             "meta.theta0): it is no campaign's plan")
    raw = dict(plan.meta.config)
    for k in ("n_theta", "n_nu"):
        if isinstance(raw.get(k), list):
            raw[k] = tuple(raw[k])
    try:
        cfg = DecomposedConfig(**raw)
    except TypeError as exc:
        raise SafelearnError(f"the plan's learner configuration is not valid: {exc}") from None
    cfg = replace(cfg, measurement_m=scene.prior.measurement,  # readings checked together
                  measurement_rad=scene.prior.measurement_rad)
    return DecomposedLearner(scene.mission_robot(robot), cfg,
                             theta0=np.array(plan.meta.theta0, float))


def campaign_plan(robot: Robot, scene: Scene, options: RelearnOptions,
                  progress: ProgressArg = None, belief: Robot | None = None,
                  spent: int = 0, probed: Probed | None = None) -> TraversalPlan:
    """The plan of a campaign: with a budget, the most knots whose plan fits it; with
    knots, exactly those; otherwise from the fewest the basis needs up, until the trig fit
    on the safe knots is well determined. ``belief``, ``probed``: see :func:`make_plan`;
    ``spent``: movements the budget already paid for (the probe's)."""
    if options.budget is not None:
        return budget_plan(robot, scene, options, belief, spent, probed)
    return make_plan(robot, scene, options.learner_config(), options.seed, progress=progress,
                     auto_knots=options.knots is None, belief=belief, probed=probed,
                     noisy=options.noise_mm > 0)[0]


def probe_candidates(robot: Robot, scene: Scene, options: RelearnOptions,
                     progress: ProgressArg = None) -> Probed | None:
    """The knots a trig campaign would read, planned for the scene's prior (the belief
    is not known yet), as the probe's candidate poses (probe.py): a probe reading at one
    of them is a reading of that knot, and the campaign after the probe does not visit it
    again. None for a PSOM (its knots must sit on the grid the belief decides)."""
    if options.basis != "trig":
        return None
    mrobot = scene.mission_robot(robot)
    auto = options.knots is None and options.budget is None  # as campaign_plan's
    cfg = campaign_config(options.learner_config(options.knots_per_axis()
                                                 if options.budget is not None else None))
    cfg = _auto_grids(cfg, scene, MAX_KNOTS) if auto else cfg
    with phase(progress, "planning the probe: the knots safe with the prior"):
        sp, _ = _safe_knots(mrobot, cfg, CollisionModel(mrobot, scene), auto_knots=auto,
                            max_knots=MAX_KNOTS)
    return Probed(sp.theta0, tuple(sp.samples()), (len(sp.theta_knots), len(sp.nu_knots)))


@dataclass(frozen=True, eq=False)
class Probed:
    """Knots the probe reads (or read): the nu-grid's ``theta0`` (3,) rad and the
    ``samples`` (role theta or nu, their knot, their joints)."""

    theta0: np.ndarray
    samples: tuple[Sample, ...]
    grids: tuple[int, int]  # the number of theta and nu knots they were planned with

    def placed(self, sp: SamplePlan) -> SamplePlan:
        """``sp`` (planned at the same theta0, with grids of the same size) with each theta
        knot the probe read moved to where it was read, with its wrist, when that wrist is a
        nu knot read at theta0 and no other knot is there (a trig fit takes its knots
        anywhere)."""
        if not np.allclose(sp.theta0, self.theta0, atol=1e-12) or \
                (len(sp.theta_knots), len(sp.nu_knots)) != tuple(self.grids):
            return sp
        theta, wrist, safe = sp.theta_knots.copy(), sp.theta_wrist.copy(), sp.theta_safe.copy()
        nus = sp.nu_knots[sp.nu_safe]
        for s in self.samples:
            k = s.knot
            if s.role != "theta" or not 0 <= k < len(theta):
                continue
            others = safe.copy()
            others[k] = False
            if not np.abs(nus - s.q[3:]).max(axis=1).min(initial=np.inf) <= 1e-12 or \
                    (np.abs(theta[others] - s.q[:3]).max(axis=1) <= 1e-9).any():
                continue
            theta[k], wrist[k], safe[k] = s.q[:3], s.q[3:], True
        return replace(sp, theta_knots=theta, theta_wrist=wrist, theta_safe=safe)

    def read(self, sp: SamplePlan) -> set[tuple[str, int]]:
        """The knots of ``sp`` the probe read, exactly where ``sp`` has them."""
        where = {(s.role, s.knot): s.q for s in sp.samples()}
        return {(s.role, s.knot) for s in self.samples if (s.role, s.knot) in where
                and np.abs(where[(s.role, s.knot)] - s.q).max() <= 1e-12}


def budget_plan(robot: Robot, scene: Scene, options: RelearnOptions,
                belief: Robot | None = None, spent: int = 0,
                probed: Probed | None = None) -> TraversalPlan:
    """The plan with the most knots per axis whose movements (observations, validation
    movements, via points, home), with the ``spent`` ones before it, fit
    ``options.budget``."""
    n = options.knots_per_axis()
    plan = None
    while n >= options.min_knots:
        try:
            plan, _ = make_plan(robot, scene, options.learner_config(n), options.seed,
                                belief=belief, probed=probed, noisy=options.noise_mm > 0)
        except SafelearnError:
            plan = None  # e.g. too few safe knots for the fit: fewer knots will not help
            break
        if options.budget is None:  # campaign_plan's with a budget; as `<= None` would
            raise TypeError("budget_plan needs options.budget")
        if len(plan.commands) + spent <= options.budget:
            return plan
        n -= 1
    raise SafelearnError(f"no plan fits a budget of {options.budget} movements in scene "
                         f"{scene.name!r}" + ("" if plan is None else
                                               f" (with {n + 1} knots per axis it needs "
                                               f"{len(plan.commands) + spent})"))
