"""``safelearn bench physics``: where a card seats, by physics, beside the certified bounds.

The demo's mission relearns (the PUMA in scenes/station_rack.yaml, the transmission drift,
``--seed``; ``--quick``: the geometric drift on a degree-1 campaign) and its card tasks are
certified. Then, in MuJoCo (sim/card_physics.py: servoed arm, the card held rigidly,
contact and friction with the guides):

- every certified task is played along its certified joints, and every task along the
  nominal IK's joints (what the arm did before it relearned);
- for SLOTS slots, the insertion along the drifted arm's exact joints for the task's poses
  offset by ``lateral`` mm along the card's thickness axis (tool x) and turned by
  ``angle`` mrad about its height axis (tool y, which swings its front edge sideways): a
  grid of offsets, each seated, short or jammed, with its peak force on the guides.

The claim checked: every offset inside the learned certificate's bound (|lateral| <= its
position bound, |angle| <= its orientation bound) seats; the scene's own tolerances
(lateral 0.5 mm, angular 5.6 mrad, and their sum through the card's lever within the
clearance) are drawn beside what physics says seats, and where they admit offsets that
physics jams the report says so. Writes reports/physics.json, physics.md and physics.png.
"""

from __future__ import annotations

import json
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from .. import app
from ..deformation import Deformation, load_deformation
from ..learners import DecomposedConfig
from ..learners.nominal import nominal_ik
from ..planning import RelearnOptions, make_plan
from ..resources import data_path
from ..robot import Robot, load_robot
from ..safety.scene import load_scene
from ..sim.card_physics import exact_joints, play_task
from ..sim.physics import (
    CONTACT_TIME,
    FRICTION,
    LINK_INERTIA,
    SERVO_KP,
    TORQUE_LIMIT,
    PhysicsWorld,
)
from ..tasks import CardPhysics, CardTask, card_lever, card_tasks, physics_counts

SLOTS = (2, 5)  # the slots whose seating region is swept
LATERAL_MM = np.linspace(-1.2, 1.2, 13)
ANGLE_MRAD = np.linspace(-12.0, 12.0, 9)


def _offset(T: np.ndarray, lateral: float, angle: float) -> np.ndarray:
    """Poses (k, 4, 4) moved by ``lateral`` m along their x axis and turned by ``angle`` rad
    about their y axis, at the tool point."""
    D = np.eye(4)
    D[:3, :3] = Rotation.from_rotvec([0.0, angle, 0.0]).as_matrix()
    D[0, 3] = lateral
    return T @ D


def run(out: Path, say: Callable[[str], None], quick: bool = False, seed: int = 0) -> dict:
    """The benchmark of the module docstring -> its figures (also written under ``out``)."""
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    robot = load_robot("puma560")
    scene = load_scene("station_rack")
    mrobot = scene.mission_robot(robot)
    name = "puma560_drift_geometric" if quick else "puma560_drift_transmission"
    drift = load_deformation(data_path("drifts", f"{name}.yaml"))
    lateral, angle = (LATERAL_MM[::3], ANGLE_MRAD[::4]) if quick else (LATERAL_MM, ANGLE_MRAD)
    slots = SLOTS[:1] if quick else SLOTS
    with tempfile.TemporaryDirectory() as tmp:
        run_dir = Path(tmp) / "run"
        say("  relearning as the demo does" + (" (quick: degree 1)" if quick else "") + " ...")
        if quick:
            cfg = DecomposedConfig(4, 4, "trig", 1)
            plan, _ = make_plan(robot, scene, cfg, seed=seed)
            plan.save(Path(tmp) / "plan.json")
            app.relearn(robot, drift, RelearnOptions(basis="trig", degree=1, knots=4, seed=seed),
                        run_dir, scene=scene, plan_path=Path(tmp) / "plan.json", n_check=0)
        else:
            app.relearn(robot, drift, RelearnOptions(seed=seed), run_dir, scene=scene,
                        n_check=0)
        say("  certifying the card tasks ...")
        cert = app.certify(run_dir, scene)
    t_learn = time.perf_counter() - t0
    world = PhysicsWorld(mrobot, scene, drift)
    tasks = card_tasks(scene)
    learned = {c.task: c for c in cert.of_model("learned")}
    nominal = nominal_ik(mrobot)
    say("  playing every task with physics: the certified joints, the nominal IK's ...")
    played: list[dict[str, Any]] = []
    mine_all, old_all = [], []
    for t in tasks:
        c = learned[t.name]
        mine = play_task(world, t, c.q) if c.certified else None
        old = play_task(world, t, nominal.solve(t.poses, q0=mrobot.home).q)
        mine_all += [] if mine is None else [mine]
        old_all.append(old)
        played.append({"task": t.name, "kind": t.kind, "certified": bool(c.certified),
                       "bound_pos_mm": c.figures.bound_pos_mm,
                       "bound_ori_rad": c.figures.bound_ori_rad,
                       "learned": None if mine is None else _row(mine),
                       "nominal": _row(old)})
    mc, nc = physics_counts(mine_all), physics_counts(old_all)
    lever = card_lever(scene)
    sweeps: list[dict[str, Any]] = []
    for slot in slots:
        task = next(t for t in tasks if t.slot == slot and t.kind == "insert")
        say(f"  the seating region of slot {slot}: {len(lateral)} x {len(angle)} offsets ...")
        q0 = nominal.solve(task.poses, q0=mrobot.home).q

        grid = [_played_offset(world, task, drift, mrobot, q0, lat, a)
                for a in angle for lat in lateral]
        c = learned[task.name]
        b, o = c.figures.bound_pos_mm, c.figures.bound_ori_rad * 1e3
        # the certified bound's corners and the middles of its sides
        corners = [_played_offset(world, task, drift, mrobot, q0, x * b, y * o)
                   for x in (-1, 0, 1) for y in (-1, 0, 1)] \
            if np.isfinite(b) and np.isfinite(o) else []
        inside = corners + [g for g in grid if abs(g["lateral_mm"]) <= b
                            and abs(g["angle_mrad"]) <= o]
        tol = [g for g in grid if abs(g["lateral_mm"]) <= task.lateral_tol * 1e3
               and abs(g["angle_mrad"]) <= task.angular_tol * 1e3
               and abs(g["lateral_mm"]) + lever * abs(g["angle_mrad"]) <= scene.rack.clearance
               * 1e3] if scene.rack is not None else []
        sweeps.append({"slot": slot, "task": task.name, "certified": bool(c.certified),
                       "bound_pos_mm": c.figures.bound_pos_mm,
                       "bound_ori_mrad": c.figures.bound_ori_rad * 1e3,
                       "lateral_tol_mm": task.lateral_tol * 1e3,
                       "angular_tol_mrad": task.angular_tol * 1e3, "grid": grid,
                       "bound_points": corners,
                       "inside_bound": len(inside),
                       "inside_bound_seated": sum(g["seated"] for g in inside),
                       "inside_tolerance": len(tol),
                       "inside_tolerance_not_seated": sum(not g["seated"] for g in tol)})
    result = {
        "quick": quick, "seed": seed, "drift": name, "clearance_mm": (
            None if scene.rack is None else scene.rack.clearance * 1e3),
        "card_lever_mm": lever * 1e3, "tasks": played, "sweeps": sweeps,
        "certified": sum(p["certified"] for p in played),
        "learned_seated": mc["seated"], "learned_jammed": mc["jammed"],
        "learned_peak_guide_n": mc["peak_guide_n"], "learned_other_contacts": mc["touched"],
        "nominal_seated": nc["seated"], "nominal_jammed": nc["jammed"],
        "nominal_struck": sum(p["nominal"]["peak_guide_force_n"] > 0
                              or p["nominal"]["other_contact_steps"] > 0 for p in played),
        "learn_s": t_learn, "bench_s": time.perf_counter() - t0}
    (out / "physics.json").write_text(json.dumps(result, indent=1) + "\n")
    _figure(result, out / "physics.png")
    (out / "physics.md").write_text(markdown(result))
    say("  " + markdown(result).splitlines()[2])
    return result


def _played_offset(world: PhysicsWorld, task: CardTask, drift: Deformation, robot: Robot,
                   q0: np.ndarray, lateral: float, angle: float) -> dict[str, Any]:
    """The insertion ``task`` played along the drifted arm's exact joints (from ``q0``) for
    its poses offset by ``lateral`` mm and ``angle`` mrad (:func:`_offset`)."""
    q = exact_joints(drift, robot, _offset(task.poses, lateral * 1e-3, angle * 1e-3), q0)
    r = play_task(world, task, q)
    return {"lateral_mm": float(lateral), "angle_mrad": float(angle), "seated": r.seated,
            "jammed": r.jammed, "peak_guide_force_n": r.peak_guide_force_n}


def _row(r: CardPhysics) -> dict:
    """A task played with physics, for the report (its time series left out)."""
    return {k: v for k, v in r.to_json().items() if k != "series"}


def _figure(r: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle

    sweeps = r["sweeps"]
    fig, axes = plt.subplots(1, len(sweeps), figsize=(5.5 * len(sweeps), 4.5), squeeze=False)
    for ax, s in zip(axes[0], sweeps, strict=True):
        g = s["grid"]
        for key, marker, label in (("seated", "o", "seated"), ("jammed", "x", "jammed")):
            pts = [x for x in g if x[key]]
            ax.scatter([x["lateral_mm"] for x in pts], [x["angle_mrad"] for x in pts],
                       marker=marker, s=40, label=label,
                       c="tab:green" if key == "seated" else "tab:red")
        short = [x for x in g if not x["seated"] and not x["jammed"]]
        if short:
            ax.scatter([x["lateral_mm"] for x in short], [x["angle_mrad"] for x in short],
                       marker="^", s=40, c="tab:orange", label="short, not jammed")
        b, o = s["bound_pos_mm"], s["bound_ori_mrad"]
        if np.isfinite(b) and np.isfinite(o):
            ax.add_patch(Rectangle((-b, -o), 2 * b, 2 * o, fill=False, lw=2, ec="black",
                                   label="certified bound"))
        lt, at = s["lateral_tol_mm"], s["angular_tol_mrad"]
        ax.add_patch(Rectangle((-lt, -at), 2 * lt, 2 * at, fill=False, lw=1.5, ls="--",
                               ec="tab:blue", label="scene tolerance"))
        ax.set_xlabel("lateral offset of the card, mm (tool x)")
        ax.set_ylabel("card turned about its height axis, mrad (tool y)")
        ax.set_title(f"{s['task']}: where the card seats (MuJoCo)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="upper right")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def markdown(r: dict) -> str:
    cmd = "safelearn bench physics" + (" --quick" if r["quick"] else "") + \
        (f" --seed {r['seed']}" if r["seed"] else "") + " --out reports/"
    inserts = sum(p["kind"] == "insert" for p in r["tasks"])
    lines = ["# Card tasks with physics (MuJoCo)", "",
             f"The demo's certified tasks: {r['learned_seated']}/{inserts} cards seated, "
             f"{r['learned_jammed']} jammed, peak guide force {r['learned_peak_guide_n']:.3g} N, "
             f"{r['learned_other_contacts']} tasks touched something else; the nominal IK's: "
             f"{r['nominal_seated']}/{inserts} seated, {r['nominal_jammed']} jammed, "
             f"{r['nominal_struck']} of {len(r['tasks'])} tasks pushed on the rack.", "",
             f"Reproduce with `{cmd}` ({r['bench_s']:.0f} s here, {r['learn_s']:.0f} s of it "
             f"relearning and certifying; drift {r['drift']}). The arm's joints are position "
             f"servos (sim/physics.py: {SERVO_KP:.3g} N m/rad, critically damped for "
             f"{LINK_INERTIA:g} kg m^2 a link, at most {TORQUE_LIMIT:g} N m), the card is held "
             f"rigidly by the gripper, friction {FRICTION:g}, contacts stiff (time constant "
             f"{CONTACT_TIME * 1e3:g} ms); the rack's clearance is "
             f"{r['clearance_mm']:.2f} mm a side, the card's front edge "
             f"{r['card_lever_mm']:.0f} mm ahead of the tool point. These dynamics are stand-ins "
             "(the robot file has no masses, the card is rigid and unchamfered): forces of kN "
             "are a strike or a wedge of a rigid card, not a load it would bear, and where the "
             "seating region ends depends on them.", "",
             "| task | certified | bound mm / mrad | learned: depth mm, guides peak N | "
             "nominal IK: depth mm, guides peak N, state |", "|---|---|---|---|---|"]
    for p in r["tasks"]:
        mine, old = p["learned"], p["nominal"]
        state = "jammed" if old["jammed"] else ("seated" if old["seated"] else "-")
        lines.append(
            f"| {p['task']} | {'yes' if p['certified'] else 'no'} | "
            f"{p['bound_pos_mm']:.3g} / {p['bound_ori_rad'] * 1e3:.3g} | "
            + ("-" if mine is None else f"{mine['depth_mm']:.2f}, "
               f"{mine['peak_guide_force_n']:.3g}")
            + f" | {old['depth_mm']:.2f}, {old['peak_guide_force_n']:.3g}, {state} |")
    lines += ["", "![seating regions](physics.png)", ""]
    for s in r["sweeps"]:
        seats = {(g["lateral_mm"], g["angle_mrad"]): g["seated"] for g in s["grid"]}
        odd = sum(v != seats.get((-a, -b), v) for (a, b), v in seats.items()) // 2
        if odd:
            lines += [f"{s['task']}'s seating region is not symmetric as the rack is: {odd} "
                      "offsets seat where the opposite one does not (e.g. a card beyond the "
                      "clearance pushed into its slot by a guide's edge on one side, stopped "
                      "by the guide's face on the other); the arm's lag along its motion and "
                      "MuJoCo's box-box contact at an edge are the likely causes, not yet "
                      "pinned down.", ""]
    for s in r["sweeps"]:
        seated = sum(g["seated"] for g in s["grid"])
        verdict = ("every offset inside the certified bound seats"
                   if s["inside_bound_seated"] == s["inside_bound"] else
                   f"**{s['inside_bound'] - s['inside_bound_seated']} offsets inside the "
                   "certified bound do not seat**")
        tol = ("" if not s["inside_tolerance_not_seated"] else
               f" The scene's tolerance admits {s['inside_tolerance_not_seated']} offsets that "
               "physics does not seat: **the tolerance is too wide for this rack's clearance "
               "and friction**.")
        lines.append(
            f"- {s['task']} (lateral {min(g['lateral_mm'] for g in s['grid']):g} to "
            f"{max(g['lateral_mm'] for g in s['grid']):g} mm, angle "
            f"{min(g['angle_mrad'] for g in s['grid']):g} to "
            f"{max(g['angle_mrad'] for g in s['grid']):g} mrad): {seated} of {len(s['grid'])} "
            f"offsets seat; the certified bound ({s['bound_pos_mm']:.3g} mm, "
            f"{s['bound_ori_mrad']:.3g} mrad): its corners, the middles of its sides and "
            f"the grid points inside it, {s['inside_bound']} offsets: "
            f"{verdict}.{tol}")
    return "\n".join(lines) + "\n"
