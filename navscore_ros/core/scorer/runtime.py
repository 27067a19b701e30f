"""The scorer at deployment: one candidate pool in, one :class:`~navscore_ros.core.scene.Selection` out.

This is what ``scorer_node`` runs (the node is a thin adapter around :class:`PoolScorer`) and what offline
evaluation runs (:func:`predict_pool` is called by ``evaluate.scorer_predictions`` scene by scene), so the
live graph and ``navscore eval`` compute the same bits:

- inputs at the precision the scorer was trained on: trajectories float32, context tokens rounded through
  float16 (datasets store them so; ``dataset/format.py``);
- one pool per forward pass: CPU kernels choose their blocking by batch size, so a batched pass gives a
  pool scores that depend (~1e-7) on its batch-mates, and a near-tie could flip the pick;
- one inference engine (``engine.pool_network``): on the CPU the checkpoint's network exported to ONNX and
  run by ONNX Runtime on one thread (cached under the checkpoint's sha256; core/inference.py), on CUDA
  torch; ``engine="torch"`` keeps torch anywhere;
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

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from navscore_ros.core.inference import file_sha256
from navscore_ros.core.planners.config import PROFILES
from navscore_ros.core.scene import (
    CandidatePool,
    Scene,
    SceneValidationError,
    Selection,
    check_pool_matches,
    scene_sha256,
)
from navscore_ros.core.scorer.compose import COMPOSITIONS, compose_epdms_np, select_keeping_own
from navscore_ros.core.scorer.engine import pool_network
from navscore_ros.core.scorer.exact import EC_INDEX, ExactContext, check_exact, exact_components, simulate, with_exact
from navscore_ros.core.scorer.memory import SelectionMemory
from navscore_ros.core.scorer.model import Scorer, ScorerCheckpointError, ScorerConfig, load_scorer
from navscore_ros.foundation.paths import data_path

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


def checkpoint_id(path: str | Path, sha256: str | None = None) -> str:
    """``"<file name>@<first 12 hex of its sha256>"``: which checkpoint picked (recorded in every Selection).
    ``sha256``: the file's, when already known (``Scorer.checkpoint_sha256`` of the model just loaded)."""
    path = Path(path)
    return f"{path.name}@{(sha256 or file_sha256(path))[:12]}"


def prepare_inputs(trajectories: np.ndarray, context: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N, 8, 3) trajectories and (T, D) context -> float32 arrays as the scorer was trained on them
    (context rounded through float16, as datasets store it; idempotent on dataset arrays)."""
    traj = np.ascontiguousarray(trajectories, dtype=np.float32)
    ctx = np.ascontiguousarray(np.asarray(context).astype(np.float16), dtype=np.float32)
    return traj, ctx


def predict_pool(model: Scorer, trajectories: np.ndarray, context: np.ndarray, device: str = "cpu",
                 engine: str | None = None) -> np.ndarray:
    """Predicted sub-scores (N, 9) float64 of one pool's candidates (one forward pass, batch of one).

    ``engine`` (auto | torch | onnx; None = ``$NAVSCORE_ENGINE``, else auto): auto runs a checkpoint's
    network on ONNX Runtime on the CPU and torch on CUDA or for a model being trained
    (``engine.pool_network``); the predictions agree within 1e-5 either way."""
    traj, ctx = prepare_inputs(trajectories, context)
    return pool_network(model, device, engine)(traj, ctx)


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
    engine: str | None = None  # predict_pool's: None = $NAVSCORE_ENGINE, else auto (ONNX Runtime on the CPU)

    @classmethod
    def load(cls, path: str | Path, planner: str | None = None, composition: str | None = None,
             device: str = "cpu", exact: tuple[str, ...] | None = None,
             switch_margin: float | None = None, engine: str | None = None) -> PoolScorer:
        """Load ``path``; ``planner``: the pools' planner it must have been trained on (None: the one its
        sidecar names); a built-in planner also fixes the context width. ``composition`` None: the
        checkpoint's own (``meta["composition"]``, default "epdms"). ``exact`` None: the checkpoint's own
        exact components (``meta["exact"]``, default none); () deploys every component as predicted.
        ``switch_margin`` None: the checkpoint's own (``meta["switch_margin"]``, default 0: the argmax).
        ``engine``: which inference engine runs the network (``predict_pool``)."""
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
        pool_network(model, device, engine)  # build (or read from the cache) the engine now, not on the first pool
        return cls(model, cfg, meta, path, checkpoint_id(path, model.checkpoint_sha256), planner, composition, str(device), exact, margin,
                   engine)

    @classmethod
    def shipped(cls, planner: str, composition: str | None = None, device: str = "cpu",
                exact: tuple[str, ...] | None = None, switch_margin: float | None = None,
                engine: str | None = None) -> PoolScorer:
        """The default shipped scorer of ``planner`` (dd20 or mf8; :data:`DEFAULT_VARIANT`)."""
        return cls.load(shipped_scorer(planner), planner, composition, device, exact, switch_margin, engine)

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
        return predict_pool(self.model, pool.trajectories, pool.context, self.device, self.engine)

    def select(self, pool: CandidatePool, scene: Scene | PreparedScene | None = None,
               memory: SelectionMemory | None = None) -> Selection:
        """Score ``pool`` and pick: the :class:`Selection` ``scorer_node`` publishes.

        scene: the pool's scene (checked against the pool's token and checksum), or that scene
        :func:`prepare_scene` made ready before the pool came (the same result, less work now); required
        when the scorer has exact components (``ScorerInputError`` "no scene" otherwise). memory: what this deployment
        picked before; EC is exact against its pick of the scene's predecessor (NaN, the metric's /14
        form, when there is none: ``memory.outcome`` says why), and the new pick is remembered.
        ``Selection.predictions`` are the nine columns composed: the network's, the exact ones replaced (EC
        stays the network's where no previous frame makes it undefined and the /14 form is composed)."""
        context = None
        if isinstance(scene, PreparedScene):
            scene, sha256, context = scene.scene, scene.sha256, scene.context
        else:
            sha256 = None
        if scene is not None:
            try:
                check_pool_matches(scene, pool, sha256=sha256)
            except SceneValidationError as exc:
                raise ScorerInputError(str(exc), "scene mismatch") from None
        elif self.needs_scene:
            raise ScorerInputError(f"pool of scene {pool.scene_token!r}: this scorer ({self.checkpoint_id}) computes "
                                   f"{', '.join(self.exact)} exactly and needs the pool's scene", "no scene")
        predictions = self.predict(pool)
        part = self.exact_part(pool, scene, memory, context) if self.needs_scene else None
        index, scores, shown = self.choose(pool, predictions, part)
        if memory is not None and part is not None:
            memory.remember(scene, index, part.states[index])
        return Selection(scene_token=pool.scene_token, planner=pool.planner, scorer=self.checkpoint_id,
                         composition=self.composition, index=index, trajectory=pool.trajectories[index],
                         predictions=shown, scores=scores,
                         planner_index=own_pick(pool.planner_scores), scene_sha256=pool.scene_sha256)

    def exact_part(self, pool: CandidatePool, scene: Scene, memory: SelectionMemory | None = None,
                   context: ExactContext | None = None) -> ExactPart:
        """What :meth:`select` computes from the scene for a scorer with exact components: the candidates'
        simulated states and their exact components, EC against ``memory``'s pick of the scene's predecessor
        (``context``: the scene's ExactContext when already built; it depends on the scene only)."""
        ctx = context if context is not None else ExactContext.build(scene)
        states = simulate(ctx, prepare_inputs(pool.trajectories, pool.context)[0])
        previous, _ = memory.previous_for(scene) if memory is not None else (None, "first")
        exact = exact_components(ctx, states, None if previous is None else previous.states)
        return ExactPart(states, exact, previous is not None)

    def choose(self, pool: CandidatePool, predictions: np.ndarray,
               part: ExactPart | None = None) -> tuple[int, np.ndarray, np.ndarray]:
        """(pick, composed scores (N,), the predictions a Selection shows) from the network's predictions
        and, for a scorer with exact components, the :meth:`exact_part` of the pool."""
        if part is not None:
            composed = with_exact(predictions, part.exact, self.exact)
            if "EC" in self.exact and not part.has_previous:
                composed[:, EC_INDEX] = np.nan  # no previous frame: the metric's /14 form
                predictions = np.where(np.isnan(composed), predictions, composed)  # a message holds no NaN
            else:
                predictions = composed
        else:
            composed = predictions
        scores = compose_epdms_np(composed, with_ec=self.composition == "epdms")
        index = select_keeping_own(scores, own_pick(pool.planner_scores), self.switch_margin)
        return index, scores, predictions


@dataclass(frozen=True)
class PreparedScene:
    """A scene with what :meth:`PoolScorer.select` needs of it alone, computed before its pool arrives
    (``scorer_node`` does it when the scene comes, while the planner plans on it): its checksum, which the
    pool is checked against, and its :class:`ExactContext` (None when not asked for)."""

    scene: Scene
    sha256: str
    context: ExactContext | None


def prepare_scene(scene: Scene, exact: bool = True) -> PreparedScene:
    """``scene`` made ready for :meth:`PoolScorer.select` (``exact``: also its ExactContext, which depends on
    the scene only). Raises what ``ExactContext.build`` raises for a scene it cannot use."""
    return PreparedScene(scene, scene_sha256(scene), ExactContext.build(scene) if exact else None)


@dataclass(frozen=True)
class ExactPart:
    """A pool's exact components for :meth:`PoolScorer.choose`: its candidates' simulated states (N, 41, 11),
    the exact values (N, 9; NaN where predicted) and whether EC had a previous pick to compare with."""

    states: np.ndarray
    exact: np.ndarray
    has_previous: bool


def own_pick(planner_scores: np.ndarray) -> int:
    """The planner's own pick as offline evaluation takes it: argmax of the float32 scores datasets store
    (``evaluate.own_picks``), lowest index on ties."""
    return int(np.argmax(np.asarray(planner_scores, np.float32)))
