<?xml version="1.0"?>
<!--
  Kinova Gen3 7-DoF arm: kinematics only (no meshes), for xcontrol FK and limits.

  Source: Kinovarobotics/ros2_kortex @ 1fdbef3 (2026-04-03),
  kortex_description/arms/gen3/7dof/urdf/gen3_macro.xacro, as transcribed in
  /work/shared/facts/hardware.md section 1.1 (joint origins, axes, limits, velocities, efforts).
  The origins are copied verbatim (rpy 3.1416 / 1.5708 as in the source); the ~1e-16 rpy terms
  of the source are dropped. Inertial blocks: masses, centres of mass and inertias of the same
  macro (Kinovarobotics/ros2_kortex @ 0d60040, bracelet with the vision module); they are here so
  that URDF parsers accept the file, xcontrol uses only the kinematics.

  Limits:
  - joint_1/3/5/7 are `continuous` as in the source (use_external_cable:=false). xcontrol bounds
    them with the profile's `limits.continuous_range` (configs/robots/kinova_gen3.yaml).
  - joint_2/4/6 use the URDF values of commit 7e0ac34 (2024-10-07, "as per the values in the User
    Guides"): +-2.24, +-2.57, +-2.09 rad. These are stricter than the ros2_control command clamps
    (+-2.41, +-2.66, +-2.23), and a stack should use the stricter values.
  - Velocity: 1.3963 rad/s (80 deg/s, large actuators, joints 1-4), 1.2218 rad/s (70 deg/s, small
    actuators, joints 5-7). Effort 39 N.m (joints 1-4), 9 N.m (joints 5-7).

  Zero-pose check ("candle"): end_effector_link at (0, -0.0249, 1.1874) m in base_link
  (hardware.md section 1.1, verified FK); tests/test_gen3_urdf.py checks it within 1 mm and checks
  the FK against the classic DH table of the Gen3 User Guide (p.205) over 1000 configurations.
-->
<robot name="kinova_gen3">
  <link name="base_link">
    <inertial>
      <origin xyz="-0.000648 -0.000166 0.084487" rpy="0 0 0"/>
      <mass value="1.697"/>
      <inertia ixx="0.004622" ixy="9E-06" ixz="6E-05" iyy="0.004495" iyz="9E-06" izz="0.002079"/>
    </inertial>
  </link>
  <link name="shoulder_link">
    <inertial>
      <origin xyz="-2.3E-05 -0.010364 -0.07336" rpy="0 0 0"/>
      <mass value="1.3773"/>
      <inertia ixx="0.00457" ixy="1E-06" ixz="2E-06" iyy="0.004831" iyz="0.000448" izz="0.001409"/>
    </inertial>
  </link>
  <link name="half_arm_1_link">
    <inertial>
      <origin xyz="-4.4E-05 -0.09958 -0.013278" rpy="0 0 0"/>
      <mass value="1.1636"/>
      <inertia ixx="0.011088" ixy="5E-06" ixz="0" iyy="0.001072" iyz="-0.000691" izz="0.011255"/>
    </inertial>
  </link>
  <link name="half_arm_2_link">
    <inertial>
      <origin xyz="-4.4E-05 -0.006641 -0.117892" rpy="0 0 0"/>
      <mass value="1.1636"/>
      <inertia ixx="0.010932" ixy="0" ixz="-7E-06" iyy="0.011127" iyz="0.000606" izz="0.001043"/>
    </inertial>
  </link>
  <link name="forearm_link">
    <inertial>
      <origin xyz="-1.8E-05 -0.075478 -0.015006" rpy="0 0 0"/>
      <mass value="0.9302"/>
      <inertia ixx="0.008147" ixy="-1E-06" ixz="0" iyy="0.000631" iyz="-0.0005" izz="0.008316"/>
    </inertial>
  </link>
  <link name="spherical_wrist_1_link">
    <inertial>
      <origin xyz="1E-06 -0.009432 -0.063883" rpy="0 0 0"/>
      <mass value="0.6781"/>
      <inertia ixx="0.001596" ixy="0" ixz="0" iyy="0.001607" iyz="0.000256" izz="0.000399"/>
    </inertial>
  </link>
  <link name="spherical_wrist_2_link">
    <inertial>
      <origin xyz="1E-06 -0.045483 -0.00965" rpy="0 0 0"/>
      <mass value="0.6781"/>
      <inertia ixx="0.001641" ixy="0" ixz="0" iyy="0.00041" iyz="-0.000278" izz="0.001641"/>
    </inertial>
  </link>
  <link name="bracelet_link">
    <inertial>
      <origin xyz="0.000281 0.011402 -0.029798" rpy="0 0 0"/>
      <mass value="0.5"/>
      <inertia ixx="0.000587" ixy="3E-06" ixz="3E-06" iyy="0.000369" iyz="-0.000118" izz="0.000609"/>
    </inertial>
  </link>
  <link name="end_effector_link"/>

  <joint name="joint_1" type="continuous">
    <origin xyz="0 0 0.15643" rpy="3.1416 0 0"/>
    <parent link="base_link"/>
    <child link="shoulder_link"/>
    <axis xyz="0 0 1"/>
    <limit effort="39" velocity="1.3963"/>
  </joint>
  <joint name="joint_2" type="revolute">
    <origin xyz="0 0.005375 -0.12838" rpy="1.5708 0 0"/>
    <parent link="shoulder_link"/>
    <child link="half_arm_1_link"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.24" upper="2.24" effort="39" velocity="1.3963"/>
  </joint>
  <joint name="joint_3" type="continuous">
    <origin xyz="0 -0.21038 -0.006375" rpy="-1.5708 0 0"/>
    <parent link="half_arm_1_link"/>
    <child link="half_arm_2_link"/>
    <axis xyz="0 0 1"/>
    <limit effort="39" velocity="1.3963"/>
  </joint>
  <joint name="joint_4" type="revolute">
    <origin xyz="0 0.006375 -0.21038" rpy="1.5708 0 0"/>
    <parent link="half_arm_2_link"/>
    <child link="forearm_link"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.57" upper="2.57" effort="39" velocity="1.3963"/>
  </joint>
  <joint name="joint_5" type="continuous">
    <origin xyz="0 -0.20843 -0.006375" rpy="-1.5708 0 0"/>
    <parent link="forearm_link"/>
    <child link="spherical_wrist_1_link"/>
    <axis xyz="0 0 1"/>
    <limit effort="9" velocity="1.2218"/>
  </joint>
  <joint name="joint_6" type="revolute">
    <origin xyz="0 0.00017505 -0.10593" rpy="1.5708 0 0"/>
    <parent link="spherical_wrist_1_link"/>
    <child link="spherical_wrist_2_link"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.09" upper="2.09" effort="9" velocity="1.2218"/>
  </joint>
  <joint name="joint_7" type="continuous">
    <origin xyz="0 -0.10593 -0.00017505" rpy="-1.5708 0 0"/>
    <parent link="spherical_wrist_2_link"/>
    <child link="bracelet_link"/>
    <axis xyz="0 0 1"/>
    <limit effort="9" velocity="1.2218"/>
  </joint>
  <joint name="end_effector" type="fixed">
    <origin xyz="0 0 -0.061525" rpy="3.14159265358979 0 0"/>
    <parent link="bracelet_link"/>
    <child link="end_effector_link"/>
  </joint>
</robot>
