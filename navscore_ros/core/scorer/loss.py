"""The scorer's training objective, paper eqs. (focal) and (loss), read literally.

For the eight discrete sub-scores (all but EP), a focal BCE with gamma = 2:

    l_j = -(1 - p)^gamma * log p,    p = yhat * y + (1 - yhat) * (1 - y),    yhat = sigmoid(logit)

with the simulator's label y used as a soft target. NC and DDC take the value 0.5 (an "at fault in a
minor way" collision, a DDC near-violation); for y = 0.5, p = 0.5 whatever yhat is, so such a row adds the
constant 0.25 * log 2 and no gradient: that is what the paper's formula says, and we keep it.
log p is computed stably from the logit z as logaddexp(log y + logsigmoid(z), log(1 - y) + logsigmoid(-z))
(log 0 = -inf drops the term, so hard labels reduce to the usual logsigmoid).

EP (a continuous ratio) uses the squared error (sigmoid(z) - y)^2.

Each component is the mean over its *defined* labels C_j (row is real and the label is finite; NAVSIM
leaves a sub-score undefined where its rule does not apply, stored as NaN). A component with no defined
label in the batch contributes 0 (not NaN) and no gradient. The total is sum_j lambda_j * component_j,
lambda_j = 1 unless ``weights`` says otherwise.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

from navscore_ros.core.metric.config import SUBSCORES

EP_INDEX = SUBSCORES.index("EP")


def focal_log_p(logits: Tensor, y: Tensor) -> Tensor:
    """log p with p = yhat*y + (1 - yhat)(1 - y), yhat = sigmoid(logits), y in [0, 1]; stable in the logits."""
    return torch.logaddexp(torch.log(y) + F.logsigmoid(logits), torch.log1p(-y) + F.logsigmoid(-logits))


def focal_bce(logits: Tensor, y: Tensor, gamma: float = 2.0) -> Tensor:
    """Elementwise -(1 - p)^gamma log p (paper eq. focal); y is a (soft) target in [0, 1]."""
    log_p = focal_log_p(logits, y)
    one_minus_p = -torch.expm1(log_p)
    return -one_minus_p.clamp_min(0.0).pow(gamma) * log_p


def scorer_loss(logits: Tensor, labels: Tensor, row_mask: Tensor, gamma: float = 2.0,
                weights: dict[str, float] | None = None) -> tuple[Tensor, dict[str, Tensor]]:
    """Paper eq. (loss): logits, labels (B, N, 9) in SUBSCORES order (NaN = undefined), row_mask (B, N) True = real.

    Labels are sub-scores in [0, 1] (clamped there). Returns (total with grad, {name: component loss (detached)}).
    """
    if logits.shape != labels.shape or logits.shape[-1] != len(SUBSCORES) or row_mask.shape != logits.shape[:-1]:
        raise ValueError(f"scorer_loss: logits {tuple(logits.shape)}, labels {tuple(labels.shape)}, row_mask "
                         f"{tuple(row_mask.shape)}: expected (B, N, {len(SUBSCORES)}) twice and (B, N)")
    lambdas = dict.fromkeys(SUBSCORES, 1.0)
    if weights:
        unknown = set(weights) - set(SUBSCORES)
        if unknown:
            raise ValueError(f"scorer_loss: unknown component weights {sorted(unknown)}; known {list(SUBSCORES)}")
        lambdas.update({k: float(v) for k, v in weights.items()})

    used = row_mask.bool()[..., None] & torch.isfinite(labels)
    y = torch.where(used, labels, 0.0).clamp(0.0, 1.0)  # undefined -> any valid value (masked out below)

    per_elem = focal_bce(logits, y, gamma)
    ep_sq = (torch.sigmoid(logits[..., EP_INDEX]) - y[..., EP_INDEX]) ** 2
    per_elem = torch.cat([per_elem[..., :EP_INDEX], ep_sq[..., None], per_elem[..., EP_INDEX + 1:]], dim=-1)

    flat_used = used.reshape(-1, len(SUBSCORES))
    sums = torch.where(flat_used, per_elem.reshape(-1, len(SUBSCORES)), 0.0)
    counts = flat_used.sum(dim=0)
    components = sums.sum(dim=0) / counts.clamp_min(1).to(sums.dtype)  # 0 where a component has no label

    total = sum(lambdas[name] * components[j] for j, name in enumerate(SUBSCORES))
    return total, {name: components[j].detach() for j, name in enumerate(SUBSCORES)}
