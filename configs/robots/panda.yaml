# Franka Emika Panda 7-DoF on a table, treated like the Kinova Gen3: one right arm whose base is
# the right shoulder.
# Checked with: python -c "from xcontrol.robots.catalog import load_robot; print(load_robot('panda'))"
name: panda
description: "Franka Emika Panda 7-DoF arm (table-mounted), one right arm whose base stands for the right shoulder"
urdf:
  package: example-robot-data
  path: robots/panda_description/urdf/panda.urdf

body_frame:
  # Same mapping as kinova_gen3.yaml: base pitched by -90 deg, so body forward = base up,
  # body up = base -x, body left = base y. The direction a human arm cannot point (straight
  # back) maps into the table, the human's forward/down workspace maps above the table.
  link: panda_link0
  rpy: [0.0, -1.5707963267948966, 0.0]

segments:
  RA: [panda_joint1, panda_joint2, panda_joint3, panda_joint4, panda_joint5, panda_joint6,
       panda_joint7]

keypoints:
  r_shoulder: panda_link2     # joints 1 and 2 intersect here, 0.333 m above the base
  r_elbow: panda_link4        # joint 4, the elbow
  r_wrist: panda_link8        # the flange

# panda_description/srdf/panda.srdf group_state "default" (Franka's "ready" pose).
home:
  panda_joint1: 0.0
  panda_joint2: -0.785398
  panda_joint3: 0.0
  panda_joint4: -2.35619
  panda_joint5: 0.0
  panda_joint6: 1.5707
  panda_joint7: 0.785398

limits:
  position_margin: 0.05
  position_margin_source: >-
    Engineering margin: more than one 50 Hz feedback period at full speed (2.61 rad/s x 0.02 s =
    0.052 rad would be the worst case on joints 5-7; the URDF limits are Franka's datasheet
    limits).
  continuous_range: 3.14159
  continuous_range_source: "all Panda joints are revolute; the value is unused"
  velocity_scale: 1.0
  velocity_source: "URDF velocity limits 2.175 rad/s (joints 1-4) and 2.61 rad/s (joints 5-7), Franka datasheet values"
  acceleration:
    default: 9.0
    source: >-
      90 % of libfranka's rate limiter kMaxJointAcceleration (10 rad/s^2 minus kLimitEps,
      rate_limiting.h), so xcontrol stays inside the
      limit libfranka enforces.
  jerk:
    default: 90.0
    source: >-
      Engineering choice: 10 x the acceleration per second (full acceleration in 0.1 s).
      libfranka's kMaxJointJerk (5000 rad/s^3) is the ceiling of its 1 kHz loop, far above a
      smooth teleoperation profile.

workspace:
  # Flange box in the body frame [m]: body x = height above the mounting surface, y = base y,
  # z = -(base x). Reach 0.855 m from the shoulder (0.333 m above the base); x >= 0.20 keeps the
  # Franka hand (0.103 m to the fingertip centre) above the table.
  RA: {min: [0.20, -0.85, -0.85], max: [1.19, 0.85, 0.85]}

gripper:
  type: parallel
  model: Franka Hand
  joints: [panda_finger_joint1, panda_finger_joint2]

notes: >-
  Not in the paper. Arm ratio (forearm / upper arm) at the home pose, joint 6 at 90 deg so that the
  flange continues the forearm: 0.473 / 0.327 = 1.45 (the forearm is 0.53 m at most over the joint
  range). The flange is 0.088 m off the forearm axis, so the forearm length depends on joint 6: at
  the zero pose (wrist folded) the ratio is 0.86.
