"""mf8: a MeanFuser-shaped planner (8 proposals, 128-wide scene tokens, one-step generation).

MeanFuser (CVPR 2026) replaces a diffusion schedule by a *mean-flow* model: it learns the average
velocity u(z, r, t) of the flow from noise to data, so one network evaluation moves a noise sample
straight to a trajectory (x0 = z - u(z, 0, 1)); its noise is drawn from a Gaussian mixture whose
components are trajectory anchors, so each of the 8 samples lands in a different driving mode.

This model keeps that structure, simplified:
- the mixture: k-means (K = 8) of the training split's human trajectories; each component keeps its
  mean and its per-pose std (both stored in the checkpoint);
- generation: z_k = mean_k + noise_scale * std_k * eps_k, one sample per component, eps_k smooth over
  time with unit variance per pose (``noise_basis``, :mod:`.noise`), its coefficients from a seed
  derived from the scene token; a transformer decoder (queries = the embedded samples, cross-
  attending to the scene tokens) predicts the average velocity u over the whole interval [0, 1],
  and x0 = z - u: one step, no ODE solve. With straight conditional paths between z and the data,
  u's target is z - human, so the loss is an L1 on the one-step sample;
- as in DiffusionDrive-style mode matching, only the component nearest the human trajectory gets
  the regression target (winner-takes-all) and a confidence head classifies it. MeanFuser's adaptive
  reconstruction module (which may re-regress a fused trajectory) is left out: the pool is the 8 samples.
"""

from __future__ import annotations

import torch
from torch import nn

from navscore_ros.core.planners.config import PlannerConfig
from navscore_ros.core.planners.encoder import from_local, mlp
from navscore_ros.core.planners.pool_model import ImitationPoolModel
from navscore_ros.core.scene import TRAJ_STEPS


class MF8(ImitationPoolModel):
    def __init__(self, cfg: PlannerConfig, anchors: torch.Tensor, anchor_std: torch.Tensor):
        super().__init__()
        n, d = cfg.num_proposals, cfg.d_model
        self._build_scene_inputs(cfg, anchors=anchors, anchor_std=anchor_std)
        self.sample = mlp(TRAJ_STEPS * 3, d, d)
        self.component = nn.Parameter(torch.zeros(n, d))
        self.decoder, self.velocity, self.confidence = self._build_pool_heads(cfg)

    def forward(self, f: dict[str, torch.Tensor], noise: torch.Tensor):
        """noise (B, N, K, 3) standard-normal coefficients -> trajectories (B, N, 8, 3) [m, rad], logits (B, N), tokens."""
        tokens, mask, frame, eps = self._encode(f, noise)  # eps (B, N, 8, 3): unit variance per pose
        z = from_local(frame, self.anchors + self.cfg.noise_scale * self.anchor_std * eps)
        # u: the average velocity over t in [0, 1]
        u, h = self._decode(z, tokens, mask, self.sample, (self.component,), self.velocity)
        return z - u, self.confidence(h).squeeze(-1), tokens
