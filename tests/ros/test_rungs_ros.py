"""rung_generator_node in a real process, answering a real GenerateRungs client in a second process.

The client sends a good request (curb scene + pool), then three bad ones (no human trajectory, empty
pool, a NaN pose in the pool), then a second good one (a lead-vehicle scene) to show the node keeps
serving. The answers are compared with the same core call made in-process.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from navscore_ros.core import rungs
from tests.factories import fallback_pool, straight_scene
from tests.rosutil import call_service_node

pytestmark = pytest.mark.ros

CLIENT = r"""
import json, math, pickle, sys, time
import rclpy
from navscore_msgs.srv import GenerateRungs
from navscore_ros.wire import names
from navscore_ros.ros.messages import rclpy_factory
from navscore_ros.wire import mapping

requests = pickle.load(open(sys.argv[1], "rb"))
rclpy.init()
node = rclpy.create_node("rungs_test_client")
client = node.create_client(GenerateRungs, names.RUNGS_SERVICE)
if not client.wait_for_service(timeout_sec=60):
    print("CLIENT " + json.dumps({"error": "service not available"}), flush=True)
    raise SystemExit(1)
answers = []
for kind, scene, pool, designs in requests:
    req = GenerateRungs.Request()
    req.scene = mapping.scene_to_msg(scene, rclpy_factory())
    req.pool = mapping.pool_to_msg(pool, rclpy_factory())
    req.designs = list(designs)
    if kind == "no_human":
        req.scene.has_human_trajectory = False
    elif kind == "empty_pool":
        req.pool.trajectories = []
        req.pool.planner_scores = []
    elif kind == "wrong_token":
        req.pool.scene_token = "someone_else"
    elif kind == "huge_heading":
        poses = list(req.pool.trajectories[1].poses)
        poses[5] = 1e300
        req.pool.trajectories[1].poses = poses
    elif kind == "scene_heading":
        poses = list(req.scene.ego.history_poses)
        poses[2] = 1e300
        req.scene.ego.history_poses = poses
    elif kind == "nan_pool":
        poses = list(req.pool.trajectories[1].poses)
        poses[4] = float("nan")
        req.pool.trajectories[1].poses = poses
    future = client.call_async(req)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and not future.done():
        rclpy.spin_once(node, timeout_sec=0.1)
    res = future.result()
    answers.append({
        "kind": kind, "success": bool(res.success), "message": res.message,
        "rungs": [{"design": r.design, "index": int(r.index), "target": r.target_margin,
                   "achieved": None if math.isnan(r.achieved_margin) else r.achieved_margin,
                   "delta": None if math.isnan(r.delta) else r.delta, "masked": bool(r.masked),
                   "reason": r.reason, "poses": list(r.trajectory.poses),
                   "dac": None if math.isnan(r.labels.dac) else r.labels.dac,
                   "nc": None if math.isnan(r.labels.nc) else r.labels.nc} for r in res.rungs],
    })
print("CLIENT " + json.dumps(answers), flush=True)
node.destroy_node()
rclpy.shutdown()
"""


def test_rung_service_answers_good_requests_and_rejects_bad_ones(tmp_path):
    curb = straight_scene(left=1.8, token="curb")
    lead = straight_scene(lead_gap=1.5, right=1.8, speed=4.0, token="lead")
    requests = [
        ("good", curb, fallback_pool(curb), ["lateral"]),
        ("no_human", curb, fallback_pool(curb), []),
        ("empty_pool", curb, fallback_pool(curb), []),
        ("nan_pool", curb, fallback_pool(curb), []),
        ("good", lead, fallback_pool(lead, 1.5), ["longitudinal", "random_longitudinal"]),
    ]
    answers, node_out = call_service_node("rung_generator_node", CLIENT, requests, tmp_path, timeout=120)
    assert [a["success"] for a in answers] == [True, False, False, False, True], answers
    assert "human_trajectory" in answers[1]["message"]
    assert "empty pool" in answers[2]["message"]
    assert "pool.trajectories[1]" in answers[3]["message"] and "non-finite" in answers[3]["message"]
    assert all(not a["rungs"] for a in answers[1:4])
    assert node_out.count("rejected") >= 3

    for answer, (_, scene, pool, designs) in zip([answers[0], answers[4]], [requests[0], requests[4]], strict=True):
        want = rungs.generate_rungs(scene, pool.trajectories, rungs.load_config(), designs=designs)
        got = answer["rungs"]
        assert [(r["design"], r["index"], r["masked"], r["reason"]) for r in got] == \
            [(r.design, r.index, r.masked, r.reason) for r in want.rungs]
        for g, w in zip(got, want.rungs, strict=True):
            assert g["target"] == pytest.approx(w.target_margin, nan_ok=True)
            assert g["delta"] == (None if w.masked else pytest.approx(w.delta, abs=1e-12))
            np.testing.assert_allclose(np.reshape(g["poses"], (8, 3)), w.trajectory, atol=1e-12)
    # labels travel with the rungs: the lateral near-miss passes DAC, its violations fail it
    assert [r["dac"] for r in answers[0]["rungs"]] == [1.0, 0.0, 0.0, 0.0]
    assert [r["nc"] for r in answers[4]["rungs"] if r["design"] == "longitudinal"] == [1.0, 0.0, 0.0, 0.0]
    assert len([r for r in answers[4]["rungs"] if r["design"] == "random_longitudinal"]) == 4


def test_rung_service_rejects_a_pool_of_another_scene_and_keeps_serving(tmp_path):
    curb = straight_scene(left=1.8, token="curb")
    requests = [("wrong_token", curb, fallback_pool(curb), ["lateral"]), ("good", curb, fallback_pool(curb), ["lateral"])]
    answers, node_out = call_service_node("rung_generator_node", CLIENT, requests, tmp_path, timeout=120)
    assert [a["success"] for a in answers] == [False, True], answers
    assert "'curb'" in answers[0]["message"] and "'someone_else'" in answers[0]["message"], answers[0]
    assert "pool.scene_token" in answers[0]["message"] and not answers[0]["rungs"]
    assert len(answers[1]["rungs"]) == 4
    assert "rung_generator_node counts: received 2, answered 1, skipped 1 (rejected (RungError): 1)" in node_out


def test_rung_service_rejects_non_physical_values_and_other_content(tmp_path):
    """Issue 22: a heading of 1e300 in the pool or the scene (item 15) and a pool planned on other content
    of the same token (item 14, ``scene_sha256``) are answered success=false naming the field."""
    from navscore_ros.core.scene import scene_sha256

    curb = straight_scene(left=1.8, token="curb")
    wider = straight_scene(left=2.4, token="curb")  # same token, other content
    pool = dataclasses.replace(fallback_pool(curb), scene_sha256=scene_sha256(curb))
    requests = [("huge_heading", curb, pool, ["lateral"]), ("scene_heading", curb, pool, ["lateral"]),
                ("other_content", wider, pool, ["lateral"]), ("good", curb, pool, ["lateral"])]
    answers, node_out = call_service_node("rung_generator_node", CLIENT, requests, tmp_path, timeout=120)
    assert [a["success"] for a in answers] == [False, False, False, True], answers
    assert "field 'pool.trajectories[1]': heading 1e+300 rad is beyond the physical bound 100 rad" in answers[0]["message"]
    assert "field 'ego.history_poses': heading 1e+300 rad" in answers[1]["message"]
    assert "field 'pool.scene_sha256': the pool was made for other content of scene 'curb'" in answers[2]["message"]
    assert all(not a["rungs"] for a in answers[:3]) and len(answers[3]["rungs"]) == 4
    assert "rung_generator_node counts: received 4, answered 1, skipped 3" in node_out
