"""Figures of a report (matplotlib, Agg), returned as PNG bytes."""

from __future__ import annotations

import io
from typing import TYPE_CHECKING

import numpy as np

from ..robot import Robot
from ..safety.scene import Scene

if TYPE_CHECKING:
    from matplotlib.figure import Figure


def png(fig: Figure) -> bytes:
    """The figure as PNG bytes (100 dpi), closed."""
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    plt.close(fig)
    return buf.getvalue()


def _box_edges(size: np.ndarray, pose: np.ndarray) -> list[np.ndarray]:
    h = np.asarray(size) / 2
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * h
    world = corners @ pose[:3, :3].T + pose[:3, 3]
    edges = []
    for i in range(8):
        for j in range(i + 1, 8):
            if np.sum(np.abs(corners[i] - corners[j]) > 1e-12) == 1:
                edges.append(world[[i, j]])
    return edges


def scene_figure(robot: Robot, scene: Scene, knots: np.ndarray, task_q: np.ndarray) -> bytes:
    """The scene (boxes as wire frames, the rack in red), the arm as a stick figure at a
    subset of its learning knots (grey) and at the task poses (blue)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(9, 7))
    ax = fig.add_subplot(projection="3d")
    zone = {o for z in scene.risk_zones for o in z.obstacles}
    inv = np.linalg.inv(scene.base)
    for o in scene.obstacles:
        if o.kind not in ("box", "mesh") or o.name.startswith(("wall", "ceiling")):
            continue  # the module's walls would hide the arm
        colour = "tab:red" if o.name in zone else "0.6"
        if o.kind == "mesh":  # its triangles, lightly filled
            from mpl_toolkits.mplot3d.art3d import Poly3DCollection

            P = inv @ o.pose
            assert o.mesh is not None  # a mesh obstacle holds its mesh
            tri = o.mesh.vertices[o.mesh.faces] @ P[:3, :3].T + P[:3, 3]
            ax.add_collection3d(Poly3DCollection(tri, facecolor=colour, alpha=0.25,
                                                 edgecolor=colour, linewidth=0.2))
            continue
        for e in _box_edges(np.array(o.size), inv @ o.pose):
            ax.plot(*e.T, color=colour, lw=0.6 if colour == "0.6" else 0.9)

    for sh in robot.shapes:  # the arm's base (frame 0): its bounding box's edges
        if sh.frame == 0:
            from ..safety.collision import bounding_radius

            r = bounding_radius(sh.kind, sh.size)
            extent = np.array(sh.size if sh.kind == "box" else
                              (2 * sh.size[0], 2 * sh.size[0], sh.size[1]) if len(sh.size) > 1
                              else (2 * r,) * 3)
            for e in _box_edges(extent, sh.pose):
                ax.plot(*e.T, color="k", lw=1.2)

    drawn = [np.zeros((1, 3))] + [(inv @ o.pose)[None, :3, 3] for o in scene.obstacles
                                  if o.name in zone]

    def sticks(q: np.ndarray, colour: str, alpha: float, lw: float) -> None:
        F = robot.frames(q)
        T = robot.fk(q)
        for k in range(len(q)):
            pts = np.vstack([F[k, [0, 2, 3, 4, 6], :3, 3], T[k, :3, 3]])
            ax.plot(*pts.T, color=colour, alpha=alpha, lw=lw)
            drawn.append(pts)

    if len(knots):
        pick = np.random.default_rng(0).choice(len(knots), min(40, len(knots)), replace=False)
        sticks(knots[pick], "0.45", 0.35, 0.8)
    if len(task_q):
        sticks(task_q, "tab:blue", 0.9, 1.6)
    pts = np.vstack(drawn)  # the view holds the arm, its knots and the risk zones
    lo, hi = pts.min(axis=0) - 0.15, pts.max(axis=0) + 0.15
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_zlim(lo[2], hi[2])
    ax.set_box_aspect(hi - lo)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.view_init(elev=22, azim=-60)
    shown = min(40, len(knots))
    ax.set_title(f"{scene.name}: the arm at {shown} of its {len(knots)} learning knots (grey) "
                 f"and at the {len(task_q)} inserted card tasks (blue);\nrisk zones red, other "
                 "obstacles grey (walls and ceiling not drawn)", fontsize=10)
    fig.tight_layout()
    return png(fig)


def error_figure(curves: dict[str, list[tuple[int, float]]], run_point: tuple[int, float],
                 nominal: float) -> bytes:
    """Mean position error against movements: the benchmark curves, this run, nominal."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 5))
    for name, pts in curves.items():
        if pts:
            mv, err = zip(*pts, strict=True)
            ax.plot(mv, np.maximum(err, 1e-12), "o-", ms=3, lw=1, label=name)
    ax.plot([run_point[0]], [max(run_point[1], 1e-12)], "*", ms=16, color="k",
            label="this run (relearned)")
    ax.axhline(nominal, color="tab:red", ls="--", lw=1, label="nominal IK on this arm")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("movements")
    ax.set_ylabel("mean position error (mm)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    return png(fig)


def workspace_figure(maps: dict[str, tuple[list, np.ndarray]], offset_mm: float,
                     angle_deg: float) -> bytes:
    """The certified map of the rack's workspace: per model, each slot's region (rows) along
    its insertion line (columns, approach to full depth), coloured by the certified share."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(maps), figsize=(5 * len(maps), 3.6), squeeze=False)
    im = None
    for ax, (model, (names, grid)) in zip(axes[0], maps.items(), strict=True):
        im = ax.imshow(grid, aspect="auto", cmap="RdYlGn", vmin=0, vmax=1,
                       extent=(0, 1, len(names) - 0.5, -0.5))
        ax.set_yticks(range(len(names)), names)
        ax.set_xticks([0, 1], ["approach", "full depth"])
        for label, ha in zip(ax.get_xticklabels(), ("left", "right"), strict=True):
            label.set_horizontalalignment(ha)
        ax.set_title(f"{model} IK: {100 * grid.mean():.1f}% certified", fontsize=10)
    assert im is not None  # one map at least (subplots needs a column)
    fig.colorbar(im, ax=axes[0].tolist(), label="share of the slab certified")
    fig.suptitle(f"the rack's workspace: each slot's insertion line, {offset_mm:g} mm off, "
                 f"{angle_deg:g} deg turned", fontsize=10)
    return png(fig)


def physics_figure(played: list[dict]) -> bytes:
    """The tasks played with physics (SIM.json ``physics``): the normal force on the slot's
    guides against the card's depth (mm), one line per task, inserts on the left, extracts
    on the right; a jammed task's line ends in a cross."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8), squeeze=False)
    for ax, insert in zip(axes[0], (True, False), strict=True):
        mine = [p for p in played if (p["depth_goal_mm"] > 0) == insert]
        for k, p in enumerate(mine):
            s = np.array(p["series"], float).reshape(-1, 3)
            style = ("-", "--", ":", "-.")[k % 4]  # told apart without colour
            ax.plot(s[:, 1], s[:, 2], style, lw=1.2, label=p["task"])
            if p["jammed"] and len(s):
                ax.plot(s[-1, 1], s[-1, 2], "kx", ms=8)
        ax.set_xlabel("card front edge inside the slot, mm")
        ax.set_ylabel("normal force on the guides, N")
        ax.set_title(("inserts" if insert else "extracts") + " played in MuJoCo")
        ax.grid(alpha=0.3)
        if mine:
            ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    return png(fig)
