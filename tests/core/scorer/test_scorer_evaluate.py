"""Realised EPDMS of deployment policies (core/scorer/evaluate.py): EC from the policy's own previous
pick, the greedy best-of-N ceiling, gap closed, the per-scene CSV."""

from __future__ import annotations

import csv
from types import SimpleNamespace

import numpy as np
import pytest

from navscore_ros.core.metric import SUBSCORES
from navscore_ros.core.metric.score import epdms_score
from navscore_ros.core.scorer.evaluate import (
    best_of_n_picks,
    evaluate,
    gap_closed,
    own_picks,
    realise,
    write_scene_csv,
)

EC = SUBSCORES.index("EC")


def _data(s=6, n=5, seed=0, logs=(3, 3)):
    """Random labels for ``logs`` consecutive logs; previous = the scene before in the same log."""
    rng = np.random.default_rng(seed)
    labels = rng.choice([0.0, 1.0], size=(s, n, 9), p=[0.2, 0.8])
    labels[..., SUBSCORES.index("EP")] = rng.uniform(0, 1, (s, n))
    labels[..., SUBSCORES.index("NC")] = rng.choice([0.0, 0.5, 1.0], size=(s, n), p=[0.1, 0.1, 0.8])
    labels[..., EC] = np.nan
    previous, k = [], 0
    for length in logs:
        previous += [-1] + list(range(k, k + length - 1))
        k += length
    previous = np.array(previous)
    pairs = rng.choice([0.0, 1.0], size=(s, n, n)).astype(float)
    pairs[previous < 0] = np.nan
    return SimpleNamespace(pool_labels=labels, pool_ec_pairs=pairs, previous=previous,
                           pool_planner_scores=rng.uniform(size=(s, n)), token=np.array([f"t{i}" for i in range(s)]),
                           log_name=np.array(sum([[f"log{j}"] * n_ for j, n_ in enumerate(logs)], [])))


def test_realised_ec_comes_from_the_policys_own_previous_pick():
    d = _data()
    picks = np.array([0, 1, 2, 3, 4, 0])
    r = realise("p", picks, d.pool_labels, d.pool_ec_pairs, d.previous)
    for s in range(6):
        p = d.previous[s]
        want_ec = np.nan if p < 0 else d.pool_ec_pairs[s, picks[s], picks[p]]
        np.testing.assert_equal(r.components[s, EC], want_ec)
        cols = {k: np.array([d.pool_labels[s, picks[s], j]]) for j, k in enumerate(SUBSCORES)}
        cols["EC"] = np.array([want_ec])
        assert r.epdms[s] == pytest.approx(float(epdms_score(cols)[0]))
    # the first scene of each log has no previous frame: EC undefined, /14 form
    assert np.isnan(r.components[[0, 3], EC]).all()


def test_best_of_n_is_the_per_scene_maximum_given_its_own_previous_pick():
    d = _data(s=8, n=6, seed=3, logs=(4, 4))
    best = best_of_n_picks(d.pool_labels, d.pool_ec_pairs, d.previous)
    rb = realise("b", best, d.pool_labels, d.pool_ec_pairs, d.previous)
    rng = np.random.default_rng(0)
    for _ in range(20):  # no policy beats the ceiling in a scene given the same previous pick
        other = best.copy()
        s = int(rng.integers(8))
        other[s] = int(rng.integers(6))
        ro = realise("o", other, d.pool_labels, d.pool_ec_pairs, d.previous)
        assert rb.epdms[s] >= ro.epdms[s] - 1e-12
    # without EC (no previous frames) best-of-N is the plain per-scene argmax of EPDMS
    d.previous[:] = -1
    d.pool_ec_pairs[:] = np.nan
    best = best_of_n_picks(d.pool_labels, d.pool_ec_pairs, d.previous)
    scores = epdms_score({k: d.pool_labels[..., j] for j, k in enumerate(SUBSCORES)})
    np.testing.assert_array_equal(best, np.argmax(scores, axis=1))


def test_evaluate_orders_policies_and_gap_closed(tmp_path):
    d = _data(s=6, n=5, seed=1)
    n = d.pool_labels.shape[1]
    # a "scorer" that predicts the labels exactly (EC unknown): deploys the best candidate ignoring EC
    preds = d.pool_labels.copy()
    preds[..., EC] = 0.5
    ev = evaluate(d, preds)
    s = ev.summary()
    assert s["best_of_n"]["EPDMS"] >= s["own_pick"]["EPDMS"]
    assert s["scorer"]["EPDMS"] >= s["own_pick"]["EPDMS"] - 1e-9 or np.isnan(d.pool_ec_pairs).all()
    np.testing.assert_array_equal(ev.own.picks, own_picks(d.pool_planner_scores))
    assert s["gap_closed"] == pytest.approx(gap_closed(s["scorer"]["EPDMS"], s["own_pick"]["EPDMS"],
                                                       s["best_of_n"]["EPDMS"]))
    assert 0 <= s["scorer"]["fail_NC_or_DAC"] <= 1
    line = ev.last_line()
    assert set(line) == {"own_pick_epdms", "scorer_epdms", "best_of_n_epdms", "gap_closed", "scenes"}
    assert line["scenes"] == 6
    path = write_scene_csv(tmp_path / "scenes.csv", ev)
    rows = list(csv.DictReader(path.open()))
    assert len(rows) == 6 and int(rows[2]["scorer_pick"]) == int(ev.scorer.picks[2]) < n
    assert float(rows[2]["scorer_epdms"]) == pytest.approx(ev.scorer.epdms[2], rel=1e-5)


def test_gap_closed_without_headroom_is_nan_and_order_is_checked():
    assert np.isnan(gap_closed(0.5, 0.7, 0.7))
    assert gap_closed(0.8, 0.7, 0.9) == pytest.approx(0.5)
    d = _data()
    d.previous = np.array([-1, 2, 1, -1, 3, 4])  # scene 1 says scene 2 came first
    with pytest.raises(ValueError, match="time order"):
        evaluate(d)
