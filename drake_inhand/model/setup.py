"""The estimation setup: everything the estimator needs to know about a hand and an object.

A setup is not a simulation: it names the hand and object model files, the palm body, the
measured joints, the direction of gravity in the palm frame P, the joint sensors' noise and
torque kind, the initial estimate and the filter's settings. A simulation scenario carries
one (``sim.scenario.estimation_setup``); a user with a real hand writes one as YAML and loads
it with :func:`load_setup` (Drake's ``yaml_load_typed``; an unknown key, a wrong type or a
missing model file is an error naming the file and the field). A model file is a URL
(``package://`` of this project's packages, ``file://``) or a plain path: relative to the
setup file's folder in a file, to the current folder in a setup built in Python. Units are
SI; angles are degrees only where a field's name says ``_deg``.
"""

import dataclasses as dc
import math
from pathlib import Path

import numpy as np
from pydrake.common.schema import Transform
from pydrake.math import RigidTransform

from drake_inhand.estimation.estimator_config import TORQUE_KINDS, EstimatorConfig
from drake_inhand.inputs.yaml_checks import one_line
from drake_inhand.model.directives import model_body_names, model_url
from drake_inhand.model.model_files import ALLEGRO_URL, make_package_map
from drake_inhand.model.typed_yaml import fixed_pose, load_typed


class SetupError(ValueError):
    """A setup that cannot be used; the message names the file and the field."""


@dc.dataclass
class JointSensing:
    # 1σ of the joint position readings (rad).
    sigma_q: float = 0.002
    # 1σ of the joint velocity readings (rad/s); .inf: the readings carry no velocity.
    sigma_v: float = 0.02
    # 1σ of the joint torque readings (N·m).
    sigma_tau: float = 0.02
    # What the torque readings are: "actuator" (net actuator torque, as an Allegro driver
    # reports it) or "external" (the torque caused by contacts, as a DLR joint torque sensor
    # reports it after model compensation).
    torque_kind: str = "actuator"


@dc.dataclass
class InitialEstimate:
    # The object frame O in the palm frame P at the estimator's first step (e.g. from vision).
    X_PO: Transform = dc.field(default_factory=Transform)
    # Its stated 1σ: translation (m) along each axis of P ...
    sigma_translation: float = 0.01
    # ... and orientation (deg) about each axis of P.
    sigma_rotation_deg: float = 5.0

    def covariance(self) -> np.ndarray:
        """P₀ of the pose (6×6, translation then rotation): the stated σ's, diagonal."""
        return np.diag([self.sigma_translation**2] * 3
                       + [np.radians(self.sigma_rotation_deg) ** 2] * 3)


@dc.dataclass
class EstimationSetup:
    # Model file of the hand (URL or path); its revolute joints are measured.
    hand_model: str = ALLEGRO_URL
    # Body that carries the palm frame P.
    palm_body: str = "palm_link"
    # The measured joints by model name, in the order of the q, v and τ inputs; empty: the
    # model's revolute joints in the order of its positions.
    joint_names: list[str] = dc.field(default_factory=list)
    # Model file of the grasped object (URL or path), one free body.
    object_model: str = "package://drake_inhand_models/objects/bottle.sdf"
    # Name of the object's body; its body frame is the object frame O.
    object_body: str = "bottle"
    # Unit axis in O about which the object is rotationally symmetric; empty for none.
    symmetry_axis_O: list[float] = dc.field(default_factory=list)
    # Acceleration of gravity in the palm frame P (m/s²).
    gravity_P: list[float] = dc.field(default_factory=lambda: [0.0, 0.0, -9.81])
    sensing: JointSensing = dc.field(default_factory=JointSensing)
    initial_estimate: InitialEstimate = dc.field(default_factory=InitialEstimate)
    estimator: EstimatorConfig = dc.field(default_factory=EstimatorConfig)

    @property
    def X_PO_init(self) -> RigidTransform:
        return self.initial_estimate.X_PO.GetDeterministicValue()


def load_setup(path: str | Path) -> EstimationSetup:
    """Loads and checks a setup file; errors name the file and the field or line (the YAML
    checks of ``model.typed_yaml.load_typed``, then :func:`validate_setup`). A model given as
    a plain path becomes the ``file://`` URL of its absolute path, a relative one taken from
    the setup file's folder."""
    path = Path(path)
    if not path.exists():
        raise SetupError(f"{path}: setup file not found")
    setup = load_typed(EstimationSetup, path, SetupError)
    setup.hand_model = model_url(setup.hand_model, path.parent)
    setup.object_model = model_url(setup.object_model, path.parent)
    validate_setup(setup, str(path))
    return setup


def _require(condition: bool, where: str, field: str, expected: str) -> None:
    if not condition:
        raise SetupError(f"{where}: field '{field}' {expected}")


def all_finite(values) -> bool:
    """Every entry of ``values`` is a finite number."""
    return bool(np.all(np.isfinite(np.asarray(values, dtype=float))))


def validate_setup(setup: EstimationSetup, where: str) -> None:
    """Checks what the typed loader cannot; raises SetupError naming ``where`` and the field."""
    _require(len(set(setup.joint_names)) == len(setup.joint_names), where, "joint_names",
             "must not repeat a joint")
    axis = setup.symmetry_axis_O
    _require(len(axis) in (0, 3), where, "symmetry_axis_O",
             f"must be empty or a 3-vector, got {axis}")
    if axis:
        _require(all_finite(axis) and abs(np.linalg.norm(axis) - 1.0) < 1e-6, where,
                 "symmetry_axis_O", f"must be a unit vector, got {axis}")
    _require(len(setup.gravity_P) == 3 and all_finite(setup.gravity_P), where, "gravity_P",
             f"must be a finite 3-vector (m/s²), got {setup.gravity_P}")
    sensing = setup.sensing
    for field, unit in (("sigma_q", "rad"), ("sigma_tau", "N·m")):
        value = getattr(sensing, field)
        _require(math.isfinite(value) and value >= 0, where, f"sensing.{field}",
                 f"must be a finite value >= 0 {unit}, got {value}")
    _require(sensing.sigma_v >= 0 and not math.isnan(sensing.sigma_v), where,
             "sensing.sigma_v", f"must be >= 0 rad/s (.inf: no velocities), got {sensing.sigma_v}")
    _require(sensing.torque_kind in TORQUE_KINDS, where, "sensing.torque_kind",
             f"must be one of {TORQUE_KINDS}, got '{sensing.torque_kind}'")
    initial = setup.initial_estimate
    fixed_pose(initial.X_PO, where, "initial_estimate.X_PO", SetupError)
    for field in ("sigma_translation", "sigma_rotation_deg"):
        value = getattr(initial, field)
        _require(math.isfinite(value) and value > 0, where, f"initial_estimate.{field}",
                 f"must be positive and finite, got {value}")
    try:
        setup.estimator.validate(where)
    except ValueError as error:
        raise SetupError(str(error)) from error
    check_model_files(setup, where)
    check_model_bodies(setup, where)


def check_model_files(setup: EstimationSetup, where: str) -> None:
    """Every model URL (or path, from the current folder) resolves to an existing file; else
    the error names field and URL."""
    for field in ("hand_model", "object_model"):
        check_model_file(getattr(setup, field), where, field)


def check_model_bodies(setup: EstimationSetup, where: str) -> None:
    """The hand model has the body ``palm_body`` and the object model the body
    ``object_body`` (each model parsed alone); else the error names the field and lists the
    bodies the model has. A model file Drake cannot parse is an error naming its field."""
    for body_field, model_field in (("palm_body", "hand_model"),
                                    ("object_body", "object_model")):
        check_model_body(getattr(setup, model_field), getattr(setup, body_field), where,
                         model_field, body_field)


def check_model_file(url: str, where: str, field: str,
                     error_type: type[Exception] = SetupError) -> None:
    """The model ``url`` (or a path, from the current folder) of ``field`` resolves to an
    existing file; else ``error_type`` naming ``where``, the field and the URL. Shared by
    setups and scenarios."""
    try:
        resolved = Path(make_package_map().ResolveUrl(model_url(url)))
    except RuntimeError as error:
        raise error_type(f"{where}: field '{field}' cannot be resolved: "
                         f"{' '.join(str(error).split())}") from error
    if not resolved.is_file():
        raise error_type(f"{where}: field '{field}': model file {url} not found "
                         f"(resolved to {resolved})")


def check_model_body(url: str, body: str, where: str, model_field: str, body_field: str,
                     error_type: type[Exception] = SetupError) -> None:
    """The model file ``url`` (field ``model_field``), parsed alone, has the body ``body``
    (field ``body_field``); else ``error_type`` naming the field and listing the model's
    bodies. A file Drake cannot parse is an error naming ``model_field``. Shared by setups
    and scenarios."""
    try:
        bodies = model_body_names(url)
    except RuntimeError as error:
        message = one_line(error)
        raise error_type(f"{where}: field '{model_field}': {url} cannot be parsed: "
                         f"{message}") from error
    if body not in bodies:
        raise error_type(f"{where}: field '{body_field}' is {body!r}, which {model_field} {url} "
                         f"does not have; its bodies are {', '.join(bodies)}")
