"""Real logs in the experiment: k folds by log, and confidence intervals from a bootstrap over logs.

A fold's logs are held out together: consecutive windows of one log share a road, a driver and traffic,
so a window is never evaluated by a scorer that saw its log, and the intervals resample **logs**, not
windows (the windows of a log are not independent samples).

``make_folds(logs, k)``: the logs sorted by name, log i in fold i mod k. Fold f tests on its own logs;
of the other logs one is held out for checkpoint selection (the (f mod n)-th of them, so every fold
validates on a different log where it can) and the rest are trained on.

``bootstrap_logs(values, logs)``: the mean over windows of each named per-window series, with a percentile
interval from ``resamples`` draws of the logs with replacement (the same draws for every series, so a
difference of two series gets a paired interval).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

BOOTSTRAP_RESAMPLES = 2000
BOOTSTRAP_LEVEL = 0.90


@dataclass(frozen=True)
class Fold:
    index: int
    train: tuple[str, ...]
    val: tuple[str, ...]
    test: tuple[str, ...]

    def to_dict(self) -> dict:
        return {"index": self.index, "train": list(self.train), "val": list(self.val), "test": list(self.test)}


def make_folds(logs: Sequence[str], k: int) -> list[Fold]:
    """k folds over ``logs`` (module doc); ValueError unless 2 <= k and every fold leaves >= 2 logs out of it
    (one to validate on, at least one to train on)."""
    logs = sorted(set(logs))
    if k < 2 or k > len(logs):
        raise ValueError(f"folds: k must be in [2, {len(logs)}] for {len(logs)} logs, got {k}")
    folds = []
    for f in range(k):
        test = tuple(logs[f::k])
        rest = [x for x in logs if x not in test]
        if len(rest) < 2:
            raise ValueError(f"folds: fold {f} leaves {len(rest)} log(s) out of it; need one to validate on and "
                             f"one to train on (fewer folds, or more logs)")
        val = rest[f % len(rest)]
        folds.append(Fold(f, tuple(x for x in rest if x != val), (val,), test))
    return folds


def bootstrap_logs(values: Mapping[str, np.ndarray], logs: Sequence[str], resamples: int = BOOTSTRAP_RESAMPLES,
                   level: float = BOOTSTRAP_LEVEL, seed: int = 0) -> dict[str, dict]:
    """Per series: ``mean`` over windows, ``lo`` / ``hi`` of the ``level`` percentile interval over
    ``resamples`` resamples of the logs (each resample: as many logs as there are, drawn with
    replacement; its value is the window-weighted mean of the drawn logs), ``logs`` and ``windows``."""
    logs = np.asarray(logs)
    names, index = np.unique(logs, return_inverse=True)
    counts = np.bincount(index, minlength=len(names)).astype(np.float64)
    draws = np.random.default_rng(seed).multinomial(len(names), np.full(len(names), 1 / len(names)),
                                                    size=resamples).astype(np.float64)  # (B, L) times each log is drawn
    out = {}
    for name, v in values.items():
        v = np.asarray(v, np.float64)
        if v.shape != logs.shape:
            raise ValueError(f"bootstrap: series {name!r} has {v.shape} values for {logs.shape} windows")
        sums = np.bincount(index, weights=v, minlength=len(names))
        boot = (draws @ sums) / (draws @ counts)
        lo, hi = np.quantile(boot, [(1 - level) / 2, (1 + level) / 2])
        out[name] = {"mean": float(v.mean()), "lo": float(lo), "hi": float(hi), "logs": int(len(names)),
                     "windows": int(len(v))}
    return out
