"""The consistency numbers of a run: NEES over the scored directions, its χ² interval, and
whether the truth lies inside the 3σ bands."""

import numpy as np
import pytest
from pydrake.math import RigidTransform, RotationMatrix

from drake_inhand.estimation import metrics
from drake_inhand.estimation.se3 import exp_so3, retract

AXIS_O = np.array([0.0, 0.0, 1.0])


def pose(seed=0):
    rng = np.random.default_rng(seed)
    R = exp_so3(rng.normal(size=3))
    return RigidTransform(RotationMatrix(R), rng.normal(scale=0.05, size=3))


@pytest.mark.parametrize("axis", [None, AXIS_O])
def test_observable_basis_is_orthonormal_and_leaves_out_only_the_spin(axis):
    X = pose().GetAsMatrix4()
    B = metrics.observable_basis(X, axis)
    k = 6 if axis is None else 5
    np.testing.assert_allclose(B.T @ B, np.eye(k), atol=1e-12)
    if axis is not None:
        spin = np.concatenate([np.zeros(3), X[:3, :3] @ axis])
        np.testing.assert_allclose(B.T @ spin, 0.0, atol=1e-12)


def test_nees_ignores_the_spin_of_a_symmetric_object_and_counts_the_rest():
    X_est = pose()
    P = np.diag([1e-6] * 3 + [1e-4] * 3)
    a_P = X_est.rotation().matrix() @ AXIS_O
    spun = retract(X_est, np.concatenate([np.zeros(3), 0.5 * a_P]))  # 29° about the axis
    value, dof = metrics.nees(spun.GetAsMatrix4(), X_est.GetAsMatrix4(), P, AXIS_O)
    assert dof == 5 and value == pytest.approx(0.0, abs=1e-12)
    assert metrics.nees(spun.GetAsMatrix4(), X_est.GetAsMatrix4(), P, None)[0] == \
        pytest.approx(0.25 / 1e-4, rel=1e-9)
    moved = retract(X_est, np.array([2e-3, 0, 0, 0, 0, 0]))  # 2σ along x
    assert metrics.nees(moved.GetAsMatrix4(), X_est.GetAsMatrix4(), P, AXIS_O)[0] == \
        pytest.approx(4.0, rel=1e-9)


def test_inside_3sigma_needs_every_component_inside_its_band():
    X_est = pose(1)
    P = np.diag([1e-6] * 3 + [1e-4] * 3)  # σ: 1 mm, 0.01 rad
    X = X_est.GetAsMatrix4()
    inside = retract(X_est, np.array([2.9e-3, -2.9e-3, 0, 0.029, 0, 0])).GetAsMatrix4()
    outside = retract(X_est, np.array([0, 0, 3.1e-3, 0, 0, 0])).GetAsMatrix4()
    assert metrics.inside_3sigma(inside, X, P, None)
    assert not metrics.inside_3sigma(outside, X, P, None)
    assert not metrics.inside_3sigma(outside, X, P, AXIS_O)


def test_consistent_gaussian_errors_give_the_stated_fractions():
    """Errors drawn from P itself: NEES in the 95 % interval ~95 % of the time, and inside
    3σ ~0.9973⁶ = 98.4 %."""
    rng = np.random.default_rng(2)
    X_est = pose(2)
    A = rng.normal(size=(6, 6))
    P = 1e-5 * (A @ A.T + 0.5 * np.eye(6))
    low, high = metrics.nees_interval(6)
    assert (low, high) == pytest.approx((1.2373, 14.4494), abs=1e-4)
    errors = rng.multivariate_normal(np.zeros(6), P, size=4000)
    truths = [retract(X_est, e).GetAsMatrix4() for e in errors]
    X = X_est.GetAsMatrix4()
    nees = np.array([metrics.nees(T, X, P, None)[0] for T in truths])
    assert np.mean((nees >= low) & (nees <= high)) == pytest.approx(0.95, abs=0.012)
    coverage = np.mean([metrics.inside_3sigma(T, X, P, None) for T in truths])
    assert coverage == pytest.approx(0.9973**6, abs=0.006)
    # Claiming half the spread fails both.
    assert np.mean([metrics.inside_3sigma(T, X, P / 4, None) for T in truths]) < 0.8


def test_symmetric_object_scores_do_not_depend_on_the_spin():
    """A 1σ tilt stays a 1σ tilt however far the unobserved spin has gone (the log of the
    whole rotation error mixes the two: NEES 2.4 at a spin of 3.1 rad)."""
    X_est = pose(3)
    P = np.diag([1e-6] * 3 + [1e-4] * 3)
    R_est = X_est.rotation().matrix()
    a_P = R_est @ AXIS_O
    u = np.cross(a_P, [1.0, 0.0, 0.0])
    u /= np.linalg.norm(u)
    tilted = exp_so3(0.01 * u) @ R_est  # 1σ about an axis normal to a
    for spin in (0.0, 0.5, 1.5, 2.5, 3.1):
        R_true = tilted @ exp_so3(spin * AXIS_O)  # spin about the object's own axis
        X_true = np.eye(4)
        X_true[:3, :3], X_true[:3, 3] = R_true, X_est.translation()
        value, _ = metrics.nees(X_true, X_est.GetAsMatrix4(), P, AXIS_O)
        assert value == pytest.approx(1.0, rel=1e-6), spin
        assert metrics.inside_3sigma(X_true, X_est.GetAsMatrix4(), P, AXIS_O)
        # 4σ of tilt is outside, at any spin; ignoring the axis would call the spin an error.
        R_far = exp_so3(0.04 * u) @ R_est @ exp_so3(spin * AXIS_O)
        X_far = X_true.copy()
        X_far[:3, :3] = R_far
        assert not metrics.inside_3sigma(X_far, X_est.GetAsMatrix4(), P, AXIS_O)
    assert not metrics.inside_3sigma(X_true, X_est.GetAsMatrix4(), P, None)


def test_sigma_along_an_error_is_the_covariance_in_its_direction():
    S = np.diag([4.0, 1.0, 0.25])
    assert metrics.sigma_along(np.array([3.0, 0.0, 0.0]), S) == pytest.approx(2.0)
    assert metrics.sigma_along(np.array([0.0, 0.0, -7.0]), S) == pytest.approx(0.5)
    assert metrics.sigma_along(np.array([1.0, 1.0, 0.0]), S) == pytest.approx(np.sqrt(2.5))
    assert metrics.sigma_along(np.zeros(3), S) == pytest.approx(2.0)  # the largest σ


def test_object_frame_errors_name_the_object_axis_that_is_off():
    X_est = pose(3)
    R_PO = X_est.rotation().matrix()
    # The truth: 5° about the estimate's x_O and 2 mm along its y_O.
    X_true = retract(X_est, np.concatenate([2e-3 * R_PO[:, 1], np.radians(5.0) * R_PO[:, 0]]))
    # The filter is sure of everything but the rotation about x_O (σ 10°) and y_O (σ 3 mm).
    S_O = np.diag([1e-8, 9e-6, 1e-8, np.radians(10.0) ** 2, 1e-8, 1e-8])
    A = np.zeros((6, 6))
    A[:3, :3] = A[3:, 3:] = R_PO
    out = metrics.object_frame_errors(X_true.GetAsMatrix4(), X_est.GetAsMatrix4(),
                                      A @ S_O @ A.T)
    np.testing.assert_allclose(out["rotation_error_O_deg"], [5.0, 0.0, 0.0], atol=0.05)
    # In the true frame, turned 5° about x_O from the estimate's: y_O tilts towards z_O.
    np.testing.assert_allclose(out["position_error_O_mm"],
                               [0.0, 2.0 * np.cos(np.radians(5.0)),
                                -2.0 * np.sin(np.radians(5.0))], atol=1e-9)
    np.testing.assert_allclose(out["rotation_sigma_O_deg"][0], 10.0, rtol=0.01)
    np.testing.assert_allclose(out["position_sigma_O_mm"][1], 3.0, rtol=0.01)
    assert max(out["rotation_sigma_O_deg"][1:]) < 0.1 and out["position_sigma_O_mm"][0] < 0.2


def test_false_contacts_name_the_scored_links_held_without_a_true_contact():
    # Links a, b, c over four steps: a true and held; b held at 3 steps, true at 1; c (not
    # felt, so not scored) held throughout with no true contact.
    truth = np.array([[1, 1, 0], [1, 0, 0], [1, 0, 0], [1, 0, 0]], bool)
    estimate = np.array([[1, 1, 1], [1, 1, 1], [1, 1, 1], [1, 0, 1]], bool)
    assert metrics.false_contacts(truth, estimate, ["a", "b", "c"]) == {"b": 0.5, "c": 1.0}
    t = np.arange(4) * 0.05
    X = np.tile(np.eye(4), (4, 1, 1))
    summary = metrics.estimator_metrics(
        t, X, np.tile(np.eye(6), (4, 1, 1)), estimate, np.full(4, 1e-3), {}, truth_t=t,
        in_contact_true=truth, scored_links=np.array([True, True, False]),
        link_names=["a", "b", "c"])
    assert summary["false_contacts"] == {"b": 0.5}
    assert summary["contact_precision"] == pytest.approx(5 / 7)


def test_vision_error_is_the_initial_estimates_error_in_the_true_object_frame():
    # The object turns 30° about z_P; the estimate follows it but keeps the start's 4 mm
    # offset along the object's own x_O, as along an axis that no contact observes.
    t = np.arange(3) * 0.05
    X_true = [RigidTransform(RotationMatrix.MakeZRotation(a), [0.0, 0.02 * a, 0.0])
              for a in np.radians([0.0, 15.0, 30.0])]
    offset = RigidTransform([4e-3, 0.0, 0.0])
    X_est = np.array([(X @ offset).GetAsMatrix4() for X in X_true])
    X_init = X_est[0]
    summary = metrics.estimator_metrics(
        t, X_est, np.tile(np.eye(6), (3, 1, 1)), np.zeros((3, 1), bool), np.full(3, 1e-3), {},
        truth_t=t, X_PO_true=np.array([X.GetAsMatrix4() for X in X_true]), X_PO_init=X_init)
    np.testing.assert_allclose(summary["vision_position_error_O_mm"], [-4.0, 0.0, 0.0],
                               atol=1e-9)
    np.testing.assert_allclose(summary["final_position_error_O_mm"],
                               summary["vision_position_error_O_mm"], atol=1e-9)
    np.testing.assert_allclose(summary["vision_rotation_error_O_deg"], 0.0, atol=1e-9)
    # No tracking ends further off: the start's offset plus the motion.
    assert summary["no_tracking_position_error_mm"] > 10.0
