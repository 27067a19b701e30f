"""The scene checksum (issue 22, item 14): ``core.scene.scene_sha256`` of a scene, carried by every pool
and selection (``scene_sha256``), equal for a scene and its decoded round trip through a bag, and checked
wherever a scene and a pool / selection are joined (``check_pool_matches``, the logged planner, ``bags
upgrade`` filling it in for pools of older bags)."""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np
import pytest
from rosbags.rosbag2 import StoragePlugin, Writer

from navscore_ros.core.data.bags import BagWriter, read_pools, read_scenes, read_selections
from navscore_ros.core.data.make_sample_tiny import sample_scenes
from navscore_ros.core.planners import LoggedPoolPlanner, PlannerInputError
from navscore_ros.core.scene import CandidatePool, SceneValidationError, Selection, check_pool_matches, scene_sha256
from navscore_ros.wire import mapping, names
from tests.rosutil import REPO


def _first(bag: str, n: int) -> list:
    return list(itertools.islice(read_scenes(REPO / "bags" / bag), n))


@pytest.fixture(scope="module")
def shipped_scenes():
    return _first("sample_tiny", 6) + _first("procedural_test", 4) + _first("nuscenes_mini", 4)


def _other_content(scene, like):
    """``scene``'s content under ``like``'s identity: same token, log, previous token and t0."""
    return dataclasses.replace(scene, token=like.token, log_name=like.log_name, previous_token=like.previous_token,
                               split=like.split, timestamp_us=like.timestamp_us)


def test_the_checksum_survives_a_bag_round_trip(shipped_scenes, tmp_path):
    with BagWriter(tmp_path / "copy") as w:
        for s in shipped_scenes:
            w.write_scene(s)
    back = list(read_scenes(tmp_path / "copy"))
    assert [scene_sha256(s) for s in back] == [scene_sha256(s) for s in shipped_scenes]
    assert len({scene_sha256(s) for s in shipped_scenes}) == len(shipped_scenes)
    digest = scene_sha256(shipped_scenes[0])
    assert len(digest) == 64 and int(digest, 16) >= 0


def test_the_checksum_sees_every_kind_of_content(shipped_scenes):
    s = shipped_scenes[6]  # procedural: agents, polygons, lights
    base = scene_sha256(s)
    ag = s.agents
    states = ag.states.copy()
    i, t = np.argwhere(ag.valid)[0]
    states[i, t, 0] = np.nextafter(states[i, t, 0], np.inf)  # one ulp
    changes = {
        "token": dataclasses.replace(s, token=s.token + "x"),
        "agent state (1 ulp)": dataclasses.replace(s, agents=dataclasses.replace(ag, states=states)),
        "ego velocity": dataclasses.replace(s, ego=dataclasses.replace(s.ego, velocity=s.ego.velocity + 1e-9)),
        "map polygon": dataclasses.replace(s, map=dataclasses.replace(s.map, polygons=s.map.polygons[1:])),
        "route": dataclasses.replace(s, map=dataclasses.replace(s.map, route_lane_ids=frozenset())),
        "human trajectory": dataclasses.replace(s, human_trajectory=None),
        "t0": dataclasses.replace(s, timestamp_us=s.timestamp_us + 1),
    }
    for what, changed in changes.items():
        assert scene_sha256(changed) != base, what
    # any NaN is the one canonical NaN: a NaN speed limit of another bit pattern gives the same digest
    p = s.map.polygons[0]
    odd_nan = float(np.frombuffer(np.uint64(0x7FF8000000000123).tobytes(), np.float64)[0])
    a = dataclasses.replace(s, map=dataclasses.replace(
        s.map, polygons=(dataclasses.replace(p, speed_limit=float("nan")), *s.map.polygons[1:])))
    b = dataclasses.replace(s, map=dataclasses.replace(
        s.map, polygons=(dataclasses.replace(p, speed_limit=odd_nan), *s.map.polygons[1:])))
    assert scene_sha256(a) == scene_sha256(b)


def test_a_pool_of_the_same_token_with_other_content_is_refused(shipped_scenes):
    scene, other = shipped_scenes[6], shipped_scenes[7]
    pool = CandidatePool(scene.token, "toy", np.zeros((2, 8, 3)), np.zeros(2), np.zeros((1, 4), np.float32),
                         scene_sha256(scene))
    check_pool_matches(scene, pool)
    spliced = _other_content(other, scene)
    with pytest.raises(SceneValidationError, match=r"field 'pool.scene_sha256': the pool was made for other content"):
        check_pool_matches(spliced, pool)
    unknown = dataclasses.replace(pool, scene_sha256="")
    check_pool_matches(spliced, unknown)  # unknown: only the token is checked ...
    with pytest.raises(SceneValidationError, match="carries no checksum of its scene.*bags upgrade"):
        check_pool_matches(spliced, unknown, require_sha256=True)  # ... unless the checksum is required
    with pytest.raises(SceneValidationError, match=r"field 'pool.scene_sha256': 'abc' is not a sha256"):
        dataclasses.replace(pool, scene_sha256="abc")
    sel = Selection(scene.token, "toy", "s", "epdms", 0, np.zeros((8, 3)), np.zeros((2, 9)), np.zeros(2), 0,
                    scene_sha256(scene))
    with pytest.raises(SceneValidationError, match=r"field 'selection.scene_sha256'"):
        check_pool_matches(spliced, sel)


def test_the_logged_planner_refuses_a_pool_of_other_content_and_fills_an_unknown_one(shipped_scenes):
    scene, other = shipped_scenes[6], shipped_scenes[7]
    known = CandidatePool(scene.token, "toy", np.zeros((2, 8, 3)), np.zeros(2), np.zeros((1, 4), np.float32),
                          scene_sha256(scene))
    assert LoggedPoolPlanner([known]).propose(scene) is known
    with pytest.raises(PlannerInputError, match="other content of scene"):
        LoggedPoolPlanner([known]).propose(_other_content(other, scene))
    unknown = dataclasses.replace(known, scene_sha256="")  # e.g. an .npz dump of an external planner
    assert LoggedPoolPlanner([unknown]).propose(scene).scene_sha256 == scene_sha256(scene)


def _strip_sha256_field(text: str) -> str:
    """A message definition as it was before ``scene_sha256`` (the field and its comment lines dropped)."""
    lines = text.splitlines()
    at = lines.index("string scene_sha256")
    start = at
    while start > 0 and lines[start - 1].startswith("#") and "sha256" in "".join(lines[start - 1:at]):
        start -= 1
    return "\n".join(lines[:start] + lines[at + 1:]) + "\n"


def test_upgrade_gives_the_pools_of_an_older_bag_the_checksum_of_their_scene(tmp_path):
    from navscore_ros.core.data.bags.upgrade import upgrade
    from navscore_ros.wire.msgtypes import build_typestore, msg_dir

    texts = {p.stem: p.read_text() for p in sorted(msg_dir().glob("*.msg"))}
    old = build_typestore({**texts, "CandidatePool": _strip_sha256_field(texts["CandidatePool"]),
                           "Selection": _strip_sha256_field(texts["Selection"])})
    assert "scene_sha256" not in old.types[names.POOL_TYPE].__dataclass_fields__

    def make(name, **fields):
        cls = old.types[name]
        return cls(**{k: v for k, v in fields.items() if k in cls.__dataclass_fields__})

    scenes, pools = sample_scenes()
    sel = Selection(pools[0].scene_token, pools[0].planner, "s", "epdms", 0, pools[0].trajectories[0],
                    np.zeros((len(pools[0]), 9)), np.zeros(len(pools[0])), 0)
    path = tmp_path / "old"
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        sc = w.add_connection(names.SCENE_TOPIC, names.SCENE_TYPE, typestore=old)
        pc = w.add_connection(names.CANDIDATES_TOPIC, names.POOL_TYPE, typestore=old)
        lc = w.add_connection(names.SELECTION_TOPIC, names.SELECTION_TYPE, typestore=old)
        for i, (scene, pool) in enumerate(zip(scenes, pools, strict=True)):
            w.write(sc, 3 * i + 1, old.serialize_cdr(mapping.scene_to_msg(scene, make), names.SCENE_TYPE))
            w.write(pc, 3 * i + 2, old.serialize_cdr(mapping.pool_to_msg(pool, make), names.POOL_TYPE))
            if i == 0:
                w.write(lc, 3, old.serialize_cdr(mapping.selection_to_msg(sel, make), names.SELECTION_TYPE))
    assert upgrade(path, tmp_path / "new") == 2 * len(scenes) + 1
    got = list(read_pools(tmp_path / "new"))
    assert [p.scene_sha256 for p in got] == [scene_sha256(s) for s in scenes]
    assert [p.scene_sha256 for p in pools] == [scene_sha256(s) for s in scenes]  # what the writer gives now
    assert [s.scene_sha256 for s in read_selections(tmp_path / "new")] == [scene_sha256(scenes[0])]


def test_the_shipped_sample_pools_carry_their_scenes_checksum():
    bag = REPO / "bags" / "sample_tiny"
    sha_of = {s.token: scene_sha256(s) for s in read_scenes(bag)}
    pools = list(read_pools(bag))
    assert pools and [p.scene_sha256 for p in pools] == [sha_of[p.scene_token] for p in pools]
