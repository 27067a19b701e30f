"""`navscore train-scorer`, `navscore eval`, `navscore experiment` and `navscore bench scorer`.

- ``train-scorer --config config/scorer/<name>.yaml``: train one scorer on built datasets
  (``navscore dataset build``), checkpoint = the epoch with the best realised EPDMS on the val logs.
- ``eval --planner P --scorer CKPT --scenes BAG``: realised EPDMS of the planner's own pick, the
  scorer's pick (and a second scorer's) and best-of-N on consecutive scenes; last line JSON.
- ``experiment --config config/experiments/<name>.yaml --out runs/NAME``: the paper's Tables 2-5;
  ``--executor ray --address HOST:PORT`` builds its datasets on a running Ray cluster.
- ``bench scorer``: single-pool latency (one thread) and training rows/s; the shipped scorers on the runtime's
  inference engine (ONNX Runtime) beside torch eager, in turns in the same process; last line JSON.

torch is imported inside the command functions (``navscore --help`` does not load it).
"""

from __future__ import annotations

import json
import shlex
import shutil
import sys
from pathlib import Path

import yaml

from navscore_ros.cli.options import parse_engines
from navscore_ros.cli.progress import add_quiet_argument, show_progress
from navscore_ros.core.metric import SUBSCORES
from navscore_ros.core.scorer.evaluate import component_table, gap_closed, write_scene_csv
from navscore_ros.core.scorer.executors import EXECUTORS
from navscore_ros.core.scorer.experiment import ExperimentConfig, run_experiment
from navscore_ros.foundation import config
from navscore_ros.foundation.checks import check_output_dir, check_output_file
from navscore_ros.foundation.files import json_text, jsonable
from navscore_ros.foundation.paths import CHECKOUT, repo_path

CPU_CONFIG = CHECKOUT / "config" / "scorer" / "cpu.yaml"
PAPER_CONFIG = CHECKOUT / "config" / "scorer" / "paper.yaml"


def register(subparsers, bench) -> None:
    _register_train(subparsers)
    _register_eval(subparsers)
    _register_experiment(subparsers)
    _register_bench(bench)


def _register_train(subparsers) -> None:
    t = subparsers.add_parser("train-scorer", help="train a scorer on built datasets (config/scorer/*.yaml)")
    t.add_argument("--config", default=str(CPU_CONFIG), help="YAML with a 'scorer:' mapping (TrainConfig)")
    t.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override one config value (YAML value; repeatable), e.g. --set planner=mf8 --set epochs=5")
    t.add_argument("--out", required=True, help="checkpoint path (.pt; .json sidecar and .epochs.csv beside it)")
    add_quiet_argument(t)
    t.set_defaults(func=cmd_train)


def _register_eval(subparsers) -> None:
    e = subparsers.add_parser("eval", help="realised EPDMS: own pick vs scorer pick vs best-of-N on a scene bag")
    e.add_argument("--planner", required=True, choices=("dd20", "mf8"))
    e.add_argument("--scorer", default=None,
                   help="scorer checkpoint (default checkpoints/scorers/<planner>_default.pt, chosen on val logs)")
    e.add_argument("--against", default=None,
                   help="a second scorer (e.g. the design one): adds (scorer - against) / (ceiling - against)")
    e.add_argument("--switch-margin", type=float, default=None, metavar="M",
                   help="keep the planner's own pick unless the best composed score is more than M above it "
                        "(default: the checkpoint's own; 0 = the argmax)")
    e.add_argument("--exact", default=None, metavar="LIST",
                   help="components --scorer computes exactly, comma-separated from DAC,DDC,EP,LK,HC,EC "
                        "('all' = the six, 'none' = every one predicted; default: the checkpoint's own)")
    e.add_argument("--scenes", required=True, nargs="+", help="scene bag(s), consecutive scenes of whole logs")
    e.add_argument("--checkpoint", default=None, help="planner checkpoint (default: the shipped one)")
    e.add_argument("--dataset", default=None,
                   help="keep the pools + labels in this dataset directory (resumable); default: a temporary one")
    e.add_argument("--max-scenes", type=int, default=None)
    e.add_argument("--workers", type=int, default=1)
    e.add_argument("--csv", default=None, help="per-scene CSV (picks, realised EPDMS and components)")
    e.add_argument("--device", default="cpu")
    e.add_argument("--calibration", action="store_true",
                   help="also say how the predictions drive the picks (EP head per label bin, gates vs progress)")
    add_quiet_argument(e)
    e.set_defaults(func=cmd_eval)


def _register_experiment(subparsers) -> None:
    """``experiment`` and ``report`` (the page of an experiment run)."""
    x = subparsers.add_parser("experiment", help="the paper's Tables 2-5 on our scenes (config/experiments/*.yaml)")
    x.add_argument("--config", required=True)
    x.add_argument("--out", required=True, help="run directory (resumable: finished steps are reused)")
    x.add_argument("--export", default=None,
                   help="copy each planner's plain and design scorer (first seed) to this directory, e.g. "
                        "checkpoints/scorers")
    x.add_argument("--executor", default="local", choices=EXECUTORS,
                   help="how the datasets are built: local (the config's workers processes) | ray")
    x.add_argument("--address", default=None, help="--executor ray: address of a running Ray cluster")
    add_quiet_argument(x)
    x.set_defaults(func=cmd_experiment)

    r = subparsers.add_parser("report", help="one static HTML page of an experiment run (tables, per-window rows "
                                             "to filter, each window's figure): RUN_DIR/report/index.html")
    r.add_argument("run", help="an experiment run directory (navscore experiment --out RUN_DIR)")
    r.add_argument("--out", default=None, help="directory of the page (default RUN_DIR/report)")
    r.add_argument("--no-figures", action="store_true", help="rows and tables only, no per-window figure")
    r.add_argument("--workers", type=int, default=1, help="processes drawing the figures")
    r.set_defaults(func=cmd_report)


def _register_bench(bench) -> None:
    b = bench.add_parser("scorer", help="scorer inference latency (pool of 20, one thread) and training rows/s")
    b.add_argument("--seconds", type=float, default=3.0, help="measuring time per figure")
    b.add_argument("--configs", default="cpu,paper", help="cpu (config/scorer/cpu.yaml) and/or paper")
    b.add_argument("--context-dim", type=int, default=256, help="context width (256 dd20, 128 mf8)")
    b.add_argument("--eager", action="store_true", help="also time nine eager nn.TransformerDecoders (the baseline)")
    b.add_argument("--select-planner", default="dd20", choices=("dd20", "mf8", "none"),
                   help="also time the shipped default scorer's whole pick on real pools (network + exact "
                        "components + memory, one thread); none = skip")
    b.add_argument("--select-scenes", type=int, default=30, help="scenes per bag for the whole-pick figure")
    b.add_argument("--engines", default="onnx,torch",
                   help="inference engines to time on the shipped scorers, in turns in one process: onnx (the "
                        "runtime's), torch (eager), jit (trace + freeze), compile (torch.compile), onnx-all "
                        "(ONNX Runtime's 'all' optimisations); 'all' = every one; 'none' = skip")
    b.add_argument("--engine-planners", default="dd20,mf8", help="whose shipped scorers the engines run (pools of "
                                                                "20 / 8)")
    b.add_argument("--engine-variants", default="default,plain,design", help="which shipped scorers of each planner")
    b.add_argument("--engine-scenes", type=int, default=30, help="real pools (bags/procedural_test) the engines cycle")
    b.add_argument("--fresh-export", action="store_true",
                   help="export the ONNX graphs into an empty cache (measures the first-use export time)")
    b.set_defaults(func=cmd_bench)


# ------------------------------------------------------------------------------------------ train
def load_train_config(path: str | Path, overrides: list[str]):
    from navscore_ros.core.scorer.train import TrainConfig

    data = config.apply_overrides(config.read_yaml(path, "scorer", what="scorer config"), overrides)
    for k in ("train", "val"):  # dataset paths may name the planner: runs/datasets/{planner}_train
        if isinstance(data.get(k), str):
            data[k] = data[k].format(planner=data.get("planner", ""))
    return TrainConfig.from_dict(data)


def _command() -> str:
    return "navscore " + " ".join(shlex.quote(a) for a in sys.argv[1:]) if sys.argv[1:] else ""


def cmd_train(args) -> int:
    from navscore_ros.core.scorer.dataset import load_dataset
    from navscore_ros.core.scorer.train import train_scorer

    cfg = load_train_config(args.config, args.set)
    check_output_file(args.out, "--out")  # before the datasets are loaded and trained on
    train = load_dataset(_repo_path(cfg.train), sources=cfg.sources)
    val = load_dataset(_repo_path(cfg.val), sources=())
    res = train_scorer(train, val, cfg, args.out, progress=show_progress(args.quiet), command=_command())
    size = Path(args.out).stat().st_size / 1e6
    print(f"wrote {args.out} ({size:.2f} MB): epoch {res.best_epoch} of {cfg.epochs}, val EPDMS {res.best_val_epdms:.4f}")
    print(json_text({"checkpoint": args.out, "best_epoch": res.best_epoch,
                     "best_val_epdms": round(res.best_val_epdms, 5), "size_mb": round(size, 2),
                     "train_seconds": round(res.meta["train_seconds"], 1)}))
    return 0


def _repo_path(p: str | Path) -> Path:
    """A dataset path as given (relative to the working directory) when it exists, else relative to the repo."""
    return Path(p) if Path(p).exists() else repo_path(p)


# ------------------------------------------------------------------------------------------ eval
def cmd_eval(args) -> int:
    from navscore_ros.core.scorer.eval_run import EvalRequest, evaluate_scorer
    from navscore_ros.core.scorer.evaluate import calibration_lines

    run = evaluate_scorer(EvalRequest(
        planner=args.planner, scenes=tuple(args.scenes), scorer=args.scorer, against=args.against,
        exact=args.exact, switch_margin=args.switch_margin, checkpoint=args.checkpoint, dataset=args.dataset,
        max_scenes=args.max_scenes, workers=args.workers, device=args.device, calibration=args.calibration,
        csv=args.csv), progress=show_progress(args.quiet))
    for warning in run.warnings:
        print(warning, file=sys.stderr)
    print(eval_header(run, args.scenes, args.planner))
    if run.calibration is not None:  # before the report: its last line is the JSON one
        for line in calibration_lines(run.calibration):
            print(line)
    print_report(run.evaluation, run.scorer.name, run.against, args.csv, run.seconds)
    return 0


def eval_header(run, scenes: list[str], planner: str) -> str:
    """The first line of ``navscore eval``: which scenes, planner and scorer, deployed how."""
    return (f"{run.evaluation.scenes} scenes of {', '.join(scenes)} ({run.logs} logs), planner {planner}, scorer "
            f"{run.scorer} (trained on {', '.join(run.sources)}"
            f"{'; exact ' + ' '.join(run.exact) if run.exact else ''}"
            f"{f'; switch margin {run.margin:g}' if run.margin else ''}); "
            "deployed in time order, EC of each policy against its own previous pick; percent")


def print_report(ev, scorer_name: str, against: tuple[str, dict] | None = None, csv: str | None = None,
                 seconds: float | None = None) -> dict:
    """The table of ``navscore eval`` and ``navscore eval-bag`` (per component: own pick, scorer, [against],
    best-of-N, gap closed), the deployed NC/DAC-failing rates, the per-scene CSV, and the last-line JSON
    (returned too)."""
    s = ev.summary()
    own, sc, best = s["own_pick"], s["scorer"], s["best_of_n"]
    rows = [("planner own pick", own), (f"scorer {scorer_name}", sc)]
    extra = {}
    if against is not None:
        rows.append((f"against {against[0]}", against[1]))
        extra["against_epdms"] = against[1]["EPDMS"]
        extra["gap_closed_vs_against"] = gap_closed(sc["EPDMS"], against[1]["EPDMS"], best["EPDMS"])
    rows.append(("best-of-N (ceiling)", best))
    cols = [*SUBSCORES, "EPDMS"]
    rows.append(("gap closed vs own pick", {c: gap_closed(sc[c], own[c], best[c]) for c in cols}))
    if against is not None:
        rows.append(("gap closed vs against", {c: gap_closed(sc[c], against[1][c], best[c]) for c in cols}))
    print(component_table(rows))
    for name, r in rows:
        if "fail_NC" not in r:
            continue
        print(f"{name:>28}: EPDMS {100 * r['EPDMS']:.2f}  deployed NC-failing {100 * r['fail_NC']:.2f} %  "
              f"DAC-failing {100 * r['fail_DAC']:.2f} %")
    worse, better = ev.versus_own()
    print(f"windows where the scorer's pick is worse / better than the own pick: {100 * worse:.1f} % / "
          f"{100 * better:.1f} % of {ev.scenes}")
    extra["worse_than_own"], extra["better_than_own"] = worse, better
    print(f"gap closed (scorer - own pick) / (ceiling - own pick): {100 * s['gap_closed']:+.1f} %"
          + (f"; (scorer - against) / (ceiling - against): {100 * extra['gap_closed_vs_against']:+.1f} %"
             if against is not None else "") + (f"; {seconds:.1f} s" if seconds is not None else ""))
    if csv:
        write_scene_csv(csv, ev)
        print(f"per-scene CSV: {csv}")
    last = jsonable({**ev.last_line(), **extra})
    print(json_text(last))
    return last


# ------------------------------------------------------------------------------------------ experiment
def cmd_experiment(args) -> int:
    cfg = ExperimentConfig.load(args.config)
    check_output_dir(args.out, "--out")
    check_output_dir(args.export, "--export")  # written at the very end of a long run: checked first
    res = run_experiment(cfg, args.out, progress=show_progress(args.quiet), executor=args.executor,
                         address=args.address)
    print((Path(args.out) / "tables.md").read_text())
    if args.export:
        export_scorers(res, cfg, Path(args.out), Path(args.export), _command())
    last = {}
    for planner, rows in res["aggregate"].items():
        for test, r in rows.items():
            for v in ("own_pick", "best_of_n", *cfg.variants, "default"):
                if v in r:
                    last[f"{planner}/{test}/{v}"] = round(r[v]["EPDMS"]["mean"], 5)
    print(json_text({"out": args.out, "seconds": res["seconds"], "epdms": last}))
    return 0


def cmd_report(args) -> int:
    from navscore_ros.core.scorer.report import write_report

    page = write_report(args.run, args.out, figures=not args.no_figures, workers=args.workers)
    print(json_text({"report": str(page)}))
    return 0


def export_scorers(res: dict, cfg: ExperimentConfig, out: Path, dest: Path, command: str = "") -> None:
    """Copy the plain and the design scorer of each planner (first seed) with their sidecars to ``dest``,
    and the planner's default (``<planner>_default.pt``): the variant chosen on the val logs
    (``experiment.choose_default``), saved with its deployment's exact components in its meta. Every
    sidecar gains ``reproduce``: the experiment command that made it. A planner without a default (no
    variant beats its own pick on val) gets none, and an earlier one is removed. With folds the default is
    the scorer trained on every real log too (``shipped``), its meta carrying the folds' numbers of the same
    deployment (``measured``); there is no single plain or design scorer to copy."""
    from navscore_ros.core.scorer.experiment import VARIANTS, trained_variant
    from navscore_ros.core.scorer.model import load_scorer, save_scorer

    dest.mkdir(parents=True, exist_ok=True)
    seed = cfg.seeds[0]
    for planner in cfg.planners:
        for variant in ("plain", "design"):
            src = out / "scorers" / f"{planner}_{variant}_s{seed}.pt"
            if not src.is_file():
                continue
            for suffix in (".pt", ".json", ".epochs.csv"):
                s = src.with_suffix(suffix)
                if s.is_file():
                    shutil.copyfile(s, dest / f"{planner}_{variant}{suffix}")
            side = dest / f"{planner}_{variant}.json"
            meta = json.loads(side.read_text())
            meta["reproduce"] = command
            side.write_text(json_text(meta, indent=2) + "\n")
            print(f"exported {src} -> {dest / f'{planner}_{variant}.pt'}")
        choice = res["planners"][planner].get("default") or {}
        target = dest / f"{planner}_default.pt"
        if not choice.get("variant"):
            for suffix in (".pt", ".json", ".epochs.csv"):
                target.with_suffix(suffix).unlink(missing_ok=True)
            print(f"{planner}: no default exported (no variant beats the own pick on the val logs)")
            continue
        variant = choice["variant"]
        shipped = res["planners"][planner].get("shipped")  # with folds: the default trained on every real log
        src = Path(shipped["checkpoint"]) if shipped else out / "scorers" / f"{planner}_{trained_variant(variant)}_s{seed}.pt"
        model, mcfg, meta = load_scorer(src)
        chosen = {k: v for k, v in choice.items() if k != "eval"}  # the choice, not the test numbers
        meta.update(exact=list(VARIANTS[variant].exact), switch_margin=choice["switch_margin"], variant=variant,
                    chosen_on_val=chosen, reproduce=command)
        if shipped:  # its measured quality: the same deployment's out-of-fold numbers (it has no test set of its own)
            meta["measured"] = measured_quality(res, cfg, planner)
        save_scorer(target, model, mcfg, meta)
        target.with_suffix(".json").write_text(json_text(meta, indent=2) + "\n")
        if src.with_suffix(".epochs.csv").is_file():
            shutil.copyfile(src.with_suffix(".epochs.csv"), target.with_suffix(".epochs.csv"))
        print(f"exported {src} as {target} (variant {variant}, switch margin {choice['switch_margin']:g}, chosen on "
              "the val logs)")


def measured_quality(res: dict, cfg: ExperimentConfig, planner: str) -> dict:
    """Per test set of a run with folds: EPDMS of the own pick, the default deployment (mean and std over
    seeds, 90 % interval over logs) and best-of-N, as measured by the folds' scorers of the same deployment
    (on the real logs out of fold: scorers that never saw the window's log)."""
    out = {"protocol": f"{cfg.folds['k']} folds by log over {cfg.folds['bags']}, seeds {list(cfg.seeds)} "
                       "(docs/SCORER.md, \"Real logs\")"}
    for test, rows in res["aggregate"][planner].items():
        if test == "val" or "default" not in rows:
            continue
        iv = rows.get("intervals", {})
        out[test] = {k: {"EPDMS": rows[k]["EPDMS"]["mean"], "std": rows[k]["EPDMS"]["std"],
                         **({"lo": iv[k]["lo"], "hi": iv[k]["hi"], "logs": iv[k]["logs"],
                             "windows": iv[k]["windows"]} if k in iv else {})}
                     for k in ("own_pick", "default", "best_of_n")}
    return out


# ------------------------------------------------------------------------------------------ bench
def cmd_bench(args) -> int:
    from navscore_ros.core.scorer.bench import bench_eager_reference, bench_scorer
    from navscore_ros.core.scorer.model import ScorerConfig

    results = {}
    for name in [c.strip() for c in args.configs.split(",") if c.strip() and c.strip() != "none"]:
        path = {"cpu": CPU_CONFIG, "paper": PAPER_CONFIG}.get(name)
        if path is None:
            raise ValueError(f"--configs: unknown config {name!r} (cpu, paper)")
        model = dict((yaml.safe_load(path.read_text()) or {}).get("scorer", {}).get("model", {}))
        if model.get("width") == "context":
            model["width"] = args.context_dim
        cfg = ScorerConfig(context_dim=args.context_dim, **model)
        r = bench_scorer(cfg, seconds=args.seconds)
        line = (f"{name}: width {cfg.width}, ffn {cfg.ffn}, {cfg.layers} layers, {r['parameters'] / 1e6:.2f} M "
                f"parameters, random weights, torch eager: pool of {r['pool']} with {r['tokens']} context tokens on 1 "
                f"thread: p50 {r['p50_ms']:.2f} ms, "
                f"p99 {r['p99_ms']:.2f} ms; training {r['train_rows_per_s']:.0f} rows/s on 2 threads")
        if args.eager:
            eager = bench_eager_reference(cfg, r["pool"], r["tokens"], args.seconds)
            line += f"; nine eager decoders p50 {eager:.2f} ms ({eager / r['p50_ms']:.1f}x the grouped form)"
            r["eager_p50_ms"] = eager
        print(line)
        results[name] = r
    last = {}
    if results:
        first = results[next(iter(results))]
        last = {"p50_ms": round(first["p50_ms"], 3), "p99_ms": round(first["p99_ms"], 3),
                "train_rows_per_s": round(first["train_rows_per_s"], 1)}
    for name, r in list(results.items())[1:]:
        last[f"{name}_p50_ms"] = round(r["p50_ms"], 3)
        last[f"{name}_train_rows_per_s"] = round(r["train_rows_per_s"], 1)
    if args.select_planner != "none":
        from navscore_ros.core.scorer.bench import bench_select

        bags = {"procedural_test": str(CHECKOUT / "bags" / "procedural_test"), "nuscenes_mini": str(CHECKOUT / "bags" / "nuscenes_mini")}
        sel = bench_select(args.select_planner, bags, args.select_scenes)
        for name in bags:
            r = sel[name]
            print(f"select {args.select_planner} ({sel['scorer']}, exact {' '.join(sel['exact']) or 'none'}), pool of "
                  f"{sel['pool']}, {name}, 1 thread: network p50 {r['network']['p50_ms']:.2f} ms, exact components "
                  f"p50 {r['exact']['p50_ms']:.2f} ms, whole select p50 {r['select']['p50_ms']:.2f} ms "
                  f"(p99 {r['select']['p99_ms']:.2f} ms); as scorer_node splits it: the scene prepared when it "
                  f"arrives p50 {r['prepare']['p50_ms']:.2f} ms, then the pool's select p50 "
                  f"{r['prepared select']['p50_ms']:.2f} ms (p99 {r['prepared select']['p99_ms']:.2f} ms)")
            for part in ("network", "exact", "prepare", "select", "prepared select"):
                key = part.replace(" ", "_")
                last[f"select_{name}_{key}_p50_ms"] = round(r[part]["p50_ms"], 3)
                if part in ("select", "prepared select"):
                    last[f"select_{name}_{key}_p99_ms"] = round(r[part]["p99_ms"], 3)
    last.update(_bench_engines(args))
    print(json_text(last))
    return 0


def _bench_engines(args) -> dict:
    """The shipped scorers on each of ``--engines`` (printed; returns the JSON fields)."""
    import contextlib

    from navscore_ros.core.inference import empty_cache
    from navscore_ros.core.scorer.bench import BENCH_ENGINES, bench_engines

    engines = parse_engines(args.engines, BENCH_ENGINES, allow_none=True)
    if not engines:
        return {}
    if "torch" not in engines:
        engines = (*engines, "torch")  # the baseline, always beside the figure
    variants = tuple(v.strip() for v in args.engine_variants.split(",") if v.strip())
    out: dict = {"engine_threads": 1}
    with empty_cache() if args.fresh_export else contextlib.nullcontext():
        for planner in [p.strip() for p in args.engine_planners.split(",") if p.strip() and p.strip() != "none"]:
            r = bench_engines(planner, variants, engines, scenes=args.engine_scenes, seconds=args.seconds)
            for variant in variants:
                figures = r[variant]
                torch_p50 = figures["torch"]["p50_ms"]
                parts = [f"{e} p50 {f['p50_ms']:.3f} ms, p99 {f['p99_ms']:.3f} ms (built in {f['build_s']:.2f} s, "
                         f"max |diff| to torch {f['max_abs_diff']:.1e})" for e, f in figures.items()]
                runtime = figures.get("onnx")
                ratio = f"; onnx is {torch_p50 / runtime['p50_ms']:.2f}x torch eager (p50)" if runtime else ""
                print(f"engines {planner}_{variant}, pool of {r['pool']}, {r['scenes']} real pools, 1 thread: "
                      + "; ".join(parts) + ratio)
                for e, f in figures.items():
                    key = f"engine_{planner}_{variant}_{e.replace('-', '_')}"
                    out[f"{key}_p50_ms"] = round(f["p50_ms"], 3)
                    out[f"{key}_p99_ms"] = round(f["p99_ms"], 3)
                    if e != "torch":
                        out[f"{key}_build_s"] = round(f["build_s"], 2)
                if runtime:
                    out[f"engine_{planner}_{variant}_onnx_speedup"] = round(torch_p50 / runtime["p50_ms"], 2)
    return out
