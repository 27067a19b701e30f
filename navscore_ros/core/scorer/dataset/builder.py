"""The parallel dataset builder: :func:`build_dataset` reads the scene bags, decides which log shards are
valid, missing, damaged or stale, has an executor compute the others (:func:`~.worker.run_log_task`) and
writes every file itself (shard, sidecar, manifest after each shard), so workers need no write access."""

from __future__ import annotations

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


def _entry(log: str, sidecar: dict, shards_dir: Path) -> dict:
    """A shard's manifest entry (``context_tokens`` is kept out of the written manifest)."""
    tokens = sidecar.get("context_tokens")
    if tokens is None:  # sidecar of an older writer: read it from the shard
        tokens = int(read_shard(shards_dir / f"{shard_name(log)}.npz")["context"].shape[1])
    return {"file": f"{SHARDS_DIR}/{shard_name(log)}.npz", "log": log, "key": sidecar["key"],
            "sha256": sidecar["sha256"], "scenes": int(sidecar["scenes"]), "pool_rows": int(sidecar["pool_rows"]),
            "extra_rows": dict(sidecar["extra_rows"]), "errors": list(sidecar["errors"]), "context_tokens": tokens}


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
    """
    t0 = time.perf_counter()
    if planner_profile not in PROFILES:
        raise DatasetError(f"unknown planner {planner_profile!r} (built-in: {', '.join(PROFILES)})")
    sources = design_sources(design)
    if max_scenes is not None and max_scenes < 1:
        raise DatasetError(f"max_scenes must be >= 1, got {max_scenes}")
    if isinstance(scene_bags, str | os.PathLike):
        scene_bags = [scene_bags]
    if not scene_bags:
        raise DatasetError("no scene bags given")
    rung_cfg, rung_path = _rung_config(rung_config)
    rung_sha = rung_config_sha256(rung_cfg)
    metric_version = DEFAULT_CONFIG.metric_version
    ckpt = _checkpoint(planner_profile, checkpoint)
    spec = PlannerSpec(planner_profile, str(ckpt), file_sha256(ckpt))

    out = Path(out)
    shards_dir = out / SHARDS_DIR
    mpath = out / MANIFEST
    old = None
    if mpath.is_file():
        try:
            old = json.loads(mpath.read_text())
        except ValueError:
            pass  # unreadable manifest: rewritten below, shards checked by their sidecars
    if isinstance(old, dict) and not force and (old.get("planner"), old.get("design")) != (planner_profile, design):
        raise DatasetError(f"{out} holds a {old.get('planner')}/{old.get('design')} dataset; "
                           "use another --out or --force")
    for bag in scene_bags:
        if not Path(bag).exists():
            raise FileNotFoundError(f"scene bag {str(bag)!r} not found")
    scenes, bag_errors = read_bags(scene_bags, max_scenes)
    logs = group_by_log(scenes)
    shards_dir.mkdir(parents=True, exist_ok=True)

    report = BuildReport(str(out), planner_profile, design)

    def say(line: str) -> None:
        report.lines.append(line)
        if echo is not None:
            echo(line)

    # decide: a valid shard is listed as it is, every other log becomes a task
    entries: dict[str, dict] = {}
    tasks: list[LogTask] = []
    keys: dict[str, str] = {}
    status_of: dict[str, str] = {}
    for log, log_scenes in logs.items():
        keys[log] = key = log_key(planner_profile, spec.sha256, design, metric_version, rung_sha, log_scenes)
        status, sidecar = shard_status(shards_dir, log, key)
        status_of[log] = status
        if status == "valid":
            report.shards_valid += 1
            entries[log] = _entry(log, sidecar, shards_dir)
        else:
            tasks.append(LogTask(log, log_scenes, spec, design, rung_cfg))
    if (not tasks and isinstance(old, dict) and old.get("planner_checkpoint_sha256") == spec.sha256
            and isinstance(old.get("num_proposals"), int) and isinstance(old.get("context_dim"), int)):
        dims = old["num_proposals"], old["context_dim"]  # nothing to build: no need to load torch and the model
    else:
        planner = cached_planner(spec)  # loaded once here; in-process workers reuse it
        dims = int(planner.num_proposals), int(planner.context_dim)
    known = {shard_name(log) for log in logs}
    for f in sorted(shards_dir.glob("*.npz")):
        if f.stem not in known:
            report.foreign_shards.append(f.name)
            say(f"shards/{f.name}: not a log of these scenes: left alone, not in the manifest")

    manifest_base = {
        "format": FORMAT, "planner": planner_profile, "planner_checkpoint": repo_relative(ckpt),
        "planner_checkpoint_sha256": spec.sha256, "num_proposals": dims[0],
        "context_dim": dims[1], "context_tokens": None, "design": design, "sources": list(sources),
        "metric_version": metric_version, "reference_version": REFERENCE_VERSION, "rung_config_sha256": rung_sha,
        "rung_config": rung_config_dict(rung_cfg),
        "rung_config_path": repo_relative(rung_path) if rung_path is not None else None,
        "scene_bags": [{"path": repo_relative(b), "sha256": bag_sha256(b)} for b in scene_bags],
        "max_scenes": max_scenes,
        "command": command if command is not None else shlex.join([Path(sys.argv[0]).name] + sys.argv[1:]),
    }

    def write_manifest(complete: bool) -> None:
        listed = [entries[log] for log in logs if log in entries]
        extra = {s: sum(e["extra_rows"].get(s, 0) for e in listed) for s in sources}
        tokens = next((e["context_tokens"] for e in listed if e.get("context_tokens")), None)
        manifest = dict(manifest_base, context_tokens=tokens,
                        shards=[{k: v for k, v in e.items() if k != "context_tokens"} for e in listed],
                        scenes=sum(e["scenes"] for e in listed), pool_rows=sum(e["pool_rows"] for e in listed),
                        extra_rows=extra, errors=bag_errors + [x for e in listed for x in e["errors"]],
                        complete=complete)
        write_json(mpath, manifest)

    # build: every result is written (shard, sidecar, manifest) as soon as it arrives
    write_manifest(complete=not tasks)
    if tasks:
        tasks.sort(key=lambda t: -len(t.scenes))  # longest first: better balance
        bar = tqdm(total=len(tasks), desc="shards", unit="shard", disable=not progress)
        ex = executor if isinstance(executor, Executor) else make_executor(executor, workers, address)
        try:
            for res in ex.map_unordered(run_log_task, tasks):
                path, sha = write_shard(shards_dir, res.log_name, res.arrays)
                sidecar = _sidecar(res, keys[res.log_name], sha, sources)
                write_json(path.with_suffix(".json"), sidecar)
                entries[res.log_name] = _entry(res.log_name, sidecar, shards_dir)
                write_manifest(complete=len(entries) == len(logs))
                st = status_of[res.log_name]
                if st == "missing":
                    report.shards_built += 1
                elif st == "damaged":
                    report.shards_rebuilt_damaged += 1
                else:
                    report.shards_rebuilt_stale += 1
                what = {"missing": "built", "damaged": "damaged, rebuilt", "stale": "stale, rebuilt"}[st]
                say(f"shards/{path.name}: {what} ({sidecar['scenes']} scenes, "
                    f"{sum(sidecar['extra_rows'].values())} extra rows, {len(res.errors)} errors, {res.seconds:.1f} s"
                    f"{f', {res.worker}' if res.worker else ''})")
                bar.update(1)
        finally:
            bar.close()
            if ex is not executor:
                ex.close()

    listed = [entries[log] for log in logs]
    report.scenes = sum(e["scenes"] for e in listed)
    report.pool_rows = sum(e["pool_rows"] for e in listed)
    report.extra_rows = {s: sum(e["extra_rows"].get(s, 0) for e in listed) for s in sources}
    report.errors = bag_errors + [x for e in listed for x in e["errors"]]
    report.seconds = time.perf_counter() - t0
    say(f"shards: {report.shards_valid} valid, {report.shards_built} built, "
        f"{report.shards_rebuilt_damaged} rebuilt (damaged), {report.shards_rebuilt_stale} rebuilt (stale)")
    return report
