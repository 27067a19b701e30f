"""Realised EPDMS of a deployment policy on consecutive scenes (paper §5, Tables 2-5).

A *policy* picks one candidate of every scene's pool. Its realised score is what NAVSIM would give the
picked candidates: the eight per-candidate sub-scores are the stored labels of the pick (human filter
applied), and EC compares the pick with **the policy's own previous pick** (NAVSIM scores consecutive
frames of a deployed policy), read from the dataset's ``pool_ec_pairs[s, i, j]`` (EC of candidate i when
candidate j of the previous scene was deployed). A scene without a previous scene has EC undefined and
the metric's /14 form.

Policies evaluated here:
- ``own pick``: the planner's argmax of its own confidence;
- ``scorer``: the argmax of the scorer's composed prediction, deployed scene by scene in time order
  (:func:`deploy`): components the scorer computes exactly (``scorer/exact.py``) are taken from the
  dataset's ``pool_exact`` (t0) and ``pool_ec_pairs`` (EC against the scorer's own previous pick), as
  ``scorer_node`` computes them live;
- ``best-of-N``: the ceiling, greedy over time: in every scene the candidate with the best realised
  EPDMS given the ceiling's own previous pick (a per-scene oracle; EC couples consecutive scenes, so a
  joint optimum over a whole log could be marginally higher: documented in docs/SCORER.md).

Everything is numpy over (scenes, candidates); nothing here depends on torch except :func:`scorer_predictions`.
"""

from __future__ import annotations

import csv
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from navscore_ros.core.metric import SUBSCORES
from navscore_ros.core.metric.score import epdms_score
from navscore_ros.foundation.files import write_atomic

_EC = SUBSCORES.index("EC")


@dataclass(frozen=True)
class Realised:
    """What a policy's picks score: picks (S,), components (S, 9) in SUBSCORES order (EC from the
    policy's own previous picks, NaN without a previous scene), epdms (S,)."""

    name: str
    picks: np.ndarray
    components: np.ndarray
    epdms: np.ndarray

    def summary(self) -> dict[str, float]:
        """Mean of every component over the scenes where it is defined, EPDMS, and the rates at which a
        candidate failing NC or DAC (score 0) is deployed."""
        out = {k: float(np.nanmean(self.components[:, j])) if np.isfinite(self.components[:, j]).any()
               else float("nan") for j, k in enumerate(SUBSCORES)}
        out["EPDMS"] = float(np.mean(self.epdms))
        nc = self.components[:, SUBSCORES.index("NC")] == 0
        dac = self.components[:, SUBSCORES.index("DAC")] == 0
        out["fail_NC"] = float(np.mean(nc))
        out["fail_DAC"] = float(np.mean(dac))
        out["fail_NC_or_DAC"] = float(np.mean(nc | dac))
        return out


def candidate_scores(labels: np.ndarray, ec: np.ndarray) -> np.ndarray:
    """EPDMS (...,) of candidates with labels (..., 9) and the EC values ``ec`` (...,) substituted."""
    cols = {k: labels[..., j] for j, k in enumerate(SUBSCORES)}
    cols["EC"] = ec
    return epdms_score(cols)


def _check_order(previous: np.ndarray) -> None:
    s = np.arange(len(previous))
    if np.any(previous >= s):
        bad = int(np.argmax(previous >= s))
        raise ValueError(f"evaluation: scene {bad} has previous scene {int(previous[bad])}: scenes must be in "
                         "time order (a previous scene before its successor)")


def realise(name: str, picks: np.ndarray, pool_labels: np.ndarray, pool_ec_pairs: np.ndarray,
            previous: np.ndarray) -> Realised:
    """Realised components and EPDMS of ``picks`` (S,) with EC from the same picks' previous scenes.

    pool_labels (S, N, 9), pool_ec_pairs (S, N, N), previous (S,) global index of the previous scene or -1.
    """
    picks = np.asarray(picks, dtype=np.int64)
    s = np.arange(len(picks))
    comps = pool_labels[s, picks].astype(np.float64)
    has_prev = previous >= 0
    ec = np.full(len(picks), np.nan)
    ec[has_prev] = pool_ec_pairs[s[has_prev], picks[has_prev], picks[previous[has_prev]]]
    comps[:, _EC] = ec
    return Realised(name, picks, comps, candidate_scores(comps, ec))


def own_picks(planner_scores: np.ndarray) -> np.ndarray:
    """The planner's own pick per scene: argmax of its confidence (lowest index on ties)."""
    return np.argmax(planner_scores, axis=1)


def best_of_n_picks(pool_labels: np.ndarray, pool_ec_pairs: np.ndarray, previous: np.ndarray) -> np.ndarray:
    """The greedy ceiling: per scene, in time order, the candidate with the best realised EPDMS given the
    ceiling's own previous pick (lowest index on ties)."""
    _check_order(previous)
    picks = np.zeros(len(pool_labels), dtype=np.int64)
    for s in range(len(pool_labels)):
        p = previous[s]
        ec = pool_ec_pairs[s, :, picks[p]] if p >= 0 else np.full(pool_labels.shape[1], np.nan)
        picks[s] = int(np.argmax(candidate_scores(pool_labels[s].astype(np.float64), ec)))
    return picks


def scorer_predictions(model, data, device: str = "cpu") -> np.ndarray:
    """Predicted sub-scores (S, N, 9) (probabilities; EP the regressed value) of every pool candidate.

    One scene per forward pass, through ``runtime.predict_pool``: exactly what ``scorer_node`` computes
    for the same pool (a batched pass differs in the last bits, see ``runtime``)."""
    from navscore_ros.core.scorer.runtime import predict_pool

    model.eval()
    out = [predict_pool(model, data.pool_traj[s], data.context[s], device) for s in range(data.num_scenes)]
    return np.stack(out) if out else np.zeros((0, data.pool_traj.shape[1], len(SUBSCORES)))


def scorer_picks(predictions: np.ndarray, composition: str = "epdms") -> tuple[np.ndarray, np.ndarray]:
    """(picks (S,), composed (S, N)) from predictions (S, N, 9) with the metric's formula (all predicted)."""
    from navscore_ros.core.scorer.compose import COMPOSITIONS, compose_epdms_np, select_batch

    if composition not in COMPOSITIONS:
        raise ValueError(f"composition {composition!r}: expected one of {', '.join(COMPOSITIONS)}")
    composed = compose_epdms_np(predictions, with_ec=composition == "epdms")
    return select_batch(composed, np.ones(composed.shape, bool)), composed


@dataclass(frozen=True)
class Deployment:
    """A scorer deployed in time order: picks (S,), composed scores (S, N), and previous (S,) the pick of
    the previous scene its EC was computed against (-1: none, the scene has no predecessor)."""

    picks: np.ndarray
    composed: np.ndarray
    previous: np.ndarray


def deploy(predictions: np.ndarray, data, composition: str = "epdms", exact: Sequence[str] = (),
           margin: float = 0.0) -> Deployment:
    """Deploy a scorer on ``data``'s scenes in time order, as ``scorer_node`` does.

    predictions (S, N, 9); ``exact``: the components taken from the runtime's exact values instead
    (``scorer/exact.py``): the t0 ones from ``data.pool_exact``, EC from ``data.pool_ec_pairs`` against the
    scorer's **own** previous pick (NaN, so the metric's /14 form, without a previous scene). ``margin``:
    the scorer's switch margin (``compose.keep_own``: the planner's own pick unless the best composed score
    is more than ``margin`` above it)."""
    from navscore_ros.core.scorer.compose import COMPOSITIONS, compose_epdms_np, keep_own, select_keeping_own
    from navscore_ros.core.scorer.exact import check_exact, with_exact

    if composition not in COMPOSITIONS:
        raise ValueError(f"composition {composition!r}: expected one of {', '.join(COMPOSITIONS)}")
    exact = check_exact(exact)
    _check_order(data.previous)
    t0 = tuple(k for k in exact if k != "EC")
    cols = with_exact(predictions, data.pool_exact, t0) if t0 else np.asarray(predictions, np.float64)
    with_ec = composition == "epdms"
    own = own_picks(data.pool_planner_scores)
    if "EC" not in exact:  # nothing depends on the previous pick: one batched composition
        picks, composed = scorer_picks(cols, composition)
        picks = keep_own(picks, composed, own, margin)
        prev = np.where(data.previous >= 0, picks[np.maximum(data.previous, 0)], -1)
        return Deployment(picks, composed, prev)
    S = len(cols)
    picks = np.zeros(S, np.int64)
    prev = np.full(S, -1, np.int64)
    composed = np.zeros(cols.shape[:2])
    for s in range(S):
        c = cols[s].copy()
        p = data.previous[s]
        if p >= 0:
            prev[s] = picks[p]
            c[:, _EC] = data.pool_ec_pairs[s, :, prev[s]]
        else:
            c[:, _EC] = np.nan
        composed[s] = compose_epdms_np(c, with_ec=with_ec)
        picks[s] = select_keeping_own(composed[s], int(own[s]), margin)
    return Deployment(picks, composed, prev)


def fold_rows(log_name: np.ndarray, test_logs: Sequence[str]) -> np.ndarray:
    """Indices of the windows whose log is one of ``test_logs`` (the logs a fold holds out)."""
    return np.flatnonzero(np.isin(log_name, test_logs))


def merge_out_of_fold(data, folds: Iterable[tuple[np.ndarray, np.ndarray]]) -> np.ndarray:
    """Predictions (S, N, 9) of ``data``'s windows, each window's from the scorer of the fold that held its log
    out: ``folds`` yields per fold (its rows of ``data``, :func:`fold_rows`; that fold's scorer's predictions
    on ``data.subset(rows)``). A window no fold holds out keeps zeros. The experiment's pooled real set and
    the report's figures of it both deploy these."""
    merged = np.zeros((*data.pool_traj.shape[:2], len(SUBSCORES)))
    for rows, predictions in folds:
        merged[rows] = predictions
    return merged


@dataclass(frozen=True)
class Evaluation:
    """The three policies on one scene set, plus the scorer's composed scores for tracing."""

    own: Realised
    scorer: Realised | None
    best: Realised
    tokens: np.ndarray
    logs: np.ndarray
    composed: np.ndarray | None = None
    scorer_previous: np.ndarray | None = None  # (S,) the previous pick the scorer's EC saw (-1: none)
    previous_tokens: np.ndarray | None = None  # (S,) token of each scene's previous scene ("" none)

    @property
    def scenes(self) -> int:
        return len(self.tokens)

    def versus_own(self) -> tuple[float, float]:
        """(worse, better): the shares of scenes where the scorer's realised EPDMS is below / above the own
        pick's (by more than 1e-9)."""
        return (float(np.mean(self.scorer.epdms < self.own.epdms - 1e-9)),
                float(np.mean(self.scorer.epdms > self.own.epdms + 1e-9)))

    def summary(self) -> dict:
        own, best = self.own.summary(), self.best.summary()
        out = {"scenes": self.scenes, "own_pick": own, "best_of_n": best}
        if self.scorer is not None:
            sc = self.scorer.summary()
            out["scorer"] = sc
            out["gap_closed"] = gap_closed(sc["EPDMS"], own["EPDMS"], best["EPDMS"])
            out["agreement_with_own_pick"] = float(np.mean(self.scorer.picks == self.own.picks))
        return out

    def last_line(self) -> dict:
        s = self.summary()
        return {"own_pick_epdms": round(s["own_pick"]["EPDMS"], 5),
                "scorer_epdms": round(s["scorer"]["EPDMS"], 5) if "scorer" in s else None,
                "best_of_n_epdms": round(s["best_of_n"]["EPDMS"], 5),
                "gap_closed": _round(s.get("gap_closed")), "scenes": self.scenes}


def _round(x, nd: int = 5):
    return None if x is None or not np.isfinite(x) else round(float(x), nd)


def gap_closed(value: float, base: float, ceiling: float) -> float:
    """(value - base) / (ceiling - base); NaN when there is no headroom."""
    head = ceiling - base
    return float((value - base) / head) if abs(head) > 1e-12 else float("nan")


def evaluate(data, predictions: np.ndarray | None = None, composition: str = "epdms",
             exact: Sequence[str] = (), margin: float = 0.0) -> Evaluation:
    """Own pick, best-of-N and (given the scorer's predictions (S, N, 9)) the scorer's pick on ``data``,
    deployed in time order with the ``exact`` components computed (:func:`deploy`)."""
    _check_order(data.previous)
    labels, pairs, prev = data.pool_labels, data.pool_ec_pairs, data.previous
    own = realise("own pick", own_picks(data.pool_planner_scores), labels, pairs, prev)
    best = realise("best-of-N", best_of_n_picks(labels, pairs, prev), labels, pairs, prev)
    scorer = dep = None
    if predictions is not None:
        dep = deploy(predictions, data, composition, exact, margin)
        scorer = realise("scorer", dep.picks, labels, pairs, prev)
    return Evaluation(own, scorer, best, np.asarray(data.token), np.asarray(data.log_name),
                      None if dep is None else dep.composed, None if dep is None else dep.previous,
                      np.where(data.previous >= 0, np.asarray(data.token)[np.maximum(data.previous, 0)], ""))


def calibration(data, predictions: np.ndarray, picks: np.ndarray) -> dict:
    """How the predictions drive the picks (docs/SCORER.md, "Why the picks were slower"): the EP head's mean
    prediction per label bin, its within-pool rank agreement with the label, the within-pool rank
    correlation of predicted and labelled NC / TTC with the labelled EP (do slow candidates look safer?), and,
    where ``picks`` differ from the own pick, each component's mean prediction and label at both picks."""
    from scipy.stats import spearmanr

    labels = data.pool_labels.astype(np.float64)
    col = {k: j for j, k in enumerate(SUBSCORES)}
    ep_pred, ep_label = predictions[..., col["EP"]], labels[..., col["EP"]]
    bins = (0.0, 0.5, 0.8, 0.9, 0.95, 0.99, 1.01)
    out: dict = {"ep_bins": []}
    for lo, hi in zip(bins[:-1], bins[1:], strict=True):
        m = (ep_label >= lo) & (ep_label < hi)
        out["ep_bins"].append({"label_from": lo, "label_to": min(hi, 1.0), "candidates": int(m.sum()),
                               "pred_mean": float(ep_pred[m].mean()) if m.any() else float("nan"),
                               "label_mean": float(ep_label[m].mean()) if m.any() else float("nan")})

    def within_pool(a: np.ndarray, b: np.ndarray) -> float:
        rs = [spearmanr(a[s], b[s]).statistic for s in range(len(a)) if np.ptp(a[s]) > 0 and np.ptp(b[s]) > 0]
        return float(np.nanmedian(rs)) if rs else float("nan")

    out["ep_rank_agreement"] = within_pool(ep_pred, ep_label)
    for k in ("NC", "TTC"):
        out[f"{k}_vs_EP_pred"] = within_pool(predictions[..., col[k]], ep_label)
        out[f"{k}_vs_EP_label"] = within_pool(labels[..., col[k]], ep_label)
    own = own_picks(data.pool_planner_scores)
    s = np.flatnonzero(np.asarray(picks) != own)
    out["picks_differ"] = float(len(s) / max(1, len(own)))
    out["where_picks_differ"] = {k: {"pred_own": float(np.mean(predictions[s, own[s], j])) if len(s) else float("nan"),
                                     "pred_scorer": float(np.mean(predictions[s, picks[s], j])) if len(s) else float("nan"),
                                     "label_own": float(np.nanmean(labels[s, own[s], j])) if len(s) else float("nan"),
                                     "label_scorer": float(np.nanmean(labels[s, picks[s], j])) if len(s) else float("nan")}
                                 for k, j in col.items()}
    return out


def calibration_lines(c: dict) -> list[str]:
    """:func:`calibration` in words, one line per finding."""
    lines = ["EP head: " + "; ".join(f"label [{b['label_from']:.2f}, {b['label_to']:.2f}): {b['candidates']} candidates, "
                                     f"predicted {b['pred_mean']:.3f}, label {b['label_mean']:.3f}"
                                     for b in c["ep_bins"] if b["candidates"]),
             f"EP within-pool rank agreement (median Spearman) {c['ep_rank_agreement']:.3f}",
             "slow looks safer? within-pool Spearman with the label EP: "
             + ", ".join(f"{k} predicted {c[f'{k}_vs_EP_pred']:+.3f} / label {c[f'{k}_vs_EP_label']:+.3f}"
                         for k in ("NC", "TTC")),
             f"where the scorer's pick differs from the own pick ({100 * c['picks_differ']:.0f} % of windows), "
             "mean prediction (label) own -> scorer: "
             + ", ".join(f"{k} {v['pred_own']:.3f} ({v['label_own']:.3f}) -> {v['pred_scorer']:.3f} ({v['label_scorer']:.3f})"
                         for k, v in c["where_picks_differ"].items())]
    return lines


def component_table(rows: Sequence[tuple[str, dict]], digits: int = 2) -> str:
    """A markdown table: one row per (name, summary) with the nine components and EPDMS in percent."""
    cols = [*SUBSCORES, "EPDMS"]
    lines = ["| policy | " + " | ".join(cols) + " |", "|---|" + "---:|" * len(cols)]
    for name, s in rows:
        lines.append(f"| {name} | " + " | ".join(_pct(s.get(c), digits) for c in cols) + " |")
    return "\n".join(lines)


def _pct(x, digits: int) -> str:
    return "-" if x is None or not np.isfinite(x) else f"{100 * x:.{digits}f}"


def write_scene_csv(path: str | Path, ev: Evaluation) -> Path:
    """One row per scene: token, log, the three picks and their realised EPDMS and components."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    policies = [("own", ev.own), ("best", ev.best)] + ([("scorer", ev.scorer)] if ev.scorer is not None else [])
    header = ["token", "log"]
    for tag, _ in policies:
        header += [f"{tag}_pick", f"{tag}_epdms"] + [f"{tag}_{k}" for k in SUBSCORES]
    if ev.scorer_previous is not None:
        header += ["scorer_previous_token", "scorer_previous_pick"]  # what the scorer's EC was computed against
    previous_tokens = ev.previous_tokens if ev.previous_tokens is not None else np.full(ev.scenes, "")

    def write(f) -> None:
        w = csv.writer(f)
        w.writerow(header)
        for s in range(ev.scenes):
            row = [str(ev.tokens[s]), str(ev.logs[s])]
            for _, r in policies:
                row += [int(r.picks[s]), _fmt(r.epdms[s])] + [_fmt(v) for v in r.components[s]]
            if ev.scorer_previous is not None:
                p = int(ev.scorer_previous[s])
                row += [str(previous_tokens[s]), p] if p >= 0 else ["", ""]
            w.writerow(row)
    write_atomic(path, write, "w", fsync=False, newline="")
    return path


def _fmt(x: float) -> str:
    return "" if not np.isfinite(x) else f"{float(x):.6g}"
