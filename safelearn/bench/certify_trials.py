"""The trials of ``safelearn bench certify`` (certify.py): what each one is (its kind, drift and
faults, drawn from its seed: :class:`TrialSpec`, :func:`spec_of`), the named beyond-prior
drifts, the readings the fit leans on most, the smallest orientation outlier the check is
sure to flag, and what a trial found (:class:`SoundnessTrial`)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..basis import TrigModel
from ..deformation import Deformation, sample_deformation
from ..fileio import JsonResult
from ..learners.fitting import CHI3_997, OUTLIER_SIGMAS
from ..probe import PROBE_BUDGET
from ..robot import DEG, MM
from ..safety.scene import Scene
from ..safety.traversal import TraversalPlan
from ..sim.faults import Fault
from .study import trial_seed

LEVERAGE_KNOTS = 8  # outlier_leverage draws among this many highest-leverage readings
KINDS = ("outlier_random", "outlier_leverage", "turn_random", "turn_leverage", "beyond_prior",
         "grow_after_probe", "slip_last", "slip_via", "tool_shift")
#: the kinds that run the probe and a plan of their own (the others the study's plan)
PROBED = ("named_drift", "beyond_prior", "grow_after_probe")
TURN_RAD = (1e-4, 1e-2)  # the size of an orientation outlier: log-uniform in this range
GROW_MM = (10.0, 60.0)  # grow_after_probe: link 2, 3 or 4's d longer by this much (uniform)
SLIP_DEG = (0.5, 2.0)  # slip_last, slip_via: a joint slips by this much (uniform, either way)
SHIFT_MM = (0.3, 1.0)  # tool_shift: the real tool point moves by this much (uniform)


@dataclass(frozen=True, eq=False)
class TrialSpec:
    """One trial: its ``kind``, ``seed``, the simulated ``drift``, the ``faults`` injected
    and a ``detail`` for the report."""

    trial: int
    kind: str
    seed: int
    drift: Deformation
    faults: list[Fault] = field(default_factory=list)
    detail: str = ""
    shift: np.ndarray | None = None  # tool_shift: the simulated arm's tool moved (3,) m


@dataclass(frozen=True)
class SoundnessTrial(JsonResult):
    """One trial's outcome: ``finished``, ``stopped`` (protective stop), ``outlier`` (a
    reading still disagreed after it was measured again) or ``violation`` (the true arm
    came inside a margin: nothing is certified), the command it stopped at,
    the readings measured again, the motions inside a margin on the true arm
    (``violations``) and the closest the true arm came to the rack (mm); over the tasks
    (finished trials only) how many were certified, succeeded in simulation, were
    certified but failed (false certificates), certified and succeeded, certified for the
    nominal IK; the worst lateral error (simulation) and the largest bound (mm);
    ``bound_true`` per task [bound mm, true error mm, bound rad, true error rad]."""

    trial: int
    kind: str
    seed: int
    detail: str
    outcome: str
    stop_command: int | None
    movements: int
    measured_again: int
    violations: int
    closest_rack_mm: float | None
    certified: int = 0
    succeeded: int = 0
    false_certificates: int = 0
    certified_and_succeeded: int = 0
    nominal_certified: int = 0
    max_lateral_mm: float = 0.0
    max_bound_mm: float = 0.0
    #: per task (the learned model's certificates, certified or not): its position bound
    #: and the true arm's error along the certified path (mm), and the same in rad
    bound_true: list = field(default_factory=list)
    turn_rad: float | None = field(default=None, metadata={"omit_none": True})
    detectable_rad: float | None = field(default=None, metadata={"omit_none": True})
    #: tool_shift: the tool moved after certification (the certificates are of the arm the
    #: campaign learned, so none is false for it): the tasks that went outside a tolerance
    #: at a waypoint after their first (what the watch is there to stop), and those stopped
    shift_misses: int | None = field(default=None, metadata={"omit_none": True})
    shift_stopped: int | None = field(default=None, metadata={"omit_none": True})
    #: with physics (bench certify --physics): the certified inserts played, those seated,
    #: the tasks jammed, the peak force on the guides (N), the tasks that touched anything else
    physics_inserts: int | None = field(default=None, metadata={"omit_none": True})
    physics_seated: int | None = field(default=None, metadata={"omit_none": True})
    physics_jammed: int | None = field(default=None, metadata={"omit_none": True})
    physics_peak_guide_n: float | None = field(default=None, metadata={"omit_none": True})
    physics_other_contacts: int | None = field(default=None, metadata={"omit_none": True})

    def text(self, trials: int, tasks: int) -> str:
        detail = f", {self.detail}" if self.detail else ""
        head = f"  trial {self.trial + 1}/{trials} ({self.kind}{detail}): "
        if self.outcome != "finished":
            return (head + f"{self.outcome} at command {self.stop_command}, "
                    f"{self.violations} motions inside a margin")
        return (head + f"{self.certified}/{tasks} certified, {self.succeeded} succeeded, "
                f"{self.false_certificates} false, nominal {self.nominal_certified}"
                + (f", {self.measured_again} measured again" if self.measured_again else "")
                + (f"; the moved tool: {self.shift_stopped} stopped, {self.shift_misses} "
                   "outside a tolerance after their first waypoint"
                   if self.shift_misses is not None else "")
                + (f", {self.violations} motions inside a margin" if self.violations else ""))


STREAM_DRIFT, STREAM_RUN = 1, 3  # trial_seed streams: the drift and fault; the run's noise


def clean_items(K: int, seed: int) -> list[dict]:
    """K drifts inside the prior, no fault."""
    return [{"trial": i, "kind": "inside_prior", "seed": trial_seed(seed, STREAM_DRIFT, i)}
            for i in range(K)]


def named_drifts(scene: Scene) -> list[tuple[str, Deformation]]:
    """The beyond-prior drifts a safety review names: +5 and +3 deg on joints 2 and 3 and
    30 deg on joint 1 (each with links 10 mm longer and the tool 8 mm off), and the links
    and tool alone."""
    links = np.array([10, 10, 10, 0, 0, 0]) * MM
    tool = np.asarray(scene.tcp, float) + np.array([0, 0, 8]) * MM
    out = []
    for name, offsets in (("+5 deg joints 2,3", [0, 5, 5, 0, 0, 0]),
                          ("+3 deg joints 2,3", [0, 3, 3, 0, 0, 0]),
                          ("30 deg joint 1", [30, 0, 0, 0, 0, 0]),
                          ("links 10 mm, tool 8 mm", [0] * 6)):
        out.append((name, Deformation(joint_offsets=np.array(offsets, float) * DEG, da=links,
                                      tool=tool)))
    return out


def leverage_commands(plan: TraversalPlan) -> list[int]:
    """The commands of the LEVERAGE_KNOTS theta-grid readings with the highest leverage in
    the plan's trig fit (every reading of the plan counted)."""
    cfg = plan.meta.config or {}
    m_theta = [m for m, i in enumerate(plan.sample_of) if i >= 0
               and plan.samples[i].role == "theta"]
    theta = np.array([plan.samples[plan.sample_of[m]].q[:3] for m in m_theta])
    h = TrigModel.design_leverage(theta, (cfg["degree"],) * 3)
    return [m_theta[k] for k in np.argsort(-h, kind="stable")[:LEVERAGE_KNOTS]]


def fault_items(K: int, seed: int, named: int = 4,
                kinds: tuple[str, ...] = KINDS) -> list[dict]:
    """The first ``named`` named drifts, then K trials cycling through ``kinds``."""
    items = [{"trial": i, "kind": "named_drift", "named": i, "seed": -1} for i in range(named)]
    items += [{"trial": named + i, "kind": kinds[i % len(kinds)],
               "seed": trial_seed(seed, STREAM_DRIFT, i)} for i in range(K)]
    return items


def spec_of(item: dict, plan: TraversalPlan, scene: Scene) -> TrialSpec:
    """The trial an item stands for: its drift and faults drawn from the item's seed."""
    i, kind, seed = int(item["trial"]), item["kind"], int(item["seed"])
    if kind == "named_drift":
        name, drift = named_drifts(scene)[int(item["named"])]
        return TrialSpec(i, kind, seed, drift, detail=name)
    rng = np.random.default_rng(seed)
    if kind == "inside_prior":
        return TrialSpec(i, kind, seed, sample_deformation(rng, tool=scene.tcp))
    if kind == "beyond_prior":
        scale = float(rng.uniform(1.5, 10.0))
        return TrialSpec(i, kind, seed, sample_deformation(rng, scale, tool=scene.tcp),
                         detail=f"prior x {scale:.2f}")
    drift = sample_deformation(rng, tool=scene.tcp)
    if kind == "grow_after_probe":  # a link longer from a movement after the probe on
        link, mm = int(rng.integers(2, 5)), float(rng.uniform(*GROW_MM))
        at = PROBE_BUDGET + int(rng.integers(0, len(plan.commands) // 2))
        value = np.zeros(6)
        value[link - 1] = mm * MM
        return TrialSpec(i, kind, seed, drift, [Fault("grow", at, value)],
                         detail=f"grow:{at}:{link}:{mm:.1f}")
    if kind in ("slip_last", "slip_via"):  # a joint slips at the last movement, a via point
        vias = np.flatnonzero(plan.sample_of[1:] < 0) + 1
        at = len(plan.commands) - 1 if kind == "slip_last" else int(rng.choice(vias))
        joint = int(rng.integers(1, 7))
        deg = float(rng.uniform(*SLIP_DEG)) * float(rng.choice([-1.0, 1.0]))
        value = np.zeros(6)
        value[joint - 1] = deg * DEG
        return TrialSpec(i, kind, seed, drift, [Fault("slip", at, value)],
                         detail=f"slip:{at}:{joint}:{deg:.2f}")
    if kind == "tool_shift":  # the campaign clean; the tasks run with the tool moved
        d = rng.normal(size=3)
        d *= float(rng.uniform(*SHIFT_MM)) * MM / np.linalg.norm(d)
        return TrialSpec(i, kind, seed, drift, shift=d,
                         detail=f"tool {','.join(f'{x / MM:.2f}' for x in d)} mm")
    heavy = leverage_commands(plan)
    observations = np.flatnonzero(plan.sample_of >= 0)
    m = int(rng.choice(observations if kind.endswith("_random") else heavy))
    d = rng.normal(size=3)
    if kind.startswith("turn_"):  # the orientation alone, 1e-4 to 1e-2 rad
        d *= float(np.exp(rng.uniform(*np.log(TURN_RAD)))) / np.linalg.norm(d)
        return TrialSpec(i, kind, seed, drift, [Fault("outlier", m, np.zeros(3), d)],
                         detail=f"outlier:{m}:0,0,0:{','.join(f'{x:.3g}' for x in d)}")
    d *= rng.uniform(1.0, 10.0) * MM / np.linalg.norm(d)
    return TrialSpec(i, kind, seed, drift, [Fault("outlier", m, d)],
                     detail=f"outlier:{m}:{','.join(f'{x / MM:.2f}' for x in d)}")


def detectable_turn(plan: TraversalPlan, command: int, sigma_rad: float) -> float:
    """The smallest orientation outlier (rad) at ``command`` that the check of the readings
    is sure to flag (learners/fitting.py): its leave-one-out angle is the outlier, give or
    take CHI3_997 sigma / sqrt(1 - h) of noise, against OUTLIER_SIGMAS sigma / sqrt(1 - h),
    h the reading's leverage in its grid's fit (a validation pose's: 1/3 among 3 readings).
    Infinite where the reading cannot be checked (h = 1)."""
    sample = plan.samples[plan.sample_of[command]]
    if sample.role == "validation":
        h = 1.0 / 3.0
    else:
        sl = slice(0, 3) if sample.role == "theta" else slice(3, 6)
        mine = [k for k, i in enumerate(plan.sample_of) if i >= 0
                and plan.samples[i].role == sample.role]
        at = np.array([plan.samples[plan.sample_of[k]].q[sl] for k in mine])
        cfg = plan.meta.config or {}
        h = float(TrigModel.design_leverage(at, (cfg["degree"],) * 3)[mine.index(command)])
    if h >= 1.0 - 1e-9:
        return float("inf")
    return (OUTLIER_SIGMAS + CHI3_997) * sigma_rad / np.sqrt(1.0 - h)
