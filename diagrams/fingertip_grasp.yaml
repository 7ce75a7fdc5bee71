# Exp. 2 of the paper: a fingertip grasp of a brush. The hand grasps from above (palm down);
# three fingertips press one face of the handle and the thumb the opposite face. The brush
# starts off-centre and turns until the fingertip forces balance; its heavy head hangs
# outside the grasp. Where it comes to rest, the fingertips sit on the handle's upper edge
# and the thumb's tip and flat distal link on the bottom face's two edges.
description: Fingertip grasp of a brush; it turns until the forces balance.
duration: 2.5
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
  # The handle's long axis x_O along y_P, its faces across the line along which the
  # fingertips and the thumb squeeze.
  X_PO:
    translation: [0.096, 0.06, 0.0]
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
    q: [0.0, 1.05, 0.85, 0.85,  0.0, 1.05, 0.85, 0.85,  0.0, 1.0, 0.8, 0.8,  1.3, 0.7, 1.0, 0.0]
  - phase: hold
    time: 2.5
    q: [0.0, 1.05, 0.85, 0.85,  0.0, 1.05, 0.85, 0.85,  0.0, 1.0, 0.8, 0.8,  1.3, 0.7, 1.0, 0.0]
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
estimator:
  # The contacts stick where they touch (the motion model (6) assumes so): a contact's
  # place on the object has no process noise and moves only when the measurements say so,
  # or by re-anchoring when the finger slips. Anchors that slide (the default: a power
  # grasp's links roll around the object as they wrap) leave this brush free to drift along
  # its flat faces (README, "Contacts that stick").
  q_contact_position: 0.0
