"""Settings of the InHandPoseEstimator, all SI, nested in a scenario as ``estimator:``."""

import dataclasses as dc
import math

# What a torque input reports: "actuator" = the net actuator torque, as a real Allegro
# reports (commanded torque from motor current); "external" = the joint torque caused by
# contacts, as a DLR joint torque sensor reports after model compensation.
TORQUE_KINDS = ("actuator", "external")
DETECTION_TORQUES = ("residual", "raw")
CONTACT_FORCE_MODELS = ("normal", "hard_finger")
POSITION_MODELS = ("cartesian", "at_measurement")

# The model error σ's (R) and process noise densities (Q) below are first estimates of the
# physical errors times this factor (Q times its square). It is chosen by the calibration,
# `drake-inhand bench --calibrate`, on seeds that the reported results do not use: the
# smallest factor at which the truth lies inside the 3σ bands at ≥ 97 % of the steps in
# every scenario (the first estimates alone were over-confident). Its table and how the
# rule was applied: docs/results.md, "Calibration of Q and R".
CALIBRATED_K = 3.0

# A joint reading beyond this many times what the hand's model lets the joint do (its
# velocity limit, its actuators' effort limit) is no reading: 10× (70 rad/s, 150 N·m on the
# Allegro) is far beyond anything a real hand reports, noise, a back-driven finger or a
# velocity differentiated across a dropped sample included, and far inside the float range
# where a damaged message's values (1e6 N·m, −3e307 rad/s) lie.
PLAUSIBLE_LIMIT_MULTIPLE = 10.0


@dc.dataclass
class TorqueInputConfig:
    # What the torque input is: "actuator" (converted with τ_ext = −(sign·τ_act + τ_g − D v))
    # or "external" (already the joint torque caused by contacts). Empty: the sensor's kind.
    kind: str = ""
    # Sign of the source's torque convention relative to Drake's actuation (+1 or −1).
    sign: float = 1.0
    # Subtract the model's gravity torques τ_g(q) (actuator torques carry them).
    compensate_gravity: bool = True
    # Subtract the joint damping torques D v.
    compensate_damping: bool = True


@dc.dataclass
class EstimatorConfig:
    # Run the estimator in the loop.
    enabled: bool = True
    # Period of the filter step (s): the paper's 50 ms, down to 1 ms.
    period: float = 0.05
    # Lever arm (m) below which finger motion is not believed to turn the object in the
    # motion model (6): squeezing a pinch is not a rotation about the pinch line.
    rotation_damping_length: float = 0.04
    # Process noise densities (variance per second) of the pose: translation (m²/s) ...
    q_translation: float = 2.5e-5 * CALIBRATED_K**2
    # ... and rotation (rad²/s); they stand for rolling, slipping and contact compliance.
    q_rotation: float = 2.5e-3 * CALIBRATED_K**2
    # ... and of the pose while nothing touches the object (m²/s, rad²/s): it rests, and its
    # pose in P changes only if the palm moves it unseen. Not calibrated: steps without
    # contacts would count as covered for any width of band.
    q_translation_without_contact: float = 2.5e-5
    q_rotation_without_contact: float = 2.5e-3
    # Process noise density of each contact's surface position ξ (m²/s).
    q_contact_position: float = 2.5e-5 * CALIBRATED_K**2
    # Process noise density of each contact's normal force (N²/s).
    q_force: float = 25.0 * CALIBRATED_K**2
    # The model errors below are stated for steps of this length (s); at shorter periods
    # their variances grow by model_error_period / period (they do not average out).
    model_error_period: float = 0.05
    # Joint position model error (rad), added in quadrature to the sensor's σ_q.
    sigma_q_model: float = 0.004 * CALIBRATED_K
    # Torque model error (N·m), added in quadrature to the sensor's σ_τ (a point-contact
    # model explains only part of the torque in a power grasp: docs/design.md, 'Torque model
    # (12)–(13) and hard-finger contacts').
    sigma_tau_model: float = 1.0 * CALIBRATED_K
    # Contact force model: "normal" (the paper's frictionless point contact, eq. 13) or
    # "hard_finger" (a 3-D force per contact, kept inside the friction cone).
    contact_force_model: str = "hard_finger"
    # Friction coefficient of the cone of the hard-finger model.
    friction_coefficient: float = 1.0
    # Let the torque model (12)–(13) correct the pose through the contact normals (the
    # paper), or only the contact forces.
    torques_inform_pose: bool = True
    # Initial 1σ of a new contact's surface position (m) and normal force (N).
    initial_sigma_contact_position: float = 0.003
    initial_sigma_force: float = 2.0
    # Contact detection, eqs. (21)–(25): add when f > f_min and f/sqrt(max(d, d_floor)) > ρ₊,
    # remove when it drops below ρ₋ (ρ₋ < ρ₊: hysteresis).
    rho_plus: float = 100.0
    rho_minus: float = 10.0
    d_floor: float = 1e-4
    f_min: float = 1.0
    # A contact whose finger's joints carry less than release_torque (N·m, norm of τ_ext
    # over them) for release_delay (s) is dropped too: the finger has let go.
    release_torque: float = 0.08
    release_delay: float = 0.1
    # Only links closer than this to the estimated object are candidates (m); a contact
    # whose finger is further than this from it is dropped.
    detection_distance: float = 0.005
    # Torque signal for detection: "residual" (what no change of the held contacts' forces
    # explains: τ less its least-squares fit by their force directions) or "raw" (the
    # paper's τ).
    detection_torque: str = "residual"
    # Joint position model: "cartesian" (finger and object contact points compared in P) or
    # "at_measurement" (the paper's eq. 8 linearised at the measured joints: J⁺ of the same
    # mismatch, in joint space).
    position_model: str = "cartesian"
    # Run the update and the pose arithmetic compiled (measurement_kernel.py, motion_kernel.py)
    # with the default models ("cartesian", "hard_finger"); false, or any other model: numpy,
    # the reference. The same estimates to within rounding.
    compiled_update: bool = True
    # Contact position model error (m) at a fingertip sphere: penetration, compliance.
    sigma_contact_position: float = 0.001 * CALIBRATED_K
    # ... and of a flat link face's gap to the object along the contact normal (m): where
    # on the face it touches is not measured.
    sigma_flat_contact_normal: float = 0.003 * CALIBRATED_K
    # A box link's edge on a flat face of a box object is held level with it (one row per
    # box axis the estimate has within edge_alignment_max_angle (rad) of the face;
    # edge_alignment.py), with this model error (rad).
    edge_alignment: bool = True
    edge_alignment_max_angle: float = math.radians(10.0)
    sigma_edge_alignment: float = 0.005 * CALIBRATED_K
    # NIS gate probability of the χ² test; 0 turns the gate off.
    gate_probability: float = 0.9999
    # After this many gated steps in a row the measurement is taken with an inflated R.
    max_consecutive_rejections: int = 3
    # A finger point this far (m) from its anchor along the surface has slipped: re-anchor.
    slip_distance: float = 0.02
    # A joint whose position reading falls this far (rad) behind the integral of its
    # velocity is taken as stuck, and its reading replaced by that integral
    # (joint_readings.py); 0 turns the screen off. The integral is pulled towards the
    # reading with this time constant (s).
    stuck_reading_threshold: float = 0.1
    stuck_reading_time_constant: float = 0.5
    # A sample with a joint's |v| beyond max_velocity_multiple times the joint's velocity
    # limit in the hand model (rad/s), or its |τ| beyond max_torque_multiple times its
    # actuators' effort limit (N·m), is rejected and counted like a NaN sample, the estimate
    # kept (PLAUSIBLE_LIMIT_MULTIPLE: why 10). 0 or .inf turns a check off, and a joint whose
    # model states no limit is not checked; a multiple in (0, 1) would reject readings that
    # the model allows and is refused.
    max_velocity_multiple: float = PLAUSIBLE_LIMIT_MULTIPLE
    max_torque_multiple: float = PLAUSIBLE_LIMIT_MULTIPLE
    torque_input: TorqueInputConfig = dc.field(default_factory=TorqueInputConfig)

    def validate(self, where: str) -> None:
        def require(ok: bool, field: str, expected: str) -> None:
            if not ok:
                raise ValueError(f"{where}: field 'estimator.{field}' {expected}")

        require(0.001 <= self.period <= 0.1, "period", f"must be 1–100 ms, got {self.period} s")
        require(self.model_error_period > 0, "model_error_period", "must be positive")
        for field in ("q_translation", "q_rotation", "q_translation_without_contact",
                      "q_rotation_without_contact", "q_contact_position", "q_force",
                      "sigma_q_model", "sigma_tau_model", "sigma_contact_position",
                      "sigma_flat_contact_normal", "sigma_edge_alignment", "d_floor",
                      "rotation_damping_length",
                      "release_delay", "release_torque", "f_min", "detection_distance"):
            require(getattr(self, field) >= 0, field, "must be non-negative")
        for field in ("initial_sigma_contact_position", "initial_sigma_force"):
            require(getattr(self, field) > 0, field, "must be positive")
        require(0 < self.rho_minus < self.rho_plus, "rho_minus",
                f"must be positive and below rho_plus ({self.rho_plus}), got {self.rho_minus}")
        require(self.detection_torque in DETECTION_TORQUES, "detection_torque",
                f"must be one of {DETECTION_TORQUES}, got '{self.detection_torque}'")
        require(self.contact_force_model in CONTACT_FORCE_MODELS, "contact_force_model",
                f"must be one of {CONTACT_FORCE_MODELS}, got '{self.contact_force_model}'")
        require(self.friction_coefficient >= 0, "friction_coefficient", "must be non-negative")
        require(self.position_model in POSITION_MODELS, "position_model",
                f"must be one of {POSITION_MODELS}, got '{self.position_model}'")
        require(0 < self.edge_alignment_max_angle < math.pi / 4, "edge_alignment_max_angle",
                f"must be in (0, π/4) rad (a box's axes are π/2 apart), got "
                f"{self.edge_alignment_max_angle}")
        require(0 <= self.gate_probability < 1, "gate_probability", "must be in [0, 1)")
        require(self.max_consecutive_rejections >= 1, "max_consecutive_rejections",
                "must be at least 1")
        require(self.slip_distance > 0, "slip_distance", "must be positive")
        require(self.stuck_reading_threshold >= 0, "stuck_reading_threshold",
                "must be non-negative")
        require(self.stuck_reading_time_constant > 0, "stuck_reading_time_constant",
                "must be positive")
        for field in ("max_velocity_multiple", "max_torque_multiple"):
            value = getattr(self, field)
            require(value == 0 or value >= 1, field,
                    f"must be 0 (off), at least 1 or .inf (off), got {value}")
        require(self.torque_input.kind in ("", *TORQUE_KINDS), "torque_input.kind",
                f"must be '' or one of {TORQUE_KINDS}, got '{self.torque_input.kind}'")
        require(self.torque_input.sign in (1.0, -1.0), "torque_input.sign", "must be +1 or -1")


def parse_override(text: str, where: str = "--estimator") -> tuple[str, object]:
    """'FIELD=VALUE' -> (field, value) for a scalar field of EstimatorConfig, the value in the
    field's type (bool: true/false); errors name ``where`` and what was expected. The
    range of the value is checked by ``EstimatorConfig.validate`` once it is set."""
    types = {f.name: f.type for f in dc.fields(EstimatorConfig)
             if f.type in (bool, int, float, str)}
    field, separator, raw = text.partition("=")
    field = field.strip()
    if not separator or field not in types:
        raise ValueError(f"{where}: expected FIELD=VALUE with FIELD one of "
                         f"{', '.join(sorted(types))}; got '{text}'")
    kind, raw = types[field], raw.strip()
    if kind is bool:
        if raw.lower() not in ("true", "false"):
            raise ValueError(f"{where} {field}: expected true or false, got '{raw}'")
        return field, raw.lower() == "true"
    if kind is str:
        return field, raw
    try:
        value = kind(raw)
    except ValueError:
        raise ValueError(f"{where} {field}: expected {kind.__name__}, got '{raw}'") from None
    if not math.isfinite(value):
        raise ValueError(f"{where} {field}: expected a finite number, got '{raw}'")
    return field, value
