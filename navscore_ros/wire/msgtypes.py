"""Our ``.msg`` definitions for rosbags: where the ``.msg`` files are, the typestore of ``navscore_msgs``, CDR
decoding, the rosbags message factory.

The typestore is built from the ``.msg`` files of ``msg_defs/msg/`` (the same text colcon compiles into
``navscore_msgs``); ``std_msgs``, ``builtin_interfaces`` come from rosbags' ``Stores.ROS2_KILTED``. Its
RIHS01 hashes equal the ones rosidl writes (tested), so the writer can embed each message definition and
its hash in a bag and ``ros2 bag``, Foxglove and ``mcap-ros2-support`` decode our bags without our package.

:func:`deserialize` decodes CDR bytes like rosbags does but also accepts rclpy's bytes, which can end with
a few padding bytes (docs/ros2_setup.md, pitfall 9). :func:`rosbags_factory` is the rosbags message
factory of the field mapping (``mapping.py``).
"""

from __future__ import annotations

import functools
import os
import struct
from pathlib import Path

from rosbags.interfaces import Nodetype
from rosbags.serde import SerdeError
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from navscore_ros.foundation.paths import CHECKOUT
from navscore_ros.wire.errors import BagError
from navscore_ros.wire.mapping import MessageFactory
from navscore_ros.wire.names import MSG_PACKAGE

#: ``share/<package>/msg`` below a prefix of ``$AMENT_PREFIX_PATH`` (an installed ``navscore_msgs``).
_SHARE_MSG = Path("share") / MSG_PACKAGE / "msg"


def msg_dir() -> Path:
    """Directory of our ``.msg`` files: ``$NAVSCORE_MSG_DIR``, else ``msg_defs/msg`` of this checkout, else
    ``share/navscore_msgs/msg`` of the first ``$AMENT_PREFIX_PATH`` prefix that has it (a non-symlink ROS
    install). Raises :class:`BagError` when none exists."""
    if env := os.environ.get("NAVSCORE_MSG_DIR"):
        return Path(env)
    source = CHECKOUT / "msg_defs" / "msg"
    if source.is_dir():
        return source
    prefixes = [p for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    for prefix in prefixes:
        installed = Path(prefix) / _SHARE_MSG
        if installed.is_dir():
            return installed
    raise BagError(source, f"no {MSG_PACKAGE} message definitions: not in this checkout, $NAVSCORE_MSG_DIR unset, "
                           f"and no {_SHARE_MSG} under $AMENT_PREFIX_PATH ({os.pathsep.join(prefixes) or 'unset'})")


@functools.cache
def typestore():
    """The rosbags typestore: ROS 2 Kilted's standard types plus every ``navscore_msgs`` message of
    :func:`msg_dir`."""
    texts = {path.stem: path.read_text(encoding="utf-8") for path in sorted(msg_dir().glob("*.msg"))}
    if "Scene" not in texts:
        raise BagError(msg_dir(), f"no Scene.msg found: cannot build the {MSG_PACKAGE} typestore")
    return build_typestore(texts)


def build_typestore(texts: dict[str, str]):
    """ROS 2 Kilted's standard types plus ``navscore_msgs`` messages from ``{short name: .msg text}``
    (tests build the typestore of an older definition with it).

    Types are registered in dependency order (a type after the ones it nests), which rosbags needs to
    generate the nested message classes and the RIHS01 hashes.
    """
    store = get_typestore(Stores.ROS2_KILTED)
    pending = {}
    for name, text in texts.items():
        pending.update(get_types_from_msg(text, f"{MSG_PACKAGE}/msg/{name}"))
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
