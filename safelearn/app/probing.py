"""The probe before a campaign: its plan (made or resumed), the campaign's knots it reads,
and the check that a campaign's plan was made for the belief in force."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from ..errors import SafelearnError
from ..planning import Probed, RelearnOptions, probe_candidates, probed_of
from ..probe import probe_plan
from ..progress import Progress, phase
from ..records import Record
from ..robot import Robot
from ..rundir import JOURNAL, PLAN
from ..safety.monitor import Envelope
from ..safety.plan_meta import ProbeKnots
from ..safety.scene import Scene
from ..safety.traversal import TraversalPlan, load_plan


def _probe_plan(pdir: Path, robot: Robot, mrobot: Robot, scene: Scene,
                options: RelearnOptions, resume: bool,
                progress: Progress | None = None, check_budget: bool = True,
                ) -> TraversalPlan:
    """The probe's plan: RUN_DIR/probe/plan.json when resuming, else a new one (saved),
    which reads the knots of a trig campaign where they are free enough (planned for the
    prior: planning.probe_candidates). With ``check_budget``, a ``--budget`` the probe
    leaves too little of for the fewest knots is refused before anything is saved or moves
    (the knots the probe reads are movements the campaign does not make)."""
    if resume and (pdir / PLAN).exists():
        pplan = load_plan(pdir / PLAN)
    else:
        if (pdir / JOURNAL).exists():
            raise SafelearnError(f"{pdir / JOURNAL} exists: use --resume to continue it, or "
                                 "another --out")
        cand = probe_candidates(robot, scene, options, progress)
        with phase(progress, "planning the probe: its poses and certified motions"):
            pplan = probe_plan(mrobot, scene, options.seed,
                               knots=None if cand is None else list(cand.samples),
                               knots_meta=None if cand is None else ProbeKnots(
                                   (float(cand.theta0[0]), float(cand.theta0[1]),
                                    float(cand.theta0[2])),
                                   (int(cand.grids[0]), int(cand.grids[1]))))
        if options.budget is not None and check_budget:
            probed = probed_knots(pplan)
            spent = len(pplan.commands) - (0 if probed is None else len(probed.samples))
            replace(options, budget=options.budget - spent).knots_per_axis()
        pdir.mkdir(parents=True, exist_ok=True)
        pplan.save(pdir / PLAN)
    if pplan.scene_digest != scene.digest:
        raise SafelearnError(f"the probe was planned for another scene than {scene.name!r}")
    return pplan


def probed_knots(pplan: TraversalPlan) -> Probed | None:
    """The campaign's knots the probe's plan reads (None: it reads none)."""
    knots = pplan.meta.knots  # validated where the plan was read
    if knots is None:
        return None
    theta0, grids = np.array(knots.theta0, dtype=float), knots.grids
    seen = sorted({int(i) for i in pplan.sample_of if i >= 0})
    return Probed(theta0, tuple(pplan.samples[i] for i in seen
                                if pplan.samples[i].role in ("theta", "nu")), grids)


def _probe_knot_readings(pplan: TraversalPlan, plan: TraversalPlan,
                         precords: list[Record]) -> list[Record]:
    """The probe's readings of the knots the campaign's plan counts as read by it
    (``plan.meta.probed``), in the probe's order."""
    read = probed_of(plan)
    out = [r for r in precords if (r.role, r.knot) in read]
    if len(out) != len(read):
        raise SafelearnError("the campaign's plan counts knots as read by the probe that its "
                             "journal does not hold: plan the campaign again")
    return out


def _check_plan_belief(plan: TraversalPlan, scene: Scene, believed: Robot, bscene: Scene,
                       probing: bool) -> None:
    """The plan was made for this scene, for the belief in force (the probe's calibrated
    robot after a probe), and is watched no wider than that belief allows."""
    if plan.scene_digest != scene.digest:
        raise SafelearnError(f"the plan was made for another scene than {scene.name!r} "
                             "(digest mismatch)")
    if probing and plan.robot_digest != believed.digest():
        raise SafelearnError("the plan was not made for the robot the probe calibrated "
                             "(digest mismatch)")
    allowed = Envelope.from_prior(believed, bscene.prior)
    if allowed.band is not None and (plan.envelope.band is None or not np.allclose(
            plan.envelope.band.covariance, allowed.band.covariance, rtol=1e-6, atol=0.0)
            or plan.envelope.band.quantile > allowed.band.quantile * (1 + 1e-9)):
        raise SafelearnError("the plan is not watched with the band of the probe's belief "
                             "(a plan made before the band, or for another probe): make the "
                             "plan again, or start a new run")
    if plan.envelope.position_m > allowed.position_m * (1 + 1e-9) or \
            plan.envelope.orientation_rad > allowed.orientation_rad * (1 + 1e-9):
        raise SafelearnError(f"the plan's envelope ({plan.envelope.position_m * 1e3:.1f} mm, "
                             f"{plan.envelope.orientation_rad:.3g} rad) is wider than the "
                             f"{'probe' if probing else 'scene'}'s {bscene.prior.name} allows "
                             f"({allowed.position_m * 1e3:.1f} mm, "
                             f"{allowed.orientation_rad:.3g} rad)")
