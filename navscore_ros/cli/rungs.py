"""`navscore rungs stats|figure` and `navscore bench rungs`: the rung generator (paper §4) from the shell.

- ``rungs stats SCENES --planner P``: generate both designs' rungs for every scene of a bag, label them
  (one ``labeling.label`` call per scene) and report, per design and rung index: emitted / masked rates
  and mask reasons; for the near-miss rung (index 0) the fraction that *passes* its rule, for the
  violation rungs the fraction that *fails* it (DAC for lateral, NC for longitudinal; TTC reported for
  both); the achieved-minus-target margin distribution (percentiles). ``--random`` adds the random
  baseline's rule rates; ``--designs longitudinal`` runs one design only; the headroom R (percentiles,
  scenes under ``min_headroom``) is printed first. Last line JSON (with the ramp settings used).
- ``--set KEY=VALUE`` (stats, figure, bench; repeatable) overrides one config value, e.g.
  ``--set longitudinal.ramp_scale=speed`` (see docs/RUNGS.md for why and what it measures).
- ``rungs figure SCENES --planner P --out docs/figures``: paper Fig. 3-like PNGs (scene, pool, all rungs)
  for the first scene whose four lateral rungs are all emitted and the first whose four longitudinal
  rungs are (or ``--lateral-token`` / ``--longitudinal-token``), drawn by ``render.render_scene``.
- ``bench rungs``: ms per scene and simulations per scene for both designs (8 rungs, E = sim, labels
  excluded) on one CPU core (thread variables set to 1, process pinned to one CPU); ``ms_per_scene`` is
  the process CPU time (best of ``--repeats`` passes), ``wall_ms_per_scene`` the wall time. Last line
  JSON ``{"ms_per_scene": ..., "sims_per_scene": ..., ...}``.

Pools (``--planner``): ``dd20`` / ``mf8`` (the built-in frozen planners' checkpoints via
``navscore_ros.core.planners.load_planner``, proposing in batches of ``PLANNER_BATCH`` scenes), ``logged`` (pools
recorded in the bag ``--pools``, default the scene bag itself), or ``fallback``: the documented stand-in
``rungs.fallback_pool`` (tau_h re-timed along its own path at 0.8, 0.9, 1.0, 1.1, 1.2 x its stations, so
R = 0.2 len(tau_h)) for when no planner is at hand.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np

from navscore_ros.cli.progress import add_quiet_argument, progress
from navscore_ros.core import rungs
from navscore_ros.core.data.bags import message_counts, read_pools, read_scenes
from navscore_ros.core.planners import load_planner
from navscore_ros.core.scene import (
    SIM_STEPS,
    AgentTracks,
    AgentType,
    CandidatePool,
    EgoStatus,
    MapLayers,
    MapPolygon,
    MapType,
    Scene,
)
from navscore_ros.foundation import config
from navscore_ros.foundation.checks import check_output_file
from navscore_ros.foundation.compute import THREAD_VARS, single_thread_env
from navscore_ros.foundation.files import json_text
from navscore_ros.foundation.paths import CHECKOUT
from navscore_ros.wire.names import SCENE_TYPE

DEFAULT_BENCH_SCENES = CHECKOUT / "bags" / "nuscenes_mini"
PLANNER_BATCH = 32  # scenes per planner forward pass (dd20 / mf8)
PLANNER_CHOICES = ("dd20", "mf8", "logged", "fallback")
SET_HELP = ("override one config value (repeatable), dotted key, YAML value: e.g. --set longitudinal.ramp_s0=20 "
            "--set longitudinal.ramp_scale=speed")


def register(subparsers, bench) -> None:
    grp = subparsers.add_parser("rungs", help="designed rungs (paper §4): statistics and figures")
    sub = grp.add_subparsers(dest="rungs_command", metavar="SUBCOMMAND")
    grp.set_defaults(func=lambda args: grp.print_help() or 2)

    s = sub.add_parser("stats", help="per design and rung: emitted/masked rates, rule pass/fail, margin error")
    _common_args(s)
    s.add_argument("--random", action="store_true", help="also generate and label the random baseline")
    s.add_argument("--no-labels", action="store_true", help="skip labeling (rates and margins only)")
    s.add_argument("--designs", default=",".join(rungs.DESIGNS),
                   help=f"comma-separated designs ({', '.join(rungs.DESIGNS)}; --random adds their random baselines)")
    s.add_argument("--json", default=None, help="also write the summary to this file")
    s.set_defaults(func=cmd_stats)

    f = sub.add_parser("figure", help="Fig. 3-like PNGs: one lateral and one longitudinal scene with all rungs")
    _common_args(f)
    f.add_argument("--out", default=str(CHECKOUT / "docs" / "figures"), help="output directory")
    for name in rungs.DESIGNS:
        f.add_argument(f"--{name}-token", default=None, help=f"the scene of the {name} figure (default: searched)")
    f.add_argument("--designs", default=",".join(rungs.DESIGNS), help="comma-separated designs to draw")
    f.set_defaults(func=cmd_figure)

    b = bench.add_parser("rungs", help="ms and simulations per scene, both designs (8 rungs), one CPU core")
    b.add_argument("--scenes", default=str(DEFAULT_BENCH_SCENES),
                   help="scene bag (default bags/nuscenes_mini), or 'builtin': straight roads with a curb and a "
                        "slow lead car where all 8 rungs are solved (the worst case: every bisection runs)")
    b.add_argument("--planner", default="fallback", choices=PLANNER_CHOICES)
    b.add_argument("--pools", default=None)
    b.add_argument("--checkpoint", default=None)
    b.add_argument("--max-scenes", type=int, default=100)
    b.add_argument("--repeats", type=int, default=3, help="passes over the scenes (best pass reported)")
    b.add_argument("--evaluator", default="sim", choices=("sim", "identity"))
    b.add_argument("--config", default=None, help="rung config YAML (default config/rungs.yaml)")
    b.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help=SET_HELP)
    b.set_defaults(func=cmd_bench)


def _common_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenes", help="scene bag (rosbag2 directory with /navscore/scene)")
    p.add_argument("--planner", default="fallback", choices=PLANNER_CHOICES,
                   help="where the proposals (envelope cap R) come from (default: fallback pool)")
    p.add_argument("--pools", default=None, help="logged: bag with /navscore/candidates (default: the scene bag)")
    p.add_argument("--checkpoint", default=None, help="dd20 / mf8 checkpoint (default: the shipped one)")
    p.add_argument("--config", default=None, help="rung config YAML (default config/rungs.yaml)")
    p.add_argument("--evaluator", default=None, choices=("sim", "identity"), help="override the config's")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help=SET_HELP)
    p.add_argument("--max-scenes", type=int, default=None)
    add_quiet_argument(p)


# ------------------------------------------------------------------------------------------ inputs
def apply_overrides(cfg, items):
    """``--set KEY=VALUE`` overrides on a RungConfig: KEY is ``name`` or ``lateral.name`` /
    ``longitudinal.name``, VALUE is read as YAML (numbers, strings, [lists]); the result is validated."""
    if not items:
        return cfg
    return rungs.config_from_dict(config.apply_overrides(asdict(cfg), items, rungs.RungError), "--set")


def _config(args):
    cfg = rungs.load_config(args.config)
    if getattr(args, "evaluator", None):
        cfg = replace(cfg, evaluator=args.evaluator)
    return apply_overrides(cfg, getattr(args, "set", []))


def builtin_scenes(n: int = 20):
    """Straight roads (curb 1.8..2.75 m left, 1.8 m right), a human at 4 m/s and a same-speed lead car
    1.0..1.95 m ahead of the bumper: scenes where both designs solve all four rungs under E = sim."""
    out = []
    for i in range(n):
        left, gap, speed = 1.8 + 0.05 * i, 1.0 + 0.05 * i, 4.0
        road = MapPolygon("rb", MapType.ROADBLOCK, np.array([[-30, -1.8], [200, -1.8], [200, left], [-30, left]]))
        lane = MapPolygon("lane", MapType.LANE, np.array([[-30, -1.8], [200, -1.8], [200, 1.8], [-30, 1.8]]))
        t = np.arange(1, 9) * 0.5
        st = np.zeros((1, SIM_STEPS, 5))
        st[0, :, 0] = 4.049 + gap + 2.25 + speed * np.arange(SIM_STEPS) * 0.1
        st[0, :, 3] = speed
        agents = AgentTracks(("lead",), np.array([AgentType.VEHICLE]), np.array([4.5]), np.array([2.0]),
                             np.array([1.6]), st, np.ones((1, SIM_STEPS), bool))
        ego = EgoStatus(np.array([speed, 0.0]), np.zeros(2))
        layers = MapLayers((road, lane), frozenset({"lane"}), np.array([[-30, 0.0], [200, 0.0]]))
        human = np.stack([speed * t, 0 * t, 0 * t], axis=1)
        out.append(Scene(f"builtin-{i:03d}", "builtin", ego, agents, layers, human))
    return out


def scene_total(args) -> int:
    """An upper bound of the scenes :func:`scenes_with_pools` yields (scenes without a human trajectory
    or pool are skipped): the total of the progress bar."""
    n = len(builtin_scenes()) if args.scenes == "builtin" else message_counts(args.scenes).get(SCENE_TYPE, 0)
    return min(n, args.max_scenes) if args.max_scenes is not None else n


def scenes_with_pools(args):
    """Yield (scene, pool trajectories (N, 8, 3)) for scenes with a human trajectory."""
    if args.scenes == "builtin":
        for scene in builtin_scenes()[: args.max_scenes]:
            yield scene, rungs.fallback_pool(scene.human_trajectory, (0.9, 1.0, 1.5))
        return

    planner = None
    pools = {}
    if args.planner in ("dd20", "mf8"):
        planner = load_planner(args.checkpoint, args.planner, "cpu")
    elif args.planner == "logged":
        pools = {p.scene_token: p.trajectories for p in read_pools(args.pools or args.scenes)}

    def wanted():
        n = 0
        for scene in read_scenes(args.scenes):
            if args.max_scenes is not None and n >= args.max_scenes:
                return
            if scene.human_trajectory is None or (args.planner == "logged" and scene.token not in pools):
                continue
            n += 1
            yield scene

    if planner is None:
        for scene in wanted():
            pool = pools[scene.token] if args.planner == "logged" else rungs.fallback_pool(scene.human_trajectory)
            yield scene, pool
        return
    chunk: list = []
    for scene in wanted():  # the planner's batched path, PLANNER_BATCH scenes per forward pass
        chunk.append(scene)
        if len(chunk) == PLANNER_BATCH:
            yield from zip(chunk, [p.trajectories for p in planner.propose_batch(chunk)], strict=True)
            chunk = []
    if chunk:
        yield from zip(chunk, [p.trajectories for p in planner.propose_batch(chunk)], strict=True)


# ------------------------------------------------------------------------------------------ stats
def _stats_designs(args) -> tuple[str, ...]:
    """--designs (checked against the registry), plus their random baselines with --random."""
    base = tuple(d for d in args.designs.split(",") if d)
    unknown = [d for d in base if d not in rungs.REGISTRY]
    if unknown or not base:
        raise rungs.RungError(f"--designs {args.designs!r}: unknown {unknown} (known: {rungs.DESIGNS})")
    return base + (tuple(rungs.REGISTRY[d].random_name for d in base) if args.random else ())


def _print_stats(summary: dict, min_headroom: float) -> None:
    hr = summary["headroom_m"]
    print(f"{summary['scenes']} scenes, planner {summary['planner']}: headroom R p5/p50/p95 {hr['p5']:.2f}/"
          f"{hr['p50']:.2f}/{hr['p95']:.2f} m, {summary['headroom_masked_scenes']} scenes with R < {min_headroom} m")
    for key, entry in summary["rungs"].items():
        reasons = ", ".join(f"{k} {v}" for k, v in sorted(entry["masked_reasons"].items())) or "-"
        rules = {k: v for k, v in entry.items() if k.endswith("_rate") and k != "emitted_rate" and v is not None}
        err = entry.get("achieved_minus_target", {})
        err_s = (f"  achieved-target p5/p50/p95 {err['p5']:+.4f}/{err['p50']:+.4f}/{err['p95']:+.4f} m"
                 if err else "")
        rules_s = "  ".join(f"{k} {v:.3f}" for k, v in rules.items())
        print(f"{key:24s} emitted {entry['emitted']:4d}/{entry['n']:4d} ({entry['emitted_rate']:.3f})  "
              f"masked: {reasons}  {rules_s}{err_s}")


def cmd_stats(args) -> int:
    cfg = _config(args)
    designs = _stats_designs(args)
    check_output_file(args.json, "--json")  # written after every scene is labelled
    tally = rungs.StatsTally(cfg.min_headroom)
    t0 = time.perf_counter()
    for scene, pool in progress(scenes_with_pools(args), args.quiet, total=scene_total(args), desc="rungs",
                                unit="scene"):
        tally.add(rungs.generate_rungs(scene, pool, cfg, designs=designs, label=not args.no_labels))
    if not tally.scenes:
        raise ValueError(f"{args.scenes}: no scene with a human trajectory (and a pool) to build rungs from")
    summary = tally.summary(args.planner, cfg, time.perf_counter() - t0)
    _print_stats(summary, cfg.min_headroom)
    if args.json:
        Path(args.json).write_text(json_text(summary, indent=2))
    print(json_text(summary))
    return 0


# ------------------------------------------------------------------------------------------ figure
def cmd_figure(args) -> int:
    from navscore_ros.core import render  # imports matplotlib: only when drawing

    cfg = _config(args)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    designs = tuple(rungs.design_of(d).name for d in args.designs.split(","))
    tokens = {d: getattr(args, f"{d}_token") for d in designs}
    # a bar without a total: the search stops at the first scenes that emit every rung
    items = progress(scenes_with_pools(args), args.quiet, desc="searching scenes", unit="scene")
    best = rungs.figure_scenes(items, cfg, designs, tokens)
    missing = [d for d in designs if d not in best]
    if len(missing) == len(designs):
        raise ValueError(f"{args.scenes}: no scene emitted any {' / '.join(missing)} rung "
                         "(try --planner, more scenes, or --scenes builtin)")
    for d in missing:
        print(f"warning: {args.scenes}: no scene emitted any {d} rung; no {d} figure written", file=sys.stderr)
    written = {}
    for design, fig in best.items():
        scene, mine = fig.scene, fig.rungs
        png = out / f"rungs_{design}.png"
        render.render_scene(scene, png, pool=_candidate_pool(args, scene, fig.pool), rungs=mine)
        margins = "; ".join(f"k={r.index}: target {r.target_margin:+.2f} achieved {r.achieved_margin:+.3f} "
                            f"delta {r.delta:+.2f}" if not r.masked else f"k={r.index}: {r.reason}" for r in mine)
        print(f"{png}: scene {scene.token} ({design}, {fig.emitted}/{len(mine)} emitted, R = {fig.headroom:.2f} m): "
              f"{margins}")
        profile = rungs.margin_profile(scene, fig.pool, mine, rungs.REGISTRY[design], cfg)
        if isinstance(profile, rungs.Masked):
            print(f"warning: scene {scene.token}: no {design} margin profile ({profile.reason})", file=sys.stderr)
            profile_png = None
        else:
            profile_png = out / f"rungs_{design}_profile.png"
            plot_profile(profile, scene.token, profile_png)
            print(f"{profile_png}: margin profile of the same scene")
        written[design] = {"png": str(png), "profile": profile_png and str(profile_png), "scene": scene.token,
                           "emitted": fig.emitted}
    print(json_text(written))
    return 0


def _candidate_pool(args, scene, pool):
    """The pool to draw, with the planner's own scores (so render's "planner pick" is the planner's):
    dd20 / mf8 re-propose the scene (deterministic: the same trajectories), logged pools come from
    the bag, the fallback pool prefers its 1.0x re-timing (tau_h itself)."""
    if args.scenes != "builtin" and args.planner in ("dd20", "mf8"):
        cand = load_planner(args.checkpoint, args.planner, "cpu").propose(scene)
        if np.allclose(cand.trajectories, pool, atol=1e-4):
            return cand
    if args.scenes != "builtin" and args.planner == "logged":
        for cand in read_pools(args.pools or args.scenes):
            if cand.scene_token == scene.token:
                return cand
    s = rungs.path_length(pool) / max(float(rungs.path_length(scene.human_trajectory[None])[0]), 1e-9)
    return CandidatePool(scene.token, args.planner, pool, list(-np.abs(s - 1.0)), [[0.0]])


def plot_profile(profile: rungs.MarginProfile, token: str, png: Path) -> None:
    """Draw a :func:`rungs.margin_profile`: M(delta) over the design's range on the rollout (E = sim) and
    on the waypoints (E = identity), the targets and the solved rungs (left); the per-step margin of each
    simulated rung over the horizon (right: corner clearance for lateral, bumper gap for longitudinal)."""
    import matplotlib  # deferred: matplotlib only when drawing

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    design = profile.design.name
    ylabel = profile.design.margin_label
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(12, 4.5))
    ax.plot(profile.magnitudes, profile.sim_margins, color="C0", label="E = sim (rollout, 41 states)")
    ax.plot(profile.magnitudes, profile.identity_margins, color="C7", ls="--", label="E = identity (8 waypoints)")
    for r in profile.rungs:
        ax.axhline(r.target_margin, color="C3", lw=0.6, ls=":")
        if not r.masked:
            ax.plot(abs(r.delta), r.achieved_margin, "o", color="C3")
            ax.annotate(f"k={r.index}", (abs(r.delta), r.achieved_margin), textcoords="offset points",
                        xytext=(5, 5), fontsize=8)
    ax.axhline(0.0, color="k", lw=0.8)
    ax.set_xlabel(f"|delta| [m] (range capped at {profile.cap:.2f} m; R = {profile.headroom:.2f} m)")
    ax.set_ylabel(ylabel)
    ax.set_title(f"{design}: margin vs displacement, targets (dotted), solved rungs (dots)", fontsize=9)
    ax.legend(fontsize=8)
    if profile.emitted:
        bx.plot(profile.times, profile.human_steps, color="k", label="human (simulated)")
        for r, m in zip(profile.emitted, profile.rung_steps, strict=True):
            bx.plot(profile.times, m, label=f"rung k={r.index} (target {r.target_margin:+.2f})")
    bx.axhline(0.0, color="k", lw=0.8)
    bx.set_xlabel("t [s]")
    bx.set_ylabel(ylabel + " per step")
    bx.set_title(f"scene {token}: simulated rungs over the horizon", fontsize=9)
    bx.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(png, dpi=110)
    plt.close(fig)


# ------------------------------------------------------------------------------------------ bench
def _one_core() -> None:
    """Re-exec with the BLAS/OpenMP thread variables at 1 (they must be set before numpy loads), then
    pin the process to one CPU."""
    if any(os.environ.get(v) != "1" for v in THREAD_VARS):
        env = single_thread_env()
        os.execve(sys.executable, [sys.executable, "-m", "navscore_ros", *sys.argv[1:]], env)
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})


def cmd_bench(args) -> int:
    _one_core()
    cfg = _config(args)
    items = list(scenes_with_pools(args))
    if not items:
        raise ValueError(f"{args.scenes}: no scene with a human trajectory")
    for scene, pool in items[:3]:  # warm-up (imports, caches)
        rungs.generate_rungs(scene, pool, cfg, designs=rungs.DESIGNS)
    best, best_wall, sims, calls, emitted = None, None, 0, 0, 0
    for _ in range(max(1, args.repeats)):
        sims = calls = emitted = 0
        c0, t0 = time.process_time(), time.perf_counter()
        for scene, pool in items:
            result = rungs.generate_rungs(scene, pool, cfg, designs=rungs.DESIGNS)
            sims += result.simulations
            calls += result.evaluator_calls
            emitted += len(result.emitted)
        cpu, wall = time.process_time() - c0, time.perf_counter() - t0
        best = cpu if best is None else min(best, cpu)
        best_wall = wall if best_wall is None else min(best_wall, wall)
    n = len(items)
    ms = 1e3 * best / n  # CPU time of the single-threaded, single-CPU process: robust to other load
    print(f"{n} scenes ({args.scenes}, planner {args.planner}, E = {cfg.evaluator}, n_grid {cfg.n_grid}, "
          f"n_bisect {cfg.n_bisect}), one core: {ms:.2f} ms/scene CPU ({1e3 * best_wall / n:.2f} wall), "
          f"{n / best:.1f} scenes/s, "
          f"{sims / n:.1f} simulated trajectories in {calls / n:.1f} batched calls per scene, "
          f"{emitted / n:.2f} of 8 rungs emitted per scene")
    print(json_text({"ms_per_scene": round(ms, 3), "sims_per_scene": round(sims / n, 2),
                     "wall_ms_per_scene": round(1e3 * best_wall / n, 3),
                     "scenes_per_s": round(n / best, 2), "sim_calls_per_scene": round(calls / n, 2),
                     "emitted_per_scene": round(emitted / n, 3), "scenes": n, "evaluator": cfg.evaluator}))
    return 0
