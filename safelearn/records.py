"""Planned learning movements (samples) and what the arm showed at them (records)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .arm import Arm, Observation

#: roles of a learning movement
ROLES = ("theta", "nu", "omega0", "dx", "direct", "validation", "probe")
#: the role of a reading that is no learning observation (a via point's, a motion's back
#: onto the plan, where the arm rested): journaled and checked against the learned model
VIA = "via"


@dataclass(frozen=True, eq=False)
class Sample:
    """One planned learning movement: ``role`` (see ROLES), ``knot`` index in its grid
    (-1 for the extra movements), commanded joints ``q`` (6,) rad."""

    role: str
    knot: int
    q: np.ndarray


@dataclass(frozen=True, eq=False)
class Record:
    """A sample and its observation: tool ``position`` (3,) m, ``rotation`` (3, 3)."""

    role: str
    knot: int
    q: np.ndarray
    position: np.ndarray
    rotation: np.ndarray

    @classmethod
    def of(cls, sample: Sample, obs: Observation) -> Record:
        return cls(sample.role, sample.knot, obs.q.copy(), obs.position.copy(),
                   obs.rotation.copy())


def run_samples(arm: Arm, samples: list[Sample]) -> list[Record]:
    """Move ``arm`` through ``samples`` in order (free space: no collision model)."""
    return [Record.of(s, arm.move(s.q)) for s in samples]


def stack(records: list[Record]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """q (n, 6), positions (n, 3), rotations (n, 3, 3) of records."""
    if not records:
        return np.zeros((0, 6)), np.zeros((0, 3)), np.zeros((0, 3, 3))
    return (np.array([r.q for r in records]), np.array([r.position for r in records]),
            np.array([r.rotation for r in records]))
