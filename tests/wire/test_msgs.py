"""navscore_msgs: the colcon-built interface package imports, and Scene / CandidatePool round-trip through
rclpy serialization and through rosbags, equal after decoding (raw CDR bytes may differ: rclpy leaves
padding bytes uninitialised, see docs/ros2_setup.md)."""

from __future__ import annotations

import json
import pickle
import subprocess
import textwrap

import pytest

from navscore_ros.core.data.make_sample_tiny import sample_scenes
from navscore_ros.core.scene import scene_sha256
from navscore_ros.wire import mapping, msgtypes, names
from tests.rosutil import INSTALL, PYTHON, REPO, assert_same, ros_env

pytestmark = pytest.mark.ros

MSGS = ("Trajectory", "EgoStatus", "AgentTrack", "MapPolygon", "TrafficLight", "Scene", "CandidatePool",
        "SubScores", "Rung", "Selection", "ReplayStatus")
SRVS = ("GenerateRungs", "LabelCandidates")

# Runs in a process with the workspace environment: rclpy side of the round trips.
RCLPY_SIDE = textwrap.dedent("""
    import pickle, sys
    import numpy as np
    from rclpy.serialization import serialize_message, deserialize_message
    import navscore_msgs.msg as M, navscore_msgs.srv as S
    from navscore_ros.core.data.make_sample_tiny import sample_scenes
    from navscore_ros.ros.messages import rclpy_factory
    from navscore_ros.wire import mapping
    scenes, pools = sample_scenes()
    out = {"scene_bytes": [], "pool_bytes": [], "scenes": [], "pools": [], "from_rosbags": [], "srv": []}
    for s in scenes:
        raw = serialize_message(mapping.scene_to_msg(s, rclpy_factory(M)))
        out["scene_bytes"].append(raw)
        out["scenes"].append(mapping.msg_to_scene(deserialize_message(raw, M.Scene)))
    for s, p in zip(scenes, pools):
        raw = serialize_message(mapping.pool_to_msg(p, rclpy_factory(M), s.timestamp_us))
        out["pool_bytes"].append(raw)
        out["pools"].append(mapping.msg_to_pool(deserialize_message(raw, M.CandidatePool)))
    for raw in pickle.load(open(sys.argv[1], "rb")):   # rosbags-serialized scenes -> rclpy
        out["from_rosbags"].append(mapping.msg_to_scene(deserialize_message(raw, M.Scene)))
    req = S.LabelCandidates.Request(scene=mapping.scene_to_msg(scenes[0], rclpy_factory()),
                                    trajectories=mapping.trajectories_to_msgs(rclpy_factory(), pools[0].trajectories))
    sub = mapping.subscores_to_msg({"NC": 1.0, "DAC": 0.0, "EP": 0.5, "epdms": 0.0}, rclpy_factory(), "v-test")
    out["srv"] = [len(req.trajectories), mapping.msg_to_subscores(sub), S.GenerateRungs.Request().designs]
    pickle.dump(out, open(sys.argv[2], "wb"))
""")


def test_interface_package_built():
    share = INSTALL / "navscore_msgs" / "share" / "navscore_msgs"
    for name in MSGS:
        assert (share / "msg" / f"{name}.msg").is_file(), name
    for name in SRVS:
        assert (share / "srv" / f"{name}.srv").is_file(), name
    # rosidl's RIHS01 hashes equal the ones rosbags computes from msg_defs/ (what bags embed)
    for name in MSGS:
        desc = json.loads((share / "msg" / f"{name}.json").read_text())
        want = next(h["hash_string"] for h in desc["type_hashes"] if h["type_name"] == f"navscore_msgs/msg/{name}")
        assert msgtypes.typestore().hash_rihs01(f"navscore_msgs/msg/{name}") == want, name


def test_imports_in_workspace_env():
    code = ("import navscore_msgs.msg as M, navscore_msgs.srv as S; "
            f"print(all(hasattr(M, n) for n in {MSGS!r}), all(hasattr(S, n) for n in {SRVS!r}), "
            "M.AgentTrack.TYPE_PEDESTRIAN, M.Trajectory.STEPS)")
    proc = subprocess.run([str(PYTHON), "-c", code], env=ros_env(), cwd=REPO, capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.split() == ["True", "True", "1", "8"]


def test_round_trip_rclpy_and_rosbags(tmp_path):
    scenes, pools = sample_scenes()
    store = msgtypes.typestore()
    make = msgtypes.rosbags_factory()
    rosbags_bytes = [bytes(store.serialize_cdr(mapping.scene_to_msg(s, make), names.SCENE_TYPE)) for s in scenes]
    (tmp_path / "in.pkl").write_bytes(pickle.dumps(rosbags_bytes))
    proc = subprocess.run([str(PYTHON), "-c", RCLPY_SIDE, str(tmp_path / "in.pkl"), str(tmp_path / "out.pkl")],
                          env=ros_env(), cwd=REPO, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    out = pickle.loads((tmp_path / "out.pkl").read_bytes())
    for i, scene in enumerate(scenes):
        assert_same(scene, out["scenes"][i])                      # dataclass -> rclpy -> bytes -> rclpy -> dataclass
        assert_same(scene, out["from_rosbags"][i])                # rosbags bytes decoded by rclpy
        from_rclpy = mapping.msg_to_scene(msgtypes.deserialize(out["scene_bytes"][i], names.SCENE_TYPE))
        assert_same(scene, from_rclpy)                            # rclpy bytes decoded by rosbags
        # compare after decoding: re-encoding rclpy's bytes with rosbags gives rosbags' canonical bytes
        canon = bytes(store.serialize_cdr(msgtypes.deserialize(out["scene_bytes"][i], names.SCENE_TYPE), names.SCENE_TYPE))
        assert canon == rosbags_bytes[i]
    for i, pool in enumerate(pools):
        assert_same(pool, out["pools"][i])
        # the scene checksum travels with the pool and is the decoded scene's (issue 22, item 14)
        assert out["pools"][i].scene_sha256 == scene_sha256(out["scenes"][i]) == scene_sha256(scenes[i])
        assert_same(pool, mapping.msg_to_pool(msgtypes.deserialize(out["pool_bytes"][i], names.POOL_TYPE)))
    n_traj, subscores, designs = out["srv"]
    assert n_traj == len(pools[0])
    assert subscores["NC"] == 1.0 and subscores["EP"] == 0.5 and subscores["TTC"] != subscores["TTC"]  # NaN
    assert list(designs) == []
