"""`navscore bench labeling`: candidates/s of the EPDMS labeler: fast path vs its numpy baseline vs the oracle.

Scenes are random (``oracle.random_scene``: two-lane route + oncoming lane, junctions with red lights,
~50 agents of every type) with ``oracle.random_pool`` pools, or, with ``--scenes-bag BAG``, scenes of a
bag (spread over it) with ``oracle.dense_pool`` pools (a lattice of manoeuvres + perturbations). Three
labelers run on the same scenes and pools in the same process:

- fast path: ``labeling.label(..., backend="numba")`` (the default everywhere: simulation + the 9
  sub-metrics + human filter + EC + EPDMS/PDMS with the kernels of ``core.kernels``);
- baseline: ``labeling.label(..., backend="numpy")``, the batched numpy path it replaces (the same bits:
  the run checks that both label every pool identically, ``labels_identical``);
- oracle: ``oracle.label`` (per-candidate, per-step Python loops with shapely objects), on
  ``--oracle-scenes`` scenes.

Fast path and baseline are timed over ``--passes`` passes of every scene x ``--repeats`` pools, the two
alternating pass by pass (a machine whose speed drifts slows both alike); the best pass of each is
reported (wall clock; the CPU-time figure beside it is less sensitive to other processes on a shared
machine) and ``speedup`` is their ratio. Each scene's ``SceneContext`` (map tables, reference trajectory,
simulated reference and human) is built once before timing, so the timed loop is what labeling one more
pool of a scene costs; building the contexts is timed on its own line, and so is the fast path's first
use in the process (``first_call_s``: ``labeling.warm_up``, i.e. numba's import plus loading, or on a
first run compiling, the cached kernels; measured before anything else runs them). The
simulator alone (:func:`bench_simulate`, both backends) is printed for the pool size and for pools of 20
(the live scorer's). BLAS runs on one thread (``threadpoolctl``). The last printed line is JSON:
``{"fast_cps", "fast_cpu_cps", "baseline_cps", "baseline_cpu_cps", "speedup", "cpu_speedup", "oracle_cps",
"ratio", "sim_per_s", ...}`` (``oracle_cps`` and ``ratio``, the fast path over the oracle, are null with
``--oracle-scenes 0``).
"""

from __future__ import annotations

import argparse
import cProfile
import io
import pstats
import time
from dataclasses import dataclass

import numpy as np

from navscore_ros.core import labeling, metric, oracle, sim
from navscore_ros.core.backend import DEFAULT_BACKEND, Backend
from navscore_ros.core.context import SceneContext
from navscore_ros.foundation.compute import cpu_threads
from navscore_ros.foundation.files import json_text

FAST, BASELINE = "numba", "numpy"


def register(subparsers, bench) -> None:
    p = bench.add_parser("labeling", help="EPDMS labeling candidates/s: fast path vs numpy baseline vs plain oracle "
                                          "(one core)")
    p.add_argument("--scenes", type=int, default=8, help="scenes (default 8)")
    p.add_argument("--agents", type=int, default=50, help="agents per random scene (default 50)")
    p.add_argument("--pool", type=int, default=28, help="candidates per pool (default 28)")
    p.add_argument("--repeats", type=int, default=20, help="timed label() calls per scene and pass (default 20)")
    p.add_argument("--passes", type=int, default=3,
                   help="timed passes of each backend, alternating; the best is reported (default 3)")
    p.add_argument("--oracle-scenes", type=int, default=2, help="scenes the slow oracle labels (default 2)")
    p.add_argument("--scenes-bag", metavar="BAG", default=None,
                   help="label scenes of this bag (spread over it) with dense pools instead of random scenes")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--profile", action="store_true", help="print a cProfile summary of the fast path")
    p.set_defaults(func=bench_labeling)


def bench_simulate(n_candidates: int = 28, repeats: int = 200, seed: int = 0,
                   backend: Backend = DEFAULT_BACKEND) -> dict:
    """Time ``sim.simulate`` on one pool of ``n_candidates`` (``sim.random_trajectories``), single thread.

    Returns the median and best wall-clock ms per pool, the best CPU ms per pool (``time.thread_time``,
    less sensitive to other processes on a shared machine) and simulated candidates per second from the
    median wall time.
    """
    trajs = sim.random_trajectories(n_candidates, seed)
    vel, acc = np.array([10.0, 0.0]), np.array([0.5, 0.0])
    sim.simulate(trajs, vel, acc, backend=backend)  # warm the constant matrices (and the kernels)
    wall, cpu = [], []
    for _ in range(max(1, repeats)):
        start_wall, start_cpu = time.perf_counter(), time.thread_time()
        sim.simulate(trajs, vel, acc, backend=backend)
        cpu.append(time.thread_time() - start_cpu)
        wall.append(time.perf_counter() - start_wall)
    median = float(np.median(wall))
    return {
        "n_candidates": n_candidates,
        "repeats": len(wall),
        "backend": backend,
        "ms_per_pool_median": median * 1e3,
        "ms_per_pool_min": float(np.min(wall)) * 1e3,
        "cpu_ms_per_pool_min": float(np.min(cpu)) * 1e3,
        "sims_per_s": n_candidates / median,
    }


def bench_labeling(args: argparse.Namespace) -> int:
    if args.scenes < 1 or args.pool < 1 or args.repeats < 1 or args.passes < 1 or args.oracle_scenes < 0:
        raise ValueError("--scenes, --pool, --repeats and --passes must be >= 1, --oracle-scenes >= 0")
    with cpu_threads(1):
        return _bench(args)


def _scenes(args: argparse.Namespace, rng: np.random.Generator) -> list:
    """(scene, pool, previous) per scene: random scenes, or a bag's scenes with dense pools."""
    out = []
    if args.scenes_bag is None:
        for s in range(args.scenes):
            scene, _ = oracle.random_scene(rng, f"bench{s}", n_agents=args.agents)
            pool = oracle.random_pool(rng, args.pool, float(scene.ego.velocity[0]))
            out.append((scene, pool, oracle.random_previous(rng, scene, pool[:1])[0]))
        return out
    from navscore_ros.core.data.bags import read_scenes

    scenes = list(read_scenes(args.scenes_bag))
    if not scenes:
        raise ValueError(f"{args.scenes_bag}: no scenes")
    for i in np.unique(np.linspace(0, len(scenes) - 1, args.scenes).round().astype(int)):
        scene = scenes[int(i)]
        pool = oracle.dense_pool(scene, args.pool, seed=int(i))
        out.append((scene, pool, oracle.random_previous(rng, scene, pool[:1])[0]))
    return out


def _same(a: metric.Labels, b: metric.Labels) -> bool:
    """Every field of two label sets equal (NaN where NaN)."""
    arrays = (*metric.SUBSCORES, "epdms", "pdms", "pdm_score", "states", "filtered_by_human")
    return (all(np.array_equal(getattr(a, k), getattr(b, k), equal_nan=True) for k in arrays)
            and a.unfiltered.keys() == b.unfiltered.keys()
            and all(np.array_equal(a.unfiltered[k], b.unfiltered[k], equal_nan=True) for k in a.unfiltered)
            and a.human == b.human and a.metric_version == b.metric_version)


@dataclass(frozen=True)
class BackendTimes:
    """Fast path and baseline over the same pools: wall and CPU seconds of every pass per backend, the
    candidates each pass labels, and whether both backends label every pool identically."""

    walls: dict[str, list[float]]
    cpus: dict[str, list[float]]
    candidates: int
    identical: bool

    def cps(self, backend: str, cpu: bool = False) -> float:
        """Candidates/s of the best pass (wall clock, or CPU time with ``cpu``)."""
        return self.candidates / min((self.cpus if cpu else self.walls)[backend])


def _bench(args: argparse.Namespace) -> int:
    scenes = _scenes(args, np.random.default_rng(args.seed))
    first_call_s = labeling.warm_up()  # numba's import and the kernels, before anything else runs them
    work, context_seconds = _contexts(scenes)
    source = f"bag {args.scenes_bag} (dense pools)" if args.scenes_bag else f"random, {args.agents} agents"
    print(f"scenes: {len(work)} ({source}), pools of {args.pool}, threads: 1; SceneContext.build "
          f"(maps, PDM-Closed reference, reference + human): {context_seconds / len(work) * 1e3:.1f} ms/scene, once")
    times = _time_backends(work, args.repeats, args.passes, args.pool)
    n_pools = len(work) * args.repeats
    for name, backend in (("fast path", FAST), ("baseline ", BASELINE)):
        print(f"{name} : {times.cps(backend):10.0f} candidates/s  ({min(times.walls[backend]) / n_pools * 1e3:.2f} ms "
              f"per pool of {args.pool}, best of {args.passes} passes; median pass "
              f"{times.candidates / float(np.median(times.walls[backend])):.0f}/s; CPU time "
              f"{times.cps(backend, cpu=True):.0f}/s)  backend={backend}")
    speedup, cpu_speedup = times.cps(FAST) / times.cps(BASELINE), times.cps(FAST, True) / times.cps(BASELINE, True)
    print(f"speedup   : {speedup:10.2f}x  (CPU time {cpu_speedup:.2f}x); labels identical: {times.identical}; "
          f"fast path's first use in this process (numba import + kernels): {first_call_s:.2f} s")
    sims, sims20 = _bench_simulator(args.pool)
    oracle_cps = _bench_oracle(work[: args.oracle_scenes]) if args.oracle_scenes else float("nan")
    ratio = times.cps(FAST) / oracle_cps if oracle_cps == oracle_cps else float("nan")
    print(f"ratio     : {ratio:10.1f}x  (fast path / oracle)")
    if args.profile:
        print(_profile(lambda: _label_all(work, args.repeats, FAST)))
    print(json_text({"fast_cps": round(times.cps(FAST), 1), "fast_cpu_cps": round(times.cps(FAST, True), 1),
                     "baseline_cps": round(times.cps(BASELINE), 1),
                     "baseline_cpu_cps": round(times.cps(BASELINE, True), 1),
                     "speedup": round(speedup, 2), "cpu_speedup": round(cpu_speedup, 2),
                     "labels_identical": times.identical, "first_call_s": round(first_call_s, 3),
                     "oracle_cps": round(oracle_cps, 2), "ratio": round(ratio, 1),
                     "sim_per_s": round(sims[FAST]["sims_per_s"], 1),
                     "sim_baseline_per_s": round(sims[BASELINE]["sims_per_s"], 1),
                     "sim20_ms": round(sims20[FAST]["ms_per_pool_median"], 3),
                     "sim20_baseline_ms": round(sims20[BASELINE]["ms_per_pool_median"], 3),
                     "passes": args.passes, "pool": args.pool, "agents": args.agents, "scenes": len(work),
                     "scenes_bag": args.scenes_bag, "threads": 1,
                     "context_ms_per_scene": round(context_seconds / len(work) * 1e3, 2)}))
    return 0


def _contexts(scenes: list) -> tuple[list, float]:
    """([(SceneContext, pool, previous)], seconds building the contexts): built once, outside the timing."""
    work = []
    seconds = 0.0
    for scene, pool, previous in scenes:
        start = time.perf_counter()
        ctx = SceneContext.build(scene)
        seconds += time.perf_counter() - start
        work.append((ctx, pool, previous))
    return work, seconds


def _label_all(work: list, repeats: int, backend: str) -> list[metric.Labels]:
    return [labeling.label(ctx, pool, previous=previous, backend=backend)
            for ctx, pool, previous in work for _ in range(repeats)]


def _time_backends(work: list, repeats: int, passes: int, pool_size: int) -> BackendTimes:
    """Both backends warmed up and compared label by label, then timed in alternating passes (a drifting
    machine slows both alike; the best pass of each counts)."""
    warm = [(labeling.label(ctx, pool, previous=previous, backend=FAST),  # warm-up (constant matrices, kernels)
             labeling.label(ctx, pool, previous=previous, backend=BASELINE)) for ctx, pool, previous in work]
    identical = all(_same(fast, base) for fast, base in warm)
    walls: dict[str, list[float]] = {FAST: [], BASELINE: []}
    cpus: dict[str, list[float]] = {FAST: [], BASELINE: []}
    for _ in range(passes):
        for backend in (BASELINE, FAST):
            start, start_cpu = time.perf_counter(), time.thread_time()
            _label_all(work, repeats, backend)
            cpus[backend].append(time.thread_time() - start_cpu)
            walls[backend].append(time.perf_counter() - start)
    return BackendTimes(walls, cpus, len(work) * repeats * pool_size, identical)


def _bench_simulator(pool: int) -> tuple[dict, dict]:
    """The simulator alone on both backends, for pools of ``pool`` and of 20 (printed; {backend: figures} each)."""
    repeats = max(3, min(200, 20000 // pool))
    sims = {backend: bench_simulate(n_candidates=pool, repeats=repeats, backend=backend) for backend in (BASELINE, FAST)}
    sims20 = {backend: bench_simulate(n_candidates=20, repeats=200, backend=backend) for backend in (BASELINE, FAST)}
    for pool_size, table in ((pool, sims), (20, sims20)):
        print(f"simulator : {table[FAST]['sims_per_s']:10.0f} simulations/s ({table[FAST]['ms_per_pool_median']:.2f} ms "
              f"median, {table[FAST]['cpu_ms_per_pool_min']:.2f} CPU ms best per pool of {pool_size}); baseline "
              f"{table[BASELINE]['sims_per_s']:.0f}/s ({table[BASELINE]['ms_per_pool_median']:.2f} ms median)")
    return sims, sims20


def _bench_oracle(work: list) -> float:
    """Candidates/s of the plain oracle on ``work`` (printed)."""
    start = time.perf_counter()
    n_oracle = 0
    for ctx, pool, previous in work:
        oracle.label(ctx.scene, pool, ctx.reference, previous)
        n_oracle += len(pool)
    oracle_s = time.perf_counter() - start
    print(f"oracle    : {n_oracle / oracle_s:10.1f} candidates/s  ({oracle_s / n_oracle * 1e3:.1f} ms per candidate, "
          f"{n_oracle} candidates)")
    return n_oracle / oracle_s


def _profile(fn) -> str:
    """A cProfile summary (top 18 by own time) of ``fn()``."""
    prof = cProfile.Profile()
    prof.enable()
    fn()
    prof.disable()
    out = io.StringIO()
    pstats.Stats(prof, stream=out).sort_stats("tottime").print_stats(18)
    return out.getvalue()
