"""`navscore bench labeling`: candidates/s of the EPDMS labeler, fast path vs the plain oracle.

Scenes are random (``oracle.random_scene``: two-lane route + oncoming lane, junctions with red lights,
~50 agents of every type), pools of 28 candidates. The fast path is ``labeling.label`` (simulation + the
9 sub-metrics + human filter + EC + EPDMS/PDMS) on one core, timed over ``--passes`` passes of every
scene x ``--repeats`` pools, the best pass reported (wall clock; the CPU-time figure beside it is less
sensitive to other processes on a shared machine); the oracle is ``oracle.label`` (per-candidate,
per-step Python loops with shapely objects), run on the same scenes in the same process. Each scene's
``SceneContext`` (map tables, reference trajectory, simulated reference and human) is built once before
timing, so the timed loop is what labeling one more pool of a scene costs; building the contexts is
timed on its own line. The simulator alone (:func:`bench_simulate`) is printed on its own line.
BLAS runs on one thread (``threadpoolctl``). The last printed line is JSON:
``{"fast_cps": ..., "fast_cpu_cps": ..., "oracle_cps": ..., "ratio": ..., "sim_per_s": ...}`` (``oracle_cps`` and
``ratio`` are null with ``--oracle-scenes 0``).
"""

from __future__ import annotations

import argparse
import cProfile
import io
import pstats
import time

import numpy as np
from threadpoolctl import threadpool_limits

from navscore_ros.core import labeling, oracle, sim
from navscore_ros.core.context import SceneContext
from navscore_ros.core.scorer.files import json_text


def register(subparsers, bench) -> None:
    p = bench.add_parser("labeling", help="EPDMS labeling candidates/s: fast path vs plain oracle (one core)")
    p.add_argument("--scenes", type=int, default=8, help="random scenes (default 8)")
    p.add_argument("--agents", type=int, default=50, help="agents per scene (default 50)")
    p.add_argument("--pool", type=int, default=28, help="candidates per pool (default 28)")
    p.add_argument("--repeats", type=int, default=20, help="timed label() calls per scene, fast path (default 20)")
    p.add_argument("--passes", type=int, default=3, help="timed passes of the fast path; the best is reported (default 3)")
    p.add_argument("--oracle-scenes", type=int, default=2, help="scenes the slow oracle labels (default 2)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--profile", action="store_true", help="print a cProfile summary of the fast path")
    p.set_defaults(func=bench_labeling)


def bench_simulate(n_candidates: int = 28, repeats: int = 200, seed: int = 0) -> dict:
    """Time ``sim.simulate`` on one pool of ``n_candidates`` (``sim.random_trajectories``), single thread.

    Returns the median and best wall-clock ms per pool, the best CPU ms per pool (``time.thread_time``,
    less sensitive to other processes on a shared machine) and simulated candidates per second from the
    median wall time.
    """
    trajs = sim.random_trajectories(n_candidates, seed)
    vel, acc = np.array([10.0, 0.0]), np.array([0.5, 0.0])
    sim.simulate(trajs, vel, acc)  # warm the constant matrices
    wall, cpu = [], []
    for _ in range(max(1, repeats)):
        start_wall, start_cpu = time.perf_counter(), time.thread_time()
        sim.simulate(trajs, vel, acc)
        cpu.append(time.thread_time() - start_cpu)
        wall.append(time.perf_counter() - start_wall)
    median = float(np.median(wall))
    return {
        "n_candidates": n_candidates,
        "repeats": len(wall),
        "ms_per_pool_median": median * 1e3,
        "ms_per_pool_min": float(np.min(wall)) * 1e3,
        "cpu_ms_per_pool_min": float(np.min(cpu)) * 1e3,
        "sims_per_s": n_candidates / median,
    }


def bench_labeling(args: argparse.Namespace) -> int:
    if args.scenes < 1 or args.pool < 1 or args.repeats < 1 or args.passes < 1 or args.oracle_scenes < 0:
        raise ValueError("--scenes, --pool, --repeats and --passes must be >= 1, --oracle-scenes >= 0")
    with threadpool_limits(1):
        return _bench(args)


def _bench(args: argparse.Namespace) -> int:
    rng = np.random.default_rng(args.seed)
    work = []
    context_seconds = 0.0
    for s in range(args.scenes):
        scene, _ = oracle.random_scene(rng, f"bench{s}", n_agents=args.agents)
        pool = oracle.random_pool(rng, args.pool, float(scene.ego.velocity[0]))
        previous = oracle.random_previous(rng, scene, pool[:1])[0]
        start = time.perf_counter()
        ctx = SceneContext.build(scene)
        context_seconds += time.perf_counter() - start
        work.append((ctx, pool, previous))
    print(f"scenes: {args.scenes} x {args.agents} agents, pools of {args.pool}, threads: 1; SceneContext.build "
          f"(maps, PDM-Closed reference, reference + human): {context_seconds / args.scenes * 1e3:.1f} ms/scene, once")

    def run_fast():
        for ctx, pool, previous in work:
            for _ in range(args.repeats):
                labeling.label(ctx, pool, previous=previous)

    for ctx, pool, previous in work:  # warm-up (constant matrices of the simulator and the comfort filters)
        labeling.label(ctx, pool, previous=previous)
    n_pools = args.scenes * args.repeats
    walls, cpus = [], []
    for _ in range(args.passes):  # best of several passes: other processes on a shared core only slow one down
        start, start_cpu = time.perf_counter(), time.thread_time()
        run_fast()
        cpus.append(time.thread_time() - start_cpu)
        walls.append(time.perf_counter() - start)
    fast_s, cpu_s = min(walls), min(cpus)
    fast_cps = n_pools * args.pool / fast_s
    cpu_cps = n_pools * args.pool / cpu_s
    print(f"fast path : {fast_cps:10.0f} candidates/s  ({fast_s / n_pools * 1e3:.2f} ms per pool of {args.pool}, "
          f"best of {args.passes} passes; median pass {n_pools * args.pool / float(np.median(walls)):.0f}/s)")
    print(f"fast (cpu): {cpu_cps:10.0f} candidates/s  ({cpu_s / n_pools * 1e3:.2f} CPU ms per pool, time.thread_time)")
    sim_bench = bench_simulate(n_candidates=args.pool)
    print(f"simulator : {sim_bench['sims_per_s']:10.0f} simulations/s ({sim_bench['ms_per_pool_median']:.2f} ms median, "
          f"{sim_bench['cpu_ms_per_pool_min']:.2f} CPU ms best per pool of {args.pool})")

    oracle_cps = float("nan")
    if args.oracle_scenes:
        start = time.perf_counter()
        n = 0
        for ctx, pool, previous in work[: args.oracle_scenes]:
            oracle.label(ctx.scene, pool, ctx.reference, previous)
            n += len(pool)
        oracle_s = time.perf_counter() - start
        oracle_cps = n / oracle_s
        print(f"oracle    : {oracle_cps:10.1f} candidates/s  ({oracle_s / n * 1e3:.1f} ms per candidate, {n} candidates)")
    ratio = fast_cps / oracle_cps if oracle_cps == oracle_cps else float("nan")
    print(f"ratio     : {ratio:10.1f}x")

    if args.profile:
        prof = cProfile.Profile()
        prof.enable()
        run_fast()
        prof.disable()
        out = io.StringIO()
        pstats.Stats(prof, stream=out).sort_stats("tottime").print_stats(18)
        print(out.getvalue())
    print(json_text({"fast_cps": round(fast_cps, 1), "fast_cpu_cps": round(cpu_cps, 1),
                     "oracle_cps": round(oracle_cps, 2), "ratio": round(ratio, 1),
                     "sim_per_s": round(sim_bench["sims_per_s"], 1), "passes": args.passes,
                     "pool": args.pool, "agents": args.agents, "scenes": args.scenes, "threads": 1,
                     "context_ms_per_scene": round(context_seconds / args.scenes * 1e3, 2)}))
    return 0
