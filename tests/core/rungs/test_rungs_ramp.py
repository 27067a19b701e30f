"""Per-design ramp scale (``lateral.ramp_s0`` / ``longitudinal.ramp_s0``, ``ramp_scale: fixed | speed``) and
rung statistics over the real planners' pools (``navscore rungs stats --planner dd20|mf8``).

Scenes come from tests/core/rungs/test_rungs.py (a straight road with a curb, a human at constant speed, an optional
same-speed lead car at a known bumper gap).
"""

from __future__ import annotations

from dataclasses import replace
from itertools import islice
from pathlib import Path

import numpy as np
import pytest

from navscore_ros.cli import main
from navscore_ros.core import rungs
from tests.cliutil import last_json
from tests.core.rungs.test_rungs import TOL, by_design
from tests.factories import pool_for, straight_scene

PROCEDURAL = Path(__file__).resolve().parents[3] / "bags" / "procedural_test"


def lon_config(**changes) -> rungs.RungConfig:
    return rungs.RungConfig(longitudinal=replace(rungs.LongitudinalConfig(), **changes))


# ------------------------------------------------------------------------------------ the ramp scale
def test_ramp_scale_is_fixed_metres_or_the_human_path_scaled_by_its_speed():
    human = straight_scene(speed=10.0).human_trajectory  # 40 m in 4 s
    assert rungs.ramp_scale(human, rungs.LateralConfig()) == 10.0  # the paper's s0 by default, both designs
    assert rungs.ramp_scale(human, rungs.LongitudinalConfig()) == 10.0
    assert rungs.ramp_scale(human, replace(rungs.LongitudinalConfig(), ramp_s0=20.0)) == 20.0
    speed = replace(rungs.LongitudinalConfig(), ramp_scale="speed")
    assert rungs.ramp_scale(human, speed) == pytest.approx(40.0)  # ramp_time 4 s: completes at the last waypoint
    assert rungs.ramp_scale(human, replace(speed, ramp_time=2.0)) == pytest.approx(20.0)
    slow = straight_scene(speed=2.0).human_trajectory
    assert rungs.ramp_scale(slow, speed) == pytest.approx(8.0)
    w = rungs.design_weights(slow, speed)
    assert w[-1] == pytest.approx(1.0) and w[3] == pytest.approx(0.5)  # s_4 = 4 m = half of s0 = 8 m
    standing = np.zeros((8, 3))
    assert rungs.ramp_scale(standing, speed) == pytest.approx(1e-3)
    assert np.all(rungs.design_weights(standing, speed) == 0.0)  # no 0 / 0: a standing human is not advanced


def test_config_validates_the_ramp_and_rejects_the_old_shared_s0(tmp_path):
    for bad, match in (({"longitudinal": {"ramp_scale": "time"}}, "longitudinal.ramp_scale"),
                       ({"lateral": {"ramp_s0": 0.0}}, "lateral.ramp_s0"),
                       ({"longitudinal": {"ramp_time": -1.0}}, "longitudinal.ramp_time")):
        with pytest.raises(rungs.RungError, match=match):
            rungs.config_from_dict(bad)
    old = tmp_path / "rungs.yaml"
    old.write_text("rungs:\n  s0: 20.0\n")
    with pytest.raises(rungs.RungError, match="lateral.ramp_s0 and longitudinal.ramp_s0"):
        rungs.load_config(old)
    cfg = rungs.config_from_dict({"longitudinal": {"ramp_s0": 40.0, "ramp_scale": "speed", "ramp_time": 3.0}})
    assert (cfg.longitudinal.ramp_s0, cfg.longitudinal.ramp_scale, cfg.longitudinal.ramp_time) == (40.0, "speed", 3.0)
    assert cfg.lateral.ramp_s0 == 10.0 and cfg.lateral.ramp_scale == "fixed"


def test_each_design_uses_its_own_ramp_scale():
    # slow human (4 m/s, 16 m path), curb 1.8 m left, same-speed lead 1.5 m ahead: both designs emit
    scene = straight_scene(lead_gap=1.5, right=1.8, speed=4.0)
    human = scene.human_trajectory
    pool = pool_for(scene, 1.5)
    base = rungs.generate_rungs(scene, pool, rungs.RungConfig(), evaluator="sim")
    lon20 = rungs.generate_rungs(scene, pool, lon_config(ramp_s0=20.0), evaluator="sim")
    # the lateral rungs do not see the longitudinal scale
    for a, b in zip(by_design(base, "lateral"), by_design(lon20, "lateral"), strict=True):
        assert not a.masked and a.delta == b.delta
        np.testing.assert_array_equal(a.trajectory, b.trajectory)
    s = rungs.arc_lengths(human)
    for cfg_s0, result in ((10.0, base), (20.0, lon20)):
        lon = by_design(result, "longitudinal")
        assert not any(r.masked for r in lon)
        deltas = np.array([r.delta for r in lon])
        np.testing.assert_allclose(np.stack([r.trajectory for r in lon]),
                                   rungs.longitudinal_family(human, s, rungs.ramp(s, cfg_s0), deltas), atol=1e-12)
        for r in lon:
            assert r.target_margin - TOL < r.achieved_margin <= r.target_margin + 1e-12
    # On the waypoints a longer ramp advances less per unit delta (w(s_8) = 0.90 at s0 = 20 m vs 1), yet
    # on the rollout the same gaps need a *smaller* delta: the tracker (speed 1 s ahead, no position
    # feedback) keeps more of an advance spread over the horizon than of one done in the first 2.5 s.
    d10 = np.array([r.delta for r in by_design(base, "longitudinal")])
    d20 = np.array([r.delta for r in by_design(lon20, "longitudinal")])
    assert rungs.ramp(s, 20.0)[-1] < 0.95 and np.all(d20 < d10)
    # and the lateral scale moves the lateral family alone
    lat20 = rungs.generate_rungs(scene, pool, rungs.RungConfig(lateral=replace(rungs.LateralConfig(), ramp_s0=20.0)),
                                 evaluator="sim")
    assert [r.delta for r in by_design(lat20, "longitudinal")] == [r.delta for r in by_design(base, "longitudinal")]
    assert all(a.delta != b.delta for a, b in zip(by_design(lat20, "lateral"), by_design(base, "lateral"), strict=True))


def test_speed_ramp_keeps_a_fast_advance_that_the_tracker_erases_under_the_fixed_ramp():
    # 10 m/s, same-speed lead 4 m ahead: with the paper's 10 m ramp the advance is done within the
    # tracker's 1 s speed lookahead and the rollout never closes the gap (all unreachable); spread over
    # the horizon (ramp_scale speed, s0 = len(tau_h) = 40 m) the rollout reaches every gap.
    scene = straight_scene(lead_gap=4.0, right=1.8)
    fixed = rungs.generate_rungs(scene, pool_for(scene), lon_config(), evaluator="sim", designs=("longitudinal",))
    assert [r.reason for r in fixed.rungs] == [rungs.UNREACHABLE] * 4
    speed = rungs.generate_rungs(scene, pool_for(scene), lon_config(ramp_scale="speed"), evaluator="sim",
                                 designs=("longitudinal",), label=True)
    assert [r.masked for r in speed.rungs] == [False] * 4
    for r in speed.rungs:
        assert r.target_margin - TOL < r.achieved_margin <= r.target_margin + 1e-12
    assert np.asarray(speed.labels.NC).tolist() == [1.0, 0.0, 0.0, 0.0]  # near-miss clear, contacts at fault
    assert max(abs(r.trajectory[:, 1]).max() for r in speed.rungs) < 1e-9  # the path is still held


# ------------------------------------------------------------------------------------ stats with real pools
def _first_scenes(n: int):
    from navscore_ros.core.data.bags import read_scenes

    return list(islice((s for s in read_scenes(PROCEDURAL) if s.human_trajectory is not None), n))


@pytest.mark.parametrize("planner", ["dd20", "mf8"])
def test_stats_headroom_comes_from_the_planners_proposals(planner, capsys):
    from navscore_ros.core.planners import load_planner

    assert main(["rungs", "stats", str(PROCEDURAL), "--planner", planner, "--max-scenes", "3", "--no-labels",
                 "--set", "longitudinal.ramp_scale=speed"]) == 0
    summary = last_json(capsys.readouterr().out)
    assert summary["planner"] == planner and summary["scenes"] == 3
    assert summary["ramp"]["longitudinal"]["ramp_scale"] == "speed" and summary["ramp"]["lateral"]["ramp_scale"] == "fixed"
    scenes = _first_scenes(3)
    pools = load_planner(profile=planner).propose_batch(scenes)
    R = [rungs.headroom(s.human_trajectory, p.trajectories) for s, p in zip(scenes, pools, strict=True)]
    fallback = [rungs.headroom(s.human_trajectory, rungs.fallback_pool(s.human_trajectory)) for s in scenes]
    assert summary["headroom_m"]["min"] == pytest.approx(min(R)) and summary["headroom_m"]["max"] == pytest.approx(max(R))
    assert not np.allclose(sorted(R), sorted(fallback))  # not the stand-in pool
    for k in range(4):
        assert summary["rungs"][f"lateral[{k}]"]["n"] == 3 and summary["rungs"][f"longitudinal[{k}]"]["n"] == 3


def test_set_overrides_name_a_bad_key(capsys):
    for item, message in (("longitudinal.ramp_s1=3", "unknown key 'longitudinal.ramp_s1'"),
                          ("n_grid", "expected KEY=VALUE"),
                          ("longitudinal.ramp_scale=time", "longitudinal.ramp_scale must be one of")):
        assert main(["rungs", "stats", "builtin", "--max-scenes", "1", "--no-labels", "--set", item]) == 1
        assert message in capsys.readouterr().err
