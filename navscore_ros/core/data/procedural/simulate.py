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
"""

from __future__ import annotations

from dataclasses import dataclass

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


def _heading_from_motion(x: np.ndarray, y: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    """Heading of the motion direction along the time axis; where nearly standing, the fallback heading
    (path direction) is used. Rows: tracks, columns: steps. Unwrapped along time."""
    dx = np.gradient(x, axis=1)
    dy = np.gradient(y, axis=1)
    moving = np.hypot(dx, dy) > 0.01
    h = np.where(moving, np.arctan2(dy, dx), fallback)
    # keep the fallback consistent with the motion direction (fallback is the lane direction already)
    return np.unwrap(h, axis=1)


def simulate_log(rng: np.random.Generator, m: RoadMap, mv: Movers, st: Statics, peds: Pedestrians,
                 nudge: np.ndarray, cfg: ScenesConfig, n_steps: int, warmup_steps: int,
                 plan: StartPlan | None = None) -> LogStates:
    """Run the driver model for ``warmup_steps + n_steps`` steps and record the last ``n_steps``.

    ``plan`` (from :func:`.starts.plan_starts`) adds the near-standstill situations: initial speeds,
    standing until a release time, scheduled stops, crawl speeds and lane-change locks. Without it the
    simulation (and its use of ``rng``) is exactly the ordinary one."""
    corridor = m.corridor
    N, P = len(mv), len(peds.s)
    direction = mv.direction
    is_ego = np.zeros(N, bool)
    is_ego[0] = True
    can_change = (mv.kind == AgentType.VEHICLE)
    aggr = float(np.clip(cfg.driver.aggressiveness, 0.0, 1.0))
    a_lat = cfg.driver.lateral_accel_mps2 * (0.85 + 0.3 * aggr)
    vehicle_lc_rate = cfg.traffic.lane_change_rate_per_min / 60.0
    ego_lc_rate_per_m = cfg.driver.lane_change_rate_per_km / 1000.0
    # ego wander: three sinusoids over travelled distance; std = lateral_noise_m before narrow-lane scaling
    wl = rng.uniform(40.0, 220.0, 3)
    wp = rng.uniform(0, 2 * np.pi, 3)
    wa = np.full(3, cfg.driver.lateral_noise_m * np.sqrt(2.0 / 3.0)) * rng.uniform(0.6, 1.4, 3)

    s, v = mv.s.copy(), np.zeros(N)
    road, lane = mv.road.copy(), mv.lane.copy()
    alive = np.ones(N, bool)
    dist = np.zeros(N)
    acc = np.zeros(N)
    lc_dev = np.zeros(N)
    lc_start = np.zeros(N)
    lc_len = np.ones(N)
    brake_state = np.zeros(N, np.int64)  # 0 none/pending, 1 braking, 2 holding, 3 done
    hold_until = np.zeros(N)
    committed = np.full(N, -1)  # junction a mover decided to clear on yellow
    # initial speeds: desired speed of the lane, a bit under
    v0_init = np.where(np.isfinite(mv.desired_abs), mv.desired_abs, mv.speed_factor * m.speed_limits[road])
    v = v0_init * rng.uniform(0.7, 1.0, N)
    ctl = None
    if plan is not None:
        v = np.where(np.isfinite(plan.v_init), plan.v_init, v)
        ctl = StartControls(plan)
    ped_l = peds.l0.copy()
    ped_state = np.zeros(P, np.int64)  # 0 waiting, 1 crossing, 2 done
    ped_dir = np.sign(peds.l1 - peds.l0)
    st_on = np.isfinite(st.s) & (st.side >= 0)
    st_s, st_l = st.s[st_on], st.lat[st_on]
    st_halflen = np.where(np.abs(np.sin(st.heading_rel[st_on])) < 0.5, st.length[st_on], st.width[st_on]) / 2
    st_halfw = np.where(np.abs(np.sin(st.heading_rel[st_on])) < 0.5, st.width[st_on], st.length[st_on]) / 2
    n_grid = nudge.shape[2]

    total = warmup_steps + n_steps
    rec_s = np.zeros((N, n_steps))
    rec_l = np.zeros((N, n_steps))
    rec_valid = np.zeros((N, n_steps), bool)
    rec_lane = np.zeros((N, n_steps), np.int64)
    rec_road = np.zeros((N, n_steps), np.int64)
    rec_ped_l = np.zeros((P, n_steps))
    lat = np.zeros(N)

    for step in range(total):
        t = (step - warmup_steps) * DT
        active = alive & (t >= mv.spawn_t)
        # --- road / lane bookkeeping when a mover leaves a junction into the next road
        region = m.region(s)
        in_j = region % 2 == 1
        here = region // 2
        switch = active & ~in_j & (here != road)
        if switch.any():
            idx = np.flatnonzero(switch)
            n_new = m.n_driving[mv.side[idx], here[idx]]
            dead = n_new == 0
            alive[idx[dead]] = False
            ok = idx[~dead]
            road[ok] = here[ok]
            lane[ok] = np.minimum(lane[ok], n_new[~dead] - 1)
            active = alive & (t >= mv.spawn_t)
        # --- lateral position
        base = m.lane_offsets(s, mv.side, road, lane)
        gi = np.clip((s / NUDGE_GRID_M).astype(np.int64), 0, n_grid - 1)
        shift = np.where(in_j, 0.0, nudge[mv.side, lane, gi]) * np.where(mv.side == FORWARD, 1.0, -1.0)
        lc = lc_dev * (1.0 - smootherstep((dist - lc_start) / lc_len))
        lat = base + shift + lc + mv.lat_bias
        lane_w = _lane_width(m, mv.side[0], road[0], lane[0])
        wander = float(np.sum(wa * np.sin(2 * np.pi * dist[0] / wl + wp)))
        lat[0] += wander * float(np.clip((lane_w - 2.3) / 2 / 0.6, 0.25, 1.0))
        if step >= warmup_steps:
            k = step - warmup_steps
            rec_s[:, k], rec_l[:, k], rec_valid[:, k] = s, lat, active
            rec_lane[:, k], rec_road[:, k] = lane, road
            rec_ped_l[:, k] = ped_l
        # --- obstacles: movers, curb objects, pedestrians on the road
        mv_lo = np.where(direction > 0, s - mv.rear, s - mv.front)
        mv_hi = np.where(direction > 0, s + mv.front, s + mv.rear)
        on_road = (ped_state == 1)
        o_lo = np.concatenate([mv_lo[active], st_s - st_halflen, peds.s[on_road] - 0.3])
        o_hi = np.concatenate([mv_hi[active], st_s + st_halflen, peds.s[on_road] + 0.3])
        o_l = np.concatenate([lat[active], st_l, ped_l[on_road]])
        o_hw = np.concatenate([mv.width[active] / 2, st_halfw, np.full(on_road.sum(), 1.8)])
        o_v = np.concatenate([v[active] * direction[active], np.zeros(len(st_s) + on_road.sum())])
        o_id = np.concatenate([np.flatnonzero(active), np.full(len(st_s) + on_road.sum(), -1)])
        front_pos = s + direction * mv.front
        gap = np.where(direction[:, None] > 0, o_lo[None, :] - front_pos[:, None], front_pos[:, None] - o_hi[None, :])
        ahead = direction[:, None] * (0.5 * (o_lo + o_hi)[None, :] - s[:, None]) > 0
        lat_ok = np.abs(o_l[None, :] - lat[:, None]) < (o_hw[None, :] + mv.width[:, None] / 2 + 0.25)
        rel = ahead & lat_ok & (o_id[None, :] != np.arange(N)[:, None])
        if ctl is not None:
            gap = _physical_gaps(corridor, s, lat, mv.front, o_lo, o_hi, gap)
        gap = np.where(rel, np.maximum(gap, 0.1), np.inf)
        lead = np.argmin(gap, axis=1)
        lead_gap = gap[np.arange(N), lead]
        lead_v = np.where(np.isfinite(lead_gap), o_v[lead] * direction, v)
        # --- stop lines (red, or yellow when a comfortable stop is possible)
        line, jn = m.next_stop_line(s, direction)
        has_line = jn >= 0
        if ctl is not None:
            to_line = np.where(has_line, direction * (line - s), np.inf)
        if has_line.any():
            phases = m.phases(jn, t)
            line_gap = direction * (line - s) - mv.front - 1.0
            stop_dist = v * v / (2.0 * mv.b_comf)
            new_yellow = has_line & (phases == 1) & (committed != jn) & (line_gap < stop_dist)
            committed = np.where(new_yellow, jn, committed)
            # a lane that does not continue past the junction (more in-lanes than out-lanes): movers
            # still in it wait at the line until their mandatory lane change succeeds
            next_road = np.where(direction > 0, jn + 1, jn)
            n_next = m.n_driving[mv.side, np.clip(next_road, 0, len(m.roads) - 1)]
            ending = has_line & (lane >= n_next) & (n_next > 0)
            stop = has_line & (line_gap > -0.5) & (((committed != jn) & (phases >= 1)) | ending)
            line_gap = np.where(stop, np.maximum(line_gap, 0.1), np.inf)
            use_line = line_gap < lead_gap
            lead_gap = np.where(use_line, line_gap, lead_gap)
            lead_v = np.where(use_line, 0.0, lead_v)
        # --- desired speed: speed limit x factor, capped by curves and limits ahead
        look_s = s[:, None] + direction[:, None] * LOOKAHEAD[None, :]
        kappa = corridor.curvature_at(np.clip(look_s, 0, corridor.length))
        k_eff = np.abs(kappa / np.maximum(1.0 - kappa * lat[:, None], 0.2))
        v_curve = np.sqrt(a_lat / np.maximum(k_eff, 1e-6))
        look_road = m.road_at(np.clip(look_s, 0, corridor.length))
        v_lim = np.where(np.isfinite(mv.desired_abs)[:, None], mv.desired_abs[:, None],
                         mv.speed_factor[:, None] * m.speed_limits[look_road])
        v_cap = np.minimum(v_curve, v_lim)
        v0 = np.min(np.sqrt(v_cap ** 2 + 2.0 * mv.b_comf[:, None] * 0.7 * LOOKAHEAD[None, :]), axis=1)
        if ctl is not None:
            v0 = ctl.desired_speed(t, v0)
        # --- IDM
        dv = v - lead_v
        s_star = IDM_S0 + np.maximum(0.0, v * mv.headway + v * dv / (2.0 * np.sqrt(mv.a_max * mv.b_comf)))
        inter = np.where(np.isfinite(lead_gap), (s_star / lead_gap) ** 2, 0.0)
        a_cmd = mv.a_max * (1.0 - (v / np.maximum(v0, 0.1)) ** IDM_DELTA - inter)
        a_cmd = np.clip(a_cmd, -9.0, mv.a_max)
        # --- hard-brake events of some vehicles
        start = (brake_state == 0) & np.isfinite(mv.brake_t) & (t >= mv.brake_t) & active
        brake_state[start] = 1
        braking = brake_state == 1
        a_cmd = np.where(braking, np.minimum(a_cmd, -mv.brake_decel), a_cmd)
        stopped = braking & (v <= 0.05)
        brake_state[stopped] = 2
        hold_until[stopped] = t + mv.brake_hold[stopped]
        holding = brake_state == 2
        a_cmd = np.where(holding, np.minimum(a_cmd, -1.0), a_cmd)
        brake_state[holding & (t >= hold_until)] = 3
        if ctl is not None:  # standing until released, scheduled stop-and-go stops
            a_cmd = ctl.acceleration(t, v, in_j, to_line, a_cmd)
        # --- jerk limit (looser when braking hard is needed)
        jerk = np.where(a_cmd < acc - 2.5, 12.0, np.where(is_ego, 2.5, 4.0))
        acc = acc + np.clip(a_cmd - acc, -jerk * DT, jerk * DT)
        v_new = np.maximum(0.0, v + acc * DT)
        acc = np.where((v_new == 0.0) & (acc < 0), 0.0, acc)
        kappa_here = corridor.curvature_at(s)
        ds = 0.5 * (v + v_new) * DT / np.maximum(1.0 - kappa_here * lat, 0.2)
        s = np.where(active, s + direction * ds, s)
        dist = np.where(active, dist + ds, dist)
        v = np.where(active, v_new, v)
        alive &= (s > 0.0) & (s < corridor.length)
        alive[0] = True
        # --- pedestrians: wait for a gap, then cross
        if P:
            _step_pedestrians(peds, ped_l, ped_state, ped_dir, t, s, v, direction, mv.front, active)
        # --- lane changes, decided once per second
        if step % 10 == 0:
            _lane_changes(rng, m, mv, s, lat, v, v0, road, lane, lead_gap, lead_v, dist, lc_dev, lc_start, lc_len,
                          active & can_change & ~in_j, base, st_s, st_l, vehicle_lc_rate, ego_lc_rate_per_m,
                          None if plan is None else plan.lc_locked)

    return _to_map_frame(m, mv, peds, rec_s, rec_l, rec_valid, rec_lane, rec_road, rec_ped_l, n_steps)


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


def _lane_width(m: RoadMap, side: int, road: int, lane: int) -> float:
    e = m.roads[road].sides[side].edges
    return float(e[lane + 1] - e[lane])


def _step_pedestrians(peds: Pedestrians, ped_l, ped_state, ped_dir, t, s, v, direction, front, active) -> None:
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


def _lane_changes(rng, m: RoadMap, mv: Movers, s, lat, v, v0, road, lane, lead_gap, lead_v, dist,
                  lc_dev, lc_start, lc_len, eligible, base, st_s, st_l, veh_rate, ego_rate_per_m,
                  locked: np.ndarray | None = None) -> None:
    n_lanes = m.n_driving[mv.side, road]
    in_progress = (dist - lc_start) < lc_len
    line, jn = m.next_stop_line(s, mv.direction)
    to_line = np.where(jn >= 0, mv.direction * (line - s), np.inf)
    next_road = np.clip(np.where(mv.direction > 0, jn + 1, jn), 0, len(m.roads) - 1)
    n_next = np.where(jn >= 0, m.n_driving[mv.side, next_road], n_lanes)
    mandatory = eligible & ~in_progress & (lane >= n_next) & (n_next > 0) & (to_line < 150.0) & (to_line > 8.0)
    ok = eligible & (n_lanes > 1) & ~in_progress & (to_line > 50.0)
    if locked is not None:  # no discretionary changes (mandatory ones still happen)
        ok &= ~locked
    if not (ok.any() or mandatory.any()):
        return
    rate = np.where(np.arange(len(s)) == 0, ego_rate_per_m * np.maximum(v, 0.0), veh_rate)
    want = rng.random(len(s)) < rate
    slow_lead = (lead_gap < 30.0) & (lead_v < 0.5 * v0) & (v0 - lead_v > 3.0) & (rng.random(len(s)) < 0.5)
    for i in np.flatnonzero((ok & (want | slow_lead)) | mandatory):
        if mandatory[i]:
            target = int(lane[i] - 1)
        else:
            options = [k for k in (lane[i] - 1, lane[i] + 1) if 0 <= k < n_lanes[i] and (k < n_next[i] or to_line[i] > 150)]
            if not options:
                continue
            target = int(options[0] if len(options) == 1 else rng.choice(options))
        c = m.centers[mv.side[i], road[i], target]
        dsgn = mv.direction[i]
        rel = dsgn * (s - s[i])
        back, ahead = (8.0 + 0.5 * v[i], 10.0 + 0.5 * v[i]) if mandatory[i] else (20.0 + v[i], 25.0 + v[i])
        busy = (np.abs(lat - c) < 2.4) & (rel > -back) & (rel < ahead) & (np.arange(len(s)) != i)
        busy &= (mv.side == mv.side[i])
        rel_st = dsgn * (st_s - s[i])
        busy_st = (np.abs(st_l - c) < 2.4) & (rel_st > -10.0) & (rel_st < 40.0 + 2 * v[i])
        if busy.any() or busy_st.any():
            continue
        lc_dev[i] = base[i] - c  # keeps lat continuous: the offset eases from the old lane centre to 0
        lc_start[i] = dist[i]
        lc_len[i] = max(4.0 * v[i], 15.0 if mandatory[i] else 25.0)
        lane[i] = target


def _to_map_frame(m: RoadMap, mv: Movers, peds: Pedestrians, rec_s, rec_l, rec_valid, rec_lane, rec_road,
                  rec_ped_l, n_steps) -> LogStates:
    c = m.corridor
    x, y = c.to_global(rec_s, rec_l)
    path_h = c.heading_at(rec_s) + np.where(mv.side == FORWARD, 0.0, np.pi)[:, None]
    h = _heading_from_motion(x, y, path_h)
    vel = np.stack([np.gradient(x, DT, axis=1), np.gradient(y, DT, axis=1)], axis=-1)
    acc = np.stack([np.gradient(vel[..., 0], DT, axis=1), np.gradient(vel[..., 1], DT, axis=1)], axis=-1)
    P = len(peds.s)
    ps = np.repeat(peds.s[:, None], n_steps, axis=1)
    px, py = c.to_global(ps, rec_ped_l)
    pvel = np.stack([np.gradient(px, DT, axis=1), np.gradient(py, DT, axis=1)], axis=-1) if n_steps > 1 else np.zeros((P, n_steps, 2))
    ph_cross = c.heading_at(ps) + np.where(peds.l1 > peds.l0, np.pi / 2, -np.pi / 2)[:, None]
    pxyh = np.stack([px, py, ph_cross], axis=-1)
    times = np.arange(n_steps) * DT
    return LogStates(times, np.stack([x, y, h], axis=-1), vel, acc, rec_valid, rec_s, rec_l, rec_lane, rec_road,
                     pxyh, pvel)
