"""``navscore bags ...``: inspect and repair scene bags; ``navscore bench bags``: bag write/read speed."""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np

from navscore_ros.core.data.bags import bag_info, read_pools, read_scenes, recover, write_scenes
from navscore_ros.core.data.make_sample_tiny import synthetic_pool, synthetic_scene


def register(subparsers, bench) -> None:
    bags = subparsers.add_parser("bags", help="scene bags (rosbag2 MCAP): info, recover")
    sub = bags.add_subparsers(dest="bags_command", metavar="SUBCOMMAND")
    bags.set_defaults(func=lambda args: bags.print_help() or 2)

    info = sub.add_parser("info", help="topics, message counts, scenes, logs, splits and time span of a bag")
    info.add_argument("path", type=Path, help="bag directory (metadata.yaml + .mcap) or a .mcap file")
    info.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    info.set_defaults(func=_info)

    recover = sub.add_parser("recover", help="rebuild a bag from the .mcap of a writer that died midway")
    recover.add_argument("mcap", type=Path, help="the damaged .mcap file (no summary / metadata.yaml)")
    recover.add_argument("out", type=Path, help="new bag directory to write")
    recover.set_defaults(func=_recover)

    b = bench.add_parser("bags", help="write + read N synthetic scenes (+ pools) through a bag")
    b.add_argument("--scenes", type=int, default=200)
    b.add_argument("--seed", type=int, default=0)
    b.set_defaults(func=_bench)


def _info(args: argparse.Namespace) -> int:
    info = bag_info(args.path)
    if args.json:
        print(json.dumps(info.__dict__, sort_keys=True))
    else:
        print("\n".join(info.lines()))
    return 0


def _recover(args: argparse.Namespace) -> int:
    n = recover(args.mcap, args.out)
    print(f"recovered {n} messages from {args.mcap} into {args.out}")
    return 0


def _bench(args: argparse.Namespace) -> int:
    rng = np.random.default_rng(args.seed)
    scenes = [synthetic_scene(rng, f"bench-{i:06d}", f"log-{i // 20}", timestamp_us=i * 500_000)
              for i in range(args.scenes)]
    pools = [synthetic_pool(rng, s, n=20, context_shape=(16, 256)) for s in scenes]
    with tempfile.TemporaryDirectory() as tmp:
        bag = Path(tmp) / "bench"
        t0 = time.perf_counter()
        write_scenes(bag, scenes, pools=pools)
        t1 = time.perf_counter()
        n_scenes = sum(1 for _ in read_scenes(bag))
        t2 = time.perf_counter()
        n_pools = sum(1 for _ in read_pools(bag))
        t3 = time.perf_counter()
        size = sum(p.stat().st_size for p in bag.iterdir())
    result = {
        "bench": "bags", "scenes": n_scenes, "pools": n_pools, "pool_size": 20, "context": [16, 256],
        "write_s": round(t1 - t0, 4), "read_scenes_s": round(t2 - t1, 4), "read_pools_s": round(t3 - t2, 4),
        "write_scenes_per_s": round(args.scenes / (t1 - t0), 1),
        "read_scenes_per_s": round(n_scenes / (t2 - t1), 1), "bag_bytes": size,
    }
    print(f"wrote and read {n_scenes} scenes + {n_pools} pools ({size / 1024:.0f} KiB)")
    print(json.dumps(result))
    return 0
