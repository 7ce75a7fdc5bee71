"""EstimateVisualizer: what the estimator believes, drawn in Drake's Meshcat.

Layers, each its own path under ``/drake/estimate`` (so each has its own toggle in the
Meshcat controls):

- ``object``: the estimated object, translucent blue (the simulator's scene, or a log's
  truth, draws the true object opaque under ``/drake/scene``);
- ``contacts/<link>``: per link, the contact point on the object (blue), the finger point
  (orange) and a green arrow along the object's normal, 4 mm per newton, for the force the
  object puts on the finger; hidden while the link has no contact;
- ``uncertainty``: the 3σ ellipsoid of the object's position (translucent violet).

Sliders show the time, the number of contacts and, with truth, the current errors (live
only; a recording has its own timeline). Frames: P palm, W world (``X_WP`` places the palm).
"""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import Cylinder, Meshcat, Rgba, Sphere
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.framework import LeafSystem

from drake_inhand.estimation import metrics

ROOT = "estimate"
OBJECT_COLOUR = Rgba(0.15, 0.45, 0.95, 0.45)
OBJECT_POINT_COLOUR = Rgba(0.15, 0.45, 0.95, 1.0)
FINGER_POINT_COLOUR = Rgba(1.0, 0.55, 0.0, 1.0)
FORCE_COLOUR = Rgba(0.1, 0.75, 0.2, 1.0)
ELLIPSOID_COLOUR = Rgba(0.75, 0.2, 0.85, 0.3)
# Arrow length per newton of force (m/N), and the longest arrow drawn (m).
FORCE_SCALE = 0.004
MAX_ARROW = 0.06
SIGMAS = 3.0
SLIDERS = ("time [s]", "contacts", "position error [mm]", "orientation error [deg]")


def uncertainty_ellipsoid(P_position: np.ndarray, sigmas: float = SIGMAS):
    """(R, semi_axes): the ``sigmas``-σ ellipsoid of a 3x3 position covariance, as a proper
    rotation whose columns are the principal axes and the half-lengths along them (m)."""
    values, vectors = np.linalg.eigh(0.5 * (P_position + P_position.T))
    if np.linalg.det(vectors) < 0:
        vectors[:, 0] = -vectors[:, 0]
    return vectors, sigmas * np.sqrt(np.maximum(values, 0.0))


def _frame_along(origin: np.ndarray, direction: np.ndarray) -> RigidTransform:
    """A frame at ``origin`` whose z axis is ``direction`` (unit)."""
    z = direction / np.linalg.norm(direction)
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    return RigidTransform(RotationMatrix(np.column_stack([x, np.cross(z, x), z])), origin)


class EstimateVisualizer(LeafSystem):
    """Draws the estimate (pose, contacts, forces, 3σ) at each publish period.

    Parameters
    ----------
    meshcat : the Meshcat to draw in. object_shapes : [(shape, X_OG)] of the object.
    link_names : the estimator's links. X_WP : the palm's pose in the world.
    publish_period : s. symmetry_axis_O : for the error slider of a symmetric object.
    with_truth : declares the optional ``X_PO_true`` input (16, row-major 4x4).
    """

    def __init__(self, meshcat: Meshcat, object_shapes, link_names, X_WP: RigidTransform,
                 publish_period: float, symmetry_axis_O=None, with_truth: bool = False):
        super().__init__()
        self._meshcat, self._X_WP = meshcat, X_WP
        self._links = list(link_names)
        self._axis = symmetry_axis_O
        self._X_PO_port = self.DeclareVectorInputPort("X_PO_matrix", 16)
        self._covariance_port = self.DeclareVectorInputPort("pose_covariance", 36)
        self._contacts_port = self.DeclareAbstractInputPort("contacts", AbstractValue.Make([]))
        self._truth_port = (self.DeclareVectorInputPort("X_PO_true", 16) if with_truth
                            else None)
        self.DeclarePeriodicPublishEvent(publish_period, 0.0, self._publish)
        self.DeclareForcedPublishEvent(self._publish)
        for i, (shape, X_OG) in enumerate(object_shapes):
            meshcat.SetObject(f"{ROOT}/object/{i}", shape, OBJECT_COLOUR)
            meshcat.SetTransform(f"{ROOT}/object/{i}", X_OG)
        for link in self._links:
            path = f"{ROOT}/contacts/{link}"
            meshcat.SetObject(f"{path}/object_point", Sphere(0.003), OBJECT_POINT_COLOUR)
            meshcat.SetObject(f"{path}/finger_point", Sphere(0.003), FINGER_POINT_COLOUR)
            # A unit arrow along z, scaled to the force: shaft, then head.
            meshcat.SetObject(f"{path}/force/arrow/shaft", Cylinder(0.0015, 0.8), FORCE_COLOUR)
            meshcat.SetTransform(f"{path}/force/arrow/shaft", RigidTransform([0, 0, 0.4]))
            meshcat.SetObject(f"{path}/force/arrow/head", Cylinder(0.003, 0.2), FORCE_COLOUR)
            meshcat.SetTransform(f"{path}/force/arrow/head", RigidTransform([0, 0, 0.9]))
            meshcat.SetProperty(path, "visible", False)
        meshcat.SetObject(f"{ROOT}/uncertainty/ellipsoid", Sphere(1.0), ELLIPSOID_COLOUR)
        for name in SLIDERS:
            meshcat.AddSlider(name, 0.0, 1e4, 1e-3, 0.0)

    def _publish(self, context):
        t = context.get_time()
        X_PO = RigidTransform(np.reshape(self._X_PO_port.Eval(context), (4, 4)))
        X_WO = self._X_WP @ X_PO
        meshcat = self._meshcat
        meshcat.SetTransform(f"{ROOT}/object", X_WO, t)
        P = np.reshape(self._covariance_port.Eval(context), (6, 6))
        R_PE, semi_axes = uncertainty_ellipsoid(P[:3, :3])
        meshcat.SetTransform(f"{ROOT}/uncertainty", self._X_WP @ RigidTransform(
            RotationMatrix(R_PE), X_PO.translation()), t)
        meshcat.SetProperty(f"{ROOT}/uncertainty/ellipsoid", "scale",
                            list(np.maximum(semi_axes, 1e-5)), t)
        contacts = {c.link: c for c in self._contacts_port.Eval(context)}
        for link in self._links:
            path = f"{ROOT}/contacts/{link}"
            contact = contacts.get(link)
            meshcat.SetProperty(path, "visible", contact is not None, t)
            if contact is None:
                continue
            meshcat.SetTransform(f"{path}/object_point", self._X_WP @ RigidTransform(
                contact.p_PC), t)
            if np.isfinite(contact.p_PCf).all():
                meshcat.SetTransform(f"{path}/finger_point", self._X_WP @ RigidTransform(
                    contact.p_PCf), t)
            length = float(np.clip(FORCE_SCALE * contact.force, 1e-4, MAX_ARROW))
            meshcat.SetTransform(f"{path}/force", self._X_WP @ _frame_along(
                contact.p_PC, contact.n_P), t)
            meshcat.SetProperty(f"{path}/force/arrow", "scale", [1.0, 1.0, length], t)
        meshcat.SetSliderValue(SLIDERS[0], t)
        meshcat.SetSliderValue(SLIDERS[1], len(contacts))
        if self._truth_port is not None and self._truth_port.HasValue(context):
            X_true = np.reshape(self._truth_port.Eval(context), (4, 4))
            position, orientation = metrics.pose_errors(X_true, X_PO.GetAsMatrix4(),
                                                        self._axis)
            meshcat.SetSliderValue(SLIDERS[2], 1e3 * position)
            meshcat.SetSliderValue(SLIDERS[3], float(np.degrees(orientation)))


def add_estimate_visualizer(builder, estimator, meshcat, X_WP: RigidTransform | None = None,
                            truth_port=None):
    """Connects an EstimateVisualizer to the estimator's outputs (and the truth, if given),
    with the palm frame P at ``X_WP`` in Meshcat's world (default: P is the world). It
    publishes at the estimator's period, at most 30 times per second."""
    setup = estimator.setup
    visualizer = builder.AddNamedSystem("estimate_visualizer", EstimateVisualizer(
        meshcat, estimator.model.object_shapes(), estimator.link_names,
        RigidTransform() if X_WP is None else X_WP, max(setup.estimator.period, 1 / 30),
        setup.symmetry_axis_O or None, with_truth=truth_port is not None))
    for name in ("X_PO_matrix", "pose_covariance", "contacts"):
        builder.Connect(estimator.GetOutputPort(name), visualizer.GetInputPort(name))
    if truth_port is not None:
        builder.Connect(truth_port, visualizer.GetInputPort("X_PO_true"))
    return visualizer
