"""One pose at a time: the closed-form start and Gauss-Newton of solving.py, in floats.

An executor, an on-line learner or an interactive tool asks for one pose at a time. For
one pose every numpy call costs more than its arithmetic, so this module runs the same
algorithm as ``DecomposedIK._from_closed_form`` (the same starts, their order, the same
steps, damping, trust region and stopping rule, the same tests of the result) with the
3 x 3 algebra, the closed form (analytic.ClosedForm.position_one / wrist_one) and the
tests in plain Python floats; numpy evaluates only the learned functions. The tests
check that both give the same solutions (tests/test_single_pose.py).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from ..analytic import ClosedForm
from ..basis import TrigModel
from ..ik import OK, UNREACHABLE, IKSolution
from ..representation import Representation
from ..robot import Robot
from ..search import KinematicFunction
from .functions import Residual
from .newton import (
    GN_STEPS,
    MAX_STEP,
    POS_C,
    SMALL_STEP,
    SMALL_STEP_THETA,
    START_SLACK,
    VALLEY,
    VALLEY_ORDER,
    VALLEY_SAMPLES,
    WRIST_C,
)


class DecomposedIK(Protocol):
    """What one-pose solving reads of a solving.DecomposedIK (which imports this module):
    its robot, Omega's wrist vector, the boxes, the learned functions, the tolerances, the
    orientation elements and the closed form with the workspace's middle."""

    @property
    def robot(self) -> Robot: ...

    @property
    def v(self) -> np.ndarray: ...

    @property
    def tolerances(self) -> tuple[float, float]: ...

    @property
    def f(self) -> Residual | Representation: ...

    @property
    def g(self) -> Residual | Representation: ...

    @property
    def theta_box(self) -> tuple[np.ndarray, np.ndarray]: ...

    @property
    def nu_box(self) -> tuple[np.ndarray, np.ndarray]: ...

    @property
    def orientation_components(self) -> np.ndarray: ...

    @property
    def _closed(self) -> tuple[ClosedForm, np.ndarray] | None: ...

    @property
    def _middle(self) -> tuple[np.ndarray, np.ndarray]: ...

try:  # the compiled one-pose IK (setup.py builds it; optional)
    from ._single import solve as _c_solve
    from ._single import solve_many as _c_solve_many
except ImportError:  # pragma: no cover - without a C compiler at install
    _c_solve = _c_solve_many = None

TWO_PI = 2 * math.pi
_STATUS = np.array([UNREACHABLE]).dtype  # room for either status, as the batch's arrays
Vec = list[float]
#: per joint: box low, high, its centre, low and high with START_SLACK, the workspace's
#: middle and half-width
Axes = tuple[tuple[float, float, float, float, float, float, float], ...]


def _solve3(A: list[Vec], b: Vec) -> Vec:
    """x with A x = b (3 x 3) by Cramer's rule; A is damped, so never exactly singular."""
    (a, b_, c), (d, e, f), (g, h, i) = A
    co0, co1, co2 = e * i - f * h, f * g - d * i, d * h - e * g
    det = a * co0 + b_ * co1 + c * co2
    x0, x1, x2 = b
    return [(x0 * co0 + x1 * (c * h - b_ * i) + x2 * (b_ * f - c * e)) / det,
            (x0 * co1 + x1 * (a * i - c * g) + x2 * (c * d - a * f)) / det,
            (x0 * co2 + x1 * (b_ * g - a * h) + x2 * (a * e - b_ * d)) / det]


#: rows of a point jet (TrigModel.point_jet): the value, and the derivatives along s_0,
#: s_1 and s_2 (the others are mixed derivatives, unused)
D0, D1, D2 = 4, 2, 1


def _jet_of(fn: KinematicFunction) -> Callable[[np.ndarray, np.ndarray | None], np.ndarray]:
    """x (3,), outputs -> rows (8, k) as TrigModel.point_jet lays them out: the trig
    basis's own one-point evaluation where it has one, value_and_jacobian otherwise."""
    jet = getattr(fn, "point_jet", None)
    if jet is not None and getattr(fn, "_uniform_3d", False):
        return jet

    def generic(x: np.ndarray, outputs: np.ndarray | None) -> np.ndarray:
        v, J = fn.value_and_jacobian(x[None], outputs)
        rows = np.zeros((8, v.shape[1]))
        rows[0], rows[[D0, D1, D2]] = v[0], J[0].T
        return rows

    return generic


def _matmul(A: list[Vec], B: list[Vec]) -> list[Vec]:
    return [[A[r][0] * B[0][c] + A[r][1] * B[1][c] + A[r][2] * B[2][c] for c in range(3)]
            for r in range(3)]


def _polar(M: list[Vec]) -> list[Vec]:
    """The rotation nearest M (3 x 3, close to one): Newton's iteration for the polar
    factor, (M + M^-T) / 2, which converges quadratically (two rounds take a 1e-4
    departure below rounding): rotation.nearest_rotation in floats."""
    for _ in range(2):
        (a, b, c), (d, e, f), (g, h, i) = M
        co = [[e * i - f * h, f * g - d * i, d * h - e * g],
              [c * h - b * i, a * i - c * g, b * g - a * h],
              [b * f - c * e, c * d - a * f, a * e - b * d]]  # cofactors: M^-T = co / det
        det = a * co[0][0] + b * co[0][1] + c * co[0][2]
        M = [[(M[r][k] + co[r][k] / det) / 2 for k in range(3)] for r in range(3)]
    return M


def _inside(s: Vec, axes: Axes) -> bool:
    return all(ax[0] - 1e-12 <= x <= ax[1] + 1e-12 for x, ax in zip(s, axes, strict=True))


def _sign(x: float) -> int:
    return (x > 0) - (x < 0)


@dataclass(frozen=True)
class SinglePose:
    """What one-pose solving needs of a :class:`DecomposedIK`, as floats (built once)."""

    ik: DecomposedIK  # the one it solves for (solving.py imports this module)
    closed: ClosedForm
    r03_0t: list[Vec]
    v: Vec
    theta_axes: Axes
    nu_axes: Axes
    comps: list[int]
    valley: tuple[int, float]
    compiled: tuple[np.ndarray, ...] | None = None  # the arguments of _single.solve

    @property
    def uses_c(self) -> bool:
        """Whether solve() runs the compiled path (_single.c)."""
        return self.compiled is not None

    @classmethod
    def of(cls, ik: DecomposedIK) -> SinglePose | None:
        """The one-pose solver of a DecomposedIK ``ik``; None when the robot has no closed
        form (the search then solves every pose)."""
        if ik._closed is None:
            return None
        closed, r03_0t = ik._closed
        mid, half = ik._middle

        def axes(box: tuple[np.ndarray, np.ndarray], joints: slice) -> Axes:
            lo, hi = box
            return tuple((a, b, (a + b) / 2, a - START_SLACK, b + START_SLACK, m, h)
                         for a, b, m, h in zip(lo.tolist(), hi.tolist(), mid[joints].tolist(),
                                               half[joints].tolist(), strict=True))

        one = cls(ik=ik, closed=closed, r03_0t=r03_0t.tolist(), v=ik.v.tolist(),
                  theta_axes=axes(ik.theta_box, slice(0, 3)),
                  nu_axes=axes(ik.nu_box, slice(3, 6)),
                  comps=ik.orientation_components.tolist(),
                  valley=(closed.sigma[2] * closed.sigma[3], float(ik.robot.theta_offset[4])))
        return dataclasses.replace(one, compiled=one._pack())

    def _pack(self) -> tuple[np.ndarray, ...] | None:
        """The constants and coefficients of _single.solve (layout in _single.c), or None
        when it does not apply: not built, or a model that is not a plain trig basis of
        one degree in its three inputs (the PSOM, residual models, the nominal model)."""
        if _c_solve is None:
            return None
        f, g = self.ik.f, self.ik.g
        plain = [getattr(fn, "kind", None) == "trig" and getattr(fn, "_uniform_3d", False)
                 for fn in (f, g)]
        if not all(plain):
            return None
        assert isinstance(f, TrigModel) and isinstance(g, TrigModel)  # the kind "trig"
        if (f.degree != g.degree or f.degree[0] > 5 or len(self.comps) > 9
                or VALLEY_SAMPLES > 9):  # the C file's fixed sizes
            return None
        c = self.closed
        consts = [f.degree[0], c.sigma[0], c.sigma[2], c.sigma[3], *c._constants,
                  *sum(self.r03_0t, []), *self.v, *sum(map(list, self.theta_axes), []),
                  *sum(map(list, self.nu_axes), []), *f.center.tolist(), *g.center.tolist(),
                  *self.ik.tolerances, len(self.comps),
                  *(self.comps + [0] * (9 - len(self.comps))), GN_STEPS, MAX_STEP, SMALL_STEP,
                  SMALL_STEP_THETA, VALLEY, VALLEY_SAMPLES, self.valley[0]]
        coef = [np.ascontiguousarray(a, dtype=float) for a in
                (f.coef[:, POS_C], f.coef, g.coef[:, WRIST_C], g.coef)]
        return (np.array(consts, dtype=float), *coef)


    def _valley(self, starts: list[tuple[float, float, float]]) -> list[Vec]:
        """Near the singularity, the wrist starts moved along the valley to VALLEY_SAMPLES
        splits (DecomposedIK._along_valley for one pose)."""
        sig, o5 = self.valley
        (lo4, hi4), (lo6, hi6) = self.nu_axes[0][:2], self.nu_axes[2][:2]
        near = [self._wrapped(st, self.nu_axes) for st in starts
                if abs(math.sin(st[1] + o5)) < VALLEY]
        centre6 = (lo6 + hi6) / 2
        out = []
        for j in VALLEY_ORDER.tolist():  # the middle sample first, then each branch
            a = lo4 + (hi4 - lo4) * j / (VALLEY_SAMPLES - 1)
            for t4, t5, t6 in near:
                b = sig * a - (sig * t4 - t6)
                b += TWO_PI * round((centre6 - b) / TWO_PI)
                if lo6 <= b <= hi6:
                    out.append([a, t5, b])
        return out

    @staticmethod
    def _wrapped(st: tuple[float, float, float], axes: Axes) -> Vec:
        return [x + TWO_PI * round((ax[2] - x) / TWO_PI) for x, ax in zip(st, axes, strict=True)]

    @staticmethod
    def _ranked(starts: Sequence[Sequence[float]], axes: Axes,
                by_score: bool = True) -> list[Vec]:
        """solving.DecomposedIK._ranked for one pose: the starts within START_SLACK of the
        box, wrapped and clipped into it, nearest the workspace's middle first (or in
        the order given)."""
        scored = []
        for b, st in enumerate(starts):
            q, score = [], 0.0
            for x, (lo, hi, centre, low, high, mid, half) in zip(st, axes, strict=True):
                x += TWO_PI * round((centre - x) / TWO_PI)
                if not low <= x <= high:
                    break
                score += ((x - mid) / half) ** 2
                q.append(lo if x < lo else hi if x > hi else x)
            else:
                scored.append((score if by_score else 0.0, b, q))
        scored.sort()
        return [q for _, _, q in scored]

    def _gauss_newton(self, fn: KinematicFunction, target: np.ndarray, outputs: np.ndarray | None,
                      s: Vec, axes: Axes, small: float = SMALL_STEP,
                      ) -> tuple[Vec, Vec, list[Vec], float]:
        """solving.gauss_newton for one run, ``outputs`` None meaning all: s (3), every
        output's value at s, the last step's Jacobian (transposed, 3 x k) and the
        residual norm at s (inf when the run did not converge)."""
        jet = _jet_of(fn)
        W = None
        moved = math.inf
        for _ in range(GN_STEPS):
            W = jet(np.array(s), outputs)
            # the normal equations from the Gram matrix of the rows: value 0 and the
            # derivatives along s_0, s_1, s_2 at rows D0, D1, D2
            G = (W @ W.T).tolist()
            g = (W @ (W[0] - target)).tolist()
            a00, a01, a02 = G[D0][D0], G[D0][D1], G[D0][D2]
            a11, a12, a22 = G[D1][D1], G[D1][D2], G[D2][D2]
            damp = 1e-12 * (a00 + a11 + a22) + 1e-300
            dx = _solve3([[a00 + damp, a01, a02], [a01, a11 + damp, a12],
                          [a02, a12, a22 + damp]], [-g[D0], -g[D1], -g[D2]])
            size = max(abs(dx[0]), abs(dx[1]), abs(dx[2]))
            scale = MAX_STEP / size if size > MAX_STEP else 1.0
            new = [min(max(x + d * scale, ax[0]), ax[1]) for x, d, ax in zip(s, dx, axes,
                                                                            strict=True)]
            moved = max(abs(new[0] - s[0]), abs(new[1] - s[1]), abs(new[2] - s[2]))
            s = new
            if moved <= small:
                break
        value = jet(np.array(s), None)[0]
        res = float(np.linalg.norm((value if outputs is None else value[outputs]) - target))
        cols = [] if W is None else W[[D0, D1, D2]].tolist()
        return s, value.tolist(), cols, res if moved <= small else math.inf

    def solve(self, T: np.ndarray) -> IKSolution | None:
        """The IK of one pose T (4, 4) m, or None when no branch solves it within tolerance
        (the caller then searches). The compiled path where it applies (uses_c)."""
        if self.compiled is not None:
            out = _c_solve(*self.compiled, np.ascontiguousarray(T, dtype=float))
            if out is None:
                return None
            q, res_mm, res_ori, b0, b1 = out
            return IKSolution(q=np.array([q]), status=np.array([OK], dtype=_STATUS),
                              residual_mm=np.array([res_mm]), residual_ori=np.array([res_ori]),
                              branch=np.array([[b0, b1]]))
        return self.solve_python(T)

    def solve_many(self, T: np.ndarray) -> IKSolution:
        """:meth:`solve` for every pose of T (n, 4, 4) in one compiled call (uses_c only);
        the poses no branch solves come back ``unreachable`` (the caller searches)."""
        out = np.empty((len(T), 11))
        assert self.compiled is not None  # uses_c only
        _c_solve_many(*self.compiled, np.ascontiguousarray(T, dtype=float).reshape(-1, 16), out)
        ok = out[:, 10] > 0
        q = np.where(ok[:, None], out[:, :6], np.nan)
        return IKSolution(q=q, status=np.where(ok, OK, UNREACHABLE),
                          residual_mm=np.where(ok, out[:, 6], np.inf),
                          residual_ori=np.where(ok, out[:, 7], np.inf),
                          branch=np.where(ok[:, None], out[:, 8:10], 0).astype(int))

    def solve_python(self, T: np.ndarray) -> IKSolution | None:
        """:meth:`solve` in Python (every model; the reference for _single.c)."""
        ik = self.ik
        tol_mm, tol_ori = ik.tolerances
        t = T.tolist()
        R = [row[:3] for row in t[:3]]
        xs = [t[i][3] - (R[i][0] * self.v[0] + R[i][1] * self.v[1] + R[i][2] * self.v[2])
              for i in range(3)]                                                   # (1)
        xs_a = np.array(xs)
        for th0 in self._ranked(self.closed.position_one(*xs), self.theta_axes):
            th, f_val, J, res_m = self._gauss_newton(ik.f, xs_a, POS_C, th0, self.theta_axes,
                                                     SMALL_STEP_THETA)
            if res_m * 1e3 > tol_mm or not _inside(th, self.theta_axes):
                continue
            omega0 = _polar([f_val[3:6], f_val[6:9], f_val[9:12]])             # Omega0
            target0 = _matmul(omega0, R)                                         # (4)
            flat = target0[0] + target0[1] + target0[2]
            flat_a = np.array(flat)
            wrists = self.closed.wrist_one(_matmul(self.r03_0t, target0))
            for nu0 in (self._ranked(wrists, self.nu_axes)
                        + self._ranked(self._valley(wrists), self.nu_axes, False)):
                nu, g_val, _, res9 = self._gauss_newton(ik.g, flat_a[WRIST_C], WRIST_C, nu0,
                                                        self.nu_axes)
                res_ori = math.sqrt(sum((g_val[c] - flat[c]) ** 2 for c in self.comps))
                if res_ori > tol_ori or res9 == math.inf or not _inside(nu, self.nu_axes):
                    continue
                (a, b, c), (d, e, f), (g, h, i) = J  # det of the transpose
                det = a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g)
                branch = np.array([[_sign(det), _sign(math.sin(nu[1]))]])
                return IKSolution(q=np.array([th + nu]), status=np.array([OK], dtype=_STATUS),
                                  residual_mm=np.array([res_m * 1e3]),
                                  residual_ori=np.array([res_ori]), branch=branch)
        return None
