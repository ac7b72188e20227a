"""A relearning run in progress: its stages (the probe's and the campaign's folders and
plans), the summary of a stopped campaign, and the fit whose disagreeing readings are
measured again and whose noisy task bounds get readings aimed at them."""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import NoReturn

import numpy as np

from ..aim import aimed_readings
from ..bounds import validation_test
from ..campaign import execute_plan, read_journal, remeasure
from ..deformation import Deformation
from ..errors import ModelDisagrees, NoisierThanDeclared, OutlierReading, ProtectiveStop
from ..fileio import write_atomic
from ..learners import DecomposedConfig, DecomposedIK
from ..learners.fitting import check_declared_noise, check_repeats
from ..planning import learner_for
from ..probe import Belief, ProbeRefused, belief_of
from ..progress import phase
from ..records import Record
from ..robot import Robot
from ..rundir import BELIEF, JOURNAL, STOPPED, SUMMARY, probe_dir
from ..safety.collision import CollisionModel
from ..safety.monitor import Stop
from ..safety.scene import Scene
from ..safety.traversal import TraversalPlan
from ..sim.arm import SimulatedArm
from ..sim.audit import ZoneDistance, merged, traced_distances, zone_and_other_distances
from ..sim.faults import FaultyArm
from ..tasks import card_tasks
from .summaries import StoppedSummary, violations

MAX_REMEASURES = 10  # readings measured again in one campaign before it stops instead


@dataclass(eq=False)
class _Campaign:
    """A relearning run in progress: where it writes, the nominal and mission robots, the
    scene, the simulated drift and arm, and the stages executed so far (the probe's and
    the campaign's directories and plans)."""

    run_dir: Path
    robot: Robot
    mrobot: Robot
    scene: Scene
    deformation: Deformation | None
    arm: SimulatedArm | FaultyArm
    stages: list[tuple[Path, TraversalPlan]] = field(default_factory=list)
    read_again: int = 0  # readings read again for the tasks' bounds (aim.py)

    def movements(self) -> int:
        return sum(len(p.commands) for _, p in self.stages)

    def executed(self) -> list[np.ndarray]:
        """The motions made, over every stage journaled (Journal.executed)."""
        out: list[np.ndarray] = []
        for d, p in self.stages:
            if (d / JOURNAL).exists():
                out += read_journal(d / JOURNAL).executed(p.commands)
        return out

    def probe(self, pplan: TraversalPlan, execute: bool, resume: bool,
              progress: Callable[[int, int], None] | None, run_info: dict,
              accept_changes: bool) -> tuple[Robot, Scene, Belief, list[Record]]:
        """The probe's stage: its plan executed (``execute``; ``resume``: from its
        journal), else its readings from its journal (the campaign after it had begun); the
        belief they give (the calibrated robot and the scene as believed; a belief the
        prior does not allow is a stop, recorded first, never resumed) -> (robot, scene,
        belief, the probe's readings)."""
        pdir, mrobot, scene = probe_dir(self.run_dir), self.mrobot, self.scene
        self.stages.append((pdir, pplan))
        if execute:
            try:
                with phase(progress, "probe", len(pplan.commands), "movements") as tick:
                    precords = execute_plan(self.arm, pplan, pdir, resume=resume,
                                            # tick(done, total): phase types it tick(done)
                                            progress=tick,
                                            run_info=run_info, accept_changes=accept_changes,
                                            model=CollisionModel(mrobot, scene))
            except ProtectiveStop as halted:
                self.halt(halted)
        else:
            precords = read_journal(pdir / JOURNAL, pplan.digest()).readings()
        try:
            believed, bscene, belief = belief_of(mrobot, scene, precords)
        except ProbeRefused as exc:  # a stop like any other: recorded first, never resumed
            assert exc.belief is not None  # belief_of refuses with the belief it found
            stop = Stop(command=len(pplan.commands), reason=str(exc),
                        deviation_mm=exc.belief.envelope_mm,
                        bound_mm=exc.belief.prior_envelope_mm,
                        deviation_rad=exc.belief.envelope_rad,
                        bound_rad=exc.belief.prior_envelope_rad)
            write_atomic(pdir / STOPPED, json.dumps({"type": "stop", **stop.to_json()}) + "\n")
            self.stopped(stop)
            raise
        write_atomic(pdir / BELIEF, json.dumps(belief.to_json(), indent=2) + "\n")
        return believed, bscene, belief, precords

    def audit(self) -> tuple[dict[str, ZoneDistance], dict[str, ZoneDistance]]:
        """How close the true arm came to the risk zones and to the rest: the motions the
        journals hold on the simulated drift, and, where faults changed what the arm really
        did (a slip, a grown link), this process's motions as the arm made them (both
        audits merged: the closest of each)."""
        zones, others = zone_and_other_distances(self.mrobot, self.scene, self.deformation,
                                                 self.executed())
        if isinstance(self.arm, FaultyArm) and any(f.kind in ("slip", "grow")
                                                   for f in self.arm.faults):
            z, o = traced_distances(self.mrobot, self.scene, self.arm.trace)
            zones, others = merged(zones, z), merged(others, o)
        return zones, others

    def stopped(self, stop: Stop) -> StoppedSummary:
        """Write RUN_DIR/summary.json of a stopped campaign (with what the journals prove)."""
        zones, others = self.audit()
        observations = sum(len(read_journal(d / JOURNAL).records) for d, _ in self.stages
                           if (d / JOURNAL).exists())
        stopped = StoppedSummary(robot=self.robot.name, scene=self.scene.name,
                                 movements=self.movements(),
                                 movements_this_run=self.arm.movements,
                                 observations=observations, stopped=stop,
                                 risk_zones_true_arm=zones or None, others_true_arm=others)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        write_atomic(self.run_dir / SUMMARY,
                     json.dumps(stopped.to_json(), indent=2) + "\n")
        return stopped

    def halt(self, stop: ProtectiveStop) -> NoReturn:
        """Re-raise a protective stop with the summary of the stopped campaign; the stop
        stands whatever goes wrong while reporting it."""
        stopped = None
        try:
            assert isinstance(stop.stop, Stop)  # the campaign's stops are the monitor's
            stopped = self.stopped(stop.stop)
        finally:
            also = "" if stopped is None else (violations(stopped.risk_zones_true_arm,
                                                           stopped.others_true_arm) or "")
            raise ProtectiveStop(stop.stop, stopped, also) from None

    def check_noise(self, records: list[Record], cfg: DecomposedConfig) -> None:
        """Readings noisier than the scene declares stop the campaign (exit 3, no model):
        the margins and the watches allow for the declared noise only."""
        try:
            check_declared_noise(records, cfg.measurement_m, cfg.measurement_rad)
        except NoisierThanDeclared as exc:
            nan = float("nan")
            self.stopped(Stop(command=max(self.movements() - 1, 0), reason=str(exc),
                              deviation_mm=nan, bound_mm=nan, deviation_rad=nan,
                              bound_rad=nan))
            raise

    def check_via(self, model: DecomposedIK, plan: TraversalPlan, records: list[Record],
                  collision: CollisionModel, believed: Robot) -> None:
        """Every other reading the arm returned (via points, home at the end, the motions
        back onto the plan: the journal's via readings) against the fitted model with the
        validation poses (bounds.validation_test): the worst one that disagrees is measured
        again (a motion certified with ``collision``, journaled as ``via_again``); one that
        still disagrees, or more than MAX_REMEASURES of them, stops the campaign (exit 3,
        no model): the arm is not what the model says (a slip on the last movement, a
        drift that changed after the readings the model was fitted from)."""
        validation = [r for r in records if r.role == "validation"]
        if not validation:
            return
        while True:
            journal = read_journal(self.run_dir / JOURNAL)
            test = validation_test(model, validation + journal.via_readings())
            if test.passed or test.worst_via_index is None:
                return  # a validation pose's failure is the certificates' to tell
            tried = {i for i, _ in journal.via_again}
            if test.worst_via_index in tried or len(tried) >= MAX_REMEASURES:
                nan = float("nan")
                why = ("it still disagrees after it was measured again"
                       if test.worst_via_index in tried else
                       f"{len(tried)} via readings were measured again already")
                reason = f"{test.reason()} ({why}: the campaign stops)"
                self.stopped(Stop(command=max(self.movements() - 1, 0), reason=reason,
                                  deviation_mm=test.misfit_pos_m * 1e3,
                                  bound_mm=test.allowed_pos_m * 1e3,
                                  deviation_rad=test.misfit_ori_rad,
                                  bound_rad=test.allowed_ori_rad if np.isfinite(
                                      test.allowed_ori_rad) else nan))
                raise ModelDisagrees(reason)
            try:
                remeasure(self.arm, plan, self.run_dir, test.worst_via_index, collision,
                          believed, kind="via_again")
            except ProtectiveStop as stop:
                self.halt(stop)

    def fit(self, plan: TraversalPlan, records: list[Record], collision: CollisionModel,
            believed: Robot, extra: list[Record] | None = None) -> tuple[DecomposedIK, int]:
        """Fit the campaign's records; a reading that disagrees with the others is measured
        again (a motion certified with ``collision``, a movement, journaled) and replaces
        the old one (the worst first; the fit cannot always tell a bad reading from its
        partners, so each flagged one may be measured again in turn); when every flagged
        reading has been measured again and some still disagree, or after MAX_REMEASURES,
        the campaign stops (exit 3, no model). Where the noise keeps a card task's bound
        above its tolerance, the readings that weigh most there are read again, in rounds
        (aim.py; counted in ``read_again``), and the model fitted again with them. Returns
        the model and how many readings were measured again. ``extra``: the probe's
        readings of knots (after ``records`` in the fit's numbering), measured again the
        same way."""
        learner = learner_for(plan, self.robot, self.scene)
        journal = read_journal(self.run_dir / JOURNAL)
        done = {i for i, _ in journal.remeasures}
        extra = list(extra or [])
        n = len(records)
        records = list(records) + journal.readings(extra)[len(journal.records):]
        self.read_again = len(journal.agains)
        tasks = card_tasks(self.scene)
        while True:
            try:
                model = learner.fit(records)
                if model.reading_sigma_m is not None:  # the validation poses' repeats too
                    check_repeats(records, model.reading_sigma_m, model.reading_sigma_rad)
                    self.check_noise(records, learner.config)
                # readings aimed at the tasks whose bound the noise keeps above tolerance
                again = aimed_readings(model, records, tasks, self.read_again)
                if not again:
                    self.check_via(model, plan, records, collision, believed)
                    return model, len(done)
                for i in again:
                    try:
                        records.append(remeasure(self.arm, plan, self.run_dir, i, collision,
                                                 believed, extra, kind="again"))
                    except ProtectiveStop as stop:
                        self.halt(stop)
                    self.read_again += 1
                continue
            except OutlierReading as exc:
                todo = [i for i in exc.flagged if i not in done]
                if todo and len(done) < MAX_REMEASURES:  # the worst not yet measured again
                    try:
                        records[todo[0]] = remeasure(self.arm, plan, self.run_dir, todo[0],
                                                     collision, believed, extra)
                    except ProtectiveStop as stop:
                        self.halt(stop)
                    done.add(todo[0])
                    continue
                why = ("it still disagrees after it was measured again: the campaign stops"
                       if not todo else f"{len(done)} readings were measured again already: "
                       "the campaign stops")
                final = OutlierReading(exc.knot, exc.residual_m, exc.threshold_m, exc.record,
                                       exc.role, why, exc.flagged, exc.unit)
                m = (int(np.flatnonzero(plan.sample_of >= 0)[exc.record]) if exc.record < n
                     else len(plan.commands) - 1)  # a probe's reading: after the plan
                rad, nan = exc.unit == "rad", float("nan")
                self.stopped(Stop(command=m, reason=str(final),
                                  deviation_mm=nan if rad else exc.residual_m * 1e3,
                                  bound_mm=nan if rad else exc.threshold_m * 1e3,
                                  deviation_rad=exc.residual_m if rad else nan,
                                  bound_rad=exc.threshold_m if rad else nan))
                raise final from None
