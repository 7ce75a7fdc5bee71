"""One step of the in-hand EKF: screen the sample, predict, update, manage the contacts.

``InHandFilter.step`` runs the phases in order on a plain ``FilterState`` (``filter_state``),
each a method of its own: ``screen``, ``predict``, ``external_torque``, ``kinematics``,
``handle_slip``, ``update`` (``measurement`` and ``apply_correction``), ``drop_contacts`` and
``add_contacts``. The measurement's rows are ``measurement``'s, the contacts' bookkeeping
``contact_management``'s, and the arithmetic that runs in numpy or compiled is the backend's
(``backends``), chosen once when the filter is built. The geometry comes from a model of hand
and object (``estimation.geometry.GraspGeometry``); the LeafSystem only unpacks its context.

Prediction uses the joints' displacement over the step, fusing the measured ``Δq`` with the
trapezoid of the measured velocities (the paper's ``q̇ Δt``) by their noise. The phases:
docs/design.md, 'The filter step'.
"""

from __future__ import annotations

import numpy as np
from threadpoolctl import ThreadpoolController

from drake_inhand.estimation import ekf
from drake_inhand.estimation import grasp_models as gm
from drake_inhand.estimation import torque_models as tm
from drake_inhand.estimation.backends import FilterBackend, choose_backend
from drake_inhand.estimation.contact_management import ContactManager
from drake_inhand.estimation.estimator_config import EstimatorConfig
from drake_inhand.estimation.filter_state import FilterState
from drake_inhand.estimation.geometry import GraspGeometry
from drake_inhand.estimation.joint_readings import fused_joint_displacement, screen_readings
from drake_inhand.estimation.measurement import MeasurementModel

# A step up to this many times the period, or the last step if the source is slower than the
# period, is an ordinary step (a dropped sample makes one twice as long); a longer one spans
# lost samples: the reading screen does not judge it, and it is time unseen.
EXPECTED_STEP_FACTOR = 1.5


def plausible_bounds(limits, multiple: float) -> np.ndarray:
    """The largest plausible |reading| per joint: ``multiple`` times each of ``limits`` (m,);
    inf where nothing is checked (the multiple 0 or inf, or the joint's limit not positive
    and finite)."""
    limits = np.asarray(limits, dtype=float)
    if not 0 < multiple < np.inf:
        return np.full(limits.shape, np.inf)
    checked = np.isfinite(limits) & (limits > 0)
    return np.where(checked, multiple * np.where(checked, limits, 0.0), np.inf)


class InHandFilter:
    """The estimator's step function over a FilterState (mutated in place by ``step``).

    Parameters
    ----------
    model : the hand and object model the filter queries (set to each step's q and pose).
    config : the filter's settings; the backend is chosen from them once, here.
    sigma_q, sigma_v, sigma_tau : the sensor noise of q (rad), v (rad/s) and τ (N·m).
    torque_kind : "external" or "actuator", unless ``config.torque_input.kind`` says.
    """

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
        model_error_scale = max(1.0, config.model_error_period / config.period)
        r_q = sigma_q**2 + model_error_scale * config.sigma_q_model**2
        r_tau = sigma_tau**2 + model_error_scale * config.sigma_tau_model**2
        self.Q_free = np.diag([config.q_translation_without_contact] * 3
                              + [config.q_rotation_without_contact] * 3)
        # BLAS threads slow the filter's small products down many times over on a machine
        # with few cores (threads woken for microseconds of work): its steps run on one
        # thread, set through the libraries' own setters (threadpoolctl's limit() context
        # costs more than the setting).
        self._blas = [lib for lib in ThreadpoolController().lib_controllers
                      if lib.user_api == "blas"]
        self._backend = choose_backend(config)
        self._velocity_bounds = plausible_bounds(model.joint_velocity_limits,
                                                 config.max_velocity_multiple)
        self._torque_bounds = plausible_bounds(model.joint_effort_limits,
                                               config.max_torque_multiple)
        # Per value of a sample (q, v, τ stacked), the bound its magnitude must stay below,
        # so that ``sample_problem`` judges a sample with one test: inf for q (finite values
        # only), just above the plausible |v| and |τ| (a reading at its bound passes).
        self._screen_bounds = np.nextafter(np.concatenate((
            np.full(model.num_joints, np.inf), self._velocity_bounds, self._torque_bounds)),
            np.inf)
        self.measurement_model = MeasurementModel(model, config, r_q, r_tau,
                                                  model_error_scale, self.force_dim)
        self.contact_manager = ContactManager(model, config, self.force_dim)

    @property
    def backend(self) -> FilterBackend:
        """The arithmetic the steps run on (``backend.name``: "numpy" or "compiled")."""
        return self._backend

    # -- inputs -------------------------------------------------------------------------
    def sample_problem(self, q, v, tau) -> str:
        """Why a sample cannot be used ('' if it can): a shape other than (m,), a value that
        is not finite, or a joint's |v| or |τ| beyond its plausible bound (``reading_bounds``);
        the reason names the joint and its value."""
        m = self.model.num_joints
        for name, value in (("q", q), ("v", v), ("tau", tau)):
            if value is None or np.shape(value) != (m,):
                return f"{name} has shape {np.shape(value)}, expected ({m},)"
        # One comparison for the usual case: NaN and inf are never below a bound, and q's
        # bounds are inf (finite values only).
        if (np.abs(np.concatenate((q, v, tau))) < self._screen_bounds).all():
            return ""
        for name, value in (("q", q), ("v", v), ("tau", tau)):
            if not np.all(np.isfinite(value)):
                return f"{name} is not finite"
        for name, value, bounds, unit, multiple, limit, limits in (
                ("v", v, self._velocity_bounds, "rad/s", self.config.max_velocity_multiple,
                 "velocity", self.model.joint_velocity_limits),
                ("tau", tau, self._torque_bounds, "N·m", self.config.max_torque_multiple,
                 "effort", self.model.joint_effort_limits)):
            beyond = np.flatnonzero(np.abs(np.asarray(value, dtype=float)) > bounds)
            if beyond.size:
                j = beyond[0]
                return (f"{name}[{j}] ({self.model.joint_names[j]}) is {value[j]:.6g} {unit}, "
                        f"beyond {multiple:g} × the model's {limit} limit of "
                        f"{limits[j]:g} {unit}")
        return ""

    @property
    def reading_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """The largest plausible |v| (rad/s) and |τ| (N·m) of each joint, (m,) each: the
        config's multiples of the model's velocity and effort limits (``plausible_bounds``);
        inf where nothing is checked. A reading beyond its bound rejects its sample."""
        return self._velocity_bounds.copy(), self._torque_bounds.copy()

    def external_torque(self, v, tau) -> np.ndarray:
        """τ_ext from the input torque; needs the model at the measured q."""
        if self.torque_kind == "external":
            return np.asarray(tau, dtype=float)
        settings = self.config.torque_input
        tau_g = self.model.gravity_torques() if settings.compensate_gravity else 0.0 * v
        damping = self.model.joint_damping if settings.compensate_damping else 0.0 * v
        return tm.external_torque_from_actuator(tau, tau_g, v, damping, settings.sign)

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

    @staticmethod
    def reject(state: FilterState, reason: str) -> None:
        """Counts a sample the filter cannot use; the estimate is kept as it is."""
        state.rejected_samples += 1
        state.last_rejection = reason

    def _step(self, state: FilterState, t: float, q, v, tau) -> None:
        last = state.t_last_sample
        if last is not None and t <= last:
            if t < last or not np.isfinite(t):
                self.reject(state, f"its stamp {t} s is before the last sample's ({last} s)")
            return
        if not np.isfinite(t):
            self.reject(state, f"its stamp is {t}")
            return
        state.t_last_sample = t
        problem = self.sample_problem(q, v, tau)
        if problem:
            self.reject(state, f"t = {t:.6g} s: {problem}")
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

    def predict(self, state: FilterState, q: np.ndarray, v: np.ndarray, dt: float) -> None:
        """The pose moved with the fingers over the step (eqs. 6, 14), P grown by Q dt."""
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
            displacement = fused_joint_displacement(state.q_prev, q, state.v_prev, v, dt,
                                                    self.sigma_q, self.sigma_v)
            state.R_PO, state.p_PO = self._backend.predict_pose(
                state.R_PO, state.p_PO, positions, J, displacement,
                self.config.rotation_damping_length)
        # A step much longer than the last (samples lost) is time unseen: a finger may have
        # touched and moved the object in it, as between steps with contacts.
        unseen = dt > self.longest_expected_step(state)
        if state.contacts or unseen:
            state.P = ekf.predict_covariance(state.P, state.Q_c * dt)
        else:
            # Nothing touches the object: it rests where it is in P (the motion model has it
            # move with the palm), and only the small free-object noise applies.
            state.P = ekf.predict_covariance(state.P, self.Q_free * dt)

    def handle_slip(self, state: FilterState, contacts: gm.ContactArrays) -> bool:
        """``ContactManager.handle_slip``: True if a contact was re-anchored."""
        return self.contact_manager.handle_slip(state, contacts)

    def update(self, state: FilterState, tau_ext: np.ndarray, contacts: gm.ContactArrays
               ) -> None:
        """The EKF update (7)–(13) on the contacts, gated; rejections are counted."""
        if not state.contacts:
            return
        # Only joints that move a contact carry information about the state.
        joints = np.flatnonzero(np.any(contacts.J_stacked != 0.0, axis=0))
        innovation, H, R = self.measurement(state, tau_ext, contacts, joints)
        gate = self.measurement_model.gate(len(innovation))
        result = self._backend.update(state.P, innovation, H, R, gate)
        state.nis, state.nis_dof = result.nis, result.dof
        if not result.accepted and result.reason == "gate" and \
                state.consecutive_rejections + 1 >= self.config.max_consecutive_rejections:
            # The model, not one sample, disagrees: a filter that gates forever has stopped
            # estimating. Take the measurement with R scaled until it passes the gate.
            result = self._backend.update(state.P, innovation, H, R * (result.nis / gate), None)
        if not result.accepted:
            state.rejected_updates += 1
            state.consecutive_rejections += 1
            return
        state.consecutive_rejections = 0
        state.P = result.P
        self.apply_correction(state, result.delta, contacts)

    def measurement(self, state: FilterState, tau_ext: np.ndarray, contacts: gm.ContactArrays,
                    joints: np.ndarray):
        """ν, H and R of the update: the contact positions (9) stacked on the torques of the
        joints ``joints`` (12)–(13), then the box links' level edges (``edge_alignment``),
        built by the backend."""
        return self._backend.measurement(self.measurement_model, state, tau_ext, contacts,
                                         joints, self.measurement_model.sphere_mask(state))

    def apply_correction(self, state: FilterState, delta: np.ndarray,
                         contacts: gm.ContactArrays) -> None:
        """The update's correction δy of the pose and the contacts (re-anchoring those that
        moved out of their charts)."""
        state.p_PO = state.p_PO + delta[:3]
        state.R_PO = self._backend.rotate(state.R_PO, delta[3:6])
        # Re-anchoring queries the object's surface at its corrected pose.
        self.model.place_object(state.R_PO, state.p_PO)
        blocks = delta[6:].reshape(len(state.contacts), self.block)
        self.contact_manager.correct(state, blocks, contacts, self._backend)

    def drop_contacts(self, state: FilterState, t: float, contacts: gm.ContactArrays,
                      tau_ext: np.ndarray) -> gm.ContactArrays:
        """``ContactManager.drop``: the kinematics of the contacts kept."""
        return self.contact_manager.drop(state, t, contacts, tau_ext)

    def add_contacts(self, state: FilterState, t: float, tau_ext: np.ndarray,
                     contacts: gm.ContactArrays) -> None:
        """``ContactManager.add``."""
        self.contact_manager.add(state, t, tau_ext, contacts)
