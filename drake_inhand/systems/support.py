"""ObjectSupport: holds the object against gravity until the grasp has closed."""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.multibody.math import SpatialForce
from pydrake.multibody.plant import ExternallyAppliedSpatialForce
from pydrake.systems.framework import LeafSystem


def support_fraction(t: float, release_time: float, ramp_duration: float) -> float:
    """Share of the object's weight carried by the support at time t: 1, a linear fade, 0."""
    if t <= release_time:
        return 1.0
    if ramp_duration <= 0.0 or t >= release_time + ramp_duration:
        return 0.0
    return 1.0 - (t - release_time) / ramp_duration


class ObjectSupport(LeafSystem):
    """Applies ``-m g`` at the object's centre of mass, fading out after ``release_time``.

    A stand-in for the table the object stood on: it carries the weight but leaves the
    object free to be pushed, so the grasp itself decides where the object ends up.

    .. pydrake_system::
        name: ObjectSupport
        output_ports:
        - spatial_force
    """

    def __init__(self, body, mass: float, p_BoBcm_B, gravity_W, release_time: float,
                 ramp_duration: float):
        super().__init__()
        self._body_index = body.index()
        self._weight_W = mass * np.asarray(gravity_W, dtype=float)
        self._p_BoBcm_B = np.asarray(p_BoBcm_B, dtype=float)
        self._release_time = release_time
        self._ramp_duration = ramp_duration
        self.DeclareAbstractOutputPort(
            "spatial_force",
            lambda: AbstractValue.Make([ExternallyAppliedSpatialForce()]),
            self._calc_force,
        )

    def _calc_force(self, context, output):
        force = ExternallyAppliedSpatialForce()
        force.body_index = self._body_index
        force.p_BoBq_B = self._p_BoBcm_B
        share = support_fraction(context.get_time(), self._release_time, self._ramp_duration)
        force.F_Bq_W = SpatialForce(np.zeros(3), -share * self._weight_W)
        output.set_value([force])
