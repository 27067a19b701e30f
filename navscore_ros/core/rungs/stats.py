"""Rung statistics over many scenes (``navscore rungs stats``) and the data of its figures
(``navscore rungs figure``): per-rung records, their aggregate by design and rung index, the running
totals of a bag, the scene each figure shows and a design's margin profile on one scene. Pure
computation: the CLI parses arguments, draws and prints."""

from __future__ import annotations

from collections import Counter, defaultdict
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from navscore_ros.core import sim
from navscore_ros.core.rungs.config import RungConfig
from navscore_ros.core.rungs.designs import REGISTRY, Design, Masked, design_of, is_random
from navscore_ros.core.rungs.generate import Rung, SceneRungs, generate_rungs, scene_setup
from navscore_ros.core.rungs.margins import Evaluated, identity_evaluator, sim_evaluator
from navscore_ros.core.rungs.sections import ALL_STEPS
from navscore_ros.core.scene import SIM_DT, SIM_STEPS, Scene

LABELED_RULES = ("DAC", "NC", "TTC")  # the sub-scores a record carries when its scene was labeled


def percentiles(values: Sequence[float]) -> dict:
    """min / p5 / p50 / p95 / max and the mean |value| ({} when empty)."""
    v = np.asarray(values, dtype=float)
    if not len(v):
        return {}
    q = np.percentile(v, [0, 5, 50, 95, 100])
    return {"min": q[0], "p5": q[1], "p50": q[2], "p95": q[3], "max": q[4], "mean_abs": float(np.abs(v).mean())}


def rung_records(result: SceneRungs) -> list[dict]:
    """One record per rung of a scene: design, index, masked, reason, target, achieved and, for emitted
    rungs of a labeled scene, DAC / NC / TTC."""
    labels = result.labels
    rows, j = [], 0
    for r in result.rungs:
        row = {"design": r.design, "index": r.index, "masked": r.masked, "reason": r.reason,
               "target": r.target_margin, "achieved": r.achieved_margin}
        if labels is not None and not r.masked:
            for name in LABELED_RULES:
                row[name] = float(np.asarray(getattr(labels, name))[j])
            j += 1
        rows.append(row)
    return rows


def _rule_rates(design: str, k: int, rule: str, labeled: list[dict]) -> dict:
    """The rule's rate of labeled emitted rungs, read as the rung's purpose: a random rung's pass rate,
    a near-miss's (k = 0) pass rate, a violation's fail rate; TTC reported alongside."""
    passed = np.array([r[rule] == 1.0 for r in labeled])
    ttc = np.array([r["TTC"] == 1.0 for r in labeled if np.isfinite(r.get("TTC", np.nan))])
    if is_random(design):
        return {f"{rule}_pass_rate": float(passed.mean()), "TTC_pass_rate": float(ttc.mean()) if len(ttc) else None}
    if k == 0:  # near-miss: should pass its rule
        return {f"near_miss_{rule}_pass_rate": float(passed.mean()),
                "near_miss_TTC_pass_rate": float(ttc.mean()) if len(ttc) else None}
    return {f"violation_{rule}_fail_rate": float(1.0 - passed.mean()),  # violation: should fail it
            "violation_TTC_fail_rate": float(1.0 - ttc.mean()) if len(ttc) else None}


def rung_statistics(records: list[dict]) -> dict:
    """Aggregate per-rung records (design, index, masked, reason, target, achieved, DAC, NC, TTC) by
    ``design[index]``: counts, emitted rate, mask reasons, the rate of the rule the design probes and,
    for designed rungs, the achieved-minus-target percentiles."""
    groups: dict[tuple[str, int], list[dict]] = defaultdict(list)
    for r in records:
        groups[(r["design"], r["index"])].append(r)
    out: dict[str, dict] = {}
    for (design, k), rows in sorted(groups.items()):
        n = len(rows)
        emitted = [r for r in rows if not r["masked"]]
        entry = {"n": n, "emitted": len(emitted), "emitted_rate": len(emitted) / n if n else 0.0,
                 "masked_reasons": dict(Counter(r["reason"] for r in rows if r["masked"]))}
        rule = design_of(design).rule
        labeled = [r for r in emitted if r.get(rule) is not None and np.isfinite(r[rule])]
        if labeled:
            entry.update(_rule_rates(design, k, rule, labeled))
        if not is_random(design):
            entry["achieved_minus_target"] = percentiles([r["achieved"] - r["target"] for r in emitted])
        out[f"{design}[{k}]"] = entry
    return out


def ramp_settings(cfg: RungConfig) -> dict:
    """Each design's ramp parameters (what a stats summary records of the config)."""
    return {d.name: {"ramp_scale": d.params(cfg).ramp_scale, "ramp_s0": d.params(cfg).ramp_s0,
                     "ramp_time": d.params(cfg).ramp_time} for d in REGISTRY.values()}


@dataclass
class StatsTally:
    """Running totals of ``rungs stats`` over a bag's scenes (:meth:`add` one SceneRungs at a time)."""

    min_headroom: float
    records: list[dict] = field(default_factory=list)
    headrooms: list[float] = field(default_factory=list)
    simulations: int = 0
    headroom_masked: int = 0

    @property
    def scenes(self) -> int:
        return len(self.headrooms)

    def add(self, result: SceneRungs) -> None:
        self.records += rung_records(result)
        self.simulations += result.simulations
        self.headroom_masked += int(result.headroom < self.min_headroom)
        self.headrooms.append(result.headroom)

    def summary(self, planner: str, cfg: RungConfig, seconds: float) -> dict:
        """The JSON summary: scenes, planner, evaluator, ramp settings, headroom, simulations per scene,
        seconds and the per-rung statistics."""
        return {"scenes": self.scenes, "planner": planner, "evaluator": cfg.evaluator, "ramp": ramp_settings(cfg),
                "headroom_masked_scenes": int(self.headroom_masked), "headroom_m": percentiles(self.headrooms),
                "sims_per_scene": self.simulations / self.scenes, "seconds": round(seconds, 3),
                "rungs": rung_statistics(self.records)}


@dataclass(frozen=True)
class FigureScene:
    """The scene a design's figure shows: its emitted count, the scene, its pool, the design's rungs, R."""

    emitted: int
    scene: Scene
    pool: np.ndarray
    rungs: list[Rung]
    headroom: float


def figure_scenes(items: Iterable[tuple[Scene, np.ndarray]], cfg: RungConfig, designs: Sequence[str],
                  tokens: Mapping[str, str | None]) -> dict[str, FigureScene]:
    """Per design, the first scene that emits all its K rungs (else the one that emits most), or the scene
    of ``tokens[design]`` when given. Stops reading ``items`` once every design is settled."""
    full = {d: len(design_of(d).targets(cfg)) for d in designs}
    best: dict[str, FigureScene] = {}

    def count(d: str) -> int:
        return best[d].emitted if d in best else 0

    for scene, pool in items:
        todo = [d for d in designs if tokens.get(d) in (None, scene.token) and count(d) < full[d]]
        if not todo:
            if all(count(d) == full[d] or tokens.get(d) is not None and d in best for d in designs):
                break
            continue
        result = generate_rungs(scene, pool, cfg, designs=tuple(todo))
        for d in todo:
            mine = [r for r in result.rungs if r.design == d]
            emitted = sum(not r.masked for r in mine)
            if emitted > count(d) or (tokens.get(d) is not None and d not in best):
                best[d] = FigureScene(emitted, scene, pool, mine, result.headroom)
    return best


@dataclass(frozen=True)
class MarginProfile:
    """The solver's view of one design on one scene: the margin over |delta| in [0, cap] on the rollout
    (E = sim, all states) and on the waypoints (E = identity), and the per-step margin over the horizon
    of the simulated human and of each emitted rung (NaN at steps that do not count); ``rungs`` the
    design's rungs on the scene (their targets), ``emitted`` those of them that were emitted."""

    design: Design
    magnitudes: np.ndarray
    sim_margins: np.ndarray
    identity_margins: np.ndarray
    cap: float
    headroom: float
    times: np.ndarray
    human_steps: np.ndarray
    rung_steps: np.ndarray
    rungs: list[Rung]
    emitted: list[Rung]


def _finite(values: np.ndarray) -> np.ndarray:
    return np.where(np.isfinite(values), values, np.nan)


def margin_profile(scene: Scene, pool: np.ndarray, rungs: Sequence[Rung], design: Design, cfg: RungConfig,
                   points: int = 200) -> MarginProfile | Masked:
    """The :class:`MarginProfile` of ``design`` on ``scene`` (its plan as the generator makes it), or the
    Masked reason when the scene cannot host the design (no drivable area, no lead vehicle)."""
    setup = scene_setup(scene, pool, cfg)
    plan = design.plan(setup)
    if isinstance(plan, Masked):
        return plan
    deltas = plan.grid(points)
    trajs = plan.family(deltas)
    m_sim = plan.margin(sim_evaluator(scene)(trajs))
    m_id = plan.margin(identity_evaluator()(trajs))
    emitted = [r for r in rungs if not r.masked]
    v, a = scene.ego.velocity, scene.ego.acceleration

    def per_step(trajectories: np.ndarray) -> np.ndarray:
        states = sim.simulate(trajectories, v, a)
        return _finite(plan.step_margin(Evaluated(states[..., :3], ALL_STEPS)))

    human = per_step(setup.human[None])[0]
    steps = per_step(np.stack([r.trajectory for r in emitted])) if emitted else np.zeros((0, SIM_STEPS))
    return MarginProfile(design, np.abs(deltas), m_sim, m_id, plan.cap, setup.headroom,
                         np.arange(SIM_STEPS) * SIM_DT, human, steps, list(rungs), emitted)
