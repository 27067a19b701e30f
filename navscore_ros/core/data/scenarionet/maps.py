"""The map of a ScenarioNet scenario: drivable area, lanes and connectors, lane graph, route matching.

This module owns everything built from ``map_features`` and ``dynamic_map_states``, in global metres
(:func:`build_map`, once per scenario), and its per-window views in the ego frame:

- **Drivable area** = even-odd fill of all ``boundary_*`` rings (symmetric difference of the ring
  polygons, built with shapely), clipped to a square around the ego (half-size: the horizon's reach,
  :func:`~navscore_ros.core.data.scenarionet.scenes.map_radius`), stored as ROADBLOCK polygons with holes
  (:func:`ego_map_polygons`).
- **Lanes**: ``LANE_SURFACE_STREET`` features carrying a ``polygon`` are nuScenes *lanes* (their polygon is
  used); those without one are *lane connectors* (ScenarioNet's nuScenes converter gives connectors no
  polygon; they are the curved ones: 38-45 % turn by > 0.5 rad against 1-12 % of the polygon features), so
  their centerline is buffered by ``connector_half_width``. ScenarioNet's ``speed_limit_kmh`` (a constant
  100 placeholder in its nuScenes converter) is not trusted: speed limits are left NaN (PDM-Closed's 15 m/s
  fallback). The successor graph links lanes whose start meets another's end.
- **Intersections** (:func:`junction_areas`): nuScenes' lane connectors join the lanes across junctions;
  touching connectors (at least ``junction_min_lanes``) form one junction, whose area is their convex
  hull minus the ordinary lanes, inside the drivable area: an INTERSECTION polygon as nuPlan draws one,
  so DDC, LK and the at-fault rules get NAVSIM's junction exemptions. A source that flags its junction
  lanes (``is_intersection`` / ``interpolating``) is taken at its word instead.
- **Route** = the lanes the logged ego path follows: every 10 Hz SDC pose from the window's first history
  state to the end of the log is matched to the lane whose polygon holds the box centre with the smallest
  lateral + heading cost (heading within 60 deg; :func:`match_lanes`); the route centerline is each matched
  lane's centerline between the ego's entry and exit projections, concatenated in driving order, continued
  past the log end along the straightest successor lanes up to ``route_ahead_m`` and back along the
  straightest predecessors to 20 m behind the first pose (:func:`route_for_window`).
- **Traffic lights** from ``dynamic_map_states`` when present: a light whose ``lane`` is a lane connector
  becomes a :class:`TrafficLight` red at the steps its state is a STOP/RED state (:func:`traffic_lights`).

Projections on lane centerlines use the shared :class:`~navscore_ros.core.geometry.Polyline`; the two
arc-length helpers (:func:`_length`, :func:`_sub_polyline`) sit together in one section below.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import shapely
from shapely.geometry import LineString, MultiPolygon, Polygon

from navscore_ros.core.data.scenarionet.reading import DEFAULT_OPTIONS, ImportOptions, ScenarioNetError
from navscore_ros.core.geometry import Polyline, global_to_local, wrap_angle
from navscore_ros.core.scene import SIM_STEPS, MapPolygon, MapType, TrafficLight

#: Lane-feature keys with which a source marks lanes inside an intersection (Waymo: ``interpolating``).
JUNCTION_FLAGS = ("is_intersection", "interpolating")

#: ScenarioNet / MetaDrive light states that mean "red" (stop); everything else counts as not red (NAVSIM).
RED_LIGHT_STATES = frozenset({"LANE_STATE_STOP", "LANE_STATE_ARROW_STOP", "LANE_STATE_FLASHING_STOP",
                              "TRAFFIC_LIGHT_RED", "RED", "STOP"})


@dataclass
class Lane:
    """One lane or lane connector of the scenario map (global frame)."""

    id: str
    type: MapType
    centerline: np.ndarray  # (N, 2) global
    headings: np.ndarray  # (N,) global
    polygon: Polygon  # global


@dataclass
class ScenarioMap:
    """The whole map of one scenario (global frame), as :func:`build_map` returns it."""

    drivable: shapely.Geometry  # global even-odd fill of the boundary rings
    lanes: list[Lane]
    junctions: list[Polygon]  # intersection areas (see junction_areas), inside the drivable area
    tree: shapely.STRtree  # over lane polygons
    successors: dict[int, list[int]]  # lane index -> lane indices starting where it ends

    def predecessors(self, lane: int) -> list[int]:
        """Lane indices ending where ``lane`` starts."""
        return [i for i, succ in self.successors.items() if lane in succ]


# --------------------------------------------------------------------------------------------- building


def _polyline(feature: dict) -> np.ndarray:
    return np.asarray(feature["polyline"], dtype=np.float64).reshape(-1, np.asarray(feature["polyline"]).shape[-1])


def _largest_polygon(geom) -> Polygon | None:
    geom = shapely.make_valid(geom)
    polys = [g for g in getattr(geom, "geoms", [geom]) if isinstance(g, Polygon) and not g.is_empty]
    polys += [p for g in getattr(geom, "geoms", []) if isinstance(g, MultiPolygon) for p in g.geoms]
    return max(polys, key=lambda g: g.area) if polys else None


def build_map(scenario: dict, source: str, options: ImportOptions = DEFAULT_OPTIONS) -> ScenarioMap:
    """Global drivable area, lanes and lane connectors, and the successor graph of one scenario."""
    sid = str(scenario.get("id", "?"))
    rings = []
    lanes: list[Lane] = []
    flags: dict[str, bool] = {}  # lane id -> the source's own "in an intersection" flag, where it has one
    for fid, feat in scenario["map_features"].items():
        fid = str(fid)
        try:
            if fid.startswith("boundary_"):
                pts = _polyline(feat)[:, :2]
                if len(pts) >= 3:
                    rings.append(shapely.make_valid(Polygon(pts)))
            elif feat.get("type") == "LANE_SURFACE_STREET":
                line = _polyline(feat)
                if len(line) < 2 or not np.all(np.isfinite(line[:, :2])):
                    continue
                xy = line[:, :2]
                d = np.diff(xy, axis=0)
                keep = np.r_[True, np.hypot(d[:, 0], d[:, 1]) > 1e-6]
                xy = xy[keep]
                if len(xy) < 2:
                    continue
                d = np.diff(xy, axis=0)
                seg_h = np.arctan2(d[:, 1], d[:, 0])
                headings = np.r_[seg_h, seg_h[-1]]
                if "polygon" in feat and len(feat["polygon"]) >= 3:
                    kind = MapType.LANE
                    poly = _largest_polygon(Polygon(np.asarray(feat["polygon"], dtype=np.float64)[:, :2]))
                else:
                    kind = MapType.LANE_CONNECTOR
                    poly = LineString(xy).buffer(options.connector_half_width, cap_style="flat", quad_segs=2)
                    poly = _largest_polygon(poly)
                if poly is None:
                    continue
                lanes.append(Lane(fid, kind, xy, headings, poly))
                flag = next((feat[k] for k in JUNCTION_FLAGS if k in feat), None)
                if flag is not None:
                    flags[fid] = bool(flag)
        except (KeyError, TypeError, ValueError) as exc:
            raise ScenarioNetError(source, f"scenario {sid}", f"map_features[{fid!r}]", f"unreadable: {exc}") from None
    if not rings:
        raise ScenarioNetError(source, f"scenario {sid}", "map_features[boundary_*]", "no drivable-area boundary rings")
    drivable = rings[0]
    for ring in rings[1:]:
        drivable = shapely.symmetric_difference(drivable, ring)  # even-odd fill
    if not lanes:
        raise ScenarioNetError(source, f"scenario {sid}", "map_features[LANE_SURFACE_STREET]", "no lanes")
    tree = shapely.STRtree([ln.polygon for ln in lanes])
    # successor graph: lanes whose first point is within 0.5 m of this lane's last point, heading within 45 deg
    starts = np.array([ln.centerline[0] for ln in lanes])
    start_h = np.array([ln.headings[0] for ln in lanes])
    successors: dict[int, list[int]] = {}
    for i, ln in enumerate(lanes):
        dist = np.hypot(*(starts - ln.centerline[-1]).T)
        ok = (dist < 0.5) & (np.abs(wrap_angle(start_h - ln.headings[-1])) < math.radians(45.0))
        ok[i] = False
        successors[i] = [int(j) for j in np.flatnonzero(ok)]
    return ScenarioMap(drivable, lanes, junction_areas(lanes, drivable, flags, options), tree, successors)


def junction_areas(lanes: list[Lane], drivable: shapely.Geometry, flags: dict[str, bool],
                   options: ImportOptions = DEFAULT_OPTIONS) -> list[Polygon]:
    """Intersection areas: where NAVSIM's map would hold an INTERSECTION polygon.

    The junction lanes are the ones the source flags (``is_intersection`` / ``interpolating``) when it
    flags any, else the lane connectors (nuScenes: the lane features without a polygon; they join the lanes
    across junctions). Touching junction lanes form a cluster; a cluster of at least ``junction_min_lanes``
    lanes is one junction, whose area is the convex hull of its lanes (the junction box between the stop
    lines, as nuPlan draws it) minus the ordinary lanes around it, intersected with the drivable area, so
    an intersection never adds drivable area and never covers a road lane."""
    if flags:
        chosen = [ln.polygon for ln in lanes if flags.get(ln.id, False)]
    else:
        chosen = [ln.polygon for ln in lanes if ln.type == MapType.LANE_CONNECTOR]
    if not chosen:
        return []
    ordinary = shapely.union_all([ln.polygon for ln in lanes if ln.type == MapType.LANE
                                  and not flags.get(ln.id, False)])
    tree = shapely.STRtree(chosen)
    out: list[Polygon] = []
    for cluster in _polygons_of(shapely.union_all(chosen)):
        members = tree.query(cluster, predicate="intersects")
        if len(members) < options.junction_min_lanes:
            continue
        area = shapely.difference(cluster.convex_hull, ordinary) if not ordinary.is_empty else cluster.convex_hull
        area = shapely.intersection(shapely.union(area, cluster), drivable)
        out += [p for p in _polygons_of(area) if p.area >= 1.0]
    return out


# --------------------------------------------------------------------------------------------- polylines


def _length(xy: np.ndarray) -> float:
    return float(np.sum(np.hypot(*np.diff(xy, axis=0).T)))


def _sub_polyline(xy: np.ndarray, s0: float, s1: float) -> np.ndarray:
    """The part of polyline ``xy`` between arc lengths ``s0`` < ``s1`` (end points interpolated)."""
    s = np.r_[0.0, np.cumsum(np.hypot(*np.diff(xy, axis=0).T))]
    inner = xy[(s > s0) & (s < s1)]
    p0 = np.array([np.interp(s0, s, xy[:, 0]), np.interp(s0, s, xy[:, 1])])
    p1 = np.array([np.interp(s1, s, xy[:, 0]), np.interp(s1, s, xy[:, 1])])
    return np.vstack([p0, inner, p1])


# --------------------------------------------------------------------------------------------- route matching


def match_lanes(smap: ScenarioMap, centers: np.ndarray, headings: np.ndarray, max_heading: float,
                moving: np.ndarray | None = None) -> np.ndarray:
    """Lane index matched to each SDC pose (box centre, heading), -1 where none fits.

    A lane fits when its polygon contains the centre (or lies within 1 m of it) and its local
    centerline heading is within ``max_heading``; the best has the smallest lateral distance +
    2 m/rad x heading error. A standing ego (``moving`` False) whose heading is unreliable still
    needs the heading test: parked cars face their lane.
    """
    out = np.full(len(centers), -1, dtype=np.int64)
    points = shapely.points(centers)
    pairs = smap.tree.query(points, predicate="dwithin", distance=1.0)
    best = np.full(len(centers), np.inf)
    for pi, li in zip(*pairs, strict=True):
        lane = smap.lanes[li]
        nearest = Polyline.build(lane.centerline).project(centers[pi:pi + 1])
        d, k = float(nearest.distance[0]), int(nearest.segment[0])
        herr = abs(float(wrap_angle(headings[pi] - lane.headings[k])))
        if herr > max_heading:
            continue
        cost = d + 2.0 * herr
        if cost < best[pi]:
            best[pi], out[pi] = cost, li
    return out


def route_for_window(smap: ScenarioMap, matched: np.ndarray, centers: np.ndarray, first: int,
                     route_ahead_m: float, route_behind_m: float = 20.0) -> tuple[list[int], np.ndarray]:
    """Route lane indices (driving order) and global centerline from matches at steps >= ``first``.

    The centerline starts at least ``route_behind_m`` behind the first matched pose: a window whose
    history already sits in a junction connector (an ego waiting at the stop line) gets the lane it
    came from, along the straightest predecessors; otherwise its centerline would begin ahead of the ego."""
    seq = matched[first:]
    pts = centers[first:]
    runs: list[tuple[int, int, int]] = []  # (lane, first step, last step)
    for t, li in enumerate(seq):
        if li < 0:
            continue
        if runs and runs[-1][0] == li:
            runs[-1] = (li, runs[-1][1], t)
        else:
            runs.append((int(li), t, t))
    if not runs:
        return [], np.zeros((0, 2))
    pieces: list[np.ndarray] = []
    for r, (li, t_in, t_out) in enumerate(runs):
        xy = smap.lanes[li].centerline
        line = LineString(xy)
        s_in = 0.0 if r == 0 else line.project(shapely.Point(pts[t_in]))
        s_out = line.length if r == len(runs) - 1 else line.project(shapely.Point(pts[t_out]))
        if s_out <= s_in + 1e-6:
            continue
        pieces.append(_sub_polyline(xy, s_in, s_out))
    order = list(dict.fromkeys(li for li, _, _ in runs))
    visited = set(order)
    # extend behind the first matched pose along the straightest predecessors
    head_lane = runs[0][0]
    behind = LineString(smap.lanes[head_lane].centerline).project(shapely.Point(pts[runs[0][1]]))
    while pieces and behind < route_behind_m:
        pred = [j for j in smap.predecessors(head_lane) if j not in visited]
        if not pred:
            break
        h_start = smap.lanes[head_lane].headings[0]
        prv = min(pred, key=lambda j: abs(float(wrap_angle(smap.lanes[j].headings[0] - h_start))))
        pieces.insert(0, smap.lanes[prv].centerline)
        order.insert(0, prv)
        visited.add(prv)
        behind += _length(smap.lanes[prv].centerline)
        head_lane = prv
    # extend past the log end along the straightest successors
    last = runs[-1][0]
    ahead = sum(_length(p) for p in pieces) - LineString(np.concatenate(pieces)).project(
        shapely.Point(centers[-1])) if pieces else 0.0
    while ahead < route_ahead_m:
        succ = [j for j in smap.successors.get(last, []) if j not in visited]
        if not succ:
            break
        h_end = smap.lanes[last].headings[-1]
        nxt = min(succ, key=lambda j: abs(float(wrap_angle(smap.lanes[j].headings[-1] - h_end))))
        pieces.append(smap.lanes[nxt].centerline)
        order.append(nxt)
        visited.add(nxt)
        ahead += _length(smap.lanes[nxt].centerline)
        last = nxt
    if not pieces:
        return order, np.zeros((0, 2))
    line = np.concatenate(pieces)
    d = np.hypot(*np.diff(line, axis=0).T)
    line = line[np.r_[True, d > 0.05]]
    return order, line


# --------------------------------------------------------------------------------------------- per-window views


def _poly_to_local(poly: Polygon, origin: np.ndarray, tol: float) -> tuple[np.ndarray, tuple[np.ndarray, ...]]:
    if tol > 0:
        poly = poly.simplify(tol, preserve_topology=True)
    ext = global_to_local(np.asarray(poly.exterior.coords)[:-1, :2], origin)
    holes = tuple(global_to_local(np.asarray(r.coords)[:-1, :2], origin) for r in poly.interiors if len(r.coords) >= 4)
    return ext, holes


def _polygons_of(geom) -> list[Polygon]:
    if geom.is_empty:
        return []
    if isinstance(geom, Polygon):
        return [geom]
    return [p for g in getattr(geom, "geoms", []) for p in _polygons_of(g)]


def ego_map_polygons(smap: ScenarioMap, origin: np.ndarray, route_idx: list[int], radius: float,
                     options: ImportOptions = DEFAULT_OPTIONS) -> list[MapPolygon]:
    """The map within the ego-aligned square of half-size ``radius`` around ``origin`` (rear axle at t0),
    in the ego frame: the drivable area's parts as ROADBLOCKs, its junctions as INTERSECTIONs, then every lane
    touching the square or on the route."""
    c, s = math.cos(origin[2]), math.sin(origin[2])
    corners = radius * np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]])
    window = Polygon(origin[:2] + corners @ np.array([[c, s], [-s, c]]))
    polygons: list[MapPolygon] = []
    for k, part in enumerate(_polygons_of(shapely.intersection(smap.drivable, window))):
        if part.area < 0.5:
            continue
        ext, holes = _poly_to_local(part, origin, options.simplify_tol_m)
        if len(ext) >= 3:
            polygons.append(MapPolygon(f"drivable_{k}", MapType.ROADBLOCK, ext, holes))
    for k, junction in enumerate(smap.junctions):
        for j, part in enumerate(_polygons_of(shapely.intersection(junction, window))):
            if part.area < 0.5:
                continue
            ext, holes = _poly_to_local(part, origin, options.simplify_tol_m)
            if len(ext) >= 3:
                polygons.append(MapPolygon(f"junction_{k}_{j}", MapType.INTERSECTION, ext, holes))
    near = set(int(i) for i in smap.tree.query(window, predicate="intersects")) | set(route_idx)
    for li in sorted(near):
        lane = smap.lanes[li]
        ext, holes = _poly_to_local(lane.polygon, origin, options.simplify_tol_m)
        if len(ext) >= 3:
            polygons.append(MapPolygon(lane.id, lane.type, ext, holes))
    return polygons


def traffic_lights(scenario: dict, lane_ids: dict[str, int], smap: ScenarioMap, t0: int) -> list[TrafficLight]:
    """Red-light masks over the 41 steps for lights on lane connectors (``dynamic_map_states``)."""
    out = []
    for key, light in (scenario.get("dynamic_map_states") or {}).items():
        lane = str(light.get("lane", key)) if isinstance(light, dict) else str(key)
        li = lane_ids.get(lane)
        if li is None or smap.lanes[li].type != MapType.LANE_CONNECTOR:
            continue
        states = (light.get("state") or {}).get("object_state") if isinstance(light, dict) else None
        if states is None:
            continue
        states = list(states)
        idx = np.clip(np.arange(t0, t0 + SIM_STEPS), 0, len(states) - 1) if states else []
        red = np.array([str(states[i]) in RED_LIGHT_STATES for i in idx], dtype=bool)
        if len(red) == SIM_STEPS:
            out.append(TrafficLight(lane, red))
    return out
