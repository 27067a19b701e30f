"""Benchmarks of the built-in planners' inference engines (``navscore bench planner``).

:func:`bench_planner_engines` times ``propose(scene)``, one scene at a time as ``planner_node`` runs it
(featurise + network + CandidatePool), on each engine on ONE thread, the engines in turns in the same
process (``inference.interleaved_ms``), and ``propose_batch`` (what dataset builds run: featurisation
batched, the network still one scene per pass) on the runtime engine and torch.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import torch

from navscore_ros.core.inference import TORCH_COMPILERS, interleaved_ms, torch_compiled
from navscore_ros.core.planners.engine import FEATURES, SceneGraph, probe_inputs
from navscore_ros.core.planners.learned import LearnedPlanner, load_planner
from navscore_ros.foundation.compute import cpu_threads

#: onnx (the runtime's), torch (eager), and for comparison torch's own compilers on the same forward.
BENCH_ENGINES = ("onnx", "torch", *TORCH_COMPILERS)


def bench_planner(checkpoint: str | Path | None, profile: str, engine: str) -> tuple[LearnedPlanner, float]:
    """(planner, seconds to build its network) on ``engine`` of :data:`BENCH_ENGINES`: onnx / torch are
    ``load_planner(engine=...)`` (onnx: export or cache read, with its checks); jit / compile
    ``inference.torch_compiled`` of the model's forward (the seconds include compiling on the first call)."""
    t0 = time.perf_counter()
    if engine in ("onnx", "torch"):
        planner = load_planner(checkpoint, profile, "cpu", engine=engine)
        return planner, time.perf_counter() - t0
    if engine not in BENCH_ENGINES:
        raise ValueError(f"engine {engine!r}: expected one of {', '.join(BENCH_ENGINES)}")
    planner = load_planner(checkpoint, profile, "cpu", engine="torch")
    features, noise = probe_inputs(planner.model)
    example = tuple(torch.from_numpy(features[k]) for k in FEATURES) + (torch.from_numpy(noise),)
    fn = torch_compiled(SceneGraph(planner.model), example, engine, check_trace=False)

    def network(features: dict[str, np.ndarray], noise: np.ndarray):
        with torch.no_grad():
            outs = fn(*(torch.from_numpy(np.ascontiguousarray(features[k])) for k in FEATURES), torch.from_numpy(noise))
        return tuple(t.numpy() for t in outs)

    planner.network = lambda: network  # this instance runs the compiled forward
    return planner, time.perf_counter() - t0


def bench_planner_engines(profile: str, scenes: list, engines: tuple[str, ...] = ("onnx", "torch"),
                          seconds: float = 3.0, checkpoint: str | Path | None = None,
                          batch_size: int = 256) -> dict:
    """{engine: {pools_per_s, p50_ms, p99_ms, build_s, max_abs_diff (pools against torch's)}} for single-scene
    ``propose`` on one thread, and {engine: pools/s} of ``propose_batch`` for onnx and torch under
    "batched"."""
    with cpu_threads(1):
        built = {e: bench_planner(checkpoint, profile, e) for e in dict.fromkeys((*engines, "torch"))}
        reference = [built["torch"][0].propose(s) for s in scenes]

        def diff(planner: LearnedPlanner) -> float:
            return max(max(float(np.max(np.abs(p.trajectories - r.trajectories))),
                           float(np.max(np.abs(p.planner_scores - r.planner_scores))),
                           float(np.max(np.abs(p.context - r.context))))
                       for p, r in zip((planner.propose(s) for s in scenes), reference, strict=True))

        times = interleaved_ms({e: (lambda i, p=p: p.propose(scenes[i])) for e, (p, _) in built.items()},
                               len(scenes), seconds)
        out: dict = {e: {"pools_per_s": 1e3 / float(np.mean(times[e])), "p50_ms": float(np.percentile(times[e], 50)),
                         "p99_ms": float(np.percentile(times[e], 99)), "build_s": built[e][1],
                         "max_abs_diff": diff(p)} for e, (p, _) in built.items()}
        batched = {e: built[e][0] for e in ("onnx", "torch") if e in built}
        batch = scenes[:batch_size]
        rounds = interleaved_ms({e: (lambda _i, p=p: p.propose_batch(batch, batch_size)) for e, p in batched.items()},
                                1, seconds, block=1, warmup=1, min_turns=3)
        out["batched"] = {e: len(batch) * 1e3 / float(np.mean(t)) for e, t in rounds.items()}
        return out

