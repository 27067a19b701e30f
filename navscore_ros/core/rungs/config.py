"""The rung generator's parameters: :class:`RungConfig` (loaded from ``config/rungs.yaml``), the design
and mask-reason names, and :class:`RungError`. ``docs/RUNGS.md`` explains every parameter."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from navscore_ros.core.scene import SIM_STEPS, TRAJ_DT, TRAJ_STEPS, AgentType
from navscore_ros.foundation.config import from_dict, read_yaml
from navscore_ros.foundation.paths import data_path

DESIGNS = ("lateral", "longitudinal")
RANDOM_DESIGNS = ("random_lateral", "random_longitudinal")
RULE_OF_DESIGN = {"lateral": "DAC", "longitudinal": "NC"}
WAYPOINT_STEPS = np.arange(1, TRAJ_STEPS + 1) * 5  # agent-grid (10 Hz) index of each waypoint time
ALL_STEPS = np.arange(SIM_STEPS)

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
HORIZON_S = TRAJ_STEPS * TRAJ_DT  # 4 s: the time of the last waypoint


DEFAULT_CONFIG_PATH = data_path("config/rungs.yaml")  # the checkout's, else the installed share/navscore_ros


class RungError(ValueError):
    """A bad rung request (no human trajectory, empty pool, NaN poses, bad config); names scene and field."""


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


DEFAULT_RUNG_CONFIG = RungConfig()  # the built-in defaults (config/rungs.yaml is what the tools load)


def config_from_dict(data: dict, where: str = "rung config") -> RungConfig:
    """Build a RungConfig from a (YAML) mapping; an unknown key is an error naming it (``lateral.alpha``)."""
    if "s0" in (data or {}):
        raise RungError(f"{where}: 's0' is now per design: set lateral.ramp_s0 and longitudinal.ramp_s0")
    return from_dict(RungConfig, data, where, RungError)


def load_config(path: str | Path | None = None) -> RungConfig:
    """Read ``config/rungs.yaml`` (its ``rungs:`` mapping, or the whole file); None = the repo's file."""
    path = Path(path) if path is not None else DEFAULT_CONFIG_PATH
    return config_from_dict(read_yaml(path, "rungs", RungError, "rung config"), str(path))
