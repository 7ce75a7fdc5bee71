# Estimation setup of the built-in scenario 'inhand_rotation' (diagrams/inhand_rotation.yaml): what the
# estimator needs to know about the hand, the object and the sensors, without the simulation.
#   drake-inhand replay LOG --setup diagrams/setups/inhand_rotation.yaml
#   python: drake_inhand.load_setup(path), then add_inhand_pose_estimator(builder, setup)
# Written by `python -m drake_inhand.sim.setup_files` from the scenario: edit the scenario and
# rerun it (a test fails while the two differ). A copy for another hand or object is edited
# freely; absent keys take their defaults, an unknown key is an error.
#
# Keys (SI units; angles in degrees only where a key says deg):
#   hand_model, palm_body: the hand's model file (package:// URL or path) and the body that
#     carries the palm frame P.
#   joint_names: the measured joints in the order of the q, v and tau inputs; []: the
#     model's revolute joints in the order of its positions.
#   object_model, object_body: the object's model file and its body, whose frame is O.
#   symmetry_axis_O: unit axis in O of the object's rotational symmetry; []: none.
#   gravity_P: the acceleration of gravity in P (m/s^2): the scenario's gravity in its palm
#     frame.
#   sensing: the joint readings' 1 sigma (sigma_q rad, sigma_v rad/s, .inf: no velocities;
#     sigma_tau N*m) and what the torques are (torque_kind: actuator or external).
#   initial_estimate: X_PO at the first step (here the scenario's true initial pose; a log's
#     own initial estimate replaces it) and its 1 sigma (m, deg) about each axis of P.
#   estimator: the filter's settings (drake_inhand.EstimatorConfig).
hand_model: package://drake_inhand_allegro/allegro_right_hand.urdf
palm_body: palm_link
joint_names: []
object_model: package://drake_inhand_models/objects/brush.sdf
object_body: brush
symmetry_axis_O: []
gravity_P: [9.81, 0.0, -6.006892549817768e-16]
sensing:
  sigma_q: 0.002
  sigma_v: 0.02
  sigma_tau: 0.02
  torque_kind: actuator
initial_estimate:
  X_PO:
    translation: [0.096, 0.01, 0.0]
    rotation: !Rpy
      deg: [-38.0, 0.0, 90.0]
  sigma_translation: 0.005
  sigma_rotation_deg: 3.0
estimator:
  enabled: true
  period: 0.05
  rotation_damping_length: 0.04
  q_translation: 0.00022500000000000002
  q_rotation: 0.0225
  q_translation_without_contact: 2.5e-05
  q_rotation_without_contact: 0.0025
  q_contact_position: 0.00022500000000000002
  q_force: 225.0
  model_error_period: 0.05
  sigma_q_model: 0.012
  sigma_tau_model: 3.0
  contact_force_model: hard_finger
  friction_coefficient: 1.0
  torques_inform_pose: true
  initial_sigma_contact_position: 0.003
  initial_sigma_force: 2.0
  rho_plus: 100.0
  rho_minus: 10.0
  d_floor: 0.0001
  f_min: 1.0
  release_torque: 0.08
  release_delay: 0.1
  detection_distance: 0.005
  detection_torque: residual
  position_model: cartesian
  compiled_update: true
  sigma_contact_position: 0.003
  sigma_flat_contact_normal: 0.009000000000000001
  edge_alignment: true
  edge_alignment_max_angle: 0.17453292519943295
  sigma_edge_alignment: 0.015
  gate_probability: 0.9999
  max_consecutive_rejections: 3
  slip_distance: 0.02
  stuck_reading_threshold: 0.1
  stuck_reading_time_constant: 0.5
  max_velocity_multiple: 10.0
  max_torque_multiple: 10.0
  torque_input:
    kind: ''
    sign: 1.0
    compensate_gravity: true
    compensate_damping: true
