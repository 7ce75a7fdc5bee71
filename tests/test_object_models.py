"""Tests of drake_inhand.model.object_models: committed files, mesh mass properties, SDF masses."""

import collections

import numpy as np
import pytest
from pydrake.geometry import Mesh
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import CalcSpatialInertia

from drake_inhand.model import object_models
from drake_inhand.model.model_files import MODELS_PACKAGE, configure_parser

BOTTLE_OBJ = object_models.OBJECTS_DIR / "bottle.obj"
BOTTLE_MASS = 0.25


def read_obj(path):
    """(V, 3) vertices and (F, 3) zero-based faces of a triangle OBJ file."""
    vertices, faces = [], []
    for line in path.read_text().splitlines():
        fields = line.split()
        if fields and fields[0] == "v":
            vertices.append([float(x) for x in fields[1:4]])
        elif fields and fields[0] == "f":
            faces.append([int(index.split("/")[0]) - 1 for index in fields[1:]])
    return np.array(vertices), np.array(faces, dtype=int)


def unit_cube_mesh(side, corner):
    """Cube [corner, corner + side]³ as 12 outward (counter-clockwise) triangles."""
    vertices = corner + side * np.array(
        [[x, y, z] for x in (0.0, 1.0) for y in (0.0, 1.0) for z in (0.0, 1.0)]
    )
    # Vertex index = 4x + 2y + z. Two triangles per face, normals outward.
    faces = np.array([
        [0, 1, 3], [0, 3, 2],  # x = 0
        [4, 6, 7], [4, 7, 5],  # x = 1
        [0, 4, 5], [0, 5, 1],  # y = 0
        [2, 3, 7], [2, 7, 6],  # y = 1
        [0, 2, 6], [0, 6, 4],  # z = 0
        [1, 5, 7], [1, 7, 3],  # z = 1
    ])
    return vertices, faces


def test_committed_object_files_equal_the_generator_output():
    expected = object_models.all_object_files()
    committed = sorted(path.name for path in object_models.OBJECTS_DIR.iterdir())
    hint = "regenerate with: python -m drake_inhand.model.object_models"
    assert committed == sorted(expected), f"models/objects holds other files; {hint}"
    for name, text in expected.items():
        assert (object_models.OBJECTS_DIR / name).read_text() == text, (
            f"models/objects/{name} differs from drake_inhand.model.object_models; {hint}"
        )


@pytest.mark.parametrize(
    "side, corner", [(1.0, np.zeros(3)), (2.0, np.zeros(3)), (0.5, np.array([3.0, -1.0, 2.0]))]
)
def test_mesh_mass_properties_of_a_cube(side, corner):
    vertices, faces = unit_cube_mesh(side, corner)
    density = 1.0
    mass, com, inertia = object_models.mesh_mass_properties(vertices, faces, density)
    # Solid cube: m = ρ s³, centre at the middle, I = m s² / 6 about each axis.
    assert mass == pytest.approx(side**3, rel=1e-12)
    np.testing.assert_allclose(com, corner + 0.5 * side, atol=1e-12)
    np.testing.assert_allclose(inertia, side**5 / 6.0 * np.eye(3), atol=1e-12)


def test_mesh_mass_properties_scale_with_density():
    vertices, faces = unit_cube_mesh(1.0, np.zeros(3))
    mass, _, inertia = object_models.mesh_mass_properties(vertices, faces, 700.0)
    assert mass == pytest.approx(700.0, rel=1e-12)
    np.testing.assert_allclose(inertia, 700.0 / 6.0 * np.eye(3), rtol=1e-12, atol=1e-10)


def test_bottle_mesh_is_closed_with_consistent_outward_winding():
    vertices, faces = read_obj(BOTTLE_OBJ)
    directed_edges = collections.Counter(
        (int(face[i]), int(face[(i + 1) % 3])) for face in faces for i in range(3)
    )
    undirected = collections.Counter(frozenset(edge) for edge in directed_edges.elements())
    assert set(undirected.values()) == {2}, "an edge is not shared by exactly two faces"
    # Consistent winding: each edge is walked once in each direction.
    assert set(directed_edges.values()) == {1}
    assert all((b, a) in directed_edges for a, b in directed_edges)
    mass, _, _ = object_models.mesh_mass_properties(vertices, faces, 1.0)
    assert mass > 0.0, "faces wind inward (negative volume)"
    # Roughly a 17 cm bottle of 3 cm radius: about 0.46 litres.
    assert 4e-4 < mass < 5e-4


def test_bottle_frame_is_at_the_centre_of_mass_with_inertia_symmetric_about_z():
    vertices, faces = read_obj(BOTTLE_OBJ)
    volume, com, inertia = object_models.mesh_mass_properties(vertices, faces, 1.0)
    # The OBJ stores vertices to 1e-6 m, which moves the mesh's own centre by ~3e-7 m.
    np.testing.assert_allclose(com, np.zeros(3), atol=1e-6)
    assert inertia[0, 0] == pytest.approx(inertia[1, 1], rel=1e-9)
    off_diagonal = inertia - np.diag(np.diag(inertia))
    assert np.abs(off_diagonal).max() < 1e-12 * inertia[0, 0]
    # A tall bottle turns more easily about its axis than across it.
    assert inertia[2, 2] < inertia[0, 0]


def test_bottle_mass_properties_equal_drakes_mesh_inertia():
    vertices, faces = read_obj(BOTTLE_OBJ)
    density = 1000.0
    mass, com, inertia = object_models.mesh_mass_properties(vertices, faces, density)
    M_BBo = CalcSpatialInertia(Mesh(str(BOTTLE_OBJ)), density)
    assert mass == pytest.approx(M_BBo.get_mass(), rel=1e-6)
    np.testing.assert_allclose(com, M_BBo.get_com(), atol=1e-6 * 0.1)
    I_BBcm = M_BBo.Shift(M_BBo.get_com()).CalcRotationalInertia().CopyToFullMatrix3()
    np.testing.assert_allclose(inertia, I_BBcm, rtol=1e-6, atol=1e-6 * np.abs(I_BBcm).max())


def load_object_body(name):
    plant = MultibodyPlant(0.0)
    parser = Parser(plant)
    configure_parser(parser)
    parser.AddModelsFromUrl(f"package://{MODELS_PACKAGE}/objects/{name}.sdf")
    plant.Finalize()
    return plant.GetBodyByName(name)


@pytest.mark.parametrize("name, mass", [("bottle", 0.25), ("brush", 0.08), ("block", 0.12)])
def test_object_sdf_loads_with_intended_mass_and_com_at_the_body_origin(name, mass):
    body = load_object_body(name)
    assert body.default_mass() == pytest.approx(mass, rel=1e-9)
    np.testing.assert_allclose(body.default_com(), np.zeros(3), atol=1e-9)


def test_bottle_sdf_inertia_is_the_mesh_inertia_at_its_mass():
    body = load_object_body("bottle")
    I_BBcm = body.default_rotational_inertia().CopyToFullMatrix3()
    volume = CalcSpatialInertia(Mesh(str(BOTTLE_OBJ)), 1.0).get_mass()
    M_BBo = CalcSpatialInertia(Mesh(str(BOTTLE_OBJ)), BOTTLE_MASS / volume)
    expected = M_BBo.Shift(M_BBo.get_com()).CalcRotationalInertia().CopyToFullMatrix3()
    # The SDF's inertia comes from the unrounded mesh; the OBJ's 1e-6 m rounding of ~1 cm
    # radii changes it by ~1e-5 relative.
    np.testing.assert_allclose(I_BBcm, expected, rtol=1e-4, atol=1e-4 * expected.max())
