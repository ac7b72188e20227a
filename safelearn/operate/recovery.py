"""What a ``safelearn operate`` run does on a detection: read again, out of the slot and
home along certified motions, and the targeted campaign that fits the correction again."""

from __future__ import annotations

from typing import NoReturn

import numpy as np

from ..certificates import TOOL_EXTENT, Certificate
from ..online import fit_correction, fit_tracker, predict, residuals
from ..safety.monitor import Stop
from ..safety.traversal import PlanningFailed, plan_detour
from ..tasks import CardTask
from .motions import Motions
from .options import READS
from .state import _Checked, _combined, _deviation, _HardStop
from .summary import Detection


class Recovery(Motions):
    """Detection, the way home and the targeted campaign (the package's docstring)."""

    def _detected(self, chk: _Checked, cycle: int, task: CardTask,
                  cert: Certificate) -> None:
        assert chk.test is not None  # a detection is a check that failed
        m = self.arm.movements - 1
        faults = list(self.opt.faults)
        # a rehearsed fault acting now (an outlier here, a slip since and not yet relearned)
        acting_now = [f for f in faults if (f.kind == "outlier" and f.at == m) or (
            f.kind == "slip" and self.fitted_at <= f.at <= m)]
        cause = "fault" if acting_now else ("change" if self.change_since is not None
                                            else "none")
        after = (m - min(f.at for f in acting_now) + 1 if acting_now else
                 m - self.change_since + 1 if self.change_since is not None else None)
        self.detections.append(Detection(m, cycle, chk.test, chk.statistic, cause, after,
                                         chk.reason))
        self._withdraw(m)
        self._read_again(task)
        self._way_out(task, cert)
        home_at = self.arm.movements
        self._relearn(cycle)
        self.campaigns[-1]["way_home"] = home_at - m - 1  # the movements back home

    def _read_again(self, task: CardTask) -> None:
        """Two more readings where the arm stopped (it is not moved): how far off the model
        is there is the median of the three (one bad reading does not decide it)."""
        T = predict(self.model, self.cert_corr[task.name], self.q_now[None])[0]
        assert self.last_obs is not None  # the reading the detection was made on
        reads = [self.last_obs] + [self._move(self.q_now, "retreat") for _ in range(2)]
        # the median of each component: one bad reading does not decide, and the noise of
        # the others is halved
        e = np.median(residuals(np.repeat(T[None], 3, axis=0),
                                np.array([o.position for o in reads]),
                                np.array([o.rotation for o in reads])), axis=0)
        self.dev_parts = (float(np.linalg.norm(e[:3])), float(np.linalg.norm(e[3:])))

    def _way_out(self, task: CardTask, cert: Certificate) -> None:
        """Home from where the arm stopped: first, when the card is in a slot, out of it
        along the shallower waypoints of the certified path it is on (in order of depth, to
        its approach pose), then a motion home; each certified with the certificate's bound
        plus twice the deviation the last reading showed (the model is that far off now),
        each reading then held to that bound. Where no such motion is certified the arm is
        stopped where it is (exit 3: it needs a hand)."""
        off = _combined(self.dev_parts)  # how far off the model is where the arm stopped
        bound = self._tool_bound(cert, max(off, max(self.away, default=0.0)))
        path: list[np.ndarray] = []
        if self.inside is not None:
            t_in, c_in, w = self.inside
            order = sorted((i for i in range(len(c_in.q)) if t_in.depth[i] < t_in.depth[w]),
                           key=lambda i: -t_in.depth[i])
            path = [c_in.q[i] for i in order]
            # the card need not be checked against its own slot's guides (as along the task)
            # only while the model, off by what the readings there showed, keeps it inside
            # the slot's play with room for a reading's noise
            f = c_in.figures
            assert self.scene.rack is not None  # a card task's slot is the rack's
            lateral = f.bound_pos_mm * 1e-3 + self.dev_parts[0]
            turn = f.bound_ori_rad + self.dev_parts[1]
            within = lateral + turn * t_in.lever <= self.scene.rack.clearance - 3 * self.sigma
            cm = self._model_for(t_in, c_in, self._tool_bound(c_in, off), own_slot=not within)
            at = self.q_now
            for q in path:
                if not cm.validate_segment(at, q).free:
                    self._stuck(f"the way out of slot {t_in.slot} could not be certified with "
                                f"the model {off * 1e3:.2f} mm off")
                at = q
            task, cert = t_in, c_in
        home = self._model_for(task, cert, bound, own_slot=True)
        start = path[-1] if path else self.q_now
        if home.validate_segment(start, self.home).free:
            leg = [self.home]
        else:
            try:
                leg = [np.asarray(p, float) for p in plan_detour(home, start, self.home,
                                                                 self.opt.seed)[1:]]
            except PlanningFailed:
                self._stuck(f"no motion home could be certified with the model {off * 1e3:.2f}"
                            " mm off")
        Pe = predict(self.model, self.cert_corr[task.name], np.array(path + leg))
        limit = bound + self.watch_noise + TOOL_EXTENT * self.watch_noise_rad  # _deviation's
        for q, T in zip(path + leg, Pe, strict=True):
            obs = self._move(q, "retreat")
            if _deviation(obs, T) > limit:
                self._stuck(f"a reading on the way home is {_deviation(obs, T) * 1e3:.2f} mm "
                            f"from the certified model's prediction (at most "
                            f"{limit * 1e3:.2f} mm)")
        self.inside, self.last = None, None

    def _stuck(self, reason: str) -> NoReturn:
        """Stop the arm where it is: nothing certified to move it (exit 3)."""
        raise _HardStop(Stop(self.arm.movements, reason, _combined(self.dev_parts) * 1e3,
                             float("nan"), float("nan"), float("nan")))

    def _relearn(self, cycle: int) -> None:
        """The targeted campaign (the package's docstring) from home."""
        start = self.arm.movements
        plan = self.probe
        reps = np.where(plan.sample_of[1:] >= 0, READS, 1)
        obs = [self._move(q, "relearn") for q in np.repeat(plan.commands[1:], reps, axis=0)]
        # the fit takes the readings of the probe's knots (each read READS times): a via
        # point of its motions may lie outside the grids the model was learned on, where
        # the model extrapolates (a noisy campaign's by a millimetre) and its reading would
        # pass for a change of another form; it was checked by the monitor, as every one
        at_knot = np.repeat(plan.sample_of[1:] >= 0, reps)
        fitted = [o for o, k in zip(obs, at_knot, strict=True) if k]
        fit = fit_correction(self.model, self.tracker.correction,
                             np.array([o.q for o in fitted]),
                             np.array([o.position for o in fitted]),
                             np.array([o.rotation for o in fitted]), self.scales, self.info0,
                             pose=np.repeat(np.arange(len(reps)), reps)[at_knot],
                             reference=self.probe_reference)
        self.campaigns.append({"movement": start, "cycle": cycle,
                               "movements": self.arm.movements - start,
                               "fitted_readings": len(fitted),
                               "explained": fit.explained, "reason": fit.reason,
                               "rms_sigma": fit.rms, "worst_loo_sigma": fit.worst,
                               "evidence_mm": fit.evidence[0] * 1e3,
                               "evidence_rad": fit.evidence[1],
                               "correction": fit.correction.to_json()})
        self.last, self.inside = None, None
        self.away.clear()
        if not fit.explained:
            self.relearn_needed = (f"the targeted campaign at movement {start} does not explain "
                                   f"its readings ({fit.reason}): relearn with `safelearn "
                                   "relearn`")
            return
        self.tracker = fit_tracker(fit, self.info0, self.weak)
        self.cusum.reset()
        # the evidence of the certificates: the campaign's validation of the model as fitted,
        # and how far the targeted campaign's poses are from the correction beyond noise
        self.evidence = (max(self.base_evidence[0], fit.evidence[0]),
                         max(self.base_evidence[1], fit.evidence[1]))
        self.fitted_drift, self.change_since = self.drift, None
        self.fitted_at = self.arm.movements
        self.withdrawn = False
        for t in self.tasks:
            self._certify(t)
            self.count["reissued"] += 1
        self.events.append(("certified", self.arm.movements))
        if not any(c.certified for c in self.certs.values()):
            worst = min(self.certs.values(), key=lambda c: c.figures.bound_pos_mm)
            self.relearn_needed = (f"after the targeted campaign at movement {start} no task "
                                   f"can be certified (the smallest bound "
                                   f"{worst.figures.bound_pos_mm:.3g} mm, its evidence "
                                   f"{fit.evidence[0] * 1e3:.3g} mm / "
                                   f"{fit.evidence[1]:.2g} rad): relearn with `safelearn "
                                   "relearn`")
        # the campaign ends at home: that reading is the first evidence away from the tasks
        self.away.append(_deviation(obs[-1], predict(self.model, self.tracker.correction,
                                                     obs[-1].q[None])[0]))
        self._measure(cycle, "targeted campaign")
        self.campaigns[-1]["error_after_mm"] = self.errors[-1]["error_mm"]
        self.campaigns[-1]["task_error_after_mm"] = self.errors[-1]["task_error_mm"]
