"""NAVSIM's ego simulator, batched over candidates: poses -> 41 LQR-tracked kinematic-bicycle states.

This is a re-implementation of NAVSIM v2.2's ``PDMSimulator`` (batch LQR tracker + batch kinematic
bicycle, itself a batch port of nuPlan's ``TwoStageController``) from ``spec/epdms_navsim.md`` §1-2.
Everything is in the **ego frame at t0** (rear axle origin, x forward, y left).

Pipeline (``simulate`` = ``reference_poses`` then ``simulate_poses``):

1. ``reference_poses``: the candidate's poses (B, N, 3) at ``interval`` s, the current pose (0, 0, 0)
   prepended at t = 0, are linearly resampled at t = 0, 0.1, ..., 4.0 s (41 poses). Query times past the
   last pose hold it; poses past 4 s are ignored. Headings are unwrapped along time, interpolated, and
   wrapped back to [-pi, pi) (nuPlan ``InterpolatedTrajectory`` / ``AngularInterpolator``).
2. Profile fits, once per candidate (nuPlan ``tracker_utils``): a velocity profile from the 40 reference
   displacements (regularised least squares with a 1e-4 acceleration penalty: see VELOCITY_PENALTY) and a curvature profile from the heading
   changes (curvature-rate penalty 1e-2, initial-curvature penalty 1e-10).
3. 40 steps of 0.1 s. At step i the tracker reads the simulated state s_i and reference pose i:
   - stopping controller when both the 1 s look-ahead reference speed and the current vx are <= 0.2 m/s:
     a = -0.5 (v - v_ref), steering rate 0;
   - otherwise the one-step longitudinal LQR (a = 10/11 (v_ref - v)) and the one-step lateral LQR over a
     10-step (1 s) horizon on [lateral error, heading error, steering angle];
   then the kinematic bicycle (``_bicycle_step``) propagates with both first-order command filters
   (0.2 s acceleration, 0.05 s steering), explicit Euler on the old speed and steering, and the 60 deg
   steering clip. There is no speed clamp: speeds can become negative, exactly as in NAVSIM.

Output states (B, 41, 11), columns = NAVSIM's ``StateIndex`` (see ``STATE_COLUMNS``); row 0 is the
initial state built from the logged ego status (pose origin, logged vx, vy, ax, ay, zero steering and yaw).

Linear algebra. NAVSIM solves both regularised fits with ``np.linalg.pinv(AᵀA + λRᵀR) @ Aᵀy``; NAVSIM
users report scores that change with the hardware/BLAS (the SVD-based pseudo-inverse of these
ill-scaled normal matrices is not reproducible across machines). Both normal matrices here are
symmetric positive definite (the curvature one thanks to its 1e-10 / 1e-2 diagonal), so we solve the
normal equations with ``np.linalg.solve`` (LU): the same minimiser, deterministic, and cheaper. Two
exact identities make the fits batched and cheap:
- velocity: the x and y rows of A share the direction (cos θ_k, sin θ_k), so AᵀA = FᵀF (cos² + sin² = 1)
  is one constant matrix for every candidate and Aᵀy = Fᵀ p with p_k the displacement projected on the
  heading; one ``solve`` with B right-hand sides;
- curvature: A = diag(v) F, so AᵀA[c, d] = w_c w_d Σ_{k >= max(c, d)} v_k², built by a gather; one batched
  ``solve`` over B.

Lateral LQR. nuPlan composes the 10 per-step Euler matrices (x_N = A x_0 + B u + g) and takes
u* = -BᵀQ(A x_0 + g) / (BᵀQB + R). With speeds v_k = v + k dt a linear in k, every entry of A, B and g
is a low-order polynomial in (v dt, a dt²) whose coefficients are sums over the step indices (and, for
g, the curvature window weighted by fixed index vectors). ``_lateral_command`` evaluates that closed
form; ``tests/test_sim.py`` checks it against the explicit matrix composition.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from navscore_ros.core.scene import SIM_DT, SIM_STEPS, SceneValidationError, validate_trajectories

STATE_COLUMNS = (
    "x", "y", "heading", "vx", "vy", "ax", "ay",
    "steering_angle", "steering_rate", "yaw_rate", "yaw_acceleration",
)
X, Y, HEADING, VX, VY, AX, AY, STEERING_ANGLE, STEERING_RATE, YAW_RATE, YAW_ACCELERATION = range(11)
N_STATE = len(STATE_COLUMNS)

HORIZON_S = 4.0  # scored horizon [s]
N_STEPS = SIM_STEPS - 1  # 40 simulation steps of SIM_DT

# Tracker (nuPlan lqr_tracker.yaml / PDM BatchLQRTracker defaults)
TRACKING_HORIZON = 10  # steps (1.0 s)
Q_LONGITUDINAL = 10.0
R_LONGITUDINAL = 1.0
Q_LATERAL = (1.0, 10.0, 0.0)  # lateral error, heading error, steering angle
R_LATERAL = 1.0
JERK_PENALTY = 1e-4  # weight of the velocity fit's regulariser (nuPlan's name)
# What that regulariser penalises (see _fit_constants). "navsim" (default): the accelerations themselves
# except the last two, whose difference is penalised instead; this is what NAVSIM computes (identified from,
# and reproducing, its simulated states on the golden cases). "jerk": first differences of all consecutive
# accelerations, the reading of spec §2.5; up to 5 cm off NAVSIM on braking plans. A named deviation.
VELOCITY_PENALTY = "navsim"
CURVATURE_RATE_PENALTY = 1e-2
INITIAL_CURVATURE_PENALTY = 1e-10
STOPPING_PROPORTIONAL_GAIN = 0.5
STOPPING_VELOCITY = 0.2  # m/s

# Kinematic bicycle (PDM BatchKinematicBicycleModel)
MAX_STEERING_ANGLE = np.pi / 3
ACCEL_TIME_CONSTANT = 0.2  # s
STEERING_TIME_CONSTANT = 0.05  # s


@dataclass(frozen=True)
class VehicleParameters:
    """Ego box and wheelbase [m]. Poses are rear-axle poses; the box centre is ``rear_axle_to_center`` ahead."""

    width: float
    front_length: float  # rear axle -> front bumper
    rear_length: float  # rear axle -> rear bumper
    wheel_base: float
    cog_position_from_rear_axle: float
    height: float

    @property
    def length(self) -> float:
        return self.front_length + self.rear_length

    @property
    def half_length(self) -> float:
        return self.length / 2.0

    @property
    def half_width(self) -> float:
        return self.width / 2.0

    @property
    def rear_axle_to_center(self) -> float:
        return self.half_length - self.rear_length


# nuPlan get_pacifica_parameters(): length 5.176, half_length 2.588, half_width 1.1485, rear_axle_to_center 1.461
PACIFICA = VehicleParameters(
    width=1.1485 * 2.0,
    front_length=4.049,
    rear_length=1.127,
    wheel_base=3.089,
    cog_position_from_rear_axle=1.67,
    height=1.777,
)


class SimulationInputError(SceneValidationError):
    """Bad simulator input; the message names the candidate index (a SceneValidationError, token '<sim>')."""

    def __init__(self, field_name: str, problem: str, token: str = "<sim>"):
        super().__init__(token, field_name, problem)


# ----------------------------------------------------------------------------------------------- footprint
def center_of(states: np.ndarray, vehicle: VehicleParameters = PACIFICA) -> np.ndarray:
    """Box centres (..., 2) of rear-axle states (..., >=3): rear axle + 1.461 m along the heading."""
    states = np.asarray(states, dtype=np.float64)
    heading = states[..., HEADING]
    d = vehicle.rear_axle_to_center
    return np.stack([states[..., X] + d * np.cos(heading), states[..., Y] + d * np.sin(heading)], axis=-1)


def footprint_corners(states: np.ndarray, vehicle: VehicleParameters = PACIFICA) -> np.ndarray:
    """Ego box corners (..., 4, 2) of rear-axle states (..., >=3), ring order FL, RL, RR, FR (NAVSIM's).

    The front bumper is the segment corner 0 -> corner 3 (FL -> FR).
    """
    states = np.asarray(states, dtype=np.float64)
    heading = states[..., HEADING]
    c, s = np.cos(heading), np.sin(heading)
    d = vehicle.rear_axle_to_center
    cx, cy = states[..., X] + d * c, states[..., Y] + d * s
    lx, ly = vehicle.half_length * c, vehicle.half_length * s  # along the heading
    wx, wy = -vehicle.half_width * s, vehicle.half_width * c  # to the left
    sign_long = np.array([1.0, -1.0, -1.0, 1.0])  # FL, RL, RR, FR
    sign_lat = np.array([1.0, 1.0, -1.0, -1.0])
    xs = cx[..., None] + sign_long * lx[..., None] + sign_lat * wx[..., None]
    ys = cy[..., None] + sign_long * ly[..., None] + sign_lat * wy[..., None]
    return np.stack([xs, ys], axis=-1)


# ------------------------------------------------------------------------------------------ input checks
def _check_pose_batch(poses, name: str, n_poses: int | None, token: str) -> np.ndarray:
    try:
        arr = np.asarray(poses, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise SimulationInputError(name, f"cannot be read as float64: {exc}", token) from None
    if arr.ndim == 2:
        arr = arr[None]
    want = "N" if n_poses is None else str(n_poses)
    if arr.ndim != 3 or arr.shape[-1] != 3 or (n_poses is not None and arr.shape[1] != n_poses) or arr.shape[1] < 1:
        raise SimulationInputError(name, f"shape {arr.shape}, expected (B, {want}, 3)", token)
    if arr.shape[0] == 0:
        raise SimulationInputError(name, "empty batch (B = 0)", token)
    finite = np.all(np.isfinite(arr), axis=(1, 2))
    if not finite.all():
        raise SimulationInputError(f"{name}[{int(np.argmin(finite))}]", "non-finite pose (NaN or inf)", token)
    return arr


def _check_vector(value, name: str, batch: int, token: str) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise SimulationInputError(name, f"cannot be read as float64: {exc}", token) from None
    if arr.shape == (2,):
        arr = np.broadcast_to(arr, (batch, 2))
    if arr.shape != (batch, 2):
        raise SimulationInputError(name, f"shape {arr.shape}, expected (2,) or ({batch}, 2)", token)
    finite = np.all(np.isfinite(arr), axis=1)
    if not finite.all():
        raise SimulationInputError(f"{name}[{int(np.argmin(finite))}]", "non-finite value", token)
    return arr


# ------------------------------------------------------------------------------------------- resampling
@lru_cache(maxsize=32)
def _resample_weights(n_poses: int, interval: float) -> tuple[np.ndarray, np.ndarray]:
    """Left knot index (41,) and fraction (41,) of the query times t = 0..4 s on knots 0, interval, ..., N*interval."""
    knots = interval * np.arange(n_poses + 1)
    query = np.clip(SIM_DT * np.arange(SIM_STEPS), 0.0, knots[-1])
    left = np.clip(np.searchsorted(knots, query, side="right") - 1, 0, n_poses - 1)
    frac = (query - knots[left]) / (knots[left + 1] - knots[left])
    left.setflags(write=False)
    frac.setflags(write=False)
    return left, frac


def reference_poses(trajectories: np.ndarray, interval: float = 0.5, *, token: str = "<sim>") -> np.ndarray:
    """NAVSIM's reference: prepend the current pose (0, 0, 0), resample linearly at 0.1 s -> (B, 41, 3).

    trajectories: (B, N, 3) ego-frame rear-axle poses at t = interval * (1..N) s ((N, 3) is one candidate).
    Past the last pose the last pose is held; past 4 s poses are ignored. Headings are unwrapped in time,
    interpolated and wrapped to [-pi, pi).
    """
    if not (np.isfinite(interval) and interval > 0):
        raise SimulationInputError("interval", f"must be a positive number of seconds, got {interval!r}", token)
    traj = _check_pose_batch(trajectories, "trajectories", None, token)
    b, n, _ = traj.shape
    knots = np.empty((b, n + 1, 3))
    knots[:, 0] = 0.0
    knots[:, 1:] = traj
    knots[:, :, HEADING] = np.unwrap(knots[:, :, HEADING], axis=1)
    left, frac = _resample_weights(n, float(interval))
    p0 = knots[:, left]
    out = p0 + frac[None, :, None] * (knots[:, left + 1] - p0)
    out[:, :, HEADING] = (out[:, :, HEADING] + np.pi) % (2.0 * np.pi) - np.pi
    return out


# ----------------------------------------------------------------------------------------- profile fits
@lru_cache(maxsize=8)
def _fit_constants(n_disp: int, dt: float, penalty: str = "navsim") -> dict:
    """Matrices shared by both profile fits for ``n_disp`` displacements (all read-only)."""
    # F[k, c]: contribution of unknown c (c = 0: initial value, c >= 1: rate c-1) to sample k.
    f = np.tril(np.full((n_disp, n_disp), dt * dt))  # rate c-1 acts on samples k >= c
    f[:, 0] = dt
    # Velocity normal matrix FᵀF + 1e-4 RᵀR, R with M - 2 rows over the M unknowns (v0 never penalised).
    # "navsim" (default): what NAVSIM computes, identified from its simulated states on the golden cases
    #   (reproduced to their 1e-6 rounding): rows e_1 .. e_{M-3} (the accelerations a_0 .. a_{M-4}
    #   themselves) and one last row e_{M-1} - e_{M-2} (the difference of the last two accelerations),
    #   i.e. penalty Σ_{j<=M-4} a_j² + (a_{M-2} - a_{M-3})².
    # "jerk": the spec's reading of §2.5, first differences of consecutive accelerations, Σ (a_{j+1} - a_j)²;
    #   it misses NAVSIM's states by up to 5 cm on braking plans. A named deviation, not the default.
    if penalty == "navsim":
        r = np.zeros((n_disp - 2, n_disp))
        r[np.arange(n_disp - 3), np.arange(1, n_disp - 2)] = 1.0
        r[-1, -2], r[-1, -1] = -1.0, 1.0
    elif penalty == "jerk":
        r = np.hstack([np.zeros((n_disp - 2, 1)), np.diff(np.eye(n_disp - 1), axis=0)])
    else:
        raise ValueError(f"unknown velocity penalty {penalty!r}: 'navsim' (measured) or 'jerk' (spec text)")
    velocity_normal = f.T @ f + JERK_PENALTY * (r.T @ r)
    weight = np.full(n_disp, dt * dt)
    weight[0] = dt
    idx = np.arange(n_disp)
    curvature_prior = np.full(n_disp, CURVATURE_RATE_PENALTY)
    curvature_prior[0] = INITIAL_CURVATURE_PENALTY
    out = {
        "F": f,
        "velocity_normal": velocity_normal,
        "outer_weight": np.outer(weight, weight),
        "max_index": np.maximum(idx[:, None], idx[None, :]),
        "curvature_prior": np.diag(curvature_prior),
    }
    for value in out.values():
        value.setflags(write=False)
    return out


def _reverse_cumsum(a: np.ndarray) -> np.ndarray:
    return np.cumsum(a[:, ::-1], axis=1)[:, ::-1]


def _profile_from_rates(initial: np.ndarray, rates: np.ndarray, dt: float) -> np.ndarray:
    """value_k = initial + dt * sum_{j<k} rate_j, k = 0..len(rates)."""
    out = np.empty((initial.shape[0], rates.shape[1] + 1))
    out[:, 0] = 0.0
    np.cumsum(rates * dt, axis=1, out=out[:, 1:])
    out += initial[:, None]
    return out


def fit_profiles(ref_poses: np.ndarray, dt: float = SIM_DT,
                 velocity_penalty: str = VELOCITY_PENALTY) -> tuple[np.ndarray, np.ndarray]:
    """Velocity and curvature profiles (B, M) of reference poses (B, M+1, 3) (nuPlan's tracker_utils fits).

    Velocity: unknowns v0, a_0..a_{M-2}; displacement_k ~ dt v_k (cos θ_k, sin θ_k), v_k = v0 + dt Σ_{j<k} a_j,
    penalty 1e-4 (Σ_{j<M-3} a_j² + (a_{M-2} - a_{M-3})²) (``velocity_penalty="navsim"``, what NAVSIM
    computes) or 1e-4 ||Δa||² (``"jerk"``, the spec's wording). Curvature: unknowns κ0, κ̇_0..κ̇_{M-2}; wrap(Δθ_k) ~ dt v_k κ_k, penalty
    1e-2 ||κ̇||² + 1e-10 κ0². Both solved with ``np.linalg.solve`` on the normal equations (see module doc).
    """
    m = ref_poses.shape[1] - 1
    const = _fit_constants(m, dt, velocity_penalty)
    f = const["F"]
    disp = np.diff(ref_poses[:, :, :2], axis=1)  # (B, M, 2)
    heading = ref_poses[:, :-1, HEADING]
    projected = disp[..., 0] * np.cos(heading) + disp[..., 1] * np.sin(heading)  # (B, M)
    vel_solution = np.linalg.solve(const["velocity_normal"], (projected @ f).T).T  # (B, M)
    velocity = _profile_from_rates(vel_solution[:, 0], vel_solution[:, 1:], dt)

    dtheta = np.diff(ref_poses[:, :, HEADING], axis=1)
    dtheta = (dtheta + np.pi) % (2.0 * np.pi) - np.pi
    tail_v2 = _reverse_cumsum(velocity * velocity)  # Σ_{k>=m} v_k²
    normal = const["outer_weight"] * tail_v2[:, const["max_index"]] + const["curvature_prior"]
    rhs = (velocity * dtheta) @ f  # Aᵀy with A = diag(v) F
    curv_solution = np.linalg.solve(normal, rhs[..., None])[..., 0]
    curvature = _profile_from_rates(curv_solution[:, 0], curv_solution[:, 1:], dt)
    return velocity, curvature


# ---------------------------------------------------------------------------------------- lateral LQR
@lru_cache(maxsize=4)
def _lateral_constants(horizon: int) -> dict:
    """Index sums of the closed-form lateral LQR over a ``horizon``-step window (see ``_lateral_command``)."""
    k = np.arange(horizon, dtype=np.float64)
    rows, cols = np.tril_indices(horizon, -1)  # all pairs j < k: row = k (later step), col = j
    kk, jj = rows.astype(float), cols.astype(float)
    # Weight vectors over the curvature window index j for the pair sums Σ_{j<k} f(k, j) κ_j.
    later_count = np.array([np.sum(k > j) for j in range(horizon)], dtype=float)
    later_sum = np.array([np.sum(k[k > j]) for j in range(horizon)], dtype=float)
    curvature_weights = np.stack([
        np.ones(horizon),  # Σ κ_j
        k,  # Σ j κ_j
        later_count,  # Σ_{j<k} κ_j           (α² term)
        later_sum + later_count * k,  # Σ_{j<k} (k + j) κ_j   (αβ term)
        later_sum * k,  # Σ_{j<k} k j κ_j       (β² term)
    ], axis=1)  # (horizon, 5)
    out = {
        "S1": float(k.sum()),
        "S2": float((k * k).sum()),
        "P00": float(len(kk)),
        "P01": float((kk + jj).sum()),
        "P11": float((kk * jj).sum()),
        "Q0": float(jj.sum()),
        "Q1": float((kk * jj + jj * jj).sum()),
        "Q2": float((kk * jj * jj).sum()),
        "curvature_weights": curvature_weights,
    }
    out["curvature_weights"].setflags(write=False)
    return out


def _curvature_features(curvature: np.ndarray, horizon: int = TRACKING_HORIZON) -> np.ndarray:
    """(B, M, 5) curvature-window sums for every tracker step i (window κ[min(i + k, M - 1)], k < horizon)."""
    m = curvature.shape[1]
    window = np.minimum(np.arange(m)[:, None] + np.arange(horizon)[None, :], m - 1)
    return curvature[:, window] @ _lateral_constants(horizon)["curvature_weights"]


def _lateral_command(lateral_error, heading_error, steering, velocity, accel, kappa,
                     dt: float = SIM_DT, horizon: int = TRACKING_HORIZON, wheel_base: float = PACIFICA.wheel_base):
    """Steering-rate command u* of nuPlan's one-step lateral LQR, in closed form.

    Per step k of the horizon (speed v_k = v + k dt a, w_k = v_k dt): e += w_k h; h += (w_k / L) δ - w_k κ_k;
    δ += dt u. Composed over the horizon: x_N = A x_0 + B u + g. With α = v dt and β = a dt², w_k = α + β k:
    - heading row: s_h = h0 + (δ0/L) Σ w_k - Σ w_k κ_k,    B_h = (dt/L) Σ k w_k
    - lateral row: s_e = e0 + h0 Σ w_k + (δ0/L) Σ_{j<k} w_k w_j - Σ_{j<k} w_k w_j κ_j,  B_e = (dt/L) Σ_{j<k} w_k w_j j
    u* = -(q_e B_e s_e + q_h B_h wrap(s_h)) / (q_e B_e² + q_h B_h² + r).  ``kappa`` is (B, 5) from
    ``_curvature_features``.
    """
    c = _lateral_constants(horizon)
    alpha = velocity * dt
    beta = accel * (dt * dt)
    ab = alpha * beta
    aa = alpha * alpha
    bb = beta * beta
    sum_w = horizon * alpha + c["S1"] * beta
    sum_kw = c["S1"] * alpha + c["S2"] * beta
    pair_ww = c["P00"] * aa + c["P01"] * ab + c["P11"] * bb
    pair_wwj = c["Q0"] * aa + c["Q1"] * ab + c["Q2"] * bb
    sum_wk = alpha * kappa[:, 0] + beta * kappa[:, 1]
    pair_wwk = aa * kappa[:, 2] + ab * kappa[:, 3] + bb * kappa[:, 4]
    inv_l = 1.0 / wheel_base
    s_h = heading_error + steering * inv_l * sum_w - sum_wk
    s_h = (s_h + np.pi) % (2.0 * np.pi) - np.pi
    s_e = lateral_error + heading_error * sum_w + steering * inv_l * pair_ww - pair_wwk
    b_h = (dt * inv_l) * sum_kw
    b_e = (dt * inv_l) * pair_wwj
    q_e, q_h, _ = Q_LATERAL
    return -(q_e * b_e * s_e + q_h * b_h * s_h) / (q_e * b_e * b_e + q_h * b_h * b_h + R_LATERAL)


# ------------------------------------------------------------------------------------------ simulation
def simulate_poses(ref_poses: np.ndarray, velocity, acceleration, *, token: str = "<sim>",
                   vehicle: VehicleParameters = PACIFICA, velocity_penalty: str = VELOCITY_PENALTY) -> np.ndarray:
    """Track 41 reference poses (B, 41, 3) at 0.1 s from the logged ego state -> states (B, 41, 11).

    velocity, acceleration: the ego's logged (vx, vy), (ax, ay) at t0 in its own frame, (2,) or (B, 2).
    The initial pose is the ego-frame origin (NAVSIM starts every proposal at the logged ego state); the
    reference pose 0 is only the tracking target of the first step. Rows are independent.
    """
    ref = _check_pose_batch(ref_poses, "ref_poses", SIM_STEPS, token)
    b = ref.shape[0]
    vel0 = _check_vector(velocity, "velocity", b, token)
    acc0 = _check_vector(acceleration, "acceleration", b, token)
    dt = SIM_DT
    wheel_base = vehicle.wheel_base
    inv_l = 1.0 / wheel_base

    v_profile, k_profile = fit_profiles(ref, dt, velocity_penalty)  # (B, 40) each
    m = v_profile.shape[1]
    v_ref_all = v_profile[:, np.minimum(np.arange(m) + TRACKING_HORIZON, m - 1)]  # (B, 40)
    kappa_all = _curvature_features(k_profile)  # (B, 40, 5)
    ref_x, ref_y, ref_h = ref[:, :, X], ref[:, :, Y], ref[:, :, HEADING]
    ref_sin, ref_cos = np.sin(ref_h), np.cos(ref_h)

    lon_gain = Q_LONGITUDINAL * (TRACKING_HORIZON * dt) / (Q_LONGITUDINAL * (TRACKING_HORIZON * dt) ** 2 + R_LONGITUDINAL)
    accel_blend = dt / (dt + ACCEL_TIME_CONSTANT)
    steer_blend = dt / (dt + STEERING_TIME_CONSTANT)
    two_pi = 2.0 * np.pi

    x = np.zeros(b)
    y = np.zeros(b)
    h = np.zeros(b)
    v = vel0[:, 0].copy()
    a = acc0[:, 0].copy()
    delta = np.zeros(b)
    omega = np.zeros(b)
    cols = {name: [] for name in ("x", "y", "h", "v", "a", "delta", "rate", "omega", "alpha")}

    for i in range(N_STEPS):
        # --- tracker (command from state i and reference i)
        v_ref = v_ref_all[:, i]
        dx = x - ref_x[:, i]
        dy = y - ref_y[:, i]
        lateral_error = dy * ref_cos[:, i] - dx * ref_sin[:, i]
        heading_error = (h - ref_h[:, i] + np.pi) % two_pi - np.pi
        stop = (v_ref <= STOPPING_VELOCITY) & (v <= STOPPING_VELOCITY)
        a_lqr = lon_gain * (v_ref - v)
        rate_cmd = _lateral_command(lateral_error, heading_error, delta, v, a_lqr, kappa_all[:, i],
                                    dt, TRACKING_HORIZON, wheel_base)
        if stop.any():
            a_cmd = np.where(stop, -STOPPING_PROPORTIONAL_GAIN * (v - v_ref), a_lqr)
            rate_cmd = np.where(stop, 0.0, rate_cmd)
        else:
            a_cmd = a_lqr
        # --- kinematic bicycle (state i -> i + 1)
        a = a + accel_blend * (a_cmd - a)
        ideal_delta = delta + dt * rate_cmd
        filtered_delta = delta + steer_blend * (ideal_delta - delta)
        rate = (filtered_delta - delta) / dt
        vdt = v * dt
        x = x + vdt * np.cos(h)
        y = y + vdt * np.sin(h)
        h = (h + vdt * np.tan(delta) * inv_l + np.pi) % two_pi - np.pi
        v = v + a * dt
        delta = np.clip(delta + rate * dt, -MAX_STEERING_ANGLE, MAX_STEERING_ANGLE)
        omega_new = v * np.tan(delta) * inv_l
        alpha = (omega_new - omega) / dt
        omega = omega_new
        for name, value in (("x", x), ("y", y), ("h", h), ("v", v), ("a", a), ("delta", delta),
                            ("rate", rate), ("omega", omega), ("alpha", alpha)):
            cols[name].append(value)

    states = np.zeros((b, SIM_STEPS, N_STATE))
    states[:, 0, VX:VY + 1] = vel0
    states[:, 0, AX:AY + 1] = acc0
    for name, col in (("x", X), ("y", Y), ("h", HEADING), ("v", VX), ("a", AX), ("delta", STEERING_ANGLE),
                      ("rate", STEERING_RATE), ("omega", YAW_RATE), ("alpha", YAW_ACCELERATION)):
        states[:, 1:, col] = np.stack(cols[name], axis=1)
    return states


def simulate(trajectories: np.ndarray, velocity, acceleration, interval: float = 0.5, *,
             token: str = "<sim>", vehicle: VehicleParameters = PACIFICA,
             velocity_penalty: str = VELOCITY_PENALTY) -> np.ndarray:
    """NAVSIM's simulation of a pool: trajectories (B, 8, 3) at ``interval`` s -> states (B, 41, 11).

    Validated with ``scene.validate_trajectories`` (errors name the scene ``token`` and candidate index).
    """
    trajs = validate_trajectories(token, trajectories)
    if len(trajs) == 0:
        raise SimulationInputError("trajectories", "empty batch (B = 0)", token)
    return simulate_poses(reference_poses(trajs, interval, token=token), velocity, acceleration,
                          token=token, vehicle=vehicle, velocity_penalty=velocity_penalty)


# ------------------------------------------------------------------------------------------- benchmark
def random_trajectories(n: int, seed: int = 0, speed: float = 10.0) -> np.ndarray:
    """Deterministic plausible pools (n, 8, 3): random speeds, curvatures and accelerations."""
    rng = np.random.default_rng(seed)
    t = 0.5 * np.arange(1, 9)
    v0 = speed * rng.uniform(0.3, 1.5, (n, 1))
    acc = rng.uniform(-3.0, 2.0, (n, 1))
    kappa = rng.uniform(-0.05, 0.05, (n, 1))
    s = np.maximum(v0 * t + 0.5 * acc * t**2, 0.0)
    heading = kappa * s
    # integrate a constant-curvature arc
    safe = np.where(np.abs(kappa) < 1e-9, 1e-9, kappa)
    x = np.sin(heading) / safe
    y = (1.0 - np.cos(heading)) / safe
    return np.stack([x, y, heading], axis=-1)


def bench_simulate(n_candidates: int = 28, repeats: int = 200, seed: int = 0) -> dict:
    """Time ``simulate`` on a pool of ``n_candidates`` (one core); returns ms per call and sims/s."""
    trajs = random_trajectories(n_candidates, seed)
    vel, acc = np.array([10.0, 0.0]), np.array([0.5, 0.0])
    simulate(trajs, vel, acc)  # warm caches
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        simulate(trajs, vel, acc)
        times.append(time.perf_counter() - start)
    median = float(np.median(times))
    return {
        "n_candidates": n_candidates,
        "repeats": repeats,
        "ms_per_pool_median": median * 1e3,
        "ms_per_pool_min": float(np.min(times)) * 1e3,
        "sims_per_s": n_candidates / median,
    }
