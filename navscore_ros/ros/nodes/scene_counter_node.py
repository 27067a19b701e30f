"""scene_counter_node: subscribe to navscore_msgs/msg/Scene, print one line per scene, exit when done.

A small diagnostic (and the receiving end of ``make demo``): it decodes each message into the validated
Scene dataclass, prints ``scene <n>: <token> log=<log> agents=<A> polygons=<P>``, and exits 0 once it has
``expect`` scenes, or 1 after ``timeout_s`` with fewer (``expect`` = 0: run until Ctrl-C).

Parameters (``--ros-args -p name:=value``): :class:`CounterParams`.

Counts (received, counted, skipped bad messages, dropped: scenes published before it matched or lost in a
full queue, seen from the publisher's sequence numbers and warned) are logged at exit. Start it before the
replay, or give the replay ``-p wait_for_subscribers:=1``: scenes sent before it matched are lost.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

from navscore_msgs.msg import Scene
from rclpy.node import Node

from navscore_ros.ros import counting, lifecycle, params, qos
from navscore_ros.wire import mapping
from navscore_ros.wire.names import SCENE_TOPIC


@dataclass(frozen=True)
class CounterParams:
    topic: str = params.param(SCENE_TOPIC, "Scene topic", params.topic_name)
    expect: int = params.param(0, "exit 0 after this many scenes (0 = never)",
                               params.at_least(0, "0 = run until Ctrl-C or timeout_s"))
    timeout_s: float = params.param(30.0, "exit 1 after this long", params.above(0))


class SceneCounterNode(Node):
    def __init__(self):
        super().__init__("scene_counter_node")
        self.params = params.declare_all(self, CounterParams)
        self.count = 0
        self.bad = 0
        self.exit_code = 0
        self._start = time.monotonic()
        self.counts = counting.Counts("scene_counter_node", ("received", "counted"))
        topic, expect = self.params.topic, self.params.expect
        counting.subscribe_counted(self, self.counts, Scene, topic, self._on_scene, qos.reliable_qos(10))
        self.get_logger().info(f"counting scenes on {topic}" + (f" (expecting {expect})" if expect else ""))

    def _on_scene(self, msg) -> None:
        try:
            scene = mapping.msg_to_scene(msg)
        except ValueError as exc:
            self.bad += 1
            self.counts.skip("bad scene message")
            lifecycle.log_bad_request(self, f"bad scene message on {self.params.topic}", exc)
            return
        self.count += 1
        self.counts.add("counted")
        print(f"scene {self.count}: {scene.token} log={scene.log_name} agents={len(scene.agents)} "
              f"polygons={len(scene.map.polygons)}", flush=True)

    def done(self) -> bool:
        expect = self.params.expect
        if expect and self.count >= expect:
            print(f"received {self.count} scenes ({self.bad} bad)", flush=True)
            return True
        if time.monotonic() - self._start > self.params.timeout_s:
            print(f"timeout: received {self.count}/{expect or '?'} scenes ({self.bad} bad)", flush=True)
            self.exit_code = 1 if expect else 0
            return True
        return False


def main(args: list[str] | None = None) -> int:
    return lifecycle.run_node(SceneCounterNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
