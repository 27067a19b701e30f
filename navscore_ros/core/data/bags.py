"""Scene bags: rosbag2 directories (``metadata.yaml`` + one zstd-chunked ``.mcap``) of navscore_msgs messages.

Written and read with the ``rosbags`` library only, so no ROS runtime is needed. Its typestore is built
from the ``.msg`` files of ``msg_defs/msg/`` (the same text colcon compiles into ``navscore_msgs``);
``std_msgs``, ``builtin_interfaces`` come from rosbags' ``Stores.ROS2_KILTED``. The writer embeds each
message definition and its RIHS01 hash in the bag, so ``ros2 bag``, Foxglove and ``mcap-ros2-support``
can decode the bags without our package.

Topics::

    /navscore/scene       navscore_msgs/msg/Scene          (one per scene)
    /navscore/candidates  navscore_msgs/msg/CandidatePool  (optional, one per scene and planner)

Use::

    write_scenes("bags/mine", scenes, pools=pools)        # -> number of messages written
    for scene in read_scenes("bags/mine"): ...            # streaming: memory independent of bag size
    with BagWriter("bags/big") as w:                      # streaming write
        w.write_scene(scene); w.write_pool(pool)

Paths: a bag directory, or a single complete ``.mcap`` file.

Time: a message's bag timestamp is its scene's t0 (``timestamp_us`` in ns), pushed forward to keep the
bag strictly increasing in write order (a pool gets the next nanosecond after its scene). Readers
(indexed or not) therefore return messages exactly in the order they were written.

Errors: every problem raises :class:`BagError` (a ``ValueError``) naming the bag path and the problem:
a missing path or ``metadata.yaml``, a corrupt or truncated file, a topic holding an unexpected type, a
``navscore_msgs`` type this checkout does not define, a message definition that differs from ours
(the bag's embedded RIHS01 hash or text compared with ``msg_defs/``), and a message that fails to decode
or to validate as a scene (with its index). A bad single message raises by default (bags are our own
data: silently dropping scenes would skew every statistic); ``skip_bad=True`` skips it instead, calls
``on_skip(index, error)`` and counts it in :attr:`ReadStats.skipped` (the replay node uses this to log
and keep going).

Crash safety: :class:`BagWriter` used as a context manager closes the bag (index, summary and
``metadata.yaml``) also when the ``with`` body raises. If the process dies hard (SIGKILL, power loss), the
directory holds a ``.mcap`` without summary or footer and no ``metadata.yaml``. rosbags cannot open that
file (it requires the footer: "File end magic is invalid"), so :func:`recover` (``navscore bags recover
FILE.mcap OUT_DIR``) streams it with the ``mcap`` library's record reader and rewrites every message of
the complete chunks into a new bag. Messages still buffered in the unfinished chunk (rosbags closes a
chunk at 1 MiB) are lost. Both behaviours are tested in ``tests/test_bags.py``.
"""

from __future__ import annotations

import functools
import os
import struct
from collections import Counter
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from navscore_ros.core.scene import (
    SIM_STEPS,
    TRAJ_STEPS,
    AgentTracks,
    CandidatePool,
    EgoStatus,
    MapLayers,
    MapPolygon,
    Scene,
    SceneValidationError,
    TrafficLight,
)

PKG = "navscore_msgs"
SCENE_TYPE = f"{PKG}/msg/Scene"
POOL_TYPE = f"{PKG}/msg/CandidatePool"
SCENE_TOPIC = "/navscore/scene"
POOL_TOPIC = "/navscore/candidates"
FRAME_ID = "ego_t0"
TOPIC_TYPES = {SCENE_TOPIC: SCENE_TYPE, POOL_TOPIC: POOL_TYPE}

#: A message factory: ``make(type_name, **fields) -> message``. One for rosbags (below) and one for
#: rclpy (``navscore_ros.ros.convert``) let the same mapping code build both kinds of message.
MessageFactory = Callable[..., Any]


class BagError(ValueError):
    """A bag cannot be read or written; the message names the bag path and the problem."""

    def __init__(self, path: str | os.PathLike, problem: str):
        self.path = str(path)
        self.problem = problem
        super().__init__(f"bag {self.path!r}: {problem}")


# --------------------------------------------------------------------------------------------------
# Typestore
# --------------------------------------------------------------------------------------------------

def msg_dir() -> Path:
    """Directory of our ``.msg`` files: ``$NAVSCORE_MSG_DIR``, else ``msg_defs/msg`` of this checkout, else
    the installed ``navscore_msgs`` share directory (a non-symlink ROS install)."""
    if env := os.environ.get("NAVSCORE_MSG_DIR"):
        return Path(env)
    source = Path(__file__).resolve().parents[3] / "msg_defs" / "msg"
    if source.is_dir():
        return source
    from ament_index_python.packages import get_package_share_directory  # only outside a checkout

    return Path(get_package_share_directory(PKG)) / "msg"


@functools.cache
def typestore():
    """The rosbags typestore: ROS 2 Kilted's standard types plus every ``navscore_msgs`` message.

    Types are registered in dependency order (a type after the ones it nests), which rosbags needs to
    generate the nested message classes and the RIHS01 hashes.
    """
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS2_KILTED)
    pending = {}
    for path in sorted(msg_dir().glob("*.msg")):
        pending.update(get_types_from_msg(path.read_text(encoding="utf-8"), f"{PKG}/msg/{path.stem}"))
    if SCENE_TYPE not in pending:
        raise BagError(msg_dir(), f"no Scene.msg found: cannot build the {PKG} typestore")
    while pending:
        ready = {
            name: d for name, d in pending.items()
            if all(_nested(f) not in pending or _nested(f) == name for f in _field_types(d))
        }
        if not ready:
            raise BagError(msg_dir(), f"circular message definitions among {sorted(pending)}")
        store.register(ready)
        for name in ready:
            del pending[name]
    return store


def _field_types(typedef) -> list:
    """Field type descriptors of a parsed ``(consts, fields)`` rosbags type definition."""
    return [desc for _, desc in typedef[1]]


def _nested(desc) -> str | None:
    """Name of the message type a field descriptor refers to (directly or as array element), if any."""
    from rosbags.interfaces import Nodetype

    kind, arg = desc
    if kind == Nodetype.NAME:
        return arg
    if kind in (Nodetype.ARRAY, Nodetype.SEQUENCE):
        return _nested(arg[0])
    return None


def deserialize(raw: bytes | memoryview, typename: str):
    """CDR bytes -> a rosbags message object, tolerating trailing bytes after the message.

    rclpy's ``serialize_message`` (Fast CDR, Kilted wheels) sizes its buffer with an estimate that adds
    alignment padding for *empty* 8-byte-aligned sequences (e.g. an empty ``float64[] holes``), so the
    bytes it hands out (and what a raw-recording subscriber receives) can end with a few uninitialised
    bytes. ``Typestore.deserialize_cdr`` rejects any trailing data beyond 3 bytes; this decoder reads the
    message exactly as rosbags does and ignores the tail. Raises rosbags' ``SerdeError`` otherwise.
    """
    from rosbags.serde import SerdeError

    store = typestore()
    if len(raw) < 4 or bytes(raw[:2]) not in {b"\x00\x00", b"\x00\x01"}:
        raise SerdeError("Invalid or unsupported CDR encapsulation.")
    msgdef = store.get_msgdef(typename)
    func = msgdef.deserialize_cdr_le if raw[1] else msgdef.deserialize_cdr_be
    try:
        message, _ = func(memoryview(raw)[4:], 0, msgdef.cls, store)
    except (struct.error, UnicodeDecodeError, ValueError, IndexError) as exc:
        raise SerdeError(f"Could not deserialize {typename!r}: {exc}") from exc
    return message


def rosbags_factory() -> MessageFactory:
    """A factory building rosbags message objects (``make("navscore_msgs/msg/Trajectory", poses=...)``)."""
    types = typestore().types

    def make(name: str, **fields):
        return types[name](**fields)

    return make


# --------------------------------------------------------------------------------------------------
# Scene / CandidatePool <-> message (any factory; reading works on rosbags and rclpy messages alike)
# --------------------------------------------------------------------------------------------------

def _header(make: MessageFactory, timestamp_us: int):
    sec, usec = divmod(int(timestamp_us), 1_000_000)
    stamp = make("builtin_interfaces/msg/Time", sec=sec, nanosec=usec * 1000)
    return make("std_msgs/msg/Header", stamp=stamp, frame_id=FRAME_ID)


def trajectory_to_msg(make: MessageFactory, poses: np.ndarray):
    """(8, 3) ego-frame poses -> ``navscore_msgs/msg/Trajectory``."""
    return make(f"{PKG}/msg/Trajectory", poses=np.ascontiguousarray(poses, np.float64).reshape(TRAJ_STEPS * 3))


def msg_to_trajectory(msg, token: str = "?", name: str = "trajectory") -> np.ndarray:
    """``navscore_msgs/msg/Trajectory`` -> (8, 3) poses."""
    return _rows(token, name, msg.poses, 3, TRAJ_STEPS)


def trajectories_to_msgs(make: MessageFactory, trajectories: np.ndarray) -> list:
    """(N, 8, 3) -> N Trajectory messages."""
    return [trajectory_to_msg(make, t) for t in np.asarray(trajectories, np.float64)]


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
        f"{PKG}/msg/EgoStatus",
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
            f"{PKG}/msg/AgentTrack",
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
            f"{PKG}/msg/MapPolygon",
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
        make(f"{PKG}/msg/TrafficLight", lane_connector_id=t.lane_connector_id, red=np.asarray(t.red, bool))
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


def pool_to_msg(pool: CandidatePool, make: MessageFactory, timestamp_us: int = 0):
    """A :class:`CandidatePool` -> ``navscore_msgs/msg/CandidatePool`` (header stamp = the scene's t0)."""
    ctx = np.ascontiguousarray(pool.context, np.float32)
    return make(
        POOL_TYPE,
        header=_header(make, timestamp_us),
        scene_token=pool.scene_token,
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
    )


# --------------------------------------------------------------------------------------------------
# Writing
# --------------------------------------------------------------------------------------------------

class BagWriter:
    """Streaming writer of a scene bag (rosbag2 directory, MCAP storage, zstd chunks).

    ``bag_dir`` must not exist yet. Use as a context manager; the bag is closed (summary, index and
    ``metadata.yaml`` written) also when the ``with`` body raises. Scenes are validated dataclasses, so
    anything written can be read back.
    """

    def __init__(self, bag_dir: str | os.PathLike):
        self.path = Path(bag_dir)
        self.count = 0
        self._writer = None
        self._conns: dict[str, Any] = {}
        self._last_ns = -1
        self._last_scene_us: int = 0

    def __enter__(self) -> BagWriter:
        self.open()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def open(self) -> None:
        from rosbags.rosbag2 import StoragePlugin, Writer, WriterError
        from rosbags.rosbag2.enums import CompressionFormat, CompressionMode

        if self.path.exists():
            raise BagError(self.path, "exists already; a bag is never overwritten (remove it first)")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        try:
            self._writer = Writer(self.path, version=9, storage_plugin=StoragePlugin.MCAP)
            self._writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
            self._writer.open()
        except (WriterError, OSError) as exc:
            raise BagError(self.path, f"cannot create: {exc}") from exc

    def _connection(self, topic: str):
        if topic not in self._conns:
            if self._writer is None:
                raise BagError(self.path, "writer is not open (use `with BagWriter(path) as w:`)")
            self._conns[topic] = self._writer.add_connection(topic, TOPIC_TYPES[topic], typestore=typestore())
        return self._conns[topic]

    def _write(self, topic: str, msg, time_ns: int) -> None:
        time_ns = max(int(time_ns), self._last_ns + 1)
        data = typestore().serialize_cdr(msg, TOPIC_TYPES[topic])
        self._writer.write(self._connection(topic), time_ns, data)
        self._last_ns = time_ns
        self.count += 1

    def write_raw(self, topic: str, raw: bytes, time_ns: int) -> None:
        """Append already-serialized CDR bytes on ``topic`` (one of ``TOPIC_TYPES``); they are decoded first
        (and must validate) so that nothing unreadable enters a bag."""
        if topic not in TOPIC_TYPES:
            raise BagError(self.path, f"unknown topic {topic!r}: expected one of {sorted(TOPIC_TYPES)}")
        convert = msg_to_scene if topic == SCENE_TOPIC else msg_to_pool
        value = convert(deserialize(raw, TOPIC_TYPES[topic]))
        data = typestore().serialize_cdr(deserialize(raw, TOPIC_TYPES[topic]), TOPIC_TYPES[topic])
        time_ns = max(int(time_ns), self._last_ns + 1)
        self._writer.write(self._connection(topic), time_ns, data)
        self._last_ns = time_ns
        if topic == SCENE_TOPIC:
            self._last_scene_us = value.timestamp_us
        self.count += 1

    def write_scene(self, scene: Scene) -> None:
        """Append one scene on ``/navscore/scene`` (bag time = its t0, kept strictly increasing)."""
        self._write(SCENE_TOPIC, scene_to_msg(scene, rosbags_factory()), scene.timestamp_us * 1000)
        self._last_scene_us = scene.timestamp_us

    def write_pool(self, pool: CandidatePool) -> None:
        """Append one candidate pool on ``/navscore/candidates`` (stamped with the last scene's t0)."""
        msg = pool_to_msg(pool, rosbags_factory(), self._last_scene_us)
        self._write(POOL_TOPIC, msg, self._last_scene_us * 1000)

    def close(self) -> None:
        if self._writer is not None:
            writer, self._writer = self._writer, None
            writer.close()


def write_scenes(bag_dir: str | os.PathLike, scenes: Iterable[Scene], *, pools: Iterable[CandidatePool] = ()) -> int:
    """Write ``scenes`` (then ``pools``) to a new bag; returns the number of messages written.

    Each pool is written right after the scene with its ``scene_token`` when that scene is in
    ``scenes``; the others go at the end.
    """
    by_token: dict[str, list[CandidatePool]] = {}
    for pool in pools:
        by_token.setdefault(pool.scene_token, []).append(pool)
    with BagWriter(bag_dir) as writer:
        for scene in scenes:
            writer.write_scene(scene)
            for pool in by_token.pop(scene.token, ()):
                writer.write_pool(pool)
        for rest in by_token.values():
            for pool in rest:
                writer.write_pool(pool)
        return writer.count


# --------------------------------------------------------------------------------------------------
# Reading
# --------------------------------------------------------------------------------------------------

@dataclass
class ReadStats:
    """Counters of one streaming read (filled while iterating)."""

    read: int = 0
    skipped: int = 0
    errors: list[str] = field(default_factory=list)


def _open_reader(path: Path):
    """An open rosbags Reader of a bag directory or a single ``.mcap`` file, or BagError."""
    from rosbags.rosbag2 import Reader

    if not path.exists():
        raise BagError(path, "does not exist")
    if path.is_dir():
        if not (path / "metadata.yaml").is_file():
            mcaps = sorted(p.name for p in path.glob("*.mcap"))
            hint = (f"; the writer probably died before closing it: rebuild a bag from what reached the disk "
                    f"with `navscore bags recover {path / mcaps[0]} OUT_DIR`") if mcaps else ""
            raise BagError(path, f"metadata.yaml is missing: not a rosbag2 directory{hint}")
    elif path.suffix != ".mcap":
        raise BagError(path, "expected a rosbag2 directory or a .mcap file")
    try:
        reader = Reader(path)
        reader.open()
    except Exception as exc:  # rosbags raises ReaderError, but also struct/zstd/OS errors on damaged files
        raise BagError(path, f"corrupt or truncated bag: {type(exc).__name__}: {exc}") from exc
    return reader


def _check_connections(path: Path, reader, msgtype: str) -> list:
    """Connections holding ``msgtype``, after checking topic types and message definitions against ours."""
    store = typestore()
    ours: dict[str, tuple[str, str]] = {}
    wanted = []
    for conn in reader.connections:
        expected = TOPIC_TYPES.get(conn.topic)
        if expected and conn.msgtype != expected:
            raise BagError(path, f"topic {conn.topic!r} holds {conn.msgtype!r}, expected {expected!r}")
        if conn.msgtype.startswith(f"{PKG}/"):
            if conn.msgtype not in store.types:
                raise BagError(path, f"unknown message type {conn.msgtype!r} on {conn.topic!r}: "
                                     f"not defined in {msg_dir()}")
            if conn.msgtype not in ours:
                ours[conn.msgtype] = (store.hash_rihs01(conn.msgtype),
                                      store.generate_msgdef(conn.msgtype, ros_version=2)[0])
            rihs01, text = ours[conn.msgtype]
            if conn.digest and conn.digest != rihs01:
                raise BagError(path, f"message definition mismatch for {conn.msgtype!r} on {conn.topic!r}: "
                                     f"bag hash {conn.digest}, ours {rihs01} (bag written with other msg_defs)")
            if not conn.digest and conn.msgdef.data and conn.msgdef.data.strip() != text.strip():
                raise BagError(path, f"message definition mismatch for {conn.msgtype!r} on {conn.topic!r}: "
                                     "the embedded definition text differs from msg_defs/")
        if conn.msgtype == msgtype:
            wanted.append(conn)
    return wanted


def _iter_decoded(bag: str | os.PathLike, msgtype: str, convert: Callable[[Any], Any], skip_bad: bool,
                  on_skip: Callable[[int, Exception], None] | None, stats: ReadStats | None) -> Iterator:
    path = Path(bag)
    stats = stats if stats is not None else ReadStats()
    reader = _open_reader(path)
    try:
        conns = _check_connections(path, reader, msgtype)
        if not conns:
            return
        index = -1
        messages = reader.messages(connections=conns)
        while True:
            try:
                item = next(messages)
            except StopIteration:
                break
            except Exception as exc:
                raise BagError(path, f"corrupt or truncated bag after message {index}: "
                                     f"{type(exc).__name__}: {exc}") from exc
            index += 1
            _, _, raw = item
            try:
                value = convert(deserialize(raw, msgtype))
            except Exception as exc:
                problem = f"{msgtype.rsplit('/', 1)[-1]} message {index} is bad: {type(exc).__name__}: {exc}"
                if not skip_bad:
                    raise BagError(path, problem) from exc
                stats.skipped += 1
                stats.errors.append(problem)
                if on_skip is not None:
                    on_skip(index, exc)
                continue
            stats.read += 1
            yield value
    finally:
        reader.close()


def read_scenes(bag: str | os.PathLike, *, skip_bad: bool = False,
                on_skip: Callable[[int, Exception], None] | None = None,
                stats: ReadStats | None = None) -> Iterator[Scene]:
    """Stream the scenes of a bag in write order (one message decoded at a time).

    ``skip_bad``: skip a message that fails to decode or validate (calling ``on_skip(index, error)``,
    counting it in ``stats``) instead of raising :class:`BagError`.
    """
    return _iter_decoded(bag, SCENE_TYPE, msg_to_scene, skip_bad, on_skip, stats)


def read_pools(bag: str | os.PathLike, *, skip_bad: bool = False,
               on_skip: Callable[[int, Exception], None] | None = None,
               stats: ReadStats | None = None) -> Iterator[CandidatePool]:
    """Stream the candidate pools of a bag in write order (see :func:`read_scenes`)."""
    return _iter_decoded(bag, POOL_TYPE, msg_to_pool, skip_bad, on_skip, stats)


def read_raw_scenes(bag: str | os.PathLike) -> Iterator[tuple[int, bytes]]:
    """Stream ``(bag time ns, CDR bytes)`` of the Scene messages, checked like :func:`read_scenes` but not
    decoded (the replay node publishes these bytes as they are)."""
    path = Path(bag)
    reader = _open_reader(path)
    try:
        conns = _check_connections(path, reader, SCENE_TYPE)
        try:
            for _, time_ns, raw in reader.messages(connections=conns):
                yield time_ns, bytes(raw)
        except Exception as exc:
            raise BagError(path, f"corrupt or truncated bag: {type(exc).__name__}: {exc}") from exc
    finally:
        reader.close()


def recover(mcap_file: str | os.PathLike, out_dir: str | os.PathLike) -> int:
    """Rebuild a proper bag from the ``.mcap`` of a writer that died (no summary, footer or
    ``metadata.yaml``); returns the number of messages recovered.

    rosbags cannot open such a file (it needs the footer), but the ``mcap`` stream reader reads records
    in order up to the damage: every complete chunk is recovered, the torn last chunk is dropped.
    Messages are re-checked (decoded and validated) on the way; message definitions are compared with ours.
    """
    from mcap.exceptions import McapError
    from mcap.records import Channel, Message, Schema
    from mcap.stream_reader import StreamReader

    src = Path(mcap_file)
    if not src.is_file():
        raise BagError(src, "does not exist (expected the .mcap file of a damaged bag)")
    store = typestore()
    schemas: dict[int, Schema] = {}
    topics: dict[int, str] = {}
    def records(stream):
        """The file's records in order, ending quietly at the torn end of the file."""
        try:
            yield from StreamReader(stream).records
        except (McapError, EOFError, struct.error) as exc:
            records.torn = f"{type(exc).__name__}: {exc}"

    records.torn = ""
    with src.open("rb") as stream, BagWriter(out_dir) as writer:
        for record in records(stream):
            if isinstance(record, Schema):
                schemas[record.id] = record
            elif isinstance(record, Channel):
                schema = schemas.get(record.schema_id)
                expected = TOPIC_TYPES.get(record.topic)
                if expected is None:
                    continue
                if schema is None or schema.name != expected:
                    raise BagError(src, f"topic {record.topic!r} holds {schema.name if schema else '?'!r}, "
                                        f"expected {expected!r}")
                ours = store.generate_msgdef(expected, ros_version=2)[0]
                if schema.data.decode().strip() != ours.strip():
                    raise BagError(src, f"message definition mismatch for {expected!r}: differs from msg_defs/")
                topics[record.id] = record.topic
            elif isinstance(record, Message) and record.channel_id in topics:
                try:
                    writer.write_raw(topics[record.channel_id], record.data, record.log_time)
                except (ValueError, struct.error) as exc:
                    raise BagError(src, f"message {writer.count} is bad: {type(exc).__name__}: {exc}") from exc
        return writer.count


# --------------------------------------------------------------------------------------------------
# Summary (navscore bags info)
# --------------------------------------------------------------------------------------------------

@dataclass
class BagInfo:
    """What ``navscore bags info`` prints. Times are bag times [ns]; scene times are t0 [us]."""

    path: str
    topics: dict[str, tuple[str, int]]  # topic -> (type, message count)
    scenes: int
    logs: dict[str, int]  # log name -> scenes
    splits: dict[str, int]
    pools: int
    planners: dict[str, int]
    start_ns: int
    end_ns: int
    scene_t0_min_us: int | None
    scene_t0_max_us: int | None
    size_bytes: int

    def lines(self) -> list[str]:
        span = (self.end_ns - self.start_ns) / 1e9 if self.scenes or self.pools else 0.0
        out = [
            f"bag:      {self.path}",
            f"size:     {self.size_bytes / 1024:.1f} KiB",
            "topics:",
            *[f"  {t:<24} {typ:<32} {n:>7} msgs" for t, (typ, n) in sorted(self.topics.items())],
            f"scenes:   {self.scenes}",
            f"logs:     {len(self.logs)}" + (f"  ({', '.join(f'{k}: {v}' for k, v in sorted(self.logs.items()))})"
                                             if self.logs else ""),
            "splits:   " + (", ".join(f"{k or '(none)'}: {v}" for k, v in sorted(self.splits.items())) or "-"),
            f"pools:    {self.pools}" + (f"  ({', '.join(f'{k}: {v}' for k, v in sorted(self.planners.items()))})"
                                         if self.planners else ""),
            f"bag time: {self.start_ns} .. {self.end_ns} ns  ({span:.3f} s)",
        ]
        if self.scene_t0_min_us is not None:
            out.append(f"scene t0: {self.scene_t0_min_us} .. {self.scene_t0_max_us} us  "
                       f"({(self.scene_t0_max_us - self.scene_t0_min_us) / 1e6:.3f} s)")
        return out


def bag_info(bag: str | os.PathLike) -> BagInfo:
    """Summarise a bag by streaming it once (scenes are decoded and validated on the way)."""
    path = Path(bag)
    reader = _open_reader(path)
    try:
        topics: dict[str, tuple[str, int]] = {}
        for conn in reader.connections:
            typ, n = topics.get(conn.topic, (conn.msgtype, 0))
            topics[conn.topic] = (typ, n + conn.msgcount)
        start, end = reader.start_time, reader.end_time
        _check_connections(path, reader, SCENE_TYPE)
    finally:
        reader.close()
    logs: Counter[str] = Counter()
    splits: Counter[str] = Counter()
    t0s = []
    for scene in read_scenes(path):
        logs[scene.log_name] += 1
        splits[scene.split] += 1
        t0s.append(scene.timestamp_us)
    planners: Counter[str] = Counter(p.planner for p in read_pools(path))
    files = [path] if path.is_file() else list(path.iterdir())
    has_msgs = bool(t0s) or bool(planners)
    return BagInfo(
        path=str(path),
        topics=topics,
        scenes=len(t0s),
        logs=dict(logs),
        splits=dict(splits),
        pools=sum(planners.values()),
        planners=dict(planners),
        start_ns=start if has_msgs else 0,
        end_ns=max(end - 1, start) if has_msgs else 0,
        scene_t0_min_us=min(t0s) if t0s else None,
        scene_t0_max_us=max(t0s) if t0s else None,
        size_bytes=sum(f.stat().st_size for f in files if f.is_file()),
    )
