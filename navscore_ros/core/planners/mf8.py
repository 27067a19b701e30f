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


class MF8(ImitationPoolModel):
    def __init__(self, cfg: PlannerConfig, anchors: torch.Tensor, anchor_std: torch.Tensor):
        super().__init__()
        n, d = cfg.num_proposals, cfg.d_model
        for name, arr in (("anchors", anchors), ("anchor_std", anchor_std)):
            if arr.shape != (n, TRAJ_STEPS, 3):
                raise ValueError(f"mf8: {name} shape {tuple(arr.shape)}, expected ({n}, {TRAJ_STEPS}, 3)")
        self.cfg = cfg
        self.encoder = SceneEncoder(cfg.features, d, cfg.encoder_layers, cfg.heads, cfg.ffn)
        s = cfg.features.pos_scale
        self.register_buffer("anchors", anchors.float().clone())
        self.register_buffer("anchor_std", anchor_std.float().clone())
        self.register_buffer("scale", torch.tensor([s, s, 1.0]))
        self.register_buffer("noise_basis", noise_basis(cfg.noise_basis, cfg.noise_order), persistent=False)
        self.sample = mlp(TRAJ_STEPS * 3, d, d)
        self.component = nn.Parameter(torch.zeros(n, d))
        self.decoder = pool_decoder(d, cfg.heads, cfg.ffn, cfg.decoder_layers)
        self.velocity = zero_output_layer(mlp(d, d, TRAJ_STEPS * 3))
        self.confidence = mlp(d, d, 1)

    def forward(self, f: dict[str, torch.Tensor], noise: torch.Tensor):
        """noise (B, N, K, 3) standard-normal coefficients -> trajectories (B, N, 8, 3) [m, rad], logits (B, N), tokens."""
        tokens, mask = self.encoder(f)
        b, n = noise.shape[:2]
        frame = anchor_frame_poses(f, self.cfg.features, self.cfg.anchor_frame)
        eps = poses_from_coefficients(self.noise_basis, noise)  # (B, N, 8, 3), unit variance per pose
        z = from_local(frame, self.anchors + self.cfg.noise_scale * self.anchor_std * eps)
        q = self.sample((z / self.scale).reshape(b, n, -1)) + self.component + tokens[:, :1]
        h = self.decoder(q, tokens, memory_key_padding_mask=~mask)
        u = self.velocity(h).reshape(b, n, TRAJ_STEPS, 3) * self.scale  # average velocity over t in [0, 1]
        return z - u, self.confidence(h).squeeze(-1), tokens
