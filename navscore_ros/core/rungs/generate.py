"""``generate_rungs``: the rungs of one scene (Algorithm 1 for each design, the masks, the random
baseline) as :class:`Rung` records, optionally labeled through ``labeling.label``."""

from __future__ import annotations

import math
import zlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from navscore_ros.core import labeling, sim
from navscore_ros.core.context import SceneContext
from navscore_ros.core.metric import DrivableArea, drivable_area
from navscore_ros.core.rungs.config import (
    DEFAULT_RUNG_CONFIG,
    DESIGNS,
    HEADROOM,
    NO_AREA,
    NO_LEAD,
    OFF_DRIVABLE,
    RANDOM_DESIGNS,
    RungConfig,
    RungError,
)
from navscore_ros.core.rungs.families import (
    arc_lengths,
    design_weights,
    headroom,
    lateral_family,
    lateral_targets,
    longitudinal_family,
    longitudinal_targets,
    path_length,
)
from navscore_ros.core.rungs.margins import (
    CountingEvaluator,
    Evaluator,
    Lead,
    choose_lead,
    lateral_margin,
    lateral_normal,
    longitudinal_margin,
    make_evaluator,
)
from navscore_ros.core.rungs.solver import Problem, solve
from navscore_ros.core.scene import (
    CandidatePool,
    Scene,
    SceneValidationError,
    check_pool_matches,
    validate_trajectories,
)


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
    labels: labeling.Labels | None = None  # of the emitted rungs, in ``emitted`` order

    @property
    def emitted(self) -> list[Rung]:
        return [r for r in self.rungs if not r.masked]


def _check_request(scene: Scene, pool: np.ndarray | CandidatePool | None) -> tuple[np.ndarray, np.ndarray]:
    """The human trajectory and the validated proposals; a CandidatePool must be the scene's own."""
    if isinstance(pool, CandidatePool):
        try:
            check_pool_matches(scene, pool)
        except SceneValidationError as exc:
            raise RungError(str(exc)) from None
        pool = pool.trajectories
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


def length_cap(family: Callable[[np.ndarray], np.ndarray], sign: float, delta_max: float, len_max: float) -> float:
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


def generate_rungs(subject: Scene | SceneContext, pool: np.ndarray | CandidatePool, cfg: RungConfig = DEFAULT_RUNG_CONFIG,
                   evaluator: str | Evaluator | None = None, designs: Sequence[str] | None = None,
                   label: bool = False, vehicle: sim.VehicleParameters = sim.PACIFICA) -> SceneRungs:
    """Build the K rungs of each design for one scene (Algorithm 1), optionally labeled in one call.

    subject: the scene or its SceneContext (pass the context when the scene's pool is labeled too: the
    drivable area and the labeling state are then shared). pool: (N, 8, 3) the planner's proposals (for
    the envelope cap R), or the CandidatePool itself, which must be the scene's (``pool.scene_token`` ==
    the scene's token, else RungError naming both). designs: subset of DESIGNS and RANDOM_DESIGNS (default ``cfg.designs``); random
    designs are drawn after the designed ones, in the numbers the designed ones emit.
    label: also label the emitted rungs (``SceneRungs.labels``) through ``labeling.label``.
    """
    if label and not isinstance(subject, SceneContext):
        subject = SceneContext.build(subject)
    ctx = subject if isinstance(subject, SceneContext) else None
    scene = ctx.scene if ctx is not None else subject
    human, proposals = _check_request(scene, pool)
    v = vehicle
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
            area = ctx.drivable if ctx is not None else drivable_area(scene)
            if area.empty:
                rungs["lateral"] = _masked("lateral", lat_default, human, NO_AREA)
            else:
                lat_normal, _ = lateral_normal(human, area, v)
                lc = cfg.lateral

                def lat_fam(d, n=lat_normal):
                    return lateral_family(human, w_lat, n, d)

                cap = (min(lc.delta_max, R) if lc.envelope_cap == "magnitude"
                       else length_cap(lat_fam, -1.0, lc.delta_max, len_max))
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
                   else length_cap(lon_fam, 1.0, oc.delta_max, len_max))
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
        solutions = solve(problems, counting, cfg.n_bisect)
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
        result.labels = label_rungs(ctx, result.rungs)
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


def label_rungs(subject: Scene | SceneContext, rungs: Sequence[Rung]) -> labeling.Labels | None:
    """EPDMS labels of the emitted rungs, in one ``labeling.label`` call (None when nothing is emitted)."""
    emitted = [r for r in rungs if not r.masked]
    if not emitted:
        return None
    return labeling.label(subject, np.stack([r.trajectory for r in emitted]))
