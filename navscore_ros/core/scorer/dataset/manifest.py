"""The dataset's ``manifest.json`` as types: :class:`Manifest` with one :class:`ShardEntry` per listed shard
and one :class:`SceneBag` per input bag.

``to_json`` writes the keys, values and key order the builder has always written, so a rebuild writes
the same file and ``Manifest.from_json(m).to_json() == m`` for every manifest this builder writes.
``from_json`` requires the keys every reader indexes and gives the others the defaults the readers have
always assumed (e.g. a manifest without ``complete`` is a finished build), so datasets already on disk
stay readable.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

from navscore_ros.core.reference import REFERENCE_VERSION
from navscore_ros.core.scorer.dataset.format import MANIFEST, DatasetError, read_manifest


def _required(d: Mapping, keys: tuple[str, ...], what: str) -> None:
    """DatasetError naming the keys of ``keys`` that ``d`` lacks (``what``: where, for the message)."""
    if not isinstance(d, Mapping):
        raise DatasetError(f"{what}: not a JSON object: rerun the build to rewrite it")
    missing = [k for k in keys if k not in d]
    if missing:
        raise DatasetError(f"{what}: lacks {missing}: rerun the build to rewrite it")


# the keys every reader of a manifest indexes: a manifest without one is refused, not guessed
REQUIRED = ("format", "planner", "planner_checkpoint", "planner_checkpoint_sha256", "design", "metric_version",
            "rung_config_sha256")


@dataclass(frozen=True)
class SceneBag:
    """An input bag: its path (repo-relative where inside the repo) and ``format.bag_sha256``."""

    path: str
    sha256: str

    def to_json(self) -> dict:
        return {"path": self.path, "sha256": self.sha256}

    @staticmethod
    def from_json(d: Mapping) -> SceneBag:
        _required(d, ("path", "sha256"), "manifest scene bag")
        return SceneBag(d["path"], d["sha256"])


@dataclass(frozen=True)
class ShardEntry:
    """One listed shard: its file (relative to the dataset dir), log, build key, npz sha256 and counts."""

    file: str
    log: str
    key: str
    sha256: str
    scenes: int
    pool_rows: int
    extra_rows: dict[str, int]
    errors: tuple[str, ...] = ()

    def to_json(self) -> dict:
        return {"file": self.file, "log": self.log, "key": self.key, "sha256": self.sha256, "scenes": self.scenes,
                "pool_rows": self.pool_rows, "extra_rows": dict(self.extra_rows), "errors": list(self.errors)}

    @staticmethod
    def from_json(d: Mapping) -> ShardEntry:
        _required(d, ("file", "log", "key", "sha256", "scenes", "pool_rows", "extra_rows"), "manifest shard entry")
        return ShardEntry(d["file"], d["log"], d["key"], d["sha256"], d["scenes"], d["pool_rows"],
                          dict(d["extra_rows"]), tuple(d.get("errors", ())))


@dataclass(frozen=True)
class Manifest:
    """What a dataset was built from and what it holds (see the package doc). The totals (``scenes``,
    ``pool_rows``, ``extra_rows``, ``errors``) are over the listed shards (``errors`` starts with the
    bags' own error lines); ``complete``: every log of the scene bags has its shard."""

    format: str
    planner: str
    planner_checkpoint: str
    planner_checkpoint_sha256: str
    num_proposals: int | None
    context_dim: int | None
    context_tokens: int | None
    design: str
    sources: tuple[str, ...]
    metric_version: str
    reference_version: str
    rung_config_sha256: str
    rung_config: dict = field(default_factory=dict)
    rung_config_path: str | None = None
    scene_bags: tuple[SceneBag, ...] = ()
    max_scenes: int | None = None
    command: str | None = None
    shards: tuple[ShardEntry, ...] = ()
    scenes: int = 0
    pool_rows: int = 0
    extra_rows: dict[str, int] = field(default_factory=dict)
    errors: tuple[str, ...] = ()
    complete: bool = True

    def to_json(self) -> dict:
        """The JSON object of ``manifest.json`` (key order as written)."""
        return {
            "format": self.format, "planner": self.planner, "planner_checkpoint": self.planner_checkpoint,
            "planner_checkpoint_sha256": self.planner_checkpoint_sha256, "num_proposals": self.num_proposals,
            "context_dim": self.context_dim, "context_tokens": self.context_tokens, "design": self.design,
            "sources": list(self.sources), "metric_version": self.metric_version,
            "reference_version": self.reference_version, "rung_config_sha256": self.rung_config_sha256,
            "rung_config": self.rung_config, "rung_config_path": self.rung_config_path,
            "scene_bags": [b.to_json() for b in self.scene_bags], "max_scenes": self.max_scenes,
            "command": self.command, "shards": [e.to_json() for e in self.shards], "scenes": self.scenes,
            "pool_rows": self.pool_rows, "extra_rows": dict(self.extra_rows), "errors": list(self.errors),
            "complete": self.complete,
        }

    @staticmethod
    def from_json(d: Mapping, where: str = "manifest") -> Manifest:
        """The manifest of a ``manifest.json`` object, or DatasetError naming the keys it lacks; the keys
        older builds did not write get the defaults readers assume (``reference_version``: the current one)."""
        _required(d, REQUIRED, where)
        return Manifest(
            format=d["format"], planner=d["planner"], planner_checkpoint=d["planner_checkpoint"],
            planner_checkpoint_sha256=d["planner_checkpoint_sha256"], num_proposals=d.get("num_proposals"),
            context_dim=d.get("context_dim"), context_tokens=d.get("context_tokens"), design=d["design"],
            sources=tuple(d.get("sources", ())), metric_version=d["metric_version"],
            reference_version=d.get("reference_version", REFERENCE_VERSION),
            rung_config_sha256=d["rung_config_sha256"], rung_config=d.get("rung_config", {}),
            rung_config_path=d.get("rung_config_path"),
            scene_bags=tuple(SceneBag.from_json(b) for b in d.get("scene_bags", ())),
            max_scenes=d.get("max_scenes"), command=d.get("command"),
            shards=tuple(ShardEntry.from_json(e) for e in d.get("shards", ())), scenes=d.get("scenes", 0),
            pool_rows=d.get("pool_rows", 0), extra_rows=dict(d.get("extra_rows", {})),
            errors=tuple(d.get("errors", ())), complete=bool(d.get("complete", True)),
        )


def load_manifest(path: str | os.PathLike) -> tuple[Path, Manifest]:
    """(dataset dir, manifest) of a dataset directory or its manifest.json (``format.read_manifest``, typed)."""
    out, raw = read_manifest(path)
    return out, Manifest.from_json(raw, str(out / MANIFEST))
