"""A box link's edge lying on a flat object face: the rows that hold it level.

A fingertip sphere touches at a point, and its three position rows fix where. A box link
touches a flat face along an edge (or over a face): its gap row says how far the link is from
the face, but not that the edge lies on it. Pressed onto the face, the edge levels with it
(the object turns until it does): the simulator's brush grasps hold the thumb's distal link
level to within 0.6° (median 0.1°), its other axes 21° or more off the face
(``python -m drake_inhand.evaluation.benchmarks.level_edges``). So each axis
u of the link's box that the estimate has within ``max_angle`` of the face plane gives one
row: ``h = n_Pᵀ u_P = 0``, n_P the outward normal of the face the contact lies on.

Jacobians, with R_PO ← exp(δθ) R_PO and the link turning at ω = J_ω q̇: ``∂h/∂δθ = (n × u)ᵀ``
and ``∂h/∂q = (u × n)ᵀ J_ω``. The face is flat, so its normal does not move with ξ.

Frames: P palm, O object, L the link, G its box (``U_PG``'s columns are the box's axes in P).
All SI; angles in radians.
"""

from __future__ import annotations

import numpy as np

# A contact normal within this angle (rad) of a face's normal is that face's: with the estimate
# penetrating the object, the signed distance's normal leans off the face by several degrees;
# at an edge it lies between two faces, 45° from each.
FACE_ANGLE = np.radians(20.0)


def face_normal(n_O: np.ndarray, face_normals_O: np.ndarray) -> np.ndarray | None:
    """The face normal (3,) of ``face_normals_O`` (F, 3) within FACE_ANGLE of the contact
    normal n_O (3,), or None for a contact on an edge or a corner."""
    cosines = face_normals_O @ n_O
    best = int(np.argmax(cosines))
    return face_normals_O[best] if cosines[best] > np.cos(FACE_ANGLE) else None


def level_axes(U_PG: np.ndarray, n_P: np.ndarray, max_angle: float) -> np.ndarray:
    """(r, 3) the box axes (columns of U_PG (3, 3)) within ``max_angle`` (rad) of the plane
    normal to n_P (3,): r = 1 for an edge on the face, 2 for the box lying face-on."""
    sines = np.abs(n_P @ U_PG)
    return U_PG[:, sines < np.sin(max_angle)].T


def alignment_rows(R_PO: np.ndarray, n_O: np.ndarray, u_P: np.ndarray, J_omega: np.ndarray):
    """h (r,), ∂h/∂δθ (r, 3) and ∂h/∂q (r, m) of r level axes u_P (r, 3) of one link on the
    face of outward normal n_O (3,) in O, the link's angular Jacobian J_omega (3, m) in P."""
    n_P = R_PO @ n_O
    u_P = np.asarray(u_P, dtype=float).reshape(-1, 3)
    h = u_P @ n_P
    # n × u for each row u, as u S(n)ᵀ: np.cross's overhead dominates on a (1, 3) array.
    S_n = np.array([[0.0, -n_P[2], n_P[1]], [n_P[2], 0.0, -n_P[0]], [-n_P[1], n_P[0], 0.0]])
    H_theta = u_P @ S_n.T
    J_q = -H_theta @ J_omega
    return h, H_theta, J_q


def lone_contacts(chains: np.ndarray) -> np.ndarray:
    """(n,) bool: contact i is the only one on its finger (or moves with no joint).
    ``chains`` (n, m) bool: the joints that move each contact's link (contacts that share a
    joint share a finger)."""
    return np.count_nonzero((chains[:, None, :] & chains[None, :, :]).any(axis=2), axis=1) <= 1


def box_axes(model, link: int) -> np.ndarray:
    """U_PG (3, 3): box link ``link``'s axes (columns) in P at the model's configuration."""
    return model.R_PL(link) @ model.link_boxes[link]


def link_face(model, link: int, n_O: np.ndarray):
    """The face normal (3,) in O under box link ``link``'s contact of normal n_O (3,) and
    the link box's axes U_PG (3, 3) in P at the model's configuration, or None on an edge."""
    face = face_normal(n_O, model.object_face_normals)
    if face is None:
        return None
    return face, box_axes(model, link)


def link_rows(model, link: int, n_O: np.ndarray, R_PO: np.ndarray, max_angle: float):
    """``alignment_rows`` of box link ``link`` (its contact's normal n_O (3,) in O) for the
    axes within ``max_angle`` of the face under it, or None where there are none."""
    found = link_face(model, link, n_O)
    if found is None:
        return None
    face, U_PG = found
    axes = level_axes(U_PG, R_PO @ face, max_angle)
    if not len(axes):
        return None
    return alignment_rows(R_PO, face, axes, model.angular_jacobian(link))
