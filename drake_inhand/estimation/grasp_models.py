"""The paper's position and motion models, eqs. (6), (8)–(11), (14), with analytic Jacobians:
numpy only. The torque models (12)–(13) are in ``torque_models``.

Every function takes the kinematic quantities as arrays (``ContactArrays``); the caller
computes them with the estimator's model of hand and object (``estimation.geometry``).
Frames: P palm, O object, L a hand link; monogram names (``p_PCf``: finger contact point Cf
in P). All SI: m, rad, N, N·m.

Error state (docs/design.md, 'Notation and state'; perturbation convention of ``se3``:
``p ← p + δp``, ``R ← Exp(δθ) R`` with δθ in P)::

    y = [δp (3), δθ (3), block_1, …, block_n],   block_i = [ξ_i (2), f_i (force_dim)]

``force_dim`` is 1 for the paper's normal force; a frictional hard-finger variant with a 3-D
force per contact uses the same layout with ``force_dim = 3``. Each contact's block is
contiguous, so adding or removing a contact inserts or deletes one slice
(``contact_block_slice``). The paper's (1) lists all ξ and then all f; that is a permutation of
this layout and changes nothing else.

ξ_i is a local chart at the contact's anchor: ``p_OCi = surface(s_i + T_i ξ_i)``, re-anchored to
``ξ_i = 0`` after every update, so the models are evaluated and linearised at ξ = 0 and
``ContactArrays.p_OCo`` holds the anchors themselves. Since the closest-point projection onto
a smooth surface has the tangent projector as its derivative at a surface point,
``∂p_OC/∂ξ = T`` holds exactly at ξ = 0 on curved surfaces too.

Innovation convention of both joint position models: ``ν = z − h``. ``joint_position_model``
returns ``h`` (so ``ν = q_meas − h_q``); ``joint_position_innovation_at_measurement`` returns
``ν`` itself. In both, ``H = ∂h/∂δy``, i.e. ``∂ν/∂δy = −H``, and the EKF update is
``δy = K ν`` with ``K = P̄ Hᵀ S⁻¹``.
"""

from __future__ import annotations

import dataclasses as dc
from collections.abc import Sequence

import numpy as np

from drake_inhand.estimation.se3 import cross, exp_so3, renormalize, skew

POSE_DIM = 6  # [δp (3), δθ (3)]
POSITION_SLICE = slice(0, 3)  # δp in the error state
ROTATION_SLICE = slice(3, 6)  # δθ in the error state
SURFACE_DIM = 2  # ξ_i: position on the object surface, local chart
NORMAL_FORCE_DIM = 1  # the paper's scalar normal force f_i (point contact without friction)

# Relative cut-off of the singular values of the stacked contact Jacobian J (3n, m) in J⁺.
# J's singular values are metres of contact-point motion per radian, of the order of the link
# lengths (0.02–0.2 m). A direction with σ < 1e-3 σ_max belongs to a finger near a singular
# (stretched) pose: there a 1 mm mismatch of contact points maps to ≳5 rad of joint motion, far
# outside where the linearisation holds. Dropping such directions makes them unobserved for one
# step instead of wildly wrong. numpy's default (1e-15) would keep them.
JACOBIAN_RCOND = 1e-3
# (M − Mᵀ)[_AXIAL_ROWS, _AXIAL_COLS] is the axial vector of 2·skew(M): Σ rᵢ × uᵢ for M = rᵀu.
_AXIAL_ROWS, _AXIAL_COLS = np.array([1, 2, 0]), np.array([2, 0, 1])


# ---------------------------------------------------------------------------------------------
# Error-state layout


def contact_block_dim(force_dim: int = NORMAL_FORCE_DIM) -> int:
    """Size of one contact's block [ξ_i (2), f_i (force_dim)]."""
    return SURFACE_DIM + force_dim


def state_dim(num_contacts: int, force_dim: int = NORMAL_FORCE_DIM) -> int:
    """Size of the error state: 6 + num_contacts·(2 + force_dim)."""
    return POSE_DIM + num_contacts * contact_block_dim(force_dim)


def contact_block_slice(i: int, force_dim: int = NORMAL_FORCE_DIM) -> slice:
    """Slice of contact i's whole block [ξ_i, f_i] in the error state."""
    start = POSE_DIM + i * contact_block_dim(force_dim)
    return slice(start, start + contact_block_dim(force_dim))


def contact_position_slice(i: int, force_dim: int = NORMAL_FORCE_DIM) -> slice:
    """Slice of ξ_i (2) in the error state."""
    start = contact_block_slice(i, force_dim).start
    return slice(start, start + SURFACE_DIM)


def contact_force_slice(i: int, force_dim: int = NORMAL_FORCE_DIM) -> slice:
    """Slice of f_i (force_dim) in the error state."""
    block = contact_block_slice(i, force_dim)
    return slice(block.start + SURFACE_DIM, block.stop)


# ---------------------------------------------------------------------------------------------
# Per-contact kinematic inputs


def tangent_basis(n: np.ndarray, reference: np.ndarray | None = None) -> np.ndarray:
    """(3, 2) orthonormal basis T of the plane orthogonal to the unit n; [T, n] right-handed.

    With a ``reference`` basis (a re-anchored contact's old chart), T is that basis carried
    onto the new plane: its first column projected and normalised. The chart then turns only
    as much as the normal does; built afresh, a normal on a coordinate axis has ties in the
    choice below, and a rounding difference turns the chart by 90°.
    """
    n = np.asarray(n, dtype=float)
    x, y, z = n.tolist()
    t1 = None
    if reference is not None:
        r = np.asarray(reference, dtype=float)[:, 0]
        t1 = r - (r @ n) * n
        length = float(np.sqrt(t1 @ t1))
        # Beyond a 60° turn of the normal the projection says little: start afresh.
        t1 = t1 / length if length > 0.5 else None
    if t1 is None:
        # Cross n with the coordinate axis least aligned with it: well conditioned for every
        # n. Written out: np.cross's overhead is large on one vector, and this runs per
        # contact per step.
        k = int(np.argmin((abs(x), abs(y), abs(z))))
        t1 = (np.array([0.0, z, -y]), np.array([-z, 0.0, x]), np.array([y, -x, 0.0]))[k]
        t1 /= np.sqrt(t1 @ t1)
    t2 = np.array([y * t1[2] - z * t1[1], z * t1[0] - x * t1[2], x * t1[1] - y * t1[0]])
    return np.column_stack([t1, t2])


def _frozen_array(value, shape: tuple[int, ...], name: str) -> np.ndarray:
    # A read-only view, not a copy: the caller's array stays writeable, ours cannot change.
    array = np.asarray(value, dtype=float).view()
    if array.shape != shape:
        raise ValueError(f"ContactKinematics.{name} has shape {array.shape}, expected {shape}")
    array.flags.writeable = False
    return array


@dc.dataclass(frozen=True, eq=False)
class ContactKinematics:
    """One contact's kinematics at the linearisation point, checked on construction: the
    input of ``ContactArrays.stack`` for callers other than the filter.

    Attributes
    ----------
    p_PCf : (3,) finger contact point Cf in P at the linearisation joint angles.
    J_PCf : (3, m) translational Jacobian of Cf in P w.r.t. the hand's joint velocities.
    p_OCo : (3,) contact point Co on the object surface in O: the anchor s_i (ξ_i = 0).
    T_O : (3, 2) orthonormal tangent basis of the surface at Co, in O.
    n_O : (3,) outward unit surface normal at Co, in O.
    """

    p_PCf: np.ndarray
    J_PCf: np.ndarray
    p_OCo: np.ndarray
    T_O: np.ndarray
    n_O: np.ndarray

    def __post_init__(self):
        J = np.asarray(self.J_PCf)
        if J.ndim != 2 or J.shape[0] != 3:
            raise ValueError(f"ContactKinematics.J_PCf has shape {J.shape}, expected (3, m)")
        shapes = {"p_PCf": (3,), "J_PCf": J.shape, "p_OCo": (3,), "T_O": (3, 2), "n_O": (3,)}
        for name, shape in shapes.items():
            object.__setattr__(self, name, _frozen_array(getattr(self, name), shape, name))
        t1, t2, n = self.T_O[:, 0], self.T_O[:, 1], self.n_O
        error = max(abs(t1 @ t1 - 1.0), abs(t2 @ t2 - 1.0), abs(n @ n - 1.0),
                    abs(t1 @ t2), abs(t1 @ n), abs(t2 @ n))
        if error > 1e-6:
            raise ValueError(
                "ContactKinematics: [T_O, n_O] must be orthonormal (unit normal, orthonormal "
                f"tangents orthogonal to it); max |[T n]ᵀ[T n] − I| = {error:.2e}")

    @property
    def num_joints(self) -> int:
        return self.J_PCf.shape[1]


@dc.dataclass(frozen=True, eq=False)
class ContactArrays:
    """The kinematics of n contacts stacked, at the linearisation point: what the models read.

    Attributes
    ----------
    p_PCf : (n, 3) finger contact points Cf in P at the linearisation joint angles.
    J_PCf : (n, 3, m) translational Jacobians of the Cf in P w.r.t. the joint velocities.
    p_OCo : (n, 3) the anchors Co on the object surface (ξ = 0), in O.
    T_O : (n, 3, 2) orthonormal tangent bases of the surface at the anchors, in O.
    n_O : (n, 3) outward unit surface normals at the anchors, in O.

    The filter builds one per step from its own state, which is valid by construction, and
    passes it to every model of that step; ``stack`` builds one from checked
    ``ContactKinematics``. The models never write into the arrays.
    """

    p_PCf: np.ndarray
    J_PCf: np.ndarray
    p_OCo: np.ndarray
    T_O: np.ndarray
    n_O: np.ndarray

    @classmethod
    def stack(cls, contacts: Sequence[ContactKinematics], num_joints: int | None = None
              ) -> ContactArrays:
        """The contacts' fields stacked; ``num_joints`` (m) is needed only without contacts
        (the arrays then still have the hand's size), and checked against J_PCf if given."""
        m = _num_joints(contacts, num_joints)
        if not contacts:
            return cls.empty(m)
        return cls(*(np.array([getattr(c, name) for c in contacts], dtype=float)
                     for name in ("p_PCf", "J_PCf", "p_OCo", "T_O", "n_O")))

    @classmethod
    def empty(cls, num_joints: int) -> ContactArrays:
        """No contacts, on a hand of ``num_joints`` joints."""
        return cls(np.zeros((0, 3)), np.zeros((0, 3, num_joints)), np.zeros((0, 3)),
                   np.zeros((0, 3, 2)), np.zeros((0, 3)))

    @property
    def num_contacts(self) -> int:
        return self.p_PCf.shape[0]

    @property
    def num_joints(self) -> int:
        return self.J_PCf.shape[2]

    @property
    def J_stacked(self) -> np.ndarray:
        """(3n, m) the Jacobians stacked, rows 3i..3i+2 for contact i."""
        return self.J_PCf.reshape(3 * self.num_contacts, self.num_joints)

    def take(self, indices) -> ContactArrays:
        """The contacts ``indices`` (a sequence of ints), in that order."""
        indices = np.asarray(indices, dtype=np.int64)
        return ContactArrays(self.p_PCf[indices], self.J_PCf[indices], self.p_OCo[indices],
                             self.T_O[indices], self.n_O[indices])


def _num_joints(contacts: Sequence[ContactKinematics], num_joints: int | None) -> int:
    if contacts:
        m = contacts[0].num_joints
        for i, contact in enumerate(contacts):
            if contact.num_joints != m:
                raise ValueError(f"contact {i}: J_PCf has {contact.num_joints} columns, "
                                 f"contact 0 has {m}; all contacts need the hand's m joints")
        if num_joints is not None and num_joints != m:
            raise ValueError(f"num_joints = {num_joints}, but J_PCf has {m} columns")
        return m
    if num_joints is None:
        raise ValueError("no contacts: pass num_joints so that the result has the hand's size")
    return num_joints

# ---------------------------------------------------------------------------------------------
# Motion model (6)


def object_twist(p_PO: np.ndarray, p_PCf: np.ndarray, J: np.ndarray, qdot: np.ndarray,
                 rotation_damping_length: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Object twist that best explains the finger motion: (Gᵀ)⁺ J q̇, eq. (6)
    (docs/design.md, 'Prediction').

    With sticking contacts the finger point i moves with the object,
    ``v_PCi = v_PC̄ + ω_P × (p_PCi − p_PC̄)``, about the contacts' centroid C̄ (which keeps
    the fit well conditioned whatever the object origin). Stacking gives ``Gᵀ [v; ω] = J q̇``,
    solved in the least-squares sense (minimum norm where Gᵀ is rank deficient: one contact,
    or two, which leave the rotation about their line free).

    ``rotation_damping_length`` ℓ (m) adds ``ℓ ω = 0`` rows: a rotation is believed only when
    the fingers move by more than ℓ·|ω| for it. Contacts all near one line (a pinch) leave
    the rotation about that line with a lever arm of millimetres, so squeezing and
    compliance, which are not rigid motion, would otherwise turn into large spurious turns.

    Parameters
    ----------
    p_PO : (3,) object origin in P (the point whose velocity v_P is).
    p_PCf : (n, 3) finger contact points in P.
    J : (3n, m) stacked translational Jacobians of the finger points.
    qdot : (m,) joint velocities (the paper's control u).

    Returns
    -------
    v_P : (3,) velocity of O's origin in P (m/s); w_P : (3,) angular velocity of O in P
    (rad/s). Both zero without contacts: the object is assumed to move with the palm.
    """
    p_PCf = np.asarray(p_PCf, dtype=float).reshape(-1, 3)
    n = p_PCf.shape[0]
    if n == 0:
        return np.zeros(3), np.zeros(3)
    J = np.asarray(J, dtype=float)
    if J.shape[0] != 3 * n:
        raise ValueError(f"J has {J.shape[0]} rows, expected 3·{n} for {n} contact points")
    centroid = p_PCf.sum(axis=0) / n  # sums: .mean() costs more than the arithmetic here
    r = p_PCf - centroid
    u = (J @ np.asarray(qdot, dtype=float)).reshape(n, 3)
    # About the centroid Σ r_i = 0, so GGᵀ is block diagonal: the translation is the mean
    # finger motion and ω solves (Σ (|r|² I − r rᵀ) + ℓ² I) ω = Σ r × u.
    inertia = np.eye(3) * (np.einsum("ij,ij->", r, r) + rotation_damping_length**2) - r.T @ r
    # Σ r × u is the axial vector of the antisymmetric part of rᵀu: one product, no stack.
    M = r.T @ u
    moment = (M - M.T)[_AXIAL_ROWS, _AXIAL_COLS]
    try:
        w_P = np.linalg.solve(inertia, moment)
    except np.linalg.LinAlgError:
        w_P = np.linalg.lstsq(inertia, moment, rcond=None)[0]  # one contact: no rotation
    v_centroid = u.sum(axis=0) / n
    return v_centroid + cross(w_P, np.asarray(p_PO, dtype=float) - centroid), w_P


def predict_pose(R_PO: np.ndarray, p_PO: np.ndarray, v_P: np.ndarray, w_P: np.ndarray,
                 dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Pose after moving with the twist for dt: ``p + v Δt``, ``Exp(ω Δt) R`` (eq. 14).

    ξ and f are unchanged by the prediction. Its error-state Jacobian is taken as F ≈ I: the
    dependence of the twist (through r_i and the contacts) on y is neglected, as in the paper;
    the process noise Q stands for that and for rolling and slipping.

    Returns
    -------
    R_PO : (3, 3), p_PO : (3,)
    """
    R = renormalize(exp_so3(np.asarray(w_P, dtype=float) * dt) @ np.asarray(R_PO))
    return R, np.asarray(p_PO, dtype=float) + np.asarray(v_P, dtype=float) * dt


# ---------------------------------------------------------------------------------------------
# Contact points on the object (9)


def object_contact_points(R_PO: np.ndarray, p_PO: np.ndarray, contacts: ContactArrays
                          ) -> np.ndarray:
    """(n, 3) contact points on the object in P: ``c_o,i = p_PO + R_PO p_OCo,i``."""
    if not contacts.num_contacts:
        return np.zeros((0, 3))
    return np.asarray(p_PO, dtype=float) + contacts.p_OCo @ np.asarray(R_PO).T


def surface_at_pose(R_PO: np.ndarray, p_PO: np.ndarray, contacts: ContactArrays
                    ) -> tuple[np.ndarray, np.ndarray]:
    """(n, 3) the outward normals n_P and (n, 3) the object contact points c_o of the
    contacts, in P, with the object at (R_PO, p_PO)."""
    return contacts.n_O @ R_PO.T, object_contact_points(R_PO, p_PO, contacts)


def object_contact_points_jacobian(R_PO: np.ndarray, contacts: ContactArrays,
                                   force_dim: int = NORMAL_FORCE_DIM) -> np.ndarray:
    """(3n, dim) ∂c_o/∂δy, rows 3i..3i+2 for contact i, dim = state_dim(n, force_dim).

    ``∂c_o,i/∂δp = I``, ``∂c_o,i/∂δθ = −[R s_i]×`` (left perturbation, s_i = p_OCo,i),
    ``∂c_o,i/∂ξ_i = R T_i``; the forces do not move the points.
    """
    R_PO = np.asarray(R_PO)
    n = contacts.num_contacts
    H = np.zeros((n, 3, state_dim(n, force_dim)))
    if n == 0:
        return H.reshape(0, H.shape[2])
    s_P = contacts.p_OCo @ R_PO.T  # (n, 3): R s_i
    x, y, z = s_P.T
    H[:, [0, 1, 2], [0, 1, 2]] = 1.0
    # −[R s]× in the rotation columns 3..5.
    H[:, 0, 4], H[:, 0, 5] = z, -y
    H[:, 1, 3], H[:, 1, 5] = -z, x
    H[:, 2, 3], H[:, 2, 4] = y, -x
    tangents = R_PO @ contacts.T_O  # (n, 3, 2)
    # Contact i's ξ columns, all contacts in one assignment: H[i, :, columns[i]] = R T_i.
    columns = (POSE_DIM + contact_block_dim(force_dim) * np.arange(n)[:, None]
               + np.arange(SURFACE_DIM))
    H[np.arange(n)[:, None], :, columns] = np.swapaxes(tangents, 1, 2)
    return H.reshape(3 * n, -1)


def gap_jacobian(p_PO: np.ndarray, n_P: np.ndarray, p_PCo: np.ndarray) -> np.ndarray:
    """(k, 6) ∂g/∂δ(pose) of k gaps ``g = nᵀ (c_f − c_o)`` between a fixed finger point c_f
    and the object's surface at c_o, along its outward normal n (both in P, both moving
    with the object): ``∂g/∂δp = −nᵀ``, ``∂g/∂δθ = −((c_o − p_PO) × n)ᵀ``.

    A flat link face touches the object over an area: where along the face is ill-defined,
    but how far it is from the surface is not. Its contact is measured by this gap, the
    link's signed distance to the object at the estimated pose (``EstimatorModel.link_gaps``).
    """
    n_P = np.asarray(n_P, dtype=float).reshape(-1, 3)
    r = np.asarray(p_PCo, dtype=float).reshape(-1, 3) - np.asarray(p_PO, dtype=float)
    return np.hstack([-n_P, -cross(r, n_P)])


def anchor_sensitivity(R_PO: np.ndarray, p_OCo: np.ndarray, T_O: np.ndarray) -> np.ndarray:
    """(2, 6) ∂ξ/∂δ(pose) of an anchor found where the estimated object meets a finger.

    The finger point c_f is fixed in P; the anchor is c_f seen through the estimated pose.
    If the truth is the estimate moved by δ, the true surface point under the finger lies at
    ξ with ``R T ξ + δp − [R s]× δθ = 0`` along the surface: ``ξ = −Tᵀ Rᵀ (δp − [R s]× δθ)``.
    With it the tangential part of the contact's position measurement says nothing about
    the pose (``H_t [I; G] = 0``), as it should: the finger touches wherever the object is.
    """
    return -(R_PO @ T_O).T @ np.hstack([np.eye(3), -skew(R_PO @ p_OCo)])


# ---------------------------------------------------------------------------------------------
# Joint position model (8)


def _pinv(J: np.ndarray, rcond: float) -> np.ndarray:
    if J.shape[0] == 0:
        return np.zeros((J.shape[1], 0))
    return np.linalg.pinv(J, rcond=rcond)


def joint_position_model(q_hat_prev: np.ndarray, R_PO: np.ndarray, p_PO: np.ndarray,
                         contacts: ContactArrays, *,
                         force_dim: int = NORMAL_FORCE_DIM, rcond: float = JACOBIAN_RCOND
                         ) -> tuple[np.ndarray, np.ndarray]:
    """Eq. (8): the joint positions that bring the fingers onto the estimated object points.

    ``ĥ_q = q̂_prev + J⁺ (c_o(y) − c_f(q̂_prev))``, ``H_q = J⁺ ∂c_o/∂δy`` (exact given J: J and
    c_f are evaluated at q̂_prev, which does not depend on y). Innovation ``ν = q_meas − ĥ_q``.

    Joints whose columns of J are zero (links without contact) get ``ĥ_q = q̂_prev`` and zero
    rows of H; the caller puts the measured values into q̂_prev there (docs/design.md,
    'Joint position model (8)'), so their innovation is zero.

    Parameters
    ----------
    q_hat_prev : (m,) the model's previous joint estimate, the linearisation point.
    R_PO : (3, 3), p_PO : (3,) the estimated (predicted) object pose.
    contacts : n contacts, kinematics (p_PCf, J_PCf) evaluated at q_hat_prev.
    rcond : relative singular-value cut-off of J⁺ (see JACOBIAN_RCOND).

    Returns
    -------
    h_q : (m,), H_q : (m, state_dim(n, force_dim))
    """
    q_hat_prev = np.asarray(q_hat_prev, dtype=float)
    if contacts.num_joints != q_hat_prev.shape[0]:
        raise ValueError(f"q_hat_prev has {q_hat_prev.shape[0]} joints, but J_PCf has "
                         f"{contacts.num_joints} columns")
    J_pinv = _pinv(contacts.J_stacked, rcond)
    mismatch = (object_contact_points(R_PO, p_PO, contacts) - contacts.p_PCf).ravel()
    H_c = object_contact_points_jacobian(R_PO, contacts, force_dim)
    return q_hat_prev + J_pinv @ mismatch, J_pinv @ H_c


def joint_position_innovation_at_measurement(
        R_PO: np.ndarray, p_PO: np.ndarray, contacts: ContactArrays, *,
        force_dim: int = NORMAL_FORCE_DIM, rcond: float = JACOBIAN_RCOND
        ) -> tuple[np.ndarray, np.ndarray]:
    """Eq. (8) linearised at the measurement (q̂_prev := q_meas): returns the innovation.

    ``ν = J⁺ (c_f(q_meas) − c_o(y))``: the pseudo-measurement "joint displacement that would
    bring the measured finger points onto the estimated object points", with the sign of
    ``z − h`` (it equals ``q_meas − ĥ_q`` of ``joint_position_model`` evaluated at q_meas), and
    ``H = J⁺ ∂c_o/∂δy`` (so ``∂ν/∂δy = −H``). Update: ``δy = K ν``.

    Parameters
    ----------
    R_PO : (3, 3), p_PO : (3,) the estimated (predicted) object pose.
    contacts : n contacts, kinematics (p_PCf, J_PCf) evaluated at the measured q.

    Returns
    -------
    innovation : (m,), H : (m, state_dim(n, force_dim))
    """
    J_pinv = _pinv(contacts.J_stacked, rcond)
    mismatch = (contacts.p_PCf - object_contact_points(R_PO, p_PO, contacts)).ravel()
    H_c = object_contact_points_jacobian(R_PO, contacts, force_dim)
    return J_pinv @ mismatch, J_pinv @ H_c


# ---------------------------------------------------------------------------------------------
# Finger contact point (11)


def sphere_finger_point(p_LSc: np.ndarray, radius: float, n_L: np.ndarray) -> np.ndarray:
    """Eq. (11) for a sphere tip: the point whose outward link normal is −n, ``p_LSc − r n_L``.

    Parameters
    ----------
    p_LSc : (3,) sphere centre in the link frame L.
    radius : sphere radius (m).
    n_L : (3,) the object's outward unit normal at the contact, expressed in L.

    Returns
    -------
    p_LCf : (3,) finger contact point in L.

    Other link shapes (boxes, meshes) have no unique such point when a face touches (the
    support point of a box in −n jumps between vertices); the estimator keeps the witness
    point found at detection for them.
    """
    n_L = np.asarray(n_L, dtype=float)
    return np.asarray(p_LSc, dtype=float) - radius * n_L / np.linalg.norm(n_L)
