"""Tests of the STL->OBJ converter and the generated, Drake-ready Allegro hand model."""

from __future__ import annotations

import contextlib
import logging
import os
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
from pydrake.geometry import Mesh, Role, SceneGraph
from pydrake.math import RigidTransform
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import RevoluteJoint

from drake_inhand.model import model_files as models
from drake_inhand.model.mesh_convert import read_stl, stl_to_obj

# A unit square in z=0 as two triangles sharing the edge (1,0,0)-(0,1,0), plus a triangle
# that collapses to a segment (two equal corners) and must be dropped.
SQUARE_TRIANGLES = np.array(
    [
        [[0, 0, 0], [1, 0, 0], [0, 1, 0]],
        [[1, 0, 0], [1, 1, 0], [0, 1, 0]],
    ],
    dtype=float,
)
COLLAPSED_TRIANGLE = np.array([[[0, 0, 0], [0, 0, 0], [1, 1, 0]]], dtype=float)


def binary_stl_bytes(triangles: np.ndarray, header: bytes) -> bytes:
    record = np.dtype([("normal", "<f4", (3,)), ("vertices", "<f4", (3, 3)), ("attr", "<u2")])
    data = np.zeros(len(triangles), dtype=record)
    data["normal"] = [0.0, 0.0, 1.0]
    data["vertices"] = triangles
    count = np.array([len(triangles)], dtype="<u4").tobytes()
    return header.ljust(80, b" ") + count + data.tobytes()


def ascii_stl_text(triangles: np.ndarray) -> str:
    lines = ["solid square"]
    for triangle in triangles:
        lines += ["  facet normal 0 0 1", "    outer loop"]
        lines += [f"      vertex {x:e} {y:e} {z:e}" for x, y, z in triangle]
        lines += ["    endloop", "  endfacet"]
    return "\n".join(lines + ["endsolid square"]) + "\n"


def assert_is_square(mesh) -> None:
    # Shared corners merged: 4 vertices, not 6; the collapsed triangle is gone.
    vertices, faces = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    assert vertices.shape == (4, 3)
    assert faces.shape == (2, 3)
    assert faces.dtype.kind == "i"
    np.testing.assert_array_equal(vertices[faces], SQUARE_TRIANGLES)


def test_read_binary_stl_merges_shared_corners(tmp_path):
    path = tmp_path / "square.stl"
    # Header starting with "solid", as some CAD exporters write: must still read as binary.
    triangles = np.concatenate([SQUARE_TRIANGLES, COLLAPSED_TRIANGLE])
    path.write_bytes(binary_stl_bytes(triangles, header=b"solid exported by CAD"))
    assert_is_square(read_stl(path))


def test_read_ascii_stl_merges_shared_corners(tmp_path):
    path = tmp_path / "square.stl"
    path.write_text(ascii_stl_text(np.concatenate([SQUARE_TRIANGLES, COLLAPSED_TRIANGLE])))
    assert_is_square(read_stl(path))


def test_corners_closer_than_the_rounding_merge(tmp_path):
    path = tmp_path / "square.stl"
    nudged = SQUARE_TRIANGLES.copy()
    nudged[1, 0, 1] = 2e-10  # the shared corner (1, 0, 0), 0.2 nm off in the second triangle
    path.write_text(ascii_stl_text(nudged))
    assert len(read_stl(path).vertices) == 4
    assert len(read_stl(path, decimals=12).vertices) == 5


def test_truncated_binary_stl_raises_naming_the_file(tmp_path):
    path = tmp_path / "cut_short.stl"
    path.write_bytes(binary_stl_bytes(SQUARE_TRIANGLES, header=b"binary")[:-7])
    # 2*50 = 100 bytes of triangles announced, 93 present.
    with pytest.raises(ValueError, match=r"cut_short\.stl: truncated or corrupt binary.*93 vs 100"):
        read_stl(path)
    path.write_bytes(b"tiny")
    with pytest.raises(ValueError, match=r"cut_short\.stl: truncated or corrupt binary STL"):
        read_stl(path)
    path.write_bytes(binary_stl_bytes(np.full((1, 3, 3), np.nan), header=b"binary"))
    with pytest.raises(ValueError, match=r"cut_short\.stl: STL has non-finite"):
        read_stl(path)


def test_truncated_ascii_stl_raises_naming_the_file(tmp_path):
    path = tmp_path / "cut_text.stl"
    text = ascii_stl_text(SQUARE_TRIANGLES)
    path.write_text(text[: text.rindex("endsolid")])
    with pytest.raises(ValueError, match=r"cut_text\.stl: STL holds no triangles"):
        read_stl(path)
    path.write_text(text.replace("vertex 1.000000e+00 1.000000e+00", "vertex 1.0 oops"))
    with pytest.raises(ValueError, match=r"cut_text\.stl: corrupt ASCII STL"):
        read_stl(path)


def test_stl_to_obj_writes_one_based_faces_rounded_and_without_normals(tmp_path):
    source = tmp_path / "square.stl"
    triangles = SQUARE_TRIANGLES + [0.1, 0.2, 0.3]  # 0.1 is not exact in float32
    source.write_bytes(binary_stl_bytes(triangles, header=b"binary"))
    target = tmp_path / "square.obj"
    stl_to_obj(source, target)
    lines = target.read_text().splitlines()
    v_lines = [line.split() for line in lines if line.startswith("v ")]
    f_lines = [line.split() for line in lines if line.startswith("f ")]
    vertices = np.array([v[1:] for v in v_lines], dtype=float)
    faces = np.array([f[1:] for f in f_lines], dtype=int) - 1
    assert vertices.shape == (4, 3) and faces.shape == (2, 3)
    # The file's float32 corners, written rounded to 9 decimal places.
    written = np.round(triangles.astype(np.float32).astype(float), 9)
    np.testing.assert_array_equal(vertices[faces], written)
    assert not any(line.startswith(("vn ", "vt ", "mtllib")) for line in lines)


@contextlib.contextmanager
def captured_drake_warnings():
    """Collects the warnings Drake's C++ code logs (pydrake routes spdlog to logging)."""
    records: list[logging.LogRecord] = []

    class ListHandler(logging.Handler):
        def emit(self, record: logging.LogRecord) -> None:
            records.append(record)

    logger = logging.getLogger("drake")
    handler = ListHandler(level=logging.WARNING)
    old_level = logger.level
    # pydrake mirrors this level into spdlog, so a higher level would mute C++ warnings.
    if logger.getEffectiveLevel() > logging.WARNING:
        logger.setLevel(logging.WARNING)
    logger.addHandler(handler)
    try:
        yield records
    finally:
        logger.removeHandler(handler)
        logger.setLevel(old_level)


BAD_INERTIA_URDF = """<?xml version="1.0"?>
<robot name="bad">
  <link name="body">
    <inertial>
      <mass value="1"/>
      <inertia ixx="1" iyy="1" izz="3" ixy="0" ixz="0" iyz="0"/>
    </inertial>
  </link>
</robot>
"""


def test_drake_parser_warnings_reach_the_capture():
    # Guards the no-warnings test below: if Drake's log stopped reaching Python logging,
    # this fails instead of that test passing vacuously.
    plant = MultibodyPlant(0.0)
    with captured_drake_warnings() as warnings:
        Parser(plant).AddModelsFromString(BAD_INERTIA_URDF, "urdf")
    messages = [record.getMessage() for record in warnings]
    assert len(messages) == 1, messages
    assert "triangle inequality" in messages[0]


@pytest.fixture
def cache(tmp_path, monkeypatch) -> Path:
    monkeypatch.setenv("DRAKE_INHAND_CACHE", str(tmp_path / "cache"))
    return tmp_path / "cache"


def load_hand(**parameters):
    """Returns (plant, scene_graph, model_instance, drake warnings) for the Allegro hand."""
    plant = MultibodyPlant(0.001)
    scene_graph = SceneGraph()
    plant.RegisterAsSourceForSceneGraph(scene_graph)
    parser = Parser(plant)
    models.configure_parser(parser, **parameters)
    with captured_drake_warnings() as warnings:
        (hand,) = parser.AddModels(url=models.ALLEGRO_URL)
        palm = plant.GetFrameByName(models.ALLEGRO_PALM_BODY_NAME, hand)
        plant.WeldFrames(plant.world_frame(), palm, RigidTransform())
        plant.Finalize()
    return plant, scene_graph, hand, [record.getMessage() for record in warnings]


def test_generated_allegro_loads_without_warnings_with_pd_actuators(cache):
    damping, kp, kd = 0.2, 2.5, 0.05
    plant, _, hand, warnings = load_hand(damping=damping, kp=kp, kd=kd)
    assert warnings == []

    joints = [plant.get_joint(index) for index in plant.GetJointIndices(hand)]
    revolute = [joint for joint in joints if isinstance(joint, RevoluteJoint)]
    assert [joint.name() for joint in revolute] == list(models.ALLEGRO_JOINT_NAMES)
    assert [joint.position_start() for joint in revolute] == list(range(16))
    assert plant.num_positions() == plant.num_velocities() == 16
    assert [joint.default_damping() for joint in revolute] == [damping] * 16

    actuators = [plant.get_joint_actuator(i) for i in plant.GetJointActuatorIndices(hand)]
    assert plant.num_actuators() == 16
    assert [actuator.joint().name() for actuator in actuators] == list(models.ALLEGRO_JOINT_NAMES)
    assert [actuator.name() for actuator in actuators] == [
        f"{name}_actuator" for name in models.ALLEGRO_JOINT_NAMES
    ]
    assert all(actuator.has_controller() for actuator in actuators)
    gains = [actuator.get_controller_gains() for actuator in actuators]
    assert [(gain.p, gain.d) for gain in gains] == [(kp, kd)] * 16
    # Upstream's <limit effort="15"> becomes the actuator's limit.
    assert [actuator.effort_limit() for actuator in actuators] == [15.0] * 16


def test_generated_allegro_inertias_are_collision_shape_inertias(cache):
    plant, _, hand, _ = load_hand()
    # link_1.0: upstream mass 0.065 kg kept, collision box 0.0196 x 0.0275 x 0.054 m.
    link = plant.GetBodyByName("link_1.0", hand)
    mass, (a, b, c) = 0.065, (0.0196, 0.0275, 0.054)
    assert link.default_mass() == pytest.approx(mass)
    expected = mass / 12 * np.diag([b * b + c * c, a * a + c * c, a * a + b * b])
    np.testing.assert_allclose(
        link.default_rotational_inertia().CopyToFullMatrix3(), expected, rtol=1e-8, atol=0
    )
    # Fingertip: solid sphere of radius 0.012 m, mass 0.0168 kg.
    tip = plant.GetBodyByName("link_3.0_tip", hand)
    np.testing.assert_allclose(
        tip.default_rotational_inertia().CopyToFullMatrix3(),
        0.4 * 0.0168 * 0.012**2 * np.eye(3),
        rtol=1e-8,
    )
    total_mass = sum(plant.get_body(i).default_mass() for i in plant.GetBodyIndices(hand))
    # Upstream masses: palm 0.4154 + 3 fingers (0.0119+0.065+0.0355+0.0096+0.0168)
    # + thumb (0.0176+0.0119+0.038+0.0388+0.0168).
    assert total_mass == pytest.approx(0.4154 + 3 * 0.1388 + 0.1231, abs=1e-9)


def test_generated_allegro_visuals_are_existing_obj_meshes(cache):
    plant, scene_graph, hand, _ = load_hand()
    inspector = scene_graph.model_inspector()
    visuals = []
    for body_index in plant.GetBodyIndices(hand):
        frame_id = plant.GetBodyFrameIdOrThrow(body_index)
        visuals += [
            inspector.GetShape(geometry_id)
            for geometry_id in inspector.GetGeometries(frame_id, Role.kIllustration)
        ]
    # Palm, 16 finger links, 4 fingertips.
    assert len(visuals) == 21
    assert all(isinstance(shape, Mesh) for shape in visuals)
    paths = [Path(shape.source().path()) for shape in visuals]
    assert {path.suffix for path in paths} == {".obj"}
    assert all(path.is_file() for path in paths)
    assert all(path.is_relative_to(cache) for path in paths)

    # The OBJ holds the upstream STL's merged mesh.
    source = models.allegro_source_dir() / "meshes" / "link_1.0.STL"
    mesh = read_stl(source)
    vertices, faces = mesh.vertices, mesh.faces
    obj_lines = (next(p for p in paths if p.name == "link_1.0.obj")).read_text().splitlines()
    assert sum(line.startswith("v ") for line in obj_lines) == len(vertices)
    assert sum(line.startswith("f ") for line in obj_lines) == len(faces)


def test_generated_urdf_has_no_friction_and_no_stl(cache):
    urdf = models.ensure_allegro_model()
    robot = ET.parse(urdf).getroot()
    assert [d.get("friction") for d in robot.iter("dynamics")] == [None] * 16
    filenames = [mesh.get("filename") for mesh in robot.iter("mesh")]
    assert len(filenames) == 21
    assert all(name.startswith("package://drake_inhand_allegro/meshes/") for name in filenames)
    assert all(name.endswith(".obj") for name in filenames)


def test_second_call_reuses_the_cache(cache, monkeypatch):
    urdf = models.ensure_allegro_model()
    assert urdf.parent.parent == cache
    mtimes = {path: path.stat().st_mtime_ns for path in urdf.parent.rglob("*")}

    def must_not_generate(*args, **kwargs):
        raise AssertionError("the cached model was generated again")

    monkeypatch.setattr(models, "_write_allegro_model", must_not_generate)
    assert models.ensure_allegro_model() == urdf
    assert {path: path.stat().st_mtime_ns for path in urdf.parent.rglob("*")} == mtimes
    # Only the finished model is left in the cache: no temporary build folders.
    assert [path.name for path in cache.iterdir()] == [urdf.parent.name]


def test_other_parameters_get_their_own_cache_folder(cache):
    default = models.ensure_allegro_model()
    stiffer = models.ensure_allegro_model(damping=0.5)
    assert stiffer.parent != default.parent
    damping = {d.get("damping") for d in ET.parse(stiffer).getroot().iter("dynamics")}
    assert damping == {"0.5"}
    with pytest.raises(ValueError, match="damping must be finite and >= 0, got -1"):
        models.ensure_allegro_model(damping=-1.0)


def test_a_copy_finished_meanwhile_by_another_process_is_kept(cache, monkeypatch):
    write = models._write_allegro_model

    def write_while_another_process_finishes_first(source_dir, out_dir, **parameters):
        # The other process's copy appears at the target just before our rename.
        target = cache / out_dir.name[1:].rsplit(".", 1)[0]
        target.mkdir()
        write(source_dir, target, **parameters)
        (target / "marker").write_text("first")
        write(source_dir, out_dir, **parameters)

    monkeypatch.setattr(models, "_write_allegro_model", write_while_another_process_finishes_first)
    urdf = models.ensure_allegro_model()
    assert (urdf.parent / "marker").read_text() == "first"
    assert [path.name for path in cache.iterdir()] == [urdf.parent.name]


def test_cache_dir_follows_environment(monkeypatch, tmp_path):
    monkeypatch.delenv("DRAKE_INHAND_CACHE", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert models.cache_dir() == tmp_path / "xdg" / "drake_inhand"
    monkeypatch.delenv("XDG_CACHE_HOME")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert models.cache_dir() == tmp_path / "home" / ".cache" / "drake_inhand"
    monkeypatch.setenv("DRAKE_INHAND_CACHE", str(tmp_path / "mine"))
    assert models.cache_dir() == tmp_path / "mine"


def test_models_package_xml_names_the_ros_package(cache):
    package = ET.parse(models.MODELS_DIR / "package.xml").getroot()
    assert package.get("format") == "2"
    assert package.findtext("name") == models.MODELS_PACKAGE == "drake_inhand_models"
    assert package.findtext("license") == "BSD-3-Clause"
    package_map = models.make_package_map()
    assert Path(package_map.GetPath("drake_inhand_models")) == models.MODELS_DIR
    assert os.path.isfile(
        os.path.join(package_map.GetPath("drake_inhand_allegro"), models.ALLEGRO_URDF_NAME)
    )
