"""One step of the in-hand EKF: predict, update, re-anchor, drop and add contacts.

The maths lives in ``ekf.py`` (numpy) and ``grasp_models.py`` (the paper's models); the
geometry comes from the estimator's own ``EstimatorModel``. This module glues them together
on a plain ``FilterState``; the LeafSystem in ``estimator.py`` only unpacks its context.

Prediction uses the joints' displacement over the step, fusing the measured ``Δq`` with the
trapezoid of the measured velocities (the paper's ``q̇ Δt``) by their noise.
"""

from __future__ import annotations

import dataclasses as dc

import numpy as np
from pydrake.math import RigidTransform, RotationMatrix
from threadpoolctl import ThreadpoolController

from drake_inhand.estimation import contact_detection as cd
from drake_inhand.estimation import edge_alignment, ekf, measurement_kernel, motion_kernel
from drake_inhand.estimation import grasp_models as gm
from drake_inhand.estimation import torque_models as tm
from drake_inhand.estimation.estimator_config import EstimatorConfig
from drake_inhand.estimation.geometry import GraspGeometry
from drake_inhand.estimation.joint_readings import screen_readings
from drake_inhand.estimation.se3 import exp_so3, renormalize

# A contact's anchor moves within its chart (its tangent plane at the last surface query) until
# its moves since that query add up to this (m); then the surface is queried again. Off a
# surface of curvature radius r the anchor stays within REANCHOR_DISTANCE² / 2r.
REANCHOR_DISTANCE = 1e-4
# How far (m) off the surface a flat link's anchor is queried from (a sphere's from its centre):
# a point on an edge projects onto either face, and the normal flipped between them each step.
SURFACE_QUERY_LIFT = 0.005
# A step up to this many times the period, or the last step if the source is slower than the
# period, is an ordinary step (a dropped sample makes one twice as long); a longer one spans
# lost samples: the reading screen does not judge it, and it is time unseen.
EXPECTED_STEP_FACTOR = 1.5
# Events kept in the state; older ones are only counted (the state must not grow).
RECENT_EVENTS = 32


@dc.dataclass
class Contact:
    """One estimated contact between a hand link and the object."""

    link: int  # index into EstimatorModel.link_names
    p_OCo: np.ndarray  # (3,) anchor on the object surface, in O
    n_O: np.ndarray  # (3,) outward surface normal at the anchor, in O
    T_O: np.ndarray  # (3, 2) tangent basis at the anchor, in O
    p_LCf: np.ndarray  # (3,) the touching point of the link, in its body frame L
    force: float  # normal force (N), ≥ 0
    # Friction force (N) along T_O's columns (hard-finger model; zero in the paper's).
    friction: np.ndarray = dc.field(default_factory=lambda: np.zeros(2))
    # Since when (s) the torques have stopped supporting this contact; None while they do.
    unsupported_since: float | None = None
    # The finger point in P at the last step's measured joint angles (for display).
    p_PCf: np.ndarray = dc.field(default_factory=lambda: np.full(3, np.nan))
    # A flat link's signed-distance normal at the last measurement, in O: re-anchoring's.
    n_O_pair: np.ndarray | None = None
    # Length (m) of the anchor's moves within its chart since the surface was last queried.
    chart_travel: float = 0.0


@dc.dataclass(frozen=True)
class ContactEvent:
    time: float
    kind: str  # "added" or "removed"
    link: str
    weight: float
    # Why a contact was removed: "weight" (25), "released" (its finger carried no load for
    # release_delay), "detached" (its gap beyond detection_distance); joined by "+".
    reason: str = ""


@dc.dataclass
class FilterState:
    R_PO: np.ndarray  # (3, 3)
    p_PO: np.ndarray  # (3,)
    P: np.ndarray  # (6 + 3n, 6 + 3n) error-state covariance
    Q_c: np.ndarray  # same shape: process noise density (per second)
    contacts: list[Contact] = dc.field(default_factory=list)
    q_prev: np.ndarray | None = None  # measured q of the last accepted step
    # Finger points (n, 3) and Jacobians (3n, m) of the last step's contacts at q_prev, by
    # link: the next prediction needs exactly these.
    kinematics_prev: tuple | None = None
    v_prev: np.ndarray | None = None  # measured v of the last accepted step
    # The screen of the position readings (joint_readings.py): dead-reckoned q, which joints'
    # readings are suspect, and how many readings it has replaced.
    q_dead_reckoned: np.ndarray | None = None
    suspect_joints: np.ndarray | None = None
    replaced_readings: int = 0
    t_prev: float | None = None
    dt_prev: float = 0.0  # length of the last accepted step (s)
    # Stamp of the last sample offered, accepted or not: a driver that ticks faster than its
    # source offers the same sample again, which is no new information.
    t_last_sample: float | None = None
    rejected_samples: int = 0
    rejected_updates: int = 0
    consecutive_rejections: int = 0
    contacts_added: int = 0
    contacts_removed: int = 0
    steps: int = 0
    nis: float = 0.0
    nis_dof: int = 0
    recent_events: list[ContactEvent] = dc.field(default_factory=list)

    def __deepcopy__(self, memo) -> FilterState:
        # Drake clones the abstract state at every update; copy.deepcopy of this tree costs
        # ~0.35 ms, dc.replace ~30 µs. Arrays the filter replaces (never writes into) are
        # shared; P and Q_c, which handle_slip writes into, and the containers are copied.
        clone = _shallow_copy(self)
        clone.P, clone.Q_c = self.P.copy(), self.Q_c.copy()
        clone.contacts = [_shallow_copy(c) for c in self.contacts]
        clone.recent_events = list(self.recent_events)
        memo[id(self)] = clone
        return clone

    @property
    def num_contacts(self) -> int:
        return len(self.contacts)

    @property
    def time(self) -> float:
        """Time of the measurement of the last accepted step (NaN before the first)."""
        return float("nan") if self.t_prev is None else self.t_prev

    @property
    def X_PO(self) -> RigidTransform:
        return RigidTransform(RotationMatrix(self.R_PO), self.p_PO)


def surface_at_pose(state: FilterState, contacts) -> tuple[np.ndarray, np.ndarray]:
    return gm.surface_at_pose(state.R_PO, state.p_PO, contacts)


def _shallow_copy(value):
    clone = object.__new__(type(value))
    clone.__dict__.update(value.__dict__)
    return clone


def contact_forces(state: FilterState) -> np.ndarray:
    """(n, 3) each contact's [f_n, f_t1, f_t2] (N), friction along its T_O's columns."""
    forces = np.empty((len(state.contacts), 3))
    if state.contacts:
        forces[:, 0] = [c.force for c in state.contacts]
        forces[:, 1:] = [c.friction for c in state.contacts]
    return forces


def initial_state(X_PO: RigidTransform, P_pose: np.ndarray, config: EstimatorConfig):
    Q_c = np.diag([config.q_translation] * 3 + [config.q_rotation] * 3)
    return FilterState(R_PO=X_PO.rotation().matrix().copy(), p_PO=X_PO.translation().copy(),
                       P=np.array(P_pose, dtype=float), Q_c=Q_c)


def fused_joint_displacement(q_a, q_b, v_a, v_b, dt: float, sigma_q: float,
                             sigma_v: float) -> np.ndarray:
    """The joints' motion from sample a to sample b, dt (s) apart: Δq and the trapezoid of v,
    weighted by their noise (σ_q rad, σ_v rad/s; zero: that signal is exact).

    Δq carries 2σ_q² of noise whatever the step, ∫v dt only (σ_v Δt)²: at 1 kHz Δq alone
    would make the unobservable directions of the pose a random walk.
    """
    weight_q = 1.0 / (2.0 * sigma_q**2) if sigma_q > 0 else np.inf
    weight_v = 1.0 / (sigma_v * dt) ** 2 if sigma_v * dt > 0 else np.inf
    dq = q_b - q_a
    dq_v = 0.5 * (v_a + v_b) * dt
    if np.isinf(weight_q):
        return dq
    if np.isinf(weight_v):
        return dq_v
    return (weight_q * dq + weight_v * dq_v) / (weight_q + weight_v)


class InHandFilter:
    """The estimator's step function over a FilterState (mutated in place by ``step``)."""

    def __init__(self, model: GraspGeometry, config: EstimatorConfig, sigma_q: float,
                 sigma_v: float, sigma_tau: float, torque_kind: str):
        self.model = model
        self.config = config
        self.torque_kind = config.torque_input.kind or torque_kind
        # Error-state block of a contact: ξ (2) and its force (1 normal, or 3 with friction).
        self.force_dim = 3 if config.contact_force_model == "hard_finger" else 1
        self.block = gm.SURFACE_DIM + self.force_dim
        self.sigma_q, self.sigma_v = sigma_q, sigma_v
        # Model errors persist from step to step, unlike sensor noise: stated for steps of
        # model_error_period, they grow at shorter periods so that a faster filter does not
        # count the same error as new information at every step.
        self.model_error_scale = max(1.0, config.model_error_period / config.period)
        self.r_q = sigma_q**2 + self.model_error_scale * config.sigma_q_model**2
        self.r_tau = sigma_tau**2 + self.model_error_scale * config.sigma_tau_model**2
        self.thresholds = cd.ContactThresholds(
            rho_plus=config.rho_plus, rho_minus=config.rho_minus, d_floor=config.d_floor,
            f_min=config.f_min)
        self._gates: dict[int, float] = {}
        self.Q_free = np.diag([config.q_translation_without_contact] * 3
                              + [config.q_rotation_without_contact] * 3)
        # BLAS threads slow the filter's small products down, up to 40x with 81 states on
        # two cores (threads woken for microseconds of work); its steps run on one thread.
        # (The libraries' own setters: threadpoolctl's limit() context costs 14 µs a step.)
        self._blas = [lib for lib in ThreadpoolController().lib_controllers
                      if lib.user_api == "blas"]
        # With the default models the update runs compiled (measurement_kernel); loaded now,
        # not at the first contact.
        self.compiled = (config.compiled_update and config.position_model == "cartesian"
                         and self.force_dim == 3)
        if self.compiled:
            measurement_kernel.warm_up()
            motion_kernel.warm_up()
        # Detection's kernels, compiled now too.
        cd.unexplained_torque(np.zeros(1), np.ones((1, 3, 1)), np.ones((1, 3, 1)))
        cd.normal_force_from_torque(np.ones((1, 3, 1)), np.ones((1, 3)), np.zeros(1))
        # The box links whose edges can lie level on the object's flat faces.
        self._edge_links = (frozenset(model.link_boxes) if config.edge_alignment
                            and model.object_faces_flat else frozenset())
        m = model.num_joints
        self._no_edges = (np.zeros(0, dtype=np.int64), np.zeros((0, 3, 3)), np.zeros((0, 3, m)))
        self._faces = np.ascontiguousarray(np.reshape(model.object_face_normals, (-1, 3)),
                                           dtype=float)
        self._cos_face = float(np.cos(edge_alignment.FACE_ANGLE))
        self._sin_level = float(np.sin(config.edge_alignment_max_angle))
        # Links welded to the palm move no joint: eq. (23) gives them no force, ever.
        self._unfelt = frozenset(i for i, felt in enumerate(model.link_is_felt) if not felt)

    # -- inputs -------------------------------------------------------------------------
    def sample_problem(self, q, v, tau) -> str:
        """Why a sample cannot be used ('' if it can)."""
        m = self.model.num_joints
        for name, value in (("q", q), ("v", v), ("tau", tau)):
            if value is None or np.shape(value) != (m,):
                return f"{name} has shape {np.shape(value)}, expected ({m},)"
        if np.isfinite(np.sum(q) + np.sum(v) + np.sum(tau)):  # one test for the usual case
            return ""
        for name, value in (("q", q), ("v", v), ("tau", tau)):
            if not np.all(np.isfinite(value)):
                return f"{name} is not finite"
        return ""

    def external_torque(self, v, tau) -> np.ndarray:
        """τ_ext from the input torque; needs the model at the measured q."""
        if self.torque_kind == "external":
            return np.asarray(tau, dtype=float)
        settings = self.config.torque_input
        tau_g = self.model.gravity_torques() if settings.compensate_gravity else 0.0 * v
        damping = self.model.joint_damping if settings.compensate_damping else 0.0 * v
        return tm.external_torque_from_actuator(tau, tau_g, v, damping, settings.sign)

    def gate(self, dof: int) -> float | None:
        if self.config.gate_probability <= 0:
            return None
        if dof not in self._gates:
            self._gates[dof] = ekf.chi2_gate(dof, self.config.gate_probability)
        return self._gates[dof]

    # -- the step -----------------------------------------------------------------------
    def step(self, state: FilterState, t: float, q, v, tau) -> None:
        """One filter step on the sample (q, v, tau) stamped t (s); a sample with the stamp
        of the last one is that sample again and is skipped, one from before it rejected."""
        threads = [lib.get_num_threads() for lib in self._blas]
        for lib in self._blas:
            lib.set_num_threads(1)
        try:
            self._step(state, t, q, v, tau)
        finally:
            for lib, count in zip(self._blas, threads, strict=True):
                lib.set_num_threads(count)

    def _step(self, state: FilterState, t: float, q, v, tau) -> None:
        last = state.t_last_sample
        if last is not None and t <= last:
            state.rejected_samples += int(t < last or not np.isfinite(t))
            return
        if not np.isfinite(t):
            state.rejected_samples += 1
            return
        state.t_last_sample = t
        problem = self.sample_problem(q, v, tau)
        if problem:
            state.rejected_samples += 1
            return
        v = np.asarray(v, dtype=float)
        dt = 0.0 if state.t_prev is None else max(t - state.t_prev, 0.0)
        q = self.screen(state, np.asarray(q, dtype=float), v, dt)
        self.predict(state, q, v, dt)
        self.model.set_configuration(q)
        self.model.place_object(state.R_PO, state.p_PO)
        tau_ext = self.external_torque(v, tau)
        contacts = self.kinematics(state)
        if self.handle_slip(state, contacts):
            contacts = self.kinematics(state)
        self.update(state, tau_ext, contacts)
        # Drop and add reuse the kinematics of the update: re-anchoring moves a finger point
        # by less than a millimetre, which the contact heuristic does not notice.
        contacts = self.drop_contacts(state, t, contacts, tau_ext)
        for contact, p_PCf in zip(state.contacts, contacts.p_PCf, strict=True):
            contact.p_PCf = p_PCf
        state.kinematics_prev = (
            tuple(c.link for c in state.contacts), contacts.p_PCf, contacts.J_stacked)
        self.add_contacts(state, t, tau_ext, contacts)
        state.q_prev, state.v_prev, state.t_prev, state.dt_prev = q, v, t, dt
        state.steps += 1

    def screen(self, state: FilterState, q: np.ndarray, v: np.ndarray, dt: float) -> np.ndarray:
        """The position readings to use: a reading that its velocity says is stuck is
        replaced by the velocity's dead reckoning (off without velocities or threshold)."""
        threshold = self.config.stuck_reading_threshold
        if threshold <= 0 or not np.isfinite(self.sigma_v):
            return q
        if state.q_dead_reckoned is None:
            state.q_dead_reckoned, state.suspect_joints = q.copy(), np.zeros(len(q), bool)
            return q
        used, state.q_dead_reckoned, state.suspect_joints = screen_readings(
            q, v, state.v_prev, dt, state.q_dead_reckoned, state.suspect_joints, threshold,
            self.config.stuck_reading_time_constant, self.longest_expected_step(state))
        state.replaced_readings += int(state.suspect_joints.sum())
        return used

    def longest_expected_step(self, state: FilterState) -> float:
        """The longest step (s) that loses no samples (EXPECTED_STEP_FACTOR)."""
        return EXPECTED_STEP_FACTOR * max(self.config.period, state.dt_prev)

    def kinematics(self, state: FilterState) -> gm.ContactArrays:
        """Finger points, Jacobians and object anchors of the contacts at the model's q."""
        if not state.contacts:
            return gm.ContactArrays.empty(self.model.num_joints)
        positions, jacobian = self.model.finger_points(
            [c.link for c in state.contacts], np.array([c.p_LCf for c in state.contacts]))
        return gm.ContactArrays(
            positions, jacobian.reshape(len(state.contacts), 3, -1),
            np.array([c.p_OCo for c in state.contacts], dtype=float),
            np.array([c.T_O for c in state.contacts], dtype=float),
            np.array([c.n_O for c in state.contacts], dtype=float))

    def joint_displacement(self, state: FilterState, q, v, dt: float) -> np.ndarray:
        """The joints' motion over the step (``fused_joint_displacement``)."""
        return fused_joint_displacement(state.q_prev, q, state.v_prev, v, dt, self.sigma_q,
                                        self.sigma_v)

    def predict(self, state: FilterState, q: np.ndarray, v: np.ndarray, dt: float) -> None:
        if state.contacts and state.q_prev is not None:
            # Finger motion over the step, at the previous joint angles.
            links = tuple(c.link for c in state.contacts)
            if state.kinematics_prev is not None and state.kinematics_prev[0] == links:
                _, positions, J = state.kinematics_prev
            else:
                # Finger points only: the step places the object after the prediction.
                self.model.set_configuration(state.q_prev)
                positions, J = self.model.finger_points(
                    list(links), np.array([c.p_LCf for c in state.contacts]))
            displacement = self.joint_displacement(state, q, v, dt)
            if self.compiled:
                state.R_PO, state.p_PO = motion_kernel.predict_pose(
                    state.R_PO, state.p_PO, np.ascontiguousarray(positions),
                    np.ascontiguousarray(J), displacement, self.config.rotation_damping_length)
            else:
                v_dt, w_dt = gm.object_twist(state.p_PO, positions, J, displacement,
                                             self.config.rotation_damping_length)
                state.R_PO, state.p_PO = gm.predict_pose(state.R_PO, state.p_PO, v_dt, w_dt,
                                                         1.0)
        # A step much longer than the last (samples lost) is time unseen: a finger may have
        # touched and moved the object in it, as between steps with contacts.
        unseen = dt > self.longest_expected_step(state)
        if state.contacts or unseen:
            state.P = ekf.predict_covariance(state.P, state.Q_c * dt)
        else:
            # Nothing touches the object: it rests where it is in P (the motion model has it
            # move with the palm), and only the small free-object noise applies.
            state.P = ekf.predict_covariance(state.P, self.Q_free * dt)

    def handle_slip(self, state: FilterState, contacts) -> bool:
        """Re-anchors contacts whose finger point left its anchor along the surface.

        A tangential mismatch beyond ``slip_distance`` is the finger sliding (or rolling) on
        the object, which the motion model takes as noise; left in the innovation it would
        pull the pose, then fail the gate at every step. The anchor moves to the surface
        point under the finger and ξ gets its initial uncertainty back.
        """
        if not contacts.num_contacts:
            return False
        slipped = False
        normals, c_o = surface_at_pose(state, contacts)
        mismatch = contacts.p_PCf - c_o
        tangential = mismatch - np.einsum("ki,ki->k", mismatch, normals)[:, None] * normals
        far = np.einsum("ki,ki->k", tangential, tangential) > self.config.slip_distance**2
        for i in np.flatnonzero(far):
            contact = state.contacts[i]
            if not self.reanchor(state, i, state.R_PO.T @ (contacts.p_PCf[i] - state.p_PO)):
                continue
            start = 6 + self.block * i
            state.P = ekf.reinitialise(
                state.P, np.arange(start, start + 2),
                self.config.initial_sigma_contact_position**2 * np.eye(2),
                self.anchor_sensitivity(state, contact, state.P.shape[0]))
            slipped = True
        return slipped

    def update(self, state: FilterState, tau_ext: np.ndarray, contacts) -> None:
        if not state.contacts:
            return
        J = contacts.J_stacked
        # Only joints that move a contact carry information about the state.
        rows = np.flatnonzero(np.any(J != 0.0, axis=0))
        innovation, H, R = self.measurement(state, tau_ext, contacts, J, rows)
        gate = self.gate(len(innovation))
        joseph = measurement_kernel.joseph if self.compiled else None
        result = ekf.update(state.P, innovation, H, R, gate, joseph)
        state.nis, state.nis_dof = result.nis, result.dof
        if not result.accepted and result.reason == "gate" and \
                state.consecutive_rejections + 1 >= self.config.max_consecutive_rejections:
            # The model, not one sample, disagrees: a filter that gates forever has stopped
            # estimating. Take the measurement with R scaled until it passes the gate.
            result = ekf.update(state.P, innovation, H, R * (result.nis / gate), None, joseph)
        if not result.accepted:
            state.rejected_updates += 1
            state.consecutive_rejections += 1
            return
        state.consecutive_rejections = 0
        state.P = result.P
        self.apply_correction(state, result.delta, contacts)

    def measurement(self, state: FilterState, tau_ext: np.ndarray, contacts, J: np.ndarray,
                    rows: np.ndarray):
        """ν, H and R of the update: the contact positions (9) stacked on the torques of the
        joints ``rows`` (12)–(13), then the box links' level edges (``edge_alignment``). The
        default models run compiled (``measurement_kernel``); with ``compiled_update:
        false``, and with every other model, numpy builds them."""
        sphere = np.array([c.link in self.model.link_spheres for c in state.contacts])
        if self.compiled:
            return self.compiled_measurement(state, tau_ext, contacts, rows, sphere)
        measured = self.contact_measurement(state, tau_ext, contacts, J, rows, sphere)
        edges = self.edge_rows(state, J)
        if edges is None:
            return measured
        return self.with_edge_rows(state, measured, edges, contacts, rows, sphere)

    def compiled_measurement(self, state: FilterState, tau_ext: np.ndarray, contacts,
                             rows: np.ndarray, sphere: np.ndarray):
        """``measurement`` of the default models, compiled (its arguments gathered here)."""
        config = self.config
        gaps, p_PCw = self.flat_gaps(state, contacts, sphere)
        edge_index, U_PG, J_omega = self.edge_inputs(state)
        return measurement_kernel.cartesian_hard_finger(
            state.R_PO, state.p_PO, contacts.p_OCo, contacts.n_O,
            contacts.T_O, contact_forces(state), contacts.p_PCf,
            np.ascontiguousarray(contacts.J_PCf), sphere, gaps, p_PCw, tau_ext,
            rows, self.r_q, self.r_tau, config.sigma_contact_position**2,
            config.sigma_flat_contact_normal**2, self.model_error_scale,
            config.torques_inform_pose, edge_index, U_PG, J_omega, self._faces,
            self._cos_face, self._sin_level, config.sigma_edge_alignment**2)

    def edge_inputs(self, state: FilterState):
        """The compiled level edges' inputs: the indices (e,) of the contacts on box links,
        their boxes' axes U_PG (e, 3, 3) and angular Jacobians J_ω (e, 3, m) in P."""
        index = [i for i, c in enumerate(state.contacts) if c.link in self._edge_links]
        if not index:
            return self._no_edges
        links = [state.contacts[i].link for i in index]
        return (np.array(index, dtype=np.int64),
                np.array([edge_alignment.box_axes(self.model, link) for link in links]),
                np.array([self.model.angular_jacobian(link) for link in links]))

    def contact_measurement(self, state: FilterState, tau_ext: np.ndarray, contacts,
                            J: np.ndarray, rows: np.ndarray, sphere: np.ndarray):
        """ν, H and R of the contact positions and the torques, in numpy (``measurement``)."""
        nu_p, H_p, R_p = self.position_measurement(state, contacts, J, rows, sphere)
        h_tau, H_tau = self.torque_model(state, contacts)
        if not self.config.torques_inform_pose:
            # The torques then set the forces only: friction makes the measured force lean
            # away from the normal, which (13) would read as a turned object.
            H_tau = H_tau.copy()
            H_tau[:, :6] = 0.0
        innovation = np.concatenate([nu_p, (tau_ext - h_tau)[rows]])
        H = np.vstack([H_p, H_tau[rows]])
        R = np.zeros((len(innovation), len(innovation)))
        R[: len(nu_p), : len(nu_p)] = R_p
        R[len(nu_p):, len(nu_p):] = self.r_tau * np.eye(len(rows))
        return innovation, H, R

    def edge_rows(self, state: FilterState, J: np.ndarray):
        """The level-edge rows of the box links' contacts (``edge_alignment``): h (r,),
        ∂h/∂δθ (r, 3) and ∂h/∂q (r, m), or None where there are none. J (3n, m): the
        contacts' stacked Jacobians.

        Only a finger's one contact gets them: the torques cannot tell a fingertip's force
        from its distal link's, and detection adds both where both come near the object."""
        if not any(c.link in self._edge_links for c in state.contacts):
            return None
        chains = np.abs(J.reshape(len(state.contacts), 3, -1)).sum(axis=1) > 0.0
        lone = edge_alignment.lone_contacts(chains)
        rows = []
        for i, contact in enumerate(state.contacts):
            if contact.link in self._edge_links and lone[i]:
                part = edge_alignment.link_rows(self.model, contact.link, contact.n_O,
                                                state.R_PO, self.config.edge_alignment_max_angle)
                if part is not None:
                    rows.append(part)
        if not rows:
            return None
        return tuple(np.concatenate(parts) for parts in zip(*rows, strict=True))

    def with_edge_rows(self, state: FilterState, measured, edges, contacts, rows: np.ndarray,
                       sphere: np.ndarray):
        """ν, H, R of ``measured`` with the level-edge rows appended (ν = −h). Their
        joint-angle noise moves the contact position rows of the same fingers too: R keeps
        that correlation (J_q Σ_q J_posᵀ)."""
        innovation, H, R = measured
        h, H_theta, J_q = edges
        if self.config.position_model == "cartesian":
            normals, _ = surface_at_pose(state, contacts)
            J_points = contacts.J_PCf
            J_pos = np.vstack([J_points[i] if sphere[i] else normals[i] @ J_points[i][None]
                               for i in range(len(sphere))])
        else:  # joint-space rows, one per joint of ``rows``
            J_pos = np.eye(self.model.num_joints)[rows]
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

    def flat_gaps(self, state: FilterState, contacts, sphere: np.ndarray):
        """(n,) each flat-link contact's gap along its normal, and (n, 3) the object's witness
        point of it (P), from the link's signed distance at the estimated pose; zero for
        fingertip spheres, which are measured by their point. Keeps each flat link's pair
        normal for its re-anchoring (``Contact.n_O_pair``)."""
        gaps, p_PCw = np.zeros(len(sphere)), np.zeros((len(sphere), 3))
        if sphere.all():
            return gaps, p_PCw
        normals, _ = surface_at_pose(state, contacts)
        flat = np.flatnonzero(~sphere)
        distance, p_PCw[flat], n_P = self.model.link_gap_arrays(
            [state.contacts[i].link for i in flat.tolist()])
        # The anchor's normal, kept from the last re-anchoring, not this query's: with the
        # estimate penetrating, the direction of least penetration turns between faces.
        gaps[flat] = distance * np.einsum("ki,ki->k", normals[flat], n_P)
        for i, n_O in zip(flat.tolist(), n_P @ state.R_PO, strict=True):
            state.contacts[i].n_O_pair = n_O
        return gaps, p_PCw

    def torque_model(self, state: FilterState, contacts):
        """ĥ_τ and its Jacobian: eqs. (12)–(13), or with the friction forces too."""
        if self.force_dim == 3:
            return tm.frictional_torque_model(state.R_PO, contacts, contact_forces(state))
        return tm.torque_model(state.R_PO, contacts, np.array([c.force for c in state.contacts]))

    def position_measurement(self, state: FilterState, contacts, J: np.ndarray, rows,
                             sphere: np.ndarray):
        """Innovation, Jacobian and noise of the contact positions.

        "cartesian": a fingertip sphere touches at one point, ν = c_f(q_meas) − c_o(y) in P
        (3 rows); a flat link face over an area, where along it is ill-defined, so one row:
        ν = −g, its gap along the contact normal (``gm.gap_jacobian``). R = J Σ_q Jᵀ (each
        row's share of it) plus each contact's model error. No J⁺: a finger near a singular
        pose would otherwise turn a millimetre into radians.
        "at_measurement": the paper's mismatch in joint space, J⁺ (c_f − c_o), R = σ_q² I.
        """
        if self.config.position_model == "cartesian":
            n = len(state.contacts)
            normals, c_o = surface_at_pose(state, contacts)
            gaps, p_PCw = self.flat_gaps(state, contacts, sphere)
            mismatch = contacts.p_PCf - c_o
            H_points = gm.object_contact_points_jacobian(
                state.R_PO, contacts, self.force_dim).reshape(n, 3, -1)
            J_points = J.reshape(n, 3, -1)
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
        return nu[rows], H[rows], self.r_q * np.eye(len(rows))

    def apply_correction(self, state: FilterState, delta: np.ndarray, contacts) -> None:
        state.p_PO = state.p_PO + delta[:3]
        if self.compiled:
            state.R_PO = motion_kernel.rotate(state.R_PO, np.ascontiguousarray(delta[3:6]))
        else:
            state.R_PO = renormalize(exp_so3(delta[3:6]) @ state.R_PO)
        # Re-anchoring queries the object's surface at its corrected pose.
        self.model.place_object(state.R_PO, state.p_PO)
        blocks = delta[6:].reshape(len(state.contacts), self.block)
        if self.compiled:
            self.correct_contacts(state, blocks, contacts)
            return
        if self.force_dim == 3:
            forces = tm.project_to_cone(contact_forces(state) + blocks[:, 2:],
                                        self.config.friction_coefficient)
            for contact, normal, friction in zip(state.contacts, forces[:, 0].tolist(),
                                                 forces[:, 1:], strict=True):
                contact.force, contact.friction = normal, friction
        else:
            for contact, force in zip(state.contacts, blocks[:, 2].tolist(), strict=True):
                contact.force = max(contact.force + force, 0.0)
        steps = (contacts.T_O @ blocks[:, :2, None])[:, :, 0]
        # The correction of ξ is the anchor's: it moves, and ξ ← 0 (dropped, the mean would
        # disagree with P). A short move stays in the chart, which saves the surface query.
        travel = np.sqrt(np.einsum("ki,ki->k", steps, steps))
        for i, contact in enumerate(state.contacts):
            if contact.chart_travel + travel[i] <= REANCHOR_DISTANCE:
                contact.p_OCo = contact.p_OCo + steps[i]
                contact.chart_travel += travel[i]
            elif not self.reanchor(state, i, contact.p_OCo + steps[i]):
                contact.p_OCo = contact.p_OCo + steps[i]  # no surface there: the chart's point

    def correct_contacts(self, state: FilterState, blocks: np.ndarray, contacts) -> None:
        """``apply_correction``'s forces and anchors, compiled (``measurement_kernel``)."""
        forces, moved, travel, in_chart = measurement_kernel.correct_contacts(
            contact_forces(state), np.ascontiguousarray(blocks), contacts.T_O,
            np.array([c.p_OCo for c in state.contacts]),
            np.array([c.chart_travel for c in state.contacts]),
            self.config.friction_coefficient, REANCHOR_DISTANCE)
        normal, travel, in_chart = forces[:, 0].tolist(), travel.tolist(), in_chart.tolist()
        for i, contact in enumerate(state.contacts):
            contact.force, contact.friction = normal[i], forces[i, 1:]
            if in_chart[i]:
                contact.p_OCo, contact.chart_travel = moved[i], travel[i]
            elif not self.reanchor(state, i, moved[i]):
                contact.p_OCo = moved[i]  # no surface there: the chart's point

    def reanchor(self, state: FilterState, i: int, p_OQ: np.ndarray) -> bool:
        """Contact i: s ← surface(s + T ξ), new normal and tangents, ξ ← 0; finger point by
        eq. (11). False (and the contact unchanged) where the surface query finds no point."""
        contact = state.contacts[i]
        sphere = self.model.link_spheres.get(contact.link)
        # From off the surface, an edge or corner has one nearest point and its normal
        # points from there to the query: the normal of a sphere resting on the edge. A flat
        # link on an edge touches along the normal of a face, its signed-distance pair's;
        # the query's would turn a little further with each step carried over the edge.
        lift = SURFACE_QUERY_LIFT if sphere is None else sphere[1]
        p_PQ = state.R_PO @ (p_OQ + lift * contact.n_O) + state.p_PO
        surface = self.model.nearest_surface_point(p_PQ)
        if surface is None:
            return False
        T_old = contact.T_O
        contact.p_OCo = state.R_PO.T @ (surface.p_PN - state.p_PO)
        contact.chart_travel = 0.0
        if sphere is not None:
            contact.n_O = state.R_PO.T @ surface.n_P
        elif contact.n_O_pair is not None:
            contact.n_O = contact.n_O_pair
        else:  # no update has measured its gap yet
            contact.n_O = state.R_PO.T @ self.model.link_gaps([contact.link])[0].n_P
        contact.T_O = gm.tangent_basis(contact.n_O, T_old)
        # ξ and the friction are coordinates in the chart: both their values and their rows
        # of P go into the new one (left in the old, P would describe other directions).
        chart = contact.T_O.T @ T_old
        contact.friction = chart @ contact.friction
        xi = gm.contact_position_slice(i, self.force_dim)
        force = gm.contact_force_slice(i, self.force_dim)  # [f_n, f_t (2)] with friction
        for rows in (np.arange(xi.start, xi.stop), np.arange(force.start + 1, force.stop)):
            if len(rows):
                state.P = ekf.transform(state.P, rows, chart)
        # Eq. (11) on a fingertip sphere: the point whose normal opposes the object's. A flat
        # link face has no such unique point; moving it with the estimate would let object
        # and finger point slide together, so it keeps the point found at detection.
        if sphere is not None:
            centre, radius = sphere
            contact.p_LCf = gm.sphere_finger_point(
                centre, radius, self.model.R_PL(contact.link).T @ surface.n_P)
        return True

    def drop_contacts(self, state: FilterState, t: float, contacts, tau_ext) -> list:
        """Removes contacts whose weight (25) fell below ρ₋, or whose finger is further from the
        estimated object than a new contact could be (``detection_distance``: a strong force
        keeps w above ρ₋ at any gap); returns the kinematics of the rest.

        A contact is also dropped when its finger's joints have carried no load for
        ``release_delay``: when the hand lets go, the motion model carries the estimated
        object along with the fingers (the gap stays shut), and only the torques say that
        nothing presses any more.
        """
        if not state.contacts:
            return contacts
        forces = np.array([c.force for c in state.contacts])
        normals, c_o = surface_at_pose(state, contacts)
        J = contacts.J_PCf
        gaps = cd.contact_gap(contacts.p_PCf, c_o, normals)
        d_floor, rho_minus = self.thresholds.d_floor, self.thresholds.rho_minus
        weights = cd.contact_weight(forces, gaps, d_floor)
        # A finger that carries no load has let go, whatever the state's forces say (a squeeze
        # the torques cannot see, e.g. friction that cancels in Jᵀλ, would keep it alive).
        chains = np.abs(J).sum(axis=1) > 0.0  # (n, m): the joints that move each contact
        finger_load = np.sqrt(np.einsum("km,m->k", chains, tau_ext**2))
        # Python lists: the loop below reads one entry of each per contact.
        unsupported = (finger_load < self.config.release_torque).tolist()
        gaps, weights = gaps.tolist(), weights.tolist()
        keep = []
        for i, contact in enumerate(state.contacts):
            if not unsupported[i]:
                contact.unsupported_since = None
            elif contact.unsupported_since is None:
                contact.unsupported_since = t
            # The torque's verdict must hold for a while: one noisy sample is not a release.
            released = (contact.unsupported_since is not None
                        and t - contact.unsupported_since >= self.config.release_delay)
            detached = gaps[i] > self.config.detection_distance
            weak = cd.should_remove(weights[i], rho_minus)
            if weak or released or detached:
                reason = "+".join(name for name, holds in (
                    ("weight", weak), ("released", released), ("detached", detached)) if holds)
                self.log_event(state, t, "removed", contact.link, weights[i], reason)
            else:
                keep.append(i)
        if len(keep) == len(state.contacts):
            return contacts
        dropped = [i for i in range(len(state.contacts)) if i not in keep]
        indices = np.concatenate([np.arange(6 + self.block * i, 6 + self.block * (i + 1))
                                  for i in dropped])
        state.P, state.Q_c = ekf.remove(state.P, state.Q_c, indices)
        state.contacts = [state.contacts[i] for i in keep]
        state.contacts_removed += len(dropped)
        return contacts.take(keep)

    def add_contacts(self, state: FilterState, t: float, tau_ext: np.ndarray, contacts) -> None:
        skip = frozenset(c.link for c in state.contacts) | self._unfelt
        candidates = self.model.link_object_distances(self.config.detection_distance, skip)
        if not candidates:
            return
        signal = tau_ext
        if self.config.detection_torque == "residual" and state.contacts:
            # The torque rows are loose (sigma_tau_model), so a held contact's force lags its
            # torque; judged on τ − ĥ_τ, the thumb's tip, on the distal link's body, was added
            # for the distal link's own force. So a candidate is judged on what no change of
            # the held contacts' forces explains.
            signal = cd.unexplained_torque(
                tau_ext, contacts.J_PCf,
                tm.contact_frames_P(state.R_PO, contacts)[:, :, :self.force_dim])
            if not signal.any():
                return  # the held contacts' forces can explain every torque
        _, jacobian = self.model.finger_points([d.link for d in candidates],
                                               np.array([d.p_LCf for d in candidates]))
        forces = cd.normal_force_from_torque(jacobian.reshape(len(candidates), 3, -1),
                                             np.array([d.n_P for d in candidates]), signal)
        weights = cd.contact_weight(forces, np.array([d.distance for d in candidates]),
                                    self.thresholds.d_floor)
        config = self.config
        for candidate, force, weight in zip(candidates, forces.tolist(), weights.tolist(),
                                            strict=True):
            if not cd.should_add(force, weight, self.thresholds.f_min, self.thresholds.rho_plus):
                continue
            n_O = state.R_PO.T @ candidate.n_P
            state.contacts.append(Contact(
                link=candidate.link, p_OCo=state.R_PO.T @ (candidate.p_PCo - state.p_PO),
                n_O=n_O, T_O=gm.tangent_basis(n_O), p_LCf=candidate.p_LCf, force=force,
                p_PCf=candidate.p_PCf))
            G = np.zeros((self.block, state.P.shape[0]))
            G[:2] = self.anchor_sensitivity(state, state.contacts[-1], state.P.shape[0])
            state.P, state.Q_c = ekf.augment(
                state.P, state.Q_c,
                np.diag([config.initial_sigma_contact_position**2] * 2
                        + [config.initial_sigma_force**2] * self.force_dim),
                np.diag([config.q_contact_position] * 2 + [config.q_force] * self.force_dim),
                G)
            state.contacts_added += 1
            self.log_event(state, t, "added", candidate.link, weight)

    @staticmethod
    def anchor_sensitivity(state: FilterState, contact: Contact, n: int) -> np.ndarray:
        """(2, n): the anchor's ξ as a function of the state's error (pose columns only)."""
        G = np.zeros((2, n))
        G[:, :6] = gm.anchor_sensitivity(state.R_PO, contact.p_OCo, contact.T_O)
        return G

    def log_event(self, state: FilterState, t: float, kind: str, link: int, weight: float,
                  reason: str = ""):
        event = ContactEvent(t, kind, self.model.link_names[link], float(weight), reason)
        state.recent_events = (state.recent_events + [event])[-RECENT_EVENTS:]
