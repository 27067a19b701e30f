"""The labeler's fast path (``backend="numba"``, the default) labels exactly what its numpy baseline labels.

``core.kernels`` re-implements the simulator's step loop and the metric's hot loops with the baseline's
floating-point operations, and leaves every transcendental function, matmul and order-dependent
reduction to the same numpy calls (``core.backend``). Floats differ between machines in the last bits,
so nothing here is compared with numbers stored elsewhere: both backends run in this process, on
- every NAVSIM golden case (``label`` from the raw poses, and ``score_states`` on NAVSIM's own states),
- dense pools (``oracle.dense_pool``, 4096 candidates) of scenes of every shipped bag and of random
  junction scenes (red lights, static objects, t0 overlaps; enough boxes near a red connector for
  TLC's certified path),
and every field of ``Labels`` must be bit-identical (float arrays compared as bit patterns, NaN
positions included). The kernels' building blocks are checked on adversarial inputs below.
The independent check of both against NAVSIM's semantics stays ``test_oracle_epdms.py``.
"""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np
import pytest
import shapely

from navscore_ros.core import geometry, kernels, labeling, metric, oracle, sim
from navscore_ros.core.context import SceneContext
from navscore_ros.core.data.bags import read_scenes
from navscore_ros.core.metric.areas import ego_areas
from navscore_ros.core.metric.contacts import box_contacts, first_contacts, first_of
from navscore_ros.core.scene import TrafficLight
from tests.core.test_geometry import _boundary_points, _polygons
from tests.golden import load_all

DENSE = 4096
BAG_SCENES = {"bags/sample_tiny": (0, 5), "bags/procedural_test": (0, 150), "bags/nuscenes_mini": (0, 150)}


def _bits_equal(a, b) -> bool:
    a, b = np.asarray(a), np.asarray(b)
    if a.shape != b.shape or a.dtype != b.dtype:
        return False
    if a.dtype != np.float64:
        return np.array_equal(a, b)
    nan = np.isnan(a)
    return np.array_equal(nan, np.isnan(b)) and np.array_equal(a.view(np.int64)[~nan], b.view(np.int64)[~nan])


def assert_same_labels(fast: metric.Labels, base: metric.Labels, where: str) -> None:
    """Every field of ``Labels`` bit-identical."""
    for k in (*metric.SUBSCORES, "epdms", "pdms", "pdm_score", "states", "filtered_by_human"):
        assert _bits_equal(getattr(fast, k), getattr(base, k)), f"{where}: {k}"
    assert fast.unfiltered.keys() == base.unfiltered.keys(), where
    for k in fast.unfiltered:
        assert _bits_equal(fast.unfiltered[k], base.unfiltered[k]), f"{where}: unfiltered {k}"
    assert fast.human == base.human, f"{where}: human"
    assert fast.metric_version == base.metric_version, where


def _label_both(ctx: SceneContext, pool: np.ndarray, previous: np.ndarray, where: str) -> metric.Labels:
    """Label with both backends and compare; the context's reference and human metrics (built with the
    default backend) are checked against the baseline's too."""
    maps = ctx.maps
    ref = metric.proposal_metrics(maps, ctx.reference_states[None], backend="numpy")
    for k in ("NC", "DAC", "DDC", "TLC", "TTC", "LK", "progress"):
        assert _bits_equal(getattr(ref, k), getattr(ctx.reference_metrics, k)), f"{where}: reference {k}"
    fast = labeling.label(ctx, pool, previous=previous, backend="numba")
    base = labeling.label(ctx, pool, previous=previous, backend="numpy")
    assert_same_labels(fast, base, where)
    return fast


@pytest.fixture(scope="module")
def cases(golden_dir):
    return load_all(golden_dir)


def test_golden_cases_label_identically_on_both_backends(cases):
    for case in cases:
        sc = case.scene
        fast = labeling.label(sc, case.candidates, reference=case.reference, backend="numba")
        base = labeling.label(sc, case.candidates, reference=case.reference, backend="numpy")
        assert_same_labels(fast, base, f"{case.name} (label)")
        ref_states = sim.simulate_poses(case.reference[None], sc.ego.velocity, sc.ego.acceleration, backend="numpy")
        assert _bits_equal(ref_states, sim.simulate_poses(case.reference[None], sc.ego.velocity, sc.ego.acceleration))
        states = np.stack([row["states"] for row in case.expected])
        human = None if case.human is None else case.human["states"]
        kw = {"reference_states": ref_states[0], "human_states": human, "previous_states": fast.states}
        assert_same_labels(labeling.score_states(sc, states, backend="numba", **kw),
                           labeling.score_states(sc, states, backend="numpy", **kw), f"{case.name} (NAVSIM states)")


@pytest.mark.parametrize("bag", sorted(BAG_SCENES))
def test_dense_pools_of_every_shipped_bag_label_identically(repo, bag):
    wanted = BAG_SCENES[bag]
    scenes = list(itertools.islice(read_scenes(repo / bag), max(wanted) + 1))
    for i in wanted:
        scene = scenes[i]
        pool = oracle.dense_pool(scene, DENSE, seed=i)
        previous = oracle.random_previous(np.random.default_rng(i), scene, pool[:1])[0]
        labels = _label_both(SceneContext.build(scene), pool, previous, f"{bag}[{i}]")
        assert len(np.unique(labels.epdms)) > 20, "a dense pool should spread over the scores"


def test_dense_pools_of_random_junction_scenes_label_identically():
    rng = np.random.default_rng(5)
    seen_red = seen_fail = 0
    for s in range(2):
        scene, ref = oracle.random_scene(rng, f"dense{s}", n_agents=60)
        while not scene.map.traffic_lights:  # junction scenes: on-route connectors with a light
            scene, ref = oracle.random_scene(rng, f"dense{s}", n_agents=60)
        if s == 0:  # lights red throughout: thousands of boxes near a red connector (TLC's certified path)
            red = tuple(TrafficLight(light.lane_connector_id, np.ones(41, bool)) for light in scene.map.traffic_lights)
            scene = dataclasses.replace(scene, map=dataclasses.replace(scene.map, traffic_lights=red))
        pool = oracle.dense_pool(scene, DENSE, seed=s)
        ctx = SceneContext.build(scene, reference=ref)
        # paired previous frames (EC per candidate): the pool perturbed, simulated from a nearby state
        noisy = pool + rng.normal(0.0, 0.3, pool.shape) * np.array([1.0, 1.0, 0.02])
        previous = sim.simulate(noisy, scene.ego.velocity + [0.5, 0.0], scene.ego.acceleration, backend="numpy")
        labels = _label_both(ctx, pool, previous, f"random junction {s}")
        seen_red += len(ctx.maps.red_lights)
        seen_fail += int((labels.unfiltered["TLC"] == 0).sum())
        for k in ("NC", "DAC", "DDC", "TTC", "LK", "HC", "EC"):
            assert (labels.unfiltered[k] < 1).any(), f"the dense pool should fail {k} somewhere"
    assert seen_red and 100 < seen_fail < 2 * DENSE


# ------------------------------------------------------------------------------------------ building blocks
def test_remainder_and_rounding_kernels_are_numpy_bit_for_bit():
    rng = np.random.default_rng(0)
    two_pi = 2 * np.pi
    near = np.concatenate([k * two_pi + rng.normal(0, 1e-14, 500) for k in range(-4, 5)])
    edges = np.array([np.nextafter(k * two_pi, d) for k in range(-4, 5) for d in (-np.inf, np.inf)] + [0.0, -0.0, np.pi])
    x = np.concatenate([rng.normal(0, 3, 50_000), rng.normal(0, 40, 50_000), near, edges])
    got = np.empty_like(x)
    for i, v in enumerate(x[:2000]):  # the inline helper through a scalar call
        got[i] = kernels.remainder(v, two_pi)
    assert _bits_equal(got[:2000], x[:2000] % two_pi)
    halves = (np.arange(-3000, 3000) + 0.5) / 1e8
    for values in (x, halves, np.concatenate([x * 1e-7, [2.5e-8, -2.5e-8]])):
        rounded = values.copy()
        kernels.round_decimals(rounded, 1e8)
        assert _bits_equal(rounded, np.round(values, 8))


def test_reference_poses_and_fits_bitwise_on_adversarial_headings():
    rng = np.random.default_rng(1)
    plans = rng.normal(0, 5, (3000, 8, 3))
    plans[:1000, :, 2] = rng.choice([np.pi, -np.pi, 0.0, 2 * np.pi, -3 * np.pi, np.pi / 2], (1000, 8))
    plans[1000:2000, :, 2] = np.cumsum(rng.choice([np.pi, -np.pi, np.nextafter(np.pi, 0.0)], (1000, 8)), axis=1)
    plans[2000:2100] = 0.0  # standing still
    for interval in (0.5, 0.3, 1.0):
        assert _bits_equal(sim.reference_poses(plans, interval, backend="numba"),
                           sim.reference_poses(plans, interval, backend="numpy"))
    ref = sim.reference_poses(plans)
    for got, want in zip(sim.fit_profiles(ref, backend="numba"), sim.fit_profiles(ref, backend="numpy"), strict=True):
        assert _bits_equal(got, want)
    for velocity, acceleration in (([10.0, 0.0], [0.5, 0.0]), ([0.1, 0.0], [0.0, 0.0]), ([0.0, 0.3], [-2.0, 1.0])):
        assert _bits_equal(sim.simulate(plans, velocity, acceleration, backend="numba"),
                           sim.simulate(plans, velocity, acceleration, backend="numpy"))


def test_polygon_kernels_give_shapely_strict_containment_and_intersection():
    rng = np.random.default_rng(11)
    polys = _polygons(rng)
    pset = geometry.PolygonSet.build(polys)
    pts = _boundary_points(rng, polys)
    want = np.stack([shapely.contains_xy(g, pts[:, 0], pts[:, 1]) for g in pset.geoms])
    assert np.array_equal(pset.contains(pts, "numba"), want)
    assert np.array_equal(pset.contains_any(pts, "numba"), want.any(0))
    # ego footprints around the polygons and along their edges: per-box corner codes are shapely's answers
    lo, hi = pset.bounds[:, :2].min(0) - 5, pset.bounds[:, 2:].max(0) + 5
    near_edges = pts[len(pts) - 20000:] if len(pts) > 20000 else pts
    poses = np.concatenate([np.concatenate([rng.uniform(lo, hi, (20000, 2)), near_edges]),
                            rng.uniform(-np.pi, np.pi, (20000 + len(near_edges), 1))], -1)
    boxes = sim.footprint_corners(poses)
    centers, cos, sin = sim.center_of(poses), np.cos(poses[:, 2]), np.sin(poses[:, 2])
    footprint = (boxes, centers, cos, sin, sim.PACIFICA.half_length, sim.PACIFICA.half_width)
    flat = boxes.reshape(-1, 2)
    inside = np.stack([shapely.contains_xy(g, flat[:, 0], flat[:, 1]) for g in pset.geoms]).reshape(len(pset), -1, 4)
    bits = (inside * (1 << np.arange(4))).sum(-1)  # (P, K)
    assert np.array_equal(pset.corner_codes(*footprint), bits.T)
    union = pset.corner_codes(*footprint, any_polygon=True)
    assert np.array_equal(np.bitwise_or.reduce(union, axis=1), np.bitwise_or.reduce(bits, axis=0))
    assert (bits == 15).sum() > 1000 and ((bits > 0) & (bits < 15)).sum() > 1000
    # box / polygon touching on real footprints near each polygon: decided codes are shapely's intersects
    for i in range(0, len(pset), 5):
        lo, hi = pset.bounds[i, :2] - 4, pset.bounds[i, 2:] + 4
        poses = np.concatenate([rng.uniform(lo, hi, (3000, 2)), rng.uniform(-np.pi, np.pi, (3000, 1))], -1)
        corners = sim.footprint_corners(poses)[None]  # (1, K, 4, 2)
        codes = pset.box_touch_codes(corners, np.zeros(3000, np.int64), np.arange(3000), index=i)
        truth = shapely.intersects(shapely.polygons(np.concatenate([corners[0], corners[0, :, :1]], 1)), pset.geoms[i])
        assert np.array_equal(truth[codes == 1], np.ones((codes == 1).sum(), bool))
        assert not truth[codes == 0].any()


def test_first_contacts_are_the_first_of_the_full_contact_pass():
    rng = np.random.default_rng(12)
    total = 0
    for s in range(3):
        scene, _ = oracle.random_scene(rng, f"contacts{s}", n_agents=50)
        maps = metric.build_scene_maps(scene)
        pool = oracle.dense_pool(scene, 512, seed=s)
        states = sim.simulate(pool, scene.ego.velocity, scene.ego.acceleration)
        ego = ego_areas(maps, states, "numpy")
        want = first_of(box_contacts(maps, ego), maps.config)
        got = first_contacts(maps, ego)
        for k in ("nc_b", "nc_a", "nc_t", "ttc_b", "ttc_a", "ttc_t", "ttc_obs"):
            assert np.array_equal(getattr(got, k), getattr(want, k)), k
        total += len(want.nc_b) + len(want.ttc_b)
        fast = ego_areas(maps, states, "numba")
        for k in ("corners", "centers", "speed", "multiple_lanes", "non_drivable", "oncoming", "center_in_isec",
                  "rear_in_isec", "cos", "sin", "step_motion", "extent", "table"):
            assert _bits_equal(getattr(fast, k), getattr(ego, k)), k
    assert total > 500
