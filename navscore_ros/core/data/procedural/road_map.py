"""Map building: roads, junctions, side streets and car parks laid out along a :class:`Corridor`.

Layout along the corridor (the ego's route): road 0, junction 0, road 1, junction 1, ..., road R-1.

- A **road** has a constant lane layout: on each side of the center divider a list of driving-lane
  widths (innermost first) and an optional curb parking lane (outermost). The forward side (``l < 0``)
  is the ego's direction and is on the route; the oncoming side (``l > 0``) is not. Roads are cut into
  ROADBLOCKs (one per side, ~70 m) whose LANE polygons tile them exactly; the roadblock's outer edge is
  the curb (the drivable boundary).
- A **junction** is a square INTERSECTION polygon. The corridor crosses it straight or turns by 90
  degrees (an arc of radius h centered on a square corner, so every lane stays inside the square).
  LANE_CONNECTOR polygons inside it link in-lane k to out-lane min(k, n_out - 1), on both sides; the
  forward ones are on the route and carry the traffic light. Unused arms get short two-way side streets.
- A **car park** is a CARPARK_AREA beside the right curb of a road.

Every polygon is built in the map frame; :mod:`.cutting` selects and transforms them per scene.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np
import shapely

from navscore_ros.core.scene import MapType

from .config import MapConfig
from .corridor import Corridor

FORWARD, ONCOMING = 0, 1  # sides of the divider: index into per-side tables
EGO_HALF_WIDTH = 1.1485  # Pacifica width / 2: used for nudge clearances


def smootherstep(u: np.ndarray) -> np.ndarray:
    """C2 ramp 0 -> 1 on u in [0, 1] (6u^5 - 15u^4 + 10u^3), clipped outside."""
    u = np.clip(u, 0.0, 1.0)
    return u * u * u * (u * (6.0 * u - 15.0) + 10.0)


@dataclass(frozen=True)
class Side:
    """The lanes on one side of the divider: driving-lane widths (innermost first) + curb parking lane."""

    widths: tuple[float, ...]
    parking_width: float = 0.0

    @property
    def n_driving(self) -> int:
        return len(self.widths)

    @property
    def all_widths(self) -> tuple[float, ...]:
        return self.widths + ((self.parking_width,) if self.parking_width > 0 else ())

    @property
    def edges(self) -> np.ndarray:
        """Unsigned distances of the lane boundaries from the divider: (n_lanes + 1,)."""
        return np.concatenate([[0.0], np.cumsum(self.all_widths)])

    @property
    def total_width(self) -> float:
        return float(self.edges[-1])


@dataclass(frozen=True)
class Road:
    index: int
    s0: float
    s1: float
    sides: tuple[Side, Side]  # (forward, oncoming)
    speed_limit: float

    def center(self, side: int, k: int) -> float:
        """Signed lateral offset of lane k's center on ``side``."""
        e = self.sides[side].edges
        c = 0.5 * (e[k] + e[k + 1])
        return -c if side == FORWARD else c


@dataclass(frozen=True)
class Junction:
    """A square junction between road ``index`` and road ``index + 1``; ``turn``: +1 left, -1 right, 0 straight."""

    index: int
    s0: float
    s1: float
    turn: int
    center: tuple[float, float]
    half_size: float
    heading_in: float
    cycle_s: float
    green_s: float
    yellow_s: float
    offset_s: float
    stub_arms: tuple[float, ...] = ()  # headings (map frame) of side streets leaving the square


@dataclass(frozen=True)
class PolygonSpec:
    """A map-frame polygon before it is cut into a scene."""

    id: str
    type: MapType
    ring: np.ndarray  # (N, 2) map frame
    speed_limit: float = float("nan")
    on_route: bool = False
    bbox: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)


@dataclass
class RoadMap:
    """The whole map of one log, plus the lane tables the traffic simulation reads."""

    corridor: Corridor
    roads: list[Road]
    junctions: list[Junction]
    polygons: list[PolygonSpec] = field(default_factory=list)
    carparks: list[tuple[int, float, float, float]] = field(default_factory=list)  # (road, s0, s1, depth)
    stubs: list[dict] = field(default_factory=list)  # side streets: origin, heading, length, lane width
    route_connector_ids: dict[int, list[str]] = field(default_factory=dict)  # junction -> forward connector ids
    oncoming_connector_ids: dict[int, list[str]] = field(default_factory=dict)

    def __post_init__(self):
        bounds = []
        for r in self.roads:
            bounds += [r.s0, r.s1]
        self.bounds = np.asarray(bounds)
        kmax = max(len(r.sides[side].all_widths) for r in self.roads for side in (0, 1)) or 1
        self.centers = np.full((2, len(self.roads), kmax), np.nan)
        self.n_driving = np.zeros((2, len(self.roads)), np.int64)
        self.side_width = np.zeros((2, len(self.roads)))
        for r in self.roads:
            for side in (FORWARD, ONCOMING):
                sd = r.sides[side]
                self.n_driving[side, r.index] = sd.n_driving
                self.side_width[side, r.index] = sd.total_width
                for k in range(len(sd.all_widths)):
                    self.centers[side, r.index, k] = r.center(side, k)
        self.speed_limits = np.array([r.speed_limit for r in self.roads])
        self.junction_s = np.array([[j.s0, j.s1] for j in self.junctions]).reshape(-1, 2)
        self.light_table = np.array([[j.cycle_s, j.green_s, j.yellow_s, j.offset_s] for j in self.junctions]).reshape(-1, 4)

    # ----------------------------------------------------------------------------------------- queries
    def phases(self, junction: np.ndarray, t: float) -> np.ndarray:
        """Light phase (0 green, 1 yellow, 2 red) of each junction index at log time t (-1 -> green)."""
        junction = np.asarray(junction)
        if not self.junctions:
            return np.zeros(junction.shape, np.int64)
        j = np.clip(junction, 0, len(self.junctions) - 1)
        p = (t + self.light_table[j, 3]) % self.light_table[j, 0]
        g, y = self.light_table[j, 1], self.light_table[j, 2]
        out = np.where(p < g, 0, np.where(p < g + y, 1, 2))
        return np.where(junction >= 0, out, 0)

    def red_duration(self, junction: int) -> float:
        """Length of the red phase of junction ``junction``'s cycle [s]."""
        cycle, green, yellow, _ = self.light_table[junction]
        return float(cycle - green - yellow)

    def turn_green_at(self, junction: int, t: float) -> None:
        """Shift junction ``junction``'s light cycle so that it turns green at log time ``t`` (red just
        before, for :meth:`red_duration` seconds). Everything reads the phase through :meth:`phases`, so the
        simulated drivers and the scenes' traffic-light masks agree."""
        jn = self.junctions[junction]
        offset = float((-t) % jn.cycle_s)
        self.junctions[junction] = dataclasses.replace(jn, offset_s=offset)
        self.light_table[junction, 3] = offset

    def region(self, s: np.ndarray) -> np.ndarray:
        """Region index along the corridor: 2r = road r, 2j + 1 = junction j (clipped to the ends)."""
        return np.clip(np.searchsorted(self.bounds, s, side="right") - 1, 0, len(self.bounds) - 2)

    def road_at(self, s: np.ndarray) -> np.ndarray:
        """The road at s, or in a junction the road before it (in corridor order)."""
        return self.region(s) // 2

    def in_junction(self, s: np.ndarray) -> np.ndarray:
        return self.region(s) % 2 == 1

    def lane_offsets(self, s: np.ndarray, side: np.ndarray, road: np.ndarray, k: np.ndarray) -> np.ndarray:
        """Target lateral offset of lane ``k`` of ``road`` on ``side``, followed along the corridor to s.

        In a junction the offset blends (smootherstep) from the in-lane to the connected out-lane
        min(k, n - 1) of the next road, which is what the lane connector polygons trace.
        """
        s = np.asarray(s, dtype=np.float64)
        region = self.region(s)
        road_here = region // 2
        junction = region % 2 == 1
        base = self.centers[side, road, k]
        out = base.copy()
        if np.any(junction):
            j = road_here[junction]
            js0, js1 = self.junction_s[j, 0], self.junction_s[j, 1]
            q = smootherstep((s[junction] - js0) / (js1 - js0))
            sd = side[junction]
            k_j = k[junction]
            k_before = np.minimum(k_j, np.maximum(self.n_driving[sd, j] - 1, 0))
            k_after = np.minimum(k_j, np.maximum(self.n_driving[sd, j + 1] - 1, 0))
            before = self.centers[sd, j, k_before]
            after = self.centers[sd, j + 1, k_after]
            out[junction] = np.where(np.isfinite(before), before, after) * (1 - q) + np.where(
                np.isfinite(after), after, before) * q
        return out

    def lane_index_at(self, side: int, road: int, lat: float) -> int:
        """Driving lane of ``road`` on ``side`` whose band holds offset ``lat`` (nearest when outside)."""
        sd = self.roads[road].sides[side]
        if sd.n_driving == 0:
            return -1
        d = -lat if side == FORWARD else lat
        e = sd.edges[: sd.n_driving + 1]
        return int(np.clip(np.searchsorted(e, d) - 1, 0, sd.n_driving - 1))

    def track_offsets(self, s: np.ndarray, road0: int, k0: int, side: int = FORWARD) -> np.ndarray:
        """Lateral offsets of the lane sequence that passes through lane k0 of road0 (lanes keep their
        index across junctions, clamped to the lanes that exist): the route centerline of a scene."""
        n = len(self.roads)
        k_by_road = np.zeros(n, np.int64)
        k_by_road[road0] = k0
        for r in range(road0 + 1, n):
            k_by_road[r] = min(k_by_road[r - 1], max(self.n_driving[side, r] - 1, 0))
        for r in range(road0 - 1, -1, -1):
            k_by_road[r] = min(k_by_road[r + 1], max(self.n_driving[side, r] - 1, 0))
        region = self.region(s)
        road = region // 2
        side_arr = np.full(len(s), side)
        return self.lane_offsets(s, side_arr, road, k_by_road[road])

    def next_stop_line(self, s: np.ndarray, direction: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(s of the next junction entry in the driving direction, junction index) or (nan, -1)."""
        if not len(self.junctions):
            return np.full(len(s), np.nan), np.full(len(s), -1)
        entry_fwd = self.junction_s[:, 0]
        entry_bwd = self.junction_s[:, 1]
        idx_f = np.searchsorted(entry_fwd, s, side="right")  # first junction with s0 > s
        idx_b = np.searchsorted(entry_bwd, s, side="left") - 1  # last junction with s1 < s
        nj = len(self.junctions)
        fwd = direction > 0
        j = np.where(fwd, idx_f, idx_b)
        valid = (j >= 0) & (j < nj)
        jc = np.clip(j, 0, nj - 1)
        line = np.where(fwd, entry_fwd[jc], entry_bwd[jc])
        return np.where(valid, line, np.nan), np.where(valid, j, -1)


# ------------------------------------------------------------------------------------------ building
def _side(rng: np.random.Generator, cfg: MapConfig, weights, narrow: bool, first: int) -> Side:
    """Draw one side's lanes: weights[i] is P(first + i driving lanes)."""
    w = np.asarray(weights, dtype=np.float64)
    n = int(rng.choice(len(w), p=w / w.sum())) + first
    lo, hi = cfg.lane_width_m
    if narrow:
        hi = min(hi, lo + 0.3)
    widths = tuple(float(v) for v in np.round(rng.uniform(lo, hi, n), 2))
    parking = cfg.parking_lane_width_m if (n and rng.random() < cfg.parking_lane_prob) else 0.0
    return Side(widths, parking)


def _road_pieces(rng: np.random.Generator, cfg: MapConfig, length: float, heading: float) -> list[tuple[float, float]]:
    """Straights and gentle arcs for one road; arcs bend back toward the corridor's start heading."""
    pieces, left = [], length
    while left > 1e-6:
        piece = min(left, float(rng.uniform(30.0, 90.0)))
        if left - piece < 20.0:
            piece = left
        kappa = 0.0
        if cfg.curvature > 0 and rng.random() < 0.55:
            radius = cfg.min_radius_m / cfg.curvature * float(rng.uniform(1.0, 5.0))
            sign = -np.sign(heading) if abs(heading) > 0.5 else (1.0 if rng.random() < 0.5 else -1.0)
            kappa = sign / radius
            if abs(heading + kappa * piece) > 1.2:  # keep the corridor from folding back on itself
                kappa = 0.0
        pieces.append((piece, kappa))
        heading += kappa * piece
        left -= piece
    return pieces


def build_map(rng: np.random.Generator, cfg: MapConfig, length: float, light_cfg, origin_heading: float) -> RoadMap:
    """Lay out roads and junctions along a fresh corridor of at least ``length`` metres."""
    rate = cfg.junction_rate_per_km / 1000.0
    drawn = []  # (road length, (forward, oncoming) sides, speed limit)
    total = 0.0
    while total < length:
        road_len = float(rng.exponential(1.0 / rate)) if rate > 0 else length + 50.0
        road_len = max(road_len, 70.0)
        if total + road_len > length:
            road_len = max(length - total, 70.0) + 30.0
        narrow = rng.random() < cfg.narrow_lane_prob
        sides = (_side(rng, cfg, cfg.forward_lanes_weights, narrow, 1),
                 _side(rng, cfg, cfg.oncoming_lanes_weights, narrow, 0))
        drawn.append((road_len, sides, float(np.round(rng.uniform(*cfg.speed_limit_mps), 1))))
        total += road_len + 25.0
    pieces: list[tuple[float, float]] = []
    roads, spans = [], []
    s, heading = 0.0, 0.0
    for i, (road_len, sides, speed) in enumerate(drawn):
        road_pieces = _road_pieces(rng, cfg, road_len, heading)
        pieces += road_pieces
        heading += sum(L * k for L, k in road_pieces)
        roads.append(Road(i, s, s + road_len, sides, speed))
        s += road_len
        if i == len(drawn) - 1:
            break
        turn = 0
        if rng.random() < cfg.turn_prob:
            options = [t for t in (1, -1) if abs(heading + t * np.pi / 2) <= np.pi / 2 + 0.35]
            turn = int(rng.choice(options)) if options else 0
        widths = [sd.total_width for sd in sides + drawn[i + 1][1]]
        h = max(max(widths), 6.5) + float(rng.uniform(1.5, 4.0))  # every arm fits the square
        jlen = 2 * h if turn == 0 else np.pi / 2 * h
        pieces.append((jlen, turn / h if turn else 0.0))
        heading += turn * np.pi / 2
        spans.append((s, s + jlen, turn, h))
        s += jlen
    corridor = Corridor.from_pieces((0.0, 0.0, origin_heading), pieces)
    junctions = [_junction(rng, j, s0, s1, turn, h, corridor, light_cfg, cfg)
                 for j, (s0, s1, turn, h) in enumerate(spans)]
    road_map = RoadMap(corridor, roads, junctions)
    _add_polygons(rng, road_map, cfg)
    return road_map


def _junction(rng, j, s0, s1, turn, h, corridor: Corridor, light_cfg, cfg: MapConfig) -> Junction:
    hin = float(corridor.heading_at(s0))
    x0, y0 = corridor.to_global(np.array([s0]), np.array([0.0]))
    d_in = np.array([np.cos(hin), np.sin(hin)])
    center = (float(x0[0] + h * d_in[0]), float(y0[0] + h * d_in[1]))
    cycle = float(rng.uniform(*light_cfg.cycle_s))
    green = max(light_cfg.green_fraction * cycle - light_cfg.yellow_s / 2, 1.0)
    arms = []
    for rel in (0.0, np.pi / 2, -np.pi / 2):  # straight, left, right arms (relative to the in heading)
        used = (turn == 0 and rel == 0.0) or (turn == 1 and rel > 0) or (turn == -1 and rel < 0)
        if not used and rng.random() < cfg.stub_prob:
            arms.append(hin + rel)
    return Junction(j, s0, s1, turn, center, h, hin, cycle, green, light_cfg.yellow_s,
                    float(rng.uniform(0, cycle)), tuple(arms))


JUNCTION_FLARE_M = 5.0


def _junction_ring(jn: Junction, before: Road, after: Road) -> np.ndarray:
    """The junction square plus a flare on every arm: from the full square width at its edge down to
    the arm's road width (+0.5 m) ``JUNCTION_FLARE_M`` out, like the rounded curbs of a real junction,
    so vehicles that leave a turn still slightly angled stay on drivable area."""
    h = jn.half_size
    cx, cy = jn.center
    # arms as (heading, width right of the arm's outward axis, width left of it)
    out_heading = jn.heading_in + jn.turn * np.pi / 2
    arms = [(jn.heading_in + np.pi, before.sides[1].total_width, before.sides[0].total_width),
            (out_heading, after.sides[0].total_width, after.sides[1].total_width)]
    arms += [(a, 3.6, 3.6) for a in jn.stub_arms]
    shapes = []
    ca, sa = np.cos(jn.heading_in), np.sin(jn.heading_in)
    sq = np.array([[-h, -h], [h, -h], [h, h], [-h, h]])
    shapes.append(shapely.Polygon(np.stack([cx + ca * sq[:, 0] - sa * sq[:, 1], cy + sa * sq[:, 0] + ca * sq[:, 1]], 1)))
    for heading, right, left in arms:
        e = np.array([np.cos(heading), np.sin(heading)])
        lv = np.array([-e[1], e[0]])
        c = np.array([cx, cy])
        f = JUNCTION_FLARE_M
        pts = [c + (h - 0.01) * e - h * lv, c + (h + f) * e - (right + 0.5) * lv,
               c + (h + f) * e + (left + 0.5) * lv, c + (h - 0.01) * e + h * lv]
        shapes.append(shapely.Polygon(pts))
    union = shapely.union_all(shapes)
    if union.geom_type != "Polygon":  # shapely may wrap a single part in a MultiPolygon
        union = max(union.geoms, key=lambda g: g.area)
    ring = np.asarray(union.exterior.coords)[:-1]
    return ring


def _spec(pid: str, kind: MapType, ring: np.ndarray, speed=float("nan"), on_route=False) -> PolygonSpec:
    bbox = (float(ring[:, 0].min()), float(ring[:, 1].min()), float(ring[:, 0].max()), float(ring[:, 1].max()))
    return PolygonSpec(pid, kind, ring, float(speed), on_route, bbox)


def _add_polygons(rng: np.random.Generator, m: RoadMap, cfg: MapConfig) -> None:
    c = m.corridor
    polys: list[PolygonSpec] = []
    for r in m.roads:
        n_blocks = max(1, int(round((r.s1 - r.s0) / cfg.roadblock_length_m)))
        cuts = np.linspace(r.s0, r.s1, n_blocks + 1)
        for b in range(n_blocks):
            a, e = float(cuts[b]), float(cuts[b + 1])
            s_lane = c.sample_s(a, e, 5.0)  # lanes and their roadblock share samples, so lanes tile it exactly
            s_block = np.concatenate([[max(a - 0.1, 0.0)], s_lane, [min(e + 0.1, c.length)]])
            for side, tag in ((FORWARD, "f"), (ONCOMING, "o")):
                sd = r.sides[side]
                if not sd.all_widths:
                    continue
                sign = -1.0 if side == FORWARD else 1.0
                edges = sign * sd.edges
                lo, hi = min(edges[0], edges[-1]), max(edges[0], edges[-1])
                # roadblocks overlap their neighbours by 0.1 m so no corner falls on a seam
                polys.append(_spec(f"rb{r.index}_{b}{tag}", MapType.ROADBLOCK,
                                   c.band_ring_at(s_block, lo, hi)))
                for k in range(len(sd.all_widths)):
                    l0, l1 = sorted((edges[k], edges[k + 1]))
                    polys.append(_spec(f"ln{r.index}_{b}{tag}{k}", MapType.LANE, c.band_ring_at(s_lane, l0, l1),
                                       r.speed_limit, side == FORWARD))
        if rng.random() < cfg.carpark_prob and r.s1 - r.s0 > 100.0:
            s0 = float(rng.uniform(r.s0 + 30.0, r.s1 - 70.0))
            s1 = s0 + float(rng.uniform(25.0, 40.0))
            depth = float(rng.uniform(14.0, 22.0))
            w = r.sides[FORWARD].total_width
            polys.append(_spec(f"cp{r.index}", MapType.CARPARK_AREA, c.band_ring(s0, s1, -w - depth, -w + 0.1)))
            m.carparks.append((r.index, s0, s1, depth))
    for jn in m.junctions:
        cx, cy, h = jn.center[0], jn.center[1], jn.half_size
        before, after = m.roads[jn.index], m.roads[jn.index + 1]
        polys.append(_spec(f"int{jn.index}", MapType.INTERSECTION, _junction_ring(jn, before, after)))
        speed = min(before.speed_limit, after.speed_limit)
        m.route_connector_ids[jn.index] = []
        m.oncoming_connector_ids[jn.index] = []
        for side, tag, src, dst in ((FORWARD, "f", before, after), (ONCOMING, "o", after, before)):
            n_src, n_dst = src.sides[side].n_driving, dst.sides[side].n_driving
            if not n_src or not n_dst:
                continue
            for k in range(n_src):
                k_out = min(k, n_dst - 1)
                w_in, w_out = src.sides[side].widths[k], dst.sides[side].widths[k_out]
                c_in, c_out = src.center(side, k), dst.center(side, k_out)
                if side == ONCOMING:  # corridor order runs from dst (before) to src (after)
                    c_in, c_out, w_in, w_out = c_out, c_in, w_out, w_in

                def centre(s, c_in=c_in, c_out=c_out, a=jn.s0, b=jn.s1):
                    return c_in + (c_out - c_in) * smootherstep((s - a) / (b - a))

                def half(s, w_in=w_in, w_out=w_out, a=jn.s0, b=jn.s1):
                    return 0.5 * (w_in + (w_out - w_in) * smootherstep((s - a) / (b - a)))

                ring = c.band_ring(jn.s0, jn.s1, lambda s, f=centre, g=half: f(s) - g(s),
                                   lambda s, f=centre, g=half: f(s) + g(s), step_m=2.0)
                pid = f"lc{jn.index}{tag}{k}_{k_out}"
                polys.append(_spec(pid, MapType.LANE_CONNECTOR, ring, speed, side == FORWARD))
                (m.route_connector_ids if side == FORWARD else m.oncoming_connector_ids)[jn.index].append(pid)
        for a, arm in enumerate(jn.stub_arms):
            e = np.array([np.cos(arm), np.sin(arm)])
            left = np.array([-e[1], e[0]])
            mouth = np.array([cx, cy]) + h * e
            w = float(rng.uniform(3.0, min(3.6, h - 0.5)))
            length = float(rng.uniform(30.0, 50.0))
            m.stubs.append({"junction": jn.index, "mouth": mouth, "dir": e, "left": left, "width": w, "length": length})
            for tag, lo, hi in (("out", -w, 0.0), ("in", 0.0, w)):
                pts = np.array([mouth - 0.1 * e + lo * left, mouth + length * e + lo * left,
                                mouth + length * e + hi * left, mouth - 0.1 * e + hi * left])
                polys.append(_spec(f"rbs{jn.index}_{a}{tag}", MapType.ROADBLOCK, pts))
                polys.append(_spec(f"lns{jn.index}_{a}{tag}", MapType.LANE, pts.copy(), speed))
    m.polygons = polys
