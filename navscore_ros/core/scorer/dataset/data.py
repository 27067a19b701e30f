"""A dataset in memory: :class:`ScorerData` (all shards as one set of arrays), made from shard arrays
(:func:`arrays_to_data`) or read back from disk with every shard verified (:func:`load_dataset`)."""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from navscore_ros.core.scorer.dataset.format import (
    ARRAYS,
    EXTRA_ARRAYS,
    MANIFEST,
    SCENE_ARRAYS,
    SOURCES,
    DatasetError,
    damage_report,
    design_sources,
    empty_arrays,
    read_shard,
    verified_shards,
)
from navscore_ros.core.scorer.dataset.manifest import Manifest, load_manifest


@dataclass
class ScorerData:
    """All shards of a dataset as one set of arrays (names as in a shard), indices global:
    ``previous`` and ``extra_scene`` index the concatenated scenes. ``sources``: the extra sources kept
    (``extra_source`` still indexes :data:`SOURCES`)."""

    token: np.ndarray
    log_name: np.ndarray
    previous_token: np.ndarray
    timestamp_us: np.ndarray
    previous: np.ndarray
    context: np.ndarray
    pool_traj: np.ndarray
    pool_planner_scores: np.ndarray
    pool_labels: np.ndarray
    pool_epdms: np.ndarray
    pool_ec_pairs: np.ndarray
    pool_exact: np.ndarray
    human_traj: np.ndarray
    extra_scene: np.ndarray
    extra_source: np.ndarray
    extra_index: np.ndarray
    extra_traj: np.ndarray
    extra_labels: np.ndarray
    extra_target: np.ndarray
    extra_achieved: np.ndarray
    extra_delta: np.ndarray
    planner: str = ""
    design: str = "none"
    manifest: dict = field(default_factory=dict)
    sources: tuple[str, ...] = ()

    @property
    def num_scenes(self) -> int:
        return int(len(self.token))

    @property
    def num_extra(self) -> int:
        return int(len(self.extra_scene))

    def arrays(self) -> dict[str, np.ndarray]:
        return {k: getattr(self, k) for k in ARRAYS}

    def logs(self) -> list[str]:
        """Unique log names in order of appearance."""
        return list(dict.fromkeys(self.log_name.tolist()))

    def subset(self, scene_indices: Sequence[int] | np.ndarray) -> ScorerData:
        """The given scenes (in the given order) with their extra rows; ``previous`` -> -1 where the
        previous scene is dropped."""
        idx = np.asarray(scene_indices, dtype=np.int64).ravel()
        S = self.num_scenes
        if idx.size and (idx.min() < 0 or idx.max() >= S):
            raise DatasetError(f"subset: scene indices must be in [0, {S}), got {idx.min()}..{idx.max()}")
        if len(np.unique(idx)) != len(idx):
            raise DatasetError("subset: scene indices repeat")
        new_of_old = np.full(S, -1, np.int64)
        new_of_old[idx] = np.arange(len(idx))
        prev = self.previous[idx].astype(np.int64)
        prev = np.where(prev >= 0, new_of_old[np.maximum(prev, 0)], -1).astype(np.int32)
        new_scene = new_of_old[self.extra_scene] if self.num_extra else np.zeros(0, np.int64)
        rows = np.flatnonzero(new_scene >= 0)
        rows = rows[np.argsort(new_scene[rows], kind="stable")]
        out = {k: getattr(self, k)[idx] for k in SCENE_ARRAYS}
        out["previous"] = prev
        out.update({k: getattr(self, k)[rows] for k in EXTRA_ARRAYS})
        out["extra_scene"] = new_scene[rows].astype(np.int32)
        return dataclasses.replace(self, **out)

    def select_logs(self, names: Iterable[str]) -> ScorerData:
        """The scenes of the named logs (dataset order); the manifest lists only their shards, so the
        fingerprint (``train.dataset_fingerprint``) of the selection says which logs it holds."""
        names = list(names)
        unknown = sorted(set(names) - set(self.logs()))
        if unknown:
            raise DatasetError(f"select_logs: logs {unknown} are not in the dataset ({len(self.logs())} logs)")
        picked = self.subset(np.flatnonzero(np.isin(self.log_name, names)))
        picked.manifest = manifest_of_logs(self.manifest, names)
        return picked

    def select_sources(self, sources: Sequence[str] | None) -> ScorerData:
        """Only the extra rows of ``sources`` (None: all this data holds)."""
        keep = _kept_sources(sources, self.sources, self.design)
        mask = np.isin(self.extra_source, [SOURCES.index(s) for s in keep])
        return dataclasses.replace(self, **{k: getattr(self, k)[mask] for k in EXTRA_ARRAYS}, sources=keep)


def manifest_of_logs(manifest: dict, logs: Iterable[str] | None) -> dict:
    """``manifest`` listing only the shards of ``logs`` (None: all)."""
    if logs is None:
        return dict(manifest)
    keep = set(logs)
    return dict(manifest, shards=[e for e in manifest.get("shards", []) if e.get("log") in keep])


def concat_manifest(manifests: Sequence[dict]) -> dict:
    """The manifest of datasets used together (e.g. procedural train logs + the real logs of a fold): the
    first's format and planner, the designs joined, every part's shards (each entry names its dataset)."""
    designs = list(dict.fromkeys(m.get("design") for m in manifests))
    return {"format": manifests[0].get("format"), "planner": manifests[0].get("planner"),
            "design": "+".join(str(d) for d in designs),
            "shards": [dict(e, dataset=m.get("path", "")) for m in manifests for e in m.get("shards", [])]}


def concat_data(parts: Sequence[ScorerData]) -> ScorerData:
    """Several datasets of one planner as one (scenes in part order; logs must not repeat; every part must
    keep the same extra sources)."""
    if not parts:
        raise DatasetError("concat_data: no datasets given")
    planners = {p.planner for p in parts}
    sources = {p.sources for p in parts}
    if len(planners) > 1 or len(sources) > 1:
        raise DatasetError(f"concat_data: parts disagree (planners {sorted(planners)}, sources {sorted(sources)})")
    logs = [log for p in parts for log in p.logs()]
    if len(set(logs)) != len(logs):
        raise DatasetError(f"concat_data: a log is in two parts: {sorted({x for x in logs if logs.count(x) > 1})}")
    manifest = concat_manifest([p.manifest for p in parts])
    merged = arrays_to_data([p.arrays() for p in parts], parts[0].planner, parts[0].design, parts[0].sources,
                            manifest)
    return dataclasses.replace(merged, design=manifest["design"])


def _kept_sources(sources: Sequence[str] | None, available: Sequence[str], design: str) -> tuple[str, ...]:
    """``sources`` (None: all ``available``) in :data:`SOURCES` order, or DatasetError naming what is lacking."""
    if sources is None:
        return tuple(available)
    if isinstance(sources, str):
        sources = (sources,)
    lacking = [s for s in sources if s not in available]
    if lacking:
        has = ", ".join(available) if available else "none"
        raise DatasetError(f"sources {lacking} not in this dataset: it holds design {design!r} with extra "
                           f"sources [{has}] (known sources: {', '.join(SOURCES)})")
    return tuple(s for s in SOURCES if s in sources)


def arrays_to_data(arrays_list: Sequence[dict[str, np.ndarray]], planner_name: str, design: str = "none",
                   sources: Sequence[str] | None = None, manifest: dict | None = None) -> ScorerData:
    """Concatenate shard arrays (e.g. :func:`build_log` results, one per log) into one ScorerData with
    global indices; ``sources``: keep only these extra sources (None: all of the design)."""
    keep = _kept_sources(sources, design_sources(design), design)
    parts = [a for a in arrays_list if len(a["token"])] or list(arrays_list[:1]) or [empty_arrays()]
    offsets = np.cumsum([0] + [len(a["token"]) for a in parts])[:-1]
    out: dict[str, np.ndarray] = {}
    for k in ARRAYS:
        chunks = []
        for off, a in zip(offsets, parts, strict=True):
            v = np.asarray(a[k])
            if k == "previous":
                v = np.where(v >= 0, v + off, -1).astype(np.int32)
            elif k == "extra_scene":
                v = (v + off).astype(np.int32)
            chunks.append(v)
        out[k] = np.concatenate(chunks) if len(chunks) > 1 else chunks[0]
    mask = np.isin(out["extra_source"], [SOURCES.index(s) for s in keep])
    if not mask.all():
        for k in EXTRA_ARRAYS:
            out[k] = out[k][mask]
    return ScorerData(**out, planner=planner_name, design=design, manifest=dict(manifest or {}), sources=keep)


def read_verified_shards(out: Path, manifest: Manifest) -> tuple[list[dict], list[dict]]:
    """The arrays of every intact listed shard, and ``{"file", "problem"}`` for each damaged one (checksum
    or sidecar wrong, or the npz unreadable)."""
    arrays_list, damaged = [], []
    for entry, shard, problem in verified_shards(out, manifest.to_json()):
        if problem:
            damaged.append({"file": entry["file"], "problem": problem})
            continue
        try:
            arrays_list.append(read_shard(shard))
        except DatasetError as exc:
            damaged.append({"file": entry["file"], "problem": str(exc)})
    return arrays_list, damaged


def load_dataset(path: str | os.PathLike, sources: Sequence[str] | None = None) -> ScorerData:
    """Read a built dataset (its directory or manifest.json) as one ScorerData; every listed shard's
    sha256 and sidecar are verified: a damaged dataset (a missing or changed shard, a missing, broken or
    disagreeing sidecar, an unreadable npz) is refused with one DatasetError naming every damaged file
    (``train-scorer`` refuses it so; ``experiment`` rebuilds first). sources: keep only these extra
    sources (None: all the dataset holds). ``ScorerData.manifest``: the manifest's JSON plus ``path``."""
    out, manifest = load_manifest(path)
    keep = _kept_sources(sources, manifest.sources, manifest.design)
    arrays_list, damaged = read_verified_shards(out, manifest)
    if damaged:
        raise DatasetError(f"dataset {out} is damaged, refused (against {out / MANIFEST}): "
                           + damage_report(damaged, manifest.command))
    return arrays_to_data(arrays_list, manifest.planner, manifest.design, keep,
                          dict(manifest.to_json(), path=str(out)))
