"""The level-edge rows of a box link on a flat face: the maths against central differences,
which axes and faces give rows, and the filter's use of them."""

import dataclasses as dc

import numpy as np
import pytest
from jacobians import numerical_jacobian
from pydrake.math import RigidTransform, RotationMatrix

from drake_inhand.estimation import edge_alignment as ea
from drake_inhand.estimation import ekf
from drake_inhand.estimation import grasp_models as gm
from drake_inhand.estimation.filter_state import Contact, initial_state
from drake_inhand.estimation.filter_step import InHandFilter
from drake_inhand.estimation.se3 import exp_so3
from drake_inhand.model.estimator_model import EstimatorModel
from drake_inhand.sim.scenario import estimation_setup, load_scenario

STEP = 1e-6


@pytest.fixture(scope="module")
def brush_model():
    _, scenario = load_scenario("inhand_rotation")
    return scenario, EstimatorModel(estimation_setup(scenario))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_rows_jacobians_are_central_differences_on_the_manifold(brush_model, seed):
    """∂h/∂δθ with R_PO ← exp(δθ) R_PO, and ∂h/∂q through the hand's own kinematics."""
    _, model = brush_model
    rng = np.random.default_rng(seed)
    q = rng.uniform(-0.2, 1.2, model.num_joints)
    link = model.link_names.index("link_15.0")
    R_LG = model.link_boxes[link]
    R_PO = exp_so3(rng.normal(size=3))
    n_O = np.array([0.0, 0.0, -1.0])
    u_G = np.eye(3)[:, :2]  # two axes: rows of a face-on box

    def h_at(q_k, R):
        model.set_configuration(q_k)
        return (model.R_PL(link) @ R_LG @ u_G).T @ (R @ n_O)

    model.set_configuration(q)
    u_P = (model.R_PL(link) @ R_LG @ u_G).T
    h, H_theta, J_q = ea.alignment_rows(R_PO, n_O, u_P, model.angular_jacobian(link))
    np.testing.assert_allclose(h, h_at(q, R_PO), atol=1e-15)
    turned = numerical_jacobian(lambda d: h_at(q, exp_so3(d) @ R_PO), 3, STEP)
    moved = numerical_jacobian(lambda d: h_at(q + d, R_PO), model.num_joints, STEP)
    np.testing.assert_allclose(H_theta, turned, atol=1e-8)
    np.testing.assert_allclose(J_q, moved, atol=1e-8)
    assert np.abs(J_q).max() > 0.1 and np.abs(H_theta).max() > 0.1


def test_an_edge_gives_one_row_a_face_two_and_a_corner_none():
    n_P = np.array([0.0, 0.0, 1.0])
    tilt = np.radians(5.0)
    edge = exp_so3(np.array([0.0, 0.0, 0.3])) @ exp_so3(np.array([tilt, np.radians(40), 0]))
    assert ea.level_axes(edge, n_P, np.radians(10)).shape == (1, 3)
    face = exp_so3(np.array([tilt, -tilt, 0.7]))
    assert ea.level_axes(face, n_P, np.radians(10)).shape == (2, 3)
    corner = exp_so3(np.array([np.radians(35), np.radians(40), 0.0]))
    assert ea.level_axes(corner, n_P, np.radians(10)).shape == (0, 3)
    # An axis 12° off the face is not held level at 10°.
    assert ea.level_axes(exp_so3(np.array([np.radians(12), np.radians(40), 0])), n_P,
                         np.radians(10)).shape == (0, 3)


def test_a_contact_normal_leaning_off_a_face_is_the_faces_and_an_edges_is_none():
    faces = np.vstack([np.eye(3), -np.eye(3)])
    leaning = exp_so3(np.array([np.radians(8), 0.0, 0.0])) @ [0.0, 0.0, -1.0]
    np.testing.assert_array_equal(ea.face_normal(leaning, faces), [0.0, 0.0, -1.0])
    between = np.array([0.0, 1.0, 1.0]) / np.sqrt(2)
    assert ea.face_normal(between, faces) is None


def test_box_links_and_flat_faces_are_read_from_the_models(brush_model):
    _, brush = brush_model
    names = brush.link_names
    assert names.index("link_15.0") in brush.link_boxes
    assert names.index("link_15.0_tip") not in brush.link_boxes
    assert brush.object_faces_flat
    np.testing.assert_allclose(sorted(map(tuple, brush.object_face_normals)),
                               sorted(map(tuple, np.vstack([np.eye(3), -np.eye(3)]))))
    _, power = load_scenario("power_grasp")
    bottle = EstimatorModel(estimation_setup(power))
    assert not bottle.object_faces_flat and len(bottle.object_face_normals) == 0


def thumb_on_the_handle(scenario, model, roll_deg, **config):
    """A filter whose one contact is the thumb's distal link with its long axis z_L lying
    across the handle's bottom face (outward −z_O), the object turned by ``roll_deg`` about
    the handle's axis x_O from level."""
    settings = dc.replace(scenario.estimator, **config)
    filter_ = InHandFilter(model, settings, 0.002, 0.02, 0.02, "actuator")
    link = model.link_names.index("link_15.0")
    q = np.zeros(model.num_joints)
    model.set_configuration(q, RigidTransform())
    U = model.R_PL(link) @ model.link_boxes[link]
    x_G, y_G, z_G = U.T
    # Level: z_G across the handle (along y_O), the face normal −z_O tilted 40° from −x_G.
    tilt = exp_so3(np.radians(40) * z_G)
    R_PO = tilt @ np.column_stack([y_G, z_G, x_G])
    R_PO = exp_so3(np.radians(roll_deg) * R_PO[:, 0]) @ R_PO
    state = initial_state(RigidTransform(RotationMatrix(R_PO), np.zeros(3)),
                          np.eye(6) * 1e-3, settings)
    face = np.array([0.0, 0.0, -1.0])
    state.contacts.append(Contact(link=link, p_OCo=np.array([-0.05, 0.0, -0.011]),
                                  n_O=face, T_O=gm.tangent_basis(face), p_LCf=np.zeros(3),
                                  force=1.0))
    state.P, state.Q_c = ekf.augment(state.P, state.Q_c, 1e-6 * np.eye(filter_.block),
                                     np.eye(filter_.block))
    return filter_, state, q


@pytest.mark.parametrize("backend", ["numpy", "compiled"])
def test_the_thumb_across_the_handle_measures_the_roll_about_the_handle(brush_model, backend):
    scenario, model = brush_model
    # The row's error fixed, 0.6°, well under the prior's 1.8°: the test of the update
    # does not hang on the calibration's factor.
    filter_, state, q = thumb_on_the_handle(scenario, model, roll_deg=3.0,
                                            sigma_edge_alignment=0.01,
                                            compiled_update=backend == "compiled")
    assert filter_.backend.name == backend
    contacts = filter_.kinematics(state)
    J = contacts.J_stacked
    measurement = filter_.measurement_model
    h, H_theta, _ = measurement.edge_rows(state, contacts)
    # One row; its value the roll (sin 3° · cos 0), its Jacobian about the handle's axis.
    assert h == pytest.approx([np.sin(np.radians(3.0))], abs=2e-3)
    x_O = state.R_PO[:, 0]
    assert abs(H_theta[0] @ x_O) > 0.9 * np.linalg.norm(H_theta[0])
    rows = np.flatnonzero(np.any(J != 0.0, axis=0))
    tau = np.zeros(model.num_joints)
    nu, H, R = filter_.measurement(state, tau, contacts, rows)
    base = measurement.contact_rows(state, tau, contacts, rows, np.array([False]))
    assert len(nu) == len(base[0]) + 1 and nu[-1] == pytest.approx(-h[0])
    np.testing.assert_allclose(R, R.T)
    assert np.all(np.linalg.eigvalsh(R) > 0)
    # The update turns the object back towards level about x_O.
    filter_.update(state, tau, contacts)
    again = measurement.edge_rows(state, contacts)[0]
    assert abs(again[0]) < 0.5 * abs(h[0])


def test_no_rows_when_turned_off_or_beside_another_contact_of_the_finger(brush_model):
    scenario, model = brush_model
    filter_, state, _ = thumb_on_the_handle(scenario, model, 3.0, edge_alignment=False)
    assert filter_.measurement_model.edge_rows(state, filter_.kinematics(state)) is None
    filter_, state, _ = thumb_on_the_handle(scenario, model, 3.0)
    tip = state.contacts[0]
    state.contacts.append(Contact(link=model.link_names.index("link_15.0_tip"),
                                  p_OCo=tip.p_OCo.copy(), n_O=tip.n_O.copy(),
                                  T_O=tip.T_O.copy(), p_LCf=np.zeros(3), force=1.0))
    assert filter_.measurement_model.edge_rows(state, filter_.kinematics(state)) is None


def test_the_simulator_holds_the_thumbs_edge_level_on_the_handle():
    """The premise of the rows: in the fingertip grasp the thumb's distal link lies across
    the handle's bottom face with one box axis level (the rest stand well off the face)."""
    from drake_inhand.evaluation.benchmarks import level_edges
    from drake_inhand.evaluation.evaluate import RunJob

    angles = level_edges.link_angles(RunJob("fingertip_grasp", 0, duration=1.2), after=0.8)
    assert set(angles) == {"link_15.0"}
    thumb = angles["link_15.0"]
    assert len(thumb) > 300
    assert np.median(thumb[:, 0]) < 0.5 and thumb[:, 0].max() < 2.0
    assert thumb[:, 1].min() > 20.0


def test_hydroelastic_contact_does_not_hold_the_thumbs_edge_level():
    """The premise is point contact's: with hydroelastic contact the same link sinks into the
    face tilted by about 5°, far outside the rows' error (README, "Hydroelastic contact")."""
    from drake_inhand.evaluation.benchmarks import level_edges
    from drake_inhand.evaluation.evaluate import RunJob

    job = RunJob("fingertip_grasp", 0, duration=1.2, contact_model="hydroelastic_with_fallback")
    thumb = level_edges.link_angles(job, after=0.8)["link_15.0"]
    assert len(thumb) > 300
    assert np.median(thumb[:, 0]) > 2.0
