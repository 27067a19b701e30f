"""Hand-built scenes with known answers for every sub-metric and both aggregations.

Scenes are built directly in the ego frame: an eastbound route lane y in [-1.75, 1.75] (its own
roadblock) and a westbound, off-route lane y in [1.75, 5.25] (its own roadblock), centerline y = 0.
End-to-end cases go through ``labeling.label`` (simulator + metric); cases that need an exact
kinematic profile (LK run lengths, HC/EC accelerations, DDC distances) score hand-made states with
``labeling.score_states``.
"""

from __future__ import annotations

import numpy as np
import pytest

from navscore_ros.core import labeling, metric
from navscore_ros.core.scene import AgentType, MapPolygon, MapType, SceneValidationError, TrafficLight
from tests.scenes import SIM_TIMES as T
from tests.scenes import TRAJ_TIMES as T8
from tests.scenes import Car, build_scene, car, rect, straight_road
from tests.scenes import straight_trajectory as straight


def road(extra=(), route=("lane_e",), lights=()):
    return straight_road(
        MapPolygon("rb_e", MapType.ROADBLOCK, rect(-60, 200, -1.75, 1.75)),
        MapPolygon("lane_e", MapType.LANE, rect(-60, 200, -1.75, 1.75)),
        MapPolygon("rb_w", MapType.ROADBLOCK, rect(-60, 200, 1.75, 5.25)),
        MapPolygon("lane_w", MapType.LANE, rect(-60, 200, 1.75, 5.25)),
        *extra,
        route=route, centerline_x=np.arange(-60, 200, 1.0), lights=lights,
    )


def vehicle(x, y=0.0, **motion) -> Car:
    return car(x, y, length=4.8, width=2.0, height=1.5, **motion)


def cone(x, y=0.0) -> Car:
    return car(x, y, length=0.5, width=0.5, height=1.5, kind=AgentType.TRAFFIC_CONE)


def scene(speed=10.0, acc=0.0, agents=(), map_=None, human=None, history=True, token="hand"):
    return build_scene(token, speed=speed, acc=acc, agents=agents, map=map_ or road(), human=human, history=history,
                       log_name="hand")


def ref_straight(speed):
    return np.stack([speed * T, np.zeros(41), np.zeros(41)], -1)


def states_from(x, y, v, a=0.0, heading=None):
    """Hand-made simulated states (41, 11) with the given x(t), y(t), speed and acceleration."""
    s = np.zeros((41, 11))
    s[:, 0], s[:, 1] = x, y
    s[:, 2] = 0.0 if heading is None else heading
    s[:, 3] = v
    s[:, 5] = a
    return s


def test_head_on_collision_is_at_fault():
    sc = scene(agents=[vehicle(40.0, heading=np.pi, vx=-10.0)])
    lab = labeling.label(sc, straight(10.0)[None], reference=ref_straight(10.0))
    assert lab.NC[0] == 0.0 and lab.TTC[0] == 0.0 and lab.epdms[0] == 0.0


def test_touching_a_cone_gives_half():
    sc = scene(agents=[cone(25.0, -0.9)])
    lab = labeling.label(sc, np.stack([straight(10.0), straight(1.0)]), reference=ref_straight(10.0))
    assert lab.NC[0] == 0.5
    assert lab.NC[1] == 1.0  # the slow plan stops short of the cone
    # the multiplier halves the score: NC * (5 EP + 5 TTC + 2 LK + 2 HC) / 14 with TTC 0 (cone ahead)
    assert lab.epdms[0] == pytest.approx(0.5 * (5 * lab.EP[0] + 0 + 2 + 2) / 14)


def test_rear_ended_while_stopped_is_not_at_fault():
    follower = vehicle(-12.0, vx=5.0)
    sc = scene(speed=0.0, agents=[follower], history=False)
    lab = labeling.label(sc, np.zeros((1, 8, 3)), reference=np.zeros((41, 3)))
    assert lab.NC[0] == 1.0
    # the same contact while the ego drives ahead of a faster follower: active rear, also not at fault
    fast = vehicle(-12.0, vx=9.0)
    sc2 = scene(speed=2.0, agents=[fast], history=False)
    lab2 = labeling.label(sc2, straight(2.0)[None], reference=ref_straight(2.0))
    assert lab2.NC[0] == 1.0


def test_one_corner_off_the_road_fails_dac():
    # only the route roadblock is drivable here: drifting right puts the right corners beyond y = -1.75
    sc = scene(map_=road())
    drift = straight(10.0)
    drift[:, 1] = -0.8 * (T8 / 4.0)  # ~0.8 m right: right corners at about -1.95 m
    lab = labeling.label(sc, np.stack([straight(10.0), drift]), reference=ref_straight(10.0))
    assert lab.DAC.tolist() == [1.0, 0.0]


def test_driving_direction_thresholds():
    # ego in the oncoming (off-route) lane at y = 3.5
    sc = scene(speed=3.0, history=False)
    for speed, expected in ((1.5, 1.0), (3.0, 0.5), (6.5, 0.0)):
        st = states_from(speed * T, 3.5, speed)
        lab = labeling.score_states(sc, st[None], reference_states=None)
        assert lab.DDC[0] == expected, (speed, lab.DDC[0])


def test_crossing_a_red_light():
    extra = (MapPolygon("isec", MapType.INTERSECTION, rect(30, 45, -10, 10)),
             MapPolygon("lc", MapType.LANE_CONNECTOR, rect(30, 45, -1.75, 1.75)))
    red = TrafficLight("lc", np.ones(41, bool))
    m = road(extra=extra, route=("lane_e", "lc"), lights=(red,))
    lab = labeling.label(scene(map_=m), np.stack([straight(10.0), straight(1.0)]), reference=ref_straight(10.0))
    assert lab.TLC.tolist() == [0.0, 1.0]
    # the same light off the route is ignored
    m2 = road(extra=extra, route=("lane_e",), lights=(red,))
    assert labeling.label(scene(map_=m2, token="h2"), straight(10.0)[None], reference=ref_straight(10.0)).TLC[0] == 1.0


def test_stopped_car_five_metres_ahead_fails_ttc():
    # front bumper at 4.049 m; the stopped car's rear bumper 5 m ahead of it
    lead = vehicle(4.049 + 5.0 + 2.4)
    sc = scene(agents=[lead])
    st = states_from(np.zeros(41), 0.0, 0.0)  # parked: a stopped ego skips TTC
    lab_stop = labeling.score_states(sc, st[None], reference_states=None)
    assert lab_stop.TTC[0] == 1.0 and lab_stop.NC[0] == 1.0
    moving = states_from(10.0 * np.minimum(T, 0.05), 0.0, np.where(T < 0.05, 10.0, 0.0))  # 10 m/s at t0 only
    lab = labeling.score_states(sc, moving[None], reference_states=None)
    assert lab.TTC[0] == 0.0 and lab.NC[0] == 1.0  # 0.9 s * 10 m/s reaches the car; no contact


@pytest.mark.parametrize("seconds, expected", [(2.5, 0.0), (1.5, 1.0)])
def test_lane_keeping_offset_duration(seconds, expected):
    y = np.where((T >= 1.0) & (T < 1.0 + seconds - 1e-9), 0.6, 0.0)
    st = states_from(10 * T, y, 10.0)
    lab = labeling.score_states(scene(), st[None], reference_states=None)
    assert lab.LK[0] == expected


def test_lane_keeping_skips_intersection_steps():
    m = road(extra=(MapPolygon("isec", MapType.INTERSECTION, rect(15, 30, -10, 10)),))
    y = np.where((T >= 0.5) & (T < 3.0), 0.6, 0.0)  # 2.5 s off, 1.5 s of it inside the intersection
    st = states_from(10 * T, y, 10.0)
    assert labeling.score_states(scene(map_=m), st[None], reference_states=None).LK[0] == 1.0


def test_history_comfort_harsh_stop():
    gentle = states_from(10 * T - 0.5 * T * T, 0.0, 10 - T, a=-1.0)
    harsh = states_from(np.maximum(10 * T - 2.5 * T * T, 0), 0.0, np.maximum(10 - 5 * T, 0), a=-5.0)
    lab = labeling.score_states(scene(), np.stack([gentle, harsh]), reference_states=None)
    assert lab.HC.tolist() == [1.0, 0.0]
    # without a history HC is 1, as in NAVSIM's human-filter and PDM-Closed runs
    assert labeling.score_states(scene(history=False), harsh[None], reference_states=None).HC[0] == 1.0


def test_extended_comfort_with_and_without_previous_frame():
    sc = scene()
    st = states_from(10 * T, 0.0, 10.0)
    none = labeling.score_states(sc, st[None], reference_states=None)
    assert np.isnan(none.EC[0])
    assert none.epdms[0] == pytest.approx((5 + 5 + 2 + 2) / 14)
    prev_same = states_from(10 * (T - 0.5), 0.0, 10.0)
    same = labeling.score_states(sc, st[None], reference_states=None, previous_states=prev_same)
    assert same.EC[0] == 1.0 and same.epdms[0] == pytest.approx(1.0)
    prev_brake = states_from(10 * (T - 0.5), 0.0, 10.0, a=np.where(T > 1.0, -3.0, 0.0))
    diff = labeling.score_states(sc, st[None], reference_states=None, previous_states=prev_brake)
    assert diff.EC[0] == 0.0 and diff.epdms[0] == pytest.approx((5 + 5 + 2 + 2) / 16)
    assert diff.unfiltered["EC"][0] == 0.0  # EC is never filtered


def test_ego_progress_five_metre_rule_and_reference():
    sc = scene(speed=1.0, history=False)
    slow, half = states_from(1.0 * T, 0.0, 1.0), states_from(0.5 * T, 0.0, 0.5)
    short_ref = states_from(1.0 * T, 0.0, 1.0)  # 4 m: below the 5 m rule -> EP 1 for everyone
    lab = labeling.score_states(sc, np.stack([slow, half]), reference_states=short_ref)
    assert lab.EP.tolist() == [1.0, 1.0]
    long_ref = states_from(3.0 * T, 0.0, 3.0)  # 12 m
    lab = labeling.score_states(sc, np.stack([slow, half]), reference_states=long_ref)
    assert lab.EP == pytest.approx([4.0 / 12.0, 2.0 / 12.0])
    # a masked reference (off the road) does not count: each candidate then normalises by itself
    off_ref = states_from(3.0 * T, -20.0, 3.0)
    assert labeling.score_states(sc, np.stack([slow, half]), reference_states=off_ref).EP.tolist() == [1.0, 1.0]


def test_ep_is_normalised_per_candidate_not_per_pool():
    """The EP trap: labeling a pool must give each candidate the EP it gets when labeled alone."""
    sc = scene()
    pool = np.stack([straight(4.0), straight(10.0), straight(16.0)])
    ref = ref_straight(4.0)
    together = labeling.label(sc, pool, reference=ref)
    alone = np.array([labeling.label(sc, p[None], reference=ref).EP[0] for p in pool])
    assert together.EP == pytest.approx(alone, abs=1e-12)
    assert together.EP[0] == pytest.approx(1.0)  # the slow plan is not penalised by its faster siblings
    batch = metric.pdm_closed_scores(metric.build_scene_maps(sc), together.states)  # PDM-Closed's batch-wide variant does penalise it
    assert batch[0] < batch[2]


def test_human_filter_flips_a_column_post_and_pre_fix():
    off_road_human = straight(10.0)
    off_road_human[:, 1] = -3.0 * (T8 / 4.0)
    sc = scene(human=off_road_human)
    drift = straight(10.0)
    drift[:, 1] = -3.0 * (T8 / 4.0)
    post = labeling.label(sc, drift[None], reference=ref_straight(10.0))
    assert post.human["DAC"] == 0.0 and post.unfiltered["DAC"][0] == 0.0
    assert post.DAC[0] == 1.0 and post.filtered_by_human[0, metric.HUMAN_FILTERED.index("DAC")]
    assert post.epdms[0] > 0.0 and post.unfiltered["EPDMS"][0] == 0.0
    pre = labeling.label(sc, drift[None], reference=ref_straight(10.0),
                         config=metric.EPDMSConfig(filter_recomputes_score=False))
    assert pre.DAC[0] == 1.0 and pre.epdms[0] == 0.0
    assert pre.metric_version == "epdms-navsim-v2.2-prefix" and post.metric_version == "epdms-navsim-v2.2-postfix"
    off = labeling.label(sc, drift[None], reference=ref_straight(10.0), config=metric.EPDMSConfig(human_filter=False))
    assert off.DAC[0] == 0.0 and off.human is None and "+no-human-filter" in off.metric_version


def test_initial_overlap_removal_option():
    cone_at_t0 = cone(3.0)
    sc = scene(agents=[cone_at_t0])
    st = states_from(10 * T, 0.0, 10.0)
    assert labeling.score_states(sc, st[None], reference_states=None).NC[0] == 1.0  # v2 log replay drops it
    v1 = metric.EPDMSConfig(remove_initial_overlap=False)
    lab = labeling.score_states(sc, st[None], reference_states=None, config=v1)
    assert lab.NC[0] == 0.5 and lab.metric_version.endswith("+keep-t0-overlap")


def test_pdms_v1_aggregation():
    sc = scene(agents=[cone(25.0)])
    lab = labeling.label(sc, np.stack([straight(10.0), straight(2.0)]), reference=ref_straight(10.0))
    # cone: NC 0.5 -> v1 EP masked by NC*DAC; pdms = NC*DAC*(5 TTC + 5 EP_v1 + 2 C)/12
    assert lab.NC[0] == 0.5 and lab.TTC[0] == 0.0
    assert lab.pdms[0] == pytest.approx(0.5 * (0 + 5 * 1.0 + 2) / 12)
    assert lab.NC[1] == 1.0 and 0 < lab.pdms[1] < 1


def test_input_validation_names_the_candidate():
    sc = scene()
    pool = np.stack([straight(10.0)] * 3)
    pool[2, 4, 1] = np.nan
    with pytest.raises(SceneValidationError, match=r"trajectories\[2\]"):
        labeling.label(sc, pool, reference=ref_straight(10.0))
    with pytest.raises(SceneValidationError, match="shape"):
        labeling.label(sc, np.zeros((3, 7, 3)), reference=ref_straight(10.0))
    with pytest.raises(SceneValidationError, match="empty"):
        labeling.label(sc, np.zeros((0, 8, 3)), reference=ref_straight(10.0))
    with pytest.raises(SceneValidationError, match="reference"):
        labeling.label(sc, pool[:1], reference=np.zeros((40, 3)))
    with pytest.raises(SceneValidationError, match="previous"):
        labeling.label(sc, pool[:2], reference=ref_straight(10.0), previous=np.zeros((3, 41, 11)))
    with pytest.raises(ValueError, match="ep_variant"):
        metric.EPDMSConfig(ep_variant="v3")


def test_default_reference_comes_from_the_reference_planner():
    sc = scene(token="refplanner")
    lab = labeling.label(sc, straight(10.0)[None])
    assert lab.epdms.shape == (1,) and 0.0 <= lab.epdms[0] <= 1.0 and lab.states.shape == (1, 41, 11)
