"""Numbers reported about a run: the true object motion and whether the grasp held.

Inputs are (N, 4, 4) arrays of X_PO (object frame O in the palm frame P). Reports use mm and
degrees; everything else is SI.
"""

from __future__ import annotations

import numpy as np

from drake_inhand.se3 import log_so3, rotation_angle

# A held object ends touching at least this many hand links ...
HELD_MIN_CONTACT_LINKS = 2
# ... and moving slower than this in P over the last HELD_WINDOW_S seconds (m/s).
HELD_MAX_SPEED = 0.02
HELD_WINDOW_S = 0.1


def rotation_vectors_from_start(X_PO: np.ndarray) -> np.ndarray:
    """(N, 3) rotation vectors (rad, in P) of R_PO(t) R_PO(0)ᵀ."""
    R0 = X_PO[0, :3, :3]
    return np.array([log_so3(X[:3, :3] @ R0.T) for X in X_PO])


def main_rotation_axis(rotation_vectors: np.ndarray) -> np.ndarray:
    """Unit axis (in P) along which the rotation vectors spread most (principal component)."""
    centred = rotation_vectors - rotation_vectors.mean(axis=0)
    if not np.any(centred):
        return np.array([0.0, 0.0, 1.0])
    _, _, Vt = np.linalg.svd(centred, full_matrices=False)
    return Vt[0]


def true_motion(t: np.ndarray, X_PO: np.ndarray, manipulation_start: float = 0.0) -> dict:
    """The change of the true pose between the first and last sample, in mm and degrees.

    ``rotation_range_deg`` is the largest minus the smallest rotation about the main axis of
    manipulation (the principal direction of the rotation vectors), over the samples from
    ``manipulation_start`` (s) on, so that the settling of the grasp does not count.
    """
    displacement = X_PO[-1, :3, 3] - X_PO[0, :3, 3]
    rotation = rotation_angle(X_PO[0, :3, :3].T @ X_PO[-1, :3, :3])
    vectors = rotation_vectors_from_start(X_PO[t >= manipulation_start])
    axis = main_rotation_axis(vectors)
    about_axis = vectors @ axis
    return {
        "displacement_mm": float(np.linalg.norm(displacement) * 1e3),
        "rotation_deg": float(np.degrees(rotation)),
        "rotation_range_deg": float(np.degrees(about_axis.max() - about_axis.min())),
        "main_rotation_axis_P": [float(a) for a in axis],
    }


def object_held(t: np.ndarray, X_PO: np.ndarray, in_contact: np.ndarray) -> bool:
    """The object ends touching >= 2 hand links and at rest in the palm frame."""
    if len(t) < 2 or in_contact.size == 0:
        return False
    window = t >= t[-1] - HELD_WINDOW_S
    first = int(np.argmax(window))
    elapsed = t[-1] - t[first]
    if elapsed <= 0.0:
        return False
    speed = np.linalg.norm(X_PO[-1, :3, 3] - X_PO[first, :3, 3]) / elapsed
    return bool(in_contact[-1].sum() >= HELD_MIN_CONTACT_LINKS and speed < HELD_MAX_SPEED)
