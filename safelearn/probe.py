"""The probe: a few movements far from every obstacle, before the campaign is planned.

A campaign is certified against a drift bound. Before the probe that is the scene's
prior; the probe (PROBE_POSES poses, each free by PROBE_SLACK beyond what the prior
requires, so far from the rack and every other obstacle, spread over the joint
space for the fit) gives readings from which the arm's geometry is calibrated
(joint offsets, DH lengths and twists, the tool point: calibration.calibrate). The
rest of the campaign is then planned and watched with the **belief** the probe
supports instead of the prior:

    robot   the calibrated mission robot (bodies placed where the readings put them)
    bound   a DriftPrior of the prior's form around it; each kind of parameter's sigma
            the larger of what the readings leave open (the calibration's posterior
            covariance: a combination the poses cannot see, d2 against d3 on parallel
            axes, keeps about its prior sigma) and the probe's largest residual
            (position: that plus sigmas x the measurement noise, for lengths and tool;
            orientation: for encoders and twists); the prior's bounded gear error (not
            calibrated) unchanged

so the bound is tighter when the arm is as the prior expects (the calibration
explains the readings to a millimetre or so) and the plan has fewer unsafe knots.
When the bound the probe supports is not tighter than the prior (the readings are
not explained by a drift of the geometry), the campaign stops before it goes near
the rack (:class:`ProbeRefused`, exit 3). Every probe reading is watched against
the prior's envelope like any other; every later one against the belief's.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from .calibration import calibrate_with_prior
from .errors import SafetyStop
from .fileio import JsonResult
from .records import Record, Sample
from .robot import Robot
from .rotation import geodesic
from .safety.collision import CollisionModel
from .safety.monitor import Envelope
from .safety.plan_meta import PlanMeta, ProbeKnots
from .safety.scene import DriftPrior, Scene
from .safety.traversal import TraversalPlan, build_plan

PROBE_POSES = 28  # calibration identifies 24 parameters; 28 poses give 168 residuals
PROBE_BUDGET = 40  # movements the probe may cost (home, poses, via points, home)
PROBE_SLACK = 0.05  # m of clearance beyond what the prior requires, at every probe pose
#: of the probe's poses this many are random free poses even where the campaign's knots
#: would do: the knots alone (the nu-grid at one theta0, the theta knots on a few wrists)
#: leave the calibration unable to tell the wrist's offsets from the arm's, and the bound
#: it supports twice as loose (51.7 against 25.1 mm in the open scene)
PROBE_RANDOM = 4
PROBE = "probe"  # RUN_DIR/probe/: the probe's plan and journal


class ProbeRefused(SafetyStop):
    """The probe's readings do not support a tighter bound than the prior: the campaign
    stops before it goes near the rack (the CLI exits 3). ``belief``: what they support
    (None when the probe could not be planned)."""

    def __init__(self, message: str, belief: Belief | None = None) -> None:
        super().__init__(message)
        self.belief = belief


def probe_samples(model: CollisionModel, seed: int, count: int = PROBE_POSES,
                  knots: list[Sample] | None = None) -> list[Sample]:
    """``count`` poses free by PROBE_SLACK beyond the prior's requirement, spread over the
    workspace (greedy farthest point in joint space, scaled by the workspace's range,
    from the pose nearest home). The campaign's ``knots`` that are that free come first
    (a reading there is a reading of the knot: the campaign does not visit it again,
    planning.Probed), with PROBE_RANDOM random poses chosen right after the first pose;
    random poses also complete them where they are too few."""
    robot = model.robot
    rng = np.random.default_rng(seed + 777)
    span = robot.ws_upper - robot.ws_lower
    mine: list[Sample] = []
    if knots:
        q = np.array([s.q for s in knots])
        mine = [s for s, ok in zip(knots, model.surplus(q, extra=PROBE_SLACK) >= 0,
                                   strict=True) if ok]
    pool = np.array([s.q for s in mine]).reshape(-1, 6)
    for _ in range(20):  # random free poses, as many as before whatever the knots
        if len(pool) - len(mine) >= 10 * count:
            break
        q = rng.uniform(robot.ws_lower, robot.ws_upper, (40 * count, 6))
        pool = np.vstack([pool, q[model.surplus(q, extra=PROBE_SLACK) >= 0]])
    if len(pool) < count:
        raise ProbeRefused(f"the scene leaves only {len(pool)} probe poses "
                           f"{PROBE_SLACK * 1e3:.0f} mm clear of what the prior requires")
    u = (pool - robot.ws_lower) / span
    knot = np.arange(len(pool)) < len(mine)
    start = np.abs(pool - robot.home).sum(axis=1)
    chosen = [int(np.argmin(np.where(knot, start, np.inf) if knot.any() else start))]
    d = np.linalg.norm(u - u[chosen[0]], axis=1)

    def pick(allowed: np.ndarray) -> None:  # the farthest of the allowed from those chosen
        k = int(np.argmax(np.where(allowed & (d > 0), d, -np.inf)))
        chosen.append(k)
        d[:] = np.minimum(d, np.linalg.norm(u - u[k], axis=1))

    if knot.any():  # a few random poses second (they stay when the budget drops some), then
        while len(chosen) < min(1 + PROBE_RANDOM, count) and (~knot).any():  # the knots
            pick(~knot)
    while len(chosen) < count:  # the knots while they last, then random poses
        pick(knot if (knot & (d > 0)).any() else np.ones(len(pool), bool))
    return [mine[k] if k < len(mine) else Sample(PROBE, i, pool[k])
            for i, k in enumerate(chosen)]


def probe_plan(mrobot: Robot, scene: Scene, seed: int, knots: list[Sample] | None = None,
               knots_meta: ProbeKnots | None = None) -> TraversalPlan:
    """The probe's certified traversal (home, the probe poses, home), within PROBE_BUDGET
    movements where 24 poses allow it: the poses that cost the most via points to reach
    are dropped until it fits (where 24 of the campaign's knots do not fit, the probe is of
    random poses, as without them). ``knots``: the campaign's, read first (probe_samples);
    ``knots_meta``: what the campaign needs to know of them (planning.Probed)."""
    model = CollisionModel(mrobot, scene)
    samples = probe_samples(model, seed, knots=knots)
    while True:
        plan = build_plan(model, samples, mrobot.home, seed, scene.name, scene.digest,
                          PlanMeta(probe=True, knots=knots_meta))
        if len(plan.commands) <= PROBE_BUDGET:
            return plan
        if len(samples) <= 24:  # the knots cost too many detours: the probe of random poses
            return plan if not knots else probe_plan(mrobot, scene, seed)
        # drop the knot that cost the most via points to reach (the last one on a tie; the
        # random poses stay while knots are left: the calibration needs them)
        via = np.zeros(len(samples), int)
        run = 0
        for i in plan.sample_of[1:]:
            if i < 0:
                run += 1
            else:
                via[i], run = via[i] + run, 0
        mine = np.array([x.role != PROBE for x in samples])
        via = np.where(mine, via, -1) if mine.any() else via
        drop = int(len(samples) - 1 - np.argmax(via[::-1]))
        samples = samples[:drop] + samples[drop + 1:]


@dataclass(frozen=True)
class Belief(JsonResult):
    """What the probe showed (RUN_DIR/probe/belief.json): the calibrated drift
    (``joint_offsets_deg``, ``da_mm``, ``dd_mm``, ``dalpha_deg``, ``tool_mm`` the tool
    point found), the probe's largest position and orientation residuals, and the bound
    the rest of the campaign is certified and watched with (``envelope_mm``,
    ``envelope_rad``, beside the prior's)."""

    readings: int
    joint_offsets_deg: list
    da_mm: list
    dd_mm: list
    dalpha_deg: list
    tool_mm: list
    residual_pos_mm: float
    residual_ori_rad: float
    envelope_mm: float
    envelope_rad: float
    prior_envelope_mm: float
    prior_envelope_rad: float

    def text(self) -> str:
        return (f"probe: {self.readings} readings explained by a calibrated geometry to "
                f"{self.residual_pos_mm:.2f} mm / {self.residual_ori_rad:.2g} rad; the campaign "
                f"is certified and watched with {self.envelope_mm:.1f} mm / "
                f"{self.envelope_rad:.3g} rad (the prior: {self.prior_envelope_mm:.1f} mm / "
                f"{self.prior_envelope_rad:.3g} rad)")


def belief_of(mrobot: Robot, scene: Scene, records: list[Record],
              ) -> tuple[Robot, Scene, Belief]:
    """Calibrate from the probe's records; -> (the calibrated mission robot, the scene
    with the posterior bound as its prior, the :class:`Belief`). Raises ProbeRefused when
    the posterior would not be tighter than the prior."""
    prior = scene.prior
    cal, d, post, cov = calibrate_with_prior(mrobot, records, prior)
    q = np.array([r.q for r in records])
    T = cal.fk(q)
    res_p = float(np.max(np.linalg.norm(T[:, :3, 3] - [r.position for r in records], axis=1)))
    res_o = float(np.max(geodesic(T[:, :3, :3], np.array([r.rotation for r in records]))))
    # each sigma: what the readings leave open (the covariance), and no less than what the
    # calibrated geometry fails to explain at the probe (its largest residual)
    length = res_p + prior.sigmas * prior.measurement
    posterior = DriftPrior(encoder=max(res_o, post["encoder"]), twist=max(res_o, post["twist"]),
                           length=max(length, post["length"]), tool=max(length, post["tool"]),
                           transmission=prior.transmission, sigmas=prior.sigmas,
                           measurement=prior.measurement,
                           measurement_rad=prior.measurement_rad, name="probe's belief",
                           covariance=cov)
    before = Envelope.from_prior(mrobot, prior)
    after = Envelope.from_prior(cal, posterior)
    belief = Belief(
        readings=len(records), joint_offsets_deg=list(np.degrees(d.joint_offsets)),
        da_mm=list(d.da * 1e3), dd_mm=list(d.dd * 1e3), dalpha_deg=list(np.degrees(d.dalpha)),
        tool_mm=list(np.asarray(cal.tool) * 1e3), residual_pos_mm=res_p * 1e3,
        residual_ori_rad=res_o, envelope_mm=after.position_m * 1e3,
        envelope_rad=after.orientation_rad, prior_envelope_mm=before.position_m * 1e3,
        prior_envelope_rad=before.orientation_rad)
    if not (after.position_m < before.position_m and after.orientation_rad
            < before.orientation_rad):
        raise ProbeRefused(
            f"the probe's readings are not explained by a drift of the arm's geometry "
            f"(largest residual {res_p * 1e3:.1f} mm, {res_o:.3g} rad after calibration; "
            f"the bound they support, {after.position_m * 1e3:.1f} mm / "
            f"{after.orientation_rad:.3g} rad, is not tighter than the prior's): the campaign "
            "stops before it goes near the rack", belief)
    return cal, replace(scene, prior=posterior), belief


