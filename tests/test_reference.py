"""Tests of the PDM-Closed style reference planner and its on-disk cache (navscore_ros.core.reference)."""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np
import pytest

from navscore_ros.core import labeling, sim
from navscore_ros.core import reference as ref_planner
from navscore_ros.core.context import SceneContext
from navscore_ros.core.metric import EPDMSConfig, build_scene_maps, proposal_metrics
from navscore_ros.core.scene import SIM_STEPS, MapPolygon, MapType, Scene, TrafficLight
from tests.scenes import Car, build_scene, car, rect, straight_road

FRONT = sim.PACIFICA.front_length


def road_scene(token: str, speed: float, *, speed_limit: float = 12.0, agents: Iterable[Car] = (),
               light_red: bool | None = None) -> Scene:
    """A straight eastbound route lane y in [-1.75, 1.75] (x -50..200) in a roadblock that also holds a
    westbound lane y in [1.75, 5.25]. With ``light_red`` set, the route is cut at x = 20..40 by a lane
    connector with a traffic light, inside an INTERSECTION polygon."""
    polys = [MapPolygon("rb", MapType.ROADBLOCK, rect(-50, 200, -1.75, 5.25)),
             MapPolygon("west", MapType.LANE, rect(-50, 200, 1.75, 5.25), speed_limit=speed_limit)]
    route = {"east"}
    lights = ()
    if light_red is None:
        polys.append(MapPolygon("east", MapType.LANE, rect(-50, 200, -1.75, 1.75), speed_limit=speed_limit))
    else:
        polys += [MapPolygon("east", MapType.LANE, rect(-50, 20, -1.75, 1.75), speed_limit=speed_limit),
                  MapPolygon("lc", MapType.LANE_CONNECTOR, rect(20, 40, -1.75, 1.75)),
                  MapPolygon("east2", MapType.LANE, rect(40, 200, -1.75, 1.75), speed_limit=speed_limit),
                  MapPolygon("isec", MapType.INTERSECTION, rect(20, 40, -1.75, 5.25))]
        route = {"east", "lc", "east2"}
        lights = (TrafficLight("lc", np.full(SIM_STEPS, light_red)),)
    road = straight_road(*polys, route=route, centerline_x=np.linspace(-50, 200, 251), lights=lights)
    return build_scene(token, speed=speed, map=road, agents=agents, history=False)


@pytest.fixture(autouse=True)
def no_disk_cache(monkeypatch):
    monkeypatch.delenv("NAVSCORE_CACHE", raising=False)


@pytest.fixture
def plans(monkeypatch) -> list:
    """Counts the reference plans computed (``plan_reference`` calls)."""
    calls = []
    real = ref_planner.plan_reference

    def counting(scene, maps=None):
        calls.append(scene.token)
        return real(scene, maps)

    monkeypatch.setattr(ref_planner, "plan_reference", counting)
    return calls


def test_empty_straight_road_follows_centerline_at_speed_limit():
    scene = road_scene("empty", speed=12.0, speed_limit=12.0)
    plan = ref_planner.plan_reference(scene)
    traj = ref_planner.reference_trajectory(scene)
    assert traj.shape == (41, 3) and np.all(np.isfinite(traj))
    np.testing.assert_array_equal(traj, plan.trajectory)
    assert plan.speed_limit == 12.0
    assert plan.best == len(ref_planner.SPEED_FRACTIONS) - 1  # centerline path, full speed limit
    np.testing.assert_allclose(traj[:, 1:], 0.0, atol=1e-9)  # on the centerline, heading along it
    np.testing.assert_allclose(np.diff(traj[:, 0]), 12.0 * 0.1, atol=1e-9)  # at the speed limit
    assert plan.proposals.shape == (15, 41, 3) and plan.states.shape == (15, 41, 11)
    # the +-1 m proposals are parallel offsets of the centerline
    np.testing.assert_allclose(plan.proposals[5:10, :, 1], 1.0, atol=1e-9)
    np.testing.assert_allclose(plan.proposals[10:, :, 1], -1.0, atol=1e-9)


def test_speed_limit_fallback_and_slower_ego_accelerates():
    scene = road_scene("fallback", speed=5.0, speed_limit=float("nan"))
    plan = ref_planner.plan_reference(scene)
    assert plan.speed_limit == ref_planner.FALLBACK_SPEED_LIMIT
    speeds = np.diff(plan.trajectory[:, 0]) / 0.1
    assert speeds[0] == pytest.approx(5.0)
    assert np.all(np.diff(speeds) >= -1e-9) and speeds[-1] > 5.0 + 1.0  # IDM accelerates towards the target


def test_stops_behind_a_stopped_lead():
    lead_x = 30.0
    scene = road_scene("lead", speed=10.0, agents=[car(lead_x)])
    traj = ref_planner.reference_trajectory(scene)
    lead_rear = lead_x - 4.5 / 2
    assert traj[-1, 0] + FRONT < lead_rear  # front bumper stays behind the lead
    assert traj[-1, 0] + FRONT > lead_rear - 8.0  # ... but closes in on it
    speeds = np.diff(traj[:, 0]) / 0.1
    assert speeds[-1] < 2.0 and np.all(np.diff(speeds[10:]) <= 1e-9)  # braking down to a crawl
    # every centerline policy, the full-speed one included, stays behind the lead's rear
    plan = ref_planner.plan_reference(scene)
    assert np.all(plan.proposals[:5, -1, 0] + FRONT < lead_rear)
    # the same car in the other lane does not stop the reference
    free = ref_planner.reference_trajectory(road_scene("lead-other-lane", speed=10.0, agents=[car(lead_x, 3.5)]))
    assert free[-1, 0] > 35.0


def test_follows_a_moving_lead_without_stopping():
    scene = road_scene("moving-lead", speed=10.0, agents=[car(25.0, vx=8.0)])
    traj = ref_planner.reference_trajectory(scene)
    assert traj[-1, 0] > 25.0  # keeps moving behind it
    assert traj[-1, 0] + FRONT < 25.0 + 8.0 * 4.0 - 2.25  # and stays behind its rear


def test_stops_before_a_red_light_and_passes_a_green_one():
    red = ref_planner.reference_trajectory(road_scene("red", speed=8.0, light_red=True))
    assert red[-1, 0] + FRONT <= 20.0 + 0.5  # front bumper before the red connector (x = 20)
    assert red[-1, 0] + FRONT > 12.0
    green = ref_planner.reference_trajectory(road_scene("green", speed=8.0, light_red=False))
    assert green[-1, 0] + FRONT > 30.0


def test_object_overlapping_ego_at_t0_is_ignored():
    # a box on top of the ego at t0 is dropped (as NAVSIM's log replay does): the reference drives on
    traj = ref_planner.reference_trajectory(road_scene("overlap", speed=10.0, agents=[car(2.0)]))
    assert traj[-1, 0] > 35.0


def test_checksum_covers_what_the_planner_reads_and_no_memory_cache(plans):
    scene = road_scene("cache", speed=10.0, agents=[car(40.0)])
    first = ref_planner.reference_trajectory(scene)
    assert not first.flags.writeable
    again = ref_planner.reference_trajectory(scene)
    assert len(plans) == 2 and again is not first  # no hidden in-memory cache: a SceneContext holds it
    np.testing.assert_array_equal(again, first)
    # an equal scene built anew has the same checksum; a changed one (the lead moved) another
    assert ref_planner.scene_checksum(road_scene("cache", speed=10.0, agents=[car(40.0)])) == \
        ref_planner.scene_checksum(scene)
    moved = road_scene("cache", speed=10.0, agents=[car(25.0)])
    assert ref_planner.scene_checksum(moved) != ref_planner.scene_checksum(scene)
    assert not np.allclose(ref_planner.reference_trajectory(moved), first)
    # ego speed and the speed limit are inputs too
    assert ref_planner.scene_checksum(road_scene("cache", 9.0, agents=[car(40.0)])) != ref_planner.scene_checksum(scene)
    assert ref_planner.scene_checksum(road_scene("cache", 10.0, speed_limit=11.0, agents=[car(40.0)])) != \
        ref_planner.scene_checksum(scene)


def test_disk_cache_roundtrip_version_mismatch_and_corruption(tmp_path, monkeypatch, plans):
    scene = road_scene("disk", speed=10.0)
    traj = ref_planner.reference_trajectory(scene, cache_dir=tmp_path)
    path = tmp_path / "reference" / f"{ref_planner.scene_checksum(scene)}.npz"
    assert path.is_file() and len(plans) == 1
    with np.load(path) as data:
        assert str(data["version"]) == f"{ref_planner.REFERENCE_VERSION}+epdms-navsim-v2.2-postfix"
        assert str(data["checksum"]) == ref_planner.scene_checksum(scene)
        np.testing.assert_array_equal(data["trajectory"], traj)
    # another process reads it back through the environment variable, computing nothing
    monkeypatch.setenv("NAVSCORE_CACHE", str(tmp_path))
    np.testing.assert_array_equal(ref_planner.reference_trajectory(scene), traj)
    assert len(plans) == 1
    # another metric version keys another entry: the file is recomputed and rewritten
    v1 = build_scene_maps(scene, EPDMSConfig(ep_variant="v1"))
    ref_planner.reference_trajectory(scene, v1)
    assert len(plans) == 2
    with np.load(path) as data:
        assert str(data["version"]).endswith("+ep-v1")
    np.testing.assert_array_equal(ref_planner.reference_trajectory(scene), traj)
    assert len(plans) == 3
    # a corrupt file is recomputed
    path.write_bytes(b"not an npz")
    np.testing.assert_array_equal(ref_planner.reference_trajectory(scene), traj)
    assert len(plans) == 4 and path.stat().st_size > 100


def test_scene_context_computes_the_reference_once(plans):
    scene = road_scene("context", speed=10.0, agents=[car(40.0)])
    ctx = SceneContext.build(scene)
    assert len(plans) == 1
    np.testing.assert_array_equal(ctx.reference, ref_planner.reference_trajectory(scene))
    pool = np.stack([ctx.reference[5::5]] * 3)
    labeling.label(ctx, pool)
    labeling.label(ctx, pool[:1])
    assert len(plans) == 2  # the explicit call above; labeling through the context plans nothing


def test_reference_is_safe_on_every_golden_scene(golden_dir):
    """On NAVSIM's hand-made scenes (stopped lead, cone, red lights, rear-ender, ...) the kept proposal
    passes every multiplier and TTC, and it is the best-scored of the 15."""
    from tests.golden import load_all

    for case in load_all(golden_dir):
        plan = ref_planner.plan_reference(case.scene)
        assert plan.scores[plan.best] == plan.scores.max()
        m = proposal_metrics(build_scene_maps(case.scene), plan.states[plan.best][None])
        for name in ("NC", "DAC", "DDC", "TLC", "TTC"):
            assert getattr(m, name)[0] == 1.0, (case.name, name)
        np.testing.assert_array_equal(ref_planner.reference_trajectory(case.scene), plan.trajectory)
