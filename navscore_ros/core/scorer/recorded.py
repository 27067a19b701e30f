"""Offline EPDMS of a recorded run (``navscore eval-bag``): the bag alone, no planner, no scorer checkpoint.

A run recorded by ``selection_recorder_node`` holds the replayed scenes (``/navscore/scene``), the planner's
pools (``/navscore/candidates``) and the scorer's picks (``/navscore/selection``). :func:`evaluate_recorded`
labels every recorded pool with the metric (the dataset builder's own ``build_log``, serving the recorded
pools through :class:`~navscore_ros.core.planners.LoggedPoolPlanner`), then realises three policies on the
selected scenes, exactly as ``navscore eval`` does (``evaluate.evaluate``): the planner's own pick, the
recorded selections (EC of each against the recorded selection of its previous scene in the log) and the
greedy best-of-N ceiling. Since the live planner and scorer compute what offline evaluation computes
(one scene per forward pass, the same input precision: ``core/scorer/runtime.py``), the numbers equal
``navscore eval`` on the same scenes and checkpoint (tested).

Errors (:class:`RecordedRunError`, a ValueError naming the bag and what is missing): no selections; a
selection without its pool or its scene; two selections of one scene; a selection that does not match
its pool (other size or trajectory); selections of several planners or scorers; a pool or selection
whose scene checksum (``scene_sha256``) is missing or is not the checksum of the recorded scene of its
token (a recording spliced from other scenes with the same tokens; ``core.scene.check_pool_matches``).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from navscore_ros.core.data.bags import read_pools, read_scenes, read_selections
from navscore_ros.core.planners import LoggedPoolPlanner
from navscore_ros.core.scene import CandidatePool, Scene, SceneValidationError, Selection, check_pool_matches
from navscore_ros.core.scorer.dataset import arrays_to_data, build_log, group_by_log
from navscore_ros.core.scorer.evaluate import Evaluation, evaluate, realise


class RecordedRunError(ValueError):
    """A recorded run that cannot be evaluated; the message names the bag and what is missing."""


@dataclass(frozen=True)
class RecordedRun:
    """What a recorded bag holds: scenes, pools and selections in recording order."""

    bag: Path
    scenes: list[Scene]
    pools: list[CandidatePool]
    selections: list[Selection]

    @property
    def planner(self) -> str:
        return self.selections[0].planner

    @property
    def scorer(self) -> str:
        return self.selections[0].scorer

    @property
    def composition(self) -> str:
        return self.selections[0].composition


@dataclass(frozen=True)
class RecordedEvaluation:
    """The evaluation of a recorded run and what was left out."""

    run: RecordedRun
    evaluation: Evaluation
    unselected: list[str]  # tokens of recorded scenes without a selection (lost in the live graph)
    skipped: list[str]  # error lines of scenes the labeler rejected


def resolve_bag(path: str | os.PathLike) -> Path:
    """A run directory (``runs/NAME`` holding ``bag/``) or a bag itself -> the bag path."""
    path = Path(path)
    if (path / "bag").is_dir() and not (path / "metadata.yaml").is_file():
        return path / "bag"
    return path


def read_run(path: str | os.PathLike) -> RecordedRun:
    """Read and cross-check a recorded run (see the module docstring for the errors)."""
    bag = resolve_bag(path)
    scenes, pools, selections = list(read_scenes(bag)), list(read_pools(bag)), list(read_selections(bag))
    if not selections:
        raise RecordedRunError(f"{bag}: no /navscore/selection messages: not a recorded scorer run (was scorer_node "
                               f"running? the bag holds {len(scenes)} scenes, {len(pools)} pools)")
    for field in ("planner", "scorer"):
        values = sorted({getattr(s, field) for s in selections})
        if len(values) > 1:
            raise RecordedRunError(f"{bag}: selections of several {field}s {values}: evaluate one run at a time")
    tokens = [s.scene_token for s in selections]
    twice = sorted({t for t in tokens if tokens.count(t) > 1})
    if twice:
        raise RecordedRunError(f"{bag}: {len(twice)} scenes selected twice, e.g. {twice[:3]}")
    planner = selections[0].planner
    pool_of = {p.scene_token: p for p in pools if p.planner == planner}
    scene_tokens = {s.token for s in scenes}
    no_pool = [t for t in tokens if t not in pool_of]
    if no_pool:
        raise RecordedRunError(f"{bag}: {len(no_pool)} of {len(tokens)} selections have no recorded {planner} pool "
                               f"(/navscore/candidates), e.g. {no_pool[:3]}")
    no_scene = [t for t in tokens if t not in scene_tokens]
    if no_scene:
        raise RecordedRunError(f"{bag}: {len(no_scene)} of {len(tokens)} selections have no recorded scene "
                               f"(/navscore/scene), e.g. {no_scene[:3]}")
    scene_of: dict[str, Scene] = {}
    for scene in scenes:
        if scene_of.setdefault(scene.token, scene) is not scene:
            raise RecordedRunError(f"{bag}: scene {scene.token!r} is recorded twice: evaluate one run at a time")
    for sel in selections:
        pool = pool_of[sel.scene_token]
        if len(sel) != len(pool) or not np.array_equal(sel.trajectory, pool.trajectories[sel.index]):
            raise RecordedRunError(f"{bag}: the selection of scene {sel.scene_token!r} does not match its recorded "
                                   f"pool ({len(sel)} scores for {len(pool)} candidates, or another trajectory)")
        try:
            for made_for_scene in (pool, sel):
                check_pool_matches(scene_of[sel.scene_token], made_for_scene, require_sha256=True)
        except SceneValidationError as exc:
            raise RecordedRunError(f"{bag}: {exc}") from None
    return RecordedRun(bag, scenes, pools, selections)


def evaluate_recorded(path: str | os.PathLike, progress: Callable[[int], None] | None = None) -> RecordedEvaluation:
    """Own pick, the recorded selections and best-of-N on the selected scenes of a recorded run.
    ``progress(n)`` is called after each log with its number of labeled scenes (a bar's update)."""
    run = read_run(path)
    picks_of = {s.scene_token: s.index for s in run.selections}
    selected = [s for s in run.scenes if s.token in picks_of]
    unselected = [s.token for s in run.scenes if s.token not in picks_of]
    planner = LoggedPoolPlanner(run.pools, run.planner, source=str(run.bag))
    arrays, skipped = [], []
    for log_scenes in group_by_log(selected).values():
        a, errors = build_log(log_scenes, planner, "none")
        arrays.append(a)
        skipped += errors
        if progress is not None:
            progress(len(log_scenes))
    data = arrays_to_data(arrays, run.planner)
    if data.num_scenes == 0:
        raise RecordedRunError(f"{run.bag}: no selected scene could be labeled ({'; '.join(skipped[:3])})")
    ev = evaluate(data)
    picks = np.array([picks_of[str(t)] for t in data.token], dtype=np.int64)
    scorer = realise("scorer", picks, data.pool_labels, data.pool_ec_pairs, data.previous)
    sel_of = {s.scene_token: s for s in run.selections}
    composed = np.stack([sel_of[str(t)].scores for t in data.token])
    previous = np.where(data.previous >= 0, picks[np.maximum(data.previous, 0)], -1)  # what each EC saw
    ev = Evaluation(ev.own, scorer, ev.best, ev.tokens, ev.logs, composed, previous, ev.previous_tokens)
    return RecordedEvaluation(run, ev, unselected, skipped)
