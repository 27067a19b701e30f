"""Exact sub-scores at t0: what the map, the route, the ego state and history and the previous deployed
trajectory decide, computed by the project's own simulator and metric, as a rule-based ranker would.

A scorer predicts the nine EPDMS components, but six of them need nothing the runtime lacks at t0:

- DAC, DDC, LK: the candidate's simulated footprint against the map and the route;
- HC: the logged ego history followed by the simulated candidate;
- EC: the candidate against the trajectory the policy deployed in the previous frame (its simulated
  states, kept by :class:`~navscore_ros.core.scorer.memory.SelectionMemory`);
- EP: the candidate's raw progress along the route, normalised by the reference's (see below).

NC, TTC and TLC need other agents' futures and future light states: they stay predicted.

What the runtime knows is :func:`t0_view` of a scene: the agents present at t0 forecast at constant
velocity (as PDM-Closed forecasts them), the traffic lights held at their t0 state, no human trajectory.
Every exact component is computed from that view only, so no logged future can leak into it
(``tests/core/scorer/test_scorer_exact.py`` replaces every future with garbage and compares).

EP: NAVSIM normalises a candidate's progress by max(its own masked progress, the reference's masked
progress), the mask being the product NC*DAC*DDC*TLC. The candidate's own mask only matters when it
fails a gate, and then its EPDMS is 0 whatever its EP, so the exact EP takes it as passing. The
reference (the PDM-Closed style planner of ``core/reference.py``) is planned and gated on the t0 view:
its NC and TLC are those of the forecast, not of the logged future. This is where the exact EP can
differ from the label (``docs/SCORER.md`` measures how often).

The human filter is a property of evaluation only: it needs the logged future (does the human itself
fail DAC here?), so an exact DAC is the unfiltered DAC. Where the map makes the human fail DAC, the
label is 1 for every candidate and the exact DAC still 0 for those leaving the mapped area.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from navscore_ros.core import reference as reference_planner
from navscore_ros.core import sim
from navscore_ros.core.metric import DEFAULT_CONFIG, SUBSCORES, EPDMSConfig, SceneMaps, build_scene_maps
from navscore_ros.core.metric.areas import ego_areas
from navscore_ros.core.metric.comfort import extended_comfort, history_comfort
from navscore_ros.core.metric.map_rules import drivable_area_compliance, driving_direction, lane_keeping
from navscore_ros.core.metric.progress import ego_progress, raw_progress
from navscore_ros.core.metric.score import check_states, proposal_metrics
from navscore_ros.core.scene import (
    SIM_DT,
    SIM_STEPS,
    AgentTracks,
    Scene,
    SceneValidationError,
    TrafficLight,
    validate_trajectories,
)

#: The components decidable at t0 (SUBSCORES order); the others (NC, TLC, TTC) need the future.
EXACT_COMPONENTS = ("DAC", "DDC", "EP", "LK", "HC", "EC")
PREDICTED_ONLY = tuple(k for k in SUBSCORES if k not in EXACT_COMPONENTS)
#: The components of :func:`exact_components` that do not need the previous frame.
T0_COMPONENTS = tuple(k for k in EXACT_COMPONENTS if k != "EC")
_COL = {k: j for j, k in enumerate(SUBSCORES)}
EC_INDEX = _COL["EC"]
#: The config exact components are computed with: the labels' metric without the human filter.
EXACT_CONFIG = dataclasses.replace(DEFAULT_CONFIG, human_filter=False)


def check_exact(components) -> tuple[str, ...]:
    """``components`` as a tuple in SUBSCORES order, or ValueError naming one that cannot be exact."""
    comps = tuple(components or ())
    bad = [c for c in comps if c not in EXACT_COMPONENTS]
    if bad:
        raise ValueError(f"exact components {bad}: only {', '.join(EXACT_COMPONENTS)} are decidable at t0 "
                         f"({', '.join(PREDICTED_ONLY)} need other agents' futures or future light states)")
    return tuple(k for k in SUBSCORES if k in comps)


def parse_exact(text: str | None) -> tuple[str, ...] | None:
    """A user's list of exact components (``navscore eval --exact``, ``scorer_node -p exact:=``): None for
    None or '' (the checkpoint's own), () for 'none', the six for 'all', else a comma-separated list
    (checked with :func:`check_exact`)."""
    value = (text or "").strip()
    if not value:
        return None
    if value.lower() in ("none", "all"):
        return () if value.lower() == "none" else EXACT_COMPONENTS
    return check_exact([c.strip() for c in value.split(",") if c.strip()])


def t0_view(scene: Scene) -> Scene:
    """What the runtime knows of ``scene`` at t0: the agents valid at t0 with their t0 state forecast at
    constant velocity over the 41 steps (box, heading and velocity kept), every traffic light held at its
    t0 state, no human trajectory. Nothing of the scene's logged future survives."""
    ag = scene.agents
    keep = np.flatnonzero(ag.valid[:, 0]) if len(ag) else np.zeros(0, np.int64)
    t = SIM_DT * np.arange(SIM_STEPS)
    s0 = ag.states[keep, 0]  # (A, 5): x, y, heading, vx, vy
    states = np.repeat(s0[:, None, :], SIM_STEPS, axis=1)
    states[..., 0] += s0[:, None, 3] * t
    states[..., 1] += s0[:, None, 4] * t
    agents = AgentTracks(tuple(ag.ids[i] for i in keep), ag.types[keep], ag.length[keep], ag.width[keep],
                         ag.height[keep], states, np.ones((len(keep), SIM_STEPS), bool))
    lights = tuple(TrafficLight(light.lane_connector_id, np.full(SIM_STEPS, bool(light.red[0])))
                   for light in scene.map.traffic_lights)
    # Only the forecast tracks are new (their checks can fail: a forecast may leave the 2 km bound); the
    # rest is the validated scene's own, so the view is assembled without validating its map again.
    return _assembled(scene, agents=agents.validated(scene.token),
                      map=dataclasses.replace(scene.map, traffic_lights=lights), human_trajectory=None)


def _assembled(scene: Scene, **parts) -> Scene:
    """``dataclasses.replace(scene, **parts)`` for validated parts: the scene's own fields and ``parts``
    as they are, without ``Scene.__post_init__`` (which re-validates every map polygon)."""
    view = object.__new__(Scene)
    for f in dataclasses.fields(Scene):
        object.__setattr__(view, f.name, parts[f.name] if f.name in parts else getattr(scene, f.name))
    return view


@dataclass(frozen=True)
class ExactContext:
    """One scene's tables for the exact components, built from :func:`t0_view` only.

    maps: the metric's tables of the t0 view (no human filter). reference_masked: the reference's raw
    progress times its gates NC*DAC*DDC*TLC, all on the t0 view (EP's normaliser)."""

    token: str
    velocity: np.ndarray
    acceleration: np.ndarray
    maps: SceneMaps
    reference_masked: float

    @staticmethod
    def build(scene: Scene, *, config: EPDMSConfig = EXACT_CONFIG) -> ExactContext:
        view = t0_view(scene)
        maps = build_scene_maps(view, config)
        ref = reference_planner.reference_trajectory(view, maps)
        ref_states = sim.simulate_poses(ref[None], view.ego.velocity, view.ego.acceleration, token=view.token)
        m = proposal_metrics(maps, ref_states)
        return ExactContext(view.token, np.asarray(view.ego.velocity), np.asarray(view.ego.acceleration), maps,
                            float((m.progress * m.multiplier)[0]))


def simulate(ctx: ExactContext, trajectories) -> np.ndarray:
    """Simulated states (N, 41, 11) of (N, 8, 3) trajectories, from the scene's logged ego state (what
    ``labeling.label`` simulates; the trajectories are checked first)."""
    trajs = validate_trajectories(ctx.token, trajectories)
    if len(trajs) == 0:
        raise SceneValidationError(ctx.token, "trajectories", "empty pool")
    return sim.simulate_poses(sim.reference_poses(trajs, token=ctx.token), ctx.velocity, ctx.acceleration,
                              token=ctx.token)


def exact_components(ctx: ExactContext, states: np.ndarray, previous_states: np.ndarray | None = None) -> np.ndarray:
    """(N, 9) sub-scores in SUBSCORES order of simulated candidates (N, 41, 11): the exact components
    (:data:`EXACT_COMPONENTS`), NaN for the predicted ones, and EC NaN without ``previous_states`` (the
    (41, 11) simulated states of the trajectory deployed in the previous frame)."""
    maps = ctx.maps
    ego = ego_areas(maps, states)
    dac = drivable_area_compliance(ego)
    ddc = driving_direction(maps, ego)
    progress = raw_progress(maps, ego)
    out = np.full((len(states), len(SUBSCORES)), np.nan)
    out[:, _COL["DAC"]] = dac
    out[:, _COL["DDC"]] = ddc
    out[:, _COL["EP"]] = ego_progress(progress, dac * ddc, ctx.reference_masked, maps.config)
    out[:, _COL["LK"]] = lane_keeping(maps, ego)
    out[:, _COL["HC"]] = history_comfort(maps.history, states)
    if previous_states is not None:
        prev = check_states(ctx.token, previous_states, "previous_states", 1)
        out[:, _COL["EC"]] = extended_comfort(states, prev, maps.config)
    return out


def with_exact(predictions: np.ndarray, exact: np.ndarray, components: tuple[str, ...]) -> np.ndarray:
    """Predictions (..., 9) with the columns of ``components`` replaced by ``exact`` (..., 9)."""
    out = np.array(predictions, np.float64, copy=True)
    cols = [_COL[k] for k in components]
    out[..., cols] = exact[..., cols]
    return out
