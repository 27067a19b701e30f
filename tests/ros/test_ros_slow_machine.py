"""A loaded machine is slower, never wrong (issue 22, item 2): real nodes in real processes.

- a selection that comes after the replay's pacing deadline frees the slot, is accepted as late, and is
  recorded; the replay counts it late, not lost (``core/pacing.py``, scene_replay_node);
- a node that has finished its work exits 0 when stop requests reach it during the interpreter's
  teardown (``ros/lifecycle.py::run_node``; run-pipeline's replay exited -2 under load);
- messages that reached a subscriber's queue after it matched, and were overwritten before a busy node took
  its first message, are a queue overflow, not "sent before this node matched" (``SequenceGaps``).

The load is made, not waited for: a relay that holds one selection back, SIGINTs sent all through the
teardown, an executor blocked by a callback. ROS tests use the session's domain (tests/rosutil.py).
"""

from __future__ import annotations

import re
import signal
import textwrap
import time

import pytest

from navscore_ros.core.data.bags import read_scenes, read_selections, write_scenes
from navscore_ros.core.data.make_sample_tiny import sample_scenes
from tests.rosutil import (
    REPO,
    node_counts,
    ros_env,
    start_node,
    start_python,
    stop,
    subscriber_beside_replay,
    wait_output,
)

pytestmark = pytest.mark.ros

SAMPLE_TINY = REPO / "bags" / "sample_tiny"

def test_a_finished_node_exits_0_when_stop_requests_reach_its_teardown(tmp_path):
    """The replay logs its counts (its work is done), then SIGINT every 10 ms until it has exited: what
    run-pipeline's stop does on a loaded machine, where the interpreter's teardown takes seconds. Python
    removes its signal handlers before that teardown, so a stop request there killed the node (-2)."""
    log = tmp_path / "replay.log"
    proc = start_node("scene_replay_node", "--ros-args", "-p", f"bag:={SAMPLE_TINY}", "-p", "rate_hz:=20.0",
                      "-p", "max_scenes:=2", "-p", "linger_s:=0.0", env=ros_env(), log=log)
    try:
        deadline = time.monotonic() + 120
        while "scene_replay_node counts:" not in log.read_text() and proc.poll() is None \
                and time.monotonic() < deadline:
            time.sleep(0.01)
        requests = 0
        while proc.poll() is None and time.monotonic() < deadline:
            proc.send_signal(signal.SIGINT)
            requests += 1
            time.sleep(0.01)
    finally:
        stop(proc)
    out = log.read_text()
    assert "replay finished: sent 2" in out and "scene_replay_node counts:" in out, out
    assert proc.returncode == 0, f"exit status {proc.returncode} after {requests} SIGINT(s):\n{out}"


# A relay between the real scorer (its output_topic moved to /navscore/selection_raw) and /navscore/selection
# that holds the selection of one scene (argv[1]) back for argv[2] seconds: a scorer stalled by a busy
# machine. It offers /navscore/selection only once the scorer's publisher matched it, so the replay (which
# waits for a publisher of the selection topic) cannot start before the relay hears the scorer.
SLOW_RELAY = textwrap.dedent("""
    import sys, time
    from navscore_msgs.msg import Selection
    from rclpy.node import Node
    from navscore_ros.ros import counting, lifecycle, qos

    class SlowRelay(Node):
        def __init__(self):
            super().__init__("slow_relay")
            self.held, self.hold_s, self.queue, self.out = sys.argv[1], float(sys.argv[2]), [], None
            self.relayed = 0
            self.sub = self.create_subscription(Selection, "/navscore/selection_raw", self._on_selection,
                                                qos.reliable_qos(100))
            self.timer = self.create_timer(0.02, self._tick)

        def _on_selection(self, msg):
            delay = self.hold_s if msg.scene_token == self.held else 0.0
            self.queue.append((time.monotonic() + delay, msg))

        def _tick(self):
            if self.out is None and self.sub.get_publisher_count() > 0:
                self.out = self.create_publisher(Selection, "/navscore/selection", qos.reliable_qos(100))
            now = time.monotonic()
            for item in [q for q in self.queue if q[0] <= now]:
                self.queue.remove(item)
                self.out.publish(item[1])
                self.relayed += 1
                print(f"RELAYED {item[1].scene_token}", flush=True)

    raise SystemExit(lifecycle.run_node(SlowRelay))
""")


def test_a_late_selection_is_accepted_and_recorded_not_counted_lost(tmp_path):
    """A 1 s pacing deadline (the latency factor made negligible) and one selection held back 6 s: the scene
    is late, its slot freed, and its selection, when it comes, is accepted, counted late and recorded. Before,
    the replay counted it lost after pace_timeout_s, and the recorder, told one scene was lost, could stop
    before the selection came."""
    scenes = list(read_scenes(SAMPLE_TINY))
    held = scenes[1].token
    env = ros_env()
    stats = tmp_path / "recorder.json"
    procs = {}
    try:
        procs["relay"] = start_python(SLOW_RELAY, held, "6.0", env=env)
        procs["recorder"] = start_node("selection_recorder_node", "--ros-args", "-p", f"bag:={tmp_path / 'bag'}",
                                       "-p", "stop_after_replay:=true", "-p", f"stats_json:={stats}", env=env)
        procs["scorer"] = start_node("scorer_node", "--ros-args", "-p", "planner:=dd20", "-p", "markers:=false",
                                     "-p", "output_topic:=/navscore/selection_raw", env=env)
        procs["planner"] = start_node("planner_node", "--ros-args", "-p", "profile:=dd20", env=env)
        procs["replay"] = start_node("scene_replay_node", "--ros-args", "-p", f"bag:={SAMPLE_TINY}",
                                     "-p", "paced:=true", "-p", "wait_for_subscribers:=3",
                                     "-p", "candidates_subscribers:=2", "-p", "selection_subscribers:=2",
                                     "-p", "pace_timeout_s:=1.0", "-p", "pace_latency_factor:=0.001", env=env)
        rc, out = wait_output(procs.pop("recorder"), timeout=500)
        rc_replay, out_replay = wait_output(procs.pop("replay"), timeout=60)
    finally:
        outs = {name: stop(proc) for name, proc in procs.items()}
    everything = "\n".join([out, out_replay, *outs.values()])
    assert rc == 0 and rc_replay == 0, everything
    assert f"RELAYED {held}" in outs["relay"], everything
    assert f"no selection for scene {held!r} after" in out_replay and "slot freed" in out_replay, out_replay
    assert f"late selection for scene {held!r}" in out_replay, out_replay
    finished = re.search(r"replay finished: sent (\d+), skipped 0, lost (\d+), late (\d+)", out_replay)
    assert finished, out_replay
    sent, lost, late = map(int, finished.groups())
    assert (sent, lost) == (len(scenes), 0) and late >= 1, out_replay  # a loaded machine may make more late
    assert sorted(s.scene_token for s in read_selections(tmp_path / "bag")) == sorted(s.token for s in scenes)
    assert "no selection within" not in everything and "counted lost" not in everything, everything


# A real subscriber (run_node, subscribe_counted, KEEP_LAST 1) whose executor is blocked for 3 s once, 0.3 s
# after it matched the replay (a loaded machine that does not get to take its first message): every scene
# reaches its queue after the match, and all but the newest are overwritten before the first take.
BUSY_AT_START = textwrap.dedent("""
    import sys, time
    from navscore_msgs.msg import Scene
    from rclpy.node import Node
    from navscore_ros.ros import counting, lifecycle, qos

    class BusyAtStart(Node):
        def __init__(self):
            super().__init__("busy_subscriber")
            self.counts = counting.Counts("busy_subscriber", ("received",))
            self.last, self.start, self.matched_at, self.blocked = None, time.monotonic(), None, False
            self.sub = counting.subscribe_counted(self, self.counts, Scene, "/navscore/scene", self._on_scene,
                                                qos.reliable_qos(1))
            self.timer = self.create_timer(0.05, self._tick)

        def _tick(self):
            if self.matched_at is None and self.sub.get_publisher_count() > 0:
                self.matched_at = time.monotonic()
            if not self.blocked and self.matched_at is not None and time.monotonic() - self.matched_at > 0.3:
                self.blocked = True
                print("BLOCKING", flush=True)
                time.sleep(3.0)

        def _on_scene(self, msg):
            self.last = msg.token

        def done(self):
            return self.last == sys.argv[1] or time.monotonic() - self.start > 300

    raise SystemExit(lifecycle.run_node(BusyAtStart))
""")

def test_a_queue_overflowed_before_the_first_take_is_not_called_sent_before_matching(tmp_path):
    scenes, pools = sample_scenes(logs=3, per_log=5, seed=11)
    write_scenes(tmp_path / "bag", scenes, pools=pools)
    env = ros_env()
    out, _ = subscriber_beside_replay(BUSY_AT_START, tmp_path / "bag", scenes[-1].token, env)
    received, dropped = node_counts(out, "busy_subscriber")
    assert dropped > 0 and received + dropped == len(scenes), out  # every published scene accounted for
    assert "sent before this node matched" not in out and "queue overflowed" in out, out
    assert f"busy_subscriber counts: received {received}, skipped 0, dropped {dropped} " \
           f"(/navscore/scene: queue overflow: {dropped})" in out, out
