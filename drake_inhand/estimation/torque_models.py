"""The paper's joint torque models, eqs. (12)–(13), and their frictional hard-finger
variant, with analytic Jacobians; the friction cone and the actuator torque's conversion to
the contacts' joint torque. Numpy only.

The layout of the error state, the conventions and the kinematic inputs (``ContactArrays``)
are ``grasp_models``'. Frames: P palm, O object; all SI: m, rad, N, N·m.
"""

from __future__ import annotations

import numpy as np

from drake_inhand.estimation.grasp_models import (
    NORMAL_FORCE_DIM,
    POSE_DIM,
    ROTATION_SLICE,
    SURFACE_DIM,
    ContactArrays,
    contact_block_dim,
    state_dim,
)
from drake_inhand.estimation.se3 import skew_stack

# ---------------------------------------------------------------------------------------------
# Joint torque model (12), (13)


def torque_model(R_PO: np.ndarray, contacts: ContactArrays, forces: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Eqs. (12)–(13), point contact without friction: ``ĥ_τ = Σ_i J_iᵀ n_i f_i``.

    ``n_i = R_PO n_O,i`` is the object's outward normal in P, so ``λ_i = f_i n_i`` is the force
    the object exerts on the finger and ĥ_τ is the generalized force it causes on the hand
    (the τ_ext of ``external_torque_from_actuator``).

    Jacobian: ``∂/∂f_i = J_iᵀ n_i``, ``∂/∂δθ = Σ_i J_iᵀ (−[n_i]×) f_i`` (n_i ← n_i + δθ × n_i),
    ``∂/∂δp = 0``. ``∂/∂ξ_i = 0``: the change of the normal with ξ (surface curvature, of size
    ``J_iᵀ R T_i f_i / ρ`` on a sphere of radius ρ) is neglected, and so is ``∂J/∂y``.

    Parameters
    ----------
    R_PO : (3, 3) estimated object rotation.
    contacts : n contacts with J_PCf at the linearisation joint angles.
    forces : (n,) normal forces f_i (N).

    Returns
    -------
    h_tau : (m,), H_tau : (m, state_dim(n, 1))
    """
    R_PO = np.asarray(R_PO)
    forces = np.asarray(forces, dtype=float).reshape(-1)
    n, m = contacts.num_contacts, contacts.num_joints
    if forces.shape[0] != n:
        raise ValueError(f"forces has {forces.shape[0]} entries, expected one per contact ({n})")
    H = np.zeros((m, state_dim(n, NORMAL_FORCE_DIM)))
    if n == 0:
        return np.zeros(m), H
    # All contacts at once (this runs at every step): J (n, 3, m), normals n_P (n, 3).
    J = contacts.J_PCf
    normals = contacts.n_O @ R_PO.T
    loads = np.einsum("kim,ki->mk", J, normals)  # a_i = J_iᵀ n_i, one column per contact
    # Σ_i J_iᵀ (−[n_i f_i]×): one product with the skew matrices stacked (3n, 3).
    H[:, ROTATION_SLICE] = J.reshape(3 * n, m).T @ (
        -skew_stack(normals * forces[:, None])).reshape(3 * n, 3)
    H[:, POSE_DIM + SURFACE_DIM::contact_block_dim(NORMAL_FORCE_DIM)] = loads
    return loads @ forces, H


def frictional_torque_model(R_PO: np.ndarray, contacts: ContactArrays, forces: np.ndarray
                            ) -> tuple[np.ndarray, np.ndarray]:
    """Hard-finger contacts with friction (docs/design.md, 'Torque model (12)–(13) and
    hard-finger contacts'): ``ĥ_τ = Σ_i J_iᵀ λ_i``.

    ``λ_i = R_PO (n_O,i f_n,i + T_O,i f_t,i)``: a 3-D force in the contact frame, which is
    attached to the object's anchor and so turns with it. Its normal part is the paper's
    f_i; the tangential part is friction, which the frictionless model (13) would read as a
    turned normal. The caller keeps λ inside the friction cone (``project_to_cone``).

    Jacobian: ``∂/∂[f_n, f_t] = J_iᵀ R [n_O, T_O]``, ``∂/∂δθ = Σ_i J_iᵀ (−[λ_i]×)``,
    ``∂/∂δp = 0``; the frame's change with ξ is neglected as in ``torque_model``.

    Parameters
    ----------
    forces : (n, 3) per contact [f_n, f_t1, f_t2] (N), tangential along T_O's columns.

    Returns
    -------
    h_tau : (m,), H_tau : (m, state_dim(n, 3))
    """
    R_PO = np.asarray(R_PO)
    forces = np.asarray(forces, dtype=float).reshape(-1, 3)
    n, m = contacts.num_contacts, contacts.num_joints
    if forces.shape[0] != n:
        raise ValueError(f"forces has {forces.shape[0]} rows, expected one per contact ({n})")
    H = np.zeros((m, state_dim(n, 3)))
    if n == 0:
        return np.zeros(m), H
    J = contacts.J_PCf  # (n, 3, m)
    J_T = J.reshape(3 * n, m).T  # (m, 3n): [J_1ᵀ … J_nᵀ]
    frames_P = contact_frames_P(R_PO, contacts)  # (n, 3, 3) [n, T] in P
    lambdas = (frames_P @ forces[:, :, None])[:, :, 0]  # (n, 3) in P
    h = J_T @ lambdas.ravel()
    # Σ_i J_iᵀ (−[λ_i]×): one product with the skew matrices stacked (3n, 3).
    H[:, ROTATION_SLICE] = J_T @ (-skew_stack(lambdas)).reshape(3 * n, 3)
    force_columns = (POSE_DIM + contact_block_dim(3) * np.arange(n)[:, None] + SURFACE_DIM
                     + np.arange(3)).ravel()
    H[:, force_columns] = force_torque_columns(J, frames_P)
    return h, H


def force_torque_columns(J_PCf: np.ndarray, frames_P: np.ndarray) -> np.ndarray:
    """(m, n·k): the joint torque of a unit force along each of n contacts' k force directions
    (``J_iᵀ d``), from (n, 3, m) Jacobians and (n, 3, k) directions in P (the frame's first
    k columns: the normal, then the tangents)."""
    n, _, m = J_PCf.shape
    return np.einsum("kim,kil->mkl", J_PCf, frames_P).reshape(m, n * frames_P.shape[2])


def contact_frames_P(R_PO: np.ndarray, contacts: ContactArrays) -> np.ndarray:
    """(n, 3, 3) each contact's frame [n, T] (normal, then tangents) in P."""
    frames = np.concatenate([contacts.n_O[:, :, None], contacts.T_O], axis=2)
    return np.asarray(R_PO) @ frames


def project_to_cone(forces: np.ndarray, mu: float) -> np.ndarray:
    """(n, 3) [f_n, f_t] clamped to the friction cone: f_n ≥ 0, |f_t| ≤ μ f_n."""
    forces = np.array(forces, dtype=float).reshape(-1, 3)
    forces[:, 0] = np.maximum(forces[:, 0], 0.0)
    tangential = np.sqrt(np.einsum("ki,ki->k", forces[:, 1:], forces[:, 1:]))
    limit = mu * forces[:, 0]
    scale = np.where(tangential > limit, limit / np.maximum(tangential, 1e-300), 1.0)
    forces[:, 1:] *= scale[:, None]
    return forces


# ---------------------------------------------------------------------------------------------
# Torque conversion (docs/design.md, 'Actuator and external torque')


def external_torque_from_actuator(tau_act: np.ndarray, tau_g: np.ndarray, v: np.ndarray,
                                  damping: np.ndarray, sign: float = 1.0) -> np.ndarray:
    """(m,) joint torque caused by contacts from actuator torque, quasi-statically.

    Drake's equations of motion put gravity on the right-hand side:
    ``M v̇ + C v = τ_g + τ_act − D v + τ_ext`` with ``τ_g = CalcGravityGeneralizedForces``.
    Quasi-static (``M v̇ + C v ≈ 0``): ``τ_ext = −(sign·τ_act + τ_g − D v)``.

    ``sign`` is the source's actuator-torque convention relative to Drake's actuation (+1: the
    reported torque is Drake's actuation; −1: reported with the opposite sign); it multiplies
    τ_act only, since τ_g and D v come from the model. Pass zeros for τ_g or D to leave gravity
    or damping uncompensated (a source that compensates them already).

    Parameters
    ----------
    tau_act : (m,) actuator torque (N·m); tau_g : (m,) the model's gravity generalized forces;
    v : (m,) joint velocities (rad/s); damping : (m,) joint damping D (N·m·s/rad).
    """
    return -(sign * np.asarray(tau_act, dtype=float) + np.asarray(tau_g, dtype=float)
             - np.asarray(damping, dtype=float) * np.asarray(v, dtype=float))
