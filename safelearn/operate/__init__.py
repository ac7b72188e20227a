"""``safelearn operate``: months of normal work, relearning on-line (online.py).

Each work cycle starts and ends at home and runs the scene's card tasks in order, each only
on a valid certificate. Every reading (at each waypoint and at every point of a motion
between tasks) is checked, in this order, before the next command:

1. against the prior's envelope around the nominal model (the scene's monitor): outside,
   the arm is beyond what the mission allows for at all: a protective stop (exit 3);
2. the innovation (the reading less the tracked model's prediction, whitened by the noise
   model) against the gate (online.GATE): beyond it, the reading is not absorbed;
3. at a task's waypoint, against the certified prediction within the certificate's bound
   plus the reading's noise, never more than the task's tolerance leaves after that noise
   (tasks.Watch.of_task, the watch of ``simulate``): the noise is the detector's noise
   model's (at least the scene's declared sensor, at least what the campaign's readings
   showed) at its false-alarm rate; where one reading's noise leaves too little of the
   tolerance, the arm is read several times at rest there (no movement: a sensor sampled
   again, each reading journaled, each held to the others' mean first: one beyond what
   noise can do is a detection) and the mean is what is checked, 2-4 alike;
4. the CUSUM of the innovations against its calibrated threshold.

A reading that passes updates the tracked correction (unless ``--no-update``). One that
fails 2-4 is a *detection*: every certificate is withdrawn; the arm reads twice more where
it stands (the median of the three readings says how far off the model is there: one bad
reading does not decide it) and goes home: when the card is in a slot, out of it along the
shallower waypoints of the certified path it is on, then a motion home, each certified
with the certificate's bound plus that deviation (the card's own guides checked unless the
model, that far off, keeps it within the slot's play) and each reading held to it; where no
such motion is certified the arm stays where it is (a protective stop, exit 3). Then a
short targeted campaign runs: the probe's certified plan (RUN_DIR/probe/plan.json, far from
every obstacle, certified with the prior's bound), each pose read READS times, whose
readings fit the correction again (online.fit_correction: the repeats measure the noise, a
disagreeing reading or a lack of fit refuses it; the readings of its via points, checked by
the monitor like every reading, are not fitted: they may lie outside the grids the model
was learned on). When the fit explains them, every task is
certified again with the new correction (its own error term added, and twice the fit's
evidence: what the poses' mean readings show beyond their noise of a change the correction
does not explain, each against the probe's own reading of the pose before the change, so
that the model's own error at the probe's poses, in both, cancels) and the work goes on;
when it does not, the change is not an offset or a tool change: the tasks stay refused (a
full campaign, ``safelearn relearn``, is needed).

A task's certificate is also made again, before the task, when the tracked correction has
moved its predicted waypoints by more than REISSUE_M / REISSUE_RAD: a creeping drift is
followed by the commands, not only by the estimate. Motions between tasks are certified
with the task's bound plus twice the largest deviation of the last readings away from the
tasks' waypoints (the model's error there, seen), and every motion but a task's own path
(simulated with the task) is simulated on the real arm for contact.

The run journals every movement (OPS_DIR/journal.jsonl, fsync'ed) and resumes from it: the
readings journaled are replayed through the same logic (everything is a function of the
readings and the options), then the arm goes on. OPS_DIR/summary.json
(:class:`OperateSummary`), series.npz (per movement: the CUSUM statistic, the innovation's
size, the kind of movement) and operate.png (error and statistic against movements).
"""

from .controller import Operation, operate
from .options import (
    AWAY,
    EVAL_POSES,
    FORMAT,
    KINDS,
    READS,
    REISSUE_M,
    REISSUE_RAD,
    SAME_Q,
    OperateOptions,
)
from .summary import Detection, OperateSummary, report_md

__all__ = ["AWAY", "EVAL_POSES", "FORMAT", "KINDS", "READS", "REISSUE_M", "REISSUE_RAD",
           "SAME_Q", "Detection", "OperateOptions", "OperateSummary", "Operation", "operate",
           "report_md"]
