"""The filter step's update, compiled: the default models' ν, H and R, the Joseph form and
the contacts' correction (``backends.CompiledBackend``).

The default step stacks the contact positions (9) (``position_model: cartesian``) on the
hard-finger torques (12)–(13), then the box links' level edges (``edge_alignment``).
Assembled from numpy calls (``measurement.MeasurementModel``, the reference), most of the
time of building ν, H and R goes to the calls, not their arithmetic, on the step's small
arrays; ``cartesian_hard_finger`` builds them in one compiled call (the time of each part:
``benchmarks.step_phases``). ``joseph`` is ``ekf.joseph_form`` compiled, for the same
reason at a few contacts (at many it is mostly arithmetic). The maths is that of
``grasp_models``, ``torque_models``, ``edge_alignment`` and ``ekf``, which stay the
reference; tests hold the two equal.

Frames: P palm, O object; shapes as in ``grasp_models``. All SI.
"""

from __future__ import annotations

import numba
import numpy as np

from drake_inhand.estimation.grasp_models import POSE_DIM, SURFACE_DIM, contact_block_dim

# Contact block of the error state: ξ (2) and [f_n, f_t1, f_t2].
BLOCK = contact_block_dim(3)


@numba.njit(cache=True)
def cartesian_hard_finger(R_PO, p_PO, p_OCo, n_O, T_O, forces, p_PCf, J, sphere, gaps, p_PCw,
                          tau_ext, rows, r_q, r_tau, var_sphere, var_flat, model_error_scale,
                          torques_inform_pose, edge_index, U_PG, J_omega, faces, cos_face,
                          sin_level, var_edge):
    """ν (k,), H (k, 6 + 5n) and R (k, k) of n contacts: k = 3 rows per fingertip sphere,
    1 per flat link, then len(rows), then the level-edge rows (``edge_alignment``).

    A sphere's rows: ν = c_f − c_o with ``∂c_o/∂δp = I``, ``∂c_o/∂δθ = −[R s]×``,
    ``∂c_o/∂ξ = R T``. A flat link's row: ν = −g, its gap ``gaps`` along the normal, with
    ``∂g/∂δp = −nᵀ``, ``∂g/∂δθ = −((c_w − p_PO) × n)ᵀ`` at the witness point c_w ``p_PCw``.
    R = r_q Jₚ Jₚᵀ (Jₚ: each row's J, a flat link's projected on n) plus the model error,
    ``var_sphere`` or ``var_flat`` per row, times ``model_error_scale``. Then the torques of
    the joints ``rows``: ν = τ_ext − Σ Jᵢᵀ λᵢ with λᵢ = R [n, T] fᵢ, ``∂/∂f = Jᵀ R [n, T]``,
    ``∂/∂δθ = Σ Jᵢᵀ (−[λᵢ]×)`` (zero unless ``torques_inform_pose``), R = r_tau I.

    Arguments: R_PO (3, 3), p_PO (3,); per contact p_OCo, n_O (n, 3), T_O (n, 3, 2),
    forces (n, 3) [f_n, f_t1, f_t2], finger points p_PCf (n, 3), Jacobians J (n, 3, m),
    sphere (n,) bool, gaps (n,) and p_PCw (n, 3) (read for flat links only); tau_ext (m,);
    rows (r,) int. Level edges (``_level_edges``): edge_index (e,) the contacts on box
    links, their boxes' axes U_PG (e, 3, 3) and angular Jacobians J_omega (e, 3, m) in P;
    the object's face normals (F, 3) in O; cos FACE_ANGLE, sin of the level angle, and the
    rows' model error variance (rad²) before ``model_error_scale``.
    """
    n = p_OCo.shape[0]
    m = J.shape[2]
    dim = POSE_DIM + BLOCK * n
    k_p = 0
    for i in range(n):
        k_p += 3 if sphere[i] else 1
    k = k_p + rows.shape[0]
    innovation = np.empty(k)
    H = np.zeros((k, dim))
    R = np.zeros((k, k))
    J_rows = np.zeros((k_p, m))
    h_tau = np.zeros(m)
    H_tau = np.zeros((m, dim))
    row = 0
    for i in range(n):
        s = R_PO @ p_OCo[i]
        normal = R_PO @ n_O[i]
        tangents = R_PO @ T_O[i]
        xi = POSE_DIM + BLOCK * i
        J_i = J[i]
        if sphere[i]:
            for a in range(3):
                innovation[row + a] = p_PCf[i, a] - (p_PO[a] + s[a])
                H[row + a, a] = 1.0
                H[row + a, xi] = tangents[a, 0]
                H[row + a, xi + 1] = tangents[a, 1]
                R[row + a, row + a] = model_error_scale * var_sphere
                J_rows[row + a] = J_i[a]
            # −[R s]× in the rotation columns.
            H[row, 4], H[row, 5] = s[2], -s[1]
            H[row + 1, 3], H[row + 1, 5] = -s[2], s[0]
            H[row + 2, 3], H[row + 2, 4] = s[1], -s[0]
            row += 3
        else:
            innovation[row] = -gaps[i]
            lever = p_PCw[i] - p_PO
            for a in range(3):
                H[row, a] = -normal[a]
                J_rows[row] += normal[a] * J_i[a]
            # −(r × n) in the rotation columns.
            H[row, 3] = -(lever[1] * normal[2] - lever[2] * normal[1])
            H[row, 4] = -(lever[2] * normal[0] - lever[0] * normal[2])
            H[row, 5] = -(lever[0] * normal[1] - lever[1] * normal[0])
            R[row, row] = model_error_scale * var_flat
            row += 1
        frame = np.empty((3, 3))
        frame[:, 0] = normal
        frame[:, 1:] = tangents
        force = frame @ forces[i]  # λ_i in P
        for joint in range(m):
            h_tau[joint] += J_i[0, joint] * force[0] + J_i[1, joint] * force[1] + \
                J_i[2, joint] * force[2]
            if torques_inform_pose:  # Jᵀ(−[λ]×): column c is Jᵀ (e_c × λ)
                H_tau[joint, 3] += J_i[2, joint] * force[1] - J_i[1, joint] * force[2]
                H_tau[joint, 4] += J_i[0, joint] * force[2] - J_i[2, joint] * force[0]
                H_tau[joint, 5] += J_i[1, joint] * force[0] - J_i[0, joint] * force[1]
            for c in range(3):
                H_tau[joint, xi + SURFACE_DIM + c] = (J_i[0, joint] * frame[0, c]
                                                      + J_i[1, joint] * frame[1, c]
                                                      + J_i[2, joint] * frame[2, c])
    R[:k_p, :k_p] += (r_q * J_rows) @ J_rows.T
    for j in range(rows.shape[0]):
        row = k_p + j
        innovation[row] = tau_ext[rows[j]] - h_tau[rows[j]]
        H[row] = H_tau[rows[j]]
        R[row, row] = r_tau
    if edge_index.shape[0] == 0:
        return innovation, H, R
    h, H_theta, J_q = _level_edges(R_PO, n_O, J, edge_index, U_PG, J_omega, faces, cos_face,
                                   sin_level)
    e = h.shape[0]
    if e == 0:
        return innovation, H, R
    # ν = −h; the joint-angle noise that moves the edges moves the same fingers' position
    # rows: R keeps that correlation (r_q J_q J_posᵀ), none with the torques.
    k_all = k + e
    innovation_all = np.empty(k_all)
    innovation_all[:k] = innovation
    innovation_all[k:] = -h
    H_all = np.zeros((k_all, dim))
    H_all[:k] = H
    H_all[k:, 3:6] = H_theta
    R_all = np.zeros((k_all, k_all))
    R_all[:k, :k] = R
    R_all[k:, k:] = (r_q * J_q) @ J_q.T
    for a in range(e):
        R_all[k + a, k + a] += model_error_scale * var_edge
    cross = (r_q * J_q) @ J_rows.T
    R_all[k:, :k_p] = cross
    R_all[:k_p, k:] = cross.T
    return innovation_all, H_all, R_all


@numba.njit(cache=True)
def _level_edges(R_PO, n_O, J, edge_index, U_PG, J_omega, faces, cos_face, sin_level):
    """``edge_alignment``'s rows, h (r,), ∂h/∂δθ (r, 3), ∂h/∂q (r, m), of the contacts
    ``edge_index`` that are their finger's only contact (no joint in common with another's
    J) and lie on a face: per box axis u within the level angle of the face, h = nᵀu,
    ∂h/∂δθ = (n × u)ᵀ, ∂h/∂q = (u × n)ᵀ J_ω."""
    n, m = J.shape[0], J.shape[2]
    chains = np.zeros((n, m), dtype=np.bool_)
    for i in range(n):
        for j in range(m):
            chains[i, j] = J[i, 0, j] != 0.0 or J[i, 1, j] != 0.0 or J[i, 2, j] != 0.0
    r_max = 3 * edge_index.shape[0]
    h = np.empty(r_max)
    H_theta = np.empty((r_max, 3))
    J_q = np.empty((r_max, m))
    r = 0
    for a in range(edge_index.shape[0]):
        i = edge_index[a]
        sharing = 0
        for c in range(n):
            for j in range(m):
                if chains[i, j] and chains[c, j]:
                    sharing += 1
                    break
        if sharing > 1:
            continue
        best, best_cos = 0, -np.inf
        for f in range(faces.shape[0]):
            cosine = faces[f, 0] * n_O[i, 0] + faces[f, 1] * n_O[i, 1] + faces[f, 2] * n_O[i, 2]
            if cosine > best_cos:
                best, best_cos = f, cosine
        if not best_cos > cos_face:
            continue
        n_P = R_PO @ faces[best]
        for axis in range(3):
            u = U_PG[a, :, axis]
            h_u = u[0] * n_P[0] + u[1] * n_P[1] + u[2] * n_P[2]
            if not abs(h_u) < sin_level:
                continue
            h[r] = h_u
            H_theta[r, 0] = n_P[1] * u[2] - n_P[2] * u[1]
            H_theta[r, 1] = n_P[2] * u[0] - n_P[0] * u[2]
            H_theta[r, 2] = n_P[0] * u[1] - n_P[1] * u[0]
            for j in range(m):
                J_q[r, j] = -(H_theta[r, 0] * J_omega[a, 0, j] + H_theta[r, 1] * J_omega[a, 1, j]
                              + H_theta[r, 2] * J_omega[a, 2, j])
            r += 1
    return h[:r], H_theta[:r], J_q[:r]


@numba.njit(cache=True)
def correct_contacts(forces, blocks, T_O, p_OCo, chart_travel, mu, reanchor_distance):
    """The contacts' part of the correction (``FilterBackend.correct_contacts``): forces
    [f_n, f_t] (n, 3) + their corrections, clamped to the friction cone
    (``torque_models.project_to_cone``); each anchor p_OCo (n, 3) moved by T_O ξ (T_O
    (n, 3, 2), ξ the first two of blocks (n, 5)); and its travel in its chart, which stays
    the chart while ``chart_travel`` + the move ≤ ``reanchor_distance`` (m). Returns the
    forces, the moved anchors, the travels and whether each stays in its chart."""
    n = forces.shape[0]
    corrected = np.empty((n, 3))
    moved = np.empty((n, 3))
    travel = np.empty(n)
    in_chart = np.empty(n, dtype=np.bool_)
    for i in range(n):
        f_n = max(forces[i, 0] + blocks[i, 2], 0.0)
        f_1 = forces[i, 1] + blocks[i, 3]
        f_2 = forces[i, 2] + blocks[i, 4]
        tangential = np.sqrt(f_1 * f_1 + f_2 * f_2)
        limit = mu * f_n
        if tangential > limit:
            scale = limit / max(tangential, 1e-300)
            f_1 *= scale
            f_2 *= scale
        corrected[i, 0], corrected[i, 1], corrected[i, 2] = f_n, f_1, f_2
        length2 = 0.0
        for a in range(3):
            step = T_O[i, a, 0] * blocks[i, 0] + T_O[i, a, 1] * blocks[i, 1]
            moved[i, a] = p_OCo[i, a] + step
            length2 += step * step
        length = np.sqrt(length2)
        in_chart[i] = chart_travel[i] + length <= reanchor_distance
        travel[i] = chart_travel[i] + length
    return corrected, moved, travel, in_chart


@numba.njit(cache=True)
def _cholesky(S):
    """Lower factor L of S = L Lᵀ, and False if S is not positive definite."""
    k = S.shape[0]
    L = np.zeros((k, k))
    for j in range(k):
        d = S[j, j]
        for c in range(j):
            d -= L[j, c] * L[j, c]
        if not d > 0.0:
            return L, False
        L[j, j] = np.sqrt(d)
        for i in range(j + 1, k):
            v = S[i, j]
            for c in range(j):
                v -= L[i, c] * L[j, c]
            L[i, j] = v / L[j, j]
    return L, True


@numba.njit(cache=True)
def _lower_inverse(L):
    """L⁻¹ of a lower triangular L with a positive diagonal (forward substitution on I): the
    solves with S = L Lᵀ are then two matrix products, which BLAS does faster than
    substitution row by row."""
    k = L.shape[0]
    M = np.zeros((k, k))
    for j in range(k):
        M[j, j] = 1.0 / L[j, j]
        for i in range(j + 1, k):
            v = 0.0
            for c in range(j, i):
                v -= L[i, c] * M[c, j]
            M[i, j] = v / L[i, i]
    return M


@numba.njit(cache=True)
def _joseph(P, innovation, H, R):
    """ekf.joseph_form's arithmetic: S, its Cholesky factor, the NIS, K, Joseph-form P."""
    HT = np.ascontiguousarray(H.T)
    PHt = P @ HT
    S = H @ PHt + R
    S = 0.5 * (S + S.T)
    L, positive = _cholesky(S)
    n = P.shape[0]
    if not positive:
        return S, False, np.inf, np.zeros(n), P
    k = innovation.shape[0]
    B = np.empty((k, 1 + n))
    B[:, 0] = innovation
    HPt = np.ascontiguousarray(PHt.T)
    B[:, 1:] = HPt
    M = _lower_inverse(L)
    solved = np.ascontiguousarray(M.T) @ (M @ B)  # S⁻¹ B = L⁻ᵀ L⁻¹ B
    nis = 0.0
    for i in range(k):
        nis += innovation[i] * solved[i, 0]
    KT = np.ascontiguousarray(solved[:, 1:])  # Kᵀ = S⁻¹ (P Hᵀ)ᵀ
    K = np.ascontiguousarray(KT.T)
    # (I − KH) P (I − KH)ᵀ + K R Kᵀ = A − (A Hᵀ − K R) Kᵀ with A = (I − KH) P.
    A = P - K @ HPt
    P_post = A - (A @ HT - K @ R) @ KT
    return S, True, nis, K @ innovation, 0.5 * (P_post + P_post.T)


def joseph(P: np.ndarray, innovation: np.ndarray, H: np.ndarray, R: np.ndarray):
    """``ekf.joseph_form`` compiled, for ``ekf.update(..., joseph=joseph)``, which keeps the
    checks, the gate and the rejections."""
    # C order and float64, the layout the kernel was compiled for (another would compile it
    # again, for seconds, inside a step); no copy for the filter's own arrays.
    return _joseph(*(np.ascontiguousarray(a, dtype=float) for a in (P, innovation, H, R)))


def warm_up() -> None:
    """Loads (or compiles, the first time on a machine) the kernel, so that no filter step
    waits seconds for it: a robot's first contact must not."""
    one = np.zeros((1, 3))
    cartesian_hard_finger(np.eye(3), np.zeros(3), one, one, np.zeros((1, 3, 2)), one, one,
                          np.zeros((1, 3, 1)), np.zeros(1, dtype=np.bool_), np.zeros(1), one,
                          np.zeros(1), np.zeros(1, dtype=np.int64), 1.0, 1.0, 1.0, 1.0, 1.0,
                          True, np.zeros(1, dtype=np.int64), np.eye(3)[None],
                          np.zeros((1, 3, 1)), np.eye(3), 0.9, 0.2, 1.0)
    joseph(np.eye(1), np.zeros(1), np.eye(1), np.eye(1))
    correct_contacts(one, np.zeros((1, BLOCK)), np.zeros((1, 3, 2)), one, np.zeros(1), 1.0,
                     1.0)
