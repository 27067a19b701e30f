"""The oracle's simulator: NAVSIM's LQR tracker + kinematic bicycle, written plainly.

Per-step Python loops and explicit matrices, from ``spec/epdms_navsim.md`` §1-2; shares no code with
``navscore_ros.core.sim`` (the fast path's batched simulator, checked against this one to ~1e-9).
Also the vehicle constants (Chrysler Pacifica, NAVSIM's ego) the oracle's geometry uses.
"""

from __future__ import annotations

import math

import numpy as np

DT = 0.1
WHEEL_BASE = 3.089
HALF_LENGTH = 2.588  # ego box: length 5.176 m
HALF_WIDTH = 1.1485  # ego box: width 2.297 m
CENTER_OFFSET = 1.461  # rear axle -> box centre
FRONT_BUMPER = CENTER_OFFSET + HALF_LENGTH  # rear axle -> front bumper: 4.049 m


def wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


# ----------------------------------------------------------------------------------------- simulator
def resample(poses: np.ndarray) -> np.ndarray:
    """8 poses at 0.5 s -> 41 reference poses at 0.1 s, current pose (0, 0, 0) prepended."""
    knots_t = [0.0] + [0.5 * (k + 1) for k in range(len(poses))]
    knots = [(0.0, 0.0, 0.0)] + [tuple(float(v) for v in p) for p in poses]
    headings = [k[2] for k in knots]
    # np.unwrap's rule, written out: a step is corrected only when |step| > pi (a step of exactly +pi stays)
    unwrapped = [headings[0]]
    correction = 0.0
    for prev, h in zip(headings[:-1], headings[1:], strict=True):
        step = h - prev
        if abs(step) >= math.pi:
            wrapped = (step + math.pi) % (2 * math.pi) - math.pi
            if wrapped == -math.pi and step > 0:
                wrapped = math.pi
            correction += wrapped - step
        unwrapped.append(h + correction)
    out = []
    for i in range(41):
        t = min(i * DT, knots_t[-1])
        j = 0
        while j < len(knots_t) - 2 and knots_t[j + 1] <= t:
            j += 1
        f = (t - knots_t[j]) / (knots_t[j + 1] - knots_t[j])
        x = knots[j][0] + f * (knots[j + 1][0] - knots[j][0])
        y = knots[j][1] + f * (knots[j + 1][1] - knots[j][1])
        h = unwrapped[j] + f * (unwrapped[j + 1] - unwrapped[j])
        out.append((x, y, wrap(h)))
    return np.array(out)


def fit_profiles(ref: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Velocity and curvature profiles (40,) by regularised least squares with explicit matrices."""
    m = len(ref) - 1
    # velocity: unknowns [v0, a_0 .. a_{m-2}]
    a_mat = np.zeros((2 * m, m))
    y = np.zeros(2 * m)
    for k in range(m):
        c, s = math.cos(ref[k, 2]), math.sin(ref[k, 2])
        row = np.zeros(m)
        row[0] = DT
        for j in range(k):
            row[1 + j] = DT * DT
        a_mat[2 * k] = c * row
        a_mat[2 * k + 1] = s * row
        y[2 * k] = ref[k + 1, 0] - ref[k, 0]
        y[2 * k + 1] = ref[k + 1, 1] - ref[k, 1]
    # The regulariser NAVSIM actually computes (identified from its golden simulated states; the spec's
    # text reads "first differences of the accelerations"): the accelerations a_0 .. a_{m-4} themselves,
    # plus the difference of the last two.
    r = np.zeros((m - 2, m))
    for i in range(m - 3):
        r[i, 1 + i] = 1.0
    r[m - 3, m - 2] = -1.0
    r[m - 3, m - 1] = 1.0
    x = np.linalg.solve(a_mat.T @ a_mat + 1e-4 * (r.T @ r), a_mat.T @ y)
    v = np.zeros(m)
    for k in range(m):
        v[k] = x[0] + DT * sum(x[1 : 1 + k])
    # curvature: unknowns [k0, kdot_0 .. kdot_{m-2}]
    c_mat = np.zeros((m, m))
    dth = np.zeros(m)
    for k in range(m):
        c_mat[k, 0] = DT * v[k]
        for j in range(k):
            c_mat[k, 1 + j] = DT * v[k] * DT
        dth[k] = wrap(ref[k + 1, 2] - ref[k, 2])
    reg = np.diag([1e-10] + [1e-2] * (m - 1))
    z = np.linalg.solve(c_mat.T @ c_mat + reg, c_mat.T @ dth)
    kappa = np.zeros(m)
    for k in range(m):
        kappa[k] = z[0] + DT * sum(z[1 : 1 + k])
    return v, kappa


def simulate_one(ref: np.ndarray, vel, acc) -> np.ndarray:
    """Track 41 reference poses from the logged ego state: (41, 11) states."""
    v_prof, k_prof = fit_profiles(ref)
    m = len(v_prof)
    s = np.zeros(11)
    s[3], s[4] = vel
    s[5], s[6] = acc
    out = [s.copy()]
    for i in range(40):
        x, y, h, v, a, delta, omega = s[0], s[1], s[2], s[3], s[5], s[7], s[9]
        v_ref = v_prof[min(i + 10, m - 1)]
        if v_ref <= 0.2 and v <= 0.2:
            a_cmd = -0.5 * (v - v_ref)
            rate_cmd = 0.0
        else:
            a_cmd = -(10.0 * 1.0 * (v - v_ref)) / (10.0 * 1.0 + 1.0)
            xr, yr, hr = ref[i]
            dx, dy = x - xr, y - yr
            e = np.array([-dx * math.sin(hr) + dy * math.cos(hr), wrap(h - hr), delta])
            big_a = np.eye(3)
            big_b = np.zeros(3)
            big_g = np.zeros(3)
            for k in range(10):
                vk = v + k * DT * a_cmd
                kap = k_prof[i + k] if i + k < m else k_prof[min(i + 10, m - 1)]
                ak = np.array([[1.0, vk * DT, 0.0], [0.0, 1.0, vk * DT / WHEEL_BASE], [0.0, 0.0, 1.0]])
                bk = np.array([0.0, 0.0, DT])
                gk = np.array([0.0, -vk * kap * DT, 0.0])
                big_a = ak @ big_a
                big_b = ak @ big_b + bk
                big_g = ak @ big_g + gk
            free = big_a @ e + big_g
            free[1] = wrap(free[1])
            free[2] = wrap(free[2])
            q = np.diag([1.0, 10.0, 0.0])
            rate_cmd = -float(big_b @ q @ free) / float(big_b @ q @ big_b + 1.0)
        a_new = a + DT / (DT + 0.2) * (a_cmd - a)
        ideal = delta + DT * rate_cmd
        filt = delta + DT / (DT + 0.05) * (ideal - delta)
        rate = (filt - delta) / DT
        n = np.zeros(11)
        n[0] = x + v * math.cos(h) * DT
        n[1] = y + v * math.sin(h) * DT
        n[2] = wrap(h + v * math.tan(delta) / WHEEL_BASE * DT)
        n[3] = v + a_new * DT
        n[4] = 0.0
        n[5] = a_new
        n[6] = 0.0
        n[7] = min(max(delta + rate * DT, -math.pi / 3), math.pi / 3)
        n[8] = rate
        n[9] = n[3] * math.tan(n[7]) / WHEEL_BASE
        n[10] = (n[9] - omega) / DT
        out.append(n)
        s = n
    return np.array(out)
