"""The map rules: DAC (drivable area), DDC (driving direction), TLC (traffic lights), LK (lane keeping).

Each reads the per-step ego areas (:class:`~navscore_ros.core.metric.areas.EgoAreas`) of a batch of
proposals and returns one score per proposal (spec §4). LK's distance test takes ``backend=`` (the segment
grid's kernel or its numpy baseline; the same answers).
"""

from __future__ import annotations

import numpy as np
import shapely

from navscore_ros.core.backend import DEFAULT_BACKEND, Backend, check_backend
from navscore_ros.core.geometry import PolygonSet
from navscore_ros.core.metric.areas import EgoAreas
from navscore_ros.core.metric.maps import SceneMaps


def drivable_area_compliance(ego: EgoAreas) -> np.ndarray:
    """DAC: 0 when a corner of the ego box leaves the drivable area at any step."""
    return (~ego.non_drivable.any(1)).astype(float)


def driving_direction(maps: SceneMaps, ego: EgoAreas) -> np.ndarray:
    """DDC: the largest oncoming progress over any 1 s window (11 samples), intersections excluded."""
    config = maps.config
    b, t_steps = ego.oncoming.shape
    step = np.zeros((b, t_steps))
    d = np.diff(ego.centers, axis=1)
    step[:, 1:] = np.hypot(d[..., 0], d[..., 1])
    step = np.where(ego.oncoming & ~ego.center_in_isec, step, 0.0)
    csum = np.cumsum(step, axis=1)
    h = config.ddc_horizon_steps
    window = csum.copy()
    window[:, h + 1:] -= csum[:, : t_steps - h - 1]
    worst = window.max(1)
    return np.where(worst < config.ddc_compliance, 1.0, np.where(worst < config.ddc_violation, 0.5, 0.0))


def traffic_lights(maps: SceneMaps, ego: EgoAreas, backend: Backend = DEFAULT_BACKEND) -> np.ndarray:
    """TLC: 0 when the ego box intersects a red on-route lane connector at any step (t = 0 included).

    A box with a corner strictly inside the connector intersects it; only the remaining boxes whose
    bounds (grown by 1e-6 m) overlap the connector's are tested with shapely ``intersects``. With
    ``backend="numba"`` and many such boxes, the connector gets rectangle certificates for the call
    (``PolygonSet.from_geoms``) and ``PolygonSet.box_touch_codes`` decides most boxes exactly: a corner
    certainly inside, or the box beyond one side of the rectangle covering the connector; shapely
    decides the rest (the same answers)."""
    b, t_steps = ego.speed.shape
    tlc = np.ones(b)
    if not maps.red_lights:
        return tlc
    lo, hi = ego.centers - ego.extent, ego.centers + ego.extent  # (B, T, 2)
    for light in maps.red_lights:
        x0, y0, x1, y1 = light.bounds
        cand = (light.red[None, :t_steps] & (hi[..., 0] >= x0) & (lo[..., 0] <= x1)
                & (hi[..., 1] >= y0) & (lo[..., 1] <= y1))
        bi, ti = np.nonzero(cand & (tlc[:, None] > 0))
        if not len(bi):
            continue
        if check_backend(backend) == "numba" and len(bi) >= _CERTIFY_BOXES:
            certified = PolygonSet.from_geoms(("red",), np.array([light.geom], dtype=object))
            codes = certified.box_touch_codes(ego.corners, bi, ti)
            hit = codes == 1
            hit_b = np.zeros(b, bool)
            hit_b[bi[hit]] = True
            rest = np.flatnonzero((codes == 2) & ~hit_b[bi])
            ring = ego.corners[bi[rest], ti[rest]]
        else:
            ring = ego.corners[bi, ti]  # (K, 4, 2)
            inside = shapely.contains_xy(light.geom, ring[..., 0].ravel(), ring[..., 1].ravel()).reshape(-1, 4).any(1)
            hit = inside.copy()
            rest = np.flatnonzero(~inside & ~np.isin(bi, bi[inside]))
            ring = ring[rest]
        if len(rest):
            boxes = shapely.polygons(np.concatenate([ring, ring[:, :1]], 1))
            hit[rest] = shapely.intersects(boxes, light.geom)
        tlc[np.unique(bi[hit])] = 0.0
    return tlc


_CERTIFY_BOXES = 1024  # boxes near one red connector above which certifying it for the call pays (docs/METRIC.md, "Implementation notes")


def lane_keeping(maps: SceneMaps, ego: EgoAreas, backend: Backend = DEFAULT_BACKEND) -> np.ndarray:
    """LK: 0 once the centre is > 0.5 m from the centerline for 20 consecutive counted steps
    (intersection steps are skipped: they neither count nor reset the run)."""
    b, t_steps = ego.speed.shape
    near = maps.lk_grid.within(ego.centers.reshape(-1, 2), backend).reshape(b, t_steps)
    counted = ~ego.center_in_isec
    off = counted & ~near
    reset = counted & near
    cum = np.cumsum(off, axis=1)
    last_reset = np.maximum.accumulate(np.where(reset, cum, 0), axis=1)
    return np.where((cum - last_reset).max(1) >= maps.config.lk_steps, 0.0, 1.0)
