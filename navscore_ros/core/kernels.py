"""numba kernels of the labeler's fast path and the reference planner: the same floating-point operations as
the numpy baseline.

Each kernel is a loop form of one numpy computation of ``core.sim``, ``core.geometry``, ``core.metric`` or
``core.reference`` (the baseline, ``backend="numpy"``), written so that it returns *the same bits*:

- every arithmetic expression is the baseline's, operand by operand and in the baseline's evaluation
  order (``(a + b) + c`` stays that, Python-float constants are folded exactly as Python folds them);
  numba compiles without ``fastmath``, so LLVM neither reassociates nor contracts ``a * b + c`` into a
  fused multiply-add, and + - * / sqrt % min max abs are IEEE operations that give the same result in
  any loop or SIMD lane;
- no transcendental function is evaluated here. cos, sin, tan, hypot, arccos come from numpy, on the
  same arrays as in the baseline (numpy dispatches them to SIMD code that differs from libm, the one
  numba would call, on some CPUs);
- no reduction whose order matters (sums, matmuls) is moved here: those stay numpy calls on the same
  operands in both backends; minimum / maximum / first-argmin / "any" do not depend on order.

Where the baseline's answer is a certified exact predicate (point-in-polygon behind rectangle
certificates, "within 0.5 m of the centerline" behind a 1e-7 m margin, box contacts behind 1e-6 m
bounds), the kernel may decide more cases cheaply (e.g. a point outside a polygon's bounds is not
inside it) as long as every decision is exact: the answer is then the predicate's, the baseline's.

Compiled on first use with ``cache=True`` (``__pycache__`` beside this file, else numba's user cache
directory, or ``$NUMBA_CACHE_DIR``): 12-18 s once per machine, then 0.5-0.9 s per process to import
numba and load them (``labeling.warm_up``). This module is imported lazily (``core.backend.kernels``),
so a process that never runs the fast path never imports numba. No kernel is parallel: one core.
"""

from __future__ import annotations

import numpy as np
from numba import njit

_JIT = {"cache": True, "nogil": True, "error_model": "numpy"}


@njit(inline="always", **_JIT)
def remainder(x, y):
    """numpy's float ``x % y`` (``npy_remainder``: fmod, then the sign of y) for finite y > 0, without
    calling fmod where |x| < 2y: there fmod(x, y) is x or x -+ y, both exact (Sterbenz)."""
    ax = abs(x)
    if ax < y:
        mod = x
    elif ax < 2.0 * y:
        mod = x - y if x > 0 else x + y
    else:
        mod = np.fmod(x, y)
    if mod != 0.0:
        if mod < 0.0:
            mod += y
    else:
        mod = 0.0  # copysign(0, y) for y > 0
    return mod

# ------------------------------------------------------------------------------------------- simulator
# Indices of sim.STATE_COLUMNS (kept literal here: this module imports nothing of the package).
_X, _Y, _HEADING, _VX, _AX = 0, 1, 2, 3, 5
_STEERING_ANGLE, _STEERING_RATE, _YAW_RATE, _YAW_ACCELERATION = 7, 8, 9, 10

# Layout of the tracker's constant vector (built by sim._numba_tracker_constants).
(C_LON_GAIN, C_BLEND, C_NEG_STEER_BLEND, C_DT, C_DT_OVER_L, C_INV_L, C_INV_DT, C_MAX_STEER, C_MIN_STEER,
 C_TWO_PI, C_PI, C_STOP_V, C_NEG_STOP_GAIN, C_A1, C_B1, C_CB0, C_KW, C_KKW, C_S1, C_S2, C_PW2, C_P01A1,
 C_P11TB1, C_P11, C_PJ2, C_Q1A1, C_Q2TB1, C_Q2, C_A2, C_AB, C_B2, C_TB1, C_SCALE5, C_SCALE6, C_R) = range(35)
N_TRACKER_CONSTANTS = 35


@njit(**_JIT)
def tracker_step(i, v_ref, kappa, ref_x, ref_y, ref_h_shifted, ref_cos, ref_sin, c, state, trig, out):
    """Step i of the batched LQR tracker + kinematic bicycle (``sim._simulate_unchecked``'s loop body).

    state (7, B): x, y, unwrapped heading, v, a, steering angle, yaw rate of state i; trig (3, B):
    cos(heading_i), sin(heading_i), tan(steering_i), computed by numpy. First completes state i
    (yaw rate and yaw acceleration, which need tan(steering_i)); then, for i < 40, computes the
    command from state i and reference pose i and propagates state i + 1 into ``state`` and
    ``out[:, i + 1]`` (out (B, 41, 11), headings wrapped). The lateral LQR terms are evaluated from
    the per-step polynomial coefficients of ``sim._lateral_polynomials``, each coefficient formed
    with the baseline's operations (its row scales, the -pi of row 3, R in row 8)."""
    n = state.shape[1]
    # the constants as locals: loaded once, not re-read after every store (LLVM cannot tell the arrays apart)
    two_pi, pi, lon_gain, blend, neg_steer_blend = c[C_TWO_PI], c[C_PI], c[C_LON_GAIN], c[C_BLEND], c[C_NEG_STEER_BLEND]
    dt, dt_over_l, inv_l, inv_dt = c[C_DT], c[C_DT_OVER_L], c[C_INV_L], c[C_INV_DT]
    max_steer, min_steer, stop_v, neg_stop_gain = c[C_MAX_STEER], c[C_MIN_STEER], c[C_STOP_V], c[C_NEG_STOP_GAIN]
    a1, b1, cb0, kw, kkw, s1, s2 = c[C_A1], c[C_B1], c[C_CB0], c[C_KW], c[C_KKW], c[C_S1], c[C_S2]
    pw2, p01a1, p11tb1, p11 = c[C_PW2], c[C_P01A1], c[C_P11TB1], c[C_P11]
    pj2, q1a1, q2tb1, q2c = c[C_PJ2], c[C_Q1A1], c[C_Q2TB1], c[C_Q2]
    ca2, cab, cb2, tb1, s5, s6, r_lat = c[C_A2], c[C_AB], c[C_B2], c[C_TB1], c[C_SCALE5], c[C_SCALE6], c[C_R]
    last = i >= ref_x.shape[0] - 1
    for b in range(n):
        x, y, h, v, a, delta, omega = (state[0, b], state[1, b], state[2, b], state[3, b], state[4, b],
                                       state[5, b], state[6, b])
        ch, sh, td = trig[0, b], trig[1, b], trig[2, b]
        if i > 0:  # state i's yaw rate from its speed and steering
            omega_new = (v * inv_l) * td
            out[b, i, _YAW_RATE] = omega_new
            out[b, i, _YAW_ACCELERATION] = (omega_new - omega) * inv_dt
            state[6, b] = omega_new
        if last:
            continue
        # --- tracker: command from state i and reference pose i
        dx = x - ref_x[i, b]
        dy = y - ref_y[i, b]
        lateral_error = dy * ref_cos[i, b] - dx * ref_sin[i, b]
        heading_error = remainder(h - ref_h_shifted[i, b], two_pi) - pi
        vr = v_ref[i, b]
        a_cmd = lon_gain * vr - lon_gain * v
        b0 = cb0 * vr
        k0, k1, kc0, kc1, kc2 = kappa[i, b, 0], kappa[i, b, 1], kappa[i, b, 2], kappa[i, b, 3], kappa[i, b, 4]
        # (c2, c1, c0) of each row as _lateral_polynomials forms them, then Horner at v
        q0 = (0.0 * v + inv_l * (0.0 + kw)) * v + inv_l * (s1 * b0)
        q1 = (0.0 * v + (0.0 + kw)) * v + s1 * b0
        q2 = ((inv_l * pw2) * v + inv_l * (p01a1 * b0 + p11tb1 * b0)) * v + inv_l * (p11 * b0 * b0)
        q3 = (0.0 * v + (k0 * a1 + k1 * b1)) * v + (k1 * b0 - pi)
        q4 = ((kc0 * ca2 + kc1 * cab + kc2 * cb2) * v + (kc1 * a1 * b0 + kc2 * tb1 * b0)) * v + kc2 * b0 * b0
        q5 = (0.0 * v + s5 * (0.0 + kkw)) * v + s5 * (s2 * b0)
        q6 = (0.0 * v + s6 * (0.0 + kkw)) * v + s6 * (s2 * b0)
        q7 = ((s5 * pj2) * v + s5 * (q1a1 * b0 + q2tb1 * b0)) * v + s5 * (q2c * b0 * b0)
        q8 = (0.0 * v + 0.0) * v + r_lat
        s_h = remainder(heading_error + delta * q0 - q3, two_pi) - pi
        s_e = lateral_error + heading_error * q1 + delta * q2 - q4
        gain = (q7 * s_e + q6 * s_h) / (q7 * q7 + q6 * q5 + q8)
        if vr <= stop_v and v <= stop_v:  # stopping controller
            a_cmd = neg_stop_gain * (v - vr)
            gain = 0.0
        # --- kinematic bicycle: state i -> i + 1 (pose from the old speed and steering)
        a_new = a + blend * (a_cmd - a)
        rate = neg_steer_blend * gain
        vdt = v * dt
        x_new = x + vdt * ch
        y_new = y + vdt * sh
        h_new = h + v * dt_over_l * td
        v_new = v + a_new * dt
        d = delta + rate * dt
        if d < min_steer:
            d = min_steer
        if d > max_steer:
            d = max_steer
        state[0, b], state[1, b], state[2, b], state[3, b], state[4, b], state[5, b] = x_new, y_new, h_new, v_new, a_new, d
        out[b, i + 1, _X], out[b, i + 1, _Y], out[b, i + 1, _HEADING] = x_new, y_new, remainder(h_new + pi, two_pi) - pi
        out[b, i + 1, _VX], out[b, i + 1, _AX] = v_new, a_new
        out[b, i + 1, _STEERING_ANGLE], out[b, i + 1, _STEERING_RATE] = d, rate


@njit(**_JIT)
def unwrap_resample(traj, left, frac, two_pi, pi, out):
    """``sim._reference_poses_unchecked``: the origin prepended to each plan (B, N, 3), headings unwrapped
    along time (``np.unwrap``: steps mod 2 pi into [-pi, pi), a step of exactly +pi kept +pi, steps
    below pi left alone, the corrections accumulated), poses linearly resampled at the query knots
    (``left``, ``frac``) and headings wrapped to [-pi, pi); out (B, Q, 3)."""
    n = traj.shape[1]
    knots = np.empty((n + 1, 3))
    for b in range(traj.shape[0]):
        knots[0, 0], knots[0, 1], knots[0, 2] = 0.0, 0.0, 0.0
        for k in range(n):
            knots[k + 1, 0], knots[k + 1, 1], knots[k + 1, 2] = traj[b, k, 0], traj[b, k, 1], traj[b, k, 2]
        cum = 0.0
        prev = knots[0, 2]
        for k in range(1, n + 1):
            raw = knots[k, 2]
            dd = raw - prev
            ddmod = remainder(dd - -pi, two_pi) + -pi
            if (ddmod == -pi) & (dd > 0):
                ddmod = pi
            correct = ddmod - dd
            if abs(dd) < pi:
                correct = 0.0
            cum = correct if k == 1 else cum + correct
            knots[k, 2] = raw + cum
            prev = raw
        for q in range(left.shape[0]):
            j, f = left[q], frac[q]
            for c in range(3):
                p0 = knots[j, c]
                out[b, q, c] = p0 + f * (knots[j + 1, c] - p0)
            out[b, q, 2] = remainder(out[b, q, 2] + pi, two_pi) - pi


@njit(**_JIT)
def fit_inputs(ref, cos_h, sin_h, two_pi, pi, projected, dtheta):
    """The element-wise inputs of ``sim.fit_profiles`` from reference poses (B, M+1, 3): the
    displacements projected on the heading (dx cos + dy sin, cos / sin of ``ref[:, :-1, 2]`` given) and
    the heading steps wrapped to [-pi, pi), (B, M) each."""
    for b in range(ref.shape[0]):
        for k in range(projected.shape[1]):
            projected[b, k] = (ref[b, k + 1, 0] - ref[b, k, 0]) * cos_h[b, k] + (ref[b, k + 1, 1] - ref[b, k, 1]) * sin_h[b, k]
            dtheta[b, k] = remainder(ref[b, k + 1, 2] - ref[b, k, 2] + pi, two_pi) - pi


@njit(**_JIT)
def profile_from_rates(solution, dt, out):
    """``sim._profile_from_rates`` of fit solutions (B, M) (initial value, then M - 1 rates): value_k =
    initial + the running sum of rate_j * dt, j < k (numpy's accumulate order)."""
    for b in range(solution.shape[0]):
        initial = solution[b, 0]
        out[b, 0] = 0.0 + initial
        cum = 0.0
        for k in range(1, solution.shape[1]):
            r = solution[b, k] * dt
            cum = r if k == 1 else cum + r
            out[b, k] = cum + initial


@njit(**_JIT)
def curvature_system(velocity, dtheta, tail_v2, weighted):
    """For the curvature fit: tail_v2 (B, M) the reverse running sum of v * v (from the last sample, as
    ``sim._reverse_cumsum``) and weighted (B, M) = v * dtheta (the right-hand side's matmul operand)."""
    m = velocity.shape[1]
    for b in range(velocity.shape[0]):
        cum = 0.0
        for k in range(m - 1, -1, -1):
            v2 = velocity[b, k] * velocity[b, k]
            cum = v2 if k == m - 1 else cum + v2
            tail_v2[b, k] = cum
            weighted[b, k] = velocity[b, k] * dtheta[b, k]


@njit(**_JIT)
def solve_curvature_normal(tail_v2, rhs, weight, d, out):
    """``sim._solve_curvature_normal`` per row b (the Thomas algorithm on the tridiagonal system, the
    baseline's operations in its order); d = prior / weight ** 2 (M,); out (B, M)."""
    m = tail_v2.shape[1]
    diag = np.empty(m)
    g = np.empty(m)
    c_prime = np.empty(m)
    z = np.empty(m)
    for b in range(tail_v2.shape[0]):
        for c in range(m):
            diag[c] = tail_v2[b, c] + d[c]
            g[c] = rhs[b, c] / weight[c]
        for c in range(m - 1):
            diag[c] += d[c + 1] - tail_v2[b, c + 1]
            g[c] -= rhs[b, c + 1] / weight[c + 1]
        inv = 1.0 / diag[0]
        z[0] = g[0] * inv
        for i in range(1, m):
            off = -d[i]
            c_prime[i - 1] = off * inv
            inv = 1.0 / (diag[i] - off * c_prime[i - 1])
            z[i] = (g[i] - off * z[i - 1]) * inv
        for i in range(m - 2, -1, -1):
            z[i] -= c_prime[i] * z[i + 1]
        out[b, 0] = z[0] / weight[0]
        for c in range(1, m):
            out[b, c] = (z[c] - z[c - 1]) / weight[c]


# ------------------------------------------------------------------------------------- point in polygon
@njit(**_JIT)
def rectangle_codes(axes, shift, half, sure_below, unsure_below, bounds, x, y, codes):
    """Certificate classes of points (x, y) (M,) in each polygon of a ``geometry.PolygonSet``: codes
    (P, M) uint8, 1 = certainly strictly inside, 0 = certainly not, 2 = undecided (shapely decides).
    Returns the number of undecided points per polygon (P,).

    The rectangle "distance" s = max(|a.p - ku| - hu, |b.p - kv| - hv) and the thresholds are the
    set's (``PolygonSet._rectangle_distance``); its rounding (< 1e-9 m below 1e5 m) is far inside
    the certificates' 1e-6 m margin, so every certain class is the exact answer. A point that is not
    strictly inside the polygon's open bounds is not strictly inside the polygon (exact comparisons):
    such points are 0 without a certificate too."""
    p_count = codes.shape[0]
    undecided = np.zeros(p_count, np.int64)
    for p in range(p_count):
        ax, ay, bx, by = axes[p, 0], axes[p, 1], axes[p_count + p, 0], axes[p_count + p, 1]
        ku, kv, hu, hv = shift[p, 0], shift[p_count + p, 0], half[p, 0], half[p_count + p, 0]
        sure, unsure = sure_below[p, 0], unsure_below[p, 0]
        x0, y0, x1, y1 = bounds[p, 0], bounds[p, 1], bounds[p, 2], bounds[p, 3]
        count = 0
        for m in range(x.shape[0]):
            xm, ym = x[m], y[m]
            s = max(abs(ax * xm + ay * ym - ku) - hu, abs(bx * xm + by * ym - kv) - hv)
            in_bounds = (xm > x0) & (xm < x1) & (ym > y0) & (ym < y1)
            code = 1 if s < sure else (2 if (s < unsure) & in_bounds else 0)
            codes[p, m] = code
            count += code == 2
        undecided[p] = count
    return undecided


@njit(**_JIT)
def box_corner_codes(axes, shift, half, sure_below, unsure_below, bounds, corners, centers, cos, sin, half_length,
                     half_width, tol, codes):
    """:func:`rectangle_codes` for the 4 corners of K boxes at once, as one byte per (box, polygon):
    ``codes`` (K, P) uint8, bit j (j < 4): corner j certainly strictly inside, bit 4 + j: undecided
    (shapely decides). Returns the number of undecided corners per polygon (P,).

    corners (K, 4, 2) of boxes with centres (K, 2), headings cos / sin (K,) and half sizes. In a
    polygon's frame the corners' coordinates are u_c +- du and v_c +- dv (du = hl |a.f| + hw |a.l|, dv =
    hl |a.l| + hw |a.f| for the box's forward / left directions f, l), so a box with |u_c| - du - hu or
    |v_c| - dv - hv at or above the outer threshold + tol has all four corners certainly outside, one with
    both |u_c| + du - hu and |v_c| + dv - hv below the inner threshold - tol all four inside (tol covers
    the rounding); a box whose centre lies more than the half diagonal + tol outside the polygon's bounds
    has no corner strictly inside them. Only the other boxes are classified corner by corner."""
    n_k, p_count = codes.shape[0], codes.shape[1]
    undecided = np.zeros(p_count, np.int64)
    reach = np.sqrt(half_length * half_length + half_width * half_width) + tol
    for k in range(n_k):
        cx, cy, c, s = centers[k, 0], centers[k, 1], cos[k], sin[k]
        for p in range(p_count):
            x0, y0, x1, y1 = bounds[p, 0], bounds[p, 1], bounds[p, 2], bounds[p, 3]
            if (cx + reach <= x0) | (cx - reach >= x1) | (cy + reach <= y0) | (cy - reach >= y1):
                codes[k, p] = 0
                continue
            ax, ay, bx, by = axes[p, 0], axes[p, 1], axes[p_count + p, 0], axes[p_count + p, 1]
            ku, kv, hu, hv = shift[p, 0], shift[p_count + p, 0], half[p, 0], half[p_count + p, 0]
            sure, unsure = sure_below[p, 0], unsure_below[p, 0]
            af, al = abs(ax * c + ay * s), abs(ay * c - ax * s)
            du, dv = half_length * af + half_width * al, half_length * al + half_width * af
            uc, vc = abs(ax * cx + ay * cy - ku), abs(bx * cx + by * cy - kv)
            if (uc - du - hu >= unsure + tol) | (vc - dv - hv >= unsure + tol):
                codes[k, p] = 0
                continue
            if (uc + du - hu < sure - tol) & (vc + dv - hv < sure - tol):
                codes[k, p] = 15
                continue
            code = 0
            for j in range(4):
                xm, ym = corners[k, j, 0], corners[k, j, 1]
                sj = max(abs(ax * xm + ay * ym - ku) - hu, abs(bx * xm + by * ym - kv) - hv)
                if sj < sure:
                    code |= 1 << j
                elif (sj < unsure) & (xm > x0) & (xm < x1) & (ym > y0) & (ym < y1):
                    code |= 16 << j
                    undecided[p] += 1
            codes[k, p] = code
    return undecided


@njit(**_JIT)
def box_touch_codes(axes, shift, half, sure_below, unsure_below, p, corners, bi, ti, max_coord, codes):
    """Closed boxes corners[bi, ti] (corners (B, T, 4, 2)) against polygon p of a ``geometry.PolygonSet``: codes (K,) 1 when
    a corner is certainly strictly inside (then the box intersects the polygon), 0 when all four corners
    lie beyond one side of the certified outer rectangle, |u| - hu >= the outer threshold with one sign
    of u (or of v) (then the box lies in a half-plane that misses the polygon), else 2 (also for a box
    with a coordinate beyond ``max_coord``, where the certificates' rounding analysis stops)."""
    p_count = axes.shape[0] // 2
    ax, ay, bx, by = axes[p, 0], axes[p, 1], axes[p_count + p, 0], axes[p_count + p, 1]
    ku, kv, hu, hv = shift[p, 0], shift[p_count + p, 0], half[p, 0], half[p_count + p, 0]
    sure, unsure = sure_below[p, 0], unsure_below[p, 0]
    for k in range(bi.shape[0]):
        inside, far = False, False
        u_pos, u_neg, v_pos, v_neg = True, True, True, True
        for j in range(4):
            xm, ym = corners[bi[k], ti[k], j, 0], corners[bi[k], ti[k], j, 1]
            far |= (abs(xm) >= max_coord) | (abs(ym) >= max_coord)
            u = ax * xm + ay * ym - ku
            v = bx * xm + by * ym - kv
            inside |= max(abs(u) - hu, abs(v) - hv) < sure
            u_pos &= u - hu >= unsure
            u_neg &= -u - hu >= unsure
            v_pos &= v - hv >= unsure
            v_neg &= -v - hv >= unsure
        codes[k] = 2 if far else (1 if inside else (0 if u_pos | u_neg | v_pos | v_neg else 2))


@njit(**_JIT)
def undecided_corners(codes, p, known, skip_known, box, corner):
    """The undecided corners of polygon p in ``codes`` (K, P) (bits 4..7) as (box, corner) pairs in box
    order, written to ``box`` / ``corner`` (long enough); with ``skip_known``, not those whose bit is
    set in ``known`` (K,) (already inside another polygon). Returns how many."""
    n = 0
    for k in range(codes.shape[0]):
        c = codes[k, p] >> 4
        if c == 0:
            continue
        for j in range(4):
            if (c >> j) & 1 and not (skip_known and (known[k] >> j) & 1):
                box[n] = k
                corner[n] = j
                n += 1
    return n


@njit(**_JIT)
def set_corner_bits(codes, p, box, corner, inside, known):
    """Record shapely's answers: bit ``corner`` of codes[box, p] (and of ``known``) where ``inside``."""
    for i in range(box.shape[0]):
        if inside[i]:
            codes[box[i], p] |= 1 << corner[i]
            known[box[i]] |= 1 << corner[i]


@njit(**_JIT)
def corner_flags(codes, multiple, covered):
    """From decided corner codes (K, P) (bit j: corner j strictly inside the polygon): ``multiple`` (K,)
    = corners in more than one polygon and no polygon holding all four (the lane test of
    ``areas.ego_areas``); ``covered`` (K,) = every corner inside some polygon (its drivable-area test)."""
    for k in range(codes.shape[0]):
        touched = 0
        whole = False
        union = 0
        for p in range(codes.shape[1]):
            c = codes[k, p] & 15
            touched += c != 0
            whole |= c == 15
            union |= c
        multiple[k] = (touched > 1) & ~whole
        covered[k] = union == 15


@njit(**_JIT)
def ego_geometry(states, cos, sin, speed, d, half_length, half_width, dt, margin, corners, centers, step_motion,
                 extent):
    """The footprints of ``areas.ego_areas`` (B, T): box centres (rear axle + d along the heading),
    corners FL, RL, RR, FR (``geometry.box_corners``), step motion speed * dt along the heading and the
    bounds' half sizes + margin (``geometry.box_extent``), with the baseline's expressions."""
    nhw = -half_width
    for b in range(states.shape[0]):
        for t in range(states.shape[1]):
            c, s = cos[b, t], sin[b, t]
            cx = states[b, t, 0] + d * c
            cy = states[b, t, 1] + d * s
            fx, fy = half_length * c, half_length * s
            lx, ly = nhw * s, half_width * c
            corners[b, t, 0, 0], corners[b, t, 0, 1] = cx + fx + lx, cy + fy + ly
            corners[b, t, 1, 0], corners[b, t, 1, 1] = cx - fx + lx, cy - fy + ly
            corners[b, t, 2, 0], corners[b, t, 2, 1] = cx - fx - lx, cy - fy - ly
            corners[b, t, 3, 0], corners[b, t, 3, 1] = cx + fx - lx, cy + fy - ly
            centers[b, t, 0], centers[b, t, 1] = cx, cy
            v = speed[b, t] * dt
            step_motion[b, t, 0], step_motion[b, t, 1] = v * c, v * s
            ac, as_ = abs(c), abs(s)
            extent[b, t, 0] = half_length * ac + half_width * as_ + margin
            extent[b, t, 1] = half_length * as_ + half_width * ac + margin


# ------------------------------------------------------------------------------------------- contacts
@njit(**_JIT)
def first_contacts(centers, extent, step_motion, cos, sin, offsets, union_bounds, window_lo, window_hi,
                   ttc_allowed, track_rows, nc_index, n_ttc, ttc_last_step, a_half_length, a_half_width,
                   nc_t, ttc_t, ttc_k):
    """The contact pass of ``metric.contacts.box_contacts`` reduced to what NC and TTC read: for each
    (proposal b, track a) the first step of an offset-0 contact (``nc_t`` (B, A), -1: none) and the
    first (step, offset index) in (step, offset) order of a contact TTC counts (offset index < n_ttc
    at a step where ``ttc_allowed``; ``ttc_t``, ``ttc_k``).

    The tuples tested are the baseline's. The (step, offset)s it allows (``contacts._allowed``: NC's
    offset at every step, the others where ``ttc_allowed`` (B, T)) and its ego window bounds
    (``contacts._ego_window_bounds``: per 4-step window the min / max of centre -+ extent and of the
    step motion, lo + o * motion_lo per offset o, +-inf where no step of the window allows the offset,
    then min / max over the offsets) are formed here per proposal; its dense (proposal, track, window)
    test against the tracks' union bounds (``union_bounds`` (4, W, A): lo x, lo y, hi x, hi y), then the
    per-offset test against ``window_lo``/``window_hi`` (A*W, K, 2); each allowed tuple
    is decided by the baseline's separating-axis expression (``geometry.boxes_apart`` on centre
    offsets of the ego's centres, step motions, cos and sin (the rows of ``EgoAreas.table``) and the
    tracks' ``track_rows`` (A*T, 7), ``TrackTable.rows`` transposed). A pair stops scanning once both
    of its answers are known.

    Per proposal: :func:`_proposal_window_bounds`, then window by window :func:`_near_tracks` (the
    dense test), :func:`_window_ego_rows` and :func:`_scan_window` (the pairs' tuples in order)."""
    n_b, t_steps = ttc_allowed.shape[0], ttc_allowed.shape[1]
    n_w, n_k = union_bounds.shape[1], offsets.shape[0]
    n_a = union_bounds.shape[2]
    elo = np.empty((n_w, n_k, 2))
    ehi = np.empty((n_w, n_k, 2))
    ubox = np.empty((n_w, 4))
    fine = np.zeros(n_k, np.bool_)
    near = np.zeros(n_a, np.bool_)
    ego = np.empty((4, 6))
    found_nc = np.zeros(n_a, np.bool_)
    found_ttc = np.zeros(n_a, np.bool_)
    done = np.zeros(n_a, np.bool_)
    for b in range(n_b):
        found_nc[:] = False
        found_ttc[:] = False
        done[:] = False
        _proposal_window_bounds(b, centers, extent, step_motion, ttc_allowed, offsets, nc_index, elo, ehi, ubox)
        for w in range(n_w):  # windows in step order: each pair meets its tuples in (step, offset) order
            _near_tracks(w, ubox, union_bounds, near)
            _window_ego_rows(b, w, t_steps, centers, step_motion, cos, sin, ego)
            _scan_window(b, w, ego, near, elo, ehi, window_lo, window_hi, offsets, ttc_allowed, track_rows,
                         nc_index, n_ttc, ttc_last_step, a_half_length, a_half_width, fine, found_nc, found_ttc,
                         done, nc_t, ttc_t, ttc_k)


@njit(inline="always", **_JIT)
def _proposal_window_bounds(b, centers, extent, step_motion, ttc_allowed, offsets, nc_index, elo, ehi, ubox):
    """Proposal b's ego window bounds per (window, offset) into ``elo`` / ``ehi`` (W, K, 2) (+-inf where
    no step of the window allows the offset) and their union over the offsets into ``ubox`` (W, 4):
    the baseline's reduceat over the window's steps."""
    t_steps = ttc_allowed.shape[1]
    n_w, n_k = elo.shape[0], elo.shape[1]
    for w in range(n_w):
        t0, t1 = 4 * w, min(4 * w + 4, t_steps)
        ttc_window = False
        for t in range(t0, t1):
            ttc_window |= ttc_allowed[b, t]
        for j in range(2):
            lo, hi = np.inf, -np.inf
            mlo, mhi = np.inf, -np.inf
            for t in range(t0, t1):
                lo = min(lo, centers[b, t, j] - extent[b, t, j])
                hi = max(hi, centers[b, t, j] + extent[b, t, j])
                mlo = min(mlo, step_motion[b, t, j])
                mhi = max(mhi, step_motion[b, t, j])
            for k in range(n_k):
                if (k == nc_index) | ttc_window:
                    elo[w, k, j] = lo + offsets[k] * mlo
                    ehi[w, k, j] = hi + offsets[k] * mhi
                else:
                    elo[w, k, j] = np.inf
                    ehi[w, k, j] = -np.inf
        ubox[w, 0], ubox[w, 1], ubox[w, 2], ubox[w, 3] = np.inf, np.inf, -np.inf, -np.inf
        for k in range(n_k):
            ubox[w, 0] = min(ubox[w, 0], elo[w, k, 0])
            ubox[w, 1] = min(ubox[w, 1], elo[w, k, 1])
            ubox[w, 2] = max(ubox[w, 2], ehi[w, k, 0])
            ubox[w, 3] = max(ubox[w, 3], ehi[w, k, 1])


@njit(inline="always", **_JIT)
def _near_tracks(w, ubox, union_bounds, near):
    """The dense test of window w, branch-free over the tracks: ``near`` (A,) = the proposal's union box
    overlaps the track's union bounds."""
    ulo_x, ulo_y, uhi_x, uhi_y = ubox[w, 0], ubox[w, 1], ubox[w, 2], ubox[w, 3]
    alo_x, alo_y, ahi_x, ahi_y = union_bounds[0, w], union_bounds[1, w], union_bounds[2, w], union_bounds[3, w]
    for a in range(near.shape[0]):
        near[a] = (uhi_x >= alo_x[a]) & (ulo_x <= ahi_x[a]) & (uhi_y >= alo_y[a]) & (ulo_y <= ahi_y[a])


@njit(inline="always", **_JIT)
def _window_ego_rows(b, w, t_steps, centers, step_motion, cos, sin, ego):
    """Proposal b's table rows (centre x, y, step motion x, y, cos, sin) at the steps of window w into
    ``ego`` (4, 6)."""
    for step in range(min(4, t_steps - 4 * w)):
        t = 4 * w + step
        ego[step, 0], ego[step, 1] = centers[b, t, 0], centers[b, t, 1]
        ego[step, 2], ego[step, 3] = step_motion[b, t, 0], step_motion[b, t, 1]
        ego[step, 4], ego[step, 5] = cos[b, t], sin[b, t]


@njit(inline="always", **_JIT)
def _scan_window(b, w, ego, near, elo, ehi, window_lo, window_hi, offsets, ttc_allowed, track_rows, nc_index,
                 n_ttc, ttc_last_step, a_half_length, a_half_width, fine, found_nc, found_ttc, done, nc_t, ttc_t,
                 ttc_k):
    """Window w of proposal b: for each near track not yet done, the offsets passing the per-offset test
    (``fine``), then the window's steps in order (:func:`_step_contacts`); a pair is done once NC's
    answer is known and TTC's is too (or no later step counts for TTC)."""
    t_steps = ttc_allowed.shape[1]
    n_w = elo.shape[0]
    no_ttc_after = 4 * w + 3 >= ttc_last_step
    for a in range(near.shape[0]):
        if done[a] or not near[a]:
            continue
        if not _fine_offsets(w, a * n_w + w, elo, ehi, window_lo, window_hi, fine):
            continue
        for step in range(4):
            t = 4 * w + step
            if t >= t_steps:
                break
            _step_contacts(b, a, t, step, ego, fine, offsets, ttc_allowed, track_rows, nc_index, n_ttc,
                           a_half_length, a_half_width, found_nc, found_ttc, nc_t, ttc_t, ttc_k)
            if found_nc[a] & (found_ttc[a] | (t >= ttc_last_step)):
                done[a] = True
                break
        if found_nc[a] & (found_ttc[a] | no_ttc_after):
            done[a] = True


@njit(inline="always", **_JIT)
def _fine_offsets(w, aw, elo, ehi, window_lo, window_hi, fine):
    """The per-offset test of window w against track window ``aw``: ``fine`` (K,); whether any passed."""
    any_fine = False
    for k in range(fine.shape[0]):
        fine[k] = ((ehi[w, k, 0] >= window_lo[aw, k, 0]) & (elo[w, k, 0] <= window_hi[aw, k, 0])
                   & (ehi[w, k, 1] >= window_lo[aw, k, 1]) & (elo[w, k, 1] <= window_hi[aw, k, 1]))
        any_fine |= fine[k]
    return any_fine


@njit(inline="always", **_JIT)
def _step_contacts(b, a, t, step, ego, fine, offsets, ttc_allowed, track_rows, nc_index, n_ttc, a_half_length,
                   a_half_width, found_nc, found_ttc, nc_t, ttc_t, ttc_k):
    """Step t of pair (b, a): the allowed offsets in order whose tuple still counts for NC or TTC and
    whose boxes touch record the first contacts (``nc_t``; ``ttc_t``, ``ttc_k``)."""
    t_steps = ttc_allowed.shape[1]
    ex, ey, mx, my, ec, es = ego[step, 0], ego[step, 1], ego[step, 2], ego[step, 3], ego[step, 4], ego[step, 5]
    for k in range(fine.shape[0]):
        if not (fine[k] & ((k == nc_index) | ttc_allowed[b, t])):
            continue
        counts_nc = (k == nc_index) & ~found_nc[a]
        counts_ttc = (k < n_ttc) & ttc_allowed[b, t] & ~found_ttc[a]
        if not (counts_nc | counts_ttc):
            continue
        o = offsets[k]
        g = a * t_steps + t + int(o)
        if not track_rows[g, 6] > 0:
            continue
        if _boxes_apart(track_rows, g, ex, ey, mx, my, ec, es, o, a_half_length, a_half_width):
            continue
        if counts_nc:
            nc_t[b, a] = t
            found_nc[a] = True
        if counts_ttc:
            ttc_t[b, a] = t
            ttc_k[b, a] = k
            found_ttc[a] = True


@njit(inline="always", **_JIT)
def _boxes_apart(track_rows, g, ex, ey, mx, my, ec, es, o, a_half_length, a_half_width):
    """``geometry.boxes_apart`` of the ego box (centre ex, ey moved o steps of mx, my; cos ec, sin es) and
    track row g: the separating-axis test on the four box axes, with the baseline's expressions."""
    gc, gs, ghl, ghw = track_rows[g, 2], track_rows[g, 3], track_rows[g, 4], track_rows[g, 5]
    dx = track_rows[g, 0] - ex - o * mx
    dy = track_rows[g, 1] - ey - o * my
    cc = abs(gc * ec + gs * es)
    ss = abs(gs * ec - gc * es)
    apart = abs(dx * ec + dy * es) > a_half_length + ghl * cc + ghw * ss
    apart |= abs(dy * ec - dx * es) > a_half_width + ghl * ss + ghw * cc
    apart |= abs(dx * gc + dy * gs) > ghl + a_half_length * cc + a_half_width * ss
    apart |= abs(dy * gc - dx * gs) > ghw + a_half_length * ss + a_half_width * cc
    return apart


@njit(**_JIT)
def front_hits(ego_corners, qb, qt, track_corners, qa, out):
    """``geometry.segment_intersects_box`` of the ego's front bumper (corner 0 -> corner 3 of
    ``ego_corners[qb, qt]``, (B, T, 4, 2)) with the track boxes ``track_corners[qa, qt]`` (A, T, 4, 2):
    the separating-axis test on the box's two edge directions and the segment's normal, with the
    baseline's projections (axis x * point x + axis y * point y, then min / max)."""
    for i in range(qb.shape[0]):
        e = ego_corners[qb[i], qt[i]]
        g = track_corners[qa[i], qt[i]]
        px, py, qx, qy = e[0, 0], e[0, 1], e[3, 0], e[3, 1]
        dx, dy = qx - px, qy - py
        apart = False
        for axis in range(3):
            if axis == 0:
                ux, uy = g[0, 0] - g[1, 0], g[0, 1] - g[1, 1]
            elif axis == 1:
                ux, uy = g[0, 0] - g[3, 0], g[0, 1] - g[3, 1]
            else:
                ux, uy = -dy, dx
            a0 = ux * px + uy * py
            a1 = ux * qx + uy * qy
            alo, ahi = min(a0, a1), max(a0, a1)
            blo = bhi = ux * g[0, 0] + uy * g[0, 1]
            for j in range(1, 4):
                v = ux * g[j, 0] + uy * g[j, 1]
                blo, bhi = min(blo, v), max(bhi, v)
            apart |= (ahi < blo) | (bhi < alo)
        out[i] = not apart


@njit(**_JIT)
def pair_vectors(states, track_centers, qb, qt, qa, q_obs, heading, vx, vy):
    """Per pair i: the ego heading at (qb, qt) and the vector from its rear axle to the track's centre at
    (qa, q_obs) (states (B, T, 11), track_centers (A, T, 2)): the operands of ``geometry.relative_angle``."""
    for i in range(qb.shape[0]):
        s = states[qb[i], qt[i]]
        heading[i] = s[_HEADING]
        vx[i] = track_centers[qa[i], q_obs[i], 0] - s[_X]
        vy[i] = track_centers[qa[i], q_obs[i], 1] - s[_Y]


# ------------------------------------------------------------------------------------------ polylines
@njit(**_JIT)
def grid_squared_distance(x, y, origin_x, origin_y, cell, n_x, n_y, first, count, segments, table, out):
    """``geometry.SegmentGrid.squared_distance``: squared distance of each point (x, y) (M,) to the
    segments listed in its grid cell (inf where none), with the baseline's per-segment expression."""
    for m in range(x.shape[0]):
        i = int(np.floor((x[m] - origin_x) / cell))
        j = int(np.floor((y[m] - origin_y) / cell))
        best = np.inf
        if (i >= 0) & (j >= 0) & (i < n_x) & (j < n_y):
            c = i * n_y + j
            for q in range(first[c], first[c] + count[c]):
                s = segments[q]
                dx, dy = x[m] - table[0, s], y[m] - table[1, s]
                ex, ey = table[2, s], table[3, s]
                t = min(max((dx * ex + dy * ey) * table[4, s], 0.0), 1.0)
                rx, ry = dx - t * ex, dy - t * ey
                best = min(best, rx * rx + ry * ry)
        out[m] = best


@njit(**_JIT)
def polyline_locate(x, y, start, direction, length2, length, start_measure, out):
    """``geometry.Polyline.locate``: arc length of the nearest point of the line to each point (M,):
    per segment the clipped projection factor, the first segment of least squared distance wins."""
    n_s = start.shape[0]
    for m in range(x.shape[0]):
        best, best_j, best_t = np.inf, 0, 0.0
        for j in range(n_s):
            sx, sy, dx, dy = start[j, 0], start[j, 1], direction[j, 0], direction[j, 1]
            t = (x[m] - sx) * dx
            t += (y[m] - sy) * dy
            t /= length2[j] if length2[j] > 0 else 1.0
            t = min(max(t, 0.0), 1.0)
            ex, ey = x[m] - (sx + t * dx), y[m] - (sy + t * dy)
            d2 = ex * ex
            d2 += ey * ey
            if d2 < best or j == 0:
                best, best_j, best_t = d2, j, t
        out[m] = start_measure[best_j] + best_t * length[best_j]


# -------------------------------------------------------------------------------------------- comfort
# Column indices of sim.STATE_COLUMNS used by the comfort series.
_AY, _YAW_RATE_C, _YAW_ACC_C = 6, 9, 10


@njit(**_JIT)
def comfort_columns(history, states, d, center_shift, ax, series, heading):
    """The series ``metric.comfort.comfortable`` reads, of [history (H, 11) || states (B, T, 11)] per row
    (H may be 0): ``ax`` (B, H+T) the longitudinal acceleration, ``series[0]`` ax + d (yaw rate ** 2 + yaw
    acceleration) (or ax without ``center_shift``), ``series[1]`` ay, ``heading`` (B, H+T)."""
    n_h = history.shape[0]
    for b in range(states.shape[0]):
        for k in range(n_h + states.shape[1]):
            row = history[k] if k < n_h else states[b, k - n_h]
            a = row[_AX]
            ax[b, k] = a
            series[0, b, k] = a + d * (row[_YAW_RATE_C] * row[_YAW_RATE_C] + row[_YAW_ACC_C]) if center_shift else a
            series[1, b, k] = row[_AY]
            heading[b, k] = row[_HEADING]


@njit(**_JIT)
def phase_unwrap(h, two_pi, out):
    """``comfort._phase_unwrap`` of rows h (R, N): h - 2 pi cumsum(round(diff(h) / 2 pi)) (cumsum from the
    first rounded step, as numpy's accumulate)."""
    for r in range(h.shape[0]):
        out[r, 0] = h[r, 0] - two_pi * 0.0
        cum = 0.0
        for k in range(1, h.shape[1]):
            step = np.rint((h[r, k] - h[r, k - 1]) / two_pi)
            cum = step if k == 1 else cum + step
            out[r, k] = h[r, k] - two_pi * cum


@njit(**_JIT)
def round_decimals(x, scale):
    """In place ``np.round(x, decimals)`` with scale = 10 ** decimals: rint(x * scale) / scale."""
    flat = x.reshape(-1)
    for i in range(flat.shape[0]):
        flat[i] = np.rint(flat[i] * scale) / scale


@njit(**_JIT)
def within_bounds(series, lo, hi, out):
    """out[b] &= every sample of ``series[b]`` (B, N) strictly within (lo, hi) (min > lo and max < hi)."""
    for b in range(series.shape[0]):
        if not out[b]:
            continue
        smin, smax = series[b, 0], series[b, 0]
        for k in range(1, series.shape[1]):
            v = series[b, k]
            smin = min(smin, v)
            smax = max(smax, v)
        out[b] = (smin > lo) & (smax < hi)


# ------------------------------------------------------------------------------------ reference planner
# Layout of the IDM state (rows of ``reference._idm_unroll``'s state array, one column per proposal) and of
# its constant vector.
I_V, I_S, I_TARGET, I_LEAD_S, I_LEAD_V = range(5)
(IC_FRONT, IC_TWO_SQRT_AB, IC_RADIUS, IC_MIN_GAP, IC_HEADWAY, IC_ACCEL_MAX, IC_DECEL_MAX, IC_DT,
 IC_MIN_DISTANCE) = range(9)
N_IDM_CONSTANTS = 9


@njit(inline="always", **_JIT)
def _np_maximum(a, b):
    """numpy's float ``maximum`` of two scalars (NaN propagates)."""
    return a if (a >= b or a != a) else b


@njit(inline="always", **_JIT)
def _np_minimum(a, b):
    """numpy's float ``minimum`` of two scalars (NaN propagates)."""
    return a if (a <= b or a != a) else b


@njit(**_JIT)
def idm_step(n, t_idx, power, ratio, state, found, path_of, path_s, next_hit, speed, c, progress):
    """Step n of ``reference._idm_unroll`` for every proposal (the numpy loop body, element by element).

    power (P,): (v / target) ** exponent of the current speeds, computed by numpy. On a lead-update
    step (``t_idx`` >= 0: the update time's index in ``next_hit`` and ``speed``), first finds each proposal's lead as the baseline does (``searchsorted`` of the
    bumper in its path's arc lengths ``path_s[j, :K]``, the next occupied sample ``next_hit[j, t, k0]``,
    found when it is a sample within the radius), writing ``found``, lead s and lead v into ``state``;
    then the IDM acceleration (the interaction term of the proposals with a lead), s, v, progress[:, n + 1],
    and ratio = v / target for the next step's power."""
    k_count = path_s.shape[1] - 1
    front, two_sqrt_ab, radius = c[IC_FRONT], c[IC_TWO_SQRT_AB], c[IC_RADIUS]
    min_gap, headway, accel_max, decel_max, dt = (c[IC_MIN_GAP], c[IC_HEADWAY], c[IC_ACCEL_MAX], c[IC_DECEL_MAX],
                                                  c[IC_DT])
    min_distance = c[IC_MIN_DISTANCE]
    update = t_idx >= 0
    for i in range(state.shape[1]):
        s = state[I_S, i]
        v = state[I_V, i]
        if update:
            j = path_of[i]
            bumper = s + front
            lo, hi = 0, k_count  # np.searchsorted(path.s, bumper) (side "left") over the K samples
            while lo < hi:
                mid = (lo + hi) >> 1
                if path_s[j, mid] < bumper:
                    lo = mid + 1
                else:
                    hi = mid
            k = next_hit[j, t_idx, lo]
            lead_s = path_s[j, k]
            hit = (k < k_count) & (lead_s - bumper <= radius)
            found[i] = hit
            state[I_LEAD_S, i] = lead_s
            state[I_LEAD_V, i] = speed[j, t_idx, k] if hit else 0.0
        free = 1.0 - power[i]
        if found[i]:
            gap = _np_maximum(state[I_LEAD_S, i] - (s + front), min_distance)
            s_star = _np_maximum(min_gap + v * headway + v * (v - state[I_LEAD_V, i]) / two_sqrt_ab, 0.0)
            q = s_star / gap
            free = free - q * q
        accel = _np_minimum(_np_maximum(accel_max * free, -decel_max), accel_max)
        s = s + v * dt
        v = _np_maximum(v + accel * dt, 0.0)
        state[I_S, i] = s
        state[I_V, i] = v
        progress[i, n + 1] = s
        ratio[i] = v / state[I_TARGET, i]


@njit(**_JIT)
def corridor_window_hits(xy, p_idx, nearest, center, bound, w, hit_h, hit_k):
    """The window test of ``reference._occupancy``: for each near pair h, the samples k = clip(nearest[h] +
    (-w..w), 0, K - 1) of path p_idx[h] (xy (P, K, 2)) with |xy - center[h]|² <= bound[h], in the baseline's
    row-major (h, window) order (clipped repeats included). Writes them to hit_h, hit_k (room for H (2w + 1));
    returns their count."""
    k_max = xy.shape[1] - 1
    count = 0
    for h in range(p_idx.shape[0]):
        p = p_idx[h]
        cx, cy, b = center[h, 0], center[h, 1], bound[h]
        for o in range(-w, w + 1):
            k = min(max(nearest[h] + o, 0), k_max)
            gx = xy[p, k, 0] - cx
            gy = xy[p, k, 1] - cy
            if gx * gx + gy * gy <= b:
                hit_h[count] = h
                hit_k[count] = k
                count += 1
    return count


@njit(**_JIT)
def corridor_cover(hit_h, hit_k, p_idx, t_idx, a_idx, xy, cos, sin, lateral, center, c, s, half_length, half_width,
                   velocity, occupied, lead_speed):
    """The corridor test of ``reference._occupancy`` on the window hits (hit_h, hit_k; c, s (N,): cos, sin of
    the hit obstacles' headings, computed by numpy): a hit is inside when one of the corridor points
    xy + lateral[l] (-sin, cos) of sample (p, k) lies in the obstacle box (lon = rx c + ry s, lat = ry c - rx s
    against the half sizes). Then, in hit order, occupied[p, t, k] = True and lead_speed[p, t, k] =
    ``np.minimum.at``'s min(lead_speed, v . tangent) (the two-term sum as numpy's reduction forms it)."""
    for n in range(hit_h.shape[0]):
        h, k = hit_h[n], hit_k[n]
        p, a = p_idx[h], a_idx[h]
        px, py = xy[p, k, 0], xy[p, k, 1]
        nx, ny = -sin[p, k], cos[p, k]
        cx, cy, cn, sn = center[h, 0], center[h, 1], c[n], s[n]
        hl, hw = half_length[a], half_width[a]
        inside = False
        for q in range(lateral.shape[0]):
            rx = (px + lateral[q] * nx) - cx
            ry = (py + lateral[q] * ny) - cy
            lon = rx * cn + ry * sn
            lat = ry * cn - rx * sn
            if abs(lon) <= hl and abs(lat) <= hw:
                inside = True
        if inside:
            t = t_idx[h]
            occupied[p, t, k] = True
            value = velocity[a, 0] * cos[p, k] + (0.0 + velocity[a, 1] * sin[p, k])
            current = lead_speed[p, t, k]
            lead_speed[p, t, k] = current if (current < value or current != current) else value
