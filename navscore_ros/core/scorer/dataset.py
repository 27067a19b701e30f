"""The scorer's training / evaluation set: a frozen planner's pools (+ rungs), labeled, sharded by log.

For every scene the frozen planner's pool (N candidates, its own scores, its context tokens T x D) is
labeled with ``labeling.label`` and, per *design*, extra rows are added from ``generate_rungs`` (only
emitted rungs become rows). One :class:`~navscore_ros.core.context.SceneContext` per scene serves both.

Designs and the extra-row sources they hold (``SOURCES`` indexes ``extra_source``):

==============  ===============================================================================
none            no extra rows (the plain scorer)
lateral         ("lateral",)
longitudinal    ("longitudinal",)
both            ("lateral", "longitudinal")
random          ("random_lateral", "random_longitudinal"): the random baseline, matched per scene and
                per design to the number of rungs the designed families emit (solved, not stored)
all             all four (the experiment runner builds this once; the trainer picks sources by name)
==============  ===============================================================================

EC (two-frame extended comfort). Scenes of one log are processed in time order; a scene's previous
scene is the one whose token is its ``previous_token`` (same log, not skipped). ``pool_ec_pairs[s, i, j]``
is EC of candidate i had the previous scene's candidate j been deployed (``extended_comfort_pairs`` on
the simulated states of both pools); NaN without a previous scene. The EC *label* (the documented
training reference) is EC against the previous scene's **planner own pick** (argmax of its planner
scores): ``pool_labels[s, :, EC] = pool_ec_pairs[s, :, own_prev]``, and extra rows get EC of their
states against the same states. ``pool_epdms`` is ``metric.epdms_score`` of the stored (filtered)
columns, i.e. with that EC (the /14 form where EC is NaN).

Pool trajectories are rounded to float32 (the stored precision) before labeling, so the stored labels are
exactly ``label(ctx, pool_traj)``; for the built-in planners (float32 models) this changes nothing.

On disk (``OUT``)::

    OUT/manifest.json          what was built from what (rewritten atomically after every shard)
    OUT/shards/<log>.npz       one per log, arrays below (np.savez, written to a temp file + os.replace)
    OUT/shards/<log>.json      sidecar: key, sha256 of the npz, counts, error lines, seconds

Shard arrays (S scenes in time order, R extra rows; bad scenes are absent):
``token, log_name, previous_token`` (S,) str; ``timestamp_us`` (S,) int64; ``previous`` (S,) int32 (index
in the shard, -1 none); ``context`` (S, T, D) float16; ``pool_traj`` (S, N, 8, 3), ``pool_planner_scores``
(S, N), ``pool_labels`` (S, N, 9) (SUBSCORES order), ``pool_epdms`` (S, N), ``pool_ec_pairs`` (S, N, N),
``human_traj`` (S, 8, 3) (NaN when the scene has none) float32; ``extra_scene`` (R,) int32,
``extra_source`` (R,) int8, ``extra_index`` (R,) int8 (rung k), ``extra_traj`` (R, 8, 3), ``extra_labels``
(R, 9), ``extra_target, extra_achieved, extra_delta`` (R,) float32 (target NaN for random rows).

A log's *build key* (sidecar and manifest) is a sha256 over the format, planner name + checkpoint sha256,
design, metric version, reference-planner version, rung-config sha256 and, per scene in time order, its
``scene_checksum`` + token + previous token + human trajectory + ego status (history, command) +
timestamp. Re-running a build skips every shard whose sidecar key equals the recomputed key and whose
npz still has the recorded sha256.

:func:`build_dataset` is the parallel builder (the parent reads the bags, decides, and writes every
file; workers only compute, so a Ray cluster needs no write access); :func:`build_log` is the per-log
function the workers run and the in-memory path for evaluation (with :func:`arrays_to_data`);
:func:`load_dataset` reads a built dataset back as one :class:`ScorerData`, verifying every shard.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import re
import shlex
import sys
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from navscore_ros.core import labeling
from navscore_ros.core.context import SceneContext
from navscore_ros.core.data.bags import ReadStats, read_scenes
from navscore_ros.core.metric import (
    DEFAULT_CONFIG,
    SUBSCORES,
    EPDMSConfig,
    epdms_score,
    extended_comfort,
    extended_comfort_pairs,
)
from navscore_ros.core.planners.config import PROFILES
from navscore_ros.core.reference import REFERENCE_VERSION, scene_checksum
from navscore_ros.core.rungs import DEFAULT_CONFIG_PATH as DEFAULT_RUNG_CONFIG_PATH
from navscore_ros.core.rungs import RungConfig, generate_rungs
from navscore_ros.core.rungs import load_config as load_rung_config
from navscore_ros.core.scene import Scene
from navscore_ros.core.scorer.executors import make_executor

FORMAT = "navscore-scorer-dataset/1"
SOURCES = ("lateral", "longitudinal", "random_lateral", "random_longitudinal")
DESIGN_SOURCES: dict[str, tuple[str, ...]] = {
    "none": (),
    "lateral": ("lateral",),
    "longitudinal": ("longitudinal",),
    "both": ("lateral", "longitudinal"),
    "random": ("random_lateral", "random_longitudinal"),
    "all": SOURCES,
}
DESIGNS = tuple(DESIGN_SOURCES)
EC_COLUMN = SUBSCORES.index("EC")
SCENE_ARRAYS = ("token", "log_name", "previous_token", "timestamp_us", "previous", "context", "pool_traj",
                "pool_planner_scores", "pool_labels", "pool_epdms", "pool_ec_pairs", "human_traj")
EXTRA_ARRAYS = ("extra_scene", "extra_source", "extra_index", "extra_traj", "extra_labels", "extra_target",
                "extra_achieved", "extra_delta")
ARRAYS = SCENE_ARRAYS + EXTRA_ARRAYS
MANIFEST = "manifest.json"
SHARDS_DIR = "shards"
REPO = Path(__file__).resolve().parents[3]


class DatasetError(ValueError):
    """A dataset cannot be built or read as asked (names the directory / shard and what to do)."""


# ----------------------------------------------------------------------------------------------- helpers

def design_sources(design: str) -> tuple[str, ...]:
    """The extra-row sources a design holds (see the module doc)."""
    if design not in DESIGN_SOURCES:
        raise DatasetError(f"unknown design {design!r} (known: {', '.join(DESIGNS)})")
    return DESIGN_SOURCES[design]


def file_sha256(path: str | os.PathLike) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def bag_sha256(path: str | os.PathLike) -> str:
    """sha256 of a bag: a directory's files sorted by relative name (name and content hashed), or one file."""
    p = Path(path)
    if p.is_file():
        return file_sha256(p)
    h = hashlib.sha256()
    for f in sorted(q for q in p.rglob("*") if q.is_file()):
        h.update(str(f.relative_to(p)).encode() + b"\x00")
        with open(f, "rb") as fh:
            for chunk in iter(lambda fh=fh: fh.read(1 << 20), b""):
                h.update(chunk)
        h.update(b"\x00")
    return h.hexdigest()


def rung_config_dict(cfg: RungConfig) -> dict:
    return json.loads(json.dumps(dataclasses.asdict(cfg)))  # tuples -> lists: the JSON form


def rung_config_sha256(cfg: RungConfig) -> str:
    """sha256 of the canonical JSON of the RungConfig (sorted keys, no spaces)."""
    return hashlib.sha256(json.dumps(rung_config_dict(cfg), sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def repo_relative(path: str | os.PathLike) -> str:
    """Repo-relative path when inside the repository, else the absolute path."""
    p = Path(path).resolve()
    try:
        return str(p.relative_to(REPO))
    except ValueError:
        return str(p)


def resolve_recorded(path: str) -> Path:
    """A path as recorded by :func:`repo_relative` back to a filesystem path."""
    p = Path(path)
    return p if p.is_absolute() else REPO / p


def shard_name(log_name: str) -> str:
    """File stem of a log's shard: the log name itself when it is a safe file name, else a sanitised
    form plus 8 hex digits of its hash (so two logs never share a file)."""
    if re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9._-]{0,127}", log_name):
        return log_name
    safe = re.sub(r"[^A-Za-z0-9._-]", "_", log_name)[:100].lstrip(".") or "log"
    return f"{safe}-{hashlib.blake2b(log_name.encode(), digest_size=4).hexdigest()}"


def group_by_log(scenes: Iterable[Scene]) -> dict[str, list[Scene]]:
    """Scenes grouped by log (logs in order of first appearance), each log in time order (stable)."""
    logs: dict[str, list[Scene]] = {}
    for s in scenes:
        logs.setdefault(s.log_name, []).append(s)
    return {k: sorted(v, key=lambda s: s.timestamp_us) for k, v in logs.items()}


def log_key(planner: str, checkpoint_sha256: str, design: str, metric_version: str, rung_sha256: str,
            scenes: Sequence[Scene]) -> str:
    """The build key of one log's shard (see the module doc); ``scenes`` in time order."""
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


def _write_atomic(path: Path, write: Callable[[Any], None], mode: str = "wb") -> None:
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        with open(tmp, mode) as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def write_json_atomic(path: Path, data: dict) -> None:
    _write_atomic(path, lambda f: f.write(json.dumps(data, indent=1) + "\n"), "w")


# ------------------------------------------------------------------------------------------ one log

@dataclass
class _SceneRows:
    scene: Scene
    trajs: np.ndarray  # (N, 8, 3) float64 (float32-rounded)
    scores: np.ndarray
    context: np.ndarray
    labels: labeling.Labels
    rungs: list  # emitted Rung records
    rung_labels: labeling.Labels | None


def _plan(scenes: Sequence[Scene], planner, fail: Callable[[Scene, Exception], None]) -> list:
    """Pools for the scenes in one batch; if the batch fails, one by one (a bad scene costs one scene)."""
    if not scenes:
        return []
    try:
        pools = list(planner.propose_batch(list(scenes)))
        if len(pools) == len(scenes):
            return pools
    except Exception:  # any batch failure: retry per scene, where each error is attributed to its scene
        pass
    out = []
    for s in scenes:
        try:
            out.append(planner.propose_batch([s])[0])
        except ValueError as exc:
            fail(s, exc)
            out.append(None)
    return out


def _scene_rows(scene: Scene, pool, designs: tuple[str, ...], rung_cfg: RungConfig, config: EPDMSConfig,
                num_proposals: int | None) -> _SceneRows:
    trajs = np.asarray(pool.trajectories, dtype=np.float32).astype(np.float64)
    if num_proposals is not None and len(trajs) != num_proposals:
        raise ValueError(f"pool has {len(trajs)} candidates, the planner's pool size is {num_proposals}")
    ctx = SceneContext.build(scene, config=config)
    labels = labeling.label(ctx, trajs)
    emitted, rung_labels = [], None
    if designs:
        rungs = generate_rungs(ctx, trajs, rung_cfg, designs=designs, label=True)
        emitted, rung_labels = rungs.emitted, rungs.labels
    return _SceneRows(scene, trajs, np.asarray(pool.planner_scores, np.float64), np.asarray(pool.context),
                      labels, emitted, rung_labels)


def _with_ec(labels: labeling.Labels, ec: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(rows, 9) filtered sub-scores with the EC column replaced, and their EPDMS."""
    cols = {k: np.asarray(getattr(labels, k), np.float64) for k in SUBSCORES}
    cols["EC"] = np.asarray(ec, np.float64)
    return np.stack([cols[k] for k in SUBSCORES], axis=1), epdms_score(cols)


def empty_arrays(num_proposals: int = 0, context_dim: int = 0, context_tokens: int = 0) -> dict[str, np.ndarray]:
    """A shard with no scenes and no extra rows (shapes as documented, S = R = 0)."""
    n, d, t = num_proposals, context_dim, context_tokens
    return {
        "token": np.zeros(0, "<U1"), "log_name": np.zeros(0, "<U1"), "previous_token": np.zeros(0, "<U1"),
        "timestamp_us": np.zeros(0, np.int64), "previous": np.zeros(0, np.int32),
        "context": np.zeros((0, t, d), np.float16), "pool_traj": np.zeros((0, n, 8, 3), np.float32),
        "pool_planner_scores": np.zeros((0, n), np.float32), "pool_labels": np.zeros((0, n, 9), np.float32),
        "pool_epdms": np.zeros((0, n), np.float32), "pool_ec_pairs": np.zeros((0, n, n), np.float32),
        "human_traj": np.zeros((0, 8, 3), np.float32),
        "extra_scene": np.zeros(0, np.int32), "extra_source": np.zeros(0, np.int8), "extra_index": np.zeros(0, np.int8),
        "extra_traj": np.zeros((0, 8, 3), np.float32), "extra_labels": np.zeros((0, 9), np.float32),
        "extra_target": np.zeros(0, np.float32), "extra_achieved": np.zeros(0, np.float32),
        "extra_delta": np.zeros(0, np.float32),
    }


def build_log(scenes: Sequence[Scene], planner, design: str = "none", rung_cfg: RungConfig | None = None, *,
              config: EPDMSConfig = DEFAULT_CONFIG) -> tuple[dict[str, np.ndarray], list[str]]:
    """The shard arrays of one log's scenes and the error lines of the scenes it skipped.

    scenes: one log's scenes (any order: sorted by time here). planner: a FrozenPlanner (loaded).
    design: see :data:`DESIGN_SOURCES`. rung_cfg: default the shipped ``config/rungs.yaml``.
    A scene the planner, the labeler or the rung generator rejects (any ValueError: SceneValidationError,
    RungError, PlannerInputError, ...) is skipped with one line ``scene <token> (log <log>): <message>``.
    """
    designs = design_sources(design)
    rung_cfg = load_rung_config() if rung_cfg is None else rung_cfg
    scenes = sorted(scenes, key=lambda s: s.timestamp_us)
    failed: dict[int, str] = {}  # scene position -> error line (reported in time order)
    position = {id(s): i for i, s in enumerate(scenes)}

    def fail(scene: Scene, exc: Exception) -> None:
        failed[position[id(scene)]] = f"scene {scene.token} (log {scene.log_name}): {exc}"

    num_proposals = getattr(planner, "num_proposals", None)
    kept: list[_SceneRows] = []
    for scene, pool in zip(scenes, _plan(scenes, planner, fail), strict=True):
        if pool is None:
            continue
        try:
            rows = _scene_rows(scene, pool, designs, rung_cfg, config, num_proposals)
            if kept and rows.context.shape != kept[0].context.shape:
                raise ValueError(f"context tokens {rows.context.shape}, the log's first scene has "
                                 f"{kept[0].context.shape}")
        except ValueError as exc:
            fail(scene, exc)
            continue
        num_proposals = len(rows.trajs)
        kept.append(rows)

    errors = [failed[i] for i in sorted(failed)]
    if not kept:
        return empty_arrays(num_proposals or 0, getattr(planner, "context_dim", 0) or 0), errors

    S, N = len(kept), len(kept[0].trajs)
    index = {r.scene.token: i for i, r in enumerate(kept)}
    previous = np.full(S, -1, np.int32)
    pool_labels = np.empty((S, N, 9), np.float32)
    pool_epdms = np.empty((S, N), np.float32)
    pool_pairs = np.full((S, N, N), np.nan, np.float32)
    ex_scene, ex_source, ex_index, ex_traj, ex_labels, ex_target, ex_achieved, ex_delta = ([] for _ in range(8))
    for i, r in enumerate(kept):
        j = index.get(r.scene.previous_token, -1) if r.scene.previous_token else -1
        j = -1 if j == i else j
        previous[i] = j
        prev_own = None
        if j >= 0:
            p = kept[j]
            pairs = extended_comfort_pairs(r.labels.states, p.labels.states, config)
            own = int(np.argmax(p.scores))
            pool_pairs[i] = pairs
            pool_ec = pairs[:, own]
            prev_own = p.labels.states[own][None]
        else:
            pool_ec = np.full(N, np.nan)
        lab, epdms = _with_ec(r.labels, pool_ec)
        pool_labels[i], pool_epdms[i] = lab, epdms
        if r.rungs:
            rl = r.rung_labels
            ec = (extended_comfort(rl.states, prev_own, config) if prev_own is not None
                  else np.full(len(r.rungs), np.nan))
            ex_labels.append(_with_ec(rl, ec)[0])
            for rung in r.rungs:
                ex_scene.append(i)
                ex_source.append(SOURCES.index(rung.design))
                ex_index.append(rung.index)
                ex_traj.append(rung.trajectory)
                ex_target.append(rung.target_margin)
                ex_achieved.append(rung.achieved_margin)
                ex_delta.append(rung.delta)

    human = np.full((S, 8, 3), np.nan, np.float32)
    for i, r in enumerate(kept):
        if r.scene.human_trajectory is not None:
            human[i] = r.scene.human_trajectory
    arrays = {
        "token": np.array([r.scene.token for r in kept], dtype=str),
        "log_name": np.array([r.scene.log_name for r in kept], dtype=str),
        "previous_token": np.array([r.scene.previous_token for r in kept], dtype=str),
        "timestamp_us": np.array([r.scene.timestamp_us for r in kept], np.int64),
        "previous": previous,
        "context": np.stack([r.context for r in kept]).astype(np.float16),
        "pool_traj": np.stack([r.trajs for r in kept]).astype(np.float32),
        "pool_planner_scores": np.stack([r.scores for r in kept]).astype(np.float32),
        "pool_labels": pool_labels,
        "pool_epdms": pool_epdms,
        "pool_ec_pairs": pool_pairs,
        "human_traj": human,
    }
    if ex_scene:
        arrays.update({
            "extra_scene": np.array(ex_scene, np.int32), "extra_source": np.array(ex_source, np.int8),
            "extra_index": np.array(ex_index, np.int8), "extra_traj": np.stack(ex_traj).astype(np.float32),
            "extra_labels": np.concatenate(ex_labels).astype(np.float32),
            "extra_target": np.array(ex_target, np.float32), "extra_achieved": np.array(ex_achieved, np.float32),
            "extra_delta": np.array(ex_delta, np.float32),
        })
    else:
        arrays.update({k: v for k, v in empty_arrays().items() if k in EXTRA_ARRAYS})
    return arrays, errors


# ------------------------------------------------------------------------------------ worker tasks

@dataclass(frozen=True)
class PlannerSpec:
    """How a worker loads the frozen planner: profile, checkpoint path, its sha256 (checked on load)."""

    profile: str
    checkpoint: str
    sha256: str


@dataclass
class LogTask:
    log_name: str
    scenes: list[Scene]
    planner: PlannerSpec
    design: str
    rung_config: RungConfig


@dataclass
class LogResult:
    log_name: str
    arrays: dict[str, np.ndarray]
    errors: list[str]
    seconds: float


_PLANNERS: dict[PlannerSpec, Any] = {}  # per process: the loaded planner of each spec


def cached_planner(spec: PlannerSpec):
    """The planner of ``spec``, loaded once per process (its checkpoint's sha256 must match the spec)."""
    planner = _PLANNERS.get(spec)
    if planner is None:
        from navscore_ros.core.planners import PlannerCheckpointError, load_planner

        path = Path(spec.checkpoint)
        if not path.is_file():
            raise PlannerCheckpointError(f"planner checkpoint {str(path)!r} not found on this worker "
                                         "(on a cluster, every node needs it at the same path)")
        if file_sha256(path) != spec.sha256:
            raise PlannerCheckpointError(f"planner checkpoint {str(path)!r} changed during the build "
                                         "(sha256 differs from the one the build started with)")
        planner = load_planner(path, spec.profile, "cpu")
        _PLANNERS.clear()
        _PLANNERS[spec] = planner
    return planner


def run_log_task(task: LogTask) -> LogResult:
    """What an executor runs: one log -> its arrays and error lines (no file is written here)."""
    t0 = time.perf_counter()
    arrays, errors = build_log(task.scenes, cached_planner(task.planner), task.design, task.rung_config)
    return LogResult(task.log_name, arrays, errors, time.perf_counter() - t0)


# ------------------------------------------------------------------------------------ shard files

def extra_counts(arrays: dict[str, np.ndarray], sources: Sequence[str]) -> dict[str, int]:
    src = np.asarray(arrays["extra_source"])
    return {s: int(np.count_nonzero(src == SOURCES.index(s))) for s in sources}


def write_shard(shards_dir: Path, log: str, arrays: dict[str, np.ndarray]) -> tuple[Path, str]:
    """Write ``<shard_name(log)>.npz`` atomically; returns (path, sha256 of the file)."""
    path = shards_dir / f"{shard_name(log)}.npz"
    missing = [k for k in ARRAYS if k not in arrays]
    if missing:
        raise DatasetError(f"shard of log {log!r}: arrays {missing} missing")
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        with open(tmp, "wb") as f:
            np.savez(f, **{k: arrays[k] for k in ARRAYS})
            f.flush()
            os.fsync(f.fileno())
        sha = file_sha256(tmp)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return path, sha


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


# ------------------------------------------------------------------------------------ building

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


def _resolve_checkpoint(profile: str, checkpoint: str | os.PathLike | None) -> Path:
    from navscore_ros.core.planners import PlannerCheckpointError

    if checkpoint in (None, ""):
        path = REPO / "checkpoints" / "planners" / f"{profile}.pt"
    else:
        path = Path(checkpoint)
    if not path.is_file():
        raise PlannerCheckpointError(f"planner checkpoint {str(path)!r} not found")
    return path.resolve()


def _read_bags(scene_bags: Sequence[str | os.PathLike], max_scenes: int | None) -> tuple[list[Scene], list[str]]:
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


def build_dataset(scene_bags: Sequence[str | os.PathLike], planner_profile: str, out: str | os.PathLike,
                  design: str = "none", checkpoint: str | os.PathLike | None = None,
                  rung_config: RungConfig | str | os.PathLike | None = None, workers: int = 1,
                  executor: str = "local", address: str | None = None, force: bool = False,
                  max_scenes: int | None = None, progress: bool = True,
                  echo: Callable[[str], None] | None = None, command: str | None = None) -> BuildReport:
    """Build (or bring up to date) the dataset in ``out``; see the module doc for what is written.

    planner_profile: dd20 | mf8 (``checkpoint`` default: the shipped one). rung_config: a RungConfig,
    a YAML path, or None = ``config/rungs.yaml``. workers / executor / address: see
    ``executors.make_executor``. force: build even if ``out`` holds another planner's or design's dataset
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
    if isinstance(rung_config, RungConfig):
        rung_cfg, rung_path = rung_config, None
    else:
        rung_path = Path(rung_config) if rung_config not in (None, "") else DEFAULT_RUNG_CONFIG_PATH
        if not rung_path.is_file():
            raise FileNotFoundError(f"rung config {str(rung_path)!r} not found")
        rung_cfg = load_rung_config(rung_path)
    rung_sha = rung_config_sha256(rung_cfg)
    metric_version = DEFAULT_CONFIG.metric_version
    ckpt = _resolve_checkpoint(planner_profile, checkpoint)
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
    scenes, bag_errors = _read_bags(scene_bags, max_scenes)
    logs = group_by_log(scenes)
    shards_dir.mkdir(parents=True, exist_ok=True)

    report = BuildReport(str(out), planner_profile, design)

    def say(line: str) -> None:
        report.lines.append(line)
        if echo is not None:
            echo(line)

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
        write_json_atomic(mpath, manifest)

    write_manifest(complete=not tasks)
    if tasks:
        tasks.sort(key=lambda t: -len(t.scenes))  # longest first: better balance
        bar = tqdm(total=len(tasks), desc="shards", unit="shard", disable=not progress)
        ex = make_executor(executor, workers, address)
        try:
            for res in ex.map_unordered(run_log_task, tasks):
                path, sha = write_shard(shards_dir, res.log_name, res.arrays)
                sidecar = {"key": keys[res.log_name], "sha256": sha, "scenes": int(len(res.arrays["token"])),
                           "pool_rows": int(res.arrays["pool_traj"].shape[0] * res.arrays["pool_traj"].shape[1]),
                           "extra_rows": extra_counts(res.arrays, sources), "errors": res.errors,
                           "seconds": round(res.seconds, 3), "log": res.log_name,
                           "context_tokens": int(res.arrays["context"].shape[1])}
                write_json_atomic(path.with_suffix(".json"), sidecar)
                entries[res.log_name] = _entry(res.log_name, sidecar, shards_dir)
                write_manifest(complete=len(entries) == len(logs))
                st = status_of[res.log_name]
                what = {"missing": "built", "damaged": "damaged, rebuilt", "stale": "stale, rebuilt"}[st]
                if st == "missing":
                    report.shards_built += 1
                elif st == "damaged":
                    report.shards_rebuilt_damaged += 1
                else:
                    report.shards_rebuilt_stale += 1
                say(f"shards/{path.name}: {what} ({sidecar['scenes']} scenes, "
                    f"{sum(sidecar['extra_rows'].values())} extra rows, {len(res.errors)} errors, {res.seconds:.1f} s)")
                bar.update(1)
        finally:
            bar.close()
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


def _entry(log: str, sidecar: dict, shards_dir: Path) -> dict:
    tokens = sidecar.get("context_tokens")
    if tokens is None:  # sidecar of an older writer: read it from the shard
        tokens = int(read_shard(shards_dir / f"{shard_name(log)}.npz")["context"].shape[1])
    return {"file": f"{SHARDS_DIR}/{shard_name(log)}.npz", "log": log, "key": sidecar["key"],
            "sha256": sidecar["sha256"], "scenes": int(sidecar["scenes"]), "pool_rows": int(sidecar["pool_rows"]),
            "extra_rows": dict(sidecar["extra_rows"]), "errors": list(sidecar["errors"]), "context_tokens": tokens}


# ------------------------------------------------------------------------------------ loading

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

    def own_pick(self) -> np.ndarray:
        """(S,) the planner's own pick per scene (argmax of its scores)."""
        return np.argmax(self.pool_planner_scores, axis=1)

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
        """The scenes of the named logs (dataset order)."""
        names = list(names)
        unknown = sorted(set(names) - set(self.logs()))
        if unknown:
            raise DatasetError(f"select_logs: logs {unknown} are not in the dataset ({len(self.logs())} logs)")
        return self.subset(np.flatnonzero(np.isin(self.log_name, names)))

    def select_sources(self, sources: Sequence[str] | None) -> ScorerData:
        """Only the extra rows of ``sources`` (None: all this data holds)."""
        keep = _check_sources(sources, self.sources, self.design)
        mask = np.isin(self.extra_source, [SOURCES.index(s) for s in keep])
        return dataclasses.replace(self, **{k: getattr(self, k)[mask] for k in EXTRA_ARRAYS}, sources=keep)


def _check_sources(sources: Sequence[str] | None, available: Sequence[str], design: str) -> tuple[str, ...]:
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
    available = design_sources(design)
    keep = _check_sources(sources, available, design)
    parts = [a for a in arrays_list if len(a["token"])] or list(arrays_list[:1]) or [empty_arrays()]
    out: dict[str, np.ndarray] = {}
    offsets = np.cumsum([0] + [len(a["token"]) for a in parts])[:-1]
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


def _verified_shards(out: Path, manifest: dict) -> Iterable[tuple[dict, Path, str | None]]:
    """(entry, path, problem or None) of every shard the manifest lists."""
    for entry in manifest.get("shards", []):
        path = out / entry["file"]
        if not path.is_file():
            yield entry, path, "missing"
        elif file_sha256(path) != entry["sha256"]:
            yield entry, path, "sha256 mismatch"
        else:
            yield entry, path, None


def load_dataset(path: str | os.PathLike, sources: Sequence[str] | None = None) -> ScorerData:
    """Read a built dataset (its directory or manifest.json) as one ScorerData; every listed shard's
    sha256 is verified (a mismatch or missing shard raises DatasetError naming the file). sources:
    keep only these extra sources (None: all the dataset holds)."""
    out, manifest = read_manifest(path)
    keep = _check_sources(sources, manifest.get("sources", []), manifest.get("design"))
    arrays_list = []
    for _, shard, problem in _verified_shards(out, manifest):
        if problem:
            raise DatasetError(f"shard {shard} ({problem} against {out / MANIFEST}): the dataset is incomplete "
                               f"or damaged; rerun the build (`{manifest.get('command') or 'navscore dataset build'}`"
                               "), it rebuilds only what is missing or damaged")
        arrays_list.append(read_shard(shard))
    return arrays_to_data(arrays_list, manifest["planner"], manifest["design"], keep, manifest)


# ------------------------------------------------------------------------------------ inspection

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

    Staleness: each shard's key is recomputed against the current checkpoint, metric version and rung
    config; with the scene bags still at their recorded paths (and ``check_scenes``) against the scene
    content too, else the per-log part is taken as recorded and ``scenes_checked`` is False.
    """
    out, manifest = read_manifest(path)
    damaged, arrays_list = [], []
    for entry, shard, problem in _verified_shards(out, manifest):
        if problem:
            damaged.append({"file": entry["file"], "problem": problem})
            continue
        try:
            arrays_list.append(read_shard(shard))
        except DatasetError as exc:
            damaged.append({"file": entry["file"], "problem": str(exc)})
    data = arrays_to_data(arrays_list, manifest["planner"], manifest["design"], None, manifest)

    notes: list[str] = []
    ckpt = resolve_recorded(manifest["planner_checkpoint"])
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
    elif not resolve_recorded(rpath).is_file():
        notes.append(f"rung config {rpath} not found, not checked")
    else:
        rung_sha = rung_config_sha256(load_rung_config(resolve_recorded(rpath)))
        if rung_sha != manifest["rung_config_sha256"]:
            notes.append(f"rung config {rpath} changed since the build")

    bags = [resolve_recorded(b["path"]) for b in manifest.get("scene_bags", [])]
    stale: list[str] = []
    scenes_checked = bool(check_scenes and bags and all(b.exists() for b in bags))
    if scenes_checked:
        scenes, _ = _read_bags(bags, manifest.get("max_scenes"))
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
        "errors": len(manifest.get("errors", [])), "complete": bool(manifest.get("complete", True)),
        "pool_label_rates": label_rates(data.pool_labels), "extra_label_rates": extra_rates,
        "rung_abs_error": rung_error, "damaged": damaged, "stale": stale, "scenes_checked": scenes_checked,
        "notes": notes,
    }
