"""One log's shard arrays, and the task a build worker runs to compute them (no file is written here).

:func:`build_log` labels one log's scenes: the frozen planner's pools, the rungs of the design, and the
two-frame EC of every row against the previous scene (see the package doc). It is what a worker runs,
and the in-memory path for evaluation (with :func:`~navscore_ros.core.scorer.dataset.arrays_to_data`).
:func:`run_log_task` is the worker function the executors call: it loads the planner of a
:class:`PlannerSpec` once per process and runs :func:`build_log` on a :class:`LogTask`.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from navscore_ros.core import labeling
from navscore_ros.core.context import SceneContext
from navscore_ros.core.metric import (
    DEFAULT_CONFIG,
    SUBSCORES,
    EPDMSConfig,
    epdms_score,
    extended_comfort,
    extended_comfort_pairs,
)
from navscore_ros.core.planners import PlannerCheckpointError, load_planner
from navscore_ros.core.rungs import RungConfig, generate_rungs
from navscore_ros.core.rungs import load_config as load_rung_config
from navscore_ros.core.scene import Scene
from navscore_ros.core.scorer.dataset.format import (
    EXTRA_ARRAYS,
    SOURCES,
    design_sources,
    empty_arrays,
    file_sha256,
)
from navscore_ros.core.scorer.exact import ExactContext, exact_components
from navscore_ros.core.scorer.executors import current_worker


@dataclass
class _SceneRows:
    """One scene's labeled rows before EC: its pool and the rungs it emitted."""

    scene: Scene
    trajs: np.ndarray  # (N, 8, 3) float64 (float32-rounded)
    scores: np.ndarray
    context: np.ndarray
    labels: labeling.Labels
    rungs: list  # emitted Rung records
    rung_labels: labeling.Labels | None
    exact: np.ndarray  # (N, 9) the components decidable at t0 (exact.exact_components; EC NaN)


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
    exact = exact_components(ExactContext.build(scene), labels.states)  # the states scorer_node simulates
    emitted, rung_labels = [], None
    if designs:
        rungs = generate_rungs(ctx, trajs, rung_cfg, designs=designs, label=True)
        emitted, rung_labels = rungs.emitted, rungs.labels
    return _SceneRows(scene, trajs, np.asarray(pool.planner_scores, np.float64), np.asarray(pool.context),
                      labels, emitted, rung_labels, exact)


def _with_ec(labels: labeling.Labels, ec: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(rows, 9) filtered sub-scores with the EC column replaced, and their EPDMS."""
    cols = {k: np.asarray(getattr(labels, k), np.float64) for k in SUBSCORES}
    cols["EC"] = np.asarray(ec, np.float64)
    return np.stack([cols[k] for k in SUBSCORES], axis=1), epdms_score(cols)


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
    return _shard_arrays(kept, config), errors


def _shard_arrays(kept: list[_SceneRows], config: EPDMSConfig) -> dict[str, np.ndarray]:
    """The shard arrays of the kept scenes (time order): EC against each scene's previous kept scene."""
    S, N = len(kept), len(kept[0].trajs)
    index = {r.scene.token: i for i, r in enumerate(kept)}
    previous = np.full(S, -1, np.int32)
    pool_labels = np.empty((S, N, 9), np.float32)
    pool_epdms = np.empty((S, N), np.float32)
    pool_pairs = np.full((S, N, N), np.nan, np.float32)
    human = np.full((S, 8, 3), np.nan, np.float32)
    extra_labels = []
    for i, r in enumerate(kept):
        j = index.get(r.scene.previous_token, -1) if r.scene.previous_token else -1
        j = -1 if j == i else j
        previous[i] = j
        prev_own = None  # the states of the previous scene's own pick: the reference of the EC label
        if j >= 0:
            p = kept[j]
            pairs = extended_comfort_pairs(r.labels.states, p.labels.states, config)
            own = int(np.argmax(p.scores))
            pool_pairs[i] = pairs
            pool_ec = pairs[:, own]
            prev_own = p.labels.states[own][None]
        else:
            pool_ec = np.full(N, np.nan)
        pool_labels[i], pool_epdms[i] = _with_ec(r.labels, pool_ec)
        if r.rungs:
            rl = r.rung_labels
            ec = (extended_comfort(rl.states, prev_own, config) if prev_own is not None
                  else np.full(len(r.rungs), np.nan))
            extra_labels.append(_with_ec(rl, ec)[0])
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
        "pool_exact": np.stack([r.exact for r in kept]).astype(np.float32),
        "human_traj": human,
    }
    rungs = [(i, rung) for i, r in enumerate(kept) for rung in r.rungs]
    if not rungs:
        return arrays | {k: v for k, v in empty_arrays().items() if k in EXTRA_ARRAYS}
    return arrays | {
        "extra_scene": np.array([i for i, _ in rungs], np.int32),
        "extra_source": np.array([SOURCES.index(g.design) for _, g in rungs], np.int8),
        "extra_index": np.array([g.index for _, g in rungs], np.int8),
        "extra_traj": np.stack([g.trajectory for _, g in rungs]).astype(np.float32),
        "extra_labels": np.concatenate(extra_labels).astype(np.float32),
        "extra_target": np.array([g.target_margin for _, g in rungs], np.float32),
        "extra_achieved": np.array([g.achieved_margin for _, g in rungs], np.float32),
        "extra_delta": np.array([g.delta for _, g in rungs], np.float32),
    }


# ------------------------------------------------------------------------------------ the worker task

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
    worker: str = ""  # where it ran when that is worth saying: "ray node <id>" (executors.current_worker)


_PLANNERS: dict[PlannerSpec, Any] = {}  # per process: the loaded planner of the last spec


def cached_planner(spec: PlannerSpec):
    """The planner of ``spec``, loaded once per process (its checkpoint's sha256 must match the spec)."""
    planner = _PLANNERS.get(spec)
    if planner is None:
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
    return LogResult(task.log_name, arrays, errors, time.perf_counter() - t0, current_worker())
