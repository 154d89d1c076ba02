# Rethink Robotics Baxter: two 7-DoF arms on a fixed torso.
# Checked with: python -c "from xcontrol.robots.catalog import load_robot; print(load_robot('baxter'))"
name: baxter
description: "Rethink Robotics Baxter (dual 7-DoF arms, electric parallel grippers); head held fixed"
urdf:
  package: example-robot-data
  path: robots/baxter_description/urdf/baxter.urdf

body_frame:
  # torso: x forward (the head screen is at +0.18 m x), y left (left arm mount at +0.22 m y),
  # z up (head above); FK-checked at the home pose.
  link: torso
  rpy: [0.0, 0.0, 0.0]

segments:
  LA: [left_s0, left_s1, left_e0, left_e1, left_w0, left_w1, left_w2]
  RA: [right_s0, right_s1, right_e0, right_e1, right_w0, right_w1, right_w2]

keypoints:
  l_shoulder: left_lower_shoulder   # joint s1 (shoulder pitch), 0.27 m above s0
  l_elbow: left_lower_elbow         # joint e1 (elbow flexion)
  l_wrist: left_hand_link           # the flange ("hand"), 0.11 m beyond w2
  r_shoulder: right_lower_shoulder
  r_elbow: right_lower_elbow
  r_wrist: right_hand_link

# baxter_interface Limb.move_to_neutral: [s0, s1, e0, e1, w0, w1, w2] = [0, -0.55, 0, 0.75, 0,
# 1.26, 0] on both arms ("the center of their joint ranges").
home:
  left_s1: -0.55
  left_e1: 0.75
  left_w1: 1.26
  right_s1: -0.55
  right_e1: 0.75
  right_w1: 1.26

fixed_joints: {head_pan: 0.0}

limits:
  position_margin: 0.05
  position_margin_source: "Engineering margin (0.05 rad = 2.9 deg) inside the baxter_description URDF limits."
  continuous_range: 3.14159
  continuous_range_source: "all Baxter arm joints are revolute; the value is unused"
  velocity_scale: 1.0
  velocity_source: "URDF velocity limits 1.5 rad/s (s0-e1) and 4.0 rad/s (w0-w2)"
  acceleration:
    default: 3.0
    source: "No published value. Engineering choice: the slowest joint (1.5 rad/s) reaches full speed in 0.5 s."
  jerk:
    default: 30.0
    source: "No vendor value. Engineering choice: 10 x the acceleration per second (full acceleration in 0.1 s)."

gripper:
  type: parallel
  model: Rethink electric parallel gripper
  joints: [l_gripper_l_finger_joint, l_gripper_r_finger_joint, r_gripper_l_finger_joint,
           r_gripper_r_finger_joint]

notes: >-
  Not in the paper. Arm ratio (forearm / upper arm) with the arm straight (zero pose): 0.604 /
  0.371 = 1.63, shoulder at s1, elbow at e1, wrist at the flange (1.01 with the wrist at the w1
  joint). The flange is 0.23 m beyond w1, so the forearm length depends on w1: at the neutral
  home pose (w1 = 1.26) the ratio is 1.35. The arms are mounted 45 deg outward (arm mounts
  yawed +-0.785 rad).
