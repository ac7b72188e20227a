"""The motions of a ``safelearn operate`` run: between tasks certified, every reading
checked (the envelope, the gate, the watch, the CUSUM), the real arm's clearance simulated."""

from __future__ import annotations

import numpy as np

from ..arm import Observation
from ..bounds import chi3
from ..certificates import TOOL_EXTENT, Certificate
from ..online import FALSE_ALARM_RATE, GATE, Correction, jacobian, predict, residuals
from ..rotation import geodesic
from ..safety.collision import CollisionModel
from ..safety.monitor import Stop
from ..safety.traversal import PlanningFailed, plan_detour
from ..sim.audit import real_scene
from ..sim.faults import slip
from ..tasks import CardTask, Watch, task_collision_model
from .options import KINDS, SAME_Q
from .state import State, _Checked, _combined, _digest, _HardStop, _parts


class Motions(State):
    """The motions and the checks of each reading (the package's docstring)."""

    def _tool_bound(self, cert: Certificate, evidence: float = 0.0) -> float:
        """How far the gripper and card may be from where the certified model puts them
        (m): the certificate's bound (its orientation part over the tool's extent), plus
        twice ``evidence``: what readings away from the task's joints showed of the model
        (the factor 2 of the validation term: from where it was seen to where it is used)."""
        f = cert.figures
        return f.bound_pos_mm * 1e-3 + f.bound_ori_rad * TOOL_EXTENT + 2.0 * evidence

    def _model_for(self, task: CardTask, cert: Certificate, bound: float,
                   own_slot: bool) -> CollisionModel:
        corr = self.cert_corr[task.name]
        return task_collision_model(self.robot, self.scene, task, tool_bound=bound,
                                    tool_pose=lambda x: predict(self.model, corr, x),
                                    own_slot=own_slot)

    def _transit(self, a: np.ndarray, b: np.ndarray, task: CardTask,
                 cert: Certificate) -> list[np.ndarray] | None:
        """Certified motion a -> b between tasks (the card kept clear of every guide, its
        own slot's too, with the task margin and the certificate's bound plus twice the
        largest deviation the readings away from the tasks showed): the joints to command
        after a, or None."""
        if np.abs(a - b).max() <= SAME_Q:
            return []
        # within the slot its card is in (an insert's end to its extract's start), the card
        # is not checked against that slot's guides, as along the task itself
        inside = task.kind == "extract" and self.inside is not None and \
            self.inside[0].slot == task.slot
        bound = self._tool_bound(cert, max(self.away, default=0.0))
        key = a.tobytes() + b.tobytes() + cert.q.tobytes() + bytes([inside]) + \
            np.float64(bound).tobytes()
        if key in self.transits:
            return self.transits[key]
        cm = self._model_for(task, cert, bound, own_slot=not inside)
        path: list[np.ndarray] | None
        if cm.validate_segment(a, b).free:
            path = [b]
        else:
            try:
                path = [np.asarray(p, float) for p in plan_detour(cm, a, b, self.opt.seed)[1:]]
            except PlanningFailed:
                path = None
        self.transits[key] = path
        return path

    def _move(self, q: np.ndarray, kind: str, reads: int = 1) -> Observation:
        """Command q (``reads``: read that many times there, the mean returned); the
        reading against the prior's envelope (outside: a protective stop); the real arm's
        clearance along the motion (simulation: contacts are counted)."""
        start = self.q_now.copy()
        k = self.arm.movements
        obs = self.arm.move(q, reads)
        self.count["at_rest"] += reads - 1
        self.q_now = np.asarray(q, float).copy()
        self.count["work" if kind in ("work", "transit") else "relearn"] += 1
        if kind != "work":  # a task's own path is simulated with the task (simulate_task)
            self._clearance(start, self.q_now, k)
        if kind in ("retreat", "relearn"):  # read against the prior alone, not absorbed
            self.series.append((self.arm.movements - 1, self.cusum.statistic, np.nan,
                                KINDS.index(kind)))
        dev = self.envelope.check(self.robot, obs, q)
        if not dev.inside:
            raise _HardStop(Stop.of(self.arm.movements - 1, dev))
        return obs

    def _clearance(self, qa: np.ndarray, qb: np.ndarray, k: int) -> None:
        """The real arm's (simulation) smallest distance to everything along qa -> qb,
        with the card and gripper at the real tool; a contact is counted."""
        key = _digest(self.drift)
        if self._real_key != key:
            real = self.robot if self.drift is None else self.drift.apply(self.robot)
            self._real_model = CollisionModel(real, real_scene(self.scene, self.drift))
            self._real_key = key
        assert self._real_model is not None  # made at the first call: _real_key starts ()
        t = np.linspace(0.0, 1.0, 9)[:, None]
        path = self.robot.held_joints(qa + t * (qb - qa) + slip(list(self.opt.faults), k))
        qr = path if self.drift is None else self.drift.real_joints(path)
        d = float(self._real_model.clearance(qr).min())
        self.clear_other = min(self.clear_other, d)
        if d <= 0:
            self.count["contacts_other"] += 1

    def _check(self, obs: Observation, P0: np.ndarray, J0: np.ndarray, c0: np.ndarray,
               watch: Watch | None, k: int = 0) -> _Checked:
        """Checks 2-4 of the package's docstring on one reading (P0 (4, 4) and J0 (6, 9): the
        tracked prediction and its Jacobian at c0, linearised for the task's readings)."""
        e = residuals(P0[None], obs.position[None], obs.rotation[None])[0] - J0 @ (
            self.tracker.c - c0)
        z = e / self.scales
        zn = float(np.linalg.norm(z))
        odd = self._odd_reading(obs)
        if odd is not None:  # one reading at rest against the others, before their mean
            return _Checked("gate", odd[0], zn, odd[1])
        if not np.isfinite(zn) or zn > GATE:
            return _Checked("gate", zn, zn, f"the reading is {zn:.1f} sigma from the tracked "
                            f"model's prediction (gate {GATE:.1f})")
        breach = None if watch is None else watch.breach(k, obs.position, obs.rotation)
        if breach is not None:
            return _Checked("watch", breach[0], zn, breach[1])
        stat = self.cusum.step(z)
        if stat > self.h:
            return _Checked("cusum", stat, zn, f"the CUSUM of the innovations reached "
                            f"{stat:.1f} (threshold {self.h:.1f})")
        if self.opt.update:
            H = J0 / self.scales[:, None]
            self.tracker.update(H, z)
            self.count["absorbed"] += 1
        return _Checked(None, stat, zn)

    def _odd_reading(self, mean: Observation) -> tuple[float, str] | None:
        """The last movement's readings (its own and those at rest) each against their
        ``mean`` (the movement's observation): one off by more than its noise can put it
        (the noise model's sigma, the 3-D quantile at a quarter of the detector's
        false-alarm rate over the m readings, for position and for turn, times
        sqrt(1 - 1/m), the std of a reading less the mean it is in) is a bad reading: ->
        (its distance over that, why); None when they agree, or for a single reading."""
        readings = self.arm.readings
        m = len(readings)
        if m < 2:
            return None
        k = chi3(FALSE_ALARM_RATE / 4 / m) * np.sqrt(1.0 - 1.0 / m)
        limit_p, limit_o = k * self.scales[0], k * self.scales[3]
        dp = np.linalg.norm(np.array([r.position for r in readings]) - mean.position, axis=1)
        do = geodesic(np.array([r.rotation for r in readings]),
                      np.repeat(mean.rotation[None], m, axis=0))
        over = np.maximum(dp / limit_p, do / limit_o)
        i = int(np.argmax(over))
        if over[i] <= 1.0:
            return None
        return (float(over[i]), f"reading {i + 1} of the {m} at this waypoint (the "
                f"movement's, then {m - 1} at rest) is {dp[i] * 1e3:.3f} mm / "
                f"{do[i]:.2g} rad from their mean (at most {limit_p * 1e3:.3f} mm / "
                f"{limit_o:.2g} rad: its noise): a bad reading")

    def _run(self, Q: np.ndarray, kinds: list[str], cycle: int, task: CardTask,
             cert: Certificate, watch: Watch | None = None,
             first_watched: int = 0) -> tuple[int, _Checked | None]:
        """Command the rows of Q (n, 6) for ``task`` (the motions before its path, then its
        waypoints from ``first_watched`` on), each read and checked; -> how many were made
        and the failed check (None: all passed). Each reading's deviation from the
        certified model's prediction is kept: away from the task's waypoints it is the
        evidence the next motions between tasks are certified with."""
        if not len(Q):
            return 0, None
        c0 = self.tracker.c.copy()
        corr0 = Correction.of(c0)
        P0 = predict(self.model, corr0, Q)
        J0 = jacobian(self.model, corr0, Q)
        Pe = predict(self.model, self.cert_corr[task.name], Q)  # what the certificate says
        for i, q in enumerate(Q):
            reads = watch.reads if watch is not None and i >= first_watched else 0
            watched = reads > 0
            if watched and i == first_watched and np.abs(self.q_now - q).max() > SAME_Q:
                # the motion onto the path's first waypoint: checked on the real arm as the
                # motions between tasks are (the path itself with the task)
                self._clearance(self.q_now, np.asarray(q, float), self.arm.movements)
            # at a waypoint, the mean of the readings the watch needs (Watch.of_task), fed
            # to the tracker as one reading of the noise model (its noise is less: the
            # detector's statistics stay those of one reading per waypoint, conservatively)
            obs = self._move(q, kinds[i], max(reads, 1))
            self.last_obs = obs
            self.dev_parts = _parts(obs, Pe[i])
            w = None
            if watched:
                w = watch
                depth = task.depth[i - first_watched]
                self.inside = (task, cert, i - first_watched) if depth > 0 else None
                if i == first_watched:  # the end of the motion between tasks
                    self.away.append(_combined(self.dev_parts))
            else:
                self.away.append(_combined(self.dev_parts))
            chk = self._check(obs, P0[i], J0[i], c0, w, i - first_watched)
            self.series.append((self.arm.movements - 1, self.cusum.statistic, chk.z,
                                KINDS.index(kinds[i])))
            if chk.test is not None:
                return i + 1, chk
        return len(Q), None
