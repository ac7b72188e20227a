"""``safelearn report RUN_DIR --out REPORT_DIR``: report.html, report.md and report.json.

Every number shown is taken from report.json, which is assembled from the run's own
files: summary.json, the journal, the certificates (RUN_DIR/cert.json, written by
``safelearn certify RUN_DIR --scene S --out RUN_DIR/cert.json``) and, when present,
the task simulation (RUN_DIR/sim.json). Nothing is certified or simulated here.
"""

from __future__ import annotations

import base64
import html
import json
import re
import time
from pathlib import Path
from typing import Any

import numpy as np

from ..bounds import RISK_SIGMA
from ..campaign import read_journal
from ..certificates import CertificationResult, run_digests
from ..errors import InputError, SafelearnError
from ..fileio import Fields, load_json_object, write_atomic
from ..model_io import load_model
from ..region_map import certified_map, load_workspace
from ..rundir import (
    CERT,
    JOURNAL,
    PLAN,
    REPORT_HTML,
    REPORT_JSON,
    REPORT_MD,
    SIM,
    SUMMARY,
    WS,
    probe_dir,
)
from ..safety.scene import Scene, load_scene
from ..safety.traversal import load_plan
from ..tasks import SimulationResult, physics_counts
from .figures import error_figure, physics_figure, scene_figure, workspace_figure
from .interactive import scene_view, view_html, workspace_view

#: the benchmark curves of the error figure, in words
CURVES = {"decomposed": "decomposed, Local PSOM (the paper's setting, geometric drift)",
          "transmission_psom_residual": "decomposed, residual PSOM, with gear error",
          "transmission_trig2": "decomposed, trig basis of degree 2, with gear error"}

#: where the benchmark curves of the error figure are read by default: the source tree's
#: reports/ (an installed package has none: give ``reports``, or the report says they are
#: not drawn)
REPORTS_DIR = Path(__file__).resolve().parents[2] / "reports"


def _campaign(f: Fields) -> dict:
    p = f.sub("plan")
    left = f.sub("knots_left_out_or_filled")
    return {"movements": int(f.number("movements")), "observations": int(f.number(
        "observations")), "via_points": int(f.number("via_points")),
        "knots_total": int(p.number("knots_total")), "knots_unsafe": int(p.number(
            "knots_unsafe")),
        "knots_left_out_or_filled": {"theta": int(left.number("theta")),
                                     "nu": int(left.number("nu"))},
        "detours": int(p.number("detours")), "wrist_changes": int(p.number("wrist_changes")),
        "min_clearance_mm": p.number("min_clearance_m") * 1e3,
        "planning_s": p.number("planning_s")}


def learned_scene(run_dir: Path, summary: dict) -> Scene:
    """The scene a run was learned in: the file it records (when it is still there and
    unchanged), else the shipped scene of that name."""
    f = Fields(summary, run_dir / SUMMARY)
    recorded = summary.get("scene_file")
    if isinstance(recorded, str) and Path(recorded).is_file():
        scene = load_scene(recorded)
        if scene.digest == summary.get("scene_digest"):
            return scene
    try:
        return load_scene(f.string("scene"))
    except InputError as exc:
        raise SafelearnError(f"{run_dir}: the scene it was learned in ({f.string('scene')!r}"
                             f"{', ' + recorded if isinstance(recorded, str) else ''}) is not "
                             f"found or has changed ({exc}): give it with --scene") from None


def benchmark_curves(reports: Path | None) -> tuple[dict[str, list], dict[str, Any]]:
    """The error figure's benchmark curves (movements, mean position error mm) from the
    paper benchmark's tables in ``reports`` (default REPORTS_DIR), and where they came
    from: ``{"from": file}``, or ``{"from": None, "why": ...}`` when there are none (the
    report says so; it never drops them silently)."""
    tables = (REPORTS_DIR if reports is None else Path(reports)) / "paper_tables.json"
    if not tables.exists():
        return {}, {"from": None, "why": f"no {tables.name} in {tables.parent} (run "
                    "`safelearn bench paper`, or give the reports folder)"}
    t = load_json_object(tables)
    curves = {}
    for key, words in CURVES.items():
        if isinstance(t.get(key), list):
            curves[words] = [(r.get("total_movements", r["movements"]), r["pos_mean_mm"])
                             for r in t[key]]
    return curves, {"from": str(tables)}


def gather(run_dir: Path, scene: Scene | None = None,
           reports: Path | None = None) -> tuple[dict, dict, object]:
    """(the report's numbers, the figures as PNG bytes, the interactive 3-D view: a plotly
    Figure), in ``scene`` (default: the one the run was learned in), whose tool must be
    the model's; the benchmark curves from ``reports`` (:func:`benchmark_curves`)."""
    path = run_dir / SUMMARY
    summary = load_json_object(path)
    if "scene" not in summary:
        raise SafelearnError(f"{run_dir}: not a campaign run (no scene in summary.json)")
    f = Fields(summary, path)
    scene = scene or learned_scene(run_dir, summary)
    model = load_model(run_dir)
    scene.check_tool(model.robot.tool, f"the model in {run_dir}")
    robot = scene.mission_robot(model.robot)
    cert = None
    if (run_dir / CERT).exists():
        cert = CertificationResult.load(run_dir / CERT)
        if cert.digests:  # a certificate made for other files is not this run's
            cert.check_digests(run_digests(run_dir, scene, robot), f"{run_dir / CERT}")
        if cert.scene != scene.name or cert.robot != robot.name:
            raise InputError(run_dir / CERT, "scene", f"certifies {cert.robot!r} in scene "
                             f"{cert.scene!r}, but the run is {robot.name!r} in {scene.name!r}")
    ws = None
    if (run_dir / WS).exists():  # the region certificates, drawn as a map
        ws = load_workspace(run_dir / WS)
        ws.check_digests(run_digests(run_dir, scene, robot), f"{run_dir / WS}")
    sim = SimulationResult.load(run_dir / SIM) if (run_dir / SIM).exists() else None
    if sim is not None and sim.scene != scene.name:
        raise InputError(run_dir / SIM, "scene", f"simulates scene {sim.scene!r}, but the run "
                         f"is in {scene.name!r}")
    records = read_journal(run_dir / JOURNAL).records
    probe = probe_dir(run_dir) / JOURNAL  # the knots the probe read are the run's knots too
    if probe.exists():
        records = records + [r for r in read_journal(probe).records
                             if r.role in ("theta", "nu")]
    # each knot once (a theta knot read again is one knot), as the plan counts them
    once = {(r.role, r.knot): r.q for r in records if r.role in ("theta", "nu")}
    knots = np.array(list(once.values())).reshape(-1, 6)
    inserted = [c for c in (cert.of_model("learned") if cert else [])
                if c.task.startswith("insert") and len(c.q)]
    task_q = np.array([c.q[-1] for c in inserted]).reshape(-1, 6)
    check = f.sub("simulated_check")
    chk = {k: check.number(k) for k in ("pos_mean_mm", "ori_mean_rad", "pos_max_mm",
                                         "ori_max_rad")}
    chk.update({k: int(check.number(k, low=0)) for k in ("poses", "unreachable")})
    nominal = summary.get("nominal_check")
    if nominal is not None:
        nf = f.sub("nominal_check")
        for k in ("pos_mean_mm", "ori_mean_rad", "pos_max_mm", "ori_max_rad", "poses"):
            nf.number(k)
    numbers = {
        "run_dir": str(run_dir), "scene": scene.name, "robot": robot.name,
        "campaign": _campaign(f),
        "risk_zones_true_arm": summary.get("risk_zones_true_arm", {}),
        "others_true_arm": summary.get("others_true_arm", {}),
        "relearned": chk, "nominal": nominal,
        "certificates": [] if cert is None else [c.to_json() for c in cert.certificates],
        "certify_summary": None if cert is None else cert.summary.to_json(),
        "certify_note": None if cert is None else cert.note,
        "simulation": None if sim is None else sim.summary.to_json(),
        "simulation_results": None if sim is None else [r.to_json() for r in sim.results],
        "physics": None if sim is None or sim.physics is None else
        [p.to_json() for p in sim.physics],
        "physics_counts": None if sim is None or sim.physics is None else
        physics_counts(sim.physics),
        "workspace": None if ws is None else {"fractions": ws.fractions,
                                              "offset_mm": ws.offset_mm,
                                              "angle_deg": ws.angle_deg},
    }
    numbers["verdict"] = verdict(numbers, scene, summary,
                                 None if cert is None else cert.digests)
    for c in numbers["certificates"]:
        c.pop("q_rad")  # the joints are drawn, not tabled
    curves, numbers["benchmark_curves"] = benchmark_curves(reports)
    figs = {"scene": scene_figure(robot, scene, knots, task_q),
            "error": error_figure(curves, (numbers["campaign"]["movements"],
                                           chk["pos_mean_mm"]),
                                  nominal["pos_mean_mm"] if nominal else float("nan"))}
    if numbers["physics"]:
        figs["physics"] = physics_figure(numbers["physics"])
        for p in numbers["physics"]:
            p.pop("series")  # drawn, not tabled
    if ws is not None:
        maps = {m: certified_map(ws, m) for m in ws.cells}
        figs["workspace"] = workspace_figure(maps, ws.offset_mm, ws.angle_deg)
        numbers["workspace"]["map"] = {m: {"regions": names, "share": grid.tolist()}
                                       for m, (names, grid) in maps.items()}
    plan = load_plan(run_dir / PLAN) if (run_dir / PLAN).exists() else None
    view = scene_view(robot, scene, knots, task_q, plan, [c.task for c in inserted])
    return numbers, figs, view


def verdict(n: dict, scene: Scene, summary: dict, digests: dict | None) -> dict[str, Any]:
    """What a reviewer reads first: ``go`` (the learned IK may do the tasks it is certified
    for: some are, the campaign kept outside every margin on the simulated real arm, and a
    rehearsal, when there is one, found no false certificate), the go / no-go of each task
    with the first reason of a no-go, what was assumed (the prior, the margins, the
    tolerances, the probe's envelope) and the digests the certificates were made from."""
    learned = [c for c in n["certificates"] if c["model"] == "learned"]
    bad = [name for name, r in {**n["risk_zones_true_arm"], **n["others_true_arm"]}.items()
           if r.get("violations")]
    sim = n["simulation"]
    false = None if sim is None else int(sim.get("false_certificates", 0))
    probe = summary.get("probe") or {}
    return {
        "go": bool(any(c["status"] == "certified" for c in learned)) and not bad
        and not false,
        "certified": sum(c["status"] == "certified" for c in learned), "tasks": len(learned),
        "per_task": [{"task": c["task"], "go": c["status"] == "certified",
                      "why": c["reasons"][0] if c["reasons"] else ""} for c in learned],
        "inside_a_margin": bad, "false_certificates": false,
        "margin_mm": scene.margin * 1e3,
        "zone_margins_mm": {z.name: z.margin * 1e3 for z in scene.risk_zones},
        "tolerances": sorted({(c["figures"]["lateral_tol_mm"], c["figures"]["angular_tol_rad"])
                              for c in learned}),
        "probe_envelope_mm": probe.get("envelope_mm"), "digests": digests or {},
    }


def _verdict_md(n: dict) -> list[str]:
    """The report's first section: the verdict, then what it assumed and was made from."""
    v = n.get("verdict")
    if v is None or not v["tasks"]:
        return ["## Verdict", "", "**NOT CERTIFIED YET**: no certificate of this run's model "
                "(`safelearn certify`); nothing may go near the rack.", ""]
    word = "GO" if v["go"] else "NO-GO"
    why = []
    if not v["certified"]:
        why.append("no task is certified")
    if v["inside_a_margin"]:
        why.append(f"the simulated real arm came inside the margin of "
                   f"{', '.join(v['inside_a_margin'])} during the campaign")
    if v["false_certificates"]:
        why.append(f"{v['false_certificates']} certified tasks failed in rehearsal")
    lines = ["## Verdict", "",
             f"**{word}**: the learned IK is certified for {v['certified']} of {v['tasks']} "
             "card tasks" + (f" ({'; '.join(why)})" if why else
                             "; the campaign kept outside every margin on the simulated real "
                             "arm" + ("" if v["false_certificates"] is None else
                                      ", and the certified tasks, rehearsed, all held")) + ".", ""]
    nogo = [t for t in v["per_task"] if not t["go"]]
    if nogo:
        lines += ["| task | verdict | why |", "|---|---|---|"]
        lines += [f"| {t['task']} | no-go | {t['why']} |" for t in nogo]
        lines.append("")
    tol = "; ".join(f"lateral {a:g} mm, angular {b:g} rad" for a, b in v["tolerances"])
    zones = ", ".join(f"{z} {m:g} mm" for z, m in v["zone_margins_mm"].items())
    lines.append("Assumed: the scene's drift prior"
                 + ("" if v["probe_envelope_mm"] is None else
                    f"; after the probe, the campaign was planned and watched within "
                    f"{v['probe_envelope_mm']:.1f} mm of the robot it calibrated")
                 + f"; margins: {v['margin_mm']:g} mm everywhere" + (f", {zones}" if zones else "")
                 + f"; tolerances: {tol or '-'}.")
    if v["digests"]:
        lines += ["", "Made from (SHA-256): " + ", ".join(
            f"{k} `{d}`" for k, d in sorted(v["digests"].items())) + "."]
    lines += ["", "Columns below: *bound* is what the learned IK may be off by at the task "
              "(position mm, orientation rad), *tol* the task's tolerance, *surplus* the "
              "smallest clearance of the task's path beyond its margin plus the bound (mm), "
              "*risk* the chance the bound does not hold.", ""]
    return lines


def markdown(n: dict) -> str:
    c = n["campaign"]
    made = n.get("made") or {}
    lines = [f"# safelearn report: {n['robot']} in {n['scene']}", "",
             f"Run: `{n['run_dir']}`", ""]
    if made:
        lines += [f"Made {made['date']} by safelearn {made['version']}: `{made['command']}`", ""]
        libs = made.get("libraries") or {}
        if libs:
            lines += ["With " + ", ".join(f"{k} {v}" for k, v in libs.items()) + ".", ""]
    lines += _verdict_md(n)
    lines += ["## Campaign", "",
             "| movements | observations | via points | knots | knots still unsafe (after moving) "
             "| left out/filled (theta, nu) | detours | wrist changes | min clearance mm | "
             "campaign planning s |",
             "|---|---|---|---|---|---|---|---|---|---|",
             f"| {c['movements']} | {c['observations']} | {c['via_points']} | "
             f"{c['knots_total']} | {c['knots_unsafe']} | "
             f"{c['knots_left_out_or_filled']['theta']}, {c['knots_left_out_or_filled']['nu']} |"
             f" {c['detours']} | {c['wrist_changes']} | {c['min_clearance_mm']:.1f} | "
             f"{c['planning_s']:.1f} |", ""]
    for zone, r in n["risk_zones_true_arm"].items():
        lines.append(f"Closest the drifted arm came to risk zone **{zone}**: "
                     f"{r['min_distance_m'] * 1e3:.1f} mm (margin {r['margin_m'] * 1e3:.0f} mm, "
                     f"{r['violations']} violations over {r['points']} path points).")
    for name, r in n["others_true_arm"].items():
        what = "itself" if name == "self" else f"the {name}"
        lines.append(f"Closest it came to {what}: {r['min_distance_m'] * 1e3:.1f} mm (margin "
                     f"{r['margin_m'] * 1e3:.0f} mm, {r['violations']} violations).")
    rl, nm = n["relearned"], n["nominal"]
    lines += ["", "## Nominal against relearned IK (drifted arm, simulation)", "",
              "| model | pos mean mm | ori mean rad | pos max mm | ori max rad | poses |",
              "|---|---|---|---|---|---|"]
    for name, e in (("nominal", nm), ("relearned", rl)):
        if e:
            lines.append(f"| {name} | {e['pos_mean_mm']:.4g} | {e['ori_mean_rad']:.4g} | "
                         f"{e['pos_max_mm']:.4g} | {e['ori_max_rad']:.4g} | {e['poses']} |")
    bc = n.get("benchmark_curves") or {}
    lines += ["", f"The error figure's benchmark curves: from `{bc['from']}`." if bc.get("from")
              else f"The error figure has no benchmark curves: {bc.get('why', 'none given')}."]
    s = n["certify_summary"]
    if s is None:
        lines += ["", "## Certificates", "",
                  f"Not certified yet: `safelearn certify {n['run_dir']} --scene {n['scene']} "
                  f"--out {n['run_dir']}/{CERT}` writes the certificates this report shows."]
        return _simulation_md(n, lines)
    lines += ["", "## Certificates", "",
              f"Learned model: {s['learned_certified']}/{s['tasks']} certified; nominal model: "
              f"{s['nominal_certified']}/{s['tasks']} ({s['validation_moves']} validation "
              "movements)." + _risk_md(n["certificates"]), "",
              *([f"**Note**: {n['certify_note']}", ""] if n.get("certify_note") else []),
              "| task | model | status | bound mm | bound rad | tol mm | tol rad | surplus mm | "
              "risk | reasons |", "|---|---|---|---|---|---|---|---|---|---|"]
    for cert in n["certificates"]:
        f = cert["figures"]
        if cert["model"] == "nominal" and cert["status"] == "refused" and \
                not s["nominal_certified"]:
            continue  # every task refused for the nominal IK: one row below
        lines.append(f"| {cert['task']} | {cert['model']} | {cert['status']} | "
                     f"{f['bound_pos_mm']:.3g} | {f['bound_ori_rad']:.3g} | "
                     f"{f['lateral_tol_mm']:.3g} | {f['angular_tol_rad']:.3g} | "
                     f"{f['min_surplus_mm']:.3g} | {_risk(cert)} | "
                     f"{'; '.join(cert['reasons']) or '-'} |")
    nominal = [c for c in n["certificates"] if c["model"] == "nominal"]
    if nominal and not s["nominal_certified"]:
        b = [c["figures"]["bound_pos_mm"] for c in nominal]
        first = nominal[0]["reasons"][0] if nominal[0]["reasons"] else "-"
        lines.append(f"| all {len(nominal)} tasks | nominal | refused ({len(nominal)}) | "
                     f"{min(b):.3g} to {max(b):.3g} | - | - | - | - | - | e.g. {first} |")
    lines += _terms_md(n["certificates"])
    return _simulation_md(n, lines)


#: the terms of a learned certificate's bound (bounds.py, certificates.py), as the report
#: names them: (key in the figures' bound_terms, column), position (m) then orientation (rad)
POSITION_TERMS = (("noise_and_reading_pos_m", "noise and one bad reading"),
                  ("truncation_pos_m", "truncation"),
                  ("offset_reading_pos_m", "Delta-X's bad reading"),
                  ("orientation_lever_pos_m", "orientation through the tool"),
                  ("path_pos_m", "between waypoints"),
                  ("quantisation_pos_m", "encoder counts"))
ORIENTATION_TERMS = (("noise_ori_rad", "noise"),
                     ("undetected_reading_ori_rad", "one bad reading"),
                     ("truncation_ori_rad", "truncation"),
                     ("path_ori_rad", "between waypoints"),
                     ("quantisation_ori_rad", "encoder counts"))


def _terms_md(certificates: list[dict]) -> list[str]:
    """The learned model's bound at each task split into its terms (docs/certificates.md):
    two tables, position (mm) and orientation (rad), a column per term some task has; each
    term its largest along the path, the bound at most their sum."""
    learned = [c for c in certificates if c["model"] == "learned"
               and (c["figures"].get("bound_terms") or {})]
    if not learned:
        return []
    out = ["", "The learned IK's bound at each task, term by term (each term's model and "
           "assumption: docs/certificates.md): each term is its largest along the task's "
           "path, the bound the largest of their sum, so at most the terms' sum:"]
    for terms, unit, scale, key in ((POSITION_TERMS, "mm", 1e3, "bound_pos_mm"),
                                    (ORIENTATION_TERMS, "rad", 1.0, "bound_ori_rad")):
        cols = [(k, name) for k, name in terms
                if any(k in c["figures"]["bound_terms"] for c in learned)]
        out += ["", f"| task | {' | '.join(f'{name} {unit}' for _, name in cols)} | bound "
                f"{unit} |", "|---|" + "---|" * (len(cols) + 1)]
        for c in learned:
            t = c["figures"]["bound_terms"]
            cells = [f"{t[k] * scale:.3g}" if k in t else "-" for k, _ in cols]
            out.append(f"| {c['task']} | {' | '.join(cells)} | {c['figures'][key]:.3g} |")
    return out


def _risk(cert: dict) -> str:
    """A certified task's risk: the probability that noise carries its true error past
    its bound (bounds.py); '-' for a refused one."""
    r = cert["figures"].get("risk")
    return f"{r:.0e}" if cert["status"] == "certified" and r else "-"


def _risk_md(certificates: list[dict]) -> str:
    """What the certified tasks of the learned model stand for together (a union bound)."""
    risks = [c["figures"].get("risk") or 0.0 for c in certificates
             if c["model"] == "learned" and c["status"] == "certified"]
    if not risks or not all(risks):
        return ""
    return (f" Each certified task's bound fails with probability at most its risk (the "
            f"noise; docs/certificates.md); the {len(risks)} certified tasks together at "
            f"most {min(1.0, RISK_SIGMA + sum(r - RISK_SIGMA for r in risks)):.2g}.")


def _workspace_md(n: dict, lines: list[str]) -> None:
    w = n.get("workspace")
    if not w:
        return
    lines += ["", "## The rack's workspace (region certificates)", "",
              f"Every slot's insertion line, {w['offset_mm']:g} mm off in x and z and "
              f"{w['angle_deg']:g} deg about each tool axis, in cells (the map below).", "",
              "| IK | " + " | ".join(w["fractions"]["learned"]["zones"]) + " |",
              "|---|" + "---|" * len(w["fractions"]["learned"]["zones"])]
    for model, f in w["fractions"].items():
        lines.append(f"| {model} | " + " | ".join(f"{100 * v:.1f}% certified"
                                                 for v in f["zones"].values()) + " |")


def _simulation_md(n: dict, lines: list[str]) -> str:
    _workspace_md(n, lines)
    if n["simulation"]:
        sm = n["simulation"]
        worst = max((r["lateral_mm"] for r in n["simulation_results"]), default=float("nan"))
        lines += ["", "## Card tasks on the drifted arm (simulation)", "",
                  f"{sm['succeeded']}/{sm['tasks']} succeeded, {sm['false_certificates']} false "
                  f"certificates; worst lateral error {worst:.3g} mm.", "",
                  "| task | success | lateral mm | angular rad | card to guides mm |",
                  "|---|---|---|---|---|"]
        for r in n["simulation_results"]:
            lines.append(f"| {r['task']} | {'yes' if r['success'] else 'no'} | "
                         f"{r['lateral_mm']:.3g} | {r['angular_rad']:.3g} | "
                         f"{r['card_to_guides_min_mm']:.3g} |")
    if n.get("physics"):
        ph, c = n["physics"], n["physics_counts"]
        lines += ["", "## Card tasks with physics (MuJoCo, `simulate --physics`)", "",
                  f"{c['seated']}/{c['inserts']} cards seated, {c['jammed']} jammed; peak "
                  f"force on the guides {c['peak_guide_n']:.3g} N; {c['touched']} tasks "
                  "touched something else. The servoed arm followed each certified joint "
                  "path, the card held rigidly, with contact and friction (stand-in "
                  "dynamics: sim/physics.py).", "",
                  "| task | depth mm (asked) | guides peak N | guides mean N | other contacts "
                  "(steps) | state |", "|---|---|---|---|---|---|"]
        for p in ph:
            state = "jammed" if p["jammed"] else ("seated" if p["seated"] else "-")
            lines.append(f"| {p['task']} | {p['depth_mm']:.2f} ({p['depth_goal_mm']:.2f}) | "
                         f"{p['peak_guide_force_n']:.3g} | {p['mean_guide_force_n']:.3g} | "
                         f"{p['other_contact_steps']} | {state} |")
    return "\n".join(lines) + "\n"


def write_report(run_dir: str | Path, out: str | Path, scene: Scene | None = None,
                 command: str | None = None, reports: str | Path | None = None) -> Path:
    """report.html (the interactive 3-D view with plotly.js inlined, the figures, the
    tables with pass/fail colours), report.md and report.json in ``out``; ``command``:
    what made it, shown with the date and safelearn's version."""
    from .. import __version__
    from ..resources import library_versions

    run_dir, out = Path(run_dir), Path(out)
    numbers, figs, view = gather(run_dir, scene, None if reports is None else Path(reports))
    numbers["made"] = {"date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
                       "version": __version__, "libraries": library_versions(),
                       "command": command or f"safelearn report {run_dir} --out {out}"}
    md = markdown(numbers)
    out.mkdir(parents=True, exist_ok=True)
    write_atomic(out / REPORT_JSON, json.dumps(numbers, indent=1) + "\n")
    write_atomic(out / REPORT_MD, md)
    for name, png in figs.items():
        write_atomic(out / f"{name}.png", png)
    imgs = "".join(f'<figure><img alt="{k}" src="data:image/png;base64,'
                   f'{base64.b64encode(v).decode()}"/></figure>' for k, v in figs.items())
    body = _md_to_html(md)
    page = ("<!doctype html><html><head><meta charset='utf-8'><title>safelearn report</title>"
            "<style>body{font-family:sans-serif;max-width:1100px;margin:2em auto}"
            "table{border-collapse:collapse;font-size:12px}td,th{border:1px solid #ccc;"
            "padding:2px 6px}img{max-width:100%}td.pass{background:#d8f0d8}"
            "td.fail{background:#f6d3d3}b.verdict{padding:2px 8px;font-size:1.3em}"
            "b.pass{background:#d8f0d8}b.fail{background:#f6d3d3}</style></head><body>"
            f"{body}<h2>The scene in 3-D</h2>{view_html(view)}"
            + (f"<h2>The rack's workspace, certified</h2>"
               f"{view_html(workspace_view(numbers['workspace']['map']), False)}"
               if numbers.get("workspace") else "") +
            "<h2>Figures (for print)</h2>"
            f"{imgs}</body></html>\n")
    write_atomic(out / REPORT_HTML, page)
    return out / REPORT_HTML


PASS = {"certified", "yes", "success"}


def _verdict(cell: str) -> str:
    """A table cell's pass/fail class: certified or succeeded green, refused or failed red."""
    word = cell.split(" ")[0]
    if word in PASS:
        return ' class="pass"'
    return ' class="fail"' if word in ("refused", "no", "no-go", "FAILURE") else ""


def _md_to_html(md: str) -> str:
    """The small Markdown subset report.md uses: headings, tables, paragraphs."""
    out: list[str] = []
    table: list[str] = []

    def flush() -> None:
        if table:
            rows = [r for r in table if not set(r.replace("|", "").strip()) <= {"-"}]
            cells = [[html.escape(c.strip()) for c in r.strip("|").split("|")] for r in rows]
            head = "".join(f"<th>{c}</th>" for c in cells[0])
            body = "".join("<tr>" + "".join(f"<td{_verdict(c)}>{c}</td>" for c in r)
                           + "</tr>" for r in cells[1:])
            out.append(f"<table><tr>{head}</tr>{body}</table>")
            table.clear()

    for line in md.splitlines():
        if line.startswith("|"):
            table.append(line)
            continue
        flush()
        if line.startswith("#"):
            level = len(line) - len(line.lstrip("#"))
            out.append(f"<h{level}>{html.escape(line.lstrip('#').strip())}</h{level}>")
        elif line.strip():
            text = re.sub(r"`([^`]*)`", r"<code>\1</code>", html.escape(line))
            text = re.sub(r"[*][*]([^*]*)[*][*]", r"<b>\1</b>", text)
            text = re.sub(r"(?<![*\w])[*]([^*]+)[*](?![*\w])", r"<i>\1</i>", text)
            text = re.sub(r"^<b>(GO|NO-GO|NOT CERTIFIED YET)</b>",
                          lambda m: f'<b class="{"pass" if m.group(1) == "GO" else "fail"} '
                                    f'verdict">{m.group(1)}</b>', text)
            out.append(f"<p>{text}</p>")
    flush()
    return "\n".join(out)
