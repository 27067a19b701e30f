"""The scorer (paper §3.2): nine independent transformer networks, one per EPDMS sub-score, as ONE grouped computation.

Each network j reads a frozen planner's scene context (B, T, D) and the scene's candidate trajectories
(B, N, 8, 3) and predicts one logit per candidate for sub-score ``SUBSCORES[j]``:

    candidate (8 poses x (x, y, heading), flattened to 24, normalised) -> two-layer MLP -> one query
    context tokens -> the network's own linear projection D -> width (always, even when width == D,
                      so that no two networks ever share the context's representation)
    queries of a scene -> ``layers`` pre-norm decoder layers:
        x = x + SelfAttn(LN(x))          among the scene's candidates (padding masked)
        x = x + CrossAttn(LN(x), ctx)    to the projected context tokens (padding masked)
        x = x + FFN(LN(x))               width -> ffn -> width, GELU
    -> final LN -> two-layer MLP head (width -> width -> 1)

The networks share NO weights. Rather than nine modules in a Python loop (nine times the kernel launches
and Python overhead, which dominate at these sizes), every parameter carries a leading component axis of
size C = 9 (:class:`GroupedLinear` weight (9, d_in, d_out), :class:`GroupedLayerNorm` weight (9, width)),
activations are (9, rows, width), linear maps are one ``baddbmm`` and attention is one
``scaled_dot_product_attention`` with the components folded into its batch dimension. Network j is
exactly slice j of every parameter: no gradient of component j's output ever reaches another slice.

Why: the paper predicts the metric's components separately (rather than regressing the scalar) and
composes them with the EPDMS formula at inference (``compose``); independence keeps the nine objectives
from competing, so the loss needs no re-weighting.

Padding: padded candidates and padded context tokens are zeroed on input and masked as attention keys,
so they never change real rows. A scene whose every context token is padded keeps its token 0 as a key
(zeroed, so it acts as a learned "null token": the projection's bias), and likewise a scene with no real
candidate keeps candidate 0 as a self-attention key; attention therefore never sees an empty key set
and never returns NaN.

Checkpoints (:func:`save_scorer` / :func:`load_scorer`) are a ``torch.save`` dict
``{"format": CHECKPOINT_FORMAT, "config": ScorerConfig.to_dict(), "state_dict", "meta"}`` with learned
parameters stored in float16 (buffers in float32), loaded back into the float32 model; every way a file
can be wrong raises :class:`ScorerCheckpointError` naming the file.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from navscore_ros.core.checkpoints import read_payload, storage_state_dict
from navscore_ros.core.inference import checkpoint_of, file_sha256, weights_version
from navscore_ros.core.metric.config import SUBSCORES
from navscore_ros.foundation.compute import pick_device
from navscore_ros.foundation.config import check_keys

C = len(SUBSCORES)  # nine networks, in SUBSCORES order (NC, DAC, DDC, TLC, EP, TTC, LK, HC, EC)
POSES = 8
TRAJ_DIM = POSES * 3  # a candidate flattened: 8 poses x (x, y, heading)
CHECKPOINT_FORMAT = "navscore-scorer/1"


class ScorerCheckpointError(ValueError):
    """A scorer checkpoint is missing, corrupt, of another format, or does not fit its config (names the file)."""


@dataclass(frozen=True)
class ScorerConfig:
    """Sizes of each of the nine networks.

    context_dim: the planner's token width D (256 for dd20, 128 for mf8).
    width: the query / decoder width (the paper config sets width = context width). The context is
        always projected D -> width by each network's own linear map, also when width == context_dim.
    heads: attention heads (width must divide by it). ffn: the decoder's feed-forward width.
    layers: decoder layers. dropout: on attention weights and on every residual branch (training only).
    """

    context_dim: int
    width: int = 64
    heads: int = 4
    ffn: int = 128
    layers: int = 3
    dropout: float = 0.0

    def __post_init__(self):
        for name in ("context_dim", "width", "heads", "ffn", "layers"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise ValueError(f"ScorerConfig.{name} must be a positive int, got {value!r}")
        if self.width % self.heads:
            raise ValueError(f"ScorerConfig.width {self.width} is not divisible by heads {self.heads}")
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"ScorerConfig.dropout must be in [0, 1), got {self.dropout}")

    def to_dict(self) -> dict:
        return asdict(self)

    @staticmethod
    def from_dict(data: dict) -> ScorerConfig:
        """Inverse of :meth:`to_dict`; unknown keys are an error (a checkpoint from another version)."""
        check_keys(data, ScorerConfig, "scorer model config")
        return ScorerConfig(**data)


# ----------------------------------------------------------------------------------------------------------
# grouped building blocks: a leading component axis of size C on every parameter


class GroupedLinear(nn.Module):
    """C independent linear maps d_in -> d_out as one batched matmul.

    x (C, M, d_in) -> (C, M, d_out); a 2-D x (M, d_in) is one input shared by all C maps.
    Init: xavier-uniform per component (fan_in d_in, fan_out d_out), zero bias.
    """

    def __init__(self, d_in: int, d_out: int):
        super().__init__()
        bound = math.sqrt(6.0 / (d_in + d_out))
        self.weight = nn.Parameter(torch.empty(C, d_in, d_out).uniform_(-bound, bound))
        self.bias = nn.Parameter(torch.zeros(C, d_out))

    def forward(self, x: Tensor) -> Tensor:
        if x.dim() == 2:
            return torch.matmul(x, self.weight) + self.bias[:, None]
        return torch.baddbmm(self.bias[:, None], x, self.weight)


class GroupedLayerNorm(nn.Module):
    """C independent LayerNorms over the last axis of x (C, M, width); weight/bias (C, width)."""

    def __init__(self, width: int):
        super().__init__()
        self.weight = nn.Parameter(torch.ones(C, width))
        self.bias = nn.Parameter(torch.zeros(C, width))

    def forward(self, x: Tensor) -> Tensor:
        return torch.addcmul(self.bias[:, None], F.layer_norm(x, x.shape[-1:]), self.weight[:, None])


class GroupedMLP(nn.Module):
    """Two grouped linear layers with a GELU between them."""

    def __init__(self, d_in: int, d_hidden: int, d_out: int):
        super().__init__()
        self.fc1 = GroupedLinear(d_in, d_hidden)
        self.fc2 = GroupedLinear(d_hidden, d_out)

    def forward(self, x: Tensor) -> Tensor:
        return self.fc2(F.gelu(self.fc1(x)))


def split_heads(x: Tensor, scenes: int, heads: int) -> Tensor:
    """(C, scenes*L, W) -> (C*scenes, heads, L, W/heads): components and scenes fold into SDPA's batch."""
    c, rows, width = x.shape
    return x.view(c * scenes, rows // scenes, heads, width // heads).transpose(1, 2)


def merge_heads(x: Tensor) -> Tensor:
    """Inverse of :func:`split_heads`: (C*scenes, heads, L, hd) -> (C, scenes*L, heads*hd)."""
    cb, heads, length, hd = x.shape
    return x.transpose(1, 2).reshape(C, cb // C * length, heads * hd)


class DecoderLayer(nn.Module):
    """One pre-norm decoder layer of all nine networks: self-attention, cross-attention, feed-forward."""

    def __init__(self, cfg: ScorerConfig):
        super().__init__()
        w = cfg.width
        self.heads, self.dropout = cfg.heads, cfg.dropout
        self.norm1, self.norm2, self.norm3 = GroupedLayerNorm(w), GroupedLayerNorm(w), GroupedLayerNorm(w)
        self.self_qkv = GroupedLinear(w, 3 * w)  # fused Q/K/V: one matmul
        self.self_out = GroupedLinear(w, w)
        self.cross_q = GroupedLinear(w, w)
        self.cross_kv = GroupedLinear(w, 2 * w)  # fused K/V of the context
        self.cross_out = GroupedLinear(w, w)
        self.ffn = GroupedMLP(w, cfg.ffn, w)

    def _attend(self, q: Tensor, k: Tensor, v: Tensor, mask: Tensor | None) -> Tensor:
        p = self.dropout if self.training else 0.0
        return merge_heads(F.scaled_dot_product_attention(q, k, v, attn_mask=mask, dropout_p=p))

    def _drop(self, x: Tensor) -> Tensor:
        return F.dropout(x, self.dropout, self.training) if self.dropout else x

    def cross_keys(self, memory: Tensor, scenes: int) -> tuple[Tensor, Tensor]:
        """The context's keys and values (C*scenes, heads, T, hd) from memory (C, scenes*T, width)."""
        k, v = self.cross_kv(memory).chunk(2, dim=-1)
        return split_heads(k, scenes, self.heads), split_heads(v, scenes, self.heads)

    def forward(self, x: Tensor, memory_kv: tuple[Tensor, Tensor], self_mask: Tensor | None,
                cross_mask: Tensor | None, scenes: int) -> Tensor:
        """x (C, scenes*N, W) -> same; memory_kv from :meth:`cross_keys`; masks from :func:`attention_mask`."""
        q, k, v = (split_heads(t, scenes, self.heads) for t in self.self_qkv(self.norm1(x)).chunk(3, dim=-1))
        x = x + self._drop(self.self_out(self._attend(q, k, v, self_mask)))
        q = split_heads(self.cross_q(self.norm2(x)), scenes, self.heads)
        x = x + self._drop(self.cross_out(self._attend(q, *memory_kv, cross_mask)))
        return x + self._drop(self.ffn(self.norm3(x)))


def never_empty(mask: Tensor) -> Tensor:
    """mask (B, L) with entry 0 set in every row that has no True entry (so attention has a key)."""
    mask = mask.clone()
    mask[:, 0] |= ~mask.any(dim=1)
    return mask


def attention_mask(mask: Tensor, dtype: torch.dtype) -> Tensor | None:
    """Key mask (B, L) True = attend -> additive mask (C*B, 1, 1, L) (0 / -inf) for SDPA's folded batch
    (row c*B + b), or None when nothing is padded (SDPA is faster without a mask)."""
    if bool(mask.all()):
        return None
    bias = torch.zeros(mask.shape, dtype=dtype, device=mask.device).masked_fill_(~mask, float("-inf"))
    return bias.repeat(C, 1)[:, None, None, :]


def context_mask(context: Tensor) -> Tensor:
    """(B, T) True where a token is not all-zero: the planners zero their padded token slots (encoder.py)."""
    return (context != 0).any(dim=-1)


# ----------------------------------------------------------------------------------------------------------
# the scorer


class Scorer(nn.Module):
    """The nine networks. forward(traj, cand_mask, context, ctx_mask) -> logits (B, N, 9) in SUBSCORES order."""

    def __init__(self, cfg: ScorerConfig):
        super().__init__()
        self.cfg = cfg
        self.register_buffer("traj_mean", torch.zeros(TRAJ_DIM))
        self.register_buffer("traj_std", torch.ones(TRAJ_DIM))
        self.embed = GroupedMLP(TRAJ_DIM, cfg.width, cfg.width)  # candidate -> one query
        self.context_proj = GroupedLinear(cfg.context_dim, cfg.width)  # each network's own view of the context
        self.layers = nn.ModuleList(DecoderLayer(cfg) for _ in range(cfg.layers))
        self.norm = GroupedLayerNorm(cfg.width)
        self.head = GroupedMLP(cfg.width, cfg.width, 1)
        self._checkpoint: tuple[str, int] | None = None  # (sha256 of the file, weights_version) from load_scorer
        self.runtime_cache: dict = {}  # the inference engines built for this model (engine.pool_network)

    # provenance: which checkpoint file these weights are (the exported ONNX graph's cache key)
    def weights_version(self) -> int:
        """Moves whenever a parameter or buffer is changed in place (``inference.weights_version``)."""
        return weights_version(self)

    def mark_checkpoint(self, sha256: str) -> None:
        """Record that the current weights are those of the checkpoint file with this sha256."""
        self._checkpoint = (sha256, self.weights_version())

    @property
    def checkpoint_sha256(self) -> str | None:
        """The sha256 of the checkpoint file the weights were loaded from; None for a model built in
        memory or changed since it was loaded."""
        return checkpoint_of(self._checkpoint, self)

    def __getstate__(self):  # sessions do not pickle (rebuilt from the cache on use); the provenance does
        return {**super().__getstate__(), "runtime_cache": {}, "_checkpoint": self.checkpoint_sha256}

    def __setstate__(self, state):
        sha = state.pop("_checkpoint", None)
        super().__setstate__({**state, "_checkpoint": None})
        if isinstance(sha, str):
            self.mark_checkpoint(sha)

    def set_normalisation(self, mean, std) -> None:
        """Set the trajectory normalisation (24 values each, or (8, 3)); std is clamped to >= 1e-3."""
        mean = torch.as_tensor(np.asarray(mean, np.float32).reshape(TRAJ_DIM))
        std = torch.as_tensor(np.asarray(std, np.float32).reshape(TRAJ_DIM)).clamp_min(1e-3)
        self.traj_mean.copy_(mean)
        self.traj_std.copy_(std)

    def num_parameters(self) -> int:
        return sum(p.numel() for p in self.parameters())

    def forward(self, traj: Tensor, cand_mask: Tensor, context: Tensor, ctx_mask: Tensor) -> Tensor:
        """traj (B, N, 8, 3), cand_mask (B, N) True = real, context (B, T, D), ctx_mask (B, T) True = real.

        Returns logits (B, N, 9); padded rows hold finite values of no meaning.
        """
        b, n = cand_mask.shape
        t = ctx_mask.shape[1]
        if traj.shape != (b, n, POSES, 3):
            raise ValueError(f"traj must be (B, N, {POSES}, 3) = {(b, n, POSES, 3)}, got {tuple(traj.shape)}")
        if context.shape != (b, t, self.cfg.context_dim) or t == 0:
            raise ValueError(f"context must be (B, T>0, {self.cfg.context_dim}) with B = {b}, T = {t}, "
                             f"got {tuple(context.shape)}")
        cand_mask, ctx_mask = cand_mask.bool(), ctx_mask.bool()
        # zero padding on input (also NaN-safe), then embed: (C, B*N, W) and (C, B*T, W)
        x = (traj.reshape(b * n, TRAJ_DIM) - self.traj_mean) / self.traj_std
        x = self.embed(torch.where(cand_mask.reshape(b * n, 1), x, 0.0))
        memory = self.context_proj(torch.where(ctx_mask[..., None], context, 0.0).reshape(b * t, -1))
        cand_mask, ctx_mask = never_empty(cand_mask), never_empty(ctx_mask)  # after zeroing: token 0 stays zero
        self_mask, cross_mask = attention_mask(cand_mask, x.dtype), attention_mask(ctx_mask, x.dtype)
        for layer in self.layers:
            x = layer(x, layer.cross_keys(memory, b), self_mask, cross_mask, b)
        logits = self.head(self.norm(x))  # (C, B*N, 1)
        return logits.view(C, b, n).permute(1, 2, 0)

    def probabilities(self, traj: Tensor, cand_mask: Tensor, context: Tensor, ctx_mask: Tensor) -> Tensor:
        """sigmoid(forward): predicted sub-scores (B, N, 9) (EP: the regressed progress ratio)."""
        return torch.sigmoid(self.forward(traj, cand_mask, context, ctx_mask))


# ----------------------------------------------------------------------------------------------------------
# checkpoints


def save_scorer(path: str | Path, model: Scorer, cfg: ScorerConfig, meta: dict) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save({
        "format": CHECKPOINT_FORMAT,
        "config": cfg.to_dict(),
        "state_dict": storage_state_dict(model),
        "meta": json.loads(json.dumps(meta, default=str)),  # plain JSON types only (weights_only loading)
    }, path)


def load_scorer(path: str | Path, device: str | None = "cpu") -> tuple[Scorer, ScorerConfig, dict]:
    """Load a scorer checkpoint -> (model in eval mode on ``device``, config, meta). Raises ScorerCheckpointError."""
    payload = read_payload(Path(path), CHECKPOINT_FORMAT, "scorer", ScorerCheckpointError)
    try:
        cfg = ScorerConfig.from_dict(payload["config"])
        model = Scorer(cfg)
        model.load_state_dict(payload["state_dict"], strict=True)
    except (KeyError, TypeError, ValueError, RuntimeError) as exc:
        raise ScorerCheckpointError(f"scorer checkpoint {str(path)!r} does not fit its config: "
                                    f"{type(exc).__name__}: {exc}") from None
    meta = payload.get("meta", {})
    model = model.to(pick_device(device)).eval()
    model.mark_checkpoint(file_sha256(path))
    return model, cfg, meta if isinstance(meta, dict) else {}
