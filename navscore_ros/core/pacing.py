"""Bookkeeping of a replay paced by its selections (``scene_replay_node -p paced:=true``), ROS-free.

A scene is *in flight* from its publication until its selection comes back; at most ``max_in_flight`` are.
A slow graph is not a fault, so a deadline only frees a slot, it loses nothing:

- the deadline is ``max(floor_s, factor * p99)`` of the selection latencies observed so far (``floor_s``
  alone before the first one): a scene still without a selection then becomes *late*; its slot is freed for
  the next scene, and the replay keeps waiting for it;
- a selection of a late scene is accepted and counted ``late_selected`` (it is no loss: the recorder records
  it like any other);
- only after the last scene, when ``drain_s`` pass without any selection arriving, is a scene still without
  one (in flight or late) counted ``lost``.

Times are seconds on one monotonic clock, passed in by the caller (no clock is read here).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import numpy as np

LATENCY_WINDOW = 1000  # the deadline follows the latest selection latencies


@dataclass
class Pacer:
    max_in_flight: int
    floor_s: float  # the deadline's floor (scene_replay_node's pace_timeout_s)
    factor: float  # the deadline's multiple of the observed p99 latency (pace_latency_factor)
    drain_s: float  # after the last scene: wait this long without a selection (final_drain_s)
    in_flight: dict[str, float] = field(default_factory=dict)  # token -> sent, holding a slot
    late: dict[str, float] = field(default_factory=dict)  # token -> sent, past the deadline, still awaited
    latencies: deque = field(default_factory=lambda: deque(maxlen=LATENCY_WINDOW))
    late_selected: int = 0
    lost: int = 0
    last_selection: float | None = None

    def __post_init__(self):
        if self.max_in_flight < 1:
            raise ValueError(f"max_in_flight must be >= 1, got {self.max_in_flight}")
        for name in ("floor_s", "factor", "drain_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")

    def deadline(self) -> float:
        """Seconds after which a scene without a selection is late (see the module docstring)."""
        if not self.latencies:
            return self.floor_s
        return max(self.floor_s, self.factor * float(np.percentile(np.asarray(self.latencies), 99)))

    def has_slot(self) -> bool:
        return len(self.in_flight) < self.max_in_flight

    @property
    def outstanding(self) -> int:
        """Scenes sent whose selection has not come (in flight or late)."""
        return len(self.in_flight) + len(self.late)

    def sent(self, token: str, now: float) -> None:
        self.in_flight[token] = now

    def selected(self, token: str, now: float) -> str | None:
        """A selection arrived: 'in time' (its slot is freed), 'late' (it was past the deadline) or None (a
        token this replay is not waiting for: a duplicate, or another replay's scene)."""
        for kind, table in (("in time", self.in_flight), ("late", self.late)):
            sent = table.pop(token, None)
            if sent is not None:
                self.latencies.append(now - sent)
                self.last_selection = now
                if kind == "late":
                    self.late_selected += 1
                return kind
        return None

    def expire(self, now: float) -> list[tuple[str, float]]:
        """Move the scenes in flight past the deadline to late (their slots are free); returns (token, age)."""
        deadline = self.deadline()
        overdue = [(token, now - sent) for token, sent in self.in_flight.items() if now - sent > deadline]
        for token, _ in overdue:
            self.late[token] = self.in_flight.pop(token)
        return overdue

    def drain(self, now: float, ended_at: float) -> list[str]:
        """After the last scene (sent at ``ended_at``): when ``drain_s`` passed without a selection, every
        scene still without one is counted lost and returned (else nothing changes and [] is returned)."""
        idle_since = max(ended_at, self.last_selection or ended_at)
        if not self.outstanding or now - idle_since < self.drain_s:
            return []
        gone = [*self.in_flight, *self.late]
        self.in_flight.clear()
        self.late.clear()
        self.lost += len(gone)
        return gone
