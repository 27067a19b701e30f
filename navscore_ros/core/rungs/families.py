"""The rung families (paper §4 steps 2-3 and 5): path geometry of tau_h, the smooth-step ramp, the
lateral and longitudinal one-parameter families, the envelope headroom R and length cap, and the target
schedules. Pure functions of arrays and config sections; ``designs.py`` binds them to each design."""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from navscore_ros.core.rungs.sections import (
    DEFAULT_LATERAL,
    DEFAULT_LONGITUDINAL,
    HORIZON_S,
    DesignSection,
    LateralConfig,
    LongitudinalConfig,
)
from navscore_ros.core.scene import TRAJ_STEPS


def with_origin(trajectories: np.ndarray) -> np.ndarray:
    """Prepend the ego pose (0, 0, 0): (B, 8, 3) -> (B, 9, 3)."""
    trajectories = np.asarray(trajectories, dtype=np.float64)
    origin = np.zeros(trajectories.shape[:-2] + (1, 3))
    return np.concatenate([origin, trajectories], axis=-2)


def path_length(trajectories: np.ndarray) -> np.ndarray:
    """len(tau): polyline length from the ego origin through the 8 waypoints, (B, 8, 3) -> (B,)."""
    pts = with_origin(trajectories)[..., :2]
    return np.linalg.norm(np.diff(pts, axis=-2), axis=-1).sum(axis=-1)


def arc_lengths(trajectory: np.ndarray) -> np.ndarray:
    """s_i: arc length of each waypoint along the path from the ego origin, (8, 3) -> (8,)."""
    pts = with_origin(trajectory)[..., :2]
    return np.cumsum(np.linalg.norm(np.diff(pts, axis=-2), axis=-1), axis=-1)


def ramp(s: np.ndarray, s0: float = 10.0) -> np.ndarray:
    """The smooth-step ramp w(s) = sbar^2 (3 - 2 sbar), sbar = clip(s / s0, 0, 1) (paper eq. ramp)."""
    sbar = np.clip(np.asarray(s, dtype=np.float64) / s0, 0.0, 1.0)
    return sbar * sbar * (3.0 - 2.0 * sbar)


def ramp_scale(human: np.ndarray, design: DesignSection) -> float:
    """The ramp scale s0 [m] one design uses for this human: ``ramp_s0`` (``ramp_scale: fixed``, the
    paper) or ``ramp_time * len(tau_h) / 4 s`` (``ramp_scale: speed``; at least 1 mm, so a standing
    human, whose s_i are all 0, gets w = 0 rather than 0 / 0)."""
    if design.ramp_scale == "fixed":
        return float(design.ramp_s0)
    return max(design.ramp_time * float(path_length(human[None])[0]) / HORIZON_S, 1e-3)


def design_weights(human: np.ndarray, design: DesignSection) -> np.ndarray:
    """w(s_i) (8,) of one design: the ramp over tau_h's arc lengths with that design's scale."""
    return ramp(arc_lengths(human), ramp_scale(human, design))


def headroom(human: np.ndarray, proposals: np.ndarray) -> float:
    """R = max_i len(tau_i) - len(tau_h) (Algorithm 1, line 1)."""
    return float(path_length(proposals).max() - path_length(human[None])[0])


def length_cap(family: Callable[[np.ndarray], np.ndarray], sign: float, delta_max: float, len_max: float) -> float:
    """Largest |d| <= delta_max with len(family(sign |d|)) <= len_max: the first violation on a 129-point
    grid, then a second 129-point grid inside that cell (resolution delta_max / 128^2), two batched calls."""
    g = np.linspace(0.0, delta_max, 129)
    ok = path_length(family(sign * g)) <= len_max + 1e-9
    if ok.all():
        return float(delta_max)
    j = int(np.argmin(ok))
    if j == 0:
        return 0.0
    fine = np.linspace(g[j - 1], g[j], 129)
    ok = path_length(family(sign * fine)) <= len_max + 1e-9
    return float(fine[max(int(np.argmin(ok)) - 1, 0)])


def _tangent_angles(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Tangent angle and tangent length at the 8 waypoints of paths (B, 9, 2) incl. the origin."""
    diff = np.empty(points.shape[:-2] + (TRAJ_STEPS, 2))
    diff[..., :-1, :] = points[..., 2:, :] - points[..., :-2, :]  # central differences, waypoints 1..7
    diff[..., -1, :] = points[..., -1, :] - points[..., -2, :]  # last waypoint: backward difference
    return np.arctan2(diff[..., 1], diff[..., 0]), np.linalg.norm(diff, axis=-1)


def lateral_family(human: np.ndarray, weights: np.ndarray, normal: np.ndarray, deltas: np.ndarray) -> np.ndarray:
    """tau_d[i] = tau_h[i] + d w(s_i) n with headings recomputed from the offset path; (B,) -> (B, 8, 3)."""
    deltas = np.asarray(deltas, dtype=np.float64).reshape(-1)
    human = np.asarray(human, dtype=np.float64)
    out = np.repeat(human[None], len(deltas), axis=0)
    out[..., :2] += (deltas[:, None] * weights[None, :])[..., None] * np.asarray(normal)[None, None, :]
    ang_h, len_h = _tangent_angles(with_origin(human)[None, :, :2])
    ang_d, len_d = _tangent_angles(with_origin(out)[..., :2])
    turn = (ang_d - ang_h + np.pi) % (2 * np.pi) - np.pi
    turn = np.where((len_h > 1e-6) & (len_d > 1e-6), turn, 0.0)
    out[..., 2] = human[None, :, 2] + turn
    return out


def read_path(human: np.ndarray, stations: np.ndarray) -> np.ndarray:
    """tau_h(s): poses at arc lengths ``stations`` (...,) along origin + waypoints; past the end the
    ego continues along the final heading. Position linear in arc length, heading linear (unwrapped)."""
    pts = with_origin(human)
    s = np.concatenate([[0.0], arc_lengths(human)])
    heading = np.unwrap(pts[:, 2])
    q = np.asarray(stations, dtype=np.float64)
    j = np.clip(np.searchsorted(s, q, side="right") - 1, 0, len(s) - 2)
    seg = s[j + 1] - s[j]
    t = np.where(seg > 1e-12, (q - s[j]) / np.where(seg > 1e-12, seg, 1.0), 0.0)
    t = np.clip(t, 0.0, 1.0)
    out = np.empty(q.shape + (3,))
    for col, values in ((0, pts[:, 0]), (1, pts[:, 1]), (2, heading)):
        out[..., col] = values[j] + t * (values[j + 1] - values[j])
    beyond = q >= s[-1]
    extra = np.where(beyond, q - s[-1], 0.0)
    h_end = heading[-1]
    out[..., 0] = np.where(beyond, pts[-1, 0] + extra * np.cos(h_end), out[..., 0])
    out[..., 1] = np.where(beyond, pts[-1, 1] + extra * np.sin(h_end), out[..., 1])
    out[..., 2] = np.where(beyond, h_end, out[..., 2])
    out[..., 2] = (out[..., 2] + np.pi) % (2 * np.pi) - np.pi
    return out


def longitudinal_family(human: np.ndarray, s: np.ndarray, weights: np.ndarray, deltas: np.ndarray) -> np.ndarray:
    """tau_d[i] = tau_h(s_i + d w(s_i)), d >= 0; (B,) -> (B, 8, 3)."""
    deltas = np.asarray(deltas, dtype=np.float64).reshape(-1)
    return read_path(human, s[None, :] + deltas[:, None] * weights[None, :])


def lateral_targets(m_h: float, cfg: LateralConfig = DEFAULT_LATERAL) -> np.ndarray:
    """m1 = +min(0.30 m_h, 0.80), m_{k+1} = -clip(alpha_k m_h, l_k, u_k) (paper eq. lattargets)."""
    near = min(cfg.near_miss_fraction * m_h, cfg.near_miss_cap)
    viol = -np.clip(np.asarray(cfg.alpha) * m_h, np.asarray(cfg.floors), np.asarray(cfg.caps))
    return np.concatenate([[near], viol])


def longitudinal_targets(cfg: LongitudinalConfig = DEFAULT_LONGITUDINAL) -> np.ndarray:
    """(+0.5, -0.2, -0.6, -1.0) m of bumper gap by default."""
    return np.asarray(cfg.targets, dtype=np.float64)


def fallback_pool(human: np.ndarray, scales: Sequence[float] = (0.8, 0.9, 1.0, 1.1, 1.2)) -> np.ndarray:
    """A documented stand-in pool when no planner is available: tau_h re-timed along its own path, each
    waypoint at station ``scale * s_i`` (so R = (max scale - 1) len(tau_h))."""
    s = arc_lengths(human)
    return np.stack([read_path(human, f * s) for f in scales])
