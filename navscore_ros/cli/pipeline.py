"""`navscore run-pipeline`, `navscore eval-bag` and `navscore bench pipeline`: the live graph and its recording.

- ``run-pipeline --scenes BAG --planner P [--scorer CKPT] --out runs/NAME [--paced | --rate HZ]``: replay ->
  planner -> scorer -> recorder as separate processes on a private ROS domain (``navscore_ros/ros/pipeline.py``);
  prints the counts; the recording is ``runs/NAME/bag``. Every argument and input is checked before a node
  starts (one ``cannot start: ...`` line, exit 2; an earlier run's ``--out`` is refused and left as it was); a
  node failing while running is one ``error: ...`` line (exit 2) and Ctrl-C one line (exit 130), each saying
  what was recorded.
- ``eval-bag runs/NAME``: offline EPDMS of the recorded selections (``core/scorer/recorded.py``), the table of
  ``navscore eval``; with ``--figure``, one scene where the scorer's pick differs from the planner's.
- ``bench pipeline``: scenes/s end to end and per-hop latency; last line JSON.
"""

from __future__ import annotations

import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from navscore_ros.cli.progress import add_quiet_argument, progress
from navscore_ros.foundation.checks import check_output_file
from navscore_ros.foundation.files import json_text


def register(subparsers, bench) -> None:
    r = subparsers.add_parser("run-pipeline", help="replay -> planner -> scorer -> recorder, live, on a private "
                                                   "ROS domain; records runs/NAME/bag")
    r.add_argument("--scenes", required=True, help="scene bag to replay")
    r.add_argument("--planner", required=True, choices=("dd20", "mf8"))
    r.add_argument("--scorer", default="", help="scorer checkpoint (default: the shipped default scorer of the "
                                                 "planner, checkpoints/scorers/<planner>_default.pt)")
    r.add_argument("--out", required=True, help="run directory: bag/, logs/, stats/, pipeline.json")
    pace = r.add_mutually_exclusive_group()
    pace.add_argument("--paced", action="store_true", default=True,
                      help="publish the next scene when a selection comes back (default)")
    pace.add_argument("--rate", type=float, default=None, metavar="HZ", help="publish at a fixed rate instead")
    r.add_argument("--max-in-flight", type=int, default=4, help="paced: scenes awaiting their selection at once")
    r.add_argument("--max-scenes", type=int, default=0, help="replay only the first N scenes (0 = all)")
    r.add_argument("--timeout", type=float, default=600.0,
                   help="give up after this many seconds (at least 30: the nodes take about 10 s to start)")
    r.add_argument("--domain", type=int, default=None, help="ROS_DOMAIN_ID (default: a free one, reserved)")
    r.add_argument("--device", default="cpu", help="planner and scorer device: cpu | cuda | auto")
    r.set_defaults(func=cmd_run_pipeline)

    e = subparsers.add_parser("eval-bag", help="offline EPDMS of a recorded run: own pick / scorer / best-of-N")
    e.add_argument("run", help="run directory (runs/NAME, holding bag/) or the recorded bag")
    e.add_argument("--csv", default=None, help="per-scene CSV (picks, realised EPDMS and components)")
    e.add_argument("--figure", default=None, help="PNG of one scene where the scorer's pick differs from the planner's")
    add_quiet_argument(e)
    e.set_defaults(func=cmd_eval_bag)

    b = bench.add_parser("pipeline", help="replay -> planner -> scorer -> recorder: scenes/s and per-hop latency")
    b.add_argument("--scenes", default="bags/procedural_test", help="scene bag")
    b.add_argument("--max-scenes", type=int, default=60, help="the fixed slice: first N scenes")
    b.add_argument("--planner", default="dd20", choices=("dd20", "mf8"))
    b.add_argument("--max-in-flight", type=int, default=4)
    b.add_argument("--keep", default=None, help="keep the run directory here (default: a temporary one)")
    b.set_defaults(func=cmd_bench_pipeline)


def _config(args, out: str, **kw):
    from navscore_ros.ros.pipeline import PipelineConfig

    return PipelineConfig(scenes=args.scenes, planner=args.planner, out=out, scorer=getattr(args, "scorer", ""),
                          paced=getattr(args, "rate", None) is None,
                          rate_hz=10.0 if getattr(args, "rate", None) is None else args.rate,
                          max_in_flight=args.max_in_flight, max_scenes=args.max_scenes, **kw)


def cmd_run_pipeline(args) -> int:
    """Exit 0: every sent scene recorded; 1: some lost; 2: it could not start (one ``cannot start: ...`` line,
    nothing started or written) or failed while running (one ``error: ...`` line; the recording is kept);
    130: interrupted (one line saying what was recorded)."""
    from navscore_ros.ros.pipeline import PipelineError, PipelineStartError, recorded_state, run_pipeline

    cfg = _config(args, args.out, timeout_s=args.timeout, domain=args.domain, device=args.device)
    try:
        res = run_pipeline(cfg)
    except PipelineStartError as exc:
        print(f"navscore run-pipeline: cannot start: {exc}", file=sys.stderr)
        return 2
    except PipelineError as exc:
        print(f"navscore run-pipeline: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"navscore run-pipeline: interrupted (no node left running); {recorded_state(Path(args.out))}",
              file=sys.stderr)
        return 130
    print(f"pipeline: {res.line()}")
    summary = {**res.counts(), "seconds": round(res.seconds, 2), "domain": res.domain, "bag": str(res.bag),
               "scorer": res.scorer.get("scorers"), "exit_codes": res.exit_codes}
    (Path(args.out) / "pipeline.json").write_text(json_text(summary, indent=1) + "\n")
    print(json_text(res.counts()))
    return 0 if res.lost == 0 and res.sent > 0 else 1


def cmd_eval_bag(args) -> int:
    from navscore_ros.cli.scorer import print_report
    from navscore_ros.core.scorer.recorded import evaluate_recorded

    check_output_file(args.csv, "--csv")  # both are written after the whole recording is labelled
    check_output_file(args.figure, "--figure")
    t0 = time.perf_counter()
    with progress(quiet=args.quiet, desc="labeling", unit="scene") as bar:
        rec = evaluate_recorded(args.run, progress=bar.update)
    ev, run = rec.evaluation, rec.run
    print(f"{ev.scenes} recorded scenes of {run.bag} ({len(np.unique(ev.logs))} logs), planner {run.planner}, "
          f"scorer {run.scorer} ({run.composition}); EC of each policy against its own previous pick; percent")
    for what, tokens in (("recorded scenes without a selection (not evaluated)", rec.unselected),
                         ("selected scenes the labeler rejected", rec.skipped)):
        if tokens:
            print(f"warning: {len(tokens)} {what}: {', '.join(tokens[:3])}{' ...' if len(tokens) > 3 else ''}")
    if args.figure:
        print(_figure(rec, args.figure))
    print_report(ev, run.scorer.split("@")[0], None, args.csv, time.perf_counter() - t0)  # JSON last line
    return 0


def _figure(rec, path: str) -> str:
    """Draw the recorded scene where the scorer's pick gains the most realised EPDMS over the planner's own
    pick (or, when none gains, differs most); returns the line describing it."""
    from navscore_ros.core.render import draw_scene

    ev = rec.evaluation
    differ = np.flatnonzero(ev.scorer.picks != ev.own.picks)
    if not len(differ):
        return f"figure: the scorer picked the planner's own candidate in every scene; no figure written ({path})"
    gain = ev.scorer.epdms[differ] - ev.own.epdms[differ]
    s = int(differ[np.argmax(gain)])
    token = str(ev.tokens[s])
    scene = next(x for x in rec.run.scenes if x.token == token)
    pool = next(p for p in rec.run.pools if p.scene_token == token and p.planner == rec.run.planner)
    sel = next(x for x in rec.run.selections if x.scene_token == token)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(9, 5))
    own, pick = int(ev.own.picks[s]), int(ev.scorer.picks[s])
    draw_scene(ax, scene, pool=pool, show_pick=False, selections=[
        (pool.trajectories[own], f"planner's own pick #{own} (EPDMS {ev.own.epdms[s]:.3f})", "#d62728"),
        (sel.trajectory, f"scorer's pick #{pick} (EPDMS {ev.scorer.epdms[s]:.3f})", "#2ca02c")])
    legend = ax.get_legend()  # beside the axes, not over the scene
    ax.legend(legend.legend_handles, [t.get_text() for t in legend.get_texts()], loc="upper left",
              bbox_to_anchor=(1.01, 1.0), fontsize=7)
    ax.set_title(f"scene {token} ({rec.run.planner} pool, scorer {rec.run.scorer.split('@')[0]}): realised EPDMS\n"
                 f"own pick {ev.own.epdms[s]:.3f} -> scorer's pick {ev.scorer.epdms[s]:.3f}; "
                 f"{len(differ)} of {ev.scenes} scenes picked differently", fontsize=9)
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return (f"figure: {path}: scene {token}, planner's own pick {int(ev.own.picks[s])} (EPDMS {ev.own.epdms[s]:.3f}) "
            f"vs scorer's pick {int(ev.scorer.picks[s])} (EPDMS {ev.scorer.epdms[s]:.3f})")


def cmd_bench_pipeline(args) -> int:
    from navscore_ros.core.scorer.bench import bench_chain_in_process
    from navscore_ros.ros.pipeline import PipelineError, PipelineStartError, bench_pipeline

    tmp = None
    out = args.keep or (tmp := tempfile.mkdtemp(prefix="navscore-bench-pipeline-"))
    try:
        r = bench_pipeline(_config(args, str(Path(out) / "run")))
        base = bench_chain_in_process(args.scenes, args.planner, args.max_scenes, out)
    except PipelineError as exc:
        word = "cannot start" if isinstance(exc, PipelineStartError) else "error"
        print(f"navscore bench pipeline: {word}: {exc}", file=sys.stderr)
        return 2
    finally:
        if tmp:
            shutil.rmtree(tmp, ignore_errors=True)
    hops = "; ".join(f"{k} p50 {v['p50_ms']:.1f} ms p99 {v['p99_ms']:.1f} ms" for k, v in r["hops"].items())
    ratio = r["scenes_per_s"] / base["scenes_per_s"]
    print(f"pipeline ({args.planner}, first {args.max_scenes} scenes of {args.scenes}, paced, {args.max_in_flight} in "
          f"flight): {r['scenes_per_s']:.1f} scenes/s end to end (first scene sent -> last selection recorded); {hops}; "
          f"scorer_node pool -> selection (in the node) p50 {r['scorer_p50_ms']:.2f} ms p99 {r['scorer_p99_ms']:.2f} ms; "
          f"sent {r['sent']} recorded {r['recorded']} lost {r['lost']}")
    cpu = r["cpu_ms_per_scene"]
    if cpu:
        print("CPU per scene (ms, each node's process from the first scene to the last selection): "
              + ", ".join(f"{k.removesuffix('_node')} {v:.1f}" for k, v in cpu.items() if k not in ("all", "cores"))
              + f"; all {cpu['all']:.1f} ms on {cpu['cores']:.2f} busy cores")
    print(f"baseline, the same chain in one process without ROS (plan, score, write; 1 thread): "
          f"{base['scenes_per_s']:.1f} scenes/s; the live graph runs at {ratio:.2f}x of it")
    print(json_text({**{k: r[k] for k in ("scenes_per_s", "sent", "recorded", "lost", "scorer_p50_ms", "scorer_p99_ms")},
                     "in_process_scenes_per_s": round(base["scenes_per_s"], 2),
                     "ratio_to_in_process": round(ratio, 3), "cpu_ms_per_scene": cpu}))
    return 0 if r["lost"] == 0 else 1
