# PAL TIAGo++ (tiago_dual): two 7-DoF arms on a lifting torso and a mobile base.
# Checked with: python -c "from xcontrol.robots.catalog import load_robot; print(load_robot('tiago_dual'))"
name: tiago_dual
description: "PAL TIAGo++ (dual arm, Hey5 hands, wrist F/T sensors): arms only, torso lift and head held fixed"
urdf:
  package: example-robot-data
  path: robots/tiago_description/robots/tiago_dual.urdf

body_frame:
  # torso_lift_link: x forward (head_1 at +0.18 m x), y left (left arm mount at +0.19 m y), z up
  # (head above). Every arm keypoint hangs below it, so the torso lift and the base never enter
  # the arm FK.
  link: torso_lift_link
  rpy: [0.0, 0.0, 0.0]

segments:
  LA: [arm_left_1_joint, arm_left_2_joint, arm_left_3_joint, arm_left_4_joint,
       arm_left_5_joint, arm_left_6_joint, arm_left_7_joint]
  RA: [arm_right_1_joint, arm_right_2_joint, arm_right_3_joint, arm_right_4_joint,
       arm_right_5_joint, arm_right_6_joint, arm_right_7_joint]

keypoints:
  l_shoulder: arm_left_2_link    # joint 2 (shoulder pitch), where joints 2/3 set the upper-arm direction
  l_elbow: arm_left_4_link       # joint 4, the elbow flexion joint
  l_wrist: arm_left_tool_link    # tool flange after the wrist (before the F/T sensor and hand)
  r_shoulder: arm_right_2_link
  r_elbow: arm_right_4_link
  r_wrist: arm_right_tool_link

# PAL play_motion "home" (tiago_dual_robot: tiago_dual_bringup/config/motions/
# tiago_motions_general.yaml, arms tucked beside the torso, torso 0.15 m). arm_*_6_joint = 1.3898
# lies inside the wrist's 0.02 rad margin (URDF +-1.4137).
home:
  arm_left_1_joint: -1.1
  arm_left_2_joint: 1.4679
  arm_left_3_joint: 2.714
  arm_left_4_joint: 1.7095
  arm_left_5_joint: -1.7012
  arm_left_6_joint: 1.3898
  arm_left_7_joint: 0.0
  arm_right_1_joint: -1.1
  arm_right_2_joint: 1.4679
  arm_right_3_joint: 2.714
  arm_right_4_joint: 1.7095
  arm_right_5_joint: -1.7012
  arm_right_6_joint: 1.3898
  arm_right_7_joint: 0.0

# Not commanded: the torso lift is held at PAL's home height (it sits above the body frame, so it
# does not change any keypoint in the body frame); head joints stay at 0.
fixed_joints:
  torso_lift_joint: 0.15
  head_1_joint: 0.0
  head_2_joint: 0.0

limits:
  position_margin: 0.07
  position_margin_source: >-
    PAL safety_controller soft limits (tiago_description arm.urdf.xacro / wrist.urdf.xacro, see
    /work/shared/facts/hardware.md 2.2): eps 0.07 rad on arm joints 1-4 and 0.02 rad on the wrist
    joints 5-7 (position_margin_per_joint), so that xcontrol never commands into PAL's
    soft-limit zone.
  position_margin_per_joint:
    arm_left_5_joint: 0.02
    arm_left_6_joint: 0.02
    arm_left_7_joint: 0.02
    arm_right_5_joint: 0.02
    arm_right_6_joint: 0.02
    arm_right_7_joint: 0.02
  continuous_range: 3.14159
  continuous_range_source: "TIAGo++ arm joints are all revolute; the value is unused"
  velocity_scale: 1.0
  velocity_source: "URDF velocity limits (1.95/1.95/2.35/2.35/1.95/1.76/1.76 rad/s), hardware.md 2.2"
  acceleration:
    default: 3.5
    source: >-
      PAL publishes no acceleration limit (tiago_dual_moveit_config config/joint_limits.yaml:
      has_acceleration_limits false). Engineering choice: the slowest joint (1.76 rad/s) reaches
      full speed in 0.5 s; kept low because the TIAGo-SEA variant has series-elastic drives.
  jerk:
    default: 35.0
    source: >-
      No vendor value. Engineering choice: 10 x the acceleration per second (full acceleration
      in 0.1 s), a smooth teleoperation profile that does not excite the elastic drives.

workspace:
  # Wrist (tool flange) box in the body frame [m]. At torso 0.15 the top of the PMB2 base
  # collision mesh is at z = -0.74 here (base_link 0.94 m below, mesh top 0.20 m above it), so
  # z >= -0.60 keeps a downward-pointing Hey5 hand (~0.13 m beyond the flange) clear of it;
  # x >= -0.20 keeps the wrists off the torso column; the y bounds let each hand cross 0.35 m past
  # the midline for bimanual hand-overs. The reach is 0.67 m from the shoulder (arm_*_2_link).
  LA: {min: [-0.20, -0.35, -0.60], max: [0.95, 1.05, 0.55]}
  RA: {min: [-0.20, -1.05, -0.60], max: [0.95, 0.35, 0.55]}

gripper:
  type: hand
  model: PAL Hey5 (thumb, index, middle-ring-little actuated; other finger joints are coupled)
  joints: [hand_left_thumb_joint, hand_left_index_joint, hand_left_mrl_joint,
           hand_right_thumb_joint, hand_right_index_joint, hand_right_mrl_joint]

notes: >-
  Keypoints: shoulder = joint 2 (arm_*_2_link), elbow = joint 4 (arm_*_4_link), wrist = the tool
  flange arm_*_tool_link (0.046 m beyond joint 6/7), matching the human shoulder-elbow-wrist where
  the robot's hand stands for the human hand. Arm ratio (forearm / upper arm) with the arm
  straight (zero pose): 0.360 / 0.313 = 1.15 vs 1.16 in the paper's appendix table. The forearm
  length depends on joint 6 (the flange is offset from the wrist centre), so the ratio at the
  tucked home pose is lower (1.03). The example-robot-data URDF has wrist-2010 with the Schunk F/T
  sensor, hence arm_*_6_joint is +-1.4137 rad (81 deg), hardware.md 2.2. The TIAGo-SEA of the
  paper has no public URDF; this profile is its kinematic stand-in.
