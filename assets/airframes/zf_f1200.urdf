<?xml version="1.0"?>
<!-- zf_f1200: geometry for rendering and contact, written by generate_urdf.py from zf_f1200.toml
     (edit the TOML and rerun it). Physics parameters live in the TOML; the inertial block equals
     its [body] table (checked by testbed.sim.airframe.load_airframe). One rigid link: arms, motors,
     propeller discs (visual rotor_<i> at TOML rotor i) and landing gear are fixed visuals of the
     body. Collision: body box + two skids. -->
<robot name="zf_f1200">
  <material name="frame"><color rgba="0.06 0.06 0.07 1"/></material>
  <material name="prop"><color rgba="0.15 0.15 0.16 0.85"/></material>
  <material name="motor"><color rgba="0.25 0.25 0.27 1"/></material>
  <link name="base">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="8"/>
      <inertia ixx="0.5" ixy="0" ixz="0" iyy="0.5" iyz="0" izz="0.95"/>
    </inertial>
    <visual name="body"><origin xyz="0 0 0" rpy="0 0 0"/><geometry><box size="0.4 0.4 0.18"/></geometry><material name="frame"/></visual>
    <visual name="arm_0"><origin xyz="0.3 0 0.025" rpy="0 1.48766 0"/><geometry><cylinder radius="0.02" length="0.60208"/></geometry><material name="frame"/></visual>
    <visual name="motor_0"><origin xyz="0.6 0 0.02" rpy="0 0 0"/><geometry><cylinder radius="0.04" length="0.06"/></geometry><material name="motor"/></visual>
    <visual name="rotor_0"><origin xyz="0.6 0 0.05" rpy="0 0 0"/><geometry><cylinder radius="0.2794" length="0.008"/></geometry><material name="prop"/></visual>
    <visual name="arm_1"><origin xyz="0.15 0.259808 0.025" rpy="0 1.48766 1.0472"/><geometry><cylinder radius="0.02" length="0.60208"/></geometry><material name="frame"/></visual>
    <visual name="motor_1"><origin xyz="0.3 0.519615 0.02" rpy="0 0 0"/><geometry><cylinder radius="0.04" length="0.06"/></geometry><material name="motor"/></visual>
    <visual name="rotor_1"><origin xyz="0.3 0.519615 0.05" rpy="0 0 0"/><geometry><cylinder radius="0.2794" length="0.008"/></geometry><material name="prop"/></visual>
    <visual name="arm_2"><origin xyz="-0.15 0.259808 0.025" rpy="0 1.48766 2.0944"/><geometry><cylinder radius="0.02" length="0.60208"/></geometry><material name="frame"/></visual>
    <visual name="motor_2"><origin xyz="-0.3 0.519615 0.02" rpy="0 0 0"/><geometry><cylinder radius="0.04" length="0.06"/></geometry><material name="motor"/></visual>
    <visual name="rotor_2"><origin xyz="-0.3 0.519615 0.05" rpy="0 0 0"/><geometry><cylinder radius="0.2794" length="0.008"/></geometry><material name="prop"/></visual>
    <visual name="arm_3"><origin xyz="-0.3 0 0.025" rpy="0 1.48766 3.14159"/><geometry><cylinder radius="0.02" length="0.60208"/></geometry><material name="frame"/></visual>
    <visual name="motor_3"><origin xyz="-0.6 0 0.02" rpy="0 0 0"/><geometry><cylinder radius="0.04" length="0.06"/></geometry><material name="motor"/></visual>
    <visual name="rotor_3"><origin xyz="-0.6 0 0.05" rpy="0 0 0"/><geometry><cylinder radius="0.2794" length="0.008"/></geometry><material name="prop"/></visual>
    <visual name="arm_4"><origin xyz="-0.15 -0.259808 0.025" rpy="0 1.48766 -2.0944"/><geometry><cylinder radius="0.02" length="0.60208"/></geometry><material name="frame"/></visual>
    <visual name="motor_4"><origin xyz="-0.3 -0.519615 0.02" rpy="0 0 0"/><geometry><cylinder radius="0.04" length="0.06"/></geometry><material name="motor"/></visual>
    <visual name="rotor_4"><origin xyz="-0.3 -0.519615 0.05" rpy="0 0 0"/><geometry><cylinder radius="0.2794" length="0.008"/></geometry><material name="prop"/></visual>
    <visual name="arm_5"><origin xyz="0.15 -0.259808 0.025" rpy="0 1.48766 -1.0472"/><geometry><cylinder radius="0.02" length="0.60208"/></geometry><material name="frame"/></visual>
    <visual name="motor_5"><origin xyz="0.3 -0.519615 0.02" rpy="0 0 0"/><geometry><cylinder radius="0.04" length="0.06"/></geometry><material name="motor"/></visual>
    <visual name="rotor_5"><origin xyz="0.3 -0.519615 0.05" rpy="0 0 0"/><geometry><cylinder radius="0.2794" length="0.008"/></geometry><material name="prop"/></visual>
    <visual name="leg_left"><origin xyz="0 0.125 -0.205" rpy="0.827041 0 0"/><geometry><cylinder radius="0.012" length="0.339706"/></geometry><material name="frame"/></visual>
    <visual name="skid_left"><origin xyz="0 0.25 -0.32" rpy="0 1.5708 0"/><geometry><cylinder radius="0.012" length="0.6"/></geometry><material name="frame"/></visual>
    <visual name="leg_right"><origin xyz="0 -0.125 -0.205" rpy="-0.827041 0 0"/><geometry><cylinder radius="0.012" length="0.339706"/></geometry><material name="frame"/></visual>
    <visual name="skid_right"><origin xyz="0 -0.25 -0.32" rpy="0 1.5708 0"/><geometry><cylinder radius="0.012" length="0.6"/></geometry><material name="frame"/></visual>
    <collision name="body"><origin xyz="0 0 0" rpy="0 0 0"/><geometry><box size="0.4 0.4 0.18"/></geometry></collision>
    <collision name="skid_left"><origin xyz="0 0.25 -0.32" rpy="0 0 0"/><geometry><box size="0.6 0.03 0.024"/></geometry></collision>
    <collision name="skid_right"><origin xyz="0 -0.25 -0.32" rpy="0 0 0"/><geometry><box size="0.6 0.03 0.024"/></geometry></collision>
  </link>
</robot>
