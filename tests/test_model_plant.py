"""The estimator's own model: kinematics, Jacobians, signed distance, surface queries."""

import numpy as np
import pytest
from pydrake.math import RigidTransform, RollPitchYaw

from drake_inhand.model.estimator_model import EstimatorModel
from drake_inhand.sim.scenario import estimation_setup, load_scenario


@pytest.fixture(scope="module")
def model():
    _, scenario = load_scenario("fingertip_grasp")
    return scenario, EstimatorModel(estimation_setup(scenario))


def closed_hand(scenario):
    return np.array(scenario.grasp.waypoints[-1].q)


def test_links_and_joints_follow_the_hand_model(model):
    _, m = model
    assert m.num_joints == 16
    assert m.link_names[0] == "palm_link" and not m.link_is_felt[0]
    assert all(m.link_is_felt[1:])
    tips = {m.link_names[i] for i in m.link_spheres}
    assert tips == {"link_3.0_tip", "link_7.0_tip", "link_11.0_tip", "link_15.0_tip"}
    np.testing.assert_allclose(m.joint_damping, 0.1)


def test_finger_point_jacobians_equal_finite_differences(model):
    scenario, m = model
    q = closed_hand(scenario)
    X_PO = scenario.object.X_PO.GetDeterministicValue()
    links = [m.link_names.index(name) for name in ("link_3.0_tip", "link_9.0", "link_15.0")]
    p_LC = np.array([[0.0, 0.0, -0.012], [0.005, 0.01, 0.02], [0.0, 0.0, 0.03]])
    m.set_configuration(q, X_PO)
    _, J = m.finger_points(links, p_LC)
    numeric = np.zeros_like(J)
    h = 1e-6
    for k in range(16):
        dq = np.zeros(16)
        dq[k] = h
        m.set_configuration(q + dq, X_PO)
        plus, _ = m.finger_points(links, p_LC)
        m.set_configuration(q - dq, X_PO)
        minus, _ = m.finger_points(links, p_LC)
        numeric[:, k] = (plus - minus).ravel() / (2 * h)
    np.testing.assert_allclose(J, numeric, atol=1e-8)


def test_link_distances_are_those_of_the_object_at_its_estimated_pose(model):
    scenario, m = model
    q = closed_hand(scenario)
    X_PO = scenario.object.X_PO.GetDeterministicValue()
    m.set_configuration(q, X_PO)
    near = m.link_object_distances(0.005)
    assert near, "the closed fingertips reach the brush at its initial pose"
    for d in near:
        np.testing.assert_allclose(np.linalg.norm(d.n_P), 1.0, atol=1e-9)
        # The witness points are separated by the signed distance along the normal.
        assert d.n_P @ (d.p_PCf - d.p_PCo) == pytest.approx(d.distance, abs=1e-6)
        surface = m.nearest_surface_point(d.p_PCo)
        assert abs(surface.distance) < 1e-6
    # Moving the object 5 cm away leaves nothing within 5 mm; skipped links are left out.
    away = RigidTransform(X_PO.rotation(), X_PO.translation() + [0.05, 0.0, 0.0])
    m.set_configuration(q, away)
    assert m.link_object_distances(0.005) == []
    m.set_configuration(q, X_PO)
    assert len(near) >= 3
    skip = frozenset(d.link for d in near[:2])
    rest = m.link_object_distances(0.005, skip)
    assert [d.link for d in rest] == [d.link for d in near[2:]]
    assert [d.distance for d in rest] == pytest.approx([d.distance for d in near[2:]])
    # Skipping is a filter on the query: lifting it brings the links back.
    assert [d.link for d in m.link_object_distances(0.005)] == [d.link for d in near]


def test_link_gaps_are_the_links_signed_distances_and_follow_the_object(model):
    scenario, m = model
    q = closed_hand(scenario)
    X_PO = scenario.object.X_PO.GetDeterministicValue()
    m.set_configuration(q, X_PO)
    flat = [d for d in m.link_object_distances(0.005) if d.link not in m.link_spheres]
    assert flat, "a flat link reaches the brush at its initial pose"
    near = flat[0]
    (gap,) = m.link_gaps([near.link])
    assert gap.distance == pytest.approx(near.distance, abs=1e-9)
    np.testing.assert_allclose(gap.n_P, near.n_P, atol=1e-6)
    # Links in contact are skipped by the detection query, not by this one.
    m.link_object_distances(0.005, frozenset([near.link]))
    assert m.link_gaps([near.link])[0].distance == pytest.approx(near.distance, abs=1e-9)
    # Moving the object 1 mm towards the link closes the gap by 1 mm.
    towards = RigidTransform(X_PO.rotation(), X_PO.translation() + 0.001 * gap.n_P)
    m.set_configuration(q, towards)
    assert m.link_gaps([near.link])[0].distance == pytest.approx(gap.distance - 0.001,
                                                                   abs=1e-6)
    # Each link's own gap, in the order asked: another link's is another number.
    m.set_configuration(q, X_PO)
    other = next(d for d in m.link_object_distances(0.05) if d.link != near.link)
    gaps = m.link_gaps([other.link, near.link])
    assert [g.distance for g in gaps] == pytest.approx([other.distance, near.distance], abs=1e-9)


def test_surface_query_gives_the_outward_normal(model):
    scenario, m = model
    X_PO = RigidTransform(RollPitchYaw(0.3, -0.2, 0.5), [0.1, 0.02, -0.01])
    m.set_configuration(closed_hand(scenario) * 0.0, X_PO)
    # A point 1 cm off the handle's +z_O face (handle centre at x_O = -0.046, half-height 11 mm).
    p_OQ = np.array([-0.05, 0.0, 0.011 + 0.01])
    surface = m.nearest_surface_point(X_PO @ p_OQ)
    assert surface.distance == pytest.approx(0.01, abs=1e-9)
    np.testing.assert_allclose(X_PO.rotation().inverse() @ surface.n_P, [0.0, 0.0, 1.0],
                               atol=1e-9)
    np.testing.assert_allclose(X_PO.inverse() @ surface.p_PN, [-0.05, 0.0, 0.011], atol=1e-9)
    assert m.nearest_surface_point(X_PO @ np.array([0.0, 0.0, 0.5])) is None


@pytest.mark.parametrize("name", ["power_grasp", "fingertip_grasp"])
def test_surface_query_equals_scenegraphs_in_the_hand_model(name):
    """The point query runs on the object alone in its frame O; SceneGraph's answer in the
    hand's model, the object at the estimated pose among the closed fingers, is the same."""
    _, scenario = load_scenario(name)
    m = EstimatorModel(estimation_setup(scenario))
    rng = np.random.default_rng(4)
    X_PO = scenario.object.X_PO.GetDeterministicValue()
    object_ids = set(m._object_geometries)
    checked = 0
    for _ in range(20):
        pose = X_PO @ RigidTransform(RollPitchYaw(rng.normal(size=3) * 0.1),
                                     rng.normal(size=3) * 0.003)
        m.set_configuration(closed_hand(scenario), pose)
        p_PQ = pose @ (rng.normal(size=3) * 0.03)
        surface = m.nearest_surface_point(p_PQ)
        m.plant_context()
        query = m._query_port.Eval(m._scene_graph_context)
        results = [r for r in query.ComputeSignedDistanceToPoint(p_PQ, 0.05)
                   if r.id_G in object_ids]
        if not results:
            assert surface is None
            continue
        best = min(results, key=lambda r: abs(r.distance))
        X_PG = query.GetPoseInWorld(best.id_G)
        assert surface.distance == pytest.approx(best.distance, abs=1e-12)
        np.testing.assert_allclose(surface.p_PN, X_PG @ best.p_GN, atol=1e-12)
        np.testing.assert_allclose(surface.n_P, best.grad_W / np.linalg.norm(best.grad_W),
                                   atol=1e-12)
        checked += 1
    assert checked >= 10


def test_gravity_torques_are_expressed_in_the_palm_frame(model):
    """The palm faces down in this scenario, so +x_P (the way the fingers flex) points down:
    gravity flexes the fingers, and Drake's gravity torques on the proximal joints are
    positive. Were the world's gravity used unrotated, it would act along the fingers."""
    scenario, m = model
    q = closed_hand(scenario)
    m.set_configuration(q, scenario.object.X_PO.GetDeterministicValue())
    tau_g = m.gravity_torques()
    assert tau_g.shape == (16,)
    assert np.all(tau_g[[1, 5, 9]] > 0.0)


def test_scene_graphs_pair_answer_is_read_whichever_id_comes_first(model):
    """SceneGraph orders a pair by its ids: asked the other way round, the witnesses swap
    and the normal turns, and the reading must follow."""
    scenario, m = model
    m.set_configuration(closed_hand(scenario), scenario.object.X_PO.GetDeterministicValue())
    link = m.link_names.index("link_15.0")
    link_id, object_id = m._link_geometries[link][0], m._object_geometry_order[0]
    distance, on_object, on_link, n_P = m._drake_pair(link_id, object_id)
    swapped = m._drake_pair(object_id, link_id)
    assert swapped[0] == pytest.approx(distance)
    np.testing.assert_allclose(swapped[1], on_link, atol=1e-12)
    np.testing.assert_allclose(swapped[2], on_object, atol=1e-12)
    np.testing.assert_allclose(swapped[3], -n_P, atol=1e-12)
    # The normal points from the object's witness to the link's, the distance's sign.
    np.testing.assert_allclose(on_link - on_object, distance * n_P, atol=1e-9)
