"""The work cycles of ``safelearn operate``: each task on a valid certificate, home, the
model's error measured; :func:`operate` runs them, journaled and resumable."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np

from ..app import load_run
from ..certificates import run_digests
from ..deformation import Deformation
from ..fileio import write_atomic
from ..online import CUSUM_K, FALSE_ALARM_RATE, GATE, check_model, predict
from ..progress import Progress, phase
from ..robot import DEG
from ..rundir import JOURNAL, OPERATE_PNG, REPORT_MD, SERIES, STOPPED, SUMMARY
from ..safety.scene import Scene
from ..sim.arm import Noise, SimulatedArm
from ..sim.tasks import simulate_task
from ..tasks import CardTask, Watch
from .figure import operate_figure
from .options import FORMAT, SAME_Q, OperateOptions
from .recovery import Recovery
from .replay import OpsJournal, ReplayArm
from .state import _digest, _HardStop
from .summary import OperateSummary, _failed, report_md


class Operation(Recovery):
    """The state of one run of :func:`operate` (the package's docstring)."""

    def _task(self, task: CardTask, cycle: int) -> None:
        cert = self._current(task)
        if cert is not None and task.kind == "insert":  # only with its way out certified
            # (should the insert's readings move the extract's certificate out of reach, the
            # card comes out along the insert's path: _way_out)
            out = next((t for t in self.tasks if t.kind == "extract" and t.slot == task.slot),
                       None)
            if out is not None and self._current(out) is None:
                cert = None
        via = None if cert is None else self._transit(self.q_now, cert.q[0], task, cert)
        if via is None:
            self.count["refused"] += 1
            if self.inside is not None:  # the card is in: out along its path, and home
                self._way_out(*self.inside[:2])
            return
        assert cert is not None  # no certificate, no transit
        self.count["executed"] += 1
        self.started.append(self.arm.movements)
        corr = self.cert_corr[task.name]
        T = predict(self.model, corr, cert.q)
        f = cert.figures
        # the certificate's bound plus the reading's noise, never above what the task's
        # tolerance leaves after that noise (the mean of readings at rest where one
        # reading's noise leaves too little): the watch of simulate
        watch = Watch.of_task(T, task, f.bound_pos_mm * 1e-3, f.bound_ori_rad,
                              self.watch_noise, self.watch_noise_rad)
        Q = np.vstack([np.array(via[:-1]).reshape(-1, 6), cert.q])
        n_via = len(Q) - len(cert.q)
        kinds = ["transit"] * n_via + ["work"] * len(cert.q)
        first = self.arm.movements + n_via
        made, chk = self._run(Q, kinds, cycle, task, cert, watch, n_via)
        done = made - n_via
        if done > 0:
            run = simulate_task(task, cert.q[:done], self.robot, self.scene, self.drift,
                                faults=list(self.opt.faults), start=first)
            if chk is not None:
                run = replace(run, stopped_at=done - 1, stop_reason=chk.reason)
            self.runs.append(replace(run, certified=True))
        if chk is not None:
            self.count["stopped"] += 1
            self._detected(chk, cycle, task, cert)
        else:
            self.last = (task, cert)

    def _home(self, cycle: int) -> None:
        if np.abs(self.q_now - self.home).max() <= SAME_Q:
            return
        if self.inside is not None:  # a card left in: out along its path, and home
            self._way_out(*self.inside[:2])
            return
        via = self._transit(self.q_now, self.home, *self.last) if self.last else None
        if via is None:
            if self.last is None:
                self._stuck("the arm is away from home with no certified motion back")
            self._way_out(*self.last)
            return
        assert self.last is not None  # the transit home was certified for it
        made, chk = self._run(np.array(via).reshape(-1, 6), ["transit"] * len(via), cycle,
                              *self.last)
        if chk is not None:
            self._detected(chk, cycle, *self.last)
        self.last = None

    def cycle(self, cycle: int) -> None:
        for i, t in enumerate(self.tasks):
            self._drift(self.opt.drift_at(self.base, cycle, i / len(self.tasks)))
            self._task(t, cycle)
        self._home(cycle)
        self._measure(cycle, "cycle end")

    def _drift(self, drift: Deformation | None) -> None:
        """The simulated arm is drifted by ``drift`` from now on."""
        if _digest(drift) == _digest(self.drift):
            return
        self.arm.sim.change_drift(drift)
        self.drift = drift
        if self.change_since is None and _digest(drift) != _digest(self.fitted_drift):
            self.change_since = self.arm.movements


    def summary(self, scene: Scene) -> OperateSummary:
        last = self.errors[-1]
        lat = [r.lateral_mm for r in self.runs]
        return OperateSummary(
            run_dir=str(self.run_dir), scene=scene.name, cycles=self.opt.cycles,
            movements=self.arm.movements, work_movements=self.count["work"],
            relearning_movements=self.count["relearn"],
            readings_absorbed=self.count["absorbed"],
            detections=tuple(self.detections),
            false_alarms=sum(d.cause == "none" for d in self.detections),
            tasks_executed=self.count["executed"], tasks_refused=self.count["refused"],
            tasks_on_withdrawn_certificates=self.on_withdrawn(),
            tasks_stopped=self.count["stopped"],
            failed_tasks=sum(_failed(r) for r in self.runs),
            contacts=sum(bool(r.contact) for r in self.runs),
            contacts_between_tasks=self.count["contacts_other"],
            min_clearance_between_tasks_mm=float(self.clear_other * 1e3),
            worst_lateral_mm=float(max(lat, default=0.0)),
            final_error_mm=last["error_mm"], final_error_max_mm=last["error_max_mm"],
            final_task_error_mm=last["task_error_mm"], error_over_time=tuple(self.errors),
            certificates_withdrawn=self.count["withdrawn"],
            certificates_reissued=self.count["reissued"],
            targeted_campaigns=tuple(self.campaigns), relearn_needed=self.relearn_needed,
            correction=self.tracker.correction.to_json(), cusum_threshold=self.h,
            cusum_reference=CUSUM_K, gate=GATE, noise_model_mm=self.sigma * 1e3,
            design_false_alarms_per_1000=FALSE_ALARM_RATE * 1000,
            readings_at_rest=self.count["at_rest"],
            options={"cycles": self.opt.cycles, "noise_mm": self.opt.noise_mm,
                     "seed": self.opt.seed, "at_cycle": self.opt.at_cycle,
                     "creep_deg_per_cycle": [[j + 1, r / DEG] for j, r in self.opt.creep],
                     "update": self.opt.update})



def operate(run_dir: str | Path, scene: Scene, deformation: Deformation | None,
            options: OperateOptions, out: str | Path, resume: bool = False,
            progress: Progress | None = None) -> OperateSummary:
    """Run ``options.cycles`` work cycles of ``scene``'s card tasks on the simulated arm
    drifted by ``deformation`` with the learned model of ``run_dir``, relearning on-line
    (the package's docstring); OPS_DIR ``out`` gets journal.jsonl, summary.json, series.npz and
    operate.png. ``resume``: continue the run journaled in ``out``."""
    run_dir, out = Path(run_dir), Path(out)
    model, validation = load_run(run_dir, scene)
    check_model(model)
    robot = scene.mission_robot(model.robot)
    header = {"format": FORMAT, "version": 2,
              "model": run_digests(run_dir, scene, robot)["model"],
              "run": options.run(deformation)}
    sim = SimulatedArm(robot, deformation, Noise(position_mm=options.noise_mm,
                                                 orientation_rad=options.noise_rad),
                       rng=np.random.default_rng(options.seed), at=robot.home)
    journal = OpsJournal(out / JOURNAL, header, resume)  # only once the options are good
    try:
        arm = ReplayArm(sim, list(options.faults), journal)
        op = Operation(run_dir, model, validation, robot, scene, deformation, options, arm)
        with phase(progress, "working (card tasks, on-line relearning)", options.cycles,
                   "cycles") as tick:
            for c in range(options.cycles):
                op.cycle(c)
                tick(c + 1)
        summary = op.summary(scene)
    except _HardStop as stop:
        write_atomic(out / STOPPED, json.dumps(stop.stop.to_json()) + "\n")
        raise
    finally:
        journal.close()
    write_atomic(out / SUMMARY, json.dumps(summary.to_json(), indent=1) + "\n")
    series = np.array(op.series, float).reshape(-1, 4)
    np.savez(out / SERIES, movement=series[:, 0], statistic=series[:, 1],
             innovation=series[:, 2], kind=series[:, 3], threshold=op.h)
    (out / OPERATE_PNG).write_bytes(operate_figure(summary, series, op.h))
    write_atomic(out / REPORT_MD, report_md(summary))
    return summary
