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
     positive inside, minimised over corners and steps. The area is the metric's own
     (``metric.DrivableArea``): the sign is DAC's test (strictly inside one of those polygons). With the evaluator ``E = sim`` the corners are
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

**Designs are objects** (``designs``): :data:`REGISTRY` maps each name to a :class:`Design` that owns
its rule, config section, family direction, envelope cap, margin and targets (and names its random
baseline, ``random_<name>``); the generator, the config check, the statistics and the CLI read the
registry, never a design's name, so a third design is one new object (docs/RUNGS.md).

Modules, leaf first: ``sections`` (the per-design config sections, mask-reason names, RungError),
``families`` (steps 2-3 and 5: path geometry, ramp, families, targets, headroom, length cap), ``margins``
(step 1: evaluators, both margins, the lead vehicle), ``solver`` (Algorithm 1), ``designs`` (the design
objects and the registry), ``config`` (RungConfig, checked against the registry), ``generate``
(:func:`generate_rungs` in named steps, the random baseline, labeling), ``stats`` (statistics over
scenes and the figures' data).
"""

from navscore_ros.core.rungs.config import (
    DEFAULT_CONFIG_PATH,
    DEFAULT_RUNG_CONFIG,
    RungConfig,
    config_from_dict,
    load_config,
)
from navscore_ros.core.rungs.designs import (
    DESIGNS,
    LATERAL,
    LONGITUDINAL,
    RANDOM_DESIGNS,
    RANDOM_OF,
    REGISTRY,
    Design,
    LateralDesign,
    LongitudinalDesign,
    Masked,
    Plan,
    SceneSetup,
    design_of,
    is_random,
)
from navscore_ros.core.rungs.families import (
    arc_lengths,
    design_weights,
    fallback_pool,
    headroom,
    lateral_family,
    lateral_targets,
    length_cap,
    longitudinal_family,
    longitudinal_targets,
    path_length,
    ramp,
    ramp_scale,
    read_path,
    with_origin,
)
from navscore_ros.core.rungs.generate import (
    Draw,
    Rung,
    SceneRungs,
    generate_rungs,
    label_rungs,
    plan_designs,
    random_baseline,
    random_draws,
    requested_designs,
    scene_setup,
    solve_designs,
)
from navscore_ros.core.rungs.margins import (
    CountingEvaluator,
    Evaluated,
    Evaluator,
    Lead,
    bumper_gaps,
    choose_lead,
    identity_evaluator,
    lateral_clearances,
    lateral_margin,
    lateral_normal,
    longitudinal_margin,
    make_evaluator,
    sim_evaluator,
)
from navscore_ros.core.rungs.sections import (
    ALL_STEPS,
    AT_ZERO,
    HEADROOM,
    MASK_REASONS,
    NO_AREA,
    NO_HUMAN,
    NO_LEAD,
    OFF_DRIVABLE,
    RAMP_SCALES,
    UNREACHABLE,
    WAYPOINT_STEPS,
    LateralConfig,
    LongitudinalConfig,
    RungError,
)
from navscore_ros.core.rungs.solver import Problem, Solution, solve
from navscore_ros.core.rungs.stats import (
    FigureScene,
    MarginProfile,
    StatsTally,
    figure_scenes,
    margin_profile,
    percentiles,
    ramp_settings,
    rung_records,
    rung_statistics,
)

__all__ = [
    "DEFAULT_CONFIG_PATH", "DEFAULT_RUNG_CONFIG", "RungConfig", "config_from_dict", "load_config",
    "DESIGNS", "LATERAL", "LONGITUDINAL", "RANDOM_DESIGNS", "RANDOM_OF", "REGISTRY", "Design", "LateralDesign",
    "LongitudinalDesign", "Masked", "Plan", "SceneSetup", "design_of", "is_random",
    "arc_lengths", "design_weights", "fallback_pool", "headroom", "lateral_family", "lateral_targets", "length_cap",
    "longitudinal_family", "longitudinal_targets", "path_length", "ramp", "ramp_scale", "read_path", "with_origin",
    "Draw", "Rung", "SceneRungs", "generate_rungs", "label_rungs", "plan_designs", "random_baseline", "random_draws",
    "requested_designs", "scene_setup", "solve_designs",
    "CountingEvaluator", "Evaluated", "Evaluator", "Lead", "bumper_gaps", "choose_lead", "identity_evaluator",
    "lateral_clearances", "lateral_margin", "lateral_normal", "longitudinal_margin", "make_evaluator", "sim_evaluator",
    "ALL_STEPS", "AT_ZERO", "HEADROOM", "MASK_REASONS", "NO_AREA", "NO_HUMAN", "NO_LEAD", "OFF_DRIVABLE",
    "RAMP_SCALES", "UNREACHABLE", "WAYPOINT_STEPS", "LateralConfig", "LongitudinalConfig", "RungError",
    "Problem", "Solution", "solve",
    "FigureScene", "MarginProfile", "StatsTally", "figure_scenes", "margin_profile", "percentiles", "ramp_settings",
    "rung_records", "rung_statistics",
]
