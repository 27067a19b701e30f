"""`navscore dataset build|info`: the scorer's sharded training / evaluation set (core/scorer/dataset/).

- ``dataset build --planner dd20|mf8 --scenes BAG [BAG ...] --design D --out DIR``: label every scene's
  pool (+ rungs of the design) into one shard per log; re-running skips every shard that is still valid
  (same build key, intact file), rebuilds damaged and stale ones. ``--workers N`` runs N processes
  (``--executor local``) or N local Ray CPUs (``--executor ray``, optional package; ``--address`` for a
  running cluster, whose size is its own; a task whose worker or node dies is retried elsewhere). Last line JSON {"out", "scenes", "pool_rows", "extra_rows", "errors", "shards_valid",
  "shards_built", "shards_rebuilt_damaged", "shards_rebuilt_stale", "seconds"}.
- ``dataset info DIR``: planner, design, counts, label rates per component (pool rows and each extra
  source), rung margin error, errors, damaged shards (npz content against its sha256, sidecars) and what
  is stale against the current checkpoint, metric, rung config and (when the bags are still there) scene
  content. Last line JSON; ``complete`` is false and the exit status 1 when anything is damaged or the
  build did not finish (``train-scorer`` refuses such a dataset, ``experiment`` rebuilds the damaged
  shards first and says which).
"""

from __future__ import annotations

import math
import shlex
import sys

from tqdm import tqdm

from navscore_ros.cli.progress import add_quiet_argument, show_progress
from navscore_ros.core.metric import SUBSCORES
from navscore_ros.core.planners.config import PROFILES
from navscore_ros.core.scorer.dataset import DESIGNS, build_dataset, inspect_dataset
from navscore_ros.core.scorer.executors import EXECUTORS
from navscore_ros.foundation.files import json_text


def register(subparsers, bench) -> None:
    grp = subparsers.add_parser("dataset", help="the scorer's dataset: build (sharded, resumable) and inspect")
    sub = grp.add_subparsers(dest="dataset_command", metavar="SUBCOMMAND")
    grp.set_defaults(func=lambda args: grp.print_help() or 2)

    b = sub.add_parser("build", help="label pools (+ rungs) of scene bags into one shard per log")
    b.add_argument("--planner", required=True, choices=tuple(PROFILES), help="the frozen planner")
    b.add_argument("--scenes", required=True, nargs="+", metavar="BAG", help="scene bag(s)")
    b.add_argument("--design", default="none", choices=DESIGNS,
                   help="extra rows: none | lateral | longitudinal | both | random (matched baseline) | all")
    b.add_argument("--out", required=True, help="dataset directory (manifest.json + shards/)")
    b.add_argument("--checkpoint", default=None, help="planner checkpoint (default: the shipped one)")
    b.add_argument("--rung-config", default=None, help="rung config YAML (default: config/rungs.yaml)")
    b.add_argument("--workers", type=int, default=1, help="parallel workers (default 1: in this process)")
    b.add_argument("--executor", default="local", choices=EXECUTORS,
                   help="local: process pool | ray: optional Ray (local instance or --address)")
    b.add_argument("--address", default=None, help="--executor ray: address of a running Ray cluster")
    b.add_argument("--max-scenes", type=int, default=None, help="only the first N scenes over all bags")
    b.add_argument("--force", action="store_true",
                   help="build even if --out holds another planner's or design's dataset")
    add_quiet_argument(b)
    b.set_defaults(func=cmd_build)

    i = sub.add_parser("info", help="counts, label rates, rung errors, damaged and stale shards")
    i.add_argument("dir", help="dataset directory")
    i.add_argument("--no-scene-check", action="store_true",
                   help="do not re-read the scene bags to check the shards' scene content")
    i.set_defaults(func=cmd_info)


def cmd_build(args) -> int:
    command = _reconstruct(args)  # from the parsed arguments: the same for the shell and main([...])
    report = build_dataset(args.scenes, args.planner, args.out, design=args.design, checkpoint=args.checkpoint,
                           rung_config=args.rung_config, workers=args.workers, executor=args.executor,
                           address=args.address, force=args.force, max_scenes=args.max_scenes,
                           progress=show_progress(args.quiet), echo=lambda line: tqdm.write(line, file=sys.stdout),
                           command=command)
    if report.errors:
        print(f"{len(report.errors)} scenes skipped; first: {report.errors[0]}")
    print(json_text(report.summary()))
    return 0


def _reconstruct(args) -> str:
    parts = ["navscore", "dataset", "build", "--planner", args.planner, "--scenes", *args.scenes,
             "--design", args.design, "--out", args.out]
    for flag, value in (("--checkpoint", args.checkpoint), ("--rung-config", args.rung_config),
                        ("--executor", args.executor if args.executor != "local" else None),
                        ("--address", args.address), ("--max-scenes", args.max_scenes)):
        if value is not None:
            parts += [flag, str(value)]
    if args.workers != 1:
        parts += ["--workers", str(args.workers)]
    if args.force:
        parts.append("--force")
    return shlex.join(parts)


def _fmt(x: float | None) -> str:
    return "  -  " if x is None or math.isnan(x) else f"{x:.3f}"


def _print_rates(title: str, rates: dict, rows: int) -> None:
    print(f"{title} ({rows} rows):")
    for k in SUBSCORES:
        r = rates[k]
        print(f"  {k:>3}  mean {_fmt(r['mean'])}  fail {_fmt(r['fail'])}  defined {_fmt(r['defined'])}")


def cmd_info(args) -> int:
    info = inspect_dataset(args.dir, check_scenes=not args.no_scene_check)
    state = ("" if info["complete"] else
             f" (DAMAGED: {len(info['damaged'])} shard(s); rerun the build, it rebuilds them)" if info["damaged"] else
             " (INCOMPLETE: the build did not finish; rerun it)")
    print(f"dataset {info['out']}: planner {info['planner']}, design {info['design']}{state}")
    print(f"  {info['scenes']} scenes in {info['logs']} logs, {info['pool_rows']} pool rows, extra rows "
          + (", ".join(f"{k} {v}" for k, v in info["extra_rows"].items()) or "none"))
    _print_rates("pool", info["pool_label_rates"], info["pool_rows"])
    for s, rates in info["extra_label_rates"].items():
        _print_rates(f"extra {s}", rates, info["extra_rows"][s])
    for s, err in info["rung_abs_error"].items():
        print(f"rung {s}: mean |achieved - target| = {_fmt(err)} m")
    print(f"errors (skipped scenes): {info['errors']}")
    print(f"damaged shards: {len(info['damaged'])}" + "".join(f"\n  {d['file']}: {d['problem']}" for d in info["damaged"]))
    print(f"stale shards: {len(info['stale'])}" + "".join(f"\n  {f}" for f in info["stale"]))
    for note in info["notes"]:
        print(f"note: {note}")
    summary = {k: info[k] for k in ("out", "planner", "design", "scenes", "logs", "pool_rows", "extra_rows", "errors",
                                     "complete", "build_finished", "scenes_checked", "notes")}
    summary["damaged"] = [d["file"] for d in info["damaged"]]
    summary["stale"] = info["stale"]
    summary["label_rates"] = {"pool": info["pool_label_rates"], **info["extra_label_rates"]}
    summary["damaged_problems"] = info["damaged"]
    summary["rung_abs_error"] = info["rung_abs_error"]
    print(json_text(summary))
    return 0 if info["complete"] else 1

