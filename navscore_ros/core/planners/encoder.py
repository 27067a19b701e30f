"""The shared scene encoder: featurised scene -> context tokens (B, T, D) float32.

One small MLP per token type (ego, route, agent, polygon) lifts each token's features to D, a learned
token-type embedding is added, and a pre-norm transformer encoder mixes all tokens (padding masked).
Padded token slots come out as exact zeros, so a pool's context is always T x D with T fixed by the
:class:`~navscore_ros.core.planners.features.FeatureSpec`. These output tokens are what a scorer reads.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from navscore_ros.core.planners.features import FeatureSpec, SceneFeatures


def mlp(d_in: int, d_hidden: int, d_out: int) -> nn.Sequential:
    """Two-layer MLP with a GELU."""
    return nn.Sequential(nn.Linear(d_in, d_hidden), nn.GELU(), nn.Linear(d_hidden, d_out))


def pool_decoder(d: int, heads: int, ffn: int, layers: int) -> nn.TransformerDecoder:
    """The proposals' decoder of both planners: pre-norm layers, self-attention between the pool's
    queries and cross-attention to the scene tokens, no dropout (inference is deterministic)."""
    layer = nn.TransformerDecoderLayer(d, heads, ffn, dropout=0.0, activation="gelu", batch_first=True, norm_first=True)
    return nn.TransformerDecoder(layer, layers)


def zero_output_layer(head: nn.Sequential) -> nn.Sequential:
    """Start a residual head at exactly zero, so an untrained model returns its anchors/samples unchanged."""
    nn.init.zeros_(head[-1].weight)
    nn.init.zeros_(head[-1].bias)
    return head


def anchor_frame_poses(f: dict[str, torch.Tensor], spec: FeatureSpec, anchor_frame: str) -> torch.Tensor:
    """Torch twin of ``features.anchor_frame_poses`` -> (B, 8, 3)."""
    if anchor_frame == "route":
        return f["route_rollout"]
    ego = f["ego"]
    out = torch.zeros(ego.shape[0], 8, 3, dtype=ego.dtype, device=ego.device)
    if anchor_frame == "constant_velocity":
        t = torch.arange(1, 9, dtype=ego.dtype, device=ego.device) * 0.5
        out[..., :2] = (ego[:, 0:2] * spec.vel_scale)[:, None, :] * t[None, :, None]
    elif anchor_frame != "ego":
        raise ValueError(f"unknown anchor_frame {anchor_frame!r}: expected 'route', 'constant_velocity' or 'ego'")
    return out


def from_local(frame: torch.Tensor, local: torch.Tensor) -> torch.Tensor:
    """Local offsets (B, N, 8, 3) in the per-pose frames ``frame`` (B, 8, 3) -> ego-frame poses."""
    fr = frame[:, None]
    c, s = torch.cos(fr[..., 2]), torch.sin(fr[..., 2])
    x = fr[..., 0] + c * local[..., 0] - s * local[..., 1]
    y = fr[..., 1] + s * local[..., 0] + c * local[..., 1]
    return torch.stack([x, y, fr[..., 2] + local[..., 2]], dim=-1)


def to_local(frame: torch.Tensor, poses: torch.Tensor) -> torch.Tensor:
    """Ego-frame poses (B, 8, 3) in the per-pose frames ``frame`` (B, 8, 3)."""
    c, s = torch.cos(frame[..., 2]), torch.sin(frame[..., 2])
    dx, dy = poses[..., 0] - frame[..., 0], poses[..., 1] - frame[..., 1]
    return torch.stack([c * dx + s * dy, -s * dx + c * dy, poses[..., 2] - frame[..., 2]], dim=-1)


def features_to_tensors(feats: SceneFeatures, device: torch.device | str = "cpu") -> dict[str, torch.Tensor]:
    return {name: torch.from_numpy(np.ascontiguousarray(arr)).to(device) for name, arr in feats.arrays().items()}


class SceneEncoder(nn.Module):
    def __init__(self, spec: FeatureSpec, d_model: int, layers: int, heads: int, ffn: int):
        super().__init__()
        self.spec = spec
        self.ego = mlp(spec.ego_dim, d_model, d_model)
        self.route = mlp(spec.route_dim, d_model, d_model)
        self.agent = mlp(spec.agent_dim, d_model, d_model)
        self.polygon = mlp(spec.polygon_dim, d_model, d_model)
        self.token_type = nn.Parameter(torch.zeros(4, d_model))
        layer = nn.TransformerEncoderLayer(d_model, heads, ffn, dropout=0.0, activation="gelu",
                                           batch_first=True, norm_first=True)
        self.transformer = nn.TransformerEncoder(layer, layers, enable_nested_tensor=False)
        self.norm = nn.LayerNorm(d_model)

    def forward(self, f: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        """Returns tokens (B, T, D) with padded slots zeroed, and the mask (B, T) True where real."""
        b = f["ego"].shape[0]
        tt = self.token_type
        tokens = torch.cat([
            (self.ego(f["ego"]) + tt[0])[:, None],
            (self.route(f["route"]) + tt[1])[:, None],
            self.agent(f["agents"]) + tt[2],
            self.polygon(f["polygons"]) + tt[3],
        ], dim=1)
        ones = torch.ones(b, 2, dtype=torch.bool, device=tokens.device)
        mask = torch.cat([ones, f["agents_mask"], f["polygons_mask"]], dim=1)
        tokens = self.transformer(tokens, src_key_padding_mask=~mask)
        tokens = self.norm(tokens) * mask[..., None]
        return tokens, mask
