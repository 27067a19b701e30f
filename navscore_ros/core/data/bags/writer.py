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

Nothing lost, nothing half-written: a bag is written into a staging directory beside its target,
``.<name>.partial/<name>/``, and renamed into place only when it is complete and holds at least one
message. Until then the target is untouched: a new path does not exist yet, and an existing bag (only
with ``replace=True``) keeps every byte. An error or Ctrl-C in the ``with`` body removes the staging
directory and leaves the target as it was; an empty result raises :class:`EmptyBagError` (nothing
written). Replacing swaps only the bag files (``metadata.yaml``, ``*.mcap``): other files of the target
directory (README.md, NOTICE) are carried over. Every command and node that writes a bag goes through
:class:`BagWriter`, so this holds for all of them.

Crash safety: a recorder (``keep_partial=True``) keeps what it wrote also when the ``with`` body raises
(the bag is closed and renamed into place). A process that dies hard leaves the staging directory with a
``.mcap`` without summary or footer: ``recovery.recover`` rebuilds a bag from it, up to the last chunk
that reached the disk, and the next writer to the same target refuses to start until it is dealt with.
rosbags closes a chunk at 1 MiB; :meth:`BagWriter.flush` closes the pending chunk early and flushes the
file, so a recorder that flushes every second loses at most a second to SIGKILL.
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.rosbag2 import StoragePlugin, Writer, WriterError
from rosbags.rosbag2.enums import CompressionFormat, CompressionMode

from navscore_ros.core.scene import CandidatePool, Scene, Selection
from navscore_ros.wire.errors import BagError
from navscore_ros.wire.mapping import (
    msg_to_pool,
    msg_to_scene,
    msg_to_selection,
    pool_to_msg,
    scene_to_msg,
    selection_to_msg,
)
from navscore_ros.wire.msgtypes import deserialize, rosbags_factory, typestore
from navscore_ros.wire.names import (
    CANDIDATES_TOPIC,
    POOL_TYPE,
    SCENE_TOPIC,
    SCENE_TYPE,
    SELECTION_TOPIC,
    SELECTION_TYPE,
)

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


#: The files of a rosbag2 directory; replacing a bag swaps these and keeps everything else there.
BAG_FILES = ("metadata.yaml", "*.mcap")


class BagWriter:
    """Streaming writer of a scene bag (rosbag2 directory, MCAP storage, zstd chunks).

    ``bag_dir`` must not exist unless ``replace`` (then only its bag files are swapped, see the module
    docstring). The bag is written to :attr:`staging` and moved to ``bag_dir`` by :meth:`close` when it
    holds at least one message. Use as a context manager: an exception in the body discards the staged bag
    (``keep_partial=True``: closes and keeps it, for recorders). Scenes are validated dataclasses, so
    anything written can be read back. ``qos``: offered QoS profiles per topic for ``metadata.yaml`` (a
    list of profiles, one per publisher, or one profile).
    """

    def __init__(self, bag_dir: str | os.PathLike, qos: dict[str, Qos | list[Qos]] | None = None, *,
                 replace: bool = False, keep_partial: bool = False):
        self.path = Path(bag_dir)
        self.qos = dict(qos or {})
        self.replace = replace
        self.keep_partial = keep_partial
        self.count = 0
        self._writer = None
        self._conns: dict[str, Any] = {}
        self._last_ns = -1
        self._last_scene_us: int = 0

    @property
    def staging(self) -> Path:
        """Where the bag is written until it is complete: ``<parent>/.<name>.partial/<name>``."""
        return self.path.parent / f".{self.path.name}.partial" / self.path.name

    def __enter__(self) -> BagWriter:
        self.open()
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is not None and not self.keep_partial:
            self.discard()
        else:
            self.close()

    def open(self) -> None:
        if self.path.exists() and not self.replace:
            raise BagError(self.path, "exists already; a bag is never overwritten unless asked (pass --replace where "
                                      "a command offers it: only the bag files are swapped, other files kept; or "
                                      "remove it first)")
        if self.path.exists() and not self.path.is_dir():
            raise BagError(self.path, "is not a directory: cannot replace it with a bag")
        root = self.staging.parent
        if root.exists():
            raise BagError(self.path, f"{root} exists: another writer is writing this bag, or one died. Recover its "
                                      f"data with `navscore bags recover {self.staging}/{self.path.name}.mcap OUT` "
                                      f"or remove {root}")
        try:
            root.mkdir(parents=True)
            self._writer = Writer(self.staging, version=9, storage_plugin=StoragePlugin.MCAP)
            self._writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
            self._writer.open()
        except (WriterError, OSError) as exc:
            shutil.rmtree(root, ignore_errors=True)
            self._writer = None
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
        """Finish the bag and move it into place; a bag without messages is discarded instead
        (:class:`EmptyBagError`), leaving the target as it was. Idempotent."""
        if self._writer is None:
            return
        writer, self._writer = self._writer, None
        try:
            writer.close()
        except BaseException:
            shutil.rmtree(self.staging.parent, ignore_errors=True)
            raise
        if self.count == 0:
            shutil.rmtree(self.staging.parent, ignore_errors=True)
            raise EmptyBagError(self.path, "no messages to write: nothing written"
                                + (", the existing bag is left as it was" if self.path.exists() else ""))
        _move_into_place(self.staging, self.path)

    def discard(self) -> None:
        """Drop the staged bag (an error or interrupt while writing, or what a killed writer left in
        :attr:`staging`): the target is left as it was."""
        if self._writer is not None:
            writer, self._writer = self._writer, None
            try:
                writer.close()
            except Exception:  # noqa: BLE001 - the staged files are deleted anyway
                pass
        shutil.rmtree(self.staging.parent, ignore_errors=True)


class EmptyBagError(BagError):
    """A bag would hold no message: nothing is written (an existing bag at the path is not touched)."""


def _bag_files(bag_dir: Path) -> list[Path]:
    return [f for pattern in BAG_FILES for f in sorted(bag_dir.glob(pattern))]


def _move_into_place(staged: Path, target: Path) -> None:
    """Rename the complete bag ``staged`` to ``target``. An existing ``target`` directory is swapped whole:
    its non-bag files are first copied into ``staged``, then ``target`` is renamed aside, ``staged`` renamed
    in and the old one deleted, so at no point does ``target`` hold a mix of old and new files."""
    root = staged.parent
    if target.exists():
        keep = set(_bag_files(target))
        for item in sorted(target.iterdir()):
            if item not in keep:
                (shutil.copytree if item.is_dir() else shutil.copy2)(item, staged / item.name)
        old = root / f"{target.name}.old"
        target.rename(old)
    staged.rename(target)
    shutil.rmtree(root)


def write_scenes(bag_dir: str | os.PathLike, scenes: Iterable[Scene], *, pools: Iterable[CandidatePool] = (),
                 replace: bool = False) -> int:
    """Write ``scenes`` (then ``pools``) to a new bag (``replace``: swap an existing one's bag files);
    returns the number of messages written. No scene and no pool: :class:`EmptyBagError`.

    Each pool is written right after the scene with its ``scene_token`` when that scene is in
    ``scenes``; the others go at the end.
    """
    by_token: dict[str, list[CandidatePool]] = {}
    for pool in pools:
        by_token.setdefault(pool.scene_token, []).append(pool)
    with BagWriter(bag_dir, replace=replace) as writer:
        for scene in scenes:
            writer.write_scene(scene)
            for pool in by_token.pop(scene.token, ()):
                writer.write_pool(pool)
        for rest in by_token.values():
            for pool in rest:
                writer.write_pool(pool)
        return writer.count
