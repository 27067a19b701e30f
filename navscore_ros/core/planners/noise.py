"""Generation noise of the built-in planners: i.i.d. per pose, or smooth over time.

A planner's generation noise is drawn as standard-normal *coefficients* (shape
:func:`noise_coefficient_shape`) and mapped to per-pose noise (N, 8, 3) by :func:`noise_basis`:

- ``"pose"``: the coefficients *are* the per-pose noise (8 independent draws per channel). Every pose
  jumps independently, so a proposal's acceleration and yaw rate jitter and two consecutive frames'
  picks almost never agree on them (EC fails for ~95 % of proposals).
- ``"smooth"``: ``order`` coefficients per channel on the basis 1, tau, tau^2, ... (tau = t / 4 s at the
  pose times 0.5 .. 4 s), each pose's row divided by its norm, so every pose keeps unit variance while
  the noise is one smooth low-order curve over time (strongly correlated from pose to pose), the way a
  generative planner's samples differ in mode (speed, curvature) rather than in jitter.

Training and inference draw the same kind of noise (fresh coefficients per sample when training, a
scene-token seed at inference), so the decoder learns to handle exactly what it sees.
"""

from __future__ import annotations

import numpy as np
import torch

from navscore_ros.core.scene import TRAJ_STEPS

NOISE_BASES = ("pose", "smooth")


def smooth_basis(order: int, steps: int = TRAJ_STEPS) -> np.ndarray:
    """(steps, order) powers of tau = t / t_end at t = 0.5 .. 4 s, rows scaled to unit norm."""
    if order < 1:
        raise ValueError(f"noise_order must be >= 1, got {order}")
    tau = np.arange(1, steps + 1, dtype=np.float64) / steps
    basis = tau[:, None] ** np.arange(order)[None, :]
    return basis / np.linalg.norm(basis, axis=1, keepdims=True)


def noise_basis(kind: str, order: int, steps: int = TRAJ_STEPS) -> torch.Tensor:
    """(steps, K) float32 matrix mapping K coefficients per channel to per-pose noise."""
    if kind == "pose":
        return torch.eye(steps)
    if kind == "smooth":
        return torch.from_numpy(smooth_basis(order, steps)).float()
    raise ValueError(f"unknown noise_basis {kind!r}: expected one of {NOISE_BASES}")


def poses_from_coefficients(basis: torch.Tensor, coefficients: torch.Tensor) -> torch.Tensor:
    """Coefficients (B, N, K, 3) -> per-pose noise (B, N, steps, 3) through ``basis`` (steps, K)."""
    return torch.einsum("tk,bnkc->bntc", basis, coefficients)
