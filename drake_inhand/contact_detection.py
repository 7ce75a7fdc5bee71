"""Contact detection and loss, eqs. (21)–(25): the force a link would carry, the weight
``w = f / sqrt(d)``, the hysteresis that keeps contacts from chattering, and the torque that
held contacts leave unexplained (compiled, numba).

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
    torque τ (the external torque, or the residual τ − ĥ_τ that existing contacts leave).
    Positive when the object pushes the finger. 0 when ``aᵀa ≤ rcond ‖J‖²_F``: the normal is
    orthogonal to every motion of the finger point and τ says nothing about f.

    Parameters
    ----------
    J_PCf : (3, m) translational Jacobian of the candidate finger point, or (k, 3, m) of k
    candidates; n_P : (3,) or (k, 3) unit normals; tau : (m,) joint torques (N·m).
    Returns a float, or (k,) for k candidates.
    """
    J_PCf = np.asarray(J_PCf, dtype=float)
    n_P = np.asarray(n_P, dtype=float)
    a = np.einsum("...im,...i->...m", J_PCf, n_P)
    a_squared = np.einsum("...m,...m->...", a, a)
    observable = (a_squared > rcond * np.einsum("...im,...im->...", J_PCf, J_PCf)) & (
        a_squared > 0.0)
    f = np.where(observable, (a @ np.asarray(tau, dtype=float)) / np.where(
        observable, a_squared, 1.0), 0.0)
    return float(f) if f.ndim == 0 else f


def unexplained_torque(tau: np.ndarray, columns: np.ndarray, rcond: float = 1e-9) -> np.ndarray:
    """τ less its least-squares fit by the columns: the part of a residual torque that no
    change of the held contacts' forces explains.

    Parameters
    ----------
    tau : (m,) torque (N·m); columns : (m, c) the torque of a unit force (N·m/N) along each
    of the held contacts' force directions, ``Jᵀn`` and with friction ``Jᵀt``; c may be 0.
    A column whose part outside the span of those before it is shorter than ``rcond``
    times the longest column adds nothing to the span.
    """
    return _unexplained_torque(np.ascontiguousarray(tau, dtype=float),
                               np.ascontiguousarray(columns, dtype=float), rcond)


@numba.njit(cache=True)
def _unexplained_torque(tau, columns, rcond):
    # Gram-Schmidt, each vector orthogonalised twice ("twice is enough"), in loops: a few µs
    # a step, where numpy's SVD of the same (16 × 12) matrix costs tens.
    m, c = columns.shape
    basis = np.empty((c, m))  # orthonormal rows
    longest = 0.0
    for j in range(c):
        longest = max(longest, np.sqrt(np.sum(columns[:, j] ** 2)))
    rank = 0
    v = np.empty(m)
    for j in range(c):
        v[:] = columns[:, j]
        _orthogonalise(v, basis, rank)
        length = np.sqrt(np.sum(v**2))
        if length > rcond * longest and length > 0.0:
            basis[rank] = v / length
            rank += 1
    rest = tau.copy()
    _orthogonalise(rest, basis, rank)
    return rest


@numba.njit(cache=True, inline="always")
def _orthogonalise(v, basis, rank):
    """v less its projection on the first ``rank`` rows of ``basis``, twice (in place)."""
    for _ in range(2):
        for i in range(rank):
            dot = 0.0
            for k in range(v.size):
                dot += basis[i, k] * v[k]
            for k in range(v.size):
                v[k] -= dot * basis[i, k]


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
