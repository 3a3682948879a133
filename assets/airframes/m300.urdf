<?xml version="1.0"?>
<!-- m300: geometry for rendering and contact, written by generate_urdf.py from m300.toml
     (edit the TOML and rerun it). Physics parameters live in the TOML; the inertial block equals
     its [body] table (checked by testbed.sim.airframe.load_airframe). One rigid link: arms, motors,
     propeller discs (visual rotor_<i> at TOML rotor i) and landing gear are fixed visuals of the
     body. Collision: body box + two skids. -->
<robot name="m300">
  <material name="frame"><color rgba="0.55 0.56 0.58 1"/></material>
  <material name="prop"><color rgba="0.15 0.15 0.16 0.85"/></material>
  <material name="motor"><color rgba="0.25 0.25 0.27 1"/></material>
  <link name="base">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="6.978"/>
      <inertia ixx="0.2" ixy="0" ixz="0" iyy="0.2" iyz="0" izz="0.35"/>
    </inertial>
    <visual name="body"><origin xyz="0 0 0" rpy="0 0 0"/><geometry><box size="0.34 0.24 0.16"/></geometry><material name="frame"/></visual>
    <visual name="arm_0"><origin xyz="0.158215 0.158215 0.03" rpy="0 1.43751 0.785398"/><geometry><cylinder radius="0.018" length="0.451504"/></geometry><material name="frame"/></visual>
    <visual name="motor_0"><origin xyz="0.31643 0.31643 0.03" rpy="0 0 0"/><geometry><cylinder radius="0.035" length="0.06"/></geometry><material name="motor"/></visual>
    <visual name="rotor_0"><origin xyz="0.31643 0.31643 0.06" rpy="0 0 0"/><geometry><cylinder radius="0.2667" length="0.008"/></geometry><material name="prop"/></visual>
    <visual name="arm_1"><origin xyz="-0.158215 0.158215 0.03" rpy="0 1.43751 2.35619"/><geometry><cylinder radius="0.018" length="0.451504"/></geometry><material name="frame"/></visual>
    <visual name="motor_1"><origin xyz="-0.31643 0.31643 0.03" rpy="0 0 0"/><geometry><cylinder radius="0.035" length="0.06"/></geometry><material name="motor"/></visual>
    <visual name="rotor_1"><origin xyz="-0.31643 0.31643 0.06" rpy="0 0 0"/><geometry><cylinder radius="0.2667" length="0.008"/></geometry><material name="prop"/></visual>
    <visual name="arm_2"><origin xyz="-0.158215 -0.158215 0.03" rpy="0 1.43751 -2.35619"/><geometry><cylinder radius="0.018" length="0.451504"/></geometry><material name="frame"/></visual>
    <visual name="motor_2"><origin xyz="-0.31643 -0.31643 0.03" rpy="0 0 0"/><geometry><cylinder radius="0.035" length="0.06"/></geometry><material name="motor"/></visual>
    <visual name="rotor_2"><origin xyz="-0.31643 -0.31643 0.06" rpy="0 0 0"/><geometry><cylinder radius="0.2667" length="0.008"/></geometry><material name="prop"/></visual>
    <visual name="arm_3"><origin xyz="0.158215 -0.158215 0.03" rpy="0 1.43751 -0.785398"/><geometry><cylinder radius="0.018" length="0.451504"/></geometry><material name="frame"/></visual>
    <visual name="motor_3"><origin xyz="0.31643 -0.31643 0.03" rpy="0 0 0"/><geometry><cylinder radius="0.035" length="0.06"/></geometry><material name="motor"/></visual>
    <visual name="rotor_3"><origin xyz="0.31643 -0.31643 0.06" rpy="0 0 0"/><geometry><cylinder radius="0.2667" length="0.008"/></geometry><material name="prop"/></visual>
    <visual name="leg_left"><origin xyz="0 0.11 -0.19" rpy="0.785398 0 0"/><geometry><cylinder radius="0.012" length="0.311127"/></geometry><material name="frame"/></visual>
    <visual name="skid_left"><origin xyz="0 0.22 -0.3" rpy="0 1.5708 0"/><geometry><cylinder radius="0.012" length="0.54"/></geometry><material name="frame"/></visual>
    <visual name="leg_right"><origin xyz="0 -0.11 -0.19" rpy="-0.785398 0 0"/><geometry><cylinder radius="0.012" length="0.311127"/></geometry><material name="frame"/></visual>
    <visual name="skid_right"><origin xyz="0 -0.22 -0.3" rpy="0 1.5708 0"/><geometry><cylinder radius="0.012" length="0.54"/></geometry><material name="frame"/></visual>
    <collision name="body"><origin xyz="0 0 0" rpy="0 0 0"/><geometry><box size="0.34 0.24 0.16"/></geometry></collision>
    <collision name="skid_left"><origin xyz="0 0.22 -0.3" rpy="0 0 0"/><geometry><box size="0.54 0.03 0.024"/></geometry></collision>
    <collision name="skid_right"><origin xyz="0 -0.22 -0.3" rpy="0 0 0"/><geometry><box size="0.54 0.03 0.024"/></geometry></collision>
  </link>
</robot>
