# Exp. 3 of the paper: in-hand manipulation. Three fingertips and the thumb pinch the brush
# from above (it rolls about its handle while the fingers close), then turn it back and forth
# about the pinch axis z_P: the index fingertip moves out while the ring fingertip moves in
# (proximal flexion traded against medial/distal), then the reverse, with the thumb and the
# middle fingertip as the pivot.
description: The brush, held by the fingertips, is rotated back and forth by the fingers.
duration: 4.5
plant_config:
  time_step: 0.001
  discrete_contact_approximation: sap
  contact_model: point
hand:
  model: package://drake_inhand_allegro/allegro_right_hand.urdf
  palm_body: palm_link
  # Palm frame P: x_P (palm normal) points down, z_P (fingers) along the world's x.
  X_WP:
    translation: [0.0, 0.0, 0.3]
    rotation: !Rpy { deg: [0.0, 90.0, 0.0] }
  kp: 3.0
  kd: 0.1
object:
  model: package://drake_inhand_models/objects/brush.sdf
  body: brush
  symmetry_axis_O: []
  # The handle's long axis x_O along y_P, its thin side z_O along z_P, tilted.
  X_PO:
    translation: [0.104, 0.06, -0.004]
    rotation: !Rpy { deg: [10.0, 0.0, 85.0] }
vision:
  translation_error: [-0.004, 0.004, 0.003]
  rotation_error_deg: [-2.0, 2.0, 1.5]
  sigma_translation: 0.005
  sigma_rotation_deg: 3.0
grasp:
  joint_names: [joint_0.0, joint_1.0, joint_2.0, joint_3.0,
                joint_4.0, joint_5.0, joint_6.0, joint_7.0,
                joint_8.0, joint_9.0, joint_10.0, joint_11.0,
                joint_12.0, joint_13.0, joint_14.0, joint_15.0]
  # Index out / ring in turns the brush one way about z_P, the reverse the other way.
  waypoints:
  - phase: approach
    time: 0.0
    q: [0.0, 0.5, 0.4, 0.4,  0.0, 0.5, 0.4, 0.4,  0.0, 0.5, 0.4, 0.4,  1.3, 0.7, 0.2, 0.0]
  - phase: approach
    time: 0.2
    q: [0.0, 0.5, 0.4, 0.4,  0.0, 0.5, 0.4, 0.4,  0.0, 0.5, 0.4, 0.4,  1.3, 0.7, 0.2, 0.0]
  - phase: close
    time: 0.8
    q: [0.0, 1.05, 0.85, 0.85,  0.0, 1.05, 0.85, 0.85,  0.0, 1.05, 0.85, 0.85,  1.3, 0.7, 1.0, 0.0]
  - phase: hold
    time: 1.5
    q: [0.0, 1.05, 0.85, 0.85,  0.0, 1.05, 0.85, 0.85,  0.0, 1.05, 0.85, 0.85,  1.3, 0.7, 1.0, 0.0]
  - phase: manipulate
    time: 2.2
    q: [0.0, 1.3, 0.6, 0.6,  0.0, 1.05, 0.85, 0.85,  0.0, 0.8, 1.1, 1.1,  1.3, 0.7, 1.0, 0.0]
  - phase: manipulate
    time: 3.0
    q: [0.0, 0.8, 1.1, 1.1,  0.0, 1.05, 0.85, 0.85,  0.0, 1.3, 0.6, 0.6,  1.3, 0.7, 1.0, 0.0]
  - phase: manipulate
    time: 3.7
    q: [0.0, 1.05, 0.85, 0.85,  0.0, 1.05, 0.85, 0.85,  0.0, 1.05, 0.85, 0.85,  1.3, 0.7, 1.0, 0.0]
  - phase: hold
    time: 4.5
    q: [0.0, 1.05, 0.85, 0.85,  0.0, 1.05, 0.85, 0.85,  0.0, 1.05, 0.85, 0.85,  1.3, 0.7, 1.0, 0.0]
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
