"""Differential test: the fast batched labeler against the plain oracle (``navscore_ros.core.oracle``).

The oracle shares no code with the fast path beyond the scene dataclasses (its own simulator, shapely
polygons, per-candidate and per-step loops). On 200 random scenes x small pools plus a few big ones
(agents of every type incl. static and t0-overlapping, two-lane routes, junctions with red lights,
car parks, histories, previous frames, human trajectories) every discrete sub-score must agree
exactly, filtered and unfiltered, and EP / EPDMS within 1e-6.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np

from navscore_ros.core import labeling, metric, oracle

KEYS = ("NC", "DAC", "DDC", "TLC", "EP", "TTC", "LK", "HC", "EC")
CONTINUOUS = {"EP"}


def _check(tag: str, fast: metric.Labels, slow: dict) -> None:
    assert np.abs(fast.states - slow["states"]).max() < 1e-9, f"{tag}: simulated states differ"
    for k in KEYS:
        for name, a, b in ((k, getattr(fast, k), slow[k]), (f"unfiltered {k}", fast.unfiltered[k], slow["unfiltered"][k])):
            if k in CONTINUOUS:
                assert np.abs(a - b).max() <= 1e-6, f"{tag}: {name} {a} vs oracle {b}"
            else:
                assert np.array_equal(a, b, equal_nan=True), f"{tag}: {name} {a} vs oracle {b}"
    assert np.abs(fast.epdms - slow["epdms"]).max() <= 1e-6, f"{tag}: EPDMS {fast.epdms} vs {slow['epdms']}"
    assert np.abs(fast.unfiltered["EPDMS"] - slow["unfiltered_epdms"]).max() <= 1e-6, f"{tag}: unfiltered EPDMS"


def test_fast_path_matches_oracle_on_random_scenes():
    rng = np.random.default_rng(20240601)
    seen = {k: set() for k in KEYS}
    n_filtered = n_prefix = 0
    for s in range(200):
        scene, ref = oracle.random_scene(rng, f"random{s}", n_agents=int(rng.integers(0, 10)))
        pool = oracle.random_pool(rng, 3, float(scene.ego.velocity[0]))
        previous = oracle.random_previous(rng, scene, pool) if rng.random() < 0.5 else None
        prefix = rng.random() < 0.25
        n_prefix += prefix
        config = metric.EPDMSConfig(filter_recomputes_score=not prefix)
        fast = labeling.label(scene, pool, reference=ref, previous=previous, config=config)
        slow = oracle.label(scene, pool, ref, previous, filter_recomputes_score=not prefix)
        _check(f"scene {s}", fast, slow)
        n_filtered += int(fast.filtered_by_human.any(axis=1).sum())
        for k in KEYS:
            vals = fast.unfiltered[k]
            seen[k].update((vals[~np.isnan(vals)] if k not in CONTINUOUS else (vals == 1.0)).tolist())
    # the generator must exercise every value of every sub-score, or the agreement means little
    for k in ("NC", "DDC"):
        assert seen[k] == {0.0, 0.5, 1.0}, (k, seen[k])
    for k in ("DAC", "TLC", "TTC", "LK", "HC", "EC"):
        assert seen[k] == {0.0, 1.0}, (k, seen[k])
    assert seen["EP"] == {True, False}
    assert n_filtered > 10 and n_prefix > 10


def test_fast_path_matches_oracle_on_big_pools():
    rng = np.random.default_rng(7)
    for s in range(2):
        scene, ref = oracle.random_scene(rng, f"big{s}", n_agents=30)
        pool = oracle.random_pool(rng, 28, float(scene.ego.velocity[0]))
        previous = oracle.random_previous(rng, scene, pool[:1])[0]  # one previous plan for every candidate
        fast = labeling.label(scene, pool, reference=ref, previous=previous)
        slow = oracle.label(scene, pool, ref, previous)
        _check(f"big scene {s}", fast, slow)


def test_oracle_imports_nothing_of_the_fast_path():
    # in a fresh interpreter: which navscore_ros modules the oracle pulls in (only the scene model may be shared)
    code = ("import sys; from navscore_ros.core import oracle; oracle.label, oracle.random_scene, oracle.simulate_one; "
            "print(' '.join(sorted(m for m in sys.modules if m.startswith('navscore_ros'))))")
    out = subprocess.run([sys.executable, "-c", code], cwd=Path(__file__).resolve().parents[3], capture_output=True,
                         text=True, check=True).stdout.split()
    assert set(out) == {"navscore_ros", "navscore_ros.core", "navscore_ros.core.scene", "navscore_ros.core.oracle",
                        "navscore_ros.core.oracle.sim", "navscore_ros.core.oracle.metric",
                        "navscore_ros.core.oracle.scenes"}, out
