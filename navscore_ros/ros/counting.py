"""What a navscore rclpy node received, published, skipped and dropped.

``Counts(name)``
    What a node received, published, skipped (and why) and dropped (and where): ``counts.add("received")``,
    ``counts.skip("wrong context width")``, ``counts.drop("/navscore/scene: queue overflow", 3)``;
    ``counts.line()`` is the one-line summary, ``counts.write_json(path)`` writes it (with ``extra``
    fields) for a runner to read (``foundation.files.write_json`` writes any dict atomically). A node keeps
    its counts in ``self.counts`` (one Counts, or a dict of them); ``lifecycle.run_node`` logs them at exit
    with :func:`log_counts` (a ``warn`` line when anything was dropped).

``subscribe_counted(node, counts, msg_type, topic, callback, qos, raw=False)``
    ``create_subscription`` whose messages are counted ``received`` and whose lost messages are counted
    ``dropped`` and warned, from gaps in each publisher's sequence numbers (rmw's message info): Fast DDS
    reports no ``message_lost`` event when a KEEP_LAST queue overflows (measured on Kilted), so a gap is
    the only sign. A first message numbered n > 1 means n - 1 were sent before this subscription matched
    (VOLATILE topics keep nothing), unless it was published well after the match (``MATCHED_MARGIN_S``,
    from the subscription's matched event): then they reached the queue and it overflowed before the node
    took its first message (see :class:`SequenceGaps`); a later jump means the queue overflowed (the node
    is slower than its input). Messages lost after the last one received leave no gap (the replay's
    ReplayStatus counts).
"""

from __future__ import annotations

import os
import time
from collections import Counter
from collections.abc import Callable

import rclpy
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.node import Node
from rclpy.qos import QoSProfile

from navscore_ros.foundation.files import write_json


class Counts:
    """Counters of one node: named events (``received``, ``published``, ...), skips with their reason (a
    message the node looked at and set aside) and drops with where they happened (a message the node
    never got: see :func:`subscribe_counted`). The ``events`` named at construction are always reported,
    zero when they never happened."""

    def __init__(self, name: str, events: tuple[str, ...] = ()):
        self.name = name
        self.events: Counter[str] = Counter(dict.fromkeys(events, 0))
        self.skipped: Counter[str] = Counter()
        self.dropped: Counter[str] = Counter()

    def add(self, event: str, n: int = 1) -> None:
        self.events[event] += n

    def skip(self, reason: str) -> None:
        self.skipped[reason] += 1

    def drop(self, reason: str, n: int = 1) -> None:
        self.dropped[reason] += n

    @property
    def total_dropped(self) -> int:
        return sum(self.dropped.values())

    def as_dict(self) -> dict:
        return {**dict(self.events), "skipped": sum(self.skipped.values()), "skipped_by_reason": dict(self.skipped),
                "dropped": self.total_dropped, "dropped_by_reason": dict(self.dropped)}

    def line(self) -> str:
        events = ", ".join(f"{k} {v}" for k, v in self.events.items()) or "nothing"
        return f"{self.name} counts: {events}, skipped {_with_reasons(self.skipped)}, dropped {_with_reasons(self.dropped)}"

    def write_json(self, path: str | os.PathLike, **extra) -> None:
        """Write the counts (and ``extra``) to ``path`` (see :func:`write_json`)."""
        write_json(path, {"node": self.name, **self.as_dict(), **extra})


def _with_reasons(counter: Counter) -> str:
    """'0', or '3 (reason a: 2; reason b: 1)'."""
    total = sum(counter.values())
    reasons = f" ({'; '.join(f'{k}: {v}' for k, v in counter.most_common())})" if total else ""
    return f"{total}{reasons}"


def node_counts(node) -> list[Counts]:
    """The node's ``counts`` attribute as a list: one Counts, a dict or a list of them, or none."""
    counts = getattr(node, "counts", None)
    if counts is None:
        return []
    if isinstance(counts, Counts):
        return [counts]
    return list(counts.values()) if isinstance(counts, dict) else list(counts)


def log_counts(node: Node) -> None:
    """Log every Counts of the node, one line each: ``warn`` when it dropped anything, else ``info``.
    Through rclpy.logging (stderr), not the node's /rosout logger: the context may be shutting down.
    One call site per severity: rclpy raises "Logger severity cannot be changed between calls" when one
    line of code logs at two severities (a recorder with drops on one topic and none on another)."""
    logger = rclpy.logging.get_logger(node.get_name())
    for counts in node_counts(node):
        if counts.total_dropped:
            logger.warning(counts.line())
        else:
            logger.info(counts.line())


# A first message published at least this long after the subscription matched: the ones before it (after the
# match too) reached the queue, which overflowed before the node took its first message (a busy machine).
MATCHED_MARGIN_S = 0.25


class SequenceGaps:
    """Messages a subscription never got, from each publisher's sequence numbers (1, 2, 3, ... per DDS
    writer, rmw's ``publication_sequence_number``). ``update(info)`` returns (missed before the subscription
    matched, missed in its full queue).

    The gap before a publisher's first message (numbered n > 1) has two causes that the numbers alone do
    not tell apart: sent before this subscription matched (VOLATILE keeps nothing), or sent after it and
    lost in the queue before the node took its first message (a loaded machine, a small queue: seen under
    load as "6 sent before this node matched" from a replay that had waited for this node). ``matched(t)``
    records when the subscription matched a publisher (its matched event, wall clock ns, the clock of the
    message's ``source_timestamp``); a first message published at least ``margin_s`` after the latest
    match before it means its predecessors came after the match too: a queue overflow. A first message
    published around or before the match (or before any match was seen), a sent-before-matched gap."""

    def __init__(self, margin_s: float = MATCHED_MARGIN_S):
        self._last: dict[str, int] = {}
        self._matched_ns: list[int] = []
        self._margin_ns = int(margin_s * 1e9)

    def matched(self, when_ns: int) -> None:
        self._matched_ns.append(when_ns)

    def _matched_long_before(self, published_ns: int | None) -> bool:
        if not published_ns:
            return False
        before = [t for t in self._matched_ns if t <= published_ns]
        return bool(before) and published_ns - max(before) >= self._margin_ns

    def update(self, info) -> tuple[int, int]:
        seq = info.get("publication_sequence_number") if info else None
        if not seq:  # an rmw without sequence numbers: nothing to compare
            return 0, 0
        gid = info.get("publisher_gid") or {}
        key = repr(gid.get("data", gid))
        last = self._last.get(key)
        self._last[key] = max(seq, last or 0)
        if last is None:
            if self._matched_long_before(info.get("source_timestamp")):
                return 0, seq - 1
            return seq - 1, 0
        return 0, max(seq - last - 1, 0)


def subscribe_counted(node: Node, counts: Counts, msg_type, topic: str, callback: Callable, qos: QoSProfile,
                      raw: bool = False, event: str = "received"):
    """``node.create_subscription`` that counts each message as ``event`` (default ``received``) and each
    lost one ``dropped`` (by reason) with a ``warn`` line when the loss is seen (see the module docstring),
    then calls ``callback(msg)``."""
    gaps = SequenceGaps()
    logger = node.get_logger()

    def on_matched(status) -> None:
        if status.current_count_change > 0:  # a publisher matched (not one that went away)
            gaps.matched(time.time_ns())

    def on_message(msg, info) -> None:
        counts.add(event)
        before, between = gaps.update(info)
        if before:
            counts.drop(f"{topic}: sent before this node matched", before)
            logger.warning(f"{topic}: {before} message(s) were published before this node's subscription "
                           f"matched and are lost (VOLATILE keeps nothing: start the subscribers first, or "
                           f"make the publisher wait, e.g. scene_replay_node -p wait_for_subscribers:=N)")
        if between:
            counts.drop(f"{topic}: queue overflow", between)
            logger.warning(f"{topic}: {between} message(s) dropped before this node took them (KEEP_LAST "
                           f"{qos.depth} queue overflowed: the node is slower than its input); "
                           f"{counts.total_dropped} dropped so far")
        callback(msg)

    return node.create_subscription(msg_type, topic, on_message, qos, raw=raw,
                                    event_callbacks=SubscriptionEventCallbacks(matched=on_matched))
