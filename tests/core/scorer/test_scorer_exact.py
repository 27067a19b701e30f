"""Exact components and the scorer's memory (issue 20): what the runtime decides at t0 without the future,
the memory's reset rules, and the live scorer with exact components (and its switch margin) == ``navscore
eval``'s deployment.

- no future leaks into an exact component: every agent future, future light state and the human
  trajectory replaced by garbage changes nothing (``scorer/exact.py::t0_view``);
- the exact DAC, DDC, LK, HC are the metric's unfiltered labels (they never read another agent), and EC
  against a remembered pick is the dataset's ``pool_ec_pairs`` entry;
- ``SelectionMemory`` hands out the previous pick only to its successor: first / used / gap / log change /
  time jump;
- ``PoolScorer.select`` with a memory, scene by scene in time order, picks what ``evaluate.deploy`` picks.
"""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np
import pytest

from navscore_ros.core import labeling
from navscore_ros.core.context import SceneContext
from navscore_ros.core.data.bags import read_scenes
from navscore_ros.core.metric import SUBSCORES
from navscore_ros.core.planners import load_planner
from navscore_ros.core.scene import SIM_STEPS, AgentTracks, SceneValidationError, TrafficLight, scene_sha256
from navscore_ros.core.scorer.dataset import build_dataset, load_dataset
from navscore_ros.core.scorer.evaluate import deploy, evaluate, scorer_predictions
from navscore_ros.core.scorer.exact import (
    EXACT_COMPONENTS,
    T0_COMPONENTS,
    ExactContext,
    check_exact,
    exact_components,
    simulate,
    t0_view,
)
from navscore_ros.core.scorer.memory import SelectionMemory
from navscore_ros.core.scorer.runtime import PoolScorer, ScorerInputError, shipped_scorer
from tests.rosutil import REPO

PROCEDURAL = REPO / "bags" / "procedural_test"
NUSCENES = REPO / "bags" / "nuscenes_mini"
COL = {k: j for j, k in enumerate(SUBSCORES)}


@pytest.fixture(scope="module")
def planner():
    return load_planner(None, "dd20", "cpu")


@pytest.fixture(scope="module")
def real_scenes():
    """Scenes with agents, and traffic lights red at some step: procedural scenes 0-3 and 63-66 (a red light
    ahead), nuScenes 0-3."""
    procedural = list(itertools.islice(read_scenes(PROCEDURAL), 67))
    return procedural[:4] + procedural[63:67] + list(itertools.islice(read_scenes(NUSCENES), 4))


def _garbage_future(scene, rng):
    """``scene`` with every agent state after t0, every agent's validity after t0, every light state after t0
    and the human trajectory replaced by random values (the t0 states kept)."""
    ag = scene.agents
    states = ag.states.copy()
    states[:, 1:, :2] = rng.uniform(-60, 60, states[:, 1:, :2].shape)
    states[:, 1:, 2] = rng.uniform(-3, 3, states[:, 1:, 2].shape)
    states[:, 1:, 3:] = rng.uniform(-15, 15, states[:, 1:, 3:].shape)
    valid = ag.valid.copy()
    valid[:, 1:] = rng.random(valid[:, 1:].shape) < 0.7
    agents = AgentTracks(ag.ids, ag.types, ag.length, ag.width, ag.height, np.where(valid[..., None], states, 0.0),
                         valid)
    lights = tuple(TrafficLight(t.lane_connector_id, np.concatenate([t.red[:1], rng.random(SIM_STEPS - 1) < 0.5]))
                   for t in scene.map.traffic_lights)
    human = rng.uniform(-20, 20, (8, 3))
    return dataclasses.replace(scene, agents=agents, human_trajectory=human,
                               map=dataclasses.replace(scene.map, traffic_lights=lights))


def test_no_future_leaks_into_an_exact_component(real_scenes, planner):
    """Item 2: garbage in every agent future, future light state and the human trajectory changes no exact
    component (nor the scorer's pick with them), while the labels, which see the future, do change."""
    rng = np.random.default_rng(7)
    labels_changed = 0
    assert any(t.red.any() for s in real_scenes for t in s.map.traffic_lights) and all(len(s.agents) for s in real_scenes)
    for scene in real_scenes:
        pool = planner.propose(scene)
        trajs = np.asarray(pool.trajectories, np.float32).astype(np.float64)
        previous = simulate(ExactContext.build(scene), trajs[:1])[0]  # some previous deployed states
        garbage = _garbage_future(scene, rng)
        out = []
        for s in (scene, garbage):
            ctx = ExactContext.build(s)
            out.append(exact_components(ctx, simulate(ctx, trajs), previous))
        np.testing.assert_array_equal(out[0], out[1])
        assert np.isfinite(out[0][:, [COL[k] for k in EXACT_COMPONENTS]]).all()
        assert np.isnan(out[0][:, [COL[k] for k in ("NC", "TLC", "TTC")]]).all()
        a, b = labeling.label(scene, trajs), labeling.label(garbage, trajs)
        labels_changed += not np.array_equal(a.subscores()[:, :8], b.subscores()[:, :8])
    assert labels_changed >= len(real_scenes) // 2  # the garbage is real: what reads the future sees it


def test_t0_view_keeps_only_what_is_known_at_t0(real_scenes):
    scene = real_scenes[-1]
    view = t0_view(scene)
    assert view.human_trajectory is None
    assert all((t.red == t.red[0]).all() for t in view.map.traffic_lights)
    present = scene.agents.valid[:, 0]
    assert len(view.agents) == int(present.sum()) and view.agents.valid.all()
    np.testing.assert_array_equal(view.agents.states[:, 0], scene.agents.states[present, 0])
    t = 0.1 * np.arange(SIM_STEPS)  # constant velocity from t0
    s0 = view.agents.states[:, 0]
    np.testing.assert_allclose(view.agents.states[..., 0], s0[:, None, 0] + s0[:, None, 3] * t)
    np.testing.assert_allclose(view.agents.states[..., 1], s0[:, None, 1] + s0[:, None, 4] * t)


def test_t0_view_is_assembled_as_a_validated_scene(real_scenes):
    """The view is put together from the validated scene's own parts without validating its map again:
    validating it in full gives the same scene (same checksum), and a forecast that leaves the physical
    bounds is refused as ``Scene`` validation refuses it."""
    for scene in real_scenes:
        view = t0_view(scene)
        validated = dataclasses.replace(view)  # Scene.__post_init__: every field checked again
        assert scene_sha256(view) == scene_sha256(validated)
        assert view.map.polygons is scene.map.polygons and view.ego is scene.ego
    scene = real_scenes[0]
    ag = scene.agents
    states = ag.states.copy()
    i = int(np.flatnonzero(ag.valid[:, 0])[0])
    states[i, 0, :2] = (1990.0, 0.0)  # at t0 within the 2 km bound, 4 s later beyond it
    states[i, 0, 3:] = (10.0, 0.0)
    far = dataclasses.replace(scene, agents=dataclasses.replace(ag, states=states))
    with pytest.raises(SceneValidationError, match="agents.states"):
        t0_view(far)


def test_exact_map_components_are_the_unfiltered_labels(real_scenes, planner):
    """DAC, DDC, LK, HC never read another agent: they equal the metric's unfiltered labels on every scene.
    EP equals the label wherever the candidate passes its gates and the reference plans the same on the t0
    view (always so in a scene without agents and lights)."""
    for scene in real_scenes:
        trajs = np.asarray(planner.propose(scene).trajectories, np.float32).astype(np.float64)
        lab = labeling.label(SceneContext.build(scene), trajs)
        ctx = ExactContext.build(scene)
        ex = exact_components(ctx, simulate(ctx, trajs))
        for k in ("DAC", "DDC", "LK", "HC"):
            np.testing.assert_array_equal(ex[:, COL[k]], lab.unfiltered[k], err_msg=f"{scene.token} {k}")
        assert np.isnan(ex[:, COL["EC"]]).all()  # no previous frame given
        alone = dataclasses.replace(scene, agents=AgentTracks.empty(),
                                    map=dataclasses.replace(scene.map, traffic_lights=()))
        lab = labeling.label(SceneContext.build(alone), trajs)
        ctx = ExactContext.build(alone)
        ex = exact_components(ctx, simulate(ctx, trajs))
        passes = lab.unfiltered["NC"] * lab.unfiltered["TLC"] > 0
        np.testing.assert_allclose(ex[passes, COL["EP"]], lab.unfiltered["EP"][passes], atol=1e-12)


def test_exact_components_are_named_and_checked():
    assert check_exact(["EC", "DAC"]) == ("DAC", "EC")  # SUBSCORES order
    assert set(T0_COMPONENTS) | {"EC"} == set(EXACT_COMPONENTS)
    for bad in ("NC", "TTC", "TLC", "XX"):
        with pytest.raises(ValueError, match="decidable at t0"):
            check_exact([bad])


# ------------------------------------------------------------------------------------------ memory

def _scene(scene, token, previous, log, t_us):
    return dataclasses.replace(scene, token=token, previous_token=previous, log_name=log, timestamp_us=t_us)


def test_memory_reset_rules(real_scenes):
    """Item 1: the previous pick is handed out to its successor only; every other case says why."""
    base = real_scenes[0]
    states = np.zeros((41, 11))
    mem = SelectionMemory()
    a = _scene(base, "a", "", "log1", 1_000_000)
    assert mem.previous_for(a) == (None, "first")
    mem.remember(a, 3, states)
    b = _scene(base, "b", "a", "log1", 1_500_000)
    prev, outcome = mem.previous_for(b)
    assert outcome == "used" and prev.token == "a" and prev.index == 3 and mem.outcome == "used"
    mem.remember(b, 1, states)
    # a gap: the scene's predecessor is not the last pick's scene (a frame was lost)
    assert mem.previous_for(_scene(base, "d", "c", "log1", 2_500_000)) == (None, "gap")
    assert mem.previous_for(_scene(base, "x", "", "log1", 2_000_000)) == (None, "gap")  # no predecessor at all
    # a time jump: the right token, but not 0 < dt <= 0.55 s later
    assert mem.previous_for(_scene(base, "c", "b", "log1", 2_100_000)) == (None, "time jump")
    assert mem.previous_for(_scene(base, "c", "b", "log1", 1_500_000)) == (None, "time jump")
    assert mem.previous_for(_scene(base, "c", "b", "log1", 2_050_000))[1] == "used"  # 0.55 s: still in
    # a log change drops the slot: coming back to log1 starts afresh
    assert mem.previous_for(_scene(base, "q", "b", "log2", 2_000_000)) == (None, "log change")
    assert mem.last is None
    assert mem.previous_for(_scene(base, "c", "b", "log1", 2_000_000)) == (None, "first")


# ------------------------------------------------------------------------------------------ live == offline

@pytest.fixture(scope="module")
def nuscenes_data(tmp_path_factory):
    out = tmp_path_factory.mktemp("ds") / "dd20_nuscenes"
    build_dataset([NUSCENES], "dd20", out, design="none", max_scenes=40, progress=False)
    return load_dataset(out)


def test_live_scorer_with_memory_picks_what_eval_deploys(nuscenes_data, planner):
    """PoolScorer.select(pool, scene, memory), scene by scene in time order (scorer_node's computation),
    == evaluate.deploy on the dataset (navscore eval's), with EC exact against the scorer's own previous
    pick; the dataset's pool_exact is what the runtime computes for the same pool."""
    data = nuscenes_data
    scorer = PoolScorer.shipped("dd20")  # the default: exact components and a switch margin
    assert scorer.exact == EXACT_COMPONENTS and scorer.switch_margin > 0
    scenes = {s.token: s for s in itertools.islice(read_scenes(NUSCENES), 60)}
    memory = SelectionMemory()
    picks, outcomes = [], []
    for s, token in enumerate(data.token):
        scene = scenes[str(token)]
        pool = planner.propose(scene)
        ctx = ExactContext.build(scene)
        np.testing.assert_array_equal(
            np.float32(exact_components(ctx, simulate(ctx, data.pool_traj[s].astype(np.float64)))),
            data.pool_exact[s])
        picks.append(scorer.select(pool, scene, memory).index)
        outcomes.append(memory.outcome)
    assert outcomes.count("used") >= len(outcomes) - 3 and outcomes[0] == "first"
    assert "log change" in outcomes  # 40 scenes span two logs
    dep = deploy(scorer_predictions(scorer.model, data), data, scorer.composition, EXACT_COMPONENTS,
                 scorer.switch_margin)
    assert picks == dep.picks.tolist()
    # the margin kept the own pick somewhere the argmax would have left it, and only where the best composed
    # score is at most the margin above the own pick's
    rows = np.arange(len(dep.picks))
    own = data.pool_planner_scores.argmax(1)
    kept = dep.picks != dep.composed.argmax(1)
    assert kept.any() and (dep.picks[kept] == own[kept]).all()
    assert (dep.composed.max(1)[kept] - dep.composed[rows, own][kept] <= scorer.switch_margin).all()
    # the previous pick each EC saw is the deployment's own pick of the previous scene
    has = data.previous >= 0
    np.testing.assert_array_equal(dep.previous[has], dep.picks[data.previous[has]])
    assert (dep.previous[~has] == -1).all()


def test_deploy_uses_the_own_previous_pick_for_ec(nuscenes_data):
    """The realised EC of a deployment is EC against its own previous pick; with exact EC the composed
    scores are the ones its picks were chosen by."""
    data = nuscenes_data
    rng = np.random.default_rng(0)
    pred = rng.uniform(0.5, 1.0, data.pool_labels.shape)
    ev = evaluate(data, pred, "epdms", EXACT_COMPONENTS)
    dep = deploy(pred, data, "epdms", EXACT_COMPONENTS)
    np.testing.assert_array_equal(ev.scorer.picks, dep.picks)
    s = np.flatnonzero(data.previous >= 0)
    ec = data.pool_ec_pairs[s, dep.picks[s], dep.picks[data.previous[s]]]
    np.testing.assert_array_equal(ev.scorer.components[s, COL["EC"]], ec)
    np.testing.assert_array_equal(dep.composed.argmax(1), dep.picks)
    # the same predictions without exact components pick otherwise somewhere (the exact columns matter)
    assert (deploy(pred, data).picks != dep.picks).any()


def test_a_scorer_with_exact_components_needs_the_scene(real_scenes, planner):
    scorer = PoolScorer.load(shipped_scorer("dd20", "design"), exact=("DAC", "EC"))
    assert scorer.needs_scene and scorer.exact == ("DAC", "EC")
    pool = planner.propose(real_scenes[0])
    with pytest.raises(ScorerInputError, match="needs the pool's scene") as err:
        scorer.select(pool)
    assert err.value.reason == "no scene"
    with pytest.raises(ScorerInputError, match="not for scene") as err:
        scorer.select(pool, real_scenes[1])
    assert err.value.reason == "scene mismatch"
    sel = scorer.select(pool, real_scenes[0], SelectionMemory())
    assert np.isfinite(sel.predictions).all() and sel.index == int(np.argmax(sel.scores))


def test_keep_own_leaves_the_planner_only_for_a_clear_gain():
    from navscore_ros.core.scorer.compose import keep_own

    composed = np.array([[0.50, 0.55, 0.70], [0.50, 0.58, 0.40], [np.nan, 0.90, 0.10]])
    picks, own = np.array([2, 1, 1]), np.array([0, 0, 2])
    np.testing.assert_array_equal(keep_own(picks, composed, own, 0.0), picks)  # 0: the argmax
    np.testing.assert_array_equal(keep_own(picks, composed, own, 0.1), [2, 0, 1])  # gains 0.20, 0.08, 0.80
    np.testing.assert_array_equal(keep_own(picks, composed, own, 0.2), [0, 0, 1])  # exactly the margin: kept
