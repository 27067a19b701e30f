"""scene_replay_node: publish the scenes of a scene bag as ``navscore_msgs/msg/Scene``, one by one.

Parameters (``--ros-args -p name:=value`` or ``--params-file config/scene_replay_node.yaml``):
:class:`ReplayParams`.

Status: ``/navscore/replay_status`` (navscore_msgs/ReplayStatus, RELIABLE + TRANSIENT_LOCAL, depth 1: a late
subscriber still gets it) is published once at the end (``done`` true, counts sent / skipped / lost,
``ok`` false when the bag broke mid-way): a recorder or a pipeline runner knows the replay is finished.
Paced, it is published once every sent scene's selection came (late ones included: a slow machine is no
fault, ``core/pacing.py``) or the final drain ended; ``lost`` counts only the scenes without a selection
then. Counts (published, late: selections after the deadline, skipped by reason, dropped: paced scenes
without a selection after the final drain) are logged at exit. Each
scene's DDS sequence number is its publication index, so a subscriber sees a lost scene as a gap
(``ros/counting.py::subscribe_counted``).

Nothing lost: a VOLATILE topic delivers nothing sent before a subscriber matched, and a clocked replay
faster than its slowest subscriber overflows that subscriber's queue. Set ``wait_for_subscribers`` to the
number of subscribers of the scene topic (plus ``wait_for_candidates`` when a consumer of the planner's
pools must be up too), and use ``paced`` in a graph with a scorer (or a rate the slowest node keeps up with).

Behaviour: the bag is streamed (memory independent of its size). Each message is decoded and validated,
then published as the bytes stored in the bag (the bag's message definitions are checked against ours at
startup, so they are the CDR a subscriber expects; nothing is re-encoded). A message that fails to decode or
validate is logged (scene index and reason) and skipped; the node keeps going. A missing, corrupt or
truncated bag, one written with other message definitions, a parameter out of range, a bad topic name or a
parameter this node does not declare is a clear startup error (one ``cannot start: ...`` line, exit status 2);
damage found mid-bag is logged and ends the replay with exit status 1. ``header.stamp`` is the scene's
t0, as in the bag (the message mirrors the Scene dataclass).

Run: ``make run NODE=scene_replay_node ARGS="--ros-args -p bag:=bags/sample_tiny"`` (PyPI setup) or
``ros2 run navscore_ros scene_replay_node --ros-args -p bag:=bags/sample_tiny`` (a ROS install).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

from navscore_msgs.msg import ReplayStatus, Scene, Selection
from rclpy.node import Node

from navscore_ros.core.data.bags import BagError, ReadStats, read_scene_messages
from navscore_ros.core.pacing import Pacer
from navscore_ros.ros import counting, errors, lifecycle, params, qos
from navscore_ros.wire.names import CANDIDATES_TOPIC, REPLAY_STATUS_TOPIC, SCENE_TOPIC, SELECTION_TOPIC

# After the graph is seen (this node discovered every endpoint), the other nodes may still be matching each
# other's endpoints (and this node's: a publisher counts a match before its subscriber does); a settle keeps
# the first scene's pool from reaching a scorer not yet matched, and puts the first scene clearly after every
# subscriber's match (counting.SequenceGaps tells a queue that overflowed from a late match by that margin).
GRAPH_SETTLE_S = 1.0
WAIT_LOG_S = 10.0  # while waiting for the graph, say what is missing this often


@dataclass(frozen=True)
class ReplayParams:
    bag: str = params.param("", "rosbag2 directory or .mcap file with /navscore/scene", required="PATH")
    rate_hz: float = params.param(2.0, "scenes per second", params.above(0))
    # false: stop at the end of the bag and exit 0
    loop: bool = params.param(False, "start over at the end of the bag")
    topic: str = params.param(SCENE_TOPIC, "output topic", params.topic_name)  # RELIABLE, KEEP_LAST 10
    # wait until this many subscribers matched before the first scene, then 1 s for every endpoint to match
    # (a VOLATILE topic drops what is sent before a match)
    wait_for_subscribers: int = params.param(0, "subscribers to wait for before the first scene",
                                             params.at_least(0, "0 = don't wait"))
    # then start anyway (nodes that load torch took 65 s to start on a loaded machine); what is missing is
    # logged every 10 s meanwhile
    wait_timeout_s: float = params.param(300.0, "max wait for subscribers", params.above(0))
    # so that the last scene is delivered
    linger_s: float = params.param(1.0, "stay alive after the last scene", params.at_least(0))
    # with loop, the count runs across passes
    max_scenes: int = params.param(0, "stop after this many scenes (0 = all)", params.at_least(0, "0 = all"))
    # paced by the scorer instead of the clock: publish the next scene as soon as fewer than max_in_flight
    # scenes await their /navscore/selection (a late one frees its slot: pace_timeout_s), so a replay never
    # outruns the graph; rate_hz is then ignored. Implies wait_for_scorer
    paced: bool = params.param(False, "publish when the previous selection arrived")
    # wait_for_candidates, and the selection topic has a publisher (the planner -> scorer graph is up)
    wait_for_scorer: bool = params.param(False, "wait for the planner -> scorer graph")
    # before the first scene, also wait until the candidates topic has a publisher and a subscriber (a planner
    # and its consumer, e.g. the pool inspector, are up), then 1 s for them to match
    wait_for_candidates: bool = params.param(False, "wait for a publisher and a subscriber of the candidates topic")
    # 2 with a recorder beside the scorer: a recorder whose subscription has not matched the planner yet
    # loses the first pools
    candidates_subscribers: int = params.param(1, "with wait_for_candidates: subscribers of it to wait for",
                                               params.at_least(0))
    # this node's own (paced) included; 2 with a recorder
    selection_subscribers: int = params.param(0, "with wait_for_scorer: subscribers of it to wait for",
                                              params.at_least(0))
    # paced: scenes sent but not yet selected (a late one frees its slot)
    max_in_flight: int = params.param(4, "paced: scenes awaiting a selection", params.at_least(1))
    # paced: a scene without a selection after max(pace_timeout_s, pace_latency_factor x p99 of the selection
    # latencies seen so far) is late: its slot is freed for the next scene, and the replay keeps waiting for
    # its selection (not lost)
    pace_timeout_s: float = params.param(10.0, "paced: deadline floor [s]", params.above(0))
    pace_latency_factor: float = params.param(5.0, "paced: deadline = this x p99 latency (at least the floor)",
                                              params.above(0))
    # paced: after the last scene, a scene still without a selection is counted lost only once this long
    # passed without any selection arriving
    final_drain_s: float = params.param(60.0, "paced: after the last scene, wait this long without a selection",
                                        params.above(0))
    selection_topic: str = params.param(SELECTION_TOPIC, "paced: selection topic", params.topic_name)
    # only its graph is checked
    candidates_topic: str = params.param(CANDIDATES_TOPIC, "candidates topic (graph check)", params.topic_name)


class SceneReplayNode(Node):
    def __init__(self):
        super().__init__("scene_replay_node")
        self.params = p = params.declare_all(self, ReplayParams)
        self.wait_for_scorer = p.paced or p.wait_for_scorer
        self.wait_for_candidates = self.wait_for_scorer or p.wait_for_candidates
        self.stats = ReadStats()
        self.counts = counting.Counts("scene_replay_node", ("published", "late") if p.paced else ("published",))
        self.published = 0
        self.pacer = Pacer(p.max_in_flight, p.pace_timeout_s, p.pace_latency_factor, p.final_drain_s)
        self._ended_at = 0.0
        self.exit_code = 0
        self._finished_at: float | None = None
        self._ended = False
        self._graph_since = 0.0
        self._next_wait_log = WAIT_LOG_S
        self._pending = None
        try:
            self._scenes = self._open()
            self._pending = next(self._scenes, None)  # surfaces a missing/corrupt bag now, at startup
        except BagError as exc:
            raise errors.NodeStartupError(str(exc)) from None
        if self._pending is None:
            raise errors.NodeStartupError(f"bag {p.bag!r} holds no valid scene ({self.stats.skipped} bad)")
        self.publisher = self.create_publisher(Scene, p.topic, qos.reliable_qos(10))
        self.status_pub = self.create_publisher(ReplayStatus, REPLAY_STATUS_TOPIC, qos.transient_local_qos(1))
        self._started = time.monotonic()
        self._waiting = p.wait_for_subscribers > 0 or self.wait_for_candidates
        if p.paced:
            self.selection_sub = self.create_subscription(Selection, p.selection_topic, self._on_selection,
                                                          qos.reliable_qos(100))
        # paced: the timer only starts the replay and expires lost scenes; selections drive the rest
        self.timer = self.create_timer(0.02 if p.paced else 1.0 / p.rate_hz, self._tick)
        pace = f"paced by {p.selection_topic} (max {p.max_in_flight} in flight)" if p.paced else f"at {p.rate_hz:g} Hz"
        self.get_logger().info(f"replaying {p.bag} on {p.topic} {pace}"
                               f"{' (looping)' if p.loop else ''}"
                               f"{f' (first {p.max_scenes} scenes)' if p.max_scenes else ''}")

    def _open(self):
        def on_skip(index: int, exc: Exception) -> None:
            self.counts.skip("bad scene message in the bag")
            lifecycle.log_bad_request(self, f"skipping scene message {index} of {self.params.bag}", exc)

        return read_scene_messages(self.params.bag, skip_bad=True, on_skip=on_skip, stats=self.stats)

    def _next_scene(self) -> tuple | None:
        """(Scene, its stored CDR bytes) of the next valid scene, or None at the end."""
        if self._pending is not None:
            item, self._pending = self._pending, None
            return item
        item = next(self._scenes, None)
        if item is None and self.params.loop and self.published:
            self._scenes = self._open()
            item = next(self._scenes, None)
        return item

    def _graph_ready(self) -> tuple[bool, str]:
        """Whether the subscribers (and, paced, the scorer's graph) are up; the second value says what is missing."""
        p = self.params
        matched = self.publisher.get_subscription_count()
        if matched < p.wait_for_subscribers:
            return False, f"{matched}/{p.wait_for_subscribers} subscribers of {p.topic}"
        if self.wait_for_scorer:
            subscribers = self.count_subscribers(p.selection_topic)
            if not self.count_publishers(p.selection_topic) or subscribers < p.selection_subscribers:
                return False, f"no publisher or {subscribers}/{p.selection_subscribers} subscribers of " \
                              f"{p.selection_topic}"
        if self.wait_for_candidates:
            subscribers = self.count_subscribers(p.candidates_topic)
            if not self.count_publishers(p.candidates_topic) or subscribers < p.candidates_subscribers:
                return False, f"no publisher or {subscribers}/{p.candidates_subscribers} subscribers of " \
                              f"{p.candidates_topic}"
        if not self._graph_since:
            self._graph_since = time.monotonic()
        if time.monotonic() - self._graph_since < GRAPH_SETTLE_S:  # let the endpoints match each other
            return False, "the graph settling"
        return True, ""

    def _tick(self) -> None:
        if self._finished_at is not None:
            return
        if self._waiting:
            ready, missing = self._graph_ready()
            waited = time.monotonic() - self._started
            if not ready and waited < self.params.wait_timeout_s:
                if waited >= self._next_wait_log:
                    self._next_wait_log += WAIT_LOG_S
                    self.get_logger().info(f"waiting for {missing} ({waited:.0f} s of {self.params.wait_timeout_s:g})")
                return
            if not ready:
                self.get_logger().warning(f"{missing} after {waited:.1f} s; starting anyway")
            self._waiting = False
        if self.params.paced:
            self._expire()
            self._fill()
        else:
            self._publish_next()

    @property
    def lost(self) -> int:
        return self.pacer.lost

    def _expire(self) -> None:
        """Paced: a scene past the deadline frees its slot (late, still awaited); after the last scene, the
        final drain counts what never came lost."""
        now = time.monotonic()
        for token, age in self.pacer.expire(now):
            self.get_logger().warning(f"no selection for scene {token!r} after {age:.1f} s (deadline "
                                      f"{self.pacer.deadline():.1f} s): slot freed, still waiting for it "
                                      f"({len(self.pacer.late)} late)")
        if not self._ended:
            return
        gone = self.pacer.drain(now, self._ended_at)
        for token in gone:
            self.counts.drop("no selection within final_drain_s")
            self.get_logger().warning(f"no selection for scene {token!r} and none for {self.params.final_drain_s:g} s "
                                      f"after the last scene: counted lost")
        if gone or not self.pacer.outstanding:
            self._finish()

    def _fill(self) -> None:
        """Paced: publish while fewer than max_in_flight scenes hold a slot (late ones do not)."""
        while self._finished_at is None and self.pacer.has_slot():
            if not self._publish_next():
                return

    def _on_selection(self, msg) -> None:
        if self._finished_at is not None:
            return
        token = str(msg.scene_token)
        kind = self.pacer.selected(token, time.monotonic())
        if kind == "late":
            self.counts.add("late")
            self.get_logger().info(f"late selection for scene {token!r} after {self.pacer.latencies[-1]:.1f} s: "
                                   f"accepted ({self.pacer.late_selected} late so far)")
        if kind is not None and not self._waiting:
            self._fill()
        if self._finished_at is None and self._ended and not self.pacer.outstanding:
            self._finish()

    def _publish_next(self) -> bool:
        """Publish the next scene; False when there is none (end of bag, max_scenes, error)."""
        if self._ended:
            if not (self.params.paced and self.pacer.outstanding):
                self._finish()
            return False
        if self.params.max_scenes and self.published >= self.params.max_scenes:
            self.get_logger().info(f"max_scenes reached: published {self.published} scenes, "
                                   f"skipped {self.stats.skipped}")
            return self._end()
        try:
            item = self._next_scene()
        except BagError as exc:
            self.get_logger().error(f"replay stopped: {exc}")
            self.exit_code = 1
            return self._end()
        if item is None:
            self.get_logger().info(f"end of bag: published {self.published} scenes, skipped {self.stats.skipped}")
            return self._end()
        scene, raw = item
        if self.params.paced:
            self.pacer.sent(scene.token, time.monotonic())
        self.publisher.publish(raw)  # the bag's bytes as stored (decoded and validated on reading)
        self.published += 1
        self.counts.add("published")
        self.get_logger().debug(f"published scene {scene.token}")
        return True

    def _end(self) -> bool:
        """No more scenes; the replay finishes now (clocked) or when the last selection arrives (paced)."""
        self._ended = True
        self._ended_at = time.monotonic()
        if not (self.params.paced and self.pacer.outstanding):
            self._finish()
        return False

    def _finish(self) -> None:
        if self._finished_at is not None:
            return
        self._finished_at = time.monotonic()
        status = ReplayStatus(bag=self.params.bag, sent=self.published, skipped=self.stats.skipped, lost=self.lost,
                              done=True, ok=self.exit_code == 0)
        status.header.stamp = self.get_clock().now().to_msg()
        self.status_pub.publish(status)
        late = f", late {self.pacer.late_selected}" if self.params.paced else ""
        self.get_logger().info(f"replay finished: sent {self.published}, skipped {self.stats.skipped}, "
                               f"lost {self.lost}{late} (status on {REPLAY_STATUS_TOPIC})")

    def done(self) -> bool:
        return self._finished_at is not None and time.monotonic() - self._finished_at >= self.params.linger_s


def main(args: list[str] | None = None) -> int:
    return lifecycle.run_node(SceneReplayNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
