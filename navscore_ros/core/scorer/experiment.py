"""The experiment runner (paper §5): every row of Tables 2-5 on our scenes, from one YAML file.

``run_experiment(cfg, out)`` does, for each planner of the config:

1. **scenes**: the procedural train and val splits are generated into ``OUT/scenes/`` (skipped when the
   bags exist); the test sets are scene bags (``bags/procedural_test``, ``bags/nuscenes_mini``: never
   trained on);
2. **datasets** (``dataset.build_dataset``, resumable shards): train with design ``all`` (pool + designed
   rungs + matched random samples, built once, every variant selects its rows by source), val and every
   test set with design ``none`` (pools only: deployment reverts to the planner's candidates); a rerun
   **rebuilds** a damaged shard (its npz changed since written, its sidecar missing or broken) before
   anything reads it, logging ``datasets/<name>/shards/<log>.npz: damaged, rebuilt``;
3. **scorers**: one per variant and seed (``VARIANTS``: plain, random, design, lateral, longitudinal),
   ``train.train_scorer`` with the epoch chosen on the val logs; a scorer whose sidecar records the same
   configuration is reused (a rerun resumes);
4. **evaluation** on every test set: the planner's own pick, each scorer's pick, best-of-N
   (``evaluate.evaluate``), one per-scene CSV per scorer and test set;
5. **report**: ``results.json`` (every number), ``tables.md`` (mean +- std over seeds, shaped like the
   paper's Tables 2-5) and ``fig_plain_vs_design_<planner>.png`` (scenes where the plain and the design
   scorer pick differently, like the paper's Fig. 4).
"""

from __future__ import annotations

import contextlib
import copy
import json
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import yaml

from navscore_ros.core.metric import SUBSCORES
from navscore_ros.core.scorer.evaluate import evaluate, gap_closed, write_scene_csv
from navscore_ros.core.scorer.exact import EXACT_COMPONENTS
from navscore_ros.core.scorer.executors import make_executor
from navscore_ros.core.scorer.files import jsonable, repo_path


@dataclass(frozen=True)
class Variant:
    """One row of the tables: which extra rows the scorer trains on (``sources``), which heads it learns,
    which components its deployment computes exactly (``scorer/exact.py``), and ``same_scorer_as``: a
    variant that only deploys another variant's scorer differently (exact components), trained once."""

    label: str
    sources: tuple[str, ...] = ()
    learn: tuple[str, ...] = SUBSCORES
    exact: tuple[str, ...] = ()
    same_scorer_as: str | None = None


_RANDOM = ("random_lateral", "random_longitudinal")
_DESIGN = ("lateral", "longitudinal")
#: learned only where other agents' futures decide (NC, TTC, TLC) and EP; the rest computed exactly
AGENT_HEADS = ("NC", "TLC", "EP", "TTC")
MAP_AND_MEMORY = ("DAC", "DDC", "LK", "HC", "EC")
VARIANTS: dict[str, Variant] = {
    # the paper's: all nine heads learned and deployed as predicted
    "plain": Variant("+ plain scorer"),
    "random": Variant("+ random samples", _RANDOM),
    "design": Variant("+ design (both)", _DESIGN),
    "lateral": Variant("+ lateral only", ("lateral",)),
    "longitudinal": Variant("+ longitudinal only", ("longitudinal",)),
    # the same scorers deployed with memory (exact EC against the own previous pick)
    "plain+memory": Variant("+ plain, exact EC", exact=("EC",), same_scorer_as="plain"),
    "design+memory": Variant("+ design, exact EC", _DESIGN, exact=("EC",), same_scorer_as="design"),
    # the same scorers with every component decidable at t0 computed exactly (DAC DDC EP LK HC EC)
    "plain+exact": Variant("+ plain, exact t0 + EC", exact=EXACT_COMPONENTS, same_scorer_as="plain"),
    "random+exact": Variant("+ random, exact t0 + EC", _RANDOM, exact=EXACT_COMPONENTS, same_scorer_as="random"),
    "design+exact": Variant("+ design, exact t0 + EC", _DESIGN, exact=EXACT_COMPONENTS, same_scorer_as="design"),
    # trained to learn only NC, TTC, TLC and EP, deployed with DAC DDC LK HC EC exact
    "plain-agents": Variant("+ plain, learns NC/TTC/TLC/EP", learn=AGENT_HEADS, exact=MAP_AND_MEMORY),
    "random-agents": Variant("+ random, learns NC/TTC/TLC/EP", _RANDOM, AGENT_HEADS, MAP_AND_MEMORY),
    "design-agents": Variant("+ design, learns NC/TTC/TLC/EP", _DESIGN, AGENT_HEADS, MAP_AND_MEMORY),
}
LABELS = {name: v.label for name, v in VARIANTS.items()}


@dataclass(frozen=True)
class ExperimentConfig:
    """``config/experiments/<name>.yaml`` (key ``experiment``)."""

    name: str
    planners: tuple[str, ...] = ("dd20", "mf8")
    variants: tuple[str, ...] = ("plain", "random", "design")
    seeds: tuple[int, ...] = (0,)
    train_logs: int = 30
    val_logs: int = 8
    procedural_seed: int = 0
    procedural_config: str = "config/scenes.yaml"
    tests: dict = field(default_factory=lambda: {"procedural_test": "bags/procedural_test",
                                                  "nuscenes": "bags/nuscenes_mini"})
    max_test_scenes: int = 0  # 0 = all
    workers: int = 2
    rungs: dict = field(default_factory=dict)  # overrides of config/rungs.yaml (nested like the file)
    train: dict = field(default_factory=dict)  # TrainConfig fields (epochs, batch_scenes, model, ...)
    # switch margins the default is chosen among (on val): keep the planner's pick unless the best is this much higher
    switch_margins: tuple[float, ...] = (0.0, 0.01, 0.02, 0.03, 0.05, 0.075, 0.1, 0.15)

    @staticmethod
    def load(path: str | Path) -> ExperimentConfig:
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"experiment config {str(path)!r} not found")
        data = yaml.safe_load(path.read_text()) or {}
        data = data.get("experiment", data)
        known = set(ExperimentConfig.__dataclass_fields__)
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"{path}: unknown key(s) {', '.join(unknown)}; known: {', '.join(sorted(known))}")
        for k in ("planners", "variants", "seeds", "switch_margins"):
            if k in data:
                data[k] = tuple(data[k])
        bad_margins = [m for m in data.get("switch_margins", ()) if not 0 <= float(m) <= 1]
        if bad_margins or ("switch_margins" in data and not data["switch_margins"]):
            raise ValueError(f"{path}: switch_margins must be a non-empty list of numbers in [0, 1], got "
                             f"{list(data['switch_margins'])}")
        bad = [v for v in data.get("variants", ()) if v not in VARIANTS]
        if bad:
            raise ValueError(f"{path}: unknown variant(s) {bad}; known: {', '.join(VARIANTS)}")
        data.setdefault("name", path.stem)
        return ExperimentConfig(**data)


def rung_config(overrides: dict):
    """The shipped rung config with the experiment's nested overrides applied (validated)."""
    from navscore_ros.core.rungs import config_from_dict, load_config

    data = asdict(load_config())
    for key, value in (overrides or {}).items():
        if isinstance(value, dict):
            if not isinstance(data.get(key), dict):
                raise ValueError(f"experiment rungs: {key!r} is not a config section")
            data[key].update(value)
        else:
            data[key] = value
    return config_from_dict(data, "experiment rungs")


def generate_split(split: str, logs: int, seed: int, config: str, out: Path, progress: bool = True) -> Path:
    """Write the procedural ``split`` (``logs`` logs) to the bag ``out`` unless it exists already."""
    from navscore_ros.core.data.bags import BagWriter
    from navscore_ros.core.data.procedural import generate_scenes, load_config

    if (out / "metadata.yaml").is_file():
        return out
    writer = BagWriter(out)
    writer.discard()  # the staged split of a run that was killed (a split is regenerated, never recovered)
    with writer:
        for scene in generate_scenes(split, logs, seed, load_config(repo_path(config)), progress=progress):
            writer.write_scene(scene)
        if not writer.count:
            raise ValueError(f"procedural {split} split with {logs} logs produced no scene")
    return out


def _train_config(cfg: ExperimentConfig, planner: str, variant: str, seed: int, train_dir: Path, val_dir: Path):
    from navscore_ros.core.scorer.train import TrainConfig

    v = VARIANTS[variant]
    d = copy.deepcopy(cfg.train)
    d.update(planner=planner, train=str(train_dir), val=str(val_dir), sources=v.sources, seed=seed,
             learn=v.learn, exact=v.exact if v.same_scorer_as is None else ())
    return TrainConfig.from_dict(d)


def trained_variant(variant: str) -> str:
    """The variant whose scorer ``variant`` deploys (itself unless it only changes the deployment)."""
    return VARIANTS[variant].same_scorer_as or variant


def _reusable(ckpt: Path, tcfg, train_dir: Path, val_dir: Path) -> bool:
    """A scorer can be reused when its sidecar records the same training configuration (dataset paths
    aside) and datasets with the same content fingerprints."""
    from navscore_ros.core.scorer.dataset import read_manifest
    from navscore_ros.core.scorer.train import dataset_fingerprint

    side = ckpt.with_suffix(".json")
    if not (ckpt.is_file() and side.is_file()):
        return False
    try:
        meta = json.loads(side.read_text())
    except (OSError, ValueError):
        return False
    want, got = tcfg.to_dict(), dict(meta.get("config") or {})
    for k in ("train", "val"):
        want.pop(k), got.pop(k, None)
    prints = [(meta.get(f"{k}_dataset") or {}).get("fingerprint") for k in ("train", "val")]
    return got == want and prints == [dataset_fingerprint(read_manifest(d)[1]) for d in (train_dir, val_dir)]


def run_experiment(cfg: ExperimentConfig, out: str | Path, progress: bool = True, log=print,
                   executor: str = "local", address: str | None = None) -> dict:
    """Run the whole experiment into ``out``; returns the results dict (also written as results.json).

    executor / address: how the datasets are built (``executors.make_executor``: ``local`` with
    ``cfg.workers`` processes, or ``ray``, on a running cluster when ``address`` is given), one executor
    for every build, made (and a cluster connected) before anything else. Every executor gives the same
    shards, so they are not part of the configuration (config.json, results.json)."""
    with contextlib.closing(make_executor(executor, cfg.workers, address)) as ex:
        return _run(cfg, Path(out), progress, log, ex)


def _run(cfg: ExperimentConfig, out: Path, progress: bool, log, ex) -> dict:
    import torch  # noqa: F401  (fail early when torch is missing)

    from navscore_ros.core.scorer.dataset import build_dataset, load_dataset
    from navscore_ros.core.scorer.evaluate import scorer_predictions
    from navscore_ros.core.scorer.model import load_scorer
    from navscore_ros.core.scorer.train import train_scorer

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "config.json").write_text(json.dumps(asdict(cfg), indent=2) + "\n")
    t0 = time.perf_counter()
    timings: dict[str, float] = {}

    def lap(name: str, since: float) -> None:
        timings[name] = round(time.perf_counter() - since, 1)
        log(f"[{time.perf_counter() - t0:7.1f} s] {name}: {timings[name]} s")

    t = time.perf_counter()
    train_bag = generate_split("train", cfg.train_logs, cfg.procedural_seed, cfg.procedural_config,
                               out / "scenes" / "train", progress)
    val_bag = generate_split("val", cfg.val_logs, cfg.procedural_seed, cfg.procedural_config, out / "scenes" / "val",
                             progress)
    lap("scenes", t)
    rcfg = rung_config(cfg.rungs)
    tests = {name: repo_path(p) for name, p in cfg.tests.items()}

    results: dict = {"experiment": cfg.name, "config": asdict(cfg), "planners": {}}
    for planner in cfg.planners:
        t = time.perf_counter()
        ds = out / "datasets"
        common = dict(workers=cfg.workers, executor=ex, progress=progress)

        def echo(name: str):
            """Each build's report lines, named: a damaged shard (changed npz, broken or missing sidecar)
            is rebuilt here before anything reads the dataset, and the line says which."""
            return lambda line: log(f"datasets/{name}/{line}")

        build_dataset([train_bag], planner, ds / f"{planner}_train", design="all", rung_config=rcfg,
                      echo=echo(f"{planner}_train"), **common)
        build_dataset([val_bag], planner, ds / f"{planner}_val", design="none", rung_config=rcfg,
                      echo=echo(f"{planner}_val"), **common)
        for name, bag in tests.items():
            build_dataset([bag], planner, ds / f"{planner}_{name}", design="none", rung_config=rcfg,
                          max_scenes=cfg.max_test_scenes or None, echo=echo(f"{planner}_{name}"), **common)
        lap(f"{planner} datasets", t)
        test_data = {name: load_dataset(ds / f"{planner}_{name}") for name in tests}
        val = load_dataset(ds / f"{planner}_val")

        runs: dict = {}
        sets = {"val": val, **test_data}
        predicted: dict[str, dict] = {}  # checkpoint -> {set: predictions}: variants sharing a scorer predict once
        train_all = None  # every source, read and verified once per planner (only if a scorer must be trained)
        for variant in cfg.variants:
            for seed in cfg.seeds:
                t = time.perf_counter()
                trained = trained_variant(variant)
                tcfg = _train_config(cfg, planner, trained, seed, ds / f"{planner}_train", ds / f"{planner}_val")
                ckpt = out / "scorers" / f"{planner}_{trained}_s{seed}.pt"
                if _reusable(ckpt, tcfg, ds / f"{planner}_train", ds / f"{planner}_val"):
                    log(f"{ckpt.name}: reused (same configuration)")
                else:
                    if train_all is None:
                        train_all = load_dataset(ds / f"{planner}_train")
                    train_scorer(train_all.select_sources(VARIANTS[trained].sources), val, tcfg, ckpt,
                                 progress=progress, command=f"navscore experiment (variant {trained}, seed {seed})")
                model, _, meta = load_scorer(ckpt)
                exact = VARIANTS[variant].exact
                evals = {}
                if str(ckpt) not in predicted:
                    predicted[str(ckpt)] = {name: scorer_predictions(model, data) for name, data in sets.items()}
                predictions = predicted[str(ckpt)]
                for name, data in sets.items():
                    ev = evaluate(data, predictions[name], tcfg.composition, exact)
                    if name != "val":
                        write_scene_csv(out / "eval" / f"{planner}_{variant}_s{seed}_{name}.csv", ev)
                    evals[name] = _eval_entry(ev)
                margins = {str(m): _eval_entry(evaluate(val, predictions["val"], tcfg.composition, exact, m),
                                               picks=False) for m in cfg.switch_margins}
                runs[f"{variant}/s{seed}"] = {"variant": variant, "seed": seed, "checkpoint": str(ckpt),
                                              "exact": list(exact), "best_epoch": meta.get("best_epoch"),
                                              "best_val_epdms": meta.get("best_val_epdms"),
                                              "train_seconds": meta.get("train_seconds"), "eval": evals,
                                              "val_by_margin": margins, "composition": tcfg.composition}
                lap(f"{planner} {variant} seed {seed}", t)
        base = {name: evaluate(data).summary() for name, data in sets.items()}
        default = choose_default(runs, base["val"])
        if default["variant"] is not None:  # the chosen deployment, measured on every set (reported, never chosen on)
            default["eval"] = {}
            for seed in cfg.seeds:
                r = runs[f"{default['variant']}/s{seed}"]
                default["eval"][f"s{seed}"] = {}
                for name, data in sets.items():
                    ev = evaluate(data, predicted[r["checkpoint"]][name], r["composition"], r["exact"],
                                  default["switch_margin"])
                    if name != "val":
                        write_scene_csv(out / "eval" / f"{planner}_default_s{seed}_{name}.csv", ev)
                    default["eval"][f"s{seed}"][name] = _eval_entry(ev)
        results["planners"][planner] = {"base": base, "runs": runs, "default": default,
                                        "tokens": {n: d.token.tolist() for n, d in test_data.items()}}
    results["seconds"] = round(time.perf_counter() - t0, 1)
    results["timings"] = timings
    results["aggregate"] = aggregate(results, cfg)
    (out / "results.json").write_text(json.dumps(jsonable(results), indent=1) + "\n")
    (out / "tables.md").write_text(tables_markdown(results, cfg))
    for planner in cfg.planners:
        try:
            figure_plain_vs_design(results, planner, out, tests)
        except (KeyError, ValueError) as exc:
            log(f"figure for {planner}: skipped ({exc})")
    return results


METRICS = (*SUBSCORES, "EPDMS", "fail_NC", "fail_DAC", "fail_NC_or_DAC")


def _eval_entry(ev, picks: bool = True) -> dict:
    """What results.json keeps of one evaluation: the summary, the picks, the share of windows worse and
    better than the own pick."""
    worse, better = ev.versus_own()
    entry = {"summary": ev.summary(), "worse_than_own": worse, "better_than_own": better}
    if picks:
        entry["picks"] = ev.scorer.picks.tolist()
    return entry


#: What a default scorer must do on the val logs, besides beating the own pick there: the product's rules
#: (issue 20) for picking better than the planner *reliably*: worse than the own pick in at most this share
#: of windows, and an EC at most this far below the own pick's (no hopping between modes).
DEFAULT_MAX_WORSE = 0.25
DEFAULT_MAX_EC_DROP = 0.01


def choose_default(runs: dict, val_base: dict, max_worse: float = DEFAULT_MAX_WORSE,
                   max_ec_drop: float = DEFAULT_MAX_EC_DROP) -> dict:
    """The deployment to ship as a planner's default, chosen on the **val logs** only: among every
    (variant, switch margin) whose every seed beats the own pick on val, with at most ``max_worse`` of the
    val windows worse than the own pick and an EC at most ``max_ec_drop`` below the own pick's (means over
    seeds), the best mean val EPDMS (the smaller margin, then the earlier variant, on ties); variant None
    when nothing qualifies (then no default is shipped). Returns the choice and, per candidate deployment,
    its val numbers and why it did not qualify."""
    own, own_ec = val_base["own_pick"]["EPDMS"], val_base["own_pick"]["EC"]
    by_key: dict[tuple[str, float], list[dict]] = {}
    for r in runs.values():
        for m, e in r.get("val_by_margin", {"0.0": r["eval"]["val"]}).items():
            by_key.setdefault((r["variant"], float(m)), []).append(e)
    table: dict[str, dict] = {}
    order = list(dict.fromkeys(v for v, _ in by_key))
    for (v, m), evals in by_key.items():
        epdms = [e["summary"]["scorer"]["EPDMS"] for e in evals]
        row = {"variant": v, "switch_margin": m, "EPDMS": float(np.mean(epdms)),
               "EC": float(np.mean([e["summary"]["scorer"]["EC"] for e in evals])),
               "worse_than_own": float(np.mean([e["worse_than_own"] for e in evals]))}
        why = []
        if min(epdms) <= own:
            why.append("does not beat the own pick")
        if row["worse_than_own"] > max_worse:
            why.append(f"worse than the own pick in {100 * row['worse_than_own']:.0f} % of windows")
        if row["EC"] < own_ec - max_ec_drop:
            why.append(f"EC {100 * row['EC']:.1f} below the own pick's {100 * own_ec:.1f}")
        row["not_eligible"] = "; ".join(why)
        table[f"{v}@{m:g}"] = row
    eligible = [k for k, row in table.items() if not row["not_eligible"]]
    best = max(eligible, key=lambda k: (table[k]["EPDMS"], -table[k]["switch_margin"],
                                        -order.index(table[k]["variant"]))) if eligible else None
    return {"variant": table[best]["variant"] if best else None,
            "switch_margin": table[best]["switch_margin"] if best else None,
            "val": table, "val_own_pick_epdms": own, "val_own_pick_ec": own_ec,
            "rule": {"max_worse": max_worse, "max_ec_drop": max_ec_drop}}


def aggregate(results: dict, cfg: ExperimentConfig) -> dict:
    """Mean and std over seeds of every metric, per planner, test set and variant, plus base and ceiling."""
    agg: dict = {}
    for planner, pr in results["planners"].items():
        agg[planner] = {}
        for test, base in pr["base"].items():
            rows = {"own_pick": {m: {"mean": base["own_pick"][m], "std": 0.0} for m in METRICS},
                    "best_of_n": {m: {"mean": base["best_of_n"][m], "std": 0.0} for m in METRICS}}
            default = pr.get("default") or {}
            entries = {variant: [r["eval"][test] for r in pr["runs"].values() if r["variant"] == variant]
                       for variant in cfg.variants}
            if default.get("eval"):  # the chosen deployment (variant + switch margin), on every set
                entries["default"] = [e[test] for e in default["eval"].values()]
            for variant, evals in entries.items():
                if not evals:
                    continue
                vals = {m: np.array([e["summary"]["scorer"][m] for e in evals], float) for m in METRICS}
                for m in ("worse_than_own", "better_than_own"):
                    vals[m] = np.array([e.get(m, np.nan) for e in evals], float)
                rows[variant] = {m: {"mean": float(np.nanmean(v)) if np.isfinite(v).any() else float("nan"),
                                     "std": float(np.nanstd(v)) if np.isfinite(v).any() else float("nan")}
                                 for m, v in vals.items()}
                rows[variant]["gap_closed"] = {"mean": gap_closed(rows[variant]["EPDMS"]["mean"],
                                                                  base["own_pick"]["EPDMS"],
                                                                  base["best_of_n"]["EPDMS"]), "std": 0.0}
            agg[planner][test] = rows
    return agg


def _cell(row: dict, metric: str, scale: float = 100.0, digits: int = 2, std: bool = True) -> str:
    m = row.get(metric, {}).get("mean")
    if m is None or not np.isfinite(m):
        return "-"
    s = row[metric].get("std", 0.0)
    txt = f"{scale * m:.{digits}f}"
    return txt + (f" ± {scale * s:.{digits}f}" if std and s and np.isfinite(s) else "")


def tables_markdown(results: dict, cfg: ExperimentConfig) -> str:
    """The paper's tables on our scenes (percent; mean ± std over seeds where there are several)."""
    agg = results["aggregate"]
    lines = [f"# Experiment `{cfg.name}`", "",
             f"Seeds {list(cfg.seeds)}; variants {list(cfg.variants)}; train {cfg.train_logs} procedural logs, "
             f"checkpoint selected on {cfg.val_logs} val logs; {results.get('seconds', 0):.0f} s in all. "
             "Scores in percent. EC of every policy against its own previous pick.", ""]
    for planner in cfg.planners:
        d = results["planners"][planner].get("default") or {}
        if d:
            chosen = d.get("variant")
            key = f"{chosen}@{d['switch_margin']:g}" if chosen else None
            lines.append(f"- {planner} default, chosen on the val logs (own pick {100 * d['val_own_pick_epdms']:.2f}; "
                         f"the best val EPDMS over variants x switch margins {list(cfg.switch_margins)} among those that "
                         f"beat it, worse than it in <= {100 * d['rule']['max_worse']:.0f} % of windows, EC within "
                         f"{100 * d['rule']['max_ec_drop']:.0f} point): "
                         + (f"`{chosen}` with switch margin {d['switch_margin']:g} ({100 * d['val'][key]['EPDMS']:.2f}, "
                            f"worse in {100 * d['val'][key]['worse_than_own']:.0f} % of windows)" if chosen
                            else "none qualifies"))
    lines.append("")
    for test in ("val", *cfg.tests):
        lines += ["## Validation logs (`val`: checkpoints and the default are chosen here)" if test == "val"
                  else f"## Test set `{test}`", ""]
        for planner in cfg.planners:
            rows = agg[planner][test]
            n = results["planners"][planner]["base"][test]["scenes"]
            lines += [f"### {planner}: realised components (Tables 2/3), {n} scenes", ""]
            table = [("base planner (own pick)", "own_pick")] + [(LABELS[v], v) for v in cfg.variants if v in rows]
            d = results["planners"][planner].get("default") or {}
            if "default" in rows:
                table.append((f"**default**: {d['variant']}, switch margin {d['switch_margin']:g} (chosen on val)",
                              "default"))
            table.append(("best-of-N (ceiling)", "best_of_n"))
            cols = [*SUBSCORES, "EPDMS"]
            lines.append("| method | " + " | ".join(cols) + " | NC/DAC-failing deployed | worse / better than own |")
            lines.append("|---|" + "---:|" * (len(cols) + 2))
            for label, key in table:
                wb = "-" if "worse_than_own" not in rows[key] else (
                    f"{_cell(rows[key], 'worse_than_own', digits=0, std=False)} / "
                    f"{_cell(rows[key], 'better_than_own', digits=0, std=False)} %")
                lines.append(f"| {label} | " + " | ".join(_cell(rows[key], c, std=False) for c in cols)
                             + f" | {_cell(rows[key], 'fail_NC_or_DAC', std=False)} | {wb} |")
            lines.append("")
            if "plain" in rows and "design" in rows:
                lines += [f"### {planner}: component headroom (Table 4)", "",
                          "| component | own pick | plain | design | gap closed (design - plain) | ceiling |",
                          "|---|---:|---:|---:|---:|---:|"]
                for c in cols:
                    p, d, ceil = rows["plain"][c]["mean"], rows["design"][c]["mean"], rows["best_of_n"][c]["mean"]
                    gc = gap_closed(d, p, ceil)
                    lines.append(f"| {c} | {_cell(rows['own_pick'], c, std=False)} | {_cell(rows['plain'], c)} | "
                                 f"{_cell(rows['design'], c)} | "
                                 f"{'-' if not np.isfinite(gc) else f'{100 * gc:+.1f} %'} | "
                                 f"{_cell(rows['best_of_n'], c, std=False)} |")
                lines.append("")
            for suffix, what in (("", "all nine heads learned"), ("+exact", "the same scorers, exact t0 + EC"),
                                 ("-agents", "only NC/TTC/TLC/EP learned")):
                trio = [v + suffix for v in ("plain", "random", "design") if v + suffix in rows]
                if len(trio) >= 2:
                    lines += [f"### {planner}: designed against random samples (Table 5), {what}", "",
                              "| | " + " | ".join(trio) + " |", "|---|" + "---:|" * len(trio)]
                    for c in ("EPDMS", "NC", "DAC", "TTC", "EP", "EC", "fail_NC_or_DAC"):
                        lines.append(f"| {c} | " + " | ".join(_cell(rows[v], c) for v in trio) + " |")
                    lines.append("")
            gens = [v for v in ("plain", "longitudinal", "lateral", "design") if v in rows]
            if "lateral" in rows or "longitudinal" in rows:
                lines += [f"### {planner}: each generator alone", "",
                          "| | " + " | ".join(gens) + " |", "|---|" + "---:|" * len(gens)]
                for c in ("EPDMS", "NC", "DAC", "TTC"):
                    lines.append(f"| {c} | " + " | ".join(_cell(rows[v], c) for v in gens) + " |")
                lines.append("")
            gc_row = [f"{v}: {100 * rows[v]['gap_closed']['mean']:+.1f} %" for v in cfg.variants
                      if v in rows and np.isfinite(rows[v]["gap_closed"]["mean"])]
            if gc_row:
                lines += ["Gap to best-of-N closed (scorer - own pick) / (ceiling - own pick): " + ", ".join(gc_row), ""]
    lines += ["## Timings (s)", "", "| step | seconds |", "|---|---:|"]
    lines += [f"| {k} | {v} |" for k, v in results.get("timings", {}).items()]
    return "\n".join(lines) + "\n"


def figure_plain_vs_design(results: dict, planner: str, out: Path, tests: dict, max_scenes: int = 4) -> Path | None:
    """Fig. 4-like panels: scenes of the first test set where the plain and the design scorer (seed of the
    first run) deploy different candidates of the same pool: up to half where the design's pick passes the
    multiplicative gates and the plain one's fails (the paper's "recovered gates"), then the reverse, so the
    figure shows both directions; titles give each pick's gates product and EPDMS."""
    from navscore_ros.core.data.bags import read_scenes
    from navscore_ros.core.render import render_panels
    from navscore_ros.core.scorer.dataset import load_dataset

    pr = results["planners"][planner]
    runs = pr["runs"]
    plain = next((r for r in runs.values() if r["variant"] == "plain"), None)
    design = next((r for r in runs.values() if r["variant"] == "design"), None)
    if plain is None or design is None:
        raise KeyError("needs a plain and a design run")
    test = next(iter(tests))
    data = load_dataset(out / "datasets" / f"{planner}_{test}")
    pp, dp = np.array(plain["eval"][test]["picks"]), np.array(design["eval"][test]["picks"])
    differ = np.flatnonzero(pp != dp)
    if len(differ) == 0:
        raise ValueError("the plain and the design scorer pick the same candidate in every scene")
    lab = data.pool_labels
    gate = lambda s, i: float(np.prod(lab[s, i, :4]))  # noqa: E731  NC*DAC*DDC*TLC
    swing = np.array([gate(s, dp[s]) - gate(s, pp[s]) for s in differ])
    order = np.argsort(-swing, kind="stable")  # design recovers a gate first, then where plain does
    recovered, lost = differ[order][swing[order] > 0], differ[order[::-1]][swing[order[::-1]] < 0]
    half = max_scenes // 2
    chosen = list(recovered[:max(half, max_scenes - len(lost))]) + list(lost[:half])
    chosen += [s for s in differ[order] if s not in chosen][:max_scenes - len(chosen)]
    wanted = {str(data.token[s]) for s in chosen}
    scenes = {sc.token: sc for sc in read_scenes(tests[test]) if sc.token in wanted}
    panels = []
    for s in chosen:
        tok = str(data.token[s])
        title = (f"{tok}: plain pick {pp[s]} (gates {gate(s, pp[s]):.1f}, EPDMS {data.pool_epdms[s, pp[s]]:.2f})  "
                 f"design pick {dp[s]} (gates {gate(s, dp[s]):.1f}, EPDMS {data.pool_epdms[s, dp[s]]:.2f})")
        panels.append((scenes[tok], data.pool_traj[s], [(data.pool_traj[s, pp[s]], "plain scorer", "#e377c2"),
                                                        (data.pool_traj[s, dp[s]], "design scorer", "#1f77b4")],
                       title))
    return render_panels(panels, out / f"fig_plain_vs_design_{planner}.png")
