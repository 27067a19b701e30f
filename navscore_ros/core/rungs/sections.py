"""The leaf of the rung package: each design's config section (:class:`LateralConfig`,
:class:`LongitudinalConfig`), the mask-reason names, the evaluated step indices and :class:`RungError`.

It imports nothing of the package, so the families, the margins and the design objects read their
parameters from here while ``config.py`` (the whole :class:`RungConfig`) sits above the design registry
and validates the design names against it. ``docs/RUNGS.md`` explains every parameter."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from navscore_ros.core.scene import SIM_STEPS, TRAJ_DT, TRAJ_STEPS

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
ENVELOPE_CAPS = ("length", "magnitude")
HORIZON_S = TRAJ_STEPS * TRAJ_DT  # 4 s: the time of the last waypoint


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


DEFAULT_LATERAL = LateralConfig()  # the built-in sections (the defaults of RungConfig's)
DEFAULT_LONGITUDINAL = LongitudinalConfig()
DesignSection = LateralConfig | LongitudinalConfig  # what a design reads from its section of RungConfig


def section_problems(name: str, section: DesignSection) -> list[str]:
    """The checks every design section shares (range cap and ramp), each naming ``name.field``."""
    problems = []
    if section.envelope_cap not in ENVELOPE_CAPS:
        problems.append(f"{name}.envelope_cap must be 'length' or 'magnitude', got {section.envelope_cap!r}")
    if not section.ramp_s0 > 0:
        problems.append(f"{name}.ramp_s0 must be > 0, got {section.ramp_s0}")
    if section.ramp_scale not in RAMP_SCALES:
        problems.append(f"{name}.ramp_scale must be one of {RAMP_SCALES}, got {section.ramp_scale!r}")
    if not section.ramp_time > 0:
        problems.append(f"{name}.ramp_time must be > 0, got {section.ramp_time}")
    return problems
