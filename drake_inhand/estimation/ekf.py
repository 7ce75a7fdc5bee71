"""Error-state EKF maths as plain functions over numpy arrays (numpy and scipy only).

The mean of the state is kept by the caller: the pose X_PO lives on the manifold and the
correction ``delta`` returned by :func:`update` is applied with ``se3.retract``
(docs/design.md, 'Notation and state').
These functions only see the error state: its covariance ``P`` (n, n), the process noise, the
innovation ``ν = z − h(y)`` (k,) and the Jacobian ``H = ∂h/∂δy`` (k, n).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg
import scipy.stats
from scipy.linalg.lapack import dpotrf as _potrf
from scipy.linalg.lapack import dpotrs as _potrs


def _symmetrise(A: np.ndarray) -> np.ndarray:
    # Rounding makes F P Fᵀ and the Joseph form drift from symmetry; left alone, the drift grows
    # over many steps and Cholesky then reads only one (wrong) triangle.
    return 0.5 * (A + A.T)


def predict_covariance(P: np.ndarray, Q: np.ndarray, F: np.ndarray | None = None) -> np.ndarray:
    """Covariance of the prediction, ``P̄ = F P Fᵀ + Q``, symmetrised.

    Parameters
    ----------
    P : numpy.ndarray (n, n)
        Covariance of the error state before the prediction.
    Q : numpy.ndarray (n, n)
        Process noise of this step (``Q_c Δt`` for a density ``Q_c`` per second;
        docs/design.md, 'Prediction').
    F : numpy.ndarray (n, n), optional
        Jacobian of the prediction in the error state; identity when None (docs/design.md,
        'Prediction': the dependence of the object twist on the state is neglected).

    Returns
    -------
    P_bar : numpy.ndarray (n, n)
    """
    P_bar = P + Q if F is None else F @ P @ F.T + Q
    return _symmetrise(P_bar)


@dataclass(frozen=True)
class UpdateResult:
    """Outcome of one measurement update, with its innovation diagnostics.

    Attributes
    ----------
    delta : numpy.ndarray (n,)
        Correction of the error state to retract onto the mean; zeros if rejected.
    P : numpy.ndarray (n, n)
        Posterior covariance; the prior itself if rejected.
    nis : float
        Normalised innovation squared ``νᵀ S⁻¹ ν``; ``inf`` when it could not be computed.
    dof : int
        Degrees of freedom of the NIS, the measurement dimension k.
    accepted : bool
    innovation : numpy.ndarray (k,)
        ν as given.
    S : numpy.ndarray (k, k)
        Innovation covariance ``H P Hᵀ + R`` (symmetrised); non-finite if the inputs were.
    reason : str
        Why the measurement was rejected: "gate", "non-finite" or "not positive definite";
        "" when accepted.
    """

    delta: np.ndarray
    P: np.ndarray
    nis: float
    dof: int
    accepted: bool
    innovation: np.ndarray
    S: np.ndarray
    reason: str = ""


def update(P: np.ndarray, innovation: np.ndarray, H: np.ndarray, R: np.ndarray,
           gate: float | None = None, joseph=None) -> UpdateResult:
    """Kalman update of the error state in Joseph form, with a χ² gate on the NIS.

    A bad measurement is an outlier, not a crash: a NIS above ``gate``, a non-finite input or an
    S that is not positive definite rejects it (returns P, zero delta and the reason).

    Parameters
    ----------
    P : numpy.ndarray (n, n)
        Prior covariance of the error state (symmetric positive definite).
    innovation : numpy.ndarray (k,)
        ν = z − h(y), measurement minus prediction.
    H : numpy.ndarray (k, n)
        Jacobian of the measurement with respect to the error state.
    R : numpy.ndarray (k, k)
        Measurement noise covariance (symmetric positive semi-definite).
    gate : float, optional
        NIS threshold, e.g. ``chi2_gate(k)``; no gating when None.
    joseph : callable, optional
        The arithmetic ``(P, ν, H, R) -> (S, positive definite, NIS, delta, P_post)`` of
        :func:`joseph_form`, compiled (``measurement_kernel.joseph``); this one when None.

    Returns
    -------
    UpdateResult
        Only shapes that do not fit raise (ValueError): that is a programming error.
    """
    innovation = np.asarray(innovation, dtype=float)
    n, k = P.shape[0], innovation.shape[0]
    if P.shape != (n, n) or innovation.shape != (k,) or H.shape != (k, n) or R.shape != (k, k):
        raise ValueError(f"update: shapes P {P.shape}, innovation {innovation.shape}, "
                         f"H {H.shape}, R {R.shape}; expected (n, n), (k,), (k, n), (k, k)")
    if k == 0:
        return UpdateResult(np.zeros(n), P, 0.0, 0, True, innovation, np.zeros((0, 0)))
    with np.errstate(all="ignore"):  # non-finite inputs are rejected here, not warned about
        # One sum per input is non-finite exactly when an entry is (or the sum overflows,
        # which such a measurement deserves too), at a fraction of an isfinite scan's cost.
        if not np.isfinite(P.sum() + innovation.sum() + H.sum() + R.sum()):
            return UpdateResult(np.zeros(n), P, np.inf, k, False, innovation,
                                _symmetrise(H @ P @ H.T + R), "non-finite")
    S, positive, nis, delta, P_post = (joseph or joseph_form)(P, innovation, H, R)
    if not positive:
        return UpdateResult(np.zeros(n), P, np.inf, k, False, innovation, S,
                            "not positive definite")
    if gate is not None and nis > gate:
        return UpdateResult(np.zeros(n), P, float(nis), k, False, innovation, S, "gate")
    return UpdateResult(delta, P_post, float(nis), k, True, innovation, S)


def joseph_form(P: np.ndarray, innovation: np.ndarray, H: np.ndarray, R: np.ndarray):
    """The arithmetic of :func:`update` on finite inputs: S = H P Hᵀ + R (symmetrised), whether
    it is positive definite, the NIS νᵀ S⁻¹ ν, the correction K ν and the Joseph-form P
    (the last three meaningless when S is not positive definite)."""
    PHt = P @ H.T
    S = _symmetrise(H @ PHt + R)
    # LAPACK's potrf/potrs directly: scipy's cho_factor/cho_solve wrappers cost more than
    # the factorisation itself at these sizes, and the estimator runs this at 1 kHz.
    S_factor, info = _potrf(S, lower=True, clean=False)
    if info != 0:
        return S, False, np.inf, None, P
    # One solve for both: S⁻¹ ν (for the NIS) and Kᵀ = S⁻¹ (P Hᵀ)ᵀ, never inverting S.
    solved, info = _potrs(S_factor, np.column_stack([innovation, PHt.T]), lower=True)
    if info != 0:
        return S, False, np.inf, None, P
    nis = float(innovation @ solved[:, 0])
    K = solved[:, 1:].T
    # Joseph form, as filterpy says: "P = (I-KH)P(I-KH)' + KRK' is more numerically stable
    # and works for non-optimal K": a sum of two PSD terms, where rounding in (I-KH)P can
    # leave a zero or negative variance (tests: a very accurate measurement). Written as
    # A = (I-KH)P = P - K(PHᵀ)ᵀ and A(I-KH)ᵀ = A - (AHᵀ)Kᵀ: no n×n identity, one product less.
    A = P - K @ PHt.T
    P_post = _symmetrise(A - (A @ H.T) @ K.T + K @ R @ K.T)
    return S, True, nis, K @ innovation, P_post


def chi2_gate(dof: int, probability: float = 0.999) -> float:
    """NIS threshold that a consistent measurement of ``dof`` dimensions stays below with
    the given probability (the χ² quantile)."""
    return float(scipy.stats.chi2.ppf(probability, dof))


def augment(P: np.ndarray, Q_c: np.ndarray, P_new: np.ndarray, Q_c_new: np.ndarray,
            G: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Append new state entries (a new contact) x_new = G x + w, w ~ N(0, P_new).

    A new entry computed from the current estimate (a contact anchored where the estimated
    object meets the finger) inherits the estimate's error; leaving out that correlation
    makes the filter believe it has a landmark it does not have (SLAM's landmark
    initialisation).

    Parameters
    ----------
    P, Q_c : numpy.ndarray (n, n)
        Covariance and process-noise density (per second) of the current state.
    P_new, Q_c_new : numpy.ndarray (m, m)
        Covariance of the new entries' own error w and their process-noise density.
    G : numpy.ndarray (m, n), optional
        Sensitivity of the new entries to the current state's error; None: uncorrelated.

    Returns
    -------
    P, Q_c : numpy.ndarray (n + m, n + m)
        ``[[P, P Gᵀ], [G P, G P Gᵀ + P_new]]``, and ``Q_c`` block diagonal.
    """
    P_out = scipy.linalg.block_diag(P, P_new)
    if G is not None:
        n = P.shape[0]
        GP = G @ P
        P_out[n:, :n], P_out[:n, n:] = GP, GP.T
        P_out[n:, n:] += _symmetrise(GP @ G.T)
    return P_out, scipy.linalg.block_diag(Q_c, Q_c_new)


def reinitialise(P: np.ndarray, indices, P_block: np.ndarray, G: np.ndarray) -> np.ndarray:
    """P after the entries ``indices`` are set anew to G x + w (w ~ N(0, P_block)), as
    ``augment`` would set them; G (len(indices), n) must be zero in the columns ``indices``.
    """
    indices = np.asarray(indices)
    if np.any(G[:, indices]):
        raise ValueError("reinitialise: G must not depend on the entries it resets")
    GP = G @ P
    P = P.copy()
    P[indices, :], P[:, indices] = GP, GP.T
    P[np.ix_(indices, indices)] = _symmetrise(GP @ G.T) + P_block
    return P


def transform(P: np.ndarray, indices, A: np.ndarray) -> np.ndarray:
    """P after the entries ``indices`` are mapped to A x (A square, the others unchanged):
    ``T P Tᵀ`` with T the identity but for A in the rows and columns ``indices``."""
    indices = np.asarray(indices)
    P = P.copy()
    P[indices, :] = A @ P[indices, :]
    P[:, indices] = P[:, indices] @ A.T
    return _symmetrise(P)


def remove(P: np.ndarray, Q_c: np.ndarray, indices) -> tuple[np.ndarray, np.ndarray]:
    """Delete state entries (a lost contact): their rows and columns of P and Q_c, which for a
    Gaussian is exact marginalisation.

    Parameters
    ----------
    P, Q_c : numpy.ndarray (n, n)
    indices : sequence of int (r,)
        Entries of the error state to delete.

    Returns
    -------
    P, Q_c : numpy.ndarray (n − r, n − r)
    """
    keep = np.delete(np.arange(P.shape[0]), indices)  # IndexError for an index out of range
    return P[np.ix_(keep, keep)], Q_c[np.ix_(keep, keep)]


def is_symmetric_positive_definite(P: np.ndarray, tol: float = 1e-9) -> bool:
    """True if P (n, n) is finite, symmetric to ``tol`` relative to its largest entry and has
    a Cholesky factor (all eigenvalues > 0)."""
    P = np.asarray(P, dtype=float)
    if P.ndim != 2 or P.shape[0] != P.shape[1] or not np.isfinite(P).all():
        return False
    if np.abs(P - P.T).max(initial=0.0) > tol * np.abs(P).max(initial=0.0):
        return False
    try:
        np.linalg.cholesky(P)
        return True
    except np.linalg.LinAlgError:
        return False


def nees(error: np.ndarray, P: np.ndarray) -> float:
    """Normalised estimation error squared ``eᵀ P⁻¹ e`` of an error e (n,) against the
    covariance P (n, n) that claims it; its mean over runs is n for a consistent filter.
    Raises numpy.linalg.LinAlgError if P is not positive definite."""
    error = np.asarray(error, dtype=float)
    return float(error @ scipy.linalg.cho_solve(scipy.linalg.cho_factor(P), error))
