"""Readings aimed at the tasks: which of a campaign's readings to read again so that the
certificates' bounds at the card tasks shrink most.

The tasks' joints are known once the model is fitted (its IK of the tasks' waypoints); a
theta-grid reading i weighs a_i(q) there (its influence, ``TrigModel.influence``), and the
bound's term of noise and one bad reading (bounds.py) is the largest over the readings of
|a_i| l_i + k sigma sqrt(h + a_i^2 / (1 - h_i)): largest through the readings of large
weight and leverage. Reading such a knot again halves its weight and its share of the
noise, at the cost of a movement (back to a knot the plan already reached, along a
certified motion) and no new place. A campaign whose noise leaves a task's position bound
above its lateral tolerance reads again, in rounds of AIM_BATCH, the knots whose term is
largest at those tasks, each at most AIM_MOST times in all, AIM_BUDGET readings at most,
in an order that keeps each motion short (nearest next); a campaign whose bounds are
within the tolerances (no noise to speak of) reads nothing more.
"""

from __future__ import annotations

import numpy as np

from .bounds import error_bound, position_reading_terms
from .learners import DecomposedIK
from .records import Record
from .tasks import CardTask

AIM_BATCH = 20  # readings read again per round
AIM_MOST = 3  # readings of one knot in all
AIM_BUDGET = 60  # readings read again in one campaign at most
#: aim only where the noise (and one bad reading) is at least this share of the bound: a
#: bound made by truncation or a tool's lever is not shrunk by reading a knot again
NOISE_SHARE = 0.5


def short_tasks(model: DecomposedIK, tasks: list[CardTask], validation: list[Record],
                ) -> list[np.ndarray]:
    """The solved joints (k, 6) of the tasks whose position bound exceeds their lateral
    tolerance through noise (the term of noise and one bad reading at least NOISE_SHARE of
    it); tasks the model cannot solve are left to their certificates."""
    out = []
    for t in tasks:
        sol = model.solve(t.poses)
        if not np.all(sol.ok):
            continue
        b = error_bound(model, validation, sol.q)
        noise = b.terms.get("noise_and_reading_pos_m", 0.0)
        if np.isfinite(b.position) and b.position > t.lateral_tol and \
                noise >= NOISE_SHARE * b.position:
            out.append(sol.q)
    return out


def aimed_readings(model: DecomposedIK, records: list[Record], tasks: list[CardTask],
                   spent: int = 0) -> list[int]:
    """Indices into ``records`` (the fit's readings, in its numbering) of the theta-grid
    readings to read again now: the knots that weigh most at the tasks whose bound noise
    keeps above their tolerance, AIM_BATCH at most, none read AIM_MOST times already, and
    no more than AIM_BUDGET - ``spent`` (readings read again so far). [] when no task
    needs it (or the model's readings were not checked: it has no noise term)."""
    room = min(AIM_BATCH, AIM_BUDGET - spent)
    if room <= 0 or model.reading_loo_m is None or not tasks:
        return []
    validation = [r for r in records if r.role == "validation"]
    joints = short_tasks(model, tasks, validation)
    if not joints:
        return []
    # the model's theta knots are the theta readings in the order of their knots (fitting)
    rows = sorted((i for i, r in enumerate(records) if r.role == "theta"),
                  key=lambda i: records[i].knot)
    if len(rows) != len(model.knots_theta):
        return []
    per_task = []
    for q in joints:
        t = position_reading_terms(model, q)
        assert t is not None  # its readings were checked (reading_loo_m): a trig model's
        per_task.append(t)
    terms = np.vstack(per_task)  # (n, N)
    weight = terms.max(axis=0)  # each reading's term at its worst point of those tasks
    score: dict[int, float] = {}
    first: dict[int, int] = {}
    reads: dict[int, int] = {}
    for row, i in enumerate(rows):
        k = records[i].knot
        score[k] = max(score.get(k, 0.0), float(weight[row]))
        first.setdefault(k, i)
        reads[k] = reads.get(k, 0) + 1
    best = sorted((k for k in score if reads[k] < AIM_MOST), key=lambda k: -score[k])[:room]
    return nearest_order([first[k] for k in best], records)


def nearest_order(picks: list[int], records: list[Record]) -> list[int]:
    """The readings ``picks`` in the order that goes each time to the nearest one not yet
    visited (joint space, max-norm), from the first: short motions, fewer detours."""
    if not picks:
        return []
    todo, out = list(picks[1:]), [picks[0]]
    while todo:
        here = records[out[-1]].q
        nxt = min(todo, key=lambda i: float(np.abs(records[i].q - here).max()))
        todo.remove(nxt)
        out.append(nxt)
    return out
