"""Rung generator (paper §4, Algorithm 1) on hand-made scenes with known geometry.

Scenes (tests/factories.py::straight_scene): a straight road along +x whose left curb sits at y = ``left``
and right curb at y = -``right``; the human drives straight at ``speed``; optionally a lead vehicle ahead
at a known bumper gap. The ego
box is NAVSIM's Pacifica (half width 1.1485 m, rear axle -> front bumper 4.049 m).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from navscore_ros.core import rungs, sim
from navscore_ros.core.metric import drivable_area
from navscore_ros.core.scene import MapPolygon, MapType, Scene
from tests.factories import pool_for, straight_scene

HALF_WIDTH = sim.PACIFICA.half_width
FRONT = sim.PACIFICA.front_length
# Bisection tolerance: with n_grid = 16 and n_bisect = 6 the bracket is (grid step) / 64; the margin
# moves at most ~1 m per m of delta, so |achieved - target| stays under grid step / 64 (measured: <= 6 mm
# on these scenes; see docs/RUNGS.md). The assertions use 2 cm to leave room for the tracker's nonlinearity.
TOL = 0.02


def by_design(result: rungs.SceneRungs, design: str) -> list[rungs.Rung]:
    return [r for r in result.rungs if r.design == design]


# ------------------------------------------------------------------------------------ building blocks
def test_ramp_is_the_smooth_step():
    s = np.linspace(-5, 25, 301)
    w = rungs.ramp(s, 10.0)
    assert w[s <= 0].max() == 0.0 and w[s >= 10].min() == 1.0
    assert np.all(np.diff(w) >= 0)
    sbar = np.clip(s / 10.0, 0, 1)
    np.testing.assert_allclose(w, 3 * sbar**2 - 2 * sbar**3)
    assert rungs.ramp(5.0, 10.0) == pytest.approx(0.5)
    # zero slope at both ends: a C1 blend from the ego pose into the offset
    assert rungs.ramp(0.1, 10.0) < 0.001 and 1 - rungs.ramp(9.9, 10.0) < 0.001


def test_lateral_family_offsets_along_the_normal_and_recomputes_headings():
    human = straight_scene().human_trajectory
    s = rungs.arc_lengths(human)
    w = rungs.ramp(s)
    n = np.array([0.0, -1.0])
    fam = rungs.lateral_family(human, w, n, np.array([0.0, -1.0]))
    np.testing.assert_array_equal(fam[0], human)  # d = 0 is the human exactly
    np.testing.assert_allclose(fam[1, :, 1], w)  # y offset = -d w(s_i) n_y = w(s_i)
    np.testing.assert_allclose(fam[1, :, 0], human[:, 0])
    # the offset path bends left: headings positive while the ramp rises, back to ~0 once w = 1
    assert fam[1, 0, 2] > 0.01 and fam[1, 1, 2] > 0.01
    assert abs(fam[1, -1, 2]) < 1e-9
    np.testing.assert_allclose(np.tan(fam[1, 2, 2]), (w[3] - w[1]) / (human[3, 0] - human[1, 0]))


def test_longitudinal_family_holds_the_path_and_extends_along_the_final_heading():
    scene = straight_scene(curve=0.004)
    human = scene.human_trajectory
    s = rungs.arc_lengths(human)
    w = rungs.ramp(s)
    fam = rungs.longitudinal_family(human, s, w, np.array([0.0, 3.0, 30.0]))
    np.testing.assert_allclose(fam[0], human, atol=1e-12)
    # on the path: every advanced waypoint within 1 mm of the human polyline (inside it) ...
    import shapely

    line = shapely.LineString(rungs.with_origin(human)[:, :2])
    inside = fam[1, :7]
    assert shapely.distance(line, shapely.points(inside[:, :2])).max() < 1e-9
    # ... at the advanced arc length
    np.testing.assert_allclose(shapely.line_locate_point(line, shapely.points(inside[:, :2])), (s + 3.0 * w)[:7])
    # past the end: straight along the final heading
    end = human[-1]
    extra = (s + 30.0 * w)[-1] - s[-1]
    np.testing.assert_allclose(fam[2, -1, :2], end[:2] + extra * np.array([np.cos(end[2]), np.sin(end[2])]))
    np.testing.assert_allclose(fam[2, -1, 2], end[2])


def test_lateral_margin_is_the_signed_corner_distance_to_the_curb():
    scene = straight_scene(left=1.8)
    area = drivable_area(scene)
    ev = rungs.identity_evaluator()(scene.human_trajectory[None])
    assert rungs.lateral_margin(ev, area)[0] == pytest.approx(1.8 - HALF_WIDTH)
    shifted = scene.human_trajectory.copy()
    shifted[:, 1] += 1.0  # left corners 0.3485 m past the curb
    ev = rungs.identity_evaluator()(shifted[None])
    assert rungs.lateral_margin(ev, area)[0] == pytest.approx(1.8 - HALF_WIDTH - 1.0)
    n, sd = rungs.lateral_normal(scene.human_trajectory, area)
    np.testing.assert_allclose(n, [0.0, -1.0], atol=1e-12)  # away from the nearest (left) curb
    assert sd == pytest.approx(1.8 - HALF_WIDTH)


def test_bumper_gap_is_the_known_gap_and_negative_depth_on_overlap():
    scene = straight_scene(lead_gap=4.0)
    lead = rungs.choose_lead(scene, scene.human_trajectory, 8.0)
    assert lead is not None and lead.track_id == "lead"
    ev = rungs.identity_evaluator()(scene.human_trajectory[None])
    assert rungs.longitudinal_margin(ev, lead)[0] == pytest.approx(4.0)
    pushed = scene.human_trajectory.copy()
    pushed[:, 0] += 4.7  # ego bumper 0.7 m behind the lead's rear bumper line
    gaps = rungs.bumper_gaps(rungs.identity_evaluator()(pushed[None]), lead)
    np.testing.assert_allclose(gaps, -0.7)
    # a car in the next lane is neither the lead nor counted
    side = straight_scene(lead_gap=4.0, lead_y=3.5)
    assert rungs.choose_lead(side, side.human_trajectory, 8.0) is None
    # a faster car catching up from 40 m behind drives through the path corridor but is never ahead
    behind = straight_scene(lead_gap=-40.0 - FRONT, lead_speed=18.0)
    assert rungs.choose_lead(behind, behind.human_trajectory, 8.0) is None


def test_config_file_is_the_paper_schedule_and_rejects_unknown_keys(tmp_path):
    cfg = rungs.load_config()
    assert cfg.lateral.ramp_s0 == cfg.longitudinal.ramp_s0 == 10.0 and cfg.min_headroom == 0.5
    assert cfg.lateral.ramp_scale == cfg.longitudinal.ramp_scale == "fixed"
    assert cfg.lateral.alpha == (0.10, 0.25, 0.50) and cfg.lateral.floors == (0.15, 0.35, 0.60)
    assert cfg.lateral.caps == (0.40, 0.80, 1.40) and cfg.longitudinal.targets == (0.5, -0.2, -0.6, -1.0)
    bad = tmp_path / "rungs.yaml"
    bad.write_text("rungs:\n  n_bisect: 4\n  lateral:\n    delta_maxx: 3\n")
    with pytest.raises(rungs.RungError, match="delta_maxx"):
        rungs.load_config(bad)


# ------------------------------------------------------------------------------------ targets
def test_lateral_schedule_floors_in_tight_and_caps_in_open_scenes():
    tight = rungs.generate_rungs(straight_scene(left=1.65), pool_for(straight_scene()), evaluator="identity")
    m_h = tight.human_margin["lateral"]
    assert m_h == pytest.approx(1.65 - HALF_WIDTH)
    targets = [r.target_margin for r in by_design(tight, "lateral")]
    np.testing.assert_allclose(targets, [0.30 * m_h, -0.15, -0.35, -0.60])  # every violation on its floor

    open_ = rungs.generate_rungs(straight_scene(left=6.5, right=7.0), pool_for(straight_scene()), evaluator="identity")
    assert open_.human_margin["lateral"] == pytest.approx(6.5 - HALF_WIDTH)
    targets = [r.target_margin for r in by_design(open_, "lateral")]
    np.testing.assert_allclose(targets, [0.80, -0.40, -0.80, -1.40])  # near-miss and violations capped

    mid = rungs.lateral_targets(2.0)
    np.testing.assert_allclose(mid, [0.6, -0.2, -0.5, -1.0])  # between floors and caps: alpha * m_h


# ------------------------------------------------------------------------------------ the solver
@pytest.fixture(scope="module")
def curb_sim():
    scene = straight_scene(left=1.8)
    return scene, rungs.generate_rungs(scene, pool_for(scene), evaluator="sim", designs=("lateral",))


def test_lateral_rungs_reach_their_targets_on_the_rollout(curb_sim):
    scene, result = curb_sim
    lat = by_design(result, "lateral")
    assert [r.masked for r in lat] == [False] * 4
    for r in lat:
        assert r.achieved_margin <= r.target_margin + 1e-12  # the emitted side of the bracket reaches it
        assert r.target_margin - r.achieved_margin < TOL
    deltas = [r.delta for r in lat]
    assert all(d < 0 for d in deltas) and np.all(np.diff(deltas) < 0)  # graded steps toward the curb
    # re-measure independently: simulate the emitted rungs and measure the margin again
    states = sim.simulate(np.stack([r.trajectory for r in lat]), scene.ego.velocity, scene.ego.acceleration)
    again = rungs.lateral_margin(rungs.Evaluated(states[..., :3], rungs.ALL_STEPS), drivable_area(scene))
    np.testing.assert_allclose(again, [r.achieved_margin for r in lat], atol=1e-9)
    assert np.all(np.array([r.trajectory[-1, 1] for r in lat]) > 0.3)  # toward the left curb (+y)


def test_lateral_near_miss_passes_dac_and_violations_fail_it(curb_sim):
    scene, result = curb_sim
    labels = rungs.label_rungs(scene, result.rungs)  # one labeling.label call for the scene's rungs
    dac = np.asarray(labels.DAC)
    assert dac.tolist() == [1.0, 0.0, 0.0, 0.0]


def test_bisection_is_batched_across_targets(curb_sim):
    _, result = curb_sim
    cfg = rungs.RungConfig()
    assert result.evaluator_calls == 1 + cfg.n_bisect  # one grid call, then one call per iteration
    assert result.simulations == cfg.n_grid + 4 * cfg.n_bisect


@pytest.fixture(scope="module")
def lead_sim():
    # A slow human (4 m/s): the ramp spreads the advance over the horizon, which the tracker follows.
    # (At 10 m/s the ramp completes within 1 s, inside the tracker's 1 s speed lookahead, and the
    # rollout erases most of the advance: see test_sim_erases_a_fast_longitudinal_advance.)
    scene = straight_scene(lead_gap=1.5, right=1.8, speed=4.0)
    return scene, rungs.generate_rungs(scene, pool_for(scene, 1.5), evaluator="sim", designs=("longitudinal",))


def test_longitudinal_rungs_reach_their_gaps(lead_sim):
    _, result = lead_sim
    lon = by_design(result, "longitudinal")
    assert result.lead_id == "lead"
    assert result.human_margin["longitudinal"] == pytest.approx(1.5, abs=1e-9)
    assert [r.masked for r in lon] == [False] * 4
    for r, target in zip(lon, (0.5, -0.2, -0.6, -1.0), strict=True):
        assert r.target_margin == target
        assert target - TOL < r.achieved_margin <= target + 1e-12
    assert np.all(np.diff([r.delta for r in lon]) > 0)
    # the path is held: lateral positions stay on the straight human path
    assert max(abs(r.trajectory[:, 1]).max() for r in lon) < 1e-9


def test_longitudinal_labels_flip_as_intended(lead_sim):
    scene, result = lead_sim
    labels = rungs.label_rungs(scene, result.rungs)
    assert np.asarray(labels.NC).tolist() == [1.0, 0.0, 0.0, 0.0]  # near-miss clear, contacts at fault
    # same-speed lead 0.5 m ahead: no closing speed, so TTC holds for the near-miss and fails on contact
    assert np.asarray(labels.TTC).tolist() == [1.0, 0.0, 0.0, 0.0]
    assert np.asarray(labels.DAC).tolist() == [1.0] * 4  # the path is held: DAC unchanged


def test_sim_erases_a_fast_longitudinal_advance():
    # 10 m/s, same-speed lead 4 m ahead: on the waypoints an advance of ~5 m makes contact, but the
    # tracker (speed LQR with a 1 s lookahead) skips the ramp's first second and keeps the gap open.
    scene = straight_scene(lead_gap=4.0, right=1.8)
    by_id = rungs.generate_rungs(scene, pool_for(scene), evaluator="identity", designs=("longitudinal",))
    by_sim = rungs.generate_rungs(scene, pool_for(scene), evaluator="sim", designs=("longitudinal",))
    assert not any(r.masked for r in by_id.rungs)
    assert [r.reason for r in by_sim.rungs] == [rungs.UNREACHABLE] * 4


def test_sim_and_identity_give_different_deltas_where_tracking_matters(curb_sim):
    scene, by_sim = curb_sim
    by_id = rungs.generate_rungs(scene, pool_for(scene), evaluator="identity", designs=("lateral",))
    d_sim = np.array([r.delta for r in by_design(by_sim, "lateral")])
    d_id = np.array([r.delta for r in by_design(by_id, "lateral")])
    assert np.abs(d_sim - d_id).min() > 0.01
    # waypoint-solved rungs miss their targets once tracked: the reason the solver simulates
    trajs = np.stack([r.trajectory for r in by_design(by_id, "lateral")])
    states = sim.simulate(trajs, scene.ego.velocity, scene.ego.acceleration)
    tracked = rungs.lateral_margin(rungs.Evaluated(states[..., :3], rungs.ALL_STEPS), drivable_area(scene))
    targets = np.array([r.target_margin for r in by_design(by_id, "lateral")])
    assert np.abs(tracked - targets).max() > 0.02


# ------------------------------------------------------------------------------------ masking
def test_no_lead_vehicle_masks_the_longitudinal_design():
    scene = straight_scene()
    result = rungs.generate_rungs(scene, pool_for(scene), evaluator="identity")
    lon = by_design(result, "longitudinal")
    assert [r.reason for r in lon] == [rungs.NO_LEAD] * 4 and all(r.masked for r in lon)
    assert all(math.isnan(r.delta) and math.isnan(r.achieved_margin) for r in lon)
    assert not any(r.masked for r in by_design(result, "lateral"))


def test_headroom_below_half_a_metre_masks_every_rung():
    scene = straight_scene(lead_gap=4.0)
    human = scene.human_trajectory
    pool = rungs.fallback_pool(human, (0.9, 1.0, 1.0 + 0.4 / rungs.path_length(human[None])[0]))
    result = rungs.generate_rungs(scene, pool, evaluator="identity")
    assert result.headroom == pytest.approx(0.4)
    assert len(result.rungs) == 8 and all(r.masked and r.reason == rungs.HEADROOM for r in result.rungs)
    assert result.simulations == 0
    ok = rungs.generate_rungs(scene, rungs.fallback_pool(human, (1.0, 1.0 + 0.6 / 40.0)), evaluator="identity")
    assert ok.headroom == pytest.approx(0.6) and not all(r.masked for r in ok.rungs)


def test_targets_out_of_range_are_masked_unreachable():
    # lead 12 m ahead at the same speed; the envelope (R = 8 m) allows an 8 m advance: nothing reachable
    far = straight_scene(lead_gap=12.0)
    result = rungs.generate_rungs(far, pool_for(far), evaluator="identity", designs=("longitudinal",))
    assert result.caps["longitudinal"] == pytest.approx(8.0, abs=1e-2)
    assert [r.reason for r in by_design(result, "longitudinal")] == [rungs.UNREACHABLE] * 4
    # lateral range too short for the deep violations: the shallow rungs are still emitted
    cfg = rungs.RungConfig(lateral=rungs.LateralConfig(delta_max=0.9))
    result = rungs.generate_rungs(straight_scene(), pool_for(far), cfg, evaluator="identity", designs=("lateral",))
    reasons = [r.reason for r in by_design(result, "lateral")]
    assert reasons[:2] == ["", ""] and reasons[3] == rungs.UNREACHABLE


def test_envelope_caps_the_rung_length():
    scene = straight_scene(left=1.8)
    pool = pool_for(scene, longest=1.025)  # len(tau_h) = 40 m: R = 1 m
    result = rungs.generate_rungs(scene, pool, evaluator="identity", designs=("lateral", "longitudinal"))
    longest = rungs.path_length(pool).max()
    assert result.caps["longitudinal"] == pytest.approx(1.0, abs=1e-3)  # w(s_8) = 1: d_max = R
    trajs = np.stack([r.trajectory for r in result.emitted])
    assert np.all(rungs.path_length(trajs) <= longest + 1e-6)
    # magnitude mode is Algorithm 1's literal |d| <= min(delta_max, R)
    cfg = rungs.RungConfig(lateral=rungs.LateralConfig(envelope_cap="magnitude"))
    literal = rungs.generate_rungs(scene, pool, cfg, evaluator="identity", designs=("lateral",))
    assert literal.caps["lateral"] == pytest.approx(1.0)
    assert result.caps["lateral"] > 3.0  # an offset lengthens the path only a little


def test_human_already_past_the_target_is_masked_not_duplicated():
    scene = straight_scene(lead_gap=0.3)  # human bumper gap 0.3 m < the +0.5 near-miss target
    result = rungs.generate_rungs(scene, pool_for(scene), evaluator="identity", designs=("longitudinal",))
    lon = by_design(result, "longitudinal")
    assert lon[0].reason == rungs.AT_ZERO and not lon[1].masked


# ------------------------------------------------------------------------------------ design objects
def test_the_registry_names_every_design_its_rule_and_its_random_baseline():
    assert rungs.DESIGNS == ("lateral", "longitudinal")
    assert rungs.RANDOM_DESIGNS == ("random_lateral", "random_longitudinal")
    assert {name: d.rule for name, d in rungs.REGISTRY.items()} == {"lateral": "DAC", "longitudinal": "NC"}
    cfg = rungs.DEFAULT_RUNG_CONFIG
    for d in rungs.REGISTRY.values():
        assert rungs.design_of(d.name) is d and rungs.design_of(d.random_name) is d
        assert rungs.is_random(d.random_name) and not rungs.is_random(d.name)
        assert d.params(cfg) is getattr(cfg, d.name)  # each design reads its own config section
    with pytest.raises(rungs.RungError, match="unknown design 'diagonal'"):
        rungs.design_of("diagonal")
    with pytest.raises(rungs.RungError, match="unknown design 'diagonal'"):
        rungs.RungConfig(designs=("diagonal",))


@dataclasses.dataclass(frozen=True)
class AwayFromCurb(rungs.LateralDesign):
    """A toy third design: the lateral family pushed the other way (toward the far curb), reading the
    lateral section. Nothing else is written for it: the generator's steps take it as it is."""

    @property
    def section(self) -> str:
        return "lateral"


def test_a_third_design_is_one_object_through_the_generator_steps():
    scene = straight_scene(left=1.8, right=3.0)  # nearest curb left: n points right, sign +1 moves right
    away = AwayFromCurb("away", rule="DAC", sign=1.0, human_relative=True)
    cfg = rungs.RungConfig(evaluator="identity")
    setup = rungs.scene_setup(scene, pool_for(scene), cfg)
    evaluator = rungs.make_evaluator(scene, cfg)
    plans = rungs.plan_designs(setup, [away, rungs.LATERAL])
    solved, human_margin = rungs.solve_designs(plans, setup, evaluator)
    assert human_margin["away"] == pytest.approx(1.8 - HALF_WIDTH) == human_margin["lateral"]
    emitted = [r for r in solved["away"] if not r.masked]
    assert len(emitted) == 4 and all(r.design == "away" and r.delta > 0 for r in emitted)
    for r in emitted:
        assert r.trajectory[-1, 1] < 0  # toward the right (far) curb
        assert r.target_margin - TOL <= r.achieved_margin <= r.target_margin
    drawn = rungs.random_baseline([rungs.Draw(plans["away"], 3)], setup, evaluator)
    assert [r.design for r in drawn] == ["random_away"] * 3
    assert all(0 <= r.delta <= plans["away"].cap for r in drawn)


# ------------------------------------------------------------------------------------ random baseline
def test_random_baseline_matches_counts_and_ranges_and_is_seeded():
    scene = straight_scene(lead_gap=4.0, right=1.8)
    designs = rungs.DESIGNS + rungs.RANDOM_DESIGNS
    a = rungs.generate_rungs(scene, pool_for(scene), evaluator="identity", designs=designs)
    b = rungs.generate_rungs(scene, pool_for(scene), evaluator="identity", designs=designs)
    for base in rungs.DESIGNS:
        emitted = [r for r in by_design(a, base) if not r.masked]
        rand = by_design(a, f"random_{base}")
        assert len(rand) == len(emitted) > 0
        d = np.array([r.delta for r in rand])
        cap = a.caps[base]
        assert np.all((d <= 0) & (d >= -cap)) if base == "lateral" else np.all((d >= 0) & (d <= cap))
        assert all(math.isnan(r.target_margin) and not r.masked for r in rand)
    np.testing.assert_array_equal([r.delta for r in a.rungs], [r.delta for r in b.rungs])
    other = rungs.generate_rungs(scene, pool_for(scene), rungs.RungConfig(random_seed=1), evaluator="identity",
                                 designs=designs)
    assert [r.delta for r in by_design(other, "random_lateral")] != [r.delta for r in by_design(a, "random_lateral")]


# ------------------------------------------------------------------------------------ bad requests
def test_bad_requests_raise_rung_errors_naming_the_field():
    scene = straight_scene()
    pool = pool_for(scene)
    no_human = Scene("nohuman", "log", scene.ego, scene.agents, scene.map, None)
    with pytest.raises(rungs.RungError, match="human_trajectory"):
        rungs.generate_rungs(no_human, pool, evaluator="identity")
    with pytest.raises(rungs.RungError, match="empty pool"):
        rungs.generate_rungs(scene, np.zeros((0, 8, 3)), evaluator="identity")
    nan_pool = pool.copy()
    nan_pool[2, 3, 1] = np.nan
    with pytest.raises(rungs.RungError, match=r"pool.trajectories\[2\]"):
        rungs.generate_rungs(scene, nan_pool, evaluator="identity")
    with pytest.raises(rungs.RungError, match="unknown design"):
        rungs.generate_rungs(scene, pool, evaluator="identity", designs=("diagonal",))


def test_drivable_area_with_a_degenerate_spike_keeps_its_polygon():
    # make_valid of a roadblock whose outline runs out and back along one line (a zero-area spike) gives a
    # GeometryCollection (polygon + line); its boundary would be None. The line is dropped, margins stay exact.
    scene = straight_scene(left=1.8)
    spiked = MapPolygon("rb", MapType.ROADBLOCK, np.array(
        [[-30, -6.0], [200, -6.0], [200, 1.8], [50, 1.8], [50, 8.0], [50, 1.8], [-30, 1.8]]))
    scene = dataclasses.replace(scene, map=dataclasses.replace(scene.map, polygons=(spiked,) + scene.map.polygons[1:]))
    area = drivable_area(scene)
    assert area.area.geom_type == "Polygon" and area.boundary is not None
    np.testing.assert_allclose(area.signed_distance(np.array([[0.0, 0.0], [0.0, 2.8]])), [1.8, -1.0])
    result = rungs.generate_rungs(scene, pool_for(scene), evaluator="identity", designs=("lateral",))
    assert not any(r.masked for r in result.rungs)
