"""The scorer at deployment: one candidate pool in, one :class:`~navscore_ros.core.scene.Selection` out.

This is what ``scorer_node`` runs (the node is a thin adapter around :class:`PoolScorer`) and what offline
evaluation runs (:func:`predict_pool` is called by ``evaluate.scorer_predictions`` scene by scene), so the
live graph and ``navscore eval`` compute the same bits:

- inputs at the precision the scorer was trained on: trajectories float32, context tokens rounded through
  float16 (datasets store them so; ``dataset/format.py``);
- one pool per forward pass: CPU kernels choose their blocking by batch size, so a batched pass gives a
  pool scores that depend (~1e-7) on its batch-mates, and a near-tie could flip the pick;
- the pick: the EPDMS formula over the nine predictions (``compose``), argmax with the lowest index on ties;
- a scorer with a ``switch_margin`` > 0 keeps the planner's own pick unless the best candidate's composed
  score is more than the margin above it (``compose.keep_own``);
- a scorer with ``exact`` components (its checkpoint's meta, or given at load) replaces those predictions
  by the values the project's simulator and metric compute at t0 (``exact.py``: DAC, DDC, EP, LK, HC from
  the scene's map, route and ego state; EC against the trajectory deployed in the previous frame, kept by
  a :class:`~navscore_ros.core.scorer.memory.SelectionMemory`). It needs the pool's scene.

    scorer = PoolScorer.shipped("dd20")               # the default: checkpoints/scorers/dd20_default.pt
    memory = SelectionMemory()                        # one per deployment (a scorer_node holds one)
    selection = scorer.select(pool, scene, memory)    # Selection (index, scores, ...); memory updated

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
from navscore_ros.core.scene import CandidatePool, Scene, SceneValidationError, Selection, check_pool_matches
from navscore_ros.core.scorer.compose import COMPOSITIONS, compose_epdms_np, select_keeping_own
from navscore_ros.core.scorer.exact import EC_INDEX, ExactContext, check_exact, exact_components, simulate, with_exact
from navscore_ros.core.scorer.memory import SelectionMemory
from navscore_ros.core.scorer.model import Scorer, ScorerCheckpointError, ScorerConfig, context_mask, load_scorer
from navscore_ros.paths import data_path

SCORER_DIR = data_path("checkpoints/scorers")  # the checkout's, else the installed share/navscore_ros


class ScorerInputError(ValueError):
    """A pool this scorer cannot score: the message names the scene token and what does not fit; ``reason``
    is a short key for counting ("planner", "context width", "no context")."""

    def __init__(self, message: str, reason: str):
        super().__init__(message)
        self.reason = reason


#: Which shipped scorer is the default: ``<planner>_default.pt``, the variant of the experiment chosen on its
#: val logs (never a test set) and exported with its exact components (docs/SCORER.md, "The default scorer").
#: The paper's plain and design scorers (all nine heads learned, no scene needed) are ``<planner>_plain.pt``
#: and ``<planner>_design.pt``, one ``checkpoint`` away.
DEFAULT_VARIANT = "default"


def shipped_scorer(planner: str, variant: str = DEFAULT_VARIANT) -> Path:
    """A shipped scorer of a built-in planner: ``checkpoints/scorers/<planner>_<variant>.pt`` (default | plain |
    design)."""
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


def seen_logs_warning(name: str, meta: dict, logs) -> str | None:
    """A warning when ``logs`` (of the scenes about to be evaluated) include logs the scorer was trained on
    or selected its epoch on (its sidecar's ``train_logs`` / ``val_logs``): such windows do not test it."""
    logs = sorted(set(logs))
    seen = sorted(set(logs) & (set(meta.get("train_logs") or ()) | set(meta.get("val_logs") or ())))
    if not seen:
        return None
    shown = ", ".join(seen[:6]) + (f" and {len(seen) - 6} more" if len(seen) > 6 else "")
    return (f"warning: scorer {name} was trained (or its epoch chosen) on {len(seen)} of the {len(logs)} logs "
            f"evaluated here ({shown}): those windows are not a test of it")


def deployment(meta: dict, exact: tuple[str, ...] | None = None,
               switch_margin: float | None = None) -> tuple[tuple[str, ...], float]:
    """(exact components, switch margin) a checkpoint deploys with: its meta's (``exact``, ``switch_margin``;
    none and 0 when absent) unless given. ValueError for a component that cannot be exact or a margin
    outside [0, 1]."""
    components = check_exact(meta.get("exact") or () if exact is None else exact)
    margin = float(meta.get("switch_margin") or 0.0) if switch_margin is None else float(switch_margin)
    if not (np.isfinite(margin) and 0.0 <= margin <= 1.0):
        raise ValueError(f"switch margin {margin!r} is not in [0, 1]")
    return components, margin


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
    exact: tuple[str, ...] = ()
    switch_margin: float = 0.0

    @classmethod
    def load(cls, path: str | Path, planner: str | None = None, composition: str | None = None,
             device: str = "cpu", exact: tuple[str, ...] | None = None,
             switch_margin: float | None = None) -> PoolScorer:
        """Load ``path``; ``planner``: the pools' planner it must have been trained on (None: the one its
        sidecar names); a built-in planner also fixes the context width. ``composition`` None: the
        checkpoint's own (``meta["composition"]``, default "epdms"). ``exact`` None: the checkpoint's own
        exact components (``meta["exact"]``, default none); () deploys every component as predicted.
        ``switch_margin`` None: the checkpoint's own (``meta["switch_margin"]``, default 0: the argmax)."""
        path = Path(path)
        if not path.is_file():
            raise ScorerCheckpointError(f"scorer checkpoint {str(path)!r} does not exist")
        model, cfg, meta = load_scorer(path, device)
        planner = planner or meta.get("planner")
        check_fit(path, cfg, meta, planner, PROFILES[planner].d_model if planner in PROFILES else None)
        composition = composition or meta.get("composition") or "epdms"
        if composition not in COMPOSITIONS:
            raise ScorerCheckpointError(f"composition {composition!r}: expected one of {', '.join(COMPOSITIONS)}")
        try:
            exact, margin = deployment(meta, exact, switch_margin)
        except ValueError as exc:
            raise ScorerCheckpointError(f"scorer checkpoint {str(path)!r}: {exc}") from None
        return cls(model, cfg, meta, path, checkpoint_id(path), planner, composition, str(device), exact, margin)

    @classmethod
    def shipped(cls, planner: str, composition: str | None = None, device: str = "cpu",
                exact: tuple[str, ...] | None = None, switch_margin: float | None = None) -> PoolScorer:
        """The default shipped scorer of ``planner`` (dd20 or mf8; :data:`DEFAULT_VARIANT`)."""
        return cls.load(shipped_scorer(planner), planner, composition, device, exact, switch_margin)

    @property
    def needs_scene(self) -> bool:
        """Whether :meth:`select` needs the pool's scene (a scorer with exact components)."""
        return bool(self.exact)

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

    def select(self, pool: CandidatePool, scene: Scene | None = None,
               memory: SelectionMemory | None = None) -> Selection:
        """Score ``pool`` and pick: the :class:`Selection` ``scorer_node`` publishes.

        scene: the pool's scene (checked against the pool's token and checksum); required when the scorer
        has exact components (``ScorerInputError`` "no scene" otherwise). memory: what this deployment
        picked before; EC is exact against its pick of the scene's predecessor (NaN, the metric's /14
        form, when there is none: ``memory.outcome`` says why), and the new pick is remembered.
        ``Selection.predictions`` are the nine columns composed: the network's, the exact ones replaced (EC
        stays the network's where no previous frame makes it undefined and the /14 form is composed)."""
        if scene is not None:
            try:
                check_pool_matches(scene, pool)
            except SceneValidationError as exc:
                raise ScorerInputError(str(exc), "scene mismatch") from None
        elif self.needs_scene:
            raise ScorerInputError(f"pool of scene {pool.scene_token!r}: this scorer ({self.checkpoint_id}) computes "
                                   f"{', '.join(self.exact)} exactly and needs the pool's scene", "no scene")
        predictions = self.predict(pool)
        states = None
        if self.needs_scene:
            ctx = ExactContext.build(scene)
            states = simulate(ctx, prepare_inputs(pool.trajectories, pool.context)[0])
            previous, _ = memory.previous_for(scene) if memory is not None else (None, "first")
            exact = exact_components(ctx, states, None if previous is None else previous.states)
            composed = with_exact(predictions, exact, self.exact)
            if "EC" in self.exact and previous is None:
                composed[:, EC_INDEX] = np.nan  # no previous frame: the metric's /14 form
                predictions = np.where(np.isnan(composed), predictions, composed)  # a message holds no NaN
            else:
                predictions = composed
        else:
            composed = predictions
        scores = compose_epdms_np(composed, with_ec=self.composition == "epdms")
        planner_index = own_pick(pool.planner_scores)
        index = select_keeping_own(scores, planner_index, self.switch_margin)
        if memory is not None and states is not None:
            memory.remember(scene, index, states[index])
        return Selection(scene_token=pool.scene_token, planner=pool.planner, scorer=self.checkpoint_id,
                         composition=self.composition, index=index, trajectory=pool.trajectories[index],
                         predictions=predictions, scores=scores,
                         planner_index=planner_index, scene_sha256=pool.scene_sha256)


def own_pick(planner_scores: np.ndarray) -> int:
    """The planner's own pick as offline evaluation takes it: argmax of the float32 scores datasets store
    (``evaluate.own_picks``), lowest index on ties."""
    return int(np.argmax(np.asarray(planner_scores, np.float32)))
