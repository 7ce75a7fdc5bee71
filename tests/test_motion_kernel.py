"""The compiled pose arithmetic against the numpy reference (grasp_models, se3)."""

import numpy as np
import pytest

from drake_inhand.estimation import grasp_models as gm
from drake_inhand.estimation import motion_kernel
from drake_inhand.estimation.se3 import exp_so3, renormalize


def random_rotation(rng):
    return exp_so3(rng.normal(size=3))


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
