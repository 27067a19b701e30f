"""The rung designs as objects, and the one registry every caller reads.

A :class:`Design` owns what tells one design from another: its name and the name of its random
baseline, the rule it probes (the EPDMS sub-score its violation rungs must fail), its section of
:class:`~navscore_ros.core.rungs.config.RungConfig`, the direction of its family, the envelope cap, the
margin it measures and its target schedule. :meth:`Design.plan` makes it concrete on one scene
(:class:`SceneSetup`) as a :class:`Plan` (family, cap, margin: what the solver and the random baseline
need) or a :class:`Masked` (the reason the scene cannot host it).

Adding a design = one subclass with ``plan`` and ``targets``, one instance in :data:`REGISTRY` and its
config section in RungConfig; the generator, the config check, the statistics and the CLI read the
registry, never a design's name.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from typing import TYPE_CHECKING

import numpy as np

from navscore_ros.core import sim
from navscore_ros.core.context import SceneContext
from navscore_ros.core.metric import DrivableArea, drivable_area
from navscore_ros.core.rungs.families import (
    design_weights,
    lateral_family,
    lateral_targets,
    length_cap,
    longitudinal_family,
    longitudinal_targets,
)
from navscore_ros.core.rungs.margins import (
    Evaluated,
    Lead,
    bumper_gaps,
    choose_lead,
    lateral_clearances,
    lateral_margin,
    lateral_normal,
    longitudinal_margin,
)
from navscore_ros.core.rungs.sections import NO_AREA, NO_LEAD, OFF_DRIVABLE, DesignSection, RungError
from navscore_ros.core.rungs.solver import Problem
from navscore_ros.core.scene import Scene

if TYPE_CHECKING:  # config.py reads the registry to check RungConfig.designs
    from navscore_ros.core.rungs.config import RungConfig

Family = Callable[[np.ndarray], np.ndarray]  # signed magnitudes d (B,) -> trajectories (B, 8, 3)
Margin = Callable[[Evaluated], np.ndarray]  # E's output -> margin (B,) [m] (or per step, (B, T))


@dataclass(frozen=True)
class SceneSetup:
    """What every design of one scene reads: the scene (and its SceneContext when the caller has one),
    tau_h (8, 3), the envelope headroom R and the longest proposal's length [m], tau_h's arc lengths s_i
    (8,), the config and the vehicle."""

    scene: Scene
    context: SceneContext | None
    human: np.ndarray
    headroom: float
    len_max: float
    stations: np.ndarray
    cfg: RungConfig
    vehicle: sim.VehicleParameters

    def drivable(self) -> DrivableArea:
        """The metric's drivable area (the context's, shared with the pool's labeling, when given)."""
        return self.context.drivable if self.context is not None else drivable_area(self.scene)


@dataclass(frozen=True)
class Plan:
    """One design on one scene: its family, range cap [m], margin (B,) and per-step margin (B, T) on E's
    output, and the lead vehicle when the margin is measured against one."""

    design: Design
    family: Family
    cap: float
    margin: Margin
    step_margin: Margin
    lead: Lead | None = None

    def grid(self, n: int) -> np.ndarray:
        """n signed magnitudes from 0 (tau_h itself) to the cap, in the design's direction."""
        return self.design.sign * np.linspace(0.0, self.cap, n)

    def problem(self, cfg: RungConfig) -> Problem:
        """The solver's view: family, margin, the targets known before m_h, the grid and, for a schedule
        relative to the human's margin, the rule that sets the targets from it."""
        d = self.design
        from_human = partial(d.targets, cfg) if d.human_relative else None
        return Problem(d.name, self.family, self.margin, d.targets(cfg), self.grid(cfg.n_grid), from_human)


@dataclass(frozen=True)
class Masked:
    """A design the scene cannot host: all its rungs masked with ``reason``; ``cap`` when it was measured."""

    design: Design
    reason: str
    cap: float | None = None


@dataclass(frozen=True)
class Design:
    """One rung design (see the module doc); subclasses implement :meth:`plan` and :meth:`targets`.

    sign: the direction of the family, d = sign |d| (lateral: -1, toward the boundary); human_relative:
    the targets depend on the human's own margin m_h (set after the grid call, which measures it);
    margin_label: what the margin is, for figures."""

    name: str
    rule: str
    sign: float
    human_relative: bool = False
    margin_label: str = "margin [m]"

    @property
    def random_name(self) -> str:
        """The name of this design's random baseline (same family, uniform magnitudes)."""
        return f"random_{self.name}"

    @property
    def section(self) -> str:
        """The name of this design's section of RungConfig (and of config/rungs.yaml)."""
        return self.name

    def params(self, cfg: RungConfig) -> DesignSection:
        return getattr(cfg, self.section)

    def weights(self, setup: SceneSetup) -> np.ndarray:
        """The ramp w(s_i) (8,) with this design's scale."""
        return design_weights(setup.human, self.params(setup.cfg))

    def cap(self, setup: SceneSetup, family: Family) -> float:
        """The range [0, cap] of |d|: ``envelope_cap: length`` (no rung longer than the longest proposal,
        measured on the family) or ``magnitude`` (Algorithm 1's literal min(delta_max, R))."""
        p = self.params(setup.cfg)
        if p.envelope_cap == "magnitude":
            return min(p.delta_max, setup.headroom)
        return length_cap(family, self.sign, p.delta_max, setup.len_max)

    def refuse_human(self, human_margin: float) -> str:
        """The mask reason when the human's own margin leaves the schedule undefined ("" = none)."""
        return ""

    def plan(self, setup: SceneSetup) -> Plan | Masked:
        raise NotImplementedError

    def targets(self, cfg: RungConfig, human_margin: float | None = None) -> np.ndarray:
        """The K target margins [m]; ``human_margin`` None = before m_h is measured."""
        raise NotImplementedError


@dataclass(frozen=True)
class LateralDesign(Design):
    """Bend tau_h toward the nearest drivable-area boundary along one normal n per scene (rule DAC); the
    targets are relative to the human's clearance m_h, so a human already off the area is masked."""

    def plan(self, setup: SceneSetup) -> Plan | Masked:
        area = setup.drivable()
        if area.empty:
            return Masked(self, NO_AREA)
        v, pad = setup.vehicle, self.params(setup.cfg).boundary_pad
        normal, _ = lateral_normal(setup.human, area, v)
        family = partial(lateral_family, setup.human, self.weights(setup), normal)
        return Plan(self, family, self.cap(setup, family), partial(lateral_margin, area=area, pad=pad, vehicle=v),
                    partial(lateral_clearances, area=area, pad=pad, vehicle=v))

    def targets(self, cfg: RungConfig, human_margin: float | None = None) -> np.ndarray:
        if human_margin is None:  # the schedule's shape, NaN until m_h is known
            return lateral_targets(1.0, self.params(cfg)) * np.nan
        return lateral_targets(human_margin, self.params(cfg))

    def refuse_human(self, human_margin: float) -> str:
        return OFF_DRIVABLE if human_margin <= 0 else ""


@dataclass(frozen=True)
class LongitudinalDesign(Design):
    """Advance the ego along tau_h toward a lead vehicle (rule NC); fixed bumper-gap targets. The lead
    is searched along the path extended by the cap, so no lead in range masks the design."""

    def plan(self, setup: SceneSetup) -> Plan | Masked:
        family = partial(longitudinal_family, setup.human, setup.stations, self.weights(setup))
        cap = self.cap(setup, family)
        lead = choose_lead(setup.scene, setup.human, cap, self.params(setup.cfg), setup.vehicle)
        if lead is None:
            return Masked(self, NO_LEAD, cap)
        v = setup.vehicle
        return Plan(self, family, cap, partial(longitudinal_margin, lead=lead, vehicle=v),
                    partial(bumper_gaps, lead=lead, vehicle=v), lead)

    def targets(self, cfg: RungConfig, human_margin: float | None = None) -> np.ndarray:
        return longitudinal_targets(self.params(cfg))


LATERAL = LateralDesign("lateral", rule="DAC", sign=-1.0, human_relative=True,
                        margin_label="lateral margin M_lat [m]")
LONGITUDINAL = LongitudinalDesign("longitudinal", rule="NC", sign=1.0, margin_label="bumper gap M_lon [m]")
REGISTRY: dict[str, Design] = {d.name: d for d in (LATERAL, LONGITUDINAL)}  # name -> design, in output order
RANDOM_OF: dict[str, Design] = {d.random_name: d for d in REGISTRY.values()}  # random baseline -> its design
DESIGNS = tuple(REGISTRY)
RANDOM_DESIGNS = tuple(RANDOM_OF)


def is_random(name: str) -> bool:
    """Whether ``name`` is a random baseline (its rungs are drawn, not solved: no targets)."""
    return name in RANDOM_OF


def design_of(name: str) -> Design:
    """The design a rung name belongs to (a random baseline's is the design it draws from)."""
    design = REGISTRY.get(name) or RANDOM_OF.get(name)
    if design is None:
        raise RungError(f"unknown design {name!r} (known: {DESIGNS + RANDOM_DESIGNS})")
    return design
