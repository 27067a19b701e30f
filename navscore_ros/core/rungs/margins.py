"""Margins (paper §4 step 1): what the margins are measured on (the evaluator E: identity or NAVSIM's
simulator), the lateral margin to the drivable-area boundary and the longitudinal bumper gap to a lead
vehicle. The drivable area is the metric's own (``metric.DrivableArea``), so margin < 0 exactly where DAC
fails on the same states."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import shapely

from navscore_ros.core import geometry, sim
from navscore_ros.core.metric import DrivableArea
from navscore_ros.core.metric.maps import overlaps_ego_at_t0
from navscore_ros.core.rungs.families import arc_lengths, with_origin
from navscore_ros.core.rungs.sections import (
    ALL_STEPS,
    DEFAULT_LONGITUDINAL,
    WAYPOINT_STEPS,
    LongitudinalConfig,
    RungError,
)
from navscore_ros.core.scene import SIM_DT, TRAJ_DT, TRAJ_STEPS, AgentType, Scene

if TYPE_CHECKING:  # config.py sits above the design registry, which reads this module
    from navscore_ros.core.rungs.config import RungConfig


@dataclass(frozen=True)
class Evaluated:
    """What the margins are measured on: rear-axle poses (B, T, 3) at agent-grid steps (T,) (10 Hz index)."""

    poses: np.ndarray
    steps: np.ndarray

    def take(self, index: slice | np.ndarray) -> Evaluated:
        return Evaluated(self.poses[index], self.steps)


Evaluator = Callable[[np.ndarray], Evaluated]


def identity_evaluator() -> Evaluator:
    """E = identity: margins on the 8 designed waypoints themselves."""

    def evaluate(trajectories: np.ndarray) -> Evaluated:
        return Evaluated(np.asarray(trajectories, dtype=np.float64)[..., :3], WAYPOINT_STEPS)

    return evaluate


def sim_evaluator(scene: Scene, steps: str = "all") -> Evaluator:
    """E = sim: NAVSIM's LQR + kinematic bicycle rollout (``sim.simulate``), one batched call.

    steps: "all" = margins on all 41 states (what DAC and NC test), "waypoints" = on the 8 waypoint times.
    """
    velocity, acceleration = scene.ego.velocity, scene.ego.acceleration
    index = ALL_STEPS if steps == "all" else WAYPOINT_STEPS

    def evaluate(trajectories: np.ndarray) -> Evaluated:
        states = sim.simulate(np.asarray(trajectories, dtype=np.float64), velocity, acceleration)
        return Evaluated(states[:, index, :3], index)

    return evaluate


class CountingEvaluator:
    """Wraps an evaluator and counts calls and simulated trajectories (``navscore bench rungs``)."""

    def __init__(self, evaluator: Evaluator):
        self.evaluator = evaluator
        self.calls = 0
        self.trajectories = 0

    def __call__(self, trajectories: np.ndarray) -> Evaluated:
        self.calls += 1
        self.trajectories += len(trajectories)
        return self.evaluator(trajectories)


def make_evaluator(scene: Scene, cfg: RungConfig, evaluator: str | Evaluator | None = None) -> Evaluator:
    """The configured evaluator (``cfg.evaluator``), or the given name / callable."""
    evaluator = cfg.evaluator if evaluator is None else evaluator
    if callable(evaluator):
        return evaluator
    if evaluator == "sim":
        return sim_evaluator(scene, cfg.sim_steps)
    if evaluator == "identity":
        return identity_evaluator()
    raise RungError(f"scene {scene.token!r}: unknown evaluator {evaluator!r} (sim | identity)")


def lateral_margin(evaluated: Evaluated, area: DrivableArea, pad: float = 10.0,
                   vehicle: sim.VehicleParameters = sim.PACIFICA) -> np.ndarray:
    """M_lat: min over steps and the 4 corners of the signed boundary distance, (B,) [m]."""
    corners = sim.footprint_corners(evaluated.poses, vehicle)  # (B, T, 4, 2)
    return area.signed_distance(corners, pad).min(axis=(-1, -2))


def lateral_clearances(evaluated: Evaluated, area: DrivableArea, pad: float = 10.0,
                       vehicle: sim.VehicleParameters = sim.PACIFICA) -> np.ndarray:
    """Per step (B, T): min over the 4 corners of the signed boundary distance (the margin before its
    min over steps; what a margin profile draws over the horizon)."""
    corners = sim.footprint_corners(evaluated.poses, vehicle)  # (B, T, 4, 2)
    return area.signed_distance(corners, pad).min(axis=-1)


def lateral_normal(human: np.ndarray, area: DrivableArea,
                   vehicle: sim.VehicleParameters = sim.PACIFICA) -> tuple[np.ndarray, float]:
    """n: unit vector from the nearest boundary point into the drivable area, at the waypoint-footprint
    corner of closest approach; also that corner's signed distance."""
    corners = sim.footprint_corners(human, vehicle).reshape(-1, 2)
    sd = area.signed_distance(corners, pad=1e6)
    i = int(np.argmin(np.abs(sd)))
    corner = corners[i]
    foot = area.nearest_boundary_point(corner)
    vec = corner - foot
    norm = float(np.hypot(*vec))
    if norm > 1e-6:
        n = vec / norm * (1.0 if sd[i] >= 0 else -1.0)
    else:  # the corner sits on the boundary: gradient of the signed distance
        eps = 0.05
        gx = area.signed_distance(corner + [[eps, 0], [-eps, 0]], 1e6)
        gy = area.signed_distance(corner + [[0, eps], [0, -eps]], 1e6)
        g = np.array([gx[0] - gx[1], gy[0] - gy[1]])
        n = g / max(float(np.hypot(*g)), 1e-12)
    return n, float(sd[i])


@dataclass(frozen=True)
class Lead:
    """The chosen lead vehicle: track index and id, box corners (41, 4, 2), centres (41, 2), valid (41,)."""

    index: int
    track_id: str
    corners: np.ndarray
    centers: np.ndarray
    valid: np.ndarray


def choose_lead(scene: Scene, human: np.ndarray, extension: float,
                cfg: LongitudinalConfig = DEFAULT_LONGITUDINAL,
                vehicle: sim.VehicleParameters = sim.PACIFICA) -> Lead | None:
    """Nearest track ahead whose box overlaps the human path corridor at some step: the smallest
    along-path distance (its centre's station minus the human's own station at the same step, > 0)."""
    agents = scene.agents
    wanted = np.isin(agents.types, [AgentType[t].value for t in cfg.lead_types])
    if not wanted.any():
        return None
    idx = np.flatnonzero(wanted)
    st = agents.states[idx]  # (A, 41, 5)
    corners = geometry.oriented_box_corners(st[..., :2], st[..., 2], agents.length[idx, None] / 2,
                                            agents.width[idx, None] / 2)  # (A, 41, 4, 2)
    pts = with_origin(human)
    end = pts[-1]
    reach = extension + vehicle.front_length
    path = np.vstack([pts[:, :2], end[:2] + reach * np.array([np.cos(end[2]), np.sin(end[2])])])
    keep = np.concatenate([[True], np.linalg.norm(np.diff(path, axis=0), axis=1) > 1e-9])
    line = shapely.LineString(path[keep])
    corridor = line.buffer(vehicle.half_width + cfg.corridor_margin, cap_style="flat")
    shapely.prepare(corridor)
    # boxes whose bounds miss the corridor's cannot overlap it: only the others are asked to shapely
    x0, y0, x1, y1 = corridor.bounds
    lo, hi = corners.min(axis=-2), corners.max(axis=-2)  # (A, 41, 2)
    near = agents.valid[idx] & (hi[..., 0] >= x0) & (lo[..., 0] <= x1) & (hi[..., 1] >= y0) & (lo[..., 1] <= y1)
    overlap = np.zeros(near.shape, bool)
    overlap[near] = shapely.intersects(corridor, shapely.polygons(corners[near]))
    touching_t0 = overlaps_ego_at_t0(corners[:, 0], agents.valid[idx, 0], vehicle)
    ok = overlap & ~touching_t0[:, None]
    # the human's own rear-axle station at each 10 Hz step (linear in time between its poses)
    human_station = np.interp(ALL_STEPS * SIM_DT, np.arange(TRAJ_STEPS + 1) * TRAJ_DT,
                              np.concatenate([[0.0], arc_lengths(human)]))
    ahead = np.full(ok.shape, -np.inf)  # the centre's station minus the human's own at that step
    steps = np.nonzero(ok)[1]
    ahead[ok] = shapely.line_locate_point(line, shapely.points(st[..., :2][ok])) - human_station[steps]
    ok &= ahead > 1e-6
    score = np.where(ok, ahead, np.inf).min(axis=1)
    if not np.isfinite(score).any():
        return None
    a = int(np.argmin(score))
    i = int(idx[a])
    return Lead(i, agents.ids[i], corners[a], st[a, :, :2], agents.valid[i].copy())


def bumper_gaps(evaluated: Evaluated, lead: Lead, vehicle: sim.VehicleParameters = sim.PACIFICA) -> np.ndarray:
    """Gap (B, T) from the ego front bumper line to the lead box inside the ego's lateral band; +inf at
    steps that do not count (lead invalid, outside the band, or its centre not ahead of the rear axle)."""
    poses = evaluated.poses
    corners = lead.corners[evaluated.steps]  # (T, 4, 2)
    centers = lead.centers[evaluated.steps]
    valid = lead.valid[evaluated.steps]
    c, s = np.cos(poses[..., 2])[..., None], np.sin(poses[..., 2])[..., None]
    d = corners[None] - poses[..., None, :2]  # (B, T, 4, 2)
    u = c * d[..., 0] + s * d[..., 1]
    w = -s * d[..., 0] + c * d[..., 1]
    hw = vehicle.half_width
    cand = [np.where(np.abs(w) <= hw, u, np.inf)]
    u2, w2 = np.roll(u, -1, axis=-1), np.roll(w, -1, axis=-1)
    dw = w2 - w
    safe = np.where(np.abs(dw) > 1e-12, dw, 1.0)
    for line in (hw, -hw):
        t = (line - w) / safe
        hit = (np.abs(dw) > 1e-12) & (t >= 0.0) & (t <= 1.0)
        cand.append(np.where(hit, u + t * (u2 - u), np.inf))
    min_u = np.min(np.concatenate(cand, axis=-1), axis=-1)  # (B, T)
    dc = centers[None] - poses[..., :2]
    ahead = (c[..., 0] * dc[..., 0] + s[..., 0] * dc[..., 1]) > 0.0
    counted = valid[None] & np.isfinite(min_u) & ahead
    return np.where(counted, min_u - vehicle.front_length, np.inf)


def longitudinal_margin(evaluated: Evaluated, lead: Lead, vehicle: sim.VehicleParameters = sim.PACIFICA) -> np.ndarray:
    """M_lon: minimum bumper gap over counted steps, (B,) [m]; +inf where no step counts."""
    return bumper_gaps(evaluated, lead, vehicle).min(axis=-1)
