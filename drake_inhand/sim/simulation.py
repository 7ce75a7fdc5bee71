"""The simulated diagram: hand + object plant, grasp script, impedance control, sensors, truth.

```
TrajectorySource(grasp script) -> plant PD actuators (joint impedance, SAP)
plant -> JointSensorModel -> measured q, v, tau
plant -> GroundTruthSampler -> X_PO, in_contact
ObjectSupport -> plant applied spatial force (until the grasp has closed)
```
"""

from __future__ import annotations

import dataclasses as dc

import numpy as np
from pydrake.math import RigidTransform
from pydrake.multibody.parsing import Parser, ProcessModelDirectives
from pydrake.multibody.plant import AddMultibodyPlant
from pydrake.multibody.tree import JointActuatorIndex, PdControllerGains
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import (
    Demultiplexer,
    LogVectorOutput,
    MatrixGain,
    TrajectorySource,
)
from pydrake.trajectories import PiecewisePolynomial

from drake_inhand.estimation.se3 import retract
from drake_inhand.model import model_files as models
from drake_inhand.model.directives import (
    HAND,
    OBJECT,
    collision_bodies,
    hand_directives,
    hand_joints,
)
from drake_inhand.model.setup import EstimationSetup
from drake_inhand.sim.scenario import (
    Scenario,
    ScenarioError,
    check_grasp_joint_names,
    estimation_setup,
)
from drake_inhand.systems.estimate_visualizer import add_estimate_visualizer
from drake_inhand.systems.estimator import InHandPoseEstimator, add_inhand_pose_estimator
from drake_inhand.systems.sensors import JointSensorModel
from drake_inhand.systems.support import ObjectSupport
from drake_inhand.systems.truth import GroundTruthSampler
from drake_inhand.systems.visualize import add_meshcat_visualizer


def grasp_trajectory(scenario: Scenario, joint_names: list[str], where: str):
    """Piecewise-linear joint targets (model joint order) of the scenario's grasp script."""
    grasp = scenario.grasp
    check_grasp_joint_names(grasp, joint_names, where)
    order = [grasp.joint_names.index(name) for name in joint_names]
    times = [waypoint.time for waypoint in grasp.waypoints]
    targets = np.array([np.asarray(waypoint.q)[order] for waypoint in grasp.waypoints]).T
    if len(times) == 1:
        times, targets = [0.0, 1.0], np.hstack([targets, targets])
    return PiecewisePolynomial.FirstOrderHold(times, targets)


def vision_initial_estimate(scenario: Scenario, X_PO: RigidTransform, seed: int):
    """The "vision" estimate: truth plus the stated (or seeded) error. Returns X_PO_init."""
    vision = scenario.vision
    if vision.sample_from_seed:
        rng = np.random.default_rng([seed, 1])
        dp = rng.normal(0.0, vision.sigma_translation, 3)
        dtheta = rng.normal(0.0, np.radians(vision.sigma_rotation_deg), 3)
    else:
        dp = np.asarray(vision.translation_error, dtype=float)
        dtheta = np.radians(vision.rotation_error_deg)
    return retract(X_PO, np.concatenate([dp, dtheta]))


@dc.dataclass
class SimulationDiagram:
    diagram: object
    plant: object
    scene_graph: object
    sensor: JointSensorModel
    truth: GroundTruthSampler
    joint_names: list[str]
    link_names: list[str]
    object_body: object
    X_PO_init: RigidTransform
    loggers: dict
    visualizer: object = None
    estimator: object = None
    estimator_loggers: dict = dc.field(default_factory=dict)


def initial_pose_covariance(scenario: Scenario) -> np.ndarray:
    """P₀ of the pose: the vision system's stated uncertainty, diagonal."""
    return estimation_setup(scenario).initial_estimate.covariance()


# The estimator's outputs a run logs at its period.
ESTIMATOR_LOGS = ("X_PO_matrix", "pose_covariance", "in_contact", "contact_forces",
                  "contact_force_sigmas", "diagnostics_vector")


def add_estimator(builder, setup: EstimationSetup, sensor_outputs, loggers: bool = True,
                  X_PO_init: RigidTransform | None = None) -> tuple[InHandPoseEstimator, dict]:
    """The InHandPoseEstimator of ``setup`` (its initial estimate ``X_PO_init`` if given),
    fed by the (q, v, tau, sample_time) output ports, and loggers of its outputs at its
    period unless ``loggers`` is False ({} then)."""
    q, v, tau, sample_time = sensor_outputs
    estimator = add_inhand_pose_estimator(builder, setup, q=q, v=v, tau=tau,
                                          sample_time=sample_time, X_PO_init=X_PO_init)
    if not loggers:
        return estimator, {}
    period = setup.estimator.period
    return estimator, {name: LogVectorOutput(estimator.GetOutputPort(name), builder, period)
                       for name in ESTIMATOR_LOGS}


def build_simulation(scenario: Scenario, *, seed: int = 0, meshcat=None,
                     with_estimator: bool = True, where: str = "scenario") -> SimulationDiagram:
    """One builder for the simulated diagram. Meshcat is optional; the scenario is not mutated."""
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlant(scenario.plant_config, builder)
    plant.mutable_gravity_field().set_gravity_vector(scenario.gravity_W)
    parser = Parser(plant)
    models.configure_parser(parser)
    X_WP = scenario.hand.X_WP.GetDeterministicValue()
    X_PO = scenario.object.X_PO.GetDeterministicValue()
    try:
        ProcessModelDirectives(hand_directives(
            scenario.hand.model, scenario.hand.palm_body, scenario.object.model,
            scenario.object.body, X_WP, X_WP @ X_PO), parser)
    except RuntimeError as error:
        raise ScenarioError(f"{where}: cannot load the models: {error}") from error
    hand_instance = plant.GetModelInstanceByName(HAND)
    object_instance = plant.GetModelInstanceByName(OBJECT)
    # Before Finalize() the plant lists no actuators per model instance: ask each one.
    gains = PdControllerGains(p=scenario.hand.kp, d=scenario.hand.kd)
    for i in range(plant.num_actuators()):
        actuator = plant.get_joint_actuator(JointActuatorIndex(i))
        if actuator.model_instance() == hand_instance:
            actuator.set_controller_gains(gains)
    plant.Finalize()

    joints = hand_joints(plant, hand_instance)
    joint_names = [joint.name() for joint in joints]
    num_joints = len(joints)
    actuated = [plant.get_joint_actuator(i).joint().name()
                for i in plant.GetJointActuatorIndices(hand_instance)]
    if sorted(actuated) != sorted(joint_names):
        raise ScenarioError(f"{where}: the hand model must actuate every revolute joint; "
                            f"actuated {actuated}, joints {joint_names}")
    # Rows: model joints; columns: actuators. Maps the actuator-ordered torque to joint order.
    actuator_to_joint = np.zeros((num_joints, num_joints))
    for column, name in enumerate(actuated):
        actuator_to_joint[joint_names.index(name), column] = 1.0

    # Desired state [q_d; v_d] in actuator order for the plant's PD controllers.
    trajectory = grasp_trajectory(scenario, actuated, where)
    # The hand starts pre-shaped at the script's first targets, as after a real approach.
    q_start = trajectory.value(trajectory.start_time()).ravel()
    for name, angle in zip(actuated, q_start, strict=True):
        plant.GetJointByName(name, hand_instance).set_default_angle(angle)
    script = builder.AddNamedSystem("grasp_script", TrajectorySource(trajectory, 1))
    builder.Connect(script.get_output_port(), plant.get_desired_state_input_port(hand_instance))

    object_body = plant.GetBodyByName(scenario.object.body, object_instance)
    palm_body = plant.GetBodyByName(scenario.hand.palm_body, hand_instance)
    if scenario.support.enabled:
        support = builder.AddNamedSystem("support", ObjectSupport(
            object_body, object_body.default_mass(), object_body.default_com(),
            scenario.gravity_W, scenario.support.release_time, scenario.support.ramp_duration))
        builder.Connect(support.get_output_port(), plant.get_applied_spatial_force_input_port())

    sensor_config = scenario.sensor
    sensor = builder.AddNamedSystem(
        "joint_sensors", JointSensorModel(sensor_config, num_joints, seed))
    state_split = builder.AddSystem(Demultiplexer([num_joints, num_joints]))
    builder.Connect(plant.get_state_output_port(hand_instance), state_split.get_input_port())
    builder.Connect(state_split.get_output_port(0), sensor.GetInputPort("q_true"))
    builder.Connect(state_split.get_output_port(1), sensor.GetInputPort("v_true"))
    if sensor_config.torque_kind == "actuator":
        to_joint_order = builder.AddSystem(MatrixGain(actuator_to_joint))
        builder.Connect(plant.get_net_actuation_output_port(hand_instance),
                        to_joint_order.get_input_port())
        builder.Connect(to_joint_order.get_output_port(), sensor.GetInputPort("tau_true"))
    else:
        builder.Connect(plant.get_generalized_contact_forces_output_port(hand_instance),
                        sensor.GetInputPort("tau_true"))

    links = collision_bodies(plant, scene_graph, hand_instance)
    truth = builder.AddNamedSystem("ground_truth", GroundTruthSampler(
        plant, palm_body, object_body, links, sensor_config.rate_hz))
    builder.Connect(plant.get_body_poses_output_port(), truth.GetInputPort("body_poses"))
    builder.Connect(plant.get_contact_results_output_port(),
                    truth.GetInputPort("contact_results"))

    period = 1.0 / sensor_config.rate_hz
    loggers = {
        name: LogVectorOutput(port, builder, period)
        for name, port in [
            ("sample_time", sensor.GetOutputPort("sample_time")),
            ("q", sensor.GetOutputPort("q")),
            ("v", sensor.GetOutputPort("v")),
            ("tau", sensor.GetOutputPort("tau")),
            ("X_PO", truth.GetOutputPort("X_PO_flat")),
            ("in_contact", truth.GetOutputPort("in_contact")),
        ]
    }
    X_PO_init = vision_initial_estimate(scenario, X_PO, seed)
    estimator, estimator_loggers = None, {}
    if with_estimator and scenario.estimator.enabled:
        estimator, estimator_loggers = add_estimator(
            builder, estimation_setup(scenario, X_PO_init),
            [sensor.GetOutputPort(name) for name in ("q", "v", "tau", "sample_time")],
            X_PO_init=X_PO_init)
        if estimator.link_names != [body.name() for body in links]:
            raise ScenarioError(f"{where}: the estimator's links differ from the simulator's")
    visualizer = None
    if meshcat is not None:
        visualizer = add_meshcat_visualizer(builder, scene_graph, meshcat)
        if estimator is not None:
            add_estimate_visualizer(builder, estimator, meshcat, X_WP,
                                    truth.GetOutputPort("X_PO_flat"))
    diagram = builder.Build()
    diagram.set_name("drake_inhand_simulation")
    return SimulationDiagram(
        diagram=diagram, plant=plant, scene_graph=scene_graph, sensor=sensor, truth=truth,
        joint_names=joint_names, link_names=[body.name() for body in links],
        object_body=object_body, X_PO_init=X_PO_init, loggers=loggers, visualizer=visualizer,
        estimator=estimator, estimator_loggers=estimator_loggers)
