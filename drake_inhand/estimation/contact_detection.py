"""Contact detection and loss, eqs. (21)–(25): the force a link would carry, the weight
``w = f / sqrt(d)``, the hysteresis that keeps contacts from chattering, and the torque that
held contacts leave unexplained. The force and the unexplained torque run every step, so
they are compiled (numba) loops.

Frames: P palm; monogram names (``p_PCf``: finger contact point Cf in P). All SI.
"""

from __future__ import annotations

import dataclasses as dc

import numba
import numpy as np

# Below this ratio |Jᵀn|² / ‖J‖²_F the normal is orthogonal (to 1e-3 in |a|/‖J‖) to every
# motion of the finger point: the torques carry no information about the contact force.
FORCE_OBSERVABILITY_RCOND = 1e-6



@dc.dataclass(frozen=True)
class ContactThresholds:
    """Thresholds of the contact heuristic ``w = f / sqrt(max(d, d_floor))``, eqs. (22), (25).

    A contact is added when ``f > f_min`` and ``w > rho_plus``, removed when ``w < rho_minus``;
    ``rho_minus < rho_plus`` is the hysteresis that keeps contacts from chattering.
    """

    # Weight above which a link without contact is taken to touch (N/√m).
    rho_plus: float
    # Weight below which an existing contact is dropped (N/√m), below rho_plus.
    rho_minus: float
    # Gaps (m) at or below this count as touching; keeps √d away from zero and penetration.
    d_floor: float
    # Smallest normal force (N) that may start a contact.
    f_min: float

    def __post_init__(self):
        if not self.rho_minus < self.rho_plus:
            raise ValueError(f"ContactThresholds: rho_minus ({self.rho_minus}) must be below "
                             f"rho_plus ({self.rho_plus}) for hysteresis")
        if not self.d_floor > 0:
            raise ValueError(f"ContactThresholds: d_floor must be positive, got {self.d_floor}")


def normal_force_from_torque(J_PCf: np.ndarray, n_P: np.ndarray, tau: np.ndarray,
                             rcond: float = FORCE_OBSERVABILITY_RCOND) -> float | np.ndarray:
    """Eq. (23): ``f = (Jᵀ n)⁺ τ = aᵀτ / aᵀa`` with ``a = Jᵀ n``.

    The normal force (N) along the object's outward normal n_P that best explains the joint
    torque τ (the external torque, or what the held contacts leave of it). Positive when the
    object pushes the finger. 0 when ``aᵀa ≤ rcond ‖J‖²_F``: the normal is orthogonal to
    every motion of the finger point and τ says nothing about f.

    Parameters
    ----------
    J_PCf : (3, m) translational Jacobian of the candidate finger point, or (k, 3, m) of k
    candidates; n_P : (3,) or (k, 3) unit normals; tau : (m,) joint torques (N·m).
    Returns a float, or (k,) for k candidates.
    """
    J_PCf = np.asarray(J_PCf, dtype=float)
    single = J_PCf.ndim == 2
    J = np.ascontiguousarray(J_PCf.reshape(-1, 3, J_PCf.shape[-1]))
    n = np.ascontiguousarray(np.reshape(n_P, (-1, 3)), dtype=float)
    tau = np.ascontiguousarray(tau, dtype=float)
    # The kernel does not check its bounds.
    if len(n) != len(J) or tau.shape != (J.shape[2],):
        raise ValueError(f"normal_force_from_torque: J {J_PCf.shape}, n {np.shape(n_P)} and "
                         f"tau {tau.shape} do not match")
    f = _normal_forces(J, n, tau, rcond)
    return float(f[0]) if single else f


@numba.njit(cache=True)
def _normal_forces(J, n, tau, rcond):
    # Loops, not einsums: at a 1 ms period the step cannot spare numpy's overhead a call.
    k, _, m = J.shape
    f = np.zeros(k)
    for c in range(k):
        a_squared = a_tau = J_squared = 0.0
        for j in range(m):
            a = J[c, 0, j] * n[c, 0] + J[c, 1, j] * n[c, 1] + J[c, 2, j] * n[c, 2]
            a_squared += a * a
            a_tau += a * tau[j]
            J_squared += J[c, 0, j] ** 2 + J[c, 1, j] ** 2 + J[c, 2, j] ** 2
        if a_squared > rcond * J_squared and a_squared > 0.0:
            f[c] = a_tau / a_squared
    return f


def unexplained_torque(tau: np.ndarray, J_PCf: np.ndarray, directions_P: np.ndarray,
                       rcond: float = 1e-9) -> np.ndarray:
    """τ less its least-squares fit by the torques ``J_iᵀ d`` of a unit force along each of
    the held contacts' force directions d: the part of a torque that no change of the held
    contacts' forces explains.

    Parameters
    ----------
    tau : (m,) torque (N·m); J_PCf : (n, 3, m) the held contacts' translational Jacobians;
    directions_P : (n, 3, k) their force directions in P (the normal, and with friction the
    tangents); n may be 0. A direction whose torque column has a part outside the span of
    those before it shorter than ``rcond`` times the longest column adds nothing to the span.
    """
    tau = np.ascontiguousarray(tau, dtype=float)
    J = np.ascontiguousarray(J_PCf, dtype=float)
    directions = np.ascontiguousarray(directions_P, dtype=float)
    # The kernel does not check its bounds.
    if (J.ndim != 3 or directions.ndim != 3 or J.shape[1] != 3 or directions.shape[1] != 3
            or len(J) != len(directions) or tau.shape != (J.shape[2],)):
        raise ValueError(f"unexplained_torque: tau {tau.shape}, J {J.shape} and directions "
                         f"{directions.shape} do not match (m,), (n, 3, m), (n, 3, k)")
    return _unexplained_torque(tau, J, directions, rcond)


@numba.njit(cache=True)
def _unexplained_torque(tau, J, directions, rcond):
    # Gram-Schmidt, each vector orthogonalised twice ("twice is enough"), in loops: several
    # times cheaper than numpy's SVD of the same (16 × 33) matrix.
    n, m, k = J.shape[0], tau.size, directions.shape[2]
    columns = np.empty((n * k, m))  # one torque column a row
    longest = 0.0
    for i in range(n):
        for d in range(k):
            row = i * k + d
            length = 0.0
            for j in range(m):
                value = (J[i, 0, j] * directions[i, 0, d] + J[i, 1, j] * directions[i, 1, d]
                         + J[i, 2, j] * directions[i, 2, d])
                columns[row, j] = value
                length += value * value
            longest = max(longest, np.sqrt(length))
    basis = np.empty((m, m))  # orthonormal rows
    rank = 0
    for row in range(n * k):
        if rank == m:
            break
        v = columns[row]
        _orthogonalise(v, basis, rank)
        length = 0.0
        for j in range(m):
            length += v[j] * v[j]
        length = np.sqrt(length)
        if length > rcond * longest and length > 0.0:
            for j in range(m):
                basis[rank, j] = v[j] / length
            rank += 1
    if rank == m:
        return np.zeros(m)  # the columns span every torque: nothing is left unexplained
    rest = tau.copy()
    _orthogonalise(rest, basis, rank)
    return rest


@numba.njit(cache=True, inline="always")
def _orthogonalise(v, basis, rank):
    """v less its projection on the first ``rank`` rows of ``basis``, twice (in place)."""
    for _ in range(2):
        for i in range(rank):
            dot = 0.0
            for j in range(v.size):
                dot += basis[i, j] * v[j]
            for j in range(v.size):
                v[j] -= dot * basis[i, j]


def contact_gap(p_PCf_meas: np.ndarray, c_o: np.ndarray, n_P: np.ndarray) -> np.ndarray | float:
    """Gap along the normal ``d = n·(c_f − c_o)`` (m), positive when the finger is outside.

    Shapes (3,) or (n, 3) for all three arguments; returns a float or (n,).
    """
    d = np.einsum("...i,...i->...", np.asarray(n_P, dtype=float),
                  np.asarray(p_PCf_meas, dtype=float) - np.asarray(c_o, dtype=float))
    return float(d) if np.ndim(d) == 0 else d


def contact_weight(f, d, d_floor: float):
    """Eqs. (22), (25): ``w = f / sqrt(max(d, d_floor))`` (N/√m); float, or array for arrays."""
    if not d_floor > 0:
        raise ValueError(f"d_floor must be positive, got {d_floor}")
    w = np.asarray(f, dtype=float) / np.sqrt(np.maximum(d, d_floor))
    return float(w) if w.ndim == 0 else w


def should_add(f: float, w: float, f_min: float, rho_plus: float) -> bool:
    """Eq. (21)–(22): add a contact when ``f > f_min`` and ``w > ρ₊``."""
    return bool(f > f_min and w > rho_plus)


def should_remove(w: float, rho_minus: float) -> bool:
    """Eq. (25): remove a contact when ``w < ρ₋`` (kept in between ρ₋ and ρ₊)."""
    return bool(w < rho_minus)
