"""The compiled signed distance (GJK, EPA) against SceneGraph's, and against its own
certificate: the separation along the returned normal. The cylinder's and the ellipsoid's
polytopes against their exact shapes' support functions."""

import dataclasses as dc

import numpy as np
import pytest
from pydrake.geometry import (
    Box,
    Capsule,
    Convex,
    Cylinder,
    Ellipsoid,
    HalfSpace,
    ProximityProperties,
    Sphere,
)
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
from pydrake.multibody.tree import SpatialInertia
from pydrake.systems.framework import DiagramBuilder
from scipy.optimize import minimize

from drake_inhand.model.convex_distance import (
    CYLINDER_ERROR,
    ELLIPSOID_ERROR,
    ShapeTable,
    convex_set,
)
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
    # The bottle's radius and length, and an ellipsoid of three unequal semi-axes.
    "cylinder": Cylinder(0.032, 0.17),
    "ellipsoid": Ellipsoid(0.02, 0.03, 0.045),
}
PAIRS = [("bottle", "link"), ("bottle", "tip"), ("bottle", "capsule"), ("bottle", "handle"),
         ("handle", "link"), ("handle", "tip"), ("handle", "capsule"), ("link", "tip"),
         ("tip", "handle"), ("capsule", "link"), ("big_bottle", "link")]
# Polytopes of curved shapes against hand links, and each other.
CURVED_PAIRS = [("cylinder", "link"), ("cylinder", "tip"), ("cylinder", "capsule"),
                ("ellipsoid", "link"), ("ellipsoid", "tip"), ("ellipsoid", "capsule"),
                ("link", "cylinder"), ("cylinder", "ellipsoid")]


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


def test_shapes_without_a_bounded_polytope_are_not_supported():
    assert convex_set(HalfSpace(), RigidTransform()) is None


def support(shape, n):
    """The exact shape's support function h(n) = max over the shape of n·x, in its frame."""
    if isinstance(shape, Cylinder):
        return shape.radius() * np.hypot(n[0], n[1]) + shape.length() / 2.0 * abs(n[2])
    if isinstance(shape, Ellipsoid):
        return np.linalg.norm(n * [shape.a(), shape.b(), shape.c()])
    if isinstance(shape, Box):
        return np.abs(n) @ [shape.width(), shape.depth(), shape.height()] / 2.0
    if isinstance(shape, Sphere):
        return shape.radius()
    return shape.radius() + shape.length() / 2.0 * abs(n[2])  # Capsule


def error_bound(shape):
    """convex_set's stated bound on its polytope's distance from the exact shape (0: exact)."""
    if isinstance(shape, Cylinder):
        return CYLINDER_ERROR * shape.radius()
    if isinstance(shape, Ellipsoid):
        return ELLIPSOID_ERROR * max(shape.a(), shape.b(), shape.c())
    return 0.0


def exact_separation(A, B, R_AB, p_AB, n):
    """min over B of n·x − max over A of n·x for the exact shapes (A at the origin): at
    most their signed distance for every unit n, equal to it at the best n."""
    n = n / np.linalg.norm(n)
    return n @ p_AB - support(B, -(R_AB.T @ n)) - support(A, n)


def exact_distance(A, B, R_AB, p_AB, n):
    """The exact shapes' signed distance: their separation maximised over n from ``n``."""
    return -minimize(lambda m: -exact_separation(A, B, R_AB, p_AB, m), n, method="Nelder-Mead",
                     options={"xatol": 1e-10, "fatol": 1e-13, "maxiter": 4000}).fun


def surface_error(shape, x):
    """How far x (in the shape's frame) is off the exact surface, up to a bound: the exact
    distance, or for the ellipsoid how far x lies between its copies scaled about its centre
    (that, times the largest semi-axis, bounds the distance)."""
    if isinstance(shape, Cylinder):
        radial, axial = np.hypot(x[0], x[1]) - shape.radius(), abs(x[2]) - shape.length() / 2
        if radial > 0 and axial > 0:
            return np.hypot(radial, axial)
        return abs(max(radial, axial)) if max(radial, axial) < 0 else max(radial, axial)
    if isinstance(shape, Ellipsoid):
        axes = np.array([shape.a(), shape.b(), shape.c()])
        return abs(np.linalg.norm(x / axes) - 1.0) * axes.max()
    if isinstance(shape, Box):
        q = np.abs(x) - [shape.width() / 2, shape.depth() / 2, shape.height() / 2]
        return abs(np.linalg.norm(np.maximum(q, 0.0)) + min(q.max(), 0.0))
    if isinstance(shape, Sphere):
        return abs(np.linalg.norm(x) - shape.radius())
    z = np.clip(x[2], -shape.length() / 2, shape.length() / 2)
    return abs(np.linalg.norm(x - [0.0, 0.0, z]) - shape.radius())  # Capsule


@pytest.mark.parametrize("shape", [Cylinder(0.05, 0.1), Cylinder(0.004, 0.09),
                                   Ellipsoid(0.05, 0.05, 0.05), Ellipsoid(0.05, 0.01, 0.03)],
                         ids=["cylinder", "thin_cylinder", "sphere_ellipsoid", "ellipsoid"])
def test_curved_polytopes_are_within_their_bound(shape):
    """Every vertex lies within the bound of the exact surface, and the support function (so
    every signed distance) is within it, as much outside the shape as inside."""
    X_BG = RigidTransform(RollPitchYaw(0.3, -0.2, 1.1), [0.01, -0.02, 0.03])
    convex = convex_set(shape, X_BG)
    bound = error_bound(shape)
    # The bound of the docstring: 0.02 mm for a cylinder, 0.05 mm for an ellipsoid, of 5 cm.
    assert bound <= (2e-5 if isinstance(shape, Cylinder) else 5e-5)
    assert convex.shape is shape and convex.X_BG is X_BG and convex.radius == 0.0
    vertices_G = X_BG.inverse().multiply(convex.vertices.T).T
    assert max(surface_error(shape, v) for v in vertices_G) <= bound * (1 + 1e-9)
    rng = np.random.default_rng(2)
    directions = rng.normal(size=(20000, 3))
    directions /= np.linalg.norm(directions, axis=1)[:, None]
    deviation = ((vertices_G @ directions.T).max(axis=0)
                 - [support(shape, n) for n in directions])
    assert np.abs(deviation).max() <= bound * (1 + 1e-9)
    assert deviation.max() > 0.25 * bound and deviation.min() < -0.25 * bound
    # The edges are the hull's: hill-climbing from any vertex finds the farthest one.
    table = ShapeTable([convex])
    for d in directions[:300]:
        i = support_index(table.vertices, 0, len(convex.vertices), table.adjacency_start,
                          table.adjacency, d[0], d[1], d[2], rng.integers(len(convex.vertices)))
        assert table.vertices[i] @ d == pytest.approx((table.vertices @ d).max(), abs=1e-15)


@pytest.mark.parametrize("pair", CURVED_PAIRS, ids=["-".join(p) for p in CURVED_PAIRS])
def test_curved_shapes_answer_as_the_exact_shapes(scene, pair):
    """Against hand links (separated and penetrating): the distance is the exact shapes' and
    SceneGraph's within the polytopes' bound; the witness points lie on the exact surfaces
    within it, and the normal separates the exact shapes by the distance within it.

    Where SceneGraph is further off the exact shapes than that (its GJK/EPA on an ellipsoid
    stops up to about 1 mm off), the exact shapes decide."""
    plant, scene_graph, diagram, context, bodies, geometries, sets, table = scene
    plant_context = plant.GetMyMutableContextFromRoot(context)
    names = list(SHAPES)
    a, b = names.index(pair[0]), names.index(pair[1])
    A, B = SHAPES[pair[0]], SHAPES[pair[1]]
    bound = error_bound(A) + error_bound(B)
    rng = np.random.default_rng(a * 10 + b)
    signs, scene_graph_off = set(), 0
    for _ in range(60):
        R = RollPitchYaw(rng.uniform(-np.pi, np.pi, 3)).ToRotationMatrix()
        p = rng.uniform(-1.0, 1.0, 3) * [0.06, 0.06, 0.1]
        plant.SetFreeBodyPose(plant_context, bodies[pair[0]], RigidTransform())
        plant.SetFreeBodyPose(plant_context, bodies[pair[1]], RigidTransform(R, p))
        query = scene_graph.get_query_output_port().Eval(
            scene_graph.GetMyContextFromRoot(context))
        theirs = query.ComputeSignedDistancePairClosestPoints(geometries[pair[0]],
                                                              geometries[pair[1]])
        distance, on_a, on_b, n, failed = table.nearest(
            np.array([[a, b, 0, 1, 0]]), np.ones(1, bool), np.array([np.eye(3), R.matrix()]),
            np.array([np.zeros(3), p]), np.inf)
        assert not failed[0]
        d, n = distance[0], n[0]
        exact = exact_distance(A, B, R.matrix(), p, n)
        assert d == pytest.approx(exact, abs=bound + 1e-8)
        if abs(theirs.distance - exact) <= 1e-4:
            assert d == pytest.approx(theirs.distance, abs=bound + 1e-4)
        else:
            scene_graph_off += 1
        # The normal: the exact shapes' separation along it is the distance within the bound
        # (so within twice the bound of the exact shapes' best).
        assert exact_separation(A, B, R.matrix(), p, n) >= d - bound - 1e-9
        np.testing.assert_allclose(on_b[0] - on_a[0], d * n, atol=1e-9)
        assert surface_error(A, on_a[0]) <= error_bound(A) * (1 + 1e-9) + 1e-12
        assert surface_error(B, R.matrix().T @ (on_b[0] - p)) <= (
            error_bound(B) * (1 + 1e-9) + 1e-12)
        signs.add(bool(d < 0))
    assert signs == {True, False}, "both apart and penetrating poses were drawn"
    assert scene_graph_off <= 3


def closing_hand(models, X_PO, closings):
    """Sets every model to the object at X_PO and the hand closing: each joint at each of
    ``closings`` (rad) plus 0.05 rad of noise (seeded); yields after each configuration."""
    rng = np.random.default_rng(1)
    m = models[0].num_joints
    for closing in closings:
        q = closing * np.ones(m) + rng.normal(scale=0.05, size=m)
        for model in models:
            model.set_configuration(q, X_PO)
        yield q


@pytest.mark.parametrize("name", ["power_grasp", "fingertip_grasp"])
def test_the_model_answers_as_scene_graph(name):
    """The estimator's queries, compiled and through SceneGraph, on the scenario's own
    shapes (the bottle's hull, the brush's boxes) with the hand closing on the object."""
    _, scenario = load_scenario(name)
    setup = estimation_setup(scenario)
    compiled, reference = EstimatorModel(setup), EstimatorModel(setup, False)
    X_PO = scenario.object.X_PO.GetDeterministicValue()
    compared = 0
    for _ in closing_hand((compiled, reference), X_PO, np.linspace(0.0, 1.2, 7)):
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


CYLINDER_SDF = """<?xml version="1.0"?>
<sdf version="1.9">
  <model name="bottle">
    <link name="bottle">
      <inertial><mass>0.25</mass><inertia><ixx>5.2e-4</ixx><ixy>0</ixy><ixz>0</ixz>
        <iyy>5.2e-4</iyy><iyz>0</iyz><izz>1.3e-4</izz></inertia></inertial>
      <collision name="collision"><pose>0 0 0.012 0 0 0</pose>
        <geometry>{}</geometry></collision>
    </link>
  </model>
</sdf>
"""


@pytest.mark.parametrize("geometry", [
    "<cylinder><radius>0.032</radius><length>0.17</length></cylinder>",
    "<ellipsoid><radii>0.032 0.035 0.085</radii></ellipsoid>"], ids=["cylinder", "ellipsoid"])
def test_a_curved_object_is_compiled_and_answers_as_scene_graph(tmp_path, geometry):
    """An object of the bottle's size made of a cylinder or an ellipsoid: the estimator's
    model queries it compiled (no fallback) and agrees with SceneGraph as for the bottle."""
    path = tmp_path / "object.sdf"
    path.write_text(CYLINDER_SDF.format(geometry))
    _, scenario = load_scenario("power_grasp")
    setup = dc.replace(estimation_setup(scenario), object_model=path.as_uri())
    compiled, reference = EstimatorModel(setup), EstimatorModel(setup, False)
    assert compiled._shapes is not None
    X_PO = scenario.object.X_PO.GetDeterministicValue()
    compared = 0
    for _ in closing_hand((compiled, reference), X_PO, np.linspace(0.3, 1.2, 6)):
        near = compiled.link_object_distances(0.01)
        theirs = {d.link: d for d in reference.link_object_distances(0.01)}
        for ours in near:
            if ours.link in theirs:
                assert ours.distance == pytest.approx(theirs[ours.link].distance, abs=2e-4)
            else:  # at the edge of max_distance, within the bounds
                assert ours.distance > 0.01 - 2e-4
        links = [d.link for d in near]
        distances, *_ = compiled.link_gap_arrays(links)
        for ours, gap in zip(distances, reference.link_gaps(links), strict=True):
            assert ours == pytest.approx(gap.distance, abs=2e-4)
        compared += len(near)
    assert compared >= 5
    assert compiled.distance_fallbacks == 0
