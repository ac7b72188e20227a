"""What the journal proves: how close the real (simulated, drifted) arm came to everything.

Simulation only: it uses the true drift, which a real campaign does not know.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from ..deformation import Deformation
from ..fileio import JsonResult
from ..robot import Robot
from ..safety.collision import CAP, CollisionModel
from ..safety.scene import DriftPrior, Scene

NO_PRIOR = DriftPrior(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


@dataclass(frozen=True)
class ZoneDistance(JsonResult):
    """How close the real arm, tool and card came to one risk zone along the executed
    motions: ``min_distance_m`` (capped at ``capped_at_m``) beside the zone's
    ``margin_m``; ``violations`` of the ``points`` checked came closer than the margin."""

    min_distance_m: float
    margin_m: float
    violations: int
    points: int
    capped_at_m: float

    def text(self, zone: str) -> str:
        return (f"risk zone {zone}: the drifted arm stayed {self.min_distance_m * 1e3:.1f} mm "
                f"away (margin {self.margin_m * 1e3:.0f} mm, {self.violations} violations)")


def executed_path(commands: np.ndarray, step: float = 0.01) -> np.ndarray:
    """Points of the straight joint motions between executed commands, at most ``step``
    rad apart on every joint. (k, 6) -> (p, 6)."""
    pts = [commands[:1]]
    for a, b in zip(commands[:-1], commands[1:], strict=True):
        n = max(1, int(np.ceil(np.abs(b - a).max() / step)))
        t = np.linspace(0.0, 1.0, n + 1)[1:, None]
        pts.append(a + t * (b - a))
    return np.vstack(pts)


def real_scene(scene: Scene, deformation: Deformation | None) -> Scene:
    """The scene as the real arm meets it: the gripper and card sit where the real tool
    point is (the deformation's tool, when it has one), no margin, no drift prior."""
    shift = np.zeros(3) if deformation is None or deformation.tool is None else \
        np.asarray(deformation.tool, float) - scene.tcp
    tools = tuple(replace(t, pose=_shifted(t.pose, shift)) for t in scene.tool_shapes)
    return replace(scene, margin=0.0, risk_zones=(), prior=NO_PRIOR, tool_shapes=tools)


def _shifted(pose: np.ndarray, shift: np.ndarray) -> np.ndarray:
    out = pose.copy()
    out[:3, 3] = out[:3, 3] + shift
    return out


def true_distances(robot: Robot, scene: Scene, deformation: Deformation | None,
                   commands: np.ndarray | list[np.ndarray],
                   step: float = 0.01) -> dict[str, ZoneDistance]:
    """Smallest real distance (m, capped at CAP) along the executed motions (the straight
    joint motions between consecutive ``commands`` (k, 6), or within each of a list of
    such pieces), separately: to each risk zone (beside its margin), to ``other
    obstacles`` (the scene margin) and between the arm's own bodies (``self``, the scene
    margin). The real arm is the deformed robot with its tool and card at the real tool
    point."""
    real = robot if deformation is None else deformation.apply(robot)
    pieces = [commands] if isinstance(commands, np.ndarray) else list(commands)
    path = robot.held_joints(np.vstack([executed_path(p, step) for p in pieces if len(p)]))
    q_real = path if deformation is None else deformation.real_joints(path)
    exact = real_scene(scene, deformation)
    zoned = {o for z in scene.risk_zones for o in z.obstacles}
    # each obstacle keeps the clearance the plan required of it (its largest margin)
    groups = [(z.name, set(z.obstacles), max(scene.margin, z.margin))
              for z in scene.risk_zones]
    groups.append(("other obstacles", {o.name for o in scene.obstacles} - zoned, scene.margin))
    out = {}
    for name, members, margin in groups:
        if not members:
            continue  # nothing to be near
        only = replace(exact, obstacles=tuple(o for o in scene.obstacles if o.name in members))
        out[name] = _distance(CollisionModel(real, only, self_collision=False), q_real, margin)
    alone = replace(exact, obstacles=())
    out["self"] = _distance(CollisionModel(real, alone), q_real, scene.margin)
    return out


def _distance(model: CollisionModel, q: np.ndarray, margin: float) -> ZoneDistance:
    """The smallest distance along the path's points ``q`` and how many are within
    ``margin`` (CollisionModel.closest: the points that can be neither are not measured)."""
    smallest, within = model.closest(q, margin)
    return ZoneDistance(min_distance_m=smallest, margin_m=margin, violations=within,
                        points=len(q), capped_at_m=CAP)


def zone_and_other_distances(robot: Robot, scene: Scene, deformation: Deformation | None,
                             commands: np.ndarray | list[np.ndarray], step: float = 0.01,
                             ) -> tuple[dict[str, ZoneDistance], dict[str, ZoneDistance]]:
    """:func:`true_distances` split into (the risk zones, the other obstacles and self)."""
    d = true_distances(robot, scene, deformation, commands, step)
    names = {z.name for z in scene.risk_zones}
    return ({k: v for k, v in d.items() if k in names},
            {k: v for k, v in d.items() if k not in names})


def risk_zone_distances(robot: Robot, scene: Scene, deformation: Deformation | None,
                        commands: np.ndarray, step: float = 0.01) -> dict[str, ZoneDistance]:
    """The risk zones' entries of :func:`true_distances`."""
    return zone_and_other_distances(robot, scene, deformation, commands, step)[0]


def traced_distances(robot: Robot, scene: Scene,
                     trace: list[tuple[np.ndarray, Deformation | None]], step: float = 0.01,
                     ) -> tuple[dict[str, ZoneDistance], dict[str, ZoneDistance]]:
    """:func:`zone_and_other_distances` of what a simulated arm really did (its ``trace``:
    the joints each movement was sent, a slip included, and the drift in force, a grown link
    included): the motions under each drift in turn, a motion that starts under one and ends
    under the next made by the next."""
    pieces: list[tuple[Deformation | None, list[np.ndarray]]] = []
    for q, d in trace:
        if pieces and pieces[-1][0] is d:
            pieces[-1][1].append(q)
        else:
            pieces.append((d, ([pieces[-1][1][-1]] if pieces else []) + [q]))
    zones: dict[str, ZoneDistance] = {}
    others: dict[str, ZoneDistance] = {}
    for d, qs in pieces:
        z, o = zone_and_other_distances(robot, scene, d, np.array(qs), step)
        zones, others = merged(zones, z), merged(others, o)
    return zones, others


def merged(a: dict[str, ZoneDistance], b: dict[str, ZoneDistance]) -> dict[str, ZoneDistance]:
    """Two audits of motions as one: per zone the closest of both, the violations and the
    points checked of both."""
    out = dict(a)
    for k, v in b.items():
        w = out.get(k)
        out[k] = v if w is None else ZoneDistance(
            min(w.min_distance_m, v.min_distance_m), max(w.margin_m, v.margin_m),
            w.violations + v.violations, w.points + v.points, max(w.capped_at_m, v.capped_at_m))
    return out
