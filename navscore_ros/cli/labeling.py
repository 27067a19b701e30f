"""`navscore bench labeling`: candidates/s of the EPDMS labeler, fast path vs the plain oracle.

Scenes are random (``tests/oracle_epdms.random_scene``: two-lane route + oncoming lane, junctions with
red lights, ~50 agents of every type), pools of 28 candidates. The fast path is ``labeling.label``
(simulation + the 9 sub-metrics + human filter + EC + EPDMS/PDMS) on one core, timed over ``--passes``
passes of every scene x ``--repeats`` pools, the best pass reported (wall clock; the CPU-time figure
beside it is less sensitive to other processes on a shared machine); the oracle is
``tests/oracle_epdms.label`` (per-candidate, per-step Python loops with shapely objects), run on the
same scenes in the same process. The reference trajectory is computed once per scene before timing
(``reference.reference_trajectory`` caches it per scene; without that module the generator's
reference is used), so the timed loop is what labeling a pool of an already-seen scene costs.
The per-scene map structures (``epdms.scene_maps``) are built in the first, untimed warm-up call.
The simulator's own figure (``sim.bench_simulate``) is printed on its own line.
The last printed line is JSON: ``{"fast_cps": ..., "fast_cpu_cps": ..., "oracle_cps": ..., "ratio": ..., "sim_per_s": ...}``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

_THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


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


def _single_core() -> None:
    """Pin BLAS/OpenMP to one thread. The variables only act before numpy loads its BLAS, so if numpy
    is already imported without them, re-execute this command with them set."""
    if all(os.environ.get(v) == "1" for v in _THREAD_VARS):
        return
    env = dict(os.environ, **{v: "1" for v in _THREAD_VARS})
    if "numpy" in sys.modules:
        os.execve(sys.executable, [sys.executable, "-m", "navscore_ros", *sys.argv[1:]], env)
    os.environ.update(env)


def _oracle_module():
    root = Path(__file__).resolve().parents[2]
    if not (root / "tests" / "oracle_epdms.py").is_file():
        raise FileNotFoundError(f"the oracle tests/oracle_epdms.py is not in {root}: run from a source checkout")
    if str(root) not in sys.path:
        sys.path.insert(0, str(root))
    from tests import oracle_epdms

    return oracle_epdms


def bench_labeling(args: argparse.Namespace) -> int:
    _single_core()
    import cProfile
    import io
    import pstats
    import time

    import numpy as np

    from navscore_ros.core import labeling, sim
    from navscore_ros.core import reference as reference_planner

    oracle = _oracle_module()
    if args.scenes < 1 or args.pool < 1 or args.repeats < 1 or args.passes < 1 or args.oracle_scenes < 0:
        raise ValueError("--scenes, --pool, --repeats and --passes must be >= 1, --oracle-scenes >= 0")
    rng = np.random.default_rng(args.seed)
    work = []
    ref_seconds = 0.0
    for s in range(args.scenes):
        scene, _ = oracle.random_scene(rng, f"bench{s}", n_agents=args.agents)
        pool = oracle.random_pool(rng, args.pool, float(scene.ego.velocity[0]))
        previous = oracle.random_previous(rng, scene, pool[:1])[0]
        start = time.perf_counter()
        ref = reference_planner.reference_trajectory(scene)
        ref_seconds += time.perf_counter() - start
        work.append((scene, pool, ref, previous))
    print(f"scenes: {args.scenes} x {args.agents} agents, pools of {args.pool}, threads: 1, reference: "
          f"reference.reference_trajectory (cached per scene), {ref_seconds / args.scenes * 1e3:.1f} ms/scene to compute once")

    for scene, pool, ref, previous in work:  # warm-up: builds and caches the per-scene map structures
        labeling.label(scene, pool, reference=ref, previous=previous)

    def run_fast():
        for scene, pool, ref, previous in work:
            for _ in range(args.repeats):
                labeling.label(scene, pool, reference=ref, previous=previous)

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
    sim_bench = sim.bench_simulate(n_candidates=args.pool)
    print(f"simulator : {sim_bench['sims_per_s']:10.0f} simulations/s ({sim_bench['ms_per_pool_median']:.2f} ms median, "
          f"{sim_bench['cpu_ms_per_pool_min']:.2f} CPU ms best per pool of {args.pool}; sim.bench_simulate)")

    oracle_cps = float("nan")
    if args.oracle_scenes:
        start = time.perf_counter()
        n = 0
        for scene, pool, ref, previous in work[: args.oracle_scenes]:
            oracle.label(scene, pool, ref, previous)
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
    print(json.dumps({"fast_cps": round(fast_cps, 1), "fast_cpu_cps": round(cpu_cps, 1),
                      "oracle_cps": round(oracle_cps, 2), "ratio": round(ratio, 1),
                      "sim_per_s": round(sim_bench["sims_per_s"], 1), "passes": args.passes,
                      "pool": args.pool, "agents": args.agents, "scenes": args.scenes, "threads": 1,
                      "reference_cached": True}))
    return 0
