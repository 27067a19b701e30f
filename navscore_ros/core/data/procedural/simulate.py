"""Log simulation at 10 Hz: the driver model (IDM along lanes, curve speeds, lights, pedestrians, lane
changes, lateral wander) for the ego and all other movers, batched over movers at every step.

Longitudinal: IDM (Treiber) toward a desired speed = speed factor x the road's speed limit, capped by a
look-ahead curve / speed-limit profile; the leader is the nearest object ahead whose lateral extent
overlaps (movers, curb objects, pedestrians on the road, a red or stoppable-yellow stop line). The
acceleration is jerk-limited (humans are smooth unless they must brake hard). Some vehicles brake hard
to a stop once. Lateral: the lane centre (blended through junction connectors), plus a nudge around curb
objects, a smootherstep lane-change offset, a curb bias for cyclists and, for the ego, a smooth wander
(sum of sinusoids over travelled distance, scaled down in narrow lanes).

A :class:`~.starts.StartPlan` adds the near-standstill situations on top: movers that start at a given
speed (0 in a queue), stand until their release time (a reaction time after the one ahead), make
scheduled stop-and-go stops, or have their desired speed capped to a crawl; the ego and its queue then
make no discretionary lane changes, and gaps to the object ahead are measured in metres rather than in
corridor arc length (which overstates them on the inside of a tight turn, where queues bunch up).

:func:`simulate_log` keeps what a log fixes in a :class:`SimWorld` and what changes in a :class:`SimState`,
and runs one 10 Hz step as a sequence of named step functions (roads, lateral positions, leaders, stop
lines, desired speed, IDM, hard brakes, integration, pedestrians, lane changes). The order of the draws
from ``rng`` is part of the output: the same seed gives the same log to the last bit.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from navscore_ros.core.scene import AgentType

from .config import ScenesConfig
from .corridor import Corridor
from .road_map import FORWARD, RoadMap, smootherstep
from .starts import StartControls, StartPlan
from .traffic import NUDGE_GRID_M, Movers, Pedestrians, Statics

DT = 0.1
IDM_S0 = 2.0
IDM_DELTA = 4.0
LOOKAHEAD = np.arange(0.0, 64.0, 4.0)


@dataclass
class LogStates:
    """Recorded 10 Hz states over T steps (map frame)."""

    times: np.ndarray  # (T,) log time [s], 0 at the first recorded step
    mover_xyh: np.ndarray  # (N, T, 3)
    mover_vel: np.ndarray  # (N, T, 2) map-frame velocity
    mover_acc: np.ndarray  # (N, T, 2) map-frame acceleration
    mover_valid: np.ndarray  # (N, T)
    mover_s: np.ndarray  # (N, T) corridor arc length of the tracked point
    mover_l: np.ndarray  # (N, T)
    mover_lane: np.ndarray  # (N, T) lane index in mover_road
    mover_road: np.ndarray  # (N, T)
    ped_xyh: np.ndarray  # (P, T, 3)
    ped_vel: np.ndarray  # (P, T, 2)


@dataclass(frozen=True)
class Wander:
    """The ego's lateral wander: a sum of three sinusoids over travelled distance (wavelengths, phases,
    amplitudes; std = lateral_noise_m before the narrow-lane scaling)."""

    wavelength: np.ndarray  # (3,) [m]
    phase: np.ndarray  # (3,)
    amplitude: np.ndarray  # (3,) [m]

    @staticmethod
    def draw(rng: np.random.Generator, lateral_noise_m: float) -> Wander:
        wavelength = rng.uniform(40.0, 220.0, 3)
        phase = rng.uniform(0, 2 * np.pi, 3)
        amplitude = np.full(3, lateral_noise_m * np.sqrt(2.0 / 3.0)) * rng.uniform(0.6, 1.4, 3)
        return Wander(wavelength, phase, amplitude)


@dataclass(frozen=True)
class CurbObjects:
    """The static objects standing on the corridor as obstacles: arc length, lateral offset and the half
    extents along / across it (an object turned more than 30 degrees off the road swaps the two)."""

    s: np.ndarray
    lat: np.ndarray
    half_length: np.ndarray
    half_width: np.ndarray

    @staticmethod
    def of(st: Statics) -> CurbObjects:
        on = np.isfinite(st.s) & (st.side >= 0)
        along = np.abs(np.sin(st.heading_rel[on])) < 0.5
        return CurbObjects(st.s[on], st.lat[on], np.where(along, st.length[on], st.width[on]) / 2,
                           np.where(along, st.width[on], st.length[on]) / 2)


@dataclass(frozen=True)
class SimWorld:
    """What stays fixed while one log is simulated: the road, the movers' and pedestrians' parameters, the
    curb objects and the driver constants."""

    road_map: RoadMap
    movers: Movers
    peds: Pedestrians
    nudge: np.ndarray  # (sides, lanes, grid) lateral nudge around curb objects, per NUDGE_GRID_M of s
    curb: CurbObjects
    direction: np.ndarray  # (N,) +1 along the corridor, -1 against it
    is_ego: np.ndarray  # (N,) True at index 0
    can_change: np.ndarray  # (N,) vehicles may change lanes
    ped_dir: np.ndarray  # (P,) sign of the crossing direction in l
    a_lat: float  # comfortable lateral acceleration in curves [m/s^2]
    vehicle_lc_rate: float  # discretionary lane changes of other vehicles [1/s]
    ego_lc_rate_per_m: float  # the ego's [1/m]
    wander: Wander
    lc_locked: np.ndarray | None  # (N,) no discretionary lane changes (a StartPlan's queues), or None


@dataclass
class SimState:
    """The per-log simulation state, (N,) per mover and (P,) per pedestrian, advanced step by step."""

    s: np.ndarray  # corridor arc length of the tracked point
    v: np.ndarray  # speed along the path
    acc: np.ndarray  # jerk-limited acceleration
    road: np.ndarray  # road index (the last road entered)
    lane: np.ndarray  # lane index in that road
    alive: np.ndarray  # still on the corridor (the ego always is)
    dist: np.ndarray  # travelled distance
    lc_dev: np.ndarray  # lane change: offset from the target lane centre at its start
    lc_start: np.ndarray  # ... travelled distance at its start
    lc_len: np.ndarray  # ... its length along the path
    brake_state: np.ndarray  # hard brake: 0 none/pending, 1 braking, 2 holding, 3 done
    hold_until: np.ndarray  # end of the hard brake's hold [s]
    committed: np.ndarray  # junction a mover decided to clear on yellow (-1: none)
    ped_l: np.ndarray  # pedestrians' lateral offset
    ped_state: np.ndarray  # 0 waiting, 1 crossing, 2 done
    starts: StartControls | None  # the StartPlan's stop-and-go state machine, or None


@dataclass
class Recording:
    """The recorded corridor-frame states, (N, T) per mover and (P, T) per pedestrian."""

    s: np.ndarray
    lat: np.ndarray
    valid: np.ndarray
    lane: np.ndarray
    road: np.ndarray
    ped_l: np.ndarray

    @staticmethod
    def empty(n_movers: int, n_peds: int, n_steps: int) -> Recording:
        return Recording(np.zeros((n_movers, n_steps)), np.zeros((n_movers, n_steps)),
                         np.zeros((n_movers, n_steps), bool), np.zeros((n_movers, n_steps), np.int64),
                         np.zeros((n_movers, n_steps), np.int64), np.zeros((n_peds, n_steps)))

    def record(self, k: int, state: SimState, lat: np.ndarray, active: np.ndarray) -> None:
        self.s[:, k], self.lat[:, k], self.valid[:, k] = state.s, lat, active
        self.lane[:, k], self.road[:, k] = state.lane, state.road
        self.ped_l[:, k] = state.ped_l


class Leader(NamedTuple):
    """Per mover: the gap to what it follows (inf: nothing) and that object's speed along the mover's path."""

    gap: np.ndarray
    v: np.ndarray


class Obstacles(NamedTuple):
    """Everything a mover may follow, in corridor coordinates: active movers, curb objects, pedestrians on
    the road. ``id``: the mover index, -1 for the others."""

    lo: np.ndarray
    hi: np.ndarray
    lat: np.ndarray
    half_width: np.ndarray
    v: np.ndarray
    id: np.ndarray


def simulate_log(rng: np.random.Generator, m: RoadMap, mv: Movers, st: Statics, peds: Pedestrians,
                 nudge: np.ndarray, cfg: ScenesConfig, n_steps: int, warmup_steps: int,
                 plan: StartPlan | None = None) -> LogStates:
    """Run the driver model for ``warmup_steps + n_steps`` steps and record the last ``n_steps``.

    ``plan`` (from :func:`.starts.plan_starts`) adds the near-standstill situations: initial speeds,
    standing until a release time, scheduled stops, crawl speeds and lane-change locks. Without it the
    simulation (and its use of ``rng``) is exactly the ordinary one. ``rng`` is drawn in this order: the
    ego's wander, the initial speeds, then the lane-change decisions once per simulated second."""
    wander = Wander.draw(rng, cfg.driver.lateral_noise_m)
    world = _world(m, mv, st, peds, nudge, cfg, wander, plan)
    state = _initial_state(rng, world, plan)
    rec = Recording.empty(len(mv), len(peds.s), n_steps)
    for step in range(warmup_steps + n_steps):
        t = (step - warmup_steps) * DT
        in_j, active = _enter_next_roads(world, state, t)
        base, lat = _lateral_positions(world, state, in_j)
        if step >= warmup_steps:
            rec.record(step - warmup_steps, state, lat, active)
        lead = _leaders(world, state, lat, _obstacles(world, state, lat, active))
        lead, to_line = _stop_lines(world, state, t, lead)
        v0 = _desired_speed(world, state, lat, t)
        a_cmd = _idm_acceleration(mv, state.v, lead, v0)
        a_cmd = _hard_brakes(world, state, t, active, a_cmd)
        if state.starts is not None:  # standing until released, scheduled stop-and-go stops
            a_cmd = state.starts.acceleration(t, state.v, in_j, to_line, a_cmd)
        _advance(world, state, a_cmd, lat, active)
        if len(peds.s):
            _step_pedestrians(world, state, t, active)
        if step % 10 == 0:  # lane changes, decided once per second
            _lane_changes(rng, world, state, lat, base, v0, lead, active & world.can_change & ~in_j)
    return _to_map_frame(m, mv, peds, rec)


# ------------------------------------------------------------------------------------ setup
def _world(m: RoadMap, mv: Movers, st: Statics, peds: Pedestrians, nudge: np.ndarray, cfg: ScenesConfig,
           wander: Wander, plan: StartPlan | None) -> SimWorld:
    aggr = float(np.clip(cfg.driver.aggressiveness, 0.0, 1.0))
    is_ego = np.zeros(len(mv), bool)
    is_ego[0] = True
    return SimWorld(
        road_map=m, movers=mv, peds=peds, nudge=nudge, curb=CurbObjects.of(st), direction=mv.direction,
        is_ego=is_ego, can_change=(mv.kind == AgentType.VEHICLE), ped_dir=np.sign(peds.l1 - peds.l0),
        a_lat=cfg.driver.lateral_accel_mps2 * (0.85 + 0.3 * aggr),
        vehicle_lc_rate=cfg.traffic.lane_change_rate_per_min / 60.0,
        ego_lc_rate_per_m=cfg.driver.lane_change_rate_per_km / 1000.0,
        wander=wander, lc_locked=None if plan is None else plan.lc_locked)


def _initial_state(rng: np.random.Generator, world: SimWorld, plan: StartPlan | None) -> SimState:
    """Everyone at its spawn position, at a bit under the lane's desired speed (or the plan's speed)."""
    mv, n, n_peds = world.movers, len(world.movers), len(world.peds.s)
    road = mv.road.copy()
    desired = np.where(np.isfinite(mv.desired_abs), mv.desired_abs, mv.speed_factor * world.road_map.speed_limits[road])
    v = desired * rng.uniform(0.7, 1.0, n)
    starts = None
    if plan is not None:
        v = np.where(np.isfinite(plan.v_init), plan.v_init, v)
        starts = StartControls(plan)
    return SimState(
        s=mv.s.copy(), v=v, acc=np.zeros(n), road=road, lane=mv.lane.copy(), alive=np.ones(n, bool),
        dist=np.zeros(n), lc_dev=np.zeros(n), lc_start=np.zeros(n), lc_len=np.ones(n),
        brake_state=np.zeros(n, np.int64), hold_until=np.zeros(n), committed=np.full(n, -1),
        ped_l=world.peds.l0.copy(), ped_state=np.zeros(n_peds, np.int64), starts=starts)


# ------------------------------------------------------------------------------------ one step
def _active(world: SimWorld, state: SimState, t: float) -> np.ndarray:
    return state.alive & (t >= world.movers.spawn_t)


def _enter_next_roads(world: SimWorld, state: SimState, t: float) -> tuple[np.ndarray, np.ndarray]:
    """Road / lane bookkeeping when a mover leaves a junction into the next road (a road without driving
    lanes on its side ends it). Updates ``state.road``, ``lane``, ``alive``; returns (in a junction,
    active) per mover."""
    m, side = world.road_map, world.movers.side
    active = _active(world, state, t)
    region = m.region(state.s)
    in_j = region % 2 == 1
    here = region // 2
    switch = active & ~in_j & (here != state.road)
    if switch.any():
        idx = np.flatnonzero(switch)
        n_new = m.n_driving[side[idx], here[idx]]
        dead = n_new == 0
        state.alive[idx[dead]] = False
        ok = idx[~dead]
        state.road[ok] = here[ok]
        state.lane[ok] = np.minimum(state.lane[ok], n_new[~dead] - 1)
        active = _active(world, state, t)
    return in_j, active


def _lateral_positions(world: SimWorld, state: SimState, in_j: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(lane centre, lateral position) per mover: the centre plus the nudge around curb objects (not in
    junctions), the easing lane-change offset, the mover's own bias and, for the ego, the wander."""
    m, mv = world.road_map, world.movers
    base = m.lane_offsets(state.s, mv.side, state.road, state.lane)
    gi = np.clip((state.s / NUDGE_GRID_M).astype(np.int64), 0, world.nudge.shape[2] - 1)
    shift = np.where(in_j, 0.0, world.nudge[mv.side, state.lane, gi]) * np.where(mv.side == FORWARD, 1.0, -1.0)
    lc = state.lc_dev * (1.0 - smootherstep((state.dist - state.lc_start) / state.lc_len))
    lat = base + shift + lc + mv.lat_bias
    lat[0] += _ego_wander(world, state)
    return base, lat


def _ego_wander(world: SimWorld, state: SimState) -> float:
    """The ego's wander at its travelled distance, scaled down in narrow lanes."""
    w = world.wander
    lane_w = _lane_width(world.road_map, world.movers.side[0], state.road[0], state.lane[0])
    wander = float(np.sum(w.amplitude * np.sin(2 * np.pi * state.dist[0] / w.wavelength + w.phase)))
    return wander * float(np.clip((lane_w - 2.3) / 2 / 0.6, 0.25, 1.0))


def _lane_width(m: RoadMap, side: int, road: int, lane: int) -> float:
    e = m.roads[road].sides[side].edges
    return float(e[lane + 1] - e[lane])


def _obstacles(world: SimWorld, state: SimState, lat: np.ndarray, active: np.ndarray) -> Obstacles:
    """Active movers (their box along the path), curb objects and pedestrians on the road (a 0.6 m by
    3.6 m keep-out)."""
    mv, direction, curb, peds = world.movers, world.direction, world.curb, world.peds
    s = state.s
    mv_lo = np.where(direction > 0, s - mv.rear, s - mv.front)
    mv_hi = np.where(direction > 0, s + mv.front, s + mv.rear)
    on_road = (state.ped_state == 1)
    n_fixed = len(curb.s) + on_road.sum()
    return Obstacles(
        lo=np.concatenate([mv_lo[active], curb.s - curb.half_length, peds.s[on_road] - 0.3]),
        hi=np.concatenate([mv_hi[active], curb.s + curb.half_length, peds.s[on_road] + 0.3]),
        lat=np.concatenate([lat[active], curb.lat, state.ped_l[on_road]]),
        half_width=np.concatenate([mv.width[active] / 2, curb.half_width, np.full(on_road.sum(), 1.8)]),
        v=np.concatenate([state.v[active] * direction[active], np.zeros(n_fixed)]),
        id=np.concatenate([np.flatnonzero(active), np.full(n_fixed, -1)]))


def _leaders(world: SimWorld, state: SimState, lat: np.ndarray, obs: Obstacles) -> Leader:
    """The nearest obstacle ahead of each mover whose lateral extent overlaps its own (+0.25 m): the gap
    from the mover's front (>= 0.1 m; in metres with a StartPlan, else in arc length) and its speed."""
    mv, direction, s = world.movers, world.direction, state.s
    n = len(s)
    front_pos = s + direction * mv.front
    gap = np.where(direction[:, None] > 0, obs.lo[None, :] - front_pos[:, None], front_pos[:, None] - obs.hi[None, :])
    ahead = direction[:, None] * (0.5 * (obs.lo + obs.hi)[None, :] - s[:, None]) > 0
    lat_ok = np.abs(obs.lat[None, :] - lat[:, None]) < (obs.half_width[None, :] + mv.width[:, None] / 2 + 0.25)
    rel = ahead & lat_ok & (obs.id[None, :] != np.arange(n)[:, None])
    if state.starts is not None:
        gap = _physical_gaps(world.road_map.corridor, s, lat, mv.front, obs.lo, obs.hi, gap)
    gap = np.where(rel, np.maximum(gap, 0.1), np.inf)
    lead = np.argmin(gap, axis=1)
    lead_gap = gap[np.arange(n), lead]
    return Leader(lead_gap, np.where(np.isfinite(lead_gap), obs.v[lead] * direction, state.v))


def _physical_gaps(corridor: Corridor, s: np.ndarray, lat: np.ndarray, front: np.ndarray, o_lo: np.ndarray,
                   o_hi: np.ndarray, gap: np.ndarray) -> np.ndarray:
    """(N, O) bumper gaps in metres from (N, O) gaps in corridor arc length: at lateral offset ``lat`` an arc
    length ds is ds (1 - kappa lat) metres, so in a tight turn the Frenet gap overstates the real one on
    the inside (and understates it on the outside). Only logs with near-standstill situations use this
    (their queues go through turns at close range); ordinary logs keep the arc-length gaps they had."""
    half = 0.5 * (o_hi - o_lo)
    mid = 0.5 * (s[:, None] + 0.5 * (o_lo + o_hi)[None, :])
    scale = np.maximum(1.0 - corridor.curvature_at(np.clip(mid, 0.0, corridor.length)) * lat[:, None], 0.2)
    reach = front[:, None] + half[None, :]  # reference point -> own front bumper + the obstacle's half length
    return (gap + reach) * scale - reach



def _stop_lines(world: SimWorld, state: SimState, t: float, lead: Leader) -> tuple[Leader, np.ndarray | None]:
    """Stop at the next stop line when it is red, or yellow and a comfortable stop is possible (a mover
    that cannot stop commits to clearing that junction, ``state.committed``), or when the mover's lane
    does not continue past the junction. Returns the leader with the line where it is nearer, and the
    distance to the line (for a StartPlan's stops; None without one)."""
    m, mv, direction, s, v = world.road_map, world.movers, world.direction, state.s, state.v
    line, jn = m.next_stop_line(s, direction)
    has_line = jn >= 0
    to_line = np.where(has_line, direction * (line - s), np.inf) if state.starts is not None else None
    if not has_line.any():
        return lead, to_line
    phases = m.phases(jn, t)
    line_gap = direction * (line - s) - mv.front - 1.0
    stop_dist = v * v / (2.0 * mv.b_comf)
    new_yellow = has_line & (phases == 1) & (state.committed != jn) & (line_gap < stop_dist)
    state.committed = np.where(new_yellow, jn, state.committed)
    # a lane that does not continue past the junction (more in-lanes than out-lanes): movers
    # still in it wait at the line until their mandatory lane change succeeds
    next_road = np.where(direction > 0, jn + 1, jn)
    n_next = m.n_driving[mv.side, np.clip(next_road, 0, len(m.roads) - 1)]
    ending = has_line & (state.lane >= n_next) & (n_next > 0)
    stop = has_line & (line_gap > -0.5) & (((state.committed != jn) & (phases >= 1)) | ending)
    line_gap = np.where(stop, np.maximum(line_gap, 0.1), np.inf)
    use_line = line_gap < lead.gap
    return Leader(np.where(use_line, line_gap, lead.gap), np.where(use_line, 0.0, lead.v)), to_line


def _desired_speed(world: SimWorld, state: SimState, lat: np.ndarray, t: float) -> np.ndarray:
    """IDM desired speed: speed limit x factor (or the absolute desired speed), capped by the curves and
    limits of the look-ahead so that the mover can brake comfortably to them (and by a StartPlan)."""
    m, mv, direction = world.road_map, world.movers, world.direction
    corridor = m.corridor
    look_s = state.s[:, None] + direction[:, None] * LOOKAHEAD[None, :]
    kappa = corridor.curvature_at(np.clip(look_s, 0, corridor.length))
    k_eff = np.abs(kappa / np.maximum(1.0 - kappa * lat[:, None], 0.2))
    v_curve = np.sqrt(world.a_lat / np.maximum(k_eff, 1e-6))
    look_road = m.road_at(np.clip(look_s, 0, corridor.length))
    v_lim = np.where(np.isfinite(mv.desired_abs)[:, None], mv.desired_abs[:, None],
                     mv.speed_factor[:, None] * m.speed_limits[look_road])
    v_cap = np.minimum(v_curve, v_lim)
    v0 = np.min(np.sqrt(v_cap ** 2 + 2.0 * mv.b_comf[:, None] * 0.7 * LOOKAHEAD[None, :]), axis=1)
    if state.starts is not None:
        v0 = state.starts.desired_speed(t, v0)
    return v0


def _idm_acceleration(mv: Movers, v: np.ndarray, lead: Leader, v0: np.ndarray) -> np.ndarray:
    """The IDM (Treiber) acceleration toward ``v0`` behind ``lead``, clipped to [-9, a_max]."""
    dv = v - lead.v
    s_star = IDM_S0 + np.maximum(0.0, v * mv.headway + v * dv / (2.0 * np.sqrt(mv.a_max * mv.b_comf)))
    inter = np.where(np.isfinite(lead.gap), (s_star / lead.gap) ** 2, 0.0)
    a_cmd = mv.a_max * (1.0 - (v / np.maximum(v0, 0.1)) ** IDM_DELTA - inter)
    return np.clip(a_cmd, -9.0, mv.a_max)


def _hard_brakes(world: SimWorld, state: SimState, t: float, active: np.ndarray, a_cmd: np.ndarray) -> np.ndarray:
    """Some vehicles brake hard to a stop once (at ``brake_t``), hold for ``brake_hold``, then drive on.
    Advances ``state.brake_state`` / ``hold_until``; returns the limited command."""
    mv, brake_state = world.movers, state.brake_state
    start = (brake_state == 0) & np.isfinite(mv.brake_t) & (t >= mv.brake_t) & active
    brake_state[start] = 1
    braking = brake_state == 1
    a_cmd = np.where(braking, np.minimum(a_cmd, -mv.brake_decel), a_cmd)
    stopped = braking & (state.v <= 0.05)
    brake_state[stopped] = 2
    state.hold_until[stopped] = t + mv.brake_hold[stopped]
    holding = brake_state == 2
    a_cmd = np.where(holding, np.minimum(a_cmd, -1.0), a_cmd)
    brake_state[holding & (t >= state.hold_until)] = 3
    return a_cmd


def _jerk_limited(world: SimWorld, acc: np.ndarray, a_cmd: np.ndarray) -> np.ndarray:
    """One step of the acceleration toward the command (looser when braking hard is needed)."""
    jerk = np.where(a_cmd < acc - 2.5, 12.0, np.where(world.is_ego, 2.5, 4.0))
    return acc + np.clip(a_cmd - acc, -jerk * DT, jerk * DT)


def _advance(world: SimWorld, state: SimState, a_cmd: np.ndarray, lat: np.ndarray, active: np.ndarray) -> None:
    """Integrate one step: speed (never negative), arc length at the lateral offset ``lat`` (an arc
    length ds is ds (1 - kappa lat) metres) and travelled distance of the active movers; a mover that
    leaves the corridor is gone (the ego never is)."""
    corridor, v = world.road_map.corridor, state.v
    acc = _jerk_limited(world, state.acc, a_cmd)
    v_new = np.maximum(0.0, v + acc * DT)
    state.acc = np.where((v_new == 0.0) & (acc < 0), 0.0, acc)
    kappa_here = corridor.curvature_at(state.s)
    ds = 0.5 * (v + v_new) * DT / np.maximum(1.0 - kappa_here * lat, 0.2)
    state.s = np.where(active, state.s + world.direction * ds, state.s)
    state.dist = np.where(active, state.dist + ds, state.dist)
    state.v = np.where(active, v_new, v)
    state.alive &= (state.s > 0.0) & (state.s < corridor.length)
    state.alive[0] = True


def _step_pedestrians(world: SimWorld, state: SimState, t: float, active: np.ndarray) -> None:
    """Pedestrians wait (from ``start_t``) for a gap in the traffic, then cross at their speed to ``l1``.
    Advances ``state.ped_state`` / ``ped_l``."""
    peds, ped_state, ped_l, ped_dir = world.peds, state.ped_state, state.ped_l, world.ped_dir
    s, v, direction, front = state.s, state.v, world.direction, world.movers.front
    waiting = (ped_state == 0) & (t >= peds.start_t)
    if waiting.any():
        idx = np.flatnonzero(waiting)
        d_ahead = direction[None, :] * (peds.s[idx, None] - s[None, :]) - front[None, :]
        tta = d_ahead / np.maximum(v[None, :], 0.1)
        danger = active[None, :] & (((v[None, :] > 0.5) & (tta > -0.5) & (tta < 4.0)) |
                                    ((d_ahead > -8.0) & (d_ahead < 2.0)))
        go = ~danger.any(axis=1)
        ped_state[idx[go]] = 1
    crossing = ped_state == 1
    ped_l[crossing] += ped_dir[crossing] * peds.speed[crossing] * DT
    done = crossing & (ped_dir * (ped_l - peds.l1) >= 0)
    ped_l[done] = peds.l1[done]
    ped_state[done] = 2


# ------------------------------------------------------------------------------------ lane changes
def _lane_changes(rng: np.random.Generator, world: SimWorld, state: SimState, lat: np.ndarray, base: np.ndarray,
                  v0: np.ndarray, lead: Leader, eligible: np.ndarray) -> None:
    """Start the lane changes of this second: mandatory ones (the lane ends at the next junction) and
    discretionary ones (at the configured rates, or behind a slow leader), each only into a free gap.
    ``base``: the lane centres the lateral positions ``lat`` were built on. Draws from ``rng`` only when
    some mover may change lanes; updates ``state.lane`` and the ``lc_*`` offsets."""
    m, mv, direction = world.road_map, world.movers, world.direction
    s, v, lane, road = state.s, state.v, state.lane, state.road
    n_lanes = m.n_driving[mv.side, road]
    in_progress = (state.dist - state.lc_start) < state.lc_len
    line, jn = m.next_stop_line(s, direction)
    to_line = np.where(jn >= 0, direction * (line - s), np.inf)
    next_road = np.clip(np.where(direction > 0, jn + 1, jn), 0, len(m.roads) - 1)
    n_next = np.where(jn >= 0, m.n_driving[mv.side, next_road], n_lanes)
    mandatory = eligible & ~in_progress & (lane >= n_next) & (n_next > 0) & (to_line < 150.0) & (to_line > 8.0)
    ok = eligible & (n_lanes > 1) & ~in_progress & (to_line > 50.0)
    if world.lc_locked is not None:  # no discretionary changes (mandatory ones still happen)
        ok &= ~world.lc_locked
    if not (ok.any() or mandatory.any()):
        return
    rate = np.where(np.arange(len(s)) == 0, world.ego_lc_rate_per_m * np.maximum(v, 0.0), world.vehicle_lc_rate)
    want = rng.random(len(s)) < rate
    slow_lead = (lead.gap < 30.0) & (lead.v < 0.5 * v0) & (v0 - lead.v > 3.0) & (rng.random(len(s)) < 0.5)
    for i in np.flatnonzero((ok & (want | slow_lead)) | mandatory):
        if mandatory[i]:
            target = int(lane[i] - 1)
        else:
            target = _discretionary_target(rng, lane[i], n_lanes[i], n_next[i], to_line[i])
            if target is None:
                continue
        centre = m.centers[mv.side[i], road[i], target]
        if _target_busy(world, state, lat, i, centre, bool(mandatory[i])):
            continue
        state.lc_dev[i] = base[i] - centre  # keeps lat continuous: the offset eases from the old centre to 0
        state.lc_start[i] = state.dist[i]
        state.lc_len[i] = max(4.0 * v[i], 15.0 if mandatory[i] else 25.0)
        lane[i] = target


def _discretionary_target(rng: np.random.Generator, lane: int, n_lanes: int, n_next: int,
                          to_line: float) -> int | None:
    """A neighbouring lane that exists and (unless the junction is far) continues past it; one of two at
    random. None: no such lane."""
    options = [k for k in (lane - 1, lane + 1) if 0 <= k < n_lanes and (k < n_next or to_line > 150)]
    if not options:
        return None
    return int(options[0] if len(options) == 1 else rng.choice(options))


def _target_busy(world: SimWorld, state: SimState, lat: np.ndarray, i: int, centre: float,
                 mandatory: bool) -> bool:
    """Whether a mover on the same side or a curb object occupies the target lane near mover ``i`` (a
    mandatory change accepts a shorter gap)."""
    mv, curb, s, v = world.movers, world.curb, state.s, state.v
    dsgn = world.direction[i]
    rel = dsgn * (s - s[i])
    back, ahead = (8.0 + 0.5 * v[i], 10.0 + 0.5 * v[i]) if mandatory else (20.0 + v[i], 25.0 + v[i])
    busy = (np.abs(lat - centre) < 2.4) & (rel > -back) & (rel < ahead) & (np.arange(len(s)) != i)
    busy &= (mv.side == mv.side[i])
    rel_st = dsgn * (curb.s - s[i])
    busy_st = (np.abs(curb.lat - centre) < 2.4) & (rel_st > -10.0) & (rel_st < 40.0 + 2 * v[i])
    return bool(busy.any() or busy_st.any())


# ------------------------------------------------------------------------------------ output
def _heading_from_motion(x: np.ndarray, y: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    """Heading of the motion direction along the time axis; where nearly standing, the fallback heading
    (path direction) is used. Rows: tracks, columns: steps. Unwrapped along time."""
    dx = np.gradient(x, axis=1)
    dy = np.gradient(y, axis=1)
    moving = np.hypot(dx, dy) > 0.01
    h = np.where(moving, np.arctan2(dy, dx), fallback)
    # keep the fallback consistent with the motion direction (fallback is the lane direction already)
    return np.unwrap(h, axis=1)


def _to_map_frame(m: RoadMap, mv: Movers, peds: Pedestrians, rec: Recording) -> LogStates:
    """The recording in the map frame: poses, headings from the motion, velocities and accelerations by
    finite differences; pedestrians face their crossing direction."""
    c = m.corridor
    n_steps = rec.s.shape[1]
    x, y = c.to_global(rec.s, rec.lat)
    path_h = c.heading_at(rec.s) + np.where(mv.side == FORWARD, 0.0, np.pi)[:, None]
    h = _heading_from_motion(x, y, path_h)
    vel = np.stack([np.gradient(x, DT, axis=1), np.gradient(y, DT, axis=1)], axis=-1)
    acc = np.stack([np.gradient(vel[..., 0], DT, axis=1), np.gradient(vel[..., 1], DT, axis=1)], axis=-1)
    P = len(peds.s)
    ps = np.repeat(peds.s[:, None], n_steps, axis=1)
    px, py = c.to_global(ps, rec.ped_l)
    pvel = np.stack([np.gradient(px, DT, axis=1), np.gradient(py, DT, axis=1)], axis=-1) if n_steps > 1 else np.zeros((P, n_steps, 2))
    ph_cross = c.heading_at(ps) + np.where(peds.l1 > peds.l0, np.pi / 2, -np.pi / 2)[:, None]
    pxyh = np.stack([px, py, ph_cross], axis=-1)
    times = np.arange(n_steps) * DT
    return LogStates(times, np.stack([x, y, h], axis=-1), vel, acc, rec.valid, rec.s, rec.lat, rec.lane, rec.road,
                     pxyh, pvel)
