"""The collision pairs of a :class:`~safelearn.safety.collision.CollisionModel` in
pinocchio's GeometryModel, measured by coal in C++.

Every robot body is a geometry object on the joint of its DH frame (frame 0 on the
universe), every obstacle one on the universe at its pose in the robot base frame; the
pairs are registered in the collision model's column order (obstacle pairs, then self
pairs). One call places every body for a configuration (the forward kinematics in C++),
one call measures one pair: about 1.3 us and 1.5-2 us here, where a python-fcl query
with its transforms built in Python cost about 10 us.

Distances are coal's GJK/EPA with a tolerance of GJK_TOLERANCE (m), floored to whole
nanometres (QUANTUM): their last digits (about 1e-12 m) were found to depend on what coal
had computed before in the same process (with any initial guess), and a plan made after
another scene's queries had other knots; floored, they agree but for a distance within
1e-12 m of a whole nanometre (1 of 4,000 surpluses in the case measured). python-fcl's
capsule-cylinder distance was found up to 0.33 mm too large (tests/test_collision_engine.py
checks coal against closed-form and numerical distances instead).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from ..pinocchio_model import dh_joint_model
from ..robot import Robot

if TYPE_CHECKING:
    from .meshes import Mesh
    from .scene import Shape


class Body(Protocol):
    """What a robot body gives here (collision.Body): a primitive on DH frame ``frame``
    at ``pose`` (4, 4) there; ``tool`` bodies may be placed apart."""

    @property
    def name(self) -> str: ...
    @property
    def frame(self) -> int: ...
    @property
    def kind(self) -> str: ...
    @property
    def size(self) -> tuple[float, ...]: ...
    @property
    def pose(self) -> np.ndarray: ...
    @property
    def tool(self) -> bool: ...

GJK_TOLERANCE = 1e-9  # m: coal's default (1e-6) leaves distances up to 5e-7 m too large
#: distances are floored to whole 1 / QUANTUM m: GJK's last digits (1e-12 m) depend on what
#: coal computed before in the process, and a plan must not
QUANTUM = 1e9


def coal_geometry(kind: str, size: tuple[float, ...], mesh: Mesh | None = None) -> Any:
    """A coal collision geometry of a primitive (box x y z; sphere r; cylinder and capsule
    r, length along z; metres) or of a mesh's surface (a BVH of its triangles)."""
    import coal

    if kind == "mesh":
        assert mesh is not None  # a mesh obstacle holds its mesh (scene.py)
        bvh = coal.BVHModelOBBRSS()
        bvh.beginModel(len(mesh.faces), len(mesh.vertices))
        bvh.addVertices(np.ascontiguousarray(mesh.vertices, float))
        bvh.addTriangles(np.ascontiguousarray(mesh.faces, np.int64))
        bvh.endModel()
        return bvh
    if kind == "box":
        return coal.Box(*size)
    if kind == "sphere":
        return coal.Sphere(size[0])
    if kind == "cylinder":
        return coal.Cylinder(size[0], size[1])
    if kind == "capsule":
        return coal.Capsule(size[0], size[1])
    raise ValueError(kind)


class CoalPairs:
    """Bodies and obstacles in one GeometryModel; ``pairs`` (a, b) index the list
    ``bodies + obstacles`` (a body's index is its own, obstacle k's is B + k)."""

    def __init__(self, robot: Robot, bodies: Sequence[Body], obstacles: Sequence[Shape],
                 obstacle_poses: Sequence[np.ndarray], pairs: Sequence[tuple[int, int]]) -> None:
        import pinocchio as pin

        self._pin = pin
        self.model: Any
        self.model, N = dh_joint_model(robot)
        self.data = self.model.createData()
        self.geometry = pin.GeometryModel()
        for body in bodies:
            joint, M = ((0, body.pose) if body.frame == 0
                        else (body.frame, N[body.frame - 1] @ body.pose))
            self.geometry.addGeometryObject(pin.GeometryObject(
                body.name, joint, pin.SE3(M[:3, :3], M[:3, 3]),
                coal_geometry(body.kind, body.size)))
        for o, P in zip(obstacles, obstacle_poses, strict=True):
            self.geometry.addGeometryObject(pin.GeometryObject(
                f"obstacle_{o.name}", 0, pin.SE3(P[:3, :3], P[:3, 3]),
                coal_geometry(o.kind, o.size, o.mesh)))
        for a, b in pairs:
            self.geometry.addCollisionPair(pin.CollisionPair(int(a), int(b)))
        if len(self.geometry.collisionPairs) != len(pairs):  # pinocchio drops a repeated pair
            raise ValueError("the collision pairs must be distinct")
        self.geometry_data = pin.GeometryData(self.geometry)
        import coal

        # every query starts GJK from the same direction: a pair's functor otherwise starts
        # from where its previous query ended, and distances would depend on the order of
        # the queries (by up to 1e-9 m: a study's split batch, a memoised leg, would change
        # them); the request is held in a list, set again before each query
        self._requests = list(self.geometry_data.distanceRequests)
        for r in self._requests:
            r.gjk_tolerance = GJK_TOLERANCE
            r.gjk_initial_guess = coal.GJKInitialGuess.CachedGuess
        self._guess = np.array([1.0, 0.0, 0.0])
        self._compute = pin.computeDistance
        self._tool = [i for i, b in enumerate(bodies) if b.tool]

    def place(self, q: np.ndarray, tool_poses: np.ndarray | None = None) -> None:
        """Put every body where configuration ``q`` (6,) rad puts it; ``tool_poses``
        (T, 4, 4) replaces the poses of the tool bodies (in their order)."""
        pin = self._pin
        pin.updateGeometryPlacements(self.model, self.data, self.geometry,
                                     self.geometry_data, np.asarray(q, float))
        if tool_poses is not None:
            for i, T in zip(self._tool, tool_poses, strict=True):
                self.geometry_data.oMg[i] = pin.SE3(T[:3, :3], T[:3, 3])

    def distance(self, c: int) -> float:
        """Pair ``c``'s distance (m) at the last placement, 0 when the two overlap."""
        self._requests[c].cached_gjk_guess = self._guess
        d = self._compute(self.geometry, self.geometry_data, c).min_distance
        return math.floor(d * QUANTUM) / QUANTUM if d > 0.0 else 0.0
