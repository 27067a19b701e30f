"""Writing scene bags: :class:`BagWriter` (streaming) and :func:`write_scenes`.

A scene bag is a rosbag2 directory (``metadata.yaml`` + one zstd-chunked ``.mcap``) written with the
``rosbags`` library only, so no ROS runtime is needed. Topics (``TOPIC_TYPES``)::

    /navscore/scene       navscore_msgs/msg/Scene          (one per scene)
    /navscore/candidates  navscore_msgs/msg/CandidatePool  (optional, one per scene and planner)
    /navscore/selection   navscore_msgs/msg/Selection      (optional: a recorded run, one per pool)

Use::

    write_scenes("bags/mine", scenes, pools=pools)        # -> number of messages written
    with BagWriter("bags/big") as w:                      # streaming write
        w.write_scene(scene); w.write_pool(pool)

Time: a message's bag timestamp is its scene's t0 (``timestamp_us`` in ns), pushed forward to keep the
bag strictly increasing in write order (a pool gets the next nanosecond after its scene). Readers
(indexed or not) therefore return messages exactly in the order they were written.

QoS: ``BagWriter(path, qos={topic: Qos})`` records the offered QoS profile of a topic in
``metadata.yaml`` (``offered_qos_profiles``, as ``ros2 bag record`` does); :func:`qos` builds one.

Crash safety: :class:`BagWriter` used as a context manager closes the bag (index, summary and
``metadata.yaml``) also when the ``with`` body raises. A process that dies hard leaves a ``.mcap`` without
summary or footer: ``recovery.recover`` rebuilds a bag from it, up to the last chunk that reached the disk.
rosbags closes a chunk at 1 MiB; :meth:`BagWriter.flush` closes the pending chunk early and flushes the
file, so a recorder that flushes every second loses at most a second to SIGKILL.
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.rosbag2 import StoragePlugin, Writer, WriterError
from rosbags.rosbag2.enums import CompressionFormat, CompressionMode

from navscore_ros.core.data.bags.errors import BagError
from navscore_ros.core.data.bags.mapping import (
    msg_to_pool,
    msg_to_scene,
    msg_to_selection,
    pool_to_msg,
    scene_to_msg,
    selection_to_msg,
)
from navscore_ros.core.data.bags.msgtypes import deserialize, rosbags_factory, typestore
from navscore_ros.core.scene import CandidatePool, Scene, Selection
from navscore_ros.names import CANDIDATES_TOPIC, POOL_TYPE, SCENE_TOPIC, SCENE_TYPE, SELECTION_TOPIC, SELECTION_TYPE

#: The topics of a scene bag and the message type each holds.
TOPIC_TYPES = {SCENE_TOPIC: SCENE_TYPE, CANDIDATES_TOPIC: POOL_TYPE, SELECTION_TOPIC: SELECTION_TYPE}
#: How a raw message of each topic is decoded into its validated dataclass (nothing unreadable enters a bag).
_CONVERT = {SCENE_TOPIC: msg_to_scene, CANDIDATES_TOPIC: msg_to_pool, SELECTION_TOPIC: msg_to_selection}

_ZERO = QosTime(0, 0)
_INFINITE = QosTime(0x7FFFFFFF, 0xFFFFFFFF)  # rmw's "infinite" duration, as rosbag2 writes it


def qos(depth: int = 10, reliable: bool = True, transient_local: bool = False, keep_all: bool = False) -> Qos:
    """A rosbags QoS profile for ``metadata.yaml`` (deadline, lifespan and lease infinite; automatic liveliness)."""
    return Qos(history=QosHistory.KEEP_ALL if keep_all else QosHistory.KEEP_LAST, depth=int(depth),
               reliability=QosReliability.RELIABLE if reliable else QosReliability.BEST_EFFORT,
               durability=QosDurability.TRANSIENT_LOCAL if transient_local else QosDurability.VOLATILE,
               deadline=_INFINITE, lifespan=_INFINITE, liveliness=QosLiveliness.AUTOMATIC,
               liveliness_lease_duration=_INFINITE, avoid_ros_namespace_conventions=False)


class BagWriter:
    """Streaming writer of a scene bag (rosbag2 directory, MCAP storage, zstd chunks).

    ``bag_dir`` must not exist yet. Use as a context manager; the bag is closed (summary, index and
    ``metadata.yaml`` written) also when the ``with`` body raises. Scenes are validated dataclasses, so
    anything written can be read back. ``qos``: offered QoS profiles per topic for ``metadata.yaml``
    (a list of profiles, one per publisher, or one profile).
    """

    def __init__(self, bag_dir: str | os.PathLike, qos: dict[str, Qos | list[Qos]] | None = None):
        self.path = Path(bag_dir)
        self.qos = dict(qos or {})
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
            profiles = self.qos.get(topic, ())
            profiles = [profiles] if isinstance(profiles, Qos) else list(profiles)
            self._conns[topic] = self._writer.add_connection(topic, TOPIC_TYPES[topic], typestore=typestore(),
                                                             offered_qos_profiles=profiles)
        return self._conns[topic]

    def _write(self, topic: str, msg, time_ns: int) -> None:
        time_ns = max(int(time_ns), self._last_ns + 1)
        data = typestore().serialize_cdr(msg, TOPIC_TYPES[topic])
        self._writer.write(self._connection(topic), time_ns, data)
        self._last_ns = time_ns
        self.count += 1

    def write_raw(self, topic: str, raw: bytes, time_ns: int | None = None):
        """Append already-serialized CDR bytes on ``topic`` (one of ``TOPIC_TYPES``); they are decoded first
        (and must validate) so that nothing unreadable enters a bag. ``time_ns`` None: the message's header
        stamp (kept strictly increasing in write order). Returns the decoded dataclass."""
        if topic not in TOPIC_TYPES:
            raise BagError(self.path, f"unknown topic {topic!r}: expected one of {sorted(TOPIC_TYPES)}")
        msg = deserialize(raw, TOPIC_TYPES[topic])
        value = _CONVERT[topic](msg)
        if time_ns is None:
            time_ns = int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)
        data = typestore().serialize_cdr(msg, TOPIC_TYPES[topic])
        time_ns = max(int(time_ns), self._last_ns + 1)
        self._writer.write(self._connection(topic), time_ns, data)
        self._last_ns = time_ns
        if topic == SCENE_TOPIC:
            self._last_scene_us = value.timestamp_us
        self.count += 1
        return value

    def write_scene(self, scene: Scene) -> None:
        """Append one scene on ``/navscore/scene`` (bag time = its t0, kept strictly increasing)."""
        self._write(SCENE_TOPIC, scene_to_msg(scene, rosbags_factory()), scene.timestamp_us * 1000)
        self._last_scene_us = scene.timestamp_us

    def write_pool(self, pool: CandidatePool) -> None:
        """Append one candidate pool on ``/navscore/candidates`` (stamped with the last scene's t0)."""
        msg = pool_to_msg(pool, rosbags_factory(), self._last_scene_us)
        self._write(CANDIDATES_TOPIC, msg, self._last_scene_us * 1000)

    def write_selection(self, selection: Selection) -> None:
        """Append one selection on ``/navscore/selection`` (stamped with the last scene's t0)."""
        msg = selection_to_msg(selection, rosbags_factory(), self._last_scene_us)
        self._write(SELECTION_TOPIC, msg, self._last_scene_us * 1000)

    def flush(self) -> None:
        """Close the pending chunk and flush the file: everything written so far survives a SIGKILL
        (``navscore bags recover``). Small chunks compress a little worse; call it every second or so, not
        per message. Uses rosbags' MCAP writer internals (rosbags is pinned in requirements.txt)."""
        storage = getattr(self._writer, "storage", None)
        if storage is None:
            return
        if storage.chunk.bio.tell():
            storage.close_chunk()
        storage.bio.flush()
        os.fsync(storage.bio.fileno())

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
