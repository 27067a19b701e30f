"""What ``navscore dataset info`` shows: :func:`inspect_dataset` (counts, label rates, rung errors,
damaged and stale shards) and :func:`label_rates`."""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from navscore_ros.core.metric import DEFAULT_CONFIG, SUBSCORES
from navscore_ros.core.reference import REFERENCE_VERSION
from navscore_ros.core.rungs import load_config as load_rung_config
from navscore_ros.core.rungs.designs import is_random
from navscore_ros.core.scorer.dataset.builder import group_by_log, read_bags
from navscore_ros.core.scorer.dataset.data import ScorerData, arrays_to_data, read_verified_shards
from navscore_ros.core.scorer.dataset.format import SOURCES, file_sha256, log_key, rung_config_sha256
from navscore_ros.core.scorer.dataset.manifest import Manifest, load_manifest
from navscore_ros.foundation.paths import repo_path


def label_rates(labels: np.ndarray) -> dict[str, dict[str, float]]:
    """Per component of (rows, 9) labels: mean of the defined labels, fraction == 0, fraction defined."""
    labels = np.asarray(labels, np.float64).reshape(-1, len(SUBSCORES))
    out = {}
    for j, k in enumerate(SUBSCORES):
        col = labels[:, j]
        defined = ~np.isnan(col)
        n = len(col)
        out[k] = {"mean": float(col[defined].mean()) if defined.any() else float("nan"),
                  "fail": float(np.count_nonzero(col[defined] == 0) / n) if n else float("nan"),
                  "defined": float(defined.mean()) if n else float("nan")}
    return out


@dataclass
class _Now:
    """What a shard's build key depends on today, against the manifest: the checkpoint's sha256 (None: the
    file is gone), the metric version, the rung config's sha256 (the recorded one where it cannot be
    checked), and one note per change found."""

    checkpoint_sha256: str | None
    metric_version: str
    rung_config_sha256: str
    notes: list[str]

    def changed(self, m: Manifest) -> bool:
        """Whether any of them (or the reference planner) differs from what ``m`` was built with."""
        return ((self.checkpoint_sha256 is not None and self.checkpoint_sha256 != m.planner_checkpoint_sha256)
                or self.metric_version != m.metric_version or self.rung_config_sha256 != m.rung_config_sha256
                or m.reference_version != REFERENCE_VERSION)


def _now(m: Manifest) -> _Now:
    """What changed since the build: checkpoint, metric, reference planner, rung config."""
    notes: list[str] = []
    ckpt = repo_path(m.planner_checkpoint)
    ckpt_sha = file_sha256(ckpt) if ckpt.is_file() else None
    if ckpt_sha is None:
        notes.append(f"planner checkpoint {m.planner_checkpoint} not found, not checked")
    elif ckpt_sha != m.planner_checkpoint_sha256:
        notes.append("planner checkpoint changed since the build")
    metric_version = DEFAULT_CONFIG.metric_version
    if metric_version != m.metric_version:
        notes.append(f"metric version is now {metric_version} (built with {m.metric_version})")
    if m.reference_version != REFERENCE_VERSION:
        notes.append(f"reference planner is now {REFERENCE_VERSION}")
    rung_sha, rpath = m.rung_config_sha256, m.rung_config_path
    if rpath is None:
        notes.append("rung config was given in code, not checked")
    elif not repo_path(rpath).is_file():
        notes.append(f"rung config {rpath} not found, not checked")
    else:
        rung_sha = rung_config_sha256(load_rung_config(repo_path(rpath)))
        if rung_sha != m.rung_config_sha256:
            notes.append(f"rung config {rpath} changed since the build")
    return _Now(ckpt_sha, metric_version, rung_sha, notes)


def _stale_shards(m: Manifest, now: _Now, check_scenes: bool) -> tuple[list[str], bool]:
    """(stale shard files, scenes_checked): keys recomputed from the scenes when the bags are there (and
    ``check_scenes``), else every shard is stale when anything the keys depend on changed."""
    bags = [repo_path(b.path) for b in m.scene_bags]
    if not (check_scenes and bags and all(b.exists() for b in bags)):
        now.notes.append("scene bags not found, not checked" if check_scenes else "scene content not checked")
        return ([e.file for e in m.shards] if now.changed(m) else []), False
    scenes, _ = read_bags(bags, m.max_scenes)
    logs = group_by_log(scenes)
    ckpt_sha = now.checkpoint_sha256 or m.planner_checkpoint_sha256
    stale = [e.file for e in m.shards if e.log not in logs
             or e.key != log_key(m.planner, ckpt_sha, m.design, now.metric_version, now.rung_config_sha256,
                                 logs[e.log])]
    listed = {e.log for e in m.shards}
    unbuilt = [log for log in logs if log not in listed]
    if unbuilt:
        now.notes.append(f"{len(unbuilt)} logs of the scene bags have no shard yet (rerun the build)")
    return stale, True


def _extra_stats(data: ScorerData) -> tuple[dict[str, int], dict[str, dict], dict[str, float]]:
    """Per extra source: its row count, its label rates and (designed rungs only) the mean |achieved - target|."""
    extra_rows, extra_rates, rung_error = {}, {}, {}
    for s in data.sources:
        m = data.extra_source == SOURCES.index(s)
        extra_rows[s] = int(m.sum())
        extra_rates[s] = label_rates(data.extra_labels[m])
        if not is_random(s):
            err = np.abs(data.extra_achieved[m].astype(np.float64) - data.extra_target[m])
            rung_error[s] = float(np.nanmean(err)) if m.any() else float("nan")
    return extra_rows, extra_rates, rung_error


def inspect_dataset(path: str | os.PathLike, check_scenes: bool = True) -> dict:
    """Everything ``navscore dataset info`` shows: counts, label rates, rung errors, damaged and stale shards.

    Damage: every listed shard's npz against its recorded sha256 and its sidecar (missing, not JSON,
    disagreeing with the manifest); ``complete`` is True only for a finished build with no damage
    (``build_finished``: what the manifest says of the build alone).

    Staleness: each shard's key is recomputed against the current checkpoint, metric version and rung
    config; with the scene bags still at their recorded paths (and ``check_scenes``) against the scene
    content too, else the per-log part is taken as recorded and ``scenes_checked`` is False.
    """
    out, m = load_manifest(path)
    arrays_list, damaged = read_verified_shards(out, m)
    data = arrays_to_data(arrays_list, m.planner, m.design, None, m.to_json())
    now = _now(m)
    stale, scenes_checked = _stale_shards(m, now, check_scenes)
    extra_rows, extra_rates, rung_error = _extra_stats(data)
    return {
        "out": str(out), "planner": m.planner, "design": m.design,
        "sources": list(data.sources), "scenes": data.num_scenes, "logs": len(data.logs()),
        "pool_rows": int(data.pool_traj.shape[0] * data.pool_traj.shape[1]), "extra_rows": extra_rows,
        "errors": len(m.errors), "complete": m.complete and not damaged, "build_finished": m.complete,
        "pool_label_rates": label_rates(data.pool_labels), "extra_label_rates": extra_rates,
        "rung_abs_error": rung_error, "damaged": damaged, "stale": stale, "scenes_checked": scenes_checked,
        "notes": now.notes,
    }
