# Exp. 3 of the paper: in-hand manipulation. The brush is held in Exp. 2's fingertip grasp
# (fingertip_grasp.yaml: three fingertips on the handle's upper edge, the thumb's flat distal
# link on its bottom face), placed so that its centre of mass lies between the index and the
# middle fingertip, and the thumb's tip bent back off the handle. Then the fingers turn it back
# and forth: the index fingertip moves out while the ring fingertip moves in (proximal flexion
# traded against medial/distal, 0.3 rad), then the reverse, with the middle fingertip and the
# thumb as the pivot. As in the paper, the same four links touch the brush throughout: the
# index tip (on the head's edge by the shoulder), the middle and ring tips, and the thumb's
# flat link (README, "The paper's protocol for the in-hand rotation").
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
  # As in fingertip_grasp.yaml, 5 cm further towards the ring finger (y_P).
  X_PO:
    translation: [0.096, 0.01, 0.0]
    rotation: !Rpy { deg: [-38.0, 0.0, 90.0] }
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
  waypoints:
  - phase: approach
    time: 0.0
    q: [0.0, 0.5, 0.4, 0.4,  0.0, 0.5, 0.4, 0.4,  0.0, 0.5, 0.4, 0.4,  1.3, 0.8, 0.2, 0.2]
  - phase: approach
    time: 0.2
    q: [0.0, 0.5, 0.4, 0.4,  0.0, 0.5, 0.4, 0.4,  0.0, 0.5, 0.4, 0.4,  1.3, 0.8, 0.2, 0.2]
  - phase: close
    time: 0.8
    q: [0.0, 1.05, 0.85, 0.85,  0.0, 1.05, 0.85, 0.85,  0.0, 1.0, 0.8, 0.8,  1.3, 0.7, 1.0, -0.16]
  - phase: hold
    time: 1.5
    q: [0.0, 1.05, 0.85, 0.85,  0.0, 1.05, 0.85, 0.85,  0.0, 1.0, 0.8, 0.8,  1.3, 0.7, 1.0, -0.16]
  - phase: manipulate
    time: 2.2
    q: [0.0, 1.35, 0.55, 0.55,  0.0, 1.05, 0.85, 0.85,  0.0, 0.7, 1.1, 1.1,  1.3, 0.7, 1.0, -0.16]
  - phase: manipulate
    time: 3.0
    q: [0.0, 0.75, 1.15, 1.15,  0.0, 1.05, 0.85, 0.85,  0.0, 1.3, 0.5, 0.5,  1.3, 0.7, 1.0, -0.16]
  - phase: manipulate
    time: 3.7
    q: [0.0, 1.05, 0.85, 0.85,  0.0, 1.05, 0.85, 0.85,  0.0, 1.0, 0.8, 0.8,  1.3, 0.7, 1.0, -0.16]
  - phase: hold
    time: 4.5
    q: [0.0, 1.05, 0.85, 0.85,  0.0, 1.05, 0.85, 0.85,  0.0, 1.0, 0.8, 0.8,  1.3, 0.7, 1.0, -0.16]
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
# The estimator's defaults: unlike fingertip_grasp.yaml, the contacts' anchors slide (the
# default q_contact_position), chosen on the calibration seeds 100-119, where sticking ones
# end further off now that the thumb's level edge holds the roll (README, "Contacts that
# stick").
