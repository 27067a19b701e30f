"""``generate_rungs``: the rungs of one scene (Algorithm 1 for each design, the masks, the random
baseline) as :class:`Rung` records, optionally labeled through ``labeling.label``.

The steps, each a function of its own: check the request and measure what every design reads
(:func:`scene_setup`), resolve the requested names (:func:`requested_designs`), make each design concrete
on the scene or mask it (:func:`plan_designs`), solve every plan in one lockstep solver run
(:func:`solve_designs`), draw the random baseline (:func:`random_draws`, :func:`random_baseline`). No step
reads a design's name: what differs between designs is in the design objects (``designs.py``)."""

from __future__ import annotations

import math
import zlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from navscore_ros.core import labeling, sim
from navscore_ros.core.context import SceneContext
from navscore_ros.core.rungs.config import DEFAULT_RUNG_CONFIG, RungConfig
from navscore_ros.core.rungs.designs import RANDOM_OF, REGISTRY, Design, Masked, Plan, SceneSetup
from navscore_ros.core.rungs.families import arc_lengths, headroom, path_length
from navscore_ros.core.rungs.margins import CountingEvaluator, Evaluator, make_evaluator
from navscore_ros.core.rungs.sections import HEADROOM, RungError
from navscore_ros.core.rungs.solver import Problem, Solution, solve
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


def scene_setup(subject: Scene | SceneContext, pool: np.ndarray | CandidatePool, cfg: RungConfig = DEFAULT_RUNG_CONFIG,
                vehicle: sim.VehicleParameters = sim.PACIFICA) -> SceneSetup:
    """Check the request (RungError naming the field) and measure what every design of the scene reads."""
    context = subject if isinstance(subject, SceneContext) else None
    scene = context.scene if context is not None else subject
    human, proposals = _check_request(scene, pool)
    return SceneSetup(scene, context, human, headroom(human, proposals), float(path_length(proposals).max()),
                      arc_lengths(human), cfg, vehicle)


def requested_designs(token: str, names: Sequence[str]) -> tuple[str, ...]:
    """``names`` checked against the registry (designs and random baselines); RungError naming the scene."""
    names = tuple(names)
    for name in names:
        if name not in REGISTRY and name not in RANDOM_OF:
            raise RungError(f"scene {token!r}: unknown design {name!r}")
    return names


def solved_designs(names: Sequence[str]) -> list[Design]:
    """The designs to solve, in registry order: those asked for and those whose random baseline is (it
    draws as many rungs as the design emits)."""
    return [d for d in REGISTRY.values() if d.name in names or d.random_name in names]


def plan_designs(setup: SceneSetup, designs: Sequence[Design]) -> dict[str, Plan | Masked]:
    """Each design made concrete on the scene, or masked: all of them when the planner's headroom R is
    under ``min_headroom`` (Algorithm 1, line 1)."""
    if setup.headroom < setup.cfg.min_headroom:
        return {d.name: Masked(d, HEADROOM) for d in designs}
    return {d.name: d.plan(setup) for d in designs}


def _masked(design: str, targets: np.ndarray, human: np.ndarray, reason: str) -> list[Rung]:
    return [Rung(design, k, float(t), math.nan, math.nan, True, reason, human.copy()) for k, t in enumerate(targets)]


def _solved(problem: Problem, sol: Solution, human: np.ndarray) -> list[Rung]:
    """The solver's answer per target: emitted at the hit side of the bracket, or masked with its reason."""
    out = []
    for k, reason in enumerate(sol.reason):
        if reason:
            out.append(Rung(problem.design, k, float(problem.targets[k]), math.nan, math.nan, True, reason,
                            human.copy()))
        else:
            out.append(Rung(problem.design, k, float(problem.targets[k]), float(sol.achieved[k]),
                            float(sol.delta[k]), False, "", sol.trajectories[k]))
    return out


def solve_designs(plans: Mapping[str, Plan | Masked], setup: SceneSetup,
                  evaluator: Evaluator) -> tuple[dict[str, list[Rung]], dict[str, float]]:
    """The K rungs of every design (name -> rungs) and the human's margin m_h of each solved one.

    All plans go through one :func:`solve` (one batched grid call, then batched bisection). A target
    schedule relative to m_h = M(E(tau_h)) is set by the solver from the grid's d = 0 margin, so m_h
    costs no extra simulation; a design that refuses that m_h is masked after the solve."""
    rungs = {name: _masked(name, p.design.targets(setup.cfg), setup.human, p.reason)
             for name, p in plans.items() if isinstance(p, Masked)}
    live = [p for p in plans.values() if isinstance(p, Plan)]
    if not live:
        return rungs, {}
    problems = [p.problem(setup.cfg) for p in live]
    human_margin = {}
    for plan, problem, sol in zip(live, problems, solve(problems, evaluator, setup.cfg.n_bisect), strict=True):
        name = plan.design.name
        human_margin[name] = m_h = float(sol.grid_margins[0])
        refused = plan.design.refuse_human(m_h)
        rungs[name] = _masked(name, problem.targets, setup.human, refused) if refused else _solved(problem, sol,
                                                                                                    setup.human)
    return rungs, human_margin


@dataclass(frozen=True)
class Draw:
    """One design's share of the random baseline: its plan (family, range) and how many magnitudes to draw."""

    plan: Plan
    count: int


def random_draws(plans: Mapping[str, Plan | Masked], rungs: Mapping[str, Sequence[Rung]],
                 names: Sequence[str]) -> list[Draw]:
    """The random baselines asked for in ``names``, in registry order, each as many as its design emitted
    (a design that emitted none draws nothing)."""
    out = []
    for name, design in REGISTRY.items():
        count = sum(1 for r in rungs.get(name, []) if not r.masked)
        if design.random_name in names and count:
            out.append(Draw(plans[name], count))
    return out


def random_baseline(draws: Sequence[Draw], setup: SceneSetup, evaluator: Evaluator) -> list[Rung]:
    """Random magnitudes uniform on each design's range [0, cap], in its direction, through its family;
    seeded by ``random_seed`` and the scene token, drawn in ``draws`` order. Their achieved margins are
    measured with the same E, in one batched call; targets NaN."""
    if not draws:
        return []
    rng = np.random.default_rng([setup.cfg.random_seed, zlib.crc32(setup.scene.token.encode())])
    deltas = [d.plan.design.sign * rng.uniform(0.0, d.plan.cap, d.count) for d in draws]
    trajs = [d.plan.family(x) for d, x in zip(draws, deltas, strict=True)]
    ev = evaluator(np.concatenate(trajs, axis=0))
    out, o = [], 0
    for d, delta, traj in zip(draws, deltas, trajs, strict=True):
        margin = d.plan.margin(ev.take(slice(o, o + len(traj))))
        o += len(traj)
        out += [Rung(d.plan.design.random_name, k, math.nan, float(margin[k]), float(delta[k]), False, "", traj[k])
                for k in range(len(traj))]
    return out


def generate_rungs(subject: Scene | SceneContext, pool: np.ndarray | CandidatePool, cfg: RungConfig = DEFAULT_RUNG_CONFIG,
                   evaluator: str | Evaluator | None = None, designs: Sequence[str] | None = None,
                   label: bool = False, vehicle: sim.VehicleParameters = sim.PACIFICA) -> SceneRungs:
    """Build the K rungs of each design for one scene (Algorithm 1), optionally labeled in one call.

    subject: the scene or its SceneContext (pass the context when the scene's pool is labeled too: the
    drivable area and the labeling state are then shared). pool: (N, 8, 3) the planner's proposals (for
    the envelope cap R), or the CandidatePool itself, which must be the scene's (``pool.scene_token`` ==
    the scene's token, else RungError naming both). designs: names of the registry, designs and random
    baselines (default ``cfg.designs``); designed rungs come first, then the random ones, in registry
    order, the random ones in the numbers the designed ones emit.
    label: also label the emitted rungs (``SceneRungs.labels``) through ``labeling.label``.
    """
    if label and not isinstance(subject, SceneContext):
        subject = SceneContext.build(subject)
    setup = scene_setup(subject, pool, cfg, vehicle)
    names = requested_designs(setup.scene.token, cfg.designs if designs is None else designs)
    counting = CountingEvaluator(make_evaluator(setup.scene, cfg, evaluator))
    plans = plan_designs(setup, solved_designs(names))
    rungs, human_margin = solve_designs(plans, setup, counting)
    out = [r for name in REGISTRY if name in names for r in rungs.get(name, [])]
    out += random_baseline(random_draws(plans, rungs, names), setup, counting)
    caps = {name: p.cap for name, p in plans.items() if p.cap is not None}
    leads = [p.lead.track_id for p in plans.values() if isinstance(p, Plan) and p.lead is not None]
    result = SceneRungs(setup.scene.token, out, setup.headroom, human_margin, caps, leads[0] if leads else None,
                        counting.trajectories, counting.calls)
    if label:
        result.labels = label_rungs(subject, result.rungs)
    return result


def label_rungs(subject: Scene | SceneContext, rungs: Sequence[Rung]) -> labeling.Labels | None:
    """EPDMS labels of the emitted rungs, in one ``labeling.label`` call (None when nothing is emitted)."""
    emitted = [r for r in rungs if not r.masked]
    if not emitted:
        return None
    return labeling.label(subject, np.stack([r.trajectory for r in emitted]))
