"""Scenarios: everything that differs between runs, as dataclasses loaded from ``diagrams/``.

Follows Drake's ``examples/hardware_sim``: each field is commented above it, Drake's own
configs are nested, and files load with ``yaml_load_typed``; an unknown key is an error that
names the key and the file. Units are SI; angles in YAML are degrees only where the field name
says ``_deg``. :func:`load_scenario` checks a file before anything is built from it: the YAML
itself (``inputs.yaml_checks.read_yaml``), every value (:func:`validate_scenario`: finite,
within its limit) and the models (:func:`check_models`: files, bodies, grasp joints and their
limits), each failure one ScenarioError line naming the file and the field.
"""

import copy
import dataclasses as dc
from pathlib import Path

import numpy as np
from pydrake.common.schema import Transform
from pydrake.math import RigidTransform
from pydrake.multibody.plant import MultibodyPlantConfig

from drake_inhand.estimation.estimator_config import EstimatorConfig
from drake_inhand.model import resources
from drake_inhand.model.directives import joint_position_limits, model_url
from drake_inhand.model.model_files import ALLEGRO_URL
from drake_inhand.model.setup import (
    EstimationSetup,
    InitialEstimate,
    JointSensing,
    all_finite,
    check_model_body,
    check_model_file,
)
from drake_inhand.model.typed_yaml import fixed_pose, load_typed
from drake_inhand.systems.sensors import JointSensorConfig
from drake_inhand.systems.visualize import Camera

# The scenario files: a wheel's package data or the checkout's top-level diagrams/ (see
# drake_inhand.model.resources).
DIAGRAMS_DIR = resources.DIAGRAMS_DIR


# Simulator contact models a scenario may use (Drake's MultibodyPlantConfig.contact_model).
# Strict "hydroelastic" fails on the hand's rigid–rigid pairs (palm and thumb base).
CONTACT_MODELS = ("point", "hydroelastic_with_fallback")

# Most waypoints a grasp script may have: over 1,000 times the shipped scripts' 4–8, or a
# joint trajectory of 10 s at 1 kHz. An 800,000-waypoint file took minutes and GB before
# failing; in a file, the size limit (inputs.yaml_checks.MAX_YAML_BYTES) bounds it first.
MAX_WAYPOINTS = 10_000

# Longest simulated duration (s) a run may ask for (scenario `duration`, `--duration`): over
# 100 times the shipped scenarios' 2.5–4.5 s.
MAX_DURATION = 600.0
# Most joint samples a run may log (the sensor's rate times the duration): 10 min at 1 kHz.
# A run keeps every sample in memory, ~1.5 kB each, so this bounds it near 1 GB; at 20 kHz a
# run took ~28 MB and 3 s of wall time per simulated second.
MAX_SAMPLES = 600_000
# How far (rad) a grasp target may lie beyond its joint's limit: a little beyond only presses
# the joint against the limit, which the simulator enforces (an open hand's 0 rad is 0.26 rad
# below the thumb's first joint's limit); far beyond is a typo or a value in degrees.
GRASP_TARGET_MARGIN = 0.5


def _default_plant_config() -> MultibodyPlantConfig:
    # SAP is the only discrete solver that honours the joints' PD controllers (docs/design.md,
    # 'Drake facts this relies on').
    return MultibodyPlantConfig(
        time_step=0.001, discrete_contact_approximation="sap", contact_model="point"
    )

@dc.dataclass
class HandConfig:
    # Model file of the hand (a URL, or a path relative to the scenario file's folder); its
    # revolute joints are the measured joints.
    model: str = ALLEGRO_URL
    # Body that carries the palm frame P.
    palm_body: str = "palm_link"
    # Pose of the palm frame P in the world frame W (the hand is welded there).
    X_WP: Transform = dc.field(default_factory=Transform)
    # Proportional gain of each joint's impedance controller (N·m/rad).
    kp: float = 3.0
    # Derivative gain of each joint's impedance controller (N·m·s/rad).
    kd: float = 0.1

@dc.dataclass
class ObjectConfig:
    # Model file of the grasped object (a URL, or a path relative to the scenario file's
    # folder), one free body.
    model: str = "package://drake_inhand_models/objects/bottle.sdf"
    # Name of the object's body; its body frame is the object frame O.
    body: str = "bottle"
    # Unit axis in O about which the object is rotationally symmetric; empty for none.
    symmetry_axis_O: list[float] = dc.field(default_factory=list)
    # True initial pose of the object frame O in the palm frame P.
    X_PO: Transform = dc.field(default_factory=Transform)

@dc.dataclass
class VisionEstimateConfig:
    # Error of the "vision" initial estimate: translation in P (m), X_PO_init = X_PO + error.
    translation_error: list[float] = dc.field(default_factory=lambda: [0.0, 0.0, 0.0])
    # Error of its orientation: rotation vector in P (deg), R_PO_init = Exp(error) R_PO.
    rotation_error_deg: list[float] = dc.field(default_factory=lambda: [0.0, 0.0, 0.0])
    # The 1σ uncertainty the vision system states for its translation (m).
    sigma_translation: float = 0.01
    # The 1σ uncertainty it states for its orientation (deg).
    sigma_rotation_deg: float = 5.0
    # Draw the error from N(0, σ²) with the run's seed instead of using the stated error.
    sample_from_seed: bool = False

@dc.dataclass
class Waypoint:
    # The phase this waypoint belongs to: approach, close, hold, manipulate or release.
    phase: str = "hold"
    # Time (s) at which the joints reach the targets.
    time: float = 0.0
    # Joint targets (rad), in the order of GraspScript.joint_names, each within its joint's
    # position limits in the hand model.
    q: list[float] = dc.field(default_factory=list)

@dc.dataclass
class GraspScript:
    # Joints the targets are given for, by model joint name: every measured joint of the hand.
    joint_names: list[str] = dc.field(default_factory=list)
    # Timed joint targets, interpolated linearly, held after the last one; at most
    # MAX_WAYPOINTS.
    waypoints: list[Waypoint] = dc.field(default_factory=list)

@dc.dataclass
class SupportConfig:
    # Cancel gravity on the object until the grasp has closed (a stand-in for a table).
    enabled: bool = True
    # Time (s) at which the support starts to let go.
    release_time: float = 0.5
    # Duration (s) over which its force fades to zero.
    ramp_duration: float = 0.2

@dc.dataclass
class CameraConfig:
    # Where the Meshcat camera sits and what it looks at, both in the palm frame P (m).
    position_P: list[float] = dc.field(default_factory=lambda: list(Camera.position_P))
    target_P: list[float] = dc.field(default_factory=lambda: list(Camera.target_P))


@dc.dataclass
class Scenario:
    # What the scenario shows, one sentence.
    description: str = ""
    # Simulated duration (s), at most MAX_DURATION.
    duration: float = 2.0
    # The simulator's plant: SAP, discrete steps of 1–5 ms.
    plant_config: MultibodyPlantConfig = dc.field(default_factory=_default_plant_config)
    # Acceleration of gravity in W (m/s²).
    gravity_W: list[float] = dc.field(default_factory=lambda: [0.0, 0.0, -9.81])
    hand: HandConfig = dc.field(default_factory=HandConfig)
    object: ObjectConfig = dc.field(default_factory=ObjectConfig)
    vision: VisionEstimateConfig = dc.field(default_factory=VisionEstimateConfig)
    grasp: GraspScript = dc.field(default_factory=GraspScript)
    support: SupportConfig = dc.field(default_factory=SupportConfig)
    sensor: JointSensorConfig = dc.field(default_factory=JointSensorConfig)
    estimator: EstimatorConfig = dc.field(default_factory=EstimatorConfig)
    camera: CameraConfig = dc.field(default_factory=CameraConfig)

class ScenarioError(ValueError):
    """A scenario file that cannot be used; the message names the file and the field."""

def resolve_scenario_path(name_or_path: str) -> Path:
    """A scenario name in ``diagrams/`` (``power_grasp``) or a path to a YAML file."""
    path = Path(name_or_path)
    if path.suffix in (".yaml", ".yml"):
        if not path.exists():
            raise ScenarioError(f"{path}: scenario file not found")
        return path
    candidate = DIAGRAMS_DIR / f"{name_or_path}.yaml"
    if not candidate.is_file():
        raise ScenarioError(
            f"unknown scenario '{name_or_path}'; the scenarios in {DIAGRAMS_DIR} are: "
            + ", ".join(scenario_names())
        )
    return candidate

def scenario_names() -> list[str]:
    """The built-in scenarios (the ``*.yaml`` in :data:`DIAGRAMS_DIR`), sorted.

    Raises FileNotFoundError if the diagrams folder is missing (an incomplete install).
    """
    diagrams_dir = resources.require_folder(DIAGRAMS_DIR, "diagrams")
    return sorted(path.stem for path in diagrams_dir.glob("*.yaml"))

def load_scenario(name_or_path: str) -> tuple[str, Scenario]:
    """Loads and checks a scenario; returns (name, scenario). A model given as a plain path
    becomes the ``file://`` URL of its absolute path, a relative one taken from the scenario
    file's folder. Raises ScenarioError naming the file and the field or line (module
    docstring), before anything is built."""
    path = resolve_scenario_path(name_or_path)
    scenario = load_typed(Scenario, path, ScenarioError)
    scenario.hand.model = model_url(scenario.hand.model, path.parent)
    scenario.object.model = model_url(scenario.object.model, path.parent)
    validate_scenario(scenario, str(path))
    check_models(scenario, str(path))
    return path.stem, scenario

def check_models(scenario: Scenario, where: str) -> None:
    """The scenario's models as a setup's are checked (``model.setup.check_model_file``,
    ``check_model_body``: the files exist and parse, and have the palm and object bodies),
    and its grasp script against the hand: ``grasp.joint_names`` are the hand's measured
    joints, every target within its joint's position limits. Raises ScenarioError naming
    ``where`` and the field."""
    hand, grasped = scenario.hand, scenario.object
    check_model_file(hand.model, where, "hand.model", ScenarioError)
    check_model_file(grasped.model, where, "object.model", ScenarioError)
    check_model_body(hand.model, hand.palm_body, where, "hand.model", "hand.palm_body",
                     ScenarioError)
    check_model_body(grasped.model, grasped.body, where, "object.model", "object.body",
                     ScenarioError)
    try:
        limits = joint_position_limits(hand.model, hand.palm_body)
    except (RuntimeError, ValueError) as error:
        raise ScenarioError(f"{where}: field 'hand.model': {hand.model} cannot be used: "
                            f"{' '.join(str(error).split())}") from error
    check_grasp_targets(scenario.grasp, limits, where)

def check_grasp_joint_names(grasp: GraspScript, model_joints: list[str], where: str) -> None:
    """``grasp.joint_names`` are exactly the hand model's joints ``model_joints``; raises
    ScenarioError naming ``where`` and the field."""
    missing = [name for name in model_joints if name not in grasp.joint_names]
    unknown = [name for name in grasp.joint_names if name not in model_joints]
    _require(not missing and not unknown, where, "grasp.joint_names",
             f"does not match the hand model: missing {missing}, unknown {unknown}; the "
             f"model's joints are {model_joints}")


def check_grasp_targets(grasp: GraspScript, limits: dict[str, tuple[float, float]],
                        where: str) -> None:
    """``grasp.joint_names`` are the joints of ``limits`` (``model.directives.
    joint_position_limits``: name -> (lower, upper) rad), and every waypoint's target is
    within its joint's limits widened by GRASP_TARGET_MARGIN. Raises ScenarioError naming
    ``where`` and the field."""
    check_grasp_joint_names(grasp, list(limits), where)
    lower = np.array([limits[name][0] for name in grasp.joint_names])
    upper = np.array([limits[name][1] for name in grasp.joint_names])
    targets = np.array([waypoint.q for waypoint in grasp.waypoints], dtype=float)
    outside = np.argwhere((targets < lower - GRASP_TARGET_MARGIN)
                          | (targets > upper + GRASP_TARGET_MARGIN))
    if len(outside):
        i, j = outside[0]
        raise ScenarioError(
            f"{where}: field 'grasp.waypoints[{i}].q' sets {grasp.joint_names[j]} to "
            f"{targets[i, j]:g} rad, more than {GRASP_TARGET_MARGIN:g} rad outside its "
            f"position limits [{lower[j]:g}, {upper[j]:g}] rad in the hand model (radians, "
            f"not degrees)")


def check_run_size(rate_hz: float, duration: float, where: str, field: str = "duration"
                   ) -> None:
    """A run of ``duration`` s sampled at ``rate_hz`` logs at most MAX_SAMPLES samples;
    raises ScenarioError naming ``where`` and ``field``."""
    _require(rate_hz * duration <= MAX_SAMPLES, where, field,
             f"is {duration:g} s at the sensor's {rate_hz:g} Hz: {rate_hz * duration:.0f} "
             f"samples, more than a run may log ({MAX_SAMPLES}: 10 min at 1 kHz)")

def _require(condition: bool, where: str, field: str, expected: str) -> None:
    if not condition:
        raise ScenarioError(f"{where}: field '{field}' {expected}")

def _require_vector3(values, where: str, field: str, unit: str) -> None:
    _require(len(values) == 3 and all_finite(values), where, field,
             f"must be a finite 3-vector ({unit}), got {list(values)}")

def validate_scenario(scenario: Scenario, where: str) -> None:
    """Checks what the typed loader cannot, without parsing a model: every number finite,
    vectors of 3, poses fixed and finite (``model.typed_yaml.fixed_pose``), ``duration`` at
    most :data:`MAX_DURATION`, at most :data:`MAX_WAYPOINTS` waypoints, the sensor's rate at
    most ``systems.sensors.MAX_RATE_HZ``; raises ScenarioError naming ``where`` and the field.
    """
    _require(np.isfinite(scenario.duration) and 0 < scenario.duration <= MAX_DURATION, where,
             "duration", f"must be a positive number of seconds up to {MAX_DURATION:g} (a run "
             f"keeps ~1.5 MB per simulated second), got {scenario.duration}")
    step = scenario.plant_config.time_step
    _require(0.001 <= step <= 0.005, where, "plant_config.time_step",
             f"must be 1–5 ms for the SAP grasp to hold, got {step} s")
    _require(scenario.plant_config.contact_model in CONTACT_MODELS, where,
             "plant_config.contact_model",
             f"must be one of {CONTACT_MODELS}, got '{scenario.plant_config.contact_model}'")
    _require(scenario.plant_config.use_sampled_output_ports, where,
             "plant_config.use_sampled_output_ports",
             "must be true: the sensor and truth samplers count on it to pair each sample "
             "with the plant state it belongs to")
    _require_vector3(scenario.gravity_W, where, "gravity_W", "m/s²")
    fixed_pose(scenario.hand.X_WP, where, "hand.X_WP", ScenarioError)
    _require(np.isfinite(scenario.hand.kp) and scenario.hand.kp > 0, where, "hand.kp",
             f"must be a finite gain > 0 N·m/rad, got {scenario.hand.kp}")
    _require(np.isfinite(scenario.hand.kd) and scenario.hand.kd >= 0, where, "hand.kd",
             f"must be a finite gain >= 0 N·m·s/rad, got {scenario.hand.kd}")
    fixed_pose(scenario.object.X_PO, where, "object.X_PO", ScenarioError)
    axis = scenario.object.symmetry_axis_O
    _require(len(axis) in (0, 3), where, "object.symmetry_axis_O",
             f"must be empty or a 3-vector, got {axis}")
    if axis:
        _require(all_finite(axis) and abs(np.linalg.norm(axis) - 1.0) < 1e-6, where,
                 "object.symmetry_axis_O", f"must be a unit vector, got {axis}")
    vision = scenario.vision
    _require_vector3(vision.translation_error, where, "vision.translation_error", "m")
    _require_vector3(vision.rotation_error_deg, where, "vision.rotation_error_deg", "deg")
    for field in ("sigma_translation", "sigma_rotation_deg"):
        value = getattr(vision, field)
        _require(np.isfinite(value) and value > 0, where, f"vision.{field}",
                 f"must be positive and finite, got {value}")
    camera = scenario.camera
    _require_vector3(camera.position_P, where, "camera.position_P", "m")
    _require_vector3(camera.target_P, where, "camera.target_P", "m")
    _require(list(camera.position_P) != list(camera.target_P), where, "camera.target_P",
             "must differ from camera.position_P (the camera looks from one to the other)")
    grasp = scenario.grasp
    _require(len(grasp.joint_names) > 0, where, "grasp.joint_names", "must list the joints")
    _require(len(set(grasp.joint_names)) == len(grasp.joint_names), where, "grasp.joint_names",
             "must not repeat a joint")
    _require(len(grasp.waypoints) > 0, where, "grasp.waypoints", "must have at least one entry")
    _require(len(grasp.waypoints) <= MAX_WAYPOINTS, where, "grasp.waypoints",
             f"has {len(grasp.waypoints)} entries; at most {MAX_WAYPOINTS} are allowed")
    phases = ("approach", "close", "hold", "manipulate", "release")
    previous_time = -np.inf
    for i, waypoint in enumerate(grasp.waypoints):
        field = f"grasp.waypoints[{i}]"
        _require(waypoint.phase in phases, where, f"{field}.phase",
                 f"must be one of {phases}, got '{waypoint.phase}'")
        _require(np.isfinite(waypoint.time), where, f"{field}.time",
                 f"must be a finite time (s), got {waypoint.time}")
        _require(waypoint.time > previous_time, where, f"{field}.time",
                 f"must be later than the waypoint before ({previous_time} s), got {waypoint.time}")
        _require(len(waypoint.q) == len(grasp.joint_names), where, f"{field}.q",
                 f"must have {len(grasp.joint_names)} entries (one per grasp.joint_names), "
                 f"got {len(waypoint.q)}")
        _require(all_finite(waypoint.q), where, f"{field}.q", f"must be finite, got {waypoint.q}")
        previous_time = waypoint.time
    support = scenario.support
    for field in ("release_time", "ramp_duration"):
        value = getattr(support, field)
        _require(np.isfinite(value) and value >= 0, where, f"support.{field}",
                 f"must be a finite time >= 0 s, got {value}")
    try:
        scenario.sensor.validate(len(grasp.joint_names), where)
        scenario.estimator.validate(where)
    except ValueError as error:
        raise ScenarioError(str(error)) from error
    check_run_size(scenario.sensor.rate_hz, scenario.duration, where)


def estimation_setup(scenario: Scenario, X_PO_init: RigidTransform | None = None
                     ) -> EstimationSetup:
    """The estimation setup a scenario carries: its hand and object models, gravity in the
    palm frame P, its joint sensors' noise and torque kind, its vision σ's and estimator
    settings. The initial estimate is ``X_PO_init`` (default: the true initial pose)."""
    R_WP = scenario.hand.X_WP.GetDeterministicValue().rotation().matrix()
    vision = scenario.vision
    X_PO = scenario.object.X_PO.GetDeterministicValue() if X_PO_init is None else X_PO_init
    return EstimationSetup(
        hand_model=scenario.hand.model, palm_body=scenario.hand.palm_body,
        joint_names=[], object_model=scenario.object.model, object_body=scenario.object.body,
        symmetry_axis_O=list(scenario.object.symmetry_axis_O),
        gravity_P=(R_WP.T @ np.asarray(scenario.gravity_W)).tolist(),
        sensing=JointSensing(sigma_q=scenario.sensor.sigma_q, sigma_v=scenario.sensor.sigma_v,
                             sigma_tau=scenario.sensor.sigma_tau,
                             torque_kind=scenario.sensor.torque_kind),
        initial_estimate=InitialEstimate(X_PO=Transform(X_PO),
                                         sigma_translation=vision.sigma_translation,
                                         sigma_rotation_deg=vision.sigma_rotation_deg),
        estimator=copy.deepcopy(scenario.estimator))
