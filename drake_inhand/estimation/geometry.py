"""What the filter asks of a model of hand and object, and the answers' types.

The filter never builds geometry: it is handed a model (``model.estimator_model.
EstimatorModel`` implements this protocol) set to the measured joint angles and the estimated
object pose, and asks it for finger points, Jacobians, gravity torques and signed distances.
Everything is in the palm frame P unless a name says otherwise.
"""

from __future__ import annotations

import dataclasses as dc
from typing import Protocol

import numpy as np


@dc.dataclass(frozen=True)
class LinkObjectDistance:
    """Closest points between one hand link and the object (all in P unless named)."""

    link: int  # index into the model's link_names
    distance: float  # m, negative when penetrating
    p_PCf: np.ndarray  # (3,) witness point on the link
    p_LCf: np.ndarray  # (3,) the same point in the link's body frame L
    p_PCo: np.ndarray  # (3,) witness point on the object
    n_P: np.ndarray  # (3,) outward unit normal of the object at the contact


@dc.dataclass(frozen=True)
class SurfacePoint:
    """The nearest point N of the object's surface to a query point, in P."""

    p_PN: np.ndarray  # (3,)
    n_P: np.ndarray  # (3,) outward unit normal (signed-distance gradient)
    distance: float  # m, signed distance of the query point


class GraspGeometry(Protocol):
    """The hand/object model the filter steps with."""

    joint_names: list[str]
    link_names: list[str]
    # Per link: does a contact there load a joint (False for links welded to the palm).
    link_is_felt: list[bool]
    joint_damping: np.ndarray  # (m,) N·m·s/rad
    # What the model lets each joint do, for the plausibility check of readings
    # (``EstimatorConfig.max_velocity_multiple``, ``max_torque_multiple``); inf: no limit.
    joint_velocity_limits: np.ndarray  # (m,) rad/s, the joint's speed limit
    joint_effort_limits: np.ndarray  # (m,) N·m, its actuators' effort limit
    # Links whose only collision shape is a sphere: centre in L and radius (m).
    link_spheres: dict[int, tuple[np.ndarray, float]]
    # Links whose only collision shape is a box: the box's axes in L (columns).
    link_boxes: dict[int, np.ndarray]
    object_faces_flat: bool  # every object face is flat (the object is made of boxes)
    object_face_normals: np.ndarray  # (F, 3) the outward face normals in O

    @property
    def num_joints(self) -> int: ...

    def set_configuration(self, q: np.ndarray, X_PO=None) -> None:
        """Joint angles q (m,) in model joint order and, if given, the object pose X_PO."""

    def place_object(self, R_PO: np.ndarray, p_PO: np.ndarray) -> None:
        """The object pose alone, as R_PO (3, 3) and p_PO (3,)."""

    def R_PL(self, link: int) -> np.ndarray:
        """(3, 3) the link frame L's orientation in P."""

    def angular_jacobian(self, link: int) -> np.ndarray:
        """(3, m) the link's angular velocity Jacobian in P."""

    def finger_points(self, links: list[int], p_LC: np.ndarray
                      ) -> tuple[np.ndarray, np.ndarray]:
        """Points (n, 3) in P and stacked translational Jacobians (3n, m) of link points."""

    def gravity_torques(self) -> np.ndarray:
        """τ_g (m,) (Drake's sign: the right-hand side of the dynamics)."""

    def link_object_distances(self, max_distance: float, skip=frozenset()
                              ) -> list[LinkObjectDistance]:
        """Per link not in ``skip``, its closest approach within ``max_distance`` (m)."""

    def link_gaps(self, links) -> list[SurfacePoint]:
        """Per link, the nearest object surface point, its normal and the signed distance."""

    def link_gap_arrays(self, links) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``link_gaps`` as arrays: distances (k,), points (k, 3), normals (k, 3)."""

    def nearest_surface_point(self, p_PQ: np.ndarray, threshold: float = 0.05
                              ) -> SurfacePoint | None:
        """The object's surface point nearest to Q within ``threshold`` (m), or None."""
