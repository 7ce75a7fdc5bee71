"""Tests of drake_inhand.estimation.se3: Exp/Log on SO(3), the retract/local pair and its
conventions."""

import numpy as np
import pytest
from pydrake.common.eigen_geometry import AngleAxis
from pydrake.math import RigidTransform, RotationMatrix

from drake_inhand.estimation.se3 import (
    exp_so3,
    local,
    log_so3,
    orthonormalize,
    retract,
    rotation_angle,
    skew,
)


def random_unit_vectors(count, seed):
    vectors = np.random.default_rng(seed).normal(size=(count, 3))
    return vectors / np.linalg.norm(vectors, axis=1, keepdims=True)


def random_pose(rng):
    axis = rng.normal(size=3)
    angle = rng.uniform(0.0, np.pi)
    R = RotationMatrix(AngleAxis(angle, axis / np.linalg.norm(axis)))
    return RigidTransform(R, rng.normal(scale=0.1, size=3))


# Every branch of exp_so3/log_so3: tiny angles (series), ordinary ones, and the last 1e-4 rad
# before π where the axis comes from the symmetric part.
ANGLES = [0.0, 1e-12, 1e-9, 1e-7, 1e-5, 0.3, 1.0, 2.5] + [
    pytest.param(np.pi - gap, id=f"pi-{gap:g}") for gap in (1e-3, 5e-5, 1e-5)
]


@pytest.mark.parametrize("angle", ANGLES)
def test_exp_so3_equals_drake_angle_axis(angle):
    for axis in random_unit_vectors(5, seed=1):
        expected = RotationMatrix(AngleAxis(angle, axis)).matrix()
        np.testing.assert_allclose(exp_so3(angle * axis), expected, atol=1e-14)


@pytest.mark.parametrize("angle", ANGLES)
def test_log_of_exp_returns_the_rotation_vector(angle):
    for axis in random_unit_vectors(5, seed=2):
        w = angle * axis
        # A log built on atan2 and the symmetric part of R recovers w to ~1e-13 at every
        # angle below π; 1e-9 leaves room and still catches a wrong axis near π.
        np.testing.assert_allclose(log_so3(exp_so3(w)), w, atol=1e-9, rtol=0)


def test_exp_of_log_returns_the_rotation():
    rng = np.random.default_rng(3)
    for _ in range(50):
        R = random_pose(rng).rotation().matrix()
        np.testing.assert_allclose(exp_so3(log_so3(R)), R, atol=1e-12)


def test_log_of_a_half_turn_has_angle_pi():
    for axis in random_unit_vectors(5, seed=4):
        R = RotationMatrix(AngleAxis(np.pi, axis)).matrix()
        w = log_so3(R)
        # At exactly π, arccos of the trace is only good to ~sqrt(1e-16) = 1e-8.
        assert np.linalg.norm(w) == pytest.approx(np.pi, abs=1e-7)
        # ±axis both describe a half turn.
        assert abs(w @ axis) == pytest.approx(np.pi, abs=1e-7)


def test_skew_times_v_is_the_cross_product():
    rng = np.random.default_rng(5)
    for _ in range(20):
        w, v = rng.normal(size=(2, 3))
        np.testing.assert_allclose(skew(w) @ v, np.cross(w, v), atol=1e-15)
        np.testing.assert_array_equal(skew(w), -skew(w).T)


@pytest.mark.parametrize("angle", [0.0, 1e-6, 0.7, 2.0, np.pi - 1e-3, np.pi])
def test_rotation_angle_of_angle_axis(angle):
    for axis in random_unit_vectors(3, seed=6):
        R = RotationMatrix(AngleAxis(angle, axis)).matrix()
        # arccos of the trace loses precision near 0 and π: ~sqrt(1e-16) = 1e-8 at worst.
        assert rotation_angle(R) == pytest.approx(angle, abs=1e-7)


def test_local_inverts_retract():
    rng = np.random.default_rng(7)
    for _ in range(50):
        X = random_pose(rng)
        delta = np.concatenate([rng.normal(scale=0.1, size=3), rng.uniform(-1.5, 1.5, size=3)])
        np.testing.assert_allclose(local(X, retract(X, delta)), delta, atol=1e-12)


def test_retract_inverts_local():
    rng = np.random.default_rng(8)
    for _ in range(50):
        X, Y = random_pose(rng), random_pose(rng)
        Z = retract(X, local(X, Y))
        np.testing.assert_allclose(Z.GetAsMatrix4(), Y.GetAsMatrix4(), atol=1e-10)


def test_retract_adds_translation_and_applies_exp_on_the_left():
    rng = np.random.default_rng(9)
    X = random_pose(rng)
    dp, dtheta = np.array([0.01, -0.02, 0.03]), np.array([0.4, -0.2, 0.9])
    Y = retract(X, np.concatenate([dp, dtheta]))
    angle = np.linalg.norm(dtheta)
    R_left = RotationMatrix(AngleAxis(angle, dtheta / angle)).multiply(X.rotation())
    R_right = X.rotation().multiply(RotationMatrix(AngleAxis(angle, dtheta / angle)))
    np.testing.assert_allclose(Y.rotation().matrix(), R_left.matrix(), atol=1e-14)
    # The two conventions really differ here, so the check above can tell them apart.
    assert np.abs(R_left.matrix() - R_right.matrix()).max() > 0.1
    np.testing.assert_allclose(Y.translation(), X.translation() + dp, atol=1e-15)


def test_retract_of_zero_is_the_identity():
    X = random_pose(np.random.default_rng(10))
    Y = retract(X, np.zeros(6))
    np.testing.assert_allclose(Y.GetAsMatrix4(), X.GetAsMatrix4(), atol=1e-15)


def test_orthonormalize_returns_the_nearest_proper_rotation():
    rng = np.random.default_rng(11)
    for _ in range(20):
        R = random_pose(rng).rotation().matrix()
        perturbed = R + rng.normal(scale=1e-3, size=(3, 3))
        fixed = orthonormalize(perturbed)
        np.testing.assert_allclose(fixed.T @ fixed, np.eye(3), atol=1e-14)
        assert np.linalg.det(fixed) == pytest.approx(1.0, abs=1e-14)
        # Nearest in the Frobenius norm: at least as close to the input as R itself.
        assert np.linalg.norm(fixed - perturbed) <= np.linalg.norm(R - perturbed) + 1e-15
        assert np.abs(fixed - R).max() < 1e-2


def test_orthonormalize_keeps_an_exact_rotation():
    R = random_pose(np.random.default_rng(12)).rotation().matrix()
    np.testing.assert_allclose(orthonormalize(R), R, atol=1e-15)


def test_orthonormalize_of_a_reflection_is_a_proper_rotation():
    reflection = np.diag([1.0, 1.0, -1.0]) + 1e-4
    fixed = orthonormalize(reflection)
    assert np.linalg.det(fixed) == pytest.approx(1.0, abs=1e-14)
    np.testing.assert_allclose(fixed.T @ fixed, np.eye(3), atol=1e-14)
