"""Bird's-eye rendering of one scene in its ego frame (matplotlib, Agg backend: no display needed).

:func:`render_scene` draws, bottom to top: the drivable area (ROADBLOCK / INTERSECTION / CARPARK_AREA
fill), lane and lane-connector outlines, the route lanes highlighted, the route centerline, connectors with
a red light at t0, the other agents as boxes with their future as fading ghosts every second, the ego box
(nuPlan Pacifica around the rear axle), the logged human trajectory, and optional overlays:

- ``pool``: a :class:`~navscore_ros.core.scene.CandidatePool` as thin lines, the planner's own pick
  (argmax of ``planner_scores``) highlighted;
- ``rungs``: objects with ``.trajectory`` (8, 3), ``.design`` (str), ``.index`` (int) and ``.masked`` (bool):
  lateral designs in oranges, longitudinal in greens, other designs in purples; masked rungs dashed;
- ``selection``: an (8, 3) trajectory or an object with ``.trajectory``, drawn bold.

The x axis points forward (ego frame), so the ego drives to the right. Used as the base of figures.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402
from matplotlib.patches import Patch, PathPatch  # noqa: E402
from matplotlib.patches import Polygon as MplPolygon
from matplotlib.path import Path as MplPath  # noqa: E402
from mpl_toolkits.axes_grid1.anchored_artists import AnchoredSizeBar  # noqa: E402

from navscore_ros.core.geometry import oriented_box_corners  # noqa: E402
from navscore_ros.core.scene import (  # noqa: E402
    AgentType,
    CandidatePool,
    MapType,
    Scene,
    check_pool_matches,
    validate_trajectories,
)

# nuPlan Chrysler Pacifica about the rear axle (the metric's ego footprint): front 4.049 m, rear 1.127 m,
# width 2.297 m. Kept here so rendering does not depend on the simulator module.
EGO_FRONT, EGO_REAR, EGO_WIDTH = 4.049, 1.127, 2.297

COLORS = {
    "drivable": "#e6e6e6",
    "lane": "#9a9a9a",
    "connector": "#b8b8b8",
    "route": "#a9c8ee",
    "centerline": "#2f6db5",
    "red_light": "#d62728",
    "ego": "#1f3b73",
    "human": "#111111",
    "pool": "#7f7f7f",
    "pick": "#9467bd",
    "selection": "#e377c2",
}
AGENT_COLORS = {
    AgentType.VEHICLE: "#1f77b4",
    AgentType.PEDESTRIAN: "#ff7f0e",
    AgentType.BICYCLE: "#2ca02c",
    AgentType.TRAFFIC_CONE: "#d62728",
    AgentType.BARRIER: "#8c564b",
    AgentType.CZONE_SIGN: "#bcbd22",
    AgentType.GENERIC_OBJECT: "#7f7f7f",
}
GHOST_STEPS = (10, 20, 30, 40)  # future boxes every 1 s


def _add(ax, patch) -> None:
    """``ax.add_patch`` without its per-patch data-limit update (thousands of map polygons: most of the
    drawing time); every drawing sets its axis limits explicitly, so the limits are never read."""
    ax.add_artist(patch)


def _polygon_path(exterior: np.ndarray, holes=()) -> MplPath:
    """A compound matplotlib path (exterior + holes) filled with the even-odd rule."""
    verts, codes = [], []
    for ring in (exterior, *holes):
        ring = np.asarray(ring, dtype=float)
        if len(ring) < 3:
            continue
        verts += [*ring, ring[0]]
        codes += [MplPath.MOVETO] + [MplPath.LINETO] * (len(ring) - 1) + [MplPath.CLOSEPOLY]
    return MplPath(np.asarray(verts), codes)


def _trajectory_of(obj) -> np.ndarray:
    traj = getattr(obj, "trajectory", obj)
    return validate_trajectories("<render>", traj, "selection")[0]


def _with_origin(traj: np.ndarray) -> np.ndarray:
    return np.vstack([np.zeros((1, 2)), np.asarray(traj)[:, :2]])


def _default_extent(scene: Scene, extra: list[np.ndarray]) -> tuple[float, float, float, float]:
    pts = [np.zeros((1, 2)), scene.ego.history_poses[:, :2]]
    if scene.human_trajectory is not None:
        pts.append(scene.human_trajectory[:, :2])
    pts += [np.asarray(e).reshape(-1, np.asarray(e).shape[-1])[:, :2] for e in extra]
    pts = np.vstack(pts)
    xmin, xmax = min(pts[:, 0].min() - 15.0, -15.0), max(pts[:, 0].max() + 15.0, 45.0)
    ymin, ymax = min(pts[:, 1].min() - 15.0, -20.0), max(pts[:, 1].max() + 15.0, 20.0)
    # at least 60 m wide on the short side, 4:3-ish
    return xmin, xmax, ymin, ymax


def _rung_color(design: str, shade: float):
    d = str(design).lower()
    cmap = plt.get_cmap("Oranges" if d.startswith("lat") else "Greens" if d.startswith("lon") else "Purples")
    return cmap(0.45 + 0.5 * shade)


def render_scene(scene: Scene, out_png: str | Path, *, pool: CandidatePool | None = None, rungs=None,
                 selection=None, title: str | None = None,
                 extent: tuple[float, float, float, float] | None = None, dpi: int = 110) -> Path:
    """Draw ``scene`` (and overlays) to ``out_png``; returns the path. See the module docstring."""
    out_png = Path(out_png)
    out_png.parent.mkdir(parents=True, exist_ok=True)
    if pool is not None:
        check_pool_matches(scene, pool)  # another scene's pool (token or content) is refused by name
    sel = [(_trajectory_of(selection), "selection", COLORS["selection"])] if selection is not None else []
    xmin, xmax, ymin, ymax = extent if extent is not None else _scene_extent(scene, pool, rungs, sel)
    fig, ax = plt.subplots(figsize=(9, 9 * (ymax - ymin) / max(xmax - xmin, 1e-6) + 0.8))
    draw_scene(ax, scene, pool=pool, rungs=rungs, selections=sel, title=title, extent=(xmin, xmax, ymin, ymax))
    fig.tight_layout()
    fig.savefig(out_png, dpi=dpi)
    plt.close(fig)
    return out_png


def render_panels(panels, out_png: str | Path, *, columns: int = 2, dpi: int = 100) -> Path:
    """Several scenes side by side in one PNG (e.g. the paper's Fig. 4): ``panels`` is a sequence of
    (scene, pool trajectories (N, 8, 3) or None, selections [(trajectory (8, 3), label, color)], title)."""
    panels = list(panels)
    if not panels:
        raise ValueError("render_panels: no panel to draw")
    out_png = Path(out_png)
    out_png.parent.mkdir(parents=True, exist_ok=True)
    cols = min(columns, len(panels))
    rows = (len(panels) + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(8 * cols, 6 * rows), squeeze=False)
    for ax, (scene, trajs, selections, title) in zip(axes.flat, panels, strict=False):
        pool = None
        if trajs is not None:
            pool = CandidatePool(scene.token, "pool", np.asarray(trajs), np.zeros(len(trajs)), np.zeros((1, 1)))
        draw_scene(ax, scene, pool=pool, selections=selections, title=title, show_pick=False)
    for ax in list(axes.flat)[len(panels):]:
        ax.axis("off")
    fig.tight_layout()
    fig.savefig(out_png, dpi=dpi)
    plt.close(fig)
    return out_png


def _scene_extent(scene: Scene, pool, rungs, selections) -> tuple[float, float, float, float]:
    extra = []
    if pool is not None:
        extra.append(pool.trajectories[..., :2])
    extra += [_trajectory_of(r)[:, :2] for r in (rungs or ())]
    extra += [np.asarray(t)[:, :2] for t, _, _ in selections]
    return _default_extent(scene, extra)


def draw_scene(ax, scene: Scene, *, pool: CandidatePool | None = None, rungs=None, selections=(),
               title: str | None = None, extent: tuple[float, float, float, float] | None = None,
               show_pick: bool = True) -> None:
    """Draw ``scene`` and its overlays on the matplotlib axes ``ax`` (what :func:`render_scene` saves).
    selections: [(trajectory (8, 3), label, color)] drawn bold on top; show_pick: highlight the planner's
    own pick of ``pool``. The layers are drawn (and listed in the legend) bottom to top."""
    rungs = list(rungs or ())
    selections = [(validate_trajectories(scene.token, t, "selection")[0], label, color) for t, label, color in selections]
    extent = extent if extent is not None else _scene_extent(scene, pool, rungs, selections)
    legend = _draw_map(ax, scene)
    legend += _draw_agents(ax, scene.agents)
    legend += _draw_ego(ax, scene)
    if pool is not None:
        legend += _draw_pool(ax, pool, show_pick)
    if rungs:
        legend += _draw_rungs(ax, rungs)
    legend += _draw_human(ax, scene)
    legend += _draw_selections(ax, selections)
    _finish_axes(ax, scene, extent, legend, title)


def _draw_map(ax, scene: Scene) -> list:
    """The drivable area, lane and connector outlines, route lanes, connectors red at t0, the centerline."""
    red_now = {tl.lane_connector_id for tl in scene.map.traffic_lights if bool(tl.red[0])}
    for poly in scene.map.polygons:
        if poly.type.is_drivable:
            _add(ax, PathPatch(_polygon_path(poly.exterior, poly.holes), facecolor=COLORS["drivable"],
                               edgecolor="#c8c8c8", lw=0.6, zorder=1))
    for poly in scene.map.polygons:
        if poly.type in (MapType.LANE, MapType.LANE_CONNECTOR):
            _draw_lane(ax, poly, poly.id in scene.map.route_lane_ids, poly.id in red_now)
    legend = [Patch(facecolor=COLORS["drivable"], edgecolor="#c8c8c8", label="drivable area"),
              Line2D([], [], color=COLORS["lane"], lw=0.8, label="lanes (connectors dotted)"),
              Patch(facecolor=COLORS["route"], alpha=0.45, label="route lanes")]
    if red_now:
        legend.append(Patch(facecolor=COLORS["red_light"], alpha=0.35, label="red light"))
    cl = scene.map.centerline
    ax.plot(cl[:, 0], cl[:, 1], color=COLORS["centerline"], lw=1.0, ls="--", zorder=4)
    legend.append(Line2D([], [], color=COLORS["centerline"], lw=1.0, ls="--", label="route centerline"))
    return legend


def _draw_lane(ax, poly, on_route: bool, red: bool) -> None:
    """One lane or lane connector: the route fill, the outline (connectors dotted), a red-light fill."""
    if on_route:
        _add(ax, PathPatch(_polygon_path(poly.exterior, poly.holes), facecolor=COLORS["route"],
                           edgecolor="none", alpha=0.45, zorder=2))
    color = COLORS["lane"] if poly.type == MapType.LANE else COLORS["connector"]
    _add(ax, PathPatch(_polygon_path(poly.exterior, poly.holes), facecolor="none", edgecolor=color,
                       lw=0.5, ls="-" if poly.type == MapType.LANE else ":", zorder=3))
    if red:
        _add(ax, PathPatch(_polygon_path(poly.exterior, poly.holes), facecolor=COLORS["red_light"],
                           edgecolor=COLORS["red_light"], alpha=0.35, lw=1.2, zorder=3))


def _draw_agents(ax, ag) -> list:
    """The agents' boxes at t0 and their future as fading outlines every second."""
    if not len(ag):
        return []
    for step, alpha in ((s, 0.5 * (1 - s / 50.0)) for s in GHOST_STEPS[::-1]):
        sel_a = ag.valid[:, step]
        corners = oriented_box_corners(ag.states[sel_a, step, :2], ag.states[sel_a, step, 2],
                                       ag.length[sel_a] / 2, ag.width[sel_a] / 2)
        for c, t in zip(corners, ag.types[sel_a], strict=True):
            _add(ax, MplPolygon(c, closed=True, facecolor="none", edgecolor=AGENT_COLORS[AgentType(int(t))],
                                lw=0.6, alpha=alpha, zorder=5))
    now = ag.valid[:, 0]
    corners = oriented_box_corners(ag.states[now, 0, :2], ag.states[now, 0, 2], ag.length[now] / 2,
                                   ag.width[now] / 2)
    for c, t in zip(corners, ag.types[now], strict=True):
        _add(ax, MplPolygon(c, closed=True, facecolor=AGENT_COLORS[AgentType(int(t))], edgecolor="black",
                            lw=0.5, alpha=0.85, zorder=6))
    present = sorted({int(t) for t in ag.types[ag.valid.any(axis=1)]})
    legend = [Patch(facecolor=AGENT_COLORS[AgentType(t)], label=AgentType(t).name.lower().replace("_", " "))
              for t in present]
    legend.append(Patch(facecolor="none", edgecolor="#555555", alpha=0.5, label="agent future (every 1 s)"))
    return legend


def _draw_ego(ax, scene: Scene) -> list:
    """The ego box (Pacifica about the rear axle) and its history."""
    ego = np.array([[EGO_FRONT, EGO_WIDTH / 2], [EGO_FRONT, -EGO_WIDTH / 2], [-EGO_REAR, -EGO_WIDTH / 2],
                    [-EGO_REAR, EGO_WIDTH / 2]])
    _add(ax, MplPolygon(ego, closed=True, facecolor=COLORS["ego"], edgecolor="black", lw=0.8, zorder=9))
    hp = scene.ego.history_poses
    if len(hp):
        ax.plot(hp[:, 0], hp[:, 1], color=COLORS["ego"], lw=1.0, marker=".", ms=3, alpha=0.6, zorder=9)
    return [Patch(facecolor=COLORS["ego"], label="ego (t0)")]


def _draw_pool(ax, pool: CandidatePool, show_pick: bool) -> list:
    """The pool's candidates as thin lines and, with ``show_pick``, the planner's own pick."""
    trajs = pool.trajectories
    for t in trajs:
        p = _with_origin(t)
        ax.plot(p[:, 0], p[:, 1], color=COLORS["pool"], lw=0.5, alpha=0.35, zorder=7)
    legend = [Line2D([], [], color=COLORS["pool"], lw=0.6, label=f"pool ({len(trajs)}, {pool.planner})")]
    if show_pick:
        pick = _with_origin(trajs[int(np.argmax(pool.planner_scores))])
        ax.plot(pick[:, 0], pick[:, 1], color=COLORS["pick"], lw=2.0, zorder=8)
        legend.append(Line2D([], [], color=COLORS["pick"], lw=2.0, label="planner pick"))
    return legend


def _draw_rungs(ax, rungs: list) -> list:
    """Rungs shaded by index within their design's colour map (masked ones dashed); one legend entry per
    (design kind, masked)."""
    indices = np.array([float(getattr(r, "index", k)) for k, r in enumerate(rungs)])
    span = max(np.ptp(indices), 1.0)
    kinds = set()
    for r, idx in zip(rungs, indices, strict=True):
        p = _with_origin(_trajectory_of(r))
        design = str(getattr(r, "design", ""))
        masked = bool(getattr(r, "masked", False))
        ax.plot(p[:, 0], p[:, 1], color=_rung_color(design, (idx - indices.min()) / span), lw=1.2,
                ls="--" if masked else "-", zorder=8)
        kinds.add(("lateral" if design.lower().startswith("lat") else "longitudinal"
                   if design.lower().startswith("lon") else "other", masked))
    return [Line2D([], [], color=_rung_color(kind, 0.6), lw=1.2, ls="--" if masked else "-",
                   label=f"{kind} rungs{' (masked)' if masked else ''}") for kind, masked in sorted(kinds)]


def _draw_human(ax, scene: Scene) -> list:
    """The logged human trajectory, if the scene has one."""
    if scene.human_trajectory is None:
        return []
    h = _with_origin(scene.human_trajectory)
    ax.plot(h[:, 0], h[:, 1], color=COLORS["human"], lw=1.6, marker="o", ms=3.5, zorder=10)
    return [Line2D([], [], color=COLORS["human"], lw=1.6, marker="o", ms=3.5, label="human (logged)")]


def _draw_selections(ax, selections) -> list:
    """The selections bold on top, each a little thinner than the one before."""
    legend = []
    for k, (t, label, color) in enumerate(selections):
        p = _with_origin(t)
        ax.plot(p[:, 0], p[:, 1], color=color, lw=3.2 - 0.8 * k, zorder=11 + k, solid_capstyle="round")
        legend.append(Line2D([], [], color=color, lw=3.2 - 0.8 * k, label=label))
    return legend


def _finish_axes(ax, scene: Scene, extent: tuple[float, float, float, float], legend: list,
                 title: str | None) -> None:
    """Limits, equal aspect, axis labels, a 10 m scale bar, the legend and the title (default: log, token,
    split and the ego's speed)."""
    xmin, xmax, ymin, ymax = extent
    ax.set_xlim(xmin, xmax)
    ax.set_ylim(ymin, ymax)
    ax.set_aspect("equal")
    ax.set_xlabel("x forward [m] (ego frame at t0)")
    ax.set_ylabel("y left [m]")
    ax.add_artist(AnchoredSizeBar(ax.transData, 10, "10 m", "lower right", pad=0.5, frameon=False, size_vertical=0.3))
    ax.legend(handles=legend, loc="upper left", fontsize=7, framealpha=0.85)
    speed = float(np.hypot(*scene.ego.velocity))
    ax.set_title(title if title is not None else
                 f"{scene.log_name}  token {scene.token}  split {scene.split or '-'}  v0 {speed:.1f} m/s", fontsize=9)


def render_window(scene: Scene, trajs: np.ndarray, colourings, picks, out_png: str | Path, *, title: str = "",
                  dpi: int = 65) -> Path:
    """One window for the report: a panel per colouring, the pool's candidates coloured by that score.

    trajs (N, 8, 3); colourings: [(scores (N,) in [0, 1], name)] (e.g. predicted and true EPDMS); picks:
    [(candidate index, label, color)] drawn bold on top (e.g. own pick, scorer's pick, best-of-N)."""
    from matplotlib.cm import ScalarMappable
    from matplotlib.colors import Normalize

    colourings = list(colourings)
    trajs = np.asarray(trajs)
    out_png = Path(out_png)
    out_png.parent.mkdir(parents=True, exist_ok=True)
    fig, axes = plt.subplots(1, len(colourings), figsize=(7 * len(colourings), 5), squeeze=False)
    cmap, norm = plt.get_cmap("viridis"), Normalize(0.0, 1.0)
    selections = [(trajs[i], label, color) for i, label, color in picks]
    for ax, (scores, name) in zip(axes.flat, colourings, strict=True):
        draw_scene(ax, scene, selections=selections, title=f"{title}\ncandidates coloured by {name}",
                   extent=_default_extent(scene, [trajs[..., :2]]))
        for t, v in sorted(zip(trajs, np.asarray(scores, float), strict=True), key=lambda tv: tv[1]):
            p = _with_origin(t)
            ax.plot(p[:, 0], p[:, 1], color=cmap(norm(v if np.isfinite(v) else 0.0)), lw=1.0, alpha=0.9, zorder=7)
        fig.colorbar(ScalarMappable(norm, cmap), ax=ax, shrink=0.7, label=name)
    fig.subplots_adjust(left=0.05, right=0.97, top=0.88, bottom=0.1, wspace=0.15)  # fixed: no layout pass
    fig.savefig(out_png, dpi=dpi)
    plt.close(fig)
    return out_png
