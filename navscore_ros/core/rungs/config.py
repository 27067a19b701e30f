"""The rung generator's parameters: :class:`RungConfig` (loaded from ``config/rungs.yaml``), checked
against the design registry (``designs.py``). The per-design sections, the mask-reason names and
:class:`RungError` live in ``sections.py``. ``docs/RUNGS.md`` explains every parameter."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from navscore_ros.core.rungs.designs import DESIGNS, RANDOM_DESIGNS, REGISTRY
from navscore_ros.core.rungs.sections import LateralConfig, LongitudinalConfig, RungError, section_problems
from navscore_ros.core.scene import AgentType
from navscore_ros.foundation.config import from_dict, read_yaml
from navscore_ros.foundation.paths import data_path

DEFAULT_CONFIG_PATH = data_path("config/rungs.yaml")  # the checkout's, else the installed share/navscore_ros


@dataclass(frozen=True)
class RungConfig:
    """Every parameter of the rung generator; ``load_config`` reads it from ``config/rungs.yaml``. Each
    design of the registry reads the section named after it (``lateral``, ``longitudinal``)."""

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
        for design in REGISTRY.values():
            problems += section_problems(design.section, design.params(self))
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
