<?xml version="1.0"?>
<!-- octo_test: geometry for rendering and contact, written by generate_urdf.py from octo_test.toml
     (edit the TOML and rerun it). Physics parameters live in the TOML; the inertial block equals
     its [body] table (checked by testbed.sim.airframe.load_airframe). One rigid link: arms, motors,
     propeller discs (visual rotor_<i> at TOML rotor i) and landing gear are fixed visuals of the
     body. Collision: body box + two skids. -->
<robot name="octo_test">
  <material name="frame"><color rgba="0.8 0.35 0.1 1"/></material>
  <material name="prop"><color rgba="0.15 0.15 0.16 0.85"/></material>
  <material name="motor"><color rgba="0.25 0.25 0.27 1"/></material>
  <link name="base">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="10"/>
      <inertia ixx="0.8" ixy="0" ixz="0" iyy="0.8" iyz="0" izz="1.5"/>
    </inertial>
    <visual name="body"><origin xyz="0 0 0" rpy="0 0 0"/><geometry><box size="0.4 0.4 0.16"/></geometry><material name="frame"/></visual>
    <visual name="arm_0"><origin xyz="0.300261 0.124372 0.02" rpy="0 1.50934 0.392699"/><geometry><cylinder radius="0.018" length="0.65123"/></geometry><material name="frame"/></visual>
    <visual name="motor_0"><origin xyz="0.600522 0.248744 0.01" rpy="0 0 0"/><geometry><cylinder radius="0.03" length="0.06"/></geometry><material name="motor"/></visual>
    <visual name="rotor_0"><origin xyz="0.600522 0.248744 0.04" rpy="0 0 0"/><geometry><cylinder radius="0.2286" length="0.008"/></geometry><material name="prop"/></visual>
    <visual name="arm_1"><origin xyz="0.124372 0.300261 0.02" rpy="0 1.50934 1.1781"/><geometry><cylinder radius="0.018" length="0.65123"/></geometry><material name="frame"/></visual>
    <visual name="motor_1"><origin xyz="0.248744 0.600522 0.01" rpy="0 0 0"/><geometry><cylinder radius="0.03" length="0.06"/></geometry><material name="motor"/></visual>
    <visual name="rotor_1"><origin xyz="0.248744 0.600522 0.04" rpy="0 0 0"/><geometry><cylinder radius="0.2286" length="0.008"/></geometry><material name="prop"/></visual>
    <visual name="arm_2"><origin xyz="-0.124372 0.300261 0.02" rpy="0 1.50934 1.96349"/><geometry><cylinder radius="0.018" length="0.65123"/></geometry><material name="frame"/></visual>
    <visual name="motor_2"><origin xyz="-0.248744 0.600522 0.01" rpy="0 0 0"/><geometry><cylinder radius="0.03" length="0.06"/></geometry><material name="motor"/></visual>
    <visual name="rotor_2"><origin xyz="-0.248744 0.600522 0.04" rpy="0 0 0"/><geometry><cylinder radius="0.2286" length="0.008"/></geometry><material name="prop"/></visual>
    <visual name="arm_3"><origin xyz="-0.300261 0.124372 0.02" rpy="0 1.50934 2.74889"/><geometry><cylinder radius="0.018" length="0.65123"/></geometry><material name="frame"/></visual>
    <visual name="motor_3"><origin xyz="-0.600522 0.248744 0.01" rpy="0 0 0"/><geometry><cylinder radius="0.03" length="0.06"/></geometry><material name="motor"/></visual>
    <visual name="rotor_3"><origin xyz="-0.600522 0.248744 0.04" rpy="0 0 0"/><geometry><cylinder radius="0.2286" length="0.008"/></geometry><material name="prop"/></visual>
    <visual name="arm_4"><origin xyz="-0.300261 -0.124372 0.02" rpy="0 1.50934 -2.74889"/><geometry><cylinder radius="0.018" length="0.65123"/></geometry><material name="frame"/></visual>
    <visual name="motor_4"><origin xyz="-0.600522 -0.248744 0.01" rpy="0 0 0"/><geometry><cylinder radius="0.03" length="0.06"/></geometry><material name="motor"/></visual>
    <visual name="rotor_4"><origin xyz="-0.600522 -0.248744 0.04" rpy="0 0 0"/><geometry><cylinder radius="0.2286" length="0.008"/></geometry><material name="prop"/></visual>
    <visual name="arm_5"><origin xyz="-0.124372 -0.300261 0.02" rpy="0 1.50934 -1.96349"/><geometry><cylinder radius="0.018" length="0.65123"/></geometry><material name="frame"/></visual>
    <visual name="motor_5"><origin xyz="-0.248744 -0.600522 0.01" rpy="0 0 0"/><geometry><cylinder radius="0.03" length="0.06"/></geometry><material name="motor"/></visual>
    <visual name="rotor_5"><origin xyz="-0.248744 -0.600522 0.04" rpy="0 0 0"/><geometry><cylinder radius="0.2286" length="0.008"/></geometry><material name="prop"/></visual>
    <visual name="arm_6"><origin xyz="0.124372 -0.300261 0.02" rpy="0 1.50934 -1.1781"/><geometry><cylinder radius="0.018" length="0.65123"/></geometry><material name="frame"/></visual>
    <visual name="motor_6"><origin xyz="0.248744 -0.600522 0.01" rpy="0 0 0"/><geometry><cylinder radius="0.03" length="0.06"/></geometry><material name="motor"/></visual>
    <visual name="rotor_6"><origin xyz="0.248744 -0.600522 0.04" rpy="0 0 0"/><geometry><cylinder radius="0.2286" length="0.008"/></geometry><material name="prop"/></visual>
    <visual name="arm_7"><origin xyz="0.300261 -0.124372 0.02" rpy="0 1.50934 -0.392699"/><geometry><cylinder radius="0.018" length="0.65123"/></geometry><material name="frame"/></visual>
    <visual name="motor_7"><origin xyz="0.600522 -0.248744 0.01" rpy="0 0 0"/><geometry><cylinder radius="0.03" length="0.06"/></geometry><material name="motor"/></visual>
    <visual name="rotor_7"><origin xyz="0.600522 -0.248744 0.04" rpy="0 0 0"/><geometry><cylinder radius="0.2286" length="0.008"/></geometry><material name="prop"/></visual>
    <visual name="leg_left"><origin xyz="0 0.125 -0.18" rpy="0.896055 0 0"/><geometry><cylinder radius="0.012" length="0.320156"/></geometry><material name="frame"/></visual>
    <visual name="skid_left"><origin xyz="0 0.25 -0.28" rpy="0 1.5708 0"/><geometry><cylinder radius="0.012" length="0.6"/></geometry><material name="frame"/></visual>
    <visual name="leg_right"><origin xyz="0 -0.125 -0.18" rpy="-0.896055 0 0"/><geometry><cylinder radius="0.012" length="0.320156"/></geometry><material name="frame"/></visual>
    <visual name="skid_right"><origin xyz="0 -0.25 -0.28" rpy="0 1.5708 0"/><geometry><cylinder radius="0.012" length="0.6"/></geometry><material name="frame"/></visual>
    <collision name="body"><origin xyz="0 0 0" rpy="0 0 0"/><geometry><box size="0.4 0.4 0.16"/></geometry></collision>
    <collision name="skid_left"><origin xyz="0 0.25 -0.28" rpy="0 0 0"/><geometry><box size="0.6 0.03 0.024"/></geometry></collision>
    <collision name="skid_right"><origin xyz="0 -0.25 -0.28" rpy="0 0 0"/><geometry><box size="0.6 0.03 0.024"/></geometry></collision>
  </link>
</robot>
