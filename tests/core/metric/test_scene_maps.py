"""The metric's per-scene tables (``metric/maps.py::build_scene_maps``) are those of their definitions.

``build_scene_maps`` builds each map polygon's shapely geometry and rectangle certificates once (one
vectorised construction; route lanes and intersections sliced out of the lanes and the drivable polygons;
a red light's polygon is its lane connector's) and the contact pass's window bounds from sliding minima.
Each table must be, bit for bit, what building it from its own definition gives.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import shapely

from navscore_ros.core.data.bags import read_scenes
from navscore_ros.core.geometry import PolygonSet
from navscore_ros.core.metric import build_scene_maps, drivable_area
from navscore_ros.core.metric.maps import WINDOW, _over_offsets, _window_bounds, window_starts
from navscore_ros.core.oracle.scenes import random_scene
from navscore_ros.core.scene import MapType
from tests.rosutil import REPO


def _same_set(got: PolygonSet, want: PolygonSet) -> None:
    assert got.ids == want.ids
    assert [g.wkb for g in got.geoms] == [g.wkb for g in want.geoms]
    for name in ("bounds", "axes", "shift", "half", "sure_below", "unsure_below"):
        a, b = getattr(got, name), getattr(want, name)
        assert a.shape == b.shape and a.dtype == b.dtype and a.tobytes() == b.tobytes(), name


def _scenes() -> list:
    """Random scenes (junctions, red lights, car parks) and real ones with polygon holes."""
    rng = np.random.default_rng(3)
    scenes = [random_scene(rng, f"maps{i}")[0] for i in range(12)]
    real = list(itertools.islice(read_scenes(REPO / "bags" / "nuscenes_mini"), 40))
    holed = [s for s in real if any(len(p.holes) for p in s.map.polygons)]
    assert holed
    return scenes + holed[:3] + real[:2]


@pytest.fixture(scope="module")
def scenes() -> list:
    return _scenes()


def test_polygon_tables_are_those_of_their_polygons(scenes):
    lights = 0
    for scene in scenes:
        m = scene.map
        maps = build_scene_maps(scene)
        kept = [p for p in m.polygons if p.type != MapType.ROADBLOCK_CONNECTOR]
        lanes = [p for p in kept if p.type in (MapType.LANE, MapType.LANE_CONNECTOR)]
        _same_set(maps.lanes, PolygonSet.build(lanes))
        _same_set(maps.route_lanes, PolygonSet.build([p for p in lanes if p.id in m.route_lane_ids]))
        _same_set(maps.drivable.polygons, drivable_area(scene).polygons)
        _same_set(maps.intersections, PolygonSet.build([p for p in kept if p.type == MapType.INTERSECTION]))
        connectors = {p.id: p for p in kept if p.type == MapType.LANE_CONNECTOR}
        red = [t for t in m.traffic_lights if t.lane_connector_id in connectors
               and t.lane_connector_id in m.route_lane_ids and t.red.any()]
        assert [r.red.tolist() for r in maps.red_lights] == [t.red.tolist() for t in red]
        for light, t in zip(maps.red_lights, red, strict=True):
            p = connectors[t.lane_connector_id]
            assert light.geom.wkb == shapely.Polygon(p.exterior, list(p.holes)).wkb
            np.testing.assert_array_equal(light.bounds, shapely.bounds(light.geom))
        lights += len(red)
    assert lights


@pytest.mark.parametrize("t_steps", [41, 40, 39, 5, 4, 3, 1])
@pytest.mark.parametrize("offsets", [(0, 3, 6, 9), (0,), (2, 5), tuple(range(13))])
def test_window_bounds_are_the_window_reductions(t_steps, offsets):
    """The track table's window bounds: per offset, ``np.minimum.reduceat`` / ``np.maximum.reduceat`` over
    the windows of ``window_starts`` (absent steps are +inf / -inf bounds), and their union over offsets."""
    rng = np.random.default_rng(t_steps)
    for a in (0, 1, 7):
        shape = (a, t_steps + max(offsets) + WINDOW, 2)
        lo, hi = rng.normal(size=shape), rng.normal(size=shape)
        lo[rng.random(shape) < 0.2], hi[rng.random(shape) < 0.2] = np.inf, -np.inf
        starts = window_starts(t_steps)
        want_lo = np.stack([np.minimum.reduceat(lo[:, o:o + t_steps], starts, axis=1) for o in offsets], 2)
        want_hi = np.stack([np.maximum.reduceat(hi[:, o:o + t_steps], starts, axis=1) for o in offsets], 2)
        got_lo, got_hi = _window_bounds(lo, hi, offsets, t_steps)
        assert got_lo.shape == want_lo.shape and got_lo.tobytes() == want_lo.tobytes()
        assert got_hi.shape == want_hi.shape and got_hi.tobytes() == want_hi.tobytes()
        for op, got, want in ((np.minimum, got_lo, want_lo.min(2)), (np.maximum, got_hi, want_hi.max(2))):
            union = _over_offsets(op, got)  # the union over offsets
            assert union.flags.c_contiguous and union.shape == want.shape and union.tobytes() == want.tobytes()
