"""What the journal proves: how close the real (simulated, drifted) arm came to the risk zones.

Simulation only: it uses the true drift, which a real campaign does not know.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from ..deformation import Deformation
from ..fileio import JsonResult
from ..robot import Robot
from .collision import CAP, CollisionModel
from .scene import DriftPrior, Scene

NO_PRIOR = DriftPrior(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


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


def risk_zone_distances(robot: Robot, scene: Scene, deformation: Deformation | None,
                        commands: np.ndarray, step: float = 0.01) -> dict[str, ZoneDistance]:
    """Smallest distance (m, capped at CAP) from the real arm, tool and card to each risk
    zone along the executed motions, beside the zone's margin."""
    real = robot if deformation is None else deformation.apply(robot)
    path = executed_path(commands, step)
    q_real = path if deformation is None else deformation.real_joints(path)
    out = {}
    for zone in scene.risk_zones:
        only = replace(scene, obstacles=tuple(o for o in scene.obstacles
                                              if o.name in zone.obstacles),
                       margin=0.0, risk_zones=(), prior=NO_PRIOR)
        d = CollisionModel(real, only).clearance(q_real)
        out[zone.name] = ZoneDistance(min_distance_m=float(d.min()), margin_m=zone.margin,
                                      violations=int(np.sum(d < zone.margin)),
                                      points=len(path), capped_at_m=CAP)
    return out
