"""Planning speed for ``safelearn bench plan``: every phase's time and collision work.

Cases: the campaign plan (``safelearn plan``, seed 0) of the PUMA 560 in the station, the
CAD station and the open scene, and of station_arm in its station; and the whole planning
of ``safelearn relearn`` in the station on the demo's drift (the probe's plan, the probe,
the campaign's plan), and the demo's wall-clock time in a process of its own. For each:
wall and CPU seconds per phase, the distance queries measured in C++ (coal), the
configurations evaluated, the segments certified (and answered again from memory), the
CPU time per query, and the plan's digest. With ``--baseline DIR`` (a source tree of
another safelearn, e.g. ``git worktree add /tmp/before REV``) the same campaign plans are
made by that code in a process of its own, in the same run: times and digests side by side.

The targets (issue: plan ten times faster): planning in the station <= 12 s in all, the
probe included; the demo <= 45 s; at most 10 us of planning CPU per distance query.
Timings are of this machine at the time of the run (2 cores, shared): the work counts are
what does not depend on it.
"""

from __future__ import annotations

import io
import json
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from ..progress import Progress, Tick

#: (name, robot, scene) of the campaign plans timed
CASES = (("station", "puma560", "station_rack"), ("station_cad", "puma560", "station_rack_cad"),
         ("open", "puma560", "open"), ("station_arm", "station_arm", "station_arm_rack"))
RELEARN_DRIFT = "puma560_drift_transmission"
PLAN_TARGET_S = 12.0
DEMO_TARGET_S = 45.0
US_PER_QUERY_TARGET = 10.0

#: run by ``--baseline``'s interpreter with the other code first on its path: the public
#: calls both codes have
_BASELINE = """
import json, sys, time
from safelearn.app.relearning import plan
from safelearn.relearn_options import RelearnOptions
from safelearn.robot import load_robot
from safelearn.safety.scene import load_scene
robot, scene = load_robot(sys.argv[1]), load_scene(sys.argv[2])
t, c = time.perf_counter(), time.process_time()
p = plan(robot, scene, RelearnOptions(seed=0))
print(json.dumps({"wall_s": time.perf_counter() - t, "cpu_s": time.process_time() - c,
                  "digest": p.digest(), "commands": len(p.commands),
                  "detours": p.summary.detours}))
"""


def _work() -> dict[str, int]:
    from ..safety.collision import TOTALS

    return dict(TOTALS)


class _Phases(Progress):
    """A Progress that shows nothing and keeps every phase's wall and CPU time and work."""

    def __init__(self) -> None:
        super().__init__(stream=io.StringIO(), tty=False)
        self.rows: list[dict[str, Any]] = []

    @contextmanager
    def phase(self, title: str, total: int | None = None,
              unit: str = "steps") -> Iterator[Tick]:
        t, c, w = time.perf_counter(), time.process_time(), _work()
        with super().phase(title, total, unit) as tick:
            yield tick
        self.rows.append(_measured(title, t, c, w))


def _measured(title: str, t: float, c: float, w: dict[str, int]) -> dict[str, Any]:
    now = _work()
    row: dict[str, Any] = {"phase": title, "wall_s": time.perf_counter() - t,
                           "cpu_s": time.process_time() - c}
    row.update({k: now[k] - w[k] for k in now})
    row["cpu_us_per_query"] = (row["cpu_s"] * 1e6 / row["distances"] if row["distances"]
                               else None)
    return row


def campaign_plan(robot_name: str, scene_name: str) -> dict[str, Any]:
    """``safelearn plan`` (seed 0) of ``robot_name`` in ``scene_name``: phases, totals,
    the plan's digest and figures."""
    from ..app.relearning import plan
    from ..relearn_options import RelearnOptions
    from ..robot import load_robot
    from ..safety.scene import load_scene

    robot, scene = load_robot(robot_name), load_scene(scene_name)
    phases = _Phases()
    t, c, w = time.perf_counter(), time.process_time(), _work()
    p = plan(robot, scene, RelearnOptions(seed=0), progress=phases)
    total = _measured("in all", t, c, w)
    return {"robot": robot_name, "scene": scene_name, "phases": phases.rows, "total": total,
            "digest": p.digest(), "commands": len(p.commands), "detours": p.summary.detours,
            "knots": p.summary.knots_total}


def relearn_planning() -> dict[str, Any]:
    """``safelearn relearn`` in the station on the demo's drift (no check poses): each
    phase, and the planning in all (the probe's plan, the probe, the campaign's plan)."""
    from ..app.relearning import relearn
    from ..deformation import load_deformation
    from ..relearn_options import RelearnOptions
    from ..resources import data_path
    from ..robot import load_robot
    from ..safety.scene import load_scene

    drift = load_deformation(data_path("drifts", f"{RELEARN_DRIFT}.yaml"))
    phases = _Phases()
    with tempfile.TemporaryDirectory() as tmp:
        t, c, w = time.perf_counter(), time.process_time(), _work()
        summary = relearn(load_robot("puma560"), drift, RelearnOptions(seed=0),
                          Path(tmp) / "run", scene=load_scene("station_rack"),
                          progress=phases, n_check=0)
        total = _measured("in all", t, c, w)
        digest = json.loads((Path(tmp) / "run" / "plan.json").read_text())["digest"]
    planning = [r for r in phases.rows if r["phase"].startswith(("planning", "probe"))]
    return {"phases": phases.rows, "total": total, "planning_s": summary.plan_s,
            "planning_phases_s": sum(r["wall_s"] for r in planning),
            "movements": summary.movements, "digest": digest}


def demo_seconds() -> float:
    """``safelearn demo`` in a process of its own, wall-clock seconds."""
    with tempfile.TemporaryDirectory() as tmp:
        t = time.perf_counter()
        subprocess.run([sys.executable, "-m", "safelearn", "demo", "--out",
                        str(Path(tmp) / "demo")], check=True, capture_output=True)
        return time.perf_counter() - t


def baseline(source: Path, robot_name: str, scene_name: str) -> dict[str, Any]:
    """The campaign plan made by the safelearn in ``source`` (a process of its own)."""
    env = dict(os.environ, PYTHONPATH=str(source))  # run in ``source``: its code comes first
    done = subprocess.run([sys.executable, "-c", _BASELINE, robot_name, scene_name], env=env,
                          cwd=source, check=True, capture_output=True, text=True)
    return json.loads(done.stdout.strip().splitlines()[-1])


def run(out: Path, say: Callable[[str], None], quick: bool = False,
        baseline_dir: Path | None = None) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    cases = [c for c in CASES if c[0] == "open"] if quick else CASES
    result: dict[str, Any] = {"plans": {}, "baseline": {}, "source": str(baseline_dir or "")}
    for name, robot_name, scene_name in cases:
        say(f"  plan: {robot_name} in {scene_name} ...")
        r = campaign_plan(robot_name, scene_name)
        result["plans"][name] = r
        say(f"    {r['total']['wall_s']:.1f} s, {r['total']['distances']} distance queries, "
            f"{r['commands']} commands, {r['detours']} detours")
        if baseline_dir is not None:
            b = baseline(baseline_dir, robot_name, scene_name)
            result["baseline"][name] = b
            say(f"    the baseline: {b['wall_s']:.1f} s, {b['commands']} commands, "
                f"{b['detours']} detours, {'the same' if b['digest'] == r['digest'] else 'another'}"
                " plan")
    if not quick:
        say("  relearn in the station (planning: probe and campaign) ...")
        result["relearn"] = relearn_planning()
        say(f"    planning {result['relearn']['planning_s']:.1f} s")
        say("  safelearn demo ...")
        result["demo_s"] = demo_seconds()
        say(f"    {result['demo_s']:.1f} s")
    (out / "plan.json").write_text(json.dumps(result, indent=1) + "\n")
    (out / "plan.md").write_text(markdown(result))
    return result


def _verdict(value: float, target: float) -> str:
    return f"{value:.1f} (target <= {target:g}: {'met' if value <= target else 'MISSED'})"


def markdown(r: dict[str, Any]) -> str:
    lines = ["# Planning speed (`safelearn bench plan`)", "",
             "Campaign plans with seed 0 (`safelearn plan`), each phase's wall and CPU time "
             "and the collision work: distance queries measured in C++ (coal), "
             "configurations evaluated, segments certified (and answered again from "
             "memory). Timings are of this machine at the time of the run (2 cores, "
             "shared); the counts do not depend on it.", ""]
    for name, p in r["plans"].items():
        t = p["total"]
        lines += [f"## {p['robot']} in {p['scene']}", "",
                  f"{p['knots']} knots, {p['commands']} commands, {p['detours']} detours; "
                  f"digest `{p['digest'][:16]}`", "",
                  "| phase | wall s | CPU s | distance queries | configurations | segments "
                  "(remembered) | CPU us per query |", "|---|---|---|---|---|---|---|"]
        for row in p["phases"] + [t]:
            per = row["cpu_us_per_query"]
            lines.append(f"| {row['phase']} | {row['wall_s']:.2f} | {row['cpu_s']:.2f} | "
                         f"{row['distances']} | {row['configurations']} | {row['segments']} "
                         f"({row['remembered']}) | {'' if per is None else f'{per:.1f}'} |")
        per = t["cpu_us_per_query"]
        if per is not None:
            lines += ["", f"CPU per distance query in all: {_verdict(per, US_PER_QUERY_TARGET)}"
                      " us"]
        b = r["baseline"].get(name)
        if b:
            same = "the same plan (digest equal)" if b["digest"] == p["digest"] else (
                f"another plan ({b['commands']} commands, {b['detours']} detours, digest "
                f"`{b['digest'][:16]}`)")
            lines += ["", f"The baseline ({r['source']}): {b['wall_s']:.1f} s wall, "
                          f"{b['cpu_s']:.1f} s CPU: {same}; this code is "
                          f"{b['wall_s'] / max(t['wall_s'], 1e-9):.1f} times as fast."]
        lines.append("")
    if "relearn" in r:
        rl = r["relearn"]
        lines += ["## `safelearn relearn` in the station (the demo's drift)", "",
                  "| phase | wall s | CPU s | distance queries |", "|---|---|---|---|"]
        lines += [f"| {row['phase']} | {row['wall_s']:.2f} | {row['cpu_s']:.2f} | "
                  f"{row['distances']} |" for row in rl["phases"] + [rl["total"]]]
        lines += ["", f"Planning in all (the probe's plan, the probe, the campaign's plan): "
                      f"{_verdict(rl['planning_s'], PLAN_TARGET_S)} s", ""]
    if "demo_s" in r:
        lines += [f"`safelearn demo` (a process of its own): {_verdict(r['demo_s'], DEMO_TARGET_S)}"
                  " s", ""]
    lines += ["Reproduce with `safelearn bench plan --out reports/` (and `--baseline DIR` for "
              "another code's plans side by side).", ""]
    return "\n".join(lines)
