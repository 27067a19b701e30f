"""Vectorised scene featurisation: a batch of Scenes -> fixed-size, padded + masked numpy arrays.

This is the planners' "perception": what a camera/LiDAR backbone would give a real planner, read here
from the scene model instead. A planner sees the scene **at t0 only** (agents' current boxes, not their
futures), like a real planner does.

Per scene (all positions in the ego frame at t0, divided by ``pos_scale``; speeds by ``vel_scale``):

- **ego** (1 token): velocity, acceleration, one-hot driving command, and the history (poses as
  x, y, cos h, sin h plus velocities) resampled onto ``HISTORY_TIMES`` (held at the ends when shorter).
- **agents** (``max_agents`` tokens): the nearest objects valid at t0 (all object classes), each
  x, y, cos h, sin h, vx, vy, length, width, distance and a one-hot class; padded and masked.
- **map polygons** (``max_polygons`` tokens): the polygons nearest to the ego (edge distance), each
  exterior resampled to ``polygon_points`` points evenly spaced along its perimeter, a one-hot layer,
  an on-route flag and a red-light flag (the lane connector's light is red at t0); padded and masked.
- **route** (1 token): the route centerline resampled at ``centerline_points`` points from
  ``centerline_back`` m behind the ego's projection to ``centerline_ahead`` m ahead (held at the ends).

Token order in the encoder output: ego, route, agents, polygons (``num_tokens`` = 2 + K + P).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from navscore_ros.core.geometry import Polyline
from navscore_ros.core.scene import AgentType, DrivingCommand, MapType, Scene

HISTORY_TIMES = np.array([-1.5, -1.0, -0.5, 0.0])
NUM_AGENT_TYPES = len(AgentType)
NUM_MAP_TYPES = len(MapType)
NUM_COMMANDS = len(DrivingCommand)


@dataclass(frozen=True)
class FeatureSpec:
    """Sizes and scales of the featurisation (stored in every checkpoint)."""

    max_agents: int = 16
    max_polygons: int = 24
    polygon_points: int = 16
    centerline_points: int = 20
    centerline_back: float = 10.0
    centerline_ahead: float = 80.0
    pos_scale: float = 20.0
    vel_scale: float = 10.0

    @property
    def ego_dim(self) -> int:
        return 2 + 2 + NUM_COMMANDS + len(HISTORY_TIMES) * 6

    @property
    def agent_dim(self) -> int:
        return 9 + NUM_AGENT_TYPES

    @property
    def polygon_dim(self) -> int:
        return 2 * self.polygon_points + NUM_MAP_TYPES + 2

    @property
    def route_dim(self) -> int:
        return 2 * self.centerline_points

    @property
    def num_tokens(self) -> int:
        return 2 + self.max_agents + self.max_polygons


@dataclass(frozen=True)
class SceneFeatures:
    """A batch of featurised scenes (B = batch size), float32 arrays, masks True where a token is real."""

    ego: np.ndarray  # (B, ego_dim)
    route: np.ndarray  # (B, route_dim)
    agents: np.ndarray  # (B, K, agent_dim)
    agents_mask: np.ndarray  # (B, K) bool
    polygons: np.ndarray  # (B, P, polygon_dim)
    polygons_mask: np.ndarray  # (B, P) bool
    route_rollout: np.ndarray  # (B, 8, 3) [m, rad]: constant speed along the route (an anchor frame)

    def __len__(self) -> int:
        return len(self.ego)

    def take(self, index) -> SceneFeatures:
        """Rows ``index`` (an int array or slice) of every array."""
        return SceneFeatures(*(getattr(self, f)[index] for f in self.__dataclass_fields__))

    @staticmethod
    def concatenate(parts: Sequence[SceneFeatures]) -> SceneFeatures:
        return SceneFeatures(*(np.concatenate([getattr(p, f) for p in parts]) for f in SceneFeatures.__dataclass_fields__))

    def arrays(self) -> dict[str, np.ndarray]:
        return {f: getattr(self, f) for f in self.__dataclass_fields__}


TRAJ_TIMES = np.arange(1, 9) * 0.5  # s, the 8 trajectory poses


def anchor_frame_poses(feats: SceneFeatures, spec: FeatureSpec, anchor_frame: str) -> np.ndarray:
    """The poses (B, 8, 3) anchors are expressed relative to (see ``PlannerConfig.anchor_frame``)."""
    out = np.zeros((len(feats), len(TRAJ_TIMES), 3))
    if anchor_frame == "route":
        out[:] = feats.route_rollout
    elif anchor_frame == "constant_velocity":
        out[..., :2] = feats.ego[:, None, 0:2].astype(np.float64) * spec.vel_scale * TRAJ_TIMES[None, :, None]
    elif anchor_frame != "ego":
        raise ValueError(f"unknown anchor_frame {anchor_frame!r}: expected 'route', 'constant_velocity' or 'ego'")
    return out


def to_local(frame: np.ndarray, poses: np.ndarray) -> np.ndarray:
    """Poses (..., 8, 3) expressed in the local frames of ``frame`` (..., 8, 3), pose by pose."""
    c, s = np.cos(frame[..., 2]), np.sin(frame[..., 2])
    dx, dy = poses[..., 0] - frame[..., 0], poses[..., 1] - frame[..., 1]
    return np.stack([c * dx + s * dy, -s * dx + c * dy, poses[..., 2] - frame[..., 2]], axis=-1)


def _interp_columns(x_new: np.ndarray, x: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Linear interpolation of every column of ``values`` (len(x), C) at ``x_new`` (held at the ends)."""
    return np.stack([np.interp(x_new, x, values[:, c]) for c in range(values.shape[1])], axis=1)


def _ego_features(scene: Scene, spec: FeatureSpec) -> np.ndarray:
    ego = scene.ego
    command = np.zeros(NUM_COMMANDS)
    command[int(ego.driving_command)] = 1.0
    if len(ego.history_times) >= 1:
        poses = ego.history_poses
        cols = np.concatenate([poses[:, :2] / spec.pos_scale, np.cos(poses[:, 2:3]), np.sin(poses[:, 2:3]),
                               ego.history_velocities / spec.vel_scale], axis=1)
        if len(ego.history_times) == 1:
            hist = np.repeat(cols, len(HISTORY_TIMES), axis=0)
        else:
            hist = _interp_columns(HISTORY_TIMES, ego.history_times, cols)
    else:  # no logged past: a constant-velocity guess from the current state
        back = HISTORY_TIMES[:, None] * ego.velocity[None, :]
        hist = np.concatenate([back / spec.pos_scale, np.ones((len(HISTORY_TIMES), 1)),
                               np.zeros((len(HISTORY_TIMES), 1)),
                               np.repeat(ego.velocity[None] / spec.vel_scale, len(HISTORY_TIMES), axis=0)], axis=1)
    return np.concatenate([ego.velocity / spec.vel_scale, ego.acceleration / spec.vel_scale, command, hist.ravel()])


def _agent_features(scene: Scene, spec: FeatureSpec) -> tuple[np.ndarray, np.ndarray]:
    out = np.zeros((spec.max_agents, spec.agent_dim))
    mask = np.zeros(spec.max_agents, bool)
    agents = scene.agents
    if len(agents) == 0:
        return out, mask
    present = np.flatnonzero(agents.valid[:, 0])
    now = agents.states[present, 0]  # (A, 5)
    dist = np.hypot(now[:, 0], now[:, 1])
    order = np.argsort(dist, kind="stable")[: spec.max_agents]
    idx, now, dist = present[order], now[order], dist[order]
    k = len(idx)
    out[:k, 0:2] = now[:, :2] / spec.pos_scale
    out[:k, 2] = np.cos(now[:, 2])
    out[:k, 3] = np.sin(now[:, 2])
    out[:k, 4:6] = now[:, 3:5] / spec.vel_scale
    out[:k, 6] = agents.length[idx] / 5.0
    out[:k, 7] = agents.width[idx] / 5.0
    out[:k, 8] = dist / spec.pos_scale
    out[np.arange(k), 9 + agents.types[idx]] = 1.0
    mask[:k] = True
    return out, mask


def _resample_closed(ring: np.ndarray, n: int) -> np.ndarray:
    """``n`` points evenly spaced along the closed ring's perimeter, starting at its first vertex."""
    closed = np.vstack([ring, ring[:1]])
    seg = np.hypot(*np.diff(closed, axis=0).T)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    if s[-1] <= 0:
        return np.repeat(ring[:1], n, axis=0)
    t = np.linspace(0.0, s[-1], n, endpoint=False)
    return np.stack([np.interp(t, s, closed[:, 0]), np.interp(t, s, closed[:, 1])], axis=1)


def _polygon_distances(rings: list[np.ndarray]) -> np.ndarray:
    """Distance from the ego origin to each ring's boundary (0 when the origin is inside), vectorised."""
    starts = np.cumsum([0] + [len(r) for r in rings[:-1]])
    a = np.concatenate(rings)
    b = np.concatenate([np.roll(r, -1, axis=0) for r in rings])
    ab = b - a
    t = np.clip(-(a * ab).sum(1) / np.maximum((ab * ab).sum(1), 1e-12), 0.0, 1.0)
    seg_dist = np.hypot(*(a + t[:, None] * ab).T)
    dist = np.minimum.reduceat(seg_dist, starts)
    # even-odd rule: a horizontal ray from the origin crossing the edges an odd number of times -> inside
    crosses = ((a[:, 1] > 0) != (b[:, 1] > 0)) & (
        a[:, 0] + (0.0 - a[:, 1]) * ab[:, 0] / np.where(ab[:, 1] == 0, 1e-12, ab[:, 1]) > 0)
    inside = np.add.reduceat(crosses.astype(np.int64), starts) % 2 == 1
    return np.where(inside, 0.0, dist)


def _polygon_features(scene: Scene, spec: FeatureSpec) -> tuple[np.ndarray, np.ndarray]:
    out = np.zeros((spec.max_polygons, spec.polygon_dim))
    mask = np.zeros(spec.max_polygons, bool)
    polys = scene.map.polygons
    if not polys:
        return out, mask
    dist = _polygon_distances([p.exterior for p in polys])
    order = np.argsort(dist, kind="stable")[: spec.max_polygons]
    red_now = {t.lane_connector_id for t in scene.map.traffic_lights if bool(t.red[0])}
    route = scene.map.route_lane_ids
    npts = spec.polygon_points
    for row, i in enumerate(order):
        poly = polys[i]
        out[row, : 2 * npts] = (_resample_closed(poly.exterior, npts) / spec.pos_scale).ravel()
        out[row, 2 * npts + int(poly.type)] = 1.0
        out[row, 2 * npts + NUM_MAP_TYPES] = float(poly.id in route)
        out[row, 2 * npts + NUM_MAP_TYPES + 1] = float(poly.id in red_now)
    mask[: len(order)] = True
    return out, mask


def _project_on_route(line: np.ndarray) -> tuple[np.ndarray, float, float]:
    """Arc lengths (M,) of the centerline vertices, the ego's arc length on it and signed lateral offset."""
    polyline = Polyline.build(line)
    ego = polyline.project(np.zeros((1, 2)))
    k, foot = int(ego.segment[0]), ego.foot[0]
    # ego (the origin) relative to the foot point: positive = left of the driving direction
    tx, ty = polyline.direction[k] / polyline.length[k]
    lateral = float(tx * -foot[1] - ty * -foot[0])
    return polyline.vertex_measures(), float(ego.arc_length[0]), lateral


def _along(line: np.ndarray, s: np.ndarray, s_new: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Points (len(s_new), 2) and tangent headings at arc lengths ``s_new``, extrapolated past the ends."""
    seg = np.diff(line, axis=0)
    heading = np.unwrap(np.arctan2(seg[:, 1], seg[:, 0]))
    k = np.clip(np.searchsorted(s, s_new, side="right") - 1, 0, len(seg) - 1)
    u = (s_new - s[k])[:, None]
    direction = np.stack([np.cos(heading[k]), np.sin(heading[k])], axis=1)
    return line[k] + u * direction, heading[k]


def _route_features(scene: Scene, spec: FeatureSpec) -> tuple[np.ndarray, np.ndarray]:
    """The route token and the route rollout (8, 3): constant speed along the centerline from the ego's
    projection, starting at the ego's lateral offset and merging onto the centerline linearly over 4 s."""
    line = scene.map.centerline
    s, s_ego, lateral = _project_on_route(line)
    s_new = s_ego + np.linspace(-spec.centerline_back, spec.centerline_ahead, spec.centerline_points)
    pts = np.stack([np.interp(s_new, s, line[:, 0]), np.interp(s_new, s, line[:, 1])], axis=1)
    speed = float(np.hypot(*scene.ego.velocity))
    xy, heading = _along(line, s, s_ego + speed * TRAJ_TIMES)
    offset = lateral * (1.0 - TRAJ_TIMES / TRAJ_TIMES[-1])
    xy = xy + offset[:, None] * np.stack([-np.sin(heading), np.cos(heading)], axis=1)
    rollout = np.concatenate([xy, heading[:, None]], axis=1)
    return (pts / spec.pos_scale).ravel(), rollout


def featurize(scenes: Sequence[Scene], spec: FeatureSpec = FeatureSpec()) -> SceneFeatures:
    """Featurise a batch of scenes into padded float32 arrays (see the module docstring)."""
    if len(scenes) == 0:
        raise ValueError("featurize: empty batch of scenes")
    ego, route, agents, amask, polys, pmask, rollout = [], [], [], [], [], [], []
    for scene in scenes:
        ego.append(_ego_features(scene, spec))
        r, roll = _route_features(scene, spec)
        route.append(r)
        rollout.append(roll)
        a, am = _agent_features(scene, spec)
        p, pm = _polygon_features(scene, spec)
        agents.append(a)
        amask.append(am)
        polys.append(p)
        pmask.append(pm)
    f32 = np.float32
    feats = SceneFeatures(np.asarray(ego, f32), np.asarray(route, f32), np.asarray(agents, f32),
                          np.asarray(amask, bool), np.asarray(polys, f32), np.asarray(pmask, bool),
                          np.asarray(rollout, f32))
    bad = ~np.isfinite(feats.ego).all(1) | ~np.isfinite(feats.route).all(1) \
        | ~np.isfinite(feats.agents).all((1, 2)) | ~np.isfinite(feats.polygons).all((1, 2)) \
        | ~np.isfinite(feats.route_rollout).all((1, 2))
    if bad.any():
        raise ValueError(f"featurize: scene {scenes[int(np.argmax(bad))].token!r} gives non-finite features")
    return feats
