"""The live runtime end to end: real nodes in real processes on a private ROS domain.

1. ``scene_replay_node`` (first 3 scenes of ``bags/procedural_test``, ``max_scenes``) -> ``planner_node``
   (dd20) -> ``pool_inspector_node``, which calls ``labeler_node`` and ``rung_generator_node``. Its
   summary JSON is checked against the same core calls made in this process (planner, labeling with the
   previous frame's own-pick rollout for EC, rung generation).
2. ``pool_inspector_node`` fed by a helper publisher: a bad pool message, pools whose scene never comes,
   a scene the rung generator rejects and a good scene: it logs and skips / counts each, keeps going, and
   exits 1 because fewer scenes than ``expect`` were inspected.

Every process is stopped with SIGINT, a resend, then SIGKILL (tests/rosutil.py::stop); no wait is unbounded.
"""

from __future__ import annotations

import contextlib
import dataclasses
import itertools
import json
import math
import pickle
import textwrap

import numpy as np
import pytest

from navscore_ros.core import labeling, rungs
from navscore_ros.core.data.bags import read_scenes
from tests.factories import sideways_pool
from tests.rosutil import REPO, ros_env, start_node, start_python, stop, wait_output

pytestmark = pytest.mark.ros

BAG = REPO / "bags" / "procedural_test"


def _inspector(env, summary, *extra):
    return start_node("pool_inspector_node", "--ros-args", "-p", f"summary_json:={summary}", *extra, env=env)


@contextlib.contextmanager
def _services(env):
    """labeler_node and rung_generator_node running; yields (procs, outs): add the other processes to
    ``procs`` (pop the ones the test waits for itself). On exit every process left in ``procs`` is stopped
    and its output is put in ``outs`` under the same name."""
    procs, outs = {}, {}
    try:
        procs["labeler"] = start_node("labeler_node", env=env)
        procs["rungs"] = start_node("rung_generator_node", env=env)
        yield procs, outs
    finally:
        outs.update({name: stop(proc) for name, proc in procs.items()})


def _expected(scenes):
    """What the inspector should report, computed in-process with the same core functions."""
    from navscore_ros.core.planners.learned import load_planner

    planner = load_planner(None, "dd20", "cpu")
    cfg = rungs.load_config()
    out, previous = [], {}
    for scene in scenes:
        pool = planner.propose(scene)
        labels = labeling.label(scene, pool.trajectories, previous=previous.get(scene.previous_token))
        pick = int(np.argmax(pool.planner_scores))
        previous[scene.token] = labels.states[pick]
        result = rungs.generate_rungs(scene, pool.trajectories, cfg, label=True)
        counts = {d: {"emitted": sum(1 for r in result.rungs if r.design == d and not r.masked),
                      "masked": sum(1 for r in result.rungs if r.design == d and r.masked)}
                  for d in dict.fromkeys(r.design for r in result.rungs)}
        epdms = np.nan_to_num(labels.epdms, nan=0.0)
        out.append({"token": scene.token, "pool_size": len(pool), "own_pick": pick,
                    "own_pick_epdms": float(epdms[pick]), "best_of_n_epdms": float(epdms.max()),
                    "nc_fail": int(np.sum(labels.NC == 0)), "dac_fail": int(np.sum(labels.DAC == 0)),
                    "rungs": counts})
    return out


def test_live_pipeline_summary_matches_the_core(tmp_path):
    n = 3
    scenes = list(itertools.islice(read_scenes(BAG), n))
    summary_path = tmp_path / "summary.json"
    env = ros_env()
    with _services(env) as (procs, outs):
        procs["planner"] = start_node("planner_node", "--ros-args", "-p", "profile:=dd20", env=env)
        procs["inspector"] = _inspector(env, summary_path, "-p", f"expect:={n}", "-p", "timeout_s:=400")
        procs["replay"] = start_node("scene_replay_node", "--ros-args", "-p", f"bag:={BAG}", "-p",
                                     f"max_scenes:={n}", "-p", "rate_hz:=5.0", "-p", "wait_for_subscribers:=2",
                                     "-p", "wait_for_candidates:=true",  # else the first pools can precede
                                     "-p", "wait_timeout_s:=300.0", "-p", "linger_s:=1.0", env=env)  # the match
        rc, out = wait_output(procs.pop("inspector"), timeout=450)
        rc_replay, out_replay = wait_output(procs.pop("replay"), timeout=60)
    logs = "\n".join([out, *outs.values()])
    assert rc == 0, logs
    assert rc_replay == 0, out_replay
    assert f"max_scenes reached: published {n} scenes" in out_replay  # and not the 288 of the bag
    summary = json.loads(summary_path.read_text())
    assert (summary["scenes"], summary["failed"], summary["bad_messages"], summary["unmatched"]) == (n, 0, 0, 0)
    assert summary["expect"] == n and summary["pending"] == 0

    want = _expected(scenes)
    got = summary["per_scene"]
    assert [s["token"] for s in got] == [s.token for s in scenes]
    assert [s["ec_from_previous"] for s in got] == [False] + [bool(s.previous_token) for s in scenes[1:]]
    for g, w in zip(got, want, strict=True):
        assert g["planner"] == "dd20"
        for key in ("pool_size", "own_pick", "nc_fail", "dac_fail", "rungs"):
            assert g[key] == w[key], (key, g, w)
        for key in ("own_pick_epdms", "best_of_n_epdms"):
            assert 0.0 <= g[key] <= 1.0
            assert g[key] == pytest.approx(w[key], abs=1e-9), (key, g, w)
        assert all(v is None or 0.0 <= v <= 1.0 for v in g["epdms"]) and len(g["epdms"]) == g["pool_size"]
        assert max(v or 0.0 for v in g["epdms"]) == pytest.approx(g["best_of_n_epdms"])

    assert summary["proposals"] == sum(w["pool_size"] for w in want)
    assert summary["own_pick_epdms"] == pytest.approx(np.mean([w["own_pick_epdms"] for w in want]))
    assert summary["best_of_n_epdms"] == pytest.approx(np.mean([w["best_of_n_epdms"] for w in want]))
    assert summary["nc_fail_rate"] == pytest.approx(sum(w["nc_fail"] for w in want) / summary["proposals"])
    for design, total in summary["rungs"].items():
        assert total["emitted"] == sum(w["rungs"][design]["emitted"] for w in want)
        assert total["masked"] == sum(w["rungs"][design]["masked"] for w in want)
        assert sum(total["masked_reasons"].values()) == total["masked"]
    assert sum(t["emitted"] + t["masked"] for t in summary["rungs"].values()) > 0
    lines = [x for x in out.splitlines() if x.startswith("scene ")]
    assert [x.split()[2].rstrip(":") for x in lines] == [s.token for s in scenes], out
    assert f"totals: {n} scenes inspected, 0 failed" in out


# Helper publisher: pickled (topic, message kind, payload) steps, sent in order once the inspector listens.
PUBLISHER = textwrap.dedent("""
    import math, pickle, sys, time
    import rclpy
    from navscore_msgs.msg import CandidatePool, Scene
    from navscore_ros.wire import names
    from navscore_ros.ros import qos
    from navscore_ros.ros.messages import rclpy_factory
    from navscore_ros.wire import mapping
    steps = pickle.load(open(sys.argv[1], "rb"))
    rclpy.init()
    node = rclpy.create_node("test_publisher")
    pubs = {"scene": node.create_publisher(Scene, names.SCENE_TOPIC, qos.reliable_qos(10)),
            "pool": node.create_publisher(CandidatePool, names.CANDIDATES_TOPIC, qos.reliable_qos(10))}
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and min(p.get_subscription_count() for p in pubs.values()) < 1:
        rclpy.spin_once(node, timeout_sec=0.1)
    for kind, payload, pause in steps:
        if kind == "scene":
            msg = mapping.scene_to_msg(payload, rclpy_factory())
        else:
            pool, nan_pose = payload
            msg = mapping.pool_to_msg(pool, rclpy_factory())
            if nan_pose:
                poses = list(msg.trajectories[0].poses)
                poses[3] = math.nan
                msg.trajectories[0].poses = poses
        pubs[kind].publish(msg)
        end = time.monotonic() + pause
        while time.monotonic() < end:
            rclpy.spin_once(node, timeout_sec=0.05)
    print("published", len(steps), flush=True)
    end = time.monotonic() + 30
    while time.monotonic() < end:  # stay alive (the inspector may still be reading); stopped by the test
        rclpy.spin_once(node, timeout_sec=0.1)
""")


def test_inspector_skips_bad_and_unmatched_messages_and_survives_a_rejected_call(tmp_path):
    scenes = list(itertools.islice(read_scenes(BAG), 40))
    no_human = dataclasses.replace(scenes[30], human_trajectory=None)  # the rung generator needs a human
    good = scenes[35]
    steps = [
        ("pool", (sideways_pool(scenes[20]), True), 0.1),  # NaN pose: a bad message
        ("pool", (sideways_pool(scenes[21]), False), 0.1),  # three pools whose scenes never come (buffer 2)
        ("pool", (sideways_pool(scenes[22]), False), 0.1),
        ("pool", (sideways_pool(scenes[23]), False), 0.5),
        ("scene", no_human, 0.3), ("pool", (sideways_pool(scenes[30]), False), 0.3),
        ("scene", good, 0.3), ("pool", (sideways_pool(good), False), 0.3),
    ]
    (tmp_path / "steps.pkl").write_bytes(pickle.dumps(steps))
    summary_path = tmp_path / "summary.json"
    env = ros_env()
    with _services(env) as (procs, outs):
        procs["inspector"] = _inspector(env, summary_path, "-p", "expect:=2", "-p", "timeout_s:=60",
                                        "-p", "buffer:=2")
        procs["publisher"] = start_python(PUBLISHER, str(tmp_path / "steps.pkl"), env=env)
        rc, out = wait_output(procs.pop("inspector"), timeout=80)
    logs = "\n".join([out, *outs.values()])
    assert rc == 1, logs  # expect 2 scenes, only 1 inspected: the other was rejected by a service
    summary = json.loads(summary_path.read_text())
    assert (summary["scenes"], summary["failed"], summary["bad_messages"]) == (1, 1, 1), summary
    assert summary["unmatched"] >= 1
    assert [s["token"] for s in summary["per_scene"]] == [good.token]
    record = summary["per_scene"][0]
    assert record["pool_size"] == 3 and record["own_pick"] == 1
    labels = labeling.label(good, sideways_pool(good).trajectories)
    assert record["own_pick_epdms"] == pytest.approx(float(np.nan_to_num(labels.epdms[1])), abs=1e-9)
    assert not math.isnan(record["best_of_n_epdms"])
    assert "skipping bad candidate pool message" in out and "non-finite" in out, out
    assert f"dropping unmatched pool for scene {scenes[21].token!r}" in out, out
    assert f"scene {no_human.token!r}: not inspected: generate_rungs rejected" in out, out
    assert "timeout" not in out
