"""The parallel dataset builder: :func:`build_dataset` reads the scene bags, decides which log shards are
valid, missing, damaged or stale, has an executor compute the others (:func:`~.worker.run_log_task`) and
writes every file itself (shard, sidecar, manifest after each shard), so workers need no write access."""

from __future__ import annotations

import dataclasses
import json
import os
import shlex
import sys
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from navscore_ros.core.data.bags import ReadStats, read_scenes
from navscore_ros.core.metric import DEFAULT_CONFIG
from navscore_ros.core.planners import PlannerCheckpointError
from navscore_ros.core.planners.config import PROFILES
from navscore_ros.core.reference import REFERENCE_VERSION
from navscore_ros.core.rungs import DEFAULT_CONFIG_PATH as DEFAULT_RUNG_CONFIG_PATH
from navscore_ros.core.rungs import RungConfig
from navscore_ros.core.rungs import load_config as load_rung_config
from navscore_ros.core.scene import Scene
from navscore_ros.core.scorer.dataset.format import (
    FORMAT,
    MANIFEST,
    SHARDS_DIR,
    SOURCES,
    DatasetError,
    bag_sha256,
    design_sources,
    file_sha256,
    log_key,
    read_shard,
    rung_config_dict,
    rung_config_sha256,
    shard_name,
    write_shard,
)
from navscore_ros.core.scorer.dataset.manifest import Manifest, SceneBag, ShardEntry
from navscore_ros.core.scorer.dataset.worker import LogResult, LogTask, PlannerSpec, cached_planner, run_log_task
from navscore_ros.core.scorer.executors import Executor, make_executor
from navscore_ros.foundation.files import write_json
from navscore_ros.foundation.paths import data_path, repo_relative


@dataclass
class BuildReport:
    """What :func:`build_dataset` did. ``lines``: one per non-valid shard, foreign shards, and the summary."""

    out: str
    planner: str
    design: str
    scenes: int = 0
    pool_rows: int = 0
    extra_rows: dict[str, int] = field(default_factory=dict)
    errors: list[str] = field(default_factory=list)
    shards_valid: int = 0
    shards_built: int = 0
    shards_rebuilt_damaged: int = 0
    shards_rebuilt_stale: int = 0
    foreign_shards: list[str] = field(default_factory=list)
    seconds: float = 0.0
    lines: list[str] = field(default_factory=list)

    def summary(self) -> dict:
        return {"out": self.out, "scenes": self.scenes, "pool_rows": self.pool_rows, "extra_rows": self.extra_rows,
                "errors": len(self.errors), "shards_valid": self.shards_valid, "shards_built": self.shards_built,
                "shards_rebuilt_damaged": self.shards_rebuilt_damaged,
                "shards_rebuilt_stale": self.shards_rebuilt_stale, "seconds": round(self.seconds, 2)}


# ------------------------------------------------------------------------------------------ inputs

def read_bags(scene_bags: Sequence[str | os.PathLike], max_scenes: int | None) -> tuple[list[Scene], list[str]]:
    """The scenes of the bags in order (the first ``max_scenes`` over all bags) and the bags' error lines."""
    scenes: list[Scene] = []
    errors: list[str] = []
    for bag in scene_bags:
        if max_scenes is not None and len(scenes) >= max_scenes:
            break
        stats = ReadStats()
        for scene in read_scenes(bag, skip_bad=True, stats=stats):
            scenes.append(scene)
            if max_scenes is not None and len(scenes) >= max_scenes:
                break
        errors += [f"bag {bag}: {e}" for e in stats.errors]
    return scenes, errors


def group_by_log(scenes: Iterable[Scene]) -> dict[str, list[Scene]]:
    """Scenes grouped by log (logs in order of first appearance), each log in time order (stable)."""
    logs: dict[str, list[Scene]] = {}
    for s in scenes:
        logs.setdefault(s.log_name, []).append(s)
    return {k: sorted(v, key=lambda s: s.timestamp_us) for k, v in logs.items()}


def _checkpoint(profile: str, checkpoint: str | os.PathLike | None) -> Path:
    """The planner checkpoint to build with (default: the shipped one), resolved, or PlannerCheckpointError."""
    path = data_path(f"checkpoints/planners/{profile}.pt") if checkpoint in (None, "") else Path(checkpoint)
    if not path.is_file():
        raise PlannerCheckpointError(f"planner checkpoint {str(path)!r} not found")
    return path.resolve()


def _rung_config(rung_config: RungConfig | str | os.PathLike | None) -> tuple[RungConfig, Path | None]:
    """(config, its YAML path or None when given in code); None: the shipped ``config/rungs.yaml``."""
    if isinstance(rung_config, RungConfig):
        return rung_config, None
    path = Path(rung_config) if rung_config not in (None, "") else DEFAULT_RUNG_CONFIG_PATH
    if not path.is_file():
        raise FileNotFoundError(f"rung config {str(path)!r} not found")
    return load_rung_config(path), path


# ------------------------------------------------------------------------------------------ shards

def shard_status(shards_dir: Path, log: str, key: str) -> tuple[str, dict | None]:
    """("valid", sidecar) | ("missing", None) | ("damaged", None) | ("stale", sidecar)."""
    npz = shards_dir / f"{shard_name(log)}.npz"
    side = npz.with_suffix(".json")
    if not npz.is_file() or not side.is_file():
        return "missing", None
    try:
        sidecar = json.loads(side.read_text())
        recorded_sha, recorded_key = sidecar["sha256"], sidecar["key"]
    except (OSError, ValueError, KeyError, TypeError):
        return "damaged", None
    if file_sha256(npz) != recorded_sha:
        return "damaged", None
    if recorded_key != key:
        return "stale", sidecar
    return "valid", sidecar


def _sidecar(res: LogResult, key: str, sha: str, sources: Sequence[str]) -> dict:
    a = res.arrays
    extra_source = np.asarray(a["extra_source"])
    return {"key": key, "sha256": sha, "scenes": int(len(a["token"])),
            "pool_rows": int(a["pool_traj"].shape[0] * a["pool_traj"].shape[1]),
            "extra_rows": {s: int(np.count_nonzero(extra_source == SOURCES.index(s))) for s in sources},
            "errors": res.errors, "seconds": round(res.seconds, 3), "log": res.log_name,
            "context_tokens": int(a["context"].shape[1])}


def _entry(log: str, sidecar: dict, shards_dir: Path) -> tuple[ShardEntry, int]:
    """A shard's manifest entry and its context-token count (kept out of the entry: the manifest records
    it once, for the whole dataset)."""
    tokens = sidecar.get("context_tokens")
    if tokens is None:  # sidecar of an older writer: read it from the shard
        tokens = int(read_shard(shards_dir / f"{shard_name(log)}.npz")["context"].shape[1])
    entry = ShardEntry(file=f"{SHARDS_DIR}/{shard_name(log)}.npz", log=log, key=sidecar["key"],
                       sha256=sidecar["sha256"], scenes=int(sidecar["scenes"]), pool_rows=int(sidecar["pool_rows"]),
                       extra_rows=dict(sidecar["extra_rows"]), errors=tuple(sidecar["errors"]))
    return entry, tokens


# ------------------------------------------------------------------------------------------ the build steps

@dataclass
class ShardPlan:
    """What a build does with each log: its build key and status (valid | missing | damaged | stale); the
    valid shards' sidecars (listed as they are) and one task for every other log."""

    keys: dict[str, str]
    status: dict[str, str]
    valid: dict[str, dict]
    tasks: list[LogTask]


@dataclass
class _Build:
    """A build in progress: the manifest's fixed part (``head``), the logs, the shards listed so far and the
    report; :meth:`write_manifest` rewrites ``manifest.json`` from them after every shard."""

    out: Path
    head: Manifest
    logs: dict[str, list[Scene]]
    plan: ShardPlan
    bag_errors: list[str]
    report: BuildReport
    echo: Callable[[str], None] | None
    entries: dict[str, ShardEntry] = field(default_factory=dict)
    tokens: dict[str, int] = field(default_factory=dict)

    @property
    def shards_dir(self) -> Path:
        return self.out / SHARDS_DIR

    def say(self, line: str) -> None:
        self.report.lines.append(line)
        if self.echo is not None:
            self.echo(line)

    def list_shard(self, log: str, sidecar: dict) -> None:
        self.entries[log], self.tokens[log] = _entry(log, sidecar, self.shards_dir)

    def manifest(self, complete: bool) -> Manifest:
        """The head with the listed shards (in log order) and their totals."""
        listed = [self.entries[log] for log in self.logs if log in self.entries]
        return dataclasses.replace(
            self.head, context_tokens=next((self.tokens[e.log] for e in listed if self.tokens[e.log]), None),
            shards=tuple(listed), scenes=sum(e.scenes for e in listed), pool_rows=sum(e.pool_rows for e in listed),
            extra_rows={s: sum(e.extra_rows.get(s, 0) for e in listed) for s in self.head.sources},
            errors=tuple(self.bag_errors + [x for e in listed for x in e.errors]), complete=complete)

    def write_manifest(self, complete: bool) -> None:
        write_json(self.out / MANIFEST, self.manifest(complete).to_json())


def _check_arguments(scene_bags: Sequence[str | os.PathLike] | str | os.PathLike, planner_profile: str, design: str,
                     max_scenes: int | None) -> list[str | os.PathLike]:
    """The scene bags as a list, or DatasetError for an unknown planner or design, a bad max_scenes, no bags."""
    if planner_profile not in PROFILES:
        raise DatasetError(f"unknown planner {planner_profile!r} (built-in: {', '.join(PROFILES)})")
    design_sources(design)
    if max_scenes is not None and max_scenes < 1:
        raise DatasetError(f"max_scenes must be >= 1, got {max_scenes}")
    if isinstance(scene_bags, str | os.PathLike):
        scene_bags = [scene_bags]
    if not scene_bags:
        raise DatasetError("no scene bags given")
    return list(scene_bags)


def _previous_manifest(out: Path, planner_profile: str, design: str, force: bool) -> Manifest | None:
    """The manifest already in ``out`` (None: none, or unreadable: rewritten, its shards checked by their
    sidecars); DatasetError when it is another planner's or design's dataset and not ``force``."""
    mpath = out / MANIFEST
    try:
        old = json.loads(mpath.read_text()) if mpath.is_file() else None
    except ValueError:
        return None
    if not isinstance(old, dict):
        return None
    if not force and (old.get("planner"), old.get("design")) != (planner_profile, design):
        raise DatasetError(f"{out} holds a {old.get('planner')}/{old.get('design')} dataset; "
                           "use another --out or --force")
    try:
        return Manifest.from_json(old)
    except (DatasetError, TypeError, ValueError):  # not one this builder wrote: only its shards are reused
        return None


def _plan_shards(logs: dict[str, list[Scene]], shards_dir: Path, spec: PlannerSpec, design: str,
                 rung_cfg: RungConfig, metric_version: str) -> ShardPlan:
    """Each log's build key and shard status: a valid shard is kept, every other log becomes a task."""
    rung_sha = rung_config_sha256(rung_cfg)
    plan = ShardPlan({}, {}, {}, [])
    for log, log_scenes in logs.items():
        plan.keys[log] = key = log_key(spec.profile, spec.sha256, design, metric_version, rung_sha, log_scenes)
        plan.status[log], sidecar = shard_status(shards_dir, log, key)
        if plan.status[log] == "valid":
            plan.valid[log] = sidecar
        else:
            plan.tasks.append(LogTask(log, log_scenes, spec, design, rung_cfg))
    return plan


def _planner_dims(plan: ShardPlan, old: Manifest | None, spec: PlannerSpec) -> tuple[int, int]:
    """(num_proposals, context_dim) of the planner: from the previous manifest when nothing is to be built
    with the same checkpoint (no need to load torch and the model), else from the loaded planner."""
    if (not plan.tasks and old is not None and old.planner_checkpoint_sha256 == spec.sha256
            and isinstance(old.num_proposals, int) and isinstance(old.context_dim, int)):
        return old.num_proposals, old.context_dim
    planner = cached_planner(spec)  # loaded once here; in-process workers reuse it
    return int(planner.num_proposals), int(planner.context_dim)


def _manifest_head(spec: PlannerSpec, ckpt: Path, dims: tuple[int, int], design: str, rung_cfg: RungConfig,
                   rung_path: Path | None, metric_version: str, scene_bags: Sequence[str | os.PathLike],
                   max_scenes: int | None, command: str | None) -> Manifest:
    """The manifest's fixed part: what the dataset is built from (no shards listed yet)."""
    return Manifest(
        format=FORMAT, planner=spec.profile, planner_checkpoint=repo_relative(ckpt),
        planner_checkpoint_sha256=spec.sha256, num_proposals=dims[0], context_dim=dims[1], context_tokens=None,
        design=design, sources=design_sources(design), metric_version=metric_version,
        reference_version=REFERENCE_VERSION, rung_config_sha256=rung_config_sha256(rung_cfg),
        rung_config=rung_config_dict(rung_cfg),
        rung_config_path=repo_relative(rung_path) if rung_path is not None else None,
        scene_bags=tuple(SceneBag(repo_relative(b), bag_sha256(b)) for b in scene_bags), max_scenes=max_scenes,
        command=command if command is not None else shlex.join([Path(sys.argv[0]).name] + sys.argv[1:]))


def _note_foreign_shards(build: _Build) -> None:
    """Report every shard file that is no log of these scenes (left alone, not listed)."""
    known = {shard_name(log) for log in build.logs}
    for f in sorted(build.shards_dir.glob("*.npz")):
        if f.stem not in known:
            build.report.foreign_shards.append(f.name)
            build.say(f"shards/{f.name}: not a log of these scenes: left alone, not in the manifest")


_DONE = {"missing": "built", "damaged": "damaged, rebuilt", "stale": "stale, rebuilt"}


def _write_result(build: _Build, res: LogResult) -> None:
    """Write one computed shard, its sidecar and the manifest listing it; count and report it."""
    path, sha = write_shard(build.shards_dir, res.log_name, res.arrays)
    sidecar = _sidecar(res, build.plan.keys[res.log_name], sha, build.head.sources)
    write_json(path.with_suffix(".json"), sidecar)
    build.list_shard(res.log_name, sidecar)
    build.write_manifest(complete=len(build.entries) == len(build.logs))
    status = build.plan.status[res.log_name]
    if status == "missing":
        build.report.shards_built += 1
    elif status == "damaged":
        build.report.shards_rebuilt_damaged += 1
    else:
        build.report.shards_rebuilt_stale += 1
    build.say(f"shards/{path.name}: {_DONE[status]} ({sidecar['scenes']} scenes, "
              f"{sum(sidecar['extra_rows'].values())} extra rows, {len(res.errors)} errors, {res.seconds:.1f} s"
              f"{f', {res.worker}' if res.worker else ''})")


def _run_tasks(build: _Build, executor: str | Executor, workers: int, address: str | None,
               progress: bool) -> None:
    """Compute every task on the executor (longest log first: better balance) and write each result as
    soon as it arrives; an executor made here is closed here."""
    tasks = sorted(build.plan.tasks, key=lambda t: -len(t.scenes))
    bar = tqdm(total=len(tasks), desc="shards", unit="shard", disable=not progress)
    ex = executor if isinstance(executor, Executor) else make_executor(executor, workers, address)
    try:
        for res in ex.map_unordered(run_log_task, tasks):
            _write_result(build, res)
            bar.update(1)
    finally:
        bar.close()
        if ex is not executor:
            ex.close()


def _finish(build: _Build, t0: float) -> BuildReport:
    """The report's totals (those of the complete manifest) and its summary line."""
    report, final = build.report, build.manifest(complete=True)
    report.scenes, report.pool_rows = final.scenes, final.pool_rows
    report.extra_rows, report.errors = dict(final.extra_rows), list(final.errors)
    report.seconds = time.perf_counter() - t0
    build.say(f"shards: {report.shards_valid} valid, {report.shards_built} built, "
              f"{report.shards_rebuilt_damaged} rebuilt (damaged), {report.shards_rebuilt_stale} rebuilt (stale)")
    return report


# ------------------------------------------------------------------------------------------ the build

def build_dataset(scene_bags: Sequence[str | os.PathLike], planner_profile: str, out: str | os.PathLike,
                  design: str = "none", checkpoint: str | os.PathLike | None = None,
                  rung_config: RungConfig | str | os.PathLike | None = None, workers: int = 1,
                  executor: str | Executor = "local", address: str | None = None, force: bool = False,
                  max_scenes: int | None = None, progress: bool = True,
                  echo: Callable[[str], None] | None = None, command: str | None = None) -> BuildReport:
    """Build (or bring up to date) the dataset in ``out``; see the package doc for what is written.

    planner_profile: dd20 | mf8 (``checkpoint`` default: the shipped one). rung_config: a RungConfig,
    a YAML path, or None = ``config/rungs.yaml``. workers / executor / address: see
    ``executors.make_executor``; ``executor`` may also be an executor the caller made (and closes), so
    several builds share one (one Ray connection, warm workers). force: build even if ``out`` holds another planner's or design's dataset
    (its shards are then stale and rebuilt). max_scenes: only the first N scenes over all bags (tests).
    echo: called with each report line as it happens (None = quiet). command: recorded in the manifest
    (default: this process's command line).

    The steps: check the inputs, read the bags, plan (each log's shard valid, or a task), write the
    manifest, compute the tasks (each shard, its sidecar and the manifest written as it arrives), finish.
    """
    t0 = time.perf_counter()
    scene_bags = _check_arguments(scene_bags, planner_profile, design, max_scenes)
    rung_cfg, rung_path = _rung_config(rung_config)
    metric_version = DEFAULT_CONFIG.metric_version
    ckpt = _checkpoint(planner_profile, checkpoint)
    spec = PlannerSpec(planner_profile, str(ckpt), file_sha256(ckpt))
    out = Path(out)
    old = _previous_manifest(out, planner_profile, design, force)
    for bag in scene_bags:
        if not Path(bag).exists():
            raise FileNotFoundError(f"scene bag {str(bag)!r} not found")
    scenes, bag_errors = read_bags(scene_bags, max_scenes)
    logs = group_by_log(scenes)
    (out / SHARDS_DIR).mkdir(parents=True, exist_ok=True)

    plan = _plan_shards(logs, out / SHARDS_DIR, spec, design, rung_cfg, metric_version)
    dims = _planner_dims(plan, old, spec)
    head = _manifest_head(spec, ckpt, dims, design, rung_cfg, rung_path, metric_version, scene_bags, max_scenes,
                          command)
    build = _Build(out, head, logs, plan, bag_errors, BuildReport(str(out), planner_profile, design), echo)
    for log, sidecar in plan.valid.items():
        build.list_shard(log, sidecar)
    build.report.shards_valid = len(plan.valid)
    _note_foreign_shards(build)
    build.write_manifest(complete=not plan.tasks)
    if plan.tasks:
        _run_tasks(build, executor, workers, address, progress)
    return _finish(build, t0)
