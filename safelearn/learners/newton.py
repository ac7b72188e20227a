"""Gauss-Newton from the nominal closed form: the finishing step of the learned IK.

The drift is small, so the nominal closed form's solution is within millimetres of the
learned model's; two or three Gauss-Newton steps on the learned function finish it.
``gauss_newton`` is the batched form (solving.py); learners/single.py runs the same
algorithm for one pose in floats. The constants are shared by both.
"""

from __future__ import annotations

import numpy as np

from ..search import KinematicFunction

#: At most GN_STEPS steps, each scaled down to at most MAX_STEP rad in any joint (a trust
#: region: near a singularity, q5 = 0 or a stretched elbow, the step along the direction
#: that barely changes the output is long and would leave the branch). A start farther
#: than START_SLACK rad outside the searched box is not tried; a nearer one starts from
#: the box's edge. After a step below SMALL_STEP rad the error left is of the order of
#: its square (Newton's quadratic convergence), about 1e-10 rad: the run stops and its
#: outputs are evaluated once more, without the Jacobian; the residual then decides. Where
#: no wrist start solves a pose and |sin t5| is below VALLEY, starts moved along the
#: wrist's valley to VALLEY_SAMPLES splits are tried next.
#: the outputs matched: the wrist point among the theta-function's; in the wrist, the
#: normal and approach columns of the rotation, which fix it (the paper's five elements
#: are among them)
POS_C = np.arange(3)
WRIST_C = np.array([0, 3, 6, 2, 5, 8])
GN_STEPS = 8
MAX_STEP = 0.3
VALLEY = 0.03
VALLEY_SAMPLES = 9
#: the order the valley samples are tried in: the middle one first, then outwards
VALLEY_ORDER = np.array(sorted(range(VALLEY_SAMPLES),
                               key=lambda j: (abs(2 * j - (VALLEY_SAMPLES - 1)), j)))
START_SLACK = 0.5
SMALL_STEP = 1e-5
SMALL_STEP_THETA = 1e-6  # theta's square system converges quadratically to its exact
# solution: one more step there costs little and keeps an exact model exact to 1e-11 mm


def damped(A: np.ndarray) -> np.ndarray:
    """A (n, 3, 3) + a touch of damping, which keeps a normal matrix solvable at an exact
    singularity and changes no other step measurably."""
    return A + (1e-12 * np.einsum("nii->n", A) + 1e-300)[:, None, None] * np.eye(3)


def gauss_newton(fn: KinematicFunction, target: np.ndarray, outputs: np.ndarray, s0: np.ndarray,
                 lower: np.ndarray, upper: np.ndarray, small: float = SMALL_STEP,
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Gauss-Newton on the ``outputs`` (k,) of ``fn`` towards ``target`` (n, k) from s0
    (n, 3), projected on the box [lower, upper] (3,) as levenberg_marquardt is (near
    q5 = 0 the wrist's valley, along which q4 - q6 barely changes the output, then ends
    at the box instead of past it), as the constants above say.

    Returns s (n, 3); every output's value (n, m) at s; the matched outputs' Jacobian at
    the start of the last step (n, k, 3); and the residual norm (n,) at s, inf where the
    run did not converge (its last step was not small). Hand-written
    (not scipy's least_squares) for the reason search.levenberg_marquardt is: one numpy
    call advances every run. learners/single.py is the same algorithm for one pose.
    """
    s = np.array(s0, dtype=float)
    jac = np.empty((len(s), len(outputs), s.shape[1]))
    active = np.arange(len(s))
    for _ in range(GN_STEPS):
        v, J = fn.value_and_jacobian(s[active], outputs)
        jac[active] = J
        Jt = np.swapaxes(J, 1, 2)
        dx = np.linalg.solve(damped(Jt @ J), -(Jt @ (v - target[active])[..., None]))[..., 0]
        dx *= np.minimum(1.0, MAX_STEP / np.maximum(np.abs(dx).max(axis=1), 1e-300))[:, None]
        new = np.clip(s[active] + dx, lower, upper)
        moved = np.abs(new - s[active]).max(axis=1)
        s[active] = new
        active = active[moved > small]
        if active.size == 0:
            break
    value = fn.value(s)
    res = np.linalg.norm(value[:, outputs] - target, axis=1)
    res[active] = np.inf
    return s, value, jac, res
