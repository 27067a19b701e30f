"""Algorithm 1 of the paper: solve every design's targets of one scene in lockstep (one batched grid call
of the evaluator, then batched bisection)."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from navscore_ros.core.rungs.margins import Evaluated, Evaluator
from navscore_ros.core.rungs.sections import AT_ZERO, UNREACHABLE


@dataclass
class Problem:
    """One design of one scene for the solver: family d -> trajectories, margin on E's output, targets,
    and the grid (N,) of signed magnitudes, grid[0] = 0, |grid| increasing. ``targets_from_human``, when
    set, replaces the targets after the grid call from the margin at grid[0] = 0 (= M(E(tau_h)))."""

    design: str
    family: Callable[[np.ndarray], np.ndarray]
    margin: Callable[[Evaluated], np.ndarray]
    targets: np.ndarray
    grid: np.ndarray
    targets_from_human: Callable[[float], np.ndarray] | None = None  # lateral: m_h -> schedule


@dataclass
class Solution:
    """Per target: delta (NaN when masked), achieved margin, mask reason ("" = emitted), trajectories (K, 8, 3)."""

    delta: np.ndarray
    achieved: np.ndarray
    reason: list[str]
    trajectories: np.ndarray
    grid_margins: np.ndarray


def solve(problems: Sequence[Problem], evaluator: Evaluator, n_bisect: int) -> list[Solution]:
    """Algorithm 1 for several designs in lockstep: one batched E call for all grids, then ``n_bisect``
    batched bisection calls (each evaluates the midpoints of every open bracket of every design)."""
    batches = [p.family(p.grid) for p in problems]
    sizes = [len(b) for b in batches]
    ev = evaluator(np.concatenate(batches, axis=0))
    offsets = np.cumsum([0] + sizes)
    grid_margins = [p.margin(ev.take(slice(o, o + n))) for p, o, n in zip(problems, offsets[:-1], sizes, strict=True)]

    lo, hi, hi_m, reason = [], [], [], []
    for p, m in zip(problems, grid_margins, strict=True):
        if p.targets_from_human is not None:
            p.targets = np.asarray(p.targets_from_human(float(m[0])), dtype=np.float64)
        hits = m[None, :] <= p.targets[:, None]  # (K, N)
        first = np.where(hits.any(axis=1), np.argmax(hits, axis=1), -1)
        r = [UNREACHABLE if f < 0 else AT_ZERO if f == 0 else "" for f in first]
        ok = first > 0
        lo.append(np.where(ok, p.grid[np.maximum(first - 1, 0)], np.nan))
        hi.append(np.where(ok, p.grid[np.maximum(first, 0)], np.nan))
        hi_m.append(np.where(ok, m[np.maximum(first, 0)], np.nan))
        reason.append(r)

    for _ in range(n_bisect):
        active = [np.flatnonzero(~np.isnan(h)) for h in hi]
        if not any(len(a) for a in active):
            break
        mids = [(lo[j][a] + hi[j][a]) / 2 for j, a in enumerate(active)]
        trajs = [p.family(mid) for p, mid in zip(problems, mids, strict=True) if len(mid)]
        ev_mid = evaluator(np.concatenate(trajs, axis=0))
        o = 0
        for j, (p, a, mid) in enumerate(zip(problems, active, mids, strict=True)):
            if not len(a):
                continue
            m = p.margin(ev_mid.take(slice(o, o + len(a))))
            o += len(a)
            reach = m <= p.targets[a]
            hi[j][a] = np.where(reach, mid, hi[j][a])
            hi_m[j][a] = np.where(reach, m, hi_m[j][a])
            lo[j][a] = np.where(reach, lo[j][a], mid)

    out = []
    for p, h, hm, r, gm in zip(problems, hi, hi_m, reason, grid_margins, strict=True):
        trajs = p.family(np.nan_to_num(h))
        out.append(Solution(h, hm, r, trajs, gm))
    return out
