"""Model files and package paths: a Drake-ready Allegro right hand and the repo's models/.

Why a generated Allegro model: the only Allegro URDF that installs with pip (the
``example-robot-data`` package) was written for ROS and does not suit Drake as it is:

- its visuals are STL, which Meshcat does not draw, so the hand is invisible;
- its joints carry a ``friction`` that Drake ignores with one warning per joint, and a
  damping of 3-10 N·m·s/rad that keeps the fingers from closing in a useful time;
- several link inertias break the triangle inequality (Drake warns on every load);
- it has no transmissions, so Drake makes no actuators and there is nothing to command.

:func:`ensure_allegro_model` writes a fixed copy once into a user cache (OBJ visuals, no
friction, chosen damping, box/sphere inertias, one PD-controlled actuator per joint) and
:func:`configure_parser` makes it loadable as :data:`ALLEGRO_URL`.
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import importlib.util
import json
import math
import os
import shutil
import sys
import tempfile
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
from pydrake.math import RollPitchYaw
from pydrake.multibody.parsing import PackageMap, Parser

from drake_inhand.model import resources
from drake_inhand.model.mesh_convert import stl_to_obj

# The models folder (ROS package drake_inhand_models): a wheel's package data or the
# checkout's top-level models/ (see drake_inhand.model.resources).
MODELS_DIR = resources.MODELS_DIR
MODELS_PACKAGE = "drake_inhand_models"

# Package that holds the generated Allegro model (a folder in the cache).
ALLEGRO_PACKAGE = "drake_inhand_allegro"
ALLEGRO_URDF_NAME = "allegro_right_hand.urdf"
ALLEGRO_URL = f"package://{ALLEGRO_PACKAGE}/{ALLEGRO_URDF_NAME}"
ALLEGRO_PALM_BODY_NAME = "palm_link"
# The 16 revolute joints in the model's joint order (index, middle, ring, thumb; 4 each).
ALLEGRO_JOINT_NAMES = tuple(f"joint_{i}.0" for i in range(16))

# Joint damping, N·m·s/rad. Upstream's 3-10 would make the fingers' time constant
# (damping / kp) seconds long.
DEFAULT_DAMPING = 0.1
# PD gains of each joint's built-in controller: kp in N·m/rad, kd in N·m·s/rad.
DEFAULT_KP = 3.0
DEFAULT_KD = 0.1
# Edge length (m) of the surface meshes of the links' rigid hydroelastic geometry (used only
# by a hydroelastic simulator; the fingertip spheres need one).
HYDROELASTIC_RESOLUTION = 0.005

# Bump when the generated model changes, so caches of older generators are not reused.
GENERATOR_VERSION = 3

DRAKE_XML_NAMESPACE = "http://drake.mit.edu"
ET.register_namespace("drake", DRAKE_XML_NAMESPACE)

_ALLEGRO_SHARE_SUBDIR = Path("share/example-robot-data/robots/allegro_hand_description")
_SOURCE_URDF = Path("urdf") / ALLEGRO_URDF_NAME


def allegro_source_dir() -> Path:
    """Returns the installed ``robots/allegro_hand_description`` folder of example-robot-data.

    Raises
    ------
    FileNotFoundError
        If example-robot-data is not installed (the message lists where it looked).
    """
    candidates = []
    try:
        distribution = importlib.metadata.distribution("example-robot-data")
        candidates.append(Path(distribution.locate_file("cmeel.prefix")) / _ALLEGRO_SHARE_SUBDIR)
    except importlib.metadata.PackageNotFoundError:
        pass
    # Older releases also install a Python module inside the prefix; search above it.
    spec = importlib.util.find_spec("example_robot_data")
    if spec is not None and spec.origin:
        candidates += [parent / _ALLEGRO_SHARE_SUBDIR for parent in Path(spec.origin).parents]
    candidates += [Path(entry) / "cmeel.prefix" / _ALLEGRO_SHARE_SUBDIR for entry in sys.path]
    for candidate in candidates:
        if (candidate / _SOURCE_URDF).is_file():
            return candidate.resolve()
    looked = "\n  ".join(str(candidate) for candidate in dict.fromkeys(candidates))
    raise FileNotFoundError(
        f"The Allegro hand model of example-robot-data was not found "
        f"(need <dir>/{_SOURCE_URDF}); looked in:\n  {looked}\n"
        f"Install it with: pip install example-robot-data"
    )


def cache_dir() -> Path:
    """Returns drake_inhand's cache folder.

    ``$DRAKE_INHAND_CACHE`` if set, else ``$XDG_CACHE_HOME/drake_inhand``, else
    ``~/.cache/drake_inhand``. The folder need not exist yet.
    """
    if os.environ.get("DRAKE_INHAND_CACHE"):
        return Path(os.environ["DRAKE_INHAND_CACHE"]).expanduser()
    xdg_cache_home = os.environ.get("XDG_CACHE_HOME")
    base = Path(xdg_cache_home).expanduser() if xdg_cache_home else Path.home() / ".cache"
    return base / "drake_inhand"


def ensure_allegro_model(
    damping: float = DEFAULT_DAMPING, kp: float = DEFAULT_KP, kd: float = DEFAULT_KD
) -> Path:
    """Generates the Drake-ready Allegro right hand once and returns its URDF path.

    The model lives in ``cache_dir()/allegro_right_hand-<key>/`` (URDF, ``meshes/*.obj``,
    ``package.xml``), where the key hashes the upstream URDF, :data:`GENERATOR_VERSION` and
    the parameters; a later call with the same inputs reuses it without writing. The
    folder is built under a temporary name and renamed into place, so concurrent processes
    never see a half-written model. Its meshes are referenced as
    ``package://drake_inhand_allegro/meshes/...``: map that package to the returned
    URDF's folder (:func:`configure_parser` does it for the default parameters).

    Parameters
    ----------
    damping : viscous damping of every finger joint, N·m·s/rad.
    kp : proportional gain of every joint's PD controller, N·m/rad.
    kd : derivative gain of every joint's PD controller, N·m·s/rad.
    """
    for name, value in (("damping", damping), ("kp", kp), ("kd", kd)):
        if not (math.isfinite(value) and value >= 0.0):
            raise ValueError(f"ensure_allegro_model: {name} must be finite and >= 0, got {value}")
    source_dir = allegro_source_dir()
    source_urdf_bytes = (source_dir / _SOURCE_URDF).read_bytes()
    key = _model_key(source_urdf_bytes, damping=damping, kp=kp, kd=kd)
    target = cache_dir() / f"allegro_right_hand-{key}"
    target_urdf = target / ALLEGRO_URDF_NAME
    if target_urdf.is_file():
        return target_urdf

    target.parent.mkdir(parents=True, exist_ok=True)
    building = Path(tempfile.mkdtemp(prefix=f".{target.name}.", dir=target.parent))
    try:
        _write_allegro_model(source_dir, building, damping=damping, kp=kp, kd=kd)
        os.chmod(building, 0o755)  # mkdtemp makes it private; the cache is ordinary data.
        try:
            os.rename(building, target)
        except OSError:
            # Another process renamed its (identical) copy into place first: keep that one.
            if not target_urdf.is_file():
                raise OSError(
                    f"{target} exists but holds no {ALLEGRO_URDF_NAME}; delete that folder"
                ) from None
    finally:
        shutil.rmtree(building, ignore_errors=True)
    return target_urdf


def make_package_map(
    *, damping: float = DEFAULT_DAMPING, kp: float = DEFAULT_KP, kd: float = DEFAULT_KD
) -> PackageMap:
    """Returns a PackageMap with ``drake_inhand_models`` and ``drake_inhand_allegro``.

    ``drake_inhand_models`` is :data:`MODELS_DIR`; ``drake_inhand_allegro`` is the
    generated Allegro model for the given parameters (see :func:`ensure_allegro_model`).
    """
    package_map = PackageMap.MakeEmpty()
    package_map.Add(MODELS_PACKAGE, str(resources.require_folder(MODELS_DIR, "models")))
    allegro_urdf = ensure_allegro_model(damping=damping, kp=kp, kd=kd)
    package_map.Add(ALLEGRO_PACKAGE, str(allegro_urdf.parent))
    return package_map


def configure_parser(
    parser: Parser,
    *,
    damping: float = DEFAULT_DAMPING,
    kp: float = DEFAULT_KP,
    kd: float = DEFAULT_KD,
) -> None:
    """Adds this project's packages (see :func:`make_package_map`) to ``parser``."""
    parser.package_map().AddMap(make_package_map(damping=damping, kp=kp, kd=kd))


def _model_key(source_urdf_bytes: bytes, **parameters: float) -> str:
    digest = hashlib.sha256(source_urdf_bytes)
    settings = {"generator_version": GENERATOR_VERSION, **parameters}
    digest.update(json.dumps(settings, sort_keys=True).encode())
    return digest.hexdigest()[:16]


def _write_allegro_model(
    source_dir: Path, out_dir: Path, *, damping: float, kp: float, kd: float
) -> None:
    """Writes the fixed URDF, its OBJ meshes and a package.xml into ``out_dir``."""
    tree = ET.parse(source_dir / _SOURCE_URDF)
    robot = tree.getroot()
    _convert_meshes(robot, source_dir, out_dir / "meshes")
    _set_joint_dynamics(robot, damping)
    for link in robot.iter("link"):
        _replace_inertia(link)
    _add_transmissions(robot, kp=kp, kd=kd)
    _add_rigid_hydroelastic(robot)
    robot.insert(
        0,
        ET.Comment(
            f" Generated by drake_inhand.model.model_files (generator version"
            f" {GENERATOR_VERSION}) from example-robot-data's {_SOURCE_URDF}: OBJ visuals,"
            f" damping={damping:g}, box/sphere inertias, PD actuators kp={kp:g} kd={kd:g},"
            f" rigid hydroelastic collisions. Do not edit. "
        ),
    )
    ET.indent(tree)
    tree.write(out_dir / ALLEGRO_URDF_NAME, encoding="utf-8", xml_declaration=True)
    _write_package_xml(
        out_dir / "package.xml",
        ALLEGRO_PACKAGE,
        "Allegro right hand for Drake, generated from example-robot-data by drake_inhand.",
        "BSD-2-Clause",
    )


def _convert_meshes(robot: ET.Element, source_dir: Path, meshes_dir: Path) -> None:
    """Converts every STL mesh to OBJ and points the URDF at the OBJ files."""
    meshes_dir.mkdir(parents=True, exist_ok=True)
    converted: dict[Path, str] = {}
    for mesh in robot.iter("mesh"):
        source_mesh = _resolve_source_mesh(mesh.get("filename", ""), source_dir)
        if source_mesh not in converted:
            if source_mesh.suffix.lower() == ".stl":
                name = source_mesh.stem + ".obj"
                stl_to_obj(source_mesh, meshes_dir / name)
            else:
                name = source_mesh.name
                shutil.copyfile(source_mesh, meshes_dir / name)
            converted[source_mesh] = name
        mesh.set("filename", f"package://{ALLEGRO_PACKAGE}/meshes/{converted[source_mesh]}")


def _resolve_source_mesh(filename: str, source_dir: Path) -> Path:
    """Maps a mesh URI of the upstream URDF to its file."""
    marker = "allegro_hand_description/"
    if filename.startswith("package://") and marker in filename:
        path = source_dir / filename.split(marker, 1)[1]
    elif "://" not in filename:
        path = source_dir / _SOURCE_URDF.parent / filename
    else:
        raise ValueError(f"{source_dir / _SOURCE_URDF}: cannot resolve mesh URI {filename!r}")
    if not path.is_file():
        raise FileNotFoundError(f"{source_dir / _SOURCE_URDF}: mesh {filename!r} -> {path} missing")
    return path


def _set_joint_dynamics(robot: ET.Element, damping: float) -> None:
    for joint in robot.iter("joint"):
        if joint.get("type") not in ("revolute", "continuous", "prismatic"):
            continue
        dynamics = joint.find("dynamics")
        if dynamics is None:
            dynamics = ET.SubElement(joint, "dynamics")
        # Drake has no joint friction; it would only print a warning per joint.
        dynamics.attrib.pop("friction", None)
        dynamics.set("damping", f"{damping:.9g}")


def _replace_inertia(link: ET.Element) -> None:
    """Sets a link's inertia to that of its (first) collision box, sphere or cylinder.

    The inertia of the solid shape with the link's own mass, taken about the shape's centre
    but placed at the unchanged inertial origin: always physically valid, unlike several
    upstream tensors, and of the right size.
    """
    inertial = link.find("inertial")
    collision = link.find("collision")
    if inertial is None or collision is None or inertial.find("mass") is None:
        return
    mass = float(inertial.find("mass").get("value"))
    I_C = _solid_shape_inertia(collision.find("geometry"), mass)
    if I_C is None:
        return
    R_LC = _origin_rotation(collision.find("origin"))
    R_LI = _origin_rotation(inertial.find("origin"))
    R_IC = R_LI.T @ R_LC
    I_I = R_IC @ I_C @ R_IC.T
    inertia = inertial.find("inertia")
    if inertia is None:
        inertia = ET.SubElement(inertial, "inertia")
    inertia.attrib.clear()
    for name, (row, column) in (
        ("ixx", (0, 0)),
        ("ixy", (0, 1)),
        ("ixz", (0, 2)),
        ("iyy", (1, 1)),
        ("iyz", (1, 2)),
        ("izz", (2, 2)),
    ):
        # Exact zeros instead of 1e-22 round-off from the rotation.
        value = 0.0 if abs(I_I[row, column]) < 1e-15 * np.trace(I_I) else I_I[row, column]
        inertia.set(name, f"{value:.9g}")


def _solid_shape_inertia(geometry: ET.Element | None, mass: float) -> np.ndarray | None:
    """Returns the (3, 3) inertia of a solid URDF box/sphere/cylinder about its centre."""
    if geometry is None:
        return None
    box = geometry.find("box")
    if box is not None:
        a, b, c = (float(size) for size in box.get("size").split())
        return mass / 12.0 * np.diag([b * b + c * c, a * a + c * c, a * a + b * b])
    sphere = geometry.find("sphere")
    if sphere is not None:
        radius = float(sphere.get("radius"))
        return 0.4 * mass * radius * radius * np.eye(3)
    cylinder = geometry.find("cylinder")
    if cylinder is not None:
        radius, length = float(cylinder.get("radius")), float(cylinder.get("length"))
        across = mass / 12.0 * (3.0 * radius * radius + length * length)
        return np.diag([across, across, 0.5 * mass * radius * radius])
    return None


def _origin_rotation(origin: ET.Element | None) -> np.ndarray:
    if origin is None or not origin.get("rpy"):
        return np.eye(3)
    roll, pitch, yaw = (float(angle) for angle in origin.get("rpy").split())
    return RollPitchYaw(roll, pitch, yaw).ToRotationMatrix().matrix()


def _add_rigid_hydroelastic(robot: ET.Element) -> None:
    """Declares every collision geometry rigid hydroelastic, so that a hydroelastic simulator
    makes contact surfaces between the links and a compliant object; point contact ignores
    it."""
    for collision in robot.iter("collision"):
        properties = ET.SubElement(collision, f"{{{DRAKE_XML_NAMESPACE}}}proximity_properties")
        ET.SubElement(properties, f"{{{DRAKE_XML_NAMESPACE}}}rigid_hydroelastic")
        ET.SubElement(properties, f"{{{DRAKE_XML_NAMESPACE}}}mesh_resolution_hint",
                      value=f"{HYDROELASTIC_RESOLUTION:g}")


def _add_transmissions(robot: ET.Element, *, kp: float, kd: float) -> None:
    """Adds one SimpleTransmission with a PD-controlled actuator per revolute joint.

    Drake makes a JointActuator ``<joint>_actuator`` from each (effort limit from the
    joint's ``<limit effort>``) and a PD controller from ``drake:controller_gains``.
    """
    for transmission in robot.findall("transmission"):
        robot.remove(transmission)
    for joint in robot.findall("joint"):
        if joint.get("type") != "revolute":
            continue
        joint_name = joint.get("name")
        transmission = ET.SubElement(robot, "transmission", name=f"{joint_name}_transmission")
        ET.SubElement(transmission, "type").text = "transmission_interface/SimpleTransmission"
        transmission_joint = ET.SubElement(transmission, "joint", name=joint_name)
        ET.SubElement(
            transmission_joint, "hardwareInterface"
        ).text = "hardware_interface/EffortJointInterface"
        actuator = ET.SubElement(transmission, "actuator", name=f"{joint_name}_actuator")
        ET.SubElement(actuator, "mechanicalReduction").text = "1"
        ET.SubElement(
            actuator,
            f"{{{DRAKE_XML_NAMESPACE}}}controller_gains",
            p=f"{kp:.9g}",
            d=f"{kd:.9g}",
        )


def _write_package_xml(path: Path, name: str, description: str, license_name: str) -> None:
    package = ET.Element("package", format="2")
    ET.SubElement(package, "name").text = name
    ET.SubElement(package, "version").text = "0.1.0"
    ET.SubElement(package, "description").text = description
    ET.SubElement(
        package, "maintainer", email="drake-inhand@example.com"
    ).text = "drake_inhand developers"
    ET.SubElement(package, "license").text = license_name
    tree = ET.ElementTree(package)
    ET.indent(tree)
    tree.write(path, encoding="utf-8", xml_declaration=True)
