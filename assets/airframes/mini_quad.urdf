<?xml version="1.0"?>
<!-- mini_quad: geometry for rendering and contact, written by generate_urdf.py from mini_quad.toml
     (edit the TOML and rerun it). Physics parameters live in the TOML; the inertial block equals
     its [body] table (checked by testbed.sim.airframe.load_airframe). One rigid link: arms, motors,
     propeller discs (visual rotor_<i> at TOML rotor i) and landing gear are fixed visuals of the
     body. Collision: body box + two skids. -->
<robot name="mini_quad">
  <material name="frame"><color rgba="0.92 0.92 0.9 1"/></material>
  <material name="prop"><color rgba="0.15 0.15 0.16 0.85"/></material>
  <material name="motor"><color rgba="0.25 0.25 0.27 1"/></material>
  <link name="base">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="1.38"/>
      <inertia ixx="0.012" ixy="0" ixz="0" iyy="0.012" iyz="0" izz="0.02"/>
    </inertial>
    <visual name="body"><origin xyz="0 0 0" rpy="0 0 0"/><geometry><box size="0.2 0.13 0.1"/></geometry><material name="frame"/></visual>
    <visual name="arm_0"><origin xyz="0.061872 0.061872 0.015" rpy="0 1.40102 0.785398"/><geometry><cylinder radius="0.012" length="0.177553"/></geometry><material name="frame"/></visual>
    <visual name="motor_0"><origin xyz="0.123744 0.123744 0" rpy="0 0 0"/><geometry><cylinder radius="0.014" length="0.06"/></geometry><material name="motor"/></visual>
    <visual name="rotor_0"><origin xyz="0.123744 0.123744 0.03" rpy="0 0 0"/><geometry><cylinder radius="0.12" length="0.008"/></geometry><material name="prop"/></visual>
    <visual name="arm_1"><origin xyz="-0.061872 0.061872 0.015" rpy="0 1.40102 2.35619"/><geometry><cylinder radius="0.012" length="0.177553"/></geometry><material name="frame"/></visual>
    <visual name="motor_1"><origin xyz="-0.123744 0.123744 0" rpy="0 0 0"/><geometry><cylinder radius="0.014" length="0.06"/></geometry><material name="motor"/></visual>
    <visual name="rotor_1"><origin xyz="-0.123744 0.123744 0.03" rpy="0 0 0"/><geometry><cylinder radius="0.12" length="0.008"/></geometry><material name="prop"/></visual>
    <visual name="arm_2"><origin xyz="-0.061872 -0.061872 0.015" rpy="0 1.40102 -2.35619"/><geometry><cylinder radius="0.012" length="0.177553"/></geometry><material name="frame"/></visual>
    <visual name="motor_2"><origin xyz="-0.123744 -0.123744 0" rpy="0 0 0"/><geometry><cylinder radius="0.014" length="0.06"/></geometry><material name="motor"/></visual>
    <visual name="rotor_2"><origin xyz="-0.123744 -0.123744 0.03" rpy="0 0 0"/><geometry><cylinder radius="0.12" length="0.008"/></geometry><material name="prop"/></visual>
    <visual name="arm_3"><origin xyz="0.061872 -0.061872 0.015" rpy="0 1.40102 -0.785398"/><geometry><cylinder radius="0.012" length="0.177553"/></geometry><material name="frame"/></visual>
    <visual name="motor_3"><origin xyz="0.123744 -0.123744 0" rpy="0 0 0"/><geometry><cylinder radius="0.014" length="0.06"/></geometry><material name="motor"/></visual>
    <visual name="rotor_3"><origin xyz="0.123744 -0.123744 0.03" rpy="0 0 0"/><geometry><cylinder radius="0.12" length="0.008"/></geometry><material name="prop"/></visual>
    <visual name="leg_left"><origin xyz="0 0.045 -0.09" rpy="0.844154 0 0"/><geometry><cylinder radius="0.012" length="0.120416"/></geometry><material name="frame"/></visual>
    <visual name="skid_left"><origin xyz="0 0.09 -0.13" rpy="0 1.5708 0"/><geometry><cylinder radius="0.012" length="0.4"/></geometry><material name="frame"/></visual>
    <visual name="leg_right"><origin xyz="0 -0.045 -0.09" rpy="-0.844154 0 0"/><geometry><cylinder radius="0.012" length="0.120416"/></geometry><material name="frame"/></visual>
    <visual name="skid_right"><origin xyz="0 -0.09 -0.13" rpy="0 1.5708 0"/><geometry><cylinder radius="0.012" length="0.4"/></geometry><material name="frame"/></visual>
    <collision name="body"><origin xyz="0 0 0" rpy="0 0 0"/><geometry><box size="0.2 0.13 0.1"/></geometry></collision>
    <collision name="skid_left"><origin xyz="0 0.09 -0.13" rpy="0 0 0"/><geometry><box size="0.4 0.03 0.024"/></geometry></collision>
    <collision name="skid_right"><origin xyz="0 -0.09 -0.13" rpy="0 0 0"/><geometry><box size="0.4 0.03 0.024"/></geometry></collision>
  </link>
</robot>
