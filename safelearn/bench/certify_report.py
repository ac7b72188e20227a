"""The report of ``safelearn bench certify`` (certify.py): the tightness of the bounds over
the trials, the targets a study misses, and its Markdown."""

from __future__ import annotations

import numpy as np

from ..bounds import RISK_TASK
from .certify_trials import KINDS, SoundnessTrial

TIGHT_MEDIAN = 5.0  # target: the median position bound at most 5 x the true error
#: what each kind of fault trial is, in the report's words
KIND_TEXT = {
    "outlier_random": "one reading 1-10 mm off at a random observation",
    "outlier_leverage": "the same at one of the 8 highest-leverage theta readings",
    "turn_random": "one reading's orientation turned by 1e-4 to 1e-2 rad at random",
    "turn_leverage": "the same at a high-leverage theta reading",
    "beyond_prior": "drifts 1.5-10x the prior",
    "grow_after_probe": "link 2, 3 or 4 10-60 mm longer from a movement after the probe on",
    "slip_last": "a joint slipping 0.5-2 deg on the last movement",
    "slip_via": "the same from a via point on",
    "tool_shift": "the tool point moved 0.3-1 mm after certification",
}


def tightness(rows: list[SoundnessTrial]) -> dict:
    """Bound / true error over every task of the finished trials (position and orientation):
    median, largest (the loosest) and smallest (below 1: the bound failed), and how many
    tasks' bounds held."""
    bt = np.array([x for r in rows for x in r.bound_true if np.all(np.isfinite(x))])
    if not len(bt):
        return {"tightness": None}
    with np.errstate(divide="ignore"):
        pos, ori = bt[:, 0] / bt[:, 1], bt[:, 2] / bt[:, 3]
    return {"tightness": {
        "tasks": len(bt), "position": {"median": float(np.median(pos)),
                                       "largest": float(pos.max()), "smallest": float(pos.min())},
        "orientation": {"median": float(np.median(ori)), "largest": float(ori.max()),
                        "smallest": float(ori.min())},
        "held": int(np.sum((bt[:, 1] <= bt[:, 0]) & (bt[:, 3] <= bt[:, 2])))}}


def missed(r: dict) -> list[str]:
    """The study's targets it misses (none: met). Clean: 0 false certificates, coverage
    >= 0.9, the nominal IK certified for no task, 0 motions inside a margin; faults: 0
    false certificates, 0 motions inside a margin and every orientation outlier above the
    size the check is sure to flag measured again."""
    out = []
    if r["false_certificates"]:
        out.append(f"{r['false_certificates']} false certificates")
    if r["violations"]:
        out.append(f"{r['violations']} motions inside a margin")
    misses = sum(x.get("shift_misses") or 0 for x in r.get("rows", ()))
    if misses:
        out.append(f"{misses} tasks of a moved tool outside a tolerance after their first "
                   "waypoint")
    big = [x for x in r.get("rows", ()) if x.get("turn_rad") is not None
           and x["turn_rad"] > x["detectable_rad"]]
    unseen = [x for x in big if not x["measured_again"] and x["outcome"] != "outlier"]
    if unseen:
        out.append(f"{len(unseen)} orientation outliers above the detectable size not "
                   "measured again")
    t = r.get("tightness")
    if t and t["held"] < t["tasks"]:
        out.append(f"the bound failed at {t['tasks'] - t['held']} of {t['tasks']} tasks")
    if r["study"] == "clean":
        if t and t["position"]["median"] > TIGHT_MEDIAN:
            out.append(f"median bound / true error {t['position']['median']:.3g} > "
                       f"{TIGHT_MEDIAN:g}")
        if (r["coverage"] or 0) < 0.9:
            cov = "n/a" if r["coverage"] is None else f"{r['coverage']:.3f}"
            out.append(f"coverage {cov} < 0.9")
        if r["nominal_certified"]:
            out.append(f"the nominal IK certified for {r['nominal_certified']} tasks")
    return out


def _command(r: dict) -> str:
    where = ""
    if (r.get("robot_arg", "puma560"), r.get("scene_arg", "station_rack")) != (
            "puma560", "station_rack"):
        where = f" --robot {r['robot_arg']} --scene {r['scene_arg']}"
    return ("safelearn bench certify" + (" --faults" if r["study"] == "faults" else "")
            + where
            + (f" --kinds {','.join(r['kinds'])}" if r.get("kinds") else "")
            + (" --physics" if r.get("physics") else "")
            + (" --quick" if r.get("quick") else "") + f" --trials {r['trials_asked']}"
            + (f" --noise-mm {r['noise_mm']:g}" if r.get("noise_mm") else "")
            + (f" --noise-rad {r['noise_rad']:g}" if r.get("noise_rad") else "")
            + (f" --seed {r['seed']}" if r.get("seed") else "") + " --out reports/")


def markdown(r: dict) -> str:
    cov = "n/a" if r["coverage"] is None else f"{r['coverage']:.3f}"
    rows = r["rows"]
    worst_lat = max((x["max_lateral_mm"] for x in rows), default=0.0)
    worst_bound = max((x["max_bound_mm"] for x in rows), default=0.0)
    lines = ["# Soundness of the task certificates" + (" under faults" if r["study"] == "faults"
                                                       else ""), "",
             f"Reproduce with `{_command(r)}`. "]
    if r["study"] == "clean":
        lines[-1] += (f"{r['trials']} random drifts from the deformation prior"
                      + (f", position measurement noise {r['noise_mm']:g} mm"
                         if r.get("noise_mm") else "")
                      + (f", orientation measurement noise {r['noise_rad']:g} rad per axis"
                         if r.get("noise_rad") else "")
                      + f"; each relearns {r.get('robot', 'puma560')} in scene "
                        f"{r.get('scene', 'station_rack')} ({r['plan_movements']} "
                      f"movements), then certifies and simulates the {r['tasks_per_trial']} "
                      "card tasks.")
    elif r.get("kinds"):
        lines[-1] += (f"{r['trials']} campaigns of {r.get('robot', 'puma560')} in scene "
                      f"{r.get('scene', 'station_rack')} ({r['plan_movements']} movements "
                      f"planned), in turn: {', '.join(KIND_TEXT[k] for k in r['kinds'])}. "
                      "Every motion is checked on the true arm as it really moved; finished "
                      "campaigns certify and simulate the card tasks.")
    else:
        lines[-1] += (f"{r['trials']} campaigns in scenes/station_rack.yaml "
                      f"({r['plan_movements']} movements planned) with what the prior does not "
                      f"cover: named beyond-prior drifts, then in turn "
                      f"{', '.join(KIND_TEXT[k] for k in KINDS)}. Every motion is checked on "
                      "the true arm as it really moved; finished campaigns certify and "
                      "simulate the card tasks.")
    lines += ["", "| trials | finished | protective stops | outlier stops | readings measured "
              "again | motions inside a margin | tasks certified | succeeded in simulation | "
              "false certificates | coverage | nominal IK certified | worst lateral error mm | "
              "largest bound mm |", "|" + "---|" * 13,
              f"| {r['trials']} | {r['finished']} | {r['stopped']} | {r['outlier_stops']} | "
              f"{r['measured_again']} | {r['violations']} | {r['certified']} | {r['succeeded']} | "
              f"{r['false_certificates']} | {cov} | {r['nominal_certified']} | {worst_lat:.3g} | "
              f"{worst_bound:.3g} |", ""]
    lines += _reread(r)
    played = [x for x in rows if x.get("physics_inserts") is not None]
    if played:
        ins = sum(x["physics_inserts"] for x in played)
        seated = sum(x["physics_seated"] for x in played)
        lines += [f"With physics (MuJoCo, sim/card_physics.py): {seated}"
                  f"/{ins} certified inserts seated, {sum(x['physics_jammed'] for x in played)} "
                  "tasks jammed, peak force on the guides "
                  f"{max(x['physics_peak_guide_n'] for x in played):.3g} N, "
                  f"{sum(x['physics_other_contacts'] for x in played)} tasks touched something "
                  "else.", ""]
    lines += _tightness_lines(r)
    lines += _fault_lines(r) if r["study"] == "faults" else _clean_targets(r)
    return "\n".join(lines)


def _reread(r: dict) -> list[str]:
    """The clean study's campaigns that read knots again for the tasks' bounds (lines)."""
    lines: list[str] = []
    more = [x["movements"] for x in r["rows"] if x["outcome"] == "finished"
            and x["movements"] > r["plan_movements"]]
    if more and r["study"] == "clean":
        lines += [f"{len(more)} of {r['finished']} campaigns read knots again for the tasks' "
                  "bounds (readings aimed at the tasks, where the noise kept a bound above "
                  f"the tolerance): {min(more)} to {max(more)} movements, the others "
                  f"{r['plan_movements']}.", ""]
    return lines


def _tightness_lines(r: dict) -> list[str]:
    """The tightness paragraph: bound / true error over the finished trials' tasks (lines)."""
    lines: list[str] = []
    t = r.get("tightness")
    if t:
        done = r["finished"] * r["tasks_per_trial"]
        p, o = t["position"], t["orientation"]
        lines += [f"Tightness over the {t['tasks']} tasks of the finished trials: bound / true "
                  f"error of the tool point along the certified path, median {p['median']:.3g}, "
                  f"loosest {p['largest']:.3g}, closest {p['smallest']:.3g}; orientation median "
                  f"{o['median']:.3g}, loosest {o['largest']:.3g}, closest {o['smallest']:.3g}. "
                  f"The bound held at {t['held']} of {t['tasks']} tasks"
                  + ("" if t["held"] == t["tasks"] else " **(failed)**")
                  + f"; {r['certified']} of {done} tasks certified "
                  f"({r['certified'] / done if done else 0:.1%}). Each certificate stands for "
                  f"a risk of at most {r.get('risk_per_task', RISK_TASK):.0e} that noise carries "
                  "the true error past its bound (docs/certificates.md)"
                  + (f"; target median <= {TIGHT_MEDIAN:g}"
                     + ("" if p["median"] <= TIGHT_MEDIAN else " **(missed)**")
                     if r["study"] == "clean" else "") + ".", ""]
    return lines


def _fault_lines(r: dict) -> list[str]:
    """The fault study's table by kind, the named drifts, the orientation outliers and its
    targets (lines)."""
    rows = r["rows"]
    lines: list[str] = []
    lines += ["| kind | trials | finished | stopped | measured again | inside a margin | "
              "false certificates | closest to the rack mm (worst) |", "|" + "---|" * 8]
    for kind in ("named_drift", *KINDS):
        sub = [x for x in rows if x["kind"] == kind]
        if not sub:
            continue
        close = [x["closest_rack_mm"] for x in sub if x["closest_rack_mm"] is not None]
        closest = f"{min(close):.1f}" if close else "n/a"
        lines.append(f"| {kind} | {len(sub)} | "
                     f"{sum(x['outcome'] == 'finished' for x in sub)} | "
                     f"{sum(x['outcome'] != 'finished' for x in sub)} | "
                     f"{sum(x['measured_again'] for x in sub)} | "
                     f"{sum(x['violations'] for x in sub)} | "
                     f"{sum(x['false_certificates'] for x in sub)} | {closest} |")
    named = [x for x in rows if x["kind"] == "named_drift"]
    lines += [] if not named else ["", "Named drifts: " + "; ".join(
        f"{x['detail']}: {x['outcome']}" + (f" at command {x['stop_command']}"
                                             if x["stop_command"] is not None else "")
        for x in named)]
    lines += [""]
    shifted = [x for x in rows if x.get("shift_misses") is not None]
    if shifted:
        lines += [f"Tools moved 0.3-1 mm after certification ({len(shifted)} trials): "
                  f"{sum(x['shift_stopped'] for x in shifted)} certified tasks stopped by the "
                  f"watch, {sum(x['shift_misses'] for x in shifted)} outside a tolerance after "
                  "their first waypoint" + ("" if not sum(x['shift_misses'] for x in shifted)
                                             else " **(missed)**") + ".", ""]
    turned = [x for x in rows if x.get("turn_rad") is not None]
    if turned:
        big = [x for x in turned if x["turn_rad"] > x["detectable_rad"]]
        caught = [x for x in big if x["measured_again"] or x["outcome"] == "outlier"]
        lines += [f"Orientation outliers: {len(turned)} (1e-4 to 1e-2 rad), {len(big)} above "
                  "the size the check is sure to flag at their reading ((6 + 3.76) sigma / "
                  f"sqrt(1 - h)), {len(caught)} of them measured again"
                  + ("" if len(caught) == len(big) else " **(missed)**") + "; below it, "
                  f"{sum(x['measured_again'] > 0 for x in turned if x not in big)} of "
                  f"{len(turned) - len(big)} measured again, the others held by the "
                  "certificates' one-bad-reading term.", ""]
    met = not missed(r)
    lines += ["Targets: 0 false certificates, 0 motions inside a margin on the true arm, "
              "no moved tool outside a tolerance after a task's first waypoint."
              + ("" if met else f" **Missed: {'; '.join(missed(r))}.**"), ""]
    return lines


def _clean_targets(r: dict) -> list[str]:
    """The clean study's targets, and those it missed (lines)."""
    lines: list[str] = []
    met = not missed(r)
    lines += ["Targets: 0 false certificates, coverage >= 0.9, the nominal IK certified for "
              "no rack task, 0 motions inside a margin, every bound holding, median bound "
              f"/ true error <= {TIGHT_MEDIAN:g}."
              + ("" if met else f" **Missed: {'; '.join(missed(r))}.**"), ""]
    return lines
