"""dd20: a DiffusionDrive-shaped planner (20 anchored modes, 256-wide scene tokens).

DiffusionDrive (Liao et al., CVPR 2025) clusters human trajectories into anchors, adds a *truncated*
amount of diffusion noise to every anchor and denoises the noisy anchors in 1-2 steps with a decoder that
cross-attends to the scene, scoring each mode with a confidence head. Training matches the ground truth
to its nearest anchor: that mode regresses the human trajectory, and the confidence head classifies it.

This model keeps that structure, simplified:
- anchors: k-means (K = 20) of the training split's human trajectories, stored in the checkpoint;
- noise: a fixed truncated level (std ``noise_scale`` m at the last pose, growing linearly from t0,
  headings ``noise_scale * heading_noise`` rad) instead of a diffusion schedule, smooth over time
  (``noise_basis``, :mod:`.noise`: a few coefficients per channel, not i.i.d. per pose, so proposals
  do not jitter and can pass two-frame comfort); training draws the same noise; at inference the
  coefficients are drawn from a seed derived from the scene token, so a scene always gets the same pool;
- denoising: ``denoise_steps`` passes of a transformer decoder (self-attention between modes,
  cross-attention to the scene tokens), each predicting a residual onto the current trajectories;
  there is no DDIM scheduler: one pass is one "step";
- loss (:mod:`.losses`): winner-takes-all L1 on the mode whose anchor is nearest the human trajectory
  (average xy distance) + a softer pull of the modes whose anchors are near it + cross-entropy of the
  confidence logits towards the winner.
"""

from __future__ import annotations

import torch
from torch import nn

from navscore_ros.core.planners.config import PlannerConfig
from navscore_ros.core.planners.encoder import (
    SceneEncoder,
    anchor_frame_poses,
    from_local,
    mlp,
    pool_decoder,
    zero_output_layer,
)
from navscore_ros.core.planners.losses import ImitationPoolModel
from navscore_ros.core.planners.noise import noise_basis, poses_from_coefficients
from navscore_ros.core.scene import TRAJ_STEPS


class DD20(ImitationPoolModel):
    def __init__(self, cfg: PlannerConfig, anchors: torch.Tensor):
        super().__init__()
        n, d = cfg.num_proposals, cfg.d_model
        if anchors.shape != (n, TRAJ_STEPS, 3):
            raise ValueError(f"dd20: anchors shape {tuple(anchors.shape)}, expected ({n}, {TRAJ_STEPS}, 3)")
        self.cfg = cfg
        self.encoder = SceneEncoder(cfg.features, d, cfg.encoder_layers, cfg.heads, cfg.ffn)
        s = cfg.features.pos_scale
        self.register_buffer("anchors", anchors.float().clone())
        self.register_buffer("scale", torch.tensor([s, s, 1.0]))
        self.register_buffer("noise_basis", noise_basis(cfg.noise_basis, cfg.noise_order), persistent=False)
        ramp = torch.arange(1, TRAJ_STEPS + 1, dtype=torch.float32) / TRAJ_STEPS
        std = torch.stack([ramp, ramp, ramp * cfg.heading_noise], dim=1) * cfg.noise_scale
        self.register_buffer("noise_std", std)  # (8, 3)
        self.query = mlp(TRAJ_STEPS * 3, d, d)
        self.mode = nn.Parameter(torch.zeros(n, d))
        self.step = nn.Parameter(torch.zeros(cfg.denoise_steps, d))
        self.decoder = pool_decoder(d, cfg.heads, cfg.ffn, cfg.decoder_layers)
        self.delta = zero_output_layer(mlp(d, d, TRAJ_STEPS * 3))
        self.confidence = mlp(d, d, 1)

    def forward(self, f: dict[str, torch.Tensor], noise: torch.Tensor):
        """noise (B, N, K, 3) standard-normal coefficients -> trajectories (B, N, 8, 3) [m, rad], logits (B, N), tokens."""
        tokens, mask = self.encoder(f)
        b, n = noise.shape[:2]
        frame = anchor_frame_poses(f, self.cfg.features, self.cfg.anchor_frame)
        x = from_local(frame, self.anchors + poses_from_coefficients(self.noise_basis, noise) * self.noise_std)
        for step in range(self.cfg.denoise_steps):
            q = self.query((x / self.scale).reshape(b, n, -1)) + self.mode + self.step[step] + tokens[:, :1]
            h = self.decoder(q, tokens, memory_key_padding_mask=~mask)
            x = x + self.delta(h).reshape(b, n, TRAJ_STEPS, 3) * self.scale
        return x, self.confidence(h).squeeze(-1), tokens
