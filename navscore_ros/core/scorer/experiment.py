"""The experiment runner (paper §5): every row of Tables 2-5 on our scenes, from one YAML file.

``run_experiment(cfg, out)``:

1. **scenes**: the procedural train and val splits are generated into ``OUT/scenes/`` (skipped when the
   bags exist); the test sets are scene bags (``bags/procedural_test``, ``bags/nuscenes_mini``: never
   trained on), and ``folds.bags`` real logs to train *and* test on by k folds (``folds.py``);
2. **datasets** of every planner (``dataset.build_dataset``, resumable shards): train with design ``all``
   (pool + designed rungs + matched random samples, built once, every variant selects its rows by source),
   val and every test set with design ``none`` (pools only: deployment reverts to the planner's
   candidates), the fold bags with design ``all`` (they are trained on); a rerun **rebuilds** a damaged
   shard (its npz changed since written, its sidecar missing or broken) before anything reads it, logging
   ``datasets/<name>/shards/<log>.npz: damaged, rebuilt``;
3. **splits**: one (:class:`Split`: train on the procedural train logs, select on the val logs), or with
   folds one per fold (train also on the real logs outside the fold but one, select also on that one,
   test on the fold's logs);
4. **scorers**: one per planner, trained variant (``VARIANTS``), seed and split, ``train.train_scorer``
   with the epoch chosen on the split's val logs, ``train_workers`` at a time (:func:`train_all`); a scorer
   whose sidecar records the same configuration and data is reused (a rerun resumes);
5. **evaluation** (:func:`_evaluate_planner`) on val and every test set: the planner's own pick, each
   variant's pick, best-of-N (``evaluate.evaluate``), one per-window CSV per deployment and set; with folds
   the real windows pooled out of fold; the default deployment chosen on val (:func:`choose_default`) and
   measured on every set; with folds it is trained once more on every real log (the scorer to ship);
6. **report**: ``results.json`` (every number, per-window EPDMS included), ``tables.md`` (mean ± std over
   seeds, shaped like the paper's Tables 2-5, with 90 % intervals over logs on the test sets:
   :func:`intervals`), ``fig_plain_vs_design_<planner>.png`` (scenes where the plain and the design scorer
   pick differently, like the paper's Fig. 4) and ``report/index.html`` (``report.write_report``).
"""

from __future__ import annotations

import contextlib
import copy
import json
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from navscore_ros.core.metric import SUBSCORES
from navscore_ros.core.rungs.designs import DESIGNS, RANDOM_DESIGNS
from navscore_ros.core.scorer.evaluate import evaluate, fold_rows, gap_closed, merge_out_of_fold, write_scene_csv
from navscore_ros.core.scorer.exact import EXACT_COMPONENTS
from navscore_ros.core.scorer.executors import make_executor
from navscore_ros.foundation.config import check_keys, read_yaml
from navscore_ros.foundation.files import write_json
from navscore_ros.foundation.paths import repo_path, repo_relative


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


_RANDOM = RANDOM_DESIGNS  # the rung registry's names (core/rungs/designs.py)
_DESIGN = DESIGNS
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
    # real logs as a k-fold source (folds.py): {bags: [scene bags], k: folds, name: the pooled out-of-fold set}
    folds: dict | None = None
    train_workers: int = 1  # scorers trained at a time (each on train.threads threads)

    @property
    def real_set(self) -> str | None:
        """Name of the pooled out-of-fold test set of the real logs (None without folds)."""
        return None if not self.folds else str(self.folds.get("name", "real"))

    @staticmethod
    def load(path: str | Path) -> ExperimentConfig:
        path = Path(path)
        data = read_yaml(path, "experiment", what="experiment config")
        check_keys(data, ExperimentConfig, str(path))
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
        if data.get("folds") is not None:
            data["folds"] = _check_folds(path, data["folds"], data.get("tests", {}))
        if int(data.get("train_workers", 1)) < 1:
            raise ValueError(f"{path}: train_workers must be >= 1, got {data['train_workers']}")
        return ExperimentConfig(**data)


def _check_folds(path: Path, folds, tests: dict) -> dict:
    """The ``folds`` section, validated: bags (a non-empty list of existing scene bags), k >= 2, name (of the
    pooled out-of-fold set, default ``real``) not a test set's; no fold bag may also be a test set (its logs
    are trained on)."""
    if not isinstance(folds, dict) or set(folds) - {"bags", "k", "name"} or "bags" not in folds or "k" not in folds:
        raise ValueError(f"{path}: folds must be {{bags: [scene bags], k: N[, name: NAME]}}, got {folds!r}")
    bags = folds["bags"]
    if isinstance(bags, str):
        bags = [bags]
    if not bags:
        raise ValueError(f"{path}: folds.bags is empty")
    missing = [b for b in bags if not repo_path(b).exists()]
    if missing:
        raise ValueError(f"{path}: folds.bags {missing} not found")
    if not isinstance(folds["k"], int) or folds["k"] < 2:
        raise ValueError(f"{path}: folds.k must be an integer >= 2, got {folds['k']!r}")
    name = str(folds.get("name", "real"))
    if name in tests or name == "val":
        raise ValueError(f"{path}: folds.name {name!r} is also a test set's name")
    both = sorted({str(repo_path(b).resolve()) for b in bags} & {str(repo_path(t).resolve()) for t in tests.values()})
    if both:
        raise ValueError(f"{path}: {both} is a fold bag and a test set: its logs are trained on, so it cannot "
                         "also be a test set (its out-of-fold windows are the test set)")
    return {"bags": list(bags), "k": int(folds["k"]), "name": name}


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


def _train_config(cfg: ExperimentConfig, planner: str, variant: str, seed: int, train: str, val: str):
    from navscore_ros.core.scorer.train import TrainConfig

    v = VARIANTS[variant]
    d = copy.deepcopy(cfg.train)
    d.update(planner=planner, train=train, val=val, sources=v.sources, seed=seed,
             learn=v.learn, exact=v.exact if v.same_scorer_as is None else ())
    return TrainConfig.from_dict(d)


def trained_variant(variant: str) -> str:
    """The variant whose scorer ``variant`` deploys (itself unless it only changes the deployment)."""
    return VARIANTS[variant].same_scorer_as or variant


#: datasets used together: ((dataset directory, its logs to use or None for all), ...)
Parts = tuple[tuple[str, tuple[str, ...] | None], ...]


def _describe(parts: Parts) -> str:
    return " + ".join(d if logs is None else f"{d}[{len(logs)} logs]" for d, logs in parts)


def parts_fingerprint(parts: Parts) -> str:
    """``train.dataset_fingerprint`` of the parts used together, from their manifests alone (what
    :func:`load_parts` gives, without reading a shard)."""
    from navscore_ros.core.scorer.dataset import read_manifest
    from navscore_ros.core.scorer.dataset.data import concat_manifest, manifest_of_logs
    from navscore_ros.core.scorer.train import dataset_fingerprint

    return dataset_fingerprint(concat_manifest([manifest_of_logs(read_manifest(d)[1], logs) for d, logs in parts]))


def load_parts(parts: Parts, sources: tuple[str, ...] | None = None):
    """The parts as one ScorerData (every shard verified), keeping the extra rows of ``sources``."""
    from navscore_ros.core.scorer.dataset import load_dataset
    from navscore_ros.core.scorer.dataset.data import concat_data

    datas = []
    for d, logs in parts:
        data = load_dataset(d)
        datas.append((data if logs is None else data.select_logs(logs)).select_sources(sources))
    return concat_data(datas)


def _reusable(ckpt: Path, tcfg, train_print: str, val_print: str) -> bool:
    """A scorer can be reused when its sidecar records the same training configuration (dataset paths
    aside) and datasets with the same content fingerprints."""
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
    return got == want and prints == [train_print, val_print]


@dataclass(frozen=True)
class TrainJob:
    """One scorer to train: where it goes, its configuration, the data it trains and selects its epoch on."""

    ckpt: str
    config: object  # TrainConfig
    train: Parts
    val: Parts
    command: str


def run_train_job(job: TrainJob):
    """Train one scorer (in a worker process); the parent writes the files: (ckpt, model, config, meta)."""
    from navscore_ros.core.scorer.train import train_scorer

    train = load_parts(job.train, job.config.sources)
    val = load_parts(job.val, ())
    res = train_scorer(train, val, job.config, None, progress=False, command=job.command)
    return job.ckpt, res.model, res.config, res.meta


def train_all(jobs: list[TrainJob], workers: int, log) -> None:
    """Train every job, ``workers`` at a time (each on ``train.threads`` threads), writing each scorer as it
    finishes: an interrupted run keeps the finished ones and a rerun trains only the rest."""
    from navscore_ros.core.scorer.executors import LocalExecutor
    from navscore_ros.core.scorer.train import write_outputs

    if not jobs:
        return
    log(f"training {len(jobs)} scorer(s), {workers} at a time")
    for i, (ckpt, model, mcfg, meta) in enumerate(LocalExecutor(workers).map_unordered(run_train_job, jobs), 1):
        write_outputs(ckpt, model, mcfg, meta)
        log(f"[{i}/{len(jobs)}] {Path(ckpt).name}: best epoch {meta['best_epoch']} (val EPDMS "
            f"{meta['best_val_epdms']:.4f}), {meta['train_seconds']:.0f} s")


@dataclass(frozen=True)
class Split:
    """What one scorer of a (variant, seed) trains and selects on, and where it is evaluated: the whole
    procedural split (``name`` ""), or fold f of the real logs (``name`` "f<f>"), which also tests on the
    fold's held-out real logs (``test_logs``)."""

    name: str
    train: Parts
    val: Parts
    test_logs: tuple[str, ...] = ()

    @property
    def suffix(self) -> str:
        """What this split's files (checkpoints, per-window CSVs) add to their names: "" or "_f<f>"."""
        return f"_{self.name}" if self.name else ""

    def checkpoint(self, scorers: Path, planner: str, variant: str, seed: int) -> Path:
        return scorers / f"{planner}_{variant}_s{seed}{self.suffix}.pt"


def mean_entry(entries: list[dict]) -> dict:
    """Evaluation entries of one scene set by several scorers (the folds' scorers of one variant and seed)
    as one: every number averaged, per-window values averaged window by window, picks dropped."""
    if len(entries) == 1:
        return entries[0]

    def avg(xs):
        if isinstance(xs[0], dict):
            return {k: avg([x[k] for x in xs]) for k in xs[0]}
        if isinstance(xs[0], list):
            return np.nanmean(np.array(xs, float), axis=0).tolist()
        vals = np.array([np.nan if x is None else x for x in xs], float)
        return float(np.nanmean(vals)) if np.isfinite(vals).any() else float("nan")

    return {k: avg([e[k] for e in entries]) for k in entries[0] if k != "picks"} | {"folds": len(entries)}


def run_experiment(cfg: ExperimentConfig, out: str | Path, progress: bool = True, log=print,
                   executor: str = "local", address: str | None = None) -> dict:
    """Run the whole experiment into ``out``; returns the results dict (also written as results.json).

    executor / address: how the datasets are built (``executors.make_executor``: ``local`` with
    ``cfg.workers`` processes, or ``ray``, on a running cluster when ``address`` is given), one executor
    for every build, made (and a cluster connected) before anything else. Every executor gives the same
    shards, so they are not part of the configuration (config.json, results.json). The scorers train on
    this machine, ``cfg.train_workers`` at a time."""
    with contextlib.closing(make_executor(executor, cfg.workers, address)) as ex:
        return _run(cfg, Path(out), progress, log, ex)


@dataclass
class _Laps:
    """The run's step timings (results.json ``timings``), each logged with the time since the run began."""

    log: Callable[[str], object]
    t0: float = field(default_factory=time.perf_counter)
    timings: dict[str, float] = field(default_factory=dict)

    def lap(self, name: str, since: float) -> None:
        self.timings[name] = round(time.perf_counter() - since, 1)
        self.log(f"[{time.perf_counter() - self.t0:7.1f} s] {name}: {self.timings[name]} s")


def _run(cfg: ExperimentConfig, out: Path, progress: bool, log, ex) -> dict:
    import torch  # noqa: F401  (fail early when torch is missing)

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "config.json").write_text(json.dumps(asdict(cfg), indent=2) + "\n")
    laps = _Laps(log)
    t = time.perf_counter()
    train_bag = generate_split("train", cfg.train_logs, cfg.procedural_seed, cfg.procedural_config,
                               out / "scenes" / "train", progress)
    val_bag = generate_split("val", cfg.val_logs, cfg.procedural_seed, cfg.procedural_config, out / "scenes" / "val",
                             progress)
    laps.lap("scenes", t)
    common = dict(workers=cfg.workers, executor=ex, progress=progress, rung_config=rung_config(cfg.rungs))
    tests = {name: repo_path(p) for name, p in cfg.tests.items()}
    ds, scorers = out / "datasets", out / "scorers"
    # 1. datasets of every planner (the real logs with rungs and random rows: they are trained on)
    _build_datasets(cfg, ds, train_bag, val_bag, tests, common, laps)
    # 2. the splits: the procedural one, or one per fold of the real logs
    splits, folds = _make_splits(cfg, ds)
    # 3. every scorer (variant x seed x split) that is not reusable, trained train_workers at a time
    jobs = _scorer_jobs(cfg, splits, scorers, log)
    t = time.perf_counter()
    train_all(jobs, cfg.train_workers, log)
    laps.lap("scorers", t)
    # 4. evaluation, per planner
    results: dict = {"experiment": cfg.name, "config": asdict(cfg), "planners": {}}
    for planner in cfg.planners:
        t = time.perf_counter()
        results["planners"][planner] = _evaluate_planner(cfg, planner, splits[planner], folds.get(planner), ds,
                                                         scorers, out, tests, log)
        laps.lap(f"{planner} evaluation", t)
    # 5. with real logs: each planner's default trained once more, on every real log (the scorer shipped)
    if cfg.real_set:
        t = time.perf_counter()
        _train_shipped(cfg, results, ds, scorers, log)
        laps.lap("scorers on every real log", t)
    results["seconds"] = round(time.perf_counter() - laps.t0, 1)
    results["timings"] = laps.timings
    _write_outputs(cfg, out, results, tests, log)
    return results


def _build_datasets(cfg: ExperimentConfig, ds: Path, train_bag: Path, val_bag: Path, tests: dict, common: dict,
                    laps: _Laps) -> None:
    """Every planner's datasets: train (design all), val and the test sets (design none), the fold bags
    (design all: they are trained on); resumable, a damaged shard rebuilt."""
    from navscore_ros.core.scorer.dataset import build_dataset

    real = cfg.real_set
    log = laps.log
    for planner in cfg.planners:
        t = time.perf_counter()

        def echo(name: str):
            """Each build's report lines, named: a damaged shard (changed npz, broken or missing sidecar)
            is rebuilt here before anything reads the dataset, and the line says which."""
            return lambda line: log(f"datasets/{name}/{line}")

        build_dataset([train_bag], planner, ds / f"{planner}_train", design="all", echo=echo(f"{planner}_train"),
                      **common)
        build_dataset([val_bag], planner, ds / f"{planner}_val", design="none", echo=echo(f"{planner}_val"), **common)
        for name, bag in tests.items():
            build_dataset([bag], planner, ds / f"{planner}_{name}", design="none",
                          max_scenes=cfg.max_test_scenes or None, echo=echo(f"{planner}_{name}"), **common)
        if real:
            build_dataset([repo_path(b) for b in cfg.folds["bags"]], planner, ds / f"{planner}_{real}",
                          design="all", echo=echo(f"{planner}_{real}"), **common)
        laps.lap(f"{planner} datasets", t)


def _make_splits(cfg: ExperimentConfig, ds: Path) -> tuple[dict[str, list[Split]], dict[str, list]]:
    """({planner: its splits}, {planner: its folds}): the procedural split, or one per fold of the real logs."""
    from navscore_ros.core.scorer.dataset import load_dataset
    from navscore_ros.core.scorer.folds import make_folds

    real = cfg.real_set
    splits: dict[str, list[Split]] = {}
    folds: dict[str, list] = {}
    for planner in cfg.planners:
        proc_train, proc_val = ((str(ds / f"{planner}_{k}"), None) for k in ("train", "val"))
        if not real:
            splits[planner] = [Split("", (proc_train,), (proc_val,))]
            continue
        real_dir = str(ds / f"{planner}_{real}")
        folds[planner] = make_folds(load_dataset(real_dir).logs(), int(cfg.folds["k"]))
        splits[planner] = [Split(f"f{f.index}", (proc_train, (real_dir, f.train)), (proc_val, (real_dir, f.val)),
                                 f.test) for f in folds[planner]]
    return splits, folds


def _scorer_jobs(cfg: ExperimentConfig, splits: dict[str, list[Split]], scorers: Path, log) -> list[TrainJob]:
    """A job per scorer (planner x trained variant x seed x split) whose checkpoint is not reusable."""
    jobs = []
    for planner in cfg.planners:
        for trained in dict.fromkeys(trained_variant(v) for v in cfg.variants):
            for seed in cfg.seeds:
                for split in splits[planner]:
                    jobs += _job(cfg, planner, trained, seed, split.train, split.val,
                                 split.checkpoint(scorers, planner, trained, seed), log)
    return jobs


def _train_shipped(cfg: ExperimentConfig, results: dict, ds: Path, scorers: Path, log) -> None:
    """With real logs: each planner's default (if any) trained once more on every real log (the scorer to
    ship), recorded as ``results["planners"][planner]["shipped"]``."""
    real = cfg.real_set
    jobs, shipped = [], {}
    for planner in cfg.planners:
        d = results["planners"][planner]["default"]
        if d["variant"] is None:
            continue
        trained, seed = trained_variant(d["variant"]), cfg.seeds[0]
        real_dir = str(ds / f"{planner}_{real}")
        ckpt = scorers / f"{planner}_{trained}_s{seed}_all.pt"
        train_parts = ((str(ds / f"{planner}_train"), None), (real_dir, None))
        jobs += _job(cfg, planner, trained, seed, train_parts, ((str(ds / f"{planner}_val"), None),), ckpt, log)
        shipped[planner] = {"checkpoint": str(ckpt), "variant": d["variant"], "switch_margin": d["switch_margin"]}
    train_all(jobs, cfg.train_workers, log)
    for planner, entry in shipped.items():
        results["planners"][planner]["shipped"] = entry


def _write_outputs(cfg: ExperimentConfig, out: Path, results: dict, tests: dict, log) -> None:
    """results.json (with the aggregate), tables.md, the plain-vs-design figures and the HTML report."""
    from navscore_ros.core.scorer.report import write_report

    real = cfg.real_set
    results["aggregate"] = aggregate(results, cfg)
    write_json(out / "results.json", results)
    (out / "tables.md").write_text(tables_markdown(results, cfg))
    figure_sets = {real: [repo_path(b) for b in cfg.folds["bags"]]} if real else tests  # the real windows first
    for planner in cfg.planners:
        try:
            figure_plain_vs_design(results, planner, out, figure_sets)
        except (KeyError, ValueError) as exc:
            log(f"figure for {planner}: skipped ({exc})")
    write_report(out, workers=cfg.workers, log=log)  # navscore report OUT: the page to browse


def _job(cfg: ExperimentConfig, planner: str, trained: str, seed: int, train: Parts, val: Parts, ckpt: Path,
         log) -> list[TrainJob]:
    """[the job that trains ``ckpt``], or [] when the scorer there has the same configuration and data."""
    tcfg = _train_config(cfg, planner, trained, seed, _describe(train), _describe(val))
    if _reusable(ckpt, tcfg, parts_fingerprint(train), parts_fingerprint(val)):
        log(f"{ckpt.name}: reused (same configuration)")
        return []
    return [TrainJob(str(ckpt), tcfg, train, val, f"navscore experiment (variant {trained}, seed {seed})")]


def _evaluate_planner(cfg: ExperimentConfig, planner: str, splits: list[Split], folds, ds: Path, scorers: Path,
                      out: Path, tests: dict, log) -> dict:
    """Every variant and seed of one planner on val, every test set and (with folds) the pooled
    out-of-fold real windows; the default chosen on val and measured on every set."""
    pe = _PlannerEval(cfg, planner, splits, scorers, out, _planner_sets(cfg, planner, splits, ds, tests))
    runs = {f"{variant}/s{seed}": pe.run_entry(variant, seed) for variant in cfg.variants for seed in cfg.seeds}
    base, windows = pe.base_and_windows()
    default = choose_default(runs, base["val"])
    if default["variant"] is not None:  # the chosen deployment, measured on every set (reported, never chosen on)
        default["eval"] = {f"s{seed}": pe.measure(default["variant"], seed, default["switch_margin"], "default")
                           for seed in cfg.seeds}
    entry = {"base": base, "runs": runs, "default": default, "windows": windows,
             "tokens": {n: d.token.tolist() for n, d in pe.sets.scored().items()}}
    if cfg.real_set:
        entry["folds"] = [f.to_dict() for f in folds]
        _write_fold_manifests(out, planner, splits)
    return entry


@dataclass(frozen=True)
class _PlannerSets:
    """The scene sets one planner is evaluated on: each split's val logs, the test sets by name and, with
    folds, the real set's pools (``real``: its name) with the rows each split holds out."""

    vals: list
    tests: dict
    real: str | None = None
    pools: object | None = None
    fold_rows: tuple[np.ndarray, ...] = ()

    def scored(self) -> dict:
        """The sets reported per window: the test sets and the pooled real windows."""
        return {**self.tests, **({self.real: self.pools} if self.real else {})}

    def of_split(self, i: int) -> dict:
        """What split ``i``'s scorers predict: its val logs, every test set, its held-out real windows."""
        return {"val": self.vals[i], **self.tests, **({self.real: self.pools.subset(self.fold_rows[i])}
                                                      if self.real else {})}


def _planner_sets(cfg: ExperimentConfig, planner: str, splits: list[Split], ds: Path, tests: dict) -> _PlannerSets:
    from navscore_ros.core.scorer.dataset import load_dataset

    real = cfg.real_set
    test_data = {name: load_dataset(ds / f"{planner}_{name}") for name in tests}
    vals = [load_parts(s.val, ()) for s in splits]
    if not real:
        return _PlannerSets(vals, test_data)
    pools = load_dataset(ds / f"{planner}_{real}").select_sources(())
    return _PlannerSets(vals, test_data, real, pools, tuple(fold_rows(pools.log_name, s.test_logs) for s in splits))


@dataclass
class _PlannerEval:
    """One planner's deployments measured: each scorer loaded and run once on its split's sets (variants
    sharing a scorer included), its predictions kept by checkpoint."""

    cfg: ExperimentConfig
    planner: str
    splits: list[Split]
    scorers: Path
    out: Path
    sets: _PlannerSets
    loaded: dict[str, tuple[dict, dict]] = field(default_factory=dict)  # checkpoint -> (meta, {set: predictions})

    @property
    def composition(self) -> str:
        return self.cfg.train.get("composition", "epdms")

    def checkpoint(self, split: Split, variant: str, seed: int) -> Path:
        return split.checkpoint(self.scorers, self.planner, trained_variant(variant), seed)

    def load(self, i: int, variant: str, seed: int) -> tuple[dict, dict]:
        """(meta, {set: predictions}) of split ``i``'s scorer of ``variant`` and ``seed``."""
        from navscore_ros.core.scorer.evaluate import scorer_predictions
        from navscore_ros.core.scorer.model import load_scorer

        ckpt = str(self.checkpoint(self.splits[i], variant, seed))
        if ckpt not in self.loaded:
            model, _, meta = load_scorer(ckpt)
            self.loaded[ckpt] = meta, {name: scorer_predictions(model, d) for name, d in self.sets.of_split(i).items()}
        return self.loaded[ckpt]

    def measure(self, variant: str, seed: int, margin: float, csv_name: str) -> dict:
        """The entries of one deployment (variant, seed, switch margin) on every set."""
        exact, sets, real = VARIANTS[variant].exact, self.sets, self.sets.real
        per_set: dict[str, list] = {"val": [], **{name: [] for name in sets.tests}}
        out_of_fold = []
        for i, split in enumerate(self.splits):
            pred = self.load(i, variant, seed)[1]
            per_set["val"].append(_eval_entry(evaluate(sets.vals[i], pred["val"], self.composition, exact, margin),
                                              windows=False))
            for name, data in sets.tests.items():
                ev = evaluate(data, pred[name], self.composition, exact, margin)
                write_scene_csv(self.out / "eval" / f"{self.planner}_{csv_name}_s{seed}_{name}{split.suffix}.csv", ev)
                per_set[name].append(_eval_entry(ev))
            if real:
                out_of_fold.append((sets.fold_rows[i], pred[real]))
        entries = {name: mean_entry(e) for name, e in per_set.items()}
        if real:  # every real window scored once, by the scorer of the fold that held its log out
            ev = evaluate(sets.pools, merge_out_of_fold(sets.pools, out_of_fold), self.composition, exact, margin)
            write_scene_csv(self.out / "eval" / f"{self.planner}_{csv_name}_s{seed}_{real}.csv", ev)
            entries[real] = _eval_entry(ev)
        return entries

    def val_by_margin(self, variant: str, seed: int) -> dict:
        """{switch margin: the val entry (no picks, no windows)} of ``variant``'s scorers of ``seed``."""
        return {str(m): mean_entry([_eval_entry(evaluate(self.sets.vals[i], self.load(i, variant, seed)[1]["val"],
                                                         self.composition, VARIANTS[variant].exact, m),
                                                picks=False, windows=False) for i in range(len(self.splits))])
                for m in self.cfg.switch_margins}

    def run_entry(self, variant: str, seed: int) -> dict:
        """results.json's run of (variant, seed): its checkpoints, training numbers, every set at margin 0
        and the val logs at every switch margin."""
        evals = self.measure(variant, seed, 0.0, variant)
        margins = self.val_by_margin(variant, seed)
        metas = [self.load(i, variant, seed)[0] for i in range(len(self.splits))]
        real = self.sets.real
        return {
            "variant": variant, "seed": seed, "exact": list(VARIANTS[variant].exact),
            "checkpoint": str(self.checkpoint(self.splits[0], variant, seed)),
            "checkpoints": [str(self.checkpoint(s, variant, seed)) for s in self.splits],
            "best_epoch": [m.get("best_epoch") for m in metas] if real else metas[0].get("best_epoch"),
            "best_val_epdms": [m.get("best_val_epdms") for m in metas] if real else metas[0].get("best_val_epdms"),
            "train_seconds": float(sum(m.get("train_seconds") or 0 for m in metas)), "eval": evals,
            "val_by_margin": margins, "composition": self.composition}

    def base_and_windows(self) -> tuple[dict, dict]:
        """(own pick and best-of-N summaries per set, val the mean over splits; the per-window own pick and
        best-of-N EPDMS of every scored set with its logs)."""
        base = {"val": mean_entry([{"summary": evaluate(v).summary()} for v in self.sets.vals])["summary"]}
        windows = {}
        for name, data in self.sets.scored().items():
            ev = evaluate(data)
            base[name] = ev.summary() | {"logs": len(set(data.log_name.tolist()))}
            windows[name] = {"logs": data.log_name.tolist(), "own_pick": ev.own.epdms.tolist(),
                             "best_of_n": ev.best.epdms.tolist()}
        return base, windows


def _write_fold_manifests(out: Path, planner: str, splits: list[Split]) -> None:
    """``OUT/folds/<planner>_<fold>.json``: per part (train, val, test) the logs and the shard build keys
    (dataset, log, key, sha256) it uses: what the fold-disjointness test reads."""
    from navscore_ros.core.scorer.dataset import read_manifest
    from navscore_ros.core.scorer.dataset.data import manifest_of_logs

    def shards(parts: Parts) -> list[dict]:
        rows = []
        for d, logs in parts:
            for e in manifest_of_logs(read_manifest(d)[1], logs)["shards"]:
                rows.append({"dataset": repo_relative(d), "log": e["log"], "key": e["key"], "sha256": e["sha256"]})
        return rows

    for split in splits:
        real_dir = split.train[-1][0]
        doc = {"fold": split.name, "train": shards(split.train), "val": shards(split.val),
               "test": shards(((real_dir, split.test_logs),))}
        (out / "folds").mkdir(parents=True, exist_ok=True)
        write_json(out / "folds" / f"{planner}_{split.name}.json", doc)


METRICS = (*SUBSCORES, "EPDMS", "fail_NC", "fail_DAC", "fail_NC_or_DAC")


def _eval_entry(ev, picks: bool = True, windows: bool = True) -> dict:
    """What results.json keeps of one evaluation: the summary, the share of windows worse and better than
    the own pick, the picks and the realised EPDMS of every window (the bootstrap over logs resamples them)."""
    worse, better = ev.versus_own()
    entry = {"summary": ev.summary(), "worse_than_own": worse, "better_than_own": better}
    if picks:
        entry["picks"] = ev.scorer.picks.tolist()
    if windows:
        entry["window_epdms"] = ev.scorer.epdms.tolist()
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
            if test in pr.get("windows", {}):
                rows["intervals"] = intervals(pr, test, cfg)
            agg[planner][test] = rows
    return agg


#: the differences that are the paper's claim, per family of variants (all learned, +exact, -agents)
CLAIMS = tuple((f"design{x} - plain{x}", f"design{x}", f"plain{x}") for x in ("", "+exact", "-agents")) + tuple(
    (f"design{x} - random{x}", f"design{x}", f"random{x}") for x in ("", "+exact", "-agents"))


def intervals(pr: dict, test: str, cfg: ExperimentConfig) -> dict:
    """EPDMS of the headline policies on one test set with a 90 % interval from a bootstrap over its logs
    (``folds.bootstrap_logs``; a scorer's windows averaged over its seeds first), and the paired
    differences design - plain, design - random and every scorer - own pick."""
    from navscore_ros.core.scorer.folds import bootstrap_logs

    win = pr["windows"][test]
    series = {"own_pick": np.array(win["own_pick"]), "best_of_n": np.array(win["best_of_n"])}
    for variant in cfg.variants:
        runs = [r["eval"][test]["window_epdms"] for r in pr["runs"].values() if r["variant"] == variant]
        if runs:
            series[variant] = np.mean(np.array(runs, float), axis=0)
    if (pr.get("default") or {}).get("eval"):
        series["default"] = np.mean(np.array([e[test]["window_epdms"] for e in pr["default"]["eval"].values()]), 0)
    for name, a, b in CLAIMS:
        if a in series and b in series:
            series[name] = series[a] - series[b]
    for name in [k for k in series if k not in ("own_pick", "best_of_n") and " - " not in k]:
        series[f"{name} - own_pick"] = series[name] - series["own_pick"]  # does it beat its planner?
    return bootstrap_logs(series, win["logs"])


def _cell(row: dict, metric: str, scale: float = 100.0, digits: int = 2, std: bool = True) -> str:
    m = row.get(metric, {}).get("mean")
    if m is None or not np.isfinite(m):
        return "-"
    s = row[metric].get("std", 0.0)
    txt = f"{scale * m:.{digits}f}"
    return txt + (f" ± {scale * s:.{digits}f}" if std and s and np.isfinite(s) else "")


def tables_markdown(results: dict, cfg: ExperimentConfig) -> str:
    """The paper's tables on our scenes (percent; mean ± std over seeds where there are several)."""
    lines = _preamble_lines(results, cfg)
    for test in ("val", *cfg.tests, *([cfg.real_set] if cfg.real_set else [])):
        lines += ["## Validation logs (`val`: checkpoints and the default are chosen here)" if test == "val"
                  else f"## Test set `{test}`" + (" (pooled out-of-fold windows)" if test == cfg.real_set else ""), ""]
        for planner in cfg.planners:
            lines += _set_lines(results, cfg, planner, test)
    lines += ["## Timings (s)", "", "| step | seconds |", "|---|---:|"]
    lines += [f"| {k} | {v} |" for k, v in results.get("timings", {}).items()]
    return "\n".join(lines) + "\n"


def _preamble_lines(results: dict, cfg: ExperimentConfig) -> list[str]:
    """The title, what was trained and selected on, the folds' protocol, and each planner's default."""
    lines = [f"# Experiment `{cfg.name}`", "",
             f"Seeds {list(cfg.seeds)}; variants {list(cfg.variants)}; train {cfg.train_logs} procedural logs, "
             f"checkpoint selected on {cfg.val_logs} val logs; {results.get('seconds', 0):.0f} s in all. "
             "Scores in percent. EC of every policy against its own previous pick.", ""]
    if cfg.real_set:
        lines += [f"Real logs {cfg.folds['bags']} in {cfg.folds['k']} folds by log (`folds.py`): each fold's scorers "
                  "train on the procedural train logs plus the real logs outside the fold, less one real log that "
                  "joins the procedural val logs for epoch selection; the planners stay frozen. "
                  f"`{cfg.real_set}` is every real window scored once, by the scorers of the fold that held its log "
                  "out; the procedural test sets and `val` are the mean over the folds' scorers. Intervals: 90 % "
                  "percentile bootstrap over logs (2000 resamples of the logs, windows of a log kept together), "
                  "of the seed-averaged scorer; ± is the std over seeds.", ""]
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
    return [*lines, ""]


def _set_lines(results: dict, cfg: ExperimentConfig, planner: str, test: str) -> list[str]:
    """One planner's tables on one set: the headline (test sets), Tables 2/3, 4 and 5, each generator
    alone, and the gap to best-of-N closed."""
    rows = results["aggregate"][planner][test]
    base = results["planners"][planner]["base"][test]
    n = f"{base['scenes']:.0f} windows" + (f" of {base['logs']} logs" if "logs" in base else "")
    lines = headline_lines(planner, rows, results["planners"][planner], cfg) if "intervals" in rows else []
    lines += _components_lines(results, cfg, planner, rows, n)
    if "plain" in rows and "design" in rows:
        lines += _headroom_lines(planner, rows)
    lines += _versus_random_lines(planner, rows)
    if "lateral" in rows or "longitudinal" in rows:
        gens = [v for v in ("plain", "longitudinal", "lateral", "design") if v in rows]
        lines += _compare_lines(f"### {planner}: each generator alone", gens, ("EPDMS", "NC", "DAC", "TTC"), rows)
    gc_row = [f"{v}: {100 * rows[v]['gap_closed']['mean']:+.1f} %" for v in cfg.variants
              if v in rows and np.isfinite(rows[v]["gap_closed"]["mean"])]
    if gc_row:
        lines += ["Gap to best-of-N closed (scorer - own pick) / (ceiling - own pick): " + ", ".join(gc_row), ""]
    return lines


def _components_lines(results: dict, cfg: ExperimentConfig, planner: str, rows: dict, n: str) -> list[str]:
    """Tables 2/3: every policy's realised components, failing rate, and windows worse / better than own."""
    table = [("base planner (own pick)", "own_pick")] + [(LABELS[v], v) for v in cfg.variants if v in rows]
    d = results["planners"][planner].get("default") or {}
    if "default" in rows:
        table.append((f"**default**: {d['variant']}, switch margin {d['switch_margin']:g} (chosen on val)", "default"))
    table.append(("best-of-N (ceiling)", "best_of_n"))
    cols = [*SUBSCORES, "EPDMS"]
    lines = [f"### {planner}: realised components (Tables 2/3), {n}", "",
             "| method | " + " | ".join(cols) + " | NC/DAC-failing deployed | worse / better than own |",
             "|---|" + "---:|" * (len(cols) + 2)]
    for label, key in table:
        wb = "-" if "worse_than_own" not in rows[key] else (
            f"{_cell(rows[key], 'worse_than_own', digits=0)} / {_cell(rows[key], 'better_than_own', digits=0)} %")
        lines.append(f"| {label} | " + " | ".join(_cell(rows[key], c) for c in cols)
                     + f" | {_cell(rows[key], 'fail_NC_or_DAC')} | {wb} |")
    return [*lines, ""]


def _headroom_lines(planner: str, rows: dict) -> list[str]:
    """Table 4: per component, own pick, plain, design, the gap design closes over plain, the ceiling."""
    lines = [f"### {planner}: component headroom (Table 4)", "",
             "| component | own pick | plain | design | gap closed (design - plain) | ceiling |",
             "|---|---:|---:|---:|---:|---:|"]
    for c in [*SUBSCORES, "EPDMS"]:
        gc = gap_closed(rows["design"][c]["mean"], rows["plain"][c]["mean"], rows["best_of_n"][c]["mean"])
        lines.append(f"| {c} | {_cell(rows['own_pick'], c, std=False)} | {_cell(rows['plain'], c)} | "
                     f"{_cell(rows['design'], c)} | {'-' if not np.isfinite(gc) else f'{100 * gc:+.1f} %'} | "
                     f"{_cell(rows['best_of_n'], c, std=False)} |")
    return [*lines, ""]


def _versus_random_lines(planner: str, rows: dict) -> list[str]:
    """Table 5 per family of variants: plain, random and design side by side (where two of them ran)."""
    lines: list[str] = []
    for suffix, what in (("", "all nine heads learned"), ("+exact", "the same scorers, exact t0 + EC"),
                         ("-agents", "only NC/TTC/TLC/EP learned")):
        trio = [v + suffix for v in ("plain", "random", "design") if v + suffix in rows]
        if len(trio) >= 2:
            lines += _compare_lines(f"### {planner}: designed against random samples (Table 5), {what}", trio,
                                    ("EPDMS", "NC", "DAC", "TTC", "EP", "EC", "fail_NC_or_DAC"), rows)
    return lines


def _compare_lines(title: str, variants: list[str], metrics: tuple[str, ...], rows: dict) -> list[str]:
    """A table of ``metrics`` (rows) by ``variants`` (columns) under ``title``."""
    lines = [title, "", "| | " + " | ".join(variants) + " |", "|---|" + "---:|" * len(variants)]
    lines += [f"| {c} | " + " | ".join(_cell(rows[v], c) for v in variants) + " |" for c in metrics]
    return [*lines, ""]


def headline_lines(planner: str, rows: dict, pr: dict, cfg: ExperimentConfig) -> list[str]:
    """The headline table of one test set: EPDMS with seeds' std and the 90 % interval over logs, and the
    paper's claims (design - plain, design - random) with their paired intervals."""
    iv = rows["intervals"]
    first = next(iter(iv.values()))
    lines = [f"### {planner}: headline EPDMS, {first['windows']} windows of {first['logs']} logs, "
             f"{len(cfg.seeds)} seed(s)", "",
             "| policy | EPDMS (± std over seeds) | 90 % interval over logs | - own pick (paired) | its 90 % interval |",
             "|---|---:|---:|---:|---:|"]
    d = pr.get("default") or {}
    names = [("own_pick", "base planner (own pick)")] + [(v, LABELS[v]) for v in cfg.variants] + [
        ("default", f"default: {d.get('variant')}, switch margin {d.get('switch_margin')}"),
        ("best_of_n", "best-of-N (ceiling)")]
    for key, label in names:
        if key in iv:
            d_own = iv.get(f"{key} - own_pick")
            vs_own = (f"{100 * d_own['mean']:+.2f} | [{100 * d_own['lo']:+.2f}, {100 * d_own['hi']:+.2f}]"
                      if d_own else "- | -")
            lines.append(f"| {label} | {_cell(rows[key], 'EPDMS')} | "
                         f"[{100 * iv[key]['lo']:.2f}, {100 * iv[key]['hi']:.2f}] | {vs_own} |")
    claims = [c for c, _, _ in CLAIMS if c in iv]
    if claims:
        lines += ["", "| difference (paired, same resampled logs) | EPDMS points | 90 % interval | outside the interval? |",
                  "|---|---:|---:|---|"]
        for c in claims:
            lo, hi = iv[c]["lo"], iv[c]["hi"]
            verdict = ("- (one log: no interval)" if iv[c]["logs"] < 2 else "yes: design higher" if lo > 0
                       else "yes: design lower" if hi < 0 else "no: 0 inside")
            lines.append(f"| {c} | {100 * iv[c]['mean']:+.2f} | [{100 * lo:+.2f}, {100 * hi:+.2f}] | {verdict} |")
    return lines + [""]


def figure_plain_vs_design(results: dict, planner: str, out: Path, tests: dict, max_scenes: int = 4) -> Path | None:
    """Fig. 4-like panels: scenes of the first of ``tests`` (name -> scene bag or bags) where the plain and the design scorer (seed of the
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
    data = load_dataset(out / "datasets" / f"{planner}_{test}").select_sources(())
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
    bags = tests[test] if isinstance(tests[test], list | tuple) else [tests[test]]
    scenes = {sc.token: sc for bag in bags for sc in read_scenes(bag) if sc.token in wanted}
    panels = []
    for s in chosen:
        tok = str(data.token[s])
        title = (f"{tok}: plain pick {pp[s]} (gates {gate(s, pp[s]):.1f}, EPDMS {data.pool_epdms[s, pp[s]]:.2f})  "
                 f"design pick {dp[s]} (gates {gate(s, dp[s]):.1f}, EPDMS {data.pool_epdms[s, dp[s]]:.2f})")
        panels.append((scenes[tok], data.pool_traj[s], [(data.pool_traj[s, pp[s]], "plain scorer", "#e377c2"),
                                                        (data.pool_traj[s, dp[s]], "design scorer", "#1f77b4")],
                       title))
    return render_panels(panels, out / f"fig_plain_vs_design_{planner}.png")
