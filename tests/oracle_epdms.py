"""A deliberately plain second implementation of NAVSIM's simulation + EPDMS, for differential tests.

Written again from ``spec/epdms_navsim.md`` §1-5 with per-candidate and per-step Python loops,
shapely Polygon / Point / LineString objects and explicit matrices. It shares no code with the fast
path (``navscore_ros.core.sim`` / ``epdms`` / ``labeling`` / ``geometry``) beyond the scene
dataclasses it reads. It is slow on purpose: it is the reference the fast path is checked against
(``tests/test_oracle_epdms.py``) and the baseline of ``navscore bench labeling``.

Each candidate is scored the way NAVSIM's ``pdm_score`` does it: in a batch of two proposals
[reference, candidate], the human trajectory alone in a batch of one, then the human filter and the
one-stage aggregation.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.signal import savgol_filter
from shapely.affinity import translate
from shapely.geometry import LineString, Point, Polygon

from navscore_ros.core.scene import MapType, Scene

DT = 0.1
WHEEL_BASE = 3.089
HALF_LENGTH = 2.588
HALF_WIDTH = 1.1485
CENTER_OFFSET = 1.461  # rear axle -> box centre
KEYS = ("NC", "DAC", "DDC", "TLC", "EP", "TTC", "LK", "HC", "EC")
FILTERABLE = ("NC", "DAC", "DDC", "TLC", "EP", "TTC", "LK", "HC")


def wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


# ----------------------------------------------------------------------------------------- simulator
def resample(poses: np.ndarray) -> np.ndarray:
    """8 poses at 0.5 s -> 41 reference poses at 0.1 s, current pose (0, 0, 0) prepended."""
    knots_t = [0.0] + [0.5 * (k + 1) for k in range(len(poses))]
    knots = [(0.0, 0.0, 0.0)] + [tuple(float(v) for v in p) for p in poses]
    headings = [k[2] for k in knots]
    # np.unwrap's rule, written out: a step is corrected only when |step| > pi (a step of exactly +pi stays)
    unwrapped = [headings[0]]
    correction = 0.0
    for prev, h in zip(headings[:-1], headings[1:], strict=True):
        step = h - prev
        if abs(step) >= math.pi:
            wrapped = (step + math.pi) % (2 * math.pi) - math.pi
            if wrapped == -math.pi and step > 0:
                wrapped = math.pi
            correction += wrapped - step
        unwrapped.append(h + correction)
    out = []
    for i in range(41):
        t = min(i * DT, knots_t[-1])
        j = 0
        while j < len(knots_t) - 2 and knots_t[j + 1] <= t:
            j += 1
        f = (t - knots_t[j]) / (knots_t[j + 1] - knots_t[j])
        x = knots[j][0] + f * (knots[j + 1][0] - knots[j][0])
        y = knots[j][1] + f * (knots[j + 1][1] - knots[j][1])
        h = unwrapped[j] + f * (unwrapped[j + 1] - unwrapped[j])
        out.append((x, y, wrap(h)))
    return np.array(out)


def fit_profiles(ref: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Velocity and curvature profiles (40,) by regularised least squares with explicit matrices."""
    m = len(ref) - 1
    # velocity: unknowns [v0, a_0 .. a_{m-2}]
    a_mat = np.zeros((2 * m, m))
    y = np.zeros(2 * m)
    for k in range(m):
        c, s = math.cos(ref[k, 2]), math.sin(ref[k, 2])
        row = np.zeros(m)
        row[0] = DT
        for j in range(k):
            row[1 + j] = DT * DT
        a_mat[2 * k] = c * row
        a_mat[2 * k + 1] = s * row
        y[2 * k] = ref[k + 1, 0] - ref[k, 0]
        y[2 * k + 1] = ref[k + 1, 1] - ref[k, 1]
    # The regulariser NAVSIM actually computes (identified from its simulated states by the SIM room; the
    # spec's text reads "first differences of the accelerations"): the accelerations a_0 .. a_{m-4}
    # themselves, plus the difference of the last two.
    r = np.zeros((m - 2, m))
    for i in range(m - 3):
        r[i, 1 + i] = 1.0
    r[m - 3, m - 2] = -1.0
    r[m - 3, m - 1] = 1.0
    x = np.linalg.solve(a_mat.T @ a_mat + 1e-4 * (r.T @ r), a_mat.T @ y)
    v = np.zeros(m)
    for k in range(m):
        v[k] = x[0] + DT * sum(x[1 : 1 + k])
    # curvature: unknowns [k0, kdot_0 .. kdot_{m-2}]
    c_mat = np.zeros((m, m))
    dth = np.zeros(m)
    for k in range(m):
        c_mat[k, 0] = DT * v[k]
        for j in range(k):
            c_mat[k, 1 + j] = DT * v[k] * DT
        dth[k] = wrap(ref[k + 1, 2] - ref[k, 2])
    reg = np.diag([1e-10] + [1e-2] * (m - 1))
    z = np.linalg.solve(c_mat.T @ c_mat + reg, c_mat.T @ dth)
    kappa = np.zeros(m)
    for k in range(m):
        kappa[k] = z[0] + DT * sum(z[1 : 1 + k])
    return v, kappa


def simulate_one(ref: np.ndarray, vel, acc) -> np.ndarray:
    """Track 41 reference poses from the logged ego state: (41, 11) states."""
    v_prof, k_prof = fit_profiles(ref)
    m = len(v_prof)
    s = np.zeros(11)
    s[3], s[4] = vel
    s[5], s[6] = acc
    out = [s.copy()]
    for i in range(40):
        x, y, h, v, a, delta, omega = s[0], s[1], s[2], s[3], s[5], s[7], s[9]
        v_ref = v_prof[min(i + 10, m - 1)]
        if v_ref <= 0.2 and v <= 0.2:
            a_cmd = -0.5 * (v - v_ref)
            rate_cmd = 0.0
        else:
            a_cmd = -(10.0 * 1.0 * (v - v_ref)) / (10.0 * 1.0 + 1.0)
            xr, yr, hr = ref[i]
            dx, dy = x - xr, y - yr
            e = np.array([-dx * math.sin(hr) + dy * math.cos(hr), wrap(h - hr), delta])
            big_a = np.eye(3)
            big_b = np.zeros(3)
            big_g = np.zeros(3)
            for k in range(10):
                vk = v + k * DT * a_cmd
                kap = k_prof[i + k] if i + k < m else k_prof[min(i + 10, m - 1)]
                ak = np.array([[1.0, vk * DT, 0.0], [0.0, 1.0, vk * DT / WHEEL_BASE], [0.0, 0.0, 1.0]])
                bk = np.array([0.0, 0.0, DT])
                gk = np.array([0.0, -vk * kap * DT, 0.0])
                big_a = ak @ big_a
                big_b = ak @ big_b + bk
                big_g = ak @ big_g + gk
            free = big_a @ e + big_g
            free[1] = wrap(free[1])
            free[2] = wrap(free[2])
            q = np.diag([1.0, 10.0, 0.0])
            rate_cmd = -float(big_b @ q @ free) / float(big_b @ q @ big_b + 1.0)
        a_new = a + DT / (DT + 0.2) * (a_cmd - a)
        ideal = delta + DT * rate_cmd
        filt = delta + DT / (DT + 0.05) * (ideal - delta)
        rate = (filt - delta) / DT
        n = np.zeros(11)
        n[0] = x + v * math.cos(h) * DT
        n[1] = y + v * math.sin(h) * DT
        n[2] = wrap(h + v * math.tan(delta) / WHEEL_BASE * DT)
        n[3] = v + a_new * DT
        n[4] = 0.0
        n[5] = a_new
        n[6] = 0.0
        n[7] = min(max(delta + rate * DT, -math.pi / 3), math.pi / 3)
        n[8] = rate
        n[9] = n[3] * math.tan(n[7]) / WHEEL_BASE
        n[10] = (n[9] - omega) / DT
        out.append(n)
        s = n
    return np.array(out)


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


# ------------------------------------------------------------------------------ random scenes + pools
def _rect(x0, y0, x1, y1):
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], float)


def _to_ego(xy: np.ndarray, rot: float, off: np.ndarray) -> np.ndarray:
    """Road-frame points -> ego frame (the ego sits at road (off) with heading rot)."""
    c, s = math.cos(rot), math.sin(rot)
    d = xy - off
    return np.stack([c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1]], -1)


def random_scene(rng: np.random.Generator, token: str, n_agents: int = 8, with_history: bool = True):
    """A random scene in the scene model: a two-lane eastbound route + a westbound lane, optionally a
    junction (INTERSECTION, on-route lane connector with a random red light, an off-route connector),
    a car park, and agents of every type (moving, stopped, static, late/early tracks, one possibly
    overlapping the ego at t0). Returns (scene, reference (41, 3))."""
    from navscore_ros.core.scene import (
        AgentTracks,
        EgoStatus,
        MapLayers,
        MapPolygon,
        TrafficLight,
    )

    rot = float(rng.uniform(-0.15, 0.15))  # road heading in the ego frame is -rot
    off = np.array([0.0, float(rng.uniform(-0.6, 0.6))])  # ego position in the road frame
    x_min, x_max = -60.0, 160.0
    junction = rng.random() < 0.5
    xi = float(rng.uniform(8.0, 30.0))
    polys = []

    def add(pid, kind, pts):
        polys.append(MapPolygon(pid, kind, _to_ego(pts, rot, off)))

    segments = [(x_min, xi), (xi + 20.0, x_max)] if junction else [(x_min, x_max)]
    for si, (a, b) in enumerate(segments):
        add(f"rb_e{si}", MapType.ROADBLOCK, _rect(a, -5.25, b, 1.75))
        add(f"lane_e1_{si}", MapType.LANE, _rect(a, -1.75, b, 1.75))
        add(f"lane_e2_{si}", MapType.LANE, _rect(a, -5.25, b, -1.75))
        add(f"rb_w{si}", MapType.ROADBLOCK, _rect(a, 1.75, b, 5.25))
        add(f"lane_w{si}", MapType.LANE, _rect(a, 1.75, b, 5.25))
    route = {f"lane_e1_{i}" for i in range(len(segments))} | {f"lane_e2_{i}" for i in range(len(segments))}
    lights = []
    if junction:
        add("isec", MapType.INTERSECTION, _rect(xi, -12.0, xi + 20.0, 12.0))
        add("rbc", MapType.ROADBLOCK_CONNECTOR, _rect(xi, -5.25, xi + 20.0, 1.75))
        add("lc_straight", MapType.LANE_CONNECTOR, _rect(xi, -1.75, xi + 20.0, 1.75))
        add("lc_right", MapType.LANE_CONNECTOR, np.array([[xi, -5.25], [xi + 8.0, -12.0], [xi + 12.0, -12.0], [xi, -1.75]]))
        route.add("lc_straight")
        k = int(rng.integers(0, 42))
        red = np.arange(41) < k if rng.random() < 0.5 else np.arange(41) >= k
        lights.append(TrafficLight("lc_straight", red))
        lights.append(TrafficLight("lc_right", np.ones(41, bool)))
    if rng.random() < 0.3:
        add("carpark", MapType.CARPARK_AREA, _rect(-10.0, 5.25, 40.0, 20.0))
    centerline = _to_ego(np.stack([np.arange(x_min, x_max, 2.0), np.zeros(len(np.arange(x_min, x_max, 2.0)))], -1), rot, off)

    # ego
    v0 = float(rng.choice([0.0, rng.uniform(0.0, 3.0), rng.uniform(3.0, 15.0), rng.uniform(3.0, 15.0)]))
    a0 = float(rng.uniform(-2.0, 1.5))
    if with_history and rng.random() < 0.85:
        times = np.array([-1.5, -1.0, -0.5, 0.0])
        hist_v = np.clip(v0 - a0 * times + rng.normal(0, 0.3, 4), 0, None)
        hist_v[-1] = v0
        xs = -np.cumsum(np.r_[0.0, (hist_v[1:][::-1] + hist_v[:-1][::-1]) * 0.25])[::-1]
        hist_pose = np.stack([xs, rng.normal(0, 0.05, 4) * (times != 0), rng.normal(0, 0.02, 4) * (times != 0)], -1)
        hist_acc = np.stack([np.full(4, a0) + rng.normal(0, rng.choice([0.1, 2.0]), 4), rng.normal(0, 0.3, 4)], -1)
        hist_acc[-1] = [a0, 0.0]
        ego = EgoStatus(np.array([v0, 0.0]), np.array([a0, 0.0]), history_times=times, history_poses=hist_pose,
                        history_velocities=np.stack([hist_v, np.zeros(4)], -1), history_accelerations=hist_acc)
    else:
        ego = EgoStatus(np.array([v0, 0.0]), np.array([a0, 0.0]))

    # agents (road frame, then to ego frame)
    types = rng.integers(0, 7, n_agents)
    states = np.zeros((n_agents, 41, 5))
    valid = np.zeros((n_agents, 41), bool)
    length = np.zeros(n_agents)
    width = np.zeros(n_agents)
    t = 0.1 * np.arange(41)
    for i in range(n_agents):
        kind = int(types[i])
        lane_y = float(rng.choice([0.0, -3.5, 3.5]))
        x0 = float(rng.uniform(-25.0, 70.0))
        y0 = lane_y + float(rng.normal(0, 0.4))
        if kind == 0:  # vehicle
            length[i], width[i] = rng.uniform(4.0, 5.5), rng.uniform(1.8, 2.2)
            speed = float(rng.choice([0.0, 0.03, rng.uniform(1.0, 14.0)]))
            direction = -1.0 if lane_y > 0 else 1.0
            vx, vy, h = direction * speed, 0.0, 0.0 if direction > 0 else math.pi
            if rng.random() < 0.2:  # lane-changing / cutting in
                vy = float(rng.uniform(-1.0, 1.0))
        elif kind == 1:  # pedestrian crossing
            length[i] = width[i] = rng.uniform(0.5, 0.8)
            vx, vy = 0.0, float(rng.choice([-1.0, 1.0]) * rng.uniform(0.0, 1.8))
            h = math.pi / 2 if vy >= 0 else -math.pi / 2
        elif kind == 2:  # bicycle
            length[i], width[i] = 1.8, 0.6
            vx, vy, h = float(rng.uniform(0.0, 6.0)), 0.0, 0.0
        else:  # static objects
            length[i], width[i] = rng.uniform(0.4, 2.5), rng.uniform(0.4, 1.0)
            vx = vy = 0.0
            h = float(rng.uniform(-math.pi, math.pi))
        if rng.random() < 0.08:  # overlapping the ego at t0 (v2 log replay drops it)
            x0, y0 = off[0] + float(rng.uniform(-1.0, 3.0)), off[1] + float(rng.uniform(-1.0, 1.0))
        xs, ys = x0 + vx * t, y0 + vy * t
        road = _to_ego(np.stack([xs, ys], -1), rot, off)
        states[i, :, 0:2] = road
        states[i, :, 2] = wrap(h - rot)
        c, s = math.cos(-rot), math.sin(-rot)
        states[i, :, 3] = c * vx - s * vy
        states[i, :, 4] = s * vx + c * vy
        start, end = 0, 41
        r = rng.random()
        if r < 0.15:
            start = int(rng.integers(1, 30))
        elif r < 0.3:
            end = int(rng.integers(5, 40))
        valid[i, start:end] = True
    agents = AgentTracks(tuple(f"agent{i}" for i in range(n_agents)), types, length, width, np.full(n_agents, 1.5),
                         states, valid)
    human = random_pool(rng, 1, v0, rot, off, calm=rng.random() < 0.7)[0] if rng.random() < 0.9 else None
    scene = Scene(token=token, log_name="random", ego=ego, agents=agents,
                  map=MapLayers(tuple(polys), frozenset(route), centerline, tuple(lights)), human_trajectory=human)
    # reference: constant acceleration along the road centre line
    a_ref = float(rng.uniform(-1.5, 1.0))
    s_ref = np.maximum(v0 * t + 0.5 * a_ref * t * t, 0.0) if v0 > 0 else 0.5 * abs(a_ref) * t * t
    ref_xy = _to_ego(np.stack([off[0] + s_ref, np.zeros(41)], -1), rot, off)
    ref_xy[0] = 0.0
    ref = np.concatenate([ref_xy, np.full((41, 1), -rot)], -1)
    ref[0, 2] = 0.0
    return scene, ref


def random_pool(rng: np.random.Generator, n: int, v0: float, rot: float = 0.0, off=None,
                calm: bool = False) -> np.ndarray:
    """(n, 8, 3) ego-frame candidates: cruising, accelerating, braking hard, lane changes both ways,
    swerves off the road, curves, stops, small reversals (calm: cruising only)."""
    off = np.zeros(2) if off is None else off
    t = 0.5 * np.arange(1, 9)
    out = np.zeros((n, 8, 3))
    for i in range(n):
        mode = 0 if calm else int(rng.integers(0, 7))
        v = max(0.0, v0 + float(rng.normal(0, 2.0)))
        acc = float(rng.uniform(-2.0, 2.0))
        if mode == 1:
            acc = float(rng.uniform(-8.0, -3.0))
        s = np.maximum(v * t + 0.5 * acc * t * t, 0.0)
        if mode == 1:
            s = np.maximum.accumulate(s)
        lat = np.zeros(8)
        if mode in (2, 3):  # lane change
            lat = float(rng.choice([-3.5, 3.5])) * np.clip(t / float(rng.uniform(1.5, 4.0)), 0, 1)
        elif mode == 4:  # swerve / off road
            lat = float(rng.uniform(-9.0, 9.0)) * (t / 4.0) ** 2
        elif mode == 5:  # stay put or reverse slightly
            s = -float(rng.uniform(0.0, 1.5)) * t / 4.0 if rng.random() < 0.3 else np.zeros(8)
        lat = lat + float(rng.normal(0, 0.3)) * (t / 4.0)
        if rng.random() < 0.5:  # drift back to the lane centre
            lat = lat - off[1] * (t / 4.0)
        road = np.stack([off[0] + s, off[1] + lat], -1)
        xy = _to_ego(road, rot, off)
        d = np.diff(np.concatenate([np.zeros((1, 2)), xy]), axis=0)
        heading = np.where(np.hypot(d[:, 0], d[:, 1]) > 0.05, np.arctan2(d[:, 1], d[:, 0]), -rot)
        if mode == 5:
            heading = np.full(8, -rot)
        if mode == 6:  # arc
            kappa = float(rng.uniform(-0.08, 0.08))
            arc = np.maximum(v * t + 0.5 * acc * t * t, 0.0)
            heading = kappa * arc
            xy = np.stack([np.sin(heading) / (kappa + 1e-12), (1 - np.cos(heading)) / (kappa + 1e-12)], -1)
        out[i, :, :2] = xy
        out[i, :, 2] = [wrap(h) for h in heading]
    return out


def random_previous(rng: np.random.Generator, scene: Scene, pool: np.ndarray) -> np.ndarray:
    """Previous-frame simulated states (N, 41, 11) for EC: perturbed pools simulated from a nearby state."""
    vel = scene.ego.velocity + np.array([rng.normal(0, 0.5), 0.0])
    acc = scene.ego.acceleration + np.array([rng.normal(0, 0.5), 0.0])
    noise = rng.normal(0, rng.choice([0.05, 0.6]), pool.shape) * np.array([1.0, 1.0, 0.05])
    return np.stack([simulate_one(resample(p), vel, acc) for p in pool + noise])
