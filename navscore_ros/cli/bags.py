"""``navscore bags ...``: inspect, compare and repair scene bags; ``navscore bench bags``: bag write/read speed.

- ``bags info BAG [--json]``: topics, counts, scenes, logs, splits, time span.
- ``bags diff A B [--exact | --atol X [--rtol Y]]``: compare the decoded contents (scenes, pools, selections)
  field by field, by default under the float contract (``diff.FLOAT_CONTRACT``: everything but floats exact,
  floats within ``1e-5 + 1e-5 * max(|a|, |b|)``); ``--exact`` (= ``--atol 0``): floats bit-identical too. Exit 0 when equal,
  1 when they differ, 2 when a bag cannot be read or a tolerance is bad; last line JSON.
- ``bags recover MCAP OUT``: rebuild a bag from the ``.mcap`` of a writer that died midway.
- ``bags upgrade BAG OUT`` (or ``BAG --replace``): re-write a bag recorded with older message definitions.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from navscore_ros.cli.progress import add_quiet_argument, progress
from navscore_ros.core.data.bags import (
    EXACT,
    FLOAT_CONTRACT,
    BagError,
    Tolerance,
    bag_info,
    diff_bags,
    message_counts,
    read_pools,
    read_scenes,
    recover,
    write_scenes,
)
from navscore_ros.core.data.bags.upgrade import upgrade
from navscore_ros.core.data.make_sample_tiny import synthetic_pool, synthetic_scene
from navscore_ros.foundation.files import json_text
from navscore_ros.wire.names import POOL_TYPE, SCENE_TYPE


def register(subparsers, bench) -> None:
    bags = subparsers.add_parser("bags", help="scene bags (rosbag2 MCAP): info, diff, recover")
    sub = bags.add_subparsers(dest="bags_command", metavar="SUBCOMMAND")
    bags.set_defaults(func=lambda args: bags.print_help() or 2)

    info = sub.add_parser("info", help="topics, message counts, scenes, logs, splits and time span of a bag")
    info.add_argument("path", type=Path, help="bag directory (metadata.yaml + .mcap) or a .mcap file")
    info.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    add_quiet_argument(info)
    info.set_defaults(func=_info)

    diff = sub.add_parser("diff", help="compare two bags' decoded scenes, pools and selections (exit 1: differ)")
    diff.add_argument("a", type=Path, help="first bag (directory or .mcap)")
    diff.add_argument("b", type=Path, help="second bag")
    diff.add_argument("--atol", type=float, default=None,
                      help="absolute tolerance of float fields: floats equal when |a - b| <= atol + rtol * max(|a|, "
                           "|b|); NaN == NaN; all other fields exactly. Without --atol and --rtol: the float contract, "
                           f"atol {FLOAT_CONTRACT.atol:g} and rtol {FLOAT_CONTRACT.rtol:g}; with one of them the other "
                           "is 0 (--atol X alone: absolute only; --atol 0: exact)")
    diff.add_argument("--rtol", type=float, default=None, help="relative tolerance of float fields (see --atol)")
    diff.add_argument("--exact", action="store_true",
                      help="floats bit-identical too (atol 0, rtol 0): the check for two bags made on one machine")
    diff.add_argument("--limit", type=int, default=20, help="print at most this many differences (default 20)")
    add_quiet_argument(diff)
    diff.set_defaults(func=_diff)

    recover = sub.add_parser("recover", help="rebuild a bag from the .mcap of a writer that died midway")
    recover.add_argument("mcap", type=Path, help="the damaged .mcap file (no summary / metadata.yaml)")
    recover.add_argument("out", type=Path, help="new bag directory to write")
    recover.set_defaults(func=_recover)

    up = sub.add_parser("upgrade", help="re-write a bag recorded with older navscore_msgs definitions")
    up.add_argument("bag", type=Path, help="the old bag (directory or .mcap)")
    up.add_argument("out", type=Path, nargs="?", default=None, help="new bag directory (default: BAG, with --replace)")
    up.add_argument("--replace", action="store_true",
                    help="replace the bag files of OUT (or of BAG itself) once the new bag is complete; other files "
                         "there (README, NOTICE) are kept")
    up.set_defaults(func=_upgrade)

    b = bench.add_parser("bags", help="write + read N synthetic scenes (+ pools) through a bag")
    b.add_argument("--scenes", type=int, default=200)
    b.add_argument("--seed", type=int, default=0)
    b.set_defaults(func=_bench)


def _decoded_messages(path: Path) -> int:
    """How many scenes + pools a pass over the bag decodes (from its index): a progress bar's total."""
    counts = message_counts(path)
    return counts.get(SCENE_TYPE, 0) + counts.get(POOL_TYPE, 0)


def _info(args: argparse.Namespace) -> int:
    with progress(total=_decoded_messages(args.path), quiet=args.quiet, desc="reading", unit="msg") as bar:
        info = bag_info(args.path, progress=bar.update)
    if args.json:
        print(json_text(info.__dict__, sort_keys=True))
    else:
        print("\n".join(info.lines()))
    return 0


def _diff(args: argparse.Namespace) -> int:
    """Exit 0: equal under the tolerance; 1: they differ; 2: a bag cannot be read or a tolerance is bad (one
    line naming it)."""
    if args.exact and (args.atol is not None or args.rtol is not None):
        print("navscore bags diff: --exact means atol 0 and rtol 0; give it without --atol / --rtol", file=sys.stderr)
        return 2
    try:
        if args.exact:
            tolerance = EXACT
        elif args.atol is None and args.rtol is None:
            tolerance = FLOAT_CONTRACT
        else:  # one given: the other is 0 (--atol X alone compares absolutely, as before the contract)
            tolerance = Tolerance(args.atol or 0.0, args.rtol or 0.0)
    except ValueError as exc:
        print(f"navscore bags diff: {exc}", file=sys.stderr)
        return 2
    try:
        with progress(total=sum(message_counts(args.a).values()), quiet=args.quiet, desc="comparing",
                      unit="msg") as bar:
            result = diff_bags(args.a, args.b, tolerance, limit=args.limit, progress=bar.update)
    except BagError as exc:
        print(f"navscore bags diff: {exc}", file=sys.stderr)
        return 2
    for d in result.differences:
        print(d.line() + (f"  (max |a - b| {d.max_abs:.3g})" if d.max_abs is not None else ""))
    if result.count > len(result.differences):
        print(f"... and {result.count - len(result.differences)} more differences")
    counts = ", ".join(f"{t} {na}/{nb}" for t, (na, nb) in result.messages.items()) or "no messages"
    verdict = "equal" if result.equal else f"{result.count} differences"
    print(f"{args.a} vs {args.b}: {verdict} ({tolerance.describe()}; messages a/b: {counts}); "
          f"max |a - b| of any float {result.max_abs_diff:.3g}")
    print(json_text(result.summary()))
    return 0 if result.equal else 1


def _upgrade(args: argparse.Namespace) -> int:
    out = args.out if args.out is not None else args.bag
    n = upgrade(args.bag, out, replace=args.replace)
    print(f"upgraded {n} messages of {args.bag} into {out}")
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
    print(json_text(result))
    return 0
