"""Tests of the PDM-Closed style reference planner and its on-disk cache (navscore_ros.core.reference)."""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np
import pytest
import shapely
from scipy.spatial import cKDTree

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


# ------------------------------------------------------------------ the corridor test's exact shortcuts
def _curvy_corridor(seed: int) -> tuple:
    """A random curvy route (a tight bend for every third seed) with its three proposal paths, and a dense
    random obstacle field around it: static and moving, 0.5 .. 14 m long, and a red light for odd seeds."""
    rng = np.random.default_rng(seed)
    s = np.arange(0.0, 260.0, 2.0)
    kappa = rng.uniform(-0.03, 0.03) + rng.uniform(-0.05, 0.05) * np.sin(s / rng.uniform(10, 60))
    kappa = kappa + (np.abs(s - 60) < 15) * (0.2 if seed % 3 == 0 else 0.0)  # a tight bend
    heading = np.concatenate([[0.0], np.cumsum(kappa[:-1] * 2.0)]) + rng.uniform(-0.3, 0.3)
    line = np.stack([np.cumsum(2.0 * np.cos(heading)), np.cumsum(2.0 * np.sin(heading))], -1)
    line -= line[30]  # the ego 60 m along it
    base = ref_planner._base_path(line, 180.0)
    paths = [ref_planner._offset_path(base, off) for off in ref_planner.LATERAL_OFFSETS]
    m = 80
    center = line[rng.integers(20, 125, m)] + rng.normal(0, 3.0, (m, 2))  # mostly around the 180 m ahead
    velocity = np.where(rng.random((m, 1)) < 0.5, 0.0, rng.normal(0, 6, (m, 2)))
    times = ref_planner._update_times()
    x, y = line[40]
    light = shapely.Polygon(rect(x - 2.0, x + 2.0, y - 2.0, y + 2.0)) if seed % 2 else None  # on the route
    obs = ref_planner._Obstacles(center[None] + times[:, None, None] * velocity[None], rng.uniform(-np.pi, np.pi, m),
                                 rng.uniform(0.25, 7.0, m), rng.uniform(0.25, 1.6, m), velocity,
                                 [] if light is None else [light])
    return base, paths, obs


def _plain_occupancy(paths, obs, half_width: float) -> tuple[np.ndarray, np.ndarray]:
    """The corridor test without shortcuts: every centre asked of every path, every sample of its window
    tested at every lateral point."""
    reach = np.hypot(obs.half_length, obs.half_width) + half_width
    w = int(np.ceil(reach.max() / ref_planner.PATH_STEP)) + 1
    lateral = np.linspace(-half_width, half_width, ref_planner.CORRIDOR_SAMPLES)
    occupied = np.zeros((len(paths),) + obs.centers.shape[:1] + (len(paths[0].s),), bool)
    lead = np.full(occupied.shape, np.inf)
    for j, path in enumerate(paths):
        c, s = np.cos(path.heading), np.sin(path.heading)
        pts = path.xy[:, None, :] + lateral[None, :, None] * np.stack([-s, c], -1)[:, None, :]  # (K, L, 2)
        dist, nearest = cKDTree(path.xy).query(obs.centers)
        for t, a in zip(*np.nonzero(dist <= (reach + ref_planner.PATH_STEP)[None]), strict=True):
            ks = np.clip(nearest[t, a] + np.arange(-w, w + 1), 0, len(path.s) - 1)
            rel = pts[ks] - obs.centers[t, a]
            ca, sa = np.cos(obs.heading[a]), np.sin(obs.heading[a])
            inside = ((np.abs(rel[..., 0] * ca + rel[..., 1] * sa) <= obs.half_length[a])
                      & (np.abs(rel[..., 1] * ca - rel[..., 0] * sa) <= obs.half_width[a])).any(-1)
            for k in ks[inside]:
                occupied[j, t, k] = True
                lead[j, t, k] = min(lead[j, t, k], (obs.velocity[a] * np.array([c[k], s[k]])).sum())
        for light in obs.red_lights:
            hit = shapely.contains_xy(light, pts[..., 0], pts[..., 1]).any(-1)
            occupied[j] |= hit[None]
            lead[j] = np.where(hit[None], np.minimum(lead[j], 0.0), lead[j])
    return occupied, lead


@pytest.mark.parametrize("seed", range(6))
def test_near_pairs_are_those_of_a_full_kd_query(seed):
    """The two shortcuts of ``_near_pairs`` (a static centre asked once; a centre far from the base path near
    no path) change nothing: the pairs and nearest samples of a KD query of every centre against every path."""
    base, paths, obs = _curvy_corridor(seed)
    half_width = sim.PACIFICA.half_width
    limit = np.hypot(obs.half_length, obs.half_width) + half_width + ref_planner.PATH_STEP
    got = ref_planner._near_pairs(base, paths, obs, half_width)
    want = []
    for j, path in enumerate(paths):
        dist, nearest = cKDTree(path.xy).query(obs.centers)
        t, a = np.nonzero(dist <= limit[None])
        want.append((np.full(len(t), j), t, a, nearest[t, a]))
    for g, w in zip(got, (np.concatenate(c) for c in zip(*want, strict=True)), strict=True):
        np.testing.assert_array_equal(g, w)
    assert len(got[0]) > 200


@pytest.mark.parametrize("seed", range(6))
def test_corridor_occupancy_is_the_plain_corridor_test(seed):
    """``_occupancy`` (three paths at once, each obstacle's window reduced to the samples within its reach)
    gives the plain per-path test's occupancy and lead speeds, bit for bit."""
    base, paths, obs = _curvy_corridor(seed)
    occupied, lead = ref_planner._occupancy(base, paths, obs, sim.PACIFICA.half_width)
    plain_occupied, plain_lead = _plain_occupancy(paths, obs, sim.PACIFICA.half_width)
    np.testing.assert_array_equal(occupied, plain_occupied)
    assert lead.tobytes() == plain_lead.tobytes()
    assert occupied.any()


@pytest.mark.parametrize("seed", range(3))
def test_numba_backend_gives_the_numpy_bits(seed):
    """The kernels of the corridor occupancy and the IDM unroll (backend "numba") return the numpy
    baseline's bits, on the random corridors and on a road with a lead and a red light."""
    base, paths, obs = _curvy_corridor(seed)
    half_width = sim.PACIFICA.half_width
    got = ref_planner._occupancy(base, paths, obs, half_width, "numba")
    want = ref_planner._occupancy(base, paths, obs, half_width, "numpy")
    assert all(g.tobytes() == w.tobytes() for g, w in zip(got, want, strict=True))
    targets = np.array(ref_planner.SPEED_FRACTIONS) * 12.0
    for v0 in (0.0, 6.0, 14.0):
        progress = [ref_planner._idm_unroll(paths, *want, v0, targets, backend) for backend in ("numba", "numpy")]
        assert progress[0].tobytes() == progress[1].tobytes()
    scene = road_scene(f"backends-{seed}", speed=4.0 * seed + 2.0, agents=[car(15.0 + 10.0 * seed, vx=2.0 * seed)],
                       light_red=seed == 1)
    plans = [ref_planner.plan_reference(scene, backend=backend) for backend in ("numba", "numpy")]
    assert plans[0].proposals.tobytes() == plans[1].proposals.tobytes()
    assert plans[0].scores.tobytes() == plans[1].scores.tobytes()
