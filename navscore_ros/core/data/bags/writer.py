"""Writing scene bags: :class:`BagWriter` (streaming) and :func:`write_scenes`.

A scene bag is a rosbag2 directory (``metadata.yaml`` + one zstd-chunked ``.mcap``) written with the
``rosbags`` library only, so no ROS runtime is needed. Topics (``TOPIC_TYPES``)::

    /navscore/scene       navscore_msgs/msg/Scene          (one per scene)
    /navscore/candidates  navscore_msgs/msg/CandidatePool  (optional, one per scene and planner)

Use::

    write_scenes("bags/mine", scenes, pools=pools)        # -> number of messages written
    with BagWriter("bags/big") as w:                      # streaming write
        w.write_scene(scene); w.write_pool(pool)

Time: a message's bag timestamp is its scene's t0 (``timestamp_us`` in ns), pushed forward to keep the
bag strictly increasing in write order (a pool gets the next nanosecond after its scene). Readers
(indexed or not) therefore return messages exactly in the order they were written.

Crash safety: :class:`BagWriter` used as a context manager closes the bag (index, summary and
``metadata.yaml``) also when the ``with`` body raises. A process that dies hard leaves a ``.mcap`` without
summary or footer: ``recovery.recover`` rebuilds a bag from it.
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from rosbags.rosbag2 import StoragePlugin, Writer, WriterError
from rosbags.rosbag2.enums import CompressionFormat, CompressionMode

from navscore_ros.core.data.bags.errors import BagError
from navscore_ros.core.data.bags.mapping import msg_to_pool, msg_to_scene, pool_to_msg, scene_to_msg
from navscore_ros.core.data.bags.msgtypes import deserialize, rosbags_factory, typestore
from navscore_ros.core.scene import CandidatePool, Scene
from navscore_ros.names import CANDIDATES_TOPIC, POOL_TYPE, SCENE_TOPIC, SCENE_TYPE

#: The topics of a scene bag and the message type each holds.
TOPIC_TYPES = {SCENE_TOPIC: SCENE_TYPE, CANDIDATES_TOPIC: POOL_TYPE}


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
        msg = deserialize(raw, TOPIC_TYPES[topic])
        value = convert(msg)
        data = typestore().serialize_cdr(msg, TOPIC_TYPES[topic])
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
        self._write(CANDIDATES_TOPIC, msg, self._last_scene_us * 1000)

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
