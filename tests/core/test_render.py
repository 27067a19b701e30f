"""render_scene: a hand-made procedural-like scene and a real imported scene render to readable PNGs."""

from __future__ import annotations

from dataclasses import dataclass

import matplotlib.image as mpimg
import numpy as np
import pytest

from navscore_ros.core.data.scenarionet import load_scenario, scenario_to_scenes
from navscore_ros.core.render import COLORS, render_scene
from navscore_ros.core.scene import AgentType, CandidatePool, MapPolygon, MapType, Scene, TrafficLight
from tests.scenes import SIM_TIMES, build_scene, car, rect, straight_road


@dataclass
class Rung:
    trajectory: np.ndarray
    design: str
    index: int
    masked: bool = False


def _straight(speed: float, lateral: float = 0.0, n: int = 8) -> np.ndarray:
    t = 0.5 * np.arange(1, n + 1)
    return np.column_stack([speed * t, lateral * t / t[-1], np.zeros(n)])


def hand_made_scene() -> Scene:
    """A two-lane road with an oncoming lane, a junction connector with a red light, a lead car, a cone."""
    polys = (
        MapPolygon("road", MapType.ROADBLOCK, rect(-30, 80, -5.25, 5.25), holes=(rect(60, 70, 3, 5),)),
        MapPolygon("junction", MapType.INTERSECTION, rect(80, 100, -10, 10)),
        MapPolygon("lane_ego", MapType.LANE, rect(-30, 80, -1.75, 1.75)),
        MapPolygon("lane_left", MapType.LANE, rect(-30, 80, 1.75, 5.25)),
        MapPolygon("lane_oncoming", MapType.LANE, rect(-30, 80, -5.25, -1.75)),
        MapPolygon("conn_straight", MapType.LANE_CONNECTOR, rect(80, 100, -1.75, 1.75)),
    )
    t = SIM_TIMES
    agents = [car(20 + 6 * t - 0.5 * t**2, vx=6 - t, id="lead"),  # braking
              car(70.0, -3.5, heading=np.pi, vx=-8.0, length=4.8, width=2.0, height=1.7, id="oncoming"),
              car(35.0, 1.2, length=0.4, width=0.4, height=0.7, kind=AgentType.TRAFFIC_CONE, id="cone")]
    red = np.zeros(41, bool)
    red[:25] = True
    lmap = straight_road(*polys, route=["lane_ego", "conn_straight"], centerline_x=np.linspace(-30, 100, 50),
                         lights=[TrafficLight("conn_straight", red)])
    return build_scene("handmade0000001", speed=7.0, map=lmap, agents=agents, human=_straight(6.5),
                       log_name="handmade_log", split="test")


def _colours(path) -> np.ndarray:
    img = mpimg.imread(path)[..., :3]
    return np.unique((img * 255).astype(np.uint8).reshape(-1, 3), axis=0)


def _has_colour(path, hex_colour: str, tol: int = 6) -> bool:
    img = (mpimg.imread(path)[..., :3] * 255).astype(int).reshape(-1, 3)
    rgb = np.array([int(hex_colour[i:i + 2], 16) for i in (1, 3, 5)])
    return bool(np.any(np.abs(img - rgb).max(axis=1) <= tol))


def test_hand_made_scene_with_overlays(tmp_path):
    scene = hand_made_scene()
    pool = CandidatePool(scene.token, "toy", np.stack([_straight(v, y) for v in (4, 6, 8) for y in (-2, 0, 2)]),
                         np.arange(9.0), np.zeros((1, 4), np.float32))
    rungs = [Rung(_straight(6.5, y), "lateral", k, masked=(k == 2)) for k, y in enumerate((-3, -1.5, 1.5, 3))]
    rungs += [Rung(_straight(v), "longitudinal", k) for k, v in enumerate((3.0, 9.0))]
    plain = render_scene(scene, tmp_path / "plain.png")
    full = render_scene(scene, tmp_path / "sub" / "full.png", pool=pool, rungs=rungs, selection=rungs[1],
                        title="hand-made")
    assert plain.is_file() and full.is_file() and full.parent.name == "sub"
    assert len(_colours(plain)) > 50 and len(_colours(full)) > len(_colours(plain))
    # the overlays really are drawn: the selection colour appears only when a selection is given
    assert _has_colour(full, COLORS["selection"]) and not _has_colour(plain, COLORS["selection"])
    assert _has_colour(full, COLORS["pick"]) and not _has_colour(plain, COLORS["pick"])
    assert _has_colour(plain, COLORS["ego"])
    # a bare (8, 3) array is a valid selection too; a pool of another scene is refused
    render_scene(scene, tmp_path / "sel.png", selection=_straight(5.0), extent=(-20, 60, -20, 20))
    other = CandidatePool("other", "toy", pool.trajectories, pool.planner_scores, pool.context)
    with pytest.raises(ValueError, match="other"):
        render_scene(scene, tmp_path / "bad.png", pool=other)


def test_real_imported_scene(tmp_path, scenarionet_dir):
    path = scenarionet_dir / "sd_nuscenes_v1.0-mini_scene-0061.pkl"
    scene = scenario_to_scenes(load_scenario(path), str(path))[5]
    out = render_scene(scene, tmp_path / "real.png", selection=scene.human_trajectory)
    assert out.stat().st_size > 20_000
    assert len(_colours(out)) > 100
    assert _has_colour(out, COLORS["drivable"]) and _has_colour(out, COLORS["selection"])
