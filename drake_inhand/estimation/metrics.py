"""Numbers reported about a run: the true object motion and whether the grasp held.

Inputs are (N, 4, 4) arrays of X_PO (object frame O in the palm frame P). Reports use mm and
degrees; everything else is SI.
"""

from __future__ import annotations

import numpy as np
from scipy.stats import chi2

from drake_inhand.estimation.se3 import log_so3, rotation_angle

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
    window = X_PO[t >= manipulation_start]
    vectors = rotation_vectors_from_start(window) if len(window) else np.zeros((1, 3))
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


def tilt_angle(R_true: np.ndarray, R_est: np.ndarray, axis_O: np.ndarray) -> float:
    """Angle (rad) between the symmetry axis as truly and as estimatedly placed in P."""
    a_true, a_est = R_true @ axis_O, R_est @ axis_O
    return float(np.arctan2(np.linalg.norm(np.cross(a_true, a_est)), a_true @ a_est))


def pose_errors(X_true: np.ndarray, X_est: np.ndarray, axis_O) -> tuple[float, float]:
    """Position error (m) and orientation error (rad; the tilt error for a symmetric object)."""
    position = float(np.linalg.norm(X_true[:3, 3] - X_est[:3, 3]))
    if axis_O is not None:
        return position, tilt_angle(X_true[:3, :3], X_est[:3, :3], axis_O)
    return position, rotation_angle(X_true[:3, :3].T @ X_est[:3, :3])


def tangent_error(X_true: np.ndarray, X_est: np.ndarray) -> np.ndarray:
    """The 6-D error e with X_true = retract(X_est, e) (se3 convention)."""
    return np.concatenate([X_true[:3, 3] - X_est[:3, 3],
                           log_so3(X_true[:3, :3] @ X_est[:3, :3].T)])


def object_frame_errors(X_true: np.ndarray, X_est: np.ndarray, P_pose: np.ndarray) -> dict:
    """The pose error and the filter's 1σ along each axis of the true object frame O (mm,
    degrees, [x_O, y_O, z_O]): which directions of the pose the contacts do not hold.

    The error is ``tangent_error`` (in P) turned into O; so is the pose block of P. About a
    symmetry axis the rotation entry is the spin, which is not estimated.
    """
    R_OP = X_true[:3, :3].T
    error = tangent_error(X_true, X_est)

    def sigmas(block):
        return np.sqrt(np.maximum(np.diag(R_OP @ block @ R_OP.T), 0.0))

    return {
        "position_error_O_mm": (1e3 * R_OP @ error[:3]).tolist(),
        "position_sigma_O_mm": (1e3 * sigmas(P_pose[:3, :3])).tolist(),
        "rotation_error_O_deg": np.degrees(R_OP @ error[3:]).tolist(),
        "rotation_sigma_O_deg": np.degrees(sigmas(P_pose[3:, 3:])).tolist(),
    }


def observable_basis(X_est: np.ndarray, axis_O) -> np.ndarray:
    """(6, k) orthonormal basis of the scored pose error directions: all 6, or for a symmetric
    object the 5 without the spin about its axis (unobservable): the translations and two
    rotations about axes u, a × u normal to the estimated axis a (in P)."""
    if axis_O is None:
        return np.eye(6)
    a_P = X_est[:3, :3] @ axis_O
    # Two unit axes normal to a_P: start from the coordinate axis least aligned with it.
    u = np.cross(a_P, np.eye(3)[int(np.argmin(np.abs(a_P)))])
    u /= np.linalg.norm(u)
    basis = np.zeros((6, 5))
    basis[:3, :3] = np.eye(3)
    basis[3:, 3], basis[3:, 4] = u, np.cross(a_P, u)
    return basis


def scored_error(X_true: np.ndarray, X_est: np.ndarray, axis_O) -> np.ndarray:
    """The pose error in ``observable_basis`` coordinates. For a symmetric object the
    rotation error is the swing that turns the estimated axis onto the true one (normal to
    the estimated axis): the log of the full rotation error would mix in the spin, whatever
    its size, and the spin is not estimated at all."""
    if axis_O is None:
        return tangent_error(X_true, X_est)
    a_est, a_true = X_est[:3, :3] @ axis_O, X_true[:3, :3] @ axis_O
    normal = np.cross(a_est, a_true)
    angle = np.arctan2(np.linalg.norm(normal), a_est @ a_true)
    swing = normal * (angle / np.linalg.norm(normal)) if angle > 0 else np.zeros(3)
    error = np.concatenate([X_true[:3, 3] - X_est[:3, 3], swing])
    return observable_basis(X_est, axis_O).T @ error


def scored(X_true: np.ndarray, X_est: np.ndarray, P_pose: np.ndarray, axis_O
           ) -> tuple[np.ndarray, np.ndarray]:
    """The scored error (``scored_error``) and its claimed covariance in the same basis."""
    basis = observable_basis(X_est, axis_O)
    return scored_error(X_true, X_est, axis_O), basis.T @ P_pose @ basis


def nees_of(e: np.ndarray, S: np.ndarray) -> float:
    """eᵀ S⁻¹ e; inf if S is singular."""
    try:
        return float(e @ np.linalg.solve(S, e))
    except np.linalg.LinAlgError:
        return float("inf")


def within_3sigma(e: np.ndarray, S: np.ndarray) -> bool:
    """Whether every component of e lies inside its own ±3σ band of S."""
    return bool(np.all(np.abs(e) <= 3.0 * np.sqrt(np.maximum(np.diag(S), 0.0))))


def sigma_along(e: np.ndarray, S: np.ndarray) -> float:
    """The 1σ of S along e's direction (its largest σ if e is zero)."""
    norm = float(np.linalg.norm(e))
    if norm == 0.0:
        return float(np.sqrt(max(np.linalg.eigvalsh(S)[-1], 0.0)))
    return float(np.sqrt(max(e @ S @ e, 0.0)) / norm)


def nees(X_true: np.ndarray, X_est: np.ndarray, P_pose: np.ndarray, axis_O) -> tuple[float, int]:
    """eᵀ P⁻¹ e over the scored directions (``scored_error``) and their number."""
    e, S = scored(X_true, X_est, P_pose, axis_O)
    return nees_of(e, S), len(e)


def inside_3sigma(X_true: np.ndarray, X_est: np.ndarray, P_pose: np.ndarray, axis_O) -> bool:
    """Whether every scored error component lies inside its own ±3σ band: x, y, z and the
    rotations about x, y, z in P (the plot's bands), or for a symmetric object about u and
    a × u. For a consistent Gaussian filter this holds with probability 0.9973^k: 98.4 %
    for k = 6, 98.7 % for k = 5."""
    return within_3sigma(*scored(X_true, X_est, P_pose, axis_O))


def nees_interval(dof: int, probability: float = 0.95) -> tuple[float, float]:
    """The two-sided χ² interval holding a consistent filter's NEES with ``probability``."""
    tail = (1.0 - probability) / 2
    return float(chi2.ppf(tail, dof)), float(chi2.ppf(1.0 - tail, dof))


def contact_scores(truth: np.ndarray, estimate: np.ndarray) -> dict:
    """Precision, recall and F1 of per-link contact flags, pooled over links and time."""
    true_positive = int(np.sum(truth & estimate))
    predicted, actual = int(estimate.sum()), int(truth.sum())
    precision = true_positive / predicted if predicted else (1.0 if not actual else 0.0)
    recall = true_positive / actual if actual else 1.0
    f1 = 2 * precision * recall / (precision + recall) if precision + recall else 0.0
    return {"contact_precision": precision, "contact_recall": recall, "contact_f1": f1}


def false_contacts(truth: np.ndarray, estimate: np.ndarray, link_names) -> dict:
    """Link name -> share of the steps at which the estimate holds a contact on that link
    while the truth has none (the links that cost precision; links without any left out)."""
    shares = np.mean(estimate & ~truth, axis=0)
    return {name: float(share)
            for name, share in zip(link_names, shares, strict=True) if share > 0}


def estimator_metrics(estimate_t, X_PO_est, P_pose, in_contact_est, step_times,
                      counters: dict, *, truth_t=None, X_PO_true=None, in_contact_true=None,
                      X_PO_init=None, axis_O=None, scored_links=None, link_names=None) -> dict:
    """Everything the summary reports about the estimator, errors in mm and degrees.

    ``estimate_t`` holds the time of the measurement each estimate used; truth (at
    ``truth_t``, on the same clock) is taken at that instant. Without ``X_PO_true`` the error
    and NEES keys are left out, without ``in_contact_true`` the contact scores: a real log
    has no truth to score against. ``scored_links`` (bool over links) selects the links that
    contact detection is scored on (links the joints can feel); with ``link_names`` the
    summary also names the scored links held without a true contact (``false_contacts``).
    """
    summary = {
        # NaN: a step whose time the estimator's timer no longer holds.
        "step_time_ms_median": 1e3 * float(np.nanmedian(step_times)),
        "step_time_ms_p95": 1e3 * float(np.nanpercentile(step_times, 95)),
        "contacts_median": float(np.median(np.sum(in_contact_est, axis=1))),
        # Every pose and covariance the estimator put out is a number.
        "estimate_finite": bool(np.isfinite(X_PO_est).all() and np.isfinite(P_pose).all()),
        **counters,
    }
    if truth_t is None or (X_PO_true is None and in_contact_true is None):
        return summary
    index = np.clip(np.searchsorted(truth_t, np.asarray(estimate_t) - 1e-9), 0,
                    len(truth_t) - 1)
    if X_PO_true is not None:
        summary |= _tracking_errors(X_PO_true, index, X_PO_est, P_pose, X_PO_init, axis_O)
    if in_contact_true is not None:
        links = (np.ones(in_contact_true.shape[1], bool) if scored_links is None
                 else np.asarray(scored_links))
        truth, estimate = in_contact_true[index][:, links], in_contact_est[:, links]
        summary |= contact_scores(truth, estimate)
        if link_names is not None:
            summary["false_contacts"] = false_contacts(
                truth, estimate, [name for name, on in zip(link_names, links, strict=True) if on])
    return summary


def _tracking_errors(X_PO_true, index, X_PO_est, P_pose, X_PO_init, axis_O) -> dict:
    axis = None if axis_O is None else np.asarray(axis_O, dtype=float)
    truth = X_PO_true[index]
    errors = np.array([pose_errors(a, b, axis) for a, b in zip(truth, X_PO_est, strict=True)])
    final_position, final_orientation = errors[-1]
    # Each step's error and covariance once, for both the NEES and the bands.
    steps = [scored(a, b, P, axis) for a, b, P in zip(truth, X_PO_est, P_pose, strict=True)]
    nees_values = np.array([nees_of(e, S) for e, S in steps])
    dof = 6 if axis is None else 5
    low, high = nees_interval(dof)
    e_final, S_final = steps[-1]
    summary = {
        "final_position_error_mm": 1e3 * final_position,
        "final_orientation_error_deg": float(np.degrees(final_orientation)),
        # The filter's own 1σ along its final position and rotation errors.
        "final_position_sigma_mm": 1e3 * sigma_along(e_final[:3], S_final[:3, :3]),
        "final_orientation_sigma_deg": float(np.degrees(
            sigma_along(e_final[3:], S_final[3:, 3:]))),
        "rms_position_error_mm": 1e3 * float(np.sqrt(np.mean(errors[:, 0] ** 2))),
        "rms_orientation_error_deg": float(np.degrees(np.sqrt(np.mean(errors[:, 1] ** 2)))),
        "nees_mean": float(np.mean(nees_values)),
        "nees_dof": dof,
        "nees_in_95_fraction": float(np.mean((nees_values >= low) & (nees_values <= high))),
        "inside_3sigma_fraction": float(np.mean([within_3sigma(e, S) for e, S in steps])),
    }
    summary |= {f"final_{key}": value for key, value in
                object_frame_errors(truth[-1], X_PO_est[-1], P_pose[-1]).items()}
    if X_PO_init is not None:
        # The initial estimate's own error at the filter's first step: along an axis of O that
        # no contact observes, the best a filter can do is keep it.
        vision_O = object_frame_errors(truth[0], X_PO_init, np.zeros((6, 6)))
        summary["vision_position_error_O_mm"] = vision_O["position_error_O_mm"]
        summary["vision_rotation_error_O_deg"] = vision_O["rotation_error_O_deg"]
        still_O = object_frame_errors(X_PO_true[-1], X_PO_init, np.zeros((6, 6)))
        summary["no_tracking_position_error_O_mm"] = still_O["position_error_O_mm"]
        summary["no_tracking_rotation_error_O_deg"] = still_O["rotation_error_O_deg"]
        no_track_position, no_track_orientation = pose_errors(X_PO_true[-1], X_PO_init, axis)
        summary["no_tracking_position_error_mm"] = 1e3 * no_track_position
        summary["no_tracking_orientation_error_deg"] = float(np.degrees(no_track_orientation))
        still = np.array([pose_errors(a, X_PO_init, axis) for a in truth])
        summary["no_tracking_rms_position_error_mm"] = 1e3 * float(
            np.sqrt(np.mean(still[:, 0] ** 2)))
        summary["no_tracking_rms_orientation_error_deg"] = float(
            np.degrees(np.sqrt(np.mean(still[:, 1] ** 2))))
    if axis is not None:
        summary["final_tilt_error_deg"] = summary["final_orientation_error_deg"]
    return summary
