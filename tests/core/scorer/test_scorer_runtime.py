"""The scorer at deployment, ROS-free: Selection messages in bags, PoolScorer, live == offline inference,
recorded runs evaluated from the bag alone (core/scorer/runtime.py, core/scorer/recorded.py).

The ROS side (scorer_node, selection_recorder_node, run-pipeline) is tests/ros/test_ros_scoring.py.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import yaml

from navscore_ros.core.data.bags import (
    BagWriter,
    qos,
    read_pools,
    read_scenes,
    read_selections,
    recover,
)
from navscore_ros.core.data.make_sample_tiny import synthetic_pool
from navscore_ros.core.planners import load_planner
from navscore_ros.core.scene import SceneValidationError, Selection
from navscore_ros.core.scorer.dataset import build_dataset, load_dataset
from navscore_ros.core.scorer.evaluate import evaluate, scorer_predictions
from navscore_ros.core.scorer.model import ScorerCheckpointError
from navscore_ros.core.scorer.recorded import RecordedRunError, evaluate_recorded, read_run
from navscore_ros.core.scorer.runtime import PoolScorer, ScorerInputError, predict_pool, shipped_scorer
from tests.rosutil import REPO, assert_same

BAG = REPO / "bags" / "procedural_test"
N_SCENES = 8


@pytest.fixture(scope="module")
def scenes():
    return list(itertools.islice(read_scenes(BAG), N_SCENES))


@pytest.fixture(scope="module")
def planner():
    return load_planner(None, "dd20", "cpu")


@pytest.fixture(scope="module")
def scorer():
    """The paper's plain scorer (all nine heads learned): it scores a pool alone (the default needs the scene:
    tests/core/scorer/test_scorer_exact.py)."""
    return PoolScorer.load(shipped_scorer("dd20", "plain"))


def test_the_default_scorer_is_the_exported_choice_with_exact_components():
    for planner in ("dd20", "mf8"):
        default = PoolScorer.shipped(planner)
        assert default.path == shipped_scorer(planner) and default.path.name == f"{planner}_default.pt"
        assert default.needs_scene and set(default.exact) >= {"DAC", "DDC", "LK", "HC", "EC"}
        assert default.meta["chosen_on_val"]["variant"] == default.meta["variant"]
        assert PoolScorer.shipped(planner, exact=()).exact == ()


@pytest.fixture(scope="module")
def pools(scenes, planner):
    return [planner.propose(s) for s in scenes]


def test_planner_pools_do_not_depend_on_the_batch(scenes, planner, pools):
    """One scene per forward pass: the pool planner_node publishes is bit-identical to a dataset build's."""
    batched = planner.propose_batch(scenes)
    for alone, in_batch in zip(pools, batched, strict=True):
        assert_same(alone, in_batch)


def test_scorer_predictions_equal_the_live_scorer(tmp_path, scenes, scorer, pools):
    """navscore eval's predictions (from a dataset) == PoolScorer.predict on the live pool, bit for bit."""
    build_dataset([BAG], "dd20", tmp_path / "ds", design="none", max_scenes=N_SCENES, progress=False)
    data = load_dataset(tmp_path / "ds")
    offline = scorer_predictions(scorer.model, data)
    by_token = {p.scene_token: p for p in pools}
    live = np.stack([scorer.predict(by_token[str(t)]) for t in data.token])
    np.testing.assert_array_equal(offline, live)
    # and the pick of Selection == the evaluation's scorer pick
    ev = evaluate(data, offline, scorer.composition)
    assert [scorer.select(by_token[str(t)]).index for t in data.token] == ev.scorer.picks.tolist()
    # inputs at training precision: context rounded through float16 either way
    pool = pools[0]
    np.testing.assert_array_equal(predict_pool(scorer.model, pool.trajectories, pool.context),
                                  predict_pool(scorer.model, pool.trajectories, pool.context.astype(np.float16)))


def test_selection_validates_and_names_the_field(pools, scorer):
    sel = scorer.select(pools[0])
    assert 0 <= sel.index < len(pools[0]) and sel.score == sel.scores[sel.index] == sel.scores.max()
    assert sel.scorer.startswith("dd20_plain.pt@") and sel.planner == "dd20"
    np.testing.assert_array_equal(sel.trajectory, pools[0].trajectories[sel.index])
    good = dict(scene_token="t", planner="dd20", scorer="x", composition="epdms", index=1,
                trajectory=sel.trajectory, predictions=np.full((3, 9), 0.5), scores=np.array([0.1, 0.9, 0.2]),
                planner_index=0)
    Selection(**good)
    for change, where in ((dict(index=3), "selection.index"), (dict(planner_index=-1), "selection.planner_index"),
                          (dict(predictions=np.full((3, 8), 0.5)), "selection.predictions"),
                          (dict(scores=np.array([0.1, np.nan, 0.2])), "selection.scores"),
                          (dict(scores=np.zeros(0), predictions=np.zeros((0, 9))), "selection.scores"),
                          (dict(scene_token=""), "selection.scene_token")):
        with pytest.raises(SceneValidationError, match=where.replace(".", r"\.")):
            Selection(**{**good, **change})


def test_pool_scorer_rejects_what_does_not_fit(scenes, pools, scorer):
    rng = np.random.default_rng(0)
    narrow = synthetic_pool(rng, scenes[0], planner="dd20", n=20, context_shape=(4, 128))
    with pytest.raises(ScorerInputError, match="128") as err:
        scorer.select(narrow)
    assert err.value.reason == "context width"
    other = synthetic_pool(rng, scenes[0], planner="mf8", n=8, context_shape=(4, 256))
    with pytest.raises(ScorerInputError, match="mf8") as err:
        scorer.select(other)
    assert err.value.reason == "planner"
    with pytest.raises(ScorerCheckpointError, match="trained on 'mf8'"):
        PoolScorer.load(shipped_scorer("mf8"), planner="dd20")
    with pytest.raises(ScorerCheckpointError, match="does not exist"):
        PoolScorer.load(REPO / "checkpoints" / "scorers" / "nope.pt")
    with pytest.raises(ScorerCheckpointError, match="composition"):
        PoolScorer.shipped("dd20", composition="pdms")


def _record(path, scenes, pools, selections, flush_every: int = 0):
    """A recorded run as the recorder writes it: scene, pool, selection per scene (optionally flushing)."""
    with BagWriter(path, qos={"/navscore/scene": qos(10)}) as w:
        for i, (s, p, sel) in enumerate(zip(scenes, pools, selections, strict=True)):
            w.write_scene(s)
            if p is not None:
                w.write_pool(p)
            if sel is not None:
                w.write_selection(sel)
            if flush_every and (i + 1) % flush_every == 0:
                w.flush()


def test_selections_round_trip_through_a_bag_with_qos(tmp_path, scenes, pools, scorer):
    sels = [scorer.select(p) for p in pools]
    _record(tmp_path / "run", scenes, pools, sels)
    for a, b in zip(sels, read_selections(tmp_path / "run"), strict=True):
        assert_same(a, b)
    meta = yaml.safe_load((tmp_path / "run" / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    by_topic = {t["topic_metadata"]["name"]: t["topic_metadata"] for t in meta["topics_with_message_count"]}
    assert set(by_topic) == {"/navscore/scene", "/navscore/candidates", "/navscore/selection"}
    scene_qos = by_topic["/navscore/scene"]["offered_qos_profiles"]
    assert scene_qos and scene_qos[0]["reliability"] == "reliable" and scene_qos[0]["depth"] == 10


def test_flush_makes_everything_before_it_recoverable(tmp_path, scenes, pools, scorer):
    """A writer killed after flush(): the torn .mcap (no summary, no footer) recovers up to the flush."""
    sels = [scorer.select(p) for p in pools]
    w = BagWriter(tmp_path / "run")
    w.open()
    for s, p, sel in zip(scenes[:5], pools[:5], sels[:5], strict=True):
        w.write_scene(s)
        w.write_pool(p)
        w.write_selection(sel)
    w.flush()
    w.write_scene(scenes[5])  # still in the pending chunk when the process "dies"
    mcap = w.staging / "run.mcap"
    torn = tmp_path / "torn.mcap"
    torn.write_bytes(mcap.read_bytes())  # what the disk holds now: the writer is never closed
    w.close()
    assert recover(torn, tmp_path / "recovered") == 15
    got = list(read_selections(tmp_path / "recovered"))
    assert [s.scene_token for s in got] == [s.token for s in scenes[:5]]


def test_eval_of_a_recorded_run_equals_eval_of_its_scenes(tmp_path, scenes, pools, scorer):
    sels = [scorer.select(p) for p in pools]
    _record(tmp_path / "run", scenes, pools, sels)
    rec = evaluate_recorded(tmp_path / "run")
    build_dataset([BAG], "dd20", tmp_path / "ds", design="none", max_scenes=N_SCENES, progress=False)
    data = load_dataset(tmp_path / "ds")
    ev = evaluate(data, scorer_predictions(scorer.model, data), scorer.composition)
    assert rec.evaluation.tokens.tolist() == ev.tokens.tolist()
    for name in ("own", "scorer", "best"):
        a, b = getattr(rec.evaluation, name), getattr(ev, name)
        np.testing.assert_array_equal(a.picks, b.picks)
        np.testing.assert_array_equal(a.epdms, b.epdms)
        np.testing.assert_array_equal(a.components, b.components)
    assert rec.evaluation.summary() == ev.summary()
    assert rec.unselected == [] and rec.skipped == []


def test_recorded_run_errors_name_what_is_missing(tmp_path, scenes, pools, scorer):
    sels = [scorer.select(p) for p in pools]
    _record(tmp_path / "no_sel", scenes, pools, [None] * len(scenes))
    with pytest.raises(RecordedRunError, match="no /navscore/selection messages"):
        read_run(tmp_path / "no_sel")
    _record(tmp_path / "no_pool", scenes, [None, *pools[1:]], sels)
    with pytest.raises(RecordedRunError, match=f"1 of {N_SCENES} selections have no recorded dd20 pool.*{scenes[0].token}"):
        read_run(tmp_path / "no_pool")
    wrong = Selection(**{**sels[1].__dict__, "index": (sels[1].index + 1) % len(sels[1]),
                         "scene_token": sels[1].scene_token})
    _record(tmp_path / "mismatch", scenes[:2], pools[:2], [sels[0], wrong])
    with pytest.raises(RecordedRunError, match="does not match its recorded pool"):
        read_run(tmp_path / "mismatch")
    # a scene without a selection is reported, not evaluated
    _record(tmp_path / "lost", scenes, pools, [*sels[:-1], None])
    rec = evaluate_recorded(tmp_path / "lost")
    assert rec.unselected == [scenes[-1].token] and rec.evaluation.scenes == N_SCENES - 1
    assert len(list(read_pools(tmp_path / "lost"))) == N_SCENES


def test_a_recording_spliced_from_other_scenes_is_refused(tmp_path, scenes, pools, scorer):
    """Same tokens, logs and timestamps, other content (issue 22, item 14): every pool and selection carries
    the checksum of the scene it was made for, and eval-bag checks it against the recorded scene."""
    import dataclasses

    from navscore_ros.core.data.bags.upgrade import upgrade
    from navscore_ros.core.scene import scene_sha256

    sels = [scorer.select(p) for p in pools]
    assert all(p.scene_sha256 == s.scene_sha256 == scene_sha256(sc) for p, s, sc in zip(pools, sels, scenes, strict=True))
    others = list(itertools.islice(read_scenes(REPO / "bags" / "procedural_test"), 100, 100 + N_SCENES))
    spliced = [dataclasses.replace(o, token=s.token, log_name=s.log_name, previous_token=s.previous_token,
                                   split=s.split, timestamp_us=s.timestamp_us) for o, s in zip(others, scenes, strict=True)]
    _record(tmp_path / "spliced", spliced, pools, sels)
    with pytest.raises(RecordedRunError, match=rf"scene '{scenes[0].token}'.*the pool was made for other content"):
        evaluate_recorded(tmp_path / "spliced")
    # one scene swapped; its pool and selection are the recorded ones
    _record(tmp_path / "one", [*scenes[:3], spliced[3], *scenes[4:]], pools, sels)
    with pytest.raises(RecordedRunError, match=rf"scene '{scenes[3].token}'.*other content"):
        read_run(tmp_path / "one")
    # a recording without checksums is refused, naming the upgrade; upgraded, it evaluates as before
    bare = [dataclasses.replace(p, scene_sha256="") for p in pools]
    bare_sels = [dataclasses.replace(s, scene_sha256="") for s in sels]
    _record(tmp_path / "bare", scenes, bare, bare_sels)
    with pytest.raises(RecordedRunError, match="carries no checksum of its scene.*bags upgrade"):
        read_run(tmp_path / "bare")
    upgrade(tmp_path / "bare", tmp_path / "upgraded")
    _record(tmp_path / "run", scenes, pools, sels)
    assert evaluate_recorded(tmp_path / "upgraded").evaluation.summary() == \
        evaluate_recorded(tmp_path / "run").evaluation.summary()
