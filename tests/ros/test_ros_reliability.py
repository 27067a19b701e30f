"""Nothing lost, nothing silent: wrong-typed parameters, pools of another scene, dropped messages.

- every node answers a parameter of the wrong type with one ``cannot start: ...`` line and exit status 2
  (``ros/params.py::declare``), and takes an integer for a float parameter;
- a pool whose ``scene_token`` is not the scene's is rejected (``core/scene.py::check_pool_matches``);
- a message a subscriber never got (sent before it matched, or lost in a full queue) is counted dropped
  and warned (``ros/counting.py::subscribe_counted``), and the counts are logged at exit (``run_node``);
- the README's examples, run as written, lose nothing.

ROS tests start real processes on the session's private domain (tests/rosutil.py).
"""

from __future__ import annotations

import re
import shlex
import textwrap
import time

import pytest

from navscore_ros.core import rungs
from navscore_ros.core.data.bags import read_scenes, write_scenes
from navscore_ros.core.data.make_sample_tiny import sample_scenes
from navscore_ros.core.scene import SceneValidationError, check_pool_matches
from tests.factories import fallback_pool, pool_for, straight_scene
from tests.rosutil import (
    REPO,
    node_counts,
    ros_env,
    start_node,
    stop,
    subscriber_beside_replay,
    wait_output,
)

ros = pytest.mark.ros

# node -> a parameter override of the wrong type (the parameter's name is the first word)
WRONG_TYPED = {
    "labeler_node": "service:=12",  # string parameter, integer given
    "planner_node": "threads:=1.5",  # integer parameter, float given
    "pool_inspector_node": "expect:=2.5",
    "rung_generator_node": "label:=maybe",  # bool parameter; rcl reads 'maybe' as a string
    "scene_counter_node": "expect:=2.5",
    "scene_replay_node": "loop:=maybe",
    "scorer_node": "markers:=maybe",
    "selection_recorder_node": "depth:=1.5",
}


# -- item 8: parameters of the wrong type ----------------------------------------------------------------

@ros
@pytest.mark.parametrize("node", sorted(WRONG_TYPED))
def test_wrong_typed_parameter_is_one_cannot_start_line_and_exit_2(node, tmp_path):
    override = WRONG_TYPED[node]
    name, given = override.split(":=")
    extra = ["-p", "bag:=bags/sample_tiny"] if node == "scene_replay_node" else []
    proc = start_node(node, "--ros-args", *extra, "-p", override, env=ros_env())
    rc, out = wait_output(proc, timeout=30)
    assert rc == 2, out
    lines = [line for line in out.splitlines() if "cannot start:" in line]
    assert len(lines) == 1, out
    assert f"parameter '{name}' must be" in lines[0] and given in lines[0], lines[0]
    assert "Traceback" not in out and "InvalidParameterTypeException" not in out, out


def _bag(tmp_path, logs: int = 3, per_log: int = 5):
    """A fresh scene bag (written with this checkout's message definitions)."""
    scenes, pools = sample_scenes(logs=logs, per_log=per_log, seed=11)
    write_scenes(tmp_path / "bag", scenes, pools=pools)
    return tmp_path / "bag", scenes


@ros
def test_an_integer_for_a_float_parameter_is_taken_as_that_float(tmp_path):
    bag, _ = _bag(tmp_path, 1, 2)
    proc = start_node("scene_replay_node", "--ros-args", "-p", f"bag:={bag}", "-p", "rate_hz:=40",
                      "-p", "max_scenes:=1", "-p", "linger_s:=0", env=ros_env())
    rc, out = wait_output(proc, timeout=30)
    assert rc == 0, out
    assert "at 40 Hz" in out and "published 1 scenes" in out, out


def test_no_node_declares_a_parameter_around_params_declare():
    """Every parameter goes through params.declare, so every node gets its type check."""
    direct = [p.name for p in (REPO / "navscore_ros" / "ros" / "nodes").glob("*.py")
              if "declare_parameter" in p.read_text()]
    assert direct == []


# -- item 7: a pool of another scene ---------------------------------------------------------------------

def test_check_pool_matches_names_both_tokens():
    scene = straight_scene(left=1.8, token="curb")
    check_pool_matches(scene, fallback_pool(scene, token="curb"))
    with pytest.raises(SceneValidationError, match=r"scene 'curb'.*pool.scene_token.*'other'.*'curb'"):
        check_pool_matches(scene, fallback_pool(scene, token="other"))


def test_generate_rungs_rejects_a_pool_of_another_scene():
    scene = straight_scene(left=1.8, token="curb")
    with pytest.raises(rungs.RungError, match=r"'other'.*'curb'"):
        rungs.generate_rungs(scene, fallback_pool(scene, token="other"), designs=("lateral",), evaluator="identity")
    ok = rungs.generate_rungs(scene, fallback_pool(scene, token="curb"), designs=("lateral",), evaluator="identity")
    same = rungs.generate_rungs(scene, pool_for(scene), designs=("lateral",), evaluator="identity")
    assert [r.delta for r in ok.rungs] == [r.delta for r in same.rungs]


# -- item 5: drops are counted and warned ----------------------------------------------------------------

# A real subscriber process (run_node, subscribe_counted) with a KEEP_LAST 1 queue and a 0.2 s callback: a
# 20 Hz replay overflows it. It stops once the bag's last scene arrived (KEEP_LAST keeps the newest).
SLOW_SUBSCRIBER = textwrap.dedent("""
    import sys, time
    from navscore_msgs.msg import Scene
    from rclpy.node import Node
    from navscore_ros.ros import counting, lifecycle, qos

    class SlowSubscriber(Node):
        def __init__(self):
            super().__init__("slow_subscriber")
            self.counts = counting.Counts("slow_subscriber", ("received",))
            self.last, self.start = None, time.monotonic()
            counting.subscribe_counted(self, self.counts, Scene, "/navscore/scene", self._on_scene,
                                     qos.reliable_qos(1))

        def _on_scene(self, msg):
            self.last = msg.token
            time.sleep(0.2)

        def done(self):
            return self.last == sys.argv[1] or time.monotonic() - self.start > 300

    raise SystemExit(lifecycle.run_node(SlowSubscriber))
""")

@ros
def test_a_subscriber_queue_overflow_is_counted_and_warned(tmp_path):
    bag, scenes = _bag(tmp_path)
    env = ros_env()
    out, _ = subscriber_beside_replay(SLOW_SUBSCRIBER, bag, scenes[-1].token, env)
    received, dropped = node_counts(out, "slow_subscriber")
    assert dropped > 0 and received + dropped == len(scenes), out  # every published scene accounted for
    assert "queue overflowed" in out and "WARN" in out, out
    assert f"slow_subscriber counts: received {received}, skipped 0, dropped {dropped} " \
           f"(/navscore/scene: queue overflow: {dropped})" in out


@ros
def test_scenes_sent_before_the_counter_matched_are_counted_and_warned(tmp_path):
    bag, _ = _bag(tmp_path, 2, 3)
    env = ros_env()
    log = tmp_path / "replay.log"
    replay = start_node("scene_replay_node", "--ros-args", "--log-level", "debug",  # debug: a line per scene
                        "-p", f"bag:={bag}", "-p", "rate_hz:=10.0", "-p", "loop:=true", env=env, log=log)
    try:
        # the replay is well into its loop (10 scenes published, however long its start took): the counter
        # starts late
        deadline = time.monotonic() + 300
        while log.read_text().count("published scene") < 10 and replay.poll() is None and time.monotonic() < deadline:
            time.sleep(0.1)
        counter = start_node("scene_counter_node", "--ros-args", "-p", "expect:=3", "-p", "timeout_s:=300.0", env=env)
        rc, out = wait_output(counter, timeout=330)
    finally:
        stop(replay)
    assert rc == 0, out
    received, dropped = node_counts(out, "scene_counter_node")
    assert received >= 3 and dropped >= 5, out
    assert "were published before this node's subscription matched" in out, out
    assert "/navscore/scene: sent before this node matched" in out, out


# -- item 5: the README's examples, as written, lose nothing ---------------------------------------------

def _readme_block(after: str) -> list[str]:
    """The lines of the first ```bash block after the text ``after`` in README.md."""
    text = (REPO / "README.md").read_text()
    block = text[text.index(after):].split("```bash\n", 1)[1].split("```", 1)[0]
    return [line.split("#")[0].strip() for line in block.splitlines() if line.split("#")[0].strip()]


@ros
def test_readme_scene_counter_example_loses_nothing():
    """The README's replay + scene_counter_node example, the counter started second (2.5 s later, "in a
    second shell"), counts all 6 scenes of bags/sample_tiny."""
    runs = [re.fullmatch(r'make run NODE=(\S+) ARGS="([^"]*)"', line) for line in
            _readme_block("## Running nodes on the PyPI setup")]
    runs = [(m.group(1), shlex.split(m.group(2))) for m in runs if m]
    assert [name for name, _ in runs] == ["scene_replay_node", "scene_counter_node"], runs
    env = ros_env()
    procs = []
    try:
        for name, args in runs:
            procs.append(start_node(name, *args, env=env))
            time.sleep(2.5)
        rc, out = wait_output(procs[1], timeout=40)
        rc_replay, out_replay = wait_output(procs[0], timeout=20)
    finally:
        for proc in procs:
            stop(proc)
    assert rc == 0 and rc_replay == 0, out + out_replay
    assert "received 6 scenes (0 bad)" in out, out
    assert node_counts(out, "scene_counter_node") == (6, 0), out


@ros
def test_readme_manual_pipeline_loses_nothing(tmp_path):
    """The README's manual scoring pipeline, started in its order (one process per shell, 1 s apart), on
    the first 8 scenes of bags/nuscenes_mini: every scene is planned, scored and recorded, nothing dropped."""
    lines = [line for line in _readme_block("one process per shell") if line.startswith("install/")]
    assert len(lines) == 4, lines
    n = 8
    bag = tmp_path / "nuscenes8"
    write_scenes(bag, [s for _, s in zip(range(n), read_scenes(REPO / "bags" / "nuscenes_mini"), strict=False)])
    env = ros_env()
    procs = {}
    try:
        for line in lines:
            words = shlex.split(line.replace("bags/nuscenes_mini", str(bag))
                                .replace("runs/mf8_nuscenes/bag", str(tmp_path / "run" / "bag")))
            name = words[0].rsplit("/", 1)[1]
            procs[name] = start_node(name, *words[1:], env=env)
            time.sleep(1.0)
        rc, out = wait_output(procs["selection_recorder_node"], timeout=500)
    finally:
        outs = {name: stop(proc) for name, proc in procs.items()}
    outs["selection_recorder_node"] = out
    everything = "\n".join(outs.values())
    assert rc == 0, everything
    assert "replay finished: sent 8, skipped 0, lost 0" in outs["scene_replay_node"], everything
    assert node_counts(outs["planner_node"], "planner_node") == (n, 0), everything
    assert node_counts(outs["scorer_node"], "scorer_node") == (n, 0), everything
    for short in ("scenes", "pools", "selections"):
        assert node_counts(out, short) == (n, 0), out
    assert "dropped" in everything and "queue overflowed" not in everything, everything
