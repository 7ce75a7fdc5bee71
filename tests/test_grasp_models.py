"""Tests of drake_inhand.estimation.grasp_models and torque_models: every analytic Jacobian
against central differences on the manifold, the motion model against a known rigid motion,
and the contacts' stacked kinematics."""

import numpy as np
import pytest
from jacobians import numerical_jacobian
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import FixedOffsetFrame, RevoluteJoint, SpatialInertia

from drake_inhand.estimation import grasp_models as gm
from drake_inhand.estimation import torque_models as tm
from drake_inhand.estimation.se3 import exp_so3, retract, skew

NUM_FINGERS = 4
JOINTS_PER_FINGER = 4
NUM_JOINTS = NUM_FINGERS * JOINTS_PER_FINGER
# Finger of each contact: two contacts on finger 0, as in a power grasp.
CONTACT_FINGERS = (0, 0, 1, 2, 3)
SPHERE_RADIUS = 0.04
SPHERE_CENTRE_O = np.array([0.01, -0.02, 0.03])
stack = gm.ContactArrays.stack


def random_rotation(rng):
    return exp_so3(rng.uniform(-np.pi, np.pi) * random_unit(rng))


def random_unit(rng):
    u = rng.normal(size=3)
    return u / np.linalg.norm(u)


def random_finger_jacobian(rng, finger):
    """(3, m) a contact Jacobian of the kind a hand has: non-zero on its finger's joints only."""
    J = np.zeros((3, NUM_JOINTS))
    columns = slice(finger * JOINTS_PER_FINGER, (finger + 1) * JOINTS_PER_FINGER)
    J[:, columns] = rng.normal(scale=0.05, size=(3, JOINTS_PER_FINGER))  # m/rad
    return J


def sphere_surface(x_O):
    """Closest point on the object sphere to x_O and its outward normal, both in O."""
    u = (x_O - SPHERE_CENTRE_O) / np.linalg.norm(x_O - SPHERE_CENTRE_O)
    return SPHERE_CENTRE_O + SPHERE_RADIUS * u, u


def make_contacts(rng, surface, R_PO, p_PO):
    """Contacts with finger points near (not on) the object points, random Jacobians."""
    contacts = []
    for finger in CONTACT_FINGERS:
        if surface == "plane":
            # A random face of a polyhedron: point s, normal n, flat around s.
            s_O, n_O = rng.normal(scale=0.04, size=3), random_unit(rng)
        else:
            s_O, n_O = sphere_surface(SPHERE_CENTRE_O + random_unit(rng))
        p_PCf = p_PO + R_PO @ s_O + rng.normal(scale=0.003, size=3)
        contacts.append(gm.ContactKinematics(
            p_PCf=p_PCf, J_PCf=random_finger_jacobian(rng, finger), p_OCo=s_O,
            T_O=gm.tangent_basis(n_O), n_O=n_O))
    return contacts


def perturbed(X_PO, contacts, forces, surface, delta, force_dim):
    """State after the error δy, on the manifold: pose through se3.retract, ξ through the chart.

    Returns R_PO, p_PO, contacts (object point and normal moved), forces (n, force_dim).
    """
    X = retract(X_PO, delta[:6])
    moved, new_forces = [], []
    for i, contact in enumerate(contacts):
        xi = delta[gm.contact_position_slice(i, force_dim)]
        x_O = contact.p_OCo + contact.T_O @ xi
        if surface == "plane":
            p_OCo, n_O = x_O, contact.n_O
        else:
            p_OCo, n_O = sphere_surface(x_O)
        moved.append(gm.ContactKinematics(p_PCf=contact.p_PCf, J_PCf=contact.J_PCf, p_OCo=p_OCo,
                                          T_O=gm.tangent_basis(n_O), n_O=n_O))
        new_forces.append(forces[i] + delta[gm.contact_force_slice(i, force_dim)])
    return X.rotation().matrix(), X.translation(), moved, np.array(new_forces)


# Central differences are exact to O(h² ∂³h) + O(ε/h). Step 1e-6 on quantities of order 0.1 m
# and Jacobians of order 10 (J⁺ ~ 1/(0.05 m/rad)) leaves errors ~1e-9; 1e-7 catches any wrong
# sign, factor or missing rotation (block entries are ≳1e-2).
STEP = 1e-6
ATOL = 1e-7
# Sphere: the chart's projection gives c(ξ) = c + ρ (u ρ + Tξ)/sqrt(ρ² + |ξ|²); central
# differences of it see T·ρ/sqrt(ρ² + h²), a relative error h²/(2ρ²) = 3e-8 at h = 1e-5 and
# ρ = 4 cm. 1e-6 relative covers that and the pose blocks, and still catches a wrong T or R.
SPHERE_STEP = 1e-5
SPHERE_RTOL = 1e-6


def case(seed, surface):
    rng = np.random.default_rng(seed)
    X_PO = RigidTransform(RotationMatrix(random_rotation(rng)), rng.normal(scale=0.05, size=3))
    contacts = make_contacts(rng, surface, X_PO.rotation().matrix(), X_PO.translation())
    forces = rng.uniform(0.5, 5.0, size=len(contacts))
    return rng, X_PO, contacts, forces


def assert_jacobian(analytic, numeric, surface):
    assert analytic.shape == numeric.shape
    if surface == "plane":
        np.testing.assert_allclose(analytic, numeric, atol=ATOL, rtol=0)
    else:
        np.testing.assert_allclose(analytic, numeric, atol=SPHERE_RTOL * np.abs(numeric).max(),
                                   rtol=0)


def step_for(surface):
    return STEP if surface == "plane" else SPHERE_STEP


SURFACES = ["plane", "sphere"]
SEEDS = [0, 1, 2]


# ---------------------------------------------------------------------------------------------
# Layout


def test_state_layout_paper_and_frictional():
    assert gm.state_dim(0) == 6
    assert gm.state_dim(5) == 6 + 5 * 3
    assert gm.state_dim(5, force_dim=3) == 6 + 5 * 5
    assert gm.contact_block_slice(0) == slice(6, 9)
    assert gm.contact_block_slice(2) == slice(12, 15)
    assert gm.contact_position_slice(2) == slice(12, 14)
    assert gm.contact_force_slice(2) == slice(14, 15)
    assert gm.contact_block_slice(1, force_dim=3) == slice(11, 16)
    assert gm.contact_position_slice(1, force_dim=3) == slice(11, 13)
    assert gm.contact_force_slice(1, force_dim=3) == slice(13, 16)
    # Blocks tile the state without gaps or overlaps.
    covered = np.concatenate([np.arange(6)] + [
        np.arange(16)[gm.contact_block_slice(i, 3)] for i in range(2)])
    np.testing.assert_array_equal(covered, np.arange(gm.state_dim(2, 3)))


def test_contact_kinematics_rejects_wrong_shapes_and_bases():
    n = np.array([0.0, 0.0, 1.0])
    good = dict(p_PCf=np.zeros(3), J_PCf=np.zeros((3, 4)), p_OCo=np.zeros(3),
                T_O=gm.tangent_basis(n), n_O=n)
    contact = gm.ContactKinematics(**good)
    assert contact.num_joints == 4
    with pytest.raises(ValueError, match="writeable|read-only"):
        contact.p_OCo[0] = 1.0
    with pytest.raises(ValueError, match=r"p_OCo has shape \(2,\), expected \(3,\)"):
        gm.ContactKinematics(**{**good, "p_OCo": np.zeros(2)})
    with pytest.raises(ValueError, match=r"J_PCf has shape \(4, 3\)"):
        gm.ContactKinematics(**{**good, "J_PCf": np.zeros((4, 3))})
    with pytest.raises(ValueError, match="orthonormal"):
        gm.ContactKinematics(**{**good, "n_O": 2.0 * n})
    with pytest.raises(ValueError, match="orthonormal"):
        gm.ContactKinematics(**{**good, "T_O": np.eye(3)[:, [0, 2]]})


@pytest.mark.parametrize("seed", range(5))
def test_tangent_basis_is_orthonormal_and_right_handed(seed):
    n = random_unit(np.random.default_rng(seed))
    T = gm.tangent_basis(n)
    frame = np.column_stack([T, n])
    np.testing.assert_allclose(frame.T @ frame, np.eye(3), atol=1e-14)
    assert np.linalg.det(frame) == pytest.approx(1.0)


def test_tangent_basis_carried_from_a_reference_turns_only_with_the_normal():
    # A normal on a coordinate axis ties the choice of a fresh basis: rounding flips it by 90°.
    n = np.array([0.0, 0.0, 1.0])
    fresh = [gm.tangent_basis(n + [1e-17, 0.0, 0.0]), gm.tangent_basis(n + [0.0, 1e-17, 0.0])]
    assert abs(fresh[0][:, 0] @ fresh[1][:, 0]) < 1e-12
    # Carried from the contact's old chart, the basis stays put ...
    T_old = gm.tangent_basis(n)
    for nudged in (n + [1e-17, 0.0, 0.0], n + [0.0, 1e-17, 0.0]):
        np.testing.assert_allclose(gm.tangent_basis(nudged, T_old), T_old, atol=1e-15)
    # ... turns by as much as the normal does, and stays orthonormal and right-handed.
    tilted = np.array([np.sin(0.1), 0.0, np.cos(0.1)])
    T = gm.tangent_basis(tilted, T_old)
    frame = np.column_stack([T, tilted])
    np.testing.assert_allclose(frame.T @ frame, np.eye(3), atol=1e-14)
    assert np.linalg.det(frame) == pytest.approx(1.0)
    assert np.degrees(np.arccos(np.clip(np.diag(T.T @ T_old), -1, 1))).max() < 5.8


# ---------------------------------------------------------------------------------------------
# Motion model (6)


@pytest.mark.parametrize("seed", SEEDS)
def test_twist_recovers_a_rigid_motion_of_sticking_fingers(seed):
    rng = np.random.default_rng(seed)
    p_PO = rng.normal(scale=0.05, size=3)
    p_PCf = p_PO + rng.normal(scale=0.04, size=(4, 3))
    v, w = rng.normal(scale=0.1, size=3), rng.normal(size=3)
    # Finger points stick to the object: their velocities are v + w × r.
    target = np.concatenate([v + np.cross(w, r) for r in p_PCf - p_PO])
    J = rng.normal(scale=0.05, size=(12, NUM_JOINTS))  # full row rank: any target reachable
    qdot = np.linalg.lstsq(J, target, rcond=None)[0]
    np.testing.assert_allclose(J @ qdot, target, atol=1e-12)
    v_P, w_P = gm.object_twist(p_PO, p_PCf, J, qdot)
    np.testing.assert_allclose(v_P, v, atol=1e-10)
    np.testing.assert_allclose(w_P, w, atol=1e-9)


def test_twist_is_least_squares_for_non_rigid_finger_motion():
    rng = np.random.default_rng(7)
    p_PO = rng.normal(size=3)
    p_PCf = p_PO + rng.normal(scale=0.04, size=(3, 3))
    J = rng.normal(scale=0.05, size=(9, NUM_JOINTS))
    qdot = rng.normal(size=NUM_JOINTS)
    v_P, w_P = gm.object_twist(p_PO, p_PCf, J, qdot)
    G_T = np.vstack([np.hstack([np.eye(3), -skew(r)]) for r in p_PCf - p_PO])
    residual = J @ qdot - G_T @ np.concatenate([v_P, w_P])
    assert np.linalg.norm(residual) > 1e-3  # the motion really is not rigid
    np.testing.assert_allclose(G_T.T @ residual, 0.0, atol=1e-12)  # normal equations


def test_twist_is_zero_without_contacts():
    v_P, w_P = gm.object_twist(np.ones(3), np.zeros((0, 3)), np.zeros((0, 5)), np.ones(5))
    np.testing.assert_array_equal(v_P, 0.0)
    np.testing.assert_array_equal(w_P, 0.0)


@pytest.mark.parametrize("seed", SEEDS)
def test_predict_pose_equals_retract_of_the_twist(seed):
    rng = np.random.default_rng(seed)
    X = RigidTransform(RotationMatrix(random_rotation(rng)), rng.normal(size=3))
    v, w, dt = rng.normal(size=3), rng.normal(size=3), 0.05
    R, p = gm.predict_pose(X.rotation().matrix(), X.translation(), v, w, dt)
    expected = retract(X, np.concatenate([v * dt, w * dt]))
    np.testing.assert_allclose(R, expected.rotation().matrix(), atol=1e-14)
    np.testing.assert_allclose(p, expected.translation(), atol=1e-15)


def over_cases(test):
    """Each seed and surface, with normal-only (1) and hard-finger (3) force blocks."""
    for mark in (pytest.mark.parametrize("seed", SEEDS),
                 pytest.mark.parametrize("surface", SURFACES),
                 pytest.mark.parametrize("force_dim", [1, 3])):
        test = mark(test)
    return test


# ---------------------------------------------------------------------------------------------
# Object contact points (9) and their Jacobian


@over_cases
def test_object_contact_point_jacobian_equals_finite_differences(seed, surface, force_dim):
    _, X_PO, contacts, forces = case(seed, surface)
    forces = np.repeat(forces[:, None], force_dim, axis=1)
    R = X_PO.rotation().matrix()
    c_o = gm.object_contact_points(R, X_PO.translation(), stack(contacts))
    np.testing.assert_allclose(c_o[2], X_PO @ contacts[2].p_OCo, atol=1e-15)

    def points(delta):
        R_d, p_d, moved, _ = perturbed(X_PO, contacts, forces, surface, delta, force_dim)
        return gm.object_contact_points(R_d, p_d, stack(moved)).ravel()

    dim = gm.state_dim(len(contacts), force_dim)
    numeric = numerical_jacobian(points, dim, step_for(surface))
    analytic = gm.object_contact_points_jacobian(R, stack(contacts), force_dim)
    assert_jacobian(analytic, numeric, surface)


@pytest.mark.parametrize("seed", SEEDS)
def test_the_surface_at_a_pose_is_the_anchors_and_normals_moved_with_the_object(seed):
    _, X_PO, contacts, _ = case(seed, "sphere")
    R, p = X_PO.rotation().matrix(), X_PO.translation()
    normals, c_o = gm.surface_at_pose(R, p, stack(contacts))
    for i, contact in enumerate(contacts):
        np.testing.assert_allclose(normals[i], R @ contact.n_O, atol=1e-15)
        np.testing.assert_allclose(c_o[i], X_PO @ contact.p_OCo, atol=1e-15)


@pytest.mark.parametrize("seed", SEEDS)
def test_gap_jacobian_equals_finite_differences(seed):
    """A flat link's gap to the object's surface, which moves and turns with the object."""
    rng = np.random.default_rng(seed)
    X_PO = RigidTransform(RotationMatrix(random_rotation(rng)), rng.normal(size=3) * 0.05)
    R, p = X_PO.rotation().matrix(), X_PO.translation()
    k = 4
    n_O = np.array([random_unit(rng) for _ in range(k)])
    s_O = rng.normal(size=(k, 3)) * 0.03  # witness points on the object, in O
    # The finger's witness points, fixed in P, off the object's along its normal (as a
    # signed-distance pair's are), apart or penetrating.
    c_f = p + (s_O + rng.uniform(-0.005, 0.005, size=(k, 1)) * n_O) @ R.T

    def gaps(delta):
        X = retract(X_PO, delta)
        R_d, p_d = X.rotation().matrix(), X.translation()
        return np.einsum("ki,ki->k", n_O @ R_d.T, c_f - (p_d + s_O @ R_d.T))

    numeric = numerical_jacobian(gaps, 6, 1e-6)
    analytic = gm.gap_jacobian(p, n_O @ R.T, p + s_O @ R.T)
    np.testing.assert_allclose(analytic, numeric, atol=1e-8)


# ---------------------------------------------------------------------------------------------
# Joint position model (8)


@over_cases
def test_joint_position_model_jacobian_equals_finite_differences(seed, surface, force_dim):
    rng, X_PO, contacts, forces = case(seed, surface)
    forces = np.repeat(forces[:, None], force_dim, axis=1)
    q_hat_prev = rng.normal(size=NUM_JOINTS)

    def h_q(delta):
        R_d, p_d, moved, _ = perturbed(X_PO, contacts, forces, surface, delta, force_dim)
        return gm.joint_position_model(q_hat_prev, R_d, p_d, stack(moved),
                                       force_dim=force_dim)[0]

    _, H = gm.joint_position_model(q_hat_prev, X_PO.rotation().matrix(), X_PO.translation(),
                                   stack(contacts), force_dim=force_dim)
    numeric = numerical_jacobian(h_q, gm.state_dim(len(contacts), force_dim), step_for(surface))
    assert np.abs(numeric).max() > 1.0  # the finger points do move the joints
    assert_jacobian(H, numeric, surface)


@pytest.mark.parametrize("surface", SURFACES)
@pytest.mark.parametrize("seed", SEEDS)
def test_joint_innovation_at_measurement_jacobian_is_minus_d_innovation(seed, surface):
    _, X_PO, contacts, forces = case(seed, surface)

    def innovation(delta):
        R_d, p_d, moved, _ = perturbed(X_PO, contacts, forces, surface, delta, 1)
        return gm.joint_position_innovation_at_measurement(R_d, p_d, stack(moved))[0]

    _, H = gm.joint_position_innovation_at_measurement(
        X_PO.rotation().matrix(), X_PO.translation(), stack(contacts))
    numeric = numerical_jacobian(innovation, gm.state_dim(len(contacts)), step_for(surface))
    # ν = z − h, so ∂ν/∂δy = −H.
    assert_jacobian(H, -numeric, surface)


def test_joint_position_model_is_q_hat_prev_when_object_points_meet_finger_points():
    rng, X_PO, contacts, _ = case(4, "plane")
    R, p = X_PO.rotation().matrix(), X_PO.translation()
    on_object = [gm.ContactKinematics(p_PCf=c.p_PCf, J_PCf=c.J_PCf, p_OCo=R.T @ (c.p_PCf - p),
                                      T_O=c.T_O, n_O=c.n_O) for c in contacts]
    q_hat_prev = rng.normal(size=NUM_JOINTS)
    h_q, _ = gm.joint_position_model(q_hat_prev, R, p, stack(on_object))
    np.testing.assert_allclose(h_q, q_hat_prev, atol=1e-14)
    innovation, _ = gm.joint_position_innovation_at_measurement(R, p, stack(on_object))
    np.testing.assert_allclose(innovation, 0.0, atol=1e-14)
    # And the mismatch of the original contacts does move the joints.
    h_q, _ = gm.joint_position_model(q_hat_prev, R, p, stack(contacts))
    assert np.abs(h_q - q_hat_prev).max() > 0.01


def test_both_joint_models_give_the_same_innovation_for_linear_kinematics():
    # c_f(q) = c0 + J q with J constant and of full column rank (4 fingertips, 3 joints each):
    # then q_meas − ĥ_q(q̂_prev) must not depend on q̂_prev and equal the at-measurement ν.
    rng = np.random.default_rng(5)
    m = 12
    J = np.zeros((12, m))
    for finger in range(4):
        J[3 * finger:3 * finger + 3, 3 * finger:3 * finger + 3] = rng.normal(scale=0.05,
                                                                             size=(3, 3))
    c0 = rng.normal(scale=0.05, size=12)
    R = random_rotation(rng)
    p = rng.normal(scale=0.05, size=3)
    normals = [random_unit(rng) for _ in range(4)]
    anchors = [rng.normal(scale=0.04, size=3) for _ in range(4)]

    def contacts_at(q):
        c_f = (c0 + J @ q).reshape(4, 3)
        return stack([gm.ContactKinematics(p_PCf=c_f[i], J_PCf=J[3 * i:3 * i + 3],
                                           p_OCo=anchors[i], T_O=gm.tangent_basis(normals[i]),
                                           n_O=normals[i]) for i in range(4)])

    q_meas, q_hat_prev = rng.normal(size=m), rng.normal(size=m)
    h_q, H_prev = gm.joint_position_model(q_hat_prev, R, p, contacts_at(q_hat_prev))
    innovation, H_meas = gm.joint_position_innovation_at_measurement(R, p, contacts_at(q_meas))
    np.testing.assert_allclose(q_meas - h_q, innovation, atol=1e-10)
    np.testing.assert_allclose(H_prev, H_meas, atol=1e-10)
    assert np.abs(innovation).max() > 0.1


def test_joints_without_contact_keep_q_hat_prev_and_get_zero_rows():
    rng, X_PO, contacts, _ = case(6, "plane")
    q_hat_prev = rng.normal(size=NUM_JOINTS)
    without_finger_3 = [c for c, finger in zip(contacts, CONTACT_FINGERS, strict=True)
                        if finger != 3]
    h_q, H = gm.joint_position_model(q_hat_prev, X_PO.rotation().matrix(), X_PO.translation(),
                                     stack(without_finger_3))
    finger_3 = slice(3 * JOINTS_PER_FINGER, 4 * JOINTS_PER_FINGER)
    np.testing.assert_array_equal(h_q[finger_3], q_hat_prev[finger_3])
    np.testing.assert_array_equal(H[finger_3], 0.0)
    assert np.abs(H[:JOINTS_PER_FINGER]).max() > 1.0


def test_joint_models_without_contacts():
    R, p = np.eye(3), np.zeros(3)
    none = stack([], num_joints=5)
    h_q, H = gm.joint_position_model(np.arange(5.0), R, p, none)
    np.testing.assert_array_equal(h_q, np.arange(5.0))
    assert H.shape == (5, 6) and not H.any()
    innovation, H = gm.joint_position_innovation_at_measurement(R, p, none)
    assert innovation.shape == (5,) and H.shape == (5, 6) and not H.any()
    with pytest.raises(ValueError, match="num_joints"):
        stack([])
    with pytest.raises(ValueError, match="q_hat_prev has 4 joints, but J_PCf has 5"):
        gm.joint_position_model(np.zeros(4), R, p, none)


def test_stacked_contacts_keep_each_contacts_rows_and_check_the_hands_size():
    _, _, contacts, _ = case(0, "plane")
    arrays = stack(contacts)
    assert (arrays.num_contacts, arrays.num_joints) == (len(contacts), NUM_JOINTS)
    for i, contact in enumerate(contacts):
        np.testing.assert_array_equal(arrays.J_stacked[3 * i:3 * i + 3], contact.J_PCf)
    picked = arrays.take([3, 1])
    for name in ("p_PCf", "J_PCf", "p_OCo", "T_O", "n_O"):
        np.testing.assert_array_equal(getattr(picked, name),
                                      [getattr(contacts[3], name), getattr(contacts[1], name)])
    assert arrays.take([]).J_PCf.shape == (0, 3, NUM_JOINTS)
    short = gm.ContactKinematics(p_PCf=np.zeros(3), J_PCf=np.zeros((3, 4)), p_OCo=np.zeros(3),
                                 T_O=contacts[0].T_O, n_O=contacts[0].n_O)
    with pytest.raises(ValueError, match="contact 1: J_PCf has 4 columns, contact 0 has 16"):
        stack([contacts[0], short])
    with pytest.raises(ValueError, match="num_joints = 4, but J_PCf has 16 columns"):
        stack(contacts, num_joints=4)


def test_nearly_singular_finger_direction_is_cut_off_not_amplified():
    # A stretched finger: its point barely moves along z (σ = 1e-6 m/rad). A 1 mm mismatch along
    # z must not turn into 1000 rad of joint motion.
    J = np.zeros((3, 3))
    J[0, 0], J[1, 1], J[2, 2] = 0.1, 0.08, 1e-6
    n = np.array([1.0, 0.0, 0.0])
    contact = gm.ContactKinematics(p_PCf=np.array([0.0, 0.0, -1e-3]), J_PCf=J, p_OCo=np.zeros(3),
                                   T_O=gm.tangent_basis(n), n_O=n)
    h_q, _ = gm.joint_position_model(np.zeros(3), np.eye(3), np.zeros(3), stack([contact]))
    np.testing.assert_allclose(h_q, 0.0, atol=1e-15)
    h_q, _ = gm.joint_position_model(np.zeros(3), np.eye(3), np.zeros(3), stack([contact]),
                                     rcond=1e-9)
    assert h_q[2] == pytest.approx(1e3)  # what the cut-off protects against


# ---------------------------------------------------------------------------------------------
# Torque model (12)-(13)


@pytest.mark.parametrize("surface", SURFACES)
@pytest.mark.parametrize("seed", SEEDS)
def test_torque_model_jacobian_equals_finite_differences(seed, surface):
    _, X_PO, contacts, forces = case(seed, surface)
    R = X_PO.rotation().matrix()

    def h_tau(delta):
        R_d, _, moved, forces_d = perturbed(X_PO, contacts, forces, surface, delta, 1)
        return tm.torque_model(R_d, stack(moved), forces_d.ravel())[0]

    _, H = tm.torque_model(R, stack(contacts), forces)
    numeric = numerical_jacobian(h_tau, gm.state_dim(len(contacts)), step_for(surface))
    xi_columns = np.concatenate([np.arange(gm.state_dim(5))[gm.contact_position_slice(i)]
                                 for i in range(len(contacts))])
    if surface == "plane":
        # Flat faces: the normal does not turn with ξ, the model is exact in every block.
        np.testing.assert_allclose(H, numeric, atol=ATOL, rtol=0)
        return
    others = np.setdiff1d(np.arange(H.shape[1]), xi_columns)
    assert_jacobian(H[:, others], numeric[:, others], surface)
    # The ξ blocks are neglected (zero): on the sphere the true ones are the curvature term
    # J_iᵀ R T_i f_i / ρ, which this bounds the neglect by.
    np.testing.assert_array_equal(H[:, xi_columns], 0.0)
    for i, contact in enumerate(contacts):
        curvature_term = contact.J_PCf.T @ R @ contact.T_O * forces[i] / SPHERE_RADIUS
        np.testing.assert_allclose(numeric[:, gm.contact_position_slice(i)], curvature_term,
                                   atol=1e-6 * np.abs(curvature_term).max())


@pytest.mark.parametrize("seed", SEEDS)
def test_frictional_torque_model_jacobian_equals_finite_differences(seed):
    """Hard-finger contacts: every block against central differences on flat faces (the
    contact frame then does not turn with ξ, so the model is exact)."""
    rng, X_PO, contacts, _ = case(seed, "plane")
    forces = np.column_stack([rng.uniform(0.5, 5.0, len(contacts)),
                              rng.uniform(-1.0, 1.0, (len(contacts), 2))])

    def h_tau(delta):
        R_d, _, moved, forces_d = perturbed(X_PO, contacts, forces, "plane", delta, 3)
        return tm.frictional_torque_model(R_d, stack(moved), forces_d)[0]

    R = X_PO.rotation().matrix()
    h, H = tm.frictional_torque_model(R, stack(contacts), forces)
    numeric = numerical_jacobian(h_tau, gm.state_dim(len(contacts), 3), STEP)
    np.testing.assert_allclose(H, numeric, atol=ATOL, rtol=0)
    # ĥ is Σ Jᵀ λ with λ = R (n f_n + T f_t), and reduces to (13) without friction.
    naive = sum(c.J_PCf.T @ (R @ (c.n_O * f[0] + c.T_O @ f[1:]))
                for c, f in zip(contacts, forces, strict=True))
    np.testing.assert_allclose(h, naive, atol=1e-12)
    normal_only = forces * [1.0, 0.0, 0.0]
    np.testing.assert_allclose(tm.frictional_torque_model(R, stack(contacts), normal_only)[0],
                               tm.torque_model(R, stack(contacts), forces[:, 0])[0], atol=1e-12)


def test_project_to_cone_clamps_normal_and_friction():
    projected = tm.project_to_cone([[2.0, 3.0, 4.0], [-1.0, 0.1, 0.0], [3.0, 0.3, -0.4]], 0.5)
    np.testing.assert_allclose(projected[0], [2.0, 0.6, 0.8])  # |f_t| 5 → μ f_n = 1
    np.testing.assert_allclose(projected[1], [0.0, 0.0, 0.0])  # pulling: no force at all
    np.testing.assert_allclose(projected[2], [3.0, 0.3, -0.4])  # inside the cone: kept


@pytest.mark.parametrize("seed", SEEDS)
def test_torque_model_equals_sum_of_jacobian_transpose_forces(seed):
    _, X_PO, contacts, forces = case(seed, "sphere")
    R = X_PO.rotation().matrix()
    h_tau, H = tm.torque_model(R, stack(contacts), forces)
    # λ_i = f_i n_i, the force of the object on the finger, stacked; τ = Jᵀ λ.
    lam = np.concatenate([f * (R @ c.n_O) for c, f in zip(contacts, forces, strict=True)])
    np.testing.assert_allclose(h_tau, stack(contacts).J_stacked.T @ lam, atol=1e-14)
    assert not H[:, gm.POSITION_SLICE].any()  # translation does not change the torques
    h_zero, _ = tm.torque_model(R, stack([], num_joints=NUM_JOINTS), [])
    np.testing.assert_array_equal(h_zero, np.zeros(NUM_JOINTS))


def test_torque_model_rejects_a_force_count_mismatch():
    _, X_PO, contacts, forces = case(0, "plane")
    with pytest.raises(ValueError, match="one per contact"):
        tm.torque_model(X_PO.rotation().matrix(), stack(contacts), forces[:-1])


# ---------------------------------------------------------------------------------------------
# Finger contact point (11)


def test_sphere_finger_point_is_the_support_point_against_the_normal():
    rng = np.random.default_rng(8)
    centre, radius, n = rng.normal(size=3), 0.012, random_unit(rng)
    p = gm.sphere_finger_point(centre, radius, n)
    assert np.linalg.norm(p - centre) == pytest.approx(radius)
    # The link's outward normal there, (p − centre)/r, opposes the object normal.
    np.testing.assert_allclose((p - centre) / radius, -n, atol=1e-15)
    samples = centre + radius * np.array([random_unit(rng) for _ in range(500)])
    assert n @ p <= (samples @ n).min()  # deepest point of the sphere along −n


# ---------------------------------------------------------------------------------------------
# Torque conversion, checked against Drake's own equations of motion


def pendulum():
    plant = MultibodyPlant(time_step=0.0)
    link = plant.AddRigidBody("link", SpatialInertia.SolidSphereWithMass(0.3, 0.02))
    pivot = plant.AddFrame(FixedOffsetFrame("pivot", link.body_frame(),
                                            RigidTransform([0.0, 0.0, 0.1])))
    joint = plant.AddJoint(RevoluteJoint("pin", plant.world_frame(), pivot, [1.0, 0.0, 0.0],
                                         damping=0.7))
    plant.AddJointActuator("motor", joint)
    plant.Finalize()
    return plant, joint


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_external_torque_from_actuator_matches_drake_dynamics(sign):
    # Hold a damped pendulum at v̇ = 0 while it swings at v against a known applied joint
    # torque τ_ext: the actuation that does it must convert back to τ_ext.
    plant, joint = pendulum()
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, [0.4])
    plant.SetVelocities(context, [0.3])
    tau_ext = np.array([0.05])
    plant.get_applied_generalized_force_input_port().FixValue(context, tau_ext)

    def vdot(u):
        plant.get_actuation_input_port().FixValue(context, [u])
        return plant.EvalTimeDerivatives(context).CopyToVector()[1]

    u_hold = -vdot(0.0) / (vdot(1.0) - vdot(0.0))  # v̇ is affine in u
    assert vdot(u_hold) == pytest.approx(0.0, abs=1e-12)
    tau_g = plant.CalcGravityGeneralizedForces(context)
    assert abs(tau_g[0]) > 0.01  # gravity matters here
    reported = sign * u_hold  # the source's convention
    recovered = tm.external_torque_from_actuator(
        [reported], tau_g, plant.GetVelocities(context), [joint.default_damping()], sign=sign)
    np.testing.assert_allclose(recovered, tau_ext, atol=1e-12)
    # Leaving out gravity or damping gets it wrong by exactly their torques.
    without_gravity = tm.external_torque_from_actuator([reported], [0.0], [0.3], [0.7], sign)
    assert without_gravity[0] - tau_ext[0] == pytest.approx(tau_g[0])


# ---------------------------------------------------------------------------------------------
# A new contact's anchor


@pytest.mark.parametrize("seed", SEEDS)
def test_anchor_sensitivity_equals_finite_differences_of_the_true_anchor(seed):
    """The anchor is the finger point (fixed in P) seen through the pose: if the truth is the
    estimate moved by δ, the true anchor is at ξ = Tᵀ (R_trueᵀ (c_f − p_true) − s)."""
    rng, X_PO, contacts, _ = case(seed, "plane")
    R, p = X_PO.rotation().matrix(), X_PO.translation()
    for contact in contacts:
        c_f = R @ contact.p_OCo + p

        def xi(delta, contact=contact, c_f=c_f):
            X = retract(X_PO, delta)
            x_O = X.rotation().matrix().T @ (c_f - X.translation())
            return contact.T_O.T @ (x_O - contact.p_OCo)

        G = gm.anchor_sensitivity(R, contact.p_OCo, contact.T_O)
        np.testing.assert_allclose(G, numerical_jacobian(xi, 6, STEP), atol=ATOL, rtol=0)


def test_new_anchor_leaves_the_tangential_measurement_without_pose_information():
    """H_t [I; G] = 0: where along the surface a finger touches says nothing about the pose
    (the bug this guards against made 12 contacts on a bottle pin its axial position)."""
    _, X_PO, contacts, _ = case(0, "plane")
    R = X_PO.rotation().matrix()
    H = gm.object_contact_points_jacobian(R, stack(contacts[:1]), gm.NORMAL_FORCE_DIM)
    G = gm.anchor_sensitivity(R, contacts[0].p_OCo, contacts[0].T_O)
    tangential = (R @ contacts[0].T_O).T @ H  # (2, 9)
    np.testing.assert_allclose(tangential[:, :6] + tangential[:, 6:8] @ G, 0.0, atol=1e-12)
    normal = (R @ contacts[0].n_O) @ H
    assert np.abs(normal[:6]).max() > 0.1  # the normal still sees the pose
