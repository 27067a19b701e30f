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
from navscore_ros.core.scene import AgentTracks, EgoStatus, MapLayers, MapPolygon, MapType, Scene


def _polygons(rng: np.random.Generator) -> list[MapPolygon]:
    polys = []
    for i in range(36):
        w, h = rng.uniform(0.5, 200.0), rng.uniform(0.5, 10.0)
        kind = i % 4
        if kind == 0:  # rectangle
            pts = np.array([[0, 0], [w, 0], [w, h], [0, h]], float)
        elif kind == 1:  # trapezoid: no inner rectangle certificate
            pts = np.array([[0, 0], [w, 0], [0.7 * w, h], [0.2 * w, h]], float)
        elif kind == 2:  # non-convex
            pts = np.array([[0, 0], [w, 0], [w, h], [w / 2, h / 3], [0, h]], float)
        else:  # integer axis-aligned rectangle: boundary points are exactly representable
            pts = np.round(np.array([[0, 0], [w, 0], [w, h], [0, h]], float))
        if kind != 3:
            rot = rng.uniform(-np.pi, np.pi)
            c, s = np.cos(rot), np.sin(rot)
            pts = pts @ np.array([[c, -s], [s, c]]).T + rng.uniform(-100, 100, 2)
        holes = ()
        if i % 9 == 0:  # a hole in the middle of a rectangle
            mid = pts.mean(0)
            holes = (mid + 0.2 * (pts - mid),)
        polys.append(MapPolygon(f"p{i}", MapType.LANE, pts, holes))
    return polys


def _boundary_points(rng: np.random.Generator, polys: list[MapPolygon]) -> np.ndarray:
    out = [rng.uniform(-250, 250, (4000, 2))]
    for p in polys:
        for ring in (p.exterior, *p.holes):
            v = np.asarray(ring)
            nxt = np.roll(v, -1, 0)
            t = rng.uniform(0, 1, (20, 1))
            for k in range(len(v)):
                e = v[k] + t * (nxt[k] - v[k])
                out += [v[k:k + 1], (v[k:k + 1] + nxt[k:k + 1]) / 2, e,
                        e + rng.normal(0, 1e-7, e.shape), e + rng.normal(0, 1e-3, e.shape)]
    return np.concatenate(out)


def test_polygon_certificates_give_shapely_strict_containment():
    rng = np.random.default_rng(11)
    polys = _polygons(rng)
    pset = geometry.PolygonSet.build(polys)
    assert np.isfinite(pset.sure_below).sum() >= 9  # the rectangles are certified, the rest is not
    pts = _boundary_points(rng, polys)
    got = pset.contains(pts)
    want = np.stack([shapely.contains_xy(g, pts[:, 0], pts[:, 1]) for g in pset.geoms])
    assert np.array_equal(got, want)
    assert want.sum() > 1000 and (~want).sum() > 1000
    # exact boundary points of the integer rectangles are outside (strict containment)
    rect = next(p for i, p in enumerate(polys) if i % 4 == 3)
    x0, y0 = rect.exterior.min(0)
    x1, y1 = rect.exterior.max(0)
    on_edge = np.array([[x0, (y0 + y1) / 2], [(x0 + x1) / 2, y1], [x1, y1], [x0 + 0.5, y0]])
    single = geometry.PolygonSet.build([rect])
    assert not single.contains(on_edge).any()
    assert single.contains(np.array([[(x0 + x1) / 2, (y0 + y1) / 2]])).all()


def _scene_maps(seed: int, n_agents: int = 30):
    rng = np.random.default_rng(seed)
    scene, ref = oracle.random_scene(rng, f"fastpath{seed}", n_agents=n_agents)
    return rng, scene, ref, metric.build_scene_maps(scene)


def test_lane_keeping_distance_test_matches_shapely_dwithin():
    for seed in range(3):
        rng, scene, _, maps = _scene_maps(seed)
        line = scene.map.centerline
        a, b = line[:-1], line[1:]
        e = b - a
        normal = np.stack([-e[:, 1], e[:, 0]], 1) / np.hypot(e[:, 0], e[:, 1])[:, None]
        t = rng.uniform(0, 1, (len(a), 1))
        pts = [rng.uniform(line.min(0) - 5, line.max(0) + 5, (5000, 2))]
        for r in (0.5, 0.5 + 1e-12, 0.5 - 1e-12, 0.5 + 1e-8, 0.49, 0.51):
            pts += [a + t * e + r * normal, a + t * e - r * normal, a + r * normal]
        xy = np.concatenate(pts)
        got = maps.lk_grid.within(xy)
        want = shapely.dwithin(maps.centerline_geom, shapely.points(xy), 0.5)
        assert np.array_equal(got, want)
    # a horizontal integer centerline: points at exactly 0.5 m are near, the next double beyond is not
    line = np.stack([np.arange(-10.0, 30.0), np.zeros(40)], -1)
    road = MapLayers((MapPolygon("lane", MapType.LANE, np.array([[-10, -2], [30, -2], [30, 2], [-10, 2]], float)),),
                     frozenset({"lane"}), line, ())
    flat = Scene(token="flat", log_name="flat", ego=EgoStatus(np.zeros(2), np.zeros(2)),
                 agents=AgentTracks.empty(), map=road, human_trajectory=None)
    flat_maps = metric.build_scene_maps(flat)
    beyond = np.nextafter(0.5, 1.0)
    xy = np.array([[3.25, 0.5], [3.25, -0.5], [3.0, beyond], [-10.5, 0.0], [np.nextafter(-10.5, -11.0), 0.0], [7.0, 0.25]])
    got = flat_maps.lk_grid.within(xy)
    assert got.tolist() == [True, True, False, True, False, True]
    assert got.tolist() == shapely.dwithin(flat_maps.centerline_geom, shapely.points(xy), 0.5).tolist()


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
