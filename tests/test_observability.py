"""What contacts observe of the pose: the gap rows, the one-look covariance, and the brush's
unobserved direction in a real grasp."""

import numpy as np
import pytest
from pydrake.math import RigidTransform, RotationMatrix

from drake_inhand.estimation.observability import (
    contact_normal_rows,
    object_frame_sigmas,
    pose_information,
    posterior_pose_covariance,
)
from drake_inhand.estimation.se3 import exp_so3
from drake_inhand.evaluation.benchmarks import observability as bench
from drake_inhand.evaluation.evaluate import RunJob


def test_gap_rows_equal_central_differences_of_the_gap_on_the_manifold():
    rng = np.random.default_rng(3)
    R = exp_so3(rng.normal(size=3))
    p = rng.normal(size=3) * 0.05
    s_O = rng.normal(size=(4, 3)) * 0.03
    n_P = rng.normal(size=(4, 3))
    n_P /= np.linalg.norm(n_P, axis=1, keepdims=True)
    c_P = p + s_O @ R.T

    def gaps(delta):  # the filter's retraction: p + δp, exp(δθ) R
        moved = p + delta[:3] + s_O @ (exp_so3(delta[3:]) @ R).T
        return np.einsum("ki,ki->k", n_P, moved - c_P)

    h = 1e-6
    numeric = np.column_stack([(gaps(h * e) - gaps(-h * e)) / (2 * h) for e in np.eye(6)])
    np.testing.assert_allclose(contact_normal_rows(p, c_P, n_P), numeric, atol=1e-8)


def test_the_posterior_covariance_is_the_inverse_of_the_summed_information():
    rng = np.random.default_rng(5)
    A = rng.normal(size=(6, 6))
    P = A @ A.T + 0.1 * np.eye(6)
    rows = rng.normal(size=(3, 6))  # rank 3: the closed form must not need an invertible I
    information = pose_information(rows, np.array([1e-6, 4e-6, 9e-6]))
    expected = np.linalg.inv(np.linalg.inv(P) + information)
    np.testing.assert_allclose(posterior_pose_covariance(P, information), expected, rtol=1e-7)


def test_a_box_pinched_on_two_opposite_faces_is_observed_only_across_them():
    X_PO = RigidTransform(RotationMatrix.MakeZRotation(0.3), [0.1, 0.0, 0.02])
    R = X_PO.rotation().matrix()
    p = X_PO.translation()
    # Contacts at the centres of the faces z_O = ±1 cm, normals ±z_O.
    c_P = p + np.array([[0, 0, 0.01], [0, 0, -0.01]]) @ R.T
    n_P = np.array([[0, 0, 1.0], [0, 0, -1.0]]) @ R.T
    prior = np.diag([0.005**2] * 3 + [np.radians(3.0) ** 2] * 3)
    information = pose_information(contact_normal_rows(p, c_P, n_P), np.full(2, 1e-6))
    position, rotation = object_frame_sigmas(R, posterior_pose_covariance(prior, information))
    np.testing.assert_allclose(position[:2], 0.005, rtol=1e-9)
    assert position[2] < 0.001
    np.testing.assert_allclose(rotation, np.radians(3.0), rtol=1e-9)


def test_the_brushs_long_axis_is_not_observed_in_the_fingertip_grasp():
    plain = bench.analyse(RunJob("fingertip_grasp", 0, duration=1.5,
                                 estimator_overrides={"edge_alignment": False}))
    assert plain["contacts"] >= 3 and plain["level_edges"] == 0
    assert len(plain["contact_links"]) == plain["contacts"]
    removed = np.array(plain["position_sigma_removed"] + plain["rotation_sigma_removed"])
    assert np.all((removed > -1e-9) & (removed < 1.0))
    # Every touched face is parallel to x_O: sliding along it and rolling about the edge
    # the fingertips rest on keep every contact. Across the handle the contacts hold it.
    assert plain["position_sigma_removed"][0] < bench.OBSERVED_SHARE
    assert plain["rotation_sigma_removed"][0] < bench.OBSERVED_SHARE
    assert plain["position_sigma_removed"][1] > 2 * bench.OBSERVED_SHARE
    table = bench.medians([plain])
    assert "| fingertip_grasp | along x_O | 5.0 mm |" in bench.format_table(table)
    # The thumb's distal link lies across the handle's bottom face with its long edge level:
    # that edge sees the roll about x_O, and nothing else changes.
    level = bench.analyse(RunJob("fingertip_grasp", 0, duration=1.5))
    assert level["level_edges"] == 1
    assert level["rotation_sigma_removed"][0] > 2 * bench.OBSERVED_SHARE
    assert level["position_sigma_removed"][0] < bench.OBSERVED_SHARE


def test_bad_seeds_are_refused_before_any_run():
    with pytest.raises(SystemExit) as exit_info:
        bench.main(["--seeds", "a-b"])
    assert exit_info.value.code == 2
