"""The inference engines (core/inference.py, core/scorer/engine.py, core/planners/engine.py).

On the CPU the runtime runs every checkpoint's network on ONNX Runtime, exported from the checkpoint and
cached under its sha256; torch stays for training and CUDA. Here, for every shipped checkpoint on every
window of the shipped bags:

- the planners' pools (dd20, mf8) on ONNX Runtime against torch eager's: the context tokens (what a scorer
  reads) within 1e-5; trajectories under the float contract (``bags/diff.FLOAT_CONTRACT``: 1e-5 + 1e-5 * |x|,
  what "the same numbers on other kernels" means here: torch's own float32 trajectories are up to 3e-5 m from
  float64's, so 1e-5 m absolute is below what float32 resolves); the planner scores within SCORE_TOLERANCE
  (2e-5 measured on dd20: its confidence logits are large, and ONNX Runtime's matrix products round about
  2.5x as far from float64 as torch's); the same own pick, shapes, order and padding;
- the six scorers' predictions on the runtime's pools agree with torch eager within 1e-5, and the pick
  (compose + argmax + switch margin, exact components and EC memory for the defaults: ``PoolScorer.choose``)
  is the same; a pick that differs must be a near-tie (its decision within NEAR_TIE under either engine)
  and is reported as a warning;

and the cache: exported once, read back, keyed by the checkpoint's sha256, rebuilt when corrupt, foreign or
wrong, written whole by concurrent processes, never inside the checkout.
"""

from __future__ import annotations

import os
import pickle
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch

from navscore_ros.core import inference
from navscore_ros.core.data.bags import FLOAT_CONTRACT, read_scenes
from navscore_ros.core.planners import load_planner
from navscore_ros.core.planners.engine import onnx_scene_network
from navscore_ros.core.planners.features import featurize
from navscore_ros.core.scorer.engine import onnx_pool_network, pool_network
from navscore_ros.core.scorer.exact import ExactContext
from navscore_ros.core.scorer.memory import SelectionMemory
from navscore_ros.core.scorer.model import Scorer, ScorerConfig, load_scorer, save_scorer
from navscore_ros.core.scorer.runtime import PoolScorer, own_pick, predict_pool, prepare_inputs, shipped_scorer
from tests.rosutil import REPO

BAGS = ("sample_tiny", "procedural_test", "nuscenes_mini")
PLANNERS = ("dd20", "mf8")
VARIANTS = ("default", "plain", "design")
TOLERANCE = 1e-5  # scorer predictions and planner context tokens: max |onnx - torch|
SCORE_TOLERANCE = 3e-5  # planner scores (softmax of the confidence logits): max |onnx - torch|, 1.9e-5 measured
NEAR_TIE = 1e-5  # a pick may differ only where its decision is this close under either engine


@pytest.fixture(scope="module", autouse=True)
def one_thread():
    """torch on one thread, as the nodes run it (ONNX Runtime sessions are one-thread)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="module")
def windows() -> list:
    """Every window of the shipped bags, bag by bag in time order."""
    return [scene for bag in BAGS for scene in read_scenes(REPO / "bags" / bag)]


@pytest.fixture(scope="module")
def runtime_pools(windows) -> dict:
    """{planner: (the runtime's pools (ONNX Runtime), torch eager's (trajectories, scores, context))}."""
    out = {}
    for profile in PLANNERS:
        pools = load_planner(None, profile, "cpu", engine="onnx").propose_batch(windows)
        planner = load_planner(None, profile, "cpu", engine="torch")
        out[profile] = pools, planner.infer(featurize(windows, planner.cfg.features), [s.token for s in windows])
    return out


def within_contract(a: np.ndarray, b: np.ndarray) -> bool:
    return bool(np.all(np.abs(a - b) <= FLOAT_CONTRACT.atol + FLOAT_CONTRACT.rtol * np.maximum(np.abs(a), np.abs(b))))


@pytest.mark.slow
@pytest.mark.parametrize("profile", PLANNERS)
def test_shipped_planners_pools_agree_with_torch_on_every_window(profile, windows, runtime_pools):
    pools, (traj, scores, context) = runtime_pools[profile]
    assert len(pools) == len(windows) == len(traj)
    assert [p.scene_token for p in pools] == [s.token for s in windows]
    got_traj = np.stack([p.trajectories for p in pools])
    got_scores = np.stack([p.planner_scores for p in pools])
    got_context = np.stack([p.context for p in pools])
    assert got_traj.shape == traj.shape and got_scores.shape == scores.shape and got_context.shape == context.shape
    assert got_traj.dtype == traj.dtype and got_context.dtype == context.dtype
    assert within_contract(got_traj, traj), np.abs(got_traj - traj).max()
    assert np.abs(got_scores - scores).max() <= SCORE_TOLERANCE
    assert np.abs(got_context - context).max() <= TOLERANCE
    np.testing.assert_array_equal(got_context == 0, context == 0)  # the same padded token slots, exactly zero
    # the pools' own picks are the same
    assert [own_pick(p.planner_scores) for p in pools] == [own_pick(s) for s in scores]


def _decision_margin(scores: np.ndarray, own: int, margin: float) -> float:
    """How far a pick is from flipping: the gap between the best and second-best composed scores, and with a
    switch margin also how far the best's lead over the own pick is from the margin."""
    top = np.sort(scores)[::-1]
    gaps = [top[0] - top[1]] if len(top) > 1 else [np.inf]
    if margin > 0:
        gaps.append(abs(scores.max() - scores[own] - margin))
    return float(min(gaps))


@pytest.mark.slow
def test_shipped_scorers_agree_with_torch_and_pick_alike_on_every_window(windows, runtime_pools):
    """Every window of the shipped bags, each planner's runtime pools, its three shipped scorers (the defaults
    with their exact components and EC memory, as scorer_node runs them); the memory follows the runtime's
    (ONNX Runtime's) picks, and torch's pick is composed with the same exact components and memory."""
    scorers = {(p, v): PoolScorer.load(shipped_scorer(p, v), p) for p in PLANNERS for v in VARIANTS}
    memories = {key: SelectionMemory() for key, s in scorers.items() if s.needs_scene}
    worst = {key: 0.0 for key in scorers}
    differing, near_ties = [], []
    for w, scene in enumerate(windows):
        context = ExactContext.build(scene) if memories else None  # the scene's, shared by both planners
        for (planner, variant), scorer in scorers.items():
            pool = runtime_pools[planner][0][w]
            onnx = predict_pool(scorer.model, pool.trajectories, pool.context, engine="onnx")
            eager = predict_pool(scorer.model, pool.trajectories, pool.context, engine="torch")
            worst[planner, variant] = max(worst[planner, variant], float(np.abs(onnx - eager).max()))
            memory = memories.get((planner, variant))
            part = scorer.exact_part(pool, scene, memory, context) if scorer.needs_scene else None
            (i_onnx, s_onnx, _), (i_torch, s_torch, _) = (scorer.choose(pool, pred, part) for pred in (onnx, eager))
            if memory is not None:
                memory.remember(scene, i_onnx, part.states[i_onnx])
            if i_onnx != i_torch:
                own = own_pick(pool.planner_scores)
                gap = min(_decision_margin(s, own, scorer.switch_margin) for s in (s_onnx, s_torch))
                (near_ties if gap <= NEAR_TIE else differing).append(
                    f"{planner}_{variant} {scene.token}: onnx picks {i_onnx}, torch {i_torch}, decision margin {gap:.2e}")
    for line in near_ties:
        warnings.warn(f"near-tie: {line}", stacklevel=1)
    assert not differing, differing
    assert max(worst.values()) <= TOLERANCE, worst


# --- the cache -------------------------------------------------------------------------------------------

TINY = ScorerConfig(context_dim=16, width=8, heads=2, ffn=16, layers=1)


def tiny_checkpoint(path: Path, seed: int = 0, meta: dict | None = None) -> Path:
    torch.manual_seed(seed)
    model = Scorer(TINY)
    model.set_normalisation(np.arange(24) * 0.1, np.full(24, 2.0))
    save_scorer(path, model, TINY, meta or {})
    return path


@pytest.fixture
def cache(tmp_path, monkeypatch) -> Path:
    monkeypatch.setenv("NAVSCORE_CACHE", str(tmp_path / "cache"))
    return tmp_path / "cache" / "onnx"


def entry(kind: str, sha: str) -> str:
    return f"{kind}-{sha}-g{inference.GRAPH_VERSION}.onnx"


def test_a_graph_is_exported_once_and_then_read_from_the_cache(tmp_path, cache):
    ckpt = tiny_checkpoint(tmp_path / "s.pt")
    sha = inference.file_sha256(ckpt)
    model = load_scorer(ckpt)[0]
    assert model.checkpoint_sha256 == sha
    _, first = onnx_pool_network(model, sha)
    assert first.exported and first.path == cache / entry("scorer", sha)
    before = (first.path.read_bytes(), first.path.stat().st_mtime_ns)
    _, again = onnx_pool_network(load_scorer(ckpt)[0], sha)
    assert not again.exported and again.path == first.path
    assert (first.path.read_bytes(), first.path.stat().st_mtime_ns) == before
    assert sorted(p.name for p in cache.iterdir()) == [entry("scorer", sha)]  # no temporary file left
    # a planner's entry is named by its profile and checkpoint
    planner = load_planner(None, "mf8", "cpu", engine="torch")
    _, graph = onnx_scene_network(planner.model, planner.checkpoint_sha256)
    assert graph.path.name == entry("planner-mf8", inference.file_sha256(REPO / "checkpoints/planners/mf8.pt"))


def test_the_cache_key_is_the_checkpoint_hash(tmp_path, cache):
    a = tiny_checkpoint(tmp_path / "a.pt")
    b = tiny_checkpoint(tmp_path / "b.pt", meta={"note": "same weights, other file"})
    c = tiny_checkpoint(tmp_path / "c.pt", seed=1)
    shas = [inference.file_sha256(p) for p in (a, b, c)]
    assert len(set(shas)) == 3
    traj = np.random.default_rng(0).standard_normal((5, 8, 3)).astype(np.float32)
    ctx = np.random.default_rng(1).standard_normal((7, 16)).astype(np.float32)
    out = [predict_pool(load_scorer(p)[0], traj, ctx, engine="onnx") for p in (a, b, c)]
    assert sorted(p.name for p in cache.iterdir()) == sorted(entry("scorer", s) for s in shas)
    np.testing.assert_array_equal(out[0], out[1])  # same weights, same graph
    assert np.abs(out[0] - out[2]).max() > 1e-3


def test_a_corrupt_foreign_or_wrong_cache_entry_is_exported_again(tmp_path, cache):
    a, b = tiny_checkpoint(tmp_path / "a.pt"), tiny_checkpoint(tmp_path / "b.pt", seed=1)
    sha_a, sha_b = inference.file_sha256(a), inference.file_sha256(b)
    model_a, model_b = load_scorer(a)[0], load_scorer(b)[0]
    _, good = onnx_pool_network(model_a, sha_a)
    whole = good.path.read_bytes()
    onnx_pool_network(model_b, sha_b)
    wrong_weights = tmp_path / "wrong.onnx"  # b's weights under a's name and metadata
    from navscore_ros.core.scorer.engine import PoolGraph
    inference.export_onnx(PoolGraph(model_b), (torch.zeros(3, 8, 3), torch.zeros(4, 16)), wrong_weights,
                          ["trajectories", "context"], ["probabilities"],
                          {"trajectories": {0: "n"}, "context": {0: "t"}, "probabilities": {0: "n"}},
                          inference.graph_metadata("scorer", sha_a))
    damages = {"garbage": b"not an onnx file", "truncated": whole[: len(whole) // 2],
               "another checkpoint's graph": (cache / entry("scorer", sha_b)).read_bytes(),
               "the right name and metadata, other weights": wrong_weights.read_bytes()}
    for what, data in damages.items():
        good.path.write_bytes(data)
        _, graph = onnx_pool_network(model_a, sha_a)
        assert graph.exported, what
        assert good.path.read_bytes() == whole, what  # exported again, byte for byte the same graph


def test_concurrent_processes_exporting_one_entry_leave_one_whole_file(tmp_path, cache):
    ckpt = tiny_checkpoint(tmp_path / "s.pt")
    code = ("import sys; from navscore_ros.core.scorer.model import load_scorer; "
            "from navscore_ros.core.scorer.engine import onnx_pool_network; "
            "m = load_scorer(sys.argv[1])[0]; print(onnx_pool_network(m, m.checkpoint_sha256)[1].path)")
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    procs = [subprocess.Popen([sys.executable, "-c", code, str(ckpt)], cwd=REPO, env=env, stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for _ in range(2)]
    results = [p.communicate(timeout=300) for p in procs]
    assert all(p.returncode == 0 for p in procs), [err[-1500:] for _, err in results]
    name = entry("scorer", inference.file_sha256(ckpt))
    assert {Path(out.strip().splitlines()[-1]).name for out, _ in results} == {name}
    assert sorted(p.name for p in cache.iterdir()) == [name]
    _, graph = onnx_pool_network(load_scorer(ckpt)[0], inference.file_sha256(ckpt))
    assert not graph.exported  # the file one of them left loads and agrees with torch


def test_a_failed_export_leaves_no_file(tmp_path, cache, monkeypatch):
    from navscore_ros.core.scorer import engine

    def broken(module, args, path, *rest, **kw):
        Path(path).write_bytes(b"half a graph")
        raise RuntimeError("exporter failed")

    monkeypatch.setattr(engine, "export_onnx", broken)
    model = load_scorer(tiny_checkpoint(tmp_path / "s.pt"))[0]
    with pytest.raises(RuntimeError, match="exporter failed"):
        onnx_pool_network(model, model.checkpoint_sha256)
    assert not cache.exists() or list(cache.iterdir()) == []  # nothing written: the export goes to a scratch dir


def test_the_cache_lives_outside_the_checkout(monkeypatch, tmp_path):
    monkeypatch.setenv("NAVSCORE_CACHE", str(tmp_path))
    assert inference.cache_dir() == tmp_path / "onnx"
    monkeypatch.delenv("NAVSCORE_CACHE")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert inference.cache_dir() == tmp_path / "xdg" / "navscore_ros" / "onnx"
    monkeypatch.delenv("XDG_CACHE_HOME")
    assert inference.cache_dir() == Path.home() / ".cache" / "navscore_ros" / "onnx"
    tracked = subprocess.run(["git", "ls-files", "*.onnx"], cwd=REPO, capture_output=True, text=True, check=True)
    assert tracked.stdout == ""  # graphs are exported from checkpoints, never committed


# --- choosing the engine ---------------------------------------------------------------------------------

def test_engine_choice(monkeypatch):
    monkeypatch.delenv(inference.ENGINE_ENV, raising=False)
    assert inference.choose_engine(None, "cpu") == inference.choose_engine("auto", "cpu") == "onnx"
    assert inference.choose_engine("auto", "cpu", from_checkpoint=False) == "torch"
    assert inference.choose_engine("auto", "cuda") == inference.choose_engine("torch", "cpu") == "torch"
    with pytest.raises(ValueError, match="runs on the CPU"):
        inference.choose_engine("onnx", "cuda")
    with pytest.raises(ValueError, match="expected one of auto, torch, onnx"):
        inference.choose_engine("tensorrt", "cpu")
    monkeypatch.setenv(inference.ENGINE_ENV, "torch")
    assert inference.choose_engine(None, "cpu") == "torch" and inference.choose_engine("onnx", "cpu") == "onnx"


def test_the_torch_engine_is_the_models_own_forward_and_auto_is_onnx_for_a_checkpoint(monkeypatch):
    monkeypatch.delenv(inference.ENGINE_ENV, raising=False)
    planner = load_planner(None, "dd20", "cpu")
    pool = planner.propose(next(iter(read_scenes(REPO / "bags" / "sample_tiny"))))
    scorer, eager = PoolScorer.shipped("dd20", exact=()), PoolScorer.shipped("dd20", exact=(), engine="torch")
    traj, ctx = prepare_inputs(pool.trajectories, pool.context)
    with torch.inference_mode():
        t, c = torch.from_numpy(traj)[None], torch.from_numpy(ctx)[None]
        own = eager.model.probabilities(t, torch.ones(t.shape[:2], dtype=torch.bool), c, (c != 0).any(-1))
    np.testing.assert_array_equal(eager.predict(pool), own[0].double().numpy())
    assert np.abs(scorer.predict(pool) - eager.predict(pool)).max() <= TOLERANCE
    assert [k[0] for k in scorer.model.runtime_cache] == ["onnx"] and [k[0] for k in planner._networks] == ["onnx"]


def test_a_network_not_from_a_checkpoint_runs_torch_and_can_still_be_exported(tmp_path, cache, monkeypatch):
    """A model built in memory, or a loaded one whose weights changed since (training), is no checkpoint's:
    "auto" runs torch; an explicit "onnx" exports it in memory, without caching."""
    monkeypatch.delenv(inference.ENGINE_ENV, raising=False)
    model = load_scorer(tiny_checkpoint(tmp_path / "s.pt"))[0]
    assert model.checkpoint_sha256 is not None
    with torch.no_grad():
        model.head.fc2.bias.add_(0.5)  # an optimiser step
    assert model.checkpoint_sha256 is None
    traj = np.random.default_rng(0).standard_normal((4, 8, 3)).astype(np.float32)
    ctx = np.random.default_rng(1).standard_normal((6, 16)).astype(np.float32)
    auto = predict_pool(model, traj, ctx)
    assert [k[0] for k in model.runtime_cache] == ["torch"]
    np.testing.assert_array_equal(auto, predict_pool(model, traj, ctx, engine="torch"))
    assert np.abs(predict_pool(model, traj, ctx, engine="onnx") - auto).max() <= TOLERANCE
    assert not cache.exists() or list(cache.iterdir()) == []


def test_loaded_scorers_and_planners_pickle_without_their_sessions():
    scorer = PoolScorer.shipped("mf8", exact=())
    planner = load_planner(None, "mf8", "cpu")
    scene = next(iter(read_scenes(REPO / "bags" / "sample_tiny")))
    pool = planner.propose(scene)
    planner2, scorer2 = pickle.loads(pickle.dumps((planner, scorer)))
    assert planner2.checkpoint_sha256 == planner.checkpoint_sha256 is not None
    assert scorer2.model.checkpoint_sha256 == scorer.model.checkpoint_sha256 is not None
    pool2 = planner2.propose(scene)
    np.testing.assert_array_equal(pool2.trajectories, pool.trajectories)
    np.testing.assert_array_equal(scorer2.predict(pool2), scorer.predict(pool))


def test_pool_network_is_built_once_per_engine():
    model = load_scorer(shipped_scorer("dd20", "plain"))[0]
    assert pool_network(model, "cpu", "onnx") is pool_network(model, "cpu", "onnx")
    assert pool_network(model, "cpu", "torch") is pool_network(model, "cpu", "torch")
    assert {k[0] for k in model.runtime_cache} == {"onnx", "torch"}


def test_bench_scorer_prints_the_runtime_engine_beside_torch(capsys):
    import json

    from navscore_ros.cli import main

    assert main(["bench", "scorer", "--configs", "none", "--select-planner", "none", "--engine-planners", "mf8",
                 "--engine-variants", "plain", "--engine-scenes", "2", "--seconds", "0.05"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    last = json.loads(lines[-1])
    onnx, eager = last["engine_mf8_plain_onnx_p50_ms"], last["engine_mf8_plain_torch_p50_ms"]
    assert onnx > 0 and eager > 0 and last["engine_mf8_plain_onnx_speedup"] == pytest.approx(eager / onnx, abs=0.01)
    assert lines[0].startswith("engines mf8_plain, pool of 8") and "onnx p50" in lines[0] and "torch p50" in lines[0]
