"""The screen of joint position readings: a reading that stops while its velocity moves is
replaced by the velocity's integral; healthy noisy readings are left alone. The joints'
motion over a step weighs the readings and the velocities by their noise."""

import numpy as np

from drake_inhand.estimation.joint_readings import fused_joint_displacement, screen_readings

THRESHOLD, TAU = 0.1, 0.5


def run(q_true, v_true, readings, dt, sigma_q=0.002, sigma_v=0.02, seed=0):
    rng = np.random.default_rng(seed)
    n, m = q_true.shape
    q_dr, suspect, v_prev = readings[0].copy(), np.zeros(m, bool), v_true[0]
    used_all, suspect_all = [readings[0]], [suspect]
    for k in range(1, n):
        v = v_true[k] + rng.normal(scale=sigma_v, size=m)
        q = readings[k] + rng.normal(scale=sigma_q, size=m)
        used, q_dr, suspect = screen_readings(q, v, v_prev, dt, q_dr, suspect, THRESHOLD,
                                              TAU, 1.5 * dt)
        v_prev = v
        used_all.append(used)
        suspect_all.append(suspect)
    return np.array(used_all), np.array(suspect_all)


def test_a_stuck_reading_of_a_turning_joint_is_replaced_by_its_velocity_integral():
    dt = 0.05
    t = np.arange(0, 3, dt)
    q_true = np.column_stack([0.5 * np.sin(2 * t), 0.3 + 0 * t])  # joint 0 turns, 1 holds
    v_true = np.column_stack([np.cos(2 * t), 0 * t])
    readings = q_true.copy()
    stuck = t >= 1.0
    readings[stuck, 0] = q_true[np.argmax(stuck), 0]
    used, suspect = run(q_true, v_true, readings, dt)
    assert not suspect[t < 1.0].any() and not suspect[:, 1].any()
    assert suspect[t > 1.4, 0].mean() > 0.9
    # Where it is suspect, the joint used is the truth to within the integration drift.
    late = suspect[:, 0] & (t > 1.4)
    assert np.abs(used[late, 0] - q_true[late, 0]).max() < 0.05
    assert np.abs(readings[late, 0] - q_true[late, 0]).max() > 0.5


def test_healthy_noisy_readings_are_never_suspect_at_1_khz_and_at_50_ms():
    for dt in (0.001, 0.05):
        t = np.arange(0, 5, dt)
        q_true = np.column_stack([np.sin(3 * t + p) for p in range(4)])
        v_true = np.column_stack([3 * np.cos(3 * t + p) for p in range(4)])
        used, suspect = run(q_true, v_true, q_true, dt, sigma_q=0.01, sigma_v=0.1)
        assert not suspect.any(), dt  # 5x the scenarios' noise


def test_a_long_step_is_not_judged_and_restarts_the_dead_reckoning():
    """After a gap, two velocities say nothing about the motion between them: a finger that
    closed and stopped against the object must not look stuck."""
    dt = 0.05
    q, v, v_prev = np.array([1.0]), np.array([0.0]), np.array([3.0])  # stopped after moving
    args = (np.array([0.2]), np.zeros(1, bool), THRESHOLD, TAU, 1.5 * dt)
    used, q_dr, suspect = screen_readings(q, v, v_prev, 0.25, *args)
    assert not suspect[0] and used[0] == q[0] == q_dr[0]
    # The same step judged (were it short enough) would flag the joint.
    assert screen_readings(q, v, v_prev, 0.25, *args[:-1], 1.0)[2][0]


def test_the_joints_motion_weighs_the_position_difference_and_the_velocities_by_their_noise():
    q_a, q_b = np.array([0.0, 1.0]), np.array([0.1, 1.2])
    v_a, v_b = np.array([1.0, 0.0]), np.array([3.0, 2.0])
    dq, trapezoid = q_b - q_a, 0.5 * (v_a + v_b) * 0.05  # [0.1, 0.2] and [0.1, 0.05]
    np.testing.assert_allclose(fused_joint_displacement(q_a, q_b, v_a, v_b, 0.05, 0.0, 0.02), dq)
    np.testing.assert_allclose(fused_joint_displacement(q_a, q_b, v_a, v_b, 0.05, 0.002, 0.0),
                               trapezoid)
    # Variances 2σ_q² = 8e-6 and (σ_v Δt)² = 1e-6: the trapezoid gets 8/9 of the weight.
    np.testing.assert_allclose(fused_joint_displacement(q_a, q_b, v_a, v_b, 0.05, 0.002, 0.02),
                               (dq + 8.0 * trapezoid) / 9.0)
