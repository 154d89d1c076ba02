# Kinova Gen3 7-DoF on a table, treated as a right arm whose base is the right shoulder.
# Checked with: python -c "from xcontrol.robots.catalog import load_robot; print(load_robot('kinova_gen3'))"
name: kinova_gen3
description: "Kinova Gen3 7-DoF arm (table-mounted), one right arm whose base stands for the right shoulder"
urdf:
  file: kinova_gen3.urdf           # xcontrol/robots/descriptions/kinova_gen3.urdf (from ros2_kortex gen3_macro.xacro)

body_frame:
  # Body frame = base_link pitched by -90 deg: body x (forward) = base +z (up, the "candle"),
  # body y (left) = base +y, body z (up) = base -x. p_body = R(rpy)^T p_base, so the candle
  # pose's end effector (0, -0.025, 1.187) in base_link is 1.187 m "in front of" the shoulder.
  # Why: the one direction a human arm cannot point is straight back (the skeleton's arm rest
  # direction is forward for that reason); the one direction the table-mounted Gen3 cannot reach
  # is down into the table. This rotation maps the first onto the second (body -x = base -z):
  # reaching forward -> arm up (centre of the Gen3 workspace), arm hanging down -> reaching out
  # horizontally over the table along base +x, arm raised overhead -> horizontal along base -x,
  # sideways stays sideways. Forward and down, the bulk of the human arm's workspace, lands above
  # the shoulder's height (0.285 m); only a hand more than 0.285 m behind the shoulder would map
  # below the table: the table keep-out volume below forbids that, and the retarget node maps
  # such a pose to the nearest one above the table.
  link: base_link
  rpy: [0.0, -1.5707963267948966, 0.0]

segments:
  RA: [joint_1, joint_2, joint_3, joint_4, joint_5, joint_6, joint_7]

keypoints:
  r_shoulder: half_arm_1_link      # joint 2, 0.285 m above the base, 5 mm off the joint-1 axis: the shoulder centre
  r_elbow: forearm_link            # joint 4, the elbow
  r_wrist: end_effector_link       # tool flange (gripper interface)

# Kinova's "Home" (kortex_moveit_config gen3.srdf group_state Home, also the ros2_kortex
# examples): [0, 0.26, 3.14, -2.27, 0, 0.96, 1.57] rad, end effector at (0.456, 0.002, 0.434) m in
# base_link. Joint 3 = 3.14 lies outside the commandable +-(pi - margin) range, so home is the same
# end-effector pose with joint 3 = 0, solved by IK on this URDF (after rounding to 1e-4 rad:
# 0.02 mm and 0.003 deg from Kinova's Home).
home:
  joint_1: -0.0922
  joint_2: 0.258
  joint_3: 0.0
  joint_4: 2.273
  joint_5: -0.1104
  joint_6: -0.9639
  joint_7: -1.5088

limits:
  position_margin: 0.05
  position_margin_source: >-
    Engineering margin: more than one 50 Hz feedback period at full speed (1.3963 rad/s x 0.02 s
    = 0.028 rad); the URDF limits of joints 2/4/6 (+-2.24/2.57/2.09) are already the stricter
    User Guide values (ros2_kortex 7e0ac34, hardware.md 1.1).
  continuous_range: 3.141592653589793
  continuous_range_source: >-
    Joints 1/3/5/7 are continuous (infinite-turn) actuators. ros2_kortex wraps measured angles to
    [-pi, pi] and Kortex low-level commands are 0-360 deg (hardware.md 1.3), so commands are kept
    in (-pi, pi) (minus the margin) and never cross the wrap point.
  velocity_scale: 1.0
  velocity_source: >-
    URDF velocities 1.3963 rad/s (80 deg/s, joints 1-4) and 1.2218 rad/s (70 deg/s, joints 5-7),
    the same as kortex_moveit_config joint_limits.yaml max_velocity (hardware.md 1.1)
  acceleration:
    default: 8.6
    source: >-
      kortex_moveit_config kinova_gen3_7dof_robotiq_2f_85_moveit_config/config/joint_limits.yaml
      max_acceleration 8.6 rad/s^2 for all joints (hardware.md 1.1). The servo config
      kortex_description/arms/gen3/7dof/config/joint_limits.yaml is stricter (1 rad/s^2 joints
      1-4, 10 joints 5-7) and can be set per_joint for a gentler setup.
  jerk:
    default: 86.0
    source: >-
      Kinova publishes no jerk limit. Engineering choice: 10 x the acceleration per second (full
      acceleration reached in 0.1 s), a conservative teleoperation value that removes the
      position-interface jitter reported for Gen3 (ros2_kortex #328, moveit2 #3472).

keep_out:
  # Where the arm must not go, in the body frame [m] (body x = height above the mounting
  # surface, body y = base y, body z = -(base x)). The Gen3 URDF (ros2_kortex gen3_macro.xacro)
  # carries no collision geometry here, so the volumes come from its kinematics: the table is
  # everything below the mounting surface (base_link z = 0), the base actuator is the column up
  # to joint_1 (0.15643 m, URDF joint origin) with a 0.06 m half-width (an engineering value
  # that covers the base actuator; not a vendor figure). Every box is inflated by `margin`; the checked points are the
  # elbow, mid-forearm, flange and the gripper tip (`hand`: a Robotiq 2F-85, about 0.15 m from
  # the flange to the fingertips). tests/test_keep_out.py checks them against the URDF.
  margin: 0.03
  hand: 0.15
  volumes:
    - {name: table, min: [-.inf, -.inf, -.inf], max: [0.0, .inf, .inf],
       source: "the mounting surface: base_link z = 0"}
    - {name: base, min: [0.0, -0.06, -0.06], max: [0.15643, 0.06, 0.06],
       source: "base_link up to joint_1 (origin z 0.15643 m), half-width 0.06 m"}

gripper:
  type: parallel
  model: Robotiq 2F-85 on the Kortex interface (commanded through the Kortex API, no URDF joints)
  joints: []

notes: >-
  The paper "transforms its base link to correspond to the right shoulder": r_shoulder is joint 2
  (half_arm_1_link, 5 mm off the joint-1 axis), r_elbow joint 4, r_wrist the flange. Arm ratio
  with the arm straight (candle): 0.482 / 0.421 = 1.15, vs 1.59 in the paper's appendix table
  (the paper does not say which links it used; this profile keeps the anatomical choice). The
  forearm length depends on joint 6 (the flange is 0.167 m beyond the wrist centre), so the
  ratio at the home pose is lower (1.03). At home the flange is 0.43 m high and 0.46 m out over
  the table, which is a human arm hanging forward-down in the body frame.
