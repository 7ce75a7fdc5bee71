"""What a replay shows in Meshcat under ``/drake/scene``: the hand at the logged joint angles
and, when the log has truth, the true object, through a plant that only poses geometry (no
dynamics). The estimate is drawn by the EstimateVisualizer."""

from __future__ import annotations

import numpy as np
from pydrake.geometry import SceneGraph
from pydrake.math import RigidTransform
from pydrake.multibody.parsing import ModelDirectives, Parser, ProcessModelDirectives
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import LeafSystem
from pydrake.systems.rendering import MultibodyPositionToGeometryPose

from drake_inhand.model import model_files as models
from drake_inhand.model.directives import HAND, OBJECT, hand_directives, hand_joints
from drake_inhand.model.setup import EstimationSetup
from drake_inhand.systems.visualize import add_meshcat_visualizer


class ViewPositions(LeafSystem):
    """Hand joint angles q (model joint order), and the object's X_PO (16, row-major 4x4)
    when the plant has one -> the view plant's generalized positions (X_WO = X_WP X_PO)."""

    def __init__(self, plant: MultibodyPlant, object_body, X_WP: RigidTransform):
        super().__init__()
        self._plant, self._object_body, self._X_WP = plant, object_body, X_WP
        self._context = plant.CreateDefaultContext()
        hand = plant.GetModelInstanceByName(HAND)
        self._q_indices = np.array([joint.position_start()
                                    for joint in hand_joints(plant, hand)])
        self._q_port = self.DeclareVectorInputPort("q", len(self._q_indices))
        self._X_PO_port = (self.DeclareVectorInputPort("X_PO_matrix", 16)
                           if object_body is not None else None)
        self.DeclareVectorOutputPort("positions", plant.num_positions(), self._calc)

    def _calc(self, context, output):
        positions = self._plant.GetPositions(self._context).copy()
        positions[self._q_indices] = self._q_port.Eval(context)
        self._plant.SetPositions(self._context, positions)
        if self._X_PO_port is not None:
            X_PO = RigidTransform(np.reshape(self._X_PO_port.Eval(context), (4, 4)))
            self._plant.SetFreeBodyPose(self._context, self._object_body, self._X_WP @ X_PO)
        output.SetFromVector(self._plant.GetPositions(self._context))


def add_replay_view(builder, setup: EstimationSetup, q_port, X_PO_true_port, meshcat,
                    X_WP: RigidTransform | None = None):
    """The logged hand (the setup's model, its palm frame P at ``X_WP``, default the world),
    and the true object if ``X_PO_true_port`` is given, in Meshcat; returns the
    MeshcatVisualizer."""
    scene_graph = builder.AddNamedSystem("view_scene_graph", SceneGraph())
    plant = MultibodyPlant(0.0)
    plant.RegisterAsSourceForSceneGraph(scene_graph)
    parser = Parser(plant)
    models.configure_parser(parser)
    X_WP = RigidTransform() if X_WP is None else X_WP
    directives = hand_directives(setup.hand_model, setup.palm_body, setup.object_model,
                                 setup.object_body, X_WP, X_WP @ setup.X_PO_init)
    if X_PO_true_port is None:  # no truth: the hand and its weld only
        directives = ModelDirectives(directives=[
            d for d in directives.directives if d.add_model is None or d.add_model.name != OBJECT])
    ProcessModelDirectives(directives, parser)
    plant.Finalize()
    object_body = (plant.GetBodyByName(setup.object_body, plant.GetModelInstanceByName(OBJECT))
                   if X_PO_true_port is not None else None)
    positions = builder.AddNamedSystem("view_positions", ViewPositions(plant, object_body, X_WP))
    to_pose = builder.AddNamedSystem("view_poses", MultibodyPositionToGeometryPose(plant))
    builder.Connect(q_port, positions.GetInputPort("q"))
    if X_PO_true_port is not None:
        builder.Connect(X_PO_true_port, positions.GetInputPort("X_PO_matrix"))
    builder.Connect(positions.get_output_port(), to_pose.get_input_port())
    builder.Connect(to_pose.get_output_port(),
                    scene_graph.get_source_pose_port(plant.get_source_id()))
    return add_meshcat_visualizer(builder, scene_graph, meshcat)
