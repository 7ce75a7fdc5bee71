"""Model directives and model queries shared by every plant of hand and object.

The simulator's plant and the estimator's own model load the same files the same way: the
hand as model instance ``HAND`` welded by its palm body, the object as model instance
``OBJECT``, one free body.
"""

from __future__ import annotations

from pydrake.common.schema import Transform
from pydrake.math import RigidTransform
from pydrake.multibody.parsing import AddModel, AddWeld, ModelDirective, ModelDirectives
from pydrake.multibody.tree import RevoluteJoint

HAND = "hand"
OBJECT = "object"


def hand_directives(hand_model: str, palm_body: str, object_model: str, object_body: str,
                    X_WP: RigidTransform, X_WO: RigidTransform) -> ModelDirectives:
    """The hand (a model URL) welded by ``palm_body`` at ``X_WP``, the object free at
    ``X_WO``."""
    return ModelDirectives(directives=[
        ModelDirective(add_model=AddModel(file=hand_model, name=HAND)),
        ModelDirective(add_weld=AddWeld(
            parent="world", child=f"{HAND}::{palm_body}", X_PC=Transform(X_WP))),
        object_directive(object_model, object_body, X_WO),
    ])


def object_directive(object_model: str, object_body: str, X_WO: RigidTransform
                     ) -> ModelDirective:
    """The directive that adds the object (a model URL), its body free at ``X_WO``."""
    return ModelDirective(add_model=AddModel(
        file=object_model, name=OBJECT, default_free_body_pose={object_body: Transform(X_WO)}))


def hand_joints(plant, hand_instance) -> list:
    """The hand's revolute joints in position order: the measured joints."""
    joints = [plant.get_joint(index) for index in plant.GetJointIndices(hand_instance)]
    joints = [joint for joint in joints if isinstance(joint, RevoluteJoint)]
    return sorted(joints, key=lambda joint: joint.position_start())


def collision_bodies(plant, scene_graph, instance) -> list:
    """Bodies of ``instance`` that carry collision geometry (the links that can touch)."""
    inspector = scene_graph.model_inspector()
    bodies = [plant.get_body(index) for index in plant.GetBodyIndices(instance)]
    return [body for body in bodies
            if any(inspector.GetProximityProperties(g) is not None
                   for g in plant.GetCollisionGeometriesForBody(body))]
