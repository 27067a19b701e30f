"""What ``navscore dataset info`` shows: :func:`inspect_dataset` (counts, label rates, rung errors,
damaged and stale shards) and :func:`label_rates`."""

from __future__ import annotations

import os

import numpy as np

from navscore_ros.core.metric import DEFAULT_CONFIG, SUBSCORES
from navscore_ros.core.reference import REFERENCE_VERSION
from navscore_ros.core.rungs import load_config as load_rung_config
from navscore_ros.core.scorer.dataset.builder import group_by_log, read_bags
from navscore_ros.core.scorer.dataset.data import arrays_to_data, read_verified_shards
from navscore_ros.core.scorer.dataset.format import (
    SOURCES,
    file_sha256,
    log_key,
    read_manifest,
    rung_config_sha256,
)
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


def inspect_dataset(path: str | os.PathLike, check_scenes: bool = True) -> dict:
    """Everything ``navscore dataset info`` shows: counts, label rates, rung errors, damaged and stale shards.

    Damage: every listed shard's npz against its recorded sha256 and its sidecar (missing, not JSON,
    disagreeing with the manifest); ``complete`` is True only for a finished build with no damage
    (``build_finished``: what the manifest says of the build alone).

    Staleness: each shard's key is recomputed against the current checkpoint, metric version and rung
    config; with the scene bags still at their recorded paths (and ``check_scenes``) against the scene
    content too, else the per-log part is taken as recorded and ``scenes_checked`` is False.
    """
    out, manifest = read_manifest(path)
    arrays_list, damaged = read_verified_shards(out, manifest)
    data = arrays_to_data(arrays_list, manifest["planner"], manifest["design"], None, manifest)

    # what changed since the build: checkpoint, metric, reference planner, rung config
    notes: list[str] = []
    ckpt = repo_path(manifest["planner_checkpoint"])
    ckpt_sha = file_sha256(ckpt) if ckpt.is_file() else None
    if ckpt_sha is None:
        notes.append(f"planner checkpoint {manifest['planner_checkpoint']} not found, not checked")
    elif ckpt_sha != manifest["planner_checkpoint_sha256"]:
        notes.append("planner checkpoint changed since the build")
    metric_version = DEFAULT_CONFIG.metric_version
    if metric_version != manifest["metric_version"]:
        notes.append(f"metric version is now {metric_version} (built with {manifest['metric_version']})")
    if manifest.get("reference_version", REFERENCE_VERSION) != REFERENCE_VERSION:
        notes.append(f"reference planner is now {REFERENCE_VERSION}")
    rung_sha = manifest["rung_config_sha256"]
    rpath = manifest.get("rung_config_path")
    if rpath is None:
        notes.append("rung config was given in code, not checked")
    elif not repo_path(rpath).is_file():
        notes.append(f"rung config {rpath} not found, not checked")
    else:
        rung_sha = rung_config_sha256(load_rung_config(repo_path(rpath)))
        if rung_sha != manifest["rung_config_sha256"]:
            notes.append(f"rung config {rpath} changed since the build")

    # stale shards: keys recomputed from the scenes when the bags are there, else from what changed
    bags = [repo_path(b["path"]) for b in manifest.get("scene_bags", [])]
    stale: list[str] = []
    scenes_checked = bool(check_scenes and bags and all(b.exists() for b in bags))
    if scenes_checked:
        scenes, _ = read_bags(bags, manifest.get("max_scenes"))
        logs = group_by_log(scenes)
        for entry in manifest["shards"]:
            log = entry["log"]
            if log not in logs:
                stale.append(entry["file"])
                continue
            key = log_key(manifest["planner"], ckpt_sha or manifest["planner_checkpoint_sha256"], manifest["design"],
                          metric_version, rung_sha, logs[log])
            if key != entry["key"]:
                stale.append(entry["file"])
        listed = {e["log"] for e in manifest["shards"]}
        unbuilt = [log for log in logs if log not in listed]
        if unbuilt:
            notes.append(f"{len(unbuilt)} logs of the scene bags have no shard yet (rerun the build)")
    else:
        notes.append("scene bags not found, not checked" if check_scenes else "scene content not checked")
        changed = ((ckpt_sha is not None and ckpt_sha != manifest["planner_checkpoint_sha256"])
                   or metric_version != manifest["metric_version"] or rung_sha != manifest["rung_config_sha256"]
                   or manifest.get("reference_version", REFERENCE_VERSION) != REFERENCE_VERSION)
        if changed:
            stale = [e["file"] for e in manifest["shards"]]

    extra_rates, rung_error, extra_rows = {}, {}, {}
    for s in data.sources:
        m = data.extra_source == SOURCES.index(s)
        extra_rows[s] = int(m.sum())
        extra_rates[s] = label_rates(data.extra_labels[m])
        if not s.startswith("random_"):
            err = np.abs(data.extra_achieved[m].astype(np.float64) - data.extra_target[m])
            rung_error[s] = float(np.nanmean(err)) if m.any() else float("nan")
    return {
        "out": str(out), "planner": manifest["planner"], "design": manifest["design"],
        "sources": list(data.sources), "scenes": data.num_scenes, "logs": len(data.logs()),
        "pool_rows": int(data.pool_traj.shape[0] * data.pool_traj.shape[1]), "extra_rows": extra_rows,
        "errors": len(manifest.get("errors", [])),
        "complete": bool(manifest.get("complete", True)) and not damaged,
        "build_finished": bool(manifest.get("complete", True)),
        "pool_label_rates": label_rates(data.pool_labels), "extra_label_rates": extra_rates,
        "rung_abs_error": rung_error, "damaged": damaged, "stale": stale, "scenes_checked": scenes_checked,
        "notes": notes,
    }
