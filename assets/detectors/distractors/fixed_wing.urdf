<?xml version="1.0"?>
<!-- Distractor for detector training: a small fixed-wing UAV (not one of our airframe classes).
     Rendering only; the mass is nominal. Size is an ASSUMPTION typical of 2 m hobby/survey planes
     (fuselage 1.2 m, wing span 2.0 m); the generator scales it by 0.6-1.2 at load time. -->
<robot name="fixed_wing">
  <material name="skin"><color rgba="0.85 0.85 0.80 1"/></material>
  <material name="trim"><color rgba="0.75 0.20 0.15 1"/></material>
  <link name="base">
    <inertial><origin xyz="0 0 0"/><mass value="2.0"/><inertia ixx="0.1" ixy="0" ixz="0" iyy="0.1" iyz="0" izz="0.2"/></inertial>
    <visual name="fuselage"><origin xyz="0 0 0" rpy="0 1.5708 0"/><geometry><cylinder radius="0.06" length="1.2"/></geometry><material name="skin"/></visual>
    <visual name="wing"><origin xyz="0.1 0 0.04"/><geometry><box size="0.25 2.0 0.02"/></geometry><material name="skin"/></visual>
    <visual name="tailplane"><origin xyz="-0.55 0 0.02"/><geometry><box size="0.15 0.6 0.015"/></geometry><material name="trim"/></visual>
    <visual name="fin"><origin xyz="-0.55 0 0.12"/><geometry><box size="0.15 0.015 0.2"/></geometry><material name="trim"/></visual>
    <visual name="nose"><origin xyz="0.62 0 0"/><geometry><sphere radius="0.06"/></geometry><material name="trim"/></visual>
  </link>
</robot>
