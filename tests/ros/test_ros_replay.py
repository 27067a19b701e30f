"""Two-process rclpy tests: scene_replay_node publishes a bag's scenes, another process receives them.

Private ROS_DOMAIN_ID per pytest session + ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST (tests/rosutil.py);
every process is stopped with SIGINT, a resend, then SIGKILL, and no wait is unbounded.
"""

from __future__ import annotations

import pickle
import shutil
import textwrap

import pytest

from navscore_ros.core.data.bags import read_scenes, write_scenes
from navscore_ros.core.data.make_sample_tiny import sample_scenes
from tests.factories import bag_with_bad_scene
from tests.rosutil import assert_same, beside_replay, replay_node, ros_env, start_node, start_python, stop, wait_output

pytestmark = pytest.mark.ros

# Receiver: collect `expect` Scene messages (as validated dataclasses) and pickle them, or give up.
RECEIVER = textwrap.dedent("""
    import pickle, sys, time
    import rclpy
    from navscore_msgs.msg import Scene
    from navscore_ros.wire import names
    from navscore_ros.ros import lifecycle, qos
    from navscore_ros.wire import mapping
    expect, out, timeout = int(sys.argv[1]), sys.argv[2], float(sys.argv[3])
    rclpy.init()
    node = rclpy.create_node("test_receiver")
    got = []
    node.create_subscription(Scene, names.SCENE_TOPIC, lambda m: got.append(mapping.msg_to_scene(m)),
                             qos.reliable_qos(10))
    start = time.monotonic()
    try:
        lifecycle.spin(node, until=lambda: len(got) >= expect or time.monotonic() - start > timeout)
    finally:
        pickle.dump(got, open(out, "wb"))
        node.destroy_node()
        rclpy.shutdown()
    print(f"received {len(got)}")
""")


def _replay_to_receiver(bag, expect, got_path, env):
    """The receiver (waiting for ``expect`` scenes, pickled to ``got_path``) beside a replay of ``bag``, both
    left to exit by themselves (40 s / 15 s). Returns (rc_recv, out_recv, rc_node, out_node)."""
    return beside_replay(RECEIVER, [str(expect), str(got_path), "30"], bag, env, linger_s=0.5, timeouts=(40, 15))


def test_replay_delivers_every_scene_in_order(tmp_path):
    scenes, pools = sample_scenes(logs=3, per_log=5, seed=11)
    bag = tmp_path / "fifteen"
    write_scenes(bag, scenes, pools=pools)
    rc_recv, out_recv, rc_node, out_node = _replay_to_receiver(bag, len(scenes), tmp_path / "got.pkl", ros_env())
    assert rc_recv == 0, out_recv
    assert rc_node == 0, out_node  # stops by itself at the end of the bag
    assert "end of bag: published 15 scenes, skipped 0" in out_node
    got = pickle.loads((tmp_path / "got.pkl").read_bytes())
    assert [s.token for s in got] == [s.token for s in scenes]
    for a, b in zip(scenes, got, strict=True):
        assert_same(a, b)


def test_replay_skips_a_bad_message_and_keeps_going(tmp_path):
    scenes = bag_with_bad_scene(tmp_path / "bad")
    rc_recv, out_recv, rc_node, out_node = _replay_to_receiver(tmp_path / "bad", 4, tmp_path / "got.pkl", ros_env())
    assert rc_recv == 0 and rc_node == 0, out_recv + out_node
    assert "skipping scene message 2" in out_node and "ego.velocity" in out_node
    assert "published 4 scenes, skipped 1" in out_node
    got = pickle.loads((tmp_path / "got.pkl").read_bytes())
    assert [s.token for s in got] == [s.token for i, s in enumerate(scenes) if i != 2]


@pytest.mark.parametrize("damage", ["missing", "truncated"])
def test_replay_startup_error_on_bad_bag(tmp_path, repo, damage):
    bag = tmp_path / "bag"
    if damage == "truncated":
        shutil.copytree(repo / "bags" / "sample_tiny", bag)
        f = next(bag.glob("*.mcap"))
        f.write_bytes(f.read_bytes()[:3000])
    node = start_node("scene_replay_node", "--ros-args", "-p", f"bag:={bag}", env=ros_env())
    rc, out = wait_output(node, timeout=20)
    assert rc == 2, out
    assert "cannot start" in out and str(bag) in out
    assert ("does not exist" if damage == "missing" else "corrupt or truncated") in out


def test_looping_replay_stops_cleanly_on_sigint(repo, tmp_path):
    env = ros_env()
    receiver = start_python(RECEIVER, "9", str(tmp_path / "got.pkl"), "30", env=env)  # > 6: needs a loop
    node = replay_node(repo / "bags" / "sample_tiny", env, "-p", "loop:=true")
    try:
        rc_recv, out_recv = wait_output(receiver, timeout=40)
    finally:
        stop(receiver)
        out_node = stop(node)
    assert rc_recv == 0, out_recv
    assert node.returncode == 0, out_node  # SIGINT -> clean shutdown, status 0
    got = pickle.loads((tmp_path / "got.pkl").read_bytes())
    tokens = [s.token for s in read_scenes(repo / "bags" / "sample_tiny")]
    assert [s.token for s in got[:9]] == (tokens + tokens)[:9]


#: A planner's consumers as the replay sees them: a candidates publisher and one subscriber (the scorer),
#: no second subscriber (the recorder's pool subscription has not come up).
ONE_POOL_CONSUMER = textwrap.dedent("""
    import time
    import rclpy
    from navscore_msgs.msg import CandidatePool
    rclpy.init()
    node = rclpy.create_node("one_pool_consumer")
    node.create_publisher(CandidatePool, "/navscore/candidates", 10)
    node.create_subscription(CandidatePool, "/navscore/candidates", lambda msg: None, 10)
    end = time.monotonic() + 30
    while time.monotonic() < end:
        rclpy.spin_once(node, timeout_sec=0.1)
""")


def test_replay_waits_for_every_candidates_subscriber_it_is_told_of(repo):
    """``candidates_subscribers:=2`` with one subscriber up: the replay does not start until its wait times
    out, and says what it missed (a recorder that matched late lost the first pools)."""
    env = ros_env()
    helper = start_python(ONE_POOL_CONSUMER, env=env)
    try:
        rc, out = wait_output(start_node("scene_replay_node", "--ros-args", "-p",
                                         f"bag:={repo / 'bags' / 'sample_tiny'}", "-p", "wait_for_candidates:=true",
                                         "-p", "candidates_subscribers:=2", "-p", "wait_timeout_s:=4.0",
                                         "-p", "rate_hz:=20.0", env=env), timeout=40)
    finally:
        stop(helper)
    assert rc == 0, out
    assert "1/2 subscribers of /navscore/candidates after 4." in out and "starting anyway" in out, out
