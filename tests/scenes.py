"""Builders for hand-made test scenes, in the ego frame at t0 (rear axle at the origin, x forward, y left).

The pieces compose: ``rect`` outlines map polygons, ``straight_road`` puts them into map layers with a
centerline along y = 0, ``car`` describes one object and ``tracks`` batches cars into ``AgentTracks``,
``build_scene`` wraps everything into a validated ``Scene`` with an ego driving straight at a given speed,
and ``straight_trajectory`` is a constant-speed plan along x. A test file keeps its own scene layout
(which lanes, where the curb is) as a small function built from these.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from navscore_ros.core.scene import (
    SIM_STEPS,
    TRAJ_STEPS,
    AgentTracks,
    AgentType,
    EgoStatus,
    MapLayers,
    MapPolygon,
    Scene,
    TrafficLight,
)

SIM_TIMES = 0.1 * np.arange(SIM_STEPS)  # the 41 agent / simulation steps, t = 0.0 .. 4.0 s
TRAJ_TIMES = 0.5 * np.arange(1, TRAJ_STEPS + 1)  # the 8 trajectory poses, t = 0.5 .. 4.0 s
HISTORY_TIMES = np.array([-1.5, -1.0, -0.5, 0.0])  # NAVSIM's logged ego past


def rect(x0: float, x1: float, y0: float, y1: float) -> np.ndarray:
    """The axis-aligned rectangle [x0, x1] x [y0, y1] as a (4, 2) polygon ring, counter-clockwise."""
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], float)


def straight_road(*polygons: MapPolygon, route: Iterable[str], centerline_x: ArrayLike,
                  lights: Iterable[TrafficLight] = ()) -> MapLayers:
    """Map layers of a road along +x: ``polygons`` in the given order, the ``route`` lane ids, the route
    centerline on y = 0 through the x values ``centerline_x`` and the traffic ``lights``."""
    xs = np.asarray(centerline_x, float)
    return MapLayers(tuple(polygons), frozenset(route), np.stack([xs, np.zeros(len(xs))], axis=-1), tuple(lights))


@dataclass(frozen=True)
class Car:
    """One object for :func:`tracks`: its box and its (41, 5) states (x, y, heading, vx, vy)."""

    id: str | None
    kind: AgentType
    length: float
    width: float
    height: float
    states: np.ndarray


def car(x: ArrayLike, y: ArrayLike = 0.0, *, heading: ArrayLike = 0.0, vx: ArrayLike = 0.0, vy: ArrayLike = 0.0,
        length: float = 4.5, width: float = 1.9, height: float = 1.6, kind: AgentType = AgentType.VEHICLE,
        id: str | None = None) -> Car:
    """An object (by default a 4.5 x 1.9 x 1.6 m vehicle) at box centre (x, y), standing still unless given
    a velocity (vx, vy) in the ego frame (not along ``heading``: a car facing -x drives at vx < 0).

    A position given as a number moves at that constant velocity: x(t) = x + vx t over the 41 steps. A
    position given as an array over the 41 steps is used as it is, as are heading and velocity arrays.
    ``id`` None: :func:`tracks` names the car by its place, "a0", "a1", ...
    """

    def along(p: ArrayLike, v: ArrayLike) -> np.ndarray:
        p = np.asarray(p, float)
        return p + np.asarray(v, float) * SIM_TIMES if p.ndim == 0 else p

    states = np.stack(np.broadcast_arrays(along(x, vx), along(y, vy), heading, vx, vy, SIM_TIMES), axis=-1)[:, :5]
    return Car(id, kind, length, width, height, states.astype(float))


def tracks(*cars: Car) -> AgentTracks:
    """The cars as AgentTracks, valid at every step (no cars: ``AgentTracks.empty()``)."""
    if not cars:
        return AgentTracks.empty()
    return AgentTracks(tuple(f"a{i}" if c.id is None else c.id for i, c in enumerate(cars)),
                       np.array([c.kind for c in cars]), np.array([c.length for c in cars], float),
                       np.array([c.width for c in cars], float), np.array([c.height for c in cars], float),
                       np.stack([c.states for c in cars]), np.ones((len(cars), SIM_STEPS), bool))


def build_scene(token: str, *, speed: float, map: MapLayers, agents: Iterable[Car] = (),
                human: np.ndarray | None = None, acc: float = 0.0, history: bool = True,
                history_poses: np.ndarray | None = None, log_name: str = "test", split: str = "") -> Scene:
    """A scene whose ego drives along +x at ``speed`` (accelerating at ``acc``) on ``map``, among ``agents``.

    history: the ego's logged past at ``HISTORY_TIMES``, at constant ``speed`` without acceleration, along
    x (or through ``history_poses``, (4, 3)); False: no history. human: the logged future (8, 3), or None.
    """
    velocity, acceleration = np.array([speed, 0.0]), np.array([acc, 0.0])
    if history:
        if history_poses is None:
            history_poses = np.stack([speed * HISTORY_TIMES, np.zeros(4), np.zeros(4)], axis=-1)
        ego = EgoStatus(velocity, acceleration, history_times=HISTORY_TIMES, history_poses=history_poses,
                        history_velocities=np.tile([speed, 0.0], (4, 1)), history_accelerations=np.zeros((4, 2)))
    else:
        ego = EgoStatus(velocity, acceleration)
    return Scene(token=token, log_name=log_name, ego=ego, agents=tracks(*agents), map=map, human_trajectory=human,
                 split=split)


def straight_trajectory(speed: float, lateral: float = 0.0) -> np.ndarray:
    """An (8, 3) plan along x at constant ``speed``, ``lateral`` metres to the left, heading 0."""
    return np.stack([speed * TRAJ_TIMES, np.full(TRAJ_STEPS, lateral), np.zeros(TRAJ_STEPS)], axis=-1)
