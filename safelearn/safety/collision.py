"""Collision model of the arm, its tool and card, and the scene (python-fcl).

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
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from ..errors import SafelearnError
from ..robot import N_JOINTS, Robot
from .meshes import Mesh, winding
from .scene import DriftPrior, Scene, Shape, shape_bounds

if TYPE_CHECKING:
    import fcl

CAP = 0.25  # m: surpluses above this are reported as CAP (not computed exactly)
SPLIT = 2048  # configurations: a larger batch is split over the model's pool, when it has one


class Pool(Protocol):
    """Where a large batch of surpluses is computed (a study's, bench/study.py)."""

    def map(self, fn: Callable[[CollisionModel, tuple[np.ndarray, float]], np.ndarray],
            shared: CollisionModel, items: list[tuple[np.ndarray, float]]) -> list[np.ndarray]:
        """``[fn(shared, item) for item in items]``."""
        ...


def _model_rebuilt(cls: type[CollisionModel], args: tuple[Any, ...],
                   fingerprint: str) -> CollisionModel:
    model = cls(*args)
    if model.fingerprint() != fingerprint:
        raise SafelearnError("the collision model rebuilt on a worker differs from the "
                             "study's (another safelearn installed there?)")
    return model


def _surplus_piece(model: CollisionModel, piece: tuple[np.ndarray, float]) -> np.ndarray:
    """One piece of a split batch (a task of the model's ``pool``: an object whose
    ``map(fn, shared, items)`` returns ``[fn(shared, item) for item in items]``, computed
    on a study's workers, bench/study.py): the model's surplus of ``q``."""
    q, extra = piece
    return model._evaluate(q, extra, None)[0]


def _fcl_geometry(kind: str, size: tuple[float, ...],
                  mesh: Mesh | None = None) -> fcl.CollisionGeometry:
    import fcl

    if kind == "mesh":
        assert mesh is not None  # a mesh obstacle holds its mesh (scene.py)
        return mesh.bvh()
    if kind == "box":
        return fcl.Box(*size)
    if kind == "sphere":
        return fcl.Sphere(size[0])
    if kind == "cylinder":
        return fcl.Cylinder(size[0], size[1])
    if kind == "capsule":
        return fcl.Capsule(size[0], size[1])
    raise ValueError(kind)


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
        import fcl

        self._args = (robot, scene, tool_bound, exclude, tool_frame, self_collision)
        #: where a large batch of surpluses is computed (make_plan sets a study's pool)
        self.pool: Pool | None = None
        self.robot, self.scene = robot, scene
        self._fcl = fcl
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
        self._objects = [fcl.CollisionObject(_fcl_geometry(b.kind, b.size), fcl.Transform())
                         for b in self.bodies]
        inv_base = np.linalg.inv(scene.base)
        self.obstacles: list[Shape] = list(scene.obstacles)
        self._obs_pose = [inv_base @ o.pose for o in self.obstacles]  # in the robot base frame
        self._obs_objects = [fcl.CollisionObject(_fcl_geometry(o.kind, o.size, o.mesh),
                                                 fcl.Transform(P[:3, :3], P[:3, 3]))
                             for o, P in zip(self.obstacles, self._obs_pose, strict=True)]
        boxes = [self._aabb(o, P) for o, P in zip(self.obstacles, self._obs_pose, strict=True)]
        self._obs_center = np.array([c for c, _ in boxes]).reshape(-1, 3)
        obs_half = [h for _, h in boxes]
        # a closed mesh is a solid: a body whose centre is inside it touches it (fcl measures
        # to the surface only); the inverse poses take a body's centre into the mesh's frame
        self._solid = {k: np.linalg.inv(P) for k, (o, P) in
                       enumerate(zip(self.obstacles, self._obs_pose, strict=True))
                       if o.mesh is not None and o.mesh.watertight}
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
        """Pickled as its arguments (fcl objects do not pickle): a worker builds its own,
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
        frames = np.array([b.frame for b in self.bodies])
        local = np.array([b.pose for b in self.bodies])
        P = F[:, frames] @ local[None]
        if self.tool_frame is not None:
            tool = np.array([b.tool for b in self.bodies])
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
        q = np.asarray(q, dtype=float).reshape(-1, N_JOINTS)
        if self.pool is not None and bodies is None and len(q) > SPLIT:
            k = 4 * getattr(self.pool, "size", 2)  # interleaved: each piece as hard
            out = np.empty(len(q))
            for i, part in enumerate(self.pool.map(_surplus_piece, self,
                                                   [(q[i::k], extra) for i in range(k)])):
                out[i::k] = part
            return out
        return self._evaluate(q, extra, bodies)[0]

    def clearance(self, q: np.ndarray, bodies: np.ndarray | None = None) -> np.ndarray:
        """Smallest distance between the robot (tool, card) and the scene or itself,
        capped at CAP (only pairs involving ``bodies`` when given). (n, 6) -> (n,) m."""
        return self._evaluate(q, 0.0, bodies)[1]

    def is_free(self, q: np.ndarray, extra: float = 0.0) -> np.ndarray:
        """(n, 6) -> (n,) bool: every pair at least its required clearance (+ ``extra``);
        the same answer as ``surplus(q, extra) >= 0``, deciding only the sign (pairs whose
        lower bound is already >= 0 are not measured, a configuration is left at its first
        pair below 0)."""
        return self._evaluate(q, extra, None, decide=True)[0] >= 0.0

    def _evaluate(self, q: np.ndarray, extra: float, bodies: np.ndarray | None,
                  decide: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """Branch and bound per configuration: pairs in increasing order of a cheap lower
        bound of their distance (bounding sphere against the obstacle's box, or two
        spheres), exact fcl distances only while the bound can still beat the minimum
        (with ``decide``, only while it can still make the minimum negative: then only
        the sign of the surplus returned is exact)."""
        P = self.body_poses(q)
        n = P.shape[0]
        centers = P[:, :, :3, 3]
        oi, ok, oreq = self._obs_arrays
        d = np.abs(centers[:, oi] - self._obs_center[ok]) - self._obs_half[ok]
        lower_o = np.linalg.norm(np.maximum(d, 0.0), axis=2) - self._radii[oi]  # (n, Po)
        si, sj, sreq = self._self_arrays
        lower_s = (np.linalg.norm(centers[:, si] - centers[:, sj], axis=2)
                   - self._radii[si] - self._radii[sj])  # (n, Ps)
        lower = np.concatenate([lower_o, lower_s], axis=1)
        req = np.concatenate([oreq, sreq]) + extra
        bound = lower - req  # lower bound of each pair's surplus
        if bodies is not None:
            use = np.zeros(len(self.bodies), dtype=bool)
            use[np.asarray(bodies)] = True
            keep = np.concatenate([use[oi], use[si] | use[sj]])
            bound[:, ~keep] = np.inf
        surplus = np.full(n, CAP)
        clearance = np.full(n, CAP)
        n_obs = len(oi)
        req_fcl = self._fcl.DistanceRequest()
        rows, cols = np.nonzero(bound < (0.0 if decide else CAP))
        if rows.size == 0:
            return surplus, clearance
        order = np.lexsort((bound[rows, cols], rows))
        rows, cols = rows[order], cols[order]
        for m, c in zip(rows.tolist(), cols.tolist(), strict=True):
            if bound[m, c] >= surplus[m] or (decide and surplus[m] < 0.0):
                continue  # cannot lower this configuration's minimum (or its sign) any more
            if c < n_obs:
                dist = self._to_obstacle(oi[c], P[m, oi[c]], ok[c], req_fcl)
            else:
                a, b = si[c - n_obs], sj[c - n_obs]
                self._place(self._objects[b], P[m, b])
                dist = self._distance(self._objects[a], P[m, a], self._objects[b], req_fcl)
            surplus[m] = min(surplus[m], dist - req[c])
            clearance[m] = min(clearance[m], dist)
        return surplus, clearance

    def _to_obstacle(self, i: int, T: np.ndarray, k: int, req: fcl.DistanceRequest) -> float:
        """Distance of body i at pose ``T`` to obstacle k: fcl's to its surface, and 0 when
        the body's origin is inside a closed mesh obstacle (a solid)."""
        d = self._distance(self._objects[i], T, self._obs_objects[k], req)
        if d > 0 and k in self._solid:
            p = self._solid[k][:3, :3] @ T[:3, 3] + self._solid[k][:3, 3]
            # |w|: a closed mesh whose faces turn inwards winds -1 around its inside
            mesh = self.obstacles[k].mesh
            assert mesh is not None  # a solid is a closed mesh
            if abs(winding(mesh, p[None])[0]) > 0.5:
                return 0.0
        return d

    def _place(self, obj: fcl.CollisionObject, T: np.ndarray) -> None:
        obj.setTransform(self._fcl.Transform(T[:3, :3], T[:3, 3]))

    def _distance(self, obj: fcl.CollisionObject, T: np.ndarray, other: fcl.CollisionObject,
                  req: fcl.DistanceRequest) -> float:
        fcl = self._fcl
        self._place(obj, T)
        d = fcl.distance(obj, other, req, fcl.DistanceResult())
        return max(float(d), 0.0) if d >= 0 else 0.0

    def near_obstacle(self, q: np.ndarray, names: tuple[str, ...]) -> np.ndarray:
        """Smallest distance (capped) from the robot bodies to the named obstacles. (n,)"""
        fcl = self._fcl
        P = self.body_poses(q)
        out = np.full(P.shape[0], CAP)
        req = fcl.DistanceRequest()
        ks = [k for k, o in enumerate(self.obstacles) if o.name in names]
        for m in range(P.shape[0]):
            for i in range(len(self.bodies)):
                for k in ks:
                    out[m] = min(out[m], self._to_obstacle(i, P[m, i], k, req))
        return out

    # ------------------------------------------------------------ motion
    def validate_segment(self, qa: np.ndarray, qb: np.ndarray, extra: float = 0.0,
                         max_checks: int = 5000) -> SegmentCheck:
        """Certify the straight joint-space motion qa -> qb by conservative advancement.

        At a check with surplus s, no body point can move more than 2 D dt for a
        step dt of the segment parameter (D = sum_j |qb_j - qa_j| R_j), so the
        next check is placed at dt = s / (2 D): every point of the continuous
        motion is covered, not only the checked ones.
        """
        qa, qb = np.asarray(qa, float), np.asarray(qb, float)
        D = float(np.sum(np.abs(qb - qa) * self.max_lever))
        t, checks, worst, max_step, closest = 0.0, 0, CAP, 0.0, CAP
        while True:
            q = qa + t * (qb - qa)
            sur, clr = self._evaluate(q[None], extra, None)
            s = float(sur[0])
            checks += 1
            worst, closest = min(worst, s), min(closest, float(clr[0]))
            if s < 0.0:
                return SegmentCheck(False, worst, checks, t, max_step, closest)
            if t >= 1.0:
                return SegmentCheck(True, worst, checks, 1.0, max_step, closest)
            if checks >= max_checks:
                return SegmentCheck(False, worst, checks, t, max_step, closest)
            dt = 1.0 if D == 0 else max(s / (2.0 * D), 1e-9)
            step = min(dt, 1.0 - t)
            max_step = max(max_step, float(np.abs(qb - qa).max() * step))
            t = min(1.0, t + step)
            if s / (2.0 * D if D else 1.0) < 1e-6:  # crawling along the margin: refuse
                return SegmentCheck(False, worst, checks, t, max_step, closest)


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
