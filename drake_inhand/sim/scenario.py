"""Scenarios: everything that differs between runs, as dataclasses loaded from ``diagrams/``.

Follows Drake's ``examples/hardware_sim``: each field is commented above it, Drake's own
configs are nested, and files load with ``yaml_load_typed``; an unknown key is an error that
names the key and the file. Units are SI; angles in YAML are degrees only where the field name
says ``_deg``.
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
from drake_inhand.model.model_files import ALLEGRO_URL, make_package_map
from drake_inhand.model.setup import EstimationSetup, InitialEstimate, JointSensing
from drake_inhand.model.typed_yaml import load_typed
from drake_inhand.systems.sensors import JointSensorConfig
from drake_inhand.systems.visualize import Camera

# The scenario files: a wheel's package data or the checkout's top-level diagrams/ (see
# drake_inhand.model.resources).
DIAGRAMS_DIR = resources.DIAGRAMS_DIR


# Simulator contact models a scenario may use (Drake's MultibodyPlantConfig.contact_model).
# Strict "hydroelastic" fails on the hand's rigid–rigid pairs (palm and thumb base).
CONTACT_MODELS = ("point", "hydroelastic_with_fallback")

# Longest simulated duration (s) a run may ask for (scenario `duration`, `--duration`): over
# 100 times the shipped scenarios' 2.5–4.5 s, and a run keeps every 1 ms sample in memory
# (~1.5 MB per simulated second, ~1 GB at this limit).
MAX_DURATION = 600.0


def _default_plant_config() -> MultibodyPlantConfig:
    # SAP is the only discrete solver that honours the joints' PD controllers (docs/design.md,
    # 'Drake facts this relies on').
    return MultibodyPlantConfig(
        time_step=0.001, discrete_contact_approximation="sap", contact_model="point"
    )

@dc.dataclass
class HandConfig:
    # Model file of the hand (package:// URL); its revolute joints are the measured joints.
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
    # Model file of the grasped object (package:// URL), one free body.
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
    # Joint targets (rad), in the order of GraspScript.joint_names.
    q: list[float] = dc.field(default_factory=list)

@dc.dataclass
class GraspScript:
    # Joints the targets are given for, by model joint name.
    joint_names: list[str] = dc.field(default_factory=list)
    # Timed joint targets, interpolated linearly, held after the last one.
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
    # Simulated duration (s).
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
        if not path.is_file():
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
    """Loads and checks a scenario; returns (name, scenario). Errors name file and field."""
    path = resolve_scenario_path(name_or_path)
    scenario = load_typed(Scenario, path, ScenarioError)
    validate_scenario(scenario, str(path))
    check_model_files(scenario, str(path))
    return path.stem, scenario

def check_model_files(scenario: Scenario, where: str) -> None:
    """Every model URL resolves to an existing file; else the error names field and URL."""
    package_map = make_package_map()
    for field, url in (("hand.model", scenario.hand.model),
                       ("object.model", scenario.object.model)):
        try:
            resolved = Path(package_map.ResolveUrl(url))
        except RuntimeError as error:
            raise ScenarioError(f"{where}: field '{field}' cannot be resolved: {error}") from error
        if not resolved.is_file():
            raise ScenarioError(f"{where}: field '{field}': model file {url} not found "
                                f"(resolved to {resolved})")

def _require(condition: bool, where: str, field: str, expected: str) -> None:
    if not condition:
        raise ScenarioError(f"{where}: field '{field}' {expected}")

def validate_scenario(scenario: Scenario, where: str) -> None:
    """Checks what the typed loader cannot; raises ScenarioError naming file and field."""
    _require(np.isfinite(scenario.duration) and scenario.duration > 0, where, "duration",
             f"must be a positive number of seconds, got {scenario.duration}")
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
    _require(len(scenario.gravity_W) == 3, where, "gravity_W", "must have 3 entries")
    _require(np.isfinite(scenario.hand.kp) and scenario.hand.kp > 0, where, "hand.kp",
             f"must be a finite gain > 0 N·m/rad, got {scenario.hand.kp}")
    _require(np.isfinite(scenario.hand.kd) and scenario.hand.kd >= 0, where, "hand.kd",
             f"must be a finite gain >= 0 N·m·s/rad, got {scenario.hand.kd}")
    axis = scenario.object.symmetry_axis_O
    _require(len(axis) in (0, 3), where, "object.symmetry_axis_O",
             f"must be empty or a 3-vector, got {axis}")
    if axis:
        _require(abs(np.linalg.norm(axis) - 1.0) < 1e-6, where, "object.symmetry_axis_O",
                 f"must be a unit vector, got {axis}")
    vision = scenario.vision
    for field in ("translation_error", "rotation_error_deg"):
        _require(len(getattr(vision, field)) == 3, where, f"vision.{field}", "must have 3 entries")
    _require(vision.sigma_translation > 0 and vision.sigma_rotation_deg > 0, where,
             "vision.sigma_*", "must be positive")
    grasp = scenario.grasp
    _require(len(grasp.joint_names) > 0, where, "grasp.joint_names", "must list the joints")
    _require(len(set(grasp.joint_names)) == len(grasp.joint_names), where, "grasp.joint_names",
             "must not repeat a joint")
    _require(len(grasp.waypoints) > 0, where, "grasp.waypoints", "must have at least one entry")
    phases = ("approach", "close", "hold", "manipulate", "release")
    previous_time = -np.inf
    for i, waypoint in enumerate(grasp.waypoints):
        field = f"grasp.waypoints[{i}]"
        _require(waypoint.phase in phases, where, f"{field}.phase",
                 f"must be one of {phases}, got '{waypoint.phase}'")
        _require(waypoint.time > previous_time, where, f"{field}.time",
                 f"must be later than the waypoint before ({previous_time} s), got {waypoint.time}")
        _require(len(waypoint.q) == len(grasp.joint_names), where, f"{field}.q",
                 f"must have {len(grasp.joint_names)} entries (one per grasp.joint_names), "
                 f"got {len(waypoint.q)}")
        _require(bool(np.all(np.isfinite(waypoint.q))), where, f"{field}.q", "must be finite")
        previous_time = waypoint.time
    support = scenario.support
    _require(support.release_time >= 0 and support.ramp_duration >= 0, where,
             "support.release_time/ramp_duration", "must be non-negative")
    try:
        scenario.sensor.validate(len(grasp.joint_names), where)
        scenario.estimator.validate(where)
    except ValueError as error:
        raise ScenarioError(str(error)) from error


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
