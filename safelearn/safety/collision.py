"""Collision model of the arm, its tool and card, and the scene (coal through pinocchio's
GeometryModel, safety/coal_pairs.py).

Clearances are *surpluses*: distance minus the clearance a pair requires, where
the requirement is the scene margin (or the larger margin of a risk zone) plus
the drift bound of the robot body (see :func:`drift_bound`). A configuration is
free when every surplus is >= 0. Distances beyond ``CAP`` are not computed
exactly (bounding spheres prove them larger).

Drift bound (the rule that turns the deformation prior into metres): a point of
a body on link f, at lever L_j from the axis of joint j (bounded by the link
lengths sqrt(a_i^2 + d_i^2) from joint j to link f-1, plus the exact distance of
the body's centre from the origin of frame f-1, plus its bounding radius), moves
by at most

    b = k * sqrt( sum_j (enc^2 + twist^2) L_j^2 + 2 f len^2 [+ tool^2] ) + trans * sum_j L_j

from where the nominal model puts it: encoder offsets and twist errors (k sigma,
added in quadrature over the joints), length errors of a and d on each link,
the tool point error for tool bodies, and the cyclic transmission error added
linearly (it is a bounded amplitude, not a random sigma). For self-collision the
bound of the outer body counts only the joints between the two links.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from ..errors import SafelearnError
from ..robot import N_JOINTS, Robot
from .coal_pairs import CoalPairs
from .meshes import winding
from .scene import DriftPrior, Scene, Shape, shape_bounds

CAP = 0.25  # m: surpluses above this are reported as CAP (not computed exactly)
CRAWL = 1e-6  # of a segment's parameter: a check certifying less crawls along the margin
GAP_POINTS = 32  # checks placed at most in one gap of a segment's certification per round
MEMO = 50_000  # segments a model remembers certifying (then it forgets them all)
#: the work of every collision model of this process (as each model's ``counts``)
TOTALS = {"configurations": 0, "distances": 0, "segments": 0, "remembered": 0}
SPLIT = 2048  # configurations: a larger batch is split over the model's pool, when it has one
LOWER_CHUNK = 256  # configurations: the lower bounds of a batch are computed this many at a time


class Pool(Protocol):
    """Where a large batch of surpluses is computed (a study's, bench/study.py)."""

    def map(self, fn: Callable[[CollisionModel, Any], np.ndarray], shared: CollisionModel,
            items: list[Any]) -> list[np.ndarray]:
        """``[fn(shared, item) for item in items]``."""
        ...


def _model_rebuilt(cls: type[CollisionModel], args: tuple[Any, ...],
                   fingerprint: str) -> CollisionModel:
    model = cls(*args)
    if model.fingerprint() != fingerprint:
        raise SafelearnError("the collision model rebuilt on a worker differs from the "
                             "study's (another safelearn installed there?)")
    return model


def _surplus_piece(model: CollisionModel, piece: tuple[np.ndarray, float, np.ndarray | None,
                                                       np.ndarray | None]) -> np.ndarray:
    """One piece of a split batch (a task of the model's ``pool``: an object whose
    ``map(fn, shared, items)`` returns ``[fn(shared, item) for item in items]``, computed
    on a study's workers, bench/study.py): the model's surplus of ``q``."""
    q, extra, keep, ceiling = piece
    return model._evaluate(q, extra, keep, ceiling=ceiling)[0]


def bounding_radius(kind: str, size: tuple[float, ...]) -> float:
    """Radius of a sphere about the shape's origin that contains it (a primitive)."""
    if kind == "box":
        return float(np.linalg.norm(size) / 2)
    if kind == "sphere":
        return float(size[0])
    if kind == "cylinder":
        return float(np.hypot(size[0], size[1] / 2))
    return float(size[0] + size[1] / 2)  # capsule


def obstacle_bounds(o: Shape, pose: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """An axis-aligned box (lower, upper) (3,) m around any obstacle at ``pose`` (default
    its own): exact for a box or a mesh (shape_bounds), the bounding sphere's for the
    other primitives."""
    P = o.pose if pose is None else pose
    if o.kind in ("box", "mesh"):
        return shape_bounds(o, P)
    r = bounding_radius(o.kind, o.size)
    return P[:3, 3] - r, P[:3, 3] + r


@dataclass(frozen=True, eq=False)
class Body:
    """A robot collision body: ``frame`` 0..6 (tool bodies are on frame 6), ``pose`` in
    that frame, bounding ``radius`` (m), ``bound`` drift bound against the scene (m)."""

    name: str
    frame: int
    kind: str
    size: tuple[float, ...]
    pose: np.ndarray
    radius: float
    bound: float
    tool: bool


def body_reach(robot: Robot, frame: int, center: np.ndarray) -> float:
    """Distance of a point fixed in DH frame ``frame`` (at ``center`` (3,) there) from the
    origin of frame ``frame`` - 1: |Tz(d) Tx(a) Rx(alpha) c|, whatever the joint angle."""
    if frame == 0:
        return float(np.linalg.norm(center))
    A = robot.link_transforms(np.zeros((1, N_JOINTS)))[0, frame - 1]
    return float(np.linalg.norm(A[:3, :3] @ center + A[:3, 3]))


def levers(robot: Robot, frame: int, center: np.ndarray, radius: float,
           start: int = 0) -> np.ndarray:
    """Upper bounds of the distance from the axes of joints start+1..frame (1-based) to
    the points of a body on ``frame`` (bounding sphere ``center`` (3,), ``radius``).

    -> (frame - start,). The axis of joint j passes through the origin of frame j-1.
    """
    link = np.hypot(robot.a, robot.d)  # |o_i - o_{i-1}| for link i = index + 1
    reach = body_reach(robot, frame, center) + radius
    return np.array([link[j:frame - 1].sum() + reach for j in range(start, frame)])


def drift_bound(robot: Robot, prior: DriftPrior, frame: int, center: np.ndarray, radius: float,
                tool: bool, start: int = 0) -> float:
    """The rule of the module docstring, for joints start+1..frame. Metres."""
    if frame <= start:
        return 0.0
    L = levers(robot, frame, center, radius, start)
    var = (prior.encoder**2 + prior.twist**2) * np.sum(L**2)
    var += 2 * (frame - start) * prior.length**2 + (prior.tool**2 if tool else 0.0)
    return float(prior.sigmas * np.sqrt(var) + prior.transmission * L.sum())


class CollisionModel:
    """Robot (+ tool and card) against the scene, and against itself.

    All queries are batched: ``q`` (n, 6) rad in the robot's joint space.
    """

    def __init__(self, robot: Robot, scene: Scene, tool_bound: float | None = None,
                 exclude: frozenset[tuple[str, str]] = frozenset(),
                 tool_frame: Callable[[np.ndarray], np.ndarray] | None = None,
                 self_collision: bool = True) -> None:
        """``tool_bound`` (m) replaces the drift bound of the tool bodies and ``tool_frame``
        (a function (n, 6) -> (n, 4, 4)) where they are: a certified task knows the real
        flange pose from the learned model to within its error bound, better than the
        nominal model does. ``exclude`` lists (body, obstacle) pairs not to check (a card
        against its own slot's guides, which the task's tolerances cover); without
        ``self_collision`` only the pairs against the scene are checked."""
        self.tool_frame = tool_frame
        self._args = (robot, scene, tool_bound, exclude, tool_frame, self_collision)
        #: where a large batch of surpluses is computed (make_plan sets a study's pool)
        self.pool: Pool | None = None
        self.robot, self.scene = robot, scene
        bodies = []
        for sh in robot.shapes:
            bodies.append((sh.name, sh.frame, sh.kind, sh.size, sh.pose, False))
        for ts in scene.tool_shapes:
            bodies.append((f"tool_{ts.name}", N_JOINTS, ts.kind, ts.size, ts.pose, True))
        self.bodies: list[Body] = []
        for name, frame, kind, size, pose, tool in bodies:
            r = bounding_radius(kind, size)
            bound = drift_bound(robot, scene.prior, frame, pose[:3, 3], r, tool)
            if tool and tool_bound is not None:
                bound = tool_bound
            self.bodies.append(Body(name, frame, kind, size, pose, r, bound, tool))
        inv_base = np.linalg.inv(scene.base)
        self.obstacles: list[Shape] = list(scene.obstacles)
        self._obs_pose = [inv_base @ o.pose for o in self.obstacles]  # in the robot base frame
        boxes = [self._aabb(o, P) for o, P in zip(self.obstacles, self._obs_pose, strict=True)]
        self._obs_center = np.array([c for c, _ in boxes]).reshape(-1, 3)
        obs_half = [h for _, h in boxes]
        # a closed mesh is a solid: a body whose centre is inside it touches it (coal measures
        # to the surface only); the inverse poses take a body's centre into the mesh's frame
        self._solid = {k: np.linalg.inv(P) for k, (o, P) in
                       enumerate(zip(self.obstacles, self._obs_pose, strict=True))
                       if o.mesh is not None and o.mesh.watertight}
        self._solid_box = {k: (o.mesh.vertices.min(axis=0), o.mesh.vertices.max(axis=0))
                           for k, o in enumerate(self.obstacles)
                           if k in self._solid and o.mesh is not None}
        # pairs: (body, obstacle, required) and (body, body, required)
        # (the base, frame 0, stands on the scene: it is not checked against it)
        self.obstacle_pairs = [(i, k, scene.margin_of(o.name) + b.bound)
                               for i, b in enumerate(self.bodies) if b.frame > 0
                               for k, o in enumerate(self.obstacles)
                               if (b.name, o.name) not in exclude]
        ignore = {tuple(sorted(p)) for p in robot.self_collision_ignore}
        self.self_pairs = []
        for i, bi in enumerate(self.bodies):
            for j, bj in enumerate(self.bodies):
                if j <= i:
                    continue
                lo, hi = sorted((bi.frame, bj.frame))
                if not self_collision or hi - lo < 2 or (lo, hi) in ignore:
                    continue
                outer = bi if bi.frame > bj.frame else bj
                req = scene.margin + drift_bound(robot, scene.prior, outer.frame,
                                                 outer.pose[:3, 3], outer.radius, outer.tool,
                                                 start=lo)
                self.self_pairs.append((i, j, req))
        self.max_lever = self._max_levers()
        self._radii = np.array([b.radius for b in self.bodies])
        self._obs_half = np.array(obs_half).reshape(-1, 3)
        self._obs_arrays = (tuple(np.array(x) for x in zip(*self.obstacle_pairs, strict=True))
                            if self.obstacle_pairs else (np.zeros(0, int), np.zeros(0, int),
                                                         np.zeros(0)))
        self._self_arrays = (tuple(np.array(x) for x in zip(*self.self_pairs, strict=True))
                             if self.self_pairs else (np.zeros(0, int), np.zeros(0, int),
                                                      np.zeros(0)))
        # the pairs in C++: the model's columns (obstacle pairs, then self pairs), then
        # every body against every obstacle (near_obstacle's, base and excluded pairs too)
        B = len(self.bodies)
        columns = ([(i, B + k) for i, k, _ in self.obstacle_pairs]
                   + [(i, j) for i, j, _ in self.self_pairs])
        index = {p: c for c, p in enumerate(columns)}
        for i in range(B):
            for k in range(len(self.obstacles)):
                index.setdefault((i, B + k), len(index))
        self._any_pair = {(i, k): index[i, B + k]
                          for i in range(B) for k in range(len(self.obstacles))}
        self._coal = CoalPairs(robot, self.bodies, self.obstacles, self._obs_pose, list(index))
        self._tool_bodies = np.array([b.tool for b in self.bodies])
        self._frames = np.array([b.frame for b in self.bodies])  # each body's DH frame
        self._local = np.array([b.pose for b in self.bodies])  # its pose there (B, 4, 4)
        #: work done: configurations evaluated, pair distances measured in C++, segments
        #: certified (and answered again from memory)
        self.counts = {"configurations": 0, "distances": 0, "segments": 0, "remembered": 0}
        #: detours planned (safety/detours.py): (qa, qb, seed, pad) -> (waypoints,
        #: checks) or the PlanningFailed raised
        self.detours: dict[tuple[bytes, bytes, int, float], Any] = {}
        #: segments certified: (qa, qb, extra, max_checks) -> SegmentCheck
        self._segments: dict[tuple[bytes, bytes, float, int], SegmentCheck] = {}
        self._solid_columns = {c for c, (_, k, _) in enumerate(self.obstacle_pairs)
                               if k in self._solid}

    @staticmethod
    def _aabb(o: Shape, P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Centre and half extents of an axis-aligned box around an obstacle at pose ``P``
        (for culling)."""
        lo, hi = obstacle_bounds(o, P)
        return (lo + hi) / 2, (hi - lo) / 2

    def _max_levers(self) -> np.ndarray:
        """R_j (6,): upper bound of the distance of any body point from the axis of joint j."""
        out = np.zeros(N_JOINTS)
        for b in self.bodies:
            L = levers(self.robot, b.frame, b.pose[:3, 3], b.radius)
            out[:len(L)] = np.maximum(out[:len(L)], L)
        return out

    def __reduce__(self) -> tuple[Callable[..., CollisionModel], tuple[Any, ...]]:
        """Pickled as its arguments (coal objects do not pickle): a worker builds its own,
        and refuses it unless its fingerprint is this model's."""
        return (_model_rebuilt, (type(self), self._args, self.fingerprint()))

    def fingerprint(self) -> str:
        """sha256 over what the queries answer from: the bodies (frames, poses, radii),
        the obstacles' poses and every pair with its required clearance."""
        import hashlib

        h = hashlib.sha256()
        for b in self.bodies:
            h.update(f"{b.name}:{b.frame}:{b.radius!r}:{b.bound!r}:{b.tool}".encode())
            h.update(np.ascontiguousarray(b.pose, float).tobytes())
        for o, P in zip(self.obstacles, self._obs_pose, strict=True):
            h.update(np.ascontiguousarray(P, float).tobytes())
            if o.mesh is not None:
                h.update(np.ascontiguousarray(o.mesh.vertices, float).tobytes())
        h.update(repr((self.obstacle_pairs, self.self_pairs)).encode())
        return h.hexdigest()

    # ------------------------------------------------------------ poses
    def body_poses(self, q: np.ndarray) -> np.ndarray:
        """World (robot base frame) poses of the bodies. (n, 6) -> (n, B, 4, 4)."""
        q = np.asarray(q, dtype=float).reshape(-1, N_JOINTS)
        F = self.robot.frames(q)
        local, tool = self._local, self._tool_bodies
        P = F[:, self._frames] @ local[None]
        if self.tool_frame is not None:
            P[:, tool] = self.tool_frame(q)[:, None] @ local[tool][None]
        return P

    # ------------------------------------------------------------ queries
    def surplus(self, q: np.ndarray, extra: float = 0.0, bodies: np.ndarray | None = None,
                ) -> np.ndarray:
        """Smallest (distance - required - ``extra``) over all pairs, capped at CAP.

        (n, 6) -> (n,) m; >= 0 means free. ``bodies`` restricts the pairs to those
        involving these body indices (the rest is assumed checked elsewhere). With a
        ``pool``, a batch larger than SPLIT is split over it (each configuration's surplus
        is its own: the same values as in one piece).
        """
        return self._split(q, extra, self._columns(bodies))

    def _split(self, q: np.ndarray, extra: float, keep: np.ndarray | None,
               ceiling: np.ndarray | None = None) -> np.ndarray:
        """The surplus of ``q`` over the ``keep`` pairs (and ``ceiling``, see _evaluate),
        split over the pool when it has one and the batch is larger than SPLIT."""
        q = np.asarray(q, dtype=float).reshape(-1, N_JOINTS)
        if self.pool is not None and len(q) > SPLIT:
            k = 4 * getattr(self.pool, "size", 2)  # interleaved: each piece as hard
            out = np.empty(len(q))
            pieces = [(q[i::k], extra, keep, None if ceiling is None else ceiling[i::k])
                      for i in range(k)]
            for i, part in enumerate(self.pool.map(_surplus_piece, self, pieces)):
                out[i::k] = part
            return out
        return self._evaluate(q, extra, keep, ceiling=ceiling)[0]

    def product_surplus(self, pairs: list[tuple[np.ndarray, np.ndarray]]) -> list[np.ndarray]:
        """For every ``(theta, nu)`` of ``pairs`` (arm poses (n, 3) rad, wrists (m, 3) rad),
        the surplus of every arm pose with every wrist (n, m) m: ``surplus`` of each
        (theta_i, nu_j), with the pairs whose bodies sit on frames 0-3 (they move with
        q1..q3 alone) measured once per arm pose, not once per wrist; all in two batches."""
        pairs = [(np.asarray(t, float).reshape(-1, 3), np.asarray(n, float).reshape(-1, 3))
                 for t, n in pairs]
        arm = np.array([b.frame <= 3 and not b.tool for b in self.bodies])
        oi, si, sj = self._obs_arrays[0], self._self_arrays[0], self._self_arrays[1]
        arm_only = np.concatenate([arm[oi], arm[si] & arm[sj]])
        thetas = np.concatenate([t for t, _ in pairs] + [np.zeros((0, 3))])
        q = np.concatenate([np.concatenate([np.repeat(t, len(n), axis=0),
                                            np.tile(n, (len(t), 1))], axis=1)
                            for t, n in pairs] + [np.zeros((0, N_JOINTS))])
        first = self._split(np.c_[thetas, np.zeros((len(thetas), 3))], 0.0, arm_only)
        rest = self._split(q, 0.0, ~arm_only, np.concatenate(
            [np.repeat(first[at:at + len(t)], len(n)) for at, (t, n) in
             zip(np.cumsum([0] + [len(t) for t, _ in pairs]), pairs, strict=False)]
            + [np.zeros(0)]))
        out, at_t, at_q = [], 0, 0
        for t, n in pairs:
            grid = rest[at_q:at_q + len(t) * len(n)].reshape(len(t), len(n))
            out.append(grid)
            at_t, at_q = at_t + len(t), at_q + len(t) * len(n)
        return out

    def _lower(self, P: np.ndarray, columns: np.ndarray | None = None) -> np.ndarray:
        """Lower bounds (n, columns) m of every pair's distance at the body poses ``P``
        (n, B, 4, 4): a body's bounding sphere against an obstacle's box, two spheres;
        only the pair ``columns`` (indices, in order) when given. Computed one coordinate
        at a time on (configurations, pairs) arrays, LOWER_CHUNK configurations at a time
        (a norm over a trailing axis of 3 and a large batch's temporaries cost seven times
        as much as the arithmetic; the sums are in the same order, the values the same
        to the last bit)."""
        oi, ok = self._obs_arrays[0], self._obs_arrays[1]
        si, sj = self._self_arrays[0], self._self_arrays[1]
        n_obs = len(oi)
        if columns is not None:
            obs_c = columns[columns < n_obs]
            self_c = columns[columns >= n_obs] - n_obs
            oi, ok, si, sj = oi[obs_c], ok[obs_c], si[self_c], sj[self_c]
        o_center, o_half = self._obs_center[ok].T, self._obs_half[ok].T  # (3, pairs)
        r_obs, r_i, r_j = self._radii[oi], self._radii[si], self._radii[sj]
        out = np.zeros((len(P), len(oi) + len(si)))
        for at in range(0, len(P), LOWER_CHUNK):
            part_o = out[at:at + LOWER_CHUNK, :len(oi)]
            part_s = out[at:at + LOWER_CHUNK, len(oi):]
            for k in range(3):
                c = P[at:at + LOWER_CHUNK, :, k, 3]  # (chunk, B)
                d = np.abs(c[:, oi] - o_center[k])
                d -= o_half[k]
                np.maximum(d, 0.0, out=d)
                d *= d
                part_o += d
                e = c[:, si] - c[:, sj]
                e *= e
                part_s += e
        np.sqrt(out, out=out)
        out[:, :len(oi)] -= r_obs
        out[:, len(oi):] -= r_i  # one radius, then the other: the values of a plain norm's
        out[:, len(oi):] -= r_j  # bound to the last bit (a plan depends on them: clearance)
        return out

    def closest(self, q: np.ndarray, below: float, chunk: int = 256) -> tuple[float, int]:
        """Over the configurations ``q`` (n, 6): the smallest ``clearance`` (m, capped at
        CAP) and how many have a clearance below ``below`` (m). The configurations are
        measured in the order of their lower bound, a ``chunk`` at a time, only while it
        can still lower the smallest or fall below ``below``: the same two answers as
        ``clearance(q)``'s minimum and count, for a model whose pairs require nothing
        (the audit's: margin 0, no drift bound), where clearance and surplus are one."""
        if np.any(self._obs_arrays[2] != 0.0) or np.any(self._self_arrays[2] != 0.0):
            raise ValueError("closest is for a model whose pairs require no clearance (its "
                             "answers are then those of every point measured)")
        q = np.asarray(q, dtype=float).reshape(-1, N_JOINTS)
        lb = np.concatenate([self._lower(self.body_poses(q[at:at + SPLIT])).min(axis=1,
                                                                                initial=CAP)
                             for at in range(0, len(q), SPLIT)] + [np.zeros(0)])
        order = np.argsort(lb, kind="stable")
        best, count = CAP, 0
        for at in range(0, len(order), chunk):
            part = order[at:at + chunk]
            if lb[part[0]] >= max(best, below):
                break  # the rest are at least as far: neither smaller nor below
            d = self.clearance(q[part])
            best, count = min(best, float(d.min())), count + int(np.sum(d < below))
        return best, count

    def clearance(self, q: np.ndarray, bodies: np.ndarray | None = None) -> np.ndarray:
        """Smallest distance between the robot (tool, card) and the scene or itself,
        capped at CAP (only pairs involving ``bodies`` when given). (n, 6) -> (n,) m."""
        return self._evaluate(q, 0.0, self._columns(bodies))[1]

    def is_free(self, q: np.ndarray, extra: float = 0.0) -> np.ndarray:
        """(n, 6) -> (n,) bool: every pair at least its required clearance (+ ``extra``);
        the same answer as ``surplus(q, extra) >= 0``, deciding only the sign (pairs whose
        lower bound is already >= 0 are not measured, a configuration is left at its first
        pair below 0)."""
        return self._evaluate(q, extra, None, decide=True)[0] >= 0.0

    def _columns(self, bodies: np.ndarray | None) -> np.ndarray | None:
        """The pair columns (obstacle pairs, then self pairs) involving ``bodies``."""
        if bodies is None:
            return None
        oi, si, sj = self._obs_arrays[0], self._self_arrays[0], self._self_arrays[1]
        use = np.zeros(len(self.bodies), dtype=bool)
        use[np.asarray(bodies)] = True
        return np.concatenate([use[oi], use[si] | use[sj]])

    def _evaluate(self, q: np.ndarray, extra: float, keep: np.ndarray | None,
                  decide: bool = False, ceiling: np.ndarray | None = None,
                  ) -> tuple[np.ndarray, np.ndarray]:
        """Branch and bound per configuration: pairs in increasing order of a cheap lower
        bound of their distance (bounding sphere against the obstacle's box, or two
        spheres), exact coal distances only while the bound can still beat the minimum
        (with ``decide``, only while it can still make the minimum negative: then only
        the sign of the surplus returned is exact). ``keep`` (columns,) bool: only these
        pairs (obstacle pairs, then self pairs); ``ceiling`` (n,) m: a surplus already
        known for each configuration (of other pairs): the surplus returned is the smaller
        of it and these pairs' (their clearance is then not complete)."""
        P = self.body_poses(q)
        n = P.shape[0]
        self.counts["configurations"] += n
        TOTALS["configurations"] += n
        centers = P[:, :, :3, 3]
        oi, ok, oreq = self._obs_arrays
        sreq = self._self_arrays[2]
        req = np.concatenate([oreq, sreq]) + extra
        kept = None if keep is None else np.flatnonzero(keep)
        bound = self._lower(P, kept)
        bound -= req if kept is None else req[kept]  # lower bound of each pair's surplus
        surplus = np.full(n, CAP) if ceiling is None else np.minimum(ceiling, CAP)
        clearance = np.full(n, CAP)
        rows, cols = np.nonzero(bound < (0.0 if decide else surplus[:, None]))
        if rows.size == 0:
            return surplus, clearance
        values = bound[rows, cols]
        if kept is not None:  # the kept pairs' own column numbers
            cols = kept[cols]
        order = np.lexsort((values, rows))
        rows, cols, values = rows[order], cols[order], values[order]
        firsts = np.flatnonzero(np.r_[True, rows[1:] != rows[:-1]])
        q = np.asarray(q, dtype=float).reshape(-1, N_JOINTS)
        solid = self._solid_columns
        need, cols_l, values_l = req.tolist(), cols.tolist(), values.tolist()
        measured = 0
        for f, e in zip(firsts.tolist(), [*firsts[1:].tolist(), len(rows)], strict=True):
            m = int(rows[f])
            self._place(q[m], P[m])
            best_s, best_d = float(surplus[m]), CAP
            for c, b in zip(cols_l[f:e], values_l[f:e], strict=True):
                if b >= best_s or (decide and best_s < 0.0):
                    break  # the pairs left cannot lower the minimum (or its sign) any more
                dist = self._coal.distance(c)
                measured += 1
                if dist > 0.0 and c in solid:
                    dist = self._inside_solid(int(ok[c]), centers[m, oi[c]], dist)
                best_s, best_d = min(best_s, dist - need[c]), min(best_d, dist)
            surplus[m], clearance[m] = best_s, best_d
        self.counts["distances"] += measured
        TOTALS["distances"] += measured
        return surplus, clearance

    def _place(self, q: np.ndarray, P: np.ndarray) -> None:
        """Every body where ``q`` (6,) puts it, the tool bodies at ``P`` (B, 4, 4) when the
        model has its own tool frame."""
        self._coal.place(q, P[self._tool_bodies] if self.tool_frame is not None else None)

    def _inside_solid(self, k: int, center: np.ndarray, dist: float) -> float:
        """0 when a body's centre (3,) is inside closed mesh obstacle k (a solid: coal
        measures to its surface only), else ``dist``."""
        p = self._solid[k][:3, :3] @ center + self._solid[k][:3, 3]
        mesh = self.obstacles[k].mesh
        assert mesh is not None  # a solid is a closed mesh
        lo, hi = self._solid_box[k]
        if np.any(p < lo) or np.any(p > hi):
            return dist  # outside the mesh's box: not inside the mesh
        # |w|: a closed mesh whose faces turn inwards winds -1 around its inside
        return 0.0 if abs(winding(mesh, p[None])[0]) > 0.5 else dist

    def near_obstacle(self, q: np.ndarray, names: tuple[str, ...]) -> np.ndarray:
        """Smallest distance (capped) from every robot body to the named obstacles. (n,)"""
        q = np.asarray(q, dtype=float).reshape(-1, N_JOINTS)
        P = self.body_poses(q)
        out = np.full(P.shape[0], CAP)
        pairs = [(i, k) for i in range(len(self.bodies))
                 for k, o in enumerate(self.obstacles) if o.name in names]
        for m in range(P.shape[0]):
            self._place(q[m], P[m])
            for i, k in pairs:
                d = self._coal.distance(self._any_pair[i, k])
                if d > 0.0 and k in self._solid:
                    d = self._inside_solid(k, P[m, i, :3, 3], d)
                out[m] = min(out[m], d)
        return out

    # ------------------------------------------------------------ motion
    def validate_segment(self, qa: np.ndarray, qb: np.ndarray, extra: float = 0.0,
                         max_checks: int = 5000) -> SegmentCheck:
        """Certify the straight joint-space motion qa -> qb by conservative advancement
        (:meth:`certify_segment`), once: the model remembers what it certified (up to MEMO
        segments) and answers the same question again from memory, the same answer,
        whatever was asked in between (a plan does not depend on what was certified
        before it)."""
        qa, qb = np.asarray(qa, float), np.asarray(qb, float)
        key = (qa.tobytes(), qb.tobytes(), float(extra), int(max_checks))
        check = self._segments.get(key)
        kind = "remembered" if check is not None else "segments"
        self.counts[kind] += 1
        TOTALS[kind] += 1
        if check is None:
            check = self.certify_segment(qa, qb, extra, max_checks)
            if len(self._segments) >= MEMO:
                self._segments.clear()
            self._segments[key] = check
        return check

    def certify_segment(self, qa: np.ndarray, qb: np.ndarray, extra: float = 0.0,
                        max_checks: int = 5000) -> SegmentCheck:
        """Certify the straight joint-space motion qa -> qb by conservative advancement.

        At a check with surplus s, no body point can move more than 2 D dt for a
        step dt of the segment parameter (D = sum_j |qb_j - qa_j| R_j), so the check
        certifies the whole interval t +- s / (2 D) of the parameter: every point of the
        continuous motion is covered, not only the checked ones. The checks are placed in
        rounds, each one batch: both ends first, then, in every gap the intervals leave,
        its two edges (where a sequential advance from either side would check next) and
        points spaced by the smaller neighbouring interval, until the intervals cover
        [0, 1]. Refused (not free) at the first check with s < 0, at a check whose
        interval is under CRAWL of the parameter (crawling along the margin), or after
        ``max_checks``; ``reached`` is then how far from qa the intervals cover.
        """
        qa, qb = np.asarray(qa, float), np.asarray(qb, float)
        span = float(np.abs(qb - qa).max())
        D = float(np.sum(np.abs(qb - qa) * self.max_lever))
        t = np.array([0.0]) if D == 0.0 else np.array([0.0, 1.0])
        T, S, C = np.zeros(0), np.zeros(0), np.zeros(0)
        while True:
            sur, clr = self._evaluate(qa + t[:, None] * (qb - qa), extra, None)
            T, S, C = np.r_[T, t], np.r_[S, sur], np.r_[C, clr]
            order = np.argsort(T, kind="stable")
            T, S, C = T[order], S[order], C[order]
            radius = S / (2.0 * D) if D else np.full(len(S), np.inf)
            lo, hi = T - radius, T + radius
            # how far from t = 0 the intervals of the checks reach without a gap
            reach = np.maximum.accumulate(hi)
            gap = np.flatnonzero((S[1:] < 0.0) | (lo[1:] > reach[:-1]))
            reached = float(min(1.0, reach[gap[0]])) if gap.size else 1.0
            if S[0] < 0.0:
                reached = 0.0
            worst, closest = float(S.min()), float(C.min())
            max_step = float(np.diff(T).max() * span) if len(T) > 1 else 0.0
            crawling = bool(D) and bool(np.any(radius < CRAWL))
            if worst < 0.0 or crawling or (gap.size and len(T) >= max_checks):
                return SegmentCheck(False, worst, len(T), reached, max_step, closest)
            if gap.size == 0:
                return SegmentCheck(True, worst, len(T), 1.0, max_step, closest)
            t = self._gap_checks(T, reach, lo, radius, gap, max_checks - len(T))
            if t.size == 0:  # nothing left to place in the gaps: not certified
                return SegmentCheck(False, worst, len(T), reached, max_step, closest)

    @staticmethod
    def _gap_checks(T: np.ndarray, reach: np.ndarray, lo: np.ndarray, radius: np.ndarray,
                    gaps: np.ndarray, budget: int) -> np.ndarray:
        """The next round's checks: in each gap between checks ``g`` and ``g + 1`` (sorted
        by ``T``; ``reach[g]`` is where the intervals up to ``g`` end, ``lo[g + 1]`` where
        the next begins), its edges and points spaced by the smaller of the two intervals
        (at most GAP_POINTS a gap, at most ``budget`` in all)."""
        new = []
        for g in gaps.tolist():
            a, b = float(reach[g]), float(lo[g + 1])
            width = 2.0 * min(radius[g], radius[g + 1])
            k = 0 if width <= 0 else int(min(GAP_POINTS, max(0.0, (b - a) / width)))
            new.append(np.linspace(a, b, k + 2))
        t = np.unique(np.clip(np.concatenate(new), 0.0, 1.0))
        return np.setdiff1d(t, T)[:max(budget, 1)]


@dataclass(frozen=True)
class SegmentCheck:
    """Result of validating one straight segment: ``free``; ``min_surplus`` (m) over the
    checks; ``checks`` made; ``reached`` the segment parameter certified (1 = whole);
    ``max_step`` the largest joint step between two checks (rad); ``min_clearance``
    the smallest distance seen (m, capped)."""

    free: bool
    min_surplus: float
    checks: int
    reached: float
    max_step: float
    min_clearance: float = CAP
