"""Tests of the NAVSIM simulator (navscore_ros.core.sim).

Measured tolerances (stated in the report, asserted here):
- NAVSIM golden cases: every one of the 11 state columns of every candidate and of the human, all 41
  steps, within 1e-6 of NAVSIM's own states (the golden files are rounded to 1e-6; the largest
  deviation measured is 5.0e-7, i.e. the rounding itself).
- A plain, per-candidate, nuPlan-literal implementation below (explicit least-squares matrices solved
  with lstsq, explicit 10-step composition of the lateral LQR matrices, per-step heading wrap) agrees
  with the fast batched path within 1e-9 on random plans, reversing, stopping and steering-clip cases.
- Straight constant speed: tracked exactly (position error < 1e-9 m, speed exact, zero steering).
- Curves (constant-curvature arcs, from zero steering): lateral deviation from the arc <= 0.75 m at
  10 m/s on a 50 m radius (measured 0.747), <= 1.4 m on 25 m (measured 1.394); speed within 0.035 m/s.
"""

from __future__ import annotations

import numpy as np
import pytest

from navscore_ros.core import oracle, sim
from navscore_ros.core.geometry import wrap_angle
from navscore_ros.core.scene import SceneValidationError
from tests.golden import load_all

DT = 0.1


# ------------------------------------------------------------------------------------------------ helpers
def arc(speed: float, radius: float, n: int = 8, interval: float = 0.5) -> np.ndarray:
    """Poses (n, 3) on a left-turning circle of ``radius`` driven at ``speed`` (straight for radius=inf)."""
    s = speed * interval * np.arange(1, n + 1)
    if np.isinf(radius):
        return np.stack([s, np.zeros(n), np.zeros(n)], axis=-1)
    th = s / radius
    return np.stack([radius * np.sin(th), radius * (1 - np.cos(th)), th], axis=-1)


def plain_profiles(ref: np.ndarray, penalty: str = "navsim") -> tuple[np.ndarray, np.ndarray]:
    """nuPlan's two fits with explicit matrices, solved as stacked least squares with lstsq."""
    disp = np.diff(ref[:, :2], axis=0)
    m = len(disp)
    a = np.zeros((2 * m, m))
    for k in range(m):
        c, s = np.cos(ref[k, 2]), np.sin(ref[k, 2])
        a[2 * k, 0], a[2 * k + 1, 0] = c * DT, s * DT
        a[2 * k, 1:k + 1], a[2 * k + 1, 1:k + 1] = c * DT**2, s * DT**2
    if penalty == "navsim":  # identity rows on a_0..a_{M-4}, then a_{M-2} - a_{M-3}
        r = np.zeros((m - 2, m))
        for j in range(m - 3):
            r[j, j + 1] = 1.0
        r[m - 3, m - 2], r[m - 3, m - 1] = -1.0, 1.0
    else:  # jerk: first differences
        r = np.zeros((m - 2, m))
        for j in range(m - 2):
            r[j, j + 1], r[j, j + 2] = -1.0, 1.0
    sol = np.linalg.lstsq(np.vstack([a, np.sqrt(1e-4) * r]), np.concatenate([disp.reshape(-1), np.zeros(m - 2)]),
                          rcond=None)[0]
    velocity = sol[0] + DT * np.concatenate([[0.0], np.cumsum(sol[1:])])
    dtheta = wrap_angle(np.diff(ref[:, 2]))
    ak = np.zeros((m, m))
    for k in range(m):
        ak[k, 0] = velocity[k] * DT
        ak[k, 1:k + 1] = velocity[k] * DT**2
    prior = np.sqrt(np.diag(np.r_[1e-10, np.full(m - 1, 1e-2)]))
    sol = np.linalg.lstsq(np.vstack([ak, prior]), np.concatenate([dtheta, np.zeros(m)]), rcond=None)[0]
    curvature = sol[0] + DT * np.concatenate([[0.0], np.cumsum(sol[1:])])
    return velocity, curvature


def assert_states_close(got: np.ndarray, want: np.ndarray, atol: float) -> float:
    diff = np.abs(got - want)
    diff[..., 2] = np.abs(wrap_angle(got[..., 2] - want[..., 2]))
    worst = float(diff.max())
    assert worst <= atol, f"max deviation {worst:.3g} > {atol} at {np.unravel_index(np.argmax(diff), diff.shape)}"
    return worst


# --------------------------------------------------------------------------------------- NAVSIM golden
@pytest.fixture(scope="module")
def golden_cases(golden_dir):
    return load_all(golden_dir)


def test_golden_states_match_navsim(golden_cases):
    """NAVSIM's own 41 simulated states of every candidate and human trajectory, within 1e-6."""
    worst = 0.0
    n_rows = 0
    for case in golden_cases:
        scene = case.scene
        states = sim.simulate(case.candidates, scene.ego.velocity, scene.ego.acceleration, case.candidate_interval,
                              token=case.name)
        want = np.stack([row["states"] for row in case.expected])
        worst = max(worst, assert_states_close(states, want, 1e-6))
        n_rows += len(states)
        if case.human is not None:
            human = sim.simulate(scene.human_trajectory, scene.ego.velocity, scene.ego.acceleration, token=case.name)
            worst = max(worst, assert_states_close(human[0], case.human["states"], 1e-6))
            n_rows += 1
    assert n_rows >= 50
    assert worst > 0.0  # compared real numbers


def test_spec_text_jerk_penalty_misses_navsim(golden_cases):
    """The spec's ||Δa||² reading of the velocity fit is a named deviation: it misses NAVSIM by > 1 cm."""
    worst = 0.0
    for case in golden_cases:
        scene = case.scene
        states = sim.simulate(case.candidates, scene.ego.velocity, scene.ego.acceleration,
                              velocity_penalty="jerk")
        want = np.stack([row["states"] for row in case.expected])
        worst = max(worst, float(np.abs(states[..., :2] - want[..., :2]).max()))
    assert worst > 0.01
    with pytest.raises(ValueError, match="velocity penalty"):
        sim.simulate(arc(10, np.inf)[None], [10, 0], [0, 0], velocity_penalty="ridge")


def test_golden_batch_with_reference_and_human_rows(golden_cases):
    """One simulate_poses call over [candidates, reference, human] gives each row its own result."""
    case = next(c for c in golden_cases if c.human is not None)
    scene = case.scene
    ref_cands = sim.reference_poses(case.candidates)
    stacked = np.concatenate([ref_cands, case.reference[None], sim.reference_poses(scene.human_trajectory)])
    states = sim.simulate_poses(stacked, scene.ego.velocity, scene.ego.acceleration)
    assert_states_close(states[:len(ref_cands)], np.stack([r["states"] for r in case.expected]), 1e-6)
    assert_states_close(states[-1], case.human["states"], 1e-6)


# --------------------------------------------------------------------------- plain implementation
def _random_plans(n: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    trajs = sim.random_trajectories(n, seed=seed, speed=8.0)
    trajs[..., :2] += rng.normal(0, 0.3, trajs[..., :2].shape)  # jitter: non-smooth plans
    trajs[..., 2] += rng.normal(0, 0.05, trajs[..., 2].shape)
    vel = np.stack([rng.uniform(0, 15, n), rng.uniform(-0.3, 0.3, n)], axis=-1)
    acc = np.stack([rng.uniform(-3, 2, n), rng.uniform(-0.5, 0.5, n)], axis=-1)
    return trajs, vel, acc


def test_matches_plain_step_by_step_implementation():
    trajs, vel, acc = _random_plans(10, seed=3)
    special = np.stack([
        arc(8, 3.0),  # very tight turn: steering hits the 60 deg clip
        -arc(3, np.inf),  # reversing plan
        np.zeros((8, 3)),  # stand still
        arc(6, -20.0) * np.array([1, 1, 1]),  # right turn (negative radius)
    ])
    special_vel = np.array([[8.0, 0.0], [0.0, 0.0], [0.1, 0.0], [6.0, 0.2]])
    special_acc = np.array([[0.0, 0.0], [0.0, 0.0], [0.0, 0.0], [-1.0, 0.0]])
    trajs = np.concatenate([trajs, special])
    vel = np.concatenate([vel, special_vel])
    acc = np.concatenate([acc, special_acc])
    fast = sim.simulate(trajs, vel, acc)
    for i in range(len(trajs)):
        # the oracle's tracker: one candidate, step by step, as spec §2 describes it (Python floats, 3x3 matrices)
        assert_states_close(fast[i], oracle.simulate_one(oracle.resample(trajs[i]), vel[i], acc[i]), 1e-9)
    assert np.abs(fast[len(trajs) - 4, :, sim.STEERING_ANGLE]).max() == pytest.approx(np.pi / 3)  # clip reached


def test_profiles_match_explicit_least_squares():
    trajs, _, _ = _random_plans(6, seed=11)
    ref = sim.reference_poses(trajs)
    for penalty in ("navsim", "jerk"):
        velocity, curvature = sim.fit_profiles(ref, velocity_penalty=penalty)
        for i in range(len(ref)):
            v_plain, k_plain = plain_profiles(ref[i], penalty)
            np.testing.assert_allclose(velocity[i], v_plain, atol=1e-9)
            np.testing.assert_allclose(curvature[i], k_plain, atol=1e-9)


# -------------------------------------------------------------------------------------- behaviour
def test_straight_constant_speed_is_tracked_exactly():
    for speed in (2.0, 10.0, 25.0):
        st = sim.simulate(arc(speed, np.inf)[None], [speed, 0.0], [0.0, 0.0])[0]
        np.testing.assert_allclose(st[:, 0], speed * DT * np.arange(41), atol=1e-9)
        np.testing.assert_allclose(st[:, [1, 2, 7, 8, 9, 10]], 0.0, atol=1e-12)
        np.testing.assert_allclose(st[:, 3], speed, atol=1e-9)


@pytest.mark.parametrize(("speed", "radius", "max_lateral"), [(10.0, 50.0, 0.75), (10.0, 25.0, 1.4), (15.0, 100.0, 0.7)])
def test_curve_is_tracked_within_measured_tolerance(speed, radius, max_lateral):
    st = sim.simulate(arc(speed, radius)[None], [speed, 0.0], [0.0, 0.0])[0]
    lateral = np.hypot(st[:, 0], st[:, 1] - radius) - radius
    assert np.abs(lateral).max() <= max_lateral
    assert abs(lateral[-1]) < 0.7 * np.abs(lateral).max()  # past its peak, returning onto the arc
    assert np.abs(st[:, 3] - speed).max() < 0.035
    assert np.all(st[5:, sim.STEERING_ANGLE] > 0)  # steering left throughout
    assert st[-1, 2] == pytest.approx(speed * 4.0 / radius, abs=0.06)  # heading follows the arc


def test_stopping_controller_brings_ego_to_rest():
    # a plan that stops at x = 2 m after 1 s from 4 m/s: the 1 s look-ahead tracker brakes late (NAVSIM
    # overshoots such stops by ~2.4 m), then the stopping controller (v_ref, v <= 0.2) decays the speed
    t = 0.5 * np.arange(1, 9)
    x = np.where(t < 1.0, 4.0 * t - 2.0 * t**2, 2.0)
    plan = np.stack([x, np.zeros(8), np.zeros(8)], axis=-1)
    st = sim.simulate(plan[None], [4.0, 0.0], [0.0, 0.0])[0]
    assert np.all(np.diff(st[:, 3]) < 0)  # braking all the way
    assert 0.0 < st[-1, 3] < 0.1
    assert 4.0 < st[-1, 0] < 4.6
    slow = np.flatnonzero(st[:-1, 3] <= 0.2)
    # in the stopping regime the command is -0.5 v: a_{i+1} = a_i + (-0.5 v_i - a_i) / 3
    np.testing.assert_allclose(st[slow + 1, sim.AX], st[slow, sim.AX] + (-0.5 * st[slow, 3] - st[slow, sim.AX]) / 3,
                               atol=1e-12)
    # standing still stays exactly still
    still = sim.simulate(np.zeros((1, 8, 3)), [0.0, 0.0], [0.0, 0.0])[0]
    np.testing.assert_array_equal(still, np.zeros((41, 11)))


def test_negative_speed_is_possible():
    """No speed clamp, as in NAVSIM: a logged hard braking at low speed overshoots into reverse."""
    st = sim.simulate(np.zeros((1, 8, 3)), [0.5, 0.0], [-4.0, 0.0])[0]
    assert st[:, 3].min() < -0.25
    assert st[-1, 0] < 0.0  # it rolled backwards past its start
    rev = sim.simulate((-arc(2.0, np.inf))[None] * np.array([1, 0, 0]), [0.0, 0.0], [0.0, 0.0])[0]
    assert rev[-1, 3] < -1.0 and rev[-1, 0] < -2.0  # a reversing plan is tracked in reverse


def test_logged_acceleration_leaks_into_first_steps():
    straight = arc(10, np.inf)[None]
    braking = sim.simulate(straight, [10.0, 0.0], [-4.0, 0.0])[0]
    assert braking[1, sim.AX] == pytest.approx(-4.0 + (0.0 - -4.0) / 3.0, abs=1e-9)  # filter starts at logged ax
    assert braking[1, 3] < 10.0
    logged = sim.simulate(straight, [10.0, 0.4], [0.0, 0.7])[0]
    assert logged[0, sim.VY] == 0.4 and logged[0, sim.AY] == 0.7  # logged only in state 0
    assert np.all(logged[1:, [sim.VY, sim.AY]] == 0.0)


def test_batch_rows_are_independent():
    trajs, vel, acc = _random_plans(7, seed=5)
    batch = sim.simulate(trajs, vel, acc)
    for i in range(len(trajs)):
        alone = sim.simulate(trajs[i:i + 1], vel[i], acc[i])[0]
        np.testing.assert_allclose(batch[i], alone, rtol=0, atol=1e-12)
    # reversing the batch order permutes the rows and nothing else
    np.testing.assert_allclose(sim.simulate(trajs[::-1], vel[::-1], acc[::-1])[::-1], batch, rtol=0, atol=1e-12)


# -------------------------------------------------------------------------------- reference poses
def test_reference_poses_resample_hold_and_unwrap():
    plan = arc(10, 50.0)
    ref = sim.reference_poses(plan)
    assert ref.shape == (1, 41, 3)
    np.testing.assert_array_equal(ref[0, 0], 0.0)
    np.testing.assert_allclose(ref[0, 5::5], plan, atol=1e-12)  # knots at 0.5 s
    np.testing.assert_allclose(ref[0, 1], plan[0] / 5, atol=1e-12)  # linear between origin and first pose
    # a 2 s plan is held at its last pose
    short = sim.reference_poses(plan[:4])
    np.testing.assert_allclose(short[0, 20:], np.broadcast_to(plan[3], (21, 3)), atol=1e-12)
    # a 0.1 s plan of 40 poses is passed through
    fine = sim.reference_poses(ref[:, 1:], interval=0.1)
    np.testing.assert_allclose(fine, ref, atol=1e-12)
    # headings crossing +-pi are interpolated through pi, not through 0
    cross = np.zeros((1, 8, 3))
    cross[0, :, 2] = [3.0, 3.1, -3.1, -3.0, -3.0, -3.0, -3.0, -3.0]
    cross[0, :, 0] = np.arange(1, 9)
    out = sim.reference_poses(cross)[0, 12:15, 2]  # between 3.1 (t=1.0) and -3.1 (t=1.5)
    assert np.all(np.abs(out) > 3.0)
    assert np.all((out >= -np.pi) & (out < np.pi))


# -------------------------------------------------------------------------------- vehicle and boxes
def test_pacifica_constants_and_footprint():
    p = sim.PACIFICA
    assert (p.width, p.front_length, p.rear_length, p.wheel_base) == (2.297, 4.049, 1.127, 3.089)
    assert p.length == pytest.approx(5.176) and p.half_length == pytest.approx(2.588)
    assert p.half_width == pytest.approx(1.1485) and p.rear_axle_to_center == pytest.approx(1.461)
    assert p.cog_position_from_rear_axle == 1.67
    with pytest.raises(AttributeError):
        p.width = 3.0  # frozen
    corners = sim.footprint_corners(np.zeros(3))
    np.testing.assert_allclose(corners, [[4.049, 1.1485], [-1.127, 1.1485], [-1.127, -1.1485], [4.049, -1.1485]],
                               atol=1e-12)
    # rotated by 90 deg and moved: FL is then front-left in the world (north-west of the centre)
    c90 = sim.footprint_corners(np.array([[10.0, 5.0, np.pi / 2, 3.0]]))[0]
    np.testing.assert_allclose(c90[0], [10.0 - 1.1485, 5.0 + 4.049], atol=1e-12)
    np.testing.assert_allclose(sim.center_of(np.array([10.0, 5.0, np.pi / 2])), [10.0, 6.461], atol=1e-12)
    states = sim.simulate(arc(8, 30.0)[None], [8.0, 0.0], [0.0, 0.0])
    assert sim.footprint_corners(states).shape == (1, 41, 4, 2)
    np.testing.assert_allclose(sim.footprint_corners(states).mean(axis=-2), sim.center_of(states), atol=1e-12)


# ------------------------------------------------------------------------------------ bad input
def test_bad_input_names_the_candidate():
    trajs, vel, acc = _random_plans(5, seed=1)
    bad = trajs.copy()
    bad[3, 2, 1] = np.nan
    with pytest.raises(SceneValidationError, match=r"trajectories\[3\].*non-finite"):
        sim.simulate(bad, vel, acc, token="scene-x")
    with pytest.raises(SceneValidationError, match="scene-x"):
        sim.simulate(bad, vel, acc, token="scene-x")
    with pytest.raises(SceneValidationError, match=r"shape \(5, 7, 3\)"):
        sim.simulate(trajs[:, :7], vel, acc)
    with pytest.raises(SceneValidationError, match="empty"):
        sim.simulate(np.zeros((0, 8, 3)), [1.0, 0.0], [0.0, 0.0])
    ref = sim.reference_poses(trajs)
    ref[4, 40, 2] = np.inf
    with pytest.raises(SceneValidationError, match=r"ref_poses\[4\]"):
        sim.simulate_poses(ref, vel, acc)
    with pytest.raises(SceneValidationError, match=r"shape \(5, 40, 3\)"):
        sim.simulate_poses(ref[:, :40], vel, acc)
    bad_vel = vel.copy()
    bad_vel[2, 0] = np.nan
    with pytest.raises(SceneValidationError, match=r"velocity\[2\]"):
        sim.simulate(trajs, bad_vel, acc)
    with pytest.raises(SceneValidationError, match="velocity"):
        sim.simulate(trajs, np.zeros(3), acc)
    with pytest.raises(SceneValidationError, match="interval"):
        sim.reference_poses(trajs, interval=0.0)
    with pytest.raises(SceneValidationError, match=r"trajectories\[1\]"):
        sim.reference_poses(np.stack([trajs[0], np.full((8, 3), np.nan)]))


def test_bench_simulate_reports_rates():
    from navscore_ros.cli.labeling import bench_simulate

    out = bench_simulate(n_candidates=4, repeats=2)
    assert out["n_candidates"] == 4 and out["repeats"] == 2
    assert out["sims_per_s"] > 0 and out["cpu_ms_per_pool_min"] >= 0
