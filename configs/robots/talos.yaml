# PAL TALOS humanoid (talos_full_v2: 7-DoF arms, 2-DoF torso, 6-DoF legs, grippers).
# Checked with: python -c "from xcontrol.robots.catalog import load_robot; print(load_robot('talos'))"
name: talos
description: "PAL TALOS humanoid (talos_full_v2): 7-DoF arms, 2-DoF torso as the trunk, 6-DoF legs; head held"
urdf:
  package: example-robot-data
  path: robots/talos_data/robots/talos_full_v2.urdf

body_frame:
  # base_link (the pelvis): x forward (the head RGB-D camera is at +0.086 m x), y left (left hip
  # at +0.085 m y), z up (torso above); FK-checked at the home pose.
  link: base_link
  rpy: [0.0, 0.0, 0.0]

segments:
  LA: [arm_left_1_joint, arm_left_2_joint, arm_left_3_joint, arm_left_4_joint,
       arm_left_5_joint, arm_left_6_joint, arm_left_7_joint]
  RA: [arm_right_1_joint, arm_right_2_joint, arm_right_3_joint, arm_right_4_joint,
       arm_right_5_joint, arm_right_6_joint, arm_right_7_joint]
  TK: [torso_1_joint, torso_2_joint]
  LL: [leg_left_1_joint, leg_left_2_joint, leg_left_3_joint, leg_left_4_joint,
       leg_left_5_joint, leg_left_6_joint]
  RL: [leg_right_1_joint, leg_right_2_joint, leg_right_3_joint, leg_right_4_joint,
       leg_right_5_joint, leg_right_6_joint]

keypoints:
  pelvis: base_link
  neck: head_1_link              # the neck (head tilt) joint, 0.39 m above the pelvis
  l_shoulder: arm_left_2_link    # joints 2 and 3 intersect here (joint 1 is 0.14 m inboard)
  l_elbow: arm_left_4_link
  l_wrist: wrist_left_ft_link    # the wrist flange (F/T sensor face), 0.051 m beyond the wrist centre
  r_shoulder: arm_right_2_link
  r_elbow: arm_right_4_link
  r_wrist: wrist_right_ft_link
  l_hip: leg_left_1_link         # hip yaw/roll/pitch axes intersect here
  l_knee: leg_left_4_link
  l_ankle: leg_left_5_link       # ankle pitch/roll axes intersect here
  r_hip: leg_right_1_link
  r_knee: leg_right_4_link
  r_ankle: leg_right_5_link

# example-robot-data talos_data/srdf/talos.srdf group_state "half_sitting".
home:
  arm_left_1_joint: 0.25847
  arm_left_2_joint: 0.173046
  arm_left_3_joint: -0.0002
  arm_left_4_joint: -0.525366
  arm_left_7_joint: 0.1
  arm_right_1_joint: -0.25847
  arm_right_2_joint: -0.173046
  arm_right_3_joint: 0.0002
  arm_right_4_joint: -0.525366
  arm_right_7_joint: 0.1
  leg_left_3_joint: -0.411354
  leg_left_4_joint: 0.859395
  leg_left_5_joint: -0.448041
  leg_left_6_joint: -0.001708
  leg_right_3_joint: -0.411354
  leg_right_4_joint: 0.859395
  leg_right_5_joint: -0.448041
  leg_right_6_joint: -0.001708
  torso_2_joint: 0.006761

fixed_joints: {head_1_joint: 0.0, head_2_joint: 0.0}

limits:
  position_margin: 0.05
  position_margin_source: "Engineering margin (0.05 rad = 2.9 deg) inside the talos_full_v2 URDF limits."
  continuous_range: 3.14159
  continuous_range_source: "all TALOS joints are revolute; the value is unused"
  velocity_scale: 1.0
  velocity_source: "talos_full_v2 URDF velocity limits (1.76-7.0 rad/s)"
  acceleration:
    default: 3.5
    source: "No published value. Engineering choice: the slowest joint (1.76 rad/s) reaches full speed in 0.5 s."
  jerk:
    default: 35.0
    source: "No vendor value. Engineering choice: 10 x the acceleration per second (full acceleration in 0.1 s)."

gripper:
  type: parallel
  model: PAL TALOS gripper (one actuated joint per side, the finger joints mimic it)
  joints: [gripper_left_joint, gripper_right_joint]

notes: >-
  talos_full_v2 and talos_reduced both carry the complete 7-joint arm chains; talos_full_v2 is
  used because it is generated from PAL's current talos_full_v2 xacro, with updated inertias and
  the slightly tighter arm/torso limits. Arm ratio (forearm / upper arm): 0.316 / 0.274 = 1.15
  with the arm straight (zero pose), shoulder at joint 2, elbow at joint 4, wrist at the flange;
  with the wrist at the wrist centre (arm_*_7_link) it would be 0.97 (the paper lists ATLAS at
  1.00 and has no TALOS). Thigh 0.380 m, shin 0.325 m.
