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
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import shapely
from scipy.spatial import cKDTree

from navscore_ros.core import sim
from navscore_ros.core.geometry import Polyline
from navscore_ros.core.metric import SceneMaps, build_scene_maps, pdm_closed_scores
from navscore_ros.core.scene import SIM_DT, SIM_STEPS, Scene, is_agent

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


def _corridor_occupancy(path: _Path, obs: _Obstacles, half_width: float) -> tuple[np.ndarray, np.ndarray]:
    """occupied (T, K) and the lowest along-path speed of what occupies each sample (T, K; +inf if free)."""
    t_count, k_count = len(obs.centers), len(path.s)
    occupied = np.zeros((t_count, k_count), bool)
    lead_speed = np.full((t_count, k_count), np.inf)
    normal = np.stack([-np.sin(path.heading), np.cos(path.heading)], axis=-1)  # (K, 2)
    lateral = np.linspace(-half_width, half_width, CORRIDOR_SAMPLES)
    pts = path.xy[:, None, :] + lateral[None, :, None] * normal[:, None, :]  # (K, L, 2)
    if obs.centers.shape[1]:
        # each obstacle at each update time is only tested against the path samples around the sample
        # nearest to its centre (a window covering its half diagonal plus the corridor half width)
        reach = np.hypot(obs.half_length, obs.half_width) + half_width  # (A,)
        dist, nearest = cKDTree(path.xy).query(obs.centers)  # (T, A) each
        near = dist <= (reach + PATH_STEP)[None]
        t_idx, a_idx = np.nonzero(near)
        if len(t_idx):
            w = int(np.ceil(reach.max() / PATH_STEP)) + 1
            k_idx = np.clip(nearest[t_idx, a_idx][:, None] + np.arange(-w, w + 1)[None], 0, k_count - 1)  # (H, W)
            c, s = np.cos(obs.heading[a_idx]), np.sin(obs.heading[a_idx])
            rel = pts[k_idx] - obs.centers[t_idx, a_idx][:, None, None, :]  # (H, W, L, 2)
            lon = rel[..., 0] * c[:, None, None] + rel[..., 1] * s[:, None, None]
            lat = rel[..., 1] * c[:, None, None] - rel[..., 0] * s[:, None, None]
            inside = ((np.abs(lon) <= obs.half_length[a_idx][:, None, None])
                      & (np.abs(lat) <= obs.half_width[a_idx][:, None, None])).any(axis=-1)  # (H, W)
            tangent = np.stack([np.cos(path.heading), np.sin(path.heading)], axis=-1)  # (K, 2)
            along = (obs.velocity[a_idx][:, None, :] * tangent[k_idx]).sum(-1)  # (H, W)
            hit_h, hit_w = np.nonzero(inside)
            rows, cols = t_idx[hit_h], k_idx[hit_h, hit_w]
            occupied[rows, cols] = True
            np.minimum.at(lead_speed, (rows, cols), along[hit_h, hit_w])
    for light in obs.red_lights:
        hit = shapely.contains_xy(light, pts[..., 0], pts[..., 1]).any(axis=-1)  # (K,)
        occupied |= hit[None]
        lead_speed = np.where(hit[None], np.minimum(lead_speed, 0.0), lead_speed)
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
    """(T, K + 1): index of the first occupied sample at or after each sample (K when none)."""
    t_count, k_count = occupied.shape
    idx = np.where(occupied, np.arange(k_count)[None], k_count)
    nxt = np.minimum.accumulate(idx[:, ::-1], axis=1)[:, ::-1]
    return np.concatenate([nxt, np.full((t_count, 1), k_count)], axis=1)


def _idm_unroll(paths: list[_Path], occupancy: list[tuple[np.ndarray, np.ndarray]], v0: float,
                targets: np.ndarray) -> np.ndarray:
    """Progress (P, 41) of each proposal along its path; proposals are path-major over ``targets``."""
    n_paths, n_speeds = len(paths), len(targets)
    p_count = n_paths * n_speeds
    path_of = np.repeat(np.arange(n_paths), n_speeds)
    target = np.tile(targets, n_paths)
    front = sim.PACIFICA.front_length
    k_count = len(paths[0].s)
    path_s = np.stack([np.append(p.s, np.inf) for p in paths])  # (paths, K + 1)
    next_hit = np.stack([_next_occupied(occ) for occ, _ in occupancy])  # (paths, T, K + 1)
    speed = np.stack([np.concatenate([spd, np.zeros((len(spd), 1))], axis=1) for _, spd in occupancy])
    progress = np.zeros((p_count, SIM_STEPS))
    v = np.full(p_count, max(v0, 0.0))
    s = np.zeros(p_count)
    lead_s = np.full(p_count, np.inf)
    lead_v = np.zeros(p_count)
    two_sqrt_ab = 2.0 * np.sqrt(IDM_ACCEL_MAX * IDM_DECEL_MAX)
    for n in range(SIM_STEPS - 1):
        if n % LEAD_UPDATE_STEPS == 0:
            t_idx = n // LEAD_UPDATE_STEPS
            bumper = s + front
            k0 = np.empty(p_count, np.int64)
            for j in range(n_paths):  # one searchsorted per path, over its 5 policies
                rows = path_of == j
                k0[rows] = np.minimum(np.searchsorted(path_s[j, :k_count], bumper[rows]), k_count)
            k = next_hit[path_of, t_idx, k0]
            ahead = path_s[path_of, k] - bumper
            found = (k < k_count) & (ahead <= OBSTACLE_RADIUS)
            lead_s = np.where(found, path_s[path_of, k], np.inf)
            lead_v = np.where(found, speed[path_of, t_idx, k], 0.0)
        found = np.isfinite(lead_s)
        gap = np.maximum(np.where(found, lead_s - (s + front), 1.0), 1e-3)
        s_star = np.maximum(IDM_MIN_GAP + v * IDM_HEADWAY + v * (v - lead_v) / two_sqrt_ab, 0.0)
        interaction = np.where(found, (s_star / gap) ** 2, 0.0)
        accel = IDM_ACCEL_MAX * (1.0 - (v / target) ** IDM_EXPONENT - interaction)
        accel = np.clip(accel, -IDM_DECEL_MAX, IDM_ACCEL_MAX)
        s = s + v * SIM_DT
        v = np.maximum(v + accel * SIM_DT, 0.0)
        progress[:, n + 1] = s
    return progress


def plan_reference(scene: Scene, maps: SceneMaps | None = None) -> ReferencePlan:
    """Generate, simulate and score the 15 proposals of ``scene`` (``maps``: its metric tables, built
    with the default config when not given; the proposals are scored with ``maps.config``)."""
    maps = build_scene_maps(scene) if maps is None else maps
    limit = _speed_limit(scene, maps)
    targets = np.array(SPEED_FRACTIONS) * limit
    v0 = float(scene.ego.velocity[0])
    length_ahead = OBSTACLE_RADIUS + 4.0 * (max(v0, limit) + IDM_ACCEL_MAX * 4.0) + 20.0
    base = _base_path(scene.map.centerline, length_ahead)
    paths = [_offset_path(base, off) for off in LATERAL_OFFSETS]
    obstacles = _obstacles(scene, maps)
    occupancy = [_corridor_occupancy(p, obstacles, sim.PACIFICA.half_width) for p in paths]
    progress = _idm_unroll(paths, occupancy, v0, targets)
    path_of = np.repeat(np.arange(len(paths)), len(targets))
    proposals = np.stack([paths[path_of[i]].pose_at(progress[i]) for i in range(len(progress))])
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
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp.npz")
    try:
        with os.fdopen(fd, "wb") as f:
            np.savez(f, version=np.array(version), checksum=np.array(checksum), trajectory=traj)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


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
