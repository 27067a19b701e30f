"""Scene cutting: 10 Hz logs -> NAVSIM scenes at 2 Hz, exactly as NAVSIM cuts OpenScene logs.

A scene's current frame is a 2 Hz frame (every 5th 10 Hz step) that has 3 earlier frames (history at
-1.5, -1.0, -0.5, 0 s) and 8 later ones (the 4 s human future at 0.5 s). Consecutive scenes are 0.5 s
apart; ``previous_token`` links to the scene one frame earlier in the same log. Agents are taken at the
9 future 2 Hz frames (0..4 s) and linearly interpolated to 41 steps, as NAVSIM's metric cache does
(objects exist between their first and last sighting; one seen in a single frame is held at all steps).
Map polygons are those whose bounding box meets the +-100 m square around the ego. A window whose ego
has no route (it left the corridor, or no route lane is in reach) is skipped and counted.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass

import numpy as np

from navscore_ros.core.geometry import global_to_local, rotate_vectors
from navscore_ros.core.scene import (
    SIM_STEPS,
    AgentTracks,
    AgentType,
    DrivingCommand,
    EgoStatus,
    MapLayers,
    MapPolygon,
    MapType,
    Scene,
    SceneValidationError,
    TrafficLight,
)

from .config import SceneCutConfig
from .road_map import FORWARD, RoadMap
from .simulate import LogStates
from .starts import StartPlan
from .traffic import Pedestrians, Statics

FRAME_STEPS = 5  # 10 Hz steps per 2 Hz frame
HISTORY_FRAMES = 3  # frames before the current one
FUTURE_FRAMES = 8


def scene_token(log_name: str, step: int) -> str:
    """Deterministic 16-hex token of the frame at ``step`` of a log (NAVSIM tokens are 16 hex chars)."""
    return hashlib.sha1(f"{log_name}/{step}".encode()).hexdigest()[:16]


@dataclass
class Log:
    """One simulated log: its map, objects and recorded states, plus identity."""

    name: str
    split: str
    seed: int
    start_us: int
    road_map: RoadMap
    states: LogStates
    statics: Statics
    peds: Pedestrians
    mover_types: np.ndarray
    mover_size: np.ndarray  # (N, 3) length, width, height
    track_ids: tuple[str, ...] = ()
    starts: StartPlan | None = None  # the log's near-standstill situations (None: an ordinary log)

    @property
    def n_steps(self) -> int:
        return len(self.states.times)

    def scene_steps(self) -> range:
        first = HISTORY_FRAMES * FRAME_STEPS
        last = self.n_steps - 1 - FUTURE_FRAMES * FRAME_STEPS
        return range(first, last + 1, FRAME_STEPS)


@dataclass
class CutReport:
    scenes: int = 0
    skipped_no_route: int = 0


def _interp_frames(frames: np.ndarray, valid_frames: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(A, 9, D) frame values + (A, 9) sightings -> (A, 41, D) linear interpolation and validity."""
    k = np.arange(SIM_STEPS)
    f0 = k // FRAME_STEPS
    f1 = np.minimum(f0 + 1, FUTURE_FRAMES)
    w = ((k % FRAME_STEPS) / FRAME_STEPS)[None, :, None]
    out = frames[:, f0] * (1 - w) + frames[:, f1] * w
    out = np.where((k % FRAME_STEPS == 0)[None, :, None], frames[:, f0], out)
    any_seen = valid_frames.any(axis=1)
    first = np.argmax(valid_frames, axis=1)
    last = FUTURE_FRAMES - np.argmax(valid_frames[:, ::-1], axis=1)
    valid = (k[None, :] >= first[:, None] * FRAME_STEPS) & (k[None, :] <= last[:, None] * FRAME_STEPS) & any_seen[:, None]
    single = valid_frames.sum(axis=1) == 1  # NAVSIM quirk: a one-frame object is inserted at every step
    if single.any():
        out[single] = frames[single, first[single]][:, None, :]
        valid[single] = True
    return out, valid


def _agents(log: Log, c: int, origin: np.ndarray, cfg: SceneCutConfig) -> AgentTracks:
    st = log.states
    steps = np.arange(c, c + SIM_STEPS)
    h0 = float(origin[2])
    # movers except the ego, then pedestrians, then statics
    xyh = np.concatenate([st.mover_xyh[1:, steps], st.ped_xyh[:, steps]], axis=0)
    vel = np.concatenate([st.mover_vel[1:, steps], st.ped_vel[:, steps]], axis=0)
    valid = np.concatenate([st.mover_valid[1:, steps], np.ones((len(st.ped_xyh), SIM_STEPS), bool)], axis=0)
    local = global_to_local(xyh, origin)
    local[..., 2] = np.unwrap(local[..., 2], axis=1)
    lvel = rotate_vectors(vel, -h0)
    dyn = np.concatenate([local, lvel], axis=-1)  # (A, 41, 5)
    if cfg.agents_from_2hz:
        dyn, valid = _interp_frames(dyn[:, ::FRAME_STEPS], valid[:, ::FRAME_STEPS])
    s = log.statics
    s_local = global_to_local(np.stack([s.x, s.y, s.heading], axis=1), origin)
    s_states = np.concatenate([np.repeat(s_local[:, None, :], SIM_STEPS, axis=1), np.zeros((len(s.x), SIM_STEPS, 2))], -1)
    states = np.concatenate([dyn, s_states], axis=0)
    valid = np.concatenate([valid, np.ones((len(s.x), SIM_STEPS), bool)], axis=0)
    n_mov, n_ped = len(st.mover_xyh) - 1, len(st.ped_xyh)
    types = np.concatenate([log.mover_types[1:], np.full(n_ped, int(AgentType.PEDESTRIAN)), s.kind]).astype(np.int64)
    size = np.concatenate([log.mover_size[1:], np.tile([[0.6, 0.6, 1.75]], (n_ped, 1)),
                           np.stack([s.length, s.width, s.height], 1)], axis=0)
    near = np.any(valid & (np.hypot(states[..., 0], states[..., 1]) < cfg.agent_radius_m), axis=1)
    ids = np.asarray(log.track_ids)
    assert len(ids) == n_mov + n_ped + len(s.x)
    keep = np.flatnonzero(near)
    return AgentTracks(tuple(ids[keep].tolist()), types[keep], size[keep, 0], size[keep, 1], size[keep, 2],
                       states[keep], valid[keep])


def _map_layers(log: Log, c: int, origin: np.ndarray, cfg: SceneCutConfig) -> MapLayers | None:
    m = log.road_map
    st = log.states
    R = cfg.map_radius_m
    x0, y0 = float(origin[0]), float(origin[1])
    polys, route = [], []
    for p in m.polygons:
        bx0, by0, bx1, by1 = p.bbox
        if bx1 < x0 - R or bx0 > x0 + R or by1 < y0 - R or by0 > y0 + R:
            continue
        ring = global_to_local(p.ring, origin)
        polys.append(MapPolygon(p.id, p.type, ring, speed_limit=p.speed_limit))
        if p.on_route and p.type in (MapType.LANE, MapType.LANE_CONNECTOR):
            route.append(p.id)
    s_ego = float(st.mover_s[0, c])
    if not route or not (0.0 <= s_ego < m.corridor.length - 5.0):
        return None
    # route centerline: the lane holding the rear axle (the connector in use inside a junction)
    region = int(m.region(np.array([s_ego]))[0])
    if region % 2 == 0:
        road, k = region // 2, m.lane_index_at(FORWARD, region // 2, float(st.mover_l[0, c]))
    else:
        road, k = int(st.mover_road[0, c]), int(st.mover_lane[0, c])
    if k < 0:
        return None
    s_grid = np.arange(max(s_ego - cfg.centerline_behind_m, 0.0), min(s_ego + cfg.centerline_ahead_m, m.corridor.length), 1.0)
    l_grid = m.track_offsets(s_grid, road, k)
    cx, cy = m.corridor.to_global(s_grid, l_grid)
    centerline = global_to_local(np.stack([cx, cy], axis=1), origin)
    # lights: 2 Hz frame status held for 5 steps (NAVSIM), on every connector in the crop
    frame_t = st.times[c] + np.arange(FUTURE_FRAMES + 1) * FRAME_STEPS * 0.1
    present = {p.id for p in polys}
    lights = []
    for jn in m.junctions:
        ids = m.route_connector_ids.get(jn.index, []) + m.oncoming_connector_ids.get(jn.index, [])
        ids = [i for i in ids if i in present]
        if not ids:
            continue
        red_frames = np.array([m.phases(np.array([jn.index]), float(t))[0] == 2 for t in frame_t])
        red = red_frames[np.minimum(np.arange(SIM_STEPS) // FRAME_STEPS, FUTURE_FRAMES)]
        lights += [TrafficLight(i, red) for i in ids]
    return MapLayers(tuple(polys), frozenset(route), centerline, tuple(lights))


def _command(log: Log, c: int) -> DrivingCommand:
    m = log.road_map
    s = float(log.states.mover_s[0, c])
    v = float(np.hypot(*log.states.mover_vel[0, c]))
    reach = max(20.0, 3.0 * v)
    for jn in m.junctions:
        if jn.s1 >= s and jn.s0 <= s + reach:
            if jn.turn:
                return DrivingCommand.LEFT if jn.turn > 0 else DrivingCommand.RIGHT
    return DrivingCommand.STRAIGHT


def cut_scene(log: Log, c: int, previous_token: str, cfg: SceneCutConfig) -> Scene | None:
    """The scene whose current frame is 10 Hz step ``c`` of ``log``; None when the window has no route."""
    st = log.states
    token = scene_token(log.name, c)
    origin = st.mover_xyh[0, c].copy()
    origin[2] = float(np.arctan2(np.sin(origin[2]), np.cos(origin[2])))
    layers = _map_layers(log, c, origin, cfg)
    if layers is None:
        return None
    hist = np.arange(c - HISTORY_FRAMES * FRAME_STEPS, c + 1, FRAME_STEPS)
    fut = np.arange(c + FRAME_STEPS, c + FUTURE_FRAMES * FRAME_STEPS + 1, FRAME_STEPS)
    h_poses = global_to_local(st.mover_xyh[0, hist], origin)
    h_poses[-1] = 0.0
    own_h = st.mover_xyh[0, hist, 2]
    h_vel = np.stack([rotate_vectors(st.mover_vel[0, i], -own_h[n]) for n, i in enumerate(hist)])
    h_acc = np.stack([rotate_vectors(st.mover_acc[0, i], -own_h[n]) for n, i in enumerate(hist)])
    ego = EgoStatus(h_vel[-1], h_acc[-1], _command(log, c), (hist - c) * 0.1, h_poses, h_vel, h_acc)
    human = global_to_local(st.mover_xyh[0, fut], origin)
    try:
        return Scene(token=token, log_name=log.name, ego=ego, agents=_agents(log, c, origin, cfg), map=layers,
                     human_trajectory=human, previous_token=previous_token, split=log.split,
                     timestamp_us=log.start_us + int(round(st.times[c] * 1e6)), ego_pose_global=origin,
                     map_name=f"procedural/{log.name}")
    except SceneValidationError as exc:
        raise SceneValidationError(exc.token, exc.field, f"{exc.problem} (log {log.name!r}, 10 Hz step {c})") from None


def cut_scenes(log: Log, cfg: SceneCutConfig, report: CutReport | None = None):
    """Yield the log's scenes in time order; windows without a route are skipped and counted in ``report``."""
    report = report if report is not None else CutReport()
    previous = ""
    for c in log.scene_steps():
        scene = cut_scene(log, c, previous, cfg)
        if scene is None:
            report.skipped_no_route += 1
            previous = ""
            continue
        report.scenes += 1
        previous = scene.token
        yield scene
