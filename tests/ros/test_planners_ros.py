"""planner_node in a real process, talking to a second real process over DDS.

The client process publishes Scene messages (one of them broken: a NaN velocity) and records the
CandidatePool messages it receives into a .npz dump; the test compares them with the same planner run
in-process. Startup errors (missing / wrong-profile checkpoint) must end the node with status 2 and a
clear line.
"""

from __future__ import annotations

import pickle

import numpy as np
import pytest
import torch
from test_planners import small_config

from navscore_ros.core.planners.learned import build_model, load_planner, save_checkpoint
from navscore_ros.core.planners.logged import read_npz_pools
from navscore_ros.core.planners.train import fit_anchors
from tests.factories import make_scene
from tests.rosutil import node_with_client, ros_env, start_node, wait_output

pytestmark = pytest.mark.ros

CLIENT = r"""
import json, pickle, sys, time
import rclpy
from navscore_msgs.msg import CandidatePool, Scene
from navscore_ros.wire import names
from navscore_ros.ros import qos
from navscore_ros.ros.messages import rclpy_factory
from navscore_ros.wire import mapping
from navscore_ros.core.planners.logged import write_npz_pools

scenes_path, out_path, expected = sys.argv[1], sys.argv[2], int(sys.argv[3])
scenes = pickle.load(open(scenes_path, "rb"))
rclpy.init()
node = rclpy.create_node("planner_test_client")
got = []
node.create_subscription(CandidatePool, names.CANDIDATES_TOPIC, lambda m: got.append(mapping.msg_to_pool(m)),
                         qos.reliable_qos(50))
pub = node.create_publisher(Scene, names.SCENE_TOPIC, qos.reliable_qos(50))
deadline = time.monotonic() + 60
while time.monotonic() < deadline and (pub.get_subscription_count() < 1 or node.count_publishers(names.CANDIDATES_TOPIC) < 1):
    rclpy.spin_once(node, timeout_sec=0.1)
bad = mapping.scene_to_msg(scenes[0], rclpy_factory())
bad.token = "broken-scene"
bad.ego.velocity[0] = float("nan")
pub.publish(bad)
for scene in scenes:
    pub.publish(mapping.scene_to_msg(scene, rclpy_factory()))
while time.monotonic() < deadline and len(got) < expected:
    rclpy.spin_once(node, timeout_sec=0.1)
if got:
    write_npz_pools(out_path, got)
print("CLIENT " + json.dumps({"received": [p.scene_token for p in got]}), flush=True)
node.destroy_node()
rclpy.shutdown()
"""


@pytest.fixture(scope="module")
def tiny_checkpoint(tmp_path_factory):
    scenes = [make_scene(i) for i in range(24)]
    cfg = small_config("dd20")
    anchors, std = fit_anchors(np.stack([s.human_trajectory for s in scenes]), cfg.num_proposals, 0)
    torch.manual_seed(0)
    model = build_model(cfg, anchors)
    path = tmp_path_factory.mktemp("ckpt") / "dd20.pt"
    save_checkpoint(path, model, cfg, {})
    return path, load_planner(path, "dd20")  # the weights as stored (float16 parameters), which the node runs


def test_planner_node_answers_each_scene_and_skips_a_bad_one(tmp_path, tiny_checkpoint):
    ckpt, planner = tiny_checkpoint
    scenes = [make_scene(100 + i) for i in range(3)]
    (tmp_path / "scenes.pkl").write_bytes(pickle.dumps(scenes))
    report, node_out, _ = node_with_client(
        "planner_node", ["--ros-args", "-p", "profile:=dd20", "-p", f"checkpoint:={ckpt}"], CLIENT,
        [str(tmp_path / "scenes.pkl"), str(tmp_path / "got.npz"), str(len(scenes))], timeout=90)
    assert report["received"] == [s.token for s in scenes], node_out
    assert "skipping scene 'broken-scene'" in node_out and "non-finite" in node_out
    for got, scene in zip(read_npz_pools(tmp_path / "got.npz"), scenes, strict=True):
        want = planner.propose(scene)
        assert got.planner == "dd20"
        np.testing.assert_allclose(got.trajectories, want.trajectories, atol=1e-5)
        np.testing.assert_allclose(got.planner_scores, want.planner_scores, atol=1e-6)
        np.testing.assert_allclose(got.context, want.context, atol=1e-5)


@pytest.mark.parametrize("params, message", [
    (["profile:=dd20", "checkpoint:=/nonexistent/dd20.pt"], "not found"),
    (["profile:=mf8", "checkpoint:={ckpt}"], "holds profile 'dd20', not the requested 'mf8'"),
    (["profile:=dd99"], "parameter 'profile' must be one of 'dd20', 'mf8', 'logged'"),
    (["profile:=logged"], "needs parameter 'pools'"),
])
def test_planner_node_startup_errors_are_clear(params, message, tiny_checkpoint):
    ckpt, _ = tiny_checkpoint
    args = [a for p in params for a in ("-p", p.format(ckpt=ckpt))]
    node = start_node("planner_node", "--ros-args", *args, env=ros_env())
    rc, out = wait_output(node, timeout=60)
    assert rc == 2, out
    assert "cannot start" in out and message in out

