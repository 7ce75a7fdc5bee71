"""Model directives and model queries shared by every plant of hand and object.

The simulator's plant and the estimator's own model load the same files the same way: the
hand as model instance ``HAND`` welded by its palm body, the object as model instance
``OBJECT``, one free body. A model is named by a URL (``package://``, ``file://``) or a
plain path, which :func:`model_url` makes a ``file://`` URL.
:func:`measured_joint_names`, :func:`joint_position_limits` and :func:`model_body_names` parse
one model alone into a MultibodyPlant without a SceneGraph, for what a setup or scenario
needs to be checked or a log to be mapped, at a fraction of a whole model's cost.
"""

from __future__ import annotations

from pathlib import Path

from pydrake.common.schema import Transform
from pydrake.math import RigidTransform
from pydrake.multibody.parsing import (
    AddModel,
    AddWeld,
    ModelDirective,
    ModelDirectives,
    Parser,
    ProcessModelDirectives,
)
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import RevoluteJoint

from drake_inhand.model.model_files import configure_parser

HAND = "hand"
OBJECT = "object"


def model_url(model: str, folder: str | Path | None = None) -> str:
    """``model`` as a URL Drake's parser takes: a URL (``package://``, ``file://``) as it is,
    a plain path as the ``file://`` URL of its absolute path, a relative one taken from
    ``folder`` (default: the current folder)."""
    if "://" in model:
        return model
    return (Path(folder or ".") / model).resolve().as_uri()


def hand_directives(hand_model: str, palm_body: str, object_model: str, object_body: str,
                    X_WP: RigidTransform, X_WO: RigidTransform) -> ModelDirectives:
    """The hand (a model URL or path) welded by ``palm_body`` at ``X_WP``, the object free at
    ``X_WO``."""
    return ModelDirectives(directives=[
        ModelDirective(add_model=AddModel(file=model_url(hand_model), name=HAND)),
        ModelDirective(add_weld=AddWeld(
            parent="world", child=f"{HAND}::{palm_body}", X_PC=Transform(X_WP))),
        object_directive(object_model, object_body, X_WO),
    ])


def object_directive(object_model: str, object_body: str, X_WO: RigidTransform
                     ) -> ModelDirective:
    """The directive that adds the object (a model URL or path), its body free at ``X_WO``."""
    return ModelDirective(add_model=AddModel(
        file=model_url(object_model), name=OBJECT,
        default_free_body_pose={object_body: Transform(X_WO)}))


def _parse_alone(model: str, name: str) -> tuple[MultibodyPlant, object]:
    """A plant (no SceneGraph, not finalized) holding the model file ``model`` alone as
    model instance ``name``, parsed with this project's package map, and that instance."""
    plant = MultibodyPlant(time_step=0.0)
    parser = Parser(plant)
    configure_parser(parser)
    ProcessModelDirectives(ModelDirectives(directives=[
        ModelDirective(add_model=AddModel(file=model_url(model), name=name))]), parser)
    return plant, plant.GetModelInstanceByName(name)


def model_body_names(model: str) -> list[str]:
    """The names of the bodies of the model file ``model`` (a URL or path), in index order.

    Raises RuntimeError (Drake's parser) when the file cannot be parsed.
    """
    plant, instance = _parse_alone(model, "model")
    return [plant.get_body(index).name() for index in plant.GetBodyIndices(instance)]


def measured_joint_names(hand_model: str, palm_body: str) -> list[str]:
    """The measured joints of the hand model welded by ``palm_body`` (a URL or path and a
    body name): its revolute joints in position order, as the estimator's model orders them.

    Raises ValueError listing the hand's bodies when it has no body ``palm_body``, and
    RuntimeError (Drake's parser) when the file cannot be parsed.
    """
    _, joints = _welded_hand_joints(hand_model, palm_body)
    return [joint.name() for joint in joints]


def joint_position_limits(hand_model: str, palm_body: str) -> dict[str, tuple[float, float]]:
    """The position limits (lower, upper) in rad of the measured joints of the hand model
    welded by ``palm_body``, by joint name in the order of :func:`measured_joint_names`;
    ``(-inf, inf)`` for a joint the model gives no limits. Raises as that function does."""
    _, joints = _welded_hand_joints(hand_model, palm_body)
    return {joint.name(): (float(joint.position_lower_limits()[0]),
                           float(joint.position_upper_limits()[0])) for joint in joints}


def _welded_hand_joints(hand_model: str, palm_body: str) -> tuple[MultibodyPlant, list]:
    """The finalized plant of the hand alone welded by ``palm_body``, and its measured joints
    (the plant keeps them alive)."""
    plant, hand = _parse_alone(hand_model, HAND)
    if not plant.HasBodyNamed(palm_body, hand):
        bodies = [plant.get_body(index).name() for index in plant.GetBodyIndices(hand)]
        raise ValueError(f"{hand_model}: no body {palm_body!r} to weld as the palm; the "
                         f"hand's bodies are {', '.join(bodies)}")
    plant.WeldFrames(plant.world_frame(), plant.GetBodyByName(palm_body, hand).body_frame())
    plant.Finalize()
    return plant, hand_joints(plant, hand)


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
