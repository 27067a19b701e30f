"""Pool realism statistics: does a planner's pool look like the paper's planners' pools?

For every scene, the pool is labeled with the project's EPDMS (``labeling.label``), then:

- ``nc_fail_rate`` / ``dac_fail_rate``: fraction of all proposals with NC == 0 / DAC == 0 (the paper's
  DiffusionDrive and MeanFuser: 8-17 % on navtrain); ``nc_below_one_rate`` also counts NC = 0.5;
- ``own_pick_epdms``: mean EPDMS of the planner's own pick (argmax of its scores);
- ``best_of_n_epdms``: mean of the pool's best EPDMS (the oracle ceiling); ``gap`` = ceiling - own pick;
- ``mean_proposal_epdms``: the average proposal; ``human_epdms`` when the scenes carry one;
- EC (two-frame extended comfort) over the frames that have a previous frame: ``own_pick_ec_rate``
  (share of frames whose own pick has EC = 1), ``best_of_n_ec_rate`` (share of frames where some
  proposal has EC = 1: the ceiling a scorer could reach), ``proposal_ec_rate`` (share of all proposals
  with EC = 1) and ``ec_frames`` (how many frames had a previous frame);
- ``reversing_rate``: share of proposals whose final pose ends more than ``REVERSING_M`` behind the ego
  (x < -1 m in the ego frame: a pool that backs up from a standstill), and ``reversing_scenes_rate``, the
  share of scenes with at least one such proposal;
- pool shape: ``spread_m`` (mean distance of the proposals' final positions to the pool's mean final
  position), ``min_ade_m`` / ``mean_ade_m`` (to the human trajectory) and ``near_human_fraction``
  (share of proposals within ``NEAR_HUMAN_ADE`` m average displacement of the human trajectory).

EC needs the previous frame: a scene whose ``previous_token`` is the scene labeled just before it gets
that scene's own-pick simulated states as ``previous`` (one pool replayed per log, as a planner would
drive the log open-loop); other scenes get ``previous=None``.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

import numpy as np

from navscore_ros.core.context import SceneContext
from navscore_ros.core.labeling import label
from navscore_ros.core.scene import CandidatePool, Scene

NEAR_HUMAN_ADE = 2.0  # m
REVERSING_M = 1.0  # a proposal ending this far behind the ego (ego-frame x < -REVERSING_M) is reversing


@dataclass
class PoolStats:
    """Running sums over scenes; :meth:`summary` gives the table."""

    scenes: int = 0
    proposals: int = 0
    nc_fail: int = 0
    nc_below_one: int = 0
    dac_fail: int = 0
    reversing: int = 0
    reversing_scenes: int = 0
    own_pick: list = field(default_factory=list)
    best: list = field(default_factory=list)
    mean: list = field(default_factory=list)
    human: list = field(default_factory=list)
    spread: list = field(default_factory=list)
    min_ade: list = field(default_factory=list)
    mean_ade: list = field(default_factory=list)
    near_human: int = 0
    pick_is_best: int = 0
    ec_frames: int = 0
    ec_proposals: int = 0
    own_pick_ec: int = 0
    best_ec: int = 0
    proposal_ec: int = 0

    def add(self, pool: CandidatePool, labels, human_trajectory: np.ndarray | None, human_epdms: float | None) -> None:
        epdms = np.nan_to_num(np.asarray(labels.epdms, float), nan=0.0)
        nc, dac = np.asarray(labels.NC, float), np.asarray(labels.DAC, float)
        pick = int(np.argmax(pool.planner_scores))
        self.scenes += 1
        self.proposals += len(pool)
        self.nc_fail += int(np.sum(nc == 0))
        self.nc_below_one += int(np.sum(nc < 1))
        self.dac_fail += int(np.sum(dac == 0))
        backwards = int(np.sum(pool.trajectories[:, -1, 0] < -REVERSING_M))
        self.reversing += backwards
        self.reversing_scenes += int(backwards > 0)
        self.own_pick.append(epdms[pick])
        self.best.append(epdms.max())
        self.mean.append(epdms.mean())
        self.pick_is_best += int(epdms[pick] >= epdms.max() - 1e-9)
        ec = np.asarray(labels.EC, float)
        if np.isfinite(ec).any():  # EC is NaN for the whole pool when the frame has no previous frame
            self.ec_frames += 1
            self.ec_proposals += len(ec)
            self.own_pick_ec += int(ec[pick] == 1)
            self.best_ec += int(np.any(ec == 1))
            self.proposal_ec += int(np.sum(ec == 1))
        ends = pool.trajectories[:, -1, :2]
        self.spread.append(float(np.linalg.norm(ends - ends.mean(0), axis=1).mean()))
        if human_trajectory is not None:
            ade = np.linalg.norm(pool.trajectories[..., :2] - human_trajectory[None, :, :2], axis=-1).mean(1)
            self.min_ade.append(ade.min())
            self.mean_ade.append(ade.mean())
            self.near_human += int(np.sum(ade < NEAR_HUMAN_ADE))
        if human_epdms is not None and np.isfinite(human_epdms):
            self.human.append(human_epdms)

    def summary(self) -> dict:
        def m(values):
            return float(np.mean(values)) if values else float("nan")

        n = max(self.proposals, 1)
        out = {
            "scenes": self.scenes,
            "proposals": self.proposals,
            "nc_fail_rate": self.nc_fail / n,
            "nc_below_one_rate": self.nc_below_one / n,
            "dac_fail_rate": self.dac_fail / n,
            "reversing_rate": self.reversing / n,
            "reversing_scenes_rate": self.reversing_scenes / max(self.scenes, 1),
            "own_pick_epdms": m(self.own_pick),
            "best_of_n_epdms": m(self.best),
            "gap": m(self.best) - m(self.own_pick),
            "own_pick_is_best_rate": self.pick_is_best / max(self.scenes, 1),
            "ec_frames": self.ec_frames,
            "own_pick_ec_rate": self.own_pick_ec / self.ec_frames if self.ec_frames else float("nan"),
            "best_of_n_ec_rate": self.best_ec / self.ec_frames if self.ec_frames else float("nan"),
            "proposal_ec_rate": self.proposal_ec / self.ec_proposals if self.ec_proposals else float("nan"),
            "mean_proposal_epdms": m(self.mean),
            "human_epdms": m(self.human),
            "spread_m": m(self.spread),
            "min_ade_m": m(self.min_ade),
            "mean_ade_m": m(self.mean_ade),
            "near_human_fraction": self.near_human / n if self.min_ade else float("nan"),
        }
        return out


def pool_statistics(scenes: Iterable[Scene], propose: Callable[[list[Scene]], list[CandidatePool]],
                    batch_size: int = 64, with_human: bool = True,
                    progress: Callable[[int], None] | None = None) -> dict:
    """Label every scene's pool (and human trajectory) with ``labeling.label`` and summarise (see the
    module docstring). propose: scenes -> pools (a planner's ``propose_batch``). ``progress(1)`` is called
    after each labeled scene (labeling is the slow part: ~0.7 s a scene; a bar per batch would stall)."""
    stats = PoolStats()
    prev_token, prev_states = None, None
    batch: list[Scene] = []

    def flush(batch: list[Scene]) -> None:
        nonlocal prev_token, prev_states
        for scene, pool in zip(batch, propose(batch), strict=False):
            previous = prev_states if (scene.previous_token and scene.previous_token == prev_token) else None
            ctx = SceneContext.build(scene)  # pool and human share the scene's reference and map tables
            labels = label(ctx, pool.trajectories, previous=previous)
            human_epdms = None
            if with_human and scene.human_trajectory is not None:
                human_epdms = float(np.asarray(label(ctx, scene.human_trajectory[None]).epdms)[0])
            stats.add(pool, labels, scene.human_trajectory, human_epdms)
            pick = int(np.argmax(pool.planner_scores))
            prev_token, prev_states = scene.token, np.asarray(labels.states)[pick]
            if progress:
                progress(1)

    for scene in scenes:
        batch.append(scene)
        if len(batch) >= batch_size:
            flush(batch)
            batch = []
    if batch:
        flush(batch)
    if stats.scenes == 0:
        raise ValueError("planner stats: no scenes")
    return stats.summary()
