"""NAVSIM golden cases: our labeler against NAVSIM's own scores (``../shared/spec/navsim_golden``).

Two levels, on every candidate of every case:
- metric alone: NAVSIM's own simulated candidate and human states fed to ``labeling.score_states``
  (the reference, whose states the golden file does not hold, is simulated by our simulator);
- full label: ``labeling.label`` from the raw candidate poses (our simulator + our metric).
Discrete sub-scores must match exactly, EP / EPDMS / pdm_score within 1e-3, filtered and unfiltered,
and the human's own scores exactly. Measured deviations (see docs/METRIC.md): EP <= 3e-8 with NAVSIM's
states, <= 4e-11 with ours (NAVSIM's states are rounded to 1e-6).
"""

from __future__ import annotations

import numpy as np
import pytest

from navscore_ros.core import labeling, metric, sim
from tests.golden import load_all

DISCRETE = ("NC", "DAC", "DDC", "TLC", "TTC", "LK", "HC")
TOL = 1e-3


@pytest.fixture(scope="module")
def cases(golden_dir):
    return load_all(golden_dir)


def _compare(case, labels: metric.Labels, tag: str) -> None:
    for i, row in enumerate(case.expected):
        where = f"{case.name} cand {i} ({tag})"
        for k in DISCRETE:
            assert getattr(labels, k)[i] == row[k], f"{where}: {k} {getattr(labels, k)[i]} != NAVSIM {row[k]}"
            assert labels.unfiltered[k][i] == row["unfiltered"][k], f"{where}: unfiltered {k}"
        assert abs(labels.EP[i] - row["EP"]) <= TOL, f"{where}: EP {labels.EP[i]} vs {row['EP']}"
        assert abs(labels.unfiltered["EP"][i] - row["unfiltered"]["EP"]) <= TOL, f"{where}: unfiltered EP"
        assert abs(labels.epdms[i] - row["EPDMS"]) <= TOL, f"{where}: EPDMS {labels.epdms[i]} vs {row['EPDMS']}"
        assert abs(labels.unfiltered["EPDMS"][i] - row["unfiltered"]["EPDMS"]) <= TOL, f"{where}: unfiltered EPDMS"
        assert abs(labels.pdm_score[i] - row["pdm_score"]) <= TOL, f"{where}: pdm_score"
        assert np.isnan(labels.EC[i]) == np.isnan(row["EC"]), f"{where}: EC {labels.EC[i]} vs {row['EC']}"
        if not np.isnan(row["EC"]):
            assert labels.EC[i] == row["EC"], f"{where}: EC"
        changed = [k for j, k in enumerate(metric.HUMAN_FILTERED) if labels.filtered_by_human[i, j]]
        assert changed == row["filtered_by_human"], f"{where}: filtered_by_human"
    assert labels.metric_version == "epdms-navsim-v2.2-postfix"
    if case.human is not None:
        for k in ("NC", "DAC", "DDC", "TLC", "EP", "TTC", "LK", "HC"):
            assert labels.human[k] == case.human[k], f"{case.name} human {k} ({tag})"
        assert abs(labels.human["pdm_score"] - case.human["pdm_score"]) <= TOL


def test_golden_cases_load(cases):
    assert len(cases) == 11
    for case in cases:
        assert len(case.expected) == len(case.candidates) > 0
        assert case.reference.shape == (41, 3) and np.allclose(case.reference[0], 0.0, atol=1e-6)
        for row in case.expected:  # NAVSIM's state 0 is the ego at t0: the origin of our frame
            assert np.allclose(row["states"][0, :3], 0.0, atol=1e-5)


def test_metric_alone_on_navsim_states(cases):
    """Our metric on NAVSIM's simulated candidate / human states reproduces NAVSIM's scores."""
    for case in cases:
        sc = case.scene
        ref_states = sim.simulate_poses(case.reference[None], sc.ego.velocity, sc.ego.acceleration)[0]
        states = np.stack([row["states"] for row in case.expected])
        labels = labeling.score_states(sc, states, reference_states=ref_states,
                                    human_states=None if case.human is None else case.human["states"])
        _compare(case, labels, "NAVSIM states")


def test_full_label_with_our_simulator(cases):
    """label() from the raw poses (our simulator + metric) reproduces NAVSIM's scores and states."""
    worst_xy = 0.0
    for case in cases:
        labels = labeling.label(case.scene, case.candidates, reference=case.reference)
        _compare(case, labels, "our simulator")
        navsim_states = np.stack([row["states"] for row in case.expected])
        worst_xy = max(worst_xy, float(np.abs(labels.states[..., :2] - navsim_states[..., :2]).max()))
    assert worst_xy < 1e-4, f"simulated positions differ from NAVSIM's by {worst_xy} m"


def test_golden_prefix_option_changes_only_the_filtered_score(cases):
    """Pre-#151 mode: columns identical, EPDMS = NAVSIM's unfiltered EPDMS (the old final score)."""
    cfg = metric.EPDMSConfig(filter_recomputes_score=False)
    for case in cases[:3]:
        labels = labeling.label(case.scene, case.candidates, reference=case.reference, config=cfg)
        assert labels.metric_version == "epdms-navsim-v2.2-prefix"
        for i, row in enumerate(case.expected):
            assert abs(labels.epdms[i] - row["unfiltered"]["EPDMS"]) <= TOL
