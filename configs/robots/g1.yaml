# Unitree G1 humanoid, 29-DoF rev 1.0 (3-DoF waist, 7-DoF arms, 6-DoF legs, rubber hands).
# Checked with: python -c "from xcontrol.robots.catalog import load_robot; print(load_robot('g1'))"
name: g1
description: "Unitree G1 29-DoF (rev 1.0): arms, 3-DoF waist as the trunk, legs"
urdf:
  package: example-robot-data
  path: robots/g1_description/urdf/g1_29dof_rev_1_0.urdf

body_frame:
  # pelvis: x forward (the head camera d435_link is at +0.05 m x), y left (left hip at +0.064 m
  # y), z up (torso above); FK-checked at the home pose.
  link: pelvis
  rpy: [0.0, 0.0, 0.0]

segments:
  LA: [left_shoulder_pitch_joint, left_shoulder_roll_joint, left_shoulder_yaw_joint,
       left_elbow_joint, left_wrist_roll_joint, left_wrist_pitch_joint, left_wrist_yaw_joint]
  RA: [right_shoulder_pitch_joint, right_shoulder_roll_joint, right_shoulder_yaw_joint,
       right_elbow_joint, right_wrist_roll_joint, right_wrist_pitch_joint, right_wrist_yaw_joint]
  TK: [waist_yaw_joint, waist_roll_joint, waist_pitch_joint]
  LL: [left_hip_pitch_joint, left_hip_roll_joint, left_hip_yaw_joint, left_knee_joint,
       left_ankle_pitch_joint, left_ankle_roll_joint]
  RL: [right_hip_pitch_joint, right_hip_roll_joint, right_hip_yaw_joint, right_knee_joint,
       right_ankle_pitch_joint, right_ankle_roll_joint]

keypoints:
  pelvis: pelvis
  neck: mid360_link               # no neck link: the head lidar sits on the torso's vertical axis (0.46 m above the pelvis)
  l_shoulder: left_shoulder_roll_link    # shoulder centre: the three shoulder axes pass within 14 mm
  l_elbow: left_elbow_link
  l_wrist: left_rubber_hand              # the hand (a rigid rubber hand is the G1's end effector)
  r_shoulder: right_shoulder_roll_link
  r_elbow: right_elbow_link
  r_wrist: right_rubber_hand
  l_hip: left_hip_roll_link              # on the hip roll axis, 0.03 m below the hip pitch axis
  l_knee: left_knee_link
  l_ankle: left_ankle_pitch_link
  r_hip: right_hip_roll_link
  r_knee: right_knee_link
  r_ankle: right_ankle_pitch_link

# unitree_rl_gym G1 default_joint_angles (legged_gym g1_config.py init_state): slightly bent
# legs, everything else 0 (elbows at 0 point the forearms forward).
home:
  left_hip_pitch_joint: -0.1
  left_knee_joint: 0.3
  left_ankle_pitch_joint: -0.2
  right_hip_pitch_joint: -0.1
  right_knee_joint: 0.3
  right_ankle_pitch_joint: -0.2

limits:
  position_margin: 0.05
  position_margin_source: >-
    Engineering margin (0.05 rad = 2.9 deg) inside the URDF limits; Unitree publishes no soft
    limits for the G1 URDF.
  continuous_range: 3.14159
  continuous_range_source: "all G1 joints are revolute; the value is unused"
  velocity_scale: 0.1
  velocity_source: >-
    The URDF velocity values are actuator maxima (20-37 rad/s); 10 % of them (2.0-3.7 rad/s)
    keeps commanded joint speeds at human-motion level. Not a vendor number.
  acceleration:
    default: 4.0
    source: "No vendor value. Engineering choice: the slowest scaled joint (2.0 rad/s) reaches full speed in 0.5 s."
  jerk:
    default: 40.0
    source: "No vendor value. Engineering choice: 10 x the acceleration per second (full acceleration in 0.1 s)."

notes: >-
  Arm ratio (forearm / upper arm): 0.226 / 0.185 = 1.22 (shoulder roll link -> elbow link ->
  rubber hand; the arm chain is rigid between these links, so the ratio does not depend on the
  pose) vs 1.43 in the paper's appendix table. With the wrist at the wrist yaw joint instead of the
  hand it would be 1.00. The paper lists the G1 without a trunk (probably a waist-locked model);
  this 29-DoF URDF has three waist joints, so they form the TK segment. Thigh 0.306 m, shin
  0.318 m (hip roll link -> knee -> ankle pitch).
