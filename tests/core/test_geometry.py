"""The geometry primitives (``navscore_ros.core.geometry``), each against shapely or a plain formula.

Adversarial inputs: points exactly on boundaries, at exactly the LK radius, touching boxes, zero-length
segments. The metric's use of them is tested end to end in test_fastpath_exactness.py and against the
oracle and NAVSIM in test_oracle_epdms.py / test_golden_epdms.py.
"""

from __future__ import annotations

import numpy as np
import shapely

from navscore_ros.core import geometry
from navscore_ros.core.scene import MapPolygon, MapType


def test_se2_frame_changes_round_trip_and_wrap():
    rng = np.random.default_rng(0)
    poses = rng.uniform(-50, 50, (100, 3))
    origin = np.array([12.0, -3.0, 2.5])
    local = geometry.global_to_local(poses, origin)
    back = geometry.local_to_global(local, origin)
    np.testing.assert_allclose(back[:, :2], poses[:, :2], atol=1e-12)
    np.testing.assert_allclose(geometry.wrap_angle(back[:, 2] - poses[:, 2]), 0.0, atol=1e-12)
    assert np.all((local[:, 2] >= -np.pi) & (local[:, 2] < np.pi))
    assert geometry.wrap_angle(np.pi) == -np.pi
    np.testing.assert_allclose(geometry.rotate_vectors(np.array([1.0, 0.0]), np.pi / 2), [0.0, 1.0], atol=1e-15)
    # nuPlan's relative angle: ahead 0, behind pi, undefined (NaN) on the origin itself
    ang = geometry.relative_angle(np.zeros((3, 2)), np.zeros(3), np.array([[5.0, 0.0], [-5.0, 0.0], [0.0, 0.0]]))
    np.testing.assert_allclose(ang[:2], [0.0, np.pi])
    assert np.isnan(ang[2])


def _random_boxes(rng: np.random.Generator, n: int) -> tuple[np.ndarray, ...]:
    center = rng.uniform(-4, 4, (n, 2))
    heading = rng.uniform(-np.pi, np.pi, n)
    half_length, half_width = rng.uniform(0.3, 3.0, n), rng.uniform(0.2, 1.5, n)
    return center, heading, half_length, half_width


def test_box_corners_are_the_oriented_rectangle_in_ring_order_fl_rl_rr_fr():
    corners = geometry.oriented_box_corners(np.array([1.0, 2.0]), np.array(0.0), 2.0, 1.0)
    np.testing.assert_allclose(corners, [[3.0, 3.0], [-1.0, 3.0], [-1.0, 1.0], [3.0, 1.0]])
    rng = np.random.default_rng(1)
    center, heading, hl, hw = _random_boxes(rng, 200)
    corners = geometry.oriented_box_corners(center, heading, hl, hw)
    boxes = shapely.polygons(corners)
    np.testing.assert_allclose(shapely.area(boxes), 4 * hl * hw, rtol=1e-12)
    np.testing.assert_allclose(corners.mean(-2), center, atol=1e-12)
    front = corners[:, 0] - corners[:, 1]  # FL - RL points along the heading
    np.testing.assert_allclose(np.arctan2(front[:, 1], front[:, 0]), heading, atol=1e-12)
    ex, ey = geometry.box_extent(np.cos(heading), np.sin(heading), hl, hw)
    np.testing.assert_allclose(np.stack([ex, ey], 1), (corners.max(-2) - corners.min(-2)) / 2, atol=1e-12)


def test_separating_axis_tests_match_shapely_intersects_including_touching():
    rng = np.random.default_rng(2)
    a, b = _random_boxes(rng, 3000), _random_boxes(rng, 3000)
    ca, cb = geometry.oriented_box_corners(*a), geometry.oriented_box_corners(*b)
    # touching pairs: b = a shifted by exactly its length along its axis (an axis-aligned box on integers)
    touch_a = geometry.oriented_box_corners(np.array([[0.0, 0.0]] * 3), np.zeros(3), 2.0, 1.0)
    touch_b = geometry.oriented_box_corners(np.array([[4.0, 0.0], [0.0, 2.0], [4.0, 2.0]]), np.zeros(3), 2.0, 1.0)
    ca, cb = np.concatenate([ca, touch_a]), np.concatenate([cb, touch_b])
    want = shapely.intersects(shapely.polygons(ca), shapely.polygons(cb))
    assert 500 < want.sum() < len(want) - 500 and want[-3:].all()
    assert np.array_equal(geometry.boxes_intersect(ca, cb), want)
    # the centre-offset form of the same test
    center = lambda c: c.mean(-2)  # noqa: E731
    d = center(cb) - center(ca)
    ha = np.hypot(*(ca[:, 0] - ca[:, 1]).T) / 2, np.hypot(*(ca[:, 0] - ca[:, 3]).T) / 2
    hb = np.hypot(*(cb[:, 0] - cb[:, 1]).T) / 2, np.hypot(*(cb[:, 0] - cb[:, 3]).T) / 2
    ua, ub = (ca[:, 0] - ca[:, 1]) / (2 * ha[0][:, None]), (cb[:, 0] - cb[:, 1]) / (2 * hb[0][:, None])
    apart = geometry.boxes_apart(d[:, 0], d[:, 1], ua[:, 0], ua[:, 1], ha[0], ha[1], ub[:, 0], ub[:, 1], hb[0], hb[1])
    assert np.array_equal(~apart[:-3], want[:-3])  # (rounding of the recovered sizes decides exact touching)
    # segments (the front bumper test of NC) against boxes
    p, q = rng.uniform(-8, 8, (3000, 2)), rng.uniform(-8, 8, (3000, 2))
    seg = shapely.linestrings(np.stack([p, q], 1))
    want = shapely.intersects(seg, shapely.polygons(cb[:3000]))
    assert np.array_equal(geometry.segment_intersects_box(p, q, cb[:3000]), want)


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


def test_polygon_set_certificates_give_shapely_strict_containment():
    rng = np.random.default_rng(11)
    polys = _polygons(rng)
    pset = geometry.PolygonSet.build(polys)
    assert np.isfinite(pset.sure_below).sum() >= 9  # the rectangles are certified, the rest is not
    pts = _boundary_points(rng, polys)
    got = pset.contains(pts)
    want = np.stack([shapely.contains_xy(g, pts[:, 0], pts[:, 1]) for g in pset.geoms])
    assert np.array_equal(got, want)
    assert np.array_equal(pset.contains_any(pts), want.any(0))
    assert want.sum() > 1000 and (~want).sum() > 1000
    # exact boundary points of the integer rectangles are outside (strict containment)
    rect = next(p for i, p in enumerate(polys) if i % 4 == 3)
    x0, y0 = rect.exterior.min(0)
    x1, y1 = rect.exterior.max(0)
    on_edge = np.array([[x0, (y0 + y1) / 2], [(x0 + x1) / 2, y1], [x1, y1], [x0 + 0.5, y0]])
    single = geometry.PolygonSet.build([rect])
    assert not single.contains(on_edge).any()
    assert single.contains(np.array([[(x0 + x1) / 2, (y0 + y1) / 2]])).all()


def test_polyline_projection_matches_shapely_locate_and_distance():
    rng = np.random.default_rng(3)
    line = np.cumsum(rng.uniform(-2, 5, (60, 2)), axis=0)
    line = np.insert(line, 20, line[20], axis=0)  # a zero-length segment
    polyline = geometry.Polyline.build(line)
    geom = shapely.LineString(line)
    xy = np.concatenate([rng.uniform(line.min(0) - 20, line.max(0) + 20, (3000, 2)), line, (line[1:] + line[:-1]) / 2])
    got = polyline.project(xy)
    np.testing.assert_allclose(got.arc_length, shapely.line_locate_point(geom, shapely.points(xy)), rtol=0, atol=1e-9)
    np.testing.assert_allclose(got.distance, shapely.distance(geom, shapely.points(xy)), rtol=0, atol=1e-9)
    np.testing.assert_allclose(np.hypot(*(got.foot - xy).T), got.distance, rtol=0, atol=1e-9)
    np.testing.assert_allclose(polyline.vertex_measures()[-1], geom.length, rtol=1e-12)
    assert np.array_equal(polyline.locate(xy), got.arc_length)
    assert np.all((got.t >= 0) & (got.t <= 1)) and got.segment.max() < len(line) - 1


def points_around_line(rng: np.random.Generator, line: np.ndarray, radius: float) -> np.ndarray:
    """Random points around a polyline (L, 2) plus points at, just inside and just outside ``radius`` of
    its segments (on both sides) and of its vertices: where a "within radius" test is decided by rounding."""
    a, b = line[:-1], line[1:]
    e = b - a
    normal = np.stack([-e[:, 1], e[:, 0]], 1) / np.hypot(e[:, 0], e[:, 1])[:, None]
    t = rng.uniform(0, 1, (len(a), 1))
    pts = [rng.uniform(line.min(0) - 5, line.max(0) + 5, (5000, 2))]
    for r in (radius, radius + 1e-12, radius - 1e-12, radius + 1e-8, radius - 0.01, radius + 0.01):
        pts += [a + t * e + r * normal, a + t * e - r * normal, a + r * normal]
    return np.concatenate(pts)


def test_segment_grid_within_is_shapely_dwithin_at_the_radius():
    rng = np.random.default_rng(4)
    line = np.cumsum(rng.uniform(-1, 3, (40, 2)), axis=0)
    grid = geometry.SegmentGrid.build(line, 0.5)
    xy = points_around_line(rng, line, 0.5)
    assert np.array_equal(grid.within(xy), shapely.dwithin(shapely.LineString(line), shapely.points(xy), 0.5))
    # a horizontal integer line: points at exactly 0.5 m are near, the next double beyond is not
    flat = geometry.SegmentGrid.build(np.stack([np.arange(-10.0, 30.0), np.zeros(40)], -1), 0.5)
    beyond = np.nextafter(0.5, 1.0)
    xy = np.array([[3.25, 0.5], [3.25, -0.5], [3.0, beyond], [-10.5, 0.0], [np.nextafter(-10.5, -11.0), 0.0],
                   [7.0, 0.25]])
    assert flat.within(xy).tolist() == [True, True, False, True, False, True]
    # beyond the numpy range every point is asked to shapely
    far = geometry.SegmentGrid.build(np.array([[2e5, 0.0], [2e5 + 10, 0.0]]), 0.5)
    assert far.within(np.array([[2e5 + 5, 0.4], [2e5 + 5, 0.6]])).tolist() == [True, False]
