"""The oracle's sub-metrics and per-candidate NAVSIM scoring: NC, DAC, DDC, TLC, EP, TTC, LK, HC, EC, EPDMS.

Written from ``spec/epdms_navsim.md`` §1-5 with per-candidate and per-step Python loops and shapely
Polygon / Point / LineString objects. Each candidate is scored the way NAVSIM's ``pdm_score`` does it:
in a batch of two proposals [reference, candidate], the human trajectory alone in a batch of one, then
the human filter and the one-stage aggregation (:func:`label`). Shares no code with
``navscore_ros.core.epdms`` / ``labeling`` / ``geometry``.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.signal import savgol_filter
from shapely.affinity import translate
from shapely.geometry import LineString, Point, Polygon

from navscore_ros.core.oracle.sim import CENTER_OFFSET, DT, HALF_LENGTH, HALF_WIDTH, resample, simulate_one, wrap
from navscore_ros.core.scene import MapType, Scene

KEYS = ("NC", "DAC", "DDC", "TLC", "EP", "TTC", "LK", "HC", "EC")
FILTERABLE = ("NC", "DAC", "DDC", "TLC", "EP", "TTC", "LK", "HC")


# ---------------------------------------------------------------------------------------- geometry
def ego_polygon(state) -> Polygon:
    x, y, h = state[0], state[1], state[2]
    cx, cy = x + CENTER_OFFSET * math.cos(h), y + CENTER_OFFSET * math.sin(h)
    pts = []
    for lon, lat in ((1, 1), (-1, 1), (-1, -1), (1, -1)):  # FL, RL, RR, FR
        pts.append((cx + lon * HALF_LENGTH * math.cos(h) - lat * HALF_WIDTH * math.sin(h),
                    cy + lon * HALF_LENGTH * math.sin(h) + lat * HALF_WIDTH * math.cos(h)))
    return Polygon(pts)


def agent_polygon(x, y, h, length, width) -> Polygon:
    pts = []
    for lon, lat in ((1, 1), (-1, 1), (-1, -1), (1, -1)):
        pts.append((x + lon * length / 2 * math.cos(h) - lat * width / 2 * math.sin(h),
                    y + lon * length / 2 * math.sin(h) + lat * width / 2 * math.cos(h)))
    return Polygon(pts)


def angle_to(origin, heading, target) -> float:
    vx, vy = target[0] - origin[0], target[1] - origin[1]
    norm = math.hypot(vx, vy)
    if norm == 0:
        return float("nan")
    return math.acos(max(-1.0, min(1.0, (math.cos(heading) * vx + math.sin(heading) * vy) / norm)))


# ------------------------------------------------------------------------------------------ scorer
class OracleScene:
    """The scene as shapely objects and per-step agent polygons."""

    def __init__(self, scene: Scene, remove_initial_overlap: bool = True):
        self.scene = scene
        polys = [p for p in scene.map.polygons if p.type != MapType.ROADBLOCK_CONNECTOR]
        shp = {p.id: Polygon(p.exterior, [h for h in p.holes]) for p in polys}
        self.lanes = [shp[p.id] for p in polys if p.type in (MapType.LANE, MapType.LANE_CONNECTOR)]
        self.route = [shp[p.id] for p in polys if p.type in (MapType.LANE, MapType.LANE_CONNECTOR)
                      and p.id in scene.map.route_lane_ids]
        self.drivable = [shp[p.id] for p in polys if p.type in (MapType.ROADBLOCK, MapType.INTERSECTION, MapType.CARPARK_AREA)]
        self.isec = [shp[p.id] for p in polys if p.type == MapType.INTERSECTION]
        self.line = LineString(scene.map.centerline)
        conn = {p.id: shp[p.id] for p in polys if p.type == MapType.LANE_CONNECTOR}
        self.red = []  # (polygon, red list)
        for tl in scene.map.traffic_lights:
            if tl.lane_connector_id in conn and tl.lane_connector_id in scene.map.route_lane_ids:
                self.red.append((conn[tl.lane_connector_id], [bool(r) for r in tl.red]))
        ag = scene.agents
        ego0 = ego_polygon([0.0, 0.0, 0.0])
        self.objects = []  # dicts: polys (list per step or None), agent, first speed
        for i in range(len(ag)):
            polys_t = []
            for t in range(41):
                if ag.valid[i, t]:
                    x, y, h = ag.states[i, t, :3]
                    polys_t.append(agent_polygon(x, y, h, ag.length[i], ag.width[i]))
                else:
                    polys_t.append(None)
            if remove_initial_overlap and polys_t[0] is not None and polys_t[0].intersects(ego0):
                continue
            first = next(t for t in range(41) if ag.valid[i, t])
            is_agent = int(ag.types[i]) in (0, 1, 2)
            speed = math.hypot(ag.states[i, first, 3], ag.states[i, first, 4])
            self.objects.append({"polys": polys_t, "agent": is_agent,
                                 "stopped": (not is_agent) or speed <= 5e-2})

    def in_any(self, polys, pt) -> bool:
        p = Point(pt)
        return any(poly.contains(p) for poly in polys)


def areas(o: OracleScene, states: np.ndarray) -> list[dict]:
    out = []
    for s in states:
        poly = ego_polygon(s)
        corners = list(poly.exterior.coords)[:4]
        counts = [sum(lane.contains(Point(c)) for c in corners) for lane in o.lanes]
        multiple = sum(1 for c in counts if c > 0) > 1 and not any(c == 4 for c in counts)
        covered = sum(1 for c in corners if o.in_any(o.drivable, c))
        center = (s[0] + CENTER_OFFSET * math.cos(s[2]), s[1] + CENTER_OFFSET * math.sin(s[2]))
        out.append({"poly": poly, "multiple": multiple, "non_drivable": covered < 4,
                    "oncoming": not o.in_any(o.route, center), "center": center,
                    "center_isec": o.in_any(o.isec, center), "rear_isec": o.in_any(o.isec, (s[0], s[1]))})
    return out


def score_proposal(o: OracleScene, states: np.ndarray, ttc_last: int = 31) -> dict:
    """NC, DAC, DDC, TLC, TTC, LK and raw progress of one proposal."""
    ar = areas(o, states)
    # NC
    nc = 1.0
    ignored = set()
    for t in range(41):
        speed = math.hypot(states[t, 3], states[t, 4])
        for j, obj in enumerate(o.objects):
            poly = obj["polys"][t]
            if poly is None or j in ignored or not ar[t]["poly"].intersects(poly):
                continue
            ignored.add(j)
            if speed <= 5e-2:
                continue  # stopped ego: not at fault
            at_fault = False
            if obj["stopped"]:
                at_fault = True
            elif angle_to(states[t, :2], states[t, 2], (poly.centroid.x, poly.centroid.y)) > math.radians(150):
                at_fault = False
            else:
                ring = list(ar[t]["poly"].exterior.coords)
                if LineString([ring[0], ring[3]]).intersects(poly):
                    at_fault = True
                else:
                    at_fault = ar[t]["multiple"] or ar[t]["non_drivable"]
            if at_fault:
                nc = min(nc, 0.0 if obj["agent"] else 0.5)
    dac = 0.0 if any(a["non_drivable"] for a in ar) else 1.0
    # DDC
    prog = [0.0]
    for t in range(1, 41):
        c0, c1 = ar[t - 1]["center"], ar[t]["center"]
        d = math.hypot(c1[0] - c0[0], c1[1] - c0[1])
        prog.append(d if (ar[t]["oncoming"] and not ar[t]["center_isec"]) else 0.0)
    worst = max(sum(prog[max(0, t - 10): t + 1]) for t in range(41))
    ddc = 1.0 if worst < 2.0 else (0.5 if worst < 6.0 else 0.0)
    # TLC
    tlc = 1.0
    for t in range(41):
        for poly, red in o.red:
            if red[t] and ar[t]["poly"].intersects(poly):
                tlc = 0.0
    # TTC
    ttc = 1.0
    ttc_ignored = set()
    for t in range(ttc_last + 1):
        speed = math.hypot(states[t, 3], states[t, 4])
        for k in (0, 3, 6, 9):
            moved = translate(ar[t]["poly"], speed * k * DT * math.cos(states[t, 2]), speed * k * DT * math.sin(states[t, 2]))
            for j, obj in enumerate(o.objects):
                poly = obj["polys"][t + k]
                if poly is None or j in ttc_ignored or speed < 5e-3 or not moved.intersects(poly):
                    continue
                ang = angle_to(states[t, :2], states[t, 2], (poly.centroid.x, poly.centroid.y))
                ahead = ang < math.radians(30)
                behind = ang > math.radians(150)
                risky = ar[t]["multiple"] or ar[t]["non_drivable"] or ar[t]["rear_isec"]
                if ahead or (risky and not behind):
                    ttc = 0.0
                else:
                    ttc_ignored.add(j)
    # LK
    lk = 1.0
    run = 0
    for t in range(41):
        if ar[t]["center_isec"]:
            continue
        if o.line.distance(Point(ar[t]["center"])) > 0.5:
            run += 1
            if run >= 20:
                lk = 0.0
        else:
            run = 0
    progress = max(0.0, o.line.project(Point(ar[-1]["center"])) - o.line.project(Point(ar[0]["center"])))
    return {"NC": nc, "DAC": dac, "DDC": ddc, "TLC": tlc, "TTC": ttc, "LK": lk, "progress": progress}


def _sg(x, window, poly, deriv=0):
    return np.round(savgol_filter(x, min(window, len(x)), poly, deriv=deriv, delta=DT, mode="interp"), 8)


def _unwrap(h):
    out = [h[0]]
    acc = 0.0
    for i in range(1, len(h)):
        acc += round((h[i] - h[i - 1]) / (2 * math.pi))
        out.append(h[i] - 2 * math.pi * acc)
    return np.array(out)


def comfort(series: np.ndarray, shift: bool) -> bool:
    ax = series[:, 5] + (CENTER_OFFSET * (series[:, 9] ** 2 + series[:, 10]) if shift else 0.0)
    ay = series[:, 6]
    lon = _sg(ax, 8, 2)
    lat = _sg(ay, 8, 2)
    mag = _sg(np.hypot(series[:, 5], series[:, 6]), 8, 2)
    yaw = _unwrap(series[:, 2])
    checks = [(lon, -4.05, 2.40), (lat, -4.89, 4.89), (_sg(mag, 15, 2, 1), -8.37, 8.37),
              (_sg(lon, 15, 2, 1), -4.13, 4.13), (_sg(yaw, 5, 3, 2), -1.93, 1.93), (_sg(yaw, 5, 2, 1), -0.95, 0.95)]
    return all(all(lo < v < hi for v in vals) for vals, lo, hi in checks)


def history(scene: Scene):
    ego = scene.ego
    times = list(ego.history_times)
    if len(times) < 2:
        return None
    rows = []
    n = int(round(-times[0] / DT))
    for i in range(n - 1):
        t = times[0] + DT * i
        j = max(k for k in range(len(times) - 1) if times[k] <= t + 1e-12)
        f = (t - times[j]) / (times[j + 1] - times[j])
        h0 = ego.history_poses[j, 2]
        h1 = h0 + wrap(ego.history_poses[j + 1, 2] - h0)
        row = [0.0] * 11
        row[0] = ego.history_poses[j, 0] + f * (ego.history_poses[j + 1, 0] - ego.history_poses[j, 0])
        row[1] = ego.history_poses[j, 1] + f * (ego.history_poses[j + 1, 1] - ego.history_poses[j, 1])
        row[2] = wrap(h0 + f * (h1 - h0))
        for col, src, c in ((3, ego.history_velocities, 0), (4, ego.history_velocities, 1),
                            (5, ego.history_accelerations, 0), (6, ego.history_accelerations, 1)):
            row[col] = src[j, c] + f * (src[j + 1, c] - src[j, c])
        rows.append(row)
    return np.array(rows) if rows else None


def extended_comfort(cur: np.ndarray, prev: np.ndarray) -> float:
    a, b = cur[:36], prev[5:]
    feats = []
    for s in (a, b):
        acc = _sg(np.hypot(s[:, 5], s[:, 6]), 8, 2)
        yaw = _unwrap(s[:, 2])
        feats.append([acc, _sg(acc, 15, 2, 1), _sg(yaw, 5, 2, 1), _sg(yaw, 5, 2, 2)])
    for fa, fb, bound in zip(feats[0], feats[1], (0.7, 0.5, 0.1, 0.1), strict=True):
        if math.sqrt(float(np.mean((fa - fb) ** 2))) > bound:
            return 0.0
    return 1.0


def epdms(cols: dict) -> float:
    mult = cols["NC"] * cols["DAC"] * cols["DDC"] * cols["TLC"]
    base = 5 * cols["EP"] + 5 * cols["TTC"] + 2 * cols["LK"] + 2 * cols["HC"]
    if math.isnan(cols["EC"]):
        return mult * base / 14
    return mult * (base + 2 * cols["EC"]) / 16


def ep_batch(progress: list[float], mults: list[float]) -> list[float]:
    best = max(p * m for p, m in zip(progress, mults, strict=True))
    if best > 5.0:
        return [min(1.0, max(0.0, p / best)) for p in progress]
    return [1.0] * len(progress)


def label(scene: Scene, trajectories: np.ndarray, reference: np.ndarray, previous: np.ndarray | None = None,
          filter_recomputes_score: bool = True) -> dict:
    """Per-candidate NAVSIM scoring. Returns {sub-score: (N,) array, 'epdms', 'unfiltered_epdms', 'states'}."""
    o = OracleScene(scene)
    vel, acc = scene.ego.velocity, scene.ego.acceleration
    ref_states = simulate_one(np.asarray(reference, float), vel, acc)
    ref_score = score_proposal(o, ref_states)  # identical in every [reference, candidate] batch
    ref_mult = ref_score["NC"] * ref_score["DAC"] * ref_score["DDC"] * ref_score["TLC"]
    human = None
    if scene.human_trajectory is not None:
        h_states = simulate_one(resample(scene.human_trajectory), vel, acc)
        human = score_proposal(o, h_states)
        human["EP"] = ep_batch([human["progress"]], [human["NC"] * human["DAC"] * human["DDC"] * human["TLC"]])[0]
        human["HC"] = 1.0
    hist = history(scene)
    rows = []
    for n, traj in enumerate(trajectories):
        states = simulate_one(resample(traj), vel, acc)
        s = score_proposal(o, states)
        mult = s["NC"] * s["DAC"] * s["DDC"] * s["TLC"]
        s["EP"] = ep_batch([ref_score["progress"], s["progress"]], [ref_mult, mult])[1]
        s["HC"] = 1.0 if hist is None else float(comfort(np.concatenate([hist, states]), shift=True))
        if previous is None:
            s["EC"] = float("nan")
        else:
            prev = previous if previous.ndim == 2 else previous[n]
            s["EC"] = extended_comfort(states, prev)
        raw = {k: s[k] for k in KEYS}
        filt = dict(raw)
        if human is not None:
            for k in FILTERABLE:
                if human[k] == 0.0:
                    filt[k] = 1.0
        row = dict(filt)
        row["unfiltered"] = raw
        row["unfiltered_epdms"] = epdms(raw)
        row["epdms"] = epdms(filt) if filter_recomputes_score else row["unfiltered_epdms"]
        row["states"] = states
        rows.append(row)
    out = {k: np.array([r[k] for r in rows]) for k in KEYS + ("epdms", "unfiltered_epdms")}
    out["states"] = np.stack([r["states"] for r in rows])
    out["unfiltered"] = {k: np.array([r["unfiltered"][k] for r in rows]) for k in KEYS}
    out["human"] = human
    return out
