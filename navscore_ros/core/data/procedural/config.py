"""Knobs of the procedural generator, with their defaults (mirrored, with comments, in ``config/scenes.yaml``).

``load_config(path)`` reads a YAML file that may hold any subset of the keys and overrides the defaults;
unknown sections or keys are an error naming the file and the key, so typos never pass silently.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path

from navscore_ros.foundation.config import check_keys, read_yaml


class ConfigError(ValueError):
    """A scenes config file is unreadable or names an unknown key / a wrong value."""


@dataclass(frozen=True)
class LogConfig:
    duration_s: tuple[float, float] = (20.0, 40.0)
    warmup_s: float = 2.0


@dataclass(frozen=True)
class MapConfig:
    forward_lanes_weights: tuple[float, ...] = (0.45, 0.40, 0.15)
    oncoming_lanes_weights: tuple[float, ...] = (0.10, 0.65, 0.25)
    lane_width_m: tuple[float, float] = (3.0, 3.8)
    narrow_lane_prob: float = 0.2
    parking_lane_prob: float = 0.35
    parking_lane_width_m: float = 2.4
    curvature: float = 1.0
    min_radius_m: float = 60.0
    junction_rate_per_km: float = 4.0
    turn_prob: float = 0.45
    stub_prob: float = 0.85
    carpark_prob: float = 0.25
    speed_limit_mps: tuple[float, float] = (8.9, 15.6)
    roadblock_length_m: float = 70.0


@dataclass(frozen=True)
class TrafficConfig:
    density: float = 1.0
    vehicles_per_100m_lane: float = 1.0
    lead_brake_prob: float = 0.25
    brake_decel_mps2: tuple[float, float] = (2.0, 5.0)
    lane_change_rate_per_min: float = 0.6
    parked_per_100m: float = 2.0
    curb_parked_per_km: float = 3.0
    pedestrians_per_km: float = 4.0
    bicycles_per_km: float = 1.0
    cone_zones_per_km: float = 2.0
    stub_queue_max: int = 2


@dataclass(frozen=True)
class LightsConfig:
    cycle_s: tuple[float, float] = (30.0, 60.0)
    green_fraction: float = 0.5
    yellow_s: float = 3.0


@dataclass(frozen=True)
class DriverConfig:
    aggressiveness: float = 0.5
    lateral_noise_m: float = 0.15
    lane_change_rate_per_km: float = 0.3
    lateral_accel_mps2: float = 2.5


@dataclass(frozen=True)
class StartsConfig:
    """Near-standstill situations of the ego (see :mod:`.starts`); ``[lo, hi]`` pairs are uniform ranges."""

    standstill_prob: float = 0.25
    queue_vehicles: tuple[float, float] = (1.0, 4.0)
    queue_gap_m: tuple[float, float] = (2.0, 3.5)
    release_s: tuple[float, float] = (1.0, 6.0)
    reaction_s: tuple[float, float] = (0.4, 1.2)
    red_light_share: float = 0.6
    stop_and_go_prob: float = 0.15
    stops: tuple[float, float] = (1.0, 3.0)
    stop_and_go_speed_mps: tuple[float, float] = (3.0, 8.0)
    stop_decel_mps2: tuple[float, float] = (1.5, 3.0)
    stop_hold_s: tuple[float, float] = (1.0, 5.0)
    go_s: tuple[float, float] = (3.0, 8.0)
    creep_prob: float = 0.1
    creep_speed_mps: tuple[float, float] = (0.5, 3.0)
    creep_s: tuple[float, float] = (6.0, 15.0)


@dataclass(frozen=True)
class SceneCutConfig:
    map_radius_m: float = 100.0
    agent_radius_m: float = 100.0
    centerline_ahead_m: float = 120.0
    centerline_behind_m: float = 20.0
    agents_from_2hz: bool = True


@dataclass(frozen=True)
class ScenesConfig:
    """All generator knobs; see ``config/scenes.yaml`` for what each one means."""

    log: LogConfig = field(default_factory=LogConfig)
    map: MapConfig = field(default_factory=MapConfig)
    traffic: TrafficConfig = field(default_factory=TrafficConfig)
    lights: LightsConfig = field(default_factory=LightsConfig)
    driver: DriverConfig = field(default_factory=DriverConfig)
    starts: StartsConfig = field(default_factory=StartsConfig)
    scenes: SceneCutConfig = field(default_factory=SceneCutConfig)

    def replace(self, **sections: dict) -> ScenesConfig:
        """A copy with some keys changed: ``cfg.replace(map={"junction_rate_per_km": 0})``."""
        return _merge(self, sections, "<replace>")


def _coerce(source: str, key: str, default, value):
    try:
        if isinstance(default, bool):
            if not isinstance(value, bool):
                raise TypeError("expected true/false")
            return value
        if isinstance(default, tuple):
            out = tuple(float(v) for v in value)
            if len(default) == 2 and len(out) != 2:
                raise TypeError("expected [lo, hi]")
            if len(default) == 2 and out[0] > out[1]:
                raise TypeError("lo > hi")
            return out
        if isinstance(default, int):
            return int(value)
        out = float(value)
        if out < 0:
            raise TypeError("must be >= 0")
        return out
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{source}: {key}: bad value {value!r} ({exc})") from None


def _merge(cfg: ScenesConfig, data: dict, source: str) -> ScenesConfig:
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: top level must be a mapping of sections")
    check_keys(data, ScenesConfig, source, ConfigError)
    sections = {}
    for name, values in data.items():
        section = getattr(cfg, name)
        if values is None:
            continue
        if not isinstance(values, dict):
            raise ConfigError(f"{source}: section {name!r} must be a mapping")
        check_keys(values, type(section), source, ConfigError, prefix=f"{name}.")
        changes = {}
        for key, value in values.items():
            changes[key] = _coerce(source, f"{name}.{key}", getattr(section, key), value)
        sections[name] = dataclasses.replace(section, **changes)
    return dataclasses.replace(cfg, **sections)


def load_config(path: str | Path | None = None) -> ScenesConfig:
    """The defaults, overridden by the YAML file at ``path`` when given."""
    cfg = ScenesConfig()
    if path is None:
        return cfg
    return _merge(cfg, read_yaml(path, error=ConfigError, what="scenes config"), str(path))
