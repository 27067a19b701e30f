"""The imitation loss both built-in planners train with (winner-takes-all + soft neighbours + confidence).

For a scene with human trajectory h and N generated modes (trajectories y_m from anchors a_m):

- the *winner* is the mode whose anchor is nearest h (average xy distance d_m, in the anchor frame);
- ``reg`` = L1(y_winner, h) on normalised coordinates (DiffusionDrive's positive-mode regression);
- ``soft`` = mean over the other modes of w_m * L1(y_m, h), w_m = exp(-(d_m / sigma)^2 / 2): modes whose
  anchors lie near the human are also pulled towards it, modes far from it (a left turn on a straight
  road) barely are. This is what makes the pool concentrate near the human mode while keeping a few
  boundary modes, as the paper's planners do; ``soft_wta_weight`` = 0 gives plain winner-takes-all;
- ``cls`` = cross-entropy of the confidence logits towards the winner;
- ``reverse`` = mean over *all* modes of the backward motion (:func:`backward_motion`): the winner and its
  neighbours are pulled to the human, but a mode far from the human gets no target, and in the route
  anchor frame a "brake" anchor (-20 m against the constant-speed rollout) applied at a standstill puts
  the mode 20 m behind the ego. No logged driver reverses, so ``reverse_weight`` x this term teaches every
  mode to stop instead (0 = off, the checkpoints before it).

:class:`ImitationPoolModel` is the base of both models: the parts they build alike (scene encoder,
anchor buffers, decoder and heads), the forward steps they share, the noise they take and this loss.
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F

from navscore_ros.core.planners.config import PlannerConfig
from navscore_ros.core.planners.encoder import (
    SceneEncoder,
    anchor_frame_poses,
    mlp,
    pool_decoder,
    to_local,
    zero_output_layer,
)
from navscore_ros.core.planners.noise import noise_basis, poses_from_coefficients
from navscore_ros.core.scene import TRAJ_STEPS


def anchor_distances(anchors: torch.Tensor, human_in_anchor_frame: torch.Tensor) -> torch.Tensor:
    """Average xy distance (B, N) between each anchor (N, 8, 3) and each human trajectory (B, 8, 3)."""
    return torch.linalg.norm(anchors[None, :, :, :2] - human_in_anchor_frame[:, None, :, :2], dim=-1).mean(-1)


def backward_motion(traj: torch.Tensor) -> torch.Tensor:
    """(B, N) metres each trajectory (B, N, 8, 3) moves backwards: the sum over its 8 steps (from the ego at
    the origin) of the step's negative part along the previous pose's heading."""
    start = torch.zeros_like(traj[..., :1, :])
    prev = torch.cat([start, traj[..., :-1, :]], dim=-2)
    step = traj[..., :2] - prev[..., :2]
    along = step[..., 0] * torch.cos(prev[..., 2]) + step[..., 1] * torch.sin(prev[..., 2])
    return F.relu(-along).sum(-1)


def imitation_loss(traj: torch.Tensor, logits: torch.Tensor, human: torch.Tensor, distances: torch.Tensor,
                   scale: torch.Tensor, cls_weight: float, soft_weight: float, soft_sigma: float,
                   reverse_weight: float = 0.0):
    """traj (B, N, 8, 3), logits (B, N), human (B, 8, 3), distances (B, N) -> (loss, parts dict)."""
    target = distances.argmin(dim=1)
    per_mode = (traj / scale - (human / scale)[:, None]).abs().mean(dim=(2, 3))  # (B, N)
    rows = torch.arange(len(human), device=human.device)
    reg = per_mode[rows, target].mean()
    weights = torch.exp(-0.5 * (distances / soft_sigma) ** 2)
    weights[rows, target] = 0.0
    soft = (weights * per_mode).sum(1).mean() / max(per_mode.shape[1] - 1, 1)
    cls = F.cross_entropy(logits, target)
    reverse = backward_motion(traj).mean() / scale[0]
    loss = reg + soft_weight * soft + cls_weight * cls + reverse_weight * reverse
    return loss, {"reg": reg.item(), "soft": soft.item(), "cls": cls.item(), "reverse": reverse.item()}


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
