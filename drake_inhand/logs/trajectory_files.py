"""Writes the estimated trajectory for other tools: TUM text and a CSV with σ and contacts.

TUM (the TUM RGB-D benchmark's format, read by evo and most SLAM tools): one line per pose,
``t tx ty tz qx qy qz qw``, t in s, translation in m, unit quaternion with w last; here the
pose is X_PO, the object frame O in the palm frame P.

Both writers write atomically (:func:`~drake_inhand.logs.atomic_files.atomic_output`): an
existing file is replaced whole or not at all, and the folder is created if missing.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
from pydrake.math import RotationMatrix

from drake_inhand.logs.atomic_files import atomic_output


def _quaternions_xyzw(X: np.ndarray) -> np.ndarray:
    """(N, 4) unit quaternions [x, y, z, w] of the rotation blocks of X (N, 4, 4), w ≥ 0."""
    out = np.empty((len(X), 4))
    for k, matrix in enumerate(X):
        q = RotationMatrix(matrix[:3, :3]).ToQuaternion()
        xyzw = np.array([q.x(), q.y(), q.z(), q.w()])
        out[k] = -xyzw if xyzw[3] < 0 else xyzw
    return out


def write_tum(path, t: np.ndarray, X_PO: np.ndarray) -> Path:
    """Writes t (N,) in s and X_PO (N, 4, 4) to ``path``; returns ``path``."""
    path = Path(path)
    rows = np.column_stack([t, X_PO[:, :3, 3], _quaternions_xyzw(X_PO)])
    with atomic_output(path) as temporary:
        np.savetxt(temporary, rows, fmt=["%.9f"] + ["%.9g"] * 7,
                   header="t tx ty tz qx qy qz qw (X_PO: object O in palm P; s, m)")
    return path


def write_csv(path, t, X_PO, P_pose, link_names, in_contact, forces, force_sigmas) -> Path:
    """Time, pose, its 1σ (from the 6x6 covariance of [δp, δθ] in P) and per link the
    contact flag, normal force and its 1σ; one row per estimate. Returns ``path``."""
    path = Path(path)
    sigmas = np.sqrt(np.maximum(np.diagonal(P_pose, axis1=1, axis2=2), 0.0))
    header = (["t_s", "p_PO_x_m", "p_PO_y_m", "p_PO_z_m", "q_PO_x", "q_PO_y", "q_PO_z",
               "q_PO_w", "sigma_x_m", "sigma_y_m", "sigma_z_m", "sigma_rx_rad", "sigma_ry_rad",
               "sigma_rz_rad"]
              + [f"{link}_{column}" for link in link_names
                 for column in ("contact", "force_N", "force_sigma_N")])
    quaternions = _quaternions_xyzw(X_PO)
    with atomic_output(path) as temporary, open(temporary, "w", newline="") as file:
        writer = csv.writer(file)
        writer.writerow(header)
        for k in range(len(t)):
            per_link = [value for j in range(len(link_names))
                        for value in (int(in_contact[k, j]), f"{forces[k, j]:.6g}",
                                      f"{force_sigmas[k, j]:.6g}")]
            writer.writerow([f"{t[k]:.9f}", *(f"{v:.9g}" for v in X_PO[k, :3, 3]),
                             *(f"{v:.9g}" for v in quaternions[k]),
                             *(f"{v:.6g}" for v in sigmas[k]), *per_link])
    return path
