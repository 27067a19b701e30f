"""NAVSIM v2.2 EPDMS (and v1 PDMS) sub-metrics, batched over candidates x steps x agents.

This module scores *simulated ego states* ``(N, 41, 11)`` (NAVSIM ``StateIndex`` columns, ego frame at
t0) against one :class:`~navscore_ros.core.scene.Scene`. It follows ``spec/epdms_navsim.md`` §3-5 and
the quirks of §9; every deliberate deviation is a named option of :class:`EPDMSConfig`, documented
there and in ``docs/METRIC.md``. ``navscore_ros.core.labeling.label`` is the public entry point
(simulate + score); this module is the scoring half, usable on its own with states simulated elsewhere
(the golden tests feed it NAVSIM's own simulated states).

How the work is split:

- :class:`SceneMaps` holds everything that depends on the scene only (prepared shapely polygons by
  role, the centerline, red-light polygons, agent boxes at every step, first-seen agent speed, the
  t0-overlap mask, the HC history states). It is built once per scene and cached (:func:`scene_maps`).
- :func:`proposal_metrics` computes every per-proposal metric that does not depend on other proposals
  (NC, DAC, DDC, TLC, TTC, LK, raw progress). Proposals in one call never interact, so the reference,
  the human and a whole candidate pool can be stacked into one vectorised call.
- EP normalisation is the only cross-proposal step. :func:`ego_progress` normalises each candidate
  against {reference, that candidate} only (NAVSIM scores one agent trajectory in a batch with the
  reference), never against the rest of the pool; :func:`pdm_closed_scores` is the batch-wide variant
  that PDM-Closed uses to pick its proposal.
- :func:`score_states` assembles the :class:`Labels` (human filter, EC, EPDMS, PDMS).

Geometry: ego and agent boxes are oriented rectangles, tested against each other with the separating
axis theorem in numpy (touching counts as intersecting, like shapely ``intersects``) in one contact
pass shared by NC and TTC, after conservative window-bounds prefilters. Map tests are strict
point-in-polygon (a point on a boundary is outside, like NAVSIM's ``contains``): numpy decides with
rectangle certificates that shapely checked when the scene was cached, and shapely's ``contains_xy``
decides the points the certificates leave open (:class:`PolygonSet`). LK's distance and EP's
projection on the centerline are numpy too, with shapely for the near-ties. Everything that is a
scene constant (map tables, the reference's and the human's states and scores) is computed once per
scene. ``docs/METRIC.md`` (implementation notes) lists each shortcut and why it is exact.
"""

from __future__ import annotations

import weakref
from collections import OrderedDict
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np
import shapely
from scipy.signal import savgol_filter

from navscore_ros.core import sim
from navscore_ros.core.scene import SIM_DT, SIM_STEPS, MapType, Scene, SceneValidationError

SUBSCORES = ("NC", "DAC", "DDC", "TLC", "EP", "TTC", "LK", "HC", "EC")
MULTIPLIERS = ("NC", "DAC", "DDC", "TLC")
HUMAN_FILTERED = ("NC", "DAC", "DDC", "TLC", "EP", "TTC", "LK", "HC")  # EC is never filtered

# NAVSIM StateIndex columns
X, Y, HEADING, VX, VY, AX, AY, STEER, STEER_RATE, YAW_RATE, YAW_ACC = range(11)
N_STATE = 11

# nuPlan Chrysler Pacifica (spec §2.3), from the simulator
_REAR_AXLE_TO_CENTER = sim.PACIFICA.rear_axle_to_center

_AHEAD = np.deg2rad(30.0)
_BEHIND = np.deg2rad(150.0)


@dataclass(frozen=True)
class EPDMSConfig:
    """Scoring options. The defaults reproduce NAVSIM v2.2 (post-#151) one-stage scoring.

    Every field that differs from its default is a deliberate deviation and shows in
    :attr:`metric_version`, so numbers from different settings are never compared by accident.

    human_filter: apply NAVSIM's human filter (spec §5.2) when the scene has a human trajectory.
    filter_recomputes_score: True = post-#151 (v2.2): EPDMS is recomputed from the filtered columns.
        False = pre-fix: the displayed columns are filtered but EPDMS uses the unfiltered ones.
    ep_variant: "v2" (raw progress over the masked best of {reference, candidate}) or "v1"
        (masked numerator with NC*DAC; spec §4 EP).
    remove_initial_overlap: v2 log replay drops every track whose box intersects the ego box at t0.
        False = v1 behaviour (those tracks count).
    ttc_last_step: last evaluated TTC step (v2: 31, so that t + 9 <= 40).
    ec_frame_interval: seconds between the previous frame and this one (EC overlap offset).
    """

    human_filter: bool = True
    filter_recomputes_score: bool = True
    ep_variant: str = "v2"
    remove_initial_overlap: bool = True
    ttc_last_step: int = 31
    ec_frame_interval: float = 0.5
    # constants of NAVSIM's PDMScorerConfig (spec §10); not meant to be changed
    stopped_speed: float = 5e-2
    ttc_stopped_speed: float = 5e-3
    ttc_offsets: tuple[int, ...] = (0, 3, 6, 9)
    ddc_horizon_steps: int = 10
    ddc_compliance: float = 2.0
    ddc_violation: float = 6.0
    progress_threshold: float = 5.0
    lk_max_deviation: float = 0.5
    lk_steps: int = 20

    def __post_init__(self):
        if self.ep_variant not in ("v1", "v2"):
            raise ValueError(f"EPDMSConfig.ep_variant must be 'v1' or 'v2', got {self.ep_variant!r}")
        if not 0.0 < self.ec_frame_interval < 0.55:
            raise ValueError(f"EPDMSConfig.ec_frame_interval must be in (0, 0.55) s, got {self.ec_frame_interval}")
        if not self.ttc_offsets or min(self.ttc_offsets) < 0:
            raise ValueError(f"EPDMSConfig.ttc_offsets must be non-negative steps, got {self.ttc_offsets}")
        if not 0 <= self.ttc_last_step <= SIM_STEPS - 1 - max(self.ttc_offsets):
            raise ValueError(f"EPDMSConfig.ttc_last_step {self.ttc_last_step} leaves the 41-step observation")

    @property
    def metric_version(self) -> str:
        """E.g. ``epdms-navsim-v2.2-postfix``; non-default options are appended (``+ep-v1``)."""
        version = "epdms-navsim-v2.2-" + ("postfix" if self.filter_recomputes_score else "prefix")
        if not self.human_filter:
            version += "+no-human-filter"
        if self.ep_variant != "v2":
            version += "+ep-" + self.ep_variant
        if not self.remove_initial_overlap:
            version += "+keep-t0-overlap"
        if self.ttc_last_step != 31:
            version += f"+ttc-steps-0-{self.ttc_last_step}"
        return version


DEFAULT_CONFIG = EPDMSConfig()


# ----------------------------------------------------------------------------------------------------
# Footprints
# ----------------------------------------------------------------------------------------------------


def ego_corners(states: np.ndarray) -> np.ndarray:
    """Ego box corners (..., 4, 2) in NAVSIM's ring order FL, RL, RR, FR (``sim.footprint_corners``)."""
    return sim.footprint_corners(states)


def ego_centers(states: np.ndarray) -> np.ndarray:
    """Ego box centres (..., 2): rear axle + 1.461 m along the heading (``sim.center_of``)."""
    return sim.center_of(states)


def box_corners(cx, cy, c, s, half_length, half_width) -> np.ndarray:
    """Corners (..., 4, 2) FL, RL, RR, FR of boxes centred at (cx, cy) with heading (cos, sin) = (c, s)."""
    fx, fy = half_length * c, half_length * s  # forward half-extent
    lx, ly = -half_width * s, half_width * c  # left half-extent
    xs = np.stack([cx + fx + lx, cx - fx + lx, cx - fx - lx, cx + fx - lx], -1)
    ys = np.stack([cy + fy + ly, cy - fy + ly, cy - fy - ly, cy + fy - ly], -1)
    return np.stack([xs, ys], -1)


def _box_axes(corners: np.ndarray) -> np.ndarray:
    """The two edge directions (..., 2, 2) of rectangles given as corners FL, RL, RR, FR."""
    return np.stack([corners[..., 0, :] - corners[..., 1, :], corners[..., 0, :] - corners[..., 3, :]], -2)


def _project(axes: np.ndarray, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Min and max (K, M) of the projections of points (K, P, 2) on axes (K, M, 2)."""
    proj = [axes[..., 0] * pts[:, None, p, 0] + axes[..., 1] * pts[:, None, p, 1] for p in range(pts.shape[1])]
    lo, hi = proj[0], proj[0]
    for v in proj[1:]:
        lo, hi = np.minimum(lo, v), np.maximum(hi, v)
    return lo, hi


def _separated(axes: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Whether point sets a (K, Pa, 2) and b (K, Pb, 2) are strictly separated along any axis (K, M, 2)."""
    alo, ahi = _project(axes, a)
    blo, bhi = _project(axes, b)
    return np.any((ahi < blo) | (bhi < alo), axis=-1)


def boxes_intersect(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Closed oriented rectangles a, b (K, 4, 2) intersect (touching counts), by the separating axis test."""
    if len(a) == 0:
        return np.zeros(0, bool)
    axes = np.concatenate([_box_axes(a), _box_axes(b)], axis=1)
    return ~_separated(axes, a, b)


def segment_intersects_box(p: np.ndarray, q: np.ndarray, box: np.ndarray) -> np.ndarray:
    """Closed segments p-q (K, 2) intersect closed rectangles (K, 4, 2) (separating axis test)."""
    if len(p) == 0:
        return np.zeros(0, bool)
    d = q - p
    normal = np.stack([-d[:, 1], d[:, 0]], -1)[:, None, :]
    axes = np.concatenate([_box_axes(box), normal], axis=1)
    return ~_separated(axes, np.stack([p, q], 1), box)


def relative_angle(origin_xy: np.ndarray, heading: np.ndarray, target_xy: np.ndarray) -> np.ndarray:
    """nuPlan's angle between the heading vector and the vector origin -> target (NaN when they coincide)."""
    v = target_xy - origin_xy
    with np.errstate(invalid="ignore", divide="ignore"):
        dot = (np.cos(heading) * v[..., 0] + np.sin(heading) * v[..., 1]) / np.hypot(v[..., 0], v[..., 1])
        return np.arccos(dot)


# ----------------------------------------------------------------------------------------------------
# Per-scene structures (built once, cached)
# ----------------------------------------------------------------------------------------------------


_FRAME_MARGIN = 1e-6  # [m] slack of the rectangle certificates of PolygonSet (>> coordinate rounding)
_FRAME_MAX_COORD = 1e5  # [m] the certificates are used for points within this range only


def _frame_rectangle(frame: np.ndarray, hu: float, hv: float) -> shapely.Polygon:
    """The rectangle {p : |p.a - ku| <= hu, |p.b - kv| <= hv} of a frame (ax, ay, ku, kv), b = (-ay, ax)."""
    ax, ay, ku, kv = frame
    n2 = ax * ax + ay * ay
    corners = [((ku + su * hu) * ax - (kv + sv * hv) * ay, (ku + su * hu) * ay + (kv + sv * hv) * ax)
               for su, sv in ((1, 1), (-1, 1), (-1, -1), (1, -1))]
    return shapely.Polygon([(x / n2, y / n2) for x, y in corners])


def _rectangle_certificates(geom) -> tuple[np.ndarray, float, float, float, float]:
    """Frame (ax, ay, ku, kv), half sizes (hu, hv) and the certified thresholds (sure_below,
    unsure_below) of one polygon (see PolygonSet)."""
    m = _FRAME_MARGIN
    x0, y0, x1, y1 = shapely.bounds(geom)
    frames = []
    env = shapely.oriented_envelope(geom)  # the minimum rotated rectangle
    if env.geom_type == "Polygon":
        q = np.asarray(env.exterior.coords)[:4]
        edge = q[1] - q[0]
        length = float(np.hypot(edge[0], edge[1]))
        if length > 0:
            a = edge / length
            u, v = q @ a, q[:, 1] * a[0] - q[:, 0] * a[1]
            ku, kv = float(u.mean()), float(v.mean())
            frames.append((np.array([a[0], a[1], ku, kv]), float(np.abs(u - ku).max()), float(np.abs(v - kv).max())))
    frames.append((np.array([1.0, 0.0, (x0 + x1) / 2, (y0 + y1) / 2]), (x1 - x0) / 2, (y1 - y0) / 2))  # bounds
    for frame, hu, hv in frames:
        if shapely.covers(_frame_rectangle(frame, hu + m / 4, hv + m / 4), geom):
            inner = min(hu, hv) > m and shapely.contains_properly(geom, _frame_rectangle(frame, hu - m / 4, hv - m / 4))
            return frame, hu, hv, (-m if inner else -np.inf), m
    return np.array([1.0, 0.0, 0.0, 0.0]), 0.0, 0.0, -np.inf, np.inf  # no certificate: shapely decides


@dataclass
class PolygonSet:
    """Prepared shapely polygons of one role, with rectangle certificates for a fast exact numpy test.

    Each polygon has a frame (unit axis a, offsets ku, kv; b = a rotated by 90 deg) in which a point has
    coordinates u = p.a - ku, v = p.b - kv, half sizes (hu, hv) and the rectangle "distance"
    s = max(|u| - hu, |v| - hv) (negative inside the rectangle R(hu, hv) = {|u| <= hu, |v| <= hv}).
    When the set is built shapely checks that the polygon lies within R(hu + m/4, hv + m/4) (so a point
    with s >= m, i.e. outside R(hu + m/2, hv + m/2), is certainly not strictly inside) and, where it
    holds, that R(hu - m/4, hv - m/4) lies strictly inside the polygon (so a point with s < -m certainly
    is; ``sure_below`` = -m, else -inf). The frame is the minimum rotated rectangle (lanes and
    roadblocks are long rotated strips, whose axis-aligned bounds would hold most of the scene), else
    the bounds. With m = 1e-6 m far above the rounding of s (< 1e-9 m for coordinates below 1e5 m)
    both conclusions are exact; only the points in between (within ~1e-6 m of a rectangular polygon's
    boundary, or anywhere inside the outer rectangle of a polygon without an inner one) go to shapely's
    ``contains_xy``. The answer is therefore shapely's strict containment everywhere (a point on a
    boundary is outside).
    """

    ids: tuple[str, ...]
    geoms: np.ndarray
    bounds: np.ndarray  # (P, 4) xmin, ymin, xmax, ymax
    axes: np.ndarray  # (2P, 2): rows a_p (u) then b_p (v)
    shift: np.ndarray  # (2P, 1): ku_p then kv_p
    half: np.ndarray  # (2P, 1): hu_p then hv_p
    sure_below: np.ndarray  # (P, 1): s below this -> inside
    unsure_below: np.ndarray  # (P, 1): s at or above this -> outside; in between -> shapely

    @staticmethod
    def build(polygons) -> PolygonSet:
        geoms = np.array([shapely.Polygon(p.exterior, [h for h in p.holes]) for p in polygons], dtype=object)
        if len(geoms):
            shapely.prepare(geoms)
        bounds = shapely.bounds(geoms) if len(geoms) else np.zeros((0, 4))
        certs = [_rectangle_certificates(g) for g in geoms]
        frames = np.array([c[0] for c in certs]).reshape(-1, 4)
        axes = np.concatenate([frames[:, :2], np.stack([-frames[:, 1], frames[:, 0]], 1)])
        column = lambda values: np.array(values, dtype=np.float64).reshape(-1, 1)  # noqa: E731
        return PolygonSet(tuple(p.id for p in polygons), geoms, np.asarray(bounds, dtype=np.float64).reshape(-1, 4),
                          axes, column([*frames[:, 2], *frames[:, 3]]), column([c[1] for c in certs] + [c[2] for c in certs]),
                          column([c[3] for c in certs]), column([c[4] for c in certs]))

    def __len__(self) -> int:
        return len(self.ids)

    def contains(self, xy: np.ndarray) -> np.ndarray:
        """(P, M) strict containment of points xy (M, 2) in each polygon (boundary points are outside)."""
        x, y = xy[:, 0], xy[:, 1]
        p = len(self)
        if len(x) == 0 or p == 0:
            return np.zeros((p, len(x)), bool)
        if np.abs(xy).max() >= _FRAME_MAX_COORD:  # beyond the certificates' rounding analysis
            return np.stack([shapely.contains_xy(g, x, y) for g in self.geoms])
        uv = np.abs(self.axes @ xy.T - self.shift) - self.half  # (2P, M): |u| - hu, then |v| - hv
        s = np.maximum(uv[:p], uv[p:])
        sure = s < self.sure_below
        pi, mi = np.nonzero((s < self.unsure_below) & ~sure)
        if len(pi):
            cuts = np.flatnonzero(np.diff(pi)) + 1
            for chunk in np.split(np.arange(len(pi)), cuts):
                i, idx = pi[chunk[0]], mi[chunk]
                sure[i, idx] = shapely.contains_xy(self.geoms[i], x[idx], y[idx])
        return sure

    def contains_any(self, xy: np.ndarray) -> np.ndarray:
        """(M,) whether each point is strictly inside at least one polygon."""
        return self.contains(xy).any(axis=0) if len(self) else np.zeros(len(xy), bool)


@dataclass
class SceneMaps:
    """Everything the metric needs from one scene, in array / prepared-geometry form.

    Agents: ``corners`` (A, 41, 4, 2), ``centers`` (A, 41, 2), ``valid`` (A, 41); ``stopped`` (A,) is
    NAVSIM's first-seen test (static objects always; agents whose first-seen speed <= 0.05 m/s);
    ``at_fault_score`` (A,) is 0 for vehicles/pedestrians/bicycles and 0.5 for static objects;
    ``t0_overlap`` (A,) marks tracks whose box intersects the ego box at t0 (v2 log replay drops them).
    ``red_lights``: (prepared polygon, bounds (4,), red (41,) bool) for each on-route lane connector
    with a polygon and a light. ``history`` (14, 11): HC's history states, or None without history.
    """

    token: str
    lanes: PolygonSet
    route_lanes: PolygonSet
    drivable: PolygonSet
    intersections: PolygonSet
    centerline: shapely.LineString
    centerline_segments: shapely.STRtree  # the centerline's segments, for LK's distance test
    centerline_coords: np.ndarray  # (L, 2) the centerline's points
    red_lights: list[tuple[object, np.ndarray, np.ndarray]]
    corners: np.ndarray
    centers: np.ndarray
    headings: np.ndarray
    half_length: np.ndarray
    half_width: np.ndarray
    valid: np.ndarray
    radius: np.ndarray
    stopped: np.ndarray
    at_fault_score: np.ndarray
    t0_overlap: np.ndarray
    history: np.ndarray | None
    notes: dict = field(default_factory=dict)
    derived: dict = field(default_factory=dict, repr=False)  # lazily built per-config tables (contact pass)

    def agent_valid(self, config: EPDMSConfig) -> np.ndarray:
        if config.remove_initial_overlap:
            return self.valid & ~self.t0_overlap[:, None]
        return self.valid


def build_scene_maps(scene: Scene) -> SceneMaps:
    """Build the per-scene structures (no caching; see :func:`scene_maps`)."""
    m = scene.map
    kept = [p for p in m.polygons if p.type != MapType.ROADBLOCK_CONNECTOR]  # dropped, as NAVSIM does
    lanes = [p for p in kept if p.type in (MapType.LANE, MapType.LANE_CONNECTOR)]
    lanes_set = PolygonSet.build(lanes)
    route = PolygonSet.build([p for p in lanes if p.id in m.route_lane_ids])
    drivable = PolygonSet.build([p for p in kept if p.type.is_drivable])
    isec = PolygonSet.build([p for p in kept if p.type == MapType.INTERSECTION])
    centerline = shapely.LineString(m.centerline)
    shapely.prepare(centerline)

    connectors = {p.id: p for p in kept if p.type == MapType.LANE_CONNECTOR}
    red_lights, not_on_route = [], []
    for light in m.traffic_lights:
        poly = connectors.get(light.lane_connector_id)
        if poly is None or light.lane_connector_id not in m.route_lane_ids:
            not_on_route.append(light.lane_connector_id)
            continue
        if not light.red.any():
            continue
        geom = shapely.Polygon(poly.exterior, list(poly.holes))
        shapely.prepare(geom)
        red_lights.append((geom, np.asarray(shapely.bounds(geom), float), np.asarray(light.red, bool)))

    ag = scene.agents
    st = ag.states
    corners = box_corners(st[..., 0], st[..., 1], np.cos(st[..., 2]), np.sin(st[..., 2]),
                          ag.length[:, None] / 2.0, ag.width[:, None] / 2.0)
    centers = st[..., :2].copy()
    valid = ag.valid.copy()
    a = len(ag)
    first = np.argmax(valid, axis=1) if a else np.zeros(0, np.int64)
    first_speed = np.hypot(st[np.arange(a), first, 3], st[np.arange(a), first, 4]) if a else np.zeros(0)
    is_agent = np.isin(ag.types, [0, 1, 2])  # AgentType VEHICLE, PEDESTRIAN, BICYCLE
    stopped = ~is_agent | (first_speed <= 5e-2)
    at_fault_score = np.where(is_agent, 0.0, 0.5)
    radius = np.hypot(ag.length / 2.0, ag.width / 2.0)
    ego0 = ego_corners(np.zeros(3))
    t0 = np.flatnonzero(valid[:, 0]) if a else np.zeros(0, np.int64)
    t0_overlap = np.zeros(a, bool)
    if len(t0):
        t0_overlap[t0] = boxes_intersect(np.broadcast_to(ego0, (len(t0), 4, 2)), corners[t0, 0])
    return SceneMaps(
        token=scene.token, lanes=lanes_set, route_lanes=route, drivable=drivable, intersections=isec,
        centerline=centerline, centerline_coords=np.asarray(m.centerline, dtype=np.float64).reshape(-1, 2),
        centerline_segments=shapely.STRtree(shapely.linestrings(
            np.stack([m.centerline[:-1], m.centerline[1:]], 1))), red_lights=red_lights, corners=corners, centers=centers,
        headings=st[..., 2].copy(), half_length=ag.length / 2.0, half_width=ag.width / 2.0, valid=valid,
        radius=radius, stopped=stopped, at_fault_score=at_fault_score, t0_overlap=t0_overlap,
        history=history_states(scene),
        notes={"red_lights_not_on_route": not_on_route,
               "dropped_polygons": [p.id for p in m.polygons if p.type == MapType.ROADBLOCK_CONNECTOR]},
    )


_CACHE: OrderedDict[str, tuple[weakref.ref, SceneMaps]] = OrderedDict()
_CACHE_SIZE = 64


def scene_maps(scene: Scene) -> SceneMaps:
    """The cached :class:`SceneMaps` of ``scene``, keyed on its token (rebuilt if the token now names
    a different Scene object, so two scenes sharing a token never share structures)."""
    hit = _CACHE.get(scene.token)
    if hit is not None and hit[0]() is scene:
        _CACHE.move_to_end(scene.token)
        return hit[1]
    maps = build_scene_maps(scene)
    _CACHE[scene.token] = (weakref.ref(scene), maps)
    while len(_CACHE) > _CACHE_SIZE:
        _CACHE.popitem(last=False)
    return maps


def history_states(scene: Scene) -> np.ndarray | None:
    """HC's history (spec §4 HC): the logged past interpolated at 0.1 s from its first time up to but
    excluding 0, with the last sample (-0.1 s) dropped as well: (14, 11) for NAVSIM's -1.5..0 history.
    Yaw rate, yaw acceleration and steering are 0 (interpolated EgoStates lose them). None without history."""
    ego = scene.ego
    times = ego.history_times
    if len(times) < 2:
        return None
    n = int(round(-times[0] / SIM_DT))
    query = times[0] + SIM_DT * np.arange(n)  # -1.5 .. -0.1
    query = query[:-1]  # drop -0.1 s as NAVSIM does
    if len(query) == 0:
        return None
    out = np.zeros((len(query), N_STATE))
    out[:, X] = np.interp(query, times, ego.history_poses[:, 0])
    out[:, Y] = np.interp(query, times, ego.history_poses[:, 1])
    out[:, HEADING] = np.interp(query, times, np.unwrap(ego.history_poses[:, 2]))
    out[:, HEADING] = (out[:, HEADING] + np.pi) % (2 * np.pi) - np.pi
    for col, src, k in ((VX, ego.history_velocities, 0), (VY, ego.history_velocities, 1),
                        (AX, ego.history_accelerations, 0), (AY, ego.history_accelerations, 1)):
        out[:, col] = np.interp(query, times, src[:, k])
    return out


# ----------------------------------------------------------------------------------------------------
# Per-proposal metrics
# ----------------------------------------------------------------------------------------------------


@dataclass
class ProposalMetrics:
    """Per-proposal results (arrays (B,)) that do not depend on other proposals."""

    NC: np.ndarray
    DAC: np.ndarray
    DDC: np.ndarray
    TLC: np.ndarray
    TTC: np.ndarray
    LK: np.ndarray
    progress: np.ndarray  # raw progress along the centerline [m], >= 0

    @property
    def multiplier(self) -> np.ndarray:
        return self.NC * self.DAC * self.DDC * self.TLC

    def take(self, idx) -> ProposalMetrics:
        return ProposalMetrics(*(getattr(self, f)[idx] for f in ("NC", "DAC", "DDC", "TLC", "TTC", "LK", "progress")))


@dataclass
class _Ego:
    """Per-step ego geometry and map relations of a batch of proposals (arrays (B, T, ...))."""

    corners: np.ndarray
    centers: np.ndarray
    rear: np.ndarray
    speed: np.ndarray
    heading: np.ndarray
    multiple_lanes: np.ndarray
    non_drivable: np.ndarray
    oncoming: np.ndarray
    center_in_isec: np.ndarray
    rear_in_isec: np.ndarray
    cos: np.ndarray  # cos / sin of the heading (B, T)
    sin: np.ndarray
    step_motion: np.ndarray  # (B, T, 2) speed * 0.1 s along the heading: TTC's translation per offset step
    extent: np.ndarray  # (B, T, 2) half sizes of the box's axis-aligned bounds plus 1e-6 m (prefilters only)
    table: np.ndarray  # (6, B * T) cx, cy, step motion x, y, cos, sin: one gather per contact tuple


_ALL_FOUR = np.frombuffer(np.ones(4, bool).tobytes(), np.uint32)[0]  # four True bytes read as one uint32


def _corner_flags(inside: np.ndarray) -> np.ndarray:
    """The four corner booleans of each box, (..., 4 * M) -> (..., M) uint32 (one byte per corner):
    0 = no corner, ``_ALL_FOUR`` = every corner. Reading the 4 bytes as one integer replaces numpy's
    slow reductions over a length-4 axis (numpy booleans are the bytes 0 and 1)."""
    inside = np.ascontiguousarray(inside, dtype=bool)
    return inside.reshape(inside.shape[:-1] + (-1, 4)).view(np.uint32)[..., 0]


def _ego_areas(maps: SceneMaps, states: np.ndarray) -> _Ego:
    """Footprints and NAVSIM's per-step ego areas (spec §3.1) with strict point-in-polygon tests."""
    b, t_steps = states.shape[:2]
    corners = ego_corners(states)  # (B, T, 4, 2)
    centers = ego_centers(states)  # (B, T, 2)
    flat_corners = corners.reshape(-1, 2)
    if len(maps.lanes):
        in_lane = _corner_flags(maps.lanes.contains(flat_corners))  # (P, B * T)
        multiple_lanes = ((in_lane != 0).sum(0) > 1) & ~(in_lane == _ALL_FOUR).any(0)
        multiple_lanes = multiple_lanes.reshape(b, t_steps)
    else:
        multiple_lanes = np.zeros((b, t_steps), bool)
    covered = _corner_flags(maps.drivable.contains_any(flat_corners)).reshape(b, t_steps) == _ALL_FOUR
    flat_centers = centers.reshape(-1, 2)
    rear = states[..., :2]
    heading = states[..., HEADING]
    cos, sin = np.cos(heading), np.sin(heading)
    speed = np.hypot(states[..., VX], states[..., VY])
    step_motion = (speed * SIM_DT)[..., None] * np.stack([cos, sin], -1)
    table = np.stack([centers[..., 0], centers[..., 1], step_motion[..., 0], step_motion[..., 1], cos, sin]).reshape(6, -1)
    extent = np.stack(_box_extent(cos, sin, _EGO_HALF_LENGTH, _EGO_HALF_WIDTH), -1) + _MARGIN
    return _Ego(
        corners=corners, centers=centers, rear=rear, speed=speed, heading=heading,
        cos=cos, sin=sin, step_motion=step_motion, table=table, extent=extent,
        multiple_lanes=multiple_lanes, non_drivable=~covered,
        oncoming=~maps.route_lanes.contains_any(flat_centers).reshape(b, t_steps),
        center_in_isec=maps.intersections.contains_any(flat_centers).reshape(b, t_steps),
        rear_in_isec=maps.intersections.contains_any(rear.reshape(-1, 2)).reshape(b, t_steps),
    )


def _driving_direction(ego: _Ego, config: EPDMSConfig) -> np.ndarray:
    """DDC: the largest oncoming progress over any 1 s window (11 samples), intersections excluded."""
    b, t_steps = ego.oncoming.shape
    step = np.zeros((b, t_steps))
    d = np.diff(ego.centers, axis=1)
    step[:, 1:] = np.hypot(d[..., 0], d[..., 1])
    step = np.where(ego.oncoming & ~ego.center_in_isec, step, 0.0)
    csum = np.cumsum(step, axis=1)
    h = config.ddc_horizon_steps
    window = csum.copy()
    window[:, h + 1:] -= csum[:, : t_steps - h - 1]
    worst = window.max(1)
    return np.where(worst < config.ddc_compliance, 1.0, np.where(worst < config.ddc_violation, 0.5, 0.0))


def _traffic_lights(maps: SceneMaps, ego: _Ego) -> np.ndarray:
    """TLC: 0 when the ego box intersects a red on-route lane connector at any step (t = 0 included).

    A box with a corner strictly inside the connector intersects it; only the remaining boxes whose
    bounds (grown by 1e-6 m) overlap the connector's are tested with shapely ``intersects``."""
    b, t_steps = ego.speed.shape
    tlc = np.ones(b)
    if not maps.red_lights:
        return tlc
    lo, hi = ego.centers - ego.extent, ego.centers + ego.extent  # (B, T, 2)
    for geom, (x0, y0, x1, y1), red in maps.red_lights:
        cand = red[None, :t_steps] & (hi[..., 0] >= x0) & (lo[..., 0] <= x1) & (hi[..., 1] >= y0) & (lo[..., 1] <= y1)
        bi, ti = np.nonzero(cand & (tlc[:, None] > 0))
        if not len(bi):
            continue
        ring = ego.corners[bi, ti]  # (K, 4, 2)
        inside = shapely.contains_xy(geom, ring[..., 0].ravel(), ring[..., 1].ravel()).reshape(-1, 4).any(1)
        hit = inside.copy()
        rest = np.flatnonzero(~inside & ~np.isin(bi, bi[inside]))
        if len(rest):
            boxes = shapely.polygons(np.concatenate([ring[rest], ring[rest, :1]], 1))
            hit[rest] = shapely.intersects(boxes, geom)
        tlc[np.unique(bi[hit])] = 0.0
    return tlc


# ---- box contacts (NC and TTC share one pass) --------------------------------------------------------
#
# NC and TTC both ask "does the ego box at step t, translated by speed * offset * 0.1 s along its
# heading, touch track a's box at step t + offset?" (offset 0 for NC; 0, 3, 6, 9 for TTC). One pass
# answers it for every (proposal, track, step, offset) that can possibly touch:
#   1. a dense bounding-box test per (proposal, track, 4-step window) over all offsets;
#   2. the same per offset on the surviving windows;
#   3. the exact separating-axis test on every (step, offset) tuple of the surviving (window, offset)s.
# Steps 1-2 only reject tuples whose boxes are provably apart (the bounds carry a 1e-6 m safety margin,
# far above the rounding of the coordinates), so the result is that of step 3 on every tuple.

_WINDOW = 4  # ego steps per window of the dense prefilter
_MARGIN = 1e-6  # [m] slack of the conservative prefilters
_EGO_HALF_LENGTH = sim.PACIFICA.half_length
_EGO_HALF_WIDTH = sim.PACIFICA.half_width


def _box_extent(cos, sin, half_length, half_width) -> tuple[np.ndarray, np.ndarray]:
    """Half sizes (x, y) of the axis-aligned bounds of oriented boxes (exact up to rounding)."""
    ac, as_ = np.abs(cos), np.abs(sin)
    return half_length * ac + half_width * as_, half_length * as_ + half_width * ac


def _contact_offsets(config: EPDMSConfig) -> tuple[int, ...]:
    """Offsets [steps] of the contact pass: TTC's, in TTC's loop order, then 0 for NC if TTC lacks it."""
    offs = tuple(int(o) for o in config.ttc_offsets)
    return offs if 0 in offs else offs + (0,)


@dataclass(frozen=True)
class _TrackTable:
    """Scene constants of the contact pass for one validity mask (cached in ``SceneMaps.derived``).

    rows (7, A * 41): per (track, step) cx, cy, cos, sin, half length, half width, valid (one
    contiguous row per quantity, so that a gather of N tuples gives 7 contiguous (N,) arrays).
    window_lo / window_hi (A * W, K, 2): bounds of the track's box over the observation steps
    [4w + o_k, 4w + o_k + 4) of window w and offset o_k (+inf / -inf where the track is absent);
    union_lo / union_hi (A, W, 2): the same over all offsets.
    """

    rows: np.ndarray
    window_lo: np.ndarray
    window_hi: np.ndarray
    union_lo: np.ndarray
    union_hi: np.ndarray


def _window_starts(t_steps: int) -> np.ndarray:
    return np.arange(0, t_steps, _WINDOW)


def _track_table(maps: SceneMaps, config: EPDMSConfig) -> _TrackTable:
    offsets = _contact_offsets(config)
    key = ("tracks", config.remove_initial_overlap, offsets)
    hit = maps.derived.get(key)
    if hit is not None:
        return hit
    valid = maps.agent_valid(config)
    a, t_steps = valid.shape
    cos, sin = np.cos(maps.headings), np.sin(maps.headings)
    hl, hw = maps.half_length[:, None], maps.half_width[:, None]
    rows = np.stack([maps.centers[..., 0], maps.centers[..., 1], cos, sin,
                     np.broadcast_to(hl, cos.shape), np.broadcast_to(hw, cos.shape),
                     valid.astype(float)]).reshape(7, -1)
    ex, ey = _box_extent(cos, sin, hl, hw)
    extent = np.where(valid[..., None], np.stack([ex, ey], -1) + _MARGIN, -np.inf)  # empty box where absent
    tail = np.full((a, max(offsets) + _WINDOW, 2), -np.inf)  # no observation past the last step
    extent = np.concatenate([extent, tail], 1)
    centers = np.concatenate([maps.centers, np.zeros_like(tail)], 1)
    lo, hi = centers - extent, centers + extent
    starts = _window_starts(t_steps)
    window_lo = np.stack([np.minimum.reduceat(lo[:, o:o + t_steps], starts, axis=1) for o in offsets], 2)
    window_hi = np.stack([np.maximum.reduceat(hi[:, o:o + t_steps], starts, axis=1) for o in offsets], 2)
    table = _TrackTable(rows, window_lo.reshape(-1, len(offsets), 2), window_hi.reshape(-1, len(offsets), 2),
                        window_lo.min(2), window_hi.max(2))
    maps.derived[key] = table
    return table


@dataclass(frozen=True)
class _Contacts:
    """Every touching (proposal, track, step, offset index) of the contact pass, in lexicographic
    (proposal, track, step, offset index) order. ``offsets`` are the pass's offsets (see
    :func:`_contact_offsets`); ``ttc_allowed`` (B, T) marks the steps TTC evaluates."""

    b: np.ndarray
    a: np.ndarray
    t: np.ndarray
    k: np.ndarray
    offsets: tuple[int, ...]
    ttc_allowed: np.ndarray


def _ego_window_bounds(ego: _Ego, offsets, window_allowed: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Bounds (B, W, K, 2) of the ego box over the steps of each window, translated by each offset
    (+inf / -inf where ``window_allowed`` (B, W, K) is False).

    Over a window the box at step t translated by o >= 0 steps is c_t + o m_t +- e_t (centre, step
    motion, half extent), which lies within [min (c - e) + o min m, max (c + e) + o max m]: five
    window reductions on (B, T, 2) arrays instead of reductions over every (step, offset)."""
    extent = ego.extent  # (B, T, 2)
    starts = _window_starts(ego.speed.shape[1])
    lo = np.minimum.reduceat(ego.centers - extent, starts, axis=1)[:, :, None]  # (B, W, 1, 2)
    hi = np.maximum.reduceat(ego.centers + extent, starts, axis=1)[:, :, None]
    motion_lo = np.minimum.reduceat(ego.step_motion, starts, axis=1)[:, :, None]
    motion_hi = np.maximum.reduceat(ego.step_motion, starts, axis=1)[:, :, None]
    o = np.asarray(offsets, float)[:, None]  # (K, 1)
    mask = window_allowed[..., None]
    return np.where(mask, lo + o * motion_lo, np.inf), np.where(mask, hi + o * motion_hi, -np.inf)


def _separating_axis_apart(dx, dy, ego_cos, ego_sin, ag_cos, ag_sin, ag_hl, ag_hw) -> np.ndarray:
    """Whether an ego box and a track box (centre offset (dx, dy) = c_track - c_ego) are strictly
    separated along one of the four box axes (the separating axis theorem for two rectangles).

    Along an axis u the boxes are apart when |d.u| exceeds the sum of their half projections
    (half length |dir.u| + half width |normal.u| each); equality (touching) is not apart, as for
    shapely ``intersects`` on the closed boxes. cos/sin of the heading difference give all the
    |dir.u| terms at once."""
    c = np.abs(ag_cos * ego_cos + ag_sin * ego_sin)  # |cos(heading difference)|
    s = np.abs(ag_sin * ego_cos - ag_cos * ego_sin)  # |sin(heading difference)|
    hl, hw = _EGO_HALF_LENGTH, _EGO_HALF_WIDTH
    apart = np.abs(dx * ego_cos + dy * ego_sin) > hl + ag_hl * c + ag_hw * s  # ego forward axis
    apart |= np.abs(dy * ego_cos - dx * ego_sin) > hw + ag_hl * s + ag_hw * c  # ego left axis
    apart |= np.abs(dx * ag_cos + dy * ag_sin) > ag_hl + hl * c + hw * s  # track forward axis
    apart |= np.abs(dy * ag_cos - dx * ag_sin) > ag_hw + hl * s + hw * c  # track left axis
    return apart


def _box_contacts(maps: SceneMaps, ego: _Ego, config: EPDMSConfig) -> _Contacts:
    """The contact pass (see the section comment): NC uses offset 0 at every step; TTC uses its
    offsets at the steps 0..ttc_last_step where the ego moves (speed >= ttc_stopped_speed)."""
    b, t_steps = ego.speed.shape
    offsets = _contact_offsets(config)
    n_off = len(offsets)
    ttc_allowed = np.zeros((b, t_steps), bool)
    last = config.ttc_last_step + 1
    ttc_allowed[:, :last] = ego.speed[:, :last] >= config.ttc_stopped_speed
    n_windows = len(_window_starts(t_steps))
    allowed = np.zeros((b, n_windows * _WINDOW, n_off), bool)  # (B, 4W, K), False on the padding steps
    allowed[:, :t_steps] = ttc_allowed[:, :, None]
    allowed[:, :t_steps, offsets.index(0)] = True  # NC: every step
    empty = np.zeros(0, np.int64)
    none = _Contacts(empty, empty, empty, empty, offsets, ttc_allowed)
    n_tracks = len(maps.radius)
    if n_tracks == 0:
        return none
    tracks = _track_table(maps, config)
    window_allowed = allowed.reshape(b, n_windows, _WINDOW, n_off).any(2)  # (B, W, K)
    elo, ehi = _ego_window_bounds(ego, offsets, window_allowed)  # (B, W, K, 2)
    # 1. dense (proposal, track, window) test on the bounds over all offsets
    ulo, uhi = elo.min(2), ehi.max(2)
    alo, ahi = tracks.union_lo, tracks.union_hi
    coarse = ((uhi[:, None, :, 0] >= alo[None, :, :, 0]) & (ulo[:, None, :, 0] <= ahi[None, :, :, 0])
              & (uhi[:, None, :, 1] >= alo[None, :, :, 1]) & (ulo[:, None, :, 1] <= ahi[None, :, :, 1]))
    pb, pa, pw = np.nonzero(coarse)
    if not len(pb):
        return none
    # 2. the same per offset, on the surviving windows: (P, K)
    ew, aw = pb * n_windows + pw, pa * n_windows + pw
    e_lo, e_hi = elo.reshape(-1, n_off, 2)[ew], ehi.reshape(-1, n_off, 2)[ew]
    a_lo, a_hi = tracks.window_lo[aw], tracks.window_hi[aw]
    fine = (e_hi >= a_lo) & (e_lo <= a_hi)
    fine = fine[..., 0] & fine[..., 1]
    # 3. expand each window to its (step, offset) tuples, in (step, offset) order
    keep = fine[:, None, :] & allowed.reshape(-1, _WINDOW, n_off)[ew]  # (P, 4, K)
    idx = np.flatnonzero(keep)
    p, rest = np.divmod(idx, _WINDOW * n_off)
    c, k = np.divmod(rest, n_off)
    bi, ai, ti = pb[p], pa[p], pw[p] * _WINDOW + c
    offs = np.asarray(offsets)[k]
    # 4. the exact test
    ex, ey, mx, my, ec, es = np.take(ego.table, bi * t_steps + ti, axis=1)  # (N,) each
    gx, gy, gc, gs, ghl, ghw, gvalid = np.take(tracks.rows, ai * t_steps + ti + offs, axis=1)
    dx, dy = gx - ex - offs * mx, gy - ey - offs * my  # centre offset track - translated ego
    touch = (gvalid > 0) & ~_separating_axis_apart(dx, dy, ec, es, gc, gs, ghl, ghw)
    return _Contacts(bi[touch], ai[touch], ti[touch], k[touch], offsets, ttc_allowed)


def _first_of_each_pair(b: np.ndarray, a: np.ndarray) -> np.ndarray:
    """Mask of the first entry of each (proposal, track) run in arrays sorted by (proposal, track)."""
    first = np.ones(len(b), bool)
    first[1:] = (b[1:] != b[:-1]) | (a[1:] != a[:-1])
    return first


def _no_collision(maps: SceneMaps, ego: _Ego, contacts: _Contacts, config: EPDMSConfig) -> np.ndarray:
    """NC: the first contact with each track decides (at fault: 0, or 0.5 for static objects; not at
    fault: the track is ignored from then on). Typing per spec §4 NC, with the first-seen speed."""
    nc = np.ones(ego.speed.shape[0])
    sel = contacts.k == contacts.offsets.index(0)
    bi, ai, ti = contacts.b[sel], contacts.a[sel], contacts.t[sel]
    if not len(bi):
        return nc
    first = _first_of_each_pair(bi, ai)  # contacts are ordered by step within a pair
    qb, qa, qt = bi[first], ai[first], ti[first]
    ego_stopped = ego.speed[qb, qt] <= config.stopped_speed
    behind = relative_angle(ego.rear[qb, qt], ego.heading[qb, qt], maps.centers[qa, qt]) > _BEHIND
    box = ego.corners[qb, qt]
    front = segment_intersects_box(box[:, 0], box[:, 3], maps.corners[qa, qt])
    lateral = ego.multiple_lanes[qb, qt] | ego.non_drivable[qb, qt]
    at_fault = ~ego_stopped & (maps.stopped[qa] | (~behind & (front | lateral)))
    np.minimum.at(nc, qb, np.where(at_fault, maps.at_fault_score[qa], 1.0))
    return nc


def _time_to_collision(maps: SceneMaps, ego: _Ego, contacts: _Contacts, config: EPDMSConfig) -> np.ndarray:
    """TTC: the ego box at step t translated (not rotated) by speed * {0, .3, .6, .9} s along its
    heading, against the objects at t + offset, t = 0..ttc_last_step. The first hit of each track in
    loop order (t, offset) decides: ahead, or (multiple lanes / non-drivable / rear axle in an
    intersection) and not behind -> TTC 0; otherwise the track is ignored for this proposal."""
    ttc = np.ones(ego.speed.shape[0])
    sel = (contacts.k < len(config.ttc_offsets)) & contacts.ttc_allowed[contacts.b, contacts.t]
    bi, ai, ti, k = contacts.b[sel], contacts.a[sel], contacts.t[sel], contacts.k[sel]
    if not len(bi):
        return ttc
    first = _first_of_each_pair(bi, ai)  # contacts are ordered by (step, offset) within a pair
    bi, ai, ti = bi[first], ai[first], ti[first]
    obs_t = ti + np.asarray(contacts.offsets)[k[first]]
    ang = relative_angle(ego.rear[bi, ti], ego.heading[bi, ti], maps.centers[ai, obs_t])
    risky = ego.multiple_lanes[bi, ti] | ego.non_drivable[bi, ti] | ego.rear_in_isec[bi, ti]
    fail = (ang < _AHEAD) | (risky & ~(ang > _BEHIND))
    ttc[np.unique(bi[fail])] = 0.0
    return ttc


_NEAR_MARGIN = 1e-7  # [m] distances this close to the threshold are left to shapely (>> rounding)
_NEAR_CELL = 2.0  # [m] grid cell of the centerline segment index


@dataclass(frozen=True)
class _SegmentGrid:
    """The centerline's segments bucketed in a uniform grid, for "within r of the centerline" tests.

    A segment is listed in every cell that meets its bounds grown by r + 2 margins, so every segment
    within r + margin of a point is listed in the point's cell, even when rounding puts a point lying
    on a cell edge in the neighbouring cell. ``segments`` holds the listed segment indices cell by cell
    (cell c: ``segments[first[c]:first[c] + count[c]]``); ``table`` (5, S) each segment's start,
    direction and 1 / squared length.
    """

    origin: np.ndarray
    shape: tuple[int, int]
    first: np.ndarray
    count: np.ndarray
    segments: np.ndarray
    table: np.ndarray

    @staticmethod
    def build(centerline: np.ndarray, radius: float) -> _SegmentGrid | None:
        """The grid, or None when it would need more than 4M cells (the caller then asks shapely)."""
        a, b = centerline[:-1], centerline[1:]
        grow = radius + 2 * _NEAR_MARGIN
        lo, hi = np.minimum(a, b) - grow, np.maximum(a, b) + grow
        origin = lo.min(0) - _NEAR_CELL
        i0 = np.floor((lo - origin) / _NEAR_CELL).astype(np.int64)
        i1 = np.floor((hi - origin) / _NEAR_CELL).astype(np.int64)
        shape = (int(i1[:, 0].max()) + 2, int(i1[:, 1].max()) + 2)
        if shape[0] * shape[1] > 4_000_000:
            return None
        nx, ny = i1[:, 0] - i0[:, 0] + 1, i1[:, 1] - i0[:, 1] + 1
        n_cells = nx * ny
        seg = np.repeat(np.arange(len(a)), n_cells)
        local = np.arange(n_cells.sum()) - np.repeat(np.cumsum(n_cells) - n_cells, n_cells)
        cell = (i0[seg, 0] + local // ny[seg]) * shape[1] + i0[seg, 1] + local % ny[seg]
        order = np.argsort(cell, kind="stable")
        count = np.bincount(cell, minlength=shape[0] * shape[1])
        first = np.cumsum(count) - count
        e = b - a
        ee = (e * e).sum(1)
        inv_ee = np.where(ee > 0, 1.0 / np.where(ee > 0, ee, 1.0), 0.0)  # a zero-length segment is its start point
        return _SegmentGrid(origin, shape, first, count, seg[order], np.stack([a[:, 0], a[:, 1], e[:, 0], e[:, 1], inv_ee]))

    def squared_distance(self, xy: np.ndarray) -> np.ndarray:
        """(M,) squared distance of each point to its cell's segments (inf where the cell lists none)."""
        ij = np.floor((xy - self.origin) / _NEAR_CELL).astype(np.int64)
        inside = (ij[:, 0] >= 0) & (ij[:, 1] >= 0) & (ij[:, 0] < self.shape[0]) & (ij[:, 1] < self.shape[1])
        cell = np.where(inside, ij[:, 0] * self.shape[1] + ij[:, 1], 0)
        first, count = self.first[cell], np.where(inside, self.count[cell], 0)
        k = int(count.max()) if len(cell) else 0
        if k == 0:
            return np.full(len(xy), np.inf)
        idx = first[:, None] + np.arange(k)
        listed = np.arange(k) < count[:, None]
        seg = self.segments[np.minimum(idx, len(self.segments) - 1)]  # (M, K)
        ax, ay, ex, ey, inv_ee = np.take(self.table, seg, axis=1)
        dx, dy = xy[:, 0, None] - ax, xy[:, 1, None] - ay
        t = np.minimum(np.maximum((dx * ex + dy * ey) * inv_ee, 0.0), 1.0)  # closest point's parameter
        rx, ry = dx - t * ex, dy - t * ey
        return np.where(listed, rx * rx + ry * ry, np.inf).min(1)


def _near_centerline(maps: SceneMaps, xy: np.ndarray, radius: float) -> np.ndarray:
    """(M,) whether each point is within ``radius`` of the centerline (shapely ``dwithin`` semantics).

    Distances to the candidate segments of the point's grid cell are computed in numpy; a point whose
    distance is within 1e-7 m of the radius (rounding could decide it) is asked to shapely instead, so
    the answer is shapely's. Used for points and centerlines within 1e5 m of the origin; beyond, all
    points go to shapely."""
    key = ("segment_grid", radius)
    if key not in maps.derived:
        line = maps.centerline_coords
        usable = len(line) >= 2 and np.abs(line).max() < _FRAME_MAX_COORD
        maps.derived[key] = _SegmentGrid.build(line, radius) if usable else None
    grid = maps.derived[key]
    if grid is None or not len(xy) or np.abs(xy).max() >= _FRAME_MAX_COORD:
        unsure = np.arange(len(xy))
        near = np.zeros(len(xy), bool)
    else:
        d2 = grid.squared_distance(xy)
        near = d2 <= (radius - _NEAR_MARGIN) ** 2
        unsure = np.flatnonzero(~near & (d2 <= (radius + _NEAR_MARGIN) ** 2))
    if len(unsure):
        pts = shapely.points(xy[unsure])
        hits = maps.centerline_segments.query(pts, predicate="dwithin", distance=radius)[0]
        near[unsure[np.unique(hits)]] = True
    return near


def _lane_keeping(maps: SceneMaps, ego: _Ego, config: EPDMSConfig) -> np.ndarray:
    """LK: 0 once the centre is > 0.5 m from the centerline for 20 consecutive counted steps
    (intersection steps are skipped: they neither count nor reset the run)."""
    b, t_steps = ego.speed.shape
    near = _near_centerline(maps, ego.centers.reshape(-1, 2), config.lk_max_deviation).reshape(b, t_steps)
    counted = ~ego.center_in_isec
    off = counted & ~near
    reset = counted & near
    cum = np.cumsum(off, axis=1)
    last_reset = np.maximum.accumulate(np.where(reset, cum, 0), axis=1)
    return np.where((cum - last_reset).max(1) >= config.lk_steps, 0.0, 1.0)


@dataclass(frozen=True)
class _Polyline:
    """A centerline's segments for projections: starts (S, 2), directions (S, 2), 1 / squared lengths,
    lengths and the arc length at each segment start (summed in order, as GEOS does)."""

    start: np.ndarray
    direction: np.ndarray
    inv_length2: np.ndarray
    length: np.ndarray
    start_measure: np.ndarray

    @staticmethod
    def build(line: np.ndarray) -> _Polyline:
        e = line[1:] - line[:-1]
        ee = (e * e).sum(1)
        length = np.hypot(e[:, 0], e[:, 1])
        measure = np.concatenate([[0.0], np.cumsum(length)[:-1]])
        return _Polyline(line[:-1], e, np.where(ee > 0, 1.0 / np.where(ee > 0, ee, 1.0), 0.0), length, measure)

    def locate(self, xy: np.ndarray) -> np.ndarray:
        """(M,) arc length of the nearest point of the line (shapely ``line_locate_point``): the first
        segment of least distance, its start measure + clipped projection factor x its length."""
        dx = xy[:, 0, None] - self.start[:, 0]  # (M, S)
        dy = xy[:, 1, None] - self.start[:, 1]
        t = np.minimum(np.maximum((dx * self.direction[:, 0] + dy * self.direction[:, 1]) * self.inv_length2, 0.0), 1.0)
        rx, ry = dx - t * self.direction[:, 0], dy - t * self.direction[:, 1]
        j = np.argmin(rx * rx + ry * ry, axis=1)  # first minimum, as GEOS keeps the first strictly nearer segment
        rows = np.arange(len(xy))
        return self.start_measure[j] + t[rows, j] * self.length[j]


def _raw_progress(maps: SceneMaps, ego: _Ego) -> np.ndarray:
    """max(0, projection of the last centre - projection of the first) along the centerline [m].

    Projections in numpy (``_Polyline.locate``, the formula of GEOS's ``line_locate_point``; equal up to
    rounding, and EP is a continuous score) for centerlines within 1e5 m, else with shapely."""
    b = ego.centers.shape[0]
    xy = ego.centers[:, [0, -1]].reshape(-1, 2)
    line = maps.centerline_coords
    if len(line) >= 2 and max(np.abs(line).max(), np.abs(xy).max()) < _FRAME_MAX_COORD:
        if "polyline" not in maps.derived:
            maps.derived["polyline"] = _Polyline.build(line)
        proj = maps.derived["polyline"].locate(xy)
    else:
        proj = shapely.line_locate_point(maps.centerline, shapely.points(xy))
    proj = proj.reshape(b, 2)
    return np.maximum(0.0, proj[:, 1] - proj[:, 0])


def proposal_metrics(maps: SceneMaps, states: np.ndarray, config: EPDMSConfig = DEFAULT_CONFIG) -> ProposalMetrics:
    """NC, DAC, DDC, TLC, TTC, LK and raw progress of every proposal in ``states`` (B, 41, 11).

    Proposals never interact here, so any set of proposals (reference, human, a pool) can be stacked.
    """
    ego = _ego_areas(maps, states)
    contacts = _box_contacts(maps, ego, config)
    return ProposalMetrics(
        NC=_no_collision(maps, ego, contacts, config),
        DAC=(~ego.non_drivable.any(1)).astype(float),
        DDC=_driving_direction(ego, config),
        TLC=_traffic_lights(maps, ego),
        TTC=_time_to_collision(maps, ego, contacts, config),
        LK=_lane_keeping(maps, ego, config),
        progress=_raw_progress(maps, ego),
    )


# ----------------------------------------------------------------------------------------------------
# EP normalisation
# ----------------------------------------------------------------------------------------------------


def ego_progress(progress: np.ndarray, mask: np.ndarray, reference_masked: float | None,
                 config: EPDMSConfig = DEFAULT_CONFIG) -> np.ndarray:
    """EP of each candidate normalised against {reference, that candidate} only (spec §4 EP).

    progress, mask: (N,) raw progress and the candidate's masking product (v2: NC*DAC*DDC*TLC;
    v1: NC*DAC). reference_masked: the reference's masked progress (None: no reference, i.e. the
    candidate is scored alone, as NAVSIM scores the human). D_i = max(reference_masked, own masked).
    """
    own = progress * mask
    denom = own if reference_masked is None else np.maximum(own, reference_masked)
    numer = progress if config.ep_variant == "v2" else own
    with np.errstate(invalid="ignore", divide="ignore"):
        ep = np.clip(numer / denom, 0.0, 1.0)
    big = denom > config.progress_threshold
    fallback = np.ones_like(progress) if config.ep_variant == "v2" else np.where(mask == 0, 0.0, 1.0)
    return np.where(big, ep, fallback)


def batch_ego_progress(progress: np.ndarray, mask: np.ndarray, config: EPDMSConfig = DEFAULT_CONFIG) -> np.ndarray:
    """NAVSIM's batch-wide EP (every proposal normalised by the batch's best masked progress)."""
    own = progress * mask
    denom = own.max() if len(own) else 0.0
    numer = progress if config.ep_variant == "v2" else own
    if denom > config.progress_threshold:
        return np.clip(numer / denom, 0.0, 1.0)
    return np.ones_like(progress) if config.ep_variant == "v2" else np.where(mask == 0, 0.0, 1.0)


# ----------------------------------------------------------------------------------------------------
# Comfort (HC, v1 C, EC)
# ----------------------------------------------------------------------------------------------------

_COMFORT_BOUNDS = {  # (min, max), strict
    "lon_acc": (-4.05, 2.40), "lat_acc": (-4.89, 4.89), "jerk": (-8.37, 8.37),
    "lon_jerk": (-4.13, 4.13), "yaw_acc": (-1.93, 1.93), "yaw_rate": (-0.95, 0.95),
}
_EC_BOUNDS = {"acc": 0.7, "jerk": 0.5, "yaw_rate": 0.1, "yaw_acc": 0.1}


@lru_cache(maxsize=64)
def _savgol_operator(n: int, window: int, poly: int, deriv: int, dt: float) -> np.ndarray:
    """scipy ``savgol_filter`` (mode "interp") on length-n series is linear: y = M x. M (n, n) is that
    filter applied to the identity, built once per shape and reused as one matmul per batch."""
    m = savgol_filter(np.eye(n), min(window, n), poly, deriv=deriv, delta=dt, mode="interp", axis=0)
    m.setflags(write=False)
    return m


def _smooth(x: np.ndarray, window: int, poly: int, deriv: int = 0, dt: float = SIM_DT) -> np.ndarray:
    """Savitzky-Golay smoothing / derivative along the last axis, rounded to 8 decimals (NAVSIM)."""
    return np.round(x @ _savgol_operator(x.shape[-1], window, poly, deriv, dt).T, 8)


def _phase_unwrap(h: np.ndarray) -> np.ndarray:
    adj = np.zeros_like(h)
    adj[..., 1:] = np.cumsum(np.round(np.diff(h, axis=-1) / (2 * np.pi)), axis=-1)
    return h - 2 * np.pi * adj


def _yaw_series(states: np.ndarray, poly_acc: int) -> tuple[np.ndarray, np.ndarray]:
    yaw = _phase_unwrap(states[..., HEADING])
    return _smooth(yaw, 5, 2, 1), _smooth(yaw, 5, poly_acc, 2)


_COMFORT_LO = np.array([lo for lo, _ in _COMFORT_BOUNDS.values()])[:, None]  # (6, 1) in _COMFORT_BOUNDS order
_COMFORT_HI = np.array([hi for _, hi in _COMFORT_BOUNDS.values()])[:, None]


def comfortable(states: np.ndarray, center_shift: bool = True) -> np.ndarray:
    """NAVSIM's comfort test (B,) over a uniform 0.1 s series (B, T, 11) (spec §4 C / HC).

    center_shift: v2 shifts the longitudinal acceleration to the vehicle centre with nuPlan's formula
    a_x + d*w^2 + d*alpha (d = 1.461 m); v1 (C) uses the rear-axle value.
    Series that share a Savitzky-Golay operator are smoothed in one matmul, and "every sample strictly
    within (lo, hi)" is tested as min > lo and max < hi.
    """
    ax, ay = states[..., AX], states[..., AY]
    ax_c = ax + _REAR_AXLE_TO_CENTER * (states[..., YAW_RATE] ** 2 + states[..., YAW_ACC]) if center_shift else ax
    lon_acc, lat_acc, mag = _smooth(np.stack([ax_c, ay, np.hypot(ax, ay)]), 8, 2)
    jerk, lon_jerk = _smooth(np.stack([mag, lon_acc]), 15, 2, 1)
    yaw_rate, yaw_acc = _yaw_series(states, 3)
    series = {"lon_acc": lon_acc, "lat_acc": lat_acc, "jerk": jerk, "lon_jerk": lon_jerk,
              "yaw_acc": yaw_acc, "yaw_rate": yaw_rate}
    stacked = np.stack([series[name] for name in _COMFORT_BOUNDS])  # (6, B, T)
    return ((stacked.min(-1) > _COMFORT_LO) & (stacked.max(-1) < _COMFORT_HI)).all(0)


def history_comfort(maps: SceneMaps, states: np.ndarray) -> np.ndarray:
    """HC (B,): comfort over [history (14) || simulated (41)], treated as uniform 0.1 s; 1 without history."""
    if maps.history is None:
        return np.ones(states.shape[0])
    hist = np.broadcast_to(maps.history, (states.shape[0],) + maps.history.shape)
    return comfortable(np.concatenate([hist, states], axis=1)).astype(float)


def _ec_features(s: np.ndarray) -> np.ndarray:
    """EC's four series (4, B, T) of states (B, T, 11), in _EC_BOUNDS order."""
    acc = _smooth(np.hypot(s[..., AX], s[..., AY]), 8, 2)
    jerk = _smooth(acc, 15, 2, 1)
    yaw_rate, yaw_acc = _yaw_series(s, 2)
    return np.stack([acc, jerk, yaw_rate, yaw_acc])


def extended_comfort(states: np.ndarray, previous: np.ndarray, config: EPDMSConfig = DEFAULT_CONFIG) -> np.ndarray:
    """EC (N,): RMS differences of acceleration, jerk, yaw rate and yaw acceleration between this
    frame's states 0..35 and the previous frame's states 5..40 (same absolute times) within bounds.
    The features are computed on the 36-sample overlaps, as NAVSIM's scene aggregator does.
    previous: (N, 41, 11) paired by index, or (1, 41, 11) for every candidate (its features are then
    computed once)."""
    o = int(round(config.ec_frame_interval / SIM_DT))
    cur = _ec_features(states[:, : states.shape[1] - o])
    prev = _ec_features(previous[:, o:])
    rms = np.sqrt(np.mean((cur - prev) ** 2, axis=-1))  # (4, N)
    bounds = np.array(list(_EC_BOUNDS.values()))[:, None]
    return (rms <= bounds).all(0).astype(float)


# ----------------------------------------------------------------------------------------------------
# Aggregation
# ----------------------------------------------------------------------------------------------------


def epdms_score(cols: dict[str, np.ndarray]) -> np.ndarray:
    """NC*DAC*DDC*TLC*(5EP+5TTC+2LK+2HC+2EC)/16, or /14 where EC is NaN."""
    mult = cols["NC"] * cols["DAC"] * cols["DDC"] * cols["TLC"]
    base = 5 * cols["EP"] + 5 * cols["TTC"] + 2 * cols["LK"] + 2 * cols["HC"]
    ec = cols["EC"]
    with np.errstate(invalid="ignore"):  # the /16 branch is NaN where EC is NaN, and not selected there
        return mult * np.where(np.isnan(ec), base / 14.0, (base + 2 * ec) / 16.0)


def pdm_score(cols: dict[str, np.ndarray]) -> np.ndarray:
    """The scorer's internal column NC*DAC*DDC*TLC*(5EP+5TTC+2LK+2HC)/14 (EC excluded)."""
    mult = cols["NC"] * cols["DAC"] * cols["DDC"] * cols["TLC"]
    return mult * (5 * cols["EP"] + 5 * cols["TTC"] + 2 * cols["LK"] + 2 * cols["HC"]) / 14.0


def pdm_closed_scores(scene: Scene, states: np.ndarray, config: EPDMSConfig = DEFAULT_CONFIG) -> np.ndarray:
    """NAVSIM's internal ``pdm_score`` of a batch (B, 41, 11) scored *together*: batch-wide EP, no
    history (HC = 1), no human filter. This is what PDM-Closed maximises to pick its proposal."""
    states = _check_states(scene.token, states, "states")
    m = proposal_metrics(scene_maps(scene), states, config)
    cols = {"NC": m.NC, "DAC": m.DAC, "DDC": m.DDC, "TLC": m.TLC, "TTC": m.TTC, "LK": m.LK,
            "HC": np.ones(len(states)), "EP": batch_ego_progress(m.progress, m.multiplier, config)}
    return pdm_score(cols)


_SCENE_CONSTANT_ENTRIES = 8  # reference / human states remembered per scene


def scene_constant_metrics(maps: SceneMaps, states: np.ndarray, config: EPDMSConfig = DEFAULT_CONFIG) -> ProposalMetrics:
    """:func:`proposal_metrics` of one proposal that is the same for every pool of a scene (the
    simulated reference or human), remembered in ``maps.derived`` keyed on the exact bytes of its
    states and the config. Proposals never interact, so scoring it alone gives what scoring it
    stacked with a pool gives; labeling many pools of one scene scores it once."""
    states = np.ascontiguousarray(states, dtype=np.float64)
    key = ("constant", states.tobytes(), config)
    memo = maps.derived.setdefault("constant_metrics", OrderedDict())
    hit = memo.get(key)
    if hit is None:
        hit = memo[key] = proposal_metrics(maps, states, config)
        while len(memo) > _SCENE_CONSTANT_ENTRIES:
            memo.popitem(last=False)
    return hit


@dataclass(frozen=True)
class Labels:
    """EPDMS labels of a candidate pool (arrays (N,); NaN where undefined).

    NC..EC: the nine sub-scores after the human filter (EC is never filtered; NaN without a previous
    frame). epdms: NAVSIM v2.2's final score (post- or pre-#151 per the config). pdms: v1 PDMS
    NC*DAC*(5TTC+5EP_v1+2C)/12 from the unfiltered NC, DAC, TTC, v1 EP and v1 comfort C on the 41
    states. pdm_score: the scorer's internal column (unfiltered, EC excluded). unfiltered: the nine
    sub-scores and "EPDMS" with the human filter off. filtered_by_human: (N, 8) which of
    HUMAN_FILTERED the filter changed. human: the human trajectory's own scores (or None).
    states: (N, 41, 11) the simulated states that were scored. metric_version: see EPDMSConfig.
    """

    NC: np.ndarray
    DAC: np.ndarray
    DDC: np.ndarray
    TLC: np.ndarray
    EP: np.ndarray
    TTC: np.ndarray
    LK: np.ndarray
    HC: np.ndarray
    EC: np.ndarray
    epdms: np.ndarray
    pdms: np.ndarray
    pdm_score: np.ndarray
    states: np.ndarray
    unfiltered: dict[str, np.ndarray]
    filtered_by_human: np.ndarray
    human: dict[str, float] | None
    metric_version: str

    def __len__(self) -> int:
        return len(self.epdms)

    def subscores(self) -> np.ndarray:
        """(N, 9) sub-scores in SUBSCORES order."""
        return np.stack([getattr(self, k) for k in SUBSCORES], axis=1)


def _check_states(token: str, states, name: str, n: int | None = None) -> np.ndarray:
    arr = np.asarray(states, dtype=np.float64)
    if arr.ndim == 2:
        arr = arr[None]
    if arr.ndim != 3 or arr.shape[1:] != (SIM_STEPS, N_STATE) or (n is not None and len(arr) not in (1, n)):
        want = f"({n if n is not None else 'N'}, {SIM_STEPS}, {N_STATE})"
        raise SceneValidationError(token, name, f"shape {arr.shape}, expected {want}")
    finite = np.all(np.isfinite(arr), axis=(1, 2))
    if not finite.all():
        raise SceneValidationError(token, f"{name}[{int(np.argmin(finite))}]", "non-finite simulated state")
    return arr


def score_states(scene: Scene, states: np.ndarray, *, reference_states: np.ndarray | None,
                 human_states: np.ndarray | None = None, previous_states: np.ndarray | None = None,
                 config: EPDMSConfig = DEFAULT_CONFIG) -> Labels:
    """Score candidates' simulated states (N, 41, 11) with NAVSIM v2.2 semantics.

    reference_states: (41, 11) the simulated PDM-Closed reference (EP normaliser), or None to
        normalise each candidate against itself alone.
    human_states: (41, 11) the simulated human trajectory for the human filter (None: no filter).
    previous_states: the previous frame's simulated states, (N, 41, 11) paired by index or (41, 11)
        for all; None -> EC NaN and the /14 form.
    """
    token = scene.token
    states = _check_states(token, states, "states")
    n = len(states)
    if n == 0:
        raise SceneValidationError(token, "states", "empty pool")
    maps = scene_maps(scene)
    m = proposal_metrics(maps, states, config)
    r = h = None
    if reference_states is not None:
        r = scene_constant_metrics(maps, _check_states(token, reference_states, "reference_states", 1), config)
    if human_states is not None and config.human_filter:
        h = scene_constant_metrics(maps, _check_states(token, human_states, "human_states", 1), config)

    ref_masked_v2 = ref_masked_v1 = None
    if r is not None:
        ref_masked_v2 = float((r.progress * r.multiplier)[0])
        ref_masked_v1 = float((r.progress * r.NC * r.DAC)[0])
    mask = m.multiplier if config.ep_variant == "v2" else m.NC * m.DAC
    ref_masked = ref_masked_v2 if config.ep_variant == "v2" else ref_masked_v1
    ep = ego_progress(m.progress, mask, ref_masked, config)

    if previous_states is not None:
        prev = _check_states(token, previous_states, "previous", n)
        ec = extended_comfort(states, prev, config)
    else:
        ec = np.full(n, np.nan)
    raw = {"NC": m.NC, "DAC": m.DAC, "DDC": m.DDC, "TLC": m.TLC, "EP": ep, "TTC": m.TTC, "LK": m.LK,
           "HC": history_comfort(maps, states), "EC": ec}

    human = None
    filtered = {k: v.copy() for k, v in raw.items()}
    changed = np.zeros((n, len(HUMAN_FILTERED)), bool)
    if h is not None:
        human = {"NC": h.NC[0], "DAC": h.DAC[0], "DDC": h.DDC[0], "TLC": h.TLC[0],
                 "EP": float(ego_progress(h.progress, h.multiplier if config.ep_variant == "v2" else h.NC * h.DAC,
                                          None, config)[0]),
                 "TTC": h.TTC[0], "LK": h.LK[0], "HC": 1.0}
        human = {k: float(v) for k, v in human.items()}
        human["pdm_score"] = float(pdm_score({k: np.array([v]) for k, v in human.items()})[0])
        for j, k in enumerate(HUMAN_FILTERED):
            if human[k] == 0.0:
                changed[:, j] = filtered[k] != 1.0
                filtered[k] = np.ones(n)

    unfiltered_epdms = epdms_score(raw)
    final = epdms_score(filtered) if config.filter_recomputes_score else unfiltered_epdms

    # v1 PDMS on the same simulation: NC*DAC*(5TTC + 5EP_v1 + 2C)/12 (no human filter in v1)
    v1 = EPDMSConfig(ep_variant="v1", progress_threshold=config.progress_threshold)
    ep_v1 = ego_progress(m.progress, m.NC * m.DAC, ref_masked_v1, v1)
    c_v1 = comfortable(states, center_shift=False).astype(float)
    pdms = m.NC * m.DAC * (5 * m.TTC + 5 * ep_v1 + 2 * c_v1) / 12.0

    unfiltered = dict(raw)
    unfiltered["EPDMS"] = unfiltered_epdms
    return Labels(**filtered, epdms=final, pdms=pdms, pdm_score=pdm_score(raw), states=states,
                  unfiltered=unfiltered, filtered_by_human=changed, human=human,
                  metric_version=config.metric_version)
