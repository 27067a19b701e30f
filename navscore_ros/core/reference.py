"""The PDM-Closed style reference trajectory that normalises EP (spec §6.1), cached per scene.

``reference_trajectory(scene) -> (41, 3)``: ego-frame poses at t = 0, 0.1, ..., 4.0 s of the best of
15 proposals = 3 lateral paths x 5 IDM longitudinal policies, each simulated with ``sim.simulate_poses``
and scored with ``metric.pdm_closed_scores`` (NAVSIM's internal ``pdm_score`` of the 15 scored together:
batch-wide EP, no history, no human filter). Index 0 is the path pose at the ego's projection; the
labeler re-simulates the poses from the logged ego state next to the candidates, as NAVSIM does with the
metric cache's trajectory.

How the proposals are made:
- Paths: the route centerline (``scene.map.centerline``) from the ego's projection onwards, resampled
  every ``PATH_STEP`` m and extended straight past its end, and its +1 m / -1 m parallel offsets
  (each sample moved along the centerline's normal, keeping the centerline heading, as PDM's
  discrete parallel paths do).
- IDM policies: target speed {0.2, 0.4, 0.6, 0.8, 1.0} x the speed limit of the route lane polygon that
  contains the ego rear axle (``MapPolygon.speed_limit``; the nearest route lane when none contains
  it; 15 m/s when that limit is unknown). Min gap 1 m, headway 1.5 s, a_max 1.5 m/s², comfortable decel
  3 m/s² (also the braking limit), exponent 10; speed never below 0.
- Leading obstacle, re-evaluated every 2 steps (0.2 s): constant-velocity forecasts of the objects
  present at t0 (box centre + v t, heading and size kept; non-agents static) within 100 m of the ego,
  plus every red light at its t0 status (the on-route lane-connector polygon with ``red[0]``) as a
  static obstacle. An obstacle leads when it covers the path corridor (the path +- the ego half width,
  sampled at 5 lateral offsets) ahead of the ego front bumper within 100 m; the gap is measured along
  the path to the first covered sample, its speed is its velocity along the path (0 for lights).
- Objects whose box overlaps the ego box at t0 are ignored, as NAVSIM's log replay drops them.

Simplified against PDM-Closed (deliberately; the reference only normalises EP):
- no 5 s extension: only the 4 s that are scored are unrolled;
- the centerline is the scene's (no lane-graph search, no route correction), offsets keep its heading;
- the leading agent is found on a sampled corridor (0.5 m along, 5 samples across, boxes grown by
  ``OBSTACLE_MARGIN``) instead of polygon intersection with an occupancy map; between the 0.2 s
  updates the lead's progress is held (as PDM's lead state is);
- forecasts are evaluated at the 0.2 s update times only.

Cache: none in memory (a ``SceneContext`` holds its scene's reference). An optional on-disk cache
(``cache_dir`` argument, default the ``NAVSCORE_CACHE`` environment variable; none when neither is set)
keeps ``reference/<checksum>.npz`` files keyed by content: the blake2b checksum of what the planner reads
(ego velocity and acceleration, agents, map polygons with speed limits, route, centerline, traffic
lights), checked against the version (``REFERENCE_VERSION`` + the metric version) stored in the file; a
file whose version or checksum does not match, or that cannot be read, is recomputed and rewritten.
"""

from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import shapely
from scipy.spatial import cKDTree

from navscore_ros.core import sim
from navscore_ros.core.backend import DEFAULT_BACKEND, check_backend, kernels
from navscore_ros.core.geometry import Polyline
from navscore_ros.core.metric import SceneMaps, build_scene_maps, pdm_closed_scores
from navscore_ros.core.scene import SIM_DT, SIM_STEPS, Scene, is_agent
from navscore_ros.foundation.files import write_atomic

REFERENCE_VERSION = "pdm-closed-ref-v1"

LATERAL_OFFSETS = (0.0, 1.0, -1.0)  # m, left positive; the centerline first (wins ties)
SPEED_FRACTIONS = (0.2, 0.4, 0.6, 0.8, 1.0)
FALLBACK_SPEED_LIMIT = 15.0  # m/s
IDM_MIN_GAP = 1.0  # m
IDM_HEADWAY = 1.5  # s
IDM_ACCEL_MAX = 1.5  # m/s²
IDM_DECEL_MAX = 3.0  # m/s²
IDM_EXPONENT = 10
LEAD_UPDATE_STEPS = 2
OBSTACLE_RADIUS = 100.0  # m: objects farther from the ego at t0 are ignored; leads farther ahead too
PATH_STEP = 0.5  # m between path samples
CORRIDOR_SAMPLES = 5  # lateral samples across the ego width
OBSTACLE_MARGIN = 0.15  # m added to each half side of obstacle boxes (sampling slack)


@dataclass(frozen=True)
class ReferencePlan:
    """Everything the planner computed for one scene (for inspection and tests)."""

    proposals: np.ndarray  # (15, 41, 3) ego-frame poses, path-major (LATERAL_OFFSETS x SPEED_FRACTIONS)
    states: np.ndarray  # (15, 41, 11) simulated
    scores: np.ndarray  # (15,) metric.pdm_closed_scores
    best: int
    speed_limit: float

    @property
    def trajectory(self) -> np.ndarray:
        return self.proposals[self.best]


# ------------------------------------------------------------------------------------------------ paths
@dataclass(frozen=True)
class _Path:
    s: np.ndarray  # (K,) arc length along this path [m]
    xy: np.ndarray  # (K, 2)
    heading: np.ndarray  # (K,) unwrapped

    def pose_at(self, progress: np.ndarray) -> np.ndarray:
        """Poses (..., 3) at arc lengths ``progress`` (clipped to the path)."""
        x = np.interp(progress, self.s, self.xy[:, 0])
        y = np.interp(progress, self.s, self.xy[:, 1])
        h = np.interp(progress, self.s, self.heading)
        return np.stack([x, y, (h + np.pi) % (2 * np.pi) - np.pi], axis=-1)


def _base_path(centerline: np.ndarray, length_ahead: float) -> _Path:
    """The centerline from the ego's projection, every PATH_STEP m, extended straight past its end."""
    pts = np.asarray(centerline, float)
    keep = np.concatenate([[True], np.hypot(*np.diff(pts, axis=0).T) > 1e-6])
    pts = pts[keep]
    if len(pts) < 2:
        pts = np.array([[0.0, 0.0], [1.0, 0.0]])
    seg = np.diff(pts, axis=0)
    cum = np.concatenate([[0.0], np.cumsum(np.hypot(seg[:, 0], seg[:, 1]))])
    s0 = float(Polyline.build(pts).locate(np.zeros((1, 2)))[0])
    s = s0 + PATH_STEP * np.arange(int(np.ceil(length_ahead / PATH_STEP)) + 1)
    heading_seg = np.unwrap(np.arctan2(seg[:, 1], seg[:, 0]))
    # extend: straight lines along the first / last segment beyond the ends
    inside = np.clip(s, 0.0, cum[-1])
    xy = np.stack([np.interp(inside, cum, pts[:, 0]), np.interp(inside, cum, pts[:, 1])], axis=-1)
    beyond = s - inside  # > 0 past the end
    end_dir = np.array([np.cos(heading_seg[-1]), np.sin(heading_seg[-1])])
    xy = xy + beyond[:, None] * end_dir[None]
    # sample headings: the heading of the segment each sample lies on
    idx = np.clip(np.searchsorted(cum, inside, side="right") - 1, 0, len(seg) - 1)
    heading = heading_seg[idx]
    return _Path(s - s0, xy, heading)


def _offset_path(base: _Path, offset: float) -> _Path:
    if offset == 0.0:
        return base
    normal = np.stack([-np.sin(base.heading), np.cos(base.heading)], axis=-1)
    xy = base.xy + offset * normal
    s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(xy, axis=0).T))])
    return _Path(s, xy, base.heading)


# -------------------------------------------------------------------------------------------- obstacles
@dataclass(frozen=True)
class _Obstacles:
    centers: np.ndarray  # (T, A, 2) at the lead-update times
    heading: np.ndarray  # (A,)
    half_length: np.ndarray  # (A,)
    half_width: np.ndarray  # (A,)
    velocity: np.ndarray  # (A, 2) ego frame (0 for static objects)
    red_lights: list  # shapely polygons (static, speed 0)


def _update_times() -> np.ndarray:
    return SIM_DT * np.arange(0, SIM_STEPS - 1, LEAD_UPDATE_STEPS)


def _obstacles(scene: Scene, maps: SceneMaps) -> _Obstacles:
    """The objects present at t0 within ``OBSTACLE_RADIUS`` (minus those overlapping the ego box at t0,
    ``maps.tracks.t0_overlap``) with their constant-velocity forecasts, and the lights red at t0."""
    ag = scene.agents
    present = ag.valid[:, 0] if len(ag) else np.zeros(0, bool)
    st = ag.states[:, 0] if len(ag) else np.zeros((0, 5))
    near = np.hypot(st[:, 0], st[:, 1]) <= OBSTACLE_RADIUS
    keep = present & near & ~maps.tracks.t0_overlap
    st = st[keep]
    velocity = np.where(is_agent(ag.types[keep])[:, None], st[:, 3:5], 0.0)
    times = _update_times()
    centers = st[None, :, :2] + times[:, None, None] * velocity[None]
    lights = [light.geom for light in maps.red_lights if light.red[0]]
    return _Obstacles(centers, st[:, 2], ag.length[keep] / 2 + OBSTACLE_MARGIN, ag.width[keep] / 2 + OBSTACLE_MARGIN,
                      velocity, lights)


def _reach(obs: _Obstacles, half_width: float) -> np.ndarray:
    """(A,) how far from an obstacle's centre a path sample can be whose corridor it covers: its (grown)
    half diagonal plus the corridor half width."""
    return np.hypot(obs.half_length, obs.half_width) + half_width


def _near_pairs(base: _Path, paths: list[_Path], obs: _Obstacles, half_width: float) -> tuple[np.ndarray, ...]:
    """The (path, update time, obstacle) triples whose centre lies within reach + PATH_STEP of one of the
    path's samples, path by path in row-major (time, obstacle) order, and that nearest sample:
    (p_idx, t_idx, a_idx, nearest).

    What one KD query of every centre against every path gives, from fewer queries (exact shortcuts): a
    centre that is the same at every update time (a static object) is asked once, and a centre farther than
    reach + PATH_STEP + max |offset| from the base path is near no path (each offset path's sample lies
    within |offset| of the base path's; 1e-6 m covers the rounding)."""
    centers = obs.centers
    limit = _reach(obs, half_width) + PATH_STEP  # (A,)
    static = (centers == centers[:1]).all(axis=(0, 2))  # (A,)
    asked = np.ones(centers.shape[:2], bool)
    asked[1:, static] = False
    t_ask, a_ask = np.nonzero(asked)
    slack = max(abs(o) for o in LATERAL_OFFSETS) + 1e-6
    base_tree = cKDTree(base.xy)
    dist, _ = base_tree.query(centers[t_ask, a_ask], distance_upper_bound=float(limit.max() + slack))
    close = np.zeros(centers.shape[:2], bool)
    close[t_ask, a_ask] = dist <= limit[a_ask] + slack
    close[1:, static] = close[0, static]
    t_close, a_close = np.nonzero(close)
    parts = []
    for j, path in enumerate(paths):
        tree = base_tree if path is base else cKDTree(path.xy)
        # a bounded query returns the exact nearest sample of every centre within the bound
        dist, nearest = tree.query(centers[t_close, a_close], distance_upper_bound=float(limit.max()))
        near = dist <= limit[a_close]
        parts.append((np.full(int(near.sum()), j), t_close[near], a_close[near], nearest[near]))
    return tuple(np.concatenate(column) for column in zip(*parts, strict=True))


def _occupancy(base: _Path, paths: list[_Path], obs: _Obstacles, half_width: float,
               backend: str = DEFAULT_BACKEND) -> tuple[np.ndarray, np.ndarray]:
    """occupied (P, T, K) and the lowest along-path speed of what occupies each sample (P, T, K; +inf
    where free) of each path's corridor: the path +- ``half_width``, CORRIDOR_SAMPLES points across.

    Only the obstacles of :func:`_near_pairs` are tested, each against the path samples around its nearest
    one (a window covering the largest reach), and of those only against the samples within its own reach
    (+ 1e-6 m: a covered corridor point lies within the half diagonal of the centre, its sample within the
    half width of the point). backend "numba": the window and corridor tests as ``kernels.corridor_window_hits``
    and ``kernels.corridor_cover`` (cos / sin stay numpy, on the same arrays: the same bits)."""
    t_count, k_count = len(obs.centers), len(base.s)
    occupied = np.zeros((len(paths), t_count, k_count), bool)
    lead_speed = np.full((len(paths), t_count, k_count), np.inf)
    xy = np.stack([p.xy for p in paths])  # (P, K, 2)
    heading = np.stack([p.heading for p in paths])  # (P, K)
    cos, sin = np.cos(heading), np.sin(heading)
    lateral = np.linspace(-half_width, half_width, CORRIDOR_SAMPLES)

    def corridor(p: np.ndarray, k: np.ndarray) -> np.ndarray:  # (..., L, 2) corridor points of samples (p, k)
        normal = np.stack([-sin[p, k], cos[p, k]], axis=-1)
        return xy[p, k][..., None, :] + lateral[:, None] * normal[..., None, :]

    if obs.centers.shape[1]:
        p_idx, t_idx, a_idx, nearest = _near_pairs(base, paths, obs, half_width)
        reach = _reach(obs, half_width)  # (A,)
        w = int(np.ceil(reach.max() / PATH_STEP)) + 1
        center = obs.centers[t_idx, a_idx]  # (H, 2)
        bound = (reach[a_idx] + 1e-6) ** 2
        if check_backend(backend) == "numba":
            kern = kernels()
            hit_h = np.empty(len(p_idx) * (2 * w + 1), np.int64)
            hit_k = np.empty_like(hit_h)
            count = kern.corridor_window_hits(xy, p_idx, nearest, center, bound, w, hit_h, hit_k)
            hit_h, hit_k = hit_h[:count], hit_k[:count]
            heading_hit = obs.heading[a_idx[hit_h]]
            kern.corridor_cover(hit_h, hit_k, p_idx, t_idx, a_idx, xy, cos, sin, lateral, center, np.cos(heading_hit),
                                np.sin(heading_hit), obs.half_length, obs.half_width, obs.velocity, occupied,
                                lead_speed)
        else:
            k_idx = np.clip(nearest[:, None] + np.arange(-w, w + 1)[None], 0, k_count - 1)  # (H, W)
            gap = xy[p_idx[:, None], k_idx] - center[:, None, :]  # (H, W, 2)
            hit_h, hit_w = np.nonzero(gap[..., 0] * gap[..., 0] + gap[..., 1] * gap[..., 1] <= bound[:, None])
            p_hit, a_hit, k_hit = p_idx[hit_h], a_idx[hit_h], k_idx[hit_h, hit_w]
            c, s = np.cos(obs.heading[a_hit]), np.sin(obs.heading[a_hit])
            rel = corridor(p_hit, k_hit) - center[hit_h][:, None, :]  # (N, L, 2)
            lon = rel[..., 0] * c[:, None] + rel[..., 1] * s[:, None]
            lat = rel[..., 1] * c[:, None] - rel[..., 0] * s[:, None]
            inside = ((np.abs(lon) <= obs.half_length[a_hit][:, None])
                      & (np.abs(lat) <= obs.half_width[a_hit][:, None])).any(axis=-1)  # (N,)
            cells = p_hit[inside], t_idx[hit_h[inside]], k_hit[inside]
            tangent = np.stack([cos[cells[0], cells[2]], sin[cells[0], cells[2]]], axis=-1)  # (hits, 2)
            occupied[cells] = True
            np.minimum.at(lead_speed, cells, (obs.velocity[a_hit[inside]] * tangent).sum(-1))
    if obs.red_lights:
        pts = corridor(*np.indices(heading.shape))  # (P, K, L, 2)
        for light in obs.red_lights:
            hit = shapely.contains_xy(light, pts[..., 0], pts[..., 1]).any(axis=-1)[:, None]  # (P, 1, K)
            occupied |= hit
            lead_speed = np.where(hit, np.minimum(lead_speed, 0.0), lead_speed)
    return occupied, lead_speed


# ------------------------------------------------------------------------------------------------- IDM
def _speed_limit(scene: Scene, maps: SceneMaps) -> float:
    """The speed limit of the route lane that contains the ego rear axle (else the nearest route lane)."""
    route = maps.route_lanes
    if not len(route):
        return FALLBACK_SPEED_LIMIT
    inside = np.flatnonzero(route.contains(np.zeros((1, 2)))[:, 0])
    pick = inside[0] if len(inside) else int(np.argmin(shapely.distance(route.geoms, shapely.Point(0.0, 0.0))))
    limit = {p.id: p.speed_limit for p in scene.map.polygons}[route.ids[pick]]
    return float(limit) if np.isfinite(limit) and limit > 0 else FALLBACK_SPEED_LIMIT


def _next_occupied(occupied: np.ndarray) -> np.ndarray:
    """(..., K + 1): index of the first occupied sample at or after each sample (K when none) of
    occupied (..., K)."""
    k_count = occupied.shape[-1]
    idx = np.where(occupied, np.arange(k_count), k_count)
    nxt = np.minimum.accumulate(idx[..., ::-1], axis=-1)[..., ::-1]
    return np.concatenate([nxt, np.full(occupied.shape[:-1] + (1,), k_count)], axis=-1)


def _idm_unroll(paths: list[_Path], occupied: np.ndarray, lead_speed: np.ndarray, v0: float,
                targets: np.ndarray, backend: str = DEFAULT_BACKEND) -> np.ndarray:
    """Progress (P, 41) of each proposal along its path; proposals are path-major over ``targets``
    (occupied, lead_speed: the paths' corridors, :func:`_occupancy`). backend "numba": the loop body as
    ``kernels.idm_step`` (the power term stays numpy, on the same values: the same bits)."""
    n_paths, n_speeds = len(paths), len(targets)
    p_count = n_paths * n_speeds
    path_of = np.repeat(np.arange(n_paths), n_speeds)
    rows = [slice(j * n_speeds, (j + 1) * n_speeds) for j in range(n_paths)]
    target = np.tile(targets, n_paths)
    front = sim.PACIFICA.front_length
    k_count = len(paths[0].s)
    path_s = np.stack([np.append(p.s, np.inf) for p in paths])  # (paths, K + 1)
    next_hit = _next_occupied(occupied)  # (paths, T, K + 1)
    speed = np.concatenate([lead_speed, np.zeros(lead_speed.shape[:-1] + (1,))], axis=-1)
    progress = np.zeros((p_count, SIM_STEPS))
    v = np.full(p_count, max(v0, 0.0))
    s = np.zeros(p_count)
    k0 = np.empty(p_count, np.int64)
    two_sqrt_ab = 2.0 * np.sqrt(IDM_ACCEL_MAX * IDM_DECEL_MAX)
    any_obstacle, any_lead = bool(occupied.any()), False  # nothing occupied: no lead is ever found
    if check_backend(backend) == "numba":
        kern = kernels()
        state = np.zeros((5, p_count))
        state[kern.I_V], state[kern.I_TARGET] = v, target
        found = np.zeros(p_count, bool)
        c = np.zeros(kern.N_IDM_CONSTANTS)
        c[[kern.IC_FRONT, kern.IC_TWO_SQRT_AB, kern.IC_RADIUS, kern.IC_MIN_GAP, kern.IC_HEADWAY, kern.IC_ACCEL_MAX,
           kern.IC_DECEL_MAX, kern.IC_DT, kern.IC_MIN_DISTANCE]] = (
            front, two_sqrt_ab, OBSTACLE_RADIUS, IDM_MIN_GAP, IDM_HEADWAY, IDM_ACCEL_MAX, IDM_DECEL_MAX, SIM_DT, 1e-3)
        ratio = v / target
        power = np.empty(p_count)
        for n in range(SIM_STEPS - 1):
            update = any_obstacle and n % LEAD_UPDATE_STEPS == 0
            np.power(ratio, IDM_EXPONENT, out=power)
            kern.idm_step(n, n // LEAD_UPDATE_STEPS if update else -1, power, ratio, state, found, path_of, path_s,
                          next_hit, speed, c, progress)
        return progress
    for n in range(SIM_STEPS - 1):
        if any_obstacle and n % LEAD_UPDATE_STEPS == 0:
            t_idx = n // LEAD_UPDATE_STEPS
            bumper = s + front
            for j, path in enumerate(paths):  # one searchsorted per path, over its 5 policies
                k0[rows[j]] = np.searchsorted(path.s, bumper[rows[j]])
            k = next_hit[path_of, t_idx, k0]
            found = (k < k_count) & (path_s[path_of, k] - bumper <= OBSTACLE_RADIUS)
            any_lead = bool(found.any())
            if any_lead:
                lead_s = path_s[path_of, k]
                lead_v = np.where(found, speed[path_of, t_idx, k], 0.0)
        free = 1.0 - (v / target) ** IDM_EXPONENT
        if any_lead:  # without a lead the interaction term is 0.0 for all: free - 0.0 is free
            gap = np.maximum(np.where(found, lead_s - (s + front), 1.0), 1e-3)
            s_star = np.maximum(IDM_MIN_GAP + v * IDM_HEADWAY + v * (v - lead_v) / two_sqrt_ab, 0.0)
            free = free - np.where(found, (s_star / gap) ** 2, 0.0)
        accel = np.minimum(np.maximum(IDM_ACCEL_MAX * free, -IDM_DECEL_MAX), IDM_ACCEL_MAX)
        s = s + v * SIM_DT
        v = np.maximum(v + accel * SIM_DT, 0.0)
        progress[:, n + 1] = s
    return progress


def plan_reference(scene: Scene, maps: SceneMaps | None = None, backend: str = DEFAULT_BACKEND) -> ReferencePlan:
    """Generate, simulate and score the 15 proposals of ``scene`` (``maps``: its metric tables, built
    with the default config when not given; the proposals are scored with ``maps.config``). backend:
    of the corridor occupancy and the IDM unroll (``core.backend``; both give the same bits)."""
    maps = build_scene_maps(scene) if maps is None else maps
    limit = _speed_limit(scene, maps)
    targets = np.array(SPEED_FRACTIONS) * limit
    v0 = float(scene.ego.velocity[0])
    length_ahead = OBSTACLE_RADIUS + 4.0 * (max(v0, limit) + IDM_ACCEL_MAX * 4.0) + 20.0
    base = _base_path(scene.map.centerline, length_ahead)
    paths = [_offset_path(base, off) for off in LATERAL_OFFSETS]
    obstacles = _obstacles(scene, maps)
    occupied, lead_speed = _occupancy(base, paths, obstacles, sim.PACIFICA.half_width, backend)
    progress = _idm_unroll(paths, occupied, lead_speed, v0, targets, backend)
    proposals = np.concatenate([path.pose_at(rows) for path, rows in zip(paths, np.split(progress, len(paths)),
                                                                         strict=True)])
    states = sim.simulate_poses(proposals, scene.ego.velocity, scene.ego.acceleration, token=scene.token)
    scores = np.asarray(pdm_closed_scores(maps, states), float)
    best = int(np.argmax(scores))
    return ReferencePlan(proposals, states, scores, best, limit)


# ----------------------------------------------------------------------------------------------- cache
def scene_checksum(scene: Scene) -> str:
    """blake2b of the scene inputs the reference planner reads (ego dynamics, agents, map, lights)."""
    h = hashlib.blake2b(digest_size=20)

    def add(*arrays) -> None:
        for a in arrays:
            arr = np.ascontiguousarray(a)
            h.update(str(arr.dtype).encode() + str(arr.shape).encode())
            h.update(arr.tobytes())

    add(scene.ego.velocity, scene.ego.acceleration)
    ag = scene.agents
    h.update("\x1f".join(ag.ids).encode())
    add(ag.types, ag.length, ag.width, ag.states, ag.valid)
    for p in scene.map.polygons:
        h.update(f"poly:{p.id}:{int(p.type)}:{p.speed_limit!r}".encode())
        add(p.exterior, *p.holes)
    h.update(("route:" + "\x1f".join(sorted(scene.map.route_lane_ids))).encode())
    add(scene.map.centerline)
    for light in scene.map.traffic_lights:
        h.update(f"light:{light.lane_connector_id}".encode())
        add(light.red)
    return h.hexdigest()


def _version(maps: SceneMaps) -> str:
    return f"{REFERENCE_VERSION}+{maps.config.metric_version}"


def _disk_path(cache_dir: Path, checksum: str) -> Path:
    return cache_dir / "reference" / f"{checksum}.npz"


def _read_disk(path: Path, version: str, checksum: str) -> np.ndarray | None:
    try:
        with np.load(path, allow_pickle=False) as data:
            if str(data["version"]) != version or str(data["checksum"]) != checksum:
                return None
            traj = np.asarray(data["trajectory"], float)
    except (OSError, ValueError, KeyError, EOFError):
        return None  # missing, truncated or not an npz: recompute
    if traj.shape != (SIM_STEPS, 3) or not np.all(np.isfinite(traj)):
        return None
    return traj


def _write_disk(path: Path, version: str, checksum: str, traj: np.ndarray) -> None:
    write_atomic(path, lambda f: np.savez(f, version=np.array(version), checksum=np.array(checksum), trajectory=traj),
                 fsync=False)


def reference_trajectory(scene: Scene, maps: SceneMaps | None = None, *,
                         cache_dir: str | os.PathLike | None = None) -> np.ndarray:
    """(41, 3) ego-frame poses of the PDM-Closed style reference of ``scene`` (read-only array).

    maps: the scene's metric tables (built with the default config when not given). cache_dir: on-disk
    cache directory (default: ``$NAVSCORE_CACHE`` if set, else no cache: the plan is computed).
    """
    maps = build_scene_maps(scene) if maps is None else maps
    directory = cache_dir if cache_dir is not None else os.environ.get("NAVSCORE_CACHE") or None
    path = version = checksum = None
    traj = None
    if directory is not None:
        version, checksum = _version(maps), scene_checksum(scene)
        path = _disk_path(Path(directory), checksum)
        traj = _read_disk(path, version, checksum)
    if traj is None:
        traj = plan_reference(scene, maps).trajectory.copy()
        if path is not None:
            _write_disk(path, version, checksum, traj)
    traj.setflags(write=False)
    return traj
