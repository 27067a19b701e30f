"""scene_replay_node: publish the scenes of a scene bag as ``navscore_msgs/msg/Scene``, one by one.

Parameters (``--ros-args -p name:=value`` or ``--params-file config/scene_replay_node.yaml``):

    bag                   (str)    rosbag2 directory or .mcap file with /navscore/scene (required)
    rate_hz               (float)  scenes per second (default 2.0)
    loop                  (bool)   start over at the end of the bag (default false: stop and exit 0)
    topic                 (str)    output topic (default /navscore/scene), RELIABLE, KEEP_LAST 10
    wait_for_subscribers  (int)    wait until this many subscribers matched before the first scene, then 1 s
                                   for every endpoint to match (default 0); a VOLATILE topic drops what is
                                   sent before a match
    wait_timeout_s        (float)  give up waiting after this long and start anyway (> 0; default 300.0: nodes
                                   that load torch took 65 s to start on a loaded machine); what is missing
                                   is logged every 10 s meanwhile
    linger_s              (float)  stay alive this long after the last scene so it is delivered (default 1.0)
    max_scenes            (int)    stop after publishing this many scenes (default 0 = the whole bag; with
                                   ``loop``, the count runs across passes)
    paced                 (bool)   paced by the scorer instead of the clock (default false): publish the next
                                   scene as soon as fewer than ``max_in_flight`` scenes await their
                                   ``/navscore/selection`` (a late one frees its slot: ``pace_timeout_s``),
                                   so a replay never outruns the graph; ``rate_hz``
                                   is then ignored. Implies ``wait_for_scorer``
    wait_for_candidates   (bool)   before the first scene, also wait until the candidates topic has a
                                   publisher and a subscriber (a planner and its consumer, e.g. the pool
                                   inspector, are up), then 1 s for them to match (default false)
    wait_for_scorer       (bool)   ``wait_for_candidates`` and the selection topic has a publisher (the
                                   planner -> scorer graph is up; default false)
    candidates_subscribers (int)   with ``wait_for_candidates``: wait for this many subscribers of the candidates
                                   topic (default 1; 2 with a recorder beside the scorer: a recorder whose
                                   subscription has not matched the planner yet loses the first pools)
    selection_subscribers (int)    with ``wait_for_scorer``: wait for this many subscribers of the selection topic,
                                   this node's own (paced) included (default 0; 2 with a recorder)
    max_in_flight         (int)    paced: scenes sent but not yet selected (>= 1; default 4; a late one frees
                                   its slot)
    pace_timeout_s        (float)  paced: the floor of the pacing deadline (> 0; default 10.0): a scene without a
                                   selection after max(pace_timeout_s, pace_latency_factor x p99 of the
                                   selection latencies seen so far) is *late*: its slot is freed for the next
                                   scene, and the replay keeps waiting for its selection (not lost)
    pace_latency_factor   (float)  paced: that multiple of the observed p99 latency (> 0; default 5.0)
    final_drain_s         (float)  paced: after the last scene, a scene still without a selection is counted
                                   lost only once this long passed without any selection arriving
                                   (> 0; default 60.0)
    selection_topic       (str)    paced: default /navscore/selection
    candidates_topic      (str)    default /navscore/candidates (only its graph is checked)

Status: ``/navscore/replay_status`` (navscore_msgs/ReplayStatus, RELIABLE + TRANSIENT_LOCAL, depth 1: a late
subscriber still gets it) is published once at the end (``done`` true, counts sent / skipped / lost,
``ok`` false when the bag broke mid-way): a recorder or a pipeline runner knows the replay is finished.
Paced, it is published once every sent scene's selection came (late ones included: a slow machine is no
fault, ``core/pacing.py``) or the final drain ended; ``lost`` counts only the scenes without a selection
then. Counts (published, late: selections after the deadline, skipped by reason, dropped: paced scenes
without a selection after the final drain) are logged at exit. Each
scene's DDS sequence number is its publication index, so a subscriber sees a lost scene as a gap
(``ros/common.py::subscribe_counted``).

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

from navscore_msgs.msg import ReplayStatus, Scene, Selection
from rclpy.node import Node

from navscore_ros.core.data.bags import BagError, ReadStats, read_scene_messages
from navscore_ros.core.pacing import Pacer
from navscore_ros.names import CANDIDATES_TOPIC, REPLAY_STATUS_TOPIC, SCENE_TOPIC, SELECTION_TOPIC
from navscore_ros.ros import common

# After the graph is seen (this node discovered every endpoint), the other nodes may still be matching each
# other's endpoints (and this node's: a publisher counts a match before its subscriber does); a settle keeps
# the first scene's pool from reaching a scorer not yet matched, and puts the first scene clearly after every
# subscriber's match (common.SequenceGaps tells a queue that overflowed from a late match by that margin).
GRAPH_SETTLE_S = 1.0
WAIT_LOG_S = 10.0  # while waiting for the graph, say what is missing this often


class SceneReplayNode(Node):
    def __init__(self):
        super().__init__("scene_replay_node")
        self.bag = str(common.declare(self, "bag", "", "rosbag2 directory or .mcap file with /navscore/scene"))
        self.rate_hz = float(common.declare(self, "rate_hz", 2.0, "scenes per second", common.above(0)))
        self.loop = bool(common.declare(self, "loop", False, "start over at the end of the bag"))
        self.topic = str(common.declare(self, "topic", SCENE_TOPIC, "output topic", common.topic_name))
        self.wait_for_subscribers = int(common.declare(self, "wait_for_subscribers", 0,
                                                       "subscribers to wait for before the first scene",
                                                       common.at_least(0, "0 = don't wait")))
        self.wait_timeout_s = float(common.declare(self, "wait_timeout_s", 300.0, "max wait for subscribers",
                                                   common.above(0)))
        self.linger_s = float(common.declare(self, "linger_s", 1.0, "stay alive after the last scene",
                                             common.at_least(0)))
        self.max_scenes = int(common.declare(self, "max_scenes", 0, "stop after this many scenes (0 = all)",
                                             common.at_least(0, "0 = all")))
        self.paced = bool(common.declare(self, "paced", False, "publish when the previous selection arrived"))
        # every parameter declared whatever the others say: an undeclared one would be refused as unknown
        wait_for_scorer = bool(common.declare(self, "wait_for_scorer", False, "wait for the planner -> scorer graph"))
        self.wait_for_scorer = self.paced or wait_for_scorer
        wait_for_candidates = bool(common.declare(self, "wait_for_candidates", False,
                                                  "wait for a publisher and a subscriber of the candidates topic"))
        self.wait_for_candidates = self.wait_for_scorer or wait_for_candidates
        self.candidates_subscribers = int(common.declare(self, "candidates_subscribers", 1,
                                                         "with wait_for_candidates: subscribers of it to wait for",
                                                         common.at_least(0)))
        self.selection_subscribers = int(common.declare(self, "selection_subscribers", 0,
                                                        "with wait_for_scorer: subscribers of it to wait for",
                                                        common.at_least(0)))
        self.max_in_flight = int(common.declare(self, "max_in_flight", 4, "paced: scenes awaiting a selection",
                                                common.at_least(1)))
        self.pace_timeout_s = float(common.declare(self, "pace_timeout_s", 10.0, "paced: deadline floor [s]",
                                                   common.above(0)))
        self.pace_latency_factor = float(common.declare(self, "pace_latency_factor", 5.0,
                                                        "paced: deadline = this x p99 latency (at least the floor)",
                                                        common.above(0)))
        self.final_drain_s = float(common.declare(self, "final_drain_s", 60.0,
                                                  "paced: after the last scene, wait this long without a selection",
                                                  common.above(0)))
        selection_topic = str(common.declare(self, "selection_topic", SELECTION_TOPIC, "paced: selection topic",
                                             common.topic_name))
        self.candidates_topic = str(common.declare(self, "candidates_topic", CANDIDATES_TOPIC,
                                                   "candidates topic (graph check)", common.topic_name))
        common.refuse_unknown_parameters(self)
        if not self.bag:
            raise common.NodeStartupError("parameter 'bag' is required (-p bag:=PATH)")
        self.stats = ReadStats()
        self.counts = common.Counts("scene_replay_node", ("published", "late") if self.paced else ("published",))
        self.published = 0
        self.pacer = Pacer(self.max_in_flight, self.pace_timeout_s, self.pace_latency_factor, self.final_drain_s)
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
            raise common.NodeStartupError(str(exc)) from None
        if self._pending is None:
            raise common.NodeStartupError(f"bag {self.bag!r} holds no valid scene ({self.stats.skipped} bad)")
        self.publisher = self.create_publisher(Scene, self.topic, common.reliable_qos(10))
        self.status_pub = self.create_publisher(ReplayStatus, REPLAY_STATUS_TOPIC, common.transient_local_qos(1))
        self._started = time.monotonic()
        self._waiting = self.wait_for_subscribers > 0 or self.wait_for_candidates
        self.selection_topic = selection_topic
        if self.paced:
            self.selection_sub = self.create_subscription(Selection, selection_topic, self._on_selection,
                                                          common.reliable_qos(100))
        # paced: the timer only starts the replay and expires lost scenes; selections drive the rest
        self.timer = self.create_timer(0.02 if self.paced else 1.0 / self.rate_hz, self._tick)
        pace = f"paced by {selection_topic} (max {self.max_in_flight} in flight)" if self.paced else f"at {self.rate_hz:g} Hz"
        self.get_logger().info(f"replaying {self.bag} on {self.topic} {pace}"
                               f"{' (looping)' if self.loop else ''}"
                               f"{f' (first {self.max_scenes} scenes)' if self.max_scenes else ''}")

    def _open(self):
        def on_skip(index: int, exc: Exception) -> None:
            self.counts.skip("bad scene message in the bag")
            common.log_bad_request(self, f"skipping scene message {index} of {self.bag}", exc)

        return read_scene_messages(self.bag, skip_bad=True, on_skip=on_skip, stats=self.stats)

    def _next_scene(self) -> tuple | None:
        """(Scene, its stored CDR bytes) of the next valid scene, or None at the end."""
        if self._pending is not None:
            item, self._pending = self._pending, None
            return item
        item = next(self._scenes, None)
        if item is None and self.loop and self.published:
            self._scenes = self._open()
            item = next(self._scenes, None)
        return item

    def _graph_ready(self) -> tuple[bool, str]:
        """Whether the subscribers (and, paced, the scorer's graph) are up; the second value says what is missing."""
        matched = self.publisher.get_subscription_count()
        if matched < self.wait_for_subscribers:
            return False, f"{matched}/{self.wait_for_subscribers} subscribers of {self.topic}"
        if self.wait_for_scorer:
            subscribers = self.count_subscribers(self.selection_topic)
            if not self.count_publishers(self.selection_topic) or subscribers < self.selection_subscribers:
                return False, f"no publisher or {subscribers}/{self.selection_subscribers} subscribers of " \
                              f"{self.selection_topic}"
        if self.wait_for_candidates:
            subscribers = self.count_subscribers(self.candidates_topic)
            if not self.count_publishers(self.candidates_topic) or subscribers < self.candidates_subscribers:
                return False, f"no publisher or {subscribers}/{self.candidates_subscribers} subscribers of " \
                              f"{self.candidates_topic}"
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
            if not ready and waited < self.wait_timeout_s:
                if waited >= self._next_wait_log:
                    self._next_wait_log += WAIT_LOG_S
                    self.get_logger().info(f"waiting for {missing} ({waited:.0f} s of {self.wait_timeout_s:g})")
                return
            if not ready:
                self.get_logger().warning(f"{missing} after {waited:.1f} s; starting anyway")
            self._waiting = False
        if self.paced:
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
            self.get_logger().warning(f"no selection for scene {token!r} and none for {self.final_drain_s:g} s "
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
            if not (self.paced and self.pacer.outstanding):
                self._finish()
            return False
        if self.max_scenes and self.published >= self.max_scenes:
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
        if self.paced:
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
        if not (self.paced and self.pacer.outstanding):
            self._finish()
        return False

    def _finish(self) -> None:
        if self._finished_at is not None:
            return
        self._finished_at = time.monotonic()
        status = ReplayStatus(bag=self.bag, sent=self.published, skipped=self.stats.skipped, lost=self.lost,
                              done=True, ok=self.exit_code == 0)
        status.header.stamp = self.get_clock().now().to_msg()
        self.status_pub.publish(status)
        late = f", late {self.pacer.late_selected}" if self.paced else ""
        self.get_logger().info(f"replay finished: sent {self.published}, skipped {self.stats.skipped}, "
                               f"lost {self.lost}{late} (status on {REPLAY_STATUS_TOPIC})")

    def done(self) -> bool:
        return self._finished_at is not None and time.monotonic() - self._finished_at >= self.linger_s


def main(args: list[str] | None = None) -> int:
    return common.run_node(SceneReplayNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
