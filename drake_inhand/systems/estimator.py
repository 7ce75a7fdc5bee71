"""InHandPoseEstimator: the paper's EKF as a Drake LeafSystem, and the function that adds it
to a user's diagram from an estimation setup."""

from __future__ import annotations

import copy
import dataclasses as dc
import time

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import LeafSystem, ValueProducer

from drake_inhand.estimation.filter_state import FilterState, initial_state
from drake_inhand.estimation.filter_step import InHandFilter
from drake_inhand.estimation.grasp_models import contact_block_dim
from drake_inhand.model.estimator_model import EstimatorModel
from drake_inhand.model.setup import EstimationSetup, SetupError


@dc.dataclass(frozen=True)
class ContactEstimate:
    """An estimated contact, in the palm frame P."""

    link: str
    p_PC: np.ndarray  # (3,) contact point on the object
    p_PCf: np.ndarray  # (3,) contact point on the finger, at the measured joint angles
    n_P: np.ndarray  # (3,) outward object normal
    force: float  # N
    force_sigma: float  # N, 1σ


class StepTimer:
    """Wall time of the last ``capacity`` filter steps, kept beside the system rather than in
    its state (a wall clock is no part of the estimate): per step taken, its sample's stamp
    and its seconds. Constant memory: older steps are overwritten (a ring buffer)."""

    def __init__(self, capacity: int = 1 << 17):
        # np.full writes the pages now: memory does not grow as the buffer fills.
        self._stamps = np.full(capacity, np.nan)
        self._seconds = np.full(capacity, np.nan)
        self._count = 0

    def record(self, stamp: float, seconds: float) -> None:
        k = self._count % len(self._stamps)
        self._stamps[k], self._seconds[k] = stamp, seconds
        self._count += 1

    @property
    def count(self) -> int:
        """Steps recorded since construction (held: the last ``capacity`` of them)."""
        return self._count

    def _held(self) -> np.ndarray:
        capacity = len(self._stamps)
        first = max(0, self._count - capacity)
        return np.arange(first, self._count) % capacity

    @property
    def stamps(self) -> np.ndarray:
        """The held steps' sample stamps (s), oldest first."""
        return self._stamps[self._held()]

    @property
    def seconds(self) -> np.ndarray:
        """The held steps' wall times (s), oldest first."""
        return self._seconds[self._held()]

    def last(self) -> float:
        """The last step's wall time (s); NaN before the first."""
        return float(self._seconds[(self._count - 1) % len(self._seconds)]) if self._count \
            else float("nan")

    def at(self, stamps: np.ndarray) -> np.ndarray:
        """The wall time (s) of the last held step taken at each of ``stamps``; NaN for none."""
        held = self._held()
        last = dict(zip(self._stamps[held].tolist(), self._seconds[held].tolist(), strict=True))
        return np.array([last.get(float(t), np.nan) for t in stamps])


@dc.dataclass
class EstimatorDiagnostics:
    """How the filter is doing: the last step's NIS and the running counts."""

    time: float = float("nan")
    nis: float = 0.0
    nis_dof: int = 0
    num_contacts: int = 0
    rejected_samples: int = 0
    rejected_updates: int = 0
    # Joint position readings replaced because their velocity said they were stuck.
    replaced_readings: int = 0
    contacts_added: int = 0
    contacts_removed: int = 0
    steps: int = 0
    recent_events: list = dc.field(default_factory=list)


# Layout of the ``diagnostics_vector`` output port: the numeric fields above, in order.
DIAGNOSTICS = tuple(f.name for f in dc.fields(EstimatorDiagnostics) if f.name != "recent_events")


class _Workspace:
    """One context's scratch: a filter over a model scratch of its own, built on first use.

    The scratch holds no information from one step to the next (each step sets the model's
    joint angles and object pose before it asks anything), so a copy starts empty: Drake
    copies a context's cache entries when it clones the context, and a clone must not share
    the original's scratch.
    """

    def __init__(self, make_filter):
        self._make_filter = make_filter
        self._filter: InHandFilter | None = None

    def filter(self) -> InHandFilter:
        if self._filter is None:
            self._filter = self._make_filter()
        return self._filter

    def __deepcopy__(self, memo) -> _Workspace:
        return _Workspace(self._make_filter)


def _keep_workspace(context, value) -> None:
    """The workspace cache entry's calc: the allocated workspace is the value."""


class InHandPoseEstimator(LeafSystem):
    """Estimates X_PO, the contacts and their forces from joint q, v and τ.

    The estimator owns its model (``EstimatorModel``): the hand and the object built from the
    setup's model files, with the hand welded at the palm and the object free at the
    *estimated* pose. It never reads a simulator's true state or its SceneGraph: that
    SceneGraph knows the true object pose, which is exactly what is being estimated.

    Each period it predicts the object's motion from the fingers' (eq. 6), corrects with the
    joint position and torque models (eqs. 7–13), and drops and adds contacts (eqs. 21–25).
    A sample that is NaN, infinite, implausible (``EstimatorConfig.max_velocity_multiple``)
    or of the wrong size is rejected and counted; the estimate is kept. State: one abstract
    FilterState of variable size: the pose error (6) and per contact its surface position (2)
    and force (3 with the hard-finger model, else 1).

    Drake's system contract holds: everything that changes lives in the Context. The filter
    and its model's scratch (a diagram context, cached poses, collision filters) are a cache
    entry of each context, so two contexts of one estimator, or a context and its clone,
    never share scratch. The wall time of each step goes to ``step_timer``, beside the
    system, never into the state.

    .. pydrake_system::
        name: InHandPoseEstimator
        input_ports:
        - q
        - v
        - tau
        - sample_time (optional)
        - X_PO_init (optional)
        output_ports:
        - X_PO
        - X_PO_matrix
        - pose_covariance
        - contacts
        - in_contact
        - contact_forces
        - contact_force_sigmas
        - diagnostics
        - diagnostics_vector

    Ports (m: the number of measured joints, ``len(joint_names)``; L: the number of hand
    links that can touch, ``len(link_names)``; "abstract": a Python value, not a vector):

    ======================  ========  ==================================================  ========
    port                    size      layout                                              units
    ======================  ========  ==================================================  ========
    q                       m         joint positions in ``joint_names`` order            rad
    v                       m         joint velocities, same order                        rad/s
    tau                     m         joint torques of ``sensing.torque_kind``, same      N·m
                                      order
    sample_time             1         stamp of the sample on q, v, tau; unconnected:      s
                                      the context's time
    X_PO_init               abstract  RigidTransform read by the initialization event;    m
                                      replaces the setup's initial estimate
    X_PO                    abstract  RigidTransform, the estimated pose of O in P        m
    X_PO_matrix             16        X_PO as a 4x4 homogeneous matrix, row-major         m
    pose_covariance         36        6x6 covariance of the pose error, row-major; rows   m², rad²
                                      and columns δp (3) then δθ (3), both in P:
                                      p_PO + δp, exp(δθ) R_PO
    contacts                abstract  list[ContactEstimate], one per estimated contact    m, N
    in_contact              L         1.0 where a link has a contact, else 0.0, in        1
                                      ``link_names`` order
    contact_forces          L         normal force of each link's contact, 0 without,     N
                                      in ``link_names`` order
    contact_force_sigmas    L         its 1σ, 0 without a contact, same order             N
    diagnostics             abstract  EstimatorDiagnostics                                mixed
    diagnostics_vector      10        EstimatorDiagnostics' numbers in ``DIAGNOSTICS``    mixed
                                      order: time (s), nis, nis_dof, num_contacts, then
                                      counts
    ======================  ========  ==================================================  ========

    Parameters
    ----------
    setup : the estimation setup (hand and object models, sensing, initial estimate,
        EstimatorConfig); the estimator keeps a copy.
    X_PO_init : replaces the setup's initial estimate, to the bit (the setup's passes
        through roll-pitch-yaw).

    Raises
    ------
    SetupError : ``setup.joint_names`` does not name the hand model's joints.
    """

    def __init__(self, setup: EstimationSetup, *, X_PO_init: RigidTransform | None = None):
        super().__init__()
        self._setup = copy.deepcopy(setup)
        self._model = EstimatorModel(self._setup)
        self._config = self._setup.estimator
        m = self._model.num_joints
        self._order = joint_input_order(self._setup.joint_names, self._model.joint_names)
        # A pose given as such is taken to the bit; the setup's passes through roll-pitch-yaw.
        X_PO_init = self._setup.X_PO_init if X_PO_init is None else X_PO_init
        self._P_pose_init = np.array(self._setup.initial_estimate.covariance(), dtype=float)
        # Contact i's block of the error state: ξ (2), then its force (3 or 1).
        self._block = contact_block_dim(3 if self._config.contact_force_model == "hard_finger"
                                        else 1)
        # A filter built now compiles the kernels before the first step; it is not kept.
        self._new_filter()
        self.step_timer = StepTimer()
        self._link_names = list(self._model.link_names)
        self._link_is_felt = list(self._model.link_is_felt)
        self._q_port = self.DeclareVectorInputPort("q", m)
        self._v_port = self.DeclareVectorInputPort("v", m)
        self._tau_port = self.DeclareVectorInputPort("tau", m)
        # Optional: the time stamp of the sample on q, v, tau. Sample clocks and the filter's
        # periodic events drift apart by round-off, so the stamp says which sample this is.
        self._sample_time_port = self.DeclareVectorInputPort("sample_time", 1)
        self._X_PO_init_port = self.DeclareAbstractInputPort(
            "X_PO_init", AbstractValue.Make(RigidTransform()))
        self._state_index = self.DeclareAbstractState(AbstractValue.Make(
            initial_state(X_PO_init, self._P_pose_init, self._config)))
        self._workspace_entry = self.DeclareCacheEntry(
            description="filter workspace",
            value_producer=ValueProducer(
                allocate=lambda: AbstractValue.Make(_Workspace(self._new_filter)),
                calc=_keep_workspace),
            prerequisites_of_calc={self.nothing_ticket()})
        self.DeclareInitializationUnrestrictedUpdateEvent(self._initialize)
        self.DeclarePeriodicUnrestrictedUpdateEvent(self._config.period, 0.0, self._step)
        self._pose_port = self.DeclareAbstractOutputPort(
            "X_PO", lambda: AbstractValue.Make(RigidTransform()), self._calc_pose)
        self._pose_matrix_port = self.DeclareVectorOutputPort(
            "X_PO_matrix", 16, self._calc_pose_matrix)
        self._covariance_port = self.DeclareVectorOutputPort(
            "pose_covariance", 36, self._calc_covariance)
        self._contacts_port = self.DeclareAbstractOutputPort(
            "contacts", lambda: AbstractValue.Make([]), self._calc_contacts)
        links = len(self._link_names)
        self._in_contact_port = self.DeclareVectorOutputPort(
            "in_contact", links, self._calc_in_contact)
        self._forces_port = self.DeclareVectorOutputPort(
            "contact_forces", links, self._calc_contact_forces)
        self._force_sigmas_port = self.DeclareVectorOutputPort(
            "contact_force_sigmas", links, self._calc_contact_force_sigmas)
        self._diagnostics_port = self.DeclareAbstractOutputPort(
            "diagnostics", lambda: AbstractValue.Make(EstimatorDiagnostics()),
            self._calc_diagnostics)
        self._diagnostics_vector_port = self.DeclareVectorOutputPort(
            "diagnostics_vector", len(DIAGNOSTICS), self._calc_diagnostics_vector)

    def _new_filter(self) -> InHandFilter:
        """A filter over a model scratch of its own (one per context)."""
        sensing = self._setup.sensing
        return InHandFilter(self._model.with_own_scratch(), self._config, sensing.sigma_q,
                            sensing.sigma_v, sensing.sigma_tau, sensing.torque_kind)

    @property
    def setup(self) -> EstimationSetup:
        """The setup the estimator was built from (a copy: changing it changes nothing)."""
        return copy.deepcopy(self._setup)

    @property
    def model(self) -> EstimatorModel:
        """The estimator's model of hand and object, to describe them (links, shapes); the
        steps query each context's own scratch of it, never this one."""
        return self._model

    @property
    def joint_names(self) -> list[str]:
        """The joints of the q, v and tau inputs, in their order."""
        return list(self._setup.joint_names or self._model.joint_names)

    @property
    def link_names(self) -> list[str]:
        """The hand links that can touch, in the order of the per-link outputs."""
        return list(self._link_names)

    @property
    def link_is_felt(self) -> list[bool]:
        """Per link: does a contact there load a joint (False for links welded to the palm)."""
        return list(self._link_is_felt)

    # -- ports ----------------------------------------------------------------------------
    def get_q_input_port(self):
        return self._q_port

    def get_v_input_port(self):
        return self._v_port

    def get_tau_input_port(self):
        return self._tau_port

    def get_sample_time_input_port(self):
        return self._sample_time_port

    def get_X_PO_init_input_port(self):
        return self._X_PO_init_port

    def get_estimated_pose_output_port(self):
        return self._pose_port

    def get_X_PO_matrix_output_port(self):
        return self._pose_matrix_port

    def get_pose_covariance_output_port(self):
        return self._covariance_port

    def get_contacts_output_port(self):
        return self._contacts_port

    def get_in_contact_output_port(self):
        return self._in_contact_port

    def get_contact_forces_output_port(self):
        return self._forces_port

    def get_contact_force_sigmas_output_port(self):
        return self._force_sigmas_port

    def get_diagnostics_output_port(self):
        return self._diagnostics_port

    def get_diagnostics_vector_output_port(self):
        return self._diagnostics_vector_port

    def context_filter(self, context) -> InHandFilter:
        """The filter that steps ``context``: the context's own, over its own scratch of the
        model (for inspection, e.g. its model's ``distance_fallbacks``)."""
        return self._workspace_entry.Eval(context).filter()

    # -- state, in the style of Drake's GaussianStateObserver ----------------------------
    def filter_state(self, context) -> FilterState:
        """The whole filter state in ``context`` (the estimator's own), to read, not write."""
        return context.get_abstract_state(self._state_index).get_value()

    def SetStateEstimateAndCovariance(self, context, X_PO: RigidTransform, P: np.ndarray):
        """Restarts the filter at X_PO with the 6x6 pose covariance P (no contacts)."""
        state = initial_state(X_PO, P, self._config)
        context.get_mutable_abstract_state(self._state_index).set_value(state)

    def GetStateEstimate(self, context) -> RigidTransform:
        return self.filter_state(context).X_PO

    def GetStateCovariance(self, context) -> np.ndarray:
        """The full error-state covariance (6 + 3n square)."""
        return self.filter_state(context).P.copy()

    # -- events -------------------------------------------------------------------------
    def _initialize(self, context, state):
        if self._X_PO_init_port.HasValue(context):
            fresh = initial_state(self._X_PO_init_port.Eval(context), self._P_pose_init,
                                  self._config)
            state.get_mutable_abstract_state(self._state_index).set_value(fresh)

    def _step(self, context, state):
        # The context's own filter (built at its first step, outside the step's timing).
        filter_ = self.context_filter(context)
        start = time.perf_counter()
        # Drake hands the update a deep copy of the context's state: mutate it in place.
        filter_state = state.get_mutable_abstract_state(self._state_index).get_mutable_value()
        t = (self._sample_time_port.Eval(context)[0] if self._sample_time_port.HasValue(context)
             else context.get_time())
        q, v, tau = (self._q_port.Eval(context), self._v_port.Eval(context),
                     self._tau_port.Eval(context))
        if self._order is not None:
            q, v, tau = q[self._order], v[self._order], tau[self._order]
        steps = filter_state.steps
        filter_.step(filter_state, t, q, v, tau)
        if filter_state.steps != steps:
            self.step_timer.record(float(t), time.perf_counter() - start)

    # -- outputs ------------------------------------------------------------------------
    def _calc_pose(self, context, output):
        output.set_value(self.filter_state(context).X_PO)

    def _calc_pose_matrix(self, context, output):
        output.SetFromVector(self.filter_state(context).X_PO.GetAsMatrix4().ravel())

    def _calc_covariance(self, context, output):
        output.SetFromVector(self.filter_state(context).P[:6, :6].ravel())

    def _calc_contacts(self, context, output):
        state = self.filter_state(context)
        estimates = []
        for i, contact in enumerate(state.contacts):
            estimates.append(ContactEstimate(
                link=self._link_names[contact.link],
                p_PC=state.R_PO @ contact.p_OCo + state.p_PO, p_PCf=contact.p_PCf.copy(),
                n_P=state.R_PO @ contact.n_O,
                force=contact.force, force_sigma=self._force_sigma(state, i)))
        output.set_value(estimates)

    def _calc_in_contact(self, context, output):
        touching = np.zeros(len(self._link_names))
        for contact in self.filter_state(context).contacts:
            touching[contact.link] = 1.0
        output.SetFromVector(touching)

    def _per_link_forces(self, context, sigmas: bool) -> np.ndarray:
        state = self.filter_state(context)
        values = np.zeros(len(self._link_names))
        for i, contact in enumerate(state.contacts):
            values[contact.link] = self._force_sigma(state, i) if sigmas else contact.force
        return values

    def _force_sigma(self, state: FilterState, i: int) -> float:
        # Contact i's block is [ξ (2), normal force, friction…] after the pose's 6.
        index = 6 + self._block * i + 2
        return float(np.sqrt(state.P[index, index]))

    def _calc_contact_forces(self, context, output):
        """Per link, the normal force (N) of its contact; 0 without one."""
        output.SetFromVector(self._per_link_forces(context, sigmas=False))

    def _calc_contact_force_sigmas(self, context, output):
        """Per link, the 1σ of its contact's normal force (N); 0 without one."""
        output.SetFromVector(self._per_link_forces(context, sigmas=True))

    def _calc_diagnostics(self, context, output):
        state = self.filter_state(context)
        output.set_value(EstimatorDiagnostics(
            **{name: getattr(state, name) for name in DIAGNOSTICS},
            recent_events=list(state.recent_events)))

    def _calc_diagnostics_vector(self, context, output):
        state = self.filter_state(context)
        output.SetFromVector([getattr(state, name) for name in DIAGNOSTICS])


def joint_input_order(joint_names: list[str], model_joints: list[str],
                      where: str = "setup") -> np.ndarray | None:
    """Indices that put inputs ordered as ``joint_names`` into model joint order; None when
    the orders agree (or ``joint_names`` is empty: the model's order). SetupError naming
    ``where`` and the field when ``joint_names`` is not the model's joints."""
    if not joint_names or list(joint_names) == list(model_joints):
        return None
    missing = [name for name in model_joints if name not in joint_names]
    unknown = [name for name in joint_names if name not in model_joints]
    if missing or unknown:
        raise SetupError(f"{where}: field 'joint_names' does not match the hand model: missing "
                         f"{missing}, unknown {unknown}; the model's joints are {model_joints}")
    return np.array([joint_names.index(name) for name in model_joints])


def add_inhand_pose_estimator(builder, setup: EstimationSetup, *, q=None, v=None, tau=None,
                              sample_time=None, X_PO_init: RigidTransform | None = None,
                              name: str = "estimator") -> InHandPoseEstimator:
    """Adds the estimator of ``setup`` to ``builder`` (a DiagramBuilder) and connects the
    given output ports to its inputs: ``q``, ``v`` and ``tau`` (each m-vectors in the order of
    ``setup.joint_names``) and, optionally, ``sample_time`` (the samples' stamp, s). A port
    left None stays unconnected, to be connected or exported by the caller. ``X_PO_init``
    replaces the setup's initial estimate."""
    estimator = builder.AddNamedSystem(name, InHandPoseEstimator(setup, X_PO_init=X_PO_init))
    for port_name, port in (("q", q), ("v", v), ("tau", tau), ("sample_time", sample_time)):
        if port is not None:
            builder.Connect(port, estimator.GetInputPort(port_name))
    return estimator
