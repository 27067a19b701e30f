"""Scene bags (navscore_ros.core.data.bags): round trips, streaming, clear errors, mcap cross-check, recovery.

No ROS runtime: everything here runs on rosbags + mcap only.
"""

from __future__ import annotations

import json
import shutil
import signal
import subprocess
import sys
import textwrap

import numpy as np
import pytest
from rosbags.rosbag2 import StoragePlugin, Writer

from navscore_ros.core.data import bags
from navscore_ros.core.data.bags import BagError, BagWriter, read_pools, read_scenes, write_scenes
from navscore_ros.core.data.make_sample_tiny import sample_scenes, synthetic_pool, synthetic_scene
from navscore_ros.core.scene import SceneValidationError
from navscore_ros.wire import mapping, msgtypes, names
from tests.factories import bag_with_bad_scene
from tests.rosutil import REPO, assert_same


@pytest.fixture(scope="module")
def hundred():
    rng = np.random.default_rng(123)
    scenes, pools = [], []
    prev = ""
    for i in range(100):
        log = f"log-{i // 10:02d}"
        scene = synthetic_scene(rng, f"scene-{i:03d}", log, previous_token=prev if i % 10 else "",
                                split=("train", "val", "test", "")[i % 4], timestamp_us=(i % 10) * 500_000,
                                with_human=i % 7 != 0, n_agents=i % 6)
        scenes.append(scene)
        pools.append(synthetic_pool(rng, scene, planner=("dd20", "mf8")[i % 2], n=(20, 8)[i % 2],
                                    context_shape=((8, 256), (4, 128))[i % 2]))
        prev = scene.token
    return scenes, pools


@pytest.fixture(scope="module")
def bag100(tmp_path_factory, hundred):
    scenes, pools = hundred
    path = tmp_path_factory.mktemp("bags") / "hundred"
    assert write_scenes(path, scenes, pools=pools) == 200
    return path


def test_hundred_scenes_round_trip_equal(bag100, hundred):
    scenes, pools = hundred
    back = list(read_scenes(bag100))
    assert [s.token for s in back] == [s.token for s in scenes]  # write order kept despite equal t0s
    for a, b in zip(scenes, back, strict=True):
        assert_same(a, b)
    back_pools = list(read_pools(bag100))
    assert len(back_pools) == 100
    for a, b in zip(pools, back_pools, strict=True):
        assert_same(a, b)
    assert back[0].human_trajectory is None and back[1].human_trajectory is not None
    assert np.isnan(back[5].map.polygons[2].speed_limit)  # NaN speed limits survive
    assert len(back[6].map.polygons[-1].holes) == 2


def test_read_is_streaming(bag100):
    it = read_scenes(bag100)
    first = next(it)
    assert first.token == "scene-000"
    it.close()  # closing early releases the reader without reading the rest


def test_bag_is_readable_by_mcap_ros2_support(bag100):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    mcap_file = next(bag100.glob("*.mcap"))
    with mcap_file.open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        got = [(ch.topic, schema.name, msg) for schema, ch, _, msg in reader.iter_decoded_messages()]
    scene_msgs = [m for t, _, m in got if t == names.SCENE_TOPIC]
    pool_msgs = [m for t, _, m in got if t == names.CANDIDATES_TOPIC]
    assert {n for _, n, _ in got} == {names.SCENE_TYPE, names.POOL_TYPE}
    assert len(scene_msgs) == 100 and len(pool_msgs) == 100
    # decoded by an independent implementation into the same scenes
    assert_same(mapping.msg_to_scene(scene_msgs[3]), next(s for i, s in enumerate(read_scenes(bag100)) if i == 3))
    assert list(pool_msgs[1].planner_scores) == list(next(p for i, p in enumerate(read_pools(bag100)) if i == 1)
                                                      .planner_scores)


def test_typestore_hashes_match_rosidl_when_built(repo):
    """Our rosbags typestore and rosidl (colcon) hash the .msg files the same way (if install/ exists)."""
    share = repo / "install" / "navscore_msgs" / "share" / "navscore_msgs" / "msg"
    if not share.is_dir():
        pytest.skip("workspace not built (make setup); covered again by tests/wire/test_msgs.py")
    for msg in sorted(msgtypes.msg_dir().glob("*.msg")):
        desc = json.loads((share / f"{msg.stem}.json").read_text())
        rosidl_hash = next(h["hash_string"] for h in desc["type_hashes"] if h["type_name"] == f"navscore_msgs/msg/{msg.stem}")
        assert msgtypes.typestore().hash_rihs01(f"navscore_msgs/msg/{msg.stem}") == rosidl_hash, msg.stem


def test_msg_dir_lookup_order(monkeypatch, tmp_path):
    """$NAVSCORE_MSG_DIR, else the checkout's msg_defs/msg, else share/navscore_msgs/msg on $AMENT_PREFIX_PATH."""
    from navscore_ros.wire import msgtypes

    assert msgtypes.msg_dir() == REPO / "msg_defs" / "msg"
    monkeypatch.setenv("NAVSCORE_MSG_DIR", str(tmp_path / "env"))
    assert msgtypes.msg_dir() == tmp_path / "env"
    monkeypatch.delenv("NAVSCORE_MSG_DIR")
    monkeypatch.setattr(msgtypes, "CHECKOUT", tmp_path / "a")  # no checkout
    installed = tmp_path / "second" / "share" / "navscore_msgs" / "msg"
    installed.mkdir(parents=True)
    monkeypatch.setenv("AMENT_PREFIX_PATH", f"{tmp_path / 'first'}:{tmp_path / 'second'}")
    assert msgtypes.msg_dir() == installed
    monkeypatch.setenv("AMENT_PREFIX_PATH", str(tmp_path / "first"))
    with pytest.raises(BagError, match="no navscore_msgs message definitions"):
        msgtypes.msg_dir()


def test_truncated_bag_is_a_clear_error(bag100, tmp_path):
    bad = tmp_path / "trunc"
    shutil.copytree(bag100, bad)
    f = next(bad.glob("*.mcap"))
    data = f.read_bytes()
    f.write_bytes(data[: len(data) // 2])
    with pytest.raises(BagError, match=r"trunc.*corrupt or truncated"):
        list(read_scenes(bad))


def test_corrupt_bytes_are_a_clear_error(bag100, tmp_path):
    bad = tmp_path / "corrupt"
    shutil.copytree(bag100, bad)
    f = next(bad.glob("*.mcap"))
    data = bytearray(f.read_bytes())
    data[: 8] = b"NOTMCAP!"
    f.write_bytes(bytes(data))
    with pytest.raises(BagError, match="corrupt or truncated.*magic"):
        list(read_scenes(bad))


def test_missing_path_and_metadata(bag100, tmp_path):
    with pytest.raises(BagError, match="does not exist"):
        read_scenes(tmp_path / "nope").__next__()
    bad = tmp_path / "nometa"
    shutil.copytree(bag100, bad)
    (bad / "metadata.yaml").unlink()
    with pytest.raises(BagError, match="metadata.yaml is missing.*navscore bags recover"):
        list(read_scenes(bad))


def _raw_bag(path, topic, msgtype, typestore, messages):
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conn = w.add_connection(topic, msgtype, typestore=typestore)
        for i, m in enumerate(messages):
            w.write(conn, i + 1, typestore.serialize_cdr(m, msgtype))


def test_wrong_type_on_scene_topic(tmp_path):
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_KILTED)
    String = ts.types["std_msgs/msg/String"]
    _raw_bag(tmp_path / "wrong", names.SCENE_TOPIC, "std_msgs/msg/String", ts, [String(data="x")])
    with pytest.raises(BagError, match="holds 'std_msgs/msg/String', expected 'navscore_msgs/msg/Scene'"):
        list(read_scenes(tmp_path / "wrong"))


def _other_store(extra_field: str = "", name: str = "Trajectory"):
    """A typestore whose navscore_msgs/msg/<name> differs from msg_defs (simulates another version)."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    ts = get_typestore(Stores.ROS2_KILTED)
    ts.register(get_types_from_msg("float64[24] poses\n" + extra_field, f"navscore_msgs/msg/{name}"))
    return ts


def test_unknown_navscore_type(tmp_path):
    ts = _other_store(name="TrajectoryV9")
    T = ts.types["navscore_msgs/msg/TrajectoryV9"]
    _raw_bag(tmp_path / "unknown", "/navscore/other", "navscore_msgs/msg/TrajectoryV9", ts, [T(poses=np.zeros(24))])
    with pytest.raises(BagError, match="unknown message type 'navscore_msgs/msg/TrajectoryV9'"):
        list(read_scenes(tmp_path / "unknown"))


def test_message_definition_mismatch(tmp_path):
    ts = _other_store("float64 cost\n")
    T = ts.types["navscore_msgs/msg/Trajectory"]
    _raw_bag(tmp_path / "mismatch", "/navscore/trajs", "navscore_msgs/msg/Trajectory", ts,
             [T(poses=np.zeros(24), cost=1.0)])
    with pytest.raises(BagError, match="message definition mismatch for 'navscore_msgs/msg/Trajectory'.*bag hash"):
        list(read_scenes(tmp_path / "mismatch"))


def test_bad_single_message_raises_or_is_skipped(tmp_path):
    scenes = bag_with_bad_scene(tmp_path / "bad")
    with pytest.raises(BagError, match=r"Scene message 2 is bad: SceneValidationError: .*ego.velocity"):
        list(read_scenes(tmp_path / "bad"))
    stats = bags.ReadStats()
    skipped = []
    got = list(read_scenes(tmp_path / "bad", skip_bad=True, stats=stats, on_skip=lambda i, e: skipped.append(i)))
    assert [s.token for s in got] == [s.token for i, s in enumerate(scenes) if i != 2]
    assert (stats.read, stats.skipped, skipped) == (4, 1, [2])


def test_writer_refuses_existing_and_discards_or_keeps_on_error(tmp_path, hundred):
    scenes, _ = hundred
    with pytest.raises(BagError, match="exists already"):
        write_scenes(tmp_path, scenes[:1])
    with pytest.raises(RuntimeError, match="boom"):
        with BagWriter(tmp_path / "failed") as w:
            w.write_scene(scenes[0])
            raise RuntimeError("boom")
    assert sorted(p.name for p in tmp_path.iterdir()) == []  # neither the bag nor its staging directory
    with pytest.raises(RuntimeError, match="boom"):
        with BagWriter(tmp_path / "partial", keep_partial=True) as w:  # a recorder keeps what it recorded
            w.write_scene(scenes[0])
            w.write_scene(scenes[1])
            raise RuntimeError("boom")
    assert [s.token for s in read_scenes(tmp_path / "partial")] == ["scene-000", "scene-001"]


def test_killed_writer_leaves_a_recoverable_mcap(tmp_path):
    """SIGKILL mid-write: rosbags cannot open the footerless .mcap; `recover` saves every complete chunk."""
    bag = tmp_path / "killed"
    code = textwrap.dedent(f"""
        import os, signal, sys
        import numpy as np
        from navscore_ros.core.data.bags import BagWriter
        from navscore_ros.core.data.make_sample_tiny import synthetic_pool, synthetic_scene
        rng = np.random.default_rng(5)
        w = BagWriter({str(bag)!r}, keep_partial=True); w.open()
        for i in range(400):
            s = synthetic_scene(rng, f"k-{{i:04d}}", "log", timestamp_us=i * 500_000)
            w.write_scene(s); w.write_pool(synthetic_pool(rng, s, n=20, context_shape=(16, 256)))
        w._writer.storage.bio.flush()
        os.kill(os.getpid(), signal.SIGKILL)
    """)
    proc = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert proc.returncode == -signal.SIGKILL, proc.stderr
    staging = BagWriter(bag).staging
    assert not bag.exists() and not (staging / "metadata.yaml").exists()  # never moved into place
    mcap_file = next(staging.glob("*.mcap"))
    with pytest.raises(BagError, match="metadata.yaml is missing"):
        list(read_scenes(staging))
    with pytest.raises(BagError, match=r"\.killed\.partial exists: .*navscore bags recover"):
        BagWriter(bag).open()  # the next writer to the same bag does not clobber the dead one's data
    with pytest.raises(BagError, match="corrupt or truncated.*magic"):
        list(read_scenes(mcap_file))
    n = bags.recover(mcap_file, tmp_path / "recovered")
    got = [s.token for s in read_scenes(tmp_path / "recovered")]
    pools = list(read_pools(tmp_path / "recovered"))
    assert 0 < len(got) < 400 and n == len(got) + len(pools)
    assert got == [f"k-{i:04d}" for i in range(len(got))]  # a prefix, in order, nothing invented
    assert len(pools) in (len(got), len(got) - 1)


def test_conversion_errors_name_scene_and_field(hundred):
    msg = mapping.scene_to_msg(hundred[0][1], msgtypes.rosbags_factory())
    msg.ego.history_poses = np.zeros(7)
    with pytest.raises(SceneValidationError, match="scene 'scene-001': field 'ego.history_poses'"):
        mapping.msg_to_scene(msg)
    pool = mapping.pool_to_msg(hundred[1][0], msgtypes.rosbags_factory())
    pool.context_rows = 3
    with pytest.raises(SceneValidationError, match="pool.context"):
        mapping.msg_to_pool(pool)


def test_sample_tiny_bag_and_cli_info(repo):
    from navscore_ros.cli import main

    bag = repo / "bags" / "sample_tiny"
    size = sum(p.stat().st_size for p in bag.iterdir())
    assert size < 200 * 1024
    info = bags.bag_info(bag)
    scenes, pools = sample_scenes()
    assert (info.scenes, info.pools, len(info.logs)) == (len(scenes), len(pools), 2)
    for a, b in zip(scenes, read_scenes(bag), strict=True):  # the committed bag = what the script builds
        assert_same(a, b)
    proc = subprocess.run([str(repo / ".venv" / "bin" / "python"), "-m", "navscore_ros", "bags", "info", str(bag)],
                          cwd=repo, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert "scenes:   6" in proc.stdout and "/navscore/scene" in proc.stdout and "logs:     2" in proc.stdout
    assert main(["bags", "info", str(repo / "bags" / "no_such_bag")]) == 1


# --------------------------------------------------------------------------- Trajectory.poses on the wire, upgrade

#: Trajectory.msg before issue 13: a fixed array, whose length rclpy did not check.
OLD_TRAJECTORY = "uint8 STEPS=8\nfloat64 DT=0.5\nfloat64[24] poses\n"


def test_trajectories_to_msgs_names_the_bad_shape():
    make = msgtypes.rosbags_factory()
    with pytest.raises(ValueError, match=r"trajectories: shape \(3, 7, 3\), expected \(N, 8, 3\)"):
        mapping.trajectories_to_msgs(make, np.zeros((3, 7, 3)))
    with pytest.raises(ValueError, match=r"trajectories: shape \(21,\)"):
        mapping.trajectories_to_msgs(make, np.zeros(21))
    with pytest.raises(ValueError, match=r"trajectory: shape \(8, 2\)"):
        mapping.trajectory_to_msg(make, np.zeros((8, 2)))


def test_a_short_poses_sequence_is_rejected_naming_its_length():
    make = msgtypes.rosbags_factory()
    msg = mapping.trajectories_to_msgs(make, np.zeros((2, 8, 3)))
    msg[1].poses = np.zeros(23)  # a sequence: the length travels with it and is checked on receipt
    with pytest.raises(SceneValidationError, match=r"field 'trajectories\[1\]': flat array of 23 values, expected 8 x 3"):
        mapping.msgs_to_trajectories(msg)


def test_upgrade_rewrites_a_bag_of_the_old_trajectory_definition(tmp_path):
    """A bag recorded with ``float64[24] poses`` is refused by the readers (naming `bags upgrade`) and
    converts to the current definitions with identical decoded contents, README kept."""
    from rosbags.rosbag2 import Writer

    from navscore_ros.core.data.bags.upgrade import upgrade
    from navscore_ros.wire.msgtypes import build_typestore, msg_dir

    texts = {p.stem: p.read_text() for p in sorted(msg_dir().glob("*.msg"))}
    old = build_typestore({**texts, "Trajectory": OLD_TRAJECTORY})

    def make(name, **fields):
        return old.types[name](**fields)

    scenes, pools = sample_scenes()
    path = tmp_path / "old"
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        sc = w.add_connection(names.SCENE_TOPIC, names.SCENE_TYPE, typestore=old)
        pc = w.add_connection(names.CANDIDATES_TOPIC, names.POOL_TYPE, typestore=old)
        for i, (scene, pool) in enumerate(zip(scenes, pools, strict=True)):
            w.write(sc, 2 * i + 1, old.serialize_cdr(mapping.scene_to_msg(scene, make), names.SCENE_TYPE))
            w.write(pc, 2 * i + 2, old.serialize_cdr(mapping.pool_to_msg(pool, make), names.POOL_TYPE))
    (path / "README.md").write_text("notice\n")
    with pytest.raises(BagError, match=r"message definition mismatch .*navscore bags upgrade"):
        list(read_scenes(path))
    assert upgrade(path, path, replace=True) == 2 * len(scenes)
    assert (path / "README.md").read_text() == "notice\n"
    for got, want in zip(read_scenes(path), scenes, strict=True):
        assert_same(got, want)
    for got, want in zip(read_pools(path), pools, strict=True):
        assert_same(got, want)
