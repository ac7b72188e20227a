"""IK speed and correctness for ``safelearn bench compare``: every solver timed the same
way, on one core, each solution checked by an FK that is not the solver's own.

Speed (the PUMA 560 with a 120 mm tool; the learned IK is trig degree 2 on 5 knots per
axis, relearned on the gear-error drift): batches (best of REPEATS runs for every
solver: the learned IK, the numpy closed form, pinocchio DLS, the direct 6-D PSOM), one
pose at a time (the median, p99 and worst latency over the poses, from the run of best
median; the peers of peers.py solve one pose per call), all pinned to one core.

Correctness: 0 false ``unreachable`` on CORRECT_POSES poses of the workspace (the true
arm's poses at joints drawn uniformly in it) for the nominal model and three relearned
drifts, every solution within 1e-3 mm of its target on the true arm (by peers.dh_fk, the
drifted DH written out); and poses beyond the reach still ``unreachable``.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import TypeVar, cast

import numpy as np

from ..analytic import analytic_ik
from ..deformation import Deformation, load_deformation, sample_deformation
from ..ik import pose_errors
from ..learners import DecomposedConfig, DecomposedLearner, nominal_ik
from ..learners.standard import StandardLearner
from ..pinocchio_model import PinocchioModel
from ..records import run_samples
from ..robot import Robot, load_robot
from ..sim.arm import SimulatedArm
from .dls import pinocchio_dls
from .peers import Peer, dh_fk, rtb_ik_lm, trac_ik

TOOL = np.array([0.0, 0.0, 0.12])
REPEATS = 3
BATCH = 10000
SINGLE_POSES = 1000
PEER_POSES = 1000
CORRECT_POSES = 100000
POS_LIMIT_MM = 1e-3
#: the targets (issue: fast single-pose IK)
SINGLE_MEDIAN_US = 150.0

_T = TypeVar("_T")


@contextmanager
def one_core() -> Iterator[None]:
    """Run the block on one core with one BLAS thread (both restored after): every solver
    gets the same machine."""
    from threadpoolctl import threadpool_limits

    before = os.sched_getaffinity(0)
    os.sched_setaffinity(0, {min(before)})
    limits = threadpool_limits(1)
    try:
        yield
    finally:
        limits.restore_original_limits()
        os.sched_setaffinity(0, before)


def _true_robot(robot: Robot, drift: Deformation | None,
                ) -> tuple[Robot, Callable[[np.ndarray], np.ndarray]]:
    """The drifted arm as a DH robot and its commanded-to-real joint map (for dh_fk)."""
    if drift is None:
        return robot, lambda q: q
    return SimulatedArm(robot, drift)._real, drift.real_joints


def _checked(robot: Robot, drift: Deformation | None, T: np.ndarray, q: np.ndarray,
             ok: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Position (mm) and orientation (rad) errors (k,) of the solutions q (n, 6) marked
    ok, on the true arm by the written-out DH product."""
    real, joints = _true_robot(robot, drift)
    return pose_errors(T[ok], dh_fk(real, joints(q[ok]))) if ok.any() else (np.zeros(0),) * 2


def _best_of(fn: Callable[[], _T], repeats: int = REPEATS) -> tuple[float, _T]:
    """Shortest wall time (s) of ``repeats`` runs of fn, and the last run's result."""
    best, out = np.inf, None
    for _ in range(repeats):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return best, cast(_T, out)  # repeats >= 1: fn's result


def _latencies(solve_one: Callable[[int], tuple[np.ndarray, bool]], n: int,
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-pose times (n,) s of solve_one(i) for i < n, in the run (of REPEATS) with the
    smallest median, and that run's solutions (n, 6) and solved flags (n,)."""
    best = None
    for _ in range(REPEATS):
        times, qs, oks = np.empty(n), np.empty((n, 6)), np.empty(n, dtype=bool)
        for i in range(n):
            t = time.perf_counter()
            qs[i], oks[i] = solve_one(i)
            times[i] = time.perf_counter() - t
        if best is None or np.median(times) < np.median(best[0]):
            best = (times, qs, oks)
    assert best is not None  # REPEATS >= 1 runs
    return best


def _row(name: str, kind: str, n: int, seconds: float | None, times: np.ndarray | None,
         errors: tuple[np.ndarray, np.ndarray], ok: np.ndarray) -> dict:
    """A table row: ``ok`` (n,) the solver's own verdict, ``errors`` the position (mm) and
    orientation (rad) errors of the ok solutions by the independent FK."""
    pos, ori = errors
    row = {"solver": name, "kind": kind, "poses": n, "ok": int(ok.sum()),
           "within_limit": int((pos <= POS_LIMIT_MM).sum()),
           "pos_max_mm": float(pos.max()) if pos.size else 0.0,
           "ori_max_rad": float(ori.max()) if ori.size else 0.0}
    if seconds is not None:
        row["queries_per_s"] = n / seconds
    if times is not None:
        row.update(median_us=float(np.median(times) * 1e6),
                   p99_us=float(np.percentile(times, 99) * 1e6),
                   max_us=float(times.max() * 1e6))
        row.setdefault("queries_per_s", n / float(times.sum()))
    return row


def speed(say: Callable[[str], None], quick: bool = False) -> dict:
    """Batch throughput and single-pose latency of every solver (see the module)."""
    robot = load_robot("puma560").replace(tool=TOOL.copy())
    drift = load_deformation("puma560_drift_transmission")
    arm = SimulatedArm(robot, drift)
    n_batch, n_single = (2000, 200) if quick else (BATCH, SINGLE_POSES)
    n_peer = 100 if quick else PEER_POSES
    q = np.random.default_rng(7).uniform(robot.ws_lower, robot.ws_upper, (n_batch, 6))
    T, T_nom = arm.true_pose(q), robot.fk(q)
    learner = DecomposedLearner(robot, DecomposedConfig(5, 5, "trig", 2))
    model = learner.fit(run_samples(arm, learner.samples()))
    direct = StandardLearner(robot, n=4)
    dmodel = direct.fit(run_samples(SimulatedArm(robot), direct.samples()))
    pm = PinocchioModel(robot)
    centre = (robot.ws_lower + robot.ws_upper) / 2
    rows = []
    with one_core():
        model.solve(T[:20])
        model.solve(T[:1])
        dt, sol = _best_of(lambda: model.solve(T))
        rows.append(_row("learned", "batch", n_batch, dt, None,
                         _checked(robot, drift, T, sol.q, sol.ok), sol.ok))
        dt, (qa, oka) = _best_of(lambda: analytic_ik(robot, T_nom))
        rows.append(_row("closed_form", "batch", n_batch, dt, None,
                         _checked(robot, None, T_nom, qa, oka), oka))
        n_dls = 60 if quick else 300
        dt, (qd, okd) = _best_of(lambda: pinocchio_dls(pm, T_nom[:n_dls], centre))
        rows.append(_row("pinocchio_dls", "batch", n_dls, dt, None,
                         _checked(robot, None, T_nom[:n_dls], qd, okd), okd))
        n_dir = 50 if quick else 200
        dt, ds = _best_of(lambda: dmodel.solve(T_nom[:n_dir]))
        rows.append(_row("direct_psom", "batch", n_dir, dt, None,
                         _checked(robot, None, T_nom[:n_dir], ds.q, ds.ok), ds.ok))
        say(f"  batch: learned {rows[0]['queries_per_s']:.0f}/s, closed form "
            f"{rows[1]['queries_per_s']:.0f}/s")

        def learned_one(i: int) -> tuple[np.ndarray, bool]:
            s = model.solve(T[i:i + 1])
            return s.q[0], bool(s.ok[0])

        def closed_one(i: int) -> tuple[np.ndarray, bool]:
            qq, ok = analytic_ik(robot, T_nom[i:i + 1])
            return qq[0], bool(ok[0])

        for name, fn, targets, d in (("learned", learned_one, T, drift),
                                     ("closed_form", closed_one, T_nom, None)):
            times, qs, oks = _latencies(fn, n_single)
            rows.append(_row(name, "single", n_single, None, times,
                             _checked(robot, d, targets[:n_single], qs, oks), oks))
        say(f"  one pose: learned median {rows[-2]['median_us']:.0f} us")
        missing = []
        rng = np.random.default_rng(11)
        near = q + rng.normal(0.0, 0.01, q.shape)
        for peer in (rtb_ik_lm(robot, "random"), rtb_ik_lm(robot, "near"), trac_ik(robot)):
            if isinstance(peer, str):
                missing.append(peer)
                say(f"  peer skipped: {peer}")
                continue
            rows.append(_peer_row(peer, robot, T_nom, near, n_peer))
            say(f"  {peer.name}: {rows[-1]['queries_per_s']:.0f}/s, median "
                f"{rows[-1]['median_us']:.0f} us, ok {rows[-1]['ok']}/{n_peer}")
    compiled = model._single is not None and model._single.uses_c
    return {"rows": rows, "missing_peers": missing, "targets": _targets(rows),
            "learned_path": "compiled (learners/_single.c)" if compiled else "Python"}


def _peer_row(peer: Peer, robot: Robot, T: np.ndarray, near: np.ndarray, n: int) -> dict:
    seeded = peer.name.endswith("_near")

    def one(i: int) -> tuple[np.ndarray, bool]:
        return peer.solve(T[i], near[i] if seeded else None)

    times, qs, oks = _latencies(one, n)
    return _row(peer.name, "single", n, None, times, _checked(robot, None, T[:n], qs, oks), oks)


def _targets(rows: list[dict]) -> dict:
    """The issue's figures, where the rows needed for them exist."""
    by = {(r["solver"], r["kind"]): r for r in rows}
    out = {}
    learned, closed = by.get(("learned", "batch")), by.get(("closed_form", "batch"))
    if learned and closed:
        out["batch_ge_half_closed_form"] = learned["queries_per_s"] >= 0.5 * closed[
            "queries_per_s"]
    one = by.get(("learned", "single"))
    if one:
        out["single_median_le_150us"] = one["median_us"] <= SINGLE_MEDIAN_US
    rtb = by.get(("rtb_ik_LM_random", "single"))
    if learned and rtb:
        out["batch_ge_2x_rtb_random"] = learned["queries_per_s"] >= 2 * rtb["queries_per_s"]
    if one and rtb:
        out["single_ge_rtb_random"] = one["median_us"] <= rtb["median_us"]
    return out


def correctness(say: Callable[[str], None], quick: bool = False) -> dict:
    """0 false unreachable and every solution within POS_LIMIT_MM (see the module)."""
    robot = load_robot("puma560").replace(tool=TOOL.copy())
    n = 3000 if quick else CORRECT_POSES
    drifts = [("nominal", None),
              ("geometric", load_deformation("puma560_drift_geometric")),
              ("transmission",
               load_deformation("puma560_drift_transmission")),
              ("random_seed_5", sample_deformation(np.random.default_rng(5), transmission=True,
                                                   tool=TOOL))]
    rows = []
    for name, drift in drifts:
        arm = SimulatedArm(robot, drift)
        if drift is None:
            model = nominal_ik(robot)
        else:
            learner = DecomposedLearner(robot, DecomposedConfig(5, 5, "trig", 2))
            model = learner.fit(run_samples(arm, learner.samples()))
        q = np.random.default_rng(100).uniform(robot.ws_lower, robot.ws_upper, (n, 6))
        T = arm.true_pose(q)
        t = time.perf_counter()
        sol = model.solve(T)
        dt = time.perf_counter() - t
        xstar = T[:, :3, 3] - T[:, :3, :3] @ model.v
        closed = model._from_closed_form(T, xstar)
        assert closed is not None  # the PUMA 560 has a closed form
        searched = int((~closed.ok).sum())
        real, joints = _true_robot(robot, drift)
        pos, ori = pose_errors(T[sol.ok], dh_fk(real, joints(sol.q[sol.ok])))
        # beyond the reach: the same orientations with the tool point 2 m from the base
        far = T[: n // 10].copy()
        far[:, :3, 3] *= 2.0 / np.linalg.norm(far[:, :3, 3], axis=1, keepdims=True)
        out = model.solve(far)
        rows.append({"model": name, "poses": n, "unreachable": int((~sol.ok).sum()),
                     "over_limit": int((pos > POS_LIMIT_MM).sum()),
                     "pos_mean_mm": float(pos.mean()), "pos_max_mm": float(pos.max()),
                     "ori_max_rad": float(ori.max()), "seconds": dt, "searched": searched,
                     "beyond_reach": len(far), "beyond_reach_ok": int(out.ok.sum())})
        say(f"  {name}: {rows[-1]['unreachable']} unreachable of {n}, worst "
            f"{rows[-1]['pos_max_mm']:.2g} mm, beyond reach ok {rows[-1]['beyond_reach_ok']}"
            f"/{len(far)}")
    return {"rows": rows,
            "zero_false_unreachable": all(r["unreachable"] == 0 for r in rows),
            "every_within_limit": all(r["over_limit"] == 0 for r in rows),
            "beyond_reach_refused": all(r["beyond_reach_ok"] == 0 for r in rows)}


def markdown(speed_result: dict, correct: dict) -> list[str]:
    """The sections of reports/benchmarks.md."""
    t = speed_result["targets"]
    lines = ["## IK speed (one core, every solver timed the same way)", "",
             "Batches: best of 3 runs. One pose at a time: per-pose latency over the poses "
             "(the run of best median of 3); the peers solve one pose per call. `ok`: what "
             "the solver says it solved; `within 1e-3 mm` and `worst mm`: of those, by an FK "
             "that is not the solver's own (a DH product written out; the true arm's for the "
             "learned IK).", "",
             "| solver | kind | poses | queries/s | median us | p99 us | max us | ok | "
             "within 1e-3 mm | worst mm |", "|---|---|---|---|---|---|---|---|---|---|"]
    for r in speed_result["rows"]:
        lines.append(f"| {r['solver']} | {r['kind']} | {r['poses']} | "
                     f"{r['queries_per_s']:.0f} | {_us(r, 'median_us')} | {_us(r, 'p99_us')} | "
                     f"{_us(r, 'max_us')} | {r['ok']} | {r['within_limit']} | "
                     f"{r['pos_max_mm']:.2g} |")
    lines += ["", f"The learned IK ran its {speed_result['learned_path']} path; poses it "
              "leaves go to the best-match search.", ""]
    lines += [f"- {k}: {'met' if v else '**MISSED**'}" for k, v in t.items()]
    lines += [f"- peer not run: {m}" for m in speed_result["missing_peers"]]
    lines += ["", "## IK correctness (false unreachable, every solution checked)", "",
              "`searched`: poses the closed-form start left to the best-match search.", "",
              "| model | poses | unreachable | over 1e-3 mm | pos mean mm | pos max mm | "
              "ori max rad | searched | s | beyond reach: ok of |",
              "|---|---|---|---|---|---|---|---|---|---|"]
    for r in correct["rows"]:
        lines.append(f"| {r['model']} | {r['poses']} | {r['unreachable']} | {r['over_limit']} "
                     f"| {r['pos_mean_mm']:.3g} | {r['pos_max_mm']:.3g} | "
                     f"{r['ori_max_rad']:.3g} | {r['searched']} | {r['seconds']:.1f} | "
                     f"{r['beyond_reach_ok']} of "
                     f"{r['beyond_reach']} |")
    lines += ["", f"- 0 false unreachable: {_met(correct['zero_false_unreachable'])}; every "
              f"solution within 1e-3 mm: {_met(correct['every_within_limit'])}; beyond the "
              f"reach refused: {_met(correct['beyond_reach_refused'])}", ""]
    return lines


def _met(ok: bool) -> str:
    return "met" if ok else "**MISSED**"


def _us(row: dict, key: str) -> str:
    return f"{row[key]:.0f}" if key in row else "-"
