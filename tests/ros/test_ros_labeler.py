"""Two-process test of labeler_node: a client process sends LabelCandidates requests; good ones are
answered with the same numbers as calling navscore_ros.core.labeling.label directly, bad ones with
success=false + a message, and the node keeps serving."""

from __future__ import annotations

import textwrap

import numpy as np
import pytest

from navscore_ros.core.data.make_sample_tiny import sample_scenes
from tests.rosutil import call_service_node

pytestmark = pytest.mark.ros

CLIENT = textwrap.dedent("""
    import json, pickle, sys
    import numpy as np
    import rclpy
    from navscore_msgs.srv import LabelCandidates
    from navscore_ros.wire import names
    from navscore_ros.ros.messages import rclpy_factory
    from navscore_ros.wire import mapping
    requests = pickle.load(open(sys.argv[1], "rb"))
    rclpy.init()
    node = rclpy.create_node("test_label_client")
    client = node.create_client(LabelCandidates, names.LABEL_SERVICE)
    assert client.wait_for_service(timeout_sec=30), "labeler service not available"
    answers = []
    for kind, scene, trajs, prev in requests:
        msgs = mapping.trajectories_to_msgs(rclpy_factory(), trajs)
        if kind == "short":  # a client that sends 23 pose values: the wire format carries the length
            msgs[2].poses = list(msgs[2].poses)[:23]
        req = LabelCandidates.Request(scene=mapping.scene_to_msg(scene, rclpy_factory()), trajectories=msgs,
                                      previous_states=np.asarray(prev, np.float64).ravel())
        if kind == "scene_heading":  # a scene heading no constructor would accept, set on the message
            poses = list(req.scene.ego.history_poses)
            poses[2] = 1e300
            req.scene.ego.history_poses = poses
        future = client.call_async(req)
        rclpy.spin_until_future_complete(node, future, timeout_sec=60)
        res = future.result()
        answers.append({"kind": kind, "success": res.success, "message": res.message,
                        "scores": [mapping.msg_to_subscores(s) for s in res.scores],
                        "states": list(res.simulated_states)})
    print("CLIENT " + json.dumps(answers))
    node.destroy_node(); rclpy.shutdown()
""")


def test_labeler_service_answers_and_rejects(tmp_path):
    from navscore_ros.core.labeling import label

    scenes, pools = sample_scenes()
    scene, trajs = scenes[0], pools[0].trajectories[:4]
    bad_trajs = trajs.copy()
    bad_trajs[1, 3, 0] = np.nan
    requests = [("good", scene, trajs, []), ("nan", scene, bad_trajs, []),
                ("prev_size", scene, trajs, np.zeros(5)), ("short", scene, trajs, []), ("good", scene, trajs, [])]
    answers, node_out = call_service_node("labeler_node", CLIENT, requests, tmp_path, timeout=180)
    assert [a["success"] for a in answers] == [True, False, False, False, True], answers
    assert "trajectories[1]" in answers[1]["message"] and "previous_states" in answers[2]["message"]
    assert "trajectories[2]" in answers[3]["message"] and "23 values, expected 8 x 3" in answers[3]["message"]
    want = label(scene, trajs)
    for a in (answers[0], answers[4]):
        got = np.array([[s[n] for n in ("NC", "DAC", "DDC", "TLC", "EP", "TTC", "LK", "HC", "EC")] for s in a["scores"]])
        ref = np.stack([getattr(want, n) for n in ("NC", "DAC", "DDC", "TLC", "EP", "TTC", "LK", "HC", "EC")], axis=1)
        np.testing.assert_array_equal(got, ref)
        np.testing.assert_array_equal(np.array(a["states"]).reshape(4, 41, 11), want.states)
        np.testing.assert_array_equal([s["epdms"] for s in a["scores"]], want.epdms)
    assert node_out.count("rejected") >= 3


def test_labeler_service_rejects_non_physical_values_naming_the_field(tmp_path):
    """Issue 22, item 15: a heading of 1e300 (in a trajectory or in the scene) and previous_states of 1e300
    are answered success=false naming the field (they were labeled with success=true, and EC overflowed);
    the node keeps serving and the next good request gets the in-process labels."""
    from navscore_ros.core.labeling import label

    scenes, pools = sample_scenes()
    scene, trajs = scenes[0], pools[0].trajectories[:3]
    turned = trajs.copy()
    turned[2, 5, 2] = 1e300
    good_prev = label(scene, trajs).states
    huge_prev = good_prev.copy()
    huge_prev[1, 7, 2] = 1e300
    fast_prev = good_prev.copy()
    fast_prev[0, 3, 3] = 1e300
    requests = [("heading", scene, turned, []), ("prev_heading", scene, trajs, huge_prev),
                ("prev_speed", scene, trajs, fast_prev), ("scene_heading", scene, trajs, []),
                ("good", scene, trajs, good_prev)]
    answers, node_out = call_service_node("labeler_node", CLIENT, requests, tmp_path, timeout=180)
    assert [a["success"] for a in answers] == [False, False, False, False, True], answers
    assert "field 'trajectories[2]': heading 1e+300 rad is beyond the physical bound 100 rad" in answers[0]["message"]
    assert "field 'previous_states[1]': heading 1e+300 at step 7 is beyond the physical bound 100" in answers[1]["message"]
    assert "field 'previous_states[0]': vx 1e+300 at step 3 is beyond the physical bound 70" in answers[2]["message"]
    assert "field 'ego.history_poses': heading 1e+300 rad" in answers[3]["message"]
    assert all(a["scores"] == [] for a in answers[:4])
    want = label(scene, trajs, previous=good_prev)
    np.testing.assert_array_equal([s["EC"] for s in answers[4]["scores"]], want.EC)
    assert "overflow" not in node_out
    assert "labeler_node counts: received 5, answered 1, skipped 4" in node_out
