"""Certificates: may the learned IK be used for a card task near the rack, and why.

Error bound of a model at a task (built from what the arm can really gather, never
from the simulator's true drift):

    bound = 2 * (largest misfit at the validation poses)           evidence
          + e_own(q)   the model's own error estimate at the task's joints (see
                       representation.py): trig, 3 sigma of the measurement noise
                       through the fit's covariance (sigma from the fit residual when
                       over-determined) plus the truncation term: the harmonics above
                       the fit's degree, estimated from the decay of its coefficients,
                       and what the fit makes of them at q (its Lebesgue function; an
                       interpolating fit has no residual to show them); PSOM, its
                       estimated interpolation error, doubled where the sub-grid holds
                       knots that were filled, not visited. Orientation: the errors of
                       Omega0 (F) and G add (Omega = Omega0^T G); position: F's wrist
                       point plus the orientation term times |v| (the tool's lever)
          + e_read(q)  (position) the most one bad reading that passed the check of the
                       readings against each other could move the fit there: the largest
                       hat-matrix influence of a theta-grid reading at the task's joints
                       times what that reading can be off undetected (its leave-one-out
                       residual + 3 sigma of the noise), plus twice the same for
                       Delta-X (an error of v moves the wrist points it was subtracted
                       from and the tool point it is added to; learners/fitting.py);
                       a PSOM's readings have no redundancy to be checked by
                       (``readings_checked`` false: certified for nothing, below)
          + o_read(q)  (orientation) the same for the orientation a bad reading can carry
                       unseen (its leave-one-out angle + 3 sigma of the orientation
                       noise): a theta-grid reading through its influence on Omega0, a
                       nu-grid reading through its influence on G and on Omega0 (it is
                       the reference every theta reading at its wrist was taken against),
                       the worst single reading; it adds to the orientation bound, and
                       times |v| to the position bound (the rotation carries the tool
                       point); a model whose orientations were not checked is certified
                       for nothing

for the tool point (m) and the orientation (rad). The misfit is the distance
between the observed pose (the mean of the repeated readings at a validation
pose) and the model's forward prediction at the commanded joints (an IK answer
is wrong exactly by the forward error at its joints). The factor 2 covers going
from the validation sites to the task sites.

A learned model whose readings were not checked against each other (a Local PSOM:
an interpolation has no redundancy) is certified for nothing. A task is certified
when every waypoint is solved (status ok), inside the joint
limits and away from singularities, consecutive solutions form a continuous
joint path on one branch, bound <= tolerances, and the whole joint path with the
card attached keeps, in the collision model, the task margin plus the bound for
the gripper and card (placed by the model's own forward kinematics, which knows
the real tool) or the prior's drift bound for the arm's links (placed by the
nominal model).
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .campaign import JOURNAL
from .errors import SafelearnError
from .fileio import Fields, JsonResult, as_vector, load_json_object, write_atomic
from .learners import DecomposedIK
from .learners.fitting import undetected_reading_error, undetected_rotation_error
from .records import Record
from .robot import Robot
from .rotation import geodesic, project_so3
from .safety.scene import Scene
from .tasks import CardTask, task_collision_model

MAX_JOINT_STEP = 0.1  # rad between consecutive waypoints (5 mm apart): a continuous path
MIN_SIN_Q5 = 0.05  # away from the wrist singularity
MIN_WRIST_SV = 0.05  # m/rad: smallest singular value of dX*/dtheta (shoulder/elbow)
TOOL_EXTENT = 0.25  # m: the gripper and card lie within this of the tool point


def forward_pose(model: DecomposedIK, q: np.ndarray) -> np.ndarray:
    """The learned model's forward kinematics: X = X*(theta) + Omega v with
    Omega = Omega0(theta)^T G(nu). (n, 6) -> (n, 4, 4)."""
    q = np.asarray(q, dtype=float).reshape(-1, 6)
    F = model.f.value(q[:, :3])
    omega0 = project_so3(F[:, 3:12].reshape(-1, 3, 3))
    G = project_so3(model.g.value(q[:, 3:]).reshape(-1, 3, 3))
    R = np.swapaxes(omega0, 1, 2) @ G
    T = np.tile(np.eye(4), (len(q), 1, 1))
    T[:, :3, :3] = R
    T[:, :3, 3] = F[:, :3] + R @ model.v
    return T


@dataclass(frozen=True)
class ErrorBound:
    """Bound of the IK error at a task: ``position`` (m, tool point), ``orientation``
    (rad), and the terms it was built from."""

    position: float
    orientation: float
    terms: dict = field(default_factory=dict)


def validation_misfit(model: DecomposedIK, validation: list[Record]) -> tuple[float, float]:
    """Largest position (m) and orientation (rad) misfit over the validation poses, each
    the mean of its repeated readings (rotations averaged and projected on SO(3))."""
    if not validation:
        return np.inf, np.inf
    groups: dict[int, list[Record]] = {}
    for r in validation:
        groups.setdefault(r.knot, []).append(r)
    q = np.array([g[0].q for g in groups.values()])
    X = np.array([np.mean([r.position for r in g], axis=0) for g in groups.values()])
    R = project_so3(np.array([np.mean([r.rotation for r in g], axis=0) for g in groups.values()]))
    T = forward_pose(model, q)
    pos = np.linalg.norm(X - T[:, :3, 3], axis=1)
    ori = geodesic(R, T[:, :3, :3])
    return float(pos.max()), float(ori.max())


POS, OMEGA0, ALL9 = np.arange(3), np.arange(3, 12), np.arange(9)


def _content_digest(doc: dict) -> str:
    """SHA-256 of a certification document without its own digest (canonical JSON)."""
    body = {k: v for k, v in doc.items() if k != "digest"}
    return hashlib.sha256(json.dumps(body, sort_keys=True).encode()).hexdigest()


def error_bound(model: DecomposedIK, validation: list[Record], q: np.ndarray,
                evidence: tuple[float, float] | None = None) -> ErrorBound:
    """The bound of the module docstring at joint vectors ``q`` (k, 6) of one task
    (``evidence``: the validation misfit (m, rad) to use instead of the model's own at
    ``validation``: that of the model a correction was added to, online.py).

    The model's own error terms come from its representations (representation.py):
    ``error_estimate`` of F on the wrist point, and of F on Omega0's and G on the nine
    rotation elements (as angles, added), all widened where the task's sub-grids hold
    filled knots, trig fits exact on the knots they were fitted on.
    """
    e_pos, e_ori = validation_misfit(model, validation) if evidence is None else evidence
    terms = {"validation_pos_m": e_pos, "validation_ori_rad": e_ori,
             "validation_moves": len(validation),
             "validation_poses": len({r.knot for r in validation})}
    f, g = model.f_learned, model.g_learned
    near = bool(f.touches(q[:, :3], model.missing_theta).any()
                or g.touches(q[:, 3:], model.missing_nu).any())
    kt, kn = model.knots_theta, model.knots_nu
    own_p = float(np.max(f.error_estimate(q[:, :3], POS, widen=near, knots=kt), initial=0.0))
    # Omega = Omega0(theta)^T G(nu): the angle of a product's error is at most the sum of
    # its factors' (the geodesic distance is bi-invariant), Omega0 being F's nine elements
    own_o = float(np.max(g.error_estimate(q[:, 3:], ALL9, rotation=True, widen=near, knots=kn)
                         + f.error_estimate(q[:, :3], OMEGA0, rotation=True, widen=near,
                                            knots=kt), initial=0.0))
    lever = own_o * float(np.linalg.norm(model.v))  # that rotation error carries the tool
    read_p = read_o = 0.0
    checked = model.reading_loo_m is not None and model.reading_sigma_m is not None
    if checked:
        read_p = float(np.max(undetected_reading_error(
            f, model.knots_theta, model.reading_loo_m, model.reading_sigma_m, q[:, :3]),
            initial=0.0)) + 2 * (model.offset_reading_m or 0.0)  # v enters X* and X
    ori_checked = orientations_checked(model)
    if ori_checked:
        read_o = float(np.max(undetected_rotation_error(
            f, kt, model.reading_loo_rad, g, kn, model.nu_loo_rad, model.reference_nu,
            float(model.reading_sigma_rad), q), initial=0.0))
    read_lever = read_o * float(np.linalg.norm(model.v))
    terms.update({"fit_sigma_pos_m": f.noise_sigma(POS), "fit_sigma_ori": g.noise_sigma(ALL9),
                  f"{f.error_label}_pos_m": own_p, f"{g.error_label}_ori_rad": own_o,
                  "orientation_lever_pos_m": lever,
                  "filled_knots_nearby": near, "readings_checked": checked,
                  "undetected_reading_pos_m": read_p,
                  "orientations_checked": ori_checked, "undetected_reading_ori_rad": read_o,
                  "undetected_reading_lever_pos_m": read_lever})
    return ErrorBound(2 * e_pos + own_p + lever + read_p + read_lever,
                      2 * e_ori + own_o + read_o, terms)


def orientations_checked(model: DecomposedIK) -> bool:
    """Were the orientations of the model's readings checked against each other (its
    one-bad-reading term for orientation known)?"""
    return (model.reading_sigma_rad is not None and model.reading_loo_rad is not None
            and model.nu_loo_rad is not None and model.reference_nu is not None)


def check_digests(made: dict, current: dict, where: str) -> None:
    """Refuse (one line) what was made for other files: every digest in ``current`` (model,
    journal, scene, robot: SHA-256) must be the one in ``made``."""
    for key, value in current.items():
        if made.get(key) != value:
            have = made.get(key)
            raise SafelearnError(
                f"{where} was made for another {key} than the one given (digest "
                f"{(have or 'none')[:12]}, now {value[:12]}): certify again")


@dataclass(frozen=True, eq=False)
class Certificate:
    """``certified`` or ``refused`` for one task and one model, with the reasons and the
    figures; ``q`` (k, 6) rad the joint path that was checked (written as ``q_rad``)."""

    task: str
    model: str
    status: str
    reasons: tuple[str, ...]
    figures: dict
    q: np.ndarray

    @property
    def certified(self) -> bool:
        return self.status == "certified"

    def to_json(self) -> dict:
        return {"task": self.task, "model": self.model, "status": self.status,
                "reasons": list(self.reasons), "figures": self.figures,
                "q_rad": np.asarray(self.q, float).tolist()}

    def text(self) -> str:
        f = self.figures
        by = " by the workspace" if f.get("certified_by") == "workspace" else ""
        head = (f"{self.task:<16} {self.model:<8} {(self.status + by).upper():<10} bound "
                f"{f['bound_pos_mm']:.3g} mm / {f['bound_ori_rad']:.2g} rad (tol "
                f"{f['lateral_tol_mm']:.3g} mm / {f['angular_tol_rad']:.2g} rad)")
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
    learned and of the nominal model for the tasks."""

    run_dir: str
    scene: str
    robot: str
    summary: CertifySummary
    certificates: tuple[Certificate, ...]
    digests: dict = field(default_factory=dict)

    @classmethod
    def of(cls, run_dir: str, scene: str, robot: str, validation_moves: int,
           certificates: list[Certificate], digests: dict | None = None,
           ) -> CertificationResult:
        tasks = len({c.task for c in certificates})
        count = {n: sum(c.certified for c in certificates if c.model == n)
                 for n in ("learned", "nominal")}
        return cls(run_dir, scene, robot,
                   CertifySummary(tasks, validation_moves, count["learned"], count["nominal"]),
                   tuple(certificates), dict(digests or {}))

    def check_digests(self, current: dict, where: str = "the certificate") -> None:
        """Refuse to act on certificates made for other files: every digest in ``current``
        (model, journal, scene, robot: SHA-256) must be the one they were made with."""
        check_digests(self.digests, current, where)

    def of_model(self, name: str) -> list[Certificate]:
        return [c for c in self.certificates if c.model == name]

    def text(self) -> str:
        s = self.summary
        return "\n".join([c.text() for c in self.certificates] + [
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
        certs = []
        for i, cf in enumerate(f.mappings("certificates", "certificates", required=True)):
            c = cf.data
            status = cf.string("status")
            if status not in ("certified", "refused"):
                raise cf.error("status", "must be 'certified' or 'refused'")
            reasons = c.get("reasons")
            if not isinstance(reasons, list) or not all(isinstance(r, str) for r in reasons):
                raise cf.error("reasons", "must be a list of strings")
            ff = cf.sub("figures")
            for k in FIGURES:  # NaN / inf are legitimate (not computed / no evidence)
                v = ff.data.get(k)
                if not (isinstance(v, float) and not np.isfinite(v)):
                    ff.number(k)
            q = c.get("q_rad")  # absent in certificates written before they carried joints
            if q is not None and (not isinstance(q, list) or not q):
                raise cf.error("q_rad", "must be a list of joint vectors")
            Q = np.zeros((0, 6)) if q is None else np.array([
                as_vector(x, 6, path, f"certificates[{i}].q_rad[{j}]", low=-20, high=20)
                for j, x in enumerate(q)])
            cert = Certificate(cf.string("task"), cf.string("model"), status,
                               tuple(reasons), dict(ff.data), Q)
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
        # the counts are derived from the certificates, not trusted from the file
        return cls.of(run_dir, f.string("scene"), f.string("robot"), int(moves), certs,
                      digests)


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
    bound = error_bound(model, validation, at, evidence)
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
    figures = {"bound_pos_mm": bound.position * 1e3, "bound_ori_rad": bound.orientation,
               "lateral_tol_mm": task.lateral_tol * 1e3, "angular_tol_rad": task.angular_tol,
               "min_surplus_mm": surplus * 1e3, "min_abs_sin_q5": sin5,
               "min_wrist_sigma_m_per_rad": sv, "max_joint_step_rad": step,
               "bound_terms": bound.terms}
    return Certificate(task.name, name, "refused" if reasons else "certified", tuple(reasons),
                       figures, q)


def certify_models(models: dict[str, DecomposedIK], robot: Robot, scene: Scene,
                   tasks: list[CardTask], validation: list[Record],
                   run_dir: str = "", digests: dict | None = None,
                   progress=None, membership=None) -> CertificationResult:  # noqa: ANN001
    """Certificates of each named model (``learned``, ``nominal``) for every task;
    ``digests`` name the files they were made from (model, journal, scene, robot);
    ``progress(done)`` after each certificate. ``membership(name, model, task)``: a
    certificate from the certified workspace (workspace.py), or None; a task it does not
    certify is certified on its own. Each certificate's ``certified_by`` says which."""
    certs = []
    for name, m in models.items():
        for t in tasks:
            c = membership(name, m, t) if membership is not None else None
            if c is None:
                c = certify_task(m, name, robot, scene, t, validation)
                c.figures["certified_by"] = "task"
            certs.append(c)
            if progress is not None:
                progress(len(certs))
    return CertificationResult.of(run_dir, scene.name, robot.name, len(validation), certs,
                                  digests)


def run_digests(run_dir: str | Path, scene: Scene, robot: Robot) -> dict[str, str]:
    """SHA-256 of what certificates are made from: model.json (which holds the digest of
    model.npz), the journal (the validation readings), the scene file and the robot."""
    run_dir = Path(run_dir)

    def sha(path: Path) -> str:
        return hashlib.sha256(path.read_bytes()).hexdigest()

    return {"model": sha(run_dir / "model.json"), "journal": sha(run_dir / JOURNAL),
            "scene": scene.digest, "robot": robot.digest()}
