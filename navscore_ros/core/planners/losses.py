"""The imitation loss both built-in planners train with (winner-takes-all + soft neighbours + confidence).

For a scene with human trajectory h and N generated modes (trajectories y_m from anchors a_m):

- the *winner* is the mode whose anchor is nearest h (average xy distance d_m, in the anchor frame);
- ``reg`` = L1(y_winner, h) on normalised coordinates (DiffusionDrive's positive-mode regression);
- ``soft`` = mean over the other modes of w_m * L1(y_m, h), w_m = exp(-(d_m / sigma)^2 / 2): modes whose
  anchors lie near the human are also pulled towards it, modes far from it (a left turn on a straight
  road) barely are. This is what makes the pool concentrate near the human mode while keeping a few
  boundary modes, as the paper's planners do; ``soft_wta_weight`` = 0 gives plain winner-takes-all;
- ``cls`` = cross-entropy of the confidence logits towards the winner.
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F

from navscore_ros.core.planners.encoder import anchor_frame_poses, to_local


def anchor_distances(anchors: torch.Tensor, human_in_anchor_frame: torch.Tensor) -> torch.Tensor:
    """Average xy distance (B, N) between each anchor (N, 8, 3) and each human trajectory (B, 8, 3)."""
    return torch.linalg.norm(anchors[None, :, :, :2] - human_in_anchor_frame[:, None, :, :2], dim=-1).mean(-1)


def nearest_anchor(anchors: torch.Tensor, human_in_anchor_frame: torch.Tensor) -> torch.Tensor:
    """Index (B,) of the anchor nearest each human trajectory."""
    return anchor_distances(anchors, human_in_anchor_frame).argmin(dim=1)


def imitation_loss(traj: torch.Tensor, logits: torch.Tensor, human: torch.Tensor, distances: torch.Tensor,
                   scale: torch.Tensor, cls_weight: float, soft_weight: float, soft_sigma: float):
    """traj (B, N, 8, 3), logits (B, N), human (B, 8, 3), distances (B, N) -> (loss, parts dict)."""
    target = distances.argmin(dim=1)
    per_mode = (traj / scale - (human / scale)[:, None]).abs().mean(dim=(2, 3))  # (B, N)
    rows = torch.arange(len(human), device=human.device)
    reg = per_mode[rows, target].mean()
    weights = torch.exp(-0.5 * (distances / soft_sigma) ** 2)
    weights[rows, target] = 0.0
    soft = (weights * per_mode).sum(1).mean() / max(per_mode.shape[1] - 1, 1)
    cls = F.cross_entropy(logits, target)
    loss = reg + soft_weight * soft + cls_weight * cls
    return loss, {"reg": reg.item(), "soft": soft.item(), "cls": cls.item()}


class ImitationPoolModel(nn.Module):
    """What dd20 and mf8 share around their own generators: the noise they take and the loss they train with.

    A subclass sets ``cfg``, ``anchors``, ``scale`` and ``noise_basis`` and defines
    ``forward(features, noise) -> (trajectories (B, N, 8, 3), logits (B, N), tokens)``.
    """

    def noise_shape(self, batch: int) -> tuple[int, ...]:
        """Shape of the standard-normal noise coefficients (see :mod:`.noise`)."""
        return (batch, self.cfg.num_proposals, self.noise_basis.shape[1], 3)

    def loss(self, f: dict[str, torch.Tensor], noise: torch.Tensor, human: torch.Tensor):
        traj, logits, _ = self(f, noise)
        frame = anchor_frame_poses(f, self.cfg.features, self.cfg.anchor_frame)
        distances = anchor_distances(self.anchors, to_local(frame, human))
        loss, parts = imitation_loss(traj, logits, human, distances, self.scale, self.cfg.cls_weight,
                                     self.cfg.soft_wta_weight, self.cfg.soft_wta_sigma)
        return loss, parts, traj, logits
