"""scene_counter_node: subscribe to navscore_msgs/msg/Scene, print one line per scene, exit when done.

A small diagnostic (and the receiving end of ``make demo``): it decodes each message into the validated
Scene dataclass, prints ``scene <n>: <token> log=<log> agents=<A> polygons=<P>``, and exits 0 once it has
``expect`` scenes, or 1 after ``timeout_s`` with fewer (``expect`` = 0: run until Ctrl-C).

Parameters: ``topic`` (default /navscore/scene), ``expect`` (int >= 0, default 0), ``timeout_s`` (> 0,
default 30.0).

Counts (received, counted, skipped bad messages, dropped: scenes published before it matched or lost in a
full queue, seen from the publisher's sequence numbers and warned) are logged at exit. Start it before the
replay, or give the replay ``-p wait_for_subscribers:=1``: scenes sent before it matched are lost.
"""

from __future__ import annotations

import time

from navscore_msgs.msg import Scene
from rclpy.node import Node

from navscore_ros.names import SCENE_TOPIC
from navscore_ros.ros import common, convert


class SceneCounterNode(Node):
    def __init__(self):
        super().__init__("scene_counter_node")
        self.topic = str(common.declare(self, "topic", SCENE_TOPIC, "Scene topic", common.topic_name))
        self.expect = int(common.declare(self, "expect", 0, "exit 0 after this many scenes (0 = never)",
                                         common.at_least(0, "0 = run until Ctrl-C or timeout_s")))
        self.timeout_s = float(common.declare(self, "timeout_s", 30.0, "exit 1 after this long", common.above(0)))
        common.refuse_unknown_parameters(self)
        self.count = 0
        self.bad = 0
        self.exit_code = 0
        self._start = time.monotonic()
        self.counts = common.Counts("scene_counter_node", ("received", "counted"))
        common.subscribe_counted(self, self.counts, Scene, self.topic, self._on_scene, common.reliable_qos(10))
        self.get_logger().info(f"counting scenes on {self.topic}" + (f" (expecting {self.expect})" if self.expect else ""))

    def _on_scene(self, msg) -> None:
        try:
            scene = convert.msg_to_scene(msg)
        except ValueError as exc:
            self.bad += 1
            self.counts.skip("bad scene message")
            common.log_bad_request(self, f"bad scene message on {self.topic}", exc)
            return
        self.count += 1
        self.counts.add("counted")
        print(f"scene {self.count}: {scene.token} log={scene.log_name} agents={len(scene.agents)} "
              f"polygons={len(scene.map.polygons)}", flush=True)

    def done(self) -> bool:
        if self.expect and self.count >= self.expect:
            print(f"received {self.count} scenes ({self.bad} bad)", flush=True)
            return True
        if time.monotonic() - self._start > self.timeout_s:
            print(f"timeout: received {self.count}/{self.expect or '?'} scenes ({self.bad} bad)", flush=True)
            self.exit_code = 1 if self.expect else 0
            return True
        return False


def main(args: list[str] | None = None) -> int:
    return common.run_node(SceneCounterNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
