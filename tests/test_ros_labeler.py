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
    from navscore_ros import names
    from navscore_ros.ros import convert
    requests = pickle.load(open(sys.argv[1], "rb"))
    rclpy.init()
    node = rclpy.create_node("test_label_client")
    client = node.create_client(LabelCandidates, names.LABEL_SERVICE)
    assert client.wait_for_service(timeout_sec=30), "labeler service not available"
    answers = []
    for kind, scene, trajs, prev in requests:
        msgs = convert.trajectories_to_msgs(trajs)
        if kind == "short":  # a client that sends 23 pose values: the wire format carries the length
            msgs[2].poses = list(msgs[2].poses)[:23]
        req = LabelCandidates.Request(scene=convert.scene_to_msg(scene), trajectories=msgs,
                                      previous_states=np.asarray(prev, np.float64).ravel())
        future = client.call_async(req)
        rclpy.spin_until_future_complete(node, future, timeout_sec=60)
        res = future.result()
        answers.append({"kind": kind, "success": res.success, "message": res.message,
                        "scores": [convert.msg_to_subscores(s) for s in res.scores],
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
