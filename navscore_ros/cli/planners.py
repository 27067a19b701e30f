"""`navscore train-planner`, `navscore planners ...` and `navscore bench planner`.

- ``train-planner --profile dd20|mf8 --scenes DIR``: imitation-train a built-in planner on a scene bag
  (the procedural train split) and write ``checkpoints/planners/<profile>.pt`` + a JSON sidecar with the
  exact command, seed, data hash, metric version and training statistics.
- ``planners stats --planner dd20|mf8|logged --scenes DIR``: pool realism (NC/DAC failure rates, own pick
  vs best-of-N EPDMS, spread); last line JSON (undefined rates, e.g. EC on a bag without consecutive
  frames, are ``null``); a progress bar on a terminal unless ``--quiet``.
- ``planners propose --planner P --scenes DIR --out BAG``: write the scenes with their pools to a bag.
- ``planners import-pools --npz DUMP --scenes DIR --out BAG``: attach a real planner's NumPy dump (see
  docs/PLANNERS.md) to its scenes, giving a bag that LoggedPoolPlanner and the rest of the pipeline read.
- ``bench planner``: pools/s per profile on one CPU core, one scene at a time (as planner_node runs) and
  batched (as dataset builds run), on the runtime's inference engine (ONNX Runtime) beside torch eager, in
  turns in the same process; last line JSON.
"""

from __future__ import annotations

import argparse
import contextlib
import itertools
import shlex
import sys
import time
from pathlib import Path

import yaml
from tqdm import tqdm

from navscore_ros.cli.options import parse_engines
from navscore_ros.cli.progress import add_quiet_argument, progress, show_progress
from navscore_ros.core.data.bags import BagWriter, message_counts, read_scenes
from navscore_ros.core.data.procedural import generate_scenes, load_config
from navscore_ros.core.metric import EPDMSConfig
from navscore_ros.core.planners import LoggedPoolPlanner, load_planner
from navscore_ros.core.planners.config import PROFILES, profile_config
from navscore_ros.core.planners.stats import pool_statistics
from navscore_ros.foundation.checks import check_output_file
from navscore_ros.foundation.files import json_text
from navscore_ros.foundation.paths import CHECKOUT
from navscore_ros.wire.names import SCENE_TYPE

DEFAULT_CONFIG = CHECKOUT / "config" / "planners.yaml"
PROFILE_CHOICES = tuple(PROFILES)  # the built-in learned planners: dd20, mf8


def register(subparsers, bench) -> None:
    p = subparsers.add_parser("train-planner", help="imitation-train a built-in planner (dd20 | mf8) on a scene bag")
    p.add_argument("--profile", required=True, choices=PROFILE_CHOICES)
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--scenes", help="scene bag of the train split (navscore scenes generate --split train ...)")
    src.add_argument("--procedural-logs", type=int, help="generate the procedural train split in memory: N logs")
    p.add_argument("--procedural-seed", type=int, default=0, help="seed of the generated train split")
    p.add_argument("--procedural-config", default=str(CHECKOUT / "config" / "scenes.yaml"),
                   help="generator config for --procedural-logs ('' = the generator's defaults)")
    p.add_argument("--out", default=None, help="checkpoint path (default checkpoints/planners/<profile>.pt)")
    p.add_argument("--config", default=str(DEFAULT_CONFIG), help="YAML with profiles.<profile> overrides ('' = none)")
    p.add_argument("--epochs", type=int, default=None)
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--max-scenes", type=int, default=None, help="use only the first N scenes")
    p.add_argument("--device", default="cpu", help="cpu | cuda | auto")
    p.add_argument("--threads", type=int, default=0, help="torch CPU threads (0 = torch default)")
    add_quiet_argument(p)
    p.set_defaults(func=cmd_train)

    grp = subparsers.add_parser("planners", help="frozen planners: pool statistics, proposing, importing dumps")
    sub = grp.add_subparsers(dest="planners_command", metavar="COMMAND")
    grp.set_defaults(func=lambda args: grp.print_help() or 2)

    s = sub.add_parser("stats", help="pool realism on a scene bag: NC/DAC fail rates, own pick vs best-of-N")
    _planner_args(s)
    s.add_argument("--max-scenes", type=int, default=None)
    s.add_argument("--json", default=None, help="also write the summary to this file")
    add_quiet_argument(s)
    s.set_defaults(func=cmd_stats)

    pr = sub.add_parser("propose", help="write scenes + the planner's pools to a bag")
    _planner_args(pr)
    pr.add_argument("--out", required=True, help="output bag directory")
    pr.add_argument("--max-scenes", type=int, default=None)
    add_quiet_argument(pr)
    pr.set_defaults(func=cmd_propose)

    im = sub.add_parser("import-pools", help="attach a real planner's .npz pool dump to its scenes (docs/PLANNERS.md)")
    im.add_argument("--npz", required=True)
    im.add_argument("--scenes", required=True, help="scene bag holding the dump's scene tokens")
    im.add_argument("--out", required=True)
    im.add_argument("--name", default=None, help="planner name stored in the pools (default: the dump's)")
    im.set_defaults(func=cmd_import)

    b = bench.add_parser("planner", help="pools/s per built-in profile on one CPU core (single scene and batched), "
                                         "ONNX Runtime beside torch eager")
    b.add_argument("--scenes", default=None,
                   help="scene bag (default: bags/procedural_test if present, else generated procedural val logs)")
    b.add_argument("--procedural-logs", type=int, default=6, help="logs to generate when no bag is used")
    b.add_argument("--batch-size", type=int, default=256)
    b.add_argument("--seconds", type=float, default=3.0, help="minimum measuring time per profile")
    b.add_argument("--profiles", default="dd20,mf8")
    b.add_argument("--checkpoint-dir", default=None, help="where <profile>.pt live (default: checkpoints/planners)")
    b.add_argument("--engines", default="onnx,torch",
                   help="inference engines, timed in turns: onnx (the runtime's), torch (eager, always timed: the "
                        "baseline), jit (trace + freeze), compile (torch.compile); 'all' = every one")
    b.add_argument("--fresh-export", action="store_true",
                   help="export the ONNX graphs into an empty cache (measures the first-use export time)")
    b.set_defaults(func=cmd_bench)


def _planner_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--planner", required=True, help="dd20 | mf8 | logged")
    p.add_argument("--scenes", required=True, help="scene bag")
    p.add_argument("--checkpoint", default=None, help="built-in planners: checkpoint (default: the shipped one)")
    p.add_argument("--pools", default=None, help="logged: bag or .npz with recorded pools (default: --scenes)")
    p.add_argument("--pool-planner", default=None, help="logged: which planner's pools, when several are recorded")
    p.add_argument("--device", default="cpu")


def make_planner(args):
    """A FrozenPlanner from --planner / --checkpoint / --pools."""
    if args.planner == "logged":
        src = args.pools or args.scenes
        if str(src).endswith(".npz"):
            return LoggedPoolPlanner.from_npz(src, args.pool_planner)
        return LoggedPoolPlanner.from_bag(src, args.pool_planner)
    if args.planner not in PROFILE_CHOICES:
        raise ValueError(f"--planner must be dd20, mf8 or logged, got {args.planner!r}")
    return load_planner(args.checkpoint, args.planner, args.device)


def _scenes(path: str, max_scenes: int | None):
    it = read_scenes(path)
    return itertools.islice(it, max_scenes) if max_scenes else it


def _scene_total(path: str, max_scenes: int | None) -> int:
    """How many scenes :func:`_scenes` yields, from the bag's index: a progress bar's total."""
    total = message_counts(path).get(SCENE_TYPE, 0)
    return min(total, max_scenes) if max_scenes else total


def _load_overrides(config: str, profile: str) -> dict:
    if not config:
        return {}
    path = Path(config)
    if not path.is_file():
        raise FileNotFoundError(f"planner config {config!r} not found")
    data = yaml.safe_load(path.read_text()) or {}
    return dict((data.get("profiles") or {}).get(profile) or {})


def cmd_train(args) -> int:
    # torch (and the modules that import it) only for the commands that run a model
    import torch

    from navscore_ros.core.planners.learned import default_checkpoint, save_checkpoint
    from navscore_ros.core.planners.train import train_planner
    from navscore_ros.foundation.compute import pick_device

    check_output_file(args.out or default_checkpoint(args.profile), "--out")  # written after the training
    if args.threads:
        torch.set_num_threads(args.threads)  # torch's only (the flag's meaning): BLAS keeps its default
    overrides = _load_overrides(args.config, args.profile)
    if args.epochs is not None:
        overrides["epochs"] = args.epochs
    if args.seed is not None:
        overrides["seed"] = args.seed
    cfg = profile_config(args.profile, overrides)
    if args.scenes:
        scenes = list(_scenes(args.scenes, args.max_scenes))
        source = _repo_relative(args.scenes)
    else:
        scenes_cfg = load_config(args.procedural_config or None)
        scenes = list(generate_scenes("train", args.procedural_logs, args.procedural_seed, scenes_cfg,
                                      progress=show_progress(args.quiet)))
        scenes = scenes[: args.max_scenes] if args.max_scenes else scenes
        source = (f"procedural train split: {args.procedural_logs} logs, seed {args.procedural_seed}, "
                  f"config {_repo_relative(args.procedural_config) if args.procedural_config else 'defaults'}")
    planner, stats = train_planner(scenes, cfg, pick_device(args.device), log=lambda line: tqdm.write(line, file=sys.stdout),
                                   progress=show_progress(args.quiet))
    out = Path(args.out) if args.out else default_checkpoint(args.profile)
    meta = {
        "profile": args.profile,
        "command": "navscore " + " ".join(shlex.quote(a) for a in sys.argv[1:]) if sys.argv[1:] else "",
        "scenes": source,
        "seed": cfg.seed,
        "metric_version": _metric_version(),
        "config": cfg.to_dict(),
        **stats,
    }
    planner.model.cpu()
    save_checkpoint(out, planner.model, cfg, meta)
    out.with_suffix(".json").write_text(json_text(meta, indent=2) + "\n")
    size_mb = out.stat().st_size / 1e6
    print(f"wrote {out} ({size_mb:.2f} MB) and {out.with_suffix('.json')}")
    print(json_text({"checkpoint": str(out), "size_mb": round(size_mb, 2), "data_hash": stats["data_hash"],
                     **stats["train_pool_quality"]}))
    return 0


def _repo_relative(path: str | Path) -> str:
    """``path`` relative to the repository when it lies inside it (sidecars must not hold this machine's
    absolute paths); other paths are returned as given."""
    p = Path(path)
    try:
        return str(p.resolve().relative_to(CHECKOUT))
    except ValueError:
        return str(path)


def _metric_version() -> str:
    return EPDMSConfig().metric_version


def cmd_stats(args) -> int:
    check_output_file(args.json, "--json")  # written after every scene is planned and labelled
    planner = make_planner(args)
    t0 = time.perf_counter()
    with progress(total=_scene_total(args.scenes, args.max_scenes), quiet=args.quiet, desc="pool stats",
                  unit="scene") as bar:
        summary = pool_statistics(_scenes(args.scenes, args.max_scenes), planner.propose_batch, progress=bar.update)
    summary = {"planner": planner.name, "num_proposals": planner.num_proposals, "context_dim": planner.context_dim,
               **summary, "seconds": round(time.perf_counter() - t0, 1)}
    for key, value in summary.items():
        print(f"{key:>24}: {value:.4f}" if isinstance(value, float) else f"{key:>24}: {value}")
    line = json_text(summary)  # NaN (an undefined rate) -> null: strict JSON
    if args.json:
        Path(args.json).write_text(line + "\n")
    print(line)
    return 0


def cmd_propose(args) -> int:
    planner = make_planner(args)
    n = 0
    batch = []
    with BagWriter(args.out) as writer, progress(total=_scene_total(args.scenes, args.max_scenes), quiet=args.quiet,
                                                  desc="proposing", unit="scene") as bar:
        def flush():
            for scene, pool in zip(batch, planner.propose_batch(batch), strict=False):
                writer.write_scene(scene)
                writer.write_pool(pool)
            bar.update(len(batch))

        for scene in _scenes(args.scenes, args.max_scenes):
            batch.append(scene)
            n += 1
            if len(batch) >= 256:
                flush()
                batch = []
        if batch:
            flush()
    print(json_text({"bag": args.out, "scenes": n, "planner": planner.name}))
    return 0


def cmd_import(args) -> int:
    logged = LoggedPoolPlanner.from_npz(args.npz, args.name)
    n = missing = 0
    with BagWriter(args.out) as writer:
        for scene in _scenes(args.scenes, None):
            if scene.token not in logged:
                missing += 1
                continue
            writer.write_scene(scene)
            writer.write_pool(logged.propose(scene))
            n += 1
        if n == 0:  # raised inside the writer: nothing is written
            raise ValueError(f"import-pools: no scene of {args.scenes!r} has a pool in {args.npz!r}")
    print(json_text({"bag": args.out, "scenes": n, "scenes_without_pool": missing,
                      "pools_without_scene": len(logged) - n, "planner": logged.name}))
    return 0


def _bench_scenes(path: str | None, procedural_logs: int) -> tuple[list, str]:
    default = CHECKOUT / "bags" / "procedural_test"
    if path is None and default.is_dir():
        path = str(default)
    if path is not None:
        return list(read_scenes(path)), path
    scenes = list(generate_scenes("val", procedural_logs, 0, load_config(CHECKOUT / "config" / "scenes.yaml")))
    return scenes, f"procedural val split, {procedural_logs} logs, seed 0"


def cmd_bench(args) -> int:
    from navscore_ros.core.inference import empty_cache
    from navscore_ros.core.planners.bench import BENCH_ENGINES, bench_planner_engines

    engines = parse_engines(args.engines, BENCH_ENGINES)  # bench_planner_engines runs on one thread
    scenes, source = _bench_scenes(args.scenes, args.procedural_logs)
    results = {}
    for profile in [p.strip() for p in args.profiles.split(",") if p.strip()]:
        ckpt = Path(args.checkpoint_dir) / f"{profile}.pt" if args.checkpoint_dir else None
        with empty_cache() if args.fresh_export else contextlib.nullcontext():
            r = bench_planner_engines(profile, scenes, engines, args.seconds, ckpt, args.batch_size)
        batched = r.pop("batched")
        parts = [f"{e} {f['pools_per_s']:.1f} pools/s (p50 {f['p50_ms']:.2f} ms, p99 {f['p99_ms']:.2f} ms, built in "
                 f"{f['build_s']:.2f} s, max |diff| to torch {f['max_abs_diff']:.1e})" for e, f in r.items()]
        speedup = r["onnx"]["pools_per_s"] / r["torch"]["pools_per_s"] if "onnx" in r else None
        print(f"{profile}, one scene per call, 1 thread (featurise + network + CandidatePool; {len(scenes)} scenes of "
              f"{source}): " + "; ".join(parts) + (f"; onnx is {speedup:.2f}x torch eager" if speedup else ""))
        print(f"{profile}, batched ({args.batch_size} scenes per call), 1 thread: "
              + "; ".join(f"{e} {v:.1f} pools/s" for e, v in batched.items()))
        runtime = "onnx" if "onnx" in r else "torch"
        results[f"{profile}_pools_per_s"] = round(r[runtime]["pools_per_s"], 1)
        for e, f in r.items():
            if e != runtime:
                results[f"{profile}_{e}_pools_per_s"] = round(f["pools_per_s"], 1)
        if speedup:
            results[f"{profile}_onnx_speedup"] = round(speedup, 2)
        results[f"{profile}_batched_pools_per_s"] = round(batched[runtime], 1)
        if "torch" in batched and runtime != "torch":
            results[f"{profile}_batched_torch_pools_per_s"] = round(batched["torch"], 1)
    print(json_text({"engine": "onnx" if "onnx" in engines else "torch", "threads": 1, **results}))
    return 0
