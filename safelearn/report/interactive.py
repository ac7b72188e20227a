"""The report's interactive 3-D view (plotly): the scene, the arm at its learning knots and
at the card tasks, the knots moved off unsafe places and the OMPL detours.

It is written into report.html with plotly.js inlined (a page that opens offline, about
5 MB); the static PNG of report/figures.py stays beside it for print. Everything is drawn
in the robot's base frame, metres.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from ..robot import LinkShape, Robot
from ..safety.scene import Scene, Shape
from ..safety.traversal import TraversalPlan

if TYPE_CHECKING:
    import plotly.graph_objects as go

#: obstacles whose names start so are hidden at first (click their legend entry to show
#: them): the module's walls would hide the arm
HIDDEN = ("wall", "ceiling")
STICK_FRAMES = [0, 2, 3, 4, 6]  # base, shoulder, elbow, wrist centre, flange


def _triangles(shape: Shape | LinkShape) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (V, 3) in the shape's frame and faces (F, 3) of any scene shape."""
    import trimesh

    if shape.kind == "mesh":
        assert isinstance(shape, Shape) and shape.mesh is not None  # a scene's mesh obstacle
        return shape.mesh.vertices, shape.mesh.faces
    if shape.kind == "box":
        m = trimesh.creation.box(extents=shape.size)
    elif shape.kind == "sphere":
        m = trimesh.creation.icosphere(subdivisions=2, radius=shape.size[0])
    elif shape.kind == "cylinder":
        m = trimesh.creation.cylinder(radius=shape.size[0], height=shape.size[1], sections=24)
    else:  # capsule
        m = trimesh.creation.capsule(radius=shape.size[0], height=shape.size[1], count=[12, 12])
    return np.asarray(m.vertices), np.asarray(m.faces)


def _sticks(robot: Robot, q: np.ndarray) -> np.ndarray:
    """Stick figures of the arm at q (n, 6) as one polyline with NaN breaks. -> (m, 3)"""
    if len(q) == 0:
        return np.zeros((0, 3))
    F = robot.frames(q)
    T = robot.fk(q)
    rows = []
    for k in range(len(q)):
        rows += [F[k, STICK_FRAMES, :3, 3], T[k, None, :3, 3], np.full((1, 3), np.nan)]
    return np.vstack(rows)


def _line(pts: np.ndarray, name: str, colour: str, width: float, group: str,
          dash: str | None = None, opacity: float = 1.0,
          visible: bool | str = True) -> go.Scatter3d:
    import plotly.graph_objects as go

    return go.Scatter3d(x=pts[:, 0], y=pts[:, 1], z=pts[:, 2], mode="lines", name=name,
                        legendgroup=group, opacity=opacity, visible=visible,
                        line={"color": colour, "width": width, "dash": dash or "solid"})


def scene_view(robot: Robot, scene: Scene, knots: np.ndarray, task_q: np.ndarray,
               plan: TraversalPlan | None = None,
               task_names: list[str] | None = None) -> go.Figure:
    """A plotly Figure: obstacles (risk zones red, the rest grey, walls hidden at first),
    the arm at up to 60 of its learning knots (grey) and at the inserted card tasks (blue),
    the wrist centres of knots moved off unsafe places (where each was meant, red, and
    where it went, green) and the tool point along every OMPL detour (orange)."""
    import plotly.graph_objects as go

    fig = go.Figure()
    zone_of = {o: z.name for z in scene.risk_zones for o in z.obstacles}
    inv = np.linalg.inv(scene.base)
    shown = set()
    for o in scene.obstacles:
        v, f = _triangles(o)
        P = inv @ o.pose
        w = v @ P[:3, :3].T + P[:3, 3]
        zone = zone_of.get(o.name)  # a risk zone's parts: one legend entry for all
        group = f"risk zone {zone}" if zone else o.name
        fig.add_trace(go.Mesh3d(
            x=w[:, 0], y=w[:, 1], z=w[:, 2], i=f[:, 0], j=f[:, 1], k=f[:, 2],
            name=f"{group} (margin {scene.margin_of(o.name) * 1e3:.0f} mm)" if zone else o.name,
            color="#d62728" if zone else "#9a9a9a", opacity=0.55 if zone else 0.25,
            flatshading=True, showlegend=group not in shown, hovertext=o.name,
            hoverinfo="text", legendgroup=group,
            visible="legendonly" if o.name.startswith(HIDDEN) else True))
        shown.add(group)
    for k, sh in enumerate(b for b in robot.shapes if b.frame == 0):  # the arm's base
        v, f = _triangles(sh)
        w = v @ sh.pose[:3, :3].T + sh.pose[:3, 3]
        fig.add_trace(go.Mesh3d(x=w[:, 0], y=w[:, 1], z=w[:, 2], i=f[:, 0], j=f[:, 1],
                                k=f[:, 2], name=f"the arm's base ({sh.name})", color="#333333",
                                opacity=0.9, flatshading=True, legendgroup="base",
                                showlegend=k == 0, hovertext=sh.name, hoverinfo="text"))
    if len(knots):
        pick = np.random.default_rng(0).choice(len(knots), min(60, len(knots)), replace=False)
        fig.add_trace(_line(_sticks(robot, knots[np.sort(pick)]),
                            f"arm at {min(60, len(knots))} of its {len(knots)} learning knots",
                            "#7f7f7f", 2, "knots", opacity=0.5))
    if len(task_q):
        fig.add_trace(_line(_sticks(robot, task_q), f"arm at the {len(task_q)} inserted card "
                            "tasks", "#1f77b4", 5, "tasks"))
        tips = robot.fk(task_q)[:, :3, 3]
        fig.add_trace(go.Scatter3d(x=tips[:, 0], y=tips[:, 1], z=tips[:, 2], mode="markers",
                                   marker={"size": 3, "color": "#1f77b4"},
                                   name="tool point in each slot", legendgroup="tasks",
                                   hovertext=task_names, hoverinfo="text"))
    if plan is not None:
        _plan_traces(fig, robot, plan)
    fig.update_layout(
        scene={"aspectmode": "data", "xaxis_title": "x (m)", "yaxis_title": "y (m)",
               "zaxis_title": "z (m)", "camera": {"eye": {"x": -1.4, "y": -1.6, "z": 0.9}}},
        legend={"itemsizing": "constant", "font": {"size": 11}},
        margin={"l": 0, "r": 0, "t": 30, "b": 0}, height=720,
        title={"text": f"{scene.name}: drag to turn, scroll to zoom, click a legend entry to "
                       "show or hide it", "font": {"size": 13}})
    return fig


def _plan_traces(fig: go.Figure, robot: Robot, plan: TraversalPlan) -> None:
    """Moved knots (meant -> went, at the wrist centre) and the detours' tool paths."""
    import plotly.graph_objects as go

    moved = (plan.meta.moved_knots or {}).get("theta") or []
    if moved:
        mid = (robot.ws_lower + robot.ws_upper) / 2
        q = np.tile(mid, (2 * len(moved), 1))
        q[0::2, :3] = [m["meant_rad"] for m in moved]
        q[1::2, :3] = [m["went_rad"] for m in moved]
        c = robot.wrist_center(q)
        meant, went = c[0::2], c[1::2]
        fig.add_trace(go.Scatter3d(x=meant[:, 0], y=meant[:, 1], z=meant[:, 2],
                                   mode="markers", marker={"size": 3, "color": "#d62728",
                                                           "symbol": "x"},
                                   name=f"{len(moved)} knots moved off unsafe places: where "
                                        "they were meant",
                                   legendgroup="moved"))
        fig.add_trace(go.Scatter3d(x=went[:, 0], y=went[:, 1], z=went[:, 2], mode="markers",
                                   marker={"size": 3, "color": "#2ca02c"},
                                   name="... and where they went (wrist centre)",
                                   legendgroup="moved"))
        seg = np.full((3 * len(moved), 3), np.nan)
        seg[0::3], seg[1::3] = meant, went
        fig.add_trace(_line(seg, "knot moved", "#2ca02c", 1, "moved"))
    paths = []
    for s in plan.segments:
        if s.detour:
            a, b = plan.commands[s.start], plan.commands[s.end]
            t = np.linspace(0, 1, 12)[:, None]
            paths += [robot.fk(a + t * (b - a))[:, :3, 3], np.full((1, 3), np.nan)]
    if paths:
        detours = plan.summary.detours if hasattr(plan.summary, "detours") else None
        label = "tool point along the OMPL detours" + (f" ({detours})" if detours else "")
        fig.add_trace(_line(np.vstack(paths), label, "#ff7f0e", 3, "detours"))


def view_html(fig: go.Figure, include_plotlyjs: bool = True) -> str:
    """The figure as an HTML fragment (a div and its script), plotly.js inlined."""
    import plotly.io as pio

    return pio.to_html(fig, include_plotlyjs=include_plotlyjs, full_html=False,
                       config={"displaylogo": False, "responsive": True})


def workspace_view(maps: dict[str, dict]) -> go.Figure:
    """The certified map as plotly heatmaps, one per model: ``maps`` model -> {"regions":
    names, "share": (regions, bins)} (report.json's ``workspace.map``)."""
    import plotly.graph_objects as go
    from plotly.subplots import make_subplots

    fig = make_subplots(rows=1, cols=len(maps), subplot_titles=[
        f"{m} IK: {100 * np.mean(v['share']):.1f}% certified" for m, v in maps.items()])
    for k, (model, v) in enumerate(maps.items(), start=1):
        share = np.array(v["share"])
        x = np.linspace(0, 100, share.shape[1])
        fig.add_trace(go.Heatmap(z=share, x=x, y=v["regions"], zmin=0, zmax=1,
                                 colorscale="RdYlGn", showscale=k == 1, name=model,
                                 hovertemplate="%{y}, %{x:.0f}% of the line: "
                                               "%{z:.2f} certified<extra></extra>"), 1, k)
        fig.update_xaxes(title_text="along the insertion line (% from approach to full depth)",
                         row=1, col=k)
    fig.update_layout(height=380, margin={"l": 40, "r": 10, "t": 40, "b": 40})
    return fig
