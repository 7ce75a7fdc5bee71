# Exp. 1 of the paper: a power grasp of a ketchup bottle. The bottle stands nearly upright
# (its axis z_O along the palm's y_P, which points up, leaning 8° towards the palm), 3 cm off
# the palm. All fingers wrap around it with several links each; closing pulls it into the
# palm and tilts it.
description: Power grasp of a bottle; it shifts and tilts while the hand closes.
duration: 2.5
plant_config:
  time_step: 0.001
  discrete_contact_approximation: sap
  contact_model: point
hand:
  model: package://drake_inhand_allegro/allegro_right_hand.urdf
  palm_body: palm_link
  # Palm frame P: x_P (palm normal) horizontal, y_P up, z_P (fingers) horizontal.
  X_WP:
    translation: [0.0, 0.0, 0.2]
    rotation: !Rpy { deg: [90.0, 0.0, 0.0] }
  kp: 3.0
  kd: 0.1
object:
  model: package://drake_inhand_models/objects/bottle.sdf
  body: bottle
  symmetry_axis_O: [0.0, 0.0, 1.0]
  X_PO:
    translation: [0.06, -0.01, 0.025]
    rotation: !Rpy { deg: [-90.0, 0.0, 8.0] }
vision:
  translation_error: [0.004, -0.003, 0.003]
  rotation_error_deg: [2.0, -1.5, 1.0]
  sigma_translation: 0.005
  sigma_rotation_deg: 3.0
grasp:
  joint_names: [joint_0.0, joint_1.0, joint_2.0, joint_3.0,
                joint_4.0, joint_5.0, joint_6.0, joint_7.0,
                joint_8.0, joint_9.0, joint_10.0, joint_11.0,
                joint_12.0, joint_13.0, joint_14.0, joint_15.0]
  # Per finger: abduction, proximal, medial, distal; thumb: rotation, abduction, flexions.
  waypoints:
  - phase: approach
    time: 0.0
    q: [0.0, 0.0, 0.0, 0.0,  0.0, 0.0, 0.0, 0.0,  0.0, 0.0, 0.0, 0.0,  1.3, 0.0, 0.0, 0.0]
  - phase: approach
    time: 0.2
    q: [0.0, 0.0, 0.0, 0.0,  0.0, 0.0, 0.0, 0.0,  0.0, 0.0, 0.0, 0.0,  1.3, 0.0, 0.0, 0.0]
  - phase: close
    time: 0.8
    q: [0.0, 0.8, 1.3, 1.2,  0.0, 0.8, 1.3, 1.2,  0.0, 0.8, 1.3, 1.2,  1.3, 0.6, 1.2, 1.2]
  - phase: hold
    time: 2.5
    q: [0.0, 0.8, 1.3, 1.2,  0.0, 0.8, 1.3, 1.2,  0.0, 0.8, 1.3, 1.2,  1.3, 0.6, 1.2, 1.2]
support:
  enabled: true
  release_time: 1.0
  ramp_duration: 0.3
sensor:
  rate_hz: 1000.0
  sigma_q: 0.002
  sigma_v: 0.02
  sigma_tau: 0.02
  torque_kind: actuator
