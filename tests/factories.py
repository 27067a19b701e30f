"""Factories for the test scenes and candidate pools that several test files share.

The pieces they are built from (``rect``, ``straight_road``, ``car``, ``build_scene``, ...) are in
tests/scenes.py; a layout only one test file uses stays in that file.

Scenes:
  ``straight_scene``  a straight road with curbs at y = left / -right, the human at constant speed, an
                      optional lead car at a known bumper gap (the rung generator's tests)
  ``make_scene``      a two-lane road along an arc of random curvature with random traffic (the planners' tests)
  ``bag_with_bad_scene``  a bag of 5 sample scenes whose message 2 carries a NaN ego speed
Pools:
  ``pool_for``        the rung generator's fallback trajectories (3, 8, 3) for a scene's human
  ``fallback_pool``   the same as a CandidatePool (planner "fallback"), for the scene or named for another
  ``sideways_pool``   the human trajectory and two copies 0.5 m to either side, as a CandidatePool
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from navscore_ros.core import rungs, sim
from navscore_ros.core.data import bags
from navscore_ros.core.data.make_sample_tiny import sample_scenes
from navscore_ros.core.scene import (
    SIM_STEPS,
    CandidatePool,
    MapLayers,
    MapPolygon,
    MapType,
    Scene,
    TrafficLight,
)
from navscore_ros.wire import mapping, msgtypes, names
from tests.scenes import HISTORY_TIMES, SIM_TIMES, TRAJ_TIMES, build_scene, car, rect, straight_road

FRONT = sim.PACIFICA.front_length  # rear axle -> front bumper of the ego box


# ------------------------------------------------------------------------------------------ scenes
def straight_scene(left: float = 1.8, right: float = 6.0, speed: float = 10.0, lead_gap: float | None = None,
                   lead_speed: float | None = None, lead_y: float = 0.0, token: str = "straight",
                   curve: float = 0.0) -> Scene:
    """A straight road (ROADBLOCK y in [-right, left]) and a human at constant speed; optional lead car
    whose rear is ``lead_gap`` ahead of the ego front bumper at t0. ``curve`` bends the human path
    (y = curve * x^2) for family tests."""
    road = straight_road(MapPolygon("rb", MapType.ROADBLOCK, rect(-30, 200, -right, left)),
                         MapPolygon("lane", MapType.LANE, rect(-30, 200, -1.8, 1.8)),
                         route=["lane"], centerline_x=[-30, 200])
    x = speed * TRAJ_TIMES
    human = np.stack([x, curve * x**2, np.arctan(2 * curve * x)], axis=1)
    agents = []
    if lead_gap is not None:
        v = speed if lead_speed is None else lead_speed
        x_lead = FRONT + lead_gap + 4.5 / 2 + v * np.arange(SIM_STEPS) * 0.1  # the 4.5 m car's centre
        agents.append(car(x_lead, lead_y, vx=v, width=2.0, id="lead"))
    return build_scene(token, speed=speed, map=road, agents=agents, human=human, log_name="log")


def arc(speed: float, curvature: float, times: np.ndarray) -> np.ndarray:
    """Poses (len(times), 3) of constant speed and curvature from the origin heading +x."""
    s = speed * times
    if abs(curvature) < 1e-9:
        return np.stack([s, np.zeros_like(s), np.zeros_like(s)], axis=1)
    h = curvature * s
    return np.stack([np.sin(h) / curvature, (1 - np.cos(h)) / curvature, h], axis=1)


def make_scene(seed: int, n_agents: int = 2, token: str | None = None, red: bool = False) -> Scene:
    """A two-lane road following an arc of random curvature, the human driving it at a random speed."""
    rng = np.random.default_rng(seed)
    speed = float(rng.uniform(0.0, 15.0))
    curvature = float(rng.choice([0.0, rng.uniform(-0.02, 0.02)]))
    s = np.linspace(-30.0, 120.0, 76)
    center = arc(1.0, curvature, s)
    normal = np.stack([-np.sin(center[:, 2]), np.cos(center[:, 2])], axis=1)
    left, right = center[:, :2] + 5.0 * normal, center[:, :2] - 2.0 * normal
    road = MapPolygon("road", MapType.ROADBLOCK, np.vstack([right, left[::-1]]), speed_limit=15.0)
    lane = MapPolygon("lane", MapType.LANE, np.vstack([center[:, :2] - 1.7 * normal, (center[:, :2] + 1.7 * normal)[::-1]]))
    conn = MapPolygon("conn", MapType.LANE_CONNECTOR, rect(60, 70, -2.0, 2.0))
    times = np.arange(1, 9) * 0.5
    human = arc(speed, curvature, times)
    agents = []
    for a in range(n_agents):
        gap = float(rng.uniform(8.0, 60.0))
        v = float(rng.uniform(0.0, 12.0))
        poses = arc(1.0, curvature, gap + v * SIM_TIMES)
        agents.append(car(poses[:, 0], poses[:, 1], heading=poses[:, 2], vx=v * np.cos(poses[:, 2]),
                          vy=v * np.sin(poses[:, 2]), id=f"car{a}"))
    lights = (TrafficLight("conn", np.full(SIM_STEPS, red)),)
    layers = MapLayers((road, lane, conn), frozenset({"lane", "conn"}), center[:, :2], lights)
    return build_scene(token or f"scene{seed}", speed=speed, map=layers, agents=agents, human=human,
                       history_poses=arc(speed, curvature, HISTORY_TIMES), log_name=f"log{seed // 10}", split="train")


def bag_with_bad_scene(path: Path) -> list[Scene]:
    """A bag at ``path`` of sample scenes 0..4 where message 2 carries a NaN ego speed (written around the
    validation); returns the 5 scenes as generated."""
    scenes, _ = sample_scenes()
    with bags.BagWriter(path) as w:
        for i, scene in enumerate(scenes[:5]):
            msg = mapping.scene_to_msg(scene, msgtypes.rosbags_factory())
            if i == 2:
                msg.ego.velocity[0] = np.nan
            w._write(names.SCENE_TOPIC, msg, scene.timestamp_us * 1000)
    return scenes[:5]


# ------------------------------------------------------------------------------------------- pools
def pool_for(scene: Scene, longest: float = 1.2) -> np.ndarray:
    """The rung generator's fallback pool (3, 8, 3): the human trajectory stretched by 0.9, 1.0, ``longest``."""
    return rungs.fallback_pool(scene.human_trajectory, (0.9, 1.0, longest))


def fallback_pool(scene: Scene, longest: float = 1.2, *, token: str | None = None) -> CandidatePool:
    """:func:`pool_for` as a CandidatePool of planner "fallback" (zero scores, a (1, 4) context) for the
    scene, or named for the scene ``token`` (a pool of another scene)."""
    trajs = pool_for(scene, longest)
    return CandidatePool(scene.token if token is None else token, "fallback", trajs, np.zeros(len(trajs)),
                         np.zeros((1, 4), np.float32))


def sideways_pool(scene: Scene, planner: str = "test") -> CandidatePool:
    """The human trajectory and two sideways copies (dy = +0.5, -0.5 m): a valid pool of 3, scores
    (0.2, 0.9, 0.1), a (2, 4) context."""
    human = scene.human_trajectory
    trajs = np.stack([human + np.array([0.0, dy, 0.0]) for dy in (0.0, 0.5, -0.5)])
    return CandidatePool(scene.token, planner, trajs, np.array([0.2, 0.9, 0.1]), np.zeros((2, 4), np.float32))
