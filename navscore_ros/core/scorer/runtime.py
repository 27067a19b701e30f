"""The scorer at deployment: one candidate pool in, one :class:`~navscore_ros.core.scene.Selection` out.

This is what ``scorer_node`` runs (the node is a thin adapter around :class:`PoolScorer`) and what offline
evaluation runs (:func:`predict_pool` is called by ``evaluate.scorer_predictions`` scene by scene), so the
live graph and ``navscore eval`` compute the same bits:

- inputs at the precision the scorer was trained on: trajectories float32, context tokens rounded through
  float16 (datasets store them so; ``dataset/format.py``);
- one pool per forward pass: CPU kernels choose their blocking by batch size, so a batched pass gives a
  pool scores that depend (~1e-7) on its batch-mates, and a near-tie could flip the pick;
- the pick: the EPDMS formula over the nine predictions (``compose``), argmax with the lowest index on ties.

    scorer = PoolScorer.load("checkpoints/scorers/dd20_design.pt")   # or PoolScorer.shipped("dd20") (plain)
    selection = scorer.select(pool)                                  # Selection (index, scores, ...)

Errors: a checkpoint that does not fit (missing, corrupt, trained on another planner, other context
width) is a :class:`~navscore_ros.core.scorer.model.ScorerCheckpointError`; a pool the scorer cannot read
(other planner, other context width, no real context token) is a :class:`ScorerInputError`. Both are
ValueErrors naming the file or the scene token.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from navscore_ros.core.planners.config import PROFILES
from navscore_ros.core.scene import CandidatePool, Selection
from navscore_ros.core.scorer.compose import COMPOSITIONS, compose_epdms_np, select
from navscore_ros.core.scorer.model import Scorer, ScorerCheckpointError, ScorerConfig, context_mask, load_scorer
from navscore_ros.paths import data_path

SCORER_DIR = data_path("checkpoints/scorers")  # the checkout's, else the installed share/navscore_ros


class ScorerInputError(ValueError):
    """A pool this scorer cannot score: the message names the scene token and what does not fit; ``reason``
    is a short key for counting ("planner", "context width", "no context")."""

    def __init__(self, message: str, reason: str):
        super().__init__(message)
        self.reason = reason


#: Which shipped scorer is the default: plain (pools only), the best of the shipped scorers on the held-out
#: procedural test logs (dd20, 288 scenes: own pick 86.61, plain 90.69, design 89.02; mf8: plain 88.4, design
#: 87.1; docs/SCORER.md). The design scorers (``<planner>_design.pt``) are one ``checkpoint`` away.
DEFAULT_VARIANT = "plain"


def shipped_scorer(planner: str, variant: str = DEFAULT_VARIANT) -> Path:
    """A shipped scorer of a built-in planner: ``checkpoints/scorers/<planner>_<variant>.pt`` (plain | design)."""
    return SCORER_DIR / f"{planner}_{variant}.pt"


def checkpoint_id(path: str | Path) -> str:
    """``"<file name>@<first 12 hex of its sha256>"``: which checkpoint picked (recorded in every Selection)."""
    path = Path(path)
    return f"{path.name}@{hashlib.sha256(path.read_bytes()).hexdigest()[:12]}"


def prepare_inputs(trajectories: np.ndarray, context: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N, 8, 3) trajectories and (T, D) context -> float32 arrays as the scorer was trained on them
    (context rounded through float16, as datasets store it; idempotent on dataset arrays)."""
    traj = np.ascontiguousarray(trajectories, dtype=np.float32)
    ctx = np.ascontiguousarray(np.asarray(context).astype(np.float16), dtype=np.float32)
    return traj, ctx


def predict_pool(model: Scorer, trajectories: np.ndarray, context: np.ndarray, device: str = "cpu") -> np.ndarray:
    """Predicted sub-scores (N, 9) float64 of one pool's candidates (one forward pass, batch of one)."""
    traj, ctx = prepare_inputs(trajectories, context)
    with torch.inference_mode():
        t = torch.from_numpy(traj)[None].to(device)
        c = torch.from_numpy(ctx)[None].to(device)
        mask = torch.ones(t.shape[:2], dtype=torch.bool, device=device)
        return model.probabilities(t, mask, c, context_mask(c))[0].double().cpu().numpy()


def check_fit(path: str | Path, cfg: ScorerConfig, meta: dict, planner: str | None, context_dim: int | None) -> None:
    """ScorerCheckpointError unless the checkpoint at ``path`` was trained on ``planner`` pools and reads
    ``context_dim``-wide context tokens (None = do not check)."""
    if planner is not None and meta.get("planner") not in (None, planner):
        raise ScorerCheckpointError(f"scorer checkpoint {str(path)!r} was trained on {meta.get('planner')!r} pools, "
                                    f"not {planner!r}")
    if context_dim is not None and cfg.context_dim != context_dim:
        raise ScorerCheckpointError(f"scorer checkpoint {str(path)!r} reads {cfg.context_dim}-wide context tokens; "
                                    f"the {planner or 'pool'} pools carry {context_dim}")


def load_checked_scorer(path: str | Path, planner: str | None, context_dim: int | None, device: str = "cpu"):
    """(model, config, meta) of a checkpoint that fits ``planner`` and ``context_dim`` (see :func:`check_fit`)."""
    model, cfg, meta = load_scorer(path, device)
    check_fit(path, cfg, meta, planner, context_dim)
    return model, cfg, meta


@dataclass
class PoolScorer:
    """A loaded scorer checkpoint that scores pools of one planner (see the module docstring)."""

    model: Scorer
    config: ScorerConfig
    meta: dict
    path: Path
    checkpoint_id: str
    planner: str | None
    composition: str = "epdms"
    device: str = "cpu"

    @classmethod
    def load(cls, path: str | Path, planner: str | None = None, composition: str | None = None,
             device: str = "cpu") -> PoolScorer:
        """Load ``path``; ``planner``: the pools' planner it must have been trained on (None: the one its
        sidecar names); a built-in planner also fixes the context width. ``composition`` None: the
        checkpoint's own (``meta["composition"]``, default "epdms")."""
        path = Path(path)
        if not path.is_file():
            raise ScorerCheckpointError(f"scorer checkpoint {str(path)!r} does not exist")
        model, cfg, meta = load_scorer(path, device)
        planner = planner or meta.get("planner")
        check_fit(path, cfg, meta, planner, PROFILES[planner].d_model if planner in PROFILES else None)
        composition = composition or meta.get("composition") or "epdms"
        if composition not in COMPOSITIONS:
            raise ScorerCheckpointError(f"composition {composition!r}: expected one of {', '.join(COMPOSITIONS)}")
        return cls(model, cfg, meta, path, checkpoint_id(path), planner, composition, str(device))

    @classmethod
    def shipped(cls, planner: str, composition: str | None = None, device: str = "cpu") -> PoolScorer:
        """The default shipped scorer of ``planner`` (dd20 or mf8; :data:`DEFAULT_VARIANT`)."""
        return cls.load(shipped_scorer(planner), planner, composition, device)

    def check(self, pool: CandidatePool) -> None:
        """Raise ScorerInputError when this scorer cannot score ``pool``."""
        token = pool.scene_token
        if self.planner is not None and pool.planner != self.planner:
            raise ScorerInputError(f"pool of scene {token!r} comes from planner {pool.planner!r}; this scorer "
                                   f"({self.checkpoint_id}) was trained on {self.planner!r} pools", "planner")
        rows, cols = pool.context.shape
        if cols != self.config.context_dim or rows == 0:
            raise ScorerInputError(f"pool of scene {token!r} carries {rows} x {cols} context tokens; this scorer "
                                   f"({self.checkpoint_id}) reads {self.config.context_dim}-wide tokens", "context width")
        if not np.any(pool.context != 0):
            raise ScorerInputError(f"pool of scene {token!r}: every context token is zero (padding only)",
                                   "no context")

    def predict(self, pool: CandidatePool) -> np.ndarray:
        """Predicted sub-scores (N, 9) of the pool's candidates (checked first)."""
        self.check(pool)
        return predict_pool(self.model, pool.trajectories, pool.context, self.device)

    def select(self, pool: CandidatePool) -> Selection:
        """Score ``pool`` and pick: the :class:`Selection` ``scorer_node`` publishes."""
        predictions = self.predict(pool)
        scores = compose_epdms_np(predictions, with_ec=self.composition == "epdms")
        index = select(scores)
        return Selection(scene_token=pool.scene_token, planner=pool.planner, scorer=self.checkpoint_id,
                         composition=self.composition, index=index, trajectory=pool.trajectories[index],
                         predictions=predictions, scores=scores,
                         planner_index=own_pick(pool.planner_scores), scene_sha256=pool.scene_sha256)


def own_pick(planner_scores: np.ndarray) -> int:
    """The planner's own pick as offline evaluation takes it: argmax of the float32 scores datasets store
    (``evaluate.own_picks``), lowest index on ties."""
    return int(np.argmax(np.asarray(planner_scores, np.float32)))
