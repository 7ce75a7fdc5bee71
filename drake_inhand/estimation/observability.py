"""What a grasp's contacts can tell about the object's pose: the information in the true
contacts' normal directions, on top of the vision prior.

A contact whose point may slide on the surface (ξ free) fixes the object only along its
normal: moving the object by the error δ = [δp, δθ] (the filter's, in P: p ← p + δp,
R ← exp(δθ) R) moves the contact point c by δp + δθ × (c − p), and the gap changes by
nᵀδc = nᵀδp + ((c − p) × n)ᵀδθ. A pose direction that no contact's row sees (sliding a
brush along its flat faces, rolling it about the edge its fingertips rest on) keeps the
vision estimate's uncertainty, whatever a filter does. A box link's edge lying level on a flat
face (``edge_alignment``) adds what the filter's level-edge rows see: h = nᵀu changes by
(n × u)ᵀδθ.
"""

from __future__ import annotations

import dataclasses as dc

import numpy as np

from drake_inhand.estimation import edge_alignment
from drake_inhand.estimation.estimator_config import CALIBRATED_K, EstimatorConfig


def contact_normal_rows(p_PO: np.ndarray, c_P: np.ndarray, n_P: np.ndarray) -> np.ndarray:
    """(k, 6) d(gap)/dδ of k contacts at points c_P (k, 3) with unit normals n_P (k, 3),
    for an object whose frame O is at p_PO."""
    c_P, n_P = np.atleast_2d(c_P), np.atleast_2d(n_P)
    return np.hstack([n_P, np.cross(c_P - p_PO, n_P)])


def pose_information(rows: np.ndarray, variances: np.ndarray) -> np.ndarray:
    """(6, 6) Fisher information of the pose from independent gap measurements with these
    variances (m²)."""
    rows = np.atleast_2d(rows)
    return rows.T @ (rows / np.asarray(variances, dtype=float)[:, None])


def posterior_pose_covariance(P_prior: np.ndarray, information: np.ndarray) -> np.ndarray:
    """(6, 6) covariance of the pose given the prior P_prior and the contacts' information:
    (P⁻¹ + I)⁻¹, by Cholesky solves."""
    L = np.linalg.cholesky(P_prior)
    # With A = Lᵀ I L: (P⁻¹ + I)⁻¹ = L (1 + A)⁻¹ Lᵀ, well conditioned for any I ⪰ 0.
    A = L.T @ information @ L
    middle = np.linalg.solve(np.eye(6) + A, np.eye(6))
    return L @ (0.5 * (middle + middle.T)) @ L.T


def object_frame_sigmas(R_PO: np.ndarray, covariance: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """1σ (m, rad) along and about the axes x_O, y_O, z_O of a pose covariance in P."""
    R_OP = R_PO.T

    def sigmas(block):
        return np.sqrt(np.maximum(np.diag(R_OP @ block @ R_OP.T), 0.0))

    return sigmas(covariance[:3, :3]), sigmas(covariance[3:, 3:])


def physical_gap_variance(config: EstimatorConfig, is_sphere: bool, sigma_q: float,
                          J_n: np.ndarray) -> float:
    """Variance (m²) of a contact's gap from its physical errors: the contact model's first
    estimate (the calibrated σ divided by CALIBRATED_K) and the joint sensors' noise moved
    by the finger, J_n = nᵀ J (m,)."""
    sigma = config.sigma_contact_position if is_sphere else config.sigma_flat_contact_normal
    return (sigma / CALIBRATED_K) ** 2 + sigma_q**2 * float(J_n @ J_n)


@dc.dataclass
class ContactSnapshot:
    """Where the hand truly touches the object at one instant, in P."""

    links: list[int]
    c_P: np.ndarray  # (k, 3) contact points on the object
    n_P: np.ndarray  # (k, 3) outward normals
    J_n: np.ndarray  # (k, m) nᵀ J of the finger point: joints to gap
    # The level edges of box links (edge_alignment): (r, 6) d(h)/dδ and (r, m) d(h)/dq.
    level_rows: np.ndarray = dc.field(default_factory=lambda: np.zeros((0, 6)))
    level_J_q: np.ndarray | None = None


def true_contacts(model, q: np.ndarray, X_PO, links: list[int], max_distance: float = 0.005,
                  config: EstimatorConfig | None = None) -> ContactSnapshot:
    """The contacts of ``links`` (model link indices the simulator has in contact) with the
    object at the joint angles q and the true pose X_PO (RigidTransform), from the model's
    signed-distance query; a link further than ``max_distance`` (m) is left out. With a
    ``config`` whose edge_alignment is on, the level edges the filter would measure too."""
    model.set_configuration(q, X_PO)
    wanted = set(links)
    found = [d for d in model.link_object_distances(max_distance) if d.link in wanted]
    m = model.num_joints
    if not found:
        return ContactSnapshot([], np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, m)))
    _, J = model.finger_points([d.link for d in found], np.array([d.p_LCf for d in found]))
    n_P = np.array([d.n_P for d in found])
    J_n = np.einsum("ki,kim->km", n_P, J.reshape(len(found), 3, -1))
    snapshot = ContactSnapshot([d.link for d in found], np.array([d.p_PCo for d in found]),
                               n_P, J_n)
    if config is not None and config.edge_alignment and model.object_faces_flat:
        level_edges(model, snapshot, X_PO.rotation().matrix(), config.edge_alignment_max_angle)
    return snapshot


def level_edges(model, snapshot: ContactSnapshot, R_PO: np.ndarray, max_angle: float) -> None:
    """The snapshot's level-edge rows, as the filter takes them: a box link that is its
    finger's only contact, on a face of the object, with its box axes within ``max_angle``
    of the face."""
    chains = np.array([model.angular_jacobian(link).any(axis=0) for link in snapshot.links])
    lone = edge_alignment.lone_contacts(chains)
    rows, J_q = [], []
    for i, link in enumerate(snapshot.links):
        if link not in model.link_boxes or not lone[i]:
            continue
        part = edge_alignment.link_rows(model, link, R_PO.T @ snapshot.n_P[i], R_PO, max_angle)
        if part is not None:
            _, H_theta, J = part
            rows.append(np.hstack([np.zeros((len(H_theta), 3)), H_theta]))
            J_q.append(J)
    if rows:
        snapshot.level_rows, snapshot.level_J_q = np.vstack(rows), np.vstack(J_q)


def one_look_sigmas(snapshot: ContactSnapshot, X_PO, P_prior: np.ndarray,
                    config: EstimatorConfig, sigma_q: float, spheres) -> dict:
    """The pose's 1σ along and about each axis of O from the prior alone, and with one look
    at the snapshot's contacts (mm, degrees); the share of the prior's σ the contacts remove."""
    R_PO = X_PO.rotation().matrix()
    variances = np.array([physical_gap_variance(config, link in spheres, sigma_q, J_n)
                          for link, J_n in zip(snapshot.links, snapshot.J_n, strict=True)])
    information = (pose_information(contact_normal_rows(X_PO.translation(), snapshot.c_P,
                                                        snapshot.n_P), variances)
                   if snapshot.links else np.zeros((6, 6)))
    if len(snapshot.level_rows):
        level_variances = (config.sigma_edge_alignment / CALIBRATED_K) ** 2 + sigma_q**2 * (
            np.einsum("rm,rm->r", snapshot.level_J_q, snapshot.level_J_q))
        information = information + pose_information(snapshot.level_rows, level_variances)
    posterior = posterior_pose_covariance(P_prior, information)
    prior_p, prior_r = object_frame_sigmas(R_PO, P_prior)
    post_p, post_r = object_frame_sigmas(R_PO, posterior)
    return {
        "contacts": len(snapshot.links),
        "level_edges": len(snapshot.level_rows),
        "prior_position_sigma_O_mm": (1e3 * prior_p).tolist(),
        "prior_rotation_sigma_O_deg": np.degrees(prior_r).tolist(),
        "one_look_position_sigma_O_mm": (1e3 * post_p).tolist(),
        "one_look_rotation_sigma_O_deg": np.degrees(post_r).tolist(),
        "position_sigma_removed": (1.0 - post_p / prior_p).tolist(),
        "rotation_sigma_removed": (1.0 - post_r / prior_r).tolist(),
    }
