"""Comfort sub-metrics: HC (history comfort), v1's comfort C, and EC (two-frame extended comfort).

NAVSIM smooths the 0.1 s series with Savitzky-Golay filters and tests every sample against fixed bounds
(spec §4 HC / EC). A Savitzky-Golay filter on a series of fixed length is linear, so each filter is one
precomputed matrix and a batch of series is smoothed by one matmul (:func:`_savgol_operator`).

``backend="numba"`` (default) keeps every matmul and hypot as the numpy call the baseline makes, on
operands of the same shape, layout and values, and runs the element-wise rest as kernels
(``kernels.comfort_columns``: the columns of [history || states] without concatenating all 11;
``phase_unwrap``, ``round_decimals``, ``within_bounds``): the same bits as ``backend="numpy"``.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from scipy.signal import savgol_filter

from navscore_ros.core.backend import DEFAULT_BACKEND, Backend, check_backend, kernels
from navscore_ros.core.metric.config import DEFAULT_CONFIG, EPDMSConfig
from navscore_ros.core.scene import SIM_DT, Scene
from navscore_ros.core.sim import AX, AY, HEADING, N_STATE, PACIFICA, VX, VY, YAW_ACCELERATION, YAW_RATE, X, Y

_COMFORT_BOUNDS = {  # (min, max), strict
    "lon_acc": (-4.05, 2.40), "lat_acc": (-4.89, 4.89), "jerk": (-8.37, 8.37),
    "lon_jerk": (-4.13, 4.13), "yaw_acc": (-1.93, 1.93), "yaw_rate": (-0.95, 0.95),
}
_COMFORT_LO = np.array([lo for lo, _ in _COMFORT_BOUNDS.values()])[:, None]  # (6, 1) in _COMFORT_BOUNDS order
_COMFORT_HI = np.array([hi for _, hi in _COMFORT_BOUNDS.values()])[:, None]
_EC_BOUNDS = np.array([0.7, 0.5, 0.1, 0.1])[:, None]  # RMS bounds of acceleration, jerk, yaw rate, yaw acceleration


def history_states(scene: Scene) -> np.ndarray | None:
    """HC's history (spec §4 HC): the logged past interpolated at 0.1 s from its first time up to but
    excluding 0, with the last sample (-0.1 s) dropped as well: (14, 11) for NAVSIM's -1.5..0 history.
    Yaw rate, yaw acceleration and steering are 0 (interpolated EgoStates lose them). None without history."""
    ego = scene.ego
    times = ego.history_times
    if len(times) < 2:
        return None
    n = int(round(-times[0] / SIM_DT))
    query = times[0] + SIM_DT * np.arange(n)  # -1.5 .. -0.1
    query = query[:-1]  # drop -0.1 s as NAVSIM does
    if len(query) == 0:
        return None
    out = np.zeros((len(query), N_STATE))
    out[:, X] = np.interp(query, times, ego.history_poses[:, 0])
    out[:, Y] = np.interp(query, times, ego.history_poses[:, 1])
    out[:, HEADING] = np.interp(query, times, np.unwrap(ego.history_poses[:, 2]))
    out[:, HEADING] = (out[:, HEADING] + np.pi) % (2 * np.pi) - np.pi
    for col, src, k in ((VX, ego.history_velocities, 0), (VY, ego.history_velocities, 1),
                        (AX, ego.history_accelerations, 0), (AY, ego.history_accelerations, 1)):
        out[:, col] = np.interp(query, times, src[:, k])
    return out


@lru_cache(maxsize=64)
def _savgol_operator(n: int, window: int, poly: int, deriv: int, dt: float) -> np.ndarray:
    """scipy ``savgol_filter`` (mode "interp") on length-n series is linear: y = M x. M (n, n) is that
    filter applied to the identity: a constant of (n, window, poly, deriv, dt), reused as one matmul."""
    m = savgol_filter(np.eye(n), min(window, n), poly, deriv=deriv, delta=dt, mode="interp", axis=0)
    m.setflags(write=False)
    return m


def _smooth(x: np.ndarray, window: int, poly: int, deriv: int = 0, dt: float = SIM_DT) -> np.ndarray:
    """Savitzky-Golay smoothing / derivative along the last axis, rounded to 8 decimals (NAVSIM)."""
    return np.round(x @ _savgol_operator(x.shape[-1], window, poly, deriv, dt).T, 8)


def _phase_unwrap(h: np.ndarray) -> np.ndarray:
    adj = np.zeros_like(h)
    adj[..., 1:] = np.cumsum(np.round(np.diff(h, axis=-1) / (2 * np.pi)), axis=-1)
    return h - 2 * np.pi * adj


def _yaw_series(states: np.ndarray, poly_acc: int) -> tuple[np.ndarray, np.ndarray]:
    yaw = _phase_unwrap(states[..., HEADING])
    return _smooth(yaw, 5, 2, 1), _smooth(yaw, 5, poly_acc, 2)


def comfortable(states: np.ndarray, center_shift: bool = True, backend: Backend = DEFAULT_BACKEND) -> np.ndarray:
    """NAVSIM's comfort test (B,) over a uniform 0.1 s series (B, T, 11) (spec §4 C / HC).

    center_shift: v2 shifts the longitudinal acceleration to the vehicle centre with nuPlan's formula
    a_x + d*w^2 + d*alpha (d = 1.461 m); v1 (C) uses the rear-axle value.
    Series that share a Savitzky-Golay operator are smoothed in one matmul, and "every sample strictly
    within (lo, hi)" is tested as min > lo and max < hi.
    """
    if check_backend(backend) == "numba":
        return _comfortable_numba(None, states, center_shift)
    ax, ay = states[..., AX], states[..., AY]
    d = PACIFICA.rear_axle_to_center
    ax_c = ax + d * (states[..., YAW_RATE] ** 2 + states[..., YAW_ACCELERATION]) if center_shift else ax
    lon_acc, lat_acc, mag = _smooth(np.stack([ax_c, ay, np.hypot(ax, ay)]), 8, 2)
    jerk, lon_jerk = _smooth(np.stack([mag, lon_acc]), 15, 2, 1)
    yaw_rate, yaw_acc = _yaw_series(states, 3)
    series = {"lon_acc": lon_acc, "lat_acc": lat_acc, "jerk": jerk, "lon_jerk": lon_jerk,
              "yaw_acc": yaw_acc, "yaw_rate": yaw_rate}
    stacked = np.stack([series[name] for name in _COMFORT_BOUNDS])  # (6, B, T)
    return ((stacked.min(-1) > _COMFORT_LO) & (stacked.max(-1) < _COMFORT_HI)).all(0)


def history_comfort(history: np.ndarray | None, states: np.ndarray, backend: Backend = DEFAULT_BACKEND) -> np.ndarray:
    """HC (B,): comfort over [history (14) || simulated (41)], treated as uniform 0.1 s; 1 without history."""
    if history is None:
        return np.ones(states.shape[0])
    if check_backend(backend) == "numba":
        return _comfortable_numba(history, states, True).astype(float)
    hist = np.broadcast_to(history, (states.shape[0],) + history.shape)
    return comfortable(np.concatenate([hist, states], axis=1)).astype(float)


def _smooth_numba(x: np.ndarray, window: int, poly: int, deriv: int = 0, dt: float = SIM_DT) -> np.ndarray:
    """:func:`_smooth` with the rounding as a kernel (the matmul is the same numpy call)."""
    out = x @ _savgol_operator(x.shape[-1], window, poly, deriv, dt).T
    kernels().round_decimals(out, 1e8)
    return out


def _columns_numba(history: np.ndarray | None, states: np.ndarray,
                   center_shift: bool) -> tuple[np.ndarray, np.ndarray]:
    """([ax_c, ay, hypot(ax, ay)] (3, B, N), unwrapped yaw (B, N)) of [history || states], each a fresh
    C-contiguous array as the baseline's np.stack / _phase_unwrap return it."""
    k = kernels()
    hist = np.zeros((0, N_STATE)) if history is None else np.ascontiguousarray(history, dtype=np.float64)
    b, n = states.shape[0], len(hist) + states.shape[1]
    ax, heading = np.empty((b, n)), np.empty((b, n))
    acc = np.empty((3, b, n))
    k.comfort_columns(hist, states, PACIFICA.rear_axle_to_center, center_shift, ax, acc, heading)
    np.hypot(ax, acc[1], out=acc[2])
    yaw = np.empty((b, n))
    k.phase_unwrap(heading, 2 * np.pi, yaw)
    return acc, yaw


def _comfortable_numba(history: np.ndarray | None, states: np.ndarray, center_shift: bool) -> np.ndarray:
    """:func:`comfortable` of [history || states] (history None: states only) with the kernels."""
    k = kernels()
    acc, yaw = _columns_numba(history, states, center_shift)
    lon_acc, lat_acc, mag = _smooth_numba(acc, 8, 2)
    jerk, lon_jerk = _smooth_numba(np.stack([mag, lon_acc]), 15, 2, 1)
    yaw_rate, yaw_acc = _smooth_numba(yaw, 5, 2, 1), _smooth_numba(yaw, 5, 3, 2)
    series = {"lon_acc": lon_acc, "lat_acc": lat_acc, "jerk": jerk, "lon_jerk": lon_jerk,
              "yaw_acc": yaw_acc, "yaw_rate": yaw_rate}
    ok = np.ones(states.shape[0], bool)
    for name, (lo, hi) in _COMFORT_BOUNDS.items():
        k.within_bounds(series[name], lo, hi, ok)
    return ok


def _ec_features_numba(s: np.ndarray) -> np.ndarray:
    """:func:`_ec_features` with the kernels."""
    acc, yaw = _columns_numba(None, s, False)
    a = _smooth_numba(acc[2], 8, 2)
    return np.stack([a, _smooth_numba(a, 15, 2, 1), _smooth_numba(yaw, 5, 2, 1), _smooth_numba(yaw, 5, 2, 2)])


def _ec_features(s: np.ndarray) -> np.ndarray:
    """EC's four series (4, B, T) of states (B, T, 11): acceleration, jerk, yaw rate, yaw acceleration."""
    acc = _smooth(np.hypot(s[..., AX], s[..., AY]), 8, 2)
    jerk = _smooth(acc, 15, 2, 1)
    yaw_rate, yaw_acc = _yaw_series(s, 2)
    return np.stack([acc, jerk, yaw_rate, yaw_acc])


def extended_comfort(states: np.ndarray, previous: np.ndarray, config: EPDMSConfig = DEFAULT_CONFIG,
                     backend: Backend = DEFAULT_BACKEND) -> np.ndarray:
    """EC (N,): RMS differences of acceleration, jerk, yaw rate and yaw acceleration between this
    frame's states 0..35 and the previous frame's states 5..40 (same absolute times) within bounds.
    The features are computed on the 36-sample overlaps, as NAVSIM's scene aggregator does.
    previous: (N, 41, 11) paired by index, or (1, 41, 11) for every candidate (its features are then
    computed once)."""
    o = int(round(config.ec_frame_interval / SIM_DT))
    features = _ec_features_numba if check_backend(backend) == "numba" else _ec_features
    cur = features(states[:, : states.shape[1] - o])
    prev = features(previous[:, o:])
    rms = np.sqrt(np.mean((cur - prev) ** 2, axis=-1))  # (4, N)
    return (rms <= _EC_BOUNDS).all(0).astype(float)


def extended_comfort_pairs(states: np.ndarray, previous: np.ndarray,
                           config: EPDMSConfig = DEFAULT_CONFIG) -> np.ndarray:
    """EC of every (candidate, previous candidate) pair, (N, M): entry [i, j] is EC of this frame's
    candidate i had the previous frame's candidate j been deployed, i.e. ``extended_comfort(states[i:i+1],
    previous[j:j+1])``. states: (N, 41, 11), previous: (M, 41, 11). The four EC series are computed once
    per row of each input (N + M filters), then compared for all N x M pairs."""
    if states.ndim != 3 or previous.ndim != 3:
        raise ValueError(f"extended_comfort_pairs: states {states.shape} and previous {previous.shape} "
                         "must both be (rows, 41, 11)")
    o = int(round(config.ec_frame_interval / SIM_DT))
    cur = _ec_features(states[:, : states.shape[1] - o])  # (4, N, T)
    prev = _ec_features(previous[:, o:])  # (4, M, T)
    rms = np.sqrt(np.mean((cur[:, :, None, :] - prev[:, None, :, :]) ** 2, axis=-1))  # (4, N, M)
    return (rms <= _EC_BOUNDS[:, :, None]).all(0).astype(float)
