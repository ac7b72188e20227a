"""The state of one ``safelearn operate`` run: its set-up, the tasks' certificates (made,
made again, kept, withdrawn) and the model's error on the true arm."""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, replace
from functools import cached_property
from pathlib import Path

import numpy as np

from ..arm import Observation
from ..bounds import chi3, reading_noise, validation_test
from ..campaign import read_journal
from ..certificates import TOOL_EXTENT, Certificate, certify_task
from ..deformation import Deformation
from ..errors import ProtectiveStop, SafelearnError
from ..learners import DecomposedIK
from ..online import (
    CUSUM_K,
    FALSE_ALARM_RATE,
    HIDE6,
    ORI_LEVER,
    WINDOW,
    Correction,
    Cusum,
    Tracker,
    calibrate,
    corrected,
    correction_bound,
    jacobian,
    noise_scales,
    predict,
    prior_information,
    residuals,
    weak_directions,
)
from ..probe import probe_plan
from ..records import VIA, Record
from ..robot import Robot
from ..rotation import geodesic
from ..rundir import JOURNAL, PLAN, probe_dir
from ..safety.collision import CollisionModel
from ..safety.monitor import Envelope, Stop
from ..safety.scene import Scene
from ..safety.traversal import TraversalPlan, load_plan
from ..sim.faults import slip
from ..tasks import CardTask, TaskRun, card_tasks
from .options import AWAY, EVAL_POSES, REISSUE_M, REISSUE_RAD, OperateOptions
from .replay import ReplayArm
from .summary import Detection


@dataclass(eq=False)
class _Checked:
    """What the checks of one reading found: ``test`` None when it passed."""

    test: str | None
    statistic: float
    z: float
    reason: str = ""



class State:
    """The set-up and the certificates of one run of :func:`operate`."""

    def __init__(self, run_dir: Path, model: DecomposedIK, validation: list[Record], robot: Robot,
                 scene: Scene, deformation: Deformation | None, options: OperateOptions,
                 arm: ReplayArm) -> None:
        self.run_dir, self.model, self.validation = run_dir, model, validation
        self.robot, self.scene, self.base, self.opt, self.arm = (robot, scene, deformation,
                                                                 options, arm)
        self.tasks = card_tasks(scene)
        if not self.tasks:
            raise SafelearnError(f"scene {scene.name} has no card tasks: there is no work to do")
        # the readings' noise the tracker gates with: what the campaign's readings showed,
        # at least the sensor's declared noise (what the watches allow for)
        assert model.reading_sigma_m is not None  # operate's check_model refuses a model without
        self.sigma = max(float(model.reading_sigma_m), scene.prior.measurement)
        self.scales = noise_scales(self.sigma)
        self.info0 = prior_information(scene.prior)
        self.envelope = Envelope.from_prior(robot, scene.prior)
        # what a reading's noise may add to its distance from a prediction (m, rad), at the
        # detector's false-alarm rate (split between position and turn): the noise model's
        # sigma, at least the upper confidence limit of what the campaign's readings showed
        k_watch = chi3(FALSE_ALARM_RATE / 2)
        shown = reading_noise(model)
        pos_sigma, rot_sigma = self.sigma, self.sigma / ORI_LEVER
        if shown is not None:
            pos_sigma = max(pos_sigma, np.nan_to_num(shown.position_m, posinf=0.0))
            rot_sigma = max(rot_sigma, np.nan_to_num(shown.rotation_rad, posinf=0.0))
        self.watch_noise, self.watch_noise_rad = k_watch * pos_sigma, k_watch * rot_sigma
        self.h = calibrate()
        self.cusum = Cusum(CUSUM_K, self.h)
        # what a certificate made with the tracked correction allows for: the executed
        # correction trails the tracker by up to REISSUE_*, and the tracker trails the arm by
        # a persistent innovation of up to CUSUM_K sigma (more accumulates to an alarm)
        self.allowance = (REISSUE_M + CUSUM_K * self.scales[0],
                          REISSUE_RAD + CUSUM_K * self.scales[3])
        self.probe = self._probe()
        self.weak = None  # set from the base certificates' joints below
        # the campaign's validation is a test of the model as fitted (bounds.py): passed, it
        # adds nothing; failed, nothing is certified
        passed = validation_test(model, validation).passed
        self.evidence = self.base_evidence = (0.0, 0.0) if passed else (np.inf, np.inf)
        # the card is in a slot: (task, certificate, waypoint) of the path it is on
        self.inside: tuple[CardTask, Certificate, int] | None = None
        # deviations of the readings away from the tasks' waypoints from the certified
        # model's (m, position plus orientation over the tool's extent), the latest ones
        self.away: deque[float] = deque(maxlen=AWAY)
        self.dev_parts = (0.0, 0.0)  # the last reading's deviation: position m, turn rad
        self.last_obs: Observation | None = None
        self.clear_other = float("inf")
        self._real_key: object = ()
        self._real_model: CollisionModel | None = None
        self.fitted_at = 0  # the movement the correction was last fitted at
        self.events: list[tuple[str, int]] = []  # withdrawn / certified, at movement
        self.started: list[int] = []  # the movement each executed task started at
        self.certs: dict[str, Certificate] = {}
        self.cert_corr: dict[str, Correction] = {}
        self.withdrawn = False
        self.relearn_needed: str | None = None
        self.home = robot.home.copy()
        self.q_now = self.home.copy()
        self.drift = deformation
        self.fitted_drift = deformation  # what the model (and its correction) was fitted to
        self.change_since: int | None = None
        self.eval_q = np.random.default_rng(0).uniform(robot.ws_lower, robot.ws_upper,
                                                       (EVAL_POSES, 6))
        self.transits: dict[bytes, list[np.ndarray] | None] = {}
        self.models: dict[bytes, DecomposedIK] = {}
        self.series: list[tuple[int, float, float, int]] = []
        self.detections: list[Detection] = []
        self.errors: list[dict] = []
        self.campaigns: list[dict] = []
        self.runs: list[TaskRun] = []
        self.last: tuple[CardTask, Certificate] | None = None  # the last task run, for home
        self.count = {"executed": 0, "refused": 0, "stopped": 0, "withdrawn": 0,
                      "reissued": 0, "work": 0, "relearn": 0, "absorbed": 0,
                      "contacts_other": 0, "at_rest": 0}
        for t in self.tasks:
            self._certify(t, base=True)
        work = [c.q for c in self.certs.values() if c.certified]
        if work:  # what the work's readings can tell of the correction
            self.weak = weak_directions(model, np.vstack(work), self.scales)
        self.tracker = self._start_tracker()

    # ------------------------------------------------------------ set-up
    def _probe(self) -> TraversalPlan:
        """The targeted campaign's plan: the run's probe plan, else one made now."""
        path = probe_dir(self.run_dir) / PLAN
        if path.exists():
            plan = load_plan(path)
        else:
            plan = probe_plan(self.robot, self.scene, self.opt.seed)
        if np.abs(plan.commands[0] - self.robot.home).max() > 1e-9 or \
                np.abs(plan.commands[-1] - self.robot.home).max() > 1e-9:
            raise SafelearnError(f"{path}: the probe's plan does not start and end at home")
        return plan

    @cached_property
    def probe_reference(self) -> np.ndarray | None:
        """For each command of the targeted campaign's plan (``probe``) after home: the
        residual (m, rad) (6,) of the model as fitted at the probe's reading of that pose,
        before the change (NaN: none; None: no probe journal, or another plan's). The
        targeted campaign's evidence is then of the change alone (online._excess); read
        once, when the first targeted campaign needs it."""
        plan, path = self.probe, probe_dir(self.run_dir) / JOURNAL
        if not path.exists() or not (probe_dir(self.run_dir) / PLAN).exists():
            return None
        try:
            records = read_journal(path, plan.digest()).readings()
        except SafelearnError:  # another plan's, or damaged: no reference
            return None
        ref = np.full((len(plan.commands) - 1, 6), np.nan)
        at = [m for m in range(len(plan.commands)) if plan.sample_of[m] >= 0]
        for m, r in zip(at, records, strict=False):  # a journal's records: its samples'
            if m > 0 and np.abs(r.q - plan.commands[m]).max() <= 1e-12:
                ref[m - 1] = residuals(predict(self.model, Correction(), r.q[None]),
                                       r.position[None], r.rotation[None])[0]
        return ref

    def _start_tracker(self) -> Tracker:
        """The correction is 0 for the arm the model was fitted to, as far as the campaign's
        validation readings tell: their whitened information plus the prior's, each
        reading off unseen by at most its residual plus what noise hides."""
        zero = Correction()
        held = [r for r in self.validation if r.role != VIA]  # the validation poses'
        if not held:
            return Tracker.start(zero.vector, self.info0, self.info0, WINDOW, weak=self.weak)
        q = np.array([r.q for r in held])
        H = jacobian(self.model, zero, q) / self.scales[None, :, None]
        e = residuals(predict(self.model, zero, q), np.array([r.position for r in held]),
                      np.array([r.rotation for r in held])) / self.scales
        return Tracker.start(zero.vector, np.einsum("nik,nil->kl", H, H) + self.info0,
                             self.info0, WINDOW, H=H,
                             off=np.linalg.norm(e, axis=1) + HIDE6, weak=self.weak)

    def _model(self, corr: Correction) -> DecomposedIK:
        key = corr.vector.tobytes()
        m = self.models.get(key)
        if m is None:
            if len(self.models) > 4:
                self.models.clear()
            m = self.models[key] = corrected(self.model, corr)
        return m

    # ------------------------------------------------------------ certificates
    def _certify(self, task: CardTask, base: bool = False) -> Certificate:
        """The task's certificate with the tracked correction and its error term
        (``base``: the campaign's model as it was fitted, with no correction term)."""
        corr = Correction() if base else self.tracker.correction
        m = self._model(corr)
        if base:  # it holds while the tracker stays within REISSUE_* of it (then made
            # again) and trails the arm by no more than the detector lets pass
            extra = (*self.allowance, {"correction_allowance_m": self.allowance[0],
                                       "correction_ori_rad": self.allowance[1]})
        else:
            sol = m.solve(task.poses)
            extra = correction_bound(self.tracker, self.model, sol.q - corr.delta,
                                     self.allowance)
        # the campaign's validation readings are evidence of the model as fitted, against
        # the arm as it was then; what changed since is the correction's term
        cert = certify_task(m, "learned", self.robot, self.scene, task, self.validation,
                            offset=None if base else corr.delta, extra=extra,
                            evidence=self.evidence)
        self.certs[task.name], self.cert_corr[task.name] = cert, corr
        return cert

    def _current(self, task: CardTask) -> Certificate | None:
        """The task's certificate to run it on, made again first when the tracked correction
        has moved away from the one it was made with; None: refused."""
        if self.relearn_needed or self.withdrawn:
            return None
        cert = self.certs.get(task.name)
        if cert is not None and self.opt.update and len(cert.q):
            was, now = self.cert_corr[task.name], self.tracker.correction
            a, b = predict(self.model, was, cert.q), predict(self.model, now, cert.q)
            moved = float(np.linalg.norm(a[:, :3, 3] - b[:, :3, 3], axis=1).max())
            turned = float(geodesic(a[:, :3, :3], b[:, :3, :3]).max())
            if moved > REISSUE_M or turned > REISSUE_RAD:
                old = cert
                cert = self._certify(task)
                self.count["reissued"] += 1
                if not cert.certified and old.certified:  # the correction's own terms
                    # (its estimate from a few noisy work readings) may cost more than the
                    # tracker's move from the correction the old certificate was made with
                    kept = _kept(old, moved, turned)
                    if kept is not None:
                        self.certs[task.name], self.cert_corr[task.name] = old, was
                        cert = kept
        return cert if cert is not None and cert.certified else None

    def _withdraw(self, m: int) -> None:
        self.count["withdrawn"] += sum(c.certified for c in self.certs.values())
        self.withdrawn = True
        self.events.append(("withdrawn", m))

    def on_withdrawn(self) -> int:
        """Tasks started while the certificates were withdrawn, counted from the events and
        the tasks' start movements (not from the check that refuses them)."""
        spans: list[tuple[int, float]] = []
        open_at: int | None = None
        for kind, m in self.events:
            if kind == "withdrawn" and open_at is None:
                open_at = m
            elif kind == "certified" and open_at is not None:
                spans.append((open_at, m))
                open_at = None
        if open_at is not None:
            spans.append((open_at, np.inf))
        return sum(any(a < s < b for a, b in spans) for s in self.started)


    def _measure(self, cycle: int, when: str) -> None:
        """The model's position error on the true arm now (mm): mean and max over the
        workspace poses, mean at the tasks' certified joints."""
        corr = self.tracker.correction
        real = self.robot if self.drift is None else self.drift.apply(self.robot)
        slipped = slip(list(self.opt.faults), self.arm.movements)  # a rehearsed slip, since

        def err(q: np.ndarray) -> np.ndarray:
            q_sent = self.robot.held_joints(q + slipped)
            qr = q_sent if self.drift is None else self.drift.real_joints(q_sent)
            return np.linalg.norm(predict(self.model, corr, q)[:, :3, 3]
                                  - real.fk(qr)[:, :3, 3], axis=1) * 1e3

        e = err(self.eval_q)
        tq = np.vstack([c.q for c in self.certs.values() if len(c.q)])
        self.errors.append({"movement": self.arm.movements, "cycle": cycle, "when": when,
                            "error_mm": float(e.mean()), "error_max_mm": float(e.max()),
                            "task_error_mm": float(err(tq).mean())})



class _HardStop(ProtectiveStop):
    """A reading outside the prior's envelope: the arm is beyond what the mission allows."""

    stop: Stop  # always made of a monitor's Stop (motions, recovery)


def _digest(d: Deformation | None) -> str | None:
    return None if d is None else d.digest()



def _kept(cert: Certificate, moved: float, turned: float) -> Certificate | None:
    """A certificate made with an older correction, kept while the tracked one has moved
    from it by ``moved`` (m) / ``turned`` (rad) at its waypoints: its allowance counted
    the executed correction trailing the tracker by up to REISSUE_M / REISSUE_RAD, now it
    trails by that much, so its bound grows by the difference (the tracker still trails the
    arm by at most what the detector lets pass). None when the larger bound no longer fits
    the task's tolerances or its path's clearance (the surplus over margin + bound)."""
    f = cert.figures
    dp, do = max(moved - REISSUE_M, 0.0), max(turned - REISSUE_RAD, 0.0)
    pos, ori = f.bound_pos_mm + dp * 1e3, f.bound_ori_rad + do
    wider = (dp + do * TOOL_EXTENT) * 1e3
    surplus = f.min_surplus_mm
    if not (pos <= f.lateral_tol_mm and ori <= f.angular_tol_rad and surplus >= wider):
        return None
    terms = {**(f.bound_terms or {}), "correction_trails_m": moved,
             "correction_trails_rad": turned}
    return Certificate(cert.task, cert.model, "certified", (), replace(
        f, bound_pos_mm=pos, bound_ori_rad=ori, min_surplus_mm=surplus - wider,
        bound_terms=terms), cert.q)


def _deviation(obs: Observation, T: np.ndarray) -> float:
    """How far a reading is from a predicted pose T (4, 4): the tool point's distance plus
    the turn over the tool's extent (m), the gripper's and card's farthest point's."""
    return _combined(_parts(obs, T))


def _combined(parts: tuple[float, float]) -> float:
    """A deviation's position (m) plus its turn (rad) over the tool's extent (m)."""
    return parts[0] + TOOL_EXTENT * parts[1]


def _parts(obs: Observation, T: np.ndarray) -> tuple[float, float]:
    """How far a reading is from a predicted pose T (4, 4): position (m), turn (rad)."""
    return (float(np.linalg.norm(obs.position - T[:3, 3])),
            float(geodesic(obs.rotation[None], T[None, :3, :3])[0]))
