"""NAVSIM's ego simulator, batched over candidates: poses -> 41 LQR-tracked kinematic-bicycle states.

A re-implementation of NAVSIM v2.2's ``PDMSimulator`` (batch LQR tracker + batch kinematic bicycle, a
batch port of nuPlan's ``TwoStageController``) from ``spec/epdms_navsim.md`` §1-2. Everything is in
the **ego frame at t0** (rear axle origin, x forward, y left). It reproduces NAVSIM's own simulated
states on every golden case to 1e-6 (the rounding of those files; ``tests/core/test_sim.py``).

Pipeline (``simulate`` = ``reference_poses`` then ``simulate_poses``):

1. ``reference_poses``: the candidate's poses (B, N, 3) at ``interval`` s, the current pose (0, 0, 0)
   prepended at t = 0, linearly resampled at t = 0, 0.1, ..., 4.0 s (41 poses). Query times past the
   last pose hold it; poses past 4 s are ignored. Headings are unwrapped along time, interpolated and
   wrapped back to [-pi, pi) (nuPlan ``InterpolatedTrajectory`` / ``AngularInterpolator``).
2. Profile fits, once per candidate (``fit_profiles``, nuPlan's tracker utils): a velocity profile from
   the 40 reference displacements (regularised least squares, weight 1e-4; what is penalised is a
   NAVSIM quirk, see ``VELOCITY_PENALTY``) and a curvature profile from the heading changes
   (curvature-rate penalty 1e-2, initial-curvature penalty 1e-10).
3. 40 steps of 0.1 s. At step i the tracker reads the simulated state s_i and reference pose i:
   - the stopping controller when both the 1 s look-ahead reference speed and the current vx are
     <= 0.2 m/s: a = -0.5 (v - v_ref), steering rate 0;
   - otherwise the one-step longitudinal LQR (a = 10/11 (v_ref - v)) and the one-step lateral LQR over a
     10-step (1 s) horizon on [lateral error, heading error, steering angle];
   then the kinematic bicycle propagates with both first-order command filters (0.2 s acceleration,
   0.05 s steering), explicit Euler on the old speed and steering, and the 60 deg steering clip. There
   is no speed clamp: speeds can become negative, exactly as in NAVSIM.

Output states (B, 41, 11), columns = NAVSIM's ``StateIndex`` (see ``STATE_COLUMNS``); row 0 is the
initial state built from the logged ego status (pose origin, logged vx, vy, ax, ay, zero steering and
yaw). Rows never interact: simulating a candidate alone or in any batch gives the same states.

Linear algebra. NAVSIM solves both regularised fits with ``np.linalg.pinv(AᵀA + λRᵀR) @ Aᵀy``, and its
users report scores that change with the hardware (an SVD-based pseudo-inverse goes through
LAPACK/BLAS paths that differ between machines). Both normal matrices are symmetric positive definite
(the curvature one thanks to its 1e-10 / 1e-2 diagonal), so the normal equations are solved exactly
(LU / a tridiagonal elimination) instead: the same minimiser, deterministic and cheaper. Two exact
identities batch the fits:
- velocity: the x and y rows of A share the direction (cos θ_k, sin θ_k), so AᵀA = FᵀF (cos² + sin² = 1)
  is one constant matrix for every candidate and Aᵀy = Fᵀ p with p_k the displacement projected on the
  heading: its LU factors are computed once (``_fit_constants``) and solve all B right-hand sides;
- curvature: A = diag(v) F, so AᵀA[c, d] = w_c w_d Σ_{k >= max(c, d)} v_k²: a matrix of the form
  W U Δ Uᵀ W + P (U upper-triangular ones) that a change of variables turns into a diagonally dominant
  tridiagonal system, solved for all B rows at once by the Thomas algorithm (``_solve_curvature_normal``).

Lateral LQR. nuPlan composes the 10 per-step Euler matrices (x_N = A x_0 + B u + g) and takes
u* = -BᵀQ(A x_0 + g) / (BᵀQB + R). With speeds v_k = v + k dt a linear in k, every entry of A, B and g is
a polynomial in the current speed whose coefficients depend only on the reference; they are computed
for all 40 steps before the loop (``_lateral_polynomials``) and evaluated at the simulated speed in it.
``tests/core/test_sim.py`` checks the whole simulator against a plain step-by-step implementation with
explicit matrices (1e-9).

Two backends (``backend=``, ``core.backend``): ``"numba"`` (default) runs the element-wise steps of the
resampling and the fits and the whole step loop as ``core.kernels`` kernels (one call per step, cos /
sin / tan of the state from numpy between two steps), ``"numpy"`` is the batched numpy baseline; the
matmuls and the LU solve are the same numpy / scipy calls in both, and the states are the same bits.

Speed: ``navscore bench labeling`` (its simulator lines: the pool size and pools of 20, both backends).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import scipy.linalg

from navscore_ros.core.backend import DEFAULT_BACKEND, Backend, check_backend, kernels
from navscore_ros.core.geometry import box_corners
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
    return box_corners(states[..., X] + d * c, states[..., Y] + d * s, c, s, vehicle.half_length, vehicle.half_width)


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


def reference_poses(trajectories: np.ndarray, interval: float = 0.5, *, token: str = "<sim>",
                    backend: Backend = DEFAULT_BACKEND) -> np.ndarray:
    """NAVSIM's reference: prepend the current pose (0, 0, 0), resample linearly at 0.1 s -> (B, 41, 3).

    trajectories: (B, N, 3) ego-frame rear-axle poses at t = interval * (1..N) s ((N, 3) is one candidate).
    Past the last pose the last pose is held; past 4 s poses are ignored. Headings are unwrapped in time,
    interpolated and wrapped to [-pi, pi). backend: "numba" (``kernels.unwrap_resample``) or "numpy".
    """
    if not (np.isfinite(interval) and interval > 0):
        raise SimulationInputError("interval", f"must be a positive number of seconds, got {interval!r}", token)
    return _reference_poses_unchecked(_check_pose_batch(trajectories, "trajectories", None, token), float(interval),
                                      backend)


def _reference_poses_unchecked(traj: np.ndarray, interval: float, backend: str = DEFAULT_BACKEND) -> np.ndarray:
    if check_backend(backend) == "numba":
        left, frac = _resample_weights(traj.shape[1], interval)
        out = np.empty((traj.shape[0], len(left), 3))
        kernels().unwrap_resample(np.ascontiguousarray(traj), left, frac, 2.0 * np.pi, np.pi, out)
        return out
    b, n, _ = traj.shape
    knots = np.empty((b, n + 1, 3))
    knots[:, 0] = 0.0
    knots[:, 1:] = traj
    knots[:, :, HEADING] = np.unwrap(knots[:, :, HEADING], axis=1)
    left, frac = _resample_weights(n, interval)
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
    curvature_prior = np.full(n_disp, CURVATURE_RATE_PENALTY)
    curvature_prior[0] = INITIAL_CURVATURE_PENALTY
    lu, pivots = scipy.linalg.lu_factor(velocity_normal)  # the constant velocity matrix, factorised once
    out = {
        "F": f,
        "velocity_normal": velocity_normal,
        "velocity_lu": (lu, pivots),
        "weight": weight,
        "outer_weight": np.outer(weight, weight),
        "curvature_prior": np.diag(curvature_prior),
        "curvature_prior_diagonal": curvature_prior,
    }
    for value in (lu, pivots, *(v for k, v in out.items() if k != "velocity_lu")):
        value.setflags(write=False)
    return out


def _solve_curvature_normal(tail_v2: np.ndarray, rhs: np.ndarray, weight: np.ndarray,
                            prior: np.ndarray) -> np.ndarray:
    """Solve the curvature normal equations (W K W + P) x = rhs for every row (B, M), in O(M).

    K[c, d] = T[max(c, d)] with T = ``tail_v2`` (a reverse cumulative sum of v², non-increasing),
    W = diag(weight), P = diag(prior). K = U Δ Uᵀ with U the upper-triangular matrix of ones and
    Δ = diag(δ), δ_m = T_m - T_{m+1} >= 0 (T_M = 0). Substituting y = W x and z = Uᵀ y (z_m = Σ_{c<=m} y_c)
    and multiplying by U⁻¹ (a difference operator) turns the dense system into the symmetric tridiagonal
        (Δ + U⁻¹ D U⁻ᵀ) z = U⁻¹ (rhs / w),   D = diag(p / w²),
    with diagonal δ_c + D_c + D_{c+1} (D_M = 0) and off-diagonal -D_{c+1}. It is diagonally dominant
    (strictly in row 0, where D_0 > 0), so the Thomas algorithm needs no pivoting and is stable: the
    same minimiser as a dense LU solve (``tests/core/test_sim.py`` checks the explicit least squares and
    NAVSIM's states), at 2 x 40 vectorised substitution steps instead of B dense 40 x 40 solves.
    """
    m = tail_v2.shape[1]
    d = prior / (weight * weight)  # D
    tail = tail_v2.T  # (M, B), time-major rows for the substitution loops
    diag = tail + d[:, None]
    diag[:-1] += d[1:, None] - tail[1:]  # δ_c + D_c + D_{c+1}
    scaled = (rhs / weight).T
    g = scaled.copy()
    g[:-1] -= scaled[1:]  # U⁻¹ (rhs / w)
    off = -d[1:]  # off[c]: entry (c, c + 1) = (c + 1, c)
    c_prime = np.empty((m - 1, tail.shape[1]))
    z = np.empty_like(diag)
    inv = 1.0 / diag[0]
    z[0] = g[0] * inv
    for i in range(1, m):  # forward elimination
        c_prime[i - 1] = off[i - 1] * inv
        inv = 1.0 / (diag[i] - off[i - 1] * c_prime[i - 1])
        z[i] = (g[i] - off[i - 1] * z[i - 1]) * inv
    for i in range(m - 2, -1, -1):  # back substitution
        z[i] -= c_prime[i] * z[i + 1]
    y = z.copy()
    y[1:] -= z[:-1]  # y = U⁻ᵀ z
    return (y / weight[:, None]).T


def _reverse_cumsum(a: np.ndarray) -> np.ndarray:
    return np.cumsum(a[:, ::-1], axis=1)[:, ::-1]


def _profile_from_rates(initial: np.ndarray, rates: np.ndarray, dt: float) -> np.ndarray:
    """value_k = initial + dt * sum_{j<k} rate_j, k = 0..len(rates)."""
    out = np.empty((initial.shape[0], rates.shape[1] + 1))
    out[:, 0] = 0.0
    np.cumsum(rates * dt, axis=1, out=out[:, 1:])
    out += initial[:, None]
    return out


def fit_profiles(ref_poses: np.ndarray, dt: float = SIM_DT, velocity_penalty: str = VELOCITY_PENALTY,
                 backend: Backend = DEFAULT_BACKEND) -> tuple[np.ndarray, np.ndarray]:
    """Velocity and curvature profiles (B, M) of reference poses (B, M+1, 3) (nuPlan's tracker_utils fits).

    Velocity: unknowns v0, a_0..a_{M-2}; displacement_k ~ dt v_k (cos θ_k, sin θ_k), v_k = v0 + dt Σ_{j<k} a_j,
    penalty 1e-4 (Σ_{j<M-3} a_j² + (a_{M-2} - a_{M-3})²) (``velocity_penalty="navsim"``, what NAVSIM
    computes) or 1e-4 ||Δa||² (``"jerk"``, the spec's wording). Curvature: unknowns κ0, κ̇_0..κ̇_{M-2}; wrap(Δθ_k) ~ dt v_k κ_k, penalty
    1e-2 ||κ̇||² + 1e-10 κ0². Both solved exactly on the normal equations (see module doc): the velocity one
    with the constant matrix's LU factors, the curvature one as a tridiagonal system (``_solve_curvature_normal``).
    backend "numba": the same matmuls and LU solve, the element-wise steps as kernels (the same bits).
    """
    m = ref_poses.shape[1] - 1
    const = _fit_constants(m, dt, velocity_penalty)
    f = const["F"]
    if check_backend(backend) == "numba":
        return _fit_profiles_numba(ref_poses, dt, const)
    disp = np.diff(ref_poses[:, :, :2], axis=1)  # (B, M, 2)
    heading = ref_poses[:, :-1, HEADING]
    projected = disp[..., 0] * np.cos(heading) + disp[..., 1] * np.sin(heading)  # (B, M)
    vel_solution = scipy.linalg.lu_solve(const["velocity_lu"], (projected @ f).T).T  # (B, M)
    velocity = _profile_from_rates(vel_solution[:, 0], vel_solution[:, 1:], dt)

    dtheta = np.diff(ref_poses[:, :, HEADING], axis=1)
    dtheta = (dtheta + np.pi) % (2.0 * np.pi) - np.pi
    # AᵀA[c, d] = w_c w_d T[max(c, d)] with T_m = Σ_{k>=m} v_k². T is non-increasing (a reverse cumulative
    # sum of squares, also in floating point), so T[max(c, d)] = min(T_c, T_d): one broadcast, no gather.
    tail_v2 = _reverse_cumsum(velocity * velocity)
    rhs = (velocity * dtheta) @ f  # Aᵀy with A = diag(v) F
    curv_solution = _solve_curvature_normal(tail_v2, rhs, const["weight"], const["curvature_prior_diagonal"])
    curvature = _profile_from_rates(curv_solution[:, 0], curv_solution[:, 1:], dt)
    return velocity, curvature


def _fit_profiles_numba(ref_poses: np.ndarray, dt: float, const: dict) -> tuple[np.ndarray, np.ndarray]:
    """:func:`fit_profiles` with kernels for the element-wise steps (``kernels.fit_inputs``,
    ``profile_from_rates``, ``curvature_system``, ``solve_curvature_normal``); cos / sin of the headings,
    both matmuls and the LU solve are the baseline's numpy / scipy calls on the same operands."""
    k = kernels()
    b, m = ref_poses.shape[0], ref_poses.shape[1] - 1
    f = const["F"]
    heading = ref_poses[:, :-1, HEADING]
    projected, dtheta = np.empty((b, m)), np.empty((b, m))
    k.fit_inputs(ref_poses, np.cos(heading), np.sin(heading), 2.0 * np.pi, np.pi, projected, dtheta)
    vel_solution = scipy.linalg.lu_solve(const["velocity_lu"], (projected @ f).T).T  # (B, M)
    velocity = np.empty((b, m))
    k.profile_from_rates(np.ascontiguousarray(vel_solution), dt, velocity)
    tail_v2, weighted = np.empty((b, m)), np.empty((b, m))
    k.curvature_system(velocity, dtheta, tail_v2, weighted)
    rhs = weighted @ f
    weight, prior = const["weight"], const["curvature_prior_diagonal"]
    curv_solution = np.empty((b, m))
    k.solve_curvature_normal(tail_v2, rhs, weight, prior / (weight * weight), curv_solution)
    curvature = np.empty((b, m))
    k.profile_from_rates(curv_solution, dt, curvature)
    return velocity, curvature


# ---------------------------------------------------------------------------------------- lateral LQR
@lru_cache(maxsize=4)
def _lateral_constants(horizon: int) -> dict:
    """Index sums of the closed-form lateral LQR over a ``horizon``-step window (see ``_lateral_polynomials``)."""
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


def _quadratic_in_v(p, q, r, a1: float, b0: np.ndarray, b1: float):
    """Coefficients (c2, c1, c0) in v of p α² + q αβ + r β², with α = a1 v and β = b0 + b1 v."""
    c2 = p * (a1 * a1) + q * (a1 * b1) + r * (b1 * b1)
    c1 = q * a1 * b0 + r * (2.0 * b1) * b0
    c0 = r * b0 * b0
    return c2, c1, c0


def _lateral_polynomials(v_ref: np.ndarray, kappa: np.ndarray, dt: float, horizon: int, wheel_base: float,
                         lon_gain: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-step coefficients (3 x (M, 8, B): v², v, 1) of the lateral LQR terms as polynomials in the speed v.

    nuPlan's lateral LQR composes, over the horizon k = 0..9 with speeds v_k = v + k dt a, the Euler steps
    e += w_k h;  h += (w_k / L) δ - w_k κ_k;  δ += dt u   (w_k = v_k dt)
    into x_N = A x_0 + B u + g and takes u* = -BᵀQ(A x_0 + g) / (BᵀQB + R) (heading entry wrapped).
    With α = v dt and β = a dt², w_k = α + β k, so every entry is a sum over step indices:
    - heading row: s_h = h0 + (δ0 / L) Σ w_k - Σ w_k κ_k,                       B_h = (dt / L) Σ k w_k
    - lateral row: s_e = e0 + h0 Σ w_k + (δ0 / L) Σ_{j<k} w_k w_j - Σ_{j<k} w_k w_j κ_j,  B_e = (dt / L) Σ_{j<k} w_k w_j j
    The acceleration is the longitudinal LQR command a = g (v_ref - v), so β = dt² g v_ref - dt² g v and each
    term is a polynomial of degree <= 2 in the current speed v whose coefficients depend only on the
    reference (v_ref and the curvature window): they are computed here for all steps at once, and the loop
    evaluates them (Horner) at the simulated speed. Rows: 0 Σw/L, 1 Σw, 2 Σ_{j<k}w_k w_j / L, 3 Σ w κ,
    4 Σ_{j<k} w_k w_j κ_j, 5 B_h, 6 q_h B_h, 7 B_e.
    """
    c = _lateral_constants(horizon)
    a1 = dt
    b1 = -dt * dt * lon_gain
    b0 = dt * dt * lon_gain * v_ref  # (M, B)
    zeros = np.zeros_like(b0)
    k0, k1, kc0, kc1, kc2 = (kappa[..., j] for j in range(5))  # (M, B) each
    sum_w = (zeros + (horizon * a1 + c["S1"] * b1), c["S1"] * b0)
    sum_kw = (zeros + (c["S1"] * a1 + c["S2"] * b1), c["S2"] * b0)
    pair_ww = _quadratic_in_v(c["P00"], c["P01"], c["P11"], a1, b0, b1)
    pair_wwj = _quadratic_in_v(c["Q0"], c["Q1"], c["Q2"], a1, b0, b1)
    sum_wk = (k0 * a1 + k1 * b1, k1 * b0)
    pair_wwk = _quadratic_in_v(kc0, kc1, kc2, a1, b0, b1)
    inv_l = 1.0 / wheel_base
    q_h = Q_LATERAL[1]
    linear = [  # (c1, c0) of the linear rows, (c2, c1, c0) of the quadratic ones, scaled
        (0, sum_w, inv_l), (0, sum_w, 1.0), (1, pair_ww, inv_l), (0, sum_wk, 1.0), (1, pair_wwk, 1.0),
        (0, sum_kw, dt * inv_l), (0, sum_kw, q_h * dt * inv_l), (1, pair_wwj, dt * inv_l),
    ]
    m, b = b0.shape
    c2 = np.zeros((m, len(linear), b))
    c1 = np.zeros((m, len(linear), b))
    c0 = np.zeros((m, len(linear), b))
    for row, (quadratic, coeffs, scale) in enumerate(linear):
        if quadratic:
            c2[:, row], c1[:, row], c0[:, row] = (scale * coeffs[0], scale * coeffs[1], scale * coeffs[2])
        else:
            c1[:, row], c0[:, row] = scale * coeffs[0], scale * coeffs[1]
    return c2, c1, c0


# ------------------------------------------------------------------------------------------ simulation
def _longitudinal_gain(dt: float) -> float:
    """The one-step longitudinal LQR gain g of a = g (v_ref - v)."""
    lon_b = TRACKING_HORIZON * dt
    return Q_LONGITUDINAL * lon_b / (Q_LONGITUDINAL * lon_b * lon_b + R_LONGITUDINAL)


@dataclass(frozen=True)
class _TrackingTargets:
    """What the tracker reads at each step, from the profile fits (both backends): v_ref (40, B) the
    1 s look-ahead reference speed, kappa (40, B, 5) the curvature-window sums, the reference poses
    ref_x, ref_y (41, B), ref_h_shifted (heading - pi), ref_sin, ref_cos (41, B)."""

    v_ref: np.ndarray
    kappa: np.ndarray
    ref_x: np.ndarray
    ref_y: np.ndarray
    ref_h_shifted: np.ndarray
    ref_sin: np.ndarray
    ref_cos: np.ndarray


def _tracking_targets(ref: np.ndarray, dt: float, velocity_penalty: str, backend: str) -> _TrackingTargets:
    v_profile, k_profile = fit_profiles(ref, dt, velocity_penalty, backend)  # (B, 40) each
    m = v_profile.shape[1]
    v_ref = np.ascontiguousarray(v_profile[:, np.minimum(np.arange(m) + TRACKING_HORIZON, m - 1)].T)  # (40, B)
    kappa = _curvature_features(k_profile).transpose(1, 0, 2)  # (40, B, 5)
    ref_t = np.ascontiguousarray(ref.transpose(1, 2, 0))  # (41, 3, B)
    return _TrackingTargets(v_ref, kappa, ref_t[:, X], ref_t[:, Y], ref_t[:, HEADING] - np.pi,
                            np.sin(ref_t[:, HEADING]), np.cos(ref_t[:, HEADING]))


def _simulate_unchecked(ref: np.ndarray, vel0: np.ndarray, acc0: np.ndarray, vehicle: VehicleParameters,
                        velocity_penalty: str, backend: str = DEFAULT_BACKEND) -> np.ndarray:
    """The simulation on checked inputs: ref (B, 41, 3), vel0 and acc0 (B, 2)."""
    if check_backend(backend) == "numba":
        return _simulate_numba(ref, vel0, acc0, vehicle, velocity_penalty)
    return _simulate_numpy(ref, vel0, acc0, vehicle, velocity_penalty)


def _simulate_numpy(ref: np.ndarray, vel0: np.ndarray, acc0: np.ndarray, vehicle: VehicleParameters,
                    velocity_penalty: str) -> np.ndarray:
    """The baseline: the 40-step loop in numpy over the batch (each step ~30 array operations)."""
    b = ref.shape[0]
    dt = SIM_DT
    inv_l = 1.0 / vehicle.wheel_base
    lon_gain = _longitudinal_gain(dt)
    accel_blend = dt / (dt + ACCEL_TIME_CONSTANT)
    steer_blend = dt / (dt + STEERING_TIME_CONSTANT)
    two_pi = 2.0 * np.pi

    targets = _tracking_targets(ref, dt, velocity_penalty, "numpy")
    v_ref, kappa = targets.v_ref, targets.kappa
    m = v_ref.shape[0]
    poly2, poly1, poly0 = _lateral_polynomials(v_ref, kappa, dt, TRACKING_HORIZON, vehicle.wheel_base, lon_gain)
    # Fold constants into the per-step coefficient rows so that the loop only multiplies arrays:
    # row 3 carries -pi (the wrap shift of s_h), rows 5-7 are as documented, row 8 is the LQR's R.
    poly0[:, 3] -= np.pi
    poly2 = np.concatenate([poly2, np.zeros((m, 1, b))], axis=1)
    poly1 = np.concatenate([poly1, np.zeros((m, 1, b))], axis=1)
    poly0 = np.concatenate([poly0, np.full((m, 1, b), R_LATERAL)], axis=1)
    if Q_LATERAL[0] != 1.0:
        poly2[:, 7] *= Q_LATERAL[0] ** 0.5
        poly1[:, 7] *= Q_LATERAL[0] ** 0.5
        poly0[:, 7] *= Q_LATERAL[0] ** 0.5
    ref_x, ref_y, ref_h_shifted = targets.ref_x, targets.ref_y, targets.ref_h_shifted
    ref_sin, ref_cos = targets.ref_sin, targets.ref_cos
    slow_ref = v_ref <= STOPPING_VELOCITY
    any_slow_ref = slow_ref.any(axis=1).tolist()
    gain_v_ref = lon_gain * v_ref
    full = lambda value: np.full(b, value)  # noqa: E731  (array-array ufuncs are cheaper than array-scalar)
    lon_gain_b, blend_b, dt_b, dt_over_l_b, inv_l_b, inv_dt_b = (
        full(lon_gain), full(accel_blend), full(dt), full(dt * inv_l), full(inv_l), full(1.0 / dt))
    neg_rate_gain_b = full(-steer_blend)  # (δ + sb (δ + dt u - δ) - δ) / dt = sb u: the filtered steering rate
    max_steer, min_steer = full(MAX_STEERING_ANGLE), full(-MAX_STEERING_ANGLE)

    out = np.zeros((SIM_STEPS, N_STATE, b))  # time-major buffer; every step writes into its rows
    out[0, VX], out[0, VY] = vel0[:, 0], vel0[:, 1]
    out[0, AX], out[0, AY] = acc0[:, 0], acc0[:, 1]
    # The heading is integrated unwrapped (it only enters through cos, sin and wrapped differences) and
    # wrapped once at the end: equal to NAVSIM's per-step wrap up to rounding (~1e-15 rad).
    x, y, h, v, a, delta, omega = (out[0, c] for c in (X, Y, HEADING, VX, AX, STEERING_ANGLE, YAW_RATE))
    for i in range(N_STEPS):
        nxt = out[i + 1]
        # --- tracker: command from state i and reference pose i
        dx = x - ref_x[i]
        dy = y - ref_y[i]
        lateral_error = dy * ref_cos[i] - dx * ref_sin[i]
        heading_error = (h - ref_h_shifted[i]) % two_pi - np.pi
        a_cmd = gain_v_ref[i] - lon_gain_b * v
        q = (poly2[i] * v + poly1[i]) * v + poly0[i]  # (9, B) lateral LQR terms at the current speed
        s_h = (heading_error + delta * q[0] - q[3]) % two_pi - np.pi
        s_e = lateral_error + heading_error * q[1] + delta * q[2] - q[4]
        gain = (q[7] * s_e + q[6] * s_h) / (q[7] * q[7] + q[6] * q[5] + q[8])  # = -u*
        if any_slow_ref[i]:
            stop = slow_ref[i] & (v <= STOPPING_VELOCITY)
            if stop.any():
                a_cmd = np.where(stop, -STOPPING_PROPORTIONAL_GAIN * (v - v_ref[i]), a_cmd)
                gain = np.where(stop, 0.0, gain)
        # --- kinematic bicycle: state i -> i + 1 (pose from the old speed and steering)
        a_new = np.add(a, blend_b * (a_cmd - a), out=nxt[AX])
        rate = np.multiply(neg_rate_gain_b, gain, out=nxt[STEERING_RATE])
        vdt = v * dt_b
        x = np.add(x, vdt * np.cos(h), out=nxt[X])
        y = np.add(y, vdt * np.sin(h), out=nxt[Y])
        h = np.add(h, v * dt_over_l_b * np.tan(delta), out=nxt[HEADING])
        v = np.add(v, a_new * dt_b, out=nxt[VX])
        delta = np.minimum(np.maximum(delta + rate * dt_b, min_steer), max_steer, out=nxt[STEERING_ANGLE])
        omega_new = np.multiply(v * inv_l_b, np.tan(delta), out=nxt[YAW_RATE])
        np.multiply(omega_new - omega, inv_dt_b, out=nxt[YAW_ACCELERATION])
        a, omega = a_new, omega_new
    states = out.transpose(2, 0, 1).copy()
    states[:, :, HEADING] = (states[:, :, HEADING] + np.pi) % two_pi - np.pi
    return states


def _numba_tracker_constants(dt: float, vehicle: VehicleParameters) -> np.ndarray:
    """The scalars of the tracker step (``kernels.tracker_step``, layout ``kernels.C_*``), each formed
    with the Python-float operations the numpy baseline uses for it (``_simulate_numpy``,
    ``_lateral_polynomials``, ``_quadratic_in_v``)."""
    k = kernels()
    if Q_LATERAL[0] != 1.0:  # the kernel folds the lateral-error weight 1 away; the numpy backend does not
        raise NotImplementedError("the numba tracker assumes Q_LATERAL[0] == 1; use backend='numpy'")
    c = _lateral_constants(TRACKING_HORIZON)
    horizon = TRACKING_HORIZON
    inv_l = 1.0 / vehicle.wheel_base
    lon_gain = _longitudinal_gain(dt)
    a1 = dt
    b1 = -dt * dt * lon_gain
    out = np.zeros(k.N_TRACKER_CONSTANTS)
    values = {
        k.C_LON_GAIN: lon_gain, k.C_BLEND: dt / (dt + ACCEL_TIME_CONSTANT),
        k.C_NEG_STEER_BLEND: -(dt / (dt + STEERING_TIME_CONSTANT)), k.C_DT: dt, k.C_DT_OVER_L: dt * inv_l,
        k.C_INV_L: inv_l, k.C_INV_DT: 1.0 / dt, k.C_MAX_STEER: MAX_STEERING_ANGLE, k.C_MIN_STEER: -MAX_STEERING_ANGLE,
        k.C_TWO_PI: 2.0 * np.pi, k.C_PI: np.pi, k.C_STOP_V: STOPPING_VELOCITY,
        k.C_NEG_STOP_GAIN: -STOPPING_PROPORTIONAL_GAIN, k.C_A1: a1, k.C_B1: b1, k.C_CB0: dt * dt * lon_gain,
        k.C_KW: horizon * a1 + c["S1"] * b1, k.C_KKW: c["S1"] * a1 + c["S2"] * b1, k.C_S1: c["S1"], k.C_S2: c["S2"],
        k.C_PW2: c["P00"] * (a1 * a1) + c["P01"] * (a1 * b1) + c["P11"] * (b1 * b1), k.C_P01A1: c["P01"] * a1,
        k.C_P11TB1: c["P11"] * (2.0 * b1), k.C_P11: c["P11"],
        k.C_PJ2: c["Q0"] * (a1 * a1) + c["Q1"] * (a1 * b1) + c["Q2"] * (b1 * b1), k.C_Q1A1: c["Q1"] * a1,
        k.C_Q2TB1: c["Q2"] * (2.0 * b1), k.C_Q2: c["Q2"], k.C_A2: a1 * a1, k.C_AB: a1 * b1, k.C_B2: b1 * b1,
        k.C_TB1: 2.0 * b1, k.C_SCALE5: dt * inv_l, k.C_SCALE6: Q_LATERAL[1] * dt * inv_l, k.C_R: R_LATERAL,
    }
    for index, value in values.items():
        out[index] = value
    return out


def _simulate_numba(ref: np.ndarray, vel0: np.ndarray, acc0: np.ndarray, vehicle: VehicleParameters,
                    velocity_penalty: str) -> np.ndarray:
    """The fast path: the same profile fits, then one ``kernels.tracker_step`` call per step, which
    evaluates the lateral LQR polynomials per element instead of building (40, 9, B) coefficient
    arrays and writes (B, 41, 11) directly (no time-major buffer to transpose). cos, sin and tan of the
    state come from numpy on contiguous (B,) rows, as in the baseline's loop; the rest of each step is
    the baseline's arithmetic, so the states are bit-identical to ``_simulate_numpy``'s."""
    step = kernels().tracker_step
    b = ref.shape[0]
    dt = SIM_DT
    targets = _tracking_targets(ref, dt, velocity_penalty, "numba")
    constants = _numba_tracker_constants(dt, vehicle)
    ref_x, ref_y = np.ascontiguousarray(targets.ref_x), np.ascontiguousarray(targets.ref_y)
    ref_h_shifted = np.ascontiguousarray(targets.ref_h_shifted)
    out = np.zeros((b, SIM_STEPS, N_STATE))
    out[:, 0, VX], out[:, 0, VY] = vel0[:, 0], vel0[:, 1]
    out[:, 0, AX], out[:, 0, AY] = acc0[:, 0], acc0[:, 1]
    out[:, 0, HEADING] = (out[:, 0, HEADING] + np.pi) % (2.0 * np.pi) - np.pi
    state = np.zeros((7, b))  # x, y, unwrapped heading, v, a, steering angle, yaw rate of the current state
    state[3], state[4] = vel0[:, 0], acc0[:, 0]
    trig = np.empty((3, b))
    heading, steering = state[2], state[5]
    for i in range(SIM_STEPS):
        np.cos(heading, out=trig[0])
        np.sin(heading, out=trig[1])
        np.tan(steering, out=trig[2])
        step(i, targets.v_ref, targets.kappa, ref_x, ref_y, ref_h_shifted, targets.ref_cos, targets.ref_sin,
             constants, state, trig, out)
    return out


def simulate_poses(ref_poses: np.ndarray, velocity, acceleration, *, token: str = "<sim>",
                   vehicle: VehicleParameters = PACIFICA, velocity_penalty: str = VELOCITY_PENALTY,
                   backend: Backend = DEFAULT_BACKEND) -> np.ndarray:
    """Track 41 reference poses (B, 41, 3) at 0.1 s from the logged ego state -> states (B, 41, 11).

    velocity, acceleration: the ego's logged (vx, vy), (ax, ay) at t0 in its own frame, (2,) or (B, 2).
    The initial pose is the ego-frame origin (NAVSIM starts every proposal at the logged ego state); the
    reference pose 0 is only the tracking target of the first step. Rows are independent.
    backend: "numba" (kernels) or "numpy" (the baseline loop); both give the same bits (``core.backend``).
    """
    ref = _check_pose_batch(ref_poses, "ref_poses", SIM_STEPS, token)
    b = ref.shape[0]
    vel0 = _check_vector(velocity, "velocity", b, token)
    acc0 = _check_vector(acceleration, "acceleration", b, token)
    return _simulate_unchecked(ref, vel0, acc0, vehicle, velocity_penalty, backend)


def simulate(trajectories: np.ndarray, velocity, acceleration, interval: float = 0.5, *,
             token: str = "<sim>", vehicle: VehicleParameters = PACIFICA,
             velocity_penalty: str = VELOCITY_PENALTY, backend: Backend = DEFAULT_BACKEND) -> np.ndarray:
    """NAVSIM's simulation of a pool: trajectories (B, 8, 3) at ``interval`` s -> states (B, 41, 11).

    Validated with ``scene.validate_trajectories`` (errors name the scene ``token`` and candidate index).
    """
    trajs = validate_trajectories(token, trajectories)
    if len(trajs) == 0:
        raise SimulationInputError("trajectories", "empty batch (B = 0)", token)
    if not (np.isfinite(interval) and interval > 0):
        raise SimulationInputError("interval", f"must be a positive number of seconds, got {interval!r}", token)
    b = len(trajs)
    vel0 = _check_vector(velocity, "velocity", b, token)
    acc0 = _check_vector(acceleration, "acceleration", b, token)
    return _simulate_unchecked(_reference_poses_unchecked(trajs, float(interval), backend), vel0, acc0, vehicle,
                               velocity_penalty, backend)


# ----------------------------------------------------------------------------------------- test plans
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
