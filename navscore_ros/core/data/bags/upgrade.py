"""Re-writing a bag recorded with older ``navscore_msgs`` definitions: :func:`upgrade` (``navscore bags upgrade``).

Readers refuse a bag whose embedded message definitions differ from ``msg_defs/`` (its RIHS01 hash names
the mismatch), because decoding bytes with the wrong layout gives wrong numbers. When a definition
changes on purpose (``Trajectory.poses``: ``float64[24]`` -> ``float64[]``), old bags are converted once:
every message is decoded with the definitions the bag itself carries (rosbags builds the types from each
connection's embedded ``.msg`` text), mapped to the validated dataclasses by the same field mapping as the
readers (``mapping.msg_to_*``; the fields' names are what both versions share) and written with the
current definitions by :class:`BagWriter` (staged; ``replace`` swaps the bag files of an existing
directory and keeps its README/NOTICE). Order, topics and offered QoS profiles are kept; decoded
contents are identical (``navscore bags diff`` says so), except one thing an older bag cannot hold: a pool
or selection without ``scene_sha256`` (recorded before the field existed, or '' = unknown) is given the
checksum of the scene of its token recorded before it in the same bag (``scene.scene_sha256``); one whose
scene is not in the bag stays unknown. A checksum already recorded is kept as it is.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from navscore_ros.core.data.bags.reader import open_reader
from navscore_ros.core.data.bags.writer import TOPIC_TYPES, BagWriter
from navscore_ros.core.scene import CandidatePool, Scene, Selection, scene_sha256
from navscore_ros.wire.errors import BagError
from navscore_ros.wire.mapping import msg_to_pool, msg_to_scene, msg_to_selection
from navscore_ros.wire.names import CANDIDATES_TOPIC, SCENE_TOPIC, SELECTION_TOPIC


def _bag_typestore(path: Path, conn):
    """A typestore holding ``conn``'s message type as the bag's embedded definition describes it."""
    if not conn.msgdef.data:
        raise BagError(path, f"topic {conn.topic!r} carries no message definition: cannot decode it without ours")
    store = get_typestore(Stores.ROS2_KILTED)
    try:
        store.register(get_types_from_msg(conn.msgdef.data, conn.msgtype))
    except Exception as exc:  # rosbags raises several parse errors
        raise BagError(path, f"unreadable message definition on {conn.topic!r}: {type(exc).__name__}: {exc}") from exc
    return store


def _with_scene_sha256(value: CandidatePool | Selection, sha_of: dict[str, str]):
    """``value`` with an unknown ``scene_sha256`` filled in from the recorded scene of its token, if any."""
    if value.scene_sha256 or value.scene_token not in sha_of:
        return value
    return dataclasses.replace(value, scene_sha256=sha_of[value.scene_token])


def upgrade(src: str | os.PathLike, out: str | os.PathLike, *, replace: bool = False) -> int:
    """Re-write the bag ``src`` at ``out`` with the current message definitions; returns the number of
    messages written. ``out`` may be ``src`` itself with ``replace=True`` (the bag is read completely before
    the new one is moved into place)."""
    path = Path(src)
    reader = open_reader(path)
    try:
        conns = []
        for conn in reader.connections:
            expected = TOPIC_TYPES.get(conn.topic)
            if expected is None:
                continue
            if conn.msgtype != expected:
                raise BagError(path, f"topic {conn.topic!r} holds {conn.msgtype!r}, expected {expected!r}")
            conns.append(conn)
        stores = {conn.id: _bag_typestore(path, conn) for conn in conns}
        qos = {conn.topic: list(conn.ext.offered_qos_profiles) for conn in conns}
        with BagWriter(out, qos=qos, replace=replace) as writer:
            write = {SCENE_TOPIC: (msg_to_scene, writer.write_scene),
                     CANDIDATES_TOPIC: (msg_to_pool, writer.write_pool),
                     SELECTION_TOPIC: (msg_to_selection, writer.write_selection)}
            sha_of: dict[str, str] = {}  # scene token -> scene_sha256 of the last scene of that token
            for conn, _, raw in reader.messages(connections=conns):
                convert, put = write[conn.topic]
                try:
                    value = convert(stores[conn.id].deserialize_cdr(raw, conn.msgtype))
                except Exception as exc:
                    raise BagError(path, f"message {writer.count} on {conn.topic!r} is bad: "
                                         f"{type(exc).__name__}: {exc}") from exc
                if isinstance(value, Scene):
                    sha_of[value.token] = scene_sha256(value)
                else:
                    value = _with_scene_sha256(value, sha_of)
                put(value)
        return writer.count
    finally:
        reader.close()
