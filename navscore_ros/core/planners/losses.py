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

Both models (``pool_model.ImitationPoolModel``) train with :func:`imitation_loss`.
"""

from __future__ import annotations

import torch
from torch.nn import functional as F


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
