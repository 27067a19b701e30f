"""Near-standstill situations of the ego: queue starts, a stop-and-go leader, a creeping leader.

Ordinary logs start with every driver near its desired speed, so the ego is slow only where it waits at
a red light or behind a braking vehicle, and it rarely pulls away in the 4 s a scene looks ahead. A log
may instead get (knobs in :class:`~.config.StartsConfig`, each situation drawn independently):

- **standstill start**: the ego begins stopped, last in a queue of 1..k vehicles in its lane
  (bumper-to-bumper gaps of 2-3.5 m, as IDM drivers stop). Either the queue waits at the stop line of a
  junction ahead (the first one within ``MAX_SHIFT_M`` of the usual start where it fits; the ego is moved
  there, and a queue too long for the road before it is shortened) whose light is red until ``release``
  seconds into the log and then turns green (the junction's cycle is shifted, so the scenes' red masks say
  the same), or, without a light, the head of the queue is held until ``release`` (stopped traffic ahead
  clears). Every queued driver, and last the ego, moves off a reaction time after the one ahead of it;
  until then it stands still.
- **stop-and-go**: the ego's leader (a new vehicle ahead of the moving ego, or the queue head) drives at
  a slow traffic speed and stops 1..k times (braking at a moderate rate, standing a few seconds, driving a
  few seconds before each stop; never inside or just before a junction), then speeds up to its own
  desired speed. The ego (and the queue) follow it with the ordinary IDM.
- **creep**: the ego's leader crawls at 0.5-3 m/s (slowly varying) for several seconds, then speeds up;
  a moving ego starts right behind it at about its speed.

The ego and the vehicles of its queue make no discretionary lane changes in such a log (they would pass
the slow leader; lane changes forced by a lane that ends still happen), and a red-light queue waits in a
lane that continues through its junction. Roads without traffic (``traffic.density`` 0) get none.

Every decision and random number here comes from the log's *own* stream (``SeedSequence([seed,
code(split), index, 1])``), never from the main one, and a log that gets none of the situations is not
touched at all: it is bit-identical to a log generated before this module existed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from navscore_ros.core.scene import AgentType

from .config import ScenesConfig, StartsConfig
from .road_map import FORWARD, RoadMap
from .traffic import EGO_FRONT, Movers, Statics, _vehicle_size, movers_from_rows

STANDSTILL, RED_LIGHT, STOP_AND_GO, CREEP = "standstill", "red_light", "stop_and_go", "creep"
MIN_EGO_S = 30.0  # the ego's rear axle stays this far from the corridor start (traffic enters at s = 2)
MAX_SHIFT_M = 300.0  # how much farther than its usual start the ego may be moved to queue at a light
JUNCTION_CLEAR_M = 10.0  # a queue without a light / a moving leader ends this far before the next junction
CREEP_WAVE, CREEP_PERIOD_S = 0.25, 10.0  # the crawl speed varies by +-25 % over this period
STOP_SETBACK_M = (1.5, 3.5)  # the queue head's front bumper stands this far before the junction entry


@dataclass
class StartPlan:
    """What the situations of one log ask of the simulation, as per-mover arrays over all movers.

    ``queue`` lists the vehicles ahead of the ego that belong to the situation, nearest first: ``queue[0]``
    is the ego's leader, ``queue[-1]`` the head (it carries the stop-and-go / creep profile)."""

    kinds: tuple[str, ...]
    queue: np.ndarray
    release_s: float  # log time at which the standstill queue is released (its light turns green); nan
    junction: int  # junction whose light holds the queue, -1
    v_init: np.ndarray  # (N,) initial speed [m/s], nan = the ordinary draw
    hold_until: np.ndarray  # (N,) the mover stands (brakes) until this log time [s]; -inf = never
    lc_locked: np.ndarray  # (N,) bool: no discretionary lane changes
    cruise_v: np.ndarray  # (N,) desired-speed cap while stops remain [m/s]; nan = none
    creep_v: np.ndarray  # (N,) mean crawl speed [m/s]; nan = none
    creep_until: np.ndarray  # (N,) log time at which the crawl ends
    creep_phase: np.ndarray  # (N,) phase of the crawl-speed wave
    stop_t0: np.ndarray  # (N,) earliest log time of the first stop (inf = none)
    n_stops: np.ndarray  # (N,) int
    stop_decel: np.ndarray  # (N, K) braking to stop k [m/s^2]
    stop_hold: np.ndarray  # (N, K) standing time at stop k [s]
    stop_go: np.ndarray  # (N, K) driving time before stop k [s]
    ego_lane: int = -1  # the lane (of the ego's road at the start) the ego and its queue start in

    @property
    def leader(self) -> int:
        """Mover index of the ego's leader in the situation (-1 when there is none)."""
        return int(self.queue[0]) if len(self.queue) else -1


class StartControls:
    """The per-step state of a :class:`StartPlan` while the log is simulated (stop-and-go state machine)."""

    def __init__(self, plan: StartPlan):
        n = len(plan.v_init)
        self.plan = plan
        self.state = np.zeros(n, np.int64)  # 0 driving, 1 braking to a stop, 2 standing
        self.made = np.zeros(n, np.int64)  # stops completed
        self.next_t = plan.stop_t0.copy()
        self.stand_until = np.zeros(n)
        self.rows = np.arange(n)

    def desired_speed(self, t: float, v0: np.ndarray) -> np.ndarray:
        """Cap the IDM desired speed: the crawl (a slow wave around ``creep_v``) and the stop-and-go cruise."""
        p = self.plan
        crawl = p.creep_v * (1.0 + CREEP_WAVE * np.sin(2.0 * np.pi * t / CREEP_PERIOD_S + p.creep_phase))
        v0 = np.where(np.isfinite(p.creep_v) & (t < p.creep_until), np.minimum(v0, crawl), v0)
        cruising = np.isfinite(p.cruise_v) & (self.made < p.n_stops)
        return np.where(cruising, np.minimum(v0, p.cruise_v), v0)

    def acceleration(self, t: float, v: np.ndarray, in_junction: np.ndarray, to_line: np.ndarray,
                     a_cmd: np.ndarray) -> np.ndarray:
        """Limit the commanded acceleration: standing until ``hold_until``, and the scheduled stops."""
        p = self.plan
        a_cmd = np.where(t < p.hold_until, np.minimum(a_cmd, -1.0), a_cmd)
        if not p.n_stops.any():
            return a_cmd
        k = np.minimum(self.made, p.stop_decel.shape[1] - 1)
        decel = p.stop_decel[self.rows, k]
        room = to_line > v * v / (2.0 * decel) + 5.0  # the stop ends well before the next junction
        start = (self.state == 0) & (self.made < p.n_stops) & (t >= self.next_t) & ~in_junction & room
        self.state[start] = 1
        braking = self.state == 1
        a_cmd = np.where(braking, np.minimum(a_cmd, -decel), a_cmd)
        stopped = braking & (v <= 0.05)
        self.state[stopped] = 2
        self.stand_until[stopped] = t + p.stop_hold[self.rows, k][stopped]
        standing = self.state == 2
        a_cmd = np.where(standing, np.minimum(a_cmd, -1.0), a_cmd)
        done = standing & (t >= self.stand_until)
        self.state[done] = 0
        self.made[done] += 1
        k_next = np.minimum(self.made, p.stop_go.shape[1] - 1)
        self.next_t[done] = t + p.stop_go[self.rows, k_next][done]
        return a_cmd


def _int_range(r: tuple[float, float]) -> tuple[int, int]:
    lo = max(int(round(r[0])), 1)
    return lo, max(int(round(r[1])), lo)


def _draw(rng: np.random.Generator, sc: StartsConfig) -> dict:
    """Every parameter of every situation, in a fixed order and count (so one situation's numbers do not
    depend on which others the log got)."""
    q_lo, q_hi = _int_range(sc.queue_vehicles)
    k_lo, k_hi = _int_range(sc.stops)
    length, width, height = _vehicle_size(rng, q_hi)
    return dict(
        red=bool(rng.random() < sc.red_light_share), n_queue=int(rng.integers(q_lo, q_hi + 1)),
        length=length, width=width, height=height, gaps=rng.uniform(*sc.queue_gap_m, q_hi),
        setback=float(rng.uniform(*STOP_SETBACK_M)), release=float(rng.uniform(*sc.release_s)),
        reaction=rng.uniform(*sc.reaction_s, q_hi + 1), speed_factor=rng.uniform(0.8, 1.1, q_hi),
        headway=rng.uniform(1.0, 2.0, q_hi), a_max=rng.uniform(1.0, 2.0, q_hi), b_comf=rng.uniform(2.0, 3.0, q_hi),
        n_stops=int(rng.integers(k_lo, k_hi + 1)), cruise=float(rng.uniform(*sc.stop_and_go_speed_mps)),
        decel=rng.uniform(*sc.stop_decel_mps2, k_hi), hold=rng.uniform(*sc.stop_hold_s, k_hi),
        go=rng.uniform(*sc.go_s, k_hi), creep_v=float(rng.uniform(*sc.creep_speed_mps)),
        creep_len=float(rng.uniform(*sc.creep_s)), creep_phase=float(rng.uniform(0.0, 2.0 * np.pi)),
        follow_extra=float(rng.uniform(1.0, 5.0)), ego_ratio=float(rng.uniform(0.9, 1.1)),
    )


def queue_offsets(front: float, lengths: np.ndarray, gaps: np.ndarray) -> np.ndarray:
    """Centre offsets (along the lane) of vehicles queued ahead of a front bumper at ``front``, nearest
    first, with bumper-to-bumper ``gaps``."""
    rears = front + np.cumsum(gaps) + np.concatenate([[0.0], np.cumsum(lengths[:-1])])
    return rears + lengths / 2.0


def _lane_blocked(st: Statics, centre: float, s_lo: float, s_hi: float) -> bool:
    """Whether a static object on the corridor reaches into the band of a car on lane offset ``centre``."""
    on = np.isfinite(st.s) & (st.side >= 0)
    if not on.any():
        return False
    along = np.abs(np.sin(st.heading_rel[on])) < 0.5
    half_w = np.where(along, st.width[on], st.length[on]) / 2.0
    hit = (np.abs(st.lat[on] - centre) < half_w + 1.3) & (st.s[on] > s_lo) & (st.s[on] < s_hi)
    return bool(hit.any())


def _next_junction_s0(m: RoadMap, s: float) -> float:
    later = [jn.s0 for jn in m.junctions if jn.s0 > s]
    return min(later) if later else np.inf


def _layout(m: RoadMap, d: dict, standstill: bool, ego_s: float, ego_lane: int, spans: np.ndarray,
            warmup_s: float) -> tuple[float, int, int, int, bool]:
    """(ego rear-axle s, lane, queue length, junction index or -1, red light) for the queue / leader; s is
    nan when the situation does not fit. ``spans[n - 1]``: ego rear axle -> head's front bumper for a queue
    of n. A red-light queue waits at the first junction within reach whose red phase outlasts the release
    (in a lane that continues through it, and shortened to fit the road before it); a queue without a
    light ends well before the next junction."""
    n = len(spans)

    def no_light() -> tuple[float, int, int, int, bool]:
        s = min(ego_s, _next_junction_s0(m, ego_s - 10.0) - JUNCTION_CLEAR_M - spans[-1])
        return (s if s >= MIN_EGO_S else np.nan), ego_lane, n, -1, False

    def red_light() -> tuple[float, int, int, int, bool]:
        for jn in m.junctions:
            s = jn.s0 - d["setback"] - spans
            if s[0] > ego_s + MAX_SHIFT_M:
                break
            fits = np.flatnonzero(s - 10.0 >= max(m.roads[jn.index].s0, MIN_EGO_S - 10.0))
            if len(fits) and m.red_duration(jn.index) - warmup_s - 0.5 >= d["release"]:
                k = int(fits[-1])
                lane = min(ego_lane, int(m.n_driving[FORWARD, jn.index]) - 1, int(m.n_driving[FORWARD, jn.index + 1]) - 1)
                return float(s[k]), lane, k + 1, jn.index, True
        return np.nan, ego_lane, n, -1, False

    if not standstill:
        return no_light()
    for option in ((red_light, no_light) if d["red"] else (no_light, red_light)):
        out = option()
        if np.isfinite(out[0]):
            return out
    return np.nan, ego_lane, n, -1, False


def _queue_rows(d: dict, n: int, s: np.ndarray, road: int, lane: int) -> list[dict]:
    return [dict(kind=AgentType.VEHICLE, side=FORWARD, s=float(s[i]), road=road, lane=lane,
                 length=float(d["length"][i]), width=float(d["width"][i]), height=float(d["height"][i]),
                 front=float(d["length"][i]) / 2, rear=float(d["length"][i]) / 2,
                 speed_factor=float(d["speed_factor"][i]), desired_abs=np.nan, headway=float(d["headway"][i]),
                 a_max=float(d["a_max"][i]), b_comf=float(d["b_comf"][i]), lat_bias=0.0, spawn_t=-np.inf,
                 brake_t=np.nan, brake_decel=0.0, brake_hold=0.0) for i in range(n)]


def plan_starts(rng: np.random.Generator, cfg: ScenesConfig, m: RoadMap, mv: Movers,
                st: Statics) -> tuple[Movers, StartPlan | None]:
    """Decide (from the log's own stream ``rng``) which near-standstill situations the log gets and lay
    them out: the returned movers have the queue / leader appended (and ordinary traffic removed from its
    lane stretch); ``m``'s light cycle may be shifted. Logs without any situation come back untouched,
    with plan None; so do logs where the situation does not fit (no room before a junction, a static
    object in the lane)."""
    sc = cfg.starts
    probs = np.array([sc.standstill_prob, sc.stop_and_go_prob, sc.creep_prob])
    standstill, stop_go, creep = (bool(w) for w in rng.random(3) < probs)
    if not (standstill or stop_go or creep) or cfg.traffic.density <= 0:  # (every situation needs traffic)
        return mv, None
    d = _draw(rng, sc)
    n = d["n_queue"] if standstill else 1
    lengths = d["length"][:n]
    headway_ego = float(mv.headway[0])
    v_lead = min(d["creep_v"] if creep else np.inf, d["cruise"] if stop_go else np.inf)
    v_ego = 0.0 if standstill else v_lead * d["ego_ratio"]
    gaps = d["gaps"][:n] if standstill else np.array([2.0 + v_ego * headway_ego + d["follow_extra"]])
    offsets = queue_offsets(EGO_FRONT, lengths, gaps)
    spans = offsets + lengths / 2.0  # ego rear axle -> front bumper of each queued vehicle
    ego_s, lane, n, junction, red = _layout(m, d, standstill, float(mv.s[0]), int(mv.lane[0]), spans,
                                            cfg.log.warmup_s)
    if not np.isfinite(ego_s):
        return mv, None
    offsets, span = offsets[:n], float(spans[n - 1])
    road = int(m.road_at(np.array([ego_s]))[0])
    if _lane_blocked(st, float(m.centers[FORWARD, road, lane]), ego_s - 5.0, ego_s + span + 5.0):
        return mv, None
    # clear the stretch of the ego's lane that the queue takes (the ego itself is re-placed)
    same_lane = (mv.side == FORWARD) & (mv.road == road) & (mv.lane == lane) & ~np.isfinite(mv.spawn_t)
    in_stretch = (mv.s > ego_s - 20.0) & (mv.s < ego_s + span + 20.0)
    keep = ~(same_lane & in_stretch)
    keep[0] = True
    mv = mv.subset(keep)
    mv.s[0], mv.road[0], mv.lane[0] = ego_s, road, lane
    n_keep = len(mv)
    mv = mv.appended(movers_from_rows(_queue_rows(d, n, ego_s + offsets, road, lane)))
    if red:
        m.turn_green_at(junction, d["release"])
    return mv, _plan(d, len(mv), n_keep, n, standstill, stop_go, creep, red, junction, v_ego, v_lead, lane)


def _plan(d: dict, n_all: int, n_keep: int, n: int, standstill: bool, stop_go: bool, creep: bool, red: bool,
          junction: int, v_ego: float, v_lead: float, lane: int) -> StartPlan:
    """Per-mover arrays for movers ``0 .. n_all - 1`` whose queue is ``n_keep .. n_keep + n - 1``."""
    queue = n_keep + np.arange(n)
    head = int(queue[-1])
    k_max = len(d["decel"])
    nan = np.full(n_all, np.nan)
    plan = StartPlan(
        kinds=tuple(k for k, on in ((STANDSTILL, standstill), (RED_LIGHT, red), (STOP_AND_GO, stop_go),
                                    (CREEP, creep)) if on),
        queue=queue, release_s=d["release"] if standstill else np.nan, junction=junction, v_init=nan.copy(),
        hold_until=np.full(n_all, -np.inf), lc_locked=np.zeros(n_all, bool), cruise_v=nan.copy(),
        creep_v=nan.copy(), creep_until=np.full(n_all, -np.inf), creep_phase=np.zeros(n_all),
        stop_t0=np.full(n_all, np.inf), n_stops=np.zeros(n_all, np.int64), stop_decel=np.ones((n_all, k_max)),
        stop_hold=np.zeros((n_all, k_max)), stop_go=np.zeros((n_all, k_max)), ego_lane=lane)
    plan.lc_locked[0] = True
    plan.lc_locked[queue] = True
    start = 0.0
    if standstill:
        plan.v_init[0] = 0.0
        plan.v_init[queue] = 0.0
        # head first: each driver moves off a reaction time after the one ahead, the ego last
        holds = d["release"] + np.cumsum(d["reaction"][:n + 1])
        plan.hold_until[queue[::-1]] = holds[:n]
        plan.hold_until[0] = holds[n]
        start = float(holds[0])
    else:
        plan.v_init[0] = v_ego
        plan.v_init[head] = v_lead
    if stop_go:
        plan.cruise_v[head] = d["cruise"]
        plan.n_stops[head] = d["n_stops"]
        plan.stop_t0[head] = start + d["go"][0]
        plan.stop_decel[head], plan.stop_hold[head], plan.stop_go[head] = d["decel"], d["hold"], d["go"]
    if creep:
        plan.creep_v[head] = d["creep_v"]
        plan.creep_until[head] = start + d["creep_len"]
        plan.creep_phase[head] = d["creep_phase"]
    return plan
