"""SE(2) helpers shared by every room of the numeric core.

All functions are pure and batched: poses are arrays whose last axis is (x, y, heading).
Frames follow NAVSIM: rear-axle poses, x forward, y left, heading counter-clockwise from +x.
"""

from __future__ import annotations

import numpy as np


def wrap_angle(angle: np.ndarray | float) -> np.ndarray:
    """Wrap angles to [-pi, pi) (nuPlan's ``principal_value``)."""
    return (np.asarray(angle) + np.pi) % (2.0 * np.pi) - np.pi


def local_to_global(poses: np.ndarray, origin: np.ndarray) -> np.ndarray:
    """Compose local poses (..., 3) with an origin pose (3,): the frame the poses are expressed in."""
    poses = np.asarray(poses, dtype=np.float64)
    x0, y0, h0 = (float(v) for v in origin)
    c, s = np.cos(h0), np.sin(h0)
    out = np.empty_like(poses)
    out[..., 0] = x0 + c * poses[..., 0] - s * poses[..., 1]
    out[..., 1] = y0 + s * poses[..., 0] + c * poses[..., 1]
    if poses.shape[-1] > 2:
        out[..., 2] = poses[..., 2] + h0
        out[..., 3:] = poses[..., 3:]
    return out


def global_to_local(poses: np.ndarray, origin: np.ndarray) -> np.ndarray:
    """Express global poses (..., 2|3) in the frame of ``origin`` (3,). Headings are wrapped."""
    poses = np.asarray(poses, dtype=np.float64)
    x0, y0, h0 = (float(v) for v in origin)
    c, s = np.cos(h0), np.sin(h0)
    dx, dy = poses[..., 0] - x0, poses[..., 1] - y0
    out = np.empty_like(poses)
    out[..., 0] = c * dx + s * dy
    out[..., 1] = -s * dx + c * dy
    if poses.shape[-1] > 2:
        out[..., 2] = wrap_angle(poses[..., 2] - h0)
        out[..., 3:] = poses[..., 3:]
    return out


def rotate_vectors(vectors: np.ndarray, angle: float) -> np.ndarray:
    """Rotate 2-D vectors (..., 2) by ``angle`` (rad), e.g. velocities between frames."""
    vectors = np.asarray(vectors, dtype=np.float64)
    c, s = np.cos(angle), np.sin(angle)
    out = np.empty_like(vectors)
    out[..., 0] = c * vectors[..., 0] - s * vectors[..., 1]
    out[..., 1] = s * vectors[..., 0] + c * vectors[..., 1]
    return out
