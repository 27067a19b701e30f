"""The fast path's shortcuts give exactly the answers of the plain computations they replace.

Each shortcut of ``geometry`` / ``metric`` / ``sim`` (rectangle certificates for point-in-polygon, the
centerline segment grid for LK, the numpy projection for EP, the one-pass contact test for NC/TTC, the
tridiagonal curvature solve, the per-scene context) is compared here with the direct shapely / dense computation on
adversarial inputs: points exactly on boundaries, at exactly 0.5 m from the centerline, touching boxes.
The end-to-end agreement with NAVSIM and the oracle is in test_golden_epdms.py / test_oracle_epdms.py.
"""

from __future__ import annotations

import pickle

import numpy as np
import shapely

from navscore_ros.core import geometry, labeling, metric, oracle, sim
from navscore_ros.core.context import SceneContext
from navscore_ros.core.metric.areas import ego_areas
from navscore_ros.core.metric.contacts import box_contacts
from tests.core.test_geometry import points_around_line


def _scene_maps(seed: int, n_agents: int = 30):
    rng = np.random.default_rng(seed)
    scene, ref = oracle.random_scene(rng, f"fastpath{seed}", n_agents=n_agents)
    return rng, scene, ref, metric.build_scene_maps(scene)


def test_lane_keeping_distance_test_matches_shapely_dwithin():
    for seed in range(3):
        rng, scene, _, maps = _scene_maps(seed)
        xy = points_around_line(rng, scene.map.centerline, 0.5)
        got = maps.lk_grid.within(xy)
        want = shapely.dwithin(maps.centerline_geom, shapely.points(xy), 0.5)
        assert np.array_equal(got, want)


def test_progress_projection_matches_shapely_line_locate_point():
    rng, scene, _, maps = _scene_maps(4)
    line = scene.map.centerline
    xy = np.concatenate([rng.uniform(line.min(0) - 30, line.max(0) + 30, (3000, 2)), line,
                         (line[1:] + line[:-1]) / 2 + [0.0, 3.0]])
    got = maps.polyline.project(xy)
    want = shapely.line_locate_point(maps.centerline_geom, shapely.points(xy))
    np.testing.assert_allclose(got.arc_length, want, rtol=0, atol=1e-9)
    np.testing.assert_allclose(got.distance, shapely.distance(maps.centerline_geom, shapely.points(xy)), rtol=0, atol=1e-9)
    np.testing.assert_allclose(np.hypot(*(got.foot - xy).T), got.distance, rtol=0, atol=1e-9)


def _brute_force_contacts(maps, ego):
    """Every touching (proposal, track, step, offset index) by the corner-based SAT, in order."""
    config = maps.config
    valid = maps.tracks.valid
    offsets = config.contact_offsets
    k_nc = offsets.index(0)
    b, t_steps = ego.speed.shape
    rows = []
    for k, o in enumerate(offsets):
        for t in range(t_steps):
            if t + o >= t_steps:
                continue
            # NC's offset at every step; TTC's other offsets where TTC evaluates (moving ego, t <= last)
            ttc_ok = (t <= config.ttc_last_step) & (ego.speed[:, t] >= config.ttc_stopped_speed)
            allowed = np.ones(b, bool) if k == k_nc else ttc_ok
            bi, ai = np.nonzero(allowed[:, None] & valid[None, :, t + o])
            if not len(bi):
                continue
            box = ego.corners[bi, t] + (o * ego.step_motion[bi, t])[:, None, :]
            hit = geometry.boxes_intersect(box, maps.tracks.corners[ai, t + o])
            rows += [(x, y, t, k) for x, y in zip(bi[hit], ai[hit], strict=True)]
    return sorted(rows)


def test_contact_pass_matches_brute_force_separating_axis_test():
    total = 0
    for seed in range(3):
        rng, scene, _, maps = _scene_maps(10 + seed, n_agents=50)
        pool = oracle.random_pool(rng, 8, float(scene.ego.velocity[0]))
        states = sim.simulate(pool, scene.ego.velocity, scene.ego.acceleration)
        ego = ego_areas(maps, states)
        contacts = box_contacts(maps, ego)
        got = list(zip(contacts.b.tolist(), contacts.a.tolist(), contacts.t.tolist(), contacts.k.tolist(), strict=True))
        want = [tuple(int(v) for v in row) for row in _brute_force_contacts(maps, ego)]
        assert got == want  # same set, in (proposal, track, step, offset) order
        total += len(want)
    assert total > 100, "the scenes should produce contacts"


def test_tridiagonal_curvature_solve_matches_dense_solve():
    trajs = sim.random_trajectories(24, seed=3)
    trajs[:4] = 0.0  # standing still: the curvature system is only its prior
    trajs[4:8, :, :2] *= 0.01  # crawling
    ref = sim.reference_poses(trajs)
    velocity, _ = sim.fit_profiles(ref)
    const = sim._fit_constants(40, sim.SIM_DT, sim.VELOCITY_PENALTY)
    dtheta = np.diff(ref[:, :, sim.HEADING], axis=1)
    dtheta = (dtheta + np.pi) % (2 * np.pi) - np.pi
    tail = sim._reverse_cumsum(velocity * velocity)
    normal = np.minimum(tail[:, :, None], tail[:, None, :]) * const["outer_weight"] + const["curvature_prior"]
    rhs = (velocity * dtheta) @ const["F"]
    dense = np.linalg.solve(normal, rhs[..., None])[..., 0]
    fast = sim._solve_curvature_normal(tail, rhs, const["weight"], const["curvature_prior_diagonal"])
    np.testing.assert_allclose(fast, dense, rtol=1e-9, atol=1e-12)


def _same_labels(a, b) -> None:
    for k in (*metric.SUBSCORES, "epdms", "pdms", "pdm_score", "states", "filtered_by_human"):
        assert np.array_equal(getattr(a, k), getattr(b, k), equal_nan=True), k
    assert a.human == b.human and a.metric_version == b.metric_version


def test_scene_context_gives_what_a_plain_scene_gives_and_survives_pickling():
    rng, scene, ref, _ = _scene_maps(21)
    pool = oracle.random_pool(rng, 5, float(scene.ego.velocity[0]))
    previous = oracle.random_previous(rng, scene, pool)
    ctx = SceneContext.build(scene, reference=ref)
    first = labeling.label(scene, pool, reference=ref, previous=previous)
    _same_labels(first, labeling.label(ctx, pool, previous=previous))
    # one candidate labeled alone gets what it gets in the pool (rows never interact)
    alone = labeling.label(ctx, pool[2:3], previous=previous[2:3])
    for k in metric.SUBSCORES:
        assert np.array_equal(getattr(alone, k), getattr(first, k)[2:3], equal_nan=True), k
    # a pickled context (a process pool or a Ray worker receives it whole) labels the same
    revived = pickle.loads(pickle.dumps(ctx))
    assert revived.drivable.area.equals(ctx.drivable.area)
    _same_labels(first, labeling.label(revived, pool, previous=previous))
    # the context does not change when used
    before = pickle.dumps(ctx)
    labeling.label(ctx, pool)
    assert pickle.dumps(ctx) == before
    # a context built for one config refuses another
    try:
        labeling.label(ctx, pool, config=metric.EPDMSConfig(ep_variant="v1"))
    except ValueError as exc:
        assert "built for metric epdms-navsim-v2.2-postfix" in str(exc)
    else:
        raise AssertionError("a context must not be reused under another config")
