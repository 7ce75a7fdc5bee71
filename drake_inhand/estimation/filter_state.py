"""The in-hand filter's state: the object pose, its contacts and the error-state covariance.

A ``FilterState`` is plain data that ``filter_step.InHandFilter.step`` updates in place; the
LeafSystem keeps one as its abstract state. Error-state layout: ``grasp_models``
(docs/design.md, 'Notation and state').
"""

from __future__ import annotations

import dataclasses as dc

import numpy as np
from pydrake.math import RigidTransform, RotationMatrix

from drake_inhand.estimation.estimator_config import EstimatorConfig

# Events kept in the state; older ones are only counted (the state must not grow).
RECENT_EVENTS = 32


@dc.dataclass
class Contact:
    """One estimated contact between a hand link and the object."""

    link: int  # index into the model's link_names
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
    P: np.ndarray  # (6 + bn, 6 + bn) error-state covariance, b = 2 + force_dim per contact
    Q_c: np.ndarray  # same shape: process noise density (per second)
    contacts: list[Contact] = dc.field(default_factory=list)
    q_prev: np.ndarray | None = None  # measured q of the last accepted step
    # Links (n,), finger points (n, 3) and Jacobians (3n, m) of the last step's contacts at
    # q_prev: the next prediction needs exactly these.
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
    # Why the last rejected sample was rejected, with its stamp ("" before the first).
    last_rejection: str = ""

    def __deepcopy__(self, memo) -> FilterState:
        # Drake clones the abstract state at every update, and copy.deepcopy of this tree
        # would cost more than the filter step. Arrays the filter replaces (never writes
        # into) are shared; P and Q_c, which the slip handling writes into, and the
        # containers are copied.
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


def initial_state(X_PO: RigidTransform, P_pose: np.ndarray, config: EstimatorConfig
                  ) -> FilterState:
    """The state before the first step: the object at X_PO with the 6x6 pose covariance
    P_pose ([δp, δθ], m² and rad²), no contacts, the process noise of ``config``."""
    Q_c = np.diag([config.q_translation] * 3 + [config.q_rotation] * 3)
    return FilterState(R_PO=X_PO.rotation().matrix().copy(), p_PO=X_PO.translation().copy(),
                       P=np.array(P_pose, dtype=float), Q_c=Q_c)
