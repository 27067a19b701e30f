"""The scene model: what one NAVSIM-style scene holds, as validated numpy dataclasses.

Frame: everything geometric is in the **ego frame at t0** (origin at the ego rear axle, x forward,
y left, heading counter-clockwise, metres, radians, seconds, m/s). ``Scene.ego_pose_global`` keeps the
map-frame pose of that origin so scenes can be placed back on a map (rendering, import checks).

Time grids (NAVSIM's, see ``spec/epdms_navsim.md`` §1, §3, §6.2):
- trajectories: 8 poses at t = 0.5, 1.0, ..., 4.0 s (``TRAJ_STEPS`` x 3);
- agents and traffic lights: 41 steps at 10 Hz, t = 0.0 .. 4.0 s (``SIM_STEPS``);
- ego history: logged states at t = -1.5, -1.0, -0.5, 0.0 s (any >= 2 increasing times <= 0).

Every constructor validates shapes, finiteness and units and raises :class:`SceneValidationError`
naming the scene token and the field. Physical bounds (one set, shared by bags, services and the CLI):
ego-frame coordinates within ``MAX_COORD`` (2 km), headings within ``MAX_HEADING`` (|h| <= 100 rad; not
normalised), speeds up to ``MAX_SPEED`` (70 m/s), accelerations up to ``MAX_ACCEL`` (100 m/s^2), the
global pose within ``MAX_GLOBAL_COORD`` (1e8 m) and ``MAX_HEADING``. The ROS messages in ``msg_defs/`` mirror these classes field by
field; the wire mapping (``navscore_ros.wire.mapping``) converts between the two, for the rclpy nodes and the bags alike.
"""

from __future__ import annotations

import hashlib
import re
from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np

TRAJ_STEPS = 8  # poses per trajectory
TRAJ_DT = 0.5  # s between trajectory poses
SIM_STEPS = 41  # 10 Hz states over 4 s, t0 included
SIM_DT = 0.1  # s
MAX_SPEED = 70.0  # m/s: anything faster is a unit error (km/h, mph) rather than driving
MAX_COORD = 2000.0  # m from the ego: ego-frame coordinates beyond this are a frame error
MAX_HEADING = 100.0  # rad: a heading is an angle, taken as given (not normalised); |h| <= 100 (16 turns
#                      of unwrapped heading) or it is a unit or frame error (degrees, garbage, 1e300)
MAX_ACCEL = 100.0  # m/s^2 (about 10 g): any larger acceleration is a unit error rather than driving
MAX_GLOBAL_COORD = 1e8  # m: map-frame coordinates of ego_pose_global (UTM-like values are ~1e6)


class SceneValidationError(ValueError):
    """A scene, pool or trajectory failed validation; the message names the scene token and the field."""

    def __init__(self, token: str, field_name: str, problem: str):
        self.token = token
        self.field = field_name
        self.problem = problem
        super().__init__(f"scene {token!r}: field {field_name!r}: {problem}")


class AgentType(IntEnum):
    """Object classes, as in OpenScene's ``gt_names``. The first three are NAVSIM's AGENT_TYPES."""

    VEHICLE = 0
    PEDESTRIAN = 1
    BICYCLE = 2
    TRAFFIC_CONE = 3
    BARRIER = 4
    CZONE_SIGN = 5
    GENERIC_OBJECT = 6

    @property
    def is_agent(self) -> bool:
        """Vehicles, pedestrians and bicycles are nuPlan Agents; the rest are static objects."""
        return self <= AgentType.BICYCLE


def is_agent(types: np.ndarray) -> np.ndarray:
    """:attr:`AgentType.is_agent` of an array of type values (vehicles, pedestrians and bicycles)."""
    return np.asarray(types) <= AgentType.BICYCLE


class MapType(IntEnum):
    """Map polygon layers (nuPlan). ROADBLOCK_CONNECTOR is accepted and dropped by the metric, as in NAVSIM."""

    ROADBLOCK = 0
    LANE = 1
    LANE_CONNECTOR = 2
    INTERSECTION = 3
    CARPARK_AREA = 4
    ROADBLOCK_CONNECTOR = 5

    @property
    def is_drivable(self) -> bool:
        """Layers whose polygons count as drivable for DAC (lanes and lane connectors do not)."""
        return self in (MapType.ROADBLOCK, MapType.INTERSECTION, MapType.CARPARK_AREA)


class DrivingCommand(IntEnum):
    """NAVSIM's one-hot driving command, as an index."""

    LEFT = 0
    STRAIGHT = 1
    RIGHT = 2
    UNKNOWN = 3


def _array(token: str, name: str, value, shape: tuple, dtype=np.float64, finite: bool = True) -> np.ndarray:
    """Coerce ``value`` to an array of ``shape`` (-1 = any length) and check it, or raise."""
    try:
        arr = np.asarray(value, dtype=dtype)
    except (TypeError, ValueError) as exc:
        raise SceneValidationError(token, name, f"cannot be read as {np.dtype(dtype).name}: {exc}") from None
    if arr.ndim != len(shape) or any(want not in (-1, got) for want, got in zip(shape, arr.shape, strict=True)):
        want = "(" + ", ".join("N" if s == -1 else str(s) for s in shape) + ")"
        raise SceneValidationError(token, name, f"shape {arr.shape}, expected {want}")
    if finite and arr.dtype.kind == "f" and not np.all(np.isfinite(arr)):
        bad = np.argwhere(~np.isfinite(arr))[0]
        raise SceneValidationError(token, name, f"non-finite value at index {tuple(int(i) for i in bad)}")
    return arr


def _check_coords(token: str, name: str, arr: np.ndarray) -> None:
    if arr.size and np.abs(arr[..., :2]).max() > MAX_COORD:
        raise SceneValidationError(
            token, name, f"coordinate {np.abs(arr[..., :2]).max():.3g} m from the ego: not in the ego frame?"
        )


def check_bound(token: str, name: str, values: np.ndarray, bound: float, what: str, unit: str) -> None:
    """SceneValidationError naming ``name``, the index and the value unless every ``|values| <= bound``."""
    arr = np.abs(np.asarray(values, np.float64))
    if arr.size and arr.max() > bound:
        at = tuple(int(i) for i in np.unravel_index(int(np.argmax(arr)), arr.shape))
        raise SceneValidationError(token, name, f"{what} {np.asarray(values, np.float64)[at]:.3g} {unit} at index "
                                                f"{at} is beyond the physical bound {bound:g} {unit}")


def _check_poses(token: str, name: str, poses: np.ndarray) -> None:
    """Ego-frame (..., 3) poses: x, y within MAX_COORD, heading within MAX_HEADING."""
    _check_coords(token, name, poses)
    check_bound(token, name, poses[..., 2], MAX_HEADING, "heading", "rad")


@dataclass(frozen=True)
class EgoStatus:
    """The ego at t0 (its pose is the frame origin) and its logged past.

    velocity, acceleration: (vx, vy), (ax, ay) in the ego frame [m/s, m/s^2].
    history_times: (H,) seconds, increasing, the last one 0.0 (NAVSIM: -1.5, -1.0, -0.5, 0.0).
    history_poses: (H, 3) rear-axle poses in the ego frame at t0; the last row is (0, 0, 0).
    history_velocities, history_accelerations: (H, 2) in each state's own ego frame.
    """

    velocity: np.ndarray
    acceleration: np.ndarray
    driving_command: DrivingCommand = DrivingCommand.STRAIGHT
    history_times: np.ndarray = field(default_factory=lambda: np.zeros(0))
    history_poses: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    history_velocities: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    history_accelerations: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))

    def validated(self, token: str) -> EgoStatus:
        vel = _array(token, "ego.velocity", self.velocity, (2,))
        acc = _array(token, "ego.acceleration", self.acceleration, (2,))
        if np.hypot(*vel) > MAX_SPEED:
            raise SceneValidationError(token, "ego.velocity", f"speed {np.hypot(*vel):.3g} m/s exceeds {MAX_SPEED}")
        check_bound(token, "ego.acceleration", acc, MAX_ACCEL, "acceleration", "m/s^2")
        times = _array(token, "ego.history_times", self.history_times, (-1,))
        h = len(times)
        poses = _array(token, "ego.history_poses", self.history_poses, (h, 3))
        hvel = _array(token, "ego.history_velocities", self.history_velocities, (h, 2))
        hacc = _array(token, "ego.history_accelerations", self.history_accelerations, (h, 2))
        if h:
            if np.any(np.diff(times) <= 0) or times[-1] > 1e-9:
                raise SceneValidationError(token, "ego.history_times", f"must increase and end at <= 0, got {times}")
            _check_poses(token, "ego.history_poses", poses)
            check_bound(token, "ego.history_velocities", hvel, MAX_SPEED, "velocity", "m/s")
            check_bound(token, "ego.history_accelerations", hacc, MAX_ACCEL, "acceleration", "m/s^2")
        try:
            cmd = DrivingCommand(int(self.driving_command))
        except ValueError:
            raise SceneValidationError(token, "ego.driving_command", f"unknown command {self.driving_command!r}") from None
        return EgoStatus(vel, acc, cmd, times, poses, hvel, hacc)


@dataclass(frozen=True)
class AgentTracks:
    """All other objects, batched over A tracks.

    ids: (A,) track tokens; types: (A,) AgentType values; length, width, height: (A,) box size [m].
    states: (A, 41, 5) box centre x, y, heading and velocity vx, vy in the ego frame at t0 (the
        velocity vector is expressed in that frame, not the agent's own), at t = 0.0 .. 4.0 s.
    valid: (A, 41) whether the object exists at the step. Invalid states are zeroed on validation.
    """

    ids: tuple[str, ...]
    types: np.ndarray
    length: np.ndarray
    width: np.ndarray
    height: np.ndarray
    states: np.ndarray
    valid: np.ndarray

    @staticmethod
    def empty() -> AgentTracks:
        return AgentTracks((), np.zeros(0, np.int64), np.zeros(0), np.zeros(0), np.zeros(0),
                           np.zeros((0, SIM_STEPS, 5)), np.zeros((0, SIM_STEPS), bool))

    def __len__(self) -> int:
        return len(self.ids)

    def validated(self, token: str) -> AgentTracks:
        ids = tuple(str(i) for i in self.ids)
        a = len(ids)
        if len(set(ids)) != a:
            raise SceneValidationError(token, "agents.ids", "duplicate track ids")
        types = _array(token, "agents.types", self.types, (a,), np.int64)
        if a and (types.min() < 0 or types.max() > max(AgentType)):
            raise SceneValidationError(token, "agents.types", f"unknown type value in {sorted(set(types.tolist()))}")
        sizes = {}
        for name in ("length", "width", "height"):
            arr = _array(token, f"agents.{name}", getattr(self, name), (a,))
            if a and (arr.min() <= 0 or arr.max() > 30):
                raise SceneValidationError(token, f"agents.{name}", f"box sizes must be in (0, 30] m, got {arr.min():.3g}..{arr.max():.3g}")
            sizes[name] = arr
        valid = _array(token, "agents.valid", self.valid, (a, SIM_STEPS), bool)
        states = _array(token, "agents.states", self.states, (a, SIM_STEPS, 5), finite=False)
        bad = valid & ~np.all(np.isfinite(states), axis=-1)
        if bad.any():
            i, t = np.argwhere(bad)[0]
            raise SceneValidationError(token, "agents.states", f"non-finite state of track {ids[i]!r} at step {t}")
        states = np.where(valid[..., None], states, 0.0)
        _check_poses(token, "agents.states", states[..., :3])
        speed = np.hypot(states[..., 3], states[..., 4])
        if a and speed.max() > MAX_SPEED:
            i = int(np.argmax(speed.max(axis=1)))
            raise SceneValidationError(token, "agents.states", f"track {ids[i]!r} speed {speed.max():.1f} m/s exceeds {MAX_SPEED}")
        return AgentTracks(ids, types, sizes["length"], sizes["width"], sizes["height"], states, valid)


@dataclass(frozen=True)
class MapPolygon:
    """One map polygon: id, layer type, exterior ring (N, 2) and holes, in the ego frame [m].

    speed_limit: the lane's speed limit [m/s] (NaN when unknown; PDM-Closed falls back to 15 m/s).
    """

    id: str
    type: MapType
    exterior: np.ndarray
    holes: tuple[np.ndarray, ...] = ()
    speed_limit: float = float("nan")

    def validated(self, token: str) -> MapPolygon:
        name = f"map.polygons[{self.id}]"
        try:
            kind = MapType(int(self.type))
        except ValueError:
            raise SceneValidationError(token, f"{name}.type", f"unknown map type {self.type!r}") from None
        ext = _array(token, f"{name}.exterior", self.exterior, (-1, 2))
        if len(ext) < 3:
            raise SceneValidationError(token, f"{name}.exterior", f"a polygon needs >= 3 points, got {len(ext)}")
        _check_coords(token, f"{name}.exterior", ext)
        holes = tuple(_array(token, f"{name}.holes", h, (-1, 2)) for h in self.holes)
        for h in holes:
            if len(h) < 3:
                raise SceneValidationError(token, f"{name}.holes", f"a hole needs >= 3 points, got {len(h)}")
        return MapPolygon(str(self.id), kind, ext, holes, float(self.speed_limit))


@dataclass(frozen=True)
class TrafficLight:
    """A traffic light on a lane connector: red[t] at the 41 steps (not red = green, as in NAVSIM)."""

    lane_connector_id: str
    red: np.ndarray

    def validated(self, token: str) -> TrafficLight:
        red = _array(token, f"map.traffic_lights[{self.lane_connector_id}].red", self.red, (SIM_STEPS,), bool)
        return TrafficLight(str(self.lane_connector_id), red)


@dataclass(frozen=True)
class MapLayers:
    """The map around the ego: typed polygons, the route, its centerline and traffic lights.

    route_lane_ids: ids of the LANE / LANE_CONNECTOR polygons on the route.
    centerline: (M, 2) route centerline polyline in the ego frame, in driving order [m].
    """

    polygons: tuple[MapPolygon, ...]
    route_lane_ids: frozenset[str]
    centerline: np.ndarray
    traffic_lights: tuple[TrafficLight, ...] = ()

    def validated(self, token: str) -> MapLayers:
        polys = tuple(p.validated(token) for p in self.polygons)
        ids = [p.id for p in polys]
        if len(set(ids)) != len(ids):
            raise SceneValidationError(token, "map.polygons", "duplicate polygon ids")
        centerline = _array(token, "map.centerline", self.centerline, (-1, 2))
        if len(centerline) < 2:
            raise SceneValidationError(token, "map.centerline", f"needs >= 2 points, got {len(centerline)}")
        _check_coords(token, "map.centerline", centerline)
        lights = tuple(t.validated(token) for t in self.traffic_lights)
        return MapLayers(polys, frozenset(str(i) for i in self.route_lane_ids), centerline, lights)

    def of_type(self, *types: MapType) -> list[MapPolygon]:
        return [p for p in self.polygons if p.type in types]


def validate_trajectories(token: str, trajectories, name: str = "trajectories") -> np.ndarray:
    """Check a pool (N, 8, 3) of ego-frame trajectories; errors name the candidate index."""
    try:
        arr = np.asarray(trajectories, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise SceneValidationError(token, name, f"cannot be read as float64: {exc}") from None
    if arr.ndim == 2:
        arr = arr[None]
    if arr.ndim != 3 or arr.shape[1:] != (TRAJ_STEPS, 3):
        raise SceneValidationError(token, name, f"shape {arr.shape}, expected (N, {TRAJ_STEPS}, 3)")
    finite = np.all(np.isfinite(arr), axis=(1, 2))
    if not finite.all():
        raise SceneValidationError(token, f"{name}[{int(np.argmin(finite))}]", "non-finite pose (NaN or inf)")
    far = np.abs(arr[..., :2]).max(axis=(1, 2)) > MAX_COORD
    if far.any():
        raise SceneValidationError(token, f"{name}[{int(np.argmax(far))}]", "pose beyond 2 km: not in the ego frame?")
    turned = np.abs(arr[..., 2]).max(axis=1) > MAX_HEADING
    if turned.any():
        i = int(np.argmax(turned))
        raise SceneValidationError(token, f"{name}[{i}]", f"heading {arr[i, np.argmax(np.abs(arr[i, :, 2])), 2]:.3g} "
                                                          f"rad is beyond the physical bound {MAX_HEADING:g} rad")
    return arr


@dataclass(frozen=True)
class Scene:
    """One scene: the unit of everything (labeling, planning, rungs, training, evaluation).

    token: unique scene id; log_name: the log it was cut from; previous_token: the scene 0.5 s earlier
    in the same log ('' when none; EC needs it); split: 'train' | 'val' | 'test' | '' (whole logs).
    timestamp_us: t0 [microseconds]; ego_pose_global: (x, y, heading) of the ego frame in the map frame.
    human_trajectory: (8, 3) the logged future in the ego frame, or None (then no human filter).
    """

    token: str
    log_name: str
    ego: EgoStatus
    agents: AgentTracks
    map: MapLayers
    human_trajectory: np.ndarray | None
    previous_token: str = ""
    split: str = ""
    timestamp_us: int = 0
    ego_pose_global: np.ndarray = field(default_factory=lambda: np.zeros(3))
    map_name: str = ""

    def __post_init__(self):
        token = str(self.token)
        if not token:
            raise SceneValidationError("<empty>", "token", "must be a non-empty string")
        if self.split not in ("", "train", "val", "test"):
            raise SceneValidationError(token, "split", f"must be train, val, test or empty, got {self.split!r}")
        if int(self.timestamp_us) < 0:
            raise SceneValidationError(token, "timestamp_us", "must be >= 0")
        set_ = object.__setattr__
        set_(self, "token", token)
        set_(self, "ego", self.ego.validated(token))
        set_(self, "agents", self.agents.validated(token))
        set_(self, "map", self.map.validated(token))
        set_(self, "timestamp_us", int(self.timestamp_us))
        pose = _array(token, "ego_pose_global", self.ego_pose_global, (3,))
        check_bound(token, "ego_pose_global", pose[:2], MAX_GLOBAL_COORD, "coordinate", "m")
        check_bound(token, "ego_pose_global", pose[2:], MAX_HEADING, "heading", "rad")
        set_(self, "ego_pose_global", pose)
        if self.human_trajectory is not None:
            set_(self, "human_trajectory", validate_trajectories(token, self.human_trajectory, "human_trajectory")[0])


@dataclass(frozen=True)
class CandidatePool:
    """A frozen planner's proposals for one scene.

    trajectories: (N, 8, 3) ego-frame poses; planner_scores: (N,) the planner's own confidence
    (higher is better; its own pick is the argmax); context: (T, D) float32 scene-context tokens that
    the scorer reads (D = 256 for dd20, 128 for mf8). scene_sha256: :func:`scene_sha256` of the scene the
    pool was planned on ('' = unknown: a pool of an older writer or of an external dump).
    """

    scene_token: str
    planner: str
    trajectories: np.ndarray
    planner_scores: np.ndarray
    context: np.ndarray
    scene_sha256: str = ""

    def __post_init__(self):
        token = _checked_identity(self, "pool")
        trajs = validate_trajectories(token, self.trajectories, "pool.trajectories")
        if len(trajs) == 0:
            raise SceneValidationError(token, "pool.trajectories", "empty pool")
        scores = _array(token, "pool.planner_scores", self.planner_scores, (len(trajs),))
        context = _array(token, "pool.context", self.context, (-1, -1), np.float32)
        object.__setattr__(self, "trajectories", trajs)
        object.__setattr__(self, "planner_scores", scores)
        object.__setattr__(self, "context", context)

    def __len__(self) -> int:
        return len(self.trajectories)


def scene_sha256(scene: Scene) -> str:
    """sha256 (hex) of everything a scene holds, the checksum a pool or selection carries of its scene.

    Fixed order, canonical bytes: strings as UTF-8 with their length, integers as int64, floats as
    little-endian float64 (every NaN as the one canonical NaN), booleans as bytes, each array preceded by
    its shape; identity (token, log, previous token, split, map name, t0, global pose), ego status, human
    trajectory, agents in track order, map polygons in order (id, type, speed limit, rings), the sorted
    route lane ids, the centerline and the traffic lights. No pickles, no Python hashes: a scene and its
    decoded round trip through a bag or a topic (the same float64 values) give the same digest, on any
    machine.
    """
    h = hashlib.sha256(b"navscore-scene/1")

    def put_int(*values: int) -> None:
        h.update(np.asarray(values, "<i8").tobytes())

    def put_text(*values: str) -> None:
        for v in values:
            b = str(v).encode("utf-8")
            put_int(len(b))
            h.update(b)

    def put_array(value, dtype: str) -> None:
        arr = np.ascontiguousarray(value, dtype=dtype)
        if arr.dtype.kind == "f":
            arr = np.where(np.isnan(arr), np.nan, arr).astype(dtype)
        put_int(arr.ndim, *arr.shape)
        h.update(arr.tobytes())

    put_text(scene.token, scene.log_name, scene.previous_token, scene.split, scene.map_name)
    put_int(scene.timestamp_us)
    put_array(scene.ego_pose_global, "<f8")
    e = scene.ego
    put_int(int(e.driving_command))
    for arr in (e.velocity, e.acceleration, e.history_times, e.history_poses, e.history_velocities,
                e.history_accelerations):
        put_array(arr, "<f8")
    put_int(scene.human_trajectory is not None)
    if scene.human_trajectory is not None:
        put_array(scene.human_trajectory, "<f8")
    ag = scene.agents
    put_int(len(ag))
    put_text(*ag.ids)
    put_array(ag.types, "<i8")
    for arr in (ag.length, ag.width, ag.height, ag.states):
        put_array(arr, "<f8")
    put_array(ag.valid, "|b1")
    put_int(len(scene.map.polygons))
    for p in scene.map.polygons:
        put_text(p.id)
        put_int(int(p.type), len(p.holes))
        put_array([p.speed_limit], "<f8")
        for ring in (p.exterior, *p.holes):
            put_array(ring, "<f8")
    route = sorted(scene.map.route_lane_ids)
    put_int(len(route))
    put_text(*route)
    put_array(scene.map.centerline, "<f8")
    put_int(len(scene.map.traffic_lights))
    for light in scene.map.traffic_lights:
        put_text(light.lane_connector_id)
        put_array(light.red, "|b1")
    return h.hexdigest()


_SHA256_HEX = re.compile(r"[0-9a-f]{64}")


def _checked_identity(obj: CandidatePool | Selection, kind: str) -> str:
    """The scene token of a pool or selection (non-empty), with its ``scene_sha256`` checked and set."""
    token = str(obj.scene_token)
    if not token:
        raise SceneValidationError("<empty>", f"{kind}.scene_token", "must be a non-empty string")
    object.__setattr__(obj, "scene_sha256", _checked_sha256(token, f"{kind}.scene_sha256", obj.scene_sha256))
    return token


def _checked_sha256(token: str, name: str, value) -> str:
    """'' (unknown) or 64 lower-case hex digits, else SceneValidationError naming the field."""
    text = str(value)
    if text and not _SHA256_HEX.fullmatch(text):
        raise SceneValidationError(token, name, f"{text[:80]!r} is not a sha256 (64 lower-case hex digits) nor ''")
    return text


def check_pool_matches(scene: Scene, pool: CandidatePool | Selection, *, require_sha256: bool = False,
                       sha256: str | None = None) -> None:
    """Raise SceneValidationError unless ``pool`` (a CandidatePool or a Selection) was made for ``scene``:
    its ``scene_token`` is the scene's token and its ``scene_sha256``, when known, is :func:`scene_sha256`
    of the scene (``require_sha256``: an unknown checksum is an error too). Every place that pairs a scene
    with a pool or selection calls it, so a pool of another scene, or of the same token with other content
    (a spliced recording), is rejected by name instead of being labeled, ranked or drawn against the wrong
    map and agents. ``sha256``: the scene's checksum when the caller has computed it already."""
    what = "selection" if isinstance(pool, Selection) else "pool"
    if str(pool.scene_token) != str(scene.token):
        raise SceneValidationError(scene.token, f"{what}.scene_token",
                                   f"the {what} is for scene {pool.scene_token!r}, not for scene {scene.token!r}")
    if not pool.scene_sha256:
        if require_sha256:
            raise SceneValidationError(scene.token, f"{what}.scene_sha256",
                                       f"the {what} carries no checksum of its scene (recorded by an older writer? "
                                       "`navscore bags upgrade` fills it in from the recorded scene)")
        return
    actual = sha256 if sha256 is not None else scene_sha256(scene)
    if pool.scene_sha256 != actual:
        raise SceneValidationError(scene.token, f"{what}.scene_sha256",
                                   f"the {what} was made for other content of scene {scene.token!r} (scene sha256 "
                                   f"{pool.scene_sha256[:12]}..., this scene's is {actual[:12]}...)")


#: Predicted sub-scores per candidate in a Selection (NC DAC DDC TLC EP TTC LK HC EC).
NUM_SUBSCORES = 9


@dataclass(frozen=True)
class Selection:
    """A scorer's pick for one candidate pool (what ``scorer_node`` publishes and a recorder keeps).

    scorer: checkpoint id ``"<file>@<sha256 prefix>"``; composition: how predictions were composed
    ("epdms" | "epdms_no_ec"); index: the chosen candidate; trajectory: (8, 3) its poses; predictions:
    (N, 9) predicted sub-scores of every candidate (NC..EC); scores: (N,) their composed scores;
    planner_index: the planner's own pick (argmax of the pool's planner scores); scene_sha256: the pool's
    checksum of its scene ('' = unknown).
    """

    scene_token: str
    planner: str
    scorer: str
    composition: str
    index: int
    trajectory: np.ndarray
    predictions: np.ndarray
    scores: np.ndarray
    planner_index: int
    scene_sha256: str = ""

    def __post_init__(self):
        token = _checked_identity(self, "selection")
        scores = _array(token, "selection.scores", self.scores, (-1,))
        n = len(scores)
        if n == 0:
            raise SceneValidationError(token, "selection.scores", "empty: a selection needs candidates")
        preds = _array(token, "selection.predictions", self.predictions, (n, NUM_SUBSCORES))
        for name in ("index", "planner_index"):
            value = int(getattr(self, name))
            if not 0 <= value < n:
                raise SceneValidationError(token, f"selection.{name}", f"{value} is not a candidate of a pool of {n}")
            object.__setattr__(self, name, value)
        set_ = object.__setattr__
        set_(self, "scene_token", token)
        set_(self, "trajectory", validate_trajectories(token, self.trajectory, "selection.trajectory")[0])
        set_(self, "predictions", preds)
        set_(self, "scores", scores)

    @property
    def score(self) -> float:
        """Composed score of the chosen candidate."""
        return float(self.scores[self.index])

    def __len__(self) -> int:
        return len(self.scores)
