"""What ``safelearn operate`` runs (OperateOptions) and the constants of its checks."""

from __future__ import annotations

from dataclasses import dataclass, replace

from ..deformation import Deformation
from ..errors import SafelearnError
from ..sim.faults import Fault

FORMAT = "safelearn-operate"
#: a task is certified again, before it runs, when the tracked correction has moved its
#: predicted tool point by more than this (m; the orientation by this over ORI_LEVER)
REISSUE_M = 2e-5
#: joint vectors this close (rad) are one place of the path (the retreat's loop erasure)
SAME_Q = 1e-6
#: the orientation's threshold of the same (rad)
REISSUE_RAD = 2e-5
#: each pose of the targeted campaign is read this many times (a bad reading then shows
#: against its twins, and each moves the fit a third as much)
READS = 3
#: readings at the ends of the motions between tasks (home, the tasks' first waypoints, via
#: points) whose deviations are the evidence such a motion is certified with (the last ones)
AWAY = 64
#: random joint vectors of the workspace box the model's error is measured at
EVAL_POSES = 500
KINDS = ("work", "transit", "retreat", "relearn")


@dataclass(frozen=True)
class OperateOptions:
    """What ``safelearn operate`` runs: ``cycles`` work cycles; the simulated arm's
    reading noise ``noise_mm`` (per position axis) and ``noise_rad`` (per rotation axis)
    and ``seed``; from cycle ``at_cycle`` on the arm is drifted
    by ``change`` (a jump); ``creep`` ((joint 0-5, rad per cycle), ...): that joint's
    encoder offset grows every cycle; ``faults`` rehearsed (CMD counts this run's
    movements); ``update``: absorb the readings of work (off: the correction changes only
    by the targeted campaigns)."""

    cycles: int
    noise_mm: float = 0.0
    noise_rad: float = 0.0
    seed: int = 0
    change: Deformation | None = None
    at_cycle: int | None = None
    creep: tuple[tuple[int, float], ...] = ()
    faults: tuple[Fault, ...] = ()
    update: bool = True

    def __post_init__(self) -> None:
        if self.cycles < 1:
            raise SafelearnError("--cycles must be at least 1")
        if (self.change is None) != (self.at_cycle is None):
            raise SafelearnError("--change and --at-cycle go together")
        if self.at_cycle is not None and not 0 <= self.at_cycle < self.cycles:
            raise SafelearnError(f"--at-cycle must be within 0-{self.cycles - 1}")
        for j, _ in self.creep:
            if not 0 <= j < 6:
                raise SafelearnError("--creep JOINT must be 1-6")

    def run(self, deformation: Deformation | None) -> dict:
        """What the journal's header holds of this run: a resume must be the same run."""
        return {"deformation": None if deformation is None else deformation.digest(),
                "change": None if self.change is None else self.change.digest(),
                "at_cycle": self.at_cycle, "creep": [[j, r] for j, r in self.creep],
                "noise_mm": self.noise_mm, "noise_rad": self.noise_rad, "seed": self.seed,
                "update": self.update,
                # the faults rehearsed, but a stall: the arm not answering is what a resume
                # waits past
                "faults": [[f.kind, f.at, [float(x) for x in f.value]] for f in self.faults
                           if f.kind != "stall"]}

    def drift_at(self, base: Deformation | None, cycle: int,
                 part: float = 0.0) -> Deformation | None:
        """The simulated arm's drift during ``cycle``, ``part`` (0-1) of the way through it
        (a creep grows steadily: by the task, not by the cycle)."""
        # change and at_cycle go together (__post_init__)
        d = (self.change if self.change is not None and self.at_cycle is not None
             and cycle >= self.at_cycle else base)
        t = cycle + part
        if not self.creep or t == 0:
            return d
        d = Deformation() if d is None else d
        offsets = d.joint_offsets.copy()
        for j, rate in self.creep:
            offsets[j] += rate * t
        return replace(d, joint_offsets=offsets)
