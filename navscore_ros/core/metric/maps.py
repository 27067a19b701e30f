"""The metric's per-scene tables (:class:`SceneMaps`): everything that depends on the scene and the config
only, built once per scene by :func:`build_scene_maps` and never changed afterwards.

- map tests: :class:`~navscore_ros.core.geometry.PolygonSet` per role (lanes, route lanes, intersections)
  and the :class:`DrivableArea` (one representation of the drivable area for DAC *and* the lateral rung
  margin, so that "margin < 0" and "DAC = 0" are the same test on the same polygons);
- the route centerline (:class:`~navscore_ros.core.geometry.Polyline` for EP's projections, a
  :class:`~navscore_ros.core.geometry.SegmentGrid` for LK's distance test);
- red lights: the on-route lane connectors with a light that is red at some step;
- tracks: boxes at every step, NAVSIM's first-seen "stopped" test, at-fault scores, the t0-overlap mask
  and the contact pass's window bounds (:class:`TrackTable`);
- HC's history states.

Roadblock connectors are dropped, as NAVSIM does.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property, reduce

import numpy as np
import shapely

from navscore_ros.core import geometry
from navscore_ros.core.geometry import PolygonSet, Polyline, SegmentGrid
from navscore_ros.core.metric.comfort import history_states
from navscore_ros.core.metric.config import DEFAULT_CONFIG, EPDMSConfig
from navscore_ros.core.scene import MapType, Scene, is_agent
from navscore_ros.core.sim import PACIFICA, VehicleParameters, footprint_corners

WINDOW = 4  # ego steps per window of the contact pass's dense prefilter
PREFILTER_MARGIN = 1e-6  # [m] slack of the conservative prefilters (>> coordinate rounding)


def _polygonal(geom):
    """The polygonal part of a geometry: a union can come back as a GeometryCollection holding stray
    line pieces (e.g. from ``make_valid`` of a polygon with a collapsed spike), whose ``boundary`` is
    undefined (None) in shapely 2; the lines have no area, so dropping them leaves the area."""
    if geom.geom_type in ("Polygon", "MultiPolygon"):
        return geom
    parts = [g for g in shapely.get_parts(geom) if g.geom_type in ("Polygon", "MultiPolygon")]
    return shapely.union_all(parts) if parts else shapely.Polygon()


@dataclass(frozen=True)
class DrivableArea:
    """The drivable area: ROADBLOCK, INTERSECTION and CARPARK_AREA polygons.

    ``polygons`` decides containment for both DAC and the rung margins: a point is on the drivable area
    when it is strictly inside one of the polygons (NAVSIM's test). :meth:`signed_distance` takes its
    magnitude from the boundary of the polygons' union (built on first use) and its sign from that same
    containment, so a margin is negative exactly where DAC's corner test fails (-0 for a point exactly on
    the boundary)."""

    polygons: PolygonSet

    @cached_property
    def area(self):
        """The union of the polygons (invalid ones repaired with ``make_valid``), prepared."""
        geoms = [g if g.is_valid else shapely.make_valid(g) for g in self.polygons.geoms]
        area = _polygonal(shapely.union_all(geoms)) if geoms else shapely.Polygon()
        shapely.prepare(area)
        return area

    @cached_property
    def boundary(self):
        return self.area.boundary

    @property
    def empty(self) -> bool:
        return self.area.is_empty

    def contains(self, xy: np.ndarray) -> np.ndarray:
        """(M,) whether each point (M, 2) is on the drivable area (strictly inside one polygon)."""
        return self.polygons.contains_any(xy)

    def signed_distance(self, points: np.ndarray, pad: float = 10.0) -> np.ndarray:
        """Signed distance (...,) of points (..., 2) to the boundary, positive on the drivable area.

        The boundary is clipped to the points' bounding box +- pad first (speed): distances up to pad
        are exact, larger ones are reported as pad."""
        flat = points.reshape(-1, 2)
        if self.empty:
            return np.full(points.shape[:-1], -np.inf)
        lo, hi = flat.min(axis=0) - pad, flat.max(axis=0) + pad
        local = shapely.clip_by_rect(self.boundary, lo[0], lo[1], hi[0], hi[1])
        inside = self.contains(flat)
        if local.is_empty:
            dist = np.full(len(flat), pad)
        else:
            dist = np.minimum(shapely.distance(local, shapely.points(flat)), pad)
        return np.where(inside, dist, -dist).reshape(points.shape[:-1])

    def nearest_boundary_point(self, point: np.ndarray) -> np.ndarray:
        return np.asarray(shapely.get_coordinates(shapely.shortest_line(self.boundary, shapely.Point(point)))[0])

    def __setstate__(self, state: dict) -> None:  # an unpickled union loses its prepared index
        self.__dict__.update(state)
        if "area" in state:
            shapely.prepare(self.area)


def drivable_area(scene: Scene) -> DrivableArea:
    """The drivable area of ``scene`` (what :func:`build_scene_maps` holds as ``drivable``)."""
    return DrivableArea(PolygonSet.build([p for p in scene.map.polygons if p.type.is_drivable]))


@dataclass(frozen=True)
class RedLight:
    """An on-route lane connector with a traffic light: prepared polygon, bounds (4,), red (41,) bool."""

    geom: object
    bounds: np.ndarray
    red: np.ndarray


@dataclass(frozen=True)
class TrackTable:
    """The tracks (A of them) at the 41 steps, as the metric reads them.

    corners (A, 41, 4, 2), centers (A, 41, 2), headings (A, 41), half_length / half_width (A,), valid
    (A, 41) with the config's t0-overlap removal applied (``t0_overlap`` (A,): the track's box touches the
    ego box at t0); stopped (A,): NAVSIM's first-seen test (static objects always; agents whose first-seen
    speed <= 0.05 m/s); at_fault_score (A,): 0 for vehicles/pedestrians/bicycles, 0.5 for static objects.

    Contact-pass tables: rows (7, A * 41) per (track, step) cx, cy, cos, sin, half length, half width,
    valid (one contiguous row per quantity, so that a gather of N tuples gives 7 contiguous (N,) arrays);
    window_lo / window_hi (A * W, K, 2): bounds of the track's box over the observation steps
    [4w + o_k, 4w + o_k + 4) of window w and contact offset o_k (+inf / -inf where the track is absent);
    union_lo / union_hi (A, W, 2): the same over all offsets.
    """

    corners: np.ndarray
    centers: np.ndarray
    headings: np.ndarray
    half_length: np.ndarray
    half_width: np.ndarray
    valid: np.ndarray
    t0_overlap: np.ndarray
    stopped: np.ndarray
    at_fault_score: np.ndarray
    rows: np.ndarray
    window_lo: np.ndarray
    window_hi: np.ndarray
    union_lo: np.ndarray
    union_hi: np.ndarray

    def __len__(self) -> int:
        return len(self.half_length)


def window_starts(t_steps: int) -> np.ndarray:
    return np.arange(0, t_steps, WINDOW)


def overlaps_ego_at_t0(corners: np.ndarray, valid: np.ndarray, vehicle: VehicleParameters = PACIFICA) -> np.ndarray:
    """(A,) which tracks' boxes (corners (A, 4, 2) at t0, present where ``valid`` (A,)) touch the ego box
    at t0: the tracks NAVSIM v2's log replay drops (the metric, the reference planner and the rungs' lead
    choice all ignore them)."""
    out = np.zeros(len(valid), bool)
    present = np.flatnonzero(valid)
    if len(present):
        ego0 = np.broadcast_to(footprint_corners(np.zeros(3), vehicle), (len(present), 4, 2))
        out[present] = geometry.boxes_intersect(ego0, corners[present])
    return out


def _sliding(op, values: np.ndarray, length: int) -> np.ndarray:
    """(A, L - length + 1, 2) ``op`` (np.minimum / np.maximum) of ``values`` (A, L, 2) over each run of
    ``length`` consecutive steps."""
    n = values.shape[1] - length + 1
    return reduce(op, (values[:, j:j + n] for j in range(length)))


def _window_bounds(lo: np.ndarray, hi: np.ndarray, offsets, t_steps: int) -> tuple[np.ndarray, np.ndarray]:
    """(A, W, K, 2) the least ``lo`` and the largest ``hi`` (A, >= t_steps + max offset + WINDOW, 2) over
    the steps [s_w + o_k, min(s_w + WINDOW, t_steps) + o_k) of each window start s_w and offset o_k (what
    ``np.minimum.reduceat(lo[:, o:o + t_steps], window_starts(t_steps), axis=1)`` gives per offset), from
    one sliding minimum / maximum per window length (min and max are exact in any order)."""
    first = window_starts(t_steps)[:, None] + np.asarray(offsets)[None]  # (W, K) first step of each window
    full, last = divmod(t_steps, WINDOW)  # windows of WINDOW steps, then one of ``last`` steps if last > 0
    runs = [(WINDOW, first[:full])] + ([(last, first[full:])] if last else [])
    return tuple(np.concatenate([np.take(_sliding(op, values, length), steps, axis=1) for length, steps in runs], axis=1)
                 for op, values in ((np.minimum, lo), (np.maximum, hi)))


def _over_offsets(op, bounds: np.ndarray) -> np.ndarray:
    """(A, W, 2) ``op`` (np.minimum / np.maximum) of window bounds (A, W, K, 2) over the K offsets
    (= ``bounds.min(2)`` / ``.max(2)``, one array operation per offset instead of a strided reduction)."""
    return np.ascontiguousarray(reduce(op, np.moveaxis(bounds, 2, 0)))


def _track_table(scene: Scene, config: EPDMSConfig) -> TrackTable:
    ag = scene.agents
    st = ag.states
    a = len(ag)
    headings = st[..., 2].copy()
    cos, sin = np.cos(headings), np.sin(headings)
    half_length, half_width = ag.length / 2.0, ag.width / 2.0
    corners = geometry.box_corners(st[..., 0], st[..., 1], cos, sin, half_length[:, None], half_width[:, None])
    centers = st[..., :2].copy()
    logged_valid = ag.valid.copy()
    first = np.argmax(logged_valid, axis=1) if a else np.zeros(0, np.int64)
    first_speed = np.hypot(st[np.arange(a), first, 3], st[np.arange(a), first, 4]) if a else np.zeros(0)
    agent = is_agent(ag.types)
    t0_overlap = overlaps_ego_at_t0(corners[:, 0], logged_valid[:, 0])
    valid = logged_valid & ~t0_overlap[:, None] if config.remove_initial_overlap else logged_valid

    offsets = config.contact_offsets
    t_steps = valid.shape[1]
    hl, hw = half_length[:, None], half_width[:, None]
    rows = np.stack([centers[..., 0], centers[..., 1], cos, sin, np.broadcast_to(hl, cos.shape),
                     np.broadcast_to(hw, cos.shape), valid.astype(float)]).reshape(7, -1)
    ex, ey = geometry.box_extent(cos, sin, hl, hw)
    extent = np.where(valid[..., None], np.stack([ex, ey], -1) + PREFILTER_MARGIN, -np.inf)  # empty box where absent
    tail = np.full((a, max(offsets) + WINDOW, 2), -np.inf)  # no observation past the last step
    extent = np.concatenate([extent, tail], 1)
    padded = np.concatenate([centers, np.zeros_like(tail)], 1)
    window_lo, window_hi = _window_bounds(padded - extent, padded + extent, offsets, t_steps)
    return TrackTable(corners, centers, headings, half_length, half_width, valid, t0_overlap,
                      ~agent | (first_speed <= 5e-2), np.where(agent, 0.0, 0.5), rows,
                      window_lo.reshape(-1, len(offsets), 2), window_hi.reshape(-1, len(offsets), 2),
                      _over_offsets(np.minimum, window_lo), _over_offsets(np.maximum, window_hi))


def _red_lights(scene: Scene, connectors: dict) -> tuple[RedLight, ...]:
    """connectors: {id: prepared shapely polygon} of the scene's lane connectors."""
    m = scene.map
    out = []
    for light in m.traffic_lights:
        geom = connectors.get(light.lane_connector_id)
        if geom is None or light.lane_connector_id not in m.route_lane_ids or not light.red.any():
            continue
        out.append(RedLight(geom, np.asarray(shapely.bounds(geom), float), np.asarray(light.red, bool)))
    return tuple(out)


@dataclass(frozen=True)
class SceneMaps:
    """Everything the metric needs from one scene under one :class:`EPDMSConfig` (see the module doc).

    ``centerline`` (L, 2) is the route centerline; ``centerline_geom`` its shapely line (projections of
    points beyond 1e5 m, where the numpy :class:`Polyline` formula is not used); ``lk_grid`` answers LK's
    "within 0.5 m of the centerline"."""

    token: str
    config: EPDMSConfig
    lanes: PolygonSet
    route_lanes: PolygonSet
    drivable: DrivableArea
    intersections: PolygonSet
    centerline: np.ndarray
    centerline_geom: shapely.LineString
    polyline: Polyline
    lk_grid: SegmentGrid
    red_lights: tuple[RedLight, ...]
    tracks: TrackTable
    history: np.ndarray | None

    def __setstate__(self, state: dict) -> None:  # unpickled geometries lose their prepared index
        self.__dict__.update(state)
        shapely.prepare(self.centerline_geom)
        for light in self.red_lights:
            shapely.prepare(light.geom)


def _shapely_polygons(polygons) -> np.ndarray:
    """(P,) object array of the shapely polygons of ``polygons`` (objects with ``exterior`` and ``holes``,
    ``scene.MapPolygon``): ``shapely.Polygon(exterior, holes)`` of each, built in one vectorised call."""
    if not len(polygons):
        return np.array([], dtype=object)
    rings = [ring for p in polygons for ring in (p.exterior, *p.holes)]
    ring_of = np.repeat(np.arange(len(rings)), [len(ring) for ring in rings])
    polygon_of = np.repeat(np.arange(len(polygons)), [1 + len(p.holes) for p in polygons])
    return shapely.polygons(shapely.linearrings(np.concatenate(rings), indices=ring_of), indices=polygon_of)


def _subset(polygons: PolygonSet, keep: list[int]) -> PolygonSet:
    """The polygons ``keep`` (indices, in order) of ``polygons``: what ``PolygonSet.build`` of those
    alone gives (each polygon's geometry, bounds and certificates are computed from it alone), without
    computing their certificates a second time."""
    idx = np.asarray(keep, np.int64)
    rows = np.concatenate([idx, idx + len(polygons)])  # axes, shift and half hold the u rows, then the v rows
    return PolygonSet(tuple(polygons.ids[i] for i in idx), polygons.geoms[idx], polygons.bounds[idx],
                      polygons.axes[rows], polygons.shift[rows], polygons.half[rows], polygons.sure_below[idx],
                      polygons.unsure_below[idx])


def _polygon_set(polygons: list, geoms: np.ndarray, keep: list[int]) -> PolygonSet:
    """``PolygonSet.build`` of the polygons ``keep`` of ``polygons`` (their shapely polygons ``geoms``)."""
    return PolygonSet.from_geoms(tuple(polygons[i].id for i in keep), geoms[np.asarray(keep, np.int64)])


def build_scene_maps(scene: Scene, config: EPDMSConfig = DEFAULT_CONFIG) -> SceneMaps:
    """Build the per-scene tables of ``scene`` for ``config``. Each map polygon's shapely geometry and
    certificates are computed once: route lanes and intersections are subsets of the lanes and of the
    drivable polygons, a red light's polygon is its lane connector's."""
    m = scene.map
    kept = [p for p in m.polygons if p.type != MapType.ROADBLOCK_CONNECTOR]  # dropped, as NAVSIM does
    geoms = _shapely_polygons(kept)
    lanes = [i for i, p in enumerate(kept) if p.type in (MapType.LANE, MapType.LANE_CONNECTOR)]
    drivable = [i for i, p in enumerate(kept) if p.type.is_drivable]  # what drivable_area(scene) holds
    lane_set = _polygon_set(kept, geoms, lanes)
    drivable_set = _polygon_set(kept, geoms, drivable)
    connectors = {kept[i].id: geoms[i] for i in lanes if kept[i].type == MapType.LANE_CONNECTOR}
    centerline = np.asarray(m.centerline, dtype=np.float64).reshape(-1, 2)
    centerline_geom = shapely.LineString(centerline)
    shapely.prepare(centerline_geom)
    return SceneMaps(
        token=scene.token, config=config,
        lanes=lane_set,
        route_lanes=_subset(lane_set, [j for j, i in enumerate(lanes) if kept[i].id in m.route_lane_ids]),
        drivable=DrivableArea(drivable_set),
        intersections=_subset(drivable_set, [j for j, i in enumerate(drivable) if kept[i].type == MapType.INTERSECTION]),
        centerline=centerline, centerline_geom=centerline_geom, polyline=Polyline.build(centerline),
        lk_grid=SegmentGrid.build(centerline, config.lk_max_deviation),
        red_lights=_red_lights(scene, connectors), tracks=_track_table(scene, config), history=history_states(scene),
    )
