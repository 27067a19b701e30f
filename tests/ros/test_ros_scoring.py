"""The scoring runtime on ROS, end to end: real nodes in real processes, on private ROS domains.

1. ``run_pipeline`` (scene_replay_node -> planner_node dd20 -> scorer_node -> selection_recorder_node) over
   all of ``bags/sample_tiny`` and the first 10 scenes of ``bags/procedural_test`` (one run each, shared by
   the tests through a module fixture): exact counts; the recorded bag read back with rosbags (our
   readers) and independently with the ``mcap`` library; ``metadata.yaml``'s offered QoS; the live picks
   re-scored in-process; ``navscore eval-bag`` on the recording == ``navscore eval`` on the same scenes
   (last-line JSON and per-scene CSV).
2. scorer_node fed malformed pools by a helper process: each is logged with its reason, counted and
   skipped; only the valid pools get a Selection (the in-process pick), and the node keeps serving; each
   selection also arrives as a nav_msgs/Path and a MarkerArray coloured by composed score (RViz/Foxglove).
3. selection_recorder_node: SIGTERM closes the bag with every received scene (and moves it into place);
   SIGKILL leaves the staged bag without metadata.yaml that ``navscore bags recover`` reads up to the last flush.
4. Two pipelines at once (dd20 on procedural_test, mf8 on nuscenes_mini): separate domains, no cross-talk.
5. Startup errors (scorer_node, selection_recorder_node: exit 2, one ``cannot start:`` line) and
   ``navscore eval-bag`` errors (no selections; selections without pools).
6. The latched ``/navscore/replay_status``: a subscriber that starts after the replay finished gets it.

Nodes started here use the session's domain (tests/rosutil.py::ros_env) or a domain run_pipeline reserved;
every process is stopped with SIGINT, a resend, then SIGKILL, and no wait is unbounded.
"""

from __future__ import annotations

import collections
import concurrent.futures
import contextlib
import csv
import dataclasses
import itertools
import json
import pickle
import signal
import struct
import subprocess
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from navscore_ros.core.data.bags import BagWriter, read_pools, read_scenes, read_selections
from navscore_ros.core.scorer.memory import SelectionMemory
from navscore_ros.core.scorer.recorded import RecordedRunError, evaluate_recorded
from navscore_ros.core.scorer.runtime import PoolScorer, own_pick
from navscore_ros.ros.pipeline import PipelineConfig, PipelineResult, run_pipeline
from navscore_ros.wire.names import CANDIDATES_TOPIC, FRAME_ID, SCENE_TOPIC, SELECTION_TOPIC
from tests.cliutil import finish, last_json, navscore, tagged_json
from tests.rosutil import (
    REPO,
    assert_same,
    node_with_client,
    ros_env,
    start_node,
    start_python,
    stop,
    wait_for_line,
    wait_output,
)

pytestmark = pytest.mark.ros

SAMPLE_TINY = REPO / "bags" / "sample_tiny"
PROCEDURAL = REPO / "bags" / "procedural_test"
NUSCENES = REPO / "bags" / "nuscenes_mini"
TOPICS = (SCENE_TOPIC, CANDIDATES_TOPIC, SELECTION_TOPIC)

# The two recorded runs of part 1: name -> (scene bag, planner, max_scenes (0 = all), expected scene count).
RUNS = {"sample_tiny": (SAMPLE_TINY, "dd20", 0, 6), "procedural_test": (PROCEDURAL, "dd20", 10, 10)}


@dataclasses.dataclass
class Run:
    result: PipelineResult
    source: list  # the scenes the replay should have sent, in order
    planner: str


def _first(bag: Path, n: int) -> list:
    return list(itertools.islice(read_scenes(bag), n)) if n else list(read_scenes(bag))


def _assert_same_scenes(got: list, want: list) -> None:
    assert [s.token for s in got] == [s.token for s in want]
    for a, b in zip(got, want, strict=True):
        assert_same(a, b)


# ------------------------------------------------------------------------------------------ part 1
@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> dict[str, Run]:
    """One pipeline run per entry of RUNS (one after the other), each on a domain it reserves."""
    out = {}
    for name, (bag, planner, max_scenes, n) in RUNS.items():
        cfg = PipelineConfig(scenes=str(bag), planner=planner, out=str(tmp_path_factory.mktemp(name) / "run"),
                             max_scenes=max_scenes, timeout_s=600.0)
        source = _first(bag, max_scenes)
        assert len(source) == n
        out[name] = Run(run_pipeline(cfg), source, planner)
    return out


@pytest.mark.parametrize("name", list(RUNS))
def test_pipeline_counts_are_exact(runs, name):
    run = runs[name]
    res, n = run.result, len(run.source)
    assert res.counts() == {"sent": n, "pooled": n, "selected": n, "recorded": n, "lost": 0}, res.line()
    assert res.exit_codes == {"selection_recorder_node": 0, "scorer_node": 0, "planner_node": 0,
                              "scene_replay_node": 0}, res.exit_codes
    rec = res.recorder
    for short in ("scenes", "pools", "selections"):
        assert (rec[short]["received"], rec[short]["recorded"], rec[short]["skipped"]) == (n, n, 0), rec
    assert rec["replay"] == {"sent": n, "skipped": 0, "lost": 0, "done": True, "ok": True}
    assert (res.scorer["received"], res.scorer["selected"], res.scorer["skipped"]) == (n, n, 0), res.scorer
    # the default scorer computes exact components: it received every scene, and its memory was used for
    # every scene but each log's first (EC against its own previous pick), reset once per log
    logs = len({s.log_name for s in run.source})
    assert res.scorer["scenes"] == n, res.scorer
    assert res.scorer["memory used"] == n - logs, res.scorer
    assert res.scorer["memory reset: first"] + res.scorer["memory reset: log change"] == logs, res.scorer
    assert res.scorer["memory reset: gap"] == res.scorer["memory reset: time jump"] == 0, res.scorer
    replay_log = (res.out / "logs" / "scene_replay_node.log").read_text()
    assert f"replay finished: sent {n}, skipped 0, lost 0" in replay_log


@pytest.mark.parametrize("name", list(RUNS))
def test_recorded_bag_reads_back_with_rosbags(runs, name):
    run = runs[name]
    bag = run.result.bag
    scenes, pools, selections = list(read_scenes(bag)), list(read_pools(bag)), list(read_selections(bag))
    # the replay's scenes, in order and unchanged
    _assert_same_scenes(scenes, run.source)
    tokens = {s.token for s in run.source}
    assert [p.scene_token for p in pools] == [s.token for s in run.source]  # one pool per scene, in order
    assert {s.scene_token for s in selections} == tokens and len(selections) == len(tokens)
    scorer = PoolScorer.shipped(run.planner)
    assert scorer.needs_scene  # the default computes exact components against the scene and its memory
    pool_of = {p.scene_token: p for p in pools}
    sel_of = {s.scene_token: s for s in selections}
    memory = SelectionMemory()
    for scene in run.source:  # in replay (time) order, as the live scorer saw them
        sel, pool = sel_of[scene.token], pool_of[scene.token]
        assert pool.planner == sel.planner == run.planner
        assert len(sel) == len(pool) and 0 <= sel.index < len(pool)
        assert np.array_equal(sel.trajectory, pool.trajectories[sel.index]), sel.scene_token
        assert sel.scorer == scorer.checkpoint_id and sel.composition == scorer.composition
        assert sel.planner_index == own_pick(pool.planner_scores)
        # the live pick is the in-process pick on the recorded pool, with the same memory
        want = scorer.select(pool, scene, memory)
        assert sel.index == want.index, sel.scene_token
        np.testing.assert_allclose(sel.scores, want.scores, rtol=0, atol=1e-6)
        np.testing.assert_allclose(sel.predictions, want.predictions, rtol=0, atol=1e-6)
        # the argmax, or the planner's own pick when the best is not more than the switch margin above it
        assert sel.scores[sel.index] == np.max(sel.scores) or (
            sel.index == sel.planner_index and np.max(sel.scores) - sel.scores[sel.index] <= scorer.switch_margin)


def _mcap_messages(mcap_file: Path):
    """(summary, [(topic, schema name, encoding, decoded message)]) with the mcap library's own reader."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    with mcap_file.open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        messages = [(channel.topic, schema.name, channel.message_encoding, decoded)
                    for schema, channel, _, decoded in reader.iter_decoded_messages()]
    return summary, messages


@pytest.mark.parametrize("name", list(RUNS))
def test_recorded_bag_reads_back_with_the_mcap_library(runs, name):
    run = runs[name]
    n = len(run.source)
    mcaps = sorted(run.result.bag.glob("*.mcap"))
    assert [p.name for p in mcaps] == ["bag.mcap"]
    summary, messages = _mcap_messages(mcaps[0])
    topic_of = {c.id: c.topic for c in summary.channels.values()}
    assert sorted(topic_of.values()) == sorted(TOPICS)
    assert {topic_of[i]: c for i, c in summary.statistics.channel_message_counts.items()} == {t: n for t in TOPICS}
    assert collections.Counter(m[0] for m in messages) == {t: n for t in TOPICS}
    assert {(m[0], m[1], m[2]) for m in messages} == {
        (SCENE_TOPIC, "navscore_msgs/msg/Scene", "cdr"), (CANDIDATES_TOPIC, "navscore_msgs/msg/CandidatePool", "cdr"),
        (SELECTION_TOPIC, "navscore_msgs/msg/Selection", "cdr")}
    by_topic = collections.defaultdict(list)
    for topic, _, _, msg in messages:
        by_topic[topic].append(msg)
    assert [m.token for m in by_topic[SCENE_TOPIC]] == [s.token for s in run.source]
    pools = {m.scene_token: m for m in by_topic[CANDIDATES_TOPIC]}
    assert set(pools) == {s.token for s in run.source}
    rosbags_sel = {s.scene_token: s for s in read_selections(run.result.bag)}
    for sel in by_topic[SELECTION_TOPIC]:
        pool = pools[sel.scene_token]
        assert sel.planner == pool.planner == run.planner
        assert sel.index == rosbags_sel[sel.scene_token].index
        assert list(sel.trajectory.poses) == list(pool.trajectories[sel.index].poses)
        assert len(sel.candidate_scores) == len(pool.trajectories) == len(pool.planner_scores)
        assert len(sel.candidate_predictions) == 9 * len(pool.trajectories)
        assert pool.context_rows * pool.context_cols == len(pool.context) and pool.context_cols == 256


@pytest.mark.parametrize("name", list(RUNS))
def test_recorded_metadata_lists_offered_qos(runs, name):
    run = runs[name]
    meta = yaml.safe_load((run.result.bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    n = len(run.source)
    assert meta["message_count"] == 3 * n
    topics = {t["topic_metadata"]["name"]: t for t in meta["topics_with_message_count"]}
    assert sorted(topics) == sorted(TOPICS)
    for topic, entry in topics.items():
        assert entry["message_count"] == n, topic
        profiles = entry["topic_metadata"]["offered_qos_profiles"]
        assert isinstance(profiles, list) and len(profiles) == 1, (topic, profiles)  # one publisher each
        assert profiles[0]["reliability"] == "reliable", (topic, profiles)
        assert profiles[0]["durability"] == "volatile", (topic, profiles)


def _csv_rows(path: Path) -> tuple[list[str], list[dict]]:
    with path.open(newline="") as f:
        reader = csv.DictReader(f)
        return list(reader.fieldnames or []), list(reader)


@pytest.mark.parametrize("name", list(RUNS))
def test_eval_bag_equals_eval_on_the_same_scenes(runs, name, tmp_path):
    run = runs[name]
    bag, planner, max_scenes, n = RUNS[name]
    live = navscore("eval", "--planner", planner, "--scenes", str(bag), "--max-scenes", str(n), "--csv",
                    str(tmp_path / "eval.csv"), cwd=tmp_path)
    offline = navscore("eval-bag", str(run.result.out), "--csv", str(tmp_path / "eval_bag.csv"), cwd=tmp_path)
    rc_eval, out_eval, err_eval = finish(live, 120)
    rc_bag, out_bag, err_bag = finish(offline, 120)
    assert rc_eval == 0, out_eval + err_eval
    assert rc_bag == 0, out_bag + err_bag
    want, got = last_json(out_eval), last_json(out_bag)
    assert got == want
    assert got["scenes"] == n
    assert f"{n} recorded scenes of {run.result.bag}" in out_bag and "warning" not in out_bag

    cols_eval, rows_eval = _csv_rows(tmp_path / "eval.csv")
    cols_bag, rows_bag = _csv_rows(tmp_path / "eval_bag.csv")
    assert cols_bag == cols_eval
    for prefix in ("own", "best", "scorer"):
        assert {f"{prefix}_pick", f"{prefix}_epdms", f"{prefix}_NC", f"{prefix}_EC"} <= set(cols_eval), cols_eval
    assert [r["token"] for r in rows_bag] == [r["token"] for r in rows_eval]
    assert sorted(r["token"] for r in rows_bag) == sorted(s.token for s in run.source)
    compared = [c for c in cols_eval if c.split("_")[0] in ("token", "log", "own", "best", "scorer")]
    assert len(compared) == len(cols_eval)
    for a, b in zip(rows_bag, rows_eval, strict=True):
        assert a == b, a["token"]
    # the CSV's scorer picks are the live selections
    picks = {s.scene_token: s.index for s in read_selections(run.result.bag)}
    assert {r["token"]: int(r["scorer_pick"]) for r in rows_bag} == picks


# ------------------------------------------------------------------------------------------ part 2
# Helper: publishes phases of (pool, damage) as CandidatePool messages once scorer_node listens, and
# collects the Selections; after each phase (ending with a valid pool) it waits for that pool's selection
# plus a quiet second, and records which selections had arrived by then.
POOL_CLIENT = textwrap.dedent("""
    import json, math, pickle, sys, time
    import rclpy
    from navscore_msgs.msg import CandidatePool, Selection
    from nav_msgs.msg import Path
    from visualization_msgs.msg import MarkerArray
    from navscore_ros.wire import names
    from navscore_ros.ros import qos
    from navscore_ros.ros.messages import rclpy_factory
    from navscore_ros.wire import mapping
    phases, out = pickle.load(open(sys.argv[1], "rb")), sys.argv[2]
    rclpy.init()
    node = rclpy.create_node("test_pool_client")
    pub = node.create_publisher(CandidatePool, names.CANDIDATES_TOPIC, qos.reliable_qos(10))
    got, shown = [], []
    sub = node.create_subscription(Selection, names.SELECTION_TOPIC,
                                   lambda m: got.append(mapping.msg_to_selection(m)), qos.reliable_qos(10))
    paths, markers = [], []
    node.create_subscription(Path, names.SELECTION_PATH_TOPIC, paths.append, qos.reliable_qos(10))
    node.create_subscription(MarkerArray, names.SELECTION_MARKERS_TOPIC, markers.append, qos.reliable_qos(10))

    def spin_until(cond, timeout):
        end = time.monotonic() + timeout
        while time.monotonic() < end and not cond():
            rclpy.spin_once(node, timeout_sec=0.05)
        return cond()

    def damaged(pool, damage):
        msg = mapping.pool_to_msg(pool, rclpy_factory())
        if damage == "nan":
            poses = list(msg.trajectories[2].poses)
            poses[4] = math.nan
            msg.trajectories[2].poses = poses
        elif damage == "scores":
            msg.planner_scores = list(msg.planner_scores)[:-1]
        elif damage == "context":
            msg.context = list(msg.context)[:-1]
        elif damage == "empty":
            msg.trajectories, msg.planner_scores = [], []
        elif damage == "token":
            msg.scene_token = ""
        return msg

    matched = spin_until(lambda: pub.get_subscription_count() >= 1 and sub.get_publisher_count() >= 1, 60)
    after = []
    for phase in phases:
        before = len(got)
        for pool, damage in phase:
            pub.publish(damaged(pool, damage))
        spin_until(lambda: len(got) > before, 30)
        spin_until(lambda: False, 1.0)  # anything else that would come
        after.append([s.scene_token for s in got])
    viz = {"paths": [{"frame": m.header.frame_id, "xy": [[p.pose.position.x, p.pose.position.y] for p in m.poses]}
                     for m in paths],
           "markers": [{"frame": a.markers[0].header.frame_id, "actions": [m.action for m in a.markers],
                        "widths": [m.scale.x for m in a.markers[1:]], "green": [m.color.g for m in a.markers[1:]],
                        "points": [len(m.points) for m in a.markers[1:]]} for a in markers]}
    pickle.dump(got, open(out, "wb"))
    print("CLIENT " + json.dumps({"matched": matched, "after": after, "viz": viz}), flush=True)
    node.destroy_node()
    rclpy.shutdown()
""")

def _scorer_node_with_client(params: list[str], client: str, client_args: list[str],
                             timeout: float) -> tuple[dict, str, int]:
    """A dd20 scorer_node (``params``: extra ``name:=value``) beside the ``client`` script; the client must
    exit 0 and report (its ``CLIENT {json}`` line) that it matched the node. Returns (report, node output,
    node exit status)."""
    report, node_out, node_rc = node_with_client(
        "scorer_node", ["--ros-args", "-p", "planner:=dd20", *(x for p in params for x in ("-p", p))], client,
        client_args, timeout)
    assert report["matched"], (report, node_out)
    return report, node_out, node_rc


BAD_POOLS = {  # scene token -> (damage, what the scorer's warning must name)
    "bad-nan": ("nan", "field 'pool.trajectories[2]': non-finite pose"),
    "bad-scores": ("scores", "field 'pool.planner_scores': shape (19,), expected (20)"),
    "bad-context": ("context", "field 'pool.context': {size} values, expected {rows} x 256"),
    "bad-empty": ("empty", "field 'pool.trajectories': empty pool"),
    "bad-wide": ("", "carries {rows} x 128 context tokens; this scorer ({ckpt}) reads 256-wide tokens"),
    "": ("token", "field 'pool.scene_token': must be a non-empty string"),
}


def test_scorer_node_skips_malformed_pools_and_keeps_serving(tmp_path):
    from navscore_ros.core.planners.learned import load_planner

    scenes = _first(PROCEDURAL, 12)
    planner = load_planner(None, "dd20", "cpu")
    good_a, good_b = planner.propose(scenes[3]), planner.propose(scenes[11])
    scorer = PoolScorer.shipped("dd20", exact=())  # pools only: the node runs with exact:=none
    want = {p.scene_token: scorer.select(p) for p in (good_a, good_b)}
    rows = good_a.context.shape[0]
    assert len(good_a) == 20 and good_a.context.shape[1] == 256

    def bad(token, damage):
        if token == "bad-wide":  # a valid pool message, but 128-wide context tokens for the dd20 scorer
            return dataclasses.replace(good_a, scene_token=token, context=good_a.context[:, :128].copy()), ""
        return dataclasses.replace(good_a, scene_token=token or "bad-token"), damage

    phases = [[bad(t, d) for t, (d, _) in BAD_POOLS.items()] + [(good_a, "")], [(good_b, "")]]
    (tmp_path / "phases.pkl").write_bytes(pickle.dumps(phases))
    stats = tmp_path / "scorer.json"
    report, node_out, node_rc = _scorer_node_with_client(
        ["exact:=none", f"stats_json:={stats}"], POOL_CLIENT, [str(tmp_path / "phases.pkl"), str(tmp_path / "got.pkl")],
        timeout=90)
    # one selection after the bad pools + the valid one (for the valid one), then one for the second valid pool
    assert report["after"] == [[good_a.scene_token], [good_a.scene_token, good_b.scene_token]], (report, node_out)
    got = pickle.loads((tmp_path / "got.pkl").read_bytes())
    for sel, pool in zip(got, (good_a, good_b), strict=True):
        assert sel.index == want[pool.scene_token].index, (sel.scene_token, node_out)
        assert np.array_equal(sel.trajectory, pool.trajectories[sel.index])
        assert sel.planner == "dd20" and sel.scorer == scorer.checkpoint_id
        np.testing.assert_allclose(sel.scores, want[pool.scene_token].scores, rtol=0, atol=1e-6)

    # RViz/Foxglove view of each selection (markers at most 10 Hz; the two valid pools are > 1 s apart):
    # the chosen trajectory as a Path, the pool as line strips coloured by composed score, chosen one widest
    viz = report["viz"]
    assert len(viz["paths"]) == len(viz["markers"]) == 2, viz
    for path, arr, sel in zip(viz["paths"], viz["markers"], got, strict=True):
        assert path["frame"] == arr["frame"] == FRAME_ID
        np.testing.assert_allclose(path["xy"], sel.trajectory[:, :2], rtol=0, atol=1e-9)
        assert arr["actions"][0] == 3 and set(arr["actions"][1:]) == {0}  # DELETEALL, then ADD per candidate
        assert len(arr["widths"]) == len(sel) and int(np.argmax(arr["widths"])) == sel.index
        np.testing.assert_allclose(arr["green"], np.clip(sel.scores, 0, 1), rtol=0, atol=1e-6)
        assert set(arr["points"]) == {1 + sel.trajectory.shape[0]}  # the ego origin + the poses

    assert node_rc == 0, node_out
    warnings = [x for x in node_out.splitlines() if "skipping pool of scene" in x]
    assert len(warnings) == len(BAD_POOLS), node_out
    for token, (_, reason) in BAD_POOLS.items():
        reason = reason.format(rows=rows, size=rows * 256 - 1, ckpt=scorer.checkpoint_id)
        lines = [x for x in warnings if f"skipping pool of scene {token!r}:" in x]
        assert len(lines) == 1 and reason in lines[0], (token, reason, warnings)
    assert "scorer_node counts: received 8, selected 2, skipped 6 (invalid pool: 5; context width: 1)" in node_out

    counts = json.loads(stats.read_text())
    assert (counts["node"], counts["received"], counts["selected"], counts["skipped"]) == ("scorer_node", 8, 2, 6)
    assert counts["skipped_by_reason"] == {"invalid pool": 5, "context width": 1}
    assert counts["scorers"] == {"dd20": scorer.checkpoint_id}
    assert set(counts["latency"]) == {"p50_ms", "p99_ms"}


# Helper: sends (kind, object) items in order ("scene" on /navscore/scene, "pool" on /navscore/candidates, a
# float: sleep), then waits for the selections of the tokens it was told to expect and prints them.
PAIRING_CLIENT = textwrap.dedent("""
    import json, pickle, sys, time
    import rclpy
    from navscore_msgs.msg import CandidatePool, Scene, Selection
    from navscore_ros.wire import names
    from navscore_ros.ros import qos
    from navscore_ros.ros.messages import rclpy_factory
    from navscore_ros.wire import mapping
    items, expect = pickle.load(open(sys.argv[1], "rb"))
    rclpy.init()
    node = rclpy.create_node("test_pairing_client")
    pools = node.create_publisher(CandidatePool, names.CANDIDATES_TOPIC, qos.reliable_qos(10))
    scenes = node.create_publisher(Scene, names.SCENE_TOPIC, qos.reliable_qos(10))
    got = []
    sub = node.create_subscription(Selection, names.SELECTION_TOPIC,
                                   lambda m: got.append((m.scene_token, m.index)), qos.reliable_qos(10))

    def spin_until(cond, timeout):
        end = time.monotonic() + timeout
        while time.monotonic() < end and not cond():
            rclpy.spin_once(node, timeout_sec=0.05)
        return cond()

    matched = spin_until(lambda: pools.get_subscription_count() >= 1 and scenes.get_subscription_count() >= 1
                         and sub.get_publisher_count() >= 1, 60)
    time.sleep(1.0)
    for kind, obj in items:
        if kind == "sleep":
            spin_until(lambda: False, obj)
        elif kind == "scene":
            scenes.publish(mapping.scene_to_msg(obj, rclpy_factory()))
        else:
            pools.publish(mapping.pool_to_msg(obj, rclpy_factory()))
    spin_until(lambda: {t for t, _ in got} >= set(expect), 120)
    spin_until(lambda: False, 1.0)
    print("CLIENT " + json.dumps({"matched": matched, "got": got}), flush=True)
    node.destroy_node()
    rclpy.shutdown()
""")


def test_scorer_node_pairs_pools_with_their_scenes_and_remembers_its_pick(tmp_path):
    """The default scorer needs each pool's scene: a pool that comes before its scene waits for it, a pool
    whose scene never comes is counted 'no scene' (at exit), and the memory is used for a successor, reset
    on a gap (a skipped frame) and a log change; the picks equal the in-process ones with the same memory."""
    from navscore_ros.core.planners.learned import load_planner

    scenes = _first(PROCEDURAL, 4)
    other_log = next(s for s in read_scenes(PROCEDURAL) if s.log_name != scenes[0].log_name)
    planner = load_planner(None, "dd20", "cpu")
    pools = {s.token: planner.propose(s) for s in (*scenes, other_log)}
    a, b, c, d = scenes
    # a: scene then pool; b: pool first, its scene 1 s later (waits); c skipped (gap at d); then another log
    items = [("scene", a), ("pool", pools[a.token]), ("sleep", 0.5), ("pool", pools[b.token]), ("sleep", 1.0),
             ("scene", b), ("sleep", 0.5), ("scene", d), ("pool", pools[d.token]), ("sleep", 0.5),
             ("scene", other_log), ("pool", pools[other_log.token]), ("sleep", 0.5), ("pool", pools[c.token])]
    expect = [a.token, b.token, d.token, other_log.token]
    (tmp_path / "items.pkl").write_bytes(pickle.dumps((items, expect)))
    scorer = PoolScorer.shipped("dd20")
    memory = SelectionMemory()
    want, outcomes = {}, []
    for scene in (a, b, d, other_log):
        want[scene.token] = scorer.select(pools[scene.token], scene, memory).index
        outcomes.append(memory.outcome)
    assert outcomes == ["first", "used", "gap", "log change"]
    stats = tmp_path / "scorer.json"
    report, node_out, _ = _scorer_node_with_client(["markers:=false", f"stats_json:={stats}"], PAIRING_CLIENT,
                                                   [str(tmp_path / "items.pkl")], timeout=180)
    assert report["got"] == [[t, want[t]] for t in expect], (report, want, node_out)
    counts = json.loads(stats.read_text())
    assert (counts["received"], counts["scenes"], counts["selected"]) == (5, 4, 4), counts
    assert (counts["memory used"], counts["memory reset: first"], counts["memory reset: gap"],
            counts["memory reset: log change"]) == (1, 1, 1, 1), counts
    assert counts["skipped_by_reason"] == {"no scene": 1}, counts  # c's pool: its scene never came
    assert f"pool of scene {c.token!r} never scored: its scene did not arrive" in node_out, node_out


# ------------------------------------------------------------------------------------------ part 3
# Helper: publishes pickled scenes once the recorder listens, waits until the recorder acknowledged all of
# them (RELIABLE), prints what it did and exits.
SCENE_PUBLISHER = textwrap.dedent("""
    import json, pickle, sys, time
    import rclpy
    from navscore_msgs.msg import Scene
    from navscore_ros.wire import names
    from navscore_ros.ros import qos
    from navscore_ros.ros.messages import rclpy_factory
    from navscore_ros.wire import mapping
    scenes = pickle.load(open(sys.argv[1], "rb"))
    rclpy.init()
    node = rclpy.create_node("test_scene_publisher")
    pub = node.create_publisher(Scene, names.SCENE_TOPIC, qos.reliable_qos(len(scenes) + 10))
    end = time.monotonic() + 60
    while time.monotonic() < end and pub.get_subscription_count() < 1:
        rclpy.spin_once(node, timeout_sec=0.05)
    matched = pub.get_subscription_count()
    for scene in scenes:
        pub.publish(mapping.scene_to_msg(scene, rclpy_factory()))
    acked = pub.wait_for_all_acked(rclpy.duration.Duration(seconds=20))
    print("PUBLISHER " + json.dumps({"matched": matched, "published": len(scenes), "acked": bool(acked)}), flush=True)
    node.destroy_node()
    rclpy.shutdown()
""")


def _publish_to_recorder(tmp_path: Path, scenes: list, env: dict) -> dict:
    (tmp_path / "scenes.pkl").write_bytes(pickle.dumps(scenes))
    rc, out = wait_output(start_python(SCENE_PUBLISHER, str(tmp_path / "scenes.pkl"), env=env), timeout=60)
    assert rc == 0, out
    report = tagged_json(out, "PUBLISHER")
    assert report == {"matched": 1, "published": len(scenes), "acked": True}, out
    return report


def _flushed_messages(mcap_file: Path) -> int:
    """Messages readable in a .mcap that is still being written (complete chunks only)."""
    from mcap.exceptions import McapError
    from mcap.records import Message
    from mcap.stream_reader import StreamReader

    count = 0
    with mcap_file.open("rb") as f:
        try:
            for record in StreamReader(f).records:
                count += isinstance(record, Message)
        except (McapError, EOFError, struct.error):
            pass
    return count


@contextlib.contextmanager
def _recorder(tmp_path: Path, bag: Path, env: dict, *params: str):
    """selection_recorder_node recording to ``bag`` (extra ``-p`` params), once its log says it records;
    yields (node, log) and stops the node on leaving."""
    log = tmp_path / "recorder.log"
    args = [x for param in (f"bag:={bag}", *params) for x in ("-p", param)]
    node = start_node("selection_recorder_node", "--ros-args", *args, env=env, log=log)
    try:
        assert wait_for_line(log, "recording", node, 30), log.read_text()
        yield node, log
    finally:
        stop(node)


def _signal(node: subprocess.Popen, sig: int, timeout: float = 15) -> int:
    """Send ``sig`` to the node and return its exit status (within ``timeout``)."""
    node.send_signal(sig)
    return node.wait(timeout=timeout)


def test_recorder_sigterm_closes_the_bag_with_every_scene(tmp_path):
    scenes = list(read_scenes(SAMPLE_TINY))
    bag = tmp_path / "rec"
    env = ros_env()
    # flush_period_s 0: nothing reaches the file before the bag is closed (rosbags' chunks are 1 MiB)
    with _recorder(tmp_path, bag, env, "flush_period_s:=0.0", f"stats_json:={tmp_path / 'stats.json'}") as (node, log):
        _publish_to_recorder(tmp_path, scenes, env)
        time.sleep(1.0)  # acknowledged by the recorder's reader: give its callback time to take them
        assert not bag.exists()  # staged until closed
        assert _flushed_messages(BagWriter(bag).staging / "rec.mcap") == 0  # still buffered in the open chunk
        rc = _signal(node, signal.SIGTERM)
    out = log.read_text()
    assert rc == 0, out
    assert (bag / "metadata.yaml").is_file(), out
    _assert_same_scenes(list(read_scenes(bag)), scenes)
    assert "scenes counts: received 6, recorded 6, skipped 0" in out
    stats = json.loads((tmp_path / "stats.json").read_text())
    assert stats["scenes"]["recorded"] == len(scenes) and stats["selections"]["received"] == 0


def test_recorder_that_received_nothing_writes_no_bag_and_exits_1(tmp_path):
    """An empty recording is an error, not an empty bag: exit 1, one error line, no bag, no staging left."""
    bag = tmp_path / "rec"
    with _recorder(tmp_path, bag, ros_env()) as (node, log):
        rc = _signal(node, signal.SIGTERM)
    out = log.read_text()
    assert rc == 1, out
    assert "nothing recorded" in out and "no messages to write" in out
    assert sorted(p.name for p in tmp_path.iterdir()) == [log.name]


def test_recorder_sigkill_leaves_a_bag_that_recovers_to_the_last_flush(tmp_path):
    scenes = list(read_scenes(SAMPLE_TINY))
    bag = tmp_path / "rec"
    env = ros_env()
    staged = BagWriter(bag).staging  # where the recorder writes until it closes the bag
    with _recorder(tmp_path, bag, env, "flush_period_s:=0.2") as (node, log):
        _publish_to_recorder(tmp_path, scenes, env)
        end = time.monotonic() + 15  # a flush (every 0.2 s) puts them on the disk
        while time.monotonic() < end and _flushed_messages(staged / "rec.mcap") < len(scenes):
            time.sleep(0.1)
        time.sleep(0.3)
        assert _flushed_messages(staged / "rec.mcap") == len(scenes), log.read_text()
        rc = _signal(node, signal.SIGKILL, timeout=10)
    assert rc == -signal.SIGKILL
    assert not bag.exists() and not (staged / "metadata.yaml").exists()
    with pytest.raises(Exception, match="metadata.yaml is missing"):
        list(read_scenes(staged))
    out = tmp_path / "recovered"
    proc = navscore("bags", "recover", str(staged / "rec.mcap"), str(out), cwd=tmp_path)
    rc, stdout, stderr = finish(proc, 60)
    assert rc == 0, stdout + stderr
    _assert_same_scenes(list(read_scenes(out)), scenes)
    assert (out / "metadata.yaml").is_file()


# ------------------------------------------------------------------------------------------ part 4
def test_two_pipelines_at_once_do_not_cross_talk(tmp_path):
    jobs = {"dd20": (PROCEDURAL, 6), "mf8": (NUSCENES, 6)}
    cfgs = {p: PipelineConfig(scenes=str(bag), planner=p, out=str(tmp_path / p), max_scenes=n, timeout_s=600.0)
            for p, (bag, n) in jobs.items()}
    with concurrent.futures.ThreadPoolExecutor(max_workers=2) as pool:
        futures = {p: pool.submit(run_pipeline, cfg) for p, cfg in cfgs.items()}
        results = {p: f.result(timeout=700) for p, f in futures.items()}
    assert results["dd20"].domain != results["mf8"].domain
    for planner, res in results.items():
        bag, n = jobs[planner]
        source = [s.token for s in _first(bag, n)]
        assert res.counts() == {"sent": n, "pooled": n, "selected": n, "recorded": n, "lost": 0}, res.line()
        assert (res.scorer["received"], res.scorer["skipped"]) == (n, 0), res.scorer  # no other planner's pools
        assert res.recorder["scenes"]["received"] == n and res.recorder["pools"]["received"] == n
        assert [s.token for s in read_scenes(res.bag)] == source
        pools = list(read_pools(res.bag))
        assert [p.scene_token for p in pools] == source and {p.planner for p in pools} == {planner}
        assert {p.context.shape[1] for p in pools} == {256 if planner == "dd20" else 128}
        selections = list(read_selections(res.bag))
        assert sorted(s.scene_token for s in selections) == sorted(source)
        assert {(s.planner, s.scorer) for s in selections} == {(planner, PoolScorer.shipped(planner).checkpoint_id)}
        log = (res.out / "logs" / "scene_replay_node.log").read_text()
        assert f"replay finished: sent {n}, skipped 0, lost 0" in log


# ------------------------------------------------------------------------------------------ part 5
def _cannot_start(out: str) -> list[str]:
    return [x for x in out.splitlines() if "cannot start:" in x]


def test_node_startup_errors_exit_2_with_one_line(tmp_path):
    existing = tmp_path / "existing_bag"
    existing.mkdir()
    env = ros_env()
    procs = {
        "missing": start_node("scorer_node", "--ros-args", "-p", "checkpoint:=/nonexistent.pt", env=env),
        "mismatch": start_node("scorer_node", "--ros-args", "-p", "checkpoint:=checkpoints/scorers/mf8_design.pt",
                               "-p", "planner:=dd20", env=env),
        "exists": start_node("selection_recorder_node", "--ros-args", "-p", f"bag:={existing}", env=env),
    }
    try:
        done = {name: wait_output(proc, timeout=60) for name, proc in procs.items()}
    finally:
        for proc in procs.values():
            stop(proc)
    for name, (rc, out) in done.items():
        assert rc == 2, (name, out)
        assert len(_cannot_start(out)) == 1, (name, out)
        assert "Traceback" not in out, (name, out)
    assert "'/nonexistent.pt' does not exist" in _cannot_start(done["missing"][1])[0]
    line = _cannot_start(done["mismatch"][1])[0]
    assert "mf8_design.pt" in line and "trained on 'mf8' pools, not 'dd20'" in line, line
    line = _cannot_start(done["exists"][1])[0]
    assert str(existing) in line and "exists already" in line, line
    assert list(existing.iterdir()) == []  # not touched


def test_eval_bag_errors(runs, tmp_path):
    # a scene bag: no selections
    rc, out, err = finish(navscore("eval-bag", str(SAMPLE_TINY), cwd=tmp_path), 60)
    assert rc == 1, out + err
    assert f"{SAMPLE_TINY}: no /navscore/selection messages" in err and "Traceback" not in err, err
    # selections whose pools were not recorded (scenes + selections of a recorded run)
    run = runs["sample_tiny"]
    scenes, selections = list(read_scenes(run.result.bag)), list(read_selections(run.result.bag))
    bag = tmp_path / "no_pools"
    with BagWriter(bag) as w:
        for scene in scenes:
            w.write_scene(scene)
            for sel in selections:
                if sel.scene_token == scene.token:
                    w.write_selection(sel)
    assert list(read_pools(bag)) == [] and len(list(read_selections(bag))) == len(scenes)
    rc, out, err = finish(navscore("eval-bag", str(bag), cwd=tmp_path), 60)
    assert rc == 1, out + err
    n = len(selections)
    assert f"{bag}: {n} of {n} selections have no recorded dd20 pool (/navscore/candidates)" in err, err
    assert "Traceback" not in err
    with pytest.raises(RecordedRunError, match="have no recorded dd20 pool"):
        evaluate_recorded(bag)


# ------------------------------------------------------------------------------------------ part 6
STATUS_LISTENER = textwrap.dedent("""
    import json, sys, time
    import rclpy
    from navscore_msgs.msg import ReplayStatus
    from navscore_ros.wire import names
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    rclpy.init()
    node = rclpy.create_node("test_status_listener")
    qos = QoSProfile(depth=1, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
    got = []
    node.create_subscription(ReplayStatus, names.REPLAY_STATUS_TOPIC, got.append, qos)
    end = time.monotonic() + float(sys.argv[1])
    while time.monotonic() < end and not got:
        rclpy.spin_once(node, timeout_sec=0.05)
    end = time.monotonic() + 0.5  # a second status would be a bug
    while time.monotonic() < end:
        rclpy.spin_once(node, timeout_sec=0.05)
    print("STATUS " + json.dumps([{"bag": m.bag, "sent": m.sent, "skipped": m.skipped, "lost": m.lost,
                                   "done": m.done, "ok": m.ok} for m in got]), flush=True)
    node.destroy_node()
    rclpy.shutdown()
""")


def test_replay_status_is_latched_for_a_late_subscriber(tmp_path):
    n = len(list(read_scenes(SAMPLE_TINY)))
    env = ros_env()
    log = tmp_path / "replay.log"
    replay = start_node("scene_replay_node", "--ros-args", "-p", f"bag:={SAMPLE_TINY}", "-p", "rate_hz:=50.0",
                        "-p", "linger_s:=5.0", env=env, log=log)
    listener = None
    try:
        assert wait_for_line(log, "replay finished", replay, 30), log.read_text()
        assert replay.poll() is None  # lingering
        listener = start_python(STATUS_LISTENER, "20", env=env)  # starts after the status was published
        rc, out = wait_output(listener, timeout=30)
        alive_after = replay.poll() is None
        rc_replay = replay.wait(timeout=15)  # ends by itself after linger_s
    finally:
        if listener is not None:
            stop(listener)
        stop(replay)
    assert rc == 0, out
    statuses = tagged_json(out, "STATUS")
    assert statuses == [{"bag": str(SAMPLE_TINY), "sent": n, "skipped": 0, "lost": 0, "done": True, "ok": True}]
    assert alive_after, log.read_text()
    assert rc_replay == 0, log.read_text()
    assert f"replay finished: sent {n}, skipped 0, lost 0" in log.read_text()
