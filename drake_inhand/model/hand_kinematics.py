"""The hand's forward kinematics, compiled: link poses, finger points and their Jacobians.

Built once from the estimator's MultibodyPlant: the fixed frames and axes of the joints
between the palm and each link. Why compiled: through pydrake each contact point costs a
pose and a Jacobian call, and the filter asks for every contact at every step
(docs/performance.md, "What each speed-up took"). One compiled pass per configuration gives
every body's pose, and each point's Jacobian is a_k × (p − o_k) over the joints k that move
its link. Tests hold both to the plant's own (``EvalBodyPoseInWorld``,
``CalcJacobianTranslationalVelocity``).

Frames: the plant's world is the palm frame P (``EstimatorModel``); B a body, F and M a joint's
frames on its parent and child. All SI.
"""

from __future__ import annotations

import numba
import numpy as np
from pydrake.multibody.tree import RevoluteJoint, WeldJoint


class HandKinematics:
    """Link poses and finger-point Jacobians at joint angles q, for the links ``links``, and
    the joint torques of the weight of the bodies ``weights`` (all of the hand's).

    Parameters
    ----------
    plant : the finalised plant; joints : the m measured revolute joints, in q's order;
    links : the bodies whose points are asked for; where : names the model in errors.
    """

    def __init__(self, plant, joints, links, where: str, weights=()):
        parent_joint = {}
        for index in plant.GetJointIndices():
            joint = plant.get_joint(index)
            parent_joint[joint.child_body().index()] = joint
        column = {joint.index(): k for k, joint in enumerate(joints)}
        world = plant.world_body().index()
        # Every body between a link and the world, parents before children.
        order: list[int] = []
        for body in list(links) + list(weights):
            chain, index = [], body.index()
            while index != world and index not in order and index not in chain:
                if index not in parent_joint:
                    raise ValueError(f"{where}: body {plant.get_body(index).name()!r} has no "
                                     "joint to the world")
                chain.append(index)
                index = parent_joint[index].parent_body().index()
            order.extend(reversed(chain))
        row = {index: r for r, index in enumerate(order)}
        b = len(order)
        self._parent = np.full(b, -1)
        self._column = np.full(b, -1)
        # X_BC = X_BF · X_FM(q) · X_MC: A = X_BF and D = X_MC fixed; a weld's X_FM folded into D.
        self._R_A, self._p_A = np.empty((b, 3, 3)), np.empty((b, 3))
        self._R_D, self._p_D = np.empty((b, 3, 3)), np.empty((b, 3))
        self._axis = np.zeros((b, 3))
        for r, index in enumerate(order):
            joint = parent_joint[index]
            if not isinstance(joint, RevoluteJoint | WeldJoint):
                raise ValueError(f"{where}: joint {joint.name()!r} is a {joint.type_name()}; the "
                                 "estimator supports hands of revolute joints and welds")
            if isinstance(joint, RevoluteJoint):
                if joint.index() not in column:
                    raise ValueError(f"{where}: joint {joint.name()!r} moves a link but is not "
                                     "one of the measured joints")
                self._column[r] = column[joint.index()]
                self._axis[r] = joint.revolute_axis()
                X_FM = None
            else:
                X_FM = joint.X_FM()
            self._parent[r] = row.get(joint.parent_body().index(), -1)
            X_BF = joint.frame_on_parent().GetFixedPoseInBodyFrame()
            X_MC = joint.frame_on_child().GetFixedPoseInBodyFrame().inverse()
            X_D = X_MC if X_FM is None else X_FM @ X_MC
            self._R_A[r], self._p_A[r] = X_BF.rotation().matrix(), X_BF.translation()
            self._R_D[r], self._p_D[r] = X_D.rotation().matrix(), X_D.translation()
        self.num_joints = len(joints)
        self._link_rows = np.array([row[body.index()] for body in links])
        self._moves = self._moved_by([row[body.index()] for body in links])
        # The weights: each body's row, mass and centre of mass in its frame, and its joints.
        self._weight_rows = np.array([row[body.index()] for body in weights], dtype=np.int64)
        self._masses = np.array([body.default_mass() for body in weights])
        self._p_BCm = np.array([body.default_com() for body in weights]).reshape(-1, 3)
        self._weight_moves = self._moved_by(self._weight_rows)
        # Compiled (or loaded from numba's cache) now, not inside the first step.
        self.set_positions(np.zeros(self.num_joints))
        self.finger_points([0] if len(links) else [], np.zeros((min(len(links), 1), 3)))
        self.gravity_torques(np.zeros(3))

    def _moved_by(self, rows) -> np.ndarray:
        """moves[i, k]: joint k is between the body in row rows[i] and the world."""
        moves = np.zeros((len(rows), self.num_joints), dtype=np.bool_)
        for i, r in enumerate(rows):
            while r >= 0:
                if self._column[r] >= 0:
                    moves[i, self._column[r]] = True
                r = self._parent[r]
        return moves

    def set_positions(self, q: np.ndarray) -> None:
        self._q = np.ascontiguousarray(q, dtype=float)
        self._poses = None

    def _at_q(self):
        if self._poses is None:
            self._poses = _forward(self._q, self.num_joints, self._parent, self._column,
                                   self._R_A, self._p_A, self._axis, self._R_D, self._p_D)
        return self._poses

    def R_PL(self, link: int) -> np.ndarray:
        """(3, 3) orientation of link ``link``'s body frame in P."""
        return self._at_q()[0][self._link_rows[link]].copy()

    def link_poses(self) -> tuple[np.ndarray, np.ndarray]:
        """Every link's pose in P: R_PL (n, 3, 3) and p_PL (n, 3), in ``links`` order."""
        R, p, _, _ = self._at_q()
        return R[self._link_rows], p[self._link_rows]

    def angular_jacobian(self, link: int) -> np.ndarray:
        """(3, m) J_ω of link ``link`` in P: ω_PL = J_ω q̇, the axes of the joints that move it."""
        axes = self._at_q()[2]
        return axes.T * self._moves[link]

    def gravity_torques(self, g_P: np.ndarray) -> np.ndarray:
        """τ_g (m,): the joint torques of the weights in gravity g_P (m/s², in P), Drake's
        sign (the generalised force gravity applies): τ_k = Σ_b m_b g · (a_k × (p_b − o_k))."""
        R, p, axes, origins = self._at_q()
        return _gravity(R, p, axes, origins, self._weight_rows, self._weight_moves,
                        self._masses, self._p_BCm, np.ascontiguousarray(g_P, dtype=float))

    def finger_points(self, links, p_LC: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Positions (n, 3) in P and stacked translational Jacobians (3n, m) of the points
        p_LC (n, 3), each in the body frame of its link (indices into ``links``)."""
        R, p, axes, origins = self._at_q()
        links = np.asarray(links, dtype=np.int64).reshape(-1)
        return _points(R, p, axes, origins, self._moves, self._link_rows, links,
                       np.ascontiguousarray(p_LC, dtype=float).reshape(-1, 3))


@numba.njit(cache=True)
def _forward(q, m, parent, column, R_A, p_A, axis, R_D, p_D):
    """Every body's pose (R_PB (b, 3, 3), p_PB (b, 3)), and each measured joint's axis and
    origin in P (m, 3): bodies are in order, parents first. The 3×3 products are written
    out: through BLAS each would cost more than the whole pass."""
    b = parent.shape[0]
    R = np.empty((b, 3, 3))
    p = np.empty((b, 3))
    axes = np.zeros((m, 3))
    origins = np.zeros((m, 3))
    R_F = np.empty((3, 3))
    p_F = np.empty(3)
    R_M = np.empty((3, 3))
    rot = np.empty((3, 3))
    for i in range(b):
        if parent[i] < 0:
            R_F[:] = R_A[i]
            p_F[:] = p_A[i]
        else:
            _rotate(R[parent[i]], R_A[i], R_F)
            _apply(R[parent[i]], p_A[i], p[parent[i]], p_F)
        k = column[i]
        if k >= 0:
            a = axis[i]
            c, s = np.cos(q[k]), np.sin(q[k])
            # Rodrigues: Rot(a, q) = c I + s [a]× + (1 − c) a aᵀ.
            for u in range(3):
                for v in range(3):
                    rot[u, v] = (1.0 - c) * a[u] * a[v] + (c if u == v else 0.0)
            rot[0, 1] -= s * a[2]
            rot[0, 2] += s * a[1]
            rot[1, 0] += s * a[2]
            rot[1, 2] -= s * a[0]
            rot[2, 0] -= s * a[1]
            rot[2, 1] += s * a[0]
            _rotate(R_F, rot, R_M)
            _apply(R_F, a, np.zeros(3), axes[k])
            origins[k] = p_F
        else:
            R_M[:] = R_F
        _rotate(R_M, R_D[i], R[i])
        _apply(R_M, p_D[i], p_F, p[i])
    return R, p, axes, origins


@numba.njit(cache=True)
def _rotate(A, B, out):
    """out = A B for 3×3 matrices."""
    for u in range(3):
        for v in range(3):
            out[u, v] = A[u, 0] * B[0, v] + A[u, 1] * B[1, v] + A[u, 2] * B[2, v]


@numba.njit(cache=True)
def _apply(A, x, t, out):
    """out = A x + t for a 3×3 A."""
    for u in range(3):
        out[u] = A[u, 0] * x[0] + A[u, 1] * x[1] + A[u, 2] * x[2] + t[u]


@numba.njit(cache=True)
def _gravity(R, p, axes, origins, rows, moves, masses, p_BCm, g):
    tau = np.zeros(axes.shape[0])
    centre = np.empty(3)
    for b in range(rows.shape[0]):
        _apply(R[rows[b]], p_BCm[b], p[rows[b]], centre)
        for k in range(axes.shape[0]):
            if not moves[b, k]:
                continue
            d0 = centre[0] - origins[k, 0]
            d1 = centre[1] - origins[k, 1]
            d2 = centre[2] - origins[k, 2]
            a = axes[k]
            tau[k] += masses[b] * (g[0] * (a[1] * d2 - a[2] * d1) + g[1] * (a[2] * d0 - a[0] * d2)
                                   + g[2] * (a[0] * d1 - a[1] * d0))
    return tau


@numba.njit(cache=True)
def _points(R, p, axes, origins, moves, link_rows, links, p_LC):
    n = links.shape[0]
    m = axes.shape[0]
    positions = np.empty((n, 3))
    J = np.zeros((3 * n, m))
    for i in range(n):
        row = link_rows[links[i]]
        for u in range(3):
            positions[i, u] = (R[row, u, 0] * p_LC[i, 0] + R[row, u, 1] * p_LC[i, 1]
                               + R[row, u, 2] * p_LC[i, 2] + p[row, u])
        for k in range(m):
            if not moves[links[i], k]:
                continue
            d0 = positions[i, 0] - origins[k, 0]
            d1 = positions[i, 1] - origins[k, 1]
            d2 = positions[i, 2] - origins[k, 2]
            a = axes[k]
            J[3 * i, k] = a[1] * d2 - a[2] * d1
            J[3 * i + 1, k] = a[2] * d0 - a[0] * d2
            J[3 * i + 2, k] = a[0] * d1 - a[1] * d0
    return positions, J
