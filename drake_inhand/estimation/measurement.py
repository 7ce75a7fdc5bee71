"""The filter update's measurement: ν, H and R of the contact positions (9), the joint
torques (12)–(13) and the box links' level edges, and the χ² gate.

``MeasurementModel`` builds them in numpy: the reference, run by ``backends.NumpyBackend``.
``backends.CompiledBackend`` builds the default models' rows in ``measurement_kernel`` from
the inputs gathered here (``flat_gaps``, ``edge_inputs``). Each method reads the state and the
contacts' kinematics of one step (``grasp_models.ContactArrays``) at the model's measured q,
with the object placed at the state's pose. Frames: P palm, O object; all SI. The rows and
their order: docs/design.md, 'Measurement' and 'The update'.
"""

from __future__ import annotations

import numpy as np

from drake_inhand.estimation import edge_alignment, ekf
from drake_inhand.estimation import grasp_models as gm
from drake_inhand.estimation import torque_models as tm
from drake_inhand.estimation.estimator_config import EstimatorConfig
from drake_inhand.estimation.filter_state import FilterState, contact_forces
from drake_inhand.estimation.geometry import GraspGeometry

Rows = tuple[np.ndarray, np.ndarray, np.ndarray]  # ν (k,), H (k, dim), R (k, k)


class MeasurementModel:
    """The measurement of one filter: its models' rows and their noise.

    ``r_q`` and ``r_tau`` are the variances (rad², (N·m)²) of one joint's position and torque
    row, sensor noise and model error together; ``model_error_scale`` multiplies the contact
    rows' own model errors (``InHandFilter``: stated for steps of model_error_period)."""

    def __init__(self, model: GraspGeometry, config: EstimatorConfig, r_q: float, r_tau: float,
                 model_error_scale: float, force_dim: int):
        self.model = model
        self.config = config
        self.r_q, self.r_tau = r_q, r_tau
        self.model_error_scale = model_error_scale
        self.force_dim = force_dim
        self._gates: dict[int, float] = {}
        # The box links whose edges can lie level on the object's flat faces.
        self.edge_links = (frozenset(model.link_boxes) if config.edge_alignment
                           and model.object_faces_flat else frozenset())
        m = model.num_joints
        self._no_edges = (np.zeros(0, dtype=np.int64), np.zeros((0, 3, 3)), np.zeros((0, 3, m)))
        self.faces = np.ascontiguousarray(np.reshape(model.object_face_normals, (-1, 3)),
                                          dtype=float)
        self.cos_face = float(np.cos(edge_alignment.FACE_ANGLE))
        self.sin_level = float(np.sin(config.edge_alignment_max_angle))

    def gate(self, dof: int) -> float | None:
        """The χ² gate of a measurement of ``dof`` rows (None: gating off)."""
        if self.config.gate_probability <= 0:
            return None
        if dof not in self._gates:
            self._gates[dof] = ekf.chi2_gate(dof, self.config.gate_probability)
        return self._gates[dof]

    def sphere_mask(self, state: FilterState) -> np.ndarray:
        """(n,) bool: contact i is on a fingertip sphere (else on a flat link)."""
        return np.array([c.link in self.model.link_spheres for c in state.contacts])

    def rows(self, state: FilterState, tau_ext: np.ndarray, contacts: gm.ContactArrays,
             joints: np.ndarray, sphere: np.ndarray) -> Rows:
        """ν, H and R of the update in numpy: the contact positions (9) stacked on the torques
        of the joints ``joints`` (12)–(13), then the box links' level edges
        (``edge_alignment``)."""
        measured = self.contact_rows(state, tau_ext, contacts, joints, sphere)
        edges = self.edge_rows(state, contacts)
        if edges is None:
            return measured
        return self.with_edge_rows(state, measured, edges, contacts, joints, sphere)

    def contact_rows(self, state: FilterState, tau_ext: np.ndarray, contacts: gm.ContactArrays,
                     joints: np.ndarray, sphere: np.ndarray) -> Rows:
        """ν, H and R of the contact positions and the torques (``rows`` without the edges)."""
        nu_p, H_p, R_p = self.position_rows(state, contacts, joints, sphere)
        h_tau, H_tau = self.torque_model(state, contacts)
        if not self.config.torques_inform_pose:
            # The torques then set the forces only: friction makes the measured force lean
            # away from the normal, which (13) would read as a turned object.
            H_tau = H_tau.copy()
            H_tau[:, :6] = 0.0
        innovation = np.concatenate([nu_p, (tau_ext - h_tau)[joints]])
        H = np.vstack([H_p, H_tau[joints]])
        R = np.zeros((len(innovation), len(innovation)))
        R[: len(nu_p), : len(nu_p)] = R_p
        R[len(nu_p):, len(nu_p):] = self.r_tau * np.eye(len(joints))
        return innovation, H, R

    def torque_model(self, state: FilterState, contacts: gm.ContactArrays):
        """ĥ_τ and its Jacobian: eqs. (12)–(13), or with the friction forces too."""
        if self.force_dim == 3:
            return tm.frictional_torque_model(state.R_PO, contacts, contact_forces(state))
        return tm.torque_model(state.R_PO, contacts, np.array([c.force for c in state.contacts]))

    def position_rows(self, state: FilterState, contacts: gm.ContactArrays, joints: np.ndarray,
                      sphere: np.ndarray) -> Rows:
        """Innovation, Jacobian and noise of the contact positions.

        "cartesian": a fingertip sphere touches at one point, ν = c_f(q_meas) − c_o(y) in P
        (3 rows); a flat link face over an area, where along it is ill-defined, so one row:
        ν = −g, its gap along the contact normal (``gm.gap_jacobian``). R = J Σ_q Jᵀ (each
        row's share of it) plus each contact's model error. No J⁺: a finger near a singular
        pose would otherwise turn a millimetre into radians.
        "at_measurement": the paper's mismatch in joint space, J⁺ (c_f − c_o), R = σ_q² I, on
        the joints ``joints``.
        """
        if self.config.position_model == "cartesian":
            n = len(state.contacts)
            normals, c_o = gm.surface_at_pose(state.R_PO, state.p_PO, contacts)
            gaps, p_PCw = self.flat_gaps(state, contacts, sphere)
            mismatch = contacts.p_PCf - c_o
            H_points = gm.object_contact_points_jacobian(
                state.R_PO, contacts, self.force_dim).reshape(n, 3, -1)
            J_points = contacts.J_PCf
            config = self.config
            nu, H, J_rows, errors = [], [], [], []
            for i in range(n):
                if sphere[i]:
                    nu.append(mismatch[i])
                    H.append(H_points[i])
                    J_rows.append(J_points[i])
                    errors.append(np.full(3, config.sigma_contact_position**2))
                    continue
                H_gap = np.zeros((1, H_points.shape[2]))
                H_gap[:, :6] = gm.gap_jacobian(state.p_PO, normals[i], p_PCw[i])
                nu.append([-gaps[i]])
                H.append(H_gap)
                J_rows.append(normals[i] @ J_points[i][None])
                errors.append([config.sigma_flat_contact_normal**2])
            J_rows = np.vstack(J_rows)
            R = self.r_q * J_rows @ J_rows.T + np.diag(
                self.model_error_scale * np.concatenate(errors))
            return np.concatenate(nu), np.vstack(H), R
        nu, H = gm.joint_position_innovation_at_measurement(
            state.R_PO, state.p_PO, contacts, force_dim=self.force_dim)
        return nu[joints], H[joints], self.r_q * np.eye(len(joints))

    def flat_gaps(self, state: FilterState, contacts: gm.ContactArrays, sphere: np.ndarray):
        """(n,) each flat-link contact's gap along its normal, and (n, 3) the object's witness
        point of it (P), from the link's signed distance at the estimated pose; zero for
        fingertip spheres, which are measured by their point. Keeps each flat link's pair
        normal for its re-anchoring (``Contact.n_O_pair``)."""
        gaps, p_PCw = np.zeros(len(sphere)), np.zeros((len(sphere), 3))
        if sphere.all():
            return gaps, p_PCw
        normals = contacts.n_O @ state.R_PO.T
        flat = np.flatnonzero(~sphere)
        distance, p_PCw[flat], n_P = self.model.link_gap_arrays(
            [state.contacts[i].link for i in flat.tolist()])
        # The anchor's normal, kept from the last re-anchoring, not this query's: with the
        # estimate penetrating, the direction of least penetration turns between faces.
        gaps[flat] = distance * np.einsum("ki,ki->k", normals[flat], n_P)
        for i, n_O in zip(flat.tolist(), n_P @ state.R_PO, strict=True):
            state.contacts[i].n_O_pair = n_O
        return gaps, p_PCw

    def edge_rows(self, state: FilterState, contacts: gm.ContactArrays):
        """The level-edge rows of the box links' contacts (``edge_alignment``): h (r,),
        ∂h/∂δθ (r, 3) and ∂h/∂q (r, m), or None where there are none.

        Only a finger's one contact gets them: the torques cannot tell a fingertip's force
        from its distal link's, and detection adds both where both come near the object."""
        if not any(c.link in self.edge_links for c in state.contacts):
            return None
        chains = np.abs(contacts.J_PCf).sum(axis=1) > 0.0
        lone = edge_alignment.lone_contacts(chains)
        rows = []
        for i, contact in enumerate(state.contacts):
            if contact.link in self.edge_links and lone[i]:
                part = edge_alignment.link_rows(self.model, contact.link, contact.n_O,
                                                state.R_PO, self.config.edge_alignment_max_angle)
                if part is not None:
                    rows.append(part)
        if not rows:
            return None
        return tuple(np.concatenate(parts) for parts in zip(*rows, strict=True))

    def with_edge_rows(self, state: FilterState, measured: Rows, edges,
                       contacts: gm.ContactArrays, joints: np.ndarray, sphere: np.ndarray
                       ) -> Rows:
        """ν, H, R of ``measured`` with the level-edge rows appended (ν = −h). Their
        joint-angle noise moves the contact position rows of the same fingers too: R keeps
        that correlation (J_q Σ_q J_posᵀ)."""
        innovation, H, R = measured
        h, H_theta, J_q = edges
        if self.config.position_model == "cartesian":
            normals = contacts.n_O @ state.R_PO.T
            J_points = contacts.J_PCf
            J_pos = np.vstack([J_points[i] if sphere[i] else normals[i] @ J_points[i][None]
                               for i in range(len(sphere))])
        else:  # joint-space rows, one per joint of ``joints``
            J_pos = np.eye(self.model.num_joints)[joints]
        k, r, k_p = len(innovation), len(h), len(J_pos)
        H_edges = np.zeros((r, H.shape[1]))
        H_edges[:, 3:6] = H_theta
        R_all = np.zeros((k + r, k + r))
        R_all[:k, :k] = R
        R_all[k:, k:] = self.r_q * J_q @ J_q.T + np.eye(r) * (
            self.model_error_scale * self.config.sigma_edge_alignment**2)
        R_all[k:, :k_p] = self.r_q * J_q @ J_pos.T
        R_all[:k_p, k:] = R_all[k:, :k_p].T
        return np.concatenate([innovation, -h]), np.vstack([H, H_edges]), R_all

    def edge_inputs(self, state: FilterState):
        """The compiled level edges' inputs: the indices (e,) of the contacts on box links,
        their boxes' axes U_PG (e, 3, 3) and angular Jacobians J_ω (e, 3, m) in P."""
        index = [i for i, c in enumerate(state.contacts) if c.link in self.edge_links]
        if not index:
            return self._no_edges
        links = [state.contacts[i].link for i in index]
        return (np.array(index, dtype=np.int64),
                np.array([edge_alignment.box_axes(self.model, link) for link in links]),
                np.array([self.model.angular_jacobian(link) for link in links]))
