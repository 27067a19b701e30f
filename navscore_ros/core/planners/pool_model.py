"""The model class both built-in planners share (:class:`ImitationPoolModel`): the scene encoder and anchor
buffers, the pool decoder and its heads, the forward steps around them, the noise they take and the imitation
loss they train with (``losses.py``). dd20.py and mf8.py add their own generators between its parts.
"""

from __future__ import annotations

import torch
from torch import nn

from navscore_ros.core.planners.config import PlannerConfig
from navscore_ros.core.planners.encoder import (
    SceneEncoder,
    anchor_frame_poses,
    mlp,
    pool_decoder,
    to_local,
    zero_output_layer,
)
from navscore_ros.core.planners.losses import anchor_distances, imitation_loss
from navscore_ros.core.planners.noise import noise_basis, poses_from_coefficients
from navscore_ros.core.scene import TRAJ_STEPS


class ImitationPoolModel(nn.Module):
    """What dd20 and mf8 share around their own generators: the scene encoder and anchor buffers, the
    pool decoder and its heads, the forward steps around them, the noise they take and the loss they train with.

    A subclass calls :meth:`_build_scene_inputs` first and :meth:`_build_pool_heads` last in its
    ``__init__`` (its own modules between them) and defines
    ``forward(features, noise) -> (trajectories (B, N, 8, 3), logits (B, N), tokens)`` with
    :meth:`_encode` and :meth:`_decode`.
    """

    def _build_scene_inputs(self, cfg: PlannerConfig, **anchor_buffers: torch.Tensor) -> None:
        """Check the (N, 8, 3) anchor tables, then set ``cfg``, the scene ``encoder``, the anchor buffers (in
        the order given), ``scale`` and the (not stored) ``noise_basis``."""
        n = cfg.num_proposals
        for name, arr in anchor_buffers.items():
            if arr.shape != (n, TRAJ_STEPS, 3):
                raise ValueError(f"{cfg.profile}: {name} shape {tuple(arr.shape)}, expected ({n}, {TRAJ_STEPS}, 3)")
        self.cfg = cfg
        self.encoder = SceneEncoder(cfg.features, cfg.d_model, cfg.encoder_layers, cfg.heads, cfg.ffn)
        for name, arr in anchor_buffers.items():
            self.register_buffer(name, arr.float().clone())
        s = cfg.features.pos_scale
        self.register_buffer("scale", torch.tensor([s, s, 1.0]))
        self.register_buffer("noise_basis", noise_basis(cfg.noise_basis, cfg.noise_order), persistent=False)

    def _build_pool_heads(self, cfg: PlannerConfig) -> tuple[nn.TransformerDecoder, nn.Sequential, nn.Sequential]:
        """The pool decoder, a zero-initialised trajectory head (8 x 3 per query) and the confidence head,
        built in that order; the subclass assigns them under its own names."""
        d = cfg.d_model
        return (pool_decoder(d, cfg.heads, cfg.ffn, cfg.decoder_layers), zero_output_layer(mlp(d, d, TRAJ_STEPS * 3)),
                mlp(d, d, 1))

    def _encode(self, f: dict[str, torch.Tensor], noise: torch.Tensor):
        """Scene tokens (B, T, D), their mask (B, T), the anchor frame (B, 8, 3) and the per-pose noise
        (B, N, 8, 3) of the coefficients ``noise`` (B, N, K, 3)."""
        tokens, mask = self.encoder(f)
        frame = anchor_frame_poses(f, self.cfg.features, self.cfg.anchor_frame)
        return tokens, mask, frame, poses_from_coefficients(self.noise_basis, noise)

    def _decode(self, x: torch.Tensor, tokens: torch.Tensor, mask: torch.Tensor, embed: nn.Module,
                biases: tuple[torch.Tensor, ...], head: nn.Module) -> tuple[torch.Tensor, torch.Tensor]:
        """One decoder pass over trajectories ``x`` (B, N, 8, 3): queries = ``embed`` of the normalised
        trajectories + each of ``biases`` + the ego token, cross-attending to the scene tokens. Returns
        ``head``'s output as (B, N, 8, 3) [m, rad] and the decoder states (B, N, D)."""
        b, n = x.shape[:2]
        q = embed((x / self.scale).reshape(b, n, -1))
        for bias in biases:
            q = q + bias
        h = self.decoder(q + tokens[:, :1], tokens, memory_key_padding_mask=~mask)
        return head(h).reshape(b, n, TRAJ_STEPS, 3) * self.scale, h

    def noise_shape(self, batch: int) -> tuple[int, ...]:
        """Shape of the standard-normal noise coefficients (see :mod:`.noise`)."""
        return (batch, self.cfg.num_proposals, self.noise_basis.shape[1], 3)

    def loss(self, f: dict[str, torch.Tensor], noise: torch.Tensor, human: torch.Tensor):
        traj, logits, _ = self(f, noise)
        frame = anchor_frame_poses(f, self.cfg.features, self.cfg.anchor_frame)
        distances = anchor_distances(self.anchors, to_local(frame, human))
        loss, parts = imitation_loss(traj, logits, human, distances, self.scale, self.cfg.cls_weight,
                                     self.cfg.soft_wta_weight, self.cfg.soft_wta_sigma, self.cfg.reverse_weight)
        return loss, parts, traj, logits
