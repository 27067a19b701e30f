"""The dataset's file format: names, designs and sources, the build key, and reading / writing its files.

Everything a reader of the files needs and nothing that computes labels: the constants of the format
(see the package doc), :class:`DatasetError`, the hashes (files, bags, rung config, a log's build key),
shard files (``.npz``, written atomically) and the manifest / sidecar JSON.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import re
from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np

from navscore_ros.core.reference import REFERENCE_VERSION, scene_checksum
from navscore_ros.core.rungs import RungConfig
from navscore_ros.core.rungs import designs as rung_designs
from navscore_ros.core.scene import Scene
from navscore_ros.foundation.files import write_atomic

FORMAT = "navscore-scorer-dataset/2"  # /2: pool_exact
#: The extra-row sources, in the order their index is stored in a shard (``extra_source``): append a new
#: design's names, never reorder (the rung registry's names must all be here: checked below).
SOURCES = ("lateral", "longitudinal", "random_lateral", "random_longitudinal")
if missing := [n for n in (*rung_designs.DESIGNS, *rung_designs.RANDOM_DESIGNS) if n not in SOURCES]:
    raise ImportError(f"dataset SOURCES lacks the rung design(s) {missing}: append them to SOURCES")
DESIGN_SOURCES: dict[str, tuple[str, ...]] = {
    "none": (),
    "lateral": ("lateral",),
    "longitudinal": ("longitudinal",),
    "both": ("lateral", "longitudinal"),
    "random": ("random_lateral", "random_longitudinal"),
    "all": SOURCES,
}
DESIGNS = tuple(DESIGN_SOURCES)
SCENE_ARRAYS = ("token", "log_name", "previous_token", "timestamp_us", "previous", "context", "pool_traj",
                "pool_planner_scores", "pool_labels", "pool_epdms", "pool_ec_pairs", "pool_exact", "human_traj")
EXTRA_ARRAYS = ("extra_scene", "extra_source", "extra_index", "extra_traj", "extra_labels", "extra_target",
                "extra_achieved", "extra_delta")
ARRAYS = SCENE_ARRAYS + EXTRA_ARRAYS
MANIFEST = "manifest.json"
SHARDS_DIR = "shards"


class DatasetError(ValueError):
    """A dataset cannot be built or read as asked (names the directory / shard and what to do)."""


def design_sources(design: str) -> tuple[str, ...]:
    """The extra-row sources a design holds (see the package doc)."""
    if design not in DESIGN_SOURCES:
        raise DatasetError(f"unknown design {design!r} (known: {', '.join(DESIGNS)})")
    return DESIGN_SOURCES[design]


def empty_arrays(num_proposals: int = 0, context_dim: int = 0, context_tokens: int = 0) -> dict[str, np.ndarray]:
    """A shard with no scenes and no extra rows (shapes as documented, S = R = 0)."""
    n, d, t = num_proposals, context_dim, context_tokens
    return {
        "token": np.zeros(0, "<U1"), "log_name": np.zeros(0, "<U1"), "previous_token": np.zeros(0, "<U1"),
        "timestamp_us": np.zeros(0, np.int64), "previous": np.zeros(0, np.int32),
        "context": np.zeros((0, t, d), np.float16), "pool_traj": np.zeros((0, n, 8, 3), np.float32),
        "pool_planner_scores": np.zeros((0, n), np.float32), "pool_labels": np.zeros((0, n, 9), np.float32),
        "pool_epdms": np.zeros((0, n), np.float32), "pool_ec_pairs": np.zeros((0, n, n), np.float32),
        "pool_exact": np.zeros((0, n, 9), np.float32),
        "human_traj": np.zeros((0, 8, 3), np.float32),
        "extra_scene": np.zeros(0, np.int32), "extra_source": np.zeros(0, np.int8), "extra_index": np.zeros(0, np.int8),
        "extra_traj": np.zeros((0, 8, 3), np.float32), "extra_labels": np.zeros((0, 9), np.float32),
        "extra_target": np.zeros(0, np.float32), "extra_achieved": np.zeros(0, np.float32),
        "extra_delta": np.zeros(0, np.float32),
    }


# ------------------------------------------------------------------------------------------ hashes

def _hash_file(h, path: str | os.PathLike) -> None:
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)


def file_sha256(path: str | os.PathLike) -> str:
    h = hashlib.sha256()
    _hash_file(h, path)
    return h.hexdigest()


def bag_sha256(path: str | os.PathLike) -> str:
    """sha256 of a bag: a directory's files sorted by relative name (name and content hashed), or one file."""
    p = Path(path)
    if p.is_file():
        return file_sha256(p)
    h = hashlib.sha256()
    for f in sorted(q for q in p.rglob("*") if q.is_file()):
        h.update(str(f.relative_to(p)).encode() + b"\x00")
        _hash_file(h, f)
        h.update(b"\x00")
    return h.hexdigest()


def rung_config_dict(cfg: RungConfig) -> dict:
    return json.loads(json.dumps(dataclasses.asdict(cfg)))  # tuples -> lists: the JSON form


def rung_config_sha256(cfg: RungConfig) -> str:
    """sha256 of the canonical JSON of the RungConfig (sorted keys, no spaces)."""
    return hashlib.sha256(json.dumps(rung_config_dict(cfg), sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def log_key(planner: str, checkpoint_sha256: str, design: str, metric_version: str, rung_sha256: str,
            scenes: Sequence[Scene]) -> str:
    """The build key of one log's shard (see the package doc); ``scenes`` in time order."""
    h = hashlib.sha256()

    def put(b: bytes | str) -> None:
        b = b.encode() if isinstance(b, str) else b
        h.update(len(b).to_bytes(8, "little"))
        h.update(b)

    for part in (FORMAT, planner, checkpoint_sha256, design, metric_version, REFERENCE_VERSION, rung_sha256):
        put(part)
    for s in scenes:
        put(scene_checksum(s))
        put(s.token)
        put(s.previous_token)
        put(b"-" if s.human_trajectory is None else np.ascontiguousarray(s.human_trajectory, np.float64).tobytes())
        e = s.ego
        put(f"{s.log_name}:{s.timestamp_us}:{int(e.driving_command)}")
        for a in (e.history_times, e.history_poses, e.history_velocities, e.history_accelerations):
            put(np.ascontiguousarray(a, np.float64).tobytes())
    return h.hexdigest()


# ------------------------------------------------------------------------------------------ files

def shard_name(log_name: str) -> str:
    """File stem of a log's shard: the log name itself when it is a safe file name, else a sanitised
    form plus 8 hex digits of its hash (so two logs never share a file)."""
    if re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9._-]{0,127}", log_name):
        return log_name
    safe = re.sub(r"[^A-Za-z0-9._-]", "_", log_name)[:100].lstrip(".") or "log"
    return f"{safe}-{hashlib.blake2b(log_name.encode(), digest_size=4).hexdigest()}"


def write_shard(shards_dir: Path, log: str, arrays: dict[str, np.ndarray]) -> tuple[Path, str]:
    """Write ``<shard_name(log)>.npz`` atomically; returns (path, sha256 of the file)."""
    path = shards_dir / f"{shard_name(log)}.npz"
    missing = [k for k in ARRAYS if k not in arrays]
    if missing:
        raise DatasetError(f"shard of log {log!r}: arrays {missing} missing")
    write_atomic(path, lambda f: np.savez(f, **{k: arrays[k] for k in ARRAYS}))
    return path, file_sha256(path)


def read_shard(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """The arrays of one shard file (no pickle), or DatasetError."""
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except Exception as exc:  # zip / format errors of a damaged file
        raise DatasetError(f"shard {str(path)!r} cannot be read ({type(exc).__name__}: {exc}): "
                           "rerun the build to rebuild it") from None
    missing = [k for k in ARRAYS if k not in arrays]
    if missing:
        raise DatasetError(f"shard {str(path)!r} lacks arrays {missing}: rerun the build to rebuild it")
    return arrays


def read_manifest(path: str | os.PathLike) -> tuple[Path, dict]:
    """(dataset dir, manifest) of a dataset directory or its manifest.json."""
    p = Path(path)
    mpath = p if p.is_file() else p / MANIFEST
    if not mpath.is_file():
        raise DatasetError(f"{str(p)!r} holds no {MANIFEST}: not a scorer dataset (build one with "
                           "`navscore dataset build ... --out DIR`)")
    try:
        manifest = json.loads(mpath.read_text())
    except ValueError as exc:
        raise DatasetError(f"{mpath}: not valid JSON ({exc}): rerun the build to rewrite it") from None
    if manifest.get("format") != FORMAT:
        raise DatasetError(f"{mpath}: format {manifest.get('format')!r}, expected {FORMAT!r}")
    return mpath.parent, manifest


def verified_shards(out: Path, manifest: dict) -> Iterator[tuple[dict, Path, str | None]]:
    """(entry, path, problem or None) of every shard the manifest lists: the ``.npz`` against the sha256 the
    manifest records for it (missing, sha256 mismatch: a flipped byte that still loads is found here), then
    its sidecar ``.json`` (missing, not valid JSON, or its key / sha256 not the manifest's)."""
    for entry in manifest.get("shards", []):
        path = out / entry["file"]
        if not path.is_file():
            npz = "missing"
        elif file_sha256(path) != entry["sha256"]:
            npz = "sha256 mismatch (the file changed since it was written)"
        else:
            npz = None
        problems = [p for p in (npz, sidecar_problem(path.with_suffix(".json"), entry)) if p]
        yield entry, path, "; ".join(problems) or None


def sidecar_problem(path: Path, entry: dict) -> str | None:
    """What is wrong with a shard's sidecar against its manifest ``entry``, or None."""
    name = f"sidecar {path.name}"
    if not path.is_file():
        return f"{name} missing"
    try:
        sidecar = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        return f"{name} is not valid JSON ({type(exc).__name__}: {exc})"
    if not isinstance(sidecar, dict):
        return f"{name} is not a JSON object"
    wrong = [k for k in ("key", "sha256") if sidecar.get(k) != entry.get(k)]
    if wrong:
        return f"{name}: {' and '.join(wrong)} not the manifest's"
    return None


def damage_report(damaged: Sequence[dict], command: str | None) -> str:
    """One line naming every damaged file of a dataset and how to repair it (the build rebuilds exactly those)."""
    what = "; ".join(f"{d['file']}: {d['problem']}" for d in damaged)
    return (f"{len(damaged)} damaged shard(s): {what}; rerun the build (`{command or 'navscore dataset build'}`), "
            "it rebuilds only what is missing or damaged")
