"""Designed training samples ("rungs", paper §4 and Algorithm 1): ROS-free, batched.

A *rung* is a perturbed copy of the logged human trajectory ``tau_h`` whose rule margin sits at a
prescribed distance from violating a rule. Two designs share one construction:

- **lateral** (rule: DAC): the path bends toward the nearest drivable-area boundary;
- **longitudinal** (rule: NC, TTC): the ego advances along its own path toward a lead vehicle.

The five steps of the paper, and the choices this module makes where the paper leaves room (every
one of them is a field of :class:`RungConfig`, loaded from ``config/rungs.yaml``; see also
``docs/RUNGS.md``):

1. **Measure** the margin (metres, signed, negative = violation).

   - ``lateral_margin``: the signed distance of the swept ego footprint (its four corners) to the
     boundary of the drivable area (the union of ROADBLOCK, INTERSECTION and CARPARK_AREA polygons),
     positive inside, minimised over corners and steps. With the evaluator ``E = sim`` the corners are
     those of **all 41 simulated states** (t = 0 .. 4 s), exactly what DAC tests; with ``E = identity``
     they are the corners at the 8 waypoints (the paper's wording). ``sim_steps: waypoints`` restricts
     E = sim to the 8 waypoint times instead. Because DAC tests exactly these corners, margin < 0 <=>
     DAC = 0 on the evaluated states.
   - ``longitudinal_margin``: at every step, the ego's front bumper line (``front`` metres ahead of the
     rear axle along the heading) and the lead box are compared inside the ego's lateral band
     (|v| <= half width, in the ego's frame at that step): the gap is ``min u`` over the part of the
     lead box inside the band minus ``front``. Positive = clear distance ahead of the bumper line;
     negative = **penetration depth of the lead box behind the bumper line** (so -0.2/-0.6/-1.0 are
     contacts). A step counts only when the lead is valid, its box meets the band and its centre is
     ahead of the ego's rear axle (u > 0). The margin is the minimum over counted steps (+inf if none).
   - **Lead vehicle**: among tracks whose type is in ``lead_types`` (default VEHICLE) and whose box does
     not touch the ego at t0 (NAVSIM drops those), the ones whose box overlaps, at some valid step, the
     *path corridor*: the human path (rear axle, t0 origin through the 8 waypoints, extended along the
     final heading by the longitudinal range plus the bumper offset) buffered by half the ego width +
     ``corridor_margin`` (flat caps). The lead is the one *ahead of the human at the same step* with the
     smallest along-path distance (its centre's station on that path minus the human's rear-axle
     station at that step, > 0) over its overlapping steps, so a car catching up from behind is not a
     lead. None -> every longitudinal rung is masked with reason ``no_lead_vehicle``.

2. **Weight** the ramp ``w(s) = sbar^2 (3 - 2 sbar)``, ``sbar = clip(s / s0, 0, 1)``, with ``s_i`` the
   arc length of waypoint i along ``tau_h`` from the ego origin. The ramp scale is a **per-design**
   parameter (``lateral.ramp_s0``, ``longitudinal.ramp_s0``; default the paper's 10 m for both), read
   as ``ramp_scale``:

   - ``fixed`` (the paper): ``s0 = ramp_s0`` metres;
   - ``speed``: ``s0 = ramp_time * len(tau_h) / 4 s``, i.e. the ramp over the human's arc length scaled
     by its mean speed, so it completes ``ramp_time`` seconds into the horizon at any speed (4 s =
     at the last waypoint). Still fixed by the human path alone. Made for the longitudinal design under
     E = sim: NAVSIM's tracker follows the reference speed 1 s ahead without position feedback, so an
     advance finished inside the first second (the fixed 10 m ramp at > 10 m/s) is erased by the
     rollout (measured in docs/RUNGS.md).

3. **Build** the one-parameter families.

   - lateral: ``tau_d[i] = tau_h[i] + d w(s_i) n``. ``n`` is computed once per scene from the human's
     *waypoint* footprint (the geometry the family displaces, independent of E): at the corner of
     closest approach to the boundary, the unit vector from the nearest boundary point into the
     drivable area. ``d < 0`` carries the ego toward (and across) the boundary. Headings are recomputed
     from the offset path: ``heading_d[i] = heading_h[i] + (tangent angle of the offset path at i -
     tangent angle of the human path at i)`` (central differences over origin + waypoints), so d = 0
     reproduces tau_h exactly and a stationary human keeps its headings.
   - longitudinal: ``tau_d[i] = tau_h(s_i + d w(s_i))``, ``d >= 0``: the path (origin + waypoints, linear
     in position, heading linear between poses after unwrapping) is read at the advanced station;
     past its end the ego continues along the final heading.

4. **Envelope cap**: ``R = max_i len(tau_i) - len(tau_h)`` (polyline length from the origin through the
   8 waypoints) over the planner's proposals; ``R < min_headroom`` (0.5 m) masks every rung of the
   scene with reason ``headroom``. Each family's range is ``[0, cap]`` with ``cap = min(delta_max,
   largest |d| whose rung is no longer than the longest proposal)`` (``envelope_cap: length``, measured
   on the family itself, so the small lengthening of lateral offsets is capped too); ``envelope_cap:
   magnitude`` is Algorithm 1's literal ``min(delta_max, R)``.

5. **Targets**: lateral ``m1 = +min(0.30 m_h, 0.80)``, ``m_{k+1} = -clip(alpha_k m_h, l_k, u_k)`` with
   ``m_h = M_lat(E(tau_h))``; longitudinal ``(+0.5, -0.2, -0.6, -1.0)``. A human already off the drivable
   area (``m_h <= 0``) gets its lateral rungs masked with reason ``human_off_drivable`` (the schedule is
   defined relative to a positive clearance).

**Solver** (Algorithm 1, :func:`solve`): the grid ``Delta`` of ``n_grid`` magnitudes ``linspace(0, cap)``
(0 = the human itself, so the first hit always has a missing neighbour below it) for *every* design of
the scene is evaluated in **one** batched call of E; per target the first grid magnitude whose margin is
``<= m_k`` is the hit (none -> ``unreachable_in_range``; the hit is d = 0 -> ``human_within_target``,
since the rung would duplicate tau_h); then ``n_bisect`` bisection iterations between the hit and the
neighbour below it that misses, each iteration evaluating the midpoints of all K targets of all designs
in one batched call. The emitted delta is the hit side of the final bracket, so ``achieved <= target``
always holds; |achieved - target| shrinks with ``n_bisect`` (measured in the tests and docs/RUNGS.md).

**Random baseline** (:func:`random_baseline`): the same families, magnitudes drawn uniformly over the
same ranges ``[0, cap]`` (not solved), as many per design as the designed rungs the scene emits,
seeded by ``random_seed`` and the scene token.
"""

from __future__ import annotations

import math
import zlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, fields, replace
from pathlib import Path

import numpy as np
import shapely

from navscore_ros.core import sim
from navscore_ros.core.scene import TRAJ_STEPS, AgentType, MapType, Scene, SceneValidationError, validate_trajectories

DESIGNS = ("lateral", "longitudinal")
RANDOM_DESIGNS = ("random_lateral", "random_longitudinal")
RULE_OF_DESIGN = {"lateral": "DAC", "longitudinal": "NC"}
WAYPOINT_STEPS = np.arange(1, TRAJ_STEPS + 1) * 5  # agent-grid (10 Hz) index of each waypoint time
ALL_STEPS = np.arange(41)

# Mask reasons (Rung.reason); "" for an emitted rung.
HEADROOM = "headroom"
NO_LEAD = "no_lead_vehicle"
UNREACHABLE = "unreachable_in_range"
AT_ZERO = "human_within_target"
OFF_DRIVABLE = "human_off_drivable"
NO_HUMAN = "no_human_trajectory"
NO_AREA = "no_drivable_area"
MASK_REASONS = (HEADROOM, NO_LEAD, UNREACHABLE, AT_ZERO, OFF_DRIVABLE, NO_HUMAN, NO_AREA)
RAMP_SCALES = ("fixed", "speed")
HORIZON_S = TRAJ_STEPS * 0.5  # 4 s: the time of the last waypoint


class RungError(ValueError):
    """A bad rung request (no human trajectory, empty pool, NaN poses, bad config); names scene and field."""


# ----------------------------------------------------------------------------------------- config
@dataclass(frozen=True)
class LateralConfig:
    """Lateral design: target schedule (paper eq. lattargets), range and margin details."""

    near_miss_fraction: float = 0.30  # m1 = +min(fraction * m_h, cap)
    near_miss_cap: float = 0.80
    alpha: tuple[float, ...] = (0.10, 0.25, 0.50)
    floors: tuple[float, ...] = (0.15, 0.35, 0.60)
    caps: tuple[float, ...] = (0.40, 0.80, 1.40)
    delta_max: float = 6.0  # largest offset magnitude tried [m] (before the envelope cap)
    envelope_cap: str = "length"  # "length" (rung no longer than the longest proposal) | "magnitude" (|d| <= R)
    ramp_s0: float = 10.0  # ramp scale s0 [m] (ramp_scale: fixed)
    ramp_scale: str = "fixed"  # "fixed" (s0 = ramp_s0) | "speed" (s0 = ramp_time * len(tau_h) / 4 s)
    ramp_time: float = 4.0  # ramp_scale: speed: the ramp completes this many seconds into the horizon [s]
    boundary_pad: float = 10.0  # boundary clipped to the evaluated points' box +- pad: margins exact up to pad


@dataclass(frozen=True)
class LongitudinalConfig:
    """Longitudinal design: bumper-gap targets, range and lead-vehicle choice."""

    targets: tuple[float, ...] = (0.5, -0.2, -0.6, -1.0)
    delta_max: float = 20.0  # largest station advance tried [m] (before the envelope cap)
    envelope_cap: str = "length"
    ramp_s0: float = 10.0  # ramp scale s0 [m] (ramp_scale: fixed)
    ramp_scale: str = "fixed"  # "fixed" (s0 = ramp_s0) | "speed" (s0 = ramp_time * len(tau_h) / 4 s)
    ramp_time: float = 4.0  # ramp_scale: speed: the ramp completes this many seconds into the horizon [s]
    corridor_margin: float = 0.3  # path corridor = human path +- (half ego width + this) [m]
    lead_types: tuple[str, ...] = ("VEHICLE",)


@dataclass(frozen=True)
class RungConfig:
    """Every parameter of the rung generator; ``load_config`` reads it from ``config/rungs.yaml``."""

    min_headroom: float = 0.5  # R below this masks the scene [m]
    n_grid: int = 16  # N_Delta trial magnitudes per design, 0 included
    n_bisect: int = 6  # bisection iterations after the grid (bracket = grid step / 2^n_bisect)
    evaluator: str = "sim"  # "sim" | "identity"
    sim_steps: str = "all"  # E = sim: margins on "all" 41 states or the 8 "waypoints" times
    designs: tuple[str, ...] = DESIGNS
    random_seed: int = 0
    lateral: LateralConfig = field(default_factory=LateralConfig)
    longitudinal: LongitudinalConfig = field(default_factory=LongitudinalConfig)

    def __post_init__(self):
        problems = []
        if self.n_grid < 2:
            problems.append(f"n_grid must be >= 2, got {self.n_grid}")
        if self.n_bisect < 0:
            problems.append(f"n_bisect must be >= 0, got {self.n_bisect}")
        if self.evaluator not in ("sim", "identity"):
            problems.append(f"evaluator must be 'sim' or 'identity', got {self.evaluator!r}")
        if self.sim_steps not in ("all", "waypoints"):
            problems.append(f"sim_steps must be 'all' or 'waypoints', got {self.sim_steps!r}")
        for d in self.designs:
            if d not in DESIGNS + RANDOM_DESIGNS:
                problems.append(f"unknown design {d!r} (known: {DESIGNS + RANDOM_DESIGNS})")
        lat, lon = self.lateral, self.longitudinal
        if not (len(lat.alpha) == len(lat.floors) == len(lat.caps)):
            problems.append("lateral.alpha, floors and caps must have the same length")
        if any(lo > hi for lo, hi in zip(lat.floors, lat.caps, strict=False)):
            problems.append("lateral.floors must be <= lateral.caps")
        for name, d in (("lateral", lat), ("longitudinal", lon)):
            if d.envelope_cap not in ("length", "magnitude"):
                problems.append(f"{name}.envelope_cap must be 'length' or 'magnitude', got {d.envelope_cap!r}")
            if not d.ramp_s0 > 0:
                problems.append(f"{name}.ramp_s0 must be > 0, got {d.ramp_s0}")
            if d.ramp_scale not in RAMP_SCALES:
                problems.append(f"{name}.ramp_scale must be one of {RAMP_SCALES}, got {d.ramp_scale!r}")
            if not d.ramp_time > 0:
                problems.append(f"{name}.ramp_time must be > 0, got {d.ramp_time}")
        if list(lon.targets) != sorted(lon.targets, reverse=True):
            problems.append("longitudinal.targets must decrease (m1 > ... > mK)")
        for t in lon.lead_types:
            if t not in AgentType.__members__:
                problems.append(f"longitudinal.lead_types: unknown type {t!r}")
        if problems:
            raise RungError("rung config: " + "; ".join(problems))


def _from_dict(cls, data: dict, where: str):
    known = {f.name for f in fields(cls)}
    unknown = set(data) - known
    if cls is RungConfig and "s0" in unknown:
        raise RungError(f"{where}: 's0' is now per design: set lateral.ramp_s0 and longitudinal.ramp_s0")
    if unknown:
        raise RungError(f"{where}: unknown keys {sorted(unknown)} (known: {sorted(known)})")
    out = {}
    for f in fields(cls):
        if f.name not in data:
            continue
        value = data[f.name]
        if f.name == "lateral":
            value = _from_dict(LateralConfig, value or {}, f"{where}.lateral")
        elif f.name == "longitudinal":
            value = _from_dict(LongitudinalConfig, value or {}, f"{where}.longitudinal")
        elif isinstance(value, list):
            value = tuple(value)
        out[f.name] = value
    return cls(**out)


def config_from_dict(data: dict, where: str = "rung config") -> RungConfig:
    """Build a RungConfig from a (YAML) mapping; unknown keys are an error naming the key."""
    return _from_dict(RungConfig, dict(data or {}), where)


def load_config(path: str | Path | None = None) -> RungConfig:
    """Read ``config/rungs.yaml`` (its ``rungs:`` mapping, or the whole file); None = the repo's file."""
    import yaml

    path = Path(path) if path is not None else Path(__file__).resolve().parents[2] / "config" / "rungs.yaml"
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as exc:
        raise RungError(f"{path}: not valid YAML: {exc}") from None
    if "rungs" in data:
        data = data["rungs"]
    return config_from_dict(data, str(path))


# ----------------------------------------------------------------------------------------- vehicle
def _vehicle(vehicle=None):
    """The ego's box (``sim.PACIFICA`` unless given): footprints come from ``sim.footprint_corners``."""
    return vehicle if vehicle is not None else sim.PACIFICA


def footprint_corners(poses: np.ndarray, vehicle=None) -> np.ndarray:
    """Corners (..., 4, 2), ring order FL, RL, RR, FR, of rear-axle poses (..., 3) (``sim.footprint_corners``)."""
    return sim.footprint_corners(poses, _vehicle(vehicle))


def _box_corners(center: np.ndarray, heading: np.ndarray, length, width) -> np.ndarray:
    """Corners (..., 4, 2) of boxes with centres (..., 2), headings (...) and sizes broadcastable to (...)."""
    c, s = np.cos(heading), np.sin(heading)
    lon = np.array([1.0, -1.0, -1.0, 1.0]) * (np.asarray(length, dtype=np.float64)[..., None] / 2)
    lat = np.array([1.0, 1.0, -1.0, -1.0]) * (np.asarray(width, dtype=np.float64)[..., None] / 2)
    x = center[..., 0, None] + lon * c[..., None] - lat * s[..., None]
    y = center[..., 1, None] + lon * s[..., None] + lat * c[..., None]
    return np.stack([x, y], axis=-1)


# ----------------------------------------------------------------------------------------- geometry
def with_origin(trajectories: np.ndarray) -> np.ndarray:
    """Prepend the ego pose (0, 0, 0): (B, 8, 3) -> (B, 9, 3)."""
    trajectories = np.asarray(trajectories, dtype=np.float64)
    origin = np.zeros(trajectories.shape[:-2] + (1, 3))
    return np.concatenate([origin, trajectories], axis=-2)


def path_length(trajectories: np.ndarray) -> np.ndarray:
    """len(tau): polyline length from the ego origin through the 8 waypoints, (B, 8, 3) -> (B,)."""
    pts = with_origin(trajectories)[..., :2]
    return np.linalg.norm(np.diff(pts, axis=-2), axis=-1).sum(axis=-1)


def arc_lengths(trajectory: np.ndarray) -> np.ndarray:
    """s_i: arc length of each waypoint along the path from the ego origin, (8, 3) -> (8,)."""
    pts = with_origin(trajectory)[..., :2]
    return np.cumsum(np.linalg.norm(np.diff(pts, axis=-2), axis=-1), axis=-1)


def ramp(s: np.ndarray, s0: float = 10.0) -> np.ndarray:
    """The smooth-step ramp w(s) = sbar^2 (3 - 2 sbar), sbar = clip(s / s0, 0, 1) (paper eq. ramp)."""
    sbar = np.clip(np.asarray(s, dtype=np.float64) / s0, 0.0, 1.0)
    return sbar * sbar * (3.0 - 2.0 * sbar)


def ramp_scale(human: np.ndarray, design: LateralConfig | LongitudinalConfig) -> float:
    """The ramp scale s0 [m] one design uses for this human: ``ramp_s0`` (``ramp_scale: fixed``, the
    paper) or ``ramp_time * len(tau_h) / 4 s`` (``ramp_scale: speed``; at least 1 mm, so a standing
    human, whose s_i are all 0, gets w = 0 rather than 0 / 0)."""
    if design.ramp_scale == "fixed":
        return float(design.ramp_s0)
    return max(design.ramp_time * float(path_length(human[None])[0]) / HORIZON_S, 1e-3)


def design_weights(human: np.ndarray, design: LateralConfig | LongitudinalConfig) -> np.ndarray:
    """w(s_i) (8,) of one design: the ramp over tau_h's arc lengths with that design's scale."""
    return ramp(arc_lengths(human), ramp_scale(human, design))


def headroom(human: np.ndarray, proposals: np.ndarray) -> float:
    """R = max_i len(tau_i) - len(tau_h) (Algorithm 1, line 1)."""
    return float(path_length(proposals).max() - path_length(human[None])[0])


def _tangent_angles(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Tangent angle and tangent length at the 8 waypoints of paths (B, 9, 2) incl. the origin."""
    diff = np.empty(points.shape[:-2] + (TRAJ_STEPS, 2))
    diff[..., :-1, :] = points[..., 2:, :] - points[..., :-2, :]  # central differences, waypoints 1..7
    diff[..., -1, :] = points[..., -1, :] - points[..., -2, :]  # last waypoint: backward difference
    return np.arctan2(diff[..., 1], diff[..., 0]), np.linalg.norm(diff, axis=-1)


def lateral_family(human: np.ndarray, weights: np.ndarray, normal: np.ndarray, deltas: np.ndarray) -> np.ndarray:
    """tau_d[i] = tau_h[i] + d w(s_i) n with headings recomputed from the offset path; (B,) -> (B, 8, 3)."""
    deltas = np.asarray(deltas, dtype=np.float64).reshape(-1)
    human = np.asarray(human, dtype=np.float64)
    out = np.repeat(human[None], len(deltas), axis=0)
    out[..., :2] += (deltas[:, None] * weights[None, :])[..., None] * np.asarray(normal)[None, None, :]
    ang_h, len_h = _tangent_angles(with_origin(human)[None, :, :2])
    ang_d, len_d = _tangent_angles(with_origin(out)[..., :2])
    turn = (ang_d - ang_h + np.pi) % (2 * np.pi) - np.pi
    turn = np.where((len_h > 1e-6) & (len_d > 1e-6), turn, 0.0)
    out[..., 2] = human[None, :, 2] + turn
    return out


def read_path(human: np.ndarray, stations: np.ndarray) -> np.ndarray:
    """tau_h(s): poses at arc lengths ``stations`` (...,) along origin + waypoints; past the end the
    ego continues along the final heading. Position linear in arc length, heading linear (unwrapped)."""
    pts = with_origin(human)
    s = np.concatenate([[0.0], arc_lengths(human)])
    heading = np.unwrap(pts[:, 2])
    q = np.asarray(stations, dtype=np.float64)
    j = np.clip(np.searchsorted(s, q, side="right") - 1, 0, len(s) - 2)
    seg = s[j + 1] - s[j]
    t = np.where(seg > 1e-12, (q - s[j]) / np.where(seg > 1e-12, seg, 1.0), 0.0)
    t = np.clip(t, 0.0, 1.0)
    out = np.empty(q.shape + (3,))
    for col, values in ((0, pts[:, 0]), (1, pts[:, 1]), (2, heading)):
        out[..., col] = values[j] + t * (values[j + 1] - values[j])
    beyond = q >= s[-1]
    extra = np.where(beyond, q - s[-1], 0.0)
    h_end = heading[-1]
    out[..., 0] = np.where(beyond, pts[-1, 0] + extra * np.cos(h_end), out[..., 0])
    out[..., 1] = np.where(beyond, pts[-1, 1] + extra * np.sin(h_end), out[..., 1])
    out[..., 2] = np.where(beyond, h_end, out[..., 2])
    out[..., 2] = (out[..., 2] + np.pi) % (2 * np.pi) - np.pi
    return out


def longitudinal_family(human: np.ndarray, s: np.ndarray, weights: np.ndarray, deltas: np.ndarray) -> np.ndarray:
    """tau_d[i] = tau_h(s_i + d w(s_i)), d >= 0; (B,) -> (B, 8, 3)."""
    deltas = np.asarray(deltas, dtype=np.float64).reshape(-1)
    return read_path(human, s[None, :] + deltas[:, None] * weights[None, :])


# ----------------------------------------------------------------------------------------- targets
def lateral_targets(m_h: float, cfg: LateralConfig = LateralConfig()) -> np.ndarray:
    """m1 = +min(0.30 m_h, 0.80), m_{k+1} = -clip(alpha_k m_h, l_k, u_k) (paper eq. lattargets)."""
    near = min(cfg.near_miss_fraction * m_h, cfg.near_miss_cap)
    viol = -np.clip(np.asarray(cfg.alpha) * m_h, np.asarray(cfg.floors), np.asarray(cfg.caps))
    return np.concatenate([[near], viol])


def longitudinal_targets(cfg: LongitudinalConfig = LongitudinalConfig()) -> np.ndarray:
    """(+0.5, -0.2, -0.6, -1.0) m of bumper gap by default."""
    return np.asarray(cfg.targets, dtype=np.float64)


# ----------------------------------------------------------------------------------------- evaluators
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


# ----------------------------------------------------------------------------------------- lateral margin
def _polygonal(geom):
    """The polygonal part of a geometry: a union can come back as a GeometryCollection holding stray
    line pieces (e.g. from ``make_valid`` of a polygon with a collapsed spike), whose ``boundary`` is
    undefined (None) in shapely 2; the lines have no area, so dropping them leaves the drivable area."""
    if geom.geom_type in ("Polygon", "MultiPolygon"):
        return geom
    parts = [g for g in shapely.get_parts(geom) if g.geom_type in ("Polygon", "MultiPolygon")]
    return shapely.union_all(parts) if parts else shapely.Polygon()


class DrivableArea:
    """The drivable area of a scene (union of ROADBLOCK / INTERSECTION / CARPARK_AREA) and its boundary."""

    def __init__(self, scene: Scene):
        polys = [
            shapely.Polygon(p.exterior, [h for h in p.holes if len(h) >= 3])
            for p in scene.map.polygons
            if MapType(p.type).is_drivable
        ]
        polys = [shapely.make_valid(p) if not p.is_valid else p for p in polys]
        self.area = _polygonal(shapely.union_all(polys)) if polys else shapely.Polygon()
        self.empty = self.area.is_empty
        self.boundary = self.area.boundary
        shapely.prepare(self.area)

    def signed_distance(self, points: np.ndarray, pad: float = 10.0) -> np.ndarray:
        """Signed distance (...,) of points (..., 2) to the boundary, positive inside.

        The boundary is clipped to the points' bounding box +- pad first (speed): distances up to pad
        are exact, larger ones are reported as at least pad.
        """
        flat = points.reshape(-1, 2)
        if self.empty:
            return np.full(points.shape[:-1], -np.inf)
        lo, hi = flat.min(axis=0) - pad, flat.max(axis=0) + pad
        local = shapely.clip_by_rect(self.boundary, lo[0], lo[1], hi[0], hi[1])
        inside = shapely.contains_xy(self.area, flat[:, 0], flat[:, 1])
        if local.is_empty:
            dist = np.full(len(flat), pad)
        else:
            dist = np.minimum(shapely.distance(local, shapely.points(flat)), pad)
        return np.where(inside, dist, -dist).reshape(points.shape[:-1])

    def nearest_boundary_point(self, point: np.ndarray) -> np.ndarray:
        return np.asarray(shapely.get_coordinates(shapely.shortest_line(self.boundary, shapely.Point(point)))[0])


def lateral_margin(evaluated: Evaluated, area: DrivableArea, pad: float = 10.0, vehicle: sim.VehicleParameters | None = None) -> np.ndarray:
    """M_lat: min over steps and the 4 corners of the signed boundary distance, (B,) [m]."""
    corners = footprint_corners(evaluated.poses, vehicle)  # (B, T, 4, 2)
    return area.signed_distance(corners, pad).min(axis=(-1, -2))


def lateral_normal(human: np.ndarray, area: DrivableArea, vehicle: sim.VehicleParameters | None = None) -> tuple[np.ndarray, float]:
    """n: unit vector from the nearest boundary point into the drivable area, at the waypoint-footprint
    corner of closest approach; also that corner's signed distance."""
    corners = footprint_corners(human, vehicle).reshape(-1, 2)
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


# ----------------------------------------------------------------------------------------- longitudinal margin
@dataclass(frozen=True)
class Lead:
    """The chosen lead vehicle: track index and id, box corners (41, 4, 2), centres (41, 2), valid (41,)."""

    index: int
    track_id: str
    corners: np.ndarray
    centers: np.ndarray
    valid: np.ndarray


def choose_lead(scene: Scene, human: np.ndarray, extension: float, cfg: LongitudinalConfig = LongitudinalConfig(),
                vehicle: sim.VehicleParameters | None = None) -> Lead | None:
    """Nearest track ahead whose box overlaps the human path corridor at some step: the smallest
    along-path distance (its centre's station minus the human's own station at the same step, > 0)."""
    v = _vehicle(vehicle)
    agents = scene.agents
    wanted = np.isin(agents.types, [AgentType[t].value for t in cfg.lead_types])
    if not wanted.any():
        return None
    idx = np.flatnonzero(wanted)
    st = agents.states[idx]  # (A, 41, 5)
    corners = _box_corners(st[..., :2], st[..., 2], agents.length[idx, None], agents.width[idx, None])  # (A, 41, 4, 2)
    pts = with_origin(human)
    end = pts[-1]
    reach = extension + v.front_length
    path = np.vstack([pts[:, :2], end[:2] + reach * np.array([np.cos(end[2]), np.sin(end[2])])])
    keep = np.concatenate([[True], np.linalg.norm(np.diff(path, axis=0), axis=1) > 1e-9])
    line = shapely.LineString(path[keep])
    corridor = line.buffer(v.half_width + cfg.corridor_margin, cap_style="flat")
    shapely.prepare(corridor)
    boxes = shapely.polygons(corners)  # (A, 41)
    overlap = shapely.intersects(corridor, boxes) & agents.valid[idx]
    ego0 = shapely.Polygon(footprint_corners(np.zeros(3), v))
    touching_t0 = shapely.intersects(ego0, boxes[:, 0]) & agents.valid[idx, 0]
    station = shapely.line_locate_point(line, shapely.points(st[..., :2]))  # (A, 41)
    # the human's own rear-axle station at each 10 Hz step (linear in time between its poses)
    human_station = np.interp(np.arange(41) * 0.1, np.arange(TRAJ_STEPS + 1) * 0.5,
                              np.concatenate([[0.0], arc_lengths(human)]))
    ahead = station - human_station[None, :]  # > 0: centre ahead of the human's rear axle at that step
    ok = overlap & (ahead > 1e-6) & ~touching_t0[:, None]
    score = np.where(ok, ahead, np.inf).min(axis=1)
    if not np.isfinite(score).any():
        return None
    a = int(np.argmin(score))
    i = int(idx[a])
    return Lead(i, agents.ids[i], corners[a], st[a, :, :2], agents.valid[i].copy())


def bumper_gaps(evaluated: Evaluated, lead: Lead, vehicle: sim.VehicleParameters | None = None) -> np.ndarray:
    """Gap (B, T) from the ego front bumper line to the lead box inside the ego's lateral band; +inf at
    steps that do not count (lead invalid, outside the band, or its centre not ahead of the rear axle)."""
    v = _vehicle(vehicle)
    poses = evaluated.poses
    corners = lead.corners[evaluated.steps]  # (T, 4, 2)
    centers = lead.centers[evaluated.steps]
    valid = lead.valid[evaluated.steps]
    c, s = np.cos(poses[..., 2])[..., None], np.sin(poses[..., 2])[..., None]
    d = corners[None] - poses[..., None, :2]  # (B, T, 4, 2)
    u = c * d[..., 0] + s * d[..., 1]
    w = -s * d[..., 0] + c * d[..., 1]
    hw = v.half_width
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
    return np.where(counted, min_u - v.front_length, np.inf)


def longitudinal_margin(evaluated: Evaluated, lead: Lead, vehicle: sim.VehicleParameters | None = None) -> np.ndarray:
    """M_lon: minimum bumper gap over counted steps, (B,) [m]; +inf where no step counts."""
    return bumper_gaps(evaluated, lead, vehicle).min(axis=-1)


# ----------------------------------------------------------------------------------------- solver
@dataclass
class Problem:
    """One design of one scene for the solver: family d -> trajectories, margin on E's output, targets,
    and the grid (N,) of signed magnitudes, grid[0] = 0, |grid| increasing. ``targets_from_human``, when
    set, replaces the targets after the grid call from the margin at grid[0] = 0 (= M(E(tau_h)))."""

    design: str
    family: Callable[[np.ndarray], np.ndarray]
    margin: Callable[[Evaluated], np.ndarray]
    targets: np.ndarray
    grid: np.ndarray
    targets_from_human: Callable[[float], np.ndarray] | None = None  # lateral: m_h -> schedule


@dataclass
class Solution:
    """Per target: delta (NaN when masked), achieved margin, mask reason ("" = emitted), trajectories (K, 8, 3)."""

    delta: np.ndarray
    achieved: np.ndarray
    reason: list[str]
    trajectories: np.ndarray
    grid_margins: np.ndarray


def solve(problems: Sequence[Problem], evaluator: Evaluator, n_bisect: int,
          prefix: np.ndarray | None = None) -> tuple[list[Solution], Evaluated | None]:
    """Algorithm 1 for several designs in lockstep: one batched E call for all grids (plus ``prefix``
    trajectories, e.g. tau_h, whose evaluation is returned), then ``n_bisect`` batched bisection calls."""
    batches = [p.family(p.grid) for p in problems]
    sizes = [len(b) for b in batches]
    n_prefix = 0 if prefix is None else len(prefix)
    stacked = np.concatenate(([prefix] if n_prefix else []) + batches, axis=0)
    ev = evaluator(stacked)
    pre = ev.take(slice(0, n_prefix)) if n_prefix else None
    offsets = np.cumsum([n_prefix] + sizes)
    grid_margins = [p.margin(ev.take(slice(o, o + n))) for p, o, n in zip(problems, offsets[:-1], sizes, strict=True)]

    lo, hi, hi_m, reason = [], [], [], []
    for p, m in zip(problems, grid_margins, strict=True):
        if p.targets_from_human is not None:
            p.targets = np.asarray(p.targets_from_human(float(m[0])), dtype=np.float64)
        hits = m[None, :] <= p.targets[:, None]  # (K, N)
        first = np.where(hits.any(axis=1), np.argmax(hits, axis=1), -1)
        r = [UNREACHABLE if f < 0 else AT_ZERO if f == 0 else "" for f in first]
        ok = first > 0
        lo.append(np.where(ok, p.grid[np.maximum(first - 1, 0)], np.nan))
        hi.append(np.where(ok, p.grid[np.maximum(first, 0)], np.nan))
        hi_m.append(np.where(ok, m[np.maximum(first, 0)], np.nan))
        reason.append(r)

    for _ in range(n_bisect):
        active = [np.flatnonzero(~np.isnan(h)) for h in hi]
        if not any(len(a) for a in active):
            break
        mids = [(lo[j][a] + hi[j][a]) / 2 for j, a in enumerate(active)]
        trajs = [p.family(mid) for p, mid in zip(problems, mids, strict=True) if len(mid)]
        ev_mid = evaluator(np.concatenate(trajs, axis=0))
        o = 0
        for j, (p, a, mid) in enumerate(zip(problems, active, mids, strict=True)):
            if not len(a):
                continue
            m = p.margin(ev_mid.take(slice(o, o + len(a))))
            o += len(a)
            reach = m <= p.targets[a]
            hi[j][a] = np.where(reach, mid, hi[j][a])
            hi_m[j][a] = np.where(reach, m, hi_m[j][a])
            lo[j][a] = np.where(reach, lo[j][a], mid)

    out = []
    for p, h, hm, r, gm in zip(problems, hi, hi_m, reason, grid_margins, strict=True):
        trajs = p.family(np.nan_to_num(h))
        out.append(Solution(h, hm, r, trajs, gm))
    return out, pre


# ----------------------------------------------------------------------------------------- output
@dataclass(frozen=True)
class Rung:
    """One rung: design, 0-based index k on its schedule, target and achieved margin [m], delta [m],
    masked flag and reason, trajectory (8, 3) (tau_h itself when masked, with delta and achieved NaN)."""

    design: str
    index: int
    target_margin: float
    achieved_margin: float
    delta: float
    masked: bool
    reason: str
    trajectory: np.ndarray


@dataclass
class SceneRungs:
    """All rungs of one scene plus what the solver saw (for statistics and figures)."""

    token: str
    rungs: list[Rung]
    headroom: float
    human_margin: dict[str, float]
    caps: dict[str, float]
    lead_id: str | None
    simulations: int
    evaluator_calls: int
    labels: object | None = None  # labeling.Labels of the emitted rungs, in ``emitted`` order

    @property
    def emitted(self) -> list[Rung]:
        return [r for r in self.rungs if not r.masked]


def _check_request(scene: Scene, pool: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    if scene.human_trajectory is None:
        raise RungError(f"scene {scene.token!r}: field 'human_trajectory': missing (rungs are built from it)")
    if pool is None:
        raise RungError(f"scene {scene.token!r}: field 'pool': missing (the envelope cap needs proposals)")
    try:
        trajs = validate_trajectories(scene.token, pool, "pool.trajectories")
    except SceneValidationError as exc:
        raise RungError(str(exc)) from None
    if len(trajs) == 0:
        raise RungError(f"scene {scene.token!r}: field 'pool.trajectories': empty pool")
    return np.asarray(scene.human_trajectory, dtype=np.float64), trajs


def _masked(design: str, targets: np.ndarray, human: np.ndarray, reason: str) -> list[Rung]:
    return [Rung(design, k, float(t), math.nan, math.nan, True, reason, human.copy()) for k, t in enumerate(targets)]


def _length_cap(family: Callable[[np.ndarray], np.ndarray], sign: float, delta_max: float, len_max: float) -> float:
    """Largest |d| <= delta_max with len(family(sign |d|)) <= len_max: the first violation on a 129-point
    grid, then a second 129-point grid inside that cell (resolution delta_max / 128^2), two batched calls."""
    g = np.linspace(0.0, delta_max, 129)
    ok = path_length(family(sign * g)) <= len_max + 1e-9
    if ok.all():
        return float(delta_max)
    j = int(np.argmin(ok))
    if j == 0:
        return 0.0
    fine = np.linspace(g[j - 1], g[j], 129)
    ok = path_length(family(sign * fine)) <= len_max + 1e-9
    return float(fine[max(int(np.argmin(ok)) - 1, 0)])


def generate_rungs(scene: Scene, pool: np.ndarray, cfg: RungConfig = RungConfig(),
                   evaluator: str | Evaluator | None = None, designs: Sequence[str] | None = None,
                   label: bool = False, vehicle: sim.VehicleParameters | None = None) -> SceneRungs:
    """Build the K rungs of each design for one scene (Algorithm 1), optionally labeled in one call.

    pool: (N, 8, 3) the planner's proposals (for the envelope cap R). designs: subset of DESIGNS and
    RANDOM_DESIGNS (default ``cfg.designs``); random designs are drawn after the designed ones, in the
    numbers the designed ones emit.
    """
    human, proposals = _check_request(scene, pool)
    v = _vehicle(vehicle)
    designs = tuple(cfg.designs if designs is None else designs)
    for d in designs:
        if d not in DESIGNS + RANDOM_DESIGNS:
            raise RungError(f"scene {scene.token!r}: unknown design {d!r}")
    counting = CountingEvaluator(make_evaluator(scene, cfg, evaluator))
    solved = tuple(d for d in DESIGNS if d in designs or f"random_{d}" in designs)

    R = headroom(human, proposals)
    len_max = float(path_length(proposals).max())
    s = arc_lengths(human)
    w_lat = design_weights(human, cfg.lateral)
    w_lon = design_weights(human, cfg.longitudinal)
    lat_default = lateral_targets(1.0, cfg.lateral) * np.nan
    lon_targets = longitudinal_targets(cfg.longitudinal)

    rungs: dict[str, list[Rung]] = {}
    problems: list[Problem] = []
    caps: dict[str, float] = {}
    human_margin: dict[str, float] = {}
    lead = None
    area = None
    lat_normal = None

    if R < cfg.min_headroom:
        if "lateral" in solved:
            rungs["lateral"] = _masked("lateral", lat_default, human, HEADROOM)
        if "longitudinal" in solved:
            rungs["longitudinal"] = _masked("longitudinal", lon_targets, human, HEADROOM)
    else:
        if "lateral" in solved:
            area = DrivableArea(scene)
            if area.empty:
                rungs["lateral"] = _masked("lateral", lat_default, human, NO_AREA)
            else:
                lat_normal, _ = lateral_normal(human, area, v)
                lc = cfg.lateral

                def lat_fam(d, n=lat_normal):
                    return lateral_family(human, w_lat, n, d)

                cap = (min(lc.delta_max, R) if lc.envelope_cap == "magnitude"
                       else _length_cap(lat_fam, -1.0, lc.delta_max, len_max))
                caps["lateral"] = cap
                problems.append(Problem(
                    "lateral", lat_fam,
                    lambda ev, a=area: lateral_margin(ev, a, lc.boundary_pad, v),
                    lat_default.copy(), -np.linspace(0.0, cap, cfg.n_grid),
                    targets_from_human=lambda m_h: lateral_targets(m_h, lc),
                ))
        if "longitudinal" in solved:
            oc = cfg.longitudinal

            def lon_fam(d):
                return longitudinal_family(human, s, w_lon, d)

            cap = (min(oc.delta_max, R) if oc.envelope_cap == "magnitude"
                   else _length_cap(lon_fam, 1.0, oc.delta_max, len_max))
            caps["longitudinal"] = cap
            lead = choose_lead(scene, human, cap, oc, v)
            if lead is None:
                rungs["longitudinal"] = _masked("longitudinal", lon_targets, human, NO_LEAD)
            else:
                problems.append(Problem(
                    "longitudinal", lon_fam, lambda ev, ld=lead: longitudinal_margin(ev, ld, v),
                    lon_targets, np.linspace(0.0, cap, cfg.n_grid),
                ))

    if problems:
        # The lateral targets depend on m_h = M(E(tau_h)), the margin at grid[0] = 0: solve() sets
        # them from the shared grid call before bisecting, so measuring m_h costs no extra simulation.
        solutions, _ = solve(problems, counting, cfg.n_bisect)
        for p, sol in zip(problems, solutions, strict=True):
            m_h = float(sol.grid_margins[0])
            human_margin[p.design] = m_h
            if p.design == "lateral" and m_h <= 0:
                rungs["lateral"] = _masked("lateral", p.targets, human, OFF_DRIVABLE)
                continue
            rungs[p.design] = [
                Rung(p.design, k, float(p.targets[k]),
                     float(sol.achieved[k]) if not sol.reason[k] else math.nan,
                     float(sol.delta[k]) if not sol.reason[k] else math.nan,
                     bool(sol.reason[k]), sol.reason[k],
                     sol.trajectories[k] if not sol.reason[k] else human.copy())
                for k in range(len(p.targets))
            ]

    out = [r for d in DESIGNS if d in designs for r in rungs.get(d, [])]
    randoms = [d for d in RANDOM_DESIGNS if d in designs]
    if randoms:
        out += random_baseline(scene, human, rungs, caps, lat_normal, (w_lat, w_lon), s, cfg, randoms,
                               counting, area, lead, v)
    result = SceneRungs(scene.token, out, R, human_margin, caps, None if lead is None else lead.track_id,
                        counting.trajectories, counting.calls)
    if label:
        result.labels = label_rungs(scene, result.rungs)
    return result


def random_baseline(scene: Scene, human: np.ndarray, rungs: dict[str, list[Rung]], caps: dict[str, float],
                    lat_normal: np.ndarray | None, w: tuple[np.ndarray, np.ndarray], s: np.ndarray, cfg: RungConfig,
                    designs: Sequence[str], evaluator: Evaluator, area: DrivableArea | None,
                    lead: Lead | None, vehicle: sim.VehicleParameters) -> list[Rung]:
    """Random magnitudes over each design's range [0, cap], as many as that design emitted; seeded by
    cfg.random_seed and the scene token. ``w`` = (lateral, longitudinal) ramp weights (8,) each. Their
    achieved margins are measured with the same E."""
    rng = np.random.default_rng([cfg.random_seed, zlib.crc32(scene.token.encode())])
    plan = []
    for d in designs:
        base = d.removeprefix("random_")
        n = sum(1 for r in rungs.get(base, []) if not r.masked)
        if n == 0:
            continue
        mag = rng.uniform(0.0, caps[base], n)
        if base == "lateral":
            deltas = -mag
            trajs = lateral_family(human, w[0], lat_normal, deltas)
        else:
            deltas = mag
            trajs = longitudinal_family(human, s, w[1], deltas)
        plan.append((d, base, deltas, trajs))
    if not plan:
        return []
    ev = evaluator(np.concatenate([p[3] for p in plan], axis=0))
    out, o = [], 0
    for d, base, deltas, trajs in plan:
        part = ev.take(slice(o, o + len(trajs)))
        o += len(trajs)
        m = (lateral_margin(part, area, cfg.lateral.boundary_pad, vehicle) if base == "lateral"
             else longitudinal_margin(part, lead, vehicle))
        out += [Rung(d, k, math.nan, float(m[k]), float(deltas[k]), False, "", trajs[k]) for k in range(len(trajs))]
    return out


def label_rungs(scene: Scene, rungs: Sequence[Rung]):
    """EPDMS labels of the emitted rungs, in one ``labeling.label`` call (None when nothing is emitted)."""
    emitted = [r for r in rungs if not r.masked]
    if not emitted:
        return None
    from navscore_ros.core import labeling

    return labeling.label(scene, np.stack([r.trajectory for r in emitted]))


def fallback_pool(human: np.ndarray, scales: Sequence[float] = (0.8, 0.9, 1.0, 1.1, 1.2)) -> np.ndarray:
    """A documented stand-in pool when no planner is available: tau_h re-timed along its own path, each
    waypoint at station ``scale * s_i`` (so R = (max scale - 1) len(tau_h))."""
    s = arc_lengths(human)
    return np.stack([read_path(human, f * s) for f in scales])


__all__ = [
    "DESIGNS", "RANDOM_DESIGNS", "MASK_REASONS", "RungError", "RungConfig", "LateralConfig", "LongitudinalConfig",
    "load_config", "config_from_dict", "footprint_corners", "path_length", "arc_lengths", "ramp", "ramp_scale",
    "design_weights", "RAMP_SCALES", "headroom",
    "lateral_family", "longitudinal_family", "read_path", "lateral_targets", "longitudinal_targets",
    "Evaluated", "identity_evaluator", "sim_evaluator", "make_evaluator", "DrivableArea", "lateral_margin",
    "lateral_normal", "Lead", "choose_lead", "bumper_gaps", "longitudinal_margin", "Problem", "Solution",
    "solve", "Rung", "SceneRungs", "generate_rungs", "random_baseline", "label_rungs", "fallback_pool", "replace",
]
