"""``safelearn bench paper``: the paper's Tables 1 and 2, then relearning a drifted PUMA.

Test poses: 400 joint vectors drawn uniformly in the paper's workspace (seeded);
errors as in docs/architecture.md (tool distance in mm, geodesic angle in rad), every
query counted. Writes reports/paper_tables.json (the design format: per method a
list of rows), reports/paper_targets.json (the targets on fresh drifts and the
IK speed), reports/paper_tables.md and reports/precision_vs_movements.png.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import TypedDict, Unpack

import numpy as np

from ..deformation import DRIFTS_DIR, Deformation, load_deformation, sample_deformation
from ..ik import ErrorStats, IKSolver
from ..learners import DecomposedConfig, DecomposedIK, DecomposedLearner, nominal_ik
from ..learners.standard import StandardLearner
from ..records import run_samples
from ..robot import Robot, load_robot
from ..sim.arm import SimulatedArm
from ..sim.evaluation import ErrorCheck, evaluate

#: the paper's Table 1 (standard) and Table 2 (decomposed): movements, pos mean/std mm,
#: ori mean/std rad
PAPER: dict[str, list[tuple[int, float, float, float, float]]] = {
    "standard": [(64, 591, 234, 2.145, 0.655), (729, 195, 132, 0.316, 0.253),
                 (4096, 38, 50, 0.138, 0.163)],
    "decomposed": [(54, 57.7, 27.2, 0.420, 0.255), (128, 9.7, 6.0, 0.158, 0.150),
                   (250, 3.0, 2.7, 0.068, 0.134), (432, 1.0, 0.8, 0.020, 0.029),
                   (686, 0.6, 1.0, 0.015, 0.032), (1024, 0.2, 0.2, 0.006, 0.028)],
}
N_POSES = 400
TOOL = (0.0, 0.0, 0.12)  # the gripper the drifted arms carry in the target experiments


class _Variant(TypedDict, total=False):
    """Keyword options of a DecomposedConfig beside its grids (those the experiments set)."""

    basis: str
    degree: int
    k: int
    residual: bool


class _Options(_Variant, total=False):
    """Keyword options of a DecomposedConfig, its grids too."""

    n_theta: int | tuple[int, int, int]
    n_nu: int | tuple[int, int, int]


class _RowLabel(TypedDict, total=False):
    """What a row of a table is labelled with: its knots per axis or its drift's seed."""

    knots_per_axis: int
    seed: int


class _RowExtra(_RowLabel, total=False):
    """The optional fields of a :class:`TableRow`."""

    extra_movements: int
    total_movements: int
    fit_s: float


#: the Local PSOM configuration for the residual target (<= 256 movements): knots where
#: the deviation varies most (joint 4 spans 280 deg; joint 1 is absorbed by the base-turned
#: deviation), sub-grid = whole grid
PSOM_RESIDUAL_256: _Options = {"n_theta": (4, 5, 5), "n_nu": (6, 5, 5), "basis": "psom", "k": 6,
                     "residual": True}

Say = Callable[[str], None]


@dataclass(frozen=True)
class TableRow(ErrorStats):
    """A row of paper_tables.json (design format plus the worst case): ``movements`` as
    the paper counts them (grid movements), the error statistics on the test poses,
    the unsolved queries and the speed; ``total_movements`` with the extra Delta-X /
    Omega^0 movements, the fit time and the row's knots per axis or drift seed."""

    movements: int = 0
    unreachable: int = 0
    queries_per_s: float = 0.0
    extra_movements: int | None = field(default=None, metadata={"omit_none": True})
    knots_per_axis: int | None = field(default=None, metadata={"omit_none": True})
    total_movements: int | None = field(default=None, metadata={"omit_none": True})
    fit_s: float | None = field(default=None, metadata={"omit_none": True})
    seed: int | None = field(default=None, metadata={"omit_none": True})

    @classmethod
    def of(  # type: ignore[override]  # a row of an evaluation, not of two error arrays
            cls, check: ErrorCheck, movements: int, **extra: Unpack[_RowExtra]) -> TableRow:
        stats = {f.name: getattr(check, f.name) for f in fields(ErrorStats)}
        return cls(**stats, movements=movements, unreachable=check.unreachable,
                   queries_per_s=check.queries_per_s, **extra)

    def to_json(self) -> dict:
        out = super().to_json()
        return {"movements": out.pop("movements"), **out}  # the design's first column


def decomposed_row(robot: Robot, drift: Deformation | None, cfg: DecomposedConfig,
                   q_test: np.ndarray, **extra: Unpack[_RowLabel]) -> tuple[dict, DecomposedIK]:
    arm = SimulatedArm(robot, drift)
    learner = DecomposedLearner(robot, cfg)
    t = time.perf_counter()
    model = learner.fit(run_samples(arm, learner.samples()))
    fit_s = time.perf_counter() - t
    grid = sum(s.role in ("theta", "nu") for s in learner.samples())
    row = TableRow.of(evaluate(model, arm, q_test), grid, extra_movements=arm.movements - grid,
                      total_movements=arm.movements, fit_s=fit_s, **extra)
    return row.to_json(), model


def standard_row(robot: Robot, n: int, q_test: np.ndarray) -> dict:
    arm = SimulatedArm(robot)
    learner = StandardLearner(robot, n=n)
    t = time.perf_counter()
    model = learner.fit(run_samples(arm, learner.samples()))
    fit_s = time.perf_counter() - t
    return TableRow.of(evaluate(model, arm, q_test), arm.movements, knots_per_axis=n,
                       total_movements=arm.movements, fit_s=fit_s).to_json()


def relearning_tables(robot: Robot, drift: Deformation, q_test: np.ndarray, say: Say,
                      label: str) -> dict[str, list[dict]]:
    arm = SimulatedArm(robot, drift)
    nominal = evaluate(nominal_ik(robot), arm, q_test)
    tables: dict[str, list[dict]] = {f"{label}_nominal": [TableRow.of(nominal, 0).to_json()]}
    variants: dict[str, _Variant] = {
        "psom": dict(basis="psom"), "psom_residual": dict(basis="psom", residual=True),
        "trig1": dict(basis="trig", degree=1), "trig2": dict(basis="trig", degree=2)}
    for name, kw in variants.items():
        rows = []
        for n in range(3, 9):
            if kw.get("degree", 1) == 2 and n < 5:
                continue
            row, _ = decomposed_row(robot, drift, DecomposedConfig(n, n, **kw), q_test,
                                    knots_per_axis=n)
            rows.append(row)
        tables[f"{label}_{name}"] = rows
        say(f"  {label} {name}: " + ", ".join(f"{r['total_movements']} mv {r['pos_mean_mm']:.3g}"
                                             f" mm" for r in rows))
    return tables


def targets(robot: Robot, q_test: np.ndarray, draws: int, say: Say) -> dict:
    """The issue's targets on fresh drifts (seeds 2000 + i, never used for tuning)."""
    experiments: dict[str, tuple[_Options, bool, dict[str, float]]] = {
        "trig_geometric_60": (dict(n_theta=3, n_nu=3, basis="trig", degree=1), False,
                              {"movements": 60, "pos_mean_mm": 1e-6, "ori_mean_rad": 1e-8}),
        "trig_transmission_256": (dict(n_theta=5, n_nu=5, basis="trig", degree=2), True,
                                  {"movements": 256, "pos_mean_mm": 1e-3, "ori_mean_rad": 1e-5}),
        "psom_residual_256": (PSOM_RESIDUAL_256, True,
                              {"movements": 256, "pos_mean_mm": 0.05, "ori_mean_rad": 5e-4}),
    }
    out = {}
    for name, (kw, transmission, target) in experiments.items():
        rows = []
        for i in range(draws):
            drift = sample_deformation(np.random.default_rng(2000 + i), transmission=transmission,
                                       tool=TOOL)
            row, _ = decomposed_row(robot, drift, DecomposedConfig(**kw), q_test, seed=2000 + i)
            rows.append(row)
        worst = {k: max(r[k] for r in rows) for k in ("pos_mean_mm", "ori_mean_rad",
                                                      "total_movements")}
        met = (worst["total_movements"] <= target["movements"]
               and worst["pos_mean_mm"] <= target["pos_mean_mm"]
               and worst["ori_mean_rad"] <= target["ori_mean_rad"])
        out[name] = {"config": {k: (list(v) if isinstance(v, tuple) else v)
                                for k, v in kw.items()},
                     "transmission": transmission, "target": target, "draws": rows,
                     "worst": worst, "met": met}
        say(f"  target {name}: worst over {draws} drifts {worst['pos_mean_mm']:.3g} mm, "
            f"{worst['ori_mean_rad']:.3g} rad, {worst['total_movements']} movements -> "
            f"{'met' if met else 'NOT met'}")
    return out


def speed(robot: Robot, say: Say, n: int = 10000, repeats: int = 3) -> dict:
    """Best-of-``repeats`` queries/s of batched IK, for both learners."""
    drift = load_deformation("puma560_drift_transmission")
    arm = SimulatedArm(robot, drift)
    q = np.random.default_rng(7).uniform(robot.ws_lower, robot.ws_upper, (n, 6))
    T = arm.true_pose(q)
    out = {}
    models = {"decomposed_trig2": DecomposedConfig(5, 5, "trig", 2),
              "decomposed_trig1": DecomposedConfig(3, 3, "trig", 1),
              "decomposed_psom_n6": DecomposedConfig(6, 6, "psom")}
    for name, cfg in models.items():
        learner = DecomposedLearner(robot, cfg)
        model = learner.fit(run_samples(arm, learner.samples()))
        model.solve(T[:20])  # build the seed tables
        out[name] = _rate(model, T, repeats)
    direct = StandardLearner(robot, n=4)
    dmodel = direct.fit(run_samples(SimulatedArm(robot), direct.samples()))
    out["direct_psom_n4"] = _rate(dmodel, T[:400], 1)
    say("  speed (queries/s): " + ", ".join(f"{k} {v:.0f}" for k, v in out.items()))
    return out


def _rate(model: IKSolver, T: np.ndarray, repeats: int) -> float:
    best = np.inf
    for _ in range(repeats):
        t = time.perf_counter()
        model.solve(T)
        best = min(best, time.perf_counter() - t)
    return len(T) / best


def run(out: Path, say: Say, quick: bool = False, draws: int = 10) -> dict:
    """The whole bench; ``quick`` shrinks it (fewer grids and draws) for tests."""
    out.mkdir(parents=True, exist_ok=True)
    robot = load_robot("puma560")
    q_test = np.random.default_rng(0).uniform(robot.ws_lower, robot.ws_upper, (N_POSES, 6))
    tables: dict[str, list[dict]] = {"standard": [], "decomposed": []}
    t0 = time.perf_counter()
    for n in ((2, 3) if quick else (2, 3, 4, 5)):
        tables["standard"].append(standard_row(robot, n, q_test))
        say(f"  standard n={n}: {tables['standard'][-1]['pos_mean_mm']:.3g} mm")
    for n in ((3, 4) if quick else range(3, 9)):
        cfg = DecomposedConfig(n, n, "psom", k=4, dx="three", orientation="paper5")
        row, _ = decomposed_row(robot, None, cfg, q_test, knots_per_axis=n)
        tables["decomposed"].append(row)
        say(f"  decomposed n={n}: {row['movements']} grid movements {row['pos_mean_mm']:.3g} mm")
    if not quick:
        for label, name in (("transmission", "puma560_drift_transmission.yaml"),
                            ("geometric", "puma560_drift_geometric.yaml")):
            tables.update(relearning_tables(robot, load_deformation(DRIFTS_DIR / name), q_test,
                                            say, label))
    tgt = targets(robot, q_test, 2 if quick else draws, say)
    spd = speed(robot, say, n=2000 if quick else 10000)
    extra = {"targets": tgt, "speed_queries_per_s": spd, "poses": N_POSES, "seed": 0,
             "bench_s": time.perf_counter() - t0}
    (out / "paper_tables.json").write_text(json.dumps(tables, indent=1) + "\n")
    (out / "paper_targets.json").write_text(json.dumps(extra, indent=1) + "\n")
    (out / "paper_tables.md").write_text(markdown(tables, extra))
    plot(tables, out / "precision_vs_movements.png")
    return {"tables": tables, **extra}


def _ratio(ours: float, paper: float) -> str:
    return f"{ours / paper:.2f}"


def markdown(tables: dict, extra: dict) -> str:
    """The report: ours beside the paper's values, then relearning, targets and speed."""
    lines = ["# The paper's tables, reproduced, and relearning a drifted PUMA 560", "",
             "Reproduce with `safelearn bench paper --out reports/` (or `make bench`). "
             f"{extra['poses']} test poses from joint vectors uniform in the paper's workspace "
             "(seed 0); position error in mm, orientation error (geodesic) in rad; every query "
             "counts.", ""]
    for method, title in (("standard", "Table 1: standard (direct 6-D Local PSOM)"),
                          ("decomposed", "Table 2: decomposition (Local PSOM, k = 4)")):
        lines += [f"## {title}", "",
                  "| movements | pos mean mm (paper) | ratio | pos std mm (paper) | ori mean rad "
                  "(paper) | ratio | ori std rad (paper) | unreachable | pos max mm | "
                  "ori max rad |", "|---|---|---|---|---|---|---|---|---|---|"]
        paper = {p[0]: p for p in PAPER[method]}
        for r in tables[method]:
            p = paper.get(r["movements"])
            extra_mv = r.get("extra_movements")
            mv = f"{r['movements']}" + (f" (+{extra_mv})" if extra_mv else "")
            if p:
                lines.append(f"| {mv} | {r['pos_mean_mm']:.3g} ({p[1]}) | "
                             f"{_ratio(r['pos_mean_mm'], p[1])} | {r['pos_std_mm']:.3g} ({p[2]}) |"
                             f" {r['ori_mean_rad']:.3g} ({p[3]}) | "
                             f"{_ratio(r['ori_mean_rad'], p[3])} | {r['ori_std_rad']:.3g} "
                             f"({p[4]}) | {r['unreachable']} | {r['pos_max_mm']:.3g} | "
                             f"{r['ori_max_rad']:.3g} |")
            else:
                lines.append(f"| {mv} | {r['pos_mean_mm']:.3g} (-) | - | {r['pos_std_mm']:.3g} |"
                             f" {r['ori_mean_rad']:.3g} (-) | - | {r['ori_std_rad']:.3g} | "
                             f"{r['unreachable']} | {r['pos_max_mm']:.3g} | "
                             f"{r['ori_max_rad']:.3g} |")
        lines.append("")
    lines += ["Movements of the decomposition are the grid movements as the paper counts them; "
              "(+3) are the extra Delta-X/Omega^0 movements the arm also makes.", ""]
    relearn = [k for k in tables if k not in ("standard", "decomposed")]
    if relearn:
        lines += ["## Relearning a drifted PUMA (decomposition, movements in all)", "",
                  "| drift / method | movements | pos mean mm | ori mean rad | unreachable | "
                  "pos max mm | ori max rad |", "|---|---|---|---|---|---|---|"]
        for k in relearn:
            for r in tables[k]:
                mv = r.get("total_movements", r["movements"])
                lines.append(f"| {k} | {mv} | {r['pos_mean_mm']:.3g} | {r['ori_mean_rad']:.3g} |"
                             f" {r['unreachable']} | {r['pos_max_mm']:.3g} | "
                             f"{r['ori_max_rad']:.3g} |")
        lines += ["", "`*_nominal`: the nominal model's own IK on that arm (no relearning).", ""]
    lines += ["## Targets on fresh drifts (sample_deformation seeds 2000+, never tuned on)", "",
              "| experiment | config | drifts | worst pos mean mm | worst ori mean rad | "
              "movements | target | met |", "|---|---|---|---|---|---|---|---|"]
    for name, t in extra["targets"].items():
        tg = t["target"]
        lines.append(f"| {name} | `{json.dumps(t['config'])}` | {len(t['draws'])} | "
                     f"{t['worst']['pos_mean_mm']:.3g} | {t['worst']['ori_mean_rad']:.3g} | "
                     f"{t['worst']['total_movements']} | <= {tg['pos_mean_mm']} mm, "
                     f"<= {tg['ori_mean_rad']} rad, <= {tg['movements']} mv | "
                     f"{'yes' if t['met'] else 'no'} |")
    lines += ["", "## IK speed (batched, best of 3, this machine)", "",
              "| model | queries/s |", "|---|---|"]
    lines += [f"| {k} | {v:.0f} |" for k, v in extra["speed_queries_per_s"].items()]
    return "\n".join(lines) + "\n"


def plot(tables: dict, path: Path) -> None:
    """Log-log error against movements, one line per method, the paper's points marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(15, 5.2))
    for key, rows in tables.items():
        rows = [r for r in rows if r.get("total_movements", r["movements"]) > 0]
        if not rows:
            continue
        mv = [r.get("total_movements", r["movements"]) for r in rows]
        for ax, col in zip(axes, ("pos_mean_mm", "ori_mean_rad"), strict=True):
            ax.plot(mv, [max(r[col], 1e-13) for r in rows], "o-", ms=3, label=key)
    for method, marker in (("standard", "s"), ("decomposed", "^")):
        mv = [p[0] for p in PAPER[method]]
        axes[0].plot(mv, [p[1] for p in PAPER[method]], marker, color="k", mfc="none", ms=9,
                     label=f"paper {method}")
        axes[1].plot(mv, [p[3] for p in PAPER[method]], marker, color="k", mfc="none", ms=9)
    for ax, label in zip(axes, ("mean position error (mm)", "mean orientation error (rad)"),
                         strict=True):
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("movements")
        ax.set_ylabel(label)
        ax.grid(True, which="both", alpha=0.3)
    handles, labels = axes[0].get_legend_handles_labels()
    axes[1].legend(handles, labels, fontsize=7, loc="center left", bbox_to_anchor=(1.02, 0.5))
    fig.suptitle("PUMA 560: precision against movements (400 test poses)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
