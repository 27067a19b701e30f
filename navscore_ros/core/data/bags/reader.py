"""Reading scene bags: :func:`read_scenes`, :func:`read_pools` (streaming), :class:`ReadStats`, and the
checks every reader runs on a bag's connections.

Use::

    for scene in read_scenes("bags/mine"): ...            # streaming: memory independent of bag size
    for pool in read_pools("bags/mine"): ...
    for sel in read_selections("runs/demo/bag"): ...      # a recorded run (selection_recorder_node)

Paths: a bag directory, or a single complete ``.mcap`` file.

Messages come back in write order (see ``writer.py``). Every problem raises :class:`BagError` (see
``errors.py``). A bad single message raises by default (bags are our own data: silently dropping scenes
would skew every statistic); ``skip_bad=True`` skips it instead, calls ``on_skip(index, error)`` and counts
it in :attr:`ReadStats.skipped` (the replay node uses this to log and keep going).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rosbags.rosbag2 import Reader

from navscore_ros.core.data.bags.writer import TOPIC_TYPES
from navscore_ros.core.scene import CandidatePool, Scene, Selection
from navscore_ros.wire.errors import BagError
from navscore_ros.wire.mapping import msg_to_pool, msg_to_scene, msg_to_selection
from navscore_ros.wire.msgtypes import deserialize, msg_dir, typestore
from navscore_ros.wire.names import MSG_PACKAGE, POOL_TYPE, SCENE_TYPE, SELECTION_TYPE


@dataclass
class ReadStats:
    """Counters of one streaming read (filled while iterating)."""

    read: int = 0
    skipped: int = 0
    errors: list[str] = field(default_factory=list)


def open_reader(path: Path):
    """An open rosbags Reader of a bag directory or a single ``.mcap`` file, or BagError."""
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


def check_connections(path: Path, reader, msgtype: str) -> list:
    """Connections holding ``msgtype``, after checking topic types and message definitions against ours."""
    store = typestore()
    ours: dict[str, tuple[str, str]] = {}
    wanted = []
    for conn in reader.connections:
        expected = TOPIC_TYPES.get(conn.topic)
        if expected and conn.msgtype != expected:
            raise BagError(path, f"topic {conn.topic!r} holds {conn.msgtype!r}, expected {expected!r}")
        if conn.msgtype.startswith(f"{MSG_PACKAGE}/"):
            if conn.msgtype not in store.types:
                raise BagError(path, f"unknown message type {conn.msgtype!r} on {conn.topic!r}: "
                                     f"not defined in {msg_dir()}")
            if conn.msgtype not in ours:
                ours[conn.msgtype] = (store.hash_rihs01(conn.msgtype),
                                      store.generate_msgdef(conn.msgtype, ros_version=2)[0])
            rihs01, text = ours[conn.msgtype]
            if conn.digest and conn.digest != rihs01:
                raise BagError(path, f"message definition mismatch for {conn.msgtype!r} on {conn.topic!r}: "
                                     f"bag hash {conn.digest}, ours {rihs01} (bag written with other msg_defs; "
                                     f"convert it with `navscore bags upgrade {path} NEW_DIR`)")
            if not conn.digest and conn.msgdef.data and conn.msgdef.data.strip() != text.strip():
                raise BagError(path, f"message definition mismatch for {conn.msgtype!r} on {conn.topic!r}: "
                                     "the embedded definition text differs from msg_defs/ (convert it with "
                                     f"`navscore bags upgrade {path} NEW_DIR`)")
        if conn.msgtype == msgtype:
            wanted.append(conn)
    return wanted


def _iter_decoded(bag: str | os.PathLike, msgtype: str, convert: Callable[[Any], Any], skip_bad: bool,
                  on_skip: Callable[[int, Exception], None] | None, stats: ReadStats | None,
                  with_raw: bool = False) -> Iterator:
    path = Path(bag)
    stats = stats if stats is not None else ReadStats()
    reader = open_reader(path)
    try:
        conns = check_connections(path, reader, msgtype)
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
            yield (value, bytes(raw)) if with_raw else value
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


def read_scene_messages(bag: str | os.PathLike, *, skip_bad: bool = False,
                        on_skip: Callable[[int, Exception], None] | None = None,
                        stats: ReadStats | None = None) -> Iterator[tuple[Scene, bytes]]:
    """Like :func:`read_scenes`, each scene with its message as stored: CDR bytes of ``navscore_msgs/msg/Scene``
    (the connections' definitions checked against ours), which a ROS publisher sends as they are
    (``scene_replay_node``: no re-encoding). Each message is still decoded and validated; a bad one is skipped
    or raises as in :func:`read_scenes`."""
    return _iter_decoded(bag, SCENE_TYPE, msg_to_scene, skip_bad, on_skip, stats, with_raw=True)


def read_pools(bag: str | os.PathLike, *, skip_bad: bool = False,
               on_skip: Callable[[int, Exception], None] | None = None,
               stats: ReadStats | None = None) -> Iterator[CandidatePool]:
    """Stream the candidate pools of a bag in write order (see :func:`read_scenes`)."""
    return _iter_decoded(bag, POOL_TYPE, msg_to_pool, skip_bad, on_skip, stats)



def read_selections(bag: str | os.PathLike, *, skip_bad: bool = False,
                    on_skip: Callable[[int, Exception], None] | None = None,
                    stats: ReadStats | None = None) -> Iterator[Selection]:
    """Stream the scorer selections of a recorded bag in write order (see :func:`read_scenes`)."""
    return _iter_decoded(bag, SELECTION_TYPE, msg_to_selection, skip_bad, on_skip, stats)
