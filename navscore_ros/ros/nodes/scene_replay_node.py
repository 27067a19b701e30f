"""scene_replay_node: publish the scenes of a scene bag as ``navscore_msgs/msg/Scene``, one by one.

Parameters (``--ros-args -p name:=value`` or ``--params-file config/scene_replay_node.yaml``):

    bag                   (str)    rosbag2 directory or .mcap file with /navscore/scene (required)
    rate_hz               (float)  scenes per second (default 2.0)
    loop                  (bool)   start over at the end of the bag (default false: stop and exit 0)
    topic                 (str)    output topic (default /navscore/scene), RELIABLE, KEEP_LAST 10
    wait_for_subscribers  (int)    wait until this many subscribers matched before the first scene
                                   (default 0); a VOLATILE topic drops what is sent before a match
    wait_timeout_s        (float)  give up waiting after this long and start anyway (default 10.0)
    linger_s              (float)  stay alive this long after the last scene so it is delivered (default 1.0)
    max_scenes            (int)    stop after publishing this many scenes (default 0 = the whole bag; with
                                   ``loop``, the count runs across passes)

Behaviour: the bag is streamed (memory independent of its size). A message that fails to decode or
validate is logged (scene index and reason) and skipped; the node keeps going. A missing, corrupt or
truncated bag, or one written with other message definitions, is a clear startup error (exit status 2);
damage found mid-bag is logged and ends the replay with exit status 1. ``header.stamp`` is the scene's
t0, as in the bag (the message mirrors the Scene dataclass).

Run: ``make run NODE=scene_replay_node ARGS="--ros-args -p bag:=bags/sample_tiny"`` (PyPI setup) or
``ros2 run navscore_ros scene_replay_node --ros-args -p bag:=bags/sample_tiny`` (a ROS install).
"""

from __future__ import annotations

import time

from navscore_msgs.msg import Scene
from rclpy.node import Node

from navscore_ros.core.data.bags import BagError, ReadStats, read_scenes
from navscore_ros.names import SCENE_TOPIC
from navscore_ros.ros import common, convert


class SceneReplayNode(Node):
    def __init__(self):
        super().__init__("scene_replay_node")
        self.bag = str(common.declare(self, "bag", "", "rosbag2 directory or .mcap file with /navscore/scene"))
        self.rate_hz = float(common.declare(self, "rate_hz", 2.0, "scenes per second"))
        self.loop = bool(common.declare(self, "loop", False, "start over at the end of the bag"))
        self.topic = str(common.declare(self, "topic", SCENE_TOPIC, "output topic"))
        self.wait_for_subscribers = int(common.declare(self, "wait_for_subscribers", 0,
                                                       "subscribers to wait for before the first scene"))
        self.wait_timeout_s = float(common.declare(self, "wait_timeout_s", 10.0, "max wait for subscribers"))
        self.linger_s = float(common.declare(self, "linger_s", 1.0, "stay alive after the last scene"))
        self.max_scenes = int(common.declare(self, "max_scenes", 0, "stop after this many scenes (0 = all)"))
        if not self.bag:
            raise common.NodeStartupError("parameter 'bag' is required (-p bag:=PATH)")
        if not self.rate_hz > 0:
            raise common.NodeStartupError(f"parameter 'rate_hz' must be > 0, got {self.rate_hz}")
        if self.max_scenes < 0:
            raise common.NodeStartupError(f"parameter 'max_scenes' must be >= 0 (0 = all), got {self.max_scenes}")
        self.stats = ReadStats()
        self.published = 0
        self.exit_code = 0
        self._finished_at: float | None = None
        self._pending = None
        try:
            self._scenes = self._open()
            self._pending = next(self._scenes, None)  # surfaces a missing/corrupt bag now, at startup
        except BagError as exc:
            raise common.NodeStartupError(str(exc)) from None
        if self._pending is None:
            raise common.NodeStartupError(f"bag {self.bag!r} holds no valid scene ({self.stats.skipped} bad)")
        self.publisher = self.create_publisher(Scene, self.topic, common.reliable_qos(10))
        self._started = time.monotonic()
        self._waiting = self.wait_for_subscribers > 0
        self.timer = self.create_timer(1.0 / self.rate_hz, self._tick)
        self.get_logger().info(f"replaying {self.bag} on {self.topic} at {self.rate_hz:g} Hz"
                               f"{' (looping)' if self.loop else ''}"
                               f"{f' (first {self.max_scenes} scenes)' if self.max_scenes else ''}")

    def _open(self):
        def on_skip(index: int, exc: Exception) -> None:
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

    def _tick(self) -> None:
        if self._finished_at is not None:
            return
        if self._waiting:
            matched = self.publisher.get_subscription_count()
            waited = time.monotonic() - self._started
            if matched < self.wait_for_subscribers and waited < self.wait_timeout_s:
                return
            if matched < self.wait_for_subscribers:
                self.get_logger().warning(f"only {matched}/{self.wait_for_subscribers} subscribers after "
                                          f"{waited:.1f} s; starting anyway")
            self._waiting = False
        if self.max_scenes and self.published >= self.max_scenes:
            self.get_logger().info(f"max_scenes reached: published {self.published} scenes, "
                                   f"skipped {self.stats.skipped}")
            self._finished_at = time.monotonic()
            return
        try:
            scene = self._next_scene()
        except BagError as exc:
            self.get_logger().error(f"replay stopped: {exc}")
            self.exit_code = 1
            self._finished_at = time.monotonic()
            return
        if scene is None:
            self.get_logger().info(f"end of bag: published {self.published} scenes, skipped {self.stats.skipped}")
            self._finished_at = time.monotonic()
            return
        try:
            msg = convert.scene_to_msg(scene)
        except Exception as exc:  # keep going on a scene the message layer rejects
            common.log_bad_request(self, f"skipping scene {scene.token!r}", exc)
            return
        self.publisher.publish(msg)
        self.published += 1
        self.get_logger().debug(f"published scene {scene.token}")

    def done(self) -> bool:
        return self._finished_at is not None and time.monotonic() - self._finished_at >= self.linger_s


def main(args: list[str] | None = None) -> int:
    return common.run_node(SceneReplayNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
