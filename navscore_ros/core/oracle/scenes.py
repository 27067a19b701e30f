"""The oracle's random scene / pool generator (differential tests and ``navscore bench labeling``).

:func:`random_scene` builds a scene in the scene model (two-lane route + oncoming lane, optional
junction with red lights, car park, agents of every type) and a reference trajectory;
:func:`random_pool` draws candidate pools; :func:`random_previous` previous-frame simulated states for
EC. Everything is drawn from the caller's ``numpy.random.Generator``, in a fixed order, so a seed gives
the same scenes every time. :func:`dense_pool` is a dense vocabulary (thousands of candidates) around
any scene's ego, e.g. a scene read from a bag: a lattice of manoeuvres plus perturbations (the
differential tests of the labeler's kernels against its numpy baseline, ``navscore bench labeling``).
"""

from __future__ import annotations

import math

import numpy as np

from navscore_ros.core.oracle.sim import resample, simulate_one, wrap
from navscore_ros.core.scene import AgentTracks, EgoStatus, MapLayers, MapPolygon, MapType, Scene, TrafficLight


# ------------------------------------------------------------------------------ random scenes + pools
def _rect(x0, y0, x1, y1):
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], float)


def _to_ego(xy: np.ndarray, rot: float, off: np.ndarray) -> np.ndarray:
    """Road-frame points -> ego frame (the ego sits at road (off) with heading rot)."""
    c, s = math.cos(rot), math.sin(rot)
    d = xy - off
    return np.stack([c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1]], -1)


_T = 0.1 * np.arange(41)  # the scene's 41 steps at 0.1 s
_X_MIN, _X_MAX = -60.0, 160.0  # the road's extent (road frame)


def random_scene(rng: np.random.Generator, token: str, n_agents: int = 8,
                 with_history: bool = True) -> tuple[Scene, np.ndarray]:
    """A random scene in the scene model: a two-lane eastbound route + a westbound lane, optionally a
    junction (INTERSECTION, on-route lane connector with a random red light, an off-route connector),
    a car park, and agents of every type (moving, stopped, static, late/early tracks, one possibly
    overlapping the ego at t0). Returns (scene, reference (41, 3)).

    The road is built in a road frame (x east along the road) and turned into the ego frame: the ego
    sits at road (``off``) with heading ``rot``. The parts are drawn in this order: frame, map, ego,
    agents, human trajectory, reference."""
    rot = float(rng.uniform(-0.15, 0.15))  # road heading in the ego frame is -rot
    off = np.array([0.0, float(rng.uniform(-0.6, 0.6))])  # ego position in the road frame
    layers = _random_map(rng, rot, off)
    ego, v0 = _random_ego(rng, with_history)
    agents = _random_agents(rng, n_agents, rot, off)
    human = random_pool(rng, 1, v0, rot, off, calm=rng.random() < 0.7)[0] if rng.random() < 0.9 else None
    scene = Scene(token=token, log_name="random", ego=ego, agents=agents, map=layers, human_trajectory=human)
    return scene, _random_reference(rng, v0, rot, off)


def _random_map(rng: np.random.Generator, rot: float, off: np.ndarray) -> MapLayers:
    """The road (one segment, or two around a junction), an optional car park and the route's centre
    line, in the ego frame."""
    junction = rng.random() < 0.5
    xi = float(rng.uniform(8.0, 30.0))  # the junction's west edge
    polys: list[MapPolygon] = []

    def add(pid, kind, pts):
        polys.append(MapPolygon(pid, kind, _to_ego(pts, rot, off)))

    segments = [(_X_MIN, xi), (xi + 20.0, _X_MAX)] if junction else [(_X_MIN, _X_MAX)]
    route = _add_road_segments(add, segments)
    lights = []
    if junction:
        route.add("lc_straight")
        lights = _add_junction(rng, add, xi)
    if rng.random() < 0.3:
        add("carpark", MapType.CARPARK_AREA, _rect(-10.0, 5.25, 40.0, 20.0))
    xs = np.arange(_X_MIN, _X_MAX, 2.0)
    centerline = _to_ego(np.stack([xs, np.zeros(len(xs))], -1), rot, off)
    return MapLayers(tuple(polys), frozenset(route), centerline, tuple(lights))


def _add_road_segments(add, segments: list[tuple[float, float]]) -> set[str]:
    """Per segment (x from, x to): the eastbound roadblock with its two lanes and the westbound one with
    its lane. Returns the route's lane ids (the eastbound lanes)."""
    for si, (a, b) in enumerate(segments):
        add(f"rb_e{si}", MapType.ROADBLOCK, _rect(a, -5.25, b, 1.75))
        add(f"lane_e1_{si}", MapType.LANE, _rect(a, -1.75, b, 1.75))
        add(f"lane_e2_{si}", MapType.LANE, _rect(a, -5.25, b, -1.75))
        add(f"rb_w{si}", MapType.ROADBLOCK, _rect(a, 1.75, b, 5.25))
        add(f"lane_w{si}", MapType.LANE, _rect(a, 1.75, b, 5.25))
    return {f"lane_e1_{i}" for i in range(len(segments))} | {f"lane_e2_{i}" for i in range(len(segments))}


def _add_junction(rng: np.random.Generator, add, xi: float) -> list[TrafficLight]:
    """A 20 m junction at x = xi: intersection, roadblock connector, the on-route straight connector
    (red before or from a random step) and an off-route right turn (always red). Returns the lights."""
    add("isec", MapType.INTERSECTION, _rect(xi, -12.0, xi + 20.0, 12.0))
    add("rbc", MapType.ROADBLOCK_CONNECTOR, _rect(xi, -5.25, xi + 20.0, 1.75))
    add("lc_straight", MapType.LANE_CONNECTOR, _rect(xi, -1.75, xi + 20.0, 1.75))
    add("lc_right", MapType.LANE_CONNECTOR, np.array([[xi, -5.25], [xi + 8.0, -12.0], [xi + 12.0, -12.0], [xi, -1.75]]))
    k = int(rng.integers(0, 42))
    red = np.arange(41) < k if rng.random() < 0.5 else np.arange(41) >= k
    return [TrafficLight("lc_straight", red), TrafficLight("lc_right", np.ones(41, bool))]


def _random_ego(rng: np.random.Generator, with_history: bool) -> tuple[EgoStatus, float]:
    """The ego's status: a speed (standing, slow, or cruising twice as often) and acceleration, and
    mostly a noisy 1.5 s history consistent with them. Returns (status, speed)."""
    v0 = float(rng.choice([0.0, rng.uniform(0.0, 3.0), rng.uniform(3.0, 15.0), rng.uniform(3.0, 15.0)]))
    a0 = float(rng.uniform(-2.0, 1.5))
    if not (with_history and rng.random() < 0.85):
        return EgoStatus(np.array([v0, 0.0]), np.array([a0, 0.0])), v0
    times = np.array([-1.5, -1.0, -0.5, 0.0])
    hist_v = np.clip(v0 - a0 * times + rng.normal(0, 0.3, 4), 0, None)
    hist_v[-1] = v0
    xs = -np.cumsum(np.r_[0.0, (hist_v[1:][::-1] + hist_v[:-1][::-1]) * 0.25])[::-1]
    hist_pose = np.stack([xs, rng.normal(0, 0.05, 4) * (times != 0), rng.normal(0, 0.02, 4) * (times != 0)], -1)
    hist_acc = np.stack([np.full(4, a0) + rng.normal(0, rng.choice([0.1, 2.0]), 4), rng.normal(0, 0.3, 4)], -1)
    hist_acc[-1] = [a0, 0.0]
    ego = EgoStatus(np.array([v0, 0.0]), np.array([a0, 0.0]), history_times=times, history_poses=hist_pose,
                    history_velocities=np.stack([hist_v, np.zeros(4)], -1), history_accelerations=hist_acc)
    return ego, v0


def _random_agents(rng: np.random.Generator, n_agents: int, rot: float, off: np.ndarray) -> AgentTracks:
    """``n_agents`` tracks of random types (0..6), each drawn by :func:`_random_track`."""
    types = rng.integers(0, 7, n_agents)
    states = np.zeros((n_agents, 41, 5))
    valid = np.zeros((n_agents, 41), bool)
    length = np.zeros(n_agents)
    width = np.zeros(n_agents)
    for i in range(n_agents):
        length[i], width[i], states[i], valid[i] = _random_track(rng, int(types[i]), rot, off)
    return AgentTracks(tuple(f"agent{i}" for i in range(n_agents)), types, length, width, np.full(n_agents, 1.5),
                       states, valid)


def _random_track(rng: np.random.Generator, kind: int, rot: float,
                  off: np.ndarray) -> tuple[float, float, np.ndarray, np.ndarray]:
    """One constant-velocity track in one of the three lanes (rarely overlapping the ego at t0), in the
    ego frame, sometimes starting late or ending early. Returns (length, width, states (41, 5), valid (41,))."""
    lane_y = float(rng.choice([0.0, -3.5, 3.5]))
    x0 = float(rng.uniform(-25.0, 70.0))
    y0 = lane_y + float(rng.normal(0, 0.4))
    length, width, vx, vy, h = _random_motion(rng, kind, lane_y)
    if rng.random() < 0.08:  # overlapping the ego at t0 (v2 log replay drops it)
        x0, y0 = off[0] + float(rng.uniform(-1.0, 3.0)), off[1] + float(rng.uniform(-1.0, 1.0))
    states = np.zeros((41, 5))
    states[:, 0:2] = _to_ego(np.stack([x0 + vx * _T, y0 + vy * _T], -1), rot, off)
    states[:, 2] = wrap(h - rot)
    c, s = math.cos(-rot), math.sin(-rot)
    states[:, 3] = c * vx - s * vy
    states[:, 4] = s * vx + c * vy
    start, end = 0, 41
    r = rng.random()
    if r < 0.15:
        start = int(rng.integers(1, 30))
    elif r < 0.3:
        end = int(rng.integers(5, 40))
    valid = np.zeros(41, bool)
    valid[start:end] = True
    return length, width, states, valid


def _random_motion(rng: np.random.Generator, kind: int, lane_y: float) -> tuple[float, float, float, float, float]:
    """Size and road-frame motion of an agent of type ``kind`` in the lane at ``lane_y``: vehicles with
    the lane's direction (stopped, creeping or moving; some cutting in), crossing pedestrians, bicycles,
    static objects (types 3..6). Returns (length, width, vx, vy, heading)."""
    if kind == 0:  # vehicle
        length, width = rng.uniform(4.0, 5.5), rng.uniform(1.8, 2.2)
        speed = float(rng.choice([0.0, 0.03, rng.uniform(1.0, 14.0)]))
        direction = -1.0 if lane_y > 0 else 1.0
        vx, vy, h = direction * speed, 0.0, 0.0 if direction > 0 else math.pi
        if rng.random() < 0.2:  # lane-changing / cutting in
            vy = float(rng.uniform(-1.0, 1.0))
    elif kind == 1:  # pedestrian crossing
        length = width = rng.uniform(0.5, 0.8)
        vx, vy = 0.0, float(rng.choice([-1.0, 1.0]) * rng.uniform(0.0, 1.8))
        h = math.pi / 2 if vy >= 0 else -math.pi / 2
    elif kind == 2:  # bicycle
        length, width = 1.8, 0.6
        vx, vy, h = float(rng.uniform(0.0, 6.0)), 0.0, 0.0
    else:  # static objects
        length, width = rng.uniform(0.4, 2.5), rng.uniform(0.4, 1.0)
        vx = vy = 0.0
        h = float(rng.uniform(-math.pi, math.pi))
    return length, width, vx, vy, h


def _random_reference(rng: np.random.Generator, v0: float, rot: float, off: np.ndarray) -> np.ndarray:
    """(41, 3) reference: constant acceleration along the road centre line (from a standstill: forward
    with |a|), starting at the ego's pose."""
    t = _T
    a_ref = float(rng.uniform(-1.5, 1.0))
    s_ref = np.maximum(v0 * t + 0.5 * a_ref * t * t, 0.0) if v0 > 0 else 0.5 * abs(a_ref) * t * t
    ref_xy = _to_ego(np.stack([off[0] + s_ref, np.zeros(41)], -1), rot, off)
    ref_xy[0] = 0.0
    ref = np.concatenate([ref_xy, np.full((41, 1), -rot)], -1)
    ref[0, 2] = 0.0
    return ref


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


# ------------------------------------------------------------------------------------------ dense pools
_DENSE_T = 0.5 * np.arange(1, 9)


def _headings(xy: np.ndarray, forward: np.ndarray) -> np.ndarray:
    """Headings (..., 8) along poses xy (..., 8, 2) from the origin: the direction of each 0.5 s step, the
    car facing forward (a reversing step points backwards); a step under 5 cm keeps the previous heading."""
    steps = np.diff(np.concatenate([np.zeros(xy.shape[:-2] + (1, 2)), xy], axis=-2), axis=-2)
    sign = np.where(forward, 1.0, -1.0)[..., None]
    heading = np.arctan2(sign[..., 0] * steps[..., 1], sign[..., 0] * steps[..., 0])
    moving = np.hypot(steps[..., 0], steps[..., 1]) > 0.05
    out = np.zeros(heading.shape)
    for k in range(heading.shape[-1]):  # hold the last heading over standstill steps (8 steps, vectorised over plans)
        out[..., k] = np.where(moving[..., k], heading[..., k], out[..., k - 1] if k else 0.0)
    return out


def _lattice(v0: float) -> np.ndarray:
    """(1024, 8, 3) plans: 16 end speeds (reversing to twice the speed) x 16 lateral offsets (-8..8 m)
    x 4 shapes (lane change within 2 s, within 4 s, constant-curvature arc, late swerve)."""
    t = _DENSE_T
    end_speeds = np.linspace(-1.0, max(2.0 * v0, v0 + 8.0, 10.0), 16)
    lateral = np.linspace(-8.0, 8.0, 16)
    accel = (end_speeds - v0) / 4.0
    s = v0 * t + 0.5 * accel[:, None] * t * t  # (16, 8)
    s = np.where(end_speeds[:, None] < 0, s, np.maximum.accumulate(np.maximum(s, 0.0), axis=1))  # only -1 m/s reverses
    ramp = np.stack([np.clip(t / 2.0, 0, 1), t / 4.0, (t / 4.0) ** 2, np.clip((t - 2.0) / 2.0, 0, 1) ** 2])  # (4, 8)
    smooth = ramp * ramp * (3.0 - 2.0 * ramp)
    shape = np.stack([smooth[0], smooth[1], ramp[2], smooth[3]])  # (4, 8), 0 -> 1
    x = np.broadcast_to(s[:, None, None, :], (16, 16, 4, 8))
    y = lateral[None, :, None, None] * shape[None, None, :, :]
    y = np.broadcast_to(y, x.shape)
    xy = np.stack([x, y], -1).reshape(-1, 8, 2)
    forward = np.diff(s, axis=1, prepend=0.0) >= 0  # (16, 8): the reversing plan faces forward going back
    forward = np.broadcast_to(forward[:, None, None, :], (16, 16, 4, 8)).reshape(-1, 8)
    return np.concatenate([xy, _headings(xy, forward)[..., None]], -1)


def dense_pool(scene: Scene, n: int = 4096, seed: int = 0) -> np.ndarray:
    """(n, 8, 3) ego-frame candidates around the ego of any ``scene`` (deterministic in ``seed``): the
    1024 lattice plans (speeds x lateral offsets x shapes, see ``_lattice``), then the scene's human
    trajectory (else the straight lattice plan at the current speed) with growing noise, then
    :func:`random_pool` plans, in equal parts, the whole truncated to n. Covers stops, a reversal,
    braking, lane changes, swerves off the road and near-copies of the logged future."""
    rng = np.random.default_rng(seed)
    v0 = float(scene.ego.velocity[0])
    lattice = _lattice(v0)
    rest = max(0, n - len(lattice))
    n_noisy = rest // 2
    base = scene.human_trajectory if scene.human_trajectory is not None else lattice[(16 * 7 + 8) * 4 + 1]
    scale = (_DENSE_T / 4.0)[None, :, None] * np.array([1.5, 1.0, 0.08])
    noisy = base[None] + rng.normal(0.0, 1.0, (n_noisy, 8, 3)) * scale * rng.choice([0.1, 1.0, 3.0], (n_noisy, 1, 1))
    noisy[..., 2] = (noisy[..., 2] + math.pi) % (2.0 * math.pi) - math.pi
    drawn = random_pool(rng, rest - n_noisy, v0)
    return np.concatenate([lattice, noisy, drawn])[:n]
