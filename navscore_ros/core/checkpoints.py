"""What the planner and the scorer checkpoints share: float16 storage of learned parameters and reading a
``torch.save`` payload with every failure turned into the caller's error type, naming the file.

Imports torch: only the modules that run models import this one.
"""

from __future__ import annotations

from pathlib import Path

import torch


def storage_state_dict(model: torch.nn.Module) -> dict[str, torch.Tensor]:
    """The state dict as stored: learned floating-point parameters in float16, everything else (buffers:
    anchors, scales, normalisation) unchanged. Loading casts back into the float32 model."""
    params = {name for name, _ in model.named_parameters()}
    return {k: (v.detach().cpu().to(torch.float16) if k in params and v.is_floating_point() else v.detach().cpu().clone())
            for k, v in model.state_dict().items()}


def read_payload(path: Path, fmt: str, what: str, error: type[Exception], missing_hint: str = "") -> dict:
    """The checkpoint dict at ``path``, whose ``format`` must be ``fmt``; raises ``error`` naming the file
    (``what`` checkpoint ...) when it is missing (with ``missing_hint``), corrupt or of another format."""
    if not path.is_file():
        raise error(f"{what} checkpoint {str(path)!r} not found{missing_hint}")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many types for a corrupt file (pickle, zip, runtime)
        raise error(f"{what} checkpoint {str(path)!r} is corrupt or not a torch file: "
                    f"{type(exc).__name__}: {exc}") from None
    if not isinstance(payload, dict) or payload.get("format") != fmt:
        got = payload.get("format") if isinstance(payload, dict) else type(payload).__name__
        raise error(f"{what} checkpoint {str(path)!r}: format {got!r}, expected {fmt!r}")
    return payload
