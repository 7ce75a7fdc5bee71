"""Contact detection and loss, eqs. (21)–(25): forces from torques, weights, hysteresis."""

import numpy as np
import pytest

# pytest puts tests/ on the path (rootdir, no __init__.py): share the random kinematics.
from test_grasp_models import (
    JOINTS_PER_FINGER,
    NUM_JOINTS,
    SEEDS,
    random_finger_jacobian,
    random_unit,
)

from drake_inhand.estimation import contact_detection as cd


@pytest.mark.parametrize("seed", SEEDS)
def test_normal_force_from_torque_recovers_a_single_contact_force(seed):
    rng = np.random.default_rng(seed)
    J = random_finger_jacobian(rng, finger=1)
    n = random_unit(rng)
    tau = J.T @ n * 3.7
    assert cd.normal_force_from_torque(J, n, tau) == pytest.approx(3.7, rel=1e-12)
    assert cd.normal_force_from_torque(J, n, -tau) == pytest.approx(-3.7, rel=1e-12)
    # Least squares: the fitted torque leaves a residual orthogonal to a = Jᵀ n.
    tau_noisy = tau + rng.normal(scale=0.01, size=NUM_JOINTS)
    f = cd.normal_force_from_torque(J, n, tau_noisy)
    assert (J.T @ n) @ (tau_noisy - J.T @ n * f) == pytest.approx(0.0, abs=1e-15)


def test_normal_force_is_zero_when_the_normal_cannot_be_felt():
    J = np.zeros((3, 4))
    J[0, 0], J[1, 1] = 0.05, 0.04  # the point moves only in x and y
    assert cd.normal_force_from_torque(J, np.array([0.0, 0.0, 1.0]), np.ones(4)) == 0.0
    assert cd.normal_force_from_torque(np.zeros((3, 4)), np.array([1.0, 0, 0]), np.ones(4)) == 0.0


def test_normal_forces_of_stacked_candidates_equal_one_call_each():
    rng = np.random.default_rng(3)
    J = np.stack([random_finger_jacobian(rng, finger=k) for k in range(3)])
    J[2] = 0.0  # a candidate whose normal cannot be felt gets 0, not NaN
    normals = np.stack([random_unit(rng) for _ in range(3)])
    tau = rng.normal(size=NUM_JOINTS)
    forces = cd.normal_force_from_torque(J, normals, tau)
    assert forces.shape == (3,)
    for k in range(3):
        assert forces[k] == pytest.approx(cd.normal_force_from_torque(J[k], normals[k], tau),
                                          rel=1e-12)
    assert forces[2] == 0.0


@pytest.mark.parametrize("seed", SEEDS)
def test_the_unexplained_torque_is_what_no_change_of_the_held_forces_fits(seed):
    rng = np.random.default_rng(seed)
    # Two held contacts on finger 1, three force directions each: six columns of rank
    # JOINTS_PER_FINGER; and one on finger 2, whose three columns leave one direction free.
    J = np.stack([random_finger_jacobian(rng, finger=f) for f in (1, 1, 2)])
    directions = np.stack([np.linalg.qr(rng.normal(size=(3, 3)))[0] for _ in range(3)])
    tau = rng.normal(size=NUM_JOINTS)
    for k in (3, 1):  # with friction, and normals only
        columns = np.hstack([J[i].T @ directions[i, :, :k] for i in range(3)])
        rest = cd.unexplained_torque(tau, J, directions[:, :, :k])
        np.testing.assert_allclose(columns.T @ rest, 0.0, atol=1e-12)  # nothing left to fit
        fit = np.linalg.lstsq(columns, tau, rcond=None)[0]
        np.testing.assert_allclose(rest, tau - columns @ fit, atol=1e-12)
        np.testing.assert_array_equal(rest[:JOINTS_PER_FINGER], tau[:JOINTS_PER_FINGER])
    finger_1 = slice(JOINTS_PER_FINGER, 2 * JOINTS_PER_FINGER)
    rest = cd.unexplained_torque(tau, J, directions)
    np.testing.assert_allclose(rest[finger_1], 0.0, atol=1e-12)  # all explained there
    assert np.linalg.norm(rest[2 * JOINTS_PER_FINGER:3 * JOINTS_PER_FINGER]) > 1e-3
    np.testing.assert_array_equal(
        cd.unexplained_torque(tau, np.zeros((0, 3, NUM_JOINTS)), np.zeros((0, 3, 3))), tau)
    np.testing.assert_array_equal(
        cd.unexplained_torque(tau, np.zeros((2, 3, NUM_JOINTS)), directions[:2]), tau)


def test_detection_kernels_refuse_shapes_that_do_not_match():
    J = np.zeros((2, 3, NUM_JOINTS))
    with pytest.raises(ValueError, match="do not match"):
        cd.normal_force_from_torque(J, np.zeros((3, 3)), np.zeros(NUM_JOINTS))
    with pytest.raises(ValueError, match="do not match"):
        cd.normal_force_from_torque(J, np.zeros((2, 3)), np.zeros(NUM_JOINTS - 1))
    with pytest.raises(ValueError, match="do not match"):
        cd.unexplained_torque(np.zeros(NUM_JOINTS), J, np.zeros((1, 3, 3)))
    with pytest.raises(ValueError, match="do not match"):
        cd.unexplained_torque(np.zeros(NUM_JOINTS + 1), J, np.zeros((2, 3, 3)))


def test_no_torque_is_unexplained_when_the_held_forces_span_every_joint():
    rng = np.random.default_rng(7)
    # Two contacts with friction on each finger span all its joints, so all the hand's.
    fingers = NUM_JOINTS // JOINTS_PER_FINGER
    J = np.stack([random_finger_jacobian(rng, finger=f) for f in range(fingers)
                  for _ in range(2)])
    directions = np.stack([np.linalg.qr(rng.normal(size=(3, 3)))[0] for _ in J])
    np.testing.assert_array_equal(
        cd.unexplained_torque(rng.normal(size=NUM_JOINTS), J, directions), 0.0)
    # Normals only, one a finger: most of the torque is left.
    rest = cd.unexplained_torque(np.ones(NUM_JOINTS), J[::2], directions[::2, :, :1])
    assert np.linalg.norm(rest) > 0.5 * np.sqrt(NUM_JOINTS)


def test_contact_gap_is_positive_outside_the_object():
    n = np.array([0.0, 0.6, 0.8])
    c_o = np.array([0.1, 0.2, 0.3])
    assert cd.contact_gap(c_o + 0.003 * n, c_o, n) == pytest.approx(0.003)
    assert cd.contact_gap(c_o - 0.002 * n, c_o, n) == pytest.approx(-0.002)
    tangent = np.array([1.0, 0.0, 0.0])
    assert cd.contact_gap(c_o + 0.01 * tangent, c_o, n) == pytest.approx(0.0)
    gaps = cd.contact_gap(np.array([c_o + 0.001 * n, c_o]), np.array([c_o, c_o]),
                          np.array([n, n]))
    np.testing.assert_allclose(gaps, [0.001, 0.0])


def test_contact_weight_uses_the_floor_for_touching_and_penetration():
    assert cd.contact_weight(2.0, 4e-4, d_floor=1e-4) == pytest.approx(100.0)
    assert isinstance(cd.contact_weight(2.0, 4e-4, d_floor=1e-4), float)
    assert cd.contact_weight(2.0, 1e-6, d_floor=1e-4) == pytest.approx(200.0)
    assert cd.contact_weight(2.0, -0.003, d_floor=1e-4) == pytest.approx(200.0)
    np.testing.assert_allclose(cd.contact_weight(np.array([1.0, 1.0]), np.array([1e-2, 1e-4]),
                                                 1e-4), [10.0, 100.0])
    with pytest.raises(ValueError, match="d_floor"):
        cd.contact_weight(1.0, 0.0, d_floor=0.0)


def test_hysteresis_adds_above_rho_plus_and_keeps_between():
    thresholds = cd.ContactThresholds(rho_plus=40.0, rho_minus=10.0, d_floor=1e-4, f_min=0.3)

    def add(f, d):
        w = cd.contact_weight(f, d, thresholds.d_floor)
        return cd.should_add(f, w, thresholds.f_min, thresholds.rho_plus)

    def remove(f, d):
        return cd.should_remove(cd.contact_weight(f, d, thresholds.d_floor), thresholds.rho_minus)

    assert add(1.0, 1e-4)  # w = 100
    assert not add(1.0, 1e-3) and not remove(1.0, 1e-3)  # w ≈ 31.6: kept, not added
    assert remove(1.0, 0.04)  # w = 5
    assert not add(0.2, 1e-6)  # w = 20 at the floor, but f below f_min
    assert not add(0.2, 1e-8) and not cd.should_add(0.2, 1e3, 0.3, 40.0)
    assert remove(-1.0, 1e-4)  # a pulling force ends the contact


def test_contact_thresholds_require_hysteresis():
    with pytest.raises(ValueError, match="rho_minus .* must be below rho_plus"):
        cd.ContactThresholds(rho_plus=10.0, rho_minus=10.0, d_floor=1e-4, f_min=0.3)
    with pytest.raises(ValueError, match="d_floor"):
        cd.ContactThresholds(rho_plus=40.0, rho_minus=10.0, d_floor=0.0, f_min=0.3)
