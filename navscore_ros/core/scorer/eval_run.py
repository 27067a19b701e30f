"""``navscore eval`` as one call: a scorer (and optionally a second one) on consecutive scenes of scene bags.

:func:`evaluate_scorer` runs the whole sequence the command prints: check first (both scorers load and fit
the planner, the scene bags exist, the outputs can be written: before the pools are labelled, which takes a
minute on nuScenes), build or reuse the dataset of the scenes' pools and labels (``dataset.build_dataset``,
design ``none``: the planner's own candidates), predict every pool scene by scene (``evaluate.scorer_predictions``),
deploy in time order with the checkpoint's exact components and switch margin (``evaluate.evaluate``), and
realise the second scorer's picks. What it returns (:class:`EvalRun`) is what the command prints; printing
stays with the command.

torch is imported by the modules this one imports (the scorer's runtime): import this module inside a
command function, not at the top of a CLI module.
"""

from __future__ import annotations

import contextlib
import shutil
import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from navscore_ros.core.planners.config import PROFILES
from navscore_ros.core.scorer.dataset import build_dataset, load_dataset
from navscore_ros.core.scorer.evaluate import Evaluation, calibration, deploy, evaluate, realise, scorer_predictions
from navscore_ros.core.scorer.exact import parse_exact
from navscore_ros.core.scorer.runtime import (
    check_fit,
    deployment,
    load_checked_scorer,
    seen_logs_warning,
    shipped_scorer,
)
from navscore_ros.foundation.checks import check_output_dir, check_output_file


@dataclass(frozen=True)
class EvalRequest:
    """What ``navscore eval`` is asked. ``scorer`` None: the planner's shipped default; ``exact`` (a
    comma-separated list, 'all' or 'none'; '' = 'none') and ``switch_margin`` None: the checkpoint's own;
    ``dataset`` None: a temporary directory, removed afterwards; ``csv``: where the caller writes the
    per-scene CSV (only checked here, before the build)."""

    planner: str
    scenes: tuple[str, ...]
    scorer: str | None = None
    against: str | None = None
    exact: str | None = None
    switch_margin: float | None = None
    checkpoint: str | None = None
    dataset: str | None = None
    max_scenes: int | None = None
    workers: int = 1
    device: str = "cpu"
    calibration: bool = False
    csv: str | None = None


@dataclass(frozen=True)
class LoadedScorer:
    """A scorer checkpoint loaded and checked against the planner's context width; ``path`` as given (error
    messages quote it so)."""

    path: str | Path
    model: object  # scorer.model.Scorer
    cfg: object  # scorer.model.ScorerConfig
    meta: dict

    @property
    def name(self) -> str:
        return Path(self.path).name

    @property
    def composition(self) -> str:
        return self.meta.get("composition", "epdms")


@dataclass(frozen=True)
class EvalRun:
    """What ``navscore eval`` prints: the evaluation of the scorer's deployment (with own pick and
    best-of-N), how it was deployed (``exact``, ``margin``), the number of logs, the second scorer's
    (name, realised summary), the calibration (when asked), warnings (scenes the scorers saw in training)
    and the seconds from the build to the last evaluation."""

    evaluation: Evaluation
    scorer: Path
    meta: dict
    exact: tuple[str, ...]
    margin: float
    logs: int
    against: tuple[str, dict] | None
    calibration: dict | None
    warnings: tuple[str, ...]
    seconds: float

    @property
    def sources(self) -> list[str]:
        """What the scorer trained on besides the pools (none: ['pools only'])."""
        return list(self.meta.get("sources") or ["pools only"])


def evaluate_scorer(req: EvalRequest, progress: bool = False) -> EvalRun:
    """Run ``navscore eval``'s sequence (module docstring); errors (ValueError, FileNotFoundError) before
    anything is built when a scorer, a scene bag or an output path does not fit."""
    scorer, exact, margin, against = check_request(req)
    with _dataset_dir(req.dataset) as out:
        t0 = time.perf_counter()
        build_dataset(list(req.scenes), req.planner, out, design="none", checkpoint=req.checkpoint,
                      workers=req.workers, max_scenes=req.max_scenes, progress=progress)
        data = load_dataset(out)
        warnings = _check_data(data, req.planner, [scorer, *([against] if against else [])])
        predictions = scorer_predictions(scorer.model, data, device=req.device)
        ev = evaluate(data, predictions, scorer.composition, exact, margin)
        versus = None if against is None else (against.name, _against_summary(against, data, req.device))
        return EvalRun(ev, Path(scorer.path), scorer.meta, exact, margin, len(np.unique(data.log_name)), versus,
                       calibration(data, predictions, ev.scorer.picks) if req.calibration else None,
                       warnings, time.perf_counter() - t0)


def check_request(req: EvalRequest) -> tuple[LoadedScorer, tuple[str, ...], float, LoadedScorer | None]:
    """(scorer, its exact components, its switch margin, the second scorer or None), every input and output
    checked: both scorers load and fit the planner, --exact / --switch-margin are valid, the scene bags
    exist, the CSV and the dataset directory can be written."""
    width = PROFILES[req.planner].d_model
    path = Path(req.scorer) if req.scorer else shipped_scorer(req.planner)
    scorer = LoadedScorer(path, *load_checked_scorer(path, req.planner, width, req.device))
    # --exact '' is 'none' here (absent: the checkpoint's own)
    exact, margin = deployment(scorer.meta, None if req.exact is None else parse_exact(req.exact or "none"),
                               req.switch_margin)
    against = None
    if req.against:
        against = LoadedScorer(req.against, *load_checked_scorer(req.against, req.planner, width, req.device))
    for bag in req.scenes:
        if not Path(bag).exists():
            raise FileNotFoundError(f"--scenes {bag}: scene bag does not exist")
    check_output_file(req.csv, "--csv")
    check_output_dir(req.dataset, "--dataset")
    return scorer, exact, margin, against


@contextlib.contextmanager
def _dataset_dir(path: str | None) -> Iterator[Path]:
    """``path`` (kept: the build resumes there), else a temporary directory removed on the way out."""
    if path:
        yield Path(path)
        return
    tmp = tempfile.mkdtemp(prefix="navscore-eval-")
    try:
        yield Path(tmp)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _check_data(data, planner: str, scorers: list[LoadedScorer]) -> tuple[str, ...]:
    """Each scorer fits the dataset's context width (ScorerCheckpointError otherwise); returns the warnings
    for scorers that trained (or chose their epoch) on logs evaluated here."""
    width = int(data.context.shape[-1])
    for s in scorers:
        check_fit(s.path, s.cfg, s.meta, planner, width)
    logs = data.log_name.tolist()
    return tuple(w for s in scorers if (w := seen_logs_warning(s.name, s.meta, logs)) is not None)


def _against_summary(against: LoadedScorer, data, device: str) -> dict:
    """The realised summary of the second scorer, deployed as its checkpoint says (exact, switch margin)."""
    dep = deploy(scorer_predictions(against.model, data, device=device), data, against.composition,
                 *deployment(against.meta))
    return realise("against", dep.picks, data.pool_labels, data.pool_ec_pairs, data.previous).summary()
