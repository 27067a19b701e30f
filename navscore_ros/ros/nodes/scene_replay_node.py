"""scene_replay_node: publish the scenes of a scene bag as ``navscore_msgs/msg/Scene``, one by one.

Parameters (``--ros-args -p name:=value`` or ``--params-file config/scene_replay_node.yaml``):

    bag                   (str)    rosbag2 directory or .mcap file with /navscore/scene (required)
    rate_hz               (float)  scenes per second (default 2.0)
    loop                  (bool)   start over at the end of the bag (default false: stop and exit 0)
    topic                 (str)    output topic (default /navscore/scene), RELIABLE, KEEP_LAST 10
    wait_for_subscribers  (int)    wait until this many subscribers matched before the first scene
                                   (default 0); a VOLATILE topic drops what is sent before a match
    wait_timeout_s        (float)  give up waiting after this long and start anyway (> 0; default 10.0)
    linger_s              (float)  stay alive this long after the last scene so it is delivered (default 1.0)
    max_scenes            (int)    stop after publishing this many scenes (default 0 = the whole bag; with
                                   ``loop``, the count runs across passes)
    paced                 (bool)   paced by the scorer instead of the clock (default false): publish the next
                                   scene as soon as fewer than ``max_in_flight`` scenes await their
                                   ``/navscore/selection``, so a replay never outruns the graph; ``rate_hz``
                                   is then ignored. Implies ``wait_for_scorer``
    wait_for_candidates   (bool)   before the first scene, also wait until the candidates topic has a
                                   publisher and a subscriber (a planner and its consumer, e.g. the pool
                                   inspector, are up), then 0.5 s for them to match (default false)
    wait_for_scorer       (bool)   ``wait_for_candidates`` and the selection topic has a publisher (the
                                   planner -> scorer graph is up; default false)
    candidates_subscribers (int)   with ``wait_for_candidates``: wait for this many subscribers of the candidates
                                   topic (default 1; 2 with a recorder beside the scorer: a recorder whose
                                   subscription has not matched the planner yet loses the first pools)
    selection_subscribers (int)    with ``wait_for_scorer``: wait for this many subscribers of the selection topic,
                                   this node's own (paced) included (default 0; 2 with a recorder)
    max_in_flight         (int)    paced: scenes sent but not yet selected (>= 1; default 4)
    pace_timeout_s        (float)  paced: a scene without a selection after this long is counted lost and its
                                   slot freed (default 10.0)
    selection_topic       (str)    paced: default /navscore/selection
    candidates_topic      (str)    default /navscore/candidates (only its graph is checked)

Status: ``/navscore/replay_status`` (navscore_msgs/ReplayStatus, RELIABLE + TRANSIENT_LOCAL, depth 1: a late
subscriber still gets it) is published once at the end (``done`` true, counts sent / skipped / lost,
``ok`` false when the bag broke mid-way): a recorder or a pipeline runner knows the replay is finished.
Counts (published, skipped by reason, dropped: paced scenes without a selection) are logged at exit. Each
scene's DDS sequence number is its publication index, so a subscriber sees a lost scene as a gap
(``ros/common.py::subscribe_counted``).

Nothing lost: a VOLATILE topic delivers nothing sent before a subscriber matched, and a clocked replay
faster than its slowest subscriber overflows that subscriber's queue. Set ``wait_for_subscribers`` to the
number of subscribers of the scene topic (plus ``wait_for_candidates`` when a consumer of the planner's
pools must be up too), and use ``paced`` in a graph with a scorer (or a rate the slowest node keeps up with).

Behaviour: the bag is streamed (memory independent of its size). A message that fails to decode or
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

from navscore_ros.core.data.bags import BagError, ReadStats, read_scenes
from navscore_ros.names import CANDIDATES_TOPIC, REPLAY_STATUS_TOPIC, SCENE_TOPIC, SELECTION_TOPIC
from navscore_ros.ros import common, convert

# After the graph is seen (this node discovered every endpoint), the other nodes may still be matching each
# other's endpoints; a short settle keeps the first scene's pool from reaching a scorer not yet matched.
GRAPH_SETTLE_S = 0.5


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
        self.wait_timeout_s = float(common.declare(self, "wait_timeout_s", 10.0, "max wait for subscribers",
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
        self.pace_timeout_s = float(common.declare(self, "pace_timeout_s", 10.0, "paced: a scene counts lost after",
                                                   common.above(0)))
        selection_topic = str(common.declare(self, "selection_topic", SELECTION_TOPIC, "paced: selection topic",
                                             common.topic_name))
        self.candidates_topic = str(common.declare(self, "candidates_topic", CANDIDATES_TOPIC,
                                                   "candidates topic (graph check)", common.topic_name))
        common.refuse_unknown_parameters(self)
        if not self.bag:
            raise common.NodeStartupError("parameter 'bag' is required (-p bag:=PATH)")
        self.stats = ReadStats()
        self.counts = common.Counts("scene_replay_node", ("published",))
        self.published = 0
        self.lost = 0
        self.in_flight: dict[str, float] = {}  # paced: token -> monotonic time it was sent
        self.exit_code = 0
        self._finished_at: float | None = None
        self._ended = False
        self._graph_since = 0.0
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

        return read_scenes(self.bag, skip_bad=True, on_skip=on_skip, stats=self.stats)

    def _next_scene(self):
        if self._pending is not None:
            scene, self._pending = self._pending, None
            return scene
        scene = next(self._scenes, None)
        if scene is None and self.loop and self.published:
            self._scenes = self._open()
            scene = next(self._scenes, None)
        return scene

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
                return
            if not ready:
                self.get_logger().warning(f"{missing} after {waited:.1f} s; starting anyway")
            self._waiting = False
        if self.paced:
            self._expire()
            self._fill()
        else:
            self._publish_next()

    def _expire(self) -> None:
        now = time.monotonic()
        for token, sent in list(self.in_flight.items()):
            if now - sent > self.pace_timeout_s:
                del self.in_flight[token]
                self.lost += 1
                self.counts.drop("no selection within pace_timeout_s")
                self.get_logger().warning(f"no selection for scene {token!r} after {self.pace_timeout_s:g} s: "
                                          f"counted lost ({self.lost} so far)")

    def _fill(self) -> None:
        """Paced: publish while fewer than max_in_flight scenes await their selection."""
        while self._finished_at is None and len(self.in_flight) < self.max_in_flight:
            if not self._publish_next():
                return

    def _on_selection(self, msg) -> None:
        if self.in_flight.pop(str(msg.scene_token), None) is not None and not self._waiting:
            self._fill()
        if self._finished_at is None and self._ended and not self.in_flight:
            self._finish()

    def _publish_next(self) -> bool:
        """Publish the next scene; False when there is none (end of bag, max_scenes, error)."""
        if self._ended:
            if not self.in_flight:
                self._finish()
            return False
        if self.max_scenes and self.published >= self.max_scenes:
            self.get_logger().info(f"max_scenes reached: published {self.published} scenes, "
                                   f"skipped {self.stats.skipped}")
            return self._end()
        try:
            scene = self._next_scene()
        except BagError as exc:
            self.get_logger().error(f"replay stopped: {exc}")
            self.exit_code = 1
            return self._end()
        if scene is None:
            self.get_logger().info(f"end of bag: published {self.published} scenes, skipped {self.stats.skipped}")
            return self._end()
        try:
            msg = convert.scene_to_msg(scene)
        except Exception as exc:  # keep going on a scene the message layer rejects
            self.counts.skip("scene the message layer rejects")
            common.log_bad_request(self, f"skipping scene {scene.token!r}", exc)
            return True
        if self.paced:
            self.in_flight[scene.token] = time.monotonic()
        self.publisher.publish(msg)
        self.published += 1
        self.counts.add("published")
        self.get_logger().debug(f"published scene {scene.token}")
        return True

    def _end(self) -> bool:
        """No more scenes; the replay finishes now (clocked) or when the last selection arrives (paced)."""
        self._ended = True
        if not (self.paced and self.in_flight):
            self._finish()
        return False

    def _finish(self) -> None:
        self._finished_at = time.monotonic()
        status = ReplayStatus(bag=self.bag, sent=self.published, skipped=self.stats.skipped, lost=self.lost,
                              done=True, ok=self.exit_code == 0)
        status.header.stamp = self.get_clock().now().to_msg()
        self.status_pub.publish(status)
        self.get_logger().info(f"replay finished: sent {self.published}, skipped {self.stats.skipped}, "
                               f"lost {self.lost} (status on {REPLAY_STATUS_TOPIC})")

    def done(self) -> bool:
        return self._finished_at is not None and time.monotonic() - self._finished_at >= self.linger_s


def main(args: list[str] | None = None) -> int:
    return common.run_node(SceneReplayNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
