"""Traffic population of one log: moving vehicles and cyclists (with the ego as mover 0), parked cars,
cones and barriers, pedestrians that cross, cars waiting on side streets, and the nudge profiles with
which drivers pass objects at the curb.

Everything on the corridor is placed in Frenet coordinates (s, lat) of :class:`~.corridor.Corridor`;
objects off the corridor (car parks, side streets) get map-frame poses directly.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from navscore_ros.core.scene import AgentType

from .config import DriverConfig, TrafficConfig
from .road_map import EGO_HALF_WIDTH, FORWARD, ONCOMING, RoadMap, smootherstep

# nuPlan's Chrysler Pacifica, rear-axle referenced (spec §2.3)
EGO_LENGTH, EGO_WIDTH, EGO_HEIGHT = 5.176, 2.297, 1.777
EGO_FRONT, EGO_REAR = 4.049, 1.127
NUDGE_GRID_M = 1.0
NUDGE_MAX_M = 2.0
NUDGE_CLEARANCE_M = 0.35


@dataclass
class Movers:
    """Lane-following movers along the corridor, batched; index 0 is the ego (tracked at its rear axle,
    the others at their box centre). ``side`` FORWARD drives +s, ONCOMING drives -s."""

    kind: np.ndarray  # (N,) AgentType
    side: np.ndarray  # (N,) 0 / 1
    s: np.ndarray
    road: np.ndarray
    lane: np.ndarray
    v: np.ndarray
    length: np.ndarray
    width: np.ndarray
    height: np.ndarray
    front: np.ndarray  # box front / rear distance from the tracked point along the motion [m]
    rear: np.ndarray
    speed_factor: np.ndarray  # desired speed / speed limit (cyclists: absolute speed in desired_abs)
    desired_abs: np.ndarray  # absolute desired speed [m/s] or nan
    headway: np.ndarray  # IDM T [s]
    a_max: np.ndarray
    b_comf: np.ndarray
    lat_bias: np.ndarray  # constant lateral offset from the lane centre (toward the curb for cyclists)
    spawn_t: np.ndarray  # log time at which the mover appears [s]
    brake_t: np.ndarray  # log time of a hard brake to standstill (nan = never)
    brake_decel: np.ndarray
    brake_hold: np.ndarray

    def __len__(self) -> int:
        return len(self.s)

    @property
    def direction(self) -> np.ndarray:
        return np.where(self.side == FORWARD, 1.0, -1.0)

    def subset(self, keep: np.ndarray) -> Movers:
        """The movers selected by a boolean mask or index array (order kept)."""
        return Movers(**{k: v[keep] for k, v in self.__dict__.items()})

    def appended(self, other: Movers) -> Movers:
        """These movers followed by ``other``'s."""
        return Movers(**{k: np.concatenate([v, getattr(other, k)]) for k, v in self.__dict__.items()})


@dataclass
class Statics:
    """Objects that never move: Frenet ones (on the corridor) have finite s, lat; others map-frame x, y."""

    kind: np.ndarray
    s: np.ndarray
    lat: np.ndarray
    heading_rel: np.ndarray  # heading relative to the corridor at s
    x: np.ndarray
    y: np.ndarray
    heading: np.ndarray  # map frame (used where s is nan)
    length: np.ndarray
    width: np.ndarray
    height: np.ndarray
    side: np.ndarray  # corridor side, -1 off the corridor


@dataclass
class Pedestrians:
    """Pedestrians crossing the corridor at s from sidewalk offset l0 to l1, no earlier than start_t."""

    s: np.ndarray
    l0: np.ndarray
    l1: np.ndarray
    speed: np.ndarray
    start_t: np.ndarray


def _vehicle_size(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    truck = rng.random(n) < 0.08
    length = np.where(truck, rng.uniform(7.0, 10.0, n), rng.uniform(4.2, 5.2, n))
    width = np.where(truck, rng.uniform(2.4, 2.6, n), rng.uniform(1.8, 2.0, n))
    height = np.where(truck, rng.uniform(2.8, 3.5, n), rng.uniform(1.45, 1.9, n))
    return length, width, height


def spawn_movers(rng: np.random.Generator, m: RoadMap, traffic: TrafficConfig, driver: DriverConfig,
                 ego_s: float, duration_s: float) -> Movers:
    """The ego plus vehicles and cyclists spread over the corridor's driving lanes (some enter later)."""
    rows: list[dict] = []
    aggr = float(np.clip(driver.aggressiveness, 0.0, 1.0))
    ego_road = int(m.road_at(np.array([ego_s]))[0])
    n_ego_lanes = int(m.n_driving[FORWARD, ego_road])
    rows.append(dict(kind=AgentType.VEHICLE, side=FORWARD, s=ego_s, road=ego_road, lane=int(rng.integers(n_ego_lanes)),
                     length=EGO_LENGTH, width=EGO_WIDTH, height=EGO_HEIGHT, front=EGO_FRONT, rear=EGO_REAR,
                     speed_factor=0.92 + 0.16 * aggr + rng.uniform(-0.04, 0.04), desired_abs=np.nan,
                     headway=1.9 - 0.8 * aggr, a_max=1.1 + 0.9 * aggr, b_comf=2.0 + 1.0 * aggr, lat_bias=0.0,
                     spawn_t=-np.inf, brake_t=np.nan, brake_decel=0.0, brake_hold=0.0))
    dens = traffic.density * traffic.vehicles_per_100m_lane / 100.0
    L = m.corridor.length
    for r in m.roads:
        for side in (FORWARD, ONCOMING):
            for k in range(r.sides[side].n_driving):
                n = rng.poisson(dens * (r.s1 - r.s0))
                for s in np.sort(rng.uniform(r.s0 + 3, r.s1 - 3, n)):
                    rows.append(_vehicle_row(rng, side, float(s), r.index, k, -np.inf, traffic, duration_s))
    # traffic entering over time: oncoming from the far end, same-direction from behind
    n_enter = rng.poisson(dens * 200.0 * duration_s / 30.0)
    for _ in range(n_enter):
        side = ONCOMING if rng.random() < 0.7 else FORWARD
        s = L - 2.0 if side == ONCOMING else 2.0
        road = int(m.road_at(np.array([s]))[0])
        n_lanes = int(m.n_driving[side, road])
        if n_lanes:
            rows.append(_vehicle_row(rng, side, s, road, int(rng.integers(n_lanes)), float(rng.uniform(0, duration_s)),
                                     traffic, duration_s))
    n_bikes = rng.poisson(traffic.density * traffic.bicycles_per_km * L / 1000.0)
    for s in rng.uniform(10.0, L - 10.0, n_bikes):
        road = int(m.road_at(np.array([s]))[0])
        if m.in_junction(np.array([s]))[0]:
            continue
        k = int(m.n_driving[FORWARD, road]) - 1
        w = m.roads[road].sides[FORWARD].widths[k]
        rows.append(dict(kind=AgentType.BICYCLE, side=FORWARD, s=float(s), road=road, lane=k, length=1.8, width=0.7,
                         height=1.7, front=0.9, rear=0.9, speed_factor=1.0, desired_abs=rng.uniform(3.5, 6.0),
                         headway=1.5, a_max=1.0, b_comf=2.0, lat_bias=-(w / 2 - 0.6), spawn_t=-np.inf,
                         brake_t=np.nan, brake_decel=0.0, brake_hold=0.0))
    movers = _to_movers(rows)
    return _thin_overlaps(movers, m)


def _vehicle_row(rng, side, s, road, k, spawn_t, traffic: TrafficConfig, duration_s) -> dict:
    length, width, height = (float(a[0]) for a in _vehicle_size(rng, 1))
    brake = side == FORWARD and rng.random() < traffic.lead_brake_prob
    return dict(kind=AgentType.VEHICLE, side=side, s=s, road=road, lane=k, length=length, width=width, height=height,
                front=length / 2, rear=length / 2, speed_factor=rng.uniform(0.8, 1.1), desired_abs=np.nan,
                headway=rng.uniform(1.0, 2.0), a_max=rng.uniform(1.0, 2.0), b_comf=rng.uniform(2.0, 3.0), lat_bias=0.0,
                spawn_t=spawn_t, brake_t=rng.uniform(0.0, duration_s) if brake else np.nan,
                brake_decel=rng.uniform(*traffic.brake_decel_mps2), brake_hold=rng.uniform(1.0, 6.0))


def movers_from_rows(rows: list[dict]) -> Movers:
    """Batch mover rows (dicts with every :class:`Movers` field but ``v``) into :class:`Movers`."""
    return _to_movers(rows)


def _to_movers(rows: list[dict]) -> Movers:
    cols = {key: np.array([r[key] for r in rows]) for key in rows[0]}
    for key in ("kind", "side", "road", "lane"):
        cols[key] = cols[key].astype(np.int64)
    for key in cols:
        if cols[key].dtype.kind != "i":
            cols[key] = cols[key].astype(np.float64)
    cols["v"] = np.zeros(len(rows))
    return Movers(**cols)


def _thin_overlaps(mv: Movers, m: RoadMap) -> Movers:
    """Drop initial movers that sit within 12 m of an earlier one in the same lane (the ego is kept)."""
    keep = np.ones(len(mv), bool)
    initial = ~np.isfinite(mv.spawn_t) | (mv.spawn_t < 0)
    order = np.argsort(mv.s, kind="stable")
    last: dict[tuple[int, int, int], float] = {}
    # the ego claims its lane first
    last[(FORWARD, int(mv.road[0]), int(mv.lane[0]))] = float(mv.s[0])
    for i in order:
        if i == 0 or not initial[i]:
            continue
        key = (int(mv.side[i]), int(mv.road[i]), int(mv.lane[i]))
        if key in last and abs(mv.s[i] - last[key]) < 14.0 or (key[:2] == (FORWARD, int(mv.road[0])) and
                                                                   key[2] == int(mv.lane[0]) and abs(mv.s[i] - mv.s[0]) < 25.0):
            keep[i] = False
            continue
        if m.in_junction(np.array([mv.s[i]]))[0]:
            keep[i] = False
            continue
        last[key] = float(mv.s[i])
    return mv.subset(keep)


def spawn_statics(rng: np.random.Generator, m: RoadMap, traffic: TrafficConfig) -> Statics:
    """Parked cars (parking lanes, curbs, car parks, side streets), cones and barriers."""
    rows: list[tuple] = []  # (kind, s, lat, heading_rel, x, y, heading, length, width, height, side)
    nan = np.nan
    d = traffic.density
    for r in m.roads:
        for side in (FORWARD, ONCOMING):
            sd = r.sides[side]
            if not sd.n_driving:
                continue
            sign = -1.0 if side == FORWARD else 1.0
            rel = 0.0 if side == FORWARD else np.pi
            total = sd.total_width
            if sd.parking_width > 0:
                n = rng.poisson(d * traffic.parked_per_100m * (r.s1 - r.s0) / 100.0)
                c = r.center(side, sd.n_driving)
                for s in _spaced(rng, r.s0 + 30, r.s1 - 22, n, 6.5):  # nudge ramps stay inside the road
                    ln, wd, ht = (float(a[0]) for a in _vehicle_size(rng, 1))
                    ln, wd = min(ln, 5.2), min(wd, 2.0)
                    rows.append((AgentType.VEHICLE, s, c + rng.uniform(-0.1, 0.1), rel, nan, nan, nan, ln, wd, ht, side))
            else:
                n = rng.poisson(d * traffic.curb_parked_per_km * (r.s1 - r.s0) / 1000.0)
                # a car parked at the curb of a road without parking lane: drivers pass it by nudging
                # toward the divider, so only where the nudge fits and there is road to nudge into
                room = sd.n_driving > 1  # (nudging into the oncoming lane could deadlock with its traffic)
                for s in _spaced(rng, r.s0 + 30, r.s1 - 22, n if room else 0, 8.0):
                    ln, wd, ht = (float(a[0]) for a in _vehicle_size(rng, 1))
                    ln, wd = min(ln, 5.2), min(wd, 1.95)
                    centre_out = total - sd.widths[-1] / 2  # outer lane centre, unsigned
                    need = centre_out + EGO_HALF_WIDTH + NUDGE_CLEARANCE_M - (total - wd - 0.15)
                    if need > NUDGE_MAX_M - 0.2:
                        continue
                    rows.append((AgentType.VEHICLE, s, sign * (total - wd / 2 - 0.15), rel, nan, nan, nan, ln, wd, ht, side))
            n_zones = rng.poisson(d * traffic.cone_zones_per_km * (r.s1 - r.s0) / 1000.0 * (0.7 if side == FORWARD else 0.3))
            for s0 in _spaced(rng, r.s0 + 30, r.s1 - 50, n_zones, 30.0):
                edge = total - sd.parking_width  # outer edge of the outer driving lane
                if rng.random() < 0.7:
                    count = int(rng.integers(4, 9))
                    inset = rng.uniform(0.15, 0.6)
                    for i in range(count):
                        rows.append((AgentType.TRAFFIC_CONE, s0 + i * rng.uniform(2.5, 4.0), sign * (edge - inset), 0.0,
                                     nan, nan, nan, 0.4, 0.4, 0.7, side))
                else:
                    count = int(rng.integers(2, 5))
                    for i in range(count):
                        rows.append((AgentType.BARRIER, s0 + i * 2.2, sign * (total - 0.4), rel, nan, nan, nan,
                                     2.0, 0.5, 1.0, side))
    for road, s0, s1, depth in m.carparks:
        w = m.roads[road].sides[FORWARD].total_width
        for row_l in (-w - 0.25 * depth, -w - 0.75 * depth):
            for s in np.arange(s0 + 2.0, s1 - 2.0, 2.8):
                if rng.random() < min(0.6 * d, 0.95):
                    rows.append((AgentType.VEHICLE, s, row_l + rng.uniform(-0.3, 0.3), np.pi / 2 * rng.choice([-1, 1]),
                                 nan, nan, nan, 4.6, 1.9, 1.6, -1))
    for stub in m.stubs:
        n = int(rng.integers(0, traffic.stub_queue_max + 1)) if d > 0 else 0
        e, left, w = stub["dir"], stub["left"], stub["width"]
        heading = float(np.arctan2(-e[1], -e[0]))
        along = 2.5
        for _ in range(n):
            ln, wd, ht = (float(a[0]) for a in _vehicle_size(rng, 1))
            along += ln / 2
            if along + ln / 2 > stub["length"]:
                break
            x, y = stub["mouth"] + along * e + (w / 2) * left
            rows.append((AgentType.VEHICLE, nan, nan, 0.0, x, y, heading, ln, wd, ht, -1))
            along += ln / 2 + rng.uniform(1.5, 3.0)
    if not rows:
        z = np.zeros(0)
        return Statics(np.zeros(0, np.int64), z, z, z, z, z, z, z, z, z, np.zeros(0, np.int64))
    cols = list(zip(*rows, strict=True))
    arr = [np.asarray(c, dtype=np.float64) for c in cols]
    st = Statics(arr[0].astype(np.int64), *arr[1:10], arr[10].astype(np.int64))
    on = np.isfinite(st.s)
    x, y = m.corridor.to_global(np.where(on, st.s, 0.0), np.where(on, st.lat, 0.0))
    st.x = np.where(on, x, st.x)
    st.y = np.where(on, y, st.y)
    st.heading = np.where(on, m.corridor.heading_at(np.where(on, st.s, 0.0)) + st.heading_rel, st.heading)
    return st


def _spaced(rng: np.random.Generator, lo: float, hi: float, n: int, gap: float) -> list[float]:
    """Up to n sorted positions in [lo, hi] at least ``gap`` apart."""
    if hi <= lo or n <= 0:
        return []
    out: list[float] = []
    for s in np.sort(rng.uniform(lo, hi, n)):
        if not out or s - out[-1] >= gap:
            out.append(float(s))
    return out


def spawn_pedestrians(rng: np.random.Generator, m: RoadMap, traffic: TrafficConfig, duration_s: float) -> Pedestrians:
    """Pedestrians that cross a road (often just before a junction), starting from either sidewalk."""
    L = m.corridor.length
    n = rng.poisson(traffic.density * traffic.pedestrians_per_km * L / 1000.0)
    rows = []
    for _ in range(n):
        if m.junctions and rng.random() < 0.5:
            jn = m.junctions[int(rng.integers(len(m.junctions)))]
            s = jn.s0 - rng.uniform(2.0, 5.0) if rng.random() < 0.5 else jn.s1 + rng.uniform(2.0, 5.0)
        else:
            s = rng.uniform(20.0, L - 20.0)
        if m.in_junction(np.array([s]))[0]:
            continue
        road = int(m.road_at(np.array([s]))[0])
        wf, wo = m.side_width[FORWARD, road], m.side_width[ONCOMING, road]
        right, left = -wf - 1.5, wo + 1.5
        l0, l1 = (right, left) if rng.random() < 0.5 else (left, right)
        rows.append((s, l0, l1, rng.uniform(1.0, 1.6), rng.uniform(-5.0, duration_s)))
    arr = np.asarray(rows, dtype=np.float64).reshape(-1, 5)
    return Pedestrians(*(arr[:, i].copy() for i in range(5)))


def nudge_profiles(m: RoadMap, st: Statics) -> np.ndarray:
    """(2 sides, lanes, grid) lateral shift toward the divider with which a driver passes curb objects.

    For each curb-side object that leaves less than ``NUDGE_CLEARANCE_M`` between it and an ego-sized
    car on the lane centre, drivers shift by the missing amount (at most ``NUDGE_MAX_M``), easing in over
    20 m before the object and out over 15 m after it (smootherstep ramps, so yaw stays smooth).
    """
    n_grid = int(np.ceil(m.corridor.length / NUDGE_GRID_M)) + 1
    kmax = m.centers.shape[2]
    out = np.zeros((2, kmax, n_grid))
    grid = np.arange(n_grid) * NUDGE_GRID_M
    on = np.isfinite(st.s) & (st.side >= 0)
    for i in np.flatnonzero(on):
        side = int(st.side[i])
        road = int(m.road_at(np.array([st.s[i]]))[0])
        sign = -1.0 if side == FORWARD else 1.0
        inner_edge = sign * st.lat[i] - st.width[i] / 2  # unsigned distance of the object's divider-side edge
        half_len = st.length[i] / 2 if abs(np.sin(st.heading_rel[i])) < 0.5 else st.width[i] / 2
        lo, hi = st.s[i] - half_len, st.s[i] + half_len
        ramp = smootherstep((grid - (lo - 25.0)) / 20.0) * (1.0 - smootherstep((grid - (hi + 3.0)) / 15.0))
        for k in range(int(m.n_driving[side, road])):
            centre = sign * m.centers[side, road, k]
            need = centre + EGO_HALF_WIDTH + NUDGE_CLEARANCE_M - inner_edge
            if need <= 0 or inner_edge < centre - 2.5:  # clear of this lane, or not on its curb side
                continue
            out[side, k] = np.maximum(out[side, k], min(need, NUDGE_MAX_M) * ramp)
    return out
