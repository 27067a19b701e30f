"""Summarising a scene bag: :class:`BagInfo` and :func:`bag_info` (what ``navscore bags info`` prints)."""

from __future__ import annotations

import os
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from navscore_ros.core.data.bags.reader import check_connections, open_reader, read_pools, read_scenes
from navscore_ros.wire.names import SCENE_TYPE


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


def message_counts(bag: str | os.PathLike) -> dict[str, int]:
    """Messages per message type from the bag's index alone (nothing decoded): the totals of progress
    bars over a bag. Raises BagError like the readers."""
    path = Path(bag)
    reader = open_reader(path)
    try:
        counts: Counter[str] = Counter()
        for conn in reader.connections:
            counts[conn.msgtype] += conn.msgcount
        return dict(counts)
    finally:
        reader.close()


def bag_info(bag: str | os.PathLike, progress: Callable[[int], None] | None = None) -> BagInfo:
    """Summarise a bag by streaming it once (scenes are decoded and validated on the way).
    ``progress(1)`` is called after each decoded scene or pool (``message_counts`` gives the total)."""
    path = Path(bag)
    tick = progress or (lambda n: None)
    reader = open_reader(path)
    try:
        topics: dict[str, tuple[str, int]] = {}
        for conn in reader.connections:
            typ, n = topics.get(conn.topic, (conn.msgtype, 0))
            topics[conn.topic] = (typ, n + conn.msgcount)
        start, end = reader.start_time, reader.end_time
        check_connections(path, reader, SCENE_TYPE)
    finally:
        reader.close()
    logs: Counter[str] = Counter()
    splits: Counter[str] = Counter()
    t0s = []
    for scene in read_scenes(path):
        logs[scene.log_name] += 1
        splits[scene.split] += 1
        t0s.append(scene.timestamp_us)
        tick(1)
    planners: Counter[str] = Counter()
    for pool in read_pools(path):
        planners[pool.planner] += 1
        tick(1)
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
