"""The compiled signed distance (GJK, EPA) against SceneGraph's, and against its own
certificate: the separation along the returned normal."""

import numpy as np
import pytest
from pydrake.geometry import (
    Box,
    Capsule,
    Convex,
    Cylinder,
    Ellipsoid,
    ProximityProperties,
    Sphere,
)
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
from pydrake.multibody.tree import SpatialInertia
from pydrake.systems.framework import DiagramBuilder

from drake_inhand.model.convex_distance import ShapeTable, convex_set
from drake_inhand.model.estimator_model import EstimatorModel
from drake_inhand.model.gjk_epa import support_index
from drake_inhand.model.model_files import MODELS_DIR
from drake_inhand.sim.scenario import estimation_setup, load_scenario

BOTTLE = str(MODELS_DIR / "objects" / "bottle.obj")
SHAPES = {
    "bottle": Convex(BOTTLE),
    "big_bottle": Convex(BOTTLE, 1.5),
    "link": Box(0.0196, 0.0196, 0.054),
    "handle": Box(0.16, 0.03, 0.022),
    "tip": Sphere(0.012),
    "capsule": Capsule(0.01, 0.04),
}
PAIRS = [("bottle", "link"), ("bottle", "tip"), ("bottle", "capsule"), ("bottle", "handle"),
         ("handle", "link"), ("handle", "tip"), ("handle", "capsule"), ("link", "tip"),
         ("tip", "handle"), ("capsule", "link"), ("big_bottle", "link")]


@pytest.fixture(scope="module")
def scene():
    """The shapes as free bodies in a SceneGraph, and as one ShapeTable."""
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, 0.0)
    bodies, geometries = {}, {}
    for name, shape in SHAPES.items():
        bodies[name] = plant.AddRigidBody(name, SpatialInertia.SolidSphereWithMass(1.0, 0.1))
        geometries[name] = plant.RegisterCollisionGeometry(
            bodies[name], RigidTransform(), shape, name, ProximityProperties())
    plant.Finalize()
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    sets = [convex_set(shape, RigidTransform()) for shape in SHAPES.values()]
    return plant, scene_graph, diagram, context, bodies, geometries, sets, ShapeTable(sets)


def separation(sets, a, b, R_AB, p_AB, n):
    """min over B of n·x − max over A of n·x: a lower bound of the signed distance for every
    unit n, equal to it at the right one."""
    A, B = sets[a], sets[b]
    return ((B.vertices @ R_AB.T + p_AB) @ n).min() - B.radius - (A.vertices @ n).max() - A.radius


@pytest.mark.parametrize("pair", PAIRS, ids=["-".join(p) for p in PAIRS])
def test_distances_are_scene_graphs_and_certified(scene, pair):
    plant, scene_graph, diagram, context, bodies, geometries, sets, table = scene
    plant_context = plant.GetMyMutableContextFromRoot(context)
    names = list(SHAPES)
    a, b = names.index(pair[0]), names.index(pair[1])
    rng = np.random.default_rng(a * 10 + b)
    signs = set()
    for _ in range(60):
        R = RollPitchYaw(rng.uniform(-np.pi, np.pi, 3)).ToRotationMatrix()
        p = rng.uniform(-1.0, 1.0, 3) * (0.08 if pair[0] == "big_bottle" else 0.05)
        plant.SetFreeBodyPose(plant_context, bodies[pair[0]], RigidTransform())
        plant.SetFreeBodyPose(plant_context, bodies[pair[1]], RigidTransform(R, p))
        query = scene_graph.get_query_output_port().Eval(
            scene_graph.GetMyContextFromRoot(context))
        expected = query.ComputeSignedDistancePairClosestPoints(
            geometries[pair[0]], geometries[pair[1]]).distance
        distance, on_a, on_b, n, failed = table.nearest(
            np.array([[a, b, 0, 1, 0]]), np.ones(1, bool), np.array([np.eye(3), R.matrix()]),
            np.array([np.zeros(3), p]), np.inf)
        assert not failed[0]
        d, n = distance[0], n[0]
        # SceneGraph's GJK stops within about 1e-4 m on a curved hull; ours is exact (below).
        assert d == pytest.approx(expected, abs=1e-4)
        assert np.linalg.norm(n) == pytest.approx(1.0, abs=1e-12)
        np.testing.assert_allclose(on_b[0] - on_a[0], d * n, atol=1e-9)
        # The separation along n is the distance: apart, that proves it is the least (the
        # witnesses are points of the shapes); penetrating, no nearby direction separates
        # more.
        assert separation(sets, a, b, R.matrix(), p, n) == pytest.approx(d, abs=1e-9)
        nearby = n + 0.05 * rng.normal(size=(100, 3))
        nearby /= np.linalg.norm(nearby, axis=1)[:, None]
        assert max(separation(sets, a, b, R.matrix(), p, m) for m in nearby) <= d + 1e-12
        signs.add(bool(d < 0))
    assert signs == {True, False}, "both apart and penetrating poses were drawn"


def test_hill_climbing_finds_the_farthest_vertex(scene):
    *_, table = scene
    rng = np.random.default_rng(0)
    lo, hi = table.start[0], table.start[1]
    for _ in range(200):
        d = rng.normal(size=3)
        i = support_index(table.vertices, lo, hi, table.adjacency_start, table.adjacency,
                           d[0], d[1], d[2], lo + rng.integers(hi - lo))
        assert table.vertices[i] @ d == pytest.approx((table.vertices[lo:hi] @ d).max(),
                                                      abs=1e-15)


def test_far_pairs_and_groups(scene):
    """Pairs beyond max_distance give no answer; a group's answer is its nearest pair."""
    *_, table = scene
    names = list(SHAPES)
    link, tip, handle = names.index("link"), names.index("tip"), names.index("handle")
    R_PB = np.array([np.eye(3)] * 3)
    p_PB = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.05], [0.0, 0.0, -0.03]])
    # The handle (half height 11 mm) against the link 50 mm above (half height 27 mm) and
    # the tip 30 mm below (radius 12 mm): gaps of 12 mm and 7 mm.
    pairs = np.array([[handle, link, 0, 1, 0], [handle, tip, 0, 2, 0], [handle, link, 0, 1, 1]])
    distance, *_, failed = table.nearest(pairs, np.ones(2, bool), R_PB, p_PB, np.inf)
    np.testing.assert_allclose(distance, [0.007, 0.012], atol=1e-12)
    distance, *_ = table.nearest(pairs, np.ones(2, bool), R_PB, p_PB, 0.01)
    assert distance[0] == pytest.approx(0.007) and distance[1] == np.inf
    distance, *_ = table.nearest(pairs, np.array([False, True]), R_PB, p_PB, np.inf)
    assert distance[0] == np.inf and distance[1] == pytest.approx(0.012)
    assert not failed.any()


def test_cores_without_volume_fail_for_drake_to_answer():
    table = ShapeTable([convex_set(Sphere(0.01), RigidTransform())] * 2)
    R_PB = np.array([np.eye(3)] * 2)
    distance, *_, failed = table.nearest(np.array([[0, 1, 0, 1, 0]]), np.ones(1, bool), R_PB,
                                         np.zeros((2, 3)), np.inf)
    assert failed[0] and distance[0] == np.inf
    # Apart, the same spheres are answered.
    distance, *_, failed = table.nearest(np.array([[0, 1, 0, 1, 0]]), np.ones(1, bool), R_PB,
                                         np.array([[0.0, 0.0, 0.0], [0.03, 0.0, 0.0]]), np.inf)
    assert not failed[0] and distance[0] == pytest.approx(0.01, abs=1e-12)


def test_shapes_without_a_hull_are_not_supported():
    assert convex_set(Cylinder(0.01, 0.02), RigidTransform()) is None
    assert convex_set(Ellipsoid(0.01, 0.02, 0.03), RigidTransform()) is None


@pytest.mark.parametrize("name", ["power_grasp", "fingertip_grasp"])
def test_the_model_answers_as_scene_graph(name):
    """The estimator's queries, compiled and through SceneGraph, on the scenario's own
    shapes (the bottle's hull, the brush's boxes) with the hand closing on the object."""
    _, scenario = load_scenario(name)
    setup = estimation_setup(scenario)
    compiled, reference = EstimatorModel(setup), EstimatorModel(setup, False)
    X_PO = scenario.object.X_PO.GetDeterministicValue()
    rng = np.random.default_rng(1)
    compared = 0
    for closing in np.linspace(0.0, 1.2, 7):
        q = closing * np.ones(compiled.num_joints) + rng.normal(scale=0.05,
                                                                 size=compiled.num_joints)
        for model in (compiled, reference):
            model.set_configuration(q, X_PO)
        near = compiled.link_object_distances(0.01)
        assert [d.link for d in near] == [d.link for d in reference.link_object_distances(0.01)]
        for ours, theirs in zip(near, reference.link_object_distances(0.01), strict=True):
            assert ours.distance == pytest.approx(theirs.distance, abs=1e-4)
            np.testing.assert_allclose(ours.n_P, theirs.n_P, atol=0.05)
            # The link's witness point, kept in the link's frame, is where the link is.
            positions, _ = compiled.finger_points([ours.link], ours.p_LCf[None])
            np.testing.assert_allclose(positions[0], ours.p_PCf, atol=1e-12)
        links = [d.link for d in near]
        for ours, theirs in zip(compiled.link_gaps(links), reference.link_gaps(links),
                                strict=True):
            assert ours.distance == pytest.approx(theirs.distance, abs=1e-4)
        compared += len(near)
    assert compared >= 5
    assert compiled.distance_fallbacks == 0
