"""``navscore scenes ...`` (generate, import-scenarionet, stats), ``navscore render`` and ``navscore bench scenes``.

- ``scenes generate --split S --logs N --seed K --out DIR [--config FILE]``: procedural NAVSIM-like logs
  (``navscore_ros.core.data.procedural``) written as one scene bag at DIR.
- ``scenes import-scenarionet FILE_OR_DIR... --out DIR [--stride S] [--ego-reference R]``: real recorded scenes
  (``navscore_ros.core.data.scenarionet.import_scenarionet``); bad items are skipped and counted.
- ``scenes stats DIR [--labels] [--worst K]``: counts, feature rates, EC coverage and the human's fail rates
  (with the K worst scenes per sub-score) of every scene bag under DIR (JSON last line).
- ``render BAG --token T --out FILE.png [--planner P]``: one scene (and its pool from the bag) as a PNG.
- ``bench scenes --logs N``: generation throughput; last line ``{"scenes_per_s": ...}``.
"""

from __future__ import annotations

import argparse
import itertools
import tempfile
import time
from pathlib import Path

from navscore_ros.cli.progress import add_quiet_argument, show_progress
from navscore_ros.core.data.bags import BagWriter, read_pools, read_scenes
from navscore_ros.core.data.procedural import GenerationReport, generate_scenes, load_config
from navscore_ros.core.data.procedural.stats import scene_stats
from navscore_ros.core.data.scenarionet import import_scenarionet
from navscore_ros.core.data.scenarionet.importer import add_import_arguments
from navscore_ros.core.planners import load_planner
from navscore_ros.core.planners.config import PROFILES
from navscore_ros.foundation.files import json_text


def register(subparsers, bench) -> None:
    scenes = subparsers.add_parser("scenes", help="scene sources: procedural logs, ScenarioNet import, stats")
    sub = scenes.add_subparsers(dest="scenes_command", metavar="SUBCOMMAND")
    scenes.set_defaults(func=lambda args: scenes.print_help() or 2)

    gen = sub.add_parser("generate", help="procedural NAVSIM-like driving logs -> scene bag")
    gen.add_argument("--split", required=True, choices=("train", "val", "test"))
    gen.add_argument("--logs", type=int, required=True, help="number of logs (20-40 s each, ~40-70 scenes)")
    gen.add_argument("--seed", type=int, default=0)
    gen.add_argument("--out", type=Path, required=True, help="bag directory to write")
    gen.add_argument("--config", type=Path, default=None, help="YAML overriding config/scenes.yaml defaults")
    gen.add_argument("--first-log", type=int, default=0, help="index of the first log (to extend a split)")
    gen.add_argument("--replace", action="store_true",
                     help="replace the bag files (metadata.yaml, *.mcap) in an existing DIR, keeping other files")
    gen.add_argument("--quiet", "--no-progress", dest="quiet", action="store_true",
                     help="no progress bar (there is none either when stderr is not a terminal)")
    gen.set_defaults(func=_generate)

    imp = sub.add_parser("import-scenarionet", help="ScenarioNet scenario pickles -> scene bag")
    imp.add_argument("paths", nargs="+", type=Path, help="scenario .pkl files or directories of them")
    imp.add_argument("--out", type=Path, required=True)
    imp.add_argument("--replace", action="store_true",
                     help="replace the bag files (metadata.yaml, *.mcap) of an existing DIR, keeping other files "
                          "(the old bag stays untouched unless the import succeeds)")
    add_import_arguments(imp)
    add_quiet_argument(imp)
    imp.set_defaults(func=_import)

    stats = sub.add_parser("stats", help="scene/log counts, agents per scene, feature rates (+ human EPDMS)")
    stats.add_argument("dir", type=Path, help="a bag directory, a .mcap file, or a directory holding bags")
    stats.add_argument("--labels", action="store_true", help="also score the human trajectories (EPDMS)")
    stats.add_argument("--max-scenes", type=int, default=0, help="stop after this many scenes (0 = all)")
    stats.add_argument("--worst", type=int, default=0, metavar="K",
                       help="with --labels: list the K lowest-scoring scenes (token, log) of every sub-score")
    add_quiet_argument(stats)
    stats.set_defaults(func=_stats)

    render = subparsers.add_parser("render", help="draw one scene of a bag (ego frame) to a PNG")
    render.add_argument("bag", type=Path)
    render.add_argument("--token", default=None, help="scene token (default: the first scene)")
    render.add_argument("--out", type=Path, required=True)
    render.add_argument("--planner", default=None,
                        help="overlay this planner's pool: the one recorded in the bag, else (dd20, mf8) run the "
                             "shipped built-in planner on the scene")
    render.add_argument("--select", type=int, default=None, help="highlight pool candidate INDEX as the selection")
    render.set_defaults(func=_render)

    b = bench.add_parser("scenes", help="procedural scene generation throughput (one core)")
    b.add_argument("--logs", type=int, default=8)
    b.add_argument("--seed", type=int, default=0)
    b.add_argument("--split", default="train", choices=("train", "val", "test"))
    b.add_argument("--config", type=Path, default=None)
    b.add_argument("--write", action="store_true", help="also write the scenes to a temporary bag")
    b.set_defaults(func=_bench)


def _write_bag(out: Path, scenes, replace: bool) -> int:
    """Write ``scenes`` as a bag at ``out`` (``BagWriter``: staged, moved into place only when complete and
    non-empty; an existing DIR is refused unless ``replace``, which swaps its bag files and keeps the rest)."""
    with BagWriter(out, replace=replace) as writer:
        for scene in scenes:
            writer.write_scene(scene)
    return writer.count


def _generate(args: argparse.Namespace) -> int:
    if args.logs < 1:
        raise ValueError(f"--logs must be at least 1 (got {args.logs}): a bag without scenes is never written")
    cfg = load_config(args.config)
    report = GenerationReport()
    t = time.perf_counter()
    scenes = generate_scenes(args.split, args.logs, args.seed, cfg, report, first_log=args.first_log,
                             progress=show_progress(args.quiet))
    n = _write_bag(args.out, scenes, args.replace)
    dt = time.perf_counter() - t
    print(f"scenes generate: {report.logs} log(s), {n} scene(s) of split {args.split!r} written to {args.out} "
          f"in {dt:.1f} s; {report.skipped_no_route} window(s) without a route skipped")
    print(json_text({"logs": report.logs, "scenes": n, "skipped_no_route": report.skipped_no_route,
                      "out": str(args.out)}))
    return 0


def _import(args: argparse.Namespace) -> int:
    report = import_scenarionet(args.paths, args.out, stride_s=args.stride, ego_reference=args.ego_reference,
                                replace=args.replace, progress=show_progress(args.quiet))
    print(report.summary())
    references = {Path(f).name: {"point": r.point, "because": r.because, "slip_d_m": round(r.slip_d, 4),
                                 "slip_samples": r.samples} for f, r in report.ego_references.items()}
    print(json_text({"files": report.files, "scenes": report.scenes_written, "skipped": report.skipped_count,
                      "out": str(args.out), "ego_reference": references}))
    return 0


def find_bags(path: Path) -> list[Path]:
    """Bag directories (holding metadata.yaml) at or under ``path``, or ``path`` itself if it is a .mcap."""
    if path.is_file():
        return [path]
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such bag or directory")
    if (path / "metadata.yaml").exists():
        return [path]
    bags = sorted(p.parent for p in path.rglob("metadata.yaml"))
    if not bags:
        raise FileNotFoundError(f"{path}: no scene bag (metadata.yaml) found")
    return bags


def _stats(args: argparse.Namespace) -> int:
    bags = find_bags(args.dir)
    scenes = itertools.chain.from_iterable(read_scenes(b) for b in bags)
    if args.max_scenes > 0:
        scenes = itertools.islice(scenes, args.max_scenes)
    stats = scene_stats(scenes, labels=args.labels, progress=show_progress(args.quiet), worst=args.worst)
    stats["bags"] = [str(b) for b in bags]
    f = stats["fraction"]
    print(f"{stats['scenes']} scenes from {stats['logs']} logs in {len(bags)} bag(s); splits {stats['splits']}")
    print(f"tracks/scene {stats['tracks_per_scene']['mean']} (agents at t0 {stats['agents_at_t0_per_scene']['mean']}); "
          f"lead vehicle <=30 m {f['lead_vehicle_30m']:.1%}, junction {f['junction']:.1%}, "
          f"red light {f['red_light']:.1%}, curb <=2 m {f['curb_2m']:.1%}; "
          f"EC defined (previous frame) on {stats['ec_coverage']:.1%}")
    if "human" in stats:
        h = stats["human"]
        rates = ", ".join(f"{k} {'-' if v is None else f'{v:.1%}'}" for k, v in h["fail_rate"].items())
        print(f"human fail rates: {rates} (EC over {h['ec_scenes']} scenes; {h['ms_per_scene']} ms/scene; "
              f"reference: {h['reference']})")
        for k, rows in h.get("worst", {}).items():
            if rows:
                print(f"  worst {k}: " + ", ".join(f"{r['token']} ({r['log']}) {r['value']:.2f}" for r in rows))
    print(json_text(stats, sort_keys=True))
    return 0


def _render(args: argparse.Namespace) -> int:
    from navscore_ros.core.render import render_scene  # imports matplotlib: only when drawing

    scene = None
    for s in read_scenes(args.bag):
        if args.token is None or s.token == args.token:
            scene = s
            break
    if scene is None:
        raise ValueError(f"{args.bag}: no scene with token {args.token!r}")
    pool = None
    if args.planner is not None:
        pool = next((p for p in read_pools(args.bag) if p.scene_token == scene.token and p.planner == args.planner), None)
        if pool is None:
            pool = _propose_builtin(args.planner, scene, args.bag)
    selection = None
    if args.select is not None:
        if pool is None:
            raise ValueError("--select needs --planner (the pool to select from)")
        if not 0 <= args.select < len(pool):
            raise ValueError(f"--select {args.select}: pool has {len(pool)} candidates")
        selection = pool.trajectories[args.select]
    out = render_scene(scene, args.out, pool=pool, selection=selection)
    print(f"rendered scene {scene.token} of {args.bag} to {out}")
    return 0


def _propose_builtin(planner: str, scene, bag):
    """The pool of a shipped built-in planner (dd20, mf8) for a scene whose bag holds no such pool."""
    if planner not in PROFILES:
        raise ValueError(f"{bag}: no {planner!r} pool for scene {scene.token!r}, and {planner!r} is not a built-in "
                         f"planner ({', '.join(sorted(PROFILES))}) that could propose one")
    return load_planner(profile=planner).propose(scene)


def _bench(args: argparse.Namespace) -> int:
    cfg = load_config(args.config)
    report = GenerationReport()
    t = time.perf_counter()
    if args.write:
        with tempfile.TemporaryDirectory() as tmp:
            n = _write_bag(Path(tmp) / "bench", generate_scenes(args.split, args.logs, args.seed, cfg, report), False)
    else:
        n = sum(1 for _ in generate_scenes(args.split, args.logs, args.seed, cfg, report))
    dt = time.perf_counter() - t
    print(f"bench scenes: {report.logs} logs, {n} scenes in {dt:.2f} s (one process, {'with' if args.write else 'no'} "
          f"bag writing)")
    print(json_text({"scenes_per_s": round(n / dt, 1), "scenes": n, "logs": report.logs, "seconds": round(dt, 3),
                      "write": bool(args.write)}))
    return 0
