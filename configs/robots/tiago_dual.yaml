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
    PAL safety_controller soft limits (pal-robotics/tiago_robot, tiago_description
    arm.urdf.xacro / wrist.urdf.xacro): eps 0.07 rad on arm joints 1-4 and 0.02 rad on the wrist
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

keep_out:
  # Where the arms must not go, in the body frame (torso_lift_link at torso 0.15) [m]: the
  # bounding boxes of the URDF's collision geometry (example-robot-data tiago_dual.urdf, meshes
  # from tiago_description / pmb2_description), computed with the fixed joints above. Every box
  # is inflated by `margin`; the checked points are each arm's elbow, mid-forearm, wrist flange
  # and hand tip (`hand` beyond the flange along the forearm, a Hey5 hand). Everything else the
  # arm reaches within its joint limits is allowed, arms hanging down and slightly behind the
  # shoulder included. tests/test_keep_out.py checks every box against the URDF geometry.
  margin: 0.03
  hand: 0.13
  volumes:
    - {name: base, min: [-0.188, -0.250, -1.014], max: [0.312, 0.250, -0.739],
       source: "base_link collision mesh pmb2/base/base_collision.stl, bounding box"}
    - {name: floor, min: [-.inf, -.inf, -.inf], max: [.inf, .inf, -1.014],
       source: "the ground: the lowest point of the base_link collision mesh (the wheels)"}
    - {name: torso_column, min: [-0.115, -0.115, -0.745], max: [0.115, 0.115, -0.195],
       source: "torso_fixed_column_link collision box 0.23 x 0.23 x 0.55"}
    - {name: torso_lift, min: [-0.163, -0.167, -0.467], max: [0.117, 0.168, 0.0],
       source: "torso_lift_link collision mesh torso_lift_collision_core.dae, bounding box"}
    - {name: shoulder_left, min: [-0.032, 0.129, -0.285], max: [0.078, 0.240, -0.190],
       source: "torso_lift_link collision mesh torso_lift_collision_shoulder.dae (left)"}
    - {name: shoulder_right, min: [-0.032, -0.231, -0.285], max: [0.078, -0.120, -0.190],
       source: "torso_lift_link collision mesh torso_lift_collision_shoulder.dae (right)"}
    - {name: neck, min: [0.079, -0.066, -0.122], max: [0.240, 0.065, 0.0],
       source: "torso_lift_link collision mesh torso_lift_collision_neck.dae, bounding box"}
    - {name: head, min: [0.103, -0.130, 0.004], max: [0.295, 0.130, 0.223],
       source: "head_1_link and head_2_link collision meshes at head 0/0, bounding box"}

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
