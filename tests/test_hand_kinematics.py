"""The compiled hand kinematics against the plant's own poses and Jacobians."""

import numpy as np
import pytest
from pydrake.math import RigidTransform
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import (
    JacobianWrtVariable,
    PrismaticJoint,
    RevoluteJoint,
    SpatialInertia,
)

from drake_inhand.model.estimator_model import EstimatorModel
from drake_inhand.model.hand_kinematics import HandKinematics
from drake_inhand.sim.scenario import estimation_setup, load_scenario


@pytest.fixture(scope="module")
def model():
    _, scenario = load_scenario("power_grasp")
    return EstimatorModel(estimation_setup(scenario))


def velocity_indices(m: EstimatorModel) -> list[int]:
    """Where the measured joints are among the plant's velocities."""
    return [m._plant.GetJointByName(name).velocity_start() for name in m.joint_names]


def drake_point(m: EstimatorModel, link: int, p_LC: np.ndarray):
    plant, context = m._plant, m.plant_context()
    frame = plant.GetBodyByName(m.link_names[link]).body_frame()
    world = plant.world_frame()
    position = plant.CalcPointsPositions(context, frame, p_LC, world)[:, 0]
    J = plant.CalcJacobianTranslationalVelocity(context, JacobianWrtVariable.kV, frame, p_LC,
                                                world, world)
    return position, J[:, velocity_indices(m)]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_points_and_jacobians_are_the_plants(model, seed):
    rng = np.random.default_rng(seed)
    q = rng.uniform(-0.3, 1.6, model.num_joints)
    model.set_configuration(q, RigidTransform())
    links = list(range(len(model.link_names)))
    p_LC = rng.normal(scale=0.02, size=(len(links), 3))
    positions, J = model.finger_points(links, p_LC)
    assert J.shape == (3 * len(links), model.num_joints)
    for i, link in enumerate(links):
        position, J_drake = drake_point(model, link, p_LC[i])
        np.testing.assert_allclose(positions[i], position, atol=1e-12)
        np.testing.assert_allclose(J[3 * i: 3 * i + 3], J_drake, atol=1e-12)
        body = model._plant.GetBodyByName(model.link_names[link])
        R_drake = model._plant.EvalBodyPoseInWorld(model.plant_context(), body).rotation()
        np.testing.assert_allclose(model.R_PL(link), R_drake.matrix(), atol=1e-12)
        J_omega = model._plant.CalcJacobianAngularVelocity(
            model.plant_context(), JacobianWrtVariable.kV, body.body_frame(),
            model._plant.world_frame(), model._plant.world_frame())
        np.testing.assert_allclose(model.angular_jacobian(link),
                                   J_omega[:, velocity_indices(model)], atol=1e-12)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_gravity_torques_are_the_plants(model, seed):
    q = np.random.default_rng(seed).uniform(-0.3, 1.6, model.num_joints)
    model.set_configuration(q, RigidTransform())
    tau_g = model._plant.CalcGravityGeneralizedForces(model.plant_context())[
        velocity_indices(model)]
    assert np.abs(tau_g).max() > 1e-3
    np.testing.assert_allclose(model.gravity_torques(), tau_g, rtol=0, atol=1e-12)


def test_a_new_configuration_replaces_the_last(model):
    tip = model.link_names.index("link_3.0_tip")
    point = np.array([[0.0, 0.0, 0.01]])
    model.set_configuration(np.zeros(model.num_joints), RigidTransform())
    straight, _ = model.finger_points([tip], point)
    q = np.zeros(model.num_joints)
    q[1] = 1.0
    model.set_configuration(q, RigidTransform())
    bent, _ = model.finger_points([tip], point)
    np.testing.assert_allclose(bent[0], drake_point(model, tip, point[0])[0], atol=1e-12)
    assert np.linalg.norm(bent - straight) > 0.01


def test_the_palm_moves_with_no_joint(model):
    palm = model.link_names.index("palm_link")
    _, J = model.finger_points([palm], np.array([[0.01, 0.02, 0.03]]))
    assert not J.any()


def chain_plant(second_joint):
    """A world-welded base with two bodies in a chain; the second joint given as a class."""
    plant = MultibodyPlant(0.0)
    inertia = SpatialInertia.SolidBoxWithMass(0.1, 0.02, 0.02, 0.02)
    a = plant.AddRigidBody("a", inertia)
    b = plant.AddRigidBody("b", inertia)
    first = plant.AddJoint(RevoluteJoint("first", plant.world_frame(), a.body_frame(),
                                         [0.0, 0.0, 1.0]))
    plant.AddJoint(second_joint("second", a.body_frame(), b.body_frame(), [1.0, 0.0, 0.0]))
    plant.Finalize()
    return plant, first, b


def test_other_joints_are_refused_by_name():
    plant, first, b = chain_plant(PrismaticJoint)
    with pytest.raises(ValueError, match="hand.urdf: joint 'second' is a prismatic"):
        HandKinematics(plant, [first], [b], "hand.urdf")


def test_a_joint_that_moves_a_link_must_be_measured():
    plant, first, b = chain_plant(RevoluteJoint)
    with pytest.raises(ValueError, match="joint 'second' moves a link but is not one of"):
        HandKinematics(plant, [first], [b], "hand.urdf")
    second = plant.GetJointByName("second")
    kinematics = HandKinematics(plant, [first, second], [b], "hand.urdf")
    kinematics.set_positions(np.array([0.3, -0.2]))
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, [0.3, -0.2])
    p = np.array([0.1, 0.2, 0.0])
    J = plant.CalcJacobianTranslationalVelocity(context, JacobianWrtVariable.kV, b.body_frame(),
                                                p, plant.world_frame(), plant.world_frame())
    np.testing.assert_allclose(kinematics.finger_points([0], p[None])[1], J, atol=1e-12)
