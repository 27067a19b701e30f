"""Deployment (paper §3.2): compose the nine predicted sub-scores with the EPDMS formula, drive the argmax.

``compose_epdms`` is the torch twin of :func:`navscore_ros.core.metric.score.epdms_score` (differentiable,
batched over any leading axes); ``compose_epdms_np`` calls ``epdms_score`` itself, so the metric's formula
stays the single source of truth and the tests check the twin against it. Two compositions:

    "epdms":       NC*DAC*DDC*TLC * (5EP + 5TTC + 2LK + 2HC + 2EC) / 16
    "epdms_no_ec": NC*DAC*DDC*TLC * (5EP + 5TTC + 2LK + 2HC) / 14    (the metric's own form where EC is
                   undefined, e.g. a scene without a previous frame)

``select`` / ``select_batch`` pick the candidate to drive: the highest composed score, ties broken
deterministically by the lowest index (exact float64 equality after casting), padded candidates never.
``keep_own`` applies a scorer's switch margin: it keeps the planner's own pick unless the best candidate's
composed score exceeds the own pick's by more than the margin (0: the plain argmax).
"""

from __future__ import annotations

import numpy as np
from torch import Tensor

from navscore_ros.core.metric.config import SUBSCORES, WEIGHTED, WEIGHTS_WITH_EC, WEIGHTS_WITHOUT_EC
from navscore_ros.core.metric.score import epdms_parts, epdms_score

COMPOSITIONS = ("epdms", "epdms_no_ec")
_IDX = {name: j for j, name in enumerate(SUBSCORES)}


def compose_epdms(pred: Tensor, with_ec: bool = True) -> Tensor:
    """pred (..., 9) predicted sub-scores in SUBSCORES order (probabilities; EP the regressed value) -> (...)."""
    p = {name: pred[..., j] for name, j in _IDX.items()}
    mult, base = epdms_parts(p)
    return mult * ((base + WEIGHTED["EC"] * p["EC"]) / WEIGHTS_WITH_EC if with_ec else base / WEIGHTS_WITHOUT_EC)


def compose_epdms_np(pred: np.ndarray, with_ec: bool = True) -> np.ndarray:
    """The same through the metric's own ``epdms_score`` (EC set to NaN selects its /14 form)."""
    pred = np.asarray(pred, np.float64)
    if pred.shape[-1] != len(SUBSCORES):
        raise ValueError(f"compose_epdms_np: expected (..., {len(SUBSCORES)}) sub-scores, got {pred.shape}")
    cols = {name: pred[..., j] for name, j in _IDX.items()}
    if not with_ec:
        cols["EC"] = np.full(pred.shape[:-1], np.nan)
    return epdms_score(cols)


def compose(pred: Tensor, composition: str = "epdms") -> Tensor:
    """Compose by name (one of COMPOSITIONS)."""
    if composition not in COMPOSITIONS:
        raise ValueError(f"unknown composition {composition!r}; known {COMPOSITIONS}")
    return compose_epdms(pred, with_ec=composition == "epdms")


def select_batch(composed: np.ndarray, valid: np.ndarray | None = None) -> np.ndarray:
    """composed (B, N) scores, valid (B, N) bool (None = all) -> (B,) int64 indices of the driven candidates.

    The pick is the lowest index whose score (cast to float64) equals the row's maximum over valid
    candidates; NaN counts as -inf (still pickable when every valid candidate is NaN/-inf), padded
    candidates are never picked. A row without any valid candidate is a ValueError.
    """
    scores = np.asarray(composed, np.float64)
    if scores.ndim != 2:
        raise ValueError(f"select_batch: composed must be (B, N), got {scores.shape}")
    valid = np.ones(scores.shape, bool) if valid is None else np.asarray(valid, bool)
    if valid.shape != scores.shape:
        raise ValueError(f"select_batch: valid {valid.shape} does not match composed {scores.shape}")
    empty = ~valid.any(axis=1)
    if empty.any():
        raise ValueError(f"select_batch: rows {np.flatnonzero(empty).tolist()} have no valid candidate")
    scores = np.where(np.isnan(scores), -np.inf, scores)
    best = np.where(valid, scores, -np.inf).max(axis=1, keepdims=True)
    return np.argmax(valid & (scores == best), axis=1).astype(np.int64)  # argmax of bool = first True


def select(composed: np.ndarray, valid: np.ndarray | None = None) -> int:
    """One pool: composed (N,), valid (N,) bool or None -> the index to drive (see :func:`select_batch`)."""
    composed = np.asarray(composed)
    if composed.ndim != 1:
        raise ValueError(f"select: composed must be (N,), got {composed.shape}")
    return int(select_batch(composed[None], None if valid is None else np.asarray(valid)[None])[0])


def keep_own(picks: np.ndarray, composed: np.ndarray, own: np.ndarray, margin: float) -> np.ndarray:
    """picks (B,) of composed (B, N) -> the planner's own picks ``own`` (B,) where the pick's composed score
    is not more than ``margin`` above the own pick's (margin <= 0: ``picks`` unchanged). A deployment that
    leaves its planner only for a clear predicted gain."""
    picks = np.asarray(picks, np.int64)
    if margin <= 0:
        return picks
    rows = np.arange(len(picks))
    scores = np.where(np.isnan(composed), -np.inf, np.asarray(composed, np.float64))
    gain = scores[rows, picks] - scores[rows, own]
    return np.where(gain > margin, picks, np.asarray(own, np.int64))


def select_keeping_own(composed: np.ndarray, own: int, margin: float) -> int:
    """One pool: :func:`select`, then :func:`keep_own` (the own pick ``own`` unless the best is more than
    ``margin`` above it)."""
    composed = np.asarray(composed)
    return int(keep_own(np.array([select(composed)]), composed[None], np.array([own]), margin)[0])
