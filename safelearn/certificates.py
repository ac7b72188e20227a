"""Certificates: may the learned IK be used for a card task near the rack, and why.

The error bound of a model at a task is that of bounds.py (one statistical model of the
readings: the noise they show through each fit, one bad reading that passed its check,
the truncation of each fit, the tool's lever; validation a test of it; each
certificate states the risk it stands for), built from what the arm can really gather,
never from the simulator's true drift. An IK answer is wrong exactly by the forward
error at its joints, so the bound is taken at the solved joints of every waypoint.

A learned model whose readings were not checked against each other (a Local PSOM:
an interpolation has no redundancy) is certified for nothing. A task is certified
when every waypoint is solved (status ok), inside the joint
limits and away from singularities, consecutive solutions form a continuous
joint path on one branch, the model passes its validation, bound <= tolerances, and
the whole joint path with the card attached keeps, in the collision model, the task
margin plus the bound for the gripper and card (placed by the model's own forward
kinematics, which knows the real tool) or the prior's drift bound for the arm's links
(placed by the nominal model).
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from .bounds import (  # noqa: F401 - forward_pose: a name of this module's API
    ErrorBound,
    error_bound,
    forward_pose,
    orientations_checked,
    quantisation_error,
)
from .errors import SafelearnError
from .fileio import Fields, JsonResult, as_vector, load_json_object, write_atomic
from .learners import DecomposedIK
from .records import VIA, Record
from .robot import Robot
from .rotation import geodesic
from .rundir import JOURNAL, MODEL_JSON
from .safety.monitor import Envelope
from .safety.scene import Scene
from .tasks import CardTask, task_collision_model

MAX_JOINT_STEP = 0.1  # rad between consecutive waypoints (5 mm apart): a continuous path
MIN_SIN_Q5 = 0.05  # away from the wrist singularity
MIN_WRIST_SV = 0.05  # m/rad: smallest singular value of dX*/dtheta (shoulder/elbow)
TOOL_EXTENT = 0.25  # m: the gripper and card lie within this of the tool point


def _content_digest(doc: dict) -> str:
    """SHA-256 of a certification document without its own digest (canonical JSON)."""
    body = {k: v for k, v in doc.items() if k != "digest"}
    return hashlib.sha256(json.dumps(body, sort_keys=True).encode()).hexdigest()


def check_digests(made: dict, current: dict, where: str) -> None:
    """Refuse (one line) what was made for other files: every digest in ``current`` (model,
    journal, scene, robot: SHA-256) must be the one in ``made``."""
    for key, value in current.items():
        if made.get(key) != value:
            have = made.get(key)
            raise SafelearnError(
                f"{where} was made for another {key} than the one given (digest "
                f"{(have or 'none')[:12]}, now {value[:12]}): certify again")


@dataclass(frozen=True)
class Figures:
    """The figures of a certificate (CERT.json's ``figures``): the error bound (position mm,
    orientation rad) against the task's tolerances, the path's smallest clearance surplus
    over margin + bound (mm); for a certificate made on the task, the wrist's smallest
    |sin q5| and singular value (m/rad), the largest joint step (rad), the risk of the
    bound and its terms; for one made by the certified workspace, the cells it lies in;
    ``certified_by``: ``task`` or ``workspace`` (None: not said)."""

    bound_pos_mm: float
    bound_ori_rad: float
    lateral_tol_mm: float
    angular_tol_rad: float
    min_surplus_mm: float
    min_abs_sin_q5: float | None = None
    min_wrist_sigma_m_per_rad: float | None = None
    max_joint_step_rad: float | None = None
    risk: float | None = None
    bound_terms: dict[str, Any] | None = None
    cells: int | None = None
    certified_by: str | None = None

    def to_json(self) -> dict[str, Any]:
        """The figures that are set, in field order; ``risk`` beside ``bound_terms`` even
        when there is none (null: a bound without a stated risk)."""
        return {f.name: getattr(self, f.name) for f in fields(self)
                if getattr(self, f.name) is not None
                or (f.name == "risk" and self.bound_terms is not None)}

    @classmethod
    def from_json(cls, ff: Fields) -> Figures:
        """Validated figures of CERT.json (NaN and inf are legitimate in the numbers: not
        computed, no evidence); an unknown figure is refused."""
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(ff.data) - names)
        if unknown:
            raise ff.error(unknown[0], f"unknown figure (known: {sorted(names)})")

        def num(key: str) -> float:
            v = ff.data.get(key)
            return v if isinstance(v, float) and not np.isfinite(v) else ff.number(key)

        def opt(key: str) -> float | None:
            return None if ff.data.get(key) is None else num(key)

        terms = ff.data.get("bound_terms")
        if terms is not None and not isinstance(terms, dict):
            raise ff.error("bound_terms", "must be a mapping")
        by = ff.data.get("certified_by")
        if by not in (None, "task", "workspace"):
            raise ff.error("certified_by", "must be 'task' or 'workspace'")
        cells = ff.data.get("cells")
        if cells is not None and (isinstance(cells, bool) or not isinstance(cells, int)):
            raise ff.error("cells", "must be an integer")
        pos, ori, lateral, angular, surplus = (num(k) for k in FIGURES)
        return cls(pos, ori, lateral, angular, surplus, min_abs_sin_q5=opt("min_abs_sin_q5"),
                   min_wrist_sigma_m_per_rad=opt("min_wrist_sigma_m_per_rad"),
                   max_joint_step_rad=opt("max_joint_step_rad"), risk=opt("risk"),
                   bound_terms=terms, cells=cells, certified_by=by)


@dataclass(frozen=True, eq=False)
class Certificate:
    """``certified`` or ``refused`` for one task and one model, with the reasons and the
    figures; ``q`` (k, 6) rad the joint path that was checked (written as ``q_rad``)."""

    task: str
    model: str
    status: str
    reasons: tuple[str, ...]
    figures: Figures
    q: np.ndarray

    @property
    def certified(self) -> bool:
        return self.status == "certified"

    def to_json(self) -> dict:
        return {"task": self.task, "model": self.model, "status": self.status,
                "reasons": list(self.reasons), "figures": self.figures.to_json(),
                "q_rad": np.asarray(self.q, float).tolist()}

    def text(self) -> str:
        f = self.figures
        by = " by the workspace" if f.certified_by == "workspace" else ""
        head = (f"{self.task:<16} {self.model:<8} {(self.status + by).upper():<10} bound "
                f"{f.bound_pos_mm:.3g} mm / {f.bound_ori_rad:.2g} rad (tol "
                f"{f.lateral_tol_mm:.3g} mm / {f.angular_tol_rad:.2g} rad)"
                + (f" risk {f.risk:.0e}" if self.certified and f.risk else ""))
        return head + "".join(f"\n    - {r}" for r in self.reasons)


#: the figures of a certificate that a reader of CERT.json can rely on
FIGURES = ("bound_pos_mm", "bound_ori_rad", "lateral_tol_mm", "angular_tol_rad",
           "min_surplus_mm")


@dataclass(frozen=True)
class CertifySummary(JsonResult):
    """Counts of a certification: tasks, validation movements, certified per model."""

    tasks: int
    validation_moves: int
    learned_certified: int
    nominal_certified: int


@dataclass(frozen=True, eq=False)
class CertificationResult(JsonResult):
    """What ``safelearn certify`` writes (CERT.json and CERT.txt): the certificates of the
    learned and of the nominal model for the tasks; ``note``: why certificates made in
    another scene than the run was learned in still stand, and what differs (None: the
    run's own scene)."""

    run_dir: str
    scene: str
    robot: str
    summary: CertifySummary
    certificates: tuple[Certificate, ...]
    digests: dict = field(default_factory=dict)
    note: str | None = field(default=None, metadata={"omit_none": True})

    @classmethod
    def of(cls, run_dir: str, scene: str, robot: str, validation_moves: int,
           certificates: list[Certificate], digests: dict | None = None,
           note: str | None = None) -> CertificationResult:
        tasks = len({c.task for c in certificates})
        count = {n: sum(c.certified for c in certificates if c.model == n)
                 for n in ("learned", "nominal")}
        return cls(run_dir, scene, robot,
                   CertifySummary(tasks, validation_moves, count["learned"], count["nominal"]),
                   tuple(certificates), dict(digests or {}), note)

    def check_digests(self, current: dict, where: str = "the certificate") -> None:
        """Refuse to act on certificates made for other files: every digest in ``current``
        (model, journal, scene, robot: SHA-256) must be the one they were made with."""
        check_digests(self.digests, current, where)

    def of_model(self, name: str) -> list[Certificate]:
        return [c for c in self.certificates if c.model == name]

    def text(self) -> str:
        s = self.summary
        return "\n".join(([f"NOTE: {self.note}"] if self.note else [])
                         + [c.text() for c in self.certificates] + [
            f"learned model: {s.learned_certified}/{s.tasks} tasks certified; nominal model: "
            f"{s.nominal_certified}/{s.tasks} ({s.validation_moves} validation movements)"])

    def to_json(self) -> dict:
        """The fields, and ``digest``: the SHA-256 over all of them, so that an edited
        certificate (a status, a joint, a figure) is refused when it is read."""
        out = super().to_json()
        out["digest"] = _content_digest(out)
        return out

    def save(self, path: str | Path) -> tuple[Path, Path]:
        """Write CERT.json and, beside it, CERT.txt (the text)."""
        path = Path(path)
        write_atomic(path, json.dumps(self.to_json(), indent=1) + "\n")
        txt = path.with_suffix(".txt")
        write_atomic(txt, "\n".join(c.text() for c in self.certificates) + "\n")
        return path, txt

    @classmethod
    def load(cls, path: str | Path) -> CertificationResult:
        """Read and validate a CERT.json (refused when it does not match its digest)."""
        f = Fields(load_json_object(path), path)
        if f.has("digest") and f.string("digest") != _content_digest(f.data):
            raise f.error("digest", "the certificates do not match their digest (altered or "
                          "damaged): certify again")
        certs: list[Certificate] = []
        for i, cf in enumerate(f.mappings("certificates", "certificates", required=True)):
            c = cf.data
            status = cf.string("status")
            if status not in ("certified", "refused"):
                raise cf.error("status", "must be 'certified' or 'refused'")
            reasons = c.get("reasons")
            if not isinstance(reasons, list) or not all(isinstance(r, str) for r in reasons):
                raise cf.error("reasons", "must be a list of strings")
            figures = Figures.from_json(cf.sub("figures"))
            q = c.get("q_rad")  # absent in certificates written before they carried joints
            if q is not None and (not isinstance(q, list) or not q):
                raise cf.error("q_rad", "must be a list of joint vectors")
            Q = np.zeros((0, 6)) if q is None else np.array([
                as_vector(x, 6, path, f"certificates[{i}].q_rad[{j}]", low=-20, high=20)
                for j, x in enumerate(q)])
            cert = Certificate(cf.string("task"), cf.string("model"), status,
                               tuple(reasons), figures, Q)
            if any(c.task == cert.task and c.model == cert.model for c in certs):
                raise cf.error("task", f"{cert.task!r} of the {cert.model} model is certified "
                               "twice")
            certs.append(cert)
        moves = f.sub("summary").number("validation_moves", low=0)
        if moves != int(moves):
            raise f.error("summary.validation_moves", "must be a whole number")
        run_dir = f.data.get("run_dir", "")
        if not isinstance(run_dir, str):
            raise f.error("run_dir", "must be a string")
        digests = {}
        if f.has("digests"):
            df = f.sub("digests")
            digests = {k: df.string(k) for k in df.data}
        note = f.data.get("note")
        if note is not None and not isinstance(note, str):
            raise f.error("note", "must be a string")
        # the counts are derived from the certificates, not trusted from the file
        return cls.of(run_dir, f.string("scene"), f.string("robot"), int(moves), certs,
                      digests, note)


#: points per segment between waypoints at which the certified path is bounded
PATH_SUBSTEPS = 4  # as the simulation moves: each segment's midpoint is one


def joint_path(q: np.ndarray, substeps: int = PATH_SUBSTEPS) -> np.ndarray:
    """The joint-linear path through waypoints ``q`` (k, 6): ``substeps`` points per
    segment from its start, then the last waypoint. -> ((k - 1) substeps + 1, 6)"""
    t = np.linspace(0.0, 1.0, substeps + 1)[:-1]
    return np.vstack([a + t[:, None] * (b - a) for a, b in zip(q[:-1], q[1:], strict=True)]
                     + [q[-1:]])


def path_deviation(T: np.ndarray, poses: np.ndarray, substeps: int = PATH_SUBSTEPS,
                   ) -> tuple[float, float]:
    """How far a tool path ``T`` (the poses (m, 4, 4) along :func:`joint_path` of the
    waypoints) leaves the task's: the straight line between consecutive goal positions and
    each segment's start orientation (m, rad). Of the model's own path (at the waypoints,
    what the solver left): what the bound adds to the model's error at each point; of the
    real arm's: the true error the bound bounds."""
    k = len(poses)
    t = np.linspace(0.0, 1.0, substeps + 1)[:-1]
    line = np.vstack([a + t[:, None] * (b - a) for a, b in
                      zip(poses[:-1, :3, 3], poses[1:, :3, 3], strict=True)]
                     + [poses[-1:, :3, 3]])
    R = np.repeat(poses[:, :3, :3], [substeps] * (k - 1) + [1], axis=0)
    return (float(np.linalg.norm(T[:, :3, 3] - line, axis=1).max()),
            float(geodesic(R, T[:, :3, :3]).max()))


def certify_task(model: DecomposedIK, name: str, robot: Robot, scene: Scene, task: CardTask,
                 validation: list[Record], offset: np.ndarray | None = None,
                 extra: tuple[float, float, dict] | None = None,
                 evidence: tuple[float, float] | None = None) -> Certificate:
    """Check every condition of the module docstring; all failures are reported.

    ``offset`` (6,) rad: the model's joints are the commanded ones plus this (an on-line
    correction of encoder offsets, online.py): the model is solved and bounded at its own
    joints, the arm commanded (limits, collision, the certificate's ``q``) at those less
    the offset. ``extra``: (position m, orientation rad, terms) added to the bound (what
    that correction may be off by); ``evidence``: see :func:`error_bound`."""
    sol = model.solve(task.poses)
    shift = np.zeros(6) if offset is None else np.asarray(offset, float)
    at = sol.q  # the model's own joints: its error terms and singularities are there
    q = at - shift
    reasons = []
    bad = np.flatnonzero(~sol.ok)
    if bad.size:
        reasons.append(f"{bad.size} of {len(q)} waypoints unreachable for the model "
                       f"(first: waypoint {bad[0]})")
    if not robot.within_limits(q).all():
        reasons.append("a waypoint is outside the joint limits")
    sin5 = float(np.abs(np.sin(at[:, 4])).min())
    _, J = model.nominal_f.value_and_jacobian(at[:, :3], np.arange(3))
    sv = float(np.linalg.svd(J, compute_uv=False)[:, -1].min())
    if sin5 < MIN_SIN_Q5:
        reasons.append(f"near the wrist singularity (|sin q5| = {sin5:.3f} < {MIN_SIN_Q5})")
    if sv < MIN_WRIST_SV:
        reasons.append(f"near a shoulder/elbow singularity (sigma_min = {sv:.3f} m/rad)")
    step = float(np.abs(np.diff(q, axis=0)).max()) if len(q) > 1 else 0.0
    if step > MAX_JOINT_STEP or len(np.unique(sol.branch, axis=0)) > 1:
        reasons.append(f"the joint path is not continuous (largest step {step:.3f} rad, "
                       f"{len(np.unique(sol.branch, axis=0))} branches)")
    dense = joint_path(at)  # the arm moves joint-linearly between the waypoints
    bound = error_bound(model, validation, dense, evidence)
    path_p, path_o = path_deviation(forward_pose(model, dense), task.poses)
    bound = ErrorBound(bound.position + path_p, bound.orientation + path_o,
                       {**bound.terms, "path_pos_m": path_p, "path_ori_rad": path_o})
    if robot.encoder_resolution is not None:  # the servos hold the encoders' counts
        slack = Envelope.from_prior(robot, scene.prior).position_m
        held_p, q_o = quantisation_error(robot, dense - shift, slack)
        q_p = float(held_p.max(initial=0.0))
        bound = ErrorBound(bound.position + q_p, bound.orientation + q_o,
                           {**bound.terms, "quantisation_pos_m": q_p,
                            "quantisation_ori_rad": q_o})
    if extra is not None:
        bound = ErrorBound(bound.position + extra[0], bound.orientation + extra[1],
                           {**bound.terms, **extra[2]})
    if model.reading_loo_m is None and model.f_learned.kind != "nominal":
        reasons.append(f"the model's readings were not checked against each other (a "
                       f"{model.f_learned.kind} fit has no redundancy to check them by): one "
                       "bad reading could be in it unseen; relearn with the trig basis")
    elif not orientations_checked(model) and model.f_learned.kind != "nominal":
        reasons.append("the orientations of the model's readings were not checked against "
                       "each other (a model made before they were): one bad orientation "
                       "reading could be in it unseen; relearn")
    if bound.terms.get("validation_passed") is False:
        reasons.append(bound.terms["validation_reason"])
    if not bound.position <= task.lateral_tol:
        reasons.append(f"position bound {bound.position * 1e3:.3g} mm exceeds the lateral "
                       f"tolerance {task.lateral_tol * 1e3:.3g} mm")
    if not bound.orientation <= task.angular_tol:
        reasons.append(f"orientation bound {bound.orientation:.3g} rad exceeds the angular "
                       f"tolerance {task.angular_tol:.3g} rad")
    surplus = np.nan
    if np.isfinite(bound.position) and np.isfinite(bound.orientation) and not bad.size:
        cm = task_collision_model(robot, scene, task,
                                  tool_bound=bound.position + bound.orientation * TOOL_EXTENT,
                                  tool_pose=lambda x: forward_pose(model, x + shift))
        checks = [cm.validate_segment(a, b) for a, b in zip(q[:-1], q[1:], strict=True)]
        surplus = float(min(c.min_surplus for c in checks))
        if not all(c.free for c in checks):
            reasons.append(f"the path comes closer than margin + bound to the scene (surplus "
                           f"{surplus * 1e3:.2f} mm)")
    figures = Figures(bound.position * 1e3, bound.orientation, task.lateral_tol * 1e3,
                      task.angular_tol, surplus * 1e3, min_abs_sin_q5=sin5,
                      min_wrist_sigma_m_per_rad=sv, max_joint_step_rad=step,
                      risk=bound.terms.get("risk"), bound_terms=bound.terms)
    return Certificate(task.name, name, "refused" if reasons else "certified", tuple(reasons),
                       figures, q)


def certify_models(models: dict[str, DecomposedIK], robot: Robot, scene: Scene,
                   tasks: list[CardTask], validation: list[Record],
                   run_dir: str = "", digests: dict | None = None,
                   progress: Callable[[int], None] | None = None,
                   membership: Callable[[str, DecomposedIK, CardTask], Certificate | None]
                   | None = None) -> CertificationResult:
    """Certificates of each named model (``learned``, ``nominal``) for every task;
    ``digests`` name the files they were made from (model, journal, scene, robot);
    ``progress(done)`` after each certificate. ``membership(name, model, task)``: a
    certificate from the certified workspace (regions.py), or None; a task it does not
    certify is certified on its own. Each certificate's ``certified_by`` says which."""
    certs: list[Certificate] = []
    for name, m in models.items():
        for t in tasks:
            c = membership(name, m, t) if membership is not None else None
            if c is None:
                c = certify_task(m, name, robot, scene, t, validation)
                c = replace(c, figures=replace(c.figures, certified_by="task"))
            certs.append(c)
            if progress is not None:
                progress(len(certs))
    return CertificationResult.of(run_dir, scene.name, robot.name,
                                  sum(r.role != VIA for r in validation), certs,
                                  digests)


def run_digests(run_dir: str | Path, scene: Scene, robot: Robot) -> dict[str, str]:
    """SHA-256 of what certificates are made from: model.json (which holds the digest of
    model.npz), the journal (the validation readings), the scene file and the robot."""
    run_dir = Path(run_dir)

    def sha(path: Path) -> str:
        return hashlib.sha256(path.read_bytes()).hexdigest()

    return {"model": sha(run_dir / MODEL_JSON), "journal": sha(run_dir / JOURNAL),
            "scene": scene.digest, "robot": robot.digest()}
