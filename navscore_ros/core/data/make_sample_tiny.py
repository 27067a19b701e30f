"""Build the tiny hand-made sample bag ``bags/sample_tiny/`` (synthetic scenes, no real data).

Run ``python -m navscore_ros.core.data.make_sample_tiny [OUT_DIR] [--replace]`` (``make sample-tiny`` does it; an
existing bag is refused without ``--replace``, alias ``--force``): it
writes 2 logs x 3 scenes of a straight two-lane road with an intersection ahead (a lane connector with
a traffic light that turns red), a lead vehicle, an oncoming vehicle, a pedestrian and a cone, plus one
CandidatePool per scene (8 proposals, 4 x 16 context tokens). Deterministic (fixed seed). It stands in
until the scene-source engineers ship real sample bags (procedural and nuScenes).

:func:`synthetic_scene` and :func:`synthetic_pool` are also used by the tests to build many varied,
valid scenes (every Scene field filled, history, holes, NaN speed limits, missing human trajectory).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from navscore_ros.core.data.bags import BagError, write_scenes
from navscore_ros.core.scene import (
    SIM_DT,
    SIM_STEPS,
    TRAJ_DT,
    TRAJ_STEPS,
    AgentTracks,
    AgentType,
    CandidatePool,
    DrivingCommand,
    EgoStatus,
    MapLayers,
    MapPolygon,
    MapType,
    Scene,
    TrafficLight,
    scene_sha256,
)
from navscore_ros.foundation.paths import CHECKOUT

DEFAULT_OUT = CHECKOUT / "bags" / "sample_tiny"


def _box(x0: float, x1: float, y0: float, y1: float) -> np.ndarray:
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], np.float64)


def _straight(speed: float, heading: float, x0: float, y0: float, times: np.ndarray) -> np.ndarray:
    """(T, 5) constant-velocity states x, y, heading, vx, vy."""
    vx, vy = speed * np.cos(heading), speed * np.sin(heading)
    return np.stack([x0 + vx * times, y0 + vy * times, np.full_like(times, heading),
                     np.full_like(times, vx), np.full_like(times, vy)], axis=-1)


_AGENT_KINDS = (AgentType.VEHICLE, AgentType.VEHICLE, AgentType.PEDESTRIAN, AgentType.TRAFFIC_CONE,
                AgentType.BICYCLE, AgentType.BARRIER)  # agent i is of kind i mod 6


def synthetic_scene(rng: np.random.Generator, token: str, log_name: str = "synthetic_log", *,
                    previous_token: str = "", split: str = "", timestamp_us: int = 0,
                    with_human: bool = True, n_agents: int | None = None) -> Scene:
    """A valid, varied synthetic scene in the ego frame (random speeds, agents, light timing).

    Drawn in this order: ego speed and status, the number of agents (unless given), the agents, the
    light's switch to red, the human trajectory, the global pose."""
    speed = float(rng.uniform(3.0, 12.0))
    ego = _synthetic_ego(rng, speed)
    n = int(rng.integers(1, 6)) if n_agents is None else n_agents
    agents = _synthetic_agents(rng, token, speed, n)
    layers = _synthetic_map(rng)
    human = None
    if with_human:
        t = np.arange(1, TRAJ_STEPS + 1) * TRAJ_DT
        human = np.column_stack([speed * t, rng.normal(0, 0.05, TRAJ_STEPS), np.zeros(TRAJ_STEPS)])
    return Scene(
        token=token,
        log_name=log_name,
        ego=ego,
        agents=agents,
        map=layers,
        human_trajectory=human,
        previous_token=previous_token,
        split=split,
        timestamp_us=timestamp_us,
        ego_pose_global=np.array([rng.uniform(0, 1000), rng.uniform(0, 1000), rng.uniform(-np.pi, np.pi)]),
        map_name="synthetic-straight",
    )


def _synthetic_ego(rng: np.random.Generator, speed: float) -> EgoStatus:
    """The ego driving at ``speed`` along x, with a slightly noisy 1.5 s history and a random command."""
    hist_t = np.array([-1.5, -1.0, -0.5, 0.0])
    hist = np.zeros((4, 3))
    hist[:, 0] = speed * hist_t
    hist[:, 1] = rng.normal(0, 0.05, 4) * (hist_t < 0)
    return EgoStatus(
        velocity=np.array([speed, rng.normal(0, 0.1)]),
        acceleration=np.array([rng.normal(0, 0.5), rng.normal(0, 0.1)]),
        driving_command=DrivingCommand(int(rng.integers(0, 4))),
        history_times=hist_t,
        history_poses=hist,
        history_velocities=np.column_stack([np.full(4, speed), np.zeros(4)]),
        history_accelerations=rng.normal(0, 0.2, (4, 2)),
    )


def _synthetic_agents(rng: np.random.Generator, token: str, speed: float, n: int) -> AgentTracks:
    """``n`` tracks, agent i of kind ``_AGENT_KINDS[i % 6]`` (see :func:`_synthetic_track`)."""
    t_sim = np.arange(SIM_STEPS) * SIM_DT
    types, sizes, states, valid = [], [], [], []
    for i in range(n):
        kind = _AGENT_KINDS[i % len(_AGENT_KINDS)]
        size, st, v = _synthetic_track(rng, kind, i == 0, speed, t_sim)
        types.append(int(kind))
        sizes.append(size)
        states.append(st)
        valid.append(v)
    return AgentTracks(
        ids=tuple(f"{token}_trk{i}" for i in range(n)),
        types=np.array(types, np.int64),
        length=np.array([s[0] for s in sizes]),
        width=np.array([s[1] for s in sizes]),
        height=np.array([s[2] for s in sizes]),
        states=np.array(states).reshape(n, SIM_STEPS, 5),
        valid=np.array(valid).reshape(n, SIM_STEPS),
    )


def _synthetic_track(rng: np.random.Generator, kind: AgentType, first: bool, ego_speed: float,
                     t_sim: np.ndarray) -> tuple[tuple[float, float, float], np.ndarray, np.ndarray]:
    """One agent: the first vehicle leads in the ego lane, later ones come oncoming in the other lane; a
    pedestrian crosses ahead (and leaves the sensor range), a cyclist rides on the right, other kinds stand
    on the shoulder. Returns ((length, width, height), states (T, 5), valid (T,))."""
    if kind == AgentType.VEHICLE and first:  # lead vehicle in the ego lane
        st = _straight(ego_speed * rng.uniform(0.5, 1.0), 0.0, rng.uniform(12, 30), 0.0, t_sim)
        size = (4.8, 2.0, 1.6)
    elif kind == AgentType.VEHICLE:  # oncoming in the other lane
        st = _straight(rng.uniform(5, 12), np.pi, rng.uniform(40, 70), 3.5, t_sim)
        size = (4.5, 1.9, 1.5)
    elif kind == AgentType.PEDESTRIAN:
        st = _straight(1.3, np.pi / 2, rng.uniform(20, 40), -6.0, t_sim)
        size = (0.6, 0.6, 1.8)
    elif kind == AgentType.BICYCLE:
        st = _straight(4.0, 0.0, rng.uniform(-10, 10), -2.5, t_sim)
        size = (1.8, 0.6, 1.5)
    else:  # static object on the shoulder
        st = _straight(0.0, 0.0, rng.uniform(10, 50), -3.0, t_sim)
        size = (0.5, 0.5, 0.8) if kind == AgentType.TRAFFIC_CONE else (2.0, 0.4, 1.0)
    v = np.ones(SIM_STEPS, bool)
    if kind == AgentType.PEDESTRIAN:
        v[int(rng.integers(25, 41)):] = False  # leaves the sensor range
    return size, st, v


def _synthetic_map(rng: np.random.Generator) -> MapLayers:
    """The straight two-lane road, the junction ahead with its straight connector (the light turns red at a
    random step), a car park with holes; one speed limit left unknown (NaN)."""
    polygons = (
        MapPolygon("rb_main", MapType.ROADBLOCK, _box(-30, 60, -1.75, 5.25)),
        MapPolygon("lane_ego", MapType.LANE, _box(-30, 60, -1.75, 1.75), speed_limit=13.9),
        MapPolygon("lane_oncoming", MapType.LANE, _box(-30, 60, 1.75, 5.25)),  # speed limit unknown (NaN)
        MapPolygon("isec", MapType.INTERSECTION, _box(60, 80, -10, 15)),
        MapPolygon("lc_straight", MapType.LANE_CONNECTOR, _box(60, 80, -1.75, 1.75), speed_limit=11.1),
        MapPolygon("rbc_straight", MapType.ROADBLOCK_CONNECTOR, _box(60, 80, -1.75, 5.25)),
        MapPolygon("carpark", MapType.CARPARK_AREA, _box(0, 30, -25, -6),
                   holes=(_box(10, 15, -20, -15), _box(20, 22, -12, -10))),
    )
    red = np.zeros(SIM_STEPS, bool)
    red[int(rng.integers(0, SIM_STEPS)):] = True
    return MapLayers(
        polygons=polygons,
        route_lane_ids=frozenset({"lane_ego", "lc_straight"}),
        centerline=np.column_stack([np.linspace(-30, 80, 23), np.zeros(23)]),
        traffic_lights=(TrafficLight("lc_straight", red),),
    )


def synthetic_pool(rng: np.random.Generator, scene: Scene, planner: str = "synthetic8", n: int = 8,
                   context_shape: tuple[int, int] = (4, 16)) -> CandidatePool:
    """N proposals around constant speed with lateral offsets, random scores and context tokens."""
    speed = float(scene.ego.velocity[0])
    t = np.arange(1, TRAJ_STEPS + 1) * TRAJ_DT
    scale = rng.uniform(0.6, 1.3, (n, 1))
    offset = rng.normal(0, 0.8, (n, 1)) * (t / t[-1])
    trajs = np.stack([speed * scale * t, offset, np.arctan2(np.gradient(offset, axis=1), 1.0)], axis=-1)
    return CandidatePool(scene.token, planner, trajs, rng.uniform(0, 1, n),
                         rng.normal(0, 1, context_shape).astype(np.float32), scene_sha256(scene))


def sample_scenes(logs: int = 2, per_log: int = 3, seed: int = 7) -> tuple[list[Scene], list[CandidatePool]]:
    """The sample_tiny content: ``logs`` x ``per_log`` chained scenes (0.5 s apart) and one pool each."""
    rng = np.random.default_rng(seed)
    scenes, pools = [], []
    for li in range(logs):
        log = f"sample-log-{li:02d}"
        prev = ""
        for si in range(per_log):
            token = f"{log}-scene-{si:03d}"
            scene = synthetic_scene(rng, token, log, previous_token=prev, split=("train", "val")[li % 2],
                                    timestamp_us=1_700_000_000_000_000 + li * 60_000_000 + si * 500_000)
            scenes.append(scene)
            pools.append(synthetic_pool(rng, scene))
            prev = token
    return scenes, pools


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("out", nargs="?", type=Path, default=DEFAULT_OUT, help=f"bag directory (default {DEFAULT_OUT})")
    parser.add_argument("--replace", "--force", dest="replace", action="store_true",
                        help="replace the bag files of an existing bag (other files there kept)")
    args = parser.parse_args(argv)
    scenes, pools = sample_scenes()
    try:  # an existing bag is refused unless --replace; the old one stays until the new one is complete
        n = write_scenes(args.out, scenes, pools=pools, replace=args.replace)
    except BagError as exc:
        print(f"make_sample_tiny: error: {exc}", file=sys.stderr)
        return 1
    size = sum(p.stat().st_size for p in args.out.iterdir())
    print(f"wrote {n} messages ({len(scenes)} scenes, {len(pools)} pools) to {args.out} ({size / 1024:.1f} KiB)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
