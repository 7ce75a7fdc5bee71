"""The filter step's pose arithmetic, compiled: the motion model (6) and the rotation updates.

``grasp_models.object_twist`` and ``predict_pose``, and ``se3.exp_so3`` with ``renormalize``,
are a dozen numpy calls on a handful of numbers each: at 1 kHz those calls, not their
arithmetic, make up most of the prediction's time (``benchmarks.step_phases``). These are
the same formulas in one compiled call each (``backends.CompiledBackend``); the numpy
functions stay the reference, and tests hold the two equal.

Frames: P palm, O object; shapes as in ``grasp_models``. All SI.
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True)
def rotate(R, w):
    """renormalize(exp_so3(w) @ R): R turned by the rotation vector w (rad, in P), with the
    round-off of the product removed by one polar step, as ``se3`` does."""
    x, y, z = w[0], w[1], w[2]
    angle = np.sqrt(x * x + y * y + z * z)
    K = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    KK = K @ K
    if angle < 1e-8:
        a, b = 1.0, 0.5
    else:
        a, b = np.sin(angle) / angle, (1.0 - np.cos(angle)) / angle / angle
    E = np.eye(3) + a * K + b * KK
    turned = E @ R
    return turned @ (3.0 * np.eye(3) - turned.T @ turned) / 2.0


@numba.njit(cache=True)
def predict_pose(R_PO, p_PO, p_PCf, J, qdot, rotation_damping_length):
    """The pose moved by the twist that best explains the finger motion J q̇ (eq. 6 and 14):
    ``grasp_models.object_twist`` followed by ``grasp_models.predict_pose`` over one step
    (q̇ is the step's displacement). Returns R_PO (3, 3) and p_PO (3,)."""
    n = p_PCf.shape[0]
    centroid = np.zeros(3)
    for i in range(n):
        centroid += p_PCf[i]
    centroid /= n
    r = p_PCf - centroid
    u = (J @ qdot).reshape(n, 3)
    inertia = np.eye(3) * (np.sum(r * r) + rotation_damping_length**2) - r.T @ r
    M = r.T @ u
    moment = np.array([M[1, 2] - M[2, 1], M[2, 0] - M[0, 2], M[0, 1] - M[1, 0]])
    try:
        w = np.linalg.solve(inertia, moment)
    except Exception:  # singular: one contact and no damping, no rotation (least squares)
        w = np.linalg.lstsq(inertia, moment, 3.0 * np.finfo(np.float64).eps)[0]
    v = np.zeros(3)
    for i in range(n):
        v += u[i]
    v /= n
    d = p_PO - centroid
    v += np.array([w[1] * d[2] - w[2] * d[1], w[2] * d[0] - w[0] * d[2],
                   w[0] * d[1] - w[1] * d[0]])
    return rotate(R_PO, w), p_PO + v


def warm_up() -> None:
    """Loads (or compiles, the first time on a machine) the kernels before the first step."""
    predict_pose(np.eye(3), np.zeros(3), np.zeros((1, 3)), np.zeros((3, 1)), np.zeros(1), 0.0)
    rotate(np.eye(3), np.zeros(3))  # called alone too, by the correction
