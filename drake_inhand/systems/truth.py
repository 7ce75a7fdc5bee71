"""GroundTruthSampler: the simulator's true object pose and contact links, sampled."""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.multibody.plant import ContactResults
from pydrake.systems.framework import LeafSystem

# A link touches the object when its contact carries more than this (N).
MIN_CONTACT_FORCE = 1e-6


def contact_links(contact_results: ContactResults, object_body_index, link_indices,
                  geometry_bodies: dict, min_force: float = MIN_CONTACT_FORCE) -> np.ndarray:
    """(L,) bool: which of the hand links ``link_indices`` push on the object.

    A link counts when a point pair or a hydroelastic contact surface between it and the
    object carries more than ``min_force`` newtons (docs/design.md, 'How runs are scored':
    a link is in contact when its contact force is not zero). ``geometry_bodies`` maps the
    collision geometries of the object and the links to their bodies' indices: a contact
    surface names geometries, not bodies.
    """
    touching = np.zeros(len(link_indices), dtype=bool)
    position = {index: i for i, index in enumerate(link_indices)}

    def mark(a, b):
        other = b if a == object_body_index else a if b == object_body_index else None
        if other in position:
            touching[position[other]] = True

    for k in range(contact_results.num_point_pair_contacts()):
        info = contact_results.point_pair_contact_info(k)
        if np.linalg.norm(info.contact_force()) > min_force:
            mark(info.bodyA_index(), info.bodyB_index())
    for k in range(contact_results.num_hydroelastic_contacts()):
        info = contact_results.hydroelastic_contact_info(k)
        if np.linalg.norm(info.F_Ac_W().translational()) > min_force:
            surface = info.contact_surface()
            mark(geometry_bodies.get(surface.id_M()), geometry_bodies.get(surface.id_N()))
    return touching


class GroundTruthSampler(LeafSystem):
    """Samples the true ``X_PO`` and contact links at the sensor's instants.

    Sampling in a discrete update, like the JointSensorModel, pairs each truth sample with the
    measurement taken from the same plant state.

    .. pydrake_system::
        name: GroundTruthSampler
        input_ports:
        - body_poses
        - contact_results
        output_ports:
        - X_PO
        - X_PO_flat
        - in_contact
    """

    def __init__(self, plant, palm_body, object_body, link_bodies, rate_hz: float):
        super().__init__()
        self._palm_index = palm_body.index()
        self._object_index = object_body.index()
        self._link_indices = [body.index() for body in link_bodies]
        self._geometry_bodies = {geometry: body.index() for body in [object_body, *link_bodies]
                                 for geometry in plant.GetCollisionGeometriesForBody(body)}
        self._poses_port = self.DeclareAbstractInputPort(
            "body_poses", AbstractValue.Make([RigidTransform()]))
        self._contacts_port = self.DeclareAbstractInputPort(
            "contact_results", AbstractValue.Make(ContactResults()))
        num_links = len(link_bodies)
        self._pose_state = self.DeclareDiscreteState(16)
        self._contact_state = self.DeclareDiscreteState(num_links)
        self.DeclarePeriodicDiscreteUpdateEvent(1.0 / rate_hz, 0.0, self._sample)
        self.DeclareAbstractOutputPort(
            "X_PO", lambda: AbstractValue.Make(RigidTransform()), self._calc_pose)
        self.DeclareStateOutputPort("X_PO_flat", self._pose_state)
        self.DeclareStateOutputPort("in_contact", self._contact_state)
        self.DeclareInitializationDiscreteUpdateEvent(self._sample)

    def _sample(self, context, discrete_state):
        poses = self._poses_port.Eval(context)
        X_PO = poses[int(self._palm_index)].inverse() @ poses[int(self._object_index)]
        discrete_state.set_value(self._pose_state, X_PO.GetAsMatrix4().ravel())
        touching = contact_links(self._contacts_port.Eval(context), self._object_index,
                                 self._link_indices, self._geometry_bodies)
        discrete_state.set_value(self._contact_state, touching.astype(float))

    def _calc_pose(self, context, output):
        matrix = context.get_discrete_state(self._pose_state).get_value().reshape(4, 4)
        output.set_value(RigidTransform(matrix))

