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
from navscore_ros.core.planners.encoder import from_local, mlp
from navscore_ros.core.planners.pool_model import ImitationPoolModel
from navscore_ros.core.scene import TRAJ_STEPS


class DD20(ImitationPoolModel):
    def __init__(self, cfg: PlannerConfig, anchors: torch.Tensor):
        super().__init__()
        n, d = cfg.num_proposals, cfg.d_model
        self._build_scene_inputs(cfg, anchors=anchors)
        ramp = torch.arange(1, TRAJ_STEPS + 1, dtype=torch.float32) / TRAJ_STEPS
        std = torch.stack([ramp, ramp, ramp * cfg.heading_noise], dim=1) * cfg.noise_scale
        self.register_buffer("noise_std", std)  # (8, 3)
        self.query = mlp(TRAJ_STEPS * 3, d, d)
        self.mode = nn.Parameter(torch.zeros(n, d))
        self.step = nn.Parameter(torch.zeros(cfg.denoise_steps, d))
        self.decoder, self.delta, self.confidence = self._build_pool_heads(cfg)

    def forward(self, f: dict[str, torch.Tensor], noise: torch.Tensor):
        """noise (B, N, K, 3) standard-normal coefficients -> trajectories (B, N, 8, 3) [m, rad], logits (B, N), tokens."""
        tokens, mask, frame, eps = self._encode(f, noise)
        x = from_local(frame, self.anchors + eps * self.noise_std)
        for step in range(self.cfg.denoise_steps):
            dx, h = self._decode(x, tokens, mask, self.query, (self.mode, self.step[step]), self.delta)
            x = x + dx
        return x, self.confidence(h).squeeze(-1), tokens
