"""What a ``safelearn operate`` run did: its detections, OPS_DIR/summary.json and report.md."""

from __future__ import annotations

import json
from dataclasses import dataclass, field

from ..fileio import JsonResult
from ..tasks import TaskRun
from .options import EVAL_POSES


@dataclass(frozen=True)
class Detection(JsonResult):
    """A flag: at ``movement`` (this run's count) in ``cycle``, by ``test`` (gate, watch or
    cusum) with its ``statistic`` (whitened: the innovation's size for the gate, the
    CUSUM's for cusum; the watch's distance over its bound); ``cause`` as the simulation
    knows it (change: the arm differs from what the model was last fitted to; fault: an
    injected fault acts; none: a false alarm) and ``readings_after_change`` (readings
    since the change began, None without one)."""

    movement: int
    cycle: int
    test: str
    statistic: float
    cause: str
    readings_after_change: int | None
    reason: str


@dataclass(frozen=True)
class OperateSummary(JsonResult):
    """OPS_DIR/summary.json (see the package's docstring): counts, the detections, the model's
    error on the true arm over time (``error_over_time``: per cycle end and after each
    targeted campaign, mean and max position error (mm) at EVAL_POSES random joint vectors
    of the workspace and mean at the tasks' certified joints) and at the end."""

    run_dir: str
    scene: str
    cycles: int
    movements: int
    work_movements: int
    relearning_movements: int
    readings_absorbed: int
    detections: tuple[Detection, ...]
    false_alarms: int
    tasks_executed: int
    tasks_refused: int
    tasks_on_withdrawn_certificates: int
    tasks_stopped: int
    failed_tasks: int
    contacts: int
    contacts_between_tasks: int
    min_clearance_between_tasks_mm: float
    worst_lateral_mm: float
    final_error_mm: float
    final_error_max_mm: float
    final_task_error_mm: float
    error_over_time: tuple[dict, ...]
    certificates_withdrawn: int
    certificates_reissued: int
    targeted_campaigns: tuple[dict, ...]
    relearn_needed: str | None
    correction: dict
    cusum_threshold: float
    cusum_reference: float
    gate: float
    noise_model_mm: float
    design_false_alarms_per_1000: float
    options: dict = field(default_factory=dict)
    #: the readings taken at rest after a waypoint's movement, where one reading's noise
    #: left too little of the task's tolerance (the watch took their mean)
    readings_at_rest: int = 0

    def text(self) -> str:
        d = self.detections
        first = (f"; first at movement {d[0].movement} (cycle {d[0].cycle}, {d[0].test}, "
                 f"{d[0].readings_after_change} readings after the change)"
                 if d and d[0].readings_after_change is not None else "")
        lines = [
            f"{self.cycles} work cycles in {self.scene}: {self.movements} movements "
            f"({self.work_movements} of work, {self.relearning_movements} retreating and "
            f"relearning); {self.readings_at_rest} more readings at rest",
            f"tasks: {self.tasks_executed} executed, {self.tasks_refused} refused, "
            f"{self.tasks_stopped} stopped by a check, {self.failed_tasks} failed in simulation, "
            f"{self.tasks_on_withdrawn_certificates} on a withdrawn certificate; worst lateral "
            f"error {self.worst_lateral_mm:.3g} mm",
            f"detections: {len(d)} ({self.false_alarms} false alarms){first}",
            f"certificates withdrawn {self.certificates_withdrawn}, made again "
            f"{self.certificates_reissued}; targeted campaigns {len(self.targeted_campaigns)} "
            f"({sum(c['movements'] for c in self.targeted_campaigns)} movements)",
            f"model error on the true arm at the end: mean {self.final_error_mm:.3g} mm, max "
            f"{self.final_error_max_mm:.3g} mm over {EVAL_POSES} workspace poses; "
            f"{self.final_task_error_mm:.3g} mm at the tasks",
        ]
        if self.relearn_needed:
            lines.append(f"RELEARN NEEDED: {self.relearn_needed}")
        return "\n".join(lines)



def _failed(run: TaskRun) -> bool:
    """A task failed in simulation: it touched something, or it was completed outside its
    tolerances (a task stopped by a check is not failed for where it stopped: the card had
    not gone further)."""
    return bool(run.contact) or (run.stopped_at is None and not run.success)



def report_md(s: OperateSummary) -> str:
    """OPS_DIR/report.md: the run in words, its figure, the detections and the targeted
    campaigns."""
    lines = ["# Work with on-line relearning", "", f"Run `{s.run_dir}` in `{s.scene}`, "
             f"options {json.dumps(s.options)}.", "", "```", s.text(), "```", "",
             "![error and detection statistic against movements](operate.png)", "",
             f"Detector: CUSUM reference {s.cusum_reference:g} sigma, threshold "
             f"{s.cusum_threshold:.1f}, gate {s.gate:.1f} sigma, noise model "
             f"{s.noise_model_mm:g} mm (designed for {s.design_false_alarms_per_1000:g} "
             "false alarms per 1,000 readings).", ""]
    if s.detections:
        lines += ["| movement | cycle | test | statistic | cause | readings after the change "
                  "| why |", "|---|---|---|---|---|---|---|"]
        lines += [f"| {d.movement} | {d.cycle} | {d.test} | {d.statistic:.3g} | {d.cause} | "
                  f"{'-' if d.readings_after_change is None else d.readings_after_change} | "
                  f"{d.reason} |" for d in s.detections]
        lines.append("")
    if s.targeted_campaigns:
        lines += ["| targeted campaign at movement | movements | explained | correction: "
                  "joint offsets deg, tool mm |", "|---|---|---|---|"]
        lines += [f"| {c['movement']} | {c['movements']} | "
                  f"{'yes' if c['explained'] else 'NO: ' + c['reason']} | "
                  f"{', '.join(f'{x:.4f}' for x in c['correction']['delta_deg'])}; "
                  f"{', '.join(f'{x:.4f}' for x in c['correction']['dv_mm'])} |"
                  for c in s.targeted_campaigns]
    return "\n".join(lines) + "\n"
