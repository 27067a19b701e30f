"""The built-in learned planners as FrozenPlanners: model construction, checkpoints, batched inference.

A checkpoint (``checkpoints/planners/<profile>.pt``) is a ``torch.save`` dict::

    {"format": CHECKPOINT_FORMAT, "profile": "dd20", "config": PlannerConfig.to_dict(),
     "anchors": (N, 8, 3) float32, "anchor_std": (N, 8, 3) float32 (mf8 only),
     "state_dict": the model's weights, "meta": the JSON sidecar's content}

Learned parameters are stored in float16 (buffers such as anchors and scales stay float32) and loaded
back into the float32 model: this halves the shipped files (dd20 ~4.7 MB) and is what the pool
statistics in docs/PLANNERS.md were measured with, since every planner loaded from disk runs these weights.

next to a JSON sidecar (``<profile>.json``) with the exact training command, seed, data hash, metric
version and training statistics. :func:`load_planner` turns every way a checkpoint can be wrong (missing,
corrupt, other profile, other shapes) into a :class:`PlannerCheckpointError` naming the file.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from navscore_ros.core.checkpoints import read_payload, storage_state_dict
from navscore_ros.core.inference import cached_network, checkpoint_of, file_sha256, weights_version
from navscore_ros.core.planners.base import PlannerCheckpointError, PlannerInputError
from navscore_ros.core.planners.config import PlannerConfig
from navscore_ros.core.planners.dd20 import DD20
from navscore_ros.core.planners.engine import SceneNetwork, onnx_scene_network, torch_scene_network
from navscore_ros.core.planners.features import SceneFeatures, featurize
from navscore_ros.core.planners.mf8 import MF8
from navscore_ros.core.scene import CandidatePool, Scene, scene_sha256
from navscore_ros.foundation.compute import pick_device
from navscore_ros.foundation.paths import data_path

CHECKPOINT_FORMAT = "navscore-planner-v1"
DEFAULT_CHECKPOINT_DIR = data_path("checkpoints/planners")  # the checkout's, else the installed share/navscore_ros


def default_checkpoint(profile: str) -> Path:
    return DEFAULT_CHECKPOINT_DIR / f"{profile}.pt"


def build_model(cfg: PlannerConfig, anchors: np.ndarray, anchor_std: np.ndarray | None = None) -> torch.nn.Module:
    a = torch.as_tensor(np.asarray(anchors, np.float32))
    if cfg.profile == "dd20":
        return DD20(cfg, a)
    if cfg.profile == "mf8":
        if anchor_std is None:
            raise ValueError("mf8 needs anchor_std (the mixture components' per-pose std)")
        return MF8(cfg, a, torch.as_tensor(np.asarray(anchor_std, np.float32)))
    raise ValueError(f"unknown planner profile {cfg.profile!r}")


def scene_noise(tokens: Sequence[str], shape: tuple[int, ...], salt: str) -> np.ndarray:
    """Standard-normal noise (B, *shape) whose row b depends only on (salt, tokens[b]): deterministic pools."""
    out = np.empty((len(tokens), *shape), np.float32)
    for b, token in enumerate(tokens):
        seed = int.from_bytes(hashlib.sha256(f"{salt}:{token}".encode()).digest()[:8], "little")
        out[b] = np.random.default_rng(seed).standard_normal(shape)
    return out


class LearnedPlanner:
    """A frozen built-in planner (dd20 or mf8) behind the FrozenPlanner protocol.

    ``checkpoint_sha256``: the sha256 of the checkpoint file the model's weights are (``load_planner`` sets
    it): the key of its exported ONNX graph. ``engine`` (auto | torch | onnx; None = ``$NAVSCORE_ENGINE``,
    else auto): auto runs a checkpoint's network on ONNX Runtime on the CPU, torch on CUDA and for a model
    without a checkpoint (one being trained); see ``planners/engine.py``."""

    def __init__(self, model: torch.nn.Module, cfg: PlannerConfig, device: torch.device | str = "cpu",
                 name: str | None = None, meta: dict | None = None, checkpoint_sha256: str | None = None,
                 engine: str | None = None):
        self.cfg = cfg
        self.device = torch.device(device)
        self.model = model.to(self.device).eval()
        for p in self.model.parameters():
            p.requires_grad_(False)
        self.name = name or cfg.profile
        self.num_proposals = cfg.num_proposals
        self.context_dim = cfg.d_model
        self.meta = meta or {}
        self.engine = engine
        self._checkpoint = None if checkpoint_sha256 is None else (checkpoint_sha256, weights_version(self.model))
        self._networks: dict = {}
        self.network()  # build (or read from the cache) the engine now, not on the first scene

    def __getstate__(self):  # sessions do not pickle (rebuilt from the cache on use); the provenance does
        return {**self.__dict__, "_networks": {}, "_checkpoint": self.checkpoint_sha256}

    def __setstate__(self, state):
        sha = state.pop("_checkpoint")
        self.__dict__.update(state, _checkpoint=None if sha is None else (sha, weights_version(state["model"])))

    @property
    def checkpoint_sha256(self) -> str | None:
        """The checkpoint file's sha256, None for a model without one or whose weights changed since."""
        return checkpoint_of(self._checkpoint, self.model)

    def network(self) -> SceneNetwork:
        """The function one scene runs through (``engine.scene_network``'s contract), built once per engine."""
        sha = self.checkpoint_sha256
        return cached_network(self._networks, self.engine, self.device, self.model, sha,
                              lambda name: torch_scene_network(self.model, self.device) if name == "torch"
                              else onnx_scene_network(self.model, sha)[0])

    @property
    def noise_salt(self) -> str:
        return f"{self.cfg.profile}:{self.cfg.noise_seed}"

    def propose(self, scene: Scene) -> CandidatePool:
        return self.propose_batch([scene])[0]

    def propose_batch(self, scenes: Sequence[Scene], batch_size: int = 256) -> list[CandidatePool]:
        """Pools for many scenes, ``batch_size`` scenes per forward pass."""
        pools: list[CandidatePool] = []
        for start in range(0, len(scenes), batch_size):
            chunk = list(scenes[start:start + batch_size])
            for scene in chunk:
                if not isinstance(scene, Scene):
                    raise PlannerInputError(f"{self.name}: expected a Scene, got {type(scene).__name__}")
            try:
                feats = featurize(chunk, self.cfg.features)
            except ValueError as exc:
                raise PlannerInputError(f"{self.name}: {exc}") from None
            traj, scores, context = self.infer(feats, [s.token for s in chunk])
            for i, scene in enumerate(chunk):
                pools.append(CandidatePool(scene.token, self.name, traj[i], scores[i], context[i],
                                           scene_sha256(scene)))
        return pools

    def infer(self, feats: SceneFeatures, tokens: Sequence[str]):
        """Featurised batch -> trajectories (B, N, 8, 3) float64, scores (B, N), context (B, T, D) float32.

        Scores are the softmax of the confidence logits (higher = the planner's preferred mode).
        The network runs one scene per forward pass: CPU kernels pick their blocking by batch size, so a
        batched pass gives a scene's pool bits that depend on its batch-mates (~1e-6 m). One scene at a time,
        a scene's pool is the same bits whether it is planned alone (``planner_node``), in a log
        (``navscore eval``, dataset builds) or anywhere else; the live graph and offline evaluation agree
        exactly. Featurisation stays batched (it is padded to fixed sizes, so it is batch-independent).
        The network is this planner's engine (:meth:`network`), for the batch as for one scene.
        """
        noise = scene_noise(tokens, self.model.noise_shape(1)[1:], self.noise_salt)
        arrays = feats.arrays()
        run = self.network()
        outs = [run({k: v[b:b + 1] for k, v in arrays.items()}, noise[b:b + 1]) for b in range(len(tokens))]
        traj, scores, context = (np.concatenate(parts) for parts in zip(*outs, strict=True))
        return traj.astype(np.float64), scores.astype(np.float64), context.astype(np.float32)


def save_checkpoint(path: Path, model: torch.nn.Module, cfg: PlannerConfig, meta: dict) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = {
        "format": CHECKPOINT_FORMAT,
        "profile": cfg.profile,
        "config": cfg.to_dict(),
        "anchors": model.anchors.detach().cpu().clone(),
        "state_dict": storage_state_dict(model),
        "meta": json.loads(json.dumps(meta, default=str)),  # plain JSON types only (weights_only loading)
    }
    if hasattr(model, "anchor_std"):
        payload["anchor_std"] = model.anchor_std.detach().cpu().clone()
    torch.save(payload, path)


def load_planner(path: str | Path | None = None, profile: str | None = None, device: str | None = "cpu",
                 name: str | None = None, engine: str | None = None) -> LearnedPlanner:
    """Load a built-in planner checkpoint; ``profile`` (when given) must match the checkpoint's.

    ``path`` None = the shipped ``checkpoints/planners/<profile>.pt``. ``engine``: see :class:`LearnedPlanner`.
    Raises PlannerCheckpointError.
    """
    if path in (None, ""):
        if not profile:
            raise PlannerCheckpointError("load_planner: give a checkpoint path or a profile")
        path = default_checkpoint(profile)
    path = Path(path)
    hint = f" (train it with: navscore train-planner --profile {profile})" if profile else ""
    payload = read_payload(path, CHECKPOINT_FORMAT, "planner", PlannerCheckpointError, hint)
    if profile and payload.get("profile") != profile:
        raise PlannerCheckpointError(f"planner checkpoint {str(path)!r} holds profile {payload.get('profile')!r}, "
                                     f"not the requested {profile!r}")
    try:
        cfg = PlannerConfig.from_dict(payload["config"])
        model = build_model(cfg, payload["anchors"].numpy(),
                            payload["anchor_std"].numpy() if "anchor_std" in payload else None)
        model.load_state_dict(payload["state_dict"], strict=True)
    except (KeyError, TypeError, ValueError, RuntimeError) as exc:
        raise PlannerCheckpointError(f"planner checkpoint {str(path)!r} does not fit its profile "
                                     f"{payload.get('profile')!r}: {type(exc).__name__}: {exc}") from None
    return LearnedPlanner(model, cfg, pick_device(device), name=name, meta=payload.get("meta", {}),
                          checkpoint_sha256=file_sha256(path), engine=engine)
