"""Rotations and poses on the manifold, numpy only.

Perturbation convention of the whole project (docs/design.md, 'Notation and state'): a
6-vector ``δx = [δp; δθ]`` acts on a pose X_PO = (R, p) as ``p ← p + δp``, ``R ← Exp(δθ) R``,
with δθ expressed in P. ``retract`` applies it, ``local`` is its inverse. Quaternions and
Euler angles are never added or subtracted.
"""

from __future__ import annotations

import math

import numpy as np
from pydrake.math import RigidTransform, RotationMatrix

_I3 = np.eye(3)  # read-only use: the hot paths below would allocate it at every call
_I3.setflags(write=False)


def skew(w: np.ndarray) -> np.ndarray:
    """(3, 3) matrix [w]× with [w]× v = w × v."""
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def skew_stack(w: np.ndarray) -> np.ndarray:
    """(n, 3, 3) [w_i]× for the rows of w (n, 3)."""
    S = np.zeros((w.shape[0], 3, 3))
    S[:, 0, 1], S[:, 0, 2], S[:, 1, 2] = -w[:, 2], w[:, 1], -w[:, 0]
    S[:, 1, 0], S[:, 2, 0], S[:, 2, 1] = w[:, 2], -w[:, 1], w[:, 0]
    return S


def exp_so3(w: np.ndarray) -> np.ndarray:
    """Rotation matrix of the rotation vector w (rad), Rodrigues' formula."""
    # Scalars in Python floats: numpy's norm, sin and cos of one number cost more in call
    # overhead than in arithmetic, and the filter calls this at every step.
    x, y, z = np.asarray(w, dtype=float).tolist()
    angle = math.hypot(x, y, z)
    if not math.isfinite(angle):  # as numpy would have it: NaN, not an exception from math
        return np.full((3, 3), np.nan)
    K = skew((x, y, z))
    if angle < 1e-8:
        return _I3 + K + 0.5 * (K @ K)
    return _I3 + (math.sin(angle) / angle) * K + ((1.0 - math.cos(angle)) / angle / angle) * (K @ K)


def log_so3(R: np.ndarray) -> np.ndarray:
    """Rotation vector (rad) of R, the inverse of exp_so3 for angles up to π."""
    vee = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    cos_angle = (np.trace(R) - 1.0) / 2.0
    sin_angle = np.linalg.norm(vee) / 2.0
    # atan2 keeps full precision near 0 and π, where arccos and arcsin lose it.
    angle = float(np.arctan2(sin_angle, cos_angle))
    if angle < 1e-6:
        return 0.5 * vee
    if angle < np.pi - 1e-3:
        return angle / (2.0 * sin_angle) * vee
    # Near π the antisymmetric part vanishes: the axis comes from the symmetric part,
    # n nᵀ = (sym(R) − cos·I) / (1 − cos), its sign from the antisymmetric part.
    outer = ((R + R.T) / 2.0 - cos_angle * np.eye(3)) / (1.0 - cos_angle)
    k = int(np.argmax(np.diag(outer)))
    axis = outer[k] / np.sqrt(outer[k, k])
    axis /= np.linalg.norm(axis)
    if vee @ axis < 0:
        axis = -axis
    return angle * axis


def rotation_angle(R: np.ndarray) -> float:
    """Angle (rad) of the rotation R."""
    return float(np.arccos(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)))


def retract(X: RigidTransform, delta: np.ndarray) -> RigidTransform:
    """X ⊕ δx: translation added in P, rotation Exp(δθ) applied on the left."""
    delta = np.asarray(delta, dtype=float)
    R = exp_so3(delta[3:]) @ X.rotation().matrix()
    return RigidTransform(RotationMatrix(orthonormalize(R)), X.translation() + delta[:3])


def local(X: RigidTransform, Y: RigidTransform) -> np.ndarray:
    """δx with retract(X, δx) = Y."""
    dR = Y.rotation().matrix() @ X.rotation().matrix().T
    return np.concatenate([Y.translation() - X.translation(), log_so3(dR)])


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a × b for (3,) or (n, 3) arrays, without np.cross's per-call overhead (the estimator
    calls it at every step)."""
    if a.ndim == 1 and b.ndim == 1:  # two vectors: Python floats beat any array call
        (ax, ay, az), (bx, by, bz) = a.tolist(), b.tolist()
        return np.array([ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx])
    return np.stack([a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1],
                     a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2],
                     a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]], axis=-1)


def renormalize(R: np.ndarray) -> np.ndarray:
    """Removes the round-off of a product of rotations: one step of the polar iteration
    R (3I − RᵀR) / 2, exact to second order in the drift and far cheaper than an SVD."""
    return R @ (3.0 * _I3 - R.T @ R) / 2.0


def orthonormalize(R: np.ndarray) -> np.ndarray:
    """Nearest rotation matrix (SVD projection), against round-off drift."""
    U, _, Vt = np.linalg.svd(R)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    return U @ D @ Vt
