"""NAVSIM's per-step ego areas (spec §3.1) of a batch of proposals: footprints and their map relations.

:func:`ego_areas` computes, for simulated states (B, T, 11), the ego box at every step and what the
sub-metrics ask of the map at that step: corners in more than one lane, a corner off the drivable area,
the centre off the route (oncoming), centre / rear axle in an intersection. Every map test is strict
point-in-polygon (a point on a boundary is outside, like NAVSIM's ``contains``), see
:class:`~navscore_ros.core.geometry.PolygonSet`.

``backend="numba"`` (default) evaluates cos / sin of the headings once (numpy, on the same arrays as the
baseline), the footprints with ``kernels.ego_geometry`` and the corner tests one byte per (box,
polygon) (``PolygonSet.corner_codes``); ``"numpy"`` is the baseline. Same bits either way
(``core.backend``).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from navscore_ros.core import geometry
from navscore_ros.core.backend import DEFAULT_BACKEND, Backend, check_backend, kernels
from navscore_ros.core.metric.maps import PREFILTER_MARGIN, SceneMaps
from navscore_ros.core.scene import SIM_DT
from navscore_ros.core.sim import HEADING, PACIFICA, VX, VY, center_of, footprint_corners


@dataclass(frozen=True)
class EgoAreas:
    """Per-step ego geometry and map relations of a batch of proposals (arrays (B, T, ...))."""

    states: np.ndarray  # (B, T, 11) the simulated states (rear and heading are views of it)
    corners: np.ndarray
    centers: np.ndarray
    rear: np.ndarray
    speed: np.ndarray
    heading: np.ndarray
    multiple_lanes: np.ndarray
    non_drivable: np.ndarray
    oncoming: np.ndarray
    center_in_isec: np.ndarray
    rear_in_isec: np.ndarray
    cos: np.ndarray  # cos / sin of the heading (B, T)
    sin: np.ndarray
    step_motion: np.ndarray  # (B, T, 2) speed * 0.1 s along the heading: TTC's translation per offset step
    extent: np.ndarray  # (B, T, 2) half sizes of the box's axis-aligned bounds plus 1e-6 m (prefilters only)

    @cached_property
    def table(self) -> np.ndarray:
        """(6, B * T) cx, cy, step motion x, y, cos, sin: one gather per contact tuple (the numpy pass)."""
        return np.stack([self.centers[..., 0], self.centers[..., 1], self.step_motion[..., 0],
                         self.step_motion[..., 1], self.cos, self.sin]).reshape(6, -1)


_ALL_FOUR = np.frombuffer(np.ones(4, bool).tobytes(), np.uint32)[0]  # four True bytes read as one uint32


def _corner_flags(inside: np.ndarray) -> np.ndarray:
    """The four corner booleans of each box, (..., 4 * M) -> (..., M) uint32 (one byte per corner):
    0 = no corner, ``_ALL_FOUR`` = every corner. Reading the 4 bytes as one integer replaces numpy's
    slow reductions over a length-4 axis (numpy booleans are the bytes 0 and 1)."""
    inside = np.ascontiguousarray(inside, dtype=bool)
    return inside.reshape(inside.shape[:-1] + (-1, 4)).view(np.uint32)[..., 0]


def ego_areas(maps: SceneMaps, states: np.ndarray, backend: Backend = DEFAULT_BACKEND) -> EgoAreas:
    """Footprints and NAVSIM's per-step ego areas of simulated states (B, T, 11)."""
    if check_backend(backend) == "numba":
        return _ego_areas_numba(maps, states)
    b, t_steps = states.shape[:2]
    corners = footprint_corners(states)  # (B, T, 4, 2)
    centers = center_of(states)  # (B, T, 2)
    flat_corners = corners.reshape(-1, 2)
    if len(maps.lanes):
        in_lane = _corner_flags(maps.lanes.contains(flat_corners, "numpy"))  # (P, B * T)
        multiple_lanes = ((in_lane != 0).sum(0) > 1) & ~(in_lane == _ALL_FOUR).any(0)
        multiple_lanes = multiple_lanes.reshape(b, t_steps)
    else:
        multiple_lanes = np.zeros((b, t_steps), bool)
    covered = _corner_flags(maps.drivable.polygons.contains_any(flat_corners, "numpy")).reshape(b, t_steps) == _ALL_FOUR
    flat_centers = centers.reshape(-1, 2)
    rear = states[..., :2]
    heading = states[..., HEADING]
    cos, sin = np.cos(heading), np.sin(heading)
    speed = np.hypot(states[..., VX], states[..., VY])
    step_motion = (speed * SIM_DT)[..., None] * np.stack([cos, sin], -1)
    extent = np.stack(geometry.box_extent(cos, sin, PACIFICA.half_length, PACIFICA.half_width), -1) + PREFILTER_MARGIN
    return EgoAreas(
        states=states, corners=corners, centers=centers, rear=rear, speed=speed, heading=heading,
        cos=cos, sin=sin, step_motion=step_motion, extent=extent,
        multiple_lanes=multiple_lanes, non_drivable=~covered,
        oncoming=~maps.route_lanes.contains_any(flat_centers, "numpy").reshape(b, t_steps),
        center_in_isec=maps.intersections.contains_any(flat_centers, "numpy").reshape(b, t_steps),
        rear_in_isec=maps.intersections.contains_any(rear.reshape(-1, 2), "numpy").reshape(b, t_steps),
    )


def _ego_areas_numba(maps: SceneMaps, states: np.ndarray) -> EgoAreas:
    """:func:`ego_areas` with the kernels: the same footprints (``kernels.ego_geometry``: cos / sin of
    ``states[..., HEADING]`` once instead of three times, the same expressions), the lane and drivable
    tests one byte per (box, polygon) (``PolygonSet.corner_codes``), the point tests by the polygon
    sets' kernels."""
    b, t_steps = states.shape[:2]
    k = kernels()
    heading = states[..., HEADING]
    cos, sin = np.cos(heading), np.sin(heading)
    speed = np.hypot(states[..., VX], states[..., VY])
    corners = np.empty((b, t_steps, 4, 2))
    centers, step_motion, extent = (np.empty((b, t_steps, 2)) for _ in range(3))
    k.ego_geometry(states, cos, sin, speed, PACIFICA.rear_axle_to_center, PACIFICA.half_length, PACIFICA.half_width,
                   SIM_DT, PREFILTER_MARGIN, corners, centers, step_motion, extent)
    boxes, flat_centers = corners.reshape(-1, 4, 2), centers.reshape(-1, 2)
    footprint = (boxes, flat_centers, cos.reshape(-1), sin.reshape(-1), PACIFICA.half_length, PACIFICA.half_width)
    multiple_lanes, covered, unused = (np.zeros(b * t_steps, bool) for _ in range(3))
    if len(maps.lanes):
        k.corner_flags(maps.lanes.corner_codes(*footprint), multiple_lanes, unused)
    k.corner_flags(maps.drivable.polygons.corner_codes(*footprint, any_polygon=True), unused, covered)
    rear = states[..., :2]
    return EgoAreas(
        states=states, corners=corners, centers=centers, rear=rear, speed=speed, heading=heading,
        cos=cos, sin=sin, step_motion=step_motion, extent=extent,
        multiple_lanes=multiple_lanes.reshape(b, t_steps), non_drivable=~covered.reshape(b, t_steps),
        oncoming=~maps.route_lanes.contains_any(flat_centers).reshape(b, t_steps),
        center_in_isec=maps.intersections.contains_any(flat_centers).reshape(b, t_steps),
        rear_in_isec=maps.intersections.contains_any(rear.reshape(-1, 2)).reshape(b, t_steps),
    )
