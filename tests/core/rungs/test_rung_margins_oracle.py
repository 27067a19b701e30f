"""Independent check of the rung margins: ``Rung.achieved_margin`` re-measured with plain shapely.

``rungs.generate_rungs`` measures its own margins (``rungs.lateral_margin`` / ``longitudinal_margin`` on
``sim.simulate``); the other rung tests re-measure with that same code. Here every emitted rung (designed
and random, both designs) is simulated with the oracle's simulator (``navscore_ros.core.oracle``, which
shares no code with ``sim`` / ``rungs``) and both margins are measured from the definitions in the rungs
docstring with shapely objects, one state at a time:

- ego box of a rear-axle pose (x, y, h): Chrysler Pacifica, 5.176 m x 2.297 m, centre 1.461 m ahead of
  the rear axle, front bumper 4.049 m ahead (numbers written here, checked against the oracle's);
- lateral (rule DAC, E = sim, all 41 states): min over states and the 4 corners of the signed distance
  to the boundary of the shapely union of the ROADBLOCK / INTERSECTION / CARPARK_AREA polygons, positive
  inside (the union's ``contains``). rungs clips its boundary to the points' box +- ``boundary_pad``
  (config, 10 m), so its margins are exact within +-pad and read +-pad beyond: compared clipped;
- longitudinal (rule NC): for the scene's lead track (``SceneRungs.lead_id``), at every step where it is
  valid and its centre is ahead of the ego's rear axle, the lead box polygon is intersected with the
  ego's lateral band (|lateral| <= half width in the ego frame at that step, a long shapely rectangle);
  if they meet, gap = min longitudinal coordinate of the intersection (ego frame, from the rear axle)
  minus 4.049 m; margin = min over such steps, +inf if none.

Both must equal ``achieved_margin`` within 1e-6 m, on real (``bags/nuscenes_mini``) and procedural
(``bags/procedural_test``) scenes with the shipped dd20 planner's pools (the fallback pool emits no
longitudinal rungs). ``SCENES`` picks the stretches of the bags where each clause of the definitions
matters: lead vehicles (nuscenes 5-13, 19; procedural 48-59: ~70 longitudinal rungs per bag with the
random ones), the only rung of either bag (dd20) whose lead box meets the band behind the rear axle
(procedural 70), car parks that carry the lateral margin (procedural 252-256); ~450 rungs in all, the
counts asserted. (No rung here has |lateral margin| > 10 m: the clipping is followed, not exercised.)
Each clause was checked to make the test fail when changed here. The rule agreement that follows from the definitions is checked on ``labeling.label``: lateral
margin < 0 <=> DAC = 0, and NC = 0 for every longitudinal violation rung (target < 0).
"""

from __future__ import annotations

import itertools
import math
from collections import Counter
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pytest
import shapely
from shapely.geometry import Point, Polygon
from shapely.ops import unary_union
from shapely.validation import make_valid

from navscore_ros.core import labeling, oracle, rungs
from navscore_ros.core.data.bags import read_scenes
from navscore_ros.core.scene import MapType, Scene

ROOT = Path(__file__).resolve().parents[3]
# Scene indices per bag (see the module docstring): lead vehicles (nuscenes 5-13, 19; procedural 48-59), a
# random longitudinal rung whose lead box is in the band behind the rear axle at some step (procedural 70),
# car parks that carry the lateral margin (procedural 252-256).
SCENES = {"nuscenes_mini": (range(0, 20),), "procedural_test": (range(44, 60), range(70, 71), range(252, 257))}
TOL = 1e-6  # m
BAND_REACH = 1000.0  # m: half length of the ego's lateral band rectangle

# Chrysler Pacifica (NAVSIM's ego), rear-axle referenced
LENGTH, WIDTH = 5.176, 2.297
CENTER_AHEAD = 1.461  # rear axle -> box centre
FRONT = 4.049  # rear axle -> front bumper
DRIVABLE = (MapType.ROADBLOCK, MapType.INTERSECTION, MapType.CARPARK_AREA)


def test_vehicle_numbers_match_the_oracle():
    assert (oracle.HALF_LENGTH, oracle.HALF_WIDTH, oracle.CENTER_OFFSET) == (LENGTH / 2, WIDTH / 2, CENTER_AHEAD)
    assert math.isclose(CENTER_AHEAD + LENGTH / 2, FRONT, abs_tol=1e-12)
    assert math.isclose(oracle.FRONT_BUMPER, FRONT, abs_tol=1e-12)


def ego_corners(x: float, y: float, h: float) -> list[tuple[float, float]]:
    c, s = math.cos(h), math.sin(h)
    cx, cy = x + CENTER_AHEAD * c, y + CENTER_AHEAD * s
    return [(cx + lon * LENGTH / 2 * c - lat * WIDTH / 2 * s, cy + lon * LENGTH / 2 * s + lat * WIDTH / 2 * c)
            for lon, lat in ((1, 1), (-1, 1), (-1, -1), (1, -1))]


def box_polygon(x: float, y: float, h: float, length: float, width: float) -> Polygon:
    c, s = math.cos(h), math.sin(h)
    return Polygon([(x + lon * length / 2 * c - lat * width / 2 * s, y + lon * length / 2 * s + lat * width / 2 * c)
                    for lon, lat in ((1, 1), (-1, 1), (-1, -1), (1, -1))])


def drivable_area(scene: Scene):
    polys = []
    for p in scene.map.polygons:
        if MapType(p.type) in DRIVABLE:
            poly = Polygon(p.exterior, list(p.holes))
            polys.append(poly if poly.is_valid else make_valid(poly))
    return unary_union(polys)


def simulate(scene: Scene, trajectory: np.ndarray) -> np.ndarray:
    """(41, 3) rear-axle poses of NAVSIM's rollout, by the oracle's simulator."""
    return oracle.simulate_one(oracle.resample(trajectory), scene.ego.velocity, scene.ego.acceleration)[:, :3]


def lateral_margin(area, boundary, poses: np.ndarray) -> float:
    worst = math.inf
    for x, y, h in poses:
        for corner in ego_corners(x, y, h):
            pt = Point(corner)
            d = pt.distance(boundary)
            worst = min(worst, d if area.contains(pt) else -d)
    return worst


def longitudinal_margin(scene: Scene, lead: int, poses: np.ndarray) -> float:
    ag = scene.agents
    worst = math.inf
    for t, (x, y, h) in enumerate(poses):
        if not ag.valid[lead, t]:
            continue
        lx, ly, lh = ag.states[lead, t, :3]
        c, s = math.cos(h), math.sin(h)
        if (lx - x) * c + (ly - y) * s <= 0.0:  # lead centre not ahead of the rear axle
            continue
        band = Polygon([(x + u * c - v * s, y + u * s + v * c)
                        for u, v in ((BAND_REACH, WIDTH / 2), (-BAND_REACH, WIDTH / 2),
                                     (-BAND_REACH, -WIDTH / 2), (BAND_REACH, -WIDTH / 2))])
        part = box_polygon(lx, ly, lh, ag.length[lead], ag.width[lead]).intersection(band)
        if part.is_empty:
            continue
        # a convex piece (or a segment / point where the box touches the band's edge): min u at a vertex
        us = [(px - x) * c + (py - y) * s for px, py in shapely.get_coordinates(part)]
        worst = min(worst, min(us) - FRONT)
    return worst


def _deviation(mine: float, theirs: float) -> float:
    if math.isinf(mine) or math.isinf(theirs):
        return 0.0 if mine == theirs else math.inf
    return abs(mine - theirs)


@dataclass(frozen=True)
class Checked:
    """One emitted rung, measured both ways."""

    bag: str
    token: str
    rung: rungs.Rung
    mine: float  # margin measured here (lateral: unclipped)
    deviation: float  # |mine (clipped like rungs, lateral) - achieved_margin|
    dac: float  # labeling.label's DAC / NC of the rung
    nc: float
    sim_deviation: float  # max |oracle poses - labeling's simulated poses|

    @property
    def base(self) -> str:
        return self.rung.design.removeprefix("random_")

    def __str__(self) -> str:
        return (f"{self.bag} {self.token} {self.rung.design}[{self.rung.index}]: margin {self.mine:.9f} m (shapely) vs "
                f"achieved {self.rung.achieved_margin:.9f} m (rungs), DAC {self.dac}, NC {self.nc}")


@pytest.fixture(scope="module")
def checked() -> list[Checked]:
    from navscore_ros.core.planners.learned import load_planner

    cfg = replace(rungs.load_config(), designs=rungs.DESIGNS + rungs.RANDOM_DESIGNS)
    pad = cfg.lateral.boundary_pad
    planner = load_planner(profile="dd20")
    out = []
    for bag, ranges in SCENES.items():
        wanted = sorted({i for r in ranges for i in r})
        stream = enumerate(itertools.islice(read_scenes(ROOT / "bags" / bag), wanted[-1] + 1))
        scenes = [scene for i, scene in stream if i in wanted]
        for scene, pool in zip(scenes, planner.propose_batch(scenes), strict=True):
            result = rungs.generate_rungs(scene, pool.trajectories, cfg)
            emitted = result.emitted
            if not emitted:
                continue
            labels = labeling.label(scene, np.stack([r.trajectory for r in emitted]))
            area = drivable_area(scene)
            boundary = area.boundary
            lead = None if result.lead_id is None else scene.agents.ids.index(result.lead_id)
            for j, rung in enumerate(emitted):
                poses = simulate(scene, rung.trajectory)
                if rung.design.endswith("lateral"):
                    mine = lateral_margin(area, boundary, poses)
                    dev = _deviation(float(np.clip(mine, -pad, pad)), rung.achieved_margin)
                else:
                    assert lead is not None, f"{bag} {scene.token}: longitudinal rung without a lead"
                    mine = longitudinal_margin(scene, lead, poses)
                    dev = _deviation(mine, rung.achieved_margin)
                out.append(Checked(bag, scene.token, rung, mine, dev, float(labels.DAC[j]), float(labels.NC[j]),
                                   float(np.abs(poses - labels.states[j, :, :3]).max())))
    return out


def test_every_design_is_checked_on_both_bags(checked):
    count = Counter((c.bag, c.rung.design) for c in checked)
    worst = {k: max(c.deviation for c in checked if (c.bag, c.rung.design) == k) for k in count}
    print("rungs checked:", dict(count), "largest deviation [m]:", {k: f"{v:.1e}" for k, v in worst.items()})
    for bag in SCENES:
        for design in ("lateral", "random_lateral"):
            assert count[bag, design] >= 40, (bag, design, dict(count))
        for design in ("longitudinal", "random_longitudinal"):
            assert count[bag, design] >= 20, (bag, design, dict(count))


def test_oracle_simulator_agrees_with_the_labeler(checked):
    assert max(c.sim_deviation for c in checked) < 1e-6, max(c.sim_deviation for c in checked)


def test_achieved_margins_match_shapely(checked):
    bad = [f"{c} |diff| {c.deviation:.3g} m" for c in checked if not c.deviation <= TOL]
    assert not bad, f"{len(bad)} of {len(checked)} rungs:\n" + "\n".join(bad[:10])


def test_lateral_margin_sign_is_dac(checked):
    lateral = [c for c in checked if c.base == "lateral" and abs(c.mine) >= TOL]  # |m| < TOL: a corner on the edge
    assert len(lateral) >= 200
    bad = [str(c) for c in lateral if (c.mine < 0) != (c.dac == 0.0)]
    assert not bad, "\n".join(bad[:10])


def test_longitudinal_violations_fail_nc(checked):
    violations = [c for c in checked if c.rung.design == "longitudinal" and c.rung.target_margin < 0]
    assert len(violations) >= 40
    bad = [str(c) for c in violations if not (c.mine < 0 and c.nc == 0.0)]
    assert not bad, "\n".join(bad[:10])
