"""Micro-benchmarks of the scorer: single-pool inference latency, training throughput, eager baseline.

``bench_scorer`` times the grouped :class:`~navscore_ros.core.scorer.model.Scorer` (randomly initialised;
timings do not depend on the weights): one scene x ``pool`` candidates on ONE thread, as a deployed
scorer runs beside the planner, and AdamW steps of :func:`scorer_loss` on ``train_threads`` threads.
``bench_eager_reference`` times the same architecture written as nine separate eager networks
(``nn.TransformerDecoder`` + MLPs, called in a Python loop): the baseline that motivates the grouped form.
Absolute numbers depend on the machine; compare the two in the same process (ratios).
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np
import torch
from torch import nn

from navscore_ros.core.inference import TORCH_COMPILERS, torch_compiled
from navscore_ros.core.metric.config import SUBSCORES
from navscore_ros.core.scorer.loss import EP_INDEX, scorer_loss
from navscore_ros.core.scorer.model import POSES, TRAJ_DIM, Scorer, ScorerConfig
from navscore_ros.foundation.compute import cpu_threads

WARMUP_CALLS = 10  # inference calls before timing
WARMUP_STEPS = 2  # training steps before timing (allocator, AdamW state)


def _time_calls(fn: Callable[[], object], seconds: float, warmup: int = WARMUP_CALLS,
                min_calls: int = 5) -> np.ndarray:
    """Per-call wall times (s) of ``fn`` after ``warmup`` calls, repeated for ``seconds`` (>= min_calls)."""
    for _ in range(warmup):
        fn()
    times: list[float] = []
    end = time.perf_counter() + seconds
    while len(times) < min_calls or time.perf_counter() < end:
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return np.asarray(times)


def _pool_inputs(cfg: ScorerConfig, scenes: int, pool: int, tokens: int, gen: torch.Generator):
    traj = torch.randn(scenes, pool, POSES, 3, generator=gen) * 5.0
    context = torch.randn(scenes, tokens, cfg.context_dim, generator=gen)
    return (traj, torch.ones(scenes, pool, dtype=torch.bool), context, torch.ones(scenes, tokens, dtype=torch.bool))


def _with_threads(threads: int, fn: Callable[[], object]):
    """``fn()`` with torch and the BLAS / OpenMP pools on ``threads`` threads (as the nodes run)."""
    with cpu_threads(threads):
        return fn()


def _latency_ms(model: nn.Module, inputs: tuple, seconds: float) -> np.ndarray:
    """Per-call single-thread inference times (ms) of model(*inputs)."""
    model.eval()

    def run() -> np.ndarray:
        with torch.inference_mode():
            return _time_calls(lambda: model(*inputs), seconds) * 1e3

    return _with_threads(1, run)


def _train_rows_per_s(model: Scorer, cfg: ScorerConfig, scenes: int, rows: int, tokens: int, threads: int,
                      seconds: float, gen: torch.Generator) -> float:
    batches = []
    for _ in range(4):  # a few pre-made random batches: data generation is not timed
        inputs = _pool_inputs(cfg, scenes, rows, tokens, gen)
        labels = (torch.rand(scenes, rows, len(SUBSCORES), generator=gen) < 0.8).float()
        labels[..., EP_INDEX] = torch.rand(scenes, rows, generator=gen)
        batches.append((inputs, labels))
    opt = torch.optim.AdamW(model.parameters(), lr=1e-4)
    model.train()
    step = [0]

    def train_step() -> None:
        inputs, labels = batches[step[0] % len(batches)]
        step[0] += 1
        total, _ = scorer_loss(model(*inputs), labels, inputs[1])
        opt.zero_grad(set_to_none=True)
        total.backward()
        opt.step()

    times = _with_threads(threads, lambda: _time_calls(train_step, seconds, WARMUP_STEPS, min_calls=2))
    return scenes * rows * len(times) / float(times.sum())


def bench_scorer(cfg: ScorerConfig, pool: int = 20, tokens: int = 42, seconds: float = 3.0,
                 train_batch_scenes: int = 32, train_rows_per_scene: int = 36, train_threads: int = 2,
                 seed: int = 0) -> dict:
    """Latency p50/p99 (ms, one thread, one pool) and training rows/s of a randomly initialised scorer."""
    torch.manual_seed(seed)
    gen = torch.Generator().manual_seed(seed)
    model = Scorer(cfg)
    lat = _latency_ms(model, _pool_inputs(cfg, 1, pool, tokens, gen), seconds)
    rows_per_s = _train_rows_per_s(model, cfg, train_batch_scenes, train_rows_per_scene, tokens, train_threads,
                                   seconds, gen)
    return {"p50_ms": float(np.percentile(lat, 50)), "p99_ms": float(np.percentile(lat, 99)),
            "train_rows_per_s": float(rows_per_s), "parameters": model.num_parameters(), "width": cfg.width,
            "ffn": cfg.ffn, "layers": cfg.layers, "context_dim": cfg.context_dim, "pool": pool, "tokens": tokens}


def bench_select(planner: str, bags: dict[str, str], scenes: int = 30, repeats: int = 3) -> dict:
    """The whole pick of the shipped default scorer of ``planner`` on real pools, on ONE thread, split in
    its parts: the network (``PoolScorer.predict``), the exact components (``exact.ExactContext.build`` +
    simulation + ``exact_components``), the scene's preparation alone (``runtime.prepare_scene``: checksum +
    ExactContext, what ``scorer_node`` does when the scene arrives), the whole ``select`` (network + exact
    components + memory) and ``select`` of the prepared scene (what ``scorer_node`` does when the pool
    arrives: its in-node latency), in the same process. ``bags``: {name: scene bag}; the first ``scenes`` scenes of each, in time order, each
    timed ``repeats`` times (the median kept). Returns {name: {part: {p50_ms, p99_ms}}, "pool": N}."""
    import copy
    import itertools

    from navscore_ros.core.data.bags import read_scenes
    from navscore_ros.core.planners import load_planner
    from navscore_ros.core.scorer.exact import ExactContext, exact_components, simulate
    from navscore_ros.core.scorer.memory import SelectionMemory
    from navscore_ros.core.scorer.runtime import PoolScorer, prepare_inputs, prepare_scene

    plan, scorer = load_planner(None, planner, "cpu"), PoolScorer.shipped(planner)

    def timed(fn) -> float:
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            fn()
            times.append(time.perf_counter() - t0)
        return float(np.median(times)) * 1e3

    def run() -> dict:
        out: dict = {"pool": plan.num_proposals, "exact": list(scorer.exact), "scorer": scorer.checkpoint_id}
        for name, bag in bags.items():
            items = [(sc, plan.propose(sc)) for sc in itertools.islice(read_scenes(bag), scenes)]
            scorer.select(items[0][1], items[0][0])  # warm-up
            parts: dict[str, list[float]] = {"network": [], "exact": [], "prepare": [], "select": [],
                                             "prepared select": []}
            memory = SelectionMemory()
            for sc, pool in items:
                parts["network"].append(timed(lambda: scorer.predict(pool)))  # noqa: B023
                traj = prepare_inputs(pool.trajectories, pool.context)[0]

                def exact_only() -> None:
                    ctx = ExactContext.build(sc)  # noqa: B023
                    exact_components(ctx, simulate(ctx, traj))  # noqa: B023

                parts["exact"].append(timed(exact_only))
                # the whole pick, each repeat on a copy of the memory as it stands at this scene; then the
                # deployment's own memory advances by this scene's pick
                parts["select"].append(timed(lambda: scorer.select(pool, sc, copy.copy(memory))))  # noqa: B023
                parts["prepare"].append(timed(lambda: prepare_scene(sc)))  # noqa: B023
                ready = prepare_scene(sc)
                parts["prepared select"].append(timed(lambda: scorer.select(pool, ready, copy.copy(memory))))  # noqa: B023
                scorer.select(pool, ready, memory)
            out[name] = {k: {"p50_ms": float(np.percentile(v, 50)), "p99_ms": float(np.percentile(v, 99))}
                         for k, v in parts.items()}
        return out

    return _with_threads(1, run)


# ----------------------------------------------------------------------------------------------------------
# inference engines of the shipped checkpoints: the runtime's (ONNX Runtime) beside torch's


#: Engines ``bench_engines`` can time: the runtime's choices (core/inference.py) and, for comparison,
#: torch's own compilers on the same export-friendly forward (``engine.PoolGraph``) and ONNX Runtime with
#: its "all" optimisation level.
BENCH_ENGINES = ("onnx", "torch", *TORCH_COMPILERS, "onnx-all")


def bench_network(model: Scorer, engine: str):
    """(network, seconds to build it) of ``engine`` in :data:`BENCH_ENGINES` for one shipped ``model``:
    onnx / torch through ``engine.pool_network`` (onnx: export or cache read, with its checks), onnx-all the
    same graph with ONNX Runtime's "all" optimisations, jit / compile ``inference.torch_compiled`` of PoolGraph
    (compile with dynamic shapes; the seconds include compiling on the first call)."""
    from navscore_ros.core.scorer.engine import PoolGraph, _probe, onnx_pool_network, pool_network, real_tokens

    t0 = time.perf_counter()
    if engine in ("onnx", "torch"):
        network = pool_network(model, "cpu", engine)
    elif engine == "onnx-all":
        graph = onnx_pool_network(model, model.checkpoint_sha256)[1].with_optimization("all")

        def network(traj, context):
            return graph.run({"trajectories": traj, "context": real_tokens(context)})[0].astype(np.float64)
    elif engine in TORCH_COMPILERS:
        traj, context = _probe(model.cfg)
        fn = torch_compiled(PoolGraph(model), (torch.from_numpy(traj), torch.from_numpy(real_tokens(context))), engine,
                            dynamic=True)

        def network(traj, context):
            with torch.no_grad():
                out = fn(torch.from_numpy(traj), torch.from_numpy(real_tokens(context)))
            return out.double().numpy()
    else:
        raise ValueError(f"engine {engine!r}: expected one of {', '.join(BENCH_ENGINES)}")
    return network, time.perf_counter() - t0


def bench_engines(planner: str, variants: tuple[str, ...] = ("default", "plain", "design"),
                  engines: tuple[str, ...] = ("onnx", "torch"), bag: str | None = None, scenes: int = 30,
                  seconds: float = 2.0) -> dict:
    """Single-pool latency of each shipped scorer ``<planner>_<variant>.pt`` on each engine, on ONE thread:
    ``predict_pool``'s work (inputs at training precision, the network) on real pools of the shipped
    planner (the first ``scenes`` scenes of ``bag``, default bags/procedural_test), the engines timed in
    turns (``inference.interleaved_ms``) in the same process. Returns {"pool": N, "scenes": n, variant:
    {engine: {p50_ms, p99_ms, build_s, max_abs_diff (against torch over the pools)}}}."""
    import itertools

    from navscore_ros.core.data.bags import read_scenes
    from navscore_ros.core.inference import interleaved_ms
    from navscore_ros.core.planners import load_planner
    from navscore_ros.core.scorer.model import load_scorer
    from navscore_ros.core.scorer.runtime import prepare_inputs, shipped_scorer
    from navscore_ros.foundation.paths import data_path

    def run() -> dict:
        plan = load_planner(None, planner, "cpu")
        source = bag or str(data_path("bags/procedural_test"))
        pools = [plan.propose(s) for s in itertools.islice(read_scenes(source), scenes)]
        raw = [(p.trajectories, p.context) for p in pools]
        out: dict = {"pool": plan.num_proposals, "scenes": len(pools)}
        for variant in variants:
            model = load_scorer(shipped_scorer(planner, variant))[0]
            built = {e: bench_network(model, e) for e in engines}
            torch_net = built["torch"][0] if "torch" in built else bench_network(model, "torch")[0]
            reference = [torch_net(*prepare_inputs(*r)) for r in raw]
            times = interleaved_ms({e: (lambda i, net=net: net(*prepare_inputs(*raw[i])))
                                    for e, (net, _) in built.items()}, len(raw), seconds)
            out[variant] = {e: {"p50_ms": float(np.percentile(times[e], 50)),
                                "p99_ms": float(np.percentile(times[e], 99)), "build_s": built[e][1],
                                "max_abs_diff": max(float(np.max(np.abs(net(*prepare_inputs(*r)) - ref)))
                                                    for r, ref in zip(raw, reference, strict=True))}
                            for e, (net, _) in built.items()}
        return out

    return _with_threads(1, run)


# ----------------------------------------------------------------------------------------------------------
# the eager baseline: nine separate networks in a Python loop


def _mlp(d_in: int, d_hidden: int, d_out: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(d_in, d_hidden), nn.GELU(), nn.Linear(d_hidden, d_out))


class EagerNetwork(nn.Module):
    """One of the nine networks as ordinary modules (same architecture as one slice of Scorer)."""

    def __init__(self, cfg: ScorerConfig):
        super().__init__()
        w = cfg.width
        self.embed = _mlp(TRAJ_DIM, w, w)
        self.context_proj = nn.Linear(cfg.context_dim, w)
        layer = nn.TransformerDecoderLayer(w, cfg.heads, cfg.ffn, dropout=cfg.dropout, activation="gelu",
                                           batch_first=True, norm_first=True)
        self.decoder = nn.TransformerDecoder(layer, cfg.layers, norm=nn.LayerNorm(w))
        self.head = _mlp(w, w, 1)

    def forward(self, traj, cand_mask, context, ctx_mask):
        x = self.embed(traj.flatten(2))
        x = self.decoder(x, self.context_proj(context), tgt_key_padding_mask=~cand_mask,
                         memory_key_padding_mask=~ctx_mask)
        return self.head(x)[..., 0]


class EagerScorer(nn.Module):
    def __init__(self, cfg: ScorerConfig):
        super().__init__()
        self.nets = nn.ModuleList(EagerNetwork(cfg) for _ in SUBSCORES)

    def forward(self, traj, cand_mask, context, ctx_mask):
        return torch.stack([net(traj, cand_mask, context, ctx_mask) for net in self.nets], dim=-1)


def bench_eager_reference(cfg: ScorerConfig, pool: int = 20, tokens: int = 42, seconds: float = 3.0,
                          seed: int = 0) -> float:
    """p50 single-thread latency (ms) of one pool through nine eager networks in a Python loop."""
    torch.manual_seed(seed)
    gen = torch.Generator().manual_seed(seed)
    return float(np.percentile(_latency_ms(EagerScorer(cfg), _pool_inputs(cfg, 1, pool, tokens, gen), seconds), 50))


def bench_chain_in_process(scene_bag: str, planner: str, max_scenes: int, out_dir: str, threads: int = 1) -> dict:
    """The baseline of ``navscore bench pipeline``: the same work in ONE process, no ROS: read the scenes,
    plan, score and pick (``runtime.PoolScorer``), write scene + pool + selection to a bag. Returns
    scenes/s (after a warm-up scene) so the live graph's figure can be reported as a ratio of this one."""
    import itertools
    from pathlib import Path

    from navscore_ros.core.data.bags import BagWriter, read_scenes
    from navscore_ros.core.planners import load_planner
    from navscore_ros.core.scorer.memory import SelectionMemory
    from navscore_ros.core.scorer.runtime import PoolScorer

    def run() -> float:
        scenes = list(itertools.islice(read_scenes(scene_bag), max_scenes or None))
        plan, scorer = load_planner(None, planner, "cpu"), PoolScorer.shipped(planner)
        scorer.select(plan.propose(scenes[0]), scenes[0])  # warm-up (first forward passes allocate)
        memory = SelectionMemory()
        t0 = time.perf_counter()
        with BagWriter(Path(out_dir) / "in_process_bag") as writer:
            for scene in scenes:
                pool = plan.propose(scene)
                writer.write_scene(scene)
                writer.write_pool(pool)
                writer.write_selection(scorer.select(pool, scene, memory))
        return len(scenes) / (time.perf_counter() - t0)

    return {"scenes_per_s": _with_threads(threads, run), "threads": threads}
