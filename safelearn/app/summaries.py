"""What a relearning run did: RUN_DIR/summary.json of a finished (RelearnSummary) or a
stopped (StoppedSummary) campaign."""

from __future__ import annotations

from dataclasses import dataclass, field

from ..fileio import JsonResult
from ..planning import costs_text
from ..probe import Belief
from ..safety.monitor import Stop
from ..safety.traversal import PlanSummary
from ..sim.audit import ZoneDistance
from ..sim.evaluation import ErrorCheck


@dataclass(frozen=True)
class RelearnSummary(JsonResult):
    """What a relearning run did and how good its model is (RUN_DIR/summary.json).

    Movements: ``movements`` commands in the plan (``observations`` learning samples +
    ``via_points``), ``movements_this_run`` sent by this process (less after a resume);
    knots per axis of each grid and those left out (trig) or filled (PSOM); the plan's
    figures; timings (s); the fitted functions' condition numbers (trig) and the IK's
    residual tolerances; ``measured_again``: readings that disagreed with the others and
    were measured again (each a movement, in ``movements_this_run``); ``read_again``:
    readings read again where the noise kept a card task's bound above its tolerance (aim.py;
    each a movement, in ``movements_this_run``); ``probe_movements``
    and the ``probe``'s :class:`~safelearn.probe.Belief` (``movements`` counts the probe's
    too). Simulation only:
    ``risk_zones_true_arm`` (how close the real arm, its tool and card came, per zone),
    ``others_true_arm`` (to the other obstacles and to itself), ``simulated_check`` and
    ``nominal_check`` (the learned and the nominal IK on random free poses of the drifted
    arm).
    """

    robot: str
    scene: str
    method: str
    basis: str
    degree: int
    residual: bool
    orientation: str
    knots_per_axis: dict
    movements: int
    observations: int
    via_points: int
    movements_this_run: int
    knots_left_out_or_filled: dict
    plan: PlanSummary
    noise_mm: float
    seed: int
    plan_s: float
    execute_s: float
    fit_s: float
    f_condition: float | None
    g_condition: float | None
    tolerances: dict
    measured_again: int = 0
    read_again: int = 0
    probe_movements: int = 0
    noise_rad: float = 0.0
    probe: Belief | None = field(default=None, metadata={"omit_none": True})
    movement_costs: dict | None = field(default=None, metadata={"omit_none": True})
    risk_zones_true_arm: dict[str, ZoneDistance] | None = field(
        default=None, metadata={"omit_none": True})
    others_true_arm: dict[str, ZoneDistance] | None = field(
        default=None, metadata={"omit_none": True})
    simulated_check: ErrorCheck | None = field(default=None, metadata={"omit_none": True})
    nominal_check: ErrorCheck | None = field(default=None, metadata={"omit_none": True})
    scene_file: str | None = field(default=None, metadata={"omit_none": True})
    scene_digest: str | None = field(default=None, metadata={"omit_none": True})
    #: the versions of Python and the libraries the run was made with
    libraries: dict | None = field(default=None, metadata={"omit_none": True})
    #: an engine's arm (``--arm mujoco``): the name of the arm, and every contact the engine
    #: reported of the arm, its tool or card with an obstacle ([movement, geom, geom, N])
    arm: str | None = field(default=None, metadata={"omit_none": True})
    engine_contacts: list | None = field(default=None, metadata={"omit_none": True})

    def text(self) -> str:
        p = self.plan
        unsafe = "" if p.knots_total is None else \
            f", {p.knots_unsafe} of {p.knots_total} knots unsafe"
        lines = [f"{self.method} ({self.basis}) relearned {self.robot} in scene {self.scene} "
                 f"with {self.movements} movements ({self.observations} observations, "
                 f"{self.via_points} via points, {p.detours} detours{unsafe})"]
        if self.probe is not None:
            lines.append(f"{self.probe.text()} ({self.probe_movements} movements)")
        if self.movement_costs:
            lines.append(f"the plan's movements: {costs_text(self.movement_costs)}")
        if self.measured_again:
            lines.append(f"{self.measured_again} reading(s) disagreed with the others and "
                         "were measured again (the new reading agreed and replaced it)")
        if self.read_again:
            lines.append(f"{self.read_again} reading(s) of the knots that weigh most at the "
                         "card tasks were read again (the noise kept their bounds above the "
                         f"tolerance): {self.movements_this_run} movements sent in all")
        lines += [z.text(name) for name, z in (self.risk_zones_true_arm or {}).items()]
        lines += [z.text(name) for name, z in (self.others_true_arm or {}).items()
                  if z.violations]
        if self.engine_contacts is not None:
            lines.append(f"the {self.arm} arm's engine reported {len(self.engine_contacts)} "
                         "contacts of the arm, its tool or card with anything")
        if self.simulated_check is not None:
            lines.append(f"check on {self.simulated_check.poses} simulated poses: "
                         f"{self.simulated_check.text()}")
        if self.nominal_check is not None:
            lines.append(f"the nominal IK on the same poses: {self.nominal_check.text()}")
        return "\n".join(lines)


@dataclass(frozen=True)
class StoppedSummary(JsonResult):
    """RUN_DIR/summary.json of a campaign ended by a protective stop: the plan's
    ``movements``, those sent by this process, the observations journaled, the
    ``stopped`` record and (simulation) how close the real arm came to the risk zones."""

    robot: str
    scene: str
    movements: int
    movements_this_run: int
    observations: int
    stopped: Stop
    risk_zones_true_arm: dict[str, ZoneDistance] | None = field(
        default=None, metadata={"omit_none": True})
    others_true_arm: dict[str, ZoneDistance] | None = field(
        default=None, metadata={"omit_none": True})

    def text(self) -> str:
        return self.stopped.text()


def violations(zones: dict[str, ZoneDistance] | None,
               others: dict[str, ZoneDistance] | None) -> str | None:
    """The audit's finding in words when the simulated real arm came within a margin
    (of a risk zone, another obstacle or itself), else None."""
    bad = {**(zones or {}), **(others or {})}
    worst = [f"{n} ({z.violations} points, closest {z.min_distance_m * 1e3:.1f} mm, margin "
             f"{z.margin_m * 1e3:.0f} mm)" for n, z in bad.items() if z.violations]
    return f"the simulated real arm came within the margin of {'; '.join(worst)}" if worst \
        else None
