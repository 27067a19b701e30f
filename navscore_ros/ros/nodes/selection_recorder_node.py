"""selection_recorder_node: record a run (scenes, pools, selections) to a rosbag2 MCAP bag.

Subscribes ``/navscore/scene``, ``/navscore/candidates`` and ``/navscore/selection`` as serialized
messages and appends each, in arrival order, to a new bag through the project's ``BagWriter`` (every
message is decoded and validated on the way, so the bag holds nothing unreadable; a bad message is
logged, counted and left out). ``metadata.yaml`` records each topic's offered QoS profiles (the
publishers' QoS as discovered when the topic's first message arrives), as ``ros2 bag record`` does.
``navscore eval-bag`` scores the recorded selections offline.

Parameters (``--ros-args -p name:=value``): :class:`RecorderParams`. A value out of range, a missing ``bag``
or a parameter this node does not declare is one ``cannot start: ...`` line (exit status 2) before the bag's
staging directory is made.

Shutdown: SIGINT or SIGTERM closes the bag (summary, index, metadata.yaml) and moves it from its staging
directory ``.<name>.partial/<name>`` (beside ``bag``) to ``bag``: nothing received is lost. Nothing received
at all: no bag is written (an error line, exit status 1). SIGKILL leaves the staging directory, whose
chunks up to the last flush read back with ``navscore bags recover .NAME.partial/NAME/NAME.mcap OUT``; the
next recorder to the same ``bag`` refuses to start until it is dealt with. Counts per topic (received, recorded, skipped,
dropped) are logged at exit by ``lifecycle.run_node``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import rclpy.logging
from navscore_msgs.msg import CandidatePool, ReplayStatus, Scene, Selection
from rclpy.node import Node

from navscore_ros.core.data.bags import BagError, BagWriter, EmptyBagError
from navscore_ros.foundation.files import write_json
from navscore_ros.ros import counting, errors, lifecycle, params, qos
from navscore_ros.wire.names import CANDIDATES_TOPIC, REPLAY_STATUS_TOPIC, SCENE_TOPIC, SELECTION_TOPIC

TOPICS = {SCENE_TOPIC: Scene, CANDIDATES_TOPIC: CandidatePool, SELECTION_TOPIC: Selection}
SHORT = {SCENE_TOPIC: "scenes", CANDIDATES_TOPIC: "pools", SELECTION_TOPIC: "selections"}


@dataclass(frozen=True)
class RecorderParams:
    # the output bag directory; it must not exist (a bag is never overwritten)
    bag: str = params.param("", "output bag directory (must not exist)", required="runs/NAME/bag")
    # close the pending chunk and flush the file this often: a SIGKILL loses at most this much
    flush_period_s: float = params.param(1.0, "flush period [s] (0 = chunks only)",
                                         params.at_least(0, "0 = only rosbags' 1 MiB chunks"))
    # exit by itself once /navscore/replay_status says done and a selection of every sent scene (minus the
    # replay's lost ones) is recorded, or drain_timeout_s after done without a new message (false: run until
    # SIGINT/SIGTERM)
    stop_after_replay: bool = params.param(False, "exit once the replay is done and drained")
    drain_timeout_s: float = params.param(10.0, "max wait after replay done", params.above(0))
    # the counts (per topic: received, recorded, bad; replay status) and arrival times, written at exit
    stats_json: str = params.param("", "write counts here at exit")
    depth: int = params.param(1000, "subscription queue depth", params.at_least(1))  # RELIABLE


class SelectionRecorderNode(Node):
    def __init__(self):
        super().__init__("selection_recorder_node")
        # declared, checked and refused before the writer opens its staging directory
        self.params = p = params.declare_all(self, RecorderParams)
        self.writer = BagWriter(p.bag, keep_partial=True)  # staged beside `bag`, moved there at exit
        try:
            self.writer.open()
        except BagError as exc:
            raise errors.NodeStartupError(str(exc)) from None
        self.counts = {t: counting.Counts(SHORT[t], ("received", "recorded")) for t in TOPICS}
        self.selected_tokens: set[str] = set()
        # token -> {"scene", "pool", "selection": arrival, "recorded": written} (monotonic s; benchmarks)
        self.times: dict[str, dict[str, float]] = {}
        self.status = None
        self._done_at: float | None = None
        self._last_message = time.monotonic()
        self.exit_code = 0
        self.subscriptions_ = [  # counted "received", and "dropped" when a message is lost before we take it
            counting.subscribe_counted(self, self.counts[topic], cls, topic, lambda raw, t=topic: self._on_message(t, raw),
                                       qos.reliable_qos(p.depth), raw=True)
            for topic, cls in TOPICS.items()
        ]
        self.status_sub = self.create_subscription(ReplayStatus, REPLAY_STATUS_TOPIC, self._on_status,
                                                   qos.transient_local_qos(1))
        if p.flush_period_s > 0:
            self.flush_timer = self.create_timer(p.flush_period_s, self.writer.flush)
        self.get_logger().info(f"recording {', '.join(TOPICS)} to {p.bag}")

    def _offered_qos(self, topic: str) -> list:
        return [qos.qos_to_rosbags(info.qos_profile) for info in self.get_publishers_info_by_topic(topic)]

    def _on_message(self, topic: str, raw: bytes) -> None:
        arrived = time.monotonic()
        counts = self.counts[topic]
        self._last_message = time.monotonic()
        if topic not in self.writer.qos:
            self.writer.qos[topic] = self._offered_qos(topic)
        try:
            value = self.writer.write_raw(topic, raw)
        except (ValueError, BagError) as exc:  # decode/validation failure: logged, counted, not recorded
            counts.skip("invalid message")
            lifecycle.log_bad_request(self, f"not recording a {SHORT[topic][:-1]} message", exc)
            return
        counts.add("recorded")
        token = value.token if topic == SCENE_TOPIC else value.scene_token
        times = self.times.setdefault(token, {})
        times[SHORT[topic][:-1]] = arrived
        if topic == SELECTION_TOPIC:
            self.selected_tokens.add(token)
            times["recorded"] = time.monotonic()

    def _on_status(self, msg) -> None:
        self.status = msg
        if msg.done and self._done_at is None:
            self._done_at = time.monotonic()
            self.get_logger().info(f"replay done: sent {msg.sent}, lost {msg.lost}; waiting for their selections")

    def done(self) -> bool:
        if not self.params.stop_after_replay or self._done_at is None:
            return False
        expected = int(self.status.sent) - int(self.status.lost)
        if len(self.selected_tokens) >= expected:
            return True
        idle = time.monotonic() - max(self._done_at, self._last_message)
        if idle >= self.params.drain_timeout_s:
            self.get_logger().warning(f"giving up after {idle:.1f} s without a message: {len(self.selected_tokens)} "
                                      f"of {expected} selections recorded")
            return True
        return False

    def summary(self) -> dict:
        out = {SHORT[t]: c.as_dict() for t, c in self.counts.items()}
        if self.status is not None:
            out["replay"] = {"sent": int(self.status.sent), "skipped": int(self.status.skipped),
                             "lost": int(self.status.lost), "done": bool(self.status.done), "ok": bool(self.status.ok)}
        out["selected_scenes"] = len(self.selected_tokens)
        out["bag"] = str(self.writer.path)
        return out

    def destroy_node(self):
        try:
            self.writer.close()  # summary, index, metadata.yaml, moved into place: also on SIGINT/SIGTERM
        except EmptyBagError as exc:
            rclpy.logging.get_logger(self.get_name()).error(f"nothing recorded: {exc}")
            self.exit_code = 1
        if self.params.stats_json:
            write_json(self.params.stats_json, {"node": "selection_recorder_node", **self.summary(),
                                                "times": self.times})
        return super().destroy_node()


def main(args: list[str] | None = None) -> int:
    return lifecycle.run_node(SelectionRecorderNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
