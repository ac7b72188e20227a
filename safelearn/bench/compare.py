"""``safelearn bench compare``: safelearn against what a user would pick instead.

1. Kinematic calibration (least-squares DH deltas, offsets and tool from M random
   movements, then the exact IK of the calibrated model) against the decomposed
   learners at equal movements, on a drift with and one without gear error, with
   position noise sigma in {0, 0.02, 0.1} mm; and the hybrid: calibrate from the
   decomposition's own observations, then learn the remaining deviation (residual
   over the calibrated model).
2. IK speed and correctness (speed.py): the learned IK in batches and one pose at a
   time against the closed form, pinocchio DLS, the direct PSOM and the C++ peers
   (peers.py), on one core; false unreachable on 100,000 poses of four models.
Writes reports/benchmarks.json ({"ik_speed": ..., "ik_correctness": ..., ...}),
reports/benchmarks.md and reports/calibration_vs_learning.png.
"""

from __future__ import annotations

import json
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..calibration import calibrate
from ..deformation import sample_deformation
from ..fileio import JsonResult
from ..ik import IKSolver
from ..learners import DecomposedConfig, DecomposedIK, DecomposedLearner, nominal_ik
from ..learners.standard import StandardIK, StandardLearner
from ..records import Record, Sample, run_samples
from ..robot import Robot, load_robot
from ..sim.arm import Noise, SimulatedArm
from ..sim.evaluation import evaluate
from . import speed
from .study import StudyOptions, check_journal, run_trials

TOOL = np.array([0.0, 0.0, 0.12])
SIGMAS_MM = (0.0, 0.02, 0.1)

Say = Callable[[str], None]


def _learn(robot: Robot, arm: SimulatedArm, cfg: DecomposedConfig,
           ) -> tuple[DecomposedLearner, list[Record]]:
    learner = DecomposedLearner(robot, cfg)
    records = run_samples(arm, learner.samples())
    return learner, records


@dataclass(frozen=True)
class MethodRow(JsonResult):
    """One method on one arm: movements it used, its IK's error (mean and worst) on the
    test poses and the unsolved queries."""

    method: str
    movements: int
    pos_mean_mm: float
    ori_mean_rad: float
    unreachable: int
    pos_max_mm: float
    ori_max_rad: float


@dataclass(frozen=True)
class ToolEstimateRow(JsonResult):
    """Delta-X estimated with ``dx`` (three observations or the whole nu-grid) under
    position noise ``sigma_mm``: the resulting IK error (mean and worst)."""

    sigma_mm: float
    dx: str
    movements: int
    pos_mean_mm: float
    ori_mean_rad: float
    pos_max_mm: float


@dataclass(frozen=True)
class ScaleRow(JsonResult):
    """Size, fit time and query time of a model against its movements (nominal PUMA)."""

    method: str
    movements: int
    knots: int
    model_bytes: int
    fit_s: float
    query_s: float
    pos_mean_mm: float
    pos_max_mm: float


def methods(robot: Robot, arm: SimulatedArm, q_test: np.ndarray, quick: bool) -> list[dict]:
    """Every method's error on one arm (rows of :class:`MethodRow`)."""
    rows = []

    def add(name: str, model: IKSolver, movements: int) -> None:
        e = evaluate(model, arm, q_test)
        rows.append(MethodRow(name, movements, e.pos_mean_mm, e.ori_mean_rad, e.unreachable,
                              e.pos_max_mm, e.ori_max_rad).to_json())

    rng = np.random.default_rng(11)
    for M in ((30, 131) if quick else (30, 57, 131, 253)):
        q = rng.uniform(robot.ws_lower, robot.ws_upper, (M, 6))
        recs = [Record.of(Sample("validation", i, x), arm.move(x)) for i, x in enumerate(q)]
        cal, _, _ = calibrate(robot, recs)
        add("calibration", nominal_ik(cal), M)
    grids = {"trig1": [(3, 1), (4, 1)], "trig2": [(5, 2)] + ([] if quick else [(6, 2)]),
             "psom_residual": [(n, 1) for n in ((4,) if quick else (3, 4, 5, 6))]}
    for name, runs in grids.items():
        for n, deg in runs:
            basis = "psom" if name.startswith("psom") else "trig"
            cfg = DecomposedConfig(n, n, basis, deg, residual=basis == "psom", dx="grid")
            learner, records = _learn(robot, arm, cfg)
            add(name, learner.fit(records), len(records))
            if name.startswith("trig"):
                # hybrid: calibrate from the same observations, learn what calibration misses
                cal, _, _ = calibrate(robot, [r for r in records])
                hyb = DecomposedLearner(cal, DecomposedConfig(n, n, "trig", deg, residual=True,
                                                              dx="grid"))
                add(f"hybrid_{name}", hyb.fit(records), len(records))
    return rows


def calibration_study(say: Say, quick: bool) -> dict:
    robot = load_robot("puma560").replace(tool=TOOL.copy())
    q_test = np.random.default_rng(0).uniform(robot.ws_lower, robot.ws_upper,
                                              (100 if quick else 300, 6))
    out = {}
    for drift_name, transmission in (("geometric", False), ("transmission", True)):
        drift = sample_deformation(np.random.default_rng(3000 + transmission),
                                   transmission=transmission, tool=TOOL)
        for sigma in ((0.0, 0.1) if quick else SIGMAS_MM):
            arm = SimulatedArm(robot, drift, Noise(position_mm=sigma),
                               rng=np.random.default_rng(7))
            rows = methods(robot, arm, q_test, quick)
            out[f"{drift_name}_sigma{sigma}"] = rows
            best = min(rows, key=lambda r: r["pos_mean_mm"])
            say(f"  {drift_name}, sigma {sigma} mm: best {best['method']} "
                f"{best['pos_mean_mm']:.3g} mm at {best['movements']} movements")
    return out


def tool_estimate_study(say: Say) -> dict:
    """Delta-X from the paper's three observations against a fit over every observation at
    theta0 (the whole nu-grid), under noise: trig degree 2 on 5 knots per axis."""
    robot = load_robot("puma560").replace(tool=TOOL.copy())
    drift = sample_deformation(np.random.default_rng(3001), transmission=True, tool=TOOL)
    q_test = np.random.default_rng(0).uniform(robot.ws_lower, robot.ws_upper, (300, 6))
    rows = []
    for sigma in (0.02, 0.1):
        for dx in ("three", "grid"):
            arm = SimulatedArm(robot, drift, Noise(position_mm=sigma),
                               rng=np.random.default_rng(7))
            learner, records = _learn(robot, arm, DecomposedConfig(5, 5, "trig", 2, dx=dx))
            e = evaluate(learner.fit(records), arm, q_test)
            rows.append(ToolEstimateRow(sigma, dx, len(records), e.pos_mean_mm, e.ori_mean_rad,
                                        e.pos_max_mm).to_json())
            say(f"  Delta-X {dx}, sigma {sigma} mm: {e.pos_mean_mm:.3g} mm (worst "
                f"{e.pos_max_mm:.3g})")
    return {"rows": rows}


def _nbytes(model: DecomposedIK | StandardIK) -> int:
    """Bytes of a model's arrays (what its model.npz holds)."""
    fns = ([model.psom] if isinstance(model, StandardIK)  # its method: "standard"
           else [model.f_learned, model.g_learned])
    return int(sum(a.nbytes for fn in fns for a in fn.to_arrays()[1].values()))


def scale_row(shared: dict, item: dict) -> dict:
    """One model of the scale study, as a study task: learn it on the nominal PUMA, time
    the fit and the queries, measure its error."""
    robot = load_robot("puma560")
    q_test = np.random.default_rng(0).uniform(robot.ws_lower, robot.ws_upper, (200, 6))
    n, method = int(item["n"]), item["method"]
    learner = (DecomposedLearner(robot, DecomposedConfig(n, n, "psom"))
               if method == "decomposed_psom" else StandardLearner(robot, n=n))
    arm = SimulatedArm(robot)
    t = time.perf_counter()
    records = run_samples(arm, learner.samples())
    model = learner.fit(records)
    fit_s = time.perf_counter() - t
    e = evaluate(model, arm, q_test[:int(item["queries"])])
    return ScaleRow(method, arm.movements, len(records), _nbytes(model), fit_s,
                    1.0 / e.queries_per_s, e.pos_mean_mm, e.pos_max_mm).to_json()


def scale(say: Say, quick: bool, study: StudyOptions | None = None,
          journal: Path | None = None) -> dict:
    """Memory, fit time and query time against the number of knots (nominal PUMA), and the
    movements each method needs for 1 mm and 0.1 mm (log-log interpolation). The models
    are the trials of a study: in this process unless ``study`` says otherwise (timings
    made on parallel workers share the machine's cores)."""
    study = study or StudyOptions(workers=1)
    items = [{"method": "decomposed_psom", "n": n, "queries": 200}
             for n in ((4, 8) if quick else (4, 6, 8, 10, 12, 14, 16))]
    items += [{"method": "direct_psom", "n": n, "queries": 20 if n >= 6 else 50}
              for n in ((3, 4) if quick else (3, 4, 5, 6, 7, 8))]
    items = [dict(it, trial=k) for k, it in enumerate(items)]
    with tempfile.TemporaryDirectory() as tmp:
        rows = run_trials(scale_row, {}, items, journal or Path(tmp) / "scale.trials.jsonl",
                          study, say, label="compare_scale",
                          line=lambda r: f"  scale {r['method']} {r['movements']} movements: "
                          f"{r['pos_mean_mm']:.3g} mm (worst {r['pos_max_mm']:.3g}), "
                          f"{r['model_bytes'] / 1e6:.2f} MB, fit {r['fit_s']:.1f} s")
    need = {}
    for m in ("decomposed_psom", "direct_psom"):
        pts = sorted((r["movements"], r["pos_mean_mm"]) for r in rows if r["method"] == m)
        for target in (1.0, 0.1):
            need[f"{m}_{target}mm"] = _interp_movements(pts, target)
    return {"rows": rows, "movements_needed": need, "ran_on": study.where()}


def _interp_movements(pts: list[tuple[int, float]], target: float) -> float | None:
    for (m0, e0), (m1, e1) in zip(pts[:-1], pts[1:], strict=True):
        if e0 >= target >= e1 and e0 > 0 and e1 > 0:
            f = (np.log(e0) - np.log(target)) / (np.log(e0) - np.log(e1))
            return float(np.exp(np.log(m0) + f * (np.log(m1) - np.log(m0))))
    return None


def run(out: Path, say: Say, quick: bool = False,
        study: StudyOptions | None = None) -> dict:
    """``study`` runs the scale study's models (by default in this process: its figures
    are timings; ``--workers``/``--scheduler`` given put them on Dask)."""
    out.mkdir(parents=True, exist_ok=True)
    if study is not None and study.resume:
        check_journal(out / "benchmarks_scale.trials.jsonl", "compare_scale")
    t0 = time.perf_counter()
    result: dict[str, Any] = {
        "ik_speed": speed.speed(say, quick),
        "ik_correctness": speed.correctness(say, quick),
        "calibration": calibration_study(say, quick),
        "tool_estimate": tool_estimate_study(say),
        "scale": scale(say, quick, study, out / "benchmarks_scale.trials.jsonl")}
    result["targets"] = {**result["ik_speed"]["targets"],
                         **{k: v for k, v in result["ik_correctness"].items() if k != "rows"}}
    result["bench_s"] = time.perf_counter() - t0
    (out / "benchmarks.json").write_text(json.dumps(result, indent=1) + "\n")
    (out / "benchmarks.md").write_text(markdown(result))
    plot(result["calibration"], out / "calibration_vs_learning.png")
    return result


def markdown(r: dict) -> str:
    lines = ["# safelearn against calibration, numerical, analytic and C++ IK", "",
             "Reproduce with `safelearn bench compare --out reports/` (the peers need "
             "`pip install -e '.[bench]'`, which `make bench` does).", ""]
    lines += speed.markdown(r["ik_speed"], r["ik_correctness"])
    lines += ["## Calibration against learning (mean position error mm, 300 test poses)", ""]
    for key, rows in r["calibration"].items():
        lines += [f"### {key}", "", "| method | movements | pos mean mm | ori mean rad | "
                  "pos max mm | ori max rad |", "|---|---|---|---|---|---|"]
        lines += [f"| {x['method']} | {x['movements']} | {x['pos_mean_mm']:.3g} | "
                  f"{x['ori_mean_rad']:.3g} | {_worst(x, 'pos_max_mm')} | "
                  f"{_worst(x, 'ori_max_rad')} |" for x in rows]
        best = min(rows, key=lambda x: x["pos_mean_mm"])
        lines += ["", f"Best: {best['method']} ({best['pos_mean_mm']:.3g} mm with "
                  f"{best['movements']} movements).", ""]
    lines += ["## The tool estimate under noise (trig degree 2, 5 knots per axis, gear error)", "",
              "| sigma mm | Delta-X from | movements | pos mean mm | in sigmas | pos max mm |",
              "|---|---|---|---|---|---|"]
    lines += [f"| {x['sigma_mm']} | {x['dx']} | {x['movements']} | {x['pos_mean_mm']:.3g} | "
              f"{x['pos_mean_mm'] / x['sigma_mm']:.2f} | {_worst(x, 'pos_max_mm')} |"
              for x in r["tool_estimate"]["rows"]]
    lines += ["", "`three`: the paper's three observations; `grid`: every observation at theta0 "
              "(the nu-grid), no extra movement. The default of a campaign is `grid`.", ""]
    sc = r["scale"]
    lines += ["## Scale (nominal PUMA, Local PSOM)", "",
              "| method | movements | model MB | fit s | query ms | pos mean mm | pos max mm |",
              "|---|---|---|---|---|---|---|"]
    lines += [f"| {x['method']} | {x['movements']} | {x['model_bytes'] / 1e6:.3g} | "
              f"{x['fit_s']:.2f} | {x['query_s'] * 1e3:.3g} | {x['pos_mean_mm']:.3g} | "
              f"{_worst(x, 'pos_max_mm')} |" for x in sc["rows"]]
    lines += ["", "Movements needed (log-log interpolation; none = not reached): "
              + ", ".join(f"{k}: {'none' if v is None else f'{v:.0f}'}"
                          for k, v in sc["movements_needed"].items()), ""]
    lines += ["Who wins where: calibration identifies a purely geometric drift from about 30 "
              "movements, fewer than any learner; it cannot represent gear (transmission) "
              "error and stalls at its floor there, where the trig basis of degree 2 and the "
              "hybrid win by orders of magnitude. With noise, more observations per "
              "coefficient win and every method approaches the noise floor.", ""]
    return "\n".join(lines)


def _worst(row: dict, key: str) -> str:
    return "-" if row.get(key) is None else f"{row[key]:.3g}"


def plot(cal: dict, path: Path) -> None:
    import matplotlib
    import matplotlib.ticker

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    keys = list(cal)
    drifts = sorted({k.split("_sigma")[0] for k in keys})
    sigmas = sorted({float(k.split("_sigma")[1]) for k in keys})
    fig, axes = plt.subplots(len(drifts), len(sigmas), figsize=(4.5 * len(sigmas),
                                                                 3.6 * len(drifts)),
                             squeeze=False)
    for i, d in enumerate(drifts):
        for j, s in enumerate(sigmas):
            ax = axes[i][j]
            rows = cal.get(f"{d}_sigma{s}", [])
            for m in sorted({r["method"] for r in rows}):
                pts = sorted((r["movements"], r["pos_mean_mm"]) for r in rows
                             if r["method"] == m)
                ax.plot(*zip(*pts, strict=True), "o-", ms=3, label=m)
            if s > 0:
                ax.axhline(s, color="k", ls=":", lw=0.8)
            ax.set_xscale("log")
            ax.set_yscale("log")
            ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
            ax.set_xticks([30, 100, 300])
            ax.set_xticklabels(["30", "100", "300"])
            ax.set_title(f"{d} drift, noise {s} mm (dotted: the noise)", fontsize=9)
            ax.set_xlabel("movements")
            ax.set_ylabel("mean position error (mm)")
            ax.grid(True, which="both", alpha=0.3)
    axes[0][0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
