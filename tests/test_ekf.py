"""Tests of drake_inhand.estimation.ekf: the Joseph/Cholesky update equals the textbook
Kalman filter, keeps P symmetric positive definite, gates outliers and never raises on bad
measurements."""

import numpy as np
import pytest

from drake_inhand.estimation.ekf import (
    augment,
    chi2_gate,
    is_symmetric_positive_definite,
    nees,
    predict_covariance,
    reinitialise,
    remove,
    transform,
    update,
)


def random_spd(rng, n, scale=1.0):
    A = rng.normal(size=(n, n))
    return scale * (A @ A.T + 0.1 * np.eye(n))


def constant_velocity_model(dt=0.1, acceleration_density=0.5, position_noise=0.2):
    """State [px, py, vx, vy], white-noise acceleration, position measured."""
    F = np.eye(4)
    F[0, 2] = F[1, 3] = dt
    Q_axis = acceleration_density * np.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]])
    Q = np.zeros((4, 4))
    Q[np.ix_([0, 2], [0, 2])] = Q_axis
    Q[np.ix_([1, 3], [1, 3])] = Q_axis
    H = np.hstack([np.eye(2), np.zeros((2, 2))])
    R = position_noise**2 * np.eye(2)
    return F, Q, H, R


def test_linear_gaussian_case_equals_closed_form_kalman_filter():
    F, Q, H, R = constant_velocity_model()
    rng = np.random.default_rng(1)
    truth = np.array([0.0, 0.0, 1.0, -0.5])
    x = x_ref = np.array([0.5, -0.5, 0.0, 0.0])
    P = P_ref = np.diag([1.0, 1.0, 4.0, 4.0])
    filter_errors, measurement_errors = [], []
    for _ in range(200):
        truth = F @ truth + rng.multivariate_normal(np.zeros(4), Q)
        z = H @ truth + rng.multivariate_normal(np.zeros(2), R)

        x = F @ x
        P = predict_covariance(P, Q, F)
        result = update(P, z - H @ x, H, R)
        assert result.accepted and result.reason == ""
        x = x + result.delta
        P = result.P

        x_ref = F @ x_ref
        P_ref = F @ P_ref @ F.T + Q
        K = P_ref @ H.T @ np.linalg.inv(H @ P_ref @ H.T + R)
        x_ref = x_ref + K @ (z - H @ x_ref)
        P_ref = (np.eye(4) - K @ H) @ P_ref

        np.testing.assert_allclose(x, x_ref, rtol=0, atol=1e-10)
        np.testing.assert_allclose(P, P_ref, rtol=0, atol=1e-10)
        filter_errors.append(np.linalg.norm(x[:2] - truth[:2]))
        measurement_errors.append(np.linalg.norm(z - H @ truth))
    # The filter is worth running: its position error is well below the raw measurement's.
    rms = lambda errors: np.sqrt(np.mean(np.square(errors[50:])))  # noqa: E731
    assert rms(filter_errors) < 0.7 * rms(measurement_errors)


def test_predict_covariance_is_F_P_Ft_plus_Q_and_exactly_symmetric():
    rng = np.random.default_rng(2)
    P, Q = random_spd(rng, 5), random_spd(rng, 5, 0.01)
    F = np.eye(5) + 0.3 * rng.normal(size=(5, 5))
    P_bar = predict_covariance(P, Q, F)
    np.testing.assert_allclose(P_bar, F @ P @ F.T + Q, rtol=1e-13)
    assert np.array_equal(P_bar, P_bar.T)
    np.testing.assert_allclose(predict_covariance(P, Q), P + Q, rtol=1e-15)


def random_measurement(rng, P):
    """Random H (k, n), a third of them rank-deficient, random R and an innovation."""
    n = P.shape[0]
    k = int(rng.integers(1, 8))
    kind = rng.integers(3)
    if kind == 0:
        H = rng.normal(size=(k, n))
    elif kind == 1:  # rank 1: every row a multiple of one row
        H = rng.normal(size=(k, 1)) @ rng.normal(size=(1, n))
    else:  # columns missing (unobserved states) and a repeated row
        H = rng.normal(size=(k, n)) * (rng.random(n) < 0.5)
        H[-1] = H[0]
    R = random_spd(rng, k, 10.0 ** rng.uniform(-4, 1))
    innovation = rng.normal(size=k) * 10.0 ** rng.uniform(-2, 1)
    return innovation, H, R


def test_covariance_stays_symmetric_positive_definite_over_many_random_steps():
    rng = np.random.default_rng(3)
    n = 6
    P, Q_c = np.eye(n), np.diag(rng.uniform(0.01, 1.0, n))
    dt = 0.01
    counts = {"": 0, "gate": 0}
    min_eigenvalue = np.inf
    gates = {k: chi2_gate(k) for k in range(1, 8)}  # scipy's ppf costs more than an update
    for step in range(100_000):
        F = np.eye(n) + 0.01 * rng.normal(size=(n, n))
        P = predict_covariance(P, Q_c * dt, F)
        innovation, H, R = random_measurement(rng, P)
        gate = gates[len(innovation)] if rng.random() < 0.5 else None
        result = update(P, innovation, H, R, gate)
        counts[result.reason] += 1
        P = result.P
        if step % 50 == 0:  # a contact appears or disappears
            if n < 24 and (n == 6 or rng.random() < 0.5):
                P, Q_c = augment(P, Q_c, random_spd(rng, 3, 0.1), np.diag(rng.uniform(0, 1, 3)))
                n += 3
            else:
                first = 6 + 3 * int(rng.integers((n - 6) // 3))
                P, Q_c = remove(P, Q_c, range(first, first + 3))
                n -= 3
        assert P.shape == Q_c.shape == (n, n)
        assert np.array_equal(P, P.T), f"step {step}: P not symmetric"
        assert np.isfinite(P).all(), f"step {step}: P not finite"
        np.linalg.cholesky(P)  # raises at the first step P is not positive definite
        if step % 1000 == 0:
            min_eigenvalue = min(min_eigenvalue, np.linalg.eigvalsh(P)[0])
    assert min_eigenvalue > 0
    assert np.linalg.eigvalsh(P)[0] > 0
    # Both branches were exercised.
    assert counts[""] > 50_000 and counts["gate"] > 1_000


def measurement_setup(seed=4, n=6, k=3):
    rng = np.random.default_rng(seed)
    return rng, random_spd(rng, n), rng.normal(size=(k, n)), random_spd(rng, k, 0.1)


def test_nis_is_innovation_weighted_by_inverse_S():
    rng, P, H, R = measurement_setup()
    innovation = rng.normal(size=3)
    result = update(P, innovation, H, R)
    S = H @ P @ H.T + R
    np.testing.assert_allclose(result.S, S, rtol=1e-13)
    assert result.nis == pytest.approx(innovation @ np.linalg.solve(S, innovation), rel=1e-12)
    assert result.dof == 3
    np.testing.assert_array_equal(result.innovation, innovation)


def test_gate_rejects_an_outlier_and_accepts_a_normal_measurement():
    rng, P, H, R = measurement_setup()
    S = H @ P @ H.T + R
    L = np.linalg.cholesky(S)
    gate = chi2_gate(3)
    normal = L @ np.array([0.5, -0.3, 0.2])  # NIS 0.38
    outlier = L @ np.array([10.0, 0.0, 0.0])  # NIS 100 > 16.27

    accepted = update(P, normal, H, R, gate)
    assert accepted.accepted and accepted.reason == ""
    assert accepted.nis == pytest.approx(0.38, rel=1e-10)
    assert np.linalg.norm(accepted.delta) > 0
    assert np.trace(accepted.P) < np.trace(P)

    rejected = update(P, outlier, H, R, gate)
    assert not rejected.accepted and rejected.reason == "gate"
    assert rejected.nis == pytest.approx(100.0, rel=1e-10)
    np.testing.assert_array_equal(rejected.P, P)
    np.testing.assert_array_equal(rejected.delta, np.zeros(6))


def test_nis_of_consistent_measurements_has_mean_dof():
    rng, P, H, R = measurement_setup(k=4)
    draws = 20_000
    errors = rng.multivariate_normal(np.zeros(6), P, size=draws)
    noise = rng.multivariate_normal(np.zeros(4), R, size=draws)
    gate = chi2_gate(4, 0.95)
    results = [update(P, H @ e + v, H, R, gate) for e, v in zip(errors, noise, strict=True)]
    nis = np.array([r.nis for r in results])
    # χ²(4) has mean 4 and variance 8: the sample mean is within 5 standard errors of 4.
    assert abs(nis.mean() - 4.0) < 5.0 * np.sqrt(8.0 / draws)
    acceptance = np.mean([r.accepted for r in results])
    assert abs(acceptance - 0.95) < 5.0 * np.sqrt(0.95 * 0.05 / draws)


@pytest.mark.parametrize("where", ["innovation", "H", "R", "P"])
@pytest.mark.parametrize("value", [np.nan, np.inf])
def test_non_finite_input_is_rejected_without_exception(where, value):
    _, P, H, R = measurement_setup()
    inputs = {"P": P.copy(), "innovation": np.ones(3), "H": H.copy(), "R": R.copy()}
    inputs[where].flat[0] = value
    result = update(**inputs, gate=chi2_gate(3))
    assert not result.accepted and result.reason == "non-finite"
    np.testing.assert_array_equal(result.delta, np.zeros(6))
    assert result.P is inputs["P"]
    assert not np.isnan(result.nis)


@pytest.mark.parametrize("R_scale", [-10.0, 0.0])
def test_innovation_covariance_not_positive_definite_is_rejected(R_scale):
    _, P, H, _ = measurement_setup()
    H_zero = np.zeros_like(H) if R_scale == 0.0 else H  # S = 0 (singular) or indefinite
    R = R_scale * np.eye(3)
    result = update(P, np.ones(3), H_zero, R)
    assert not result.accepted and result.reason == "not positive definite"
    np.testing.assert_array_equal(result.delta, np.zeros(6))
    np.testing.assert_array_equal(result.P, P)
    assert np.isfinite(result.delta).all() and not np.isnan(result.nis)


def test_update_rejects_mismatched_shapes_with_a_clear_error():
    _, P, H, R = measurement_setup()
    with pytest.raises(ValueError, match=r"H \(3, 5\)"):
        update(P, np.ones(3), H[:, :5], R)


def test_augment_places_new_block_uncorrelated_and_remove_inverts_it():
    rng = np.random.default_rng(5)
    P, Q_c = random_spd(rng, 6), random_spd(rng, 6)
    P_new, Q_c_new = random_spd(rng, 3), np.diag([1.0, 2.0, 3.0])
    P_aug, Q_aug = augment(P, Q_c, P_new, Q_c_new)
    assert P_aug.shape == Q_aug.shape == (9, 9)
    np.testing.assert_array_equal(P_aug[:6, :6], P)
    np.testing.assert_array_equal(P_aug[6:, 6:], P_new)
    np.testing.assert_array_equal(Q_aug[:6, :6], Q_c)
    np.testing.assert_array_equal(Q_aug[6:, 6:], Q_c_new)
    assert not P_aug[:6, 6:].any() and not P_aug[6:, :6].any()
    assert not Q_aug[:6, 6:].any() and not Q_aug[6:, :6].any()

    P_back, Q_back = remove(P_aug, Q_aug, [6, 7, 8])
    np.testing.assert_array_equal(P_back, P)
    np.testing.assert_array_equal(Q_back, Q_c)

    # Removing a middle block keeps the rest, correlations included.
    P_mid, _ = remove(P, Q_c, [2, 3])
    np.testing.assert_array_equal(P_mid, P[np.ix_([0, 1, 4, 5], [0, 1, 4, 5])])
    with pytest.raises(IndexError):
        remove(P, Q_c, [6])
    # Starting from an empty state works too.
    P_first, _ = augment(np.zeros((0, 0)), np.zeros((0, 0)), P_new, Q_c_new)
    np.testing.assert_array_equal(P_first, P_new)


def test_augment_with_a_sensitivity_is_the_covariance_of_g_x_plus_w():
    """x_new = G x + w: sampled, the joint covariance is [[P, P Gᵀ], [G P, G P Gᵀ + P_w]]."""
    rng = np.random.default_rng(6)
    P, Q_c = random_spd(rng, 6), np.eye(6)
    P_w, G = random_spd(rng, 2, 0.1), rng.normal(size=(2, 6))
    P_aug, Q_aug = augment(P, Q_c, P_w, np.eye(2), G)
    np.testing.assert_allclose(P_aug[6:, :6], G @ P, rtol=1e-12)
    np.testing.assert_allclose(P_aug[6:, 6:], G @ P @ G.T + P_w, rtol=1e-12)
    assert np.array_equal(P_aug, P_aug.T) and is_symmetric_positive_definite(P_aug)
    assert not Q_aug[:6, 6:].any()
    x = rng.multivariate_normal(np.zeros(6), P, size=200_000)
    w = rng.multivariate_normal(np.zeros(2), P_w, size=len(x))
    sampled = np.cov(np.hstack([x, x @ G.T + w]).T)
    np.testing.assert_allclose(sampled, P_aug, atol=0.03 * np.abs(P_aug).max())


def test_reinitialise_equals_remove_then_augment_and_rejects_self_dependence():
    rng = np.random.default_rng(7)
    P = random_spd(rng, 9)
    P_w, G_pose = random_spd(rng, 2, 0.1), rng.normal(size=(2, 6))
    G = np.zeros((2, 9))
    G[:, :6] = G_pose
    again = reinitialise(P, [6, 7], P_w, G)
    # The same as dropping entries 6, 7 and appending them anew (then moving them back).
    kept, _ = remove(P, np.eye(9), [6, 7])
    G_kept = np.zeros((2, 7))
    G_kept[:, :6] = G_pose
    appended, _ = augment(kept, np.eye(7), P_w, np.eye(2), G_kept)
    order = [0, 1, 2, 3, 4, 5, 7, 8, 6]
    np.testing.assert_allclose(again, appended[np.ix_(order, order)], rtol=1e-12, atol=1e-15)
    assert is_symmetric_positive_definite(again)
    G[0, 6] = 1.0
    with pytest.raises(ValueError, match="must not depend"):
        reinitialise(P, [6, 7], P_w, G)


def test_transform_is_the_covariance_of_the_mapped_entries():
    rng = np.random.default_rng(8)
    P = random_spd(rng, 7)
    A = rng.normal(size=(3, 3))
    indices = [1, 4, 5]
    T = np.eye(7)
    T[np.ix_(indices, indices)] = A
    np.testing.assert_allclose(transform(P, indices, A), T @ P @ T.T, atol=1e-12)
    np.testing.assert_array_equal(transform(P, indices, np.eye(3)), P)


def test_chi2_gate_matches_table_values():
    assert chi2_gate(1, 0.95) == pytest.approx(3.841458820694124, rel=1e-12)
    assert chi2_gate(2, 0.99) == pytest.approx(9.210340371976184, rel=1e-12)
    assert chi2_gate(3) == pytest.approx(16.26623619623813, rel=1e-12)


def test_is_symmetric_positive_definite():
    rng = np.random.default_rng(6)
    P = random_spd(rng, 4)
    assert is_symmetric_positive_definite(P)
    assert is_symmetric_positive_definite(1e-20 * P)  # the tolerance is relative
    asymmetric = P.copy()
    asymmetric[0, 1] += 1e-3
    assert not is_symmetric_positive_definite(asymmetric)
    assert not is_symmetric_positive_definite(1e-20 * asymmetric)
    assert not is_symmetric_positive_definite(np.diag([1.0, 1.0, 0.0, 1.0]))  # singular
    assert not is_symmetric_positive_definite(np.diag([1.0, -1.0, 1.0, 1.0]))
    assert not is_symmetric_positive_definite(np.full((4, 4), np.nan))
    assert not is_symmetric_positive_definite(np.ones((4, 3)))


def test_nees_equals_solve_and_has_mean_n_for_consistent_errors():
    rng = np.random.default_rng(7)
    P = random_spd(rng, 6)
    error = rng.normal(size=6)
    assert nees(error, P) == pytest.approx(error @ np.linalg.solve(P, error), rel=1e-12)
    draws = 20_000
    values = [nees(e, P) for e in rng.multivariate_normal(np.zeros(6), P, size=draws)]
    assert abs(np.mean(values) - 6.0) < 5.0 * np.sqrt(12.0 / draws)


def test_joseph_form_keeps_a_very_accurate_measurement_positive_definite():
    # R far below P: K H rounds to exactly 1 in the measured direction, so the standard form
    # (I − K H) P leaves a zero variance there; the Joseph form keeps K R Kᵀ ≈ R.
    P = np.array([[4.0, 1.0], [1.0, 2.0]])
    H = np.array([[1.0, 0.0]])
    R = np.array([[1e-20]])
    K = P @ H.T / (4.0 + 1e-20)
    assert ((np.eye(2) - K @ H) @ P)[0, 0] == 0.0  # the case does bite the standard form
    result = update(P, np.array([0.1]), H, R)
    assert is_symmetric_positive_definite(result.P)
    # Exact posterior: var(x0) = 4R / (4 + R) ≈ R, cov(x0, x1) ≈ R / 4, var(x1) = 2 − 1/4.
    np.testing.assert_allclose(result.P, [[1e-20, 2.5e-21], [2.5e-21, 1.75]], rtol=1e-12)
    np.testing.assert_allclose(result.delta, [0.1, 0.025], rtol=1e-12)
