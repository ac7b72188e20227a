"""Certificates: may the learned IK be used for a card task near the rack, and why.

Error bound of a model at a task (built from what the arm can really gather, never
from the simulator's true drift):

    bound = 2 * (largest misfit at the validation poses)           evidence
          + 3 * sigma_fit(q) (trig: measurement noise through the fit's covariance,
                              sigma from the fit residual when over-determined)
          + e_interp (PSOM: its estimated interpolation error, doubled where the
                      task's sub-grid holds knots that were filled, not visited)

for the tool point (m) and the orientation (rad). The misfit is the distance
between the observed pose (the mean of the repeated readings at a validation
pose) and the model's forward prediction at the commanded joints (an IK answer
is wrong exactly by the forward error at its joints). The factor 2 covers going
from the validation sites to the task sites.

A task is certified when every waypoint is solved (status ok), inside the joint
limits and away from singularities, consecutive solutions form a continuous
joint path on one branch, bound <= tolerances, and the whole joint path with the
card attached keeps, in the collision model, the task margin plus the bound for
the gripper and card (placed by the model's own forward kinematics, which knows
the real tool) or the prior's drift bound for the arm's links (placed by the
nominal model).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .basis import TrigModel
from .learners.decomposed import DecomposedIK, psom_error_scale
from .learners.records import Record
from .psom import LocalPSOM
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


def _fit_sigma(fn: TrigModel, comps: slice) -> float:
    extra = fn.n_knots - fn.coef.shape[0]
    if extra <= 0:
        return 0.0
    return float(np.sqrt(np.mean(fn.rms_fit[comps] ** 2) * fn.n_knots / extra))


def error_bound(model: DecomposedIK, validation: list[Record], q: np.ndarray) -> ErrorBound:
    """The bound of the module docstring at joint vectors ``q`` (k, 6) of one task."""
    e_pos, e_ori = validation_misfit(model, validation)
    terms = {"validation_pos_m": e_pos, "validation_ori_rad": e_ori,
             "validation_moves": len(validation),
             "validation_poses": len({r.knot for r in validation})}
    pos, ori = 2 * e_pos, 2 * e_ori
    f, g = model.f_learned, model.g_learned
    if isinstance(f, TrigModel):
        sp = _fit_sigma(f, slice(0, 3))
        so = _fit_sigma(g, slice(0, 9))
        fit_p = 3 * float(np.max(np.linalg.norm(f.prediction_std(q[:, :3], np.full(12, sp))[:, :3],
                                                axis=1))) if sp else 0.0
        fit_o = 3 * float(np.max(np.linalg.norm(g.prediction_std(q[:, 3:], np.full(9, so)),
                                                axis=1)) / np.sqrt(2)) if so else 0.0
        terms.update(fit_sigma_pos_m=sp, fit_sigma_ori=so, fit_pos_m=fit_p, fit_ori_rad=fit_o)
        pos, ori = pos + fit_p, ori + fit_o
    if isinstance(f, LocalPSOM):
        near_filled = _touches(model.missing_theta, f, q[:, :3]) or _touches(
            model.missing_nu, g, q[:, 3:])
        ip = psom_error_scale(f, np.arange(3)) * (2 if near_filled else 1)
        io = psom_error_scale(g, np.arange(9)) * (2 if near_filled else 1)
        terms.update(interp_pos_m=ip, interp_ori_rad=io, filled_knots_nearby=near_filled)
        pos, ori = pos + ip, ori + io
    return ErrorBound(pos, ori, terms)


def _touches(missing: np.ndarray, psom: LocalPSOM, s: np.ndarray) -> bool:
    """Whether a sub-grid used at ``s`` holds one of the ``missing`` (filled) knots."""
    if len(missing) == 0:
        return False
    idx = np.array(np.unravel_index(missing, psom.shape)).T
    starts = np.array(psom._window_starts(s)).T  # (n, d)
    k = np.array([min(psom.k, n) for n in psom.shape])
    inside = (idx[None] >= starts[:, None]) & (idx[None] < starts[:, None] + k)
    return bool(np.any(np.all(inside, axis=2)))


@dataclass(frozen=True, eq=False)
class Certificate:
    """``certified`` or ``refused`` for one task and one model, with the reasons and the
    figures; ``q`` (k, 6) the joint path that was checked."""

    task: str
    model: str
    status: str
    reasons: tuple[str, ...]
    figures: dict
    q: np.ndarray

    def to_json(self) -> dict:
        return {"task": self.task, "model": self.model, "status": self.status,
                "reasons": list(self.reasons), "figures": self.figures}

    def text(self) -> str:
        f = self.figures
        head = (f"{self.task:<16} {self.model:<8} {self.status.upper():<10} bound "
                f"{f['bound_pos_mm']:.3g} mm / {f['bound_ori_rad']:.2g} rad (tol "
                f"{f['lateral_tol_mm']:.3g} mm / {f['angular_tol_rad']:.2g} rad)")
        return head + "".join(f"\n    - {r}" for r in self.reasons)


def certify_task(model: DecomposedIK, name: str, robot: Robot, scene: Scene, task: CardTask,
                 validation: list[Record]) -> Certificate:
    """Check every condition of the module docstring; all failures are reported."""
    sol = model.solve(task.poses)
    q = sol.q
    reasons = []
    bad = np.flatnonzero(~sol.ok)
    if bad.size:
        reasons.append(f"{bad.size} of {len(q)} waypoints unreachable for the model "
                       f"(first: waypoint {bad[0]})")
    if not robot.within_limits(q).all():
        reasons.append("a waypoint is outside the joint limits")
    sin5 = float(np.abs(np.sin(q[:, 4])).min())
    _, J = model.nominal_f.value_and_jacobian(q[:, :3], np.arange(3))
    sv = float(np.linalg.svd(J, compute_uv=False)[:, -1].min())
    if sin5 < MIN_SIN_Q5:
        reasons.append(f"near the wrist singularity (|sin q5| = {sin5:.3f} < {MIN_SIN_Q5})")
    if sv < MIN_WRIST_SV:
        reasons.append(f"near a shoulder/elbow singularity (sigma_min = {sv:.3f} m/rad)")
    step = float(np.abs(np.diff(q, axis=0)).max()) if len(q) > 1 else 0.0
    if step > MAX_JOINT_STEP or len(np.unique(sol.branch, axis=0)) > 1:
        reasons.append(f"the joint path is not continuous (largest step {step:.3f} rad, "
                       f"{len(np.unique(sol.branch, axis=0))} branches)")
    bound = error_bound(model, validation, q)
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
                                  tool_pose=lambda x: forward_pose(model, x))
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
