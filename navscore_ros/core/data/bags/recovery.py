"""Recovering the bag of a writer that died: :func:`recover` (``navscore bags recover FILE.mcap OUT_DIR``).

If the process dies hard (SIGKILL, power loss), the bag directory holds a ``.mcap`` without summary or
footer and no ``metadata.yaml``. rosbags cannot open that file (it requires the footer: "File end magic is
invalid"), so :func:`recover` streams it with the ``mcap`` library's record reader and rewrites every
message of the complete chunks into a new bag. Messages still buffered in the unfinished chunk (rosbags
closes a chunk at 1 MiB) are lost. Both behaviours are tested in ``tests/core/data/test_bags.py``.
"""

from __future__ import annotations

import os
import struct
from collections.abc import Iterator
from pathlib import Path

from mcap.exceptions import McapError
from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import MCAP0_MAGIC  # the first bytes of every MCAP file

from navscore_ros.core.data.bags.writer import TOPIC_TYPES, BagWriter, EmptyBagError
from navscore_ros.wire.errors import BagError
from navscore_ros.wire.msgtypes import typestore


def _records(stream) -> Iterator:
    """The file's records in order, ending quietly at the torn end of the file."""
    try:
        yield from StreamReader(stream).records
    except (McapError, EOFError, struct.error):
        return


def recover(mcap_file: str | os.PathLike, out_dir: str | os.PathLike) -> int:
    """Rebuild a proper bag from the ``.mcap`` of a writer that died (no summary, footer or
    ``metadata.yaml``); returns the number of messages recovered.

    rosbags cannot open such a file (it needs the footer), but the ``mcap`` stream reader reads records
    in order up to the damage: every complete chunk is recovered, the torn last chunk is dropped.
    Messages are re-checked (decoded and validated) on the way; message definitions are compared with ours.
    A file that is not MCAP, or holds no complete chunk, is a :class:`BagError` and writes nothing.
    """
    src = Path(mcap_file)
    if src.is_dir():
        inside = sorted(src.glob("*.mcap")) + sorted(src.glob(".*.partial/*/*.mcap"))
        hint = f"pass the .mcap file in it: {inside[0]}" if inside else "it holds no .mcap file"
        raise BagError(src, f"is a directory, not the .mcap file of a damaged bag ({hint})")
    if not src.is_file():
        raise BagError(src, "does not exist (expected the .mcap file of a damaged bag)")
    with src.open("rb") as stream:
        if stream.read(len(MCAP0_MAGIC)) != MCAP0_MAGIC:
            raise BagError(src, "is not an MCAP file (it does not start with the MCAP magic): nothing to recover")
    store = typestore()
    schemas: dict[int, Schema] = {}
    topics: dict[int, str] = {}
    with src.open("rb") as stream, BagWriter(out_dir) as writer:
        for record in _records(stream):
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
        if not writer.count:
            raise EmptyBagError(out_dir, f"no complete chunk of navscore messages in {src}: nothing recovered, "
                                         "nothing written")
        return writer.count

