"""Tests of drake_inhand.systems.support: the share of the weight carried, and the applied force."""

import numpy as np
import pytest
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
from pydrake.multibody.tree import SpatialInertia
from pydrake.systems.framework import DiagramBuilder

from drake_inhand.systems.support import ObjectSupport, support_fraction

RELEASE_TIME = 0.5
RAMP_DURATION = 0.2
MASS = 0.3
GRAVITY_W = np.array([0.0, 0.0, -9.81])
# The support pushes at the centre of mass, here off the body origin.
P_BOBCM_B = np.array([0.01, -0.02, 0.005])


@pytest.mark.parametrize(
    "t, share",
    [
        (0.0, 1.0),  # before the release
        (0.5, 1.0),  # at the release time, still fully supported
        (0.55, 0.75),  # a quarter into the ramp
        (0.6, 0.5),  # half-way
        (0.69, 0.05),
        (0.7, 0.0),  # end of the ramp
        (3.0, 0.0),  # long after
    ],
)
def test_support_fraction_fades_linearly_over_the_ramp(t, share):
    assert support_fraction(t, RELEASE_TIME, RAMP_DURATION) == pytest.approx(share, abs=1e-12)


@pytest.mark.parametrize("t, share", [(0.0, 1.0), (0.5, 1.0), (0.5 + 1e-9, 0.0), (1.0, 0.0)])
def test_support_fraction_with_zero_ramp_lets_go_at_once(t, share):
    assert support_fraction(t, RELEASE_TIME, 0.0) == share


def make_sphere_with_support():
    """Diagram of a continuous plant with one free sphere whose weight ObjectSupport holds."""
    builder = DiagramBuilder()
    plant, _ = AddMultibodyPlantSceneGraph(builder, time_step=0.0)
    body = plant.AddRigidBody(
        "sphere",
        SpatialInertia.SolidSphereWithMass(MASS, 0.03).Shift(-P_BOBCM_B),
    )
    plant.Finalize()
    support = builder.AddSystem(
        ObjectSupport(body, MASS, P_BOBCM_B, GRAVITY_W, RELEASE_TIME, RAMP_DURATION)
    )
    builder.Connect(
        support.get_output_port(), plant.get_applied_spatial_force_input_port()
    )
    return builder.Build(), plant, body, support


@pytest.mark.parametrize("t, share", [(0.2, 1.0), (0.6, 0.5), (0.65, 0.25), (1.0, 0.0)])
def test_output_force_is_minus_share_times_weight_at_the_com(t, share):
    diagram, plant, body, support = make_sphere_with_support()
    context = diagram.CreateDefaultContext()
    context.SetTime(t)
    forces = support.get_output_port().Eval(support.GetMyContextFromRoot(context))
    assert len(forces) == 1
    (force,) = forces
    assert force.body_index == body.index()
    np.testing.assert_array_equal(force.p_BoBq_B, P_BOBCM_B)
    np.testing.assert_allclose(
        force.F_Bq_W.translational(), -share * MASS * GRAVITY_W, atol=1e-12
    )
    np.testing.assert_array_equal(force.F_Bq_W.rotational(), np.zeros(3))


@pytest.mark.parametrize("t, share", [(0.2, 1.0), (0.6, 0.5), (1.0, 0.0)])
def test_supported_sphere_falls_with_the_unsupported_share_of_gravity(t, share):
    diagram, plant, body, _ = make_sphere_with_support()
    assert plant.gravity_field().gravity_vector() == pytest.approx(GRAVITY_W)
    np.testing.assert_allclose(body.default_com(), P_BOBCM_B, atol=1e-15)
    context = diagram.CreateDefaultContext()
    context.SetTime(t)
    plant_context = plant.GetMyContextFromRoot(context)
    derivatives = plant.EvalTimeDerivatives(plant_context).get_generalized_velocity()
    # Free body: v = [ω_WB; v_WBo]. At rest, a force through Bcm gives no angular
    # acceleration, and the origin accelerates like the centre of mass.
    np.testing.assert_allclose(derivatives.CopyToVector()[:3], np.zeros(3), atol=1e-12)
    np.testing.assert_allclose(
        derivatives.CopyToVector()[3:], (1.0 - share) * GRAVITY_W, atol=1e-12
    )
