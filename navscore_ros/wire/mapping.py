"""The one field mapping between the core dataclasses and ``navscore_msgs`` messages, for any message kind.

``Scene`` / ``CandidatePool`` / ``Selection`` / trajectories (``navscore_ros.core.scene``) and sub-scores <->
``navscore_msgs/msg/Scene``, ``CandidatePool``, ``Selection``, ``Trajectory``, ``SubScores`` and the messages
they nest. Building goes through a :data:`MessageFactory` (``make(type_name, **fields) -> message``):
``msgtypes.rosbags_factory`` builds rosbags messages for bags, ``navscore_ros.ros.messages.rclpy_factory``
rclpy messages for topics, so a scene becomes the same message either way. Reading (``msg_to_*``) works on
rosbags and rclpy messages alike and validates: a bad value or shape raises SceneValidationError naming the
scene token and field.

Arrays are flat and row-major in the messages (e.g. ``Trajectory.poses``: 8 x (x, y, heading)), variable-length
sequences whose shape is checked here on receipt (rclpy does not check a fixed-size array's length); every
header carries the scene's t0 and frame ``ego_t0``.

    msg = scene_to_msg(scene, make)                  # navscore_msgs/msg/Scene
    scene = msg_to_scene(msg)                        # validated Scene (SceneValidationError on bad input)
    pool_msg = pool_to_msg(pool, make, timestamp_us=scene.timestamp_us)
    selection = msg_to_selection(sel_msg)
    msgs = trajectories_to_msgs(make, trajectories)  # (N, 8, 3) -> N Trajectory
    sub = subscores_to_msg(values, make)             # dict/sequence of the nine sub-scores [+ epdms, pdms]
    values = msg_to_subscores(sub)                   # {"NC": .., ..., "EC": .., "epdms": .., "pdms": ..}
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from navscore_ros.core.scene import (
    NUM_SUBSCORES,
    SIM_STEPS,
    TRAJ_STEPS,
    AgentTracks,
    CandidatePool,
    EgoStatus,
    MapLayers,
    MapPolygon,
    Scene,
    SceneValidationError,
    Selection,
    TrafficLight,
)
from navscore_ros.wire.names import (
    AGENT_TRACK_TYPE,
    EGO_STATUS_TYPE,
    FRAME_ID,
    MAP_POLYGON_TYPE,
    POOL_TYPE,
    SCENE_TYPE,
    SELECTION_TYPE,
    SUBSCORES_TYPE,
    TRAFFIC_LIGHT_TYPE,
    TRAJECTORY_TYPE,
)

#: A message factory: ``make(type_name, **fields) -> message``. One for rosbags (``msgtypes.py``) and one
#: for rclpy (``navscore_ros.ros.messages``) let the same mapping code build both kinds of message.
MessageFactory = Callable[..., Any]


def _header(make: MessageFactory, timestamp_us: int):
    sec, usec = divmod(int(timestamp_us), 1_000_000)
    stamp = make("builtin_interfaces/msg/Time", sec=sec, nanosec=usec * 1000)
    return make("std_msgs/msg/Header", stamp=stamp, frame_id=FRAME_ID)


def trajectory_to_msg(make: MessageFactory, poses: np.ndarray, name: str = "trajectory"):
    """(8, 3) ego-frame poses -> ``navscore_msgs/msg/Trajectory``; any other shape is a ValueError naming it."""
    arr = np.asarray(poses, np.float64)
    if arr.shape != (TRAJ_STEPS, 3):
        raise ValueError(f"{name}: shape {arr.shape}, expected ({TRAJ_STEPS}, 3) = {TRAJ_STEPS} poses of "
                         "(x, y, heading)")
    return make(TRAJECTORY_TYPE, poses=np.ascontiguousarray(arr).reshape(TRAJ_STEPS * 3))


def msg_to_trajectory(msg, token: str = "?", name: str = "trajectory") -> np.ndarray:
    """``navscore_msgs/msg/Trajectory`` -> (8, 3) poses; a ``poses`` sequence of any length but 24 is a
    SceneValidationError naming the field and the length received."""
    return _rows(token, name, msg.poses, 3, TRAJ_STEPS)


def trajectories_to_msgs(make: MessageFactory, trajectories: np.ndarray) -> list:
    """(N, 8, 3) -> N Trajectory messages; another shape is a ValueError naming it."""
    arr = np.asarray(trajectories, np.float64)
    if arr.ndim != 3 or arr.shape[1:] != (TRAJ_STEPS, 3):
        raise ValueError(f"trajectories: shape {arr.shape}, expected (N, {TRAJ_STEPS}, 3) = N trajectories of "
                         f"{TRAJ_STEPS} poses (x, y, heading)")
    return [trajectory_to_msg(make, t, f"trajectories[{i}]") for i, t in enumerate(arr)]


def msgs_to_trajectories(msgs, token: str = "?", name: str = "trajectories") -> np.ndarray:
    """N Trajectory messages -> (N, 8, 3) (N may be 0)."""
    if len(msgs) == 0:
        return np.zeros((0, TRAJ_STEPS, 3))
    return np.stack([msg_to_trajectory(m, token, f"{name}[{i}]") for i, m in enumerate(msgs)])


def _rows(token: str, name: str, flat, cols: int, rows: int | None = None, dtype=np.float64) -> np.ndarray:
    """A row-major flat message array -> (rows, cols), or SceneValidationError naming the field."""
    arr = np.asarray(flat, dtype=dtype).ravel()
    if arr.size % cols or (rows is not None and arr.size != rows * cols):
        want = f"{rows} x {cols}" if rows is not None else f"a multiple of {cols}"
        raise SceneValidationError(token, name, f"flat array of {arr.size} values, expected {want}")
    return arr.reshape(-1, cols)


def scene_to_msg(scene: Scene, make: MessageFactory):
    """A validated :class:`Scene` -> ``navscore_msgs/msg/Scene`` built with ``make``."""
    ego = scene.ego
    ego_msg = make(
        EGO_STATUS_TYPE,
        velocity=np.asarray(ego.velocity, np.float64),
        acceleration=np.asarray(ego.acceleration, np.float64),
        driving_command=int(ego.driving_command),
        history_times=np.asarray(ego.history_times, np.float64),
        history_poses=np.asarray(ego.history_poses, np.float64).ravel(),
        history_velocities=np.asarray(ego.history_velocities, np.float64).ravel(),
        history_accelerations=np.asarray(ego.history_accelerations, np.float64).ravel(),
    )
    ag = scene.agents
    agents = [
        make(
            AGENT_TRACK_TYPE,
            id=ag.ids[i],
            type=int(ag.types[i]),
            length=float(ag.length[i]),
            width=float(ag.width[i]),
            height=float(ag.height[i]),
            states=np.ascontiguousarray(ag.states[i], np.float64).reshape(SIM_STEPS * 5),
            valid=np.asarray(ag.valid[i], bool),
        )
        for i in range(len(ag))
    ]
    polygons = [
        make(
            MAP_POLYGON_TYPE,
            id=p.id,
            type=int(p.type),
            exterior=np.asarray(p.exterior, np.float64).ravel(),
            holes=np.concatenate([np.asarray(h, np.float64).ravel() for h in p.holes]) if p.holes else np.zeros(0),
            hole_sizes=np.array([len(h) for h in p.holes], np.uint32),
            speed_limit=float(p.speed_limit),
        )
        for p in scene.map.polygons
    ]
    lights = [
        make(TRAFFIC_LIGHT_TYPE, lane_connector_id=t.lane_connector_id, red=np.asarray(t.red, bool))
        for t in scene.map.traffic_lights
    ]
    human = scene.human_trajectory
    return make(
        SCENE_TYPE,
        header=_header(make, scene.timestamp_us),
        token=scene.token,
        log_name=scene.log_name,
        previous_token=scene.previous_token,
        split=scene.split,
        map_name=scene.map_name,
        timestamp_us=int(scene.timestamp_us),
        ego_pose_global=np.asarray(scene.ego_pose_global, np.float64),
        ego=ego_msg,
        has_human_trajectory=human is not None,
        human_trajectory=trajectory_to_msg(make, human if human is not None else np.zeros((TRAJ_STEPS, 3))),
        agents=agents,
        map_polygons=polygons,
        route_lane_ids=sorted(scene.map.route_lane_ids),
        centerline=np.asarray(scene.map.centerline, np.float64).ravel(),
        traffic_lights=lights,
    )


def msg_to_scene(msg) -> Scene:
    """``navscore_msgs/msg/Scene`` (rosbags or rclpy) -> a validated :class:`Scene`.

    Raises SceneValidationError naming the scene token and the field for any bad value or shape.
    """
    token = str(msg.token) or "<empty>"
    e = msg.ego
    ego = EgoStatus(
        velocity=np.asarray(e.velocity, np.float64),
        acceleration=np.asarray(e.acceleration, np.float64),
        driving_command=int(e.driving_command),
        history_times=np.asarray(e.history_times, np.float64),
        history_poses=_rows(token, "ego.history_poses", e.history_poses, 3),
        history_velocities=_rows(token, "ego.history_velocities", e.history_velocities, 2),
        history_accelerations=_rows(token, "ego.history_accelerations", e.history_accelerations, 2),
    )
    tracks = list(msg.agents)
    if tracks:
        states = np.stack([_rows(token, f"agents[{t.id}].states", t.states, 5, SIM_STEPS) for t in tracks])
        valid = np.stack([np.asarray(t.valid, bool) for t in tracks])
        agents = AgentTracks(
            ids=tuple(str(t.id) for t in tracks),
            types=np.array([int(t.type) for t in tracks], np.int64),
            length=np.array([t.length for t in tracks], np.float64),
            width=np.array([t.width for t in tracks], np.float64),
            height=np.array([t.height for t in tracks], np.float64),
            states=states,
            valid=valid,
        )
    else:
        agents = AgentTracks.empty()
    polygons = []
    for p in msg.map_polygons:
        name = f"map.polygons[{p.id}]"
        holes_flat = _rows(token, f"{name}.holes", p.holes, 2)
        sizes = np.asarray(p.hole_sizes, np.int64)
        if sizes.sum() != len(holes_flat):
            raise SceneValidationError(token, f"{name}.hole_sizes", f"sum {sizes.sum()} != {len(holes_flat)} hole points")
        holes = tuple(np.split(holes_flat, np.cumsum(sizes)[:-1])) if len(sizes) else ()
        polygons.append(MapPolygon(str(p.id), int(p.type), _rows(token, f"{name}.exterior", p.exterior, 2),
                                   holes, float(p.speed_limit)))
    lights = tuple(TrafficLight(str(t.lane_connector_id), np.asarray(t.red, bool)) for t in msg.traffic_lights)
    layers = MapLayers(tuple(polygons), frozenset(str(i) for i in msg.route_lane_ids),
                       _rows(token, "map.centerline", msg.centerline, 2), lights)
    human = msg_to_trajectory(msg.human_trajectory, token, "human_trajectory") if msg.has_human_trajectory else None
    return Scene(
        token=str(msg.token),
        log_name=str(msg.log_name),
        ego=ego,
        agents=agents,
        map=layers,
        human_trajectory=human,
        previous_token=str(msg.previous_token),
        split=str(msg.split),
        timestamp_us=int(msg.timestamp_us),
        ego_pose_global=np.asarray(msg.ego_pose_global, np.float64),
        map_name=str(msg.map_name),
    )


def _sha256_field(msg) -> str:
    """A pool's or selection's ``scene_sha256``; '' (unknown) for a message of the definitions before the
    field existed (``navscore bags upgrade`` decodes old bags with their own definitions)."""
    return str(getattr(msg, "scene_sha256", ""))


def pool_to_msg(pool: CandidatePool, make: MessageFactory, timestamp_us: int = 0):
    """A :class:`CandidatePool` -> ``navscore_msgs/msg/CandidatePool`` (header stamp = the scene's t0)."""
    ctx = np.ascontiguousarray(pool.context, np.float32)
    return make(
        POOL_TYPE,
        header=_header(make, timestamp_us),
        scene_token=pool.scene_token,
        scene_sha256=pool.scene_sha256,
        planner=pool.planner,
        trajectories=trajectories_to_msgs(make, pool.trajectories),
        planner_scores=np.asarray(pool.planner_scores, np.float64),
        context_rows=int(ctx.shape[0]),
        context_cols=int(ctx.shape[1]),
        context=ctx.ravel(),
    )


def msg_to_pool(msg) -> CandidatePool:
    """``navscore_msgs/msg/CandidatePool`` (rosbags or rclpy) -> a validated :class:`CandidatePool`."""
    token = str(msg.scene_token) or "<empty>"
    rows, cols = int(msg.context_rows), int(msg.context_cols)
    ctx = np.asarray(msg.context, np.float32)
    if ctx.size != rows * cols:
        raise SceneValidationError(token, "pool.context", f"{ctx.size} values, expected {rows} x {cols}")
    return CandidatePool(
        scene_token=str(msg.scene_token),
        planner=str(msg.planner),
        trajectories=msgs_to_trajectories(msg.trajectories, token, "pool.trajectories"),
        planner_scores=np.asarray(msg.planner_scores, np.float64),
        context=ctx.reshape(rows, cols),
        scene_sha256=_sha256_field(msg),
    )


#: ``SubScores`` fields of the nine sub-scores, NAVSIM order (the metric's ``SUBSCORES``, lower-cased; the
#: Selection's prediction columns).
SUBSCORE_FIELDS = ("nc", "dac", "ddc", "tlc", "ep", "ttc", "lk", "hc", "ec")


def subscores_to_msg(values: Mapping[str, float] | Sequence[float], make: MessageFactory, metric_version: str = ""):
    """Sub-scores -> ``navscore_msgs/msg/SubScores``.

    ``values``: a mapping with keys NC..EC (any case) plus optional ``epdms``/``pdms``, or a sequence of
    the nine sub-scores in NAVSIM order (NC DAC DDC TLC EP TTC LK HC EC) optionally followed by epdms,
    pdms. Missing entries are NaN (undefined).
    """
    names = (*SUBSCORE_FIELDS, "epdms", "pdms")
    if isinstance(values, Mapping):
        lower = {str(k).lower(): float(v) for k, v in values.items()}
        fields = {n: lower.get(n, float("nan")) for n in names}
    else:
        seq = [float(v) for v in values]
        if len(seq) not in (9, 11):
            raise ValueError(f"sub-scores: expected 9 or 11 values (NC..EC [, epdms, pdms]), got {len(seq)}")
        fields = {n: (seq[i] if i < len(seq) else float("nan")) for i, n in enumerate(names)}
    return make(SUBSCORES_TYPE, metric_version=metric_version, **fields)


def msg_to_subscores(msg) -> dict[str, float]:
    """``SubScores`` -> ``{"NC": .., ..., "EC": .., "epdms": .., "pdms": ..}`` (NaN kept)."""
    out = {n.upper(): float(getattr(msg, n)) for n in SUBSCORE_FIELDS}
    out["epdms"] = float(msg.epdms)
    out["pdms"] = float(msg.pdms)
    return out


def selection_to_msg(selection: Selection, make: MessageFactory, timestamp_us: int = 0):
    """A :class:`Selection` -> ``navscore_msgs/msg/Selection`` (header stamp = the scene's t0)."""
    chosen = selection.predictions[selection.index]
    predicted = make(SUBSCORES_TYPE, **{f: float(v) for f, v in zip(SUBSCORE_FIELDS, chosen, strict=True)},
                     epdms=selection.score, pdms=float("nan"), metric_version="")
    return make(
        SELECTION_TYPE,
        header=_header(make, timestamp_us),
        scene_token=selection.scene_token,
        scene_sha256=selection.scene_sha256,
        planner=selection.planner,
        scorer=selection.scorer,
        composition=selection.composition,
        index=selection.index,
        trajectory=trajectory_to_msg(make, selection.trajectory),
        predicted=predicted,
        score=selection.score,
        candidate_scores=np.asarray(selection.scores, np.float64),
        candidate_predictions=np.ascontiguousarray(selection.predictions, np.float64).ravel(),
        planner_index=selection.planner_index,
    )


def msg_to_selection(msg) -> Selection:
    """``navscore_msgs/msg/Selection`` (rosbags or rclpy) -> a validated :class:`Selection`."""
    token = str(msg.scene_token) or "<empty>"
    scores = np.asarray(msg.candidate_scores, np.float64)
    preds = np.asarray(msg.candidate_predictions, np.float64)
    if preds.size != len(scores) * NUM_SUBSCORES:
        raise SceneValidationError(token, "selection.candidate_predictions",
                                   f"{preds.size} values, expected {len(scores)} x {NUM_SUBSCORES}")
    return Selection(
        scene_token=str(msg.scene_token),
        planner=str(msg.planner),
        scorer=str(msg.scorer),
        composition=str(msg.composition),
        index=int(msg.index),
        trajectory=msg_to_trajectory(msg.trajectory, token, "selection.trajectory"),
        predictions=preds.reshape(len(scores), NUM_SUBSCORES),
        scores=scores,
        planner_index=int(msg.planner_index),
        scene_sha256=_sha256_field(msg),
    )
