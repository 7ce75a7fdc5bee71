"""The backends' pose arithmetic: the prediction recovers a rigid motion of sticking fingers
and the retraction is Drake's rotation, in numpy and compiled; the compiled kernels equal
the numpy reference (grasp_models, se3)."""

import numpy as np
import pytest
from pydrake.common.eigen_geometry import AngleAxis
from pydrake.math import RotationMatrix

from drake_inhand.estimation import grasp_models as gm
from drake_inhand.estimation import motion_kernel
from drake_inhand.estimation.backends import CompiledBackend, NumpyBackend
from drake_inhand.estimation.se3 import exp_so3, renormalize

BACKENDS = [NumpyBackend(), CompiledBackend()]
NAMES = [backend.name for backend in BACKENDS]


def random_rotation(rng):
    return exp_so3(rng.normal(size=3))


@pytest.mark.parametrize("backend", BACKENDS, ids=NAMES)
@pytest.mark.parametrize("n", [3, 4, 12])
def test_the_prediction_follows_fingers_that_stick_to_the_object(backend, n):
    """Finger points moved rigidly with the object by a twist (v, ω) over the step: the
    prediction recovers the twist and moves the pose by it, p + v and Exp(ω) R."""
    rng = np.random.default_rng(n)
    for _ in range(10):
        R_PO, p_PO = random_rotation(rng), rng.normal(scale=0.05, size=3)
        p_PCf = p_PO + rng.normal(scale=0.03, size=(n, 3))
        v, w = rng.normal(scale=1e-3, size=3), rng.normal(scale=1e-2, size=3)
        J = rng.normal(scale=0.05, size=(3 * n, 3 * n + 4))  # full row rank
        target = np.concatenate([v + np.cross(w, r) for r in p_PCf - p_PO])
        qdot = np.linalg.lstsq(J, target, rcond=None)[0]
        R, p = backend.predict_pose(R_PO, p_PO, p_PCf, J, qdot, 0.0)
        np.testing.assert_allclose(p, p_PO + v, rtol=0, atol=1e-15)
        np.testing.assert_allclose(R, exp_so3(w) @ R_PO, rtol=0, atol=1e-14)
        np.testing.assert_allclose(R.T @ R, np.eye(3), rtol=0, atol=1e-15)


@pytest.mark.parametrize("backend", BACKENDS, ids=NAMES)
def test_the_rotation_retraction_is_drakes_angle_axis_rotation(backend):
    rng = np.random.default_rng(0)
    for scale in (1e-10, 1e-3, 1.0, 3.0):
        for _ in range(20):
            R, w = random_rotation(rng), scale * rng.normal(size=3)
            turn = RotationMatrix(AngleAxis(np.linalg.norm(w), w / np.linalg.norm(w)))
            np.testing.assert_allclose(backend.rotate(R, w), turn.matrix() @ R, rtol=0,
                                       atol=1e-13)


@pytest.mark.parametrize("n, damping", [(1, 0.0), (1, 0.04), (2, 0.04), (4, 0.0), (4, 0.04),
                                        (12, 0.04)])
def test_predict_pose_is_the_motion_model(n, damping):
    """Two contacts without damping leave the turn about their line to round-off, in either
    implementation: not compared."""
    rng = np.random.default_rng(10 * n + int(100 * damping))
    for _ in range(20):
        R_PO, p_PO = random_rotation(rng), rng.normal(scale=0.05, size=3)
        p_PCf = p_PO + rng.normal(scale=0.03, size=(n, 3))
        J = rng.normal(scale=0.05, size=(3 * n, 16))
        qdot = rng.normal(scale=0.01, size=16)
        v, w = gm.object_twist(p_PO, p_PCf, J, qdot, damping)
        R_expected, p_expected = gm.predict_pose(R_PO, p_PO, v, w, 1.0)
        R, p = motion_kernel.predict_pose(R_PO, p_PO, p_PCf, J, qdot, damping)
        np.testing.assert_allclose(R, R_expected, rtol=0, atol=1e-12)
        np.testing.assert_allclose(p, p_expected, rtol=0, atol=1e-12)
        # One contact moves the object without turning it; more turn it.
        assert (np.abs(R - R_PO).max() > 1e-6) == (n > 1)


def test_rotate_is_exp_so3_then_renormalize():
    rng = np.random.default_rng(0)
    for scale in (1e-10, 1e-3, 1.0, 3.0):
        for _ in range(20):
            R, w = random_rotation(rng), scale * rng.normal(size=3)
            np.testing.assert_allclose(motion_kernel.rotate(R, w),
                                       renormalize(exp_so3(w) @ R), rtol=0, atol=1e-13)
