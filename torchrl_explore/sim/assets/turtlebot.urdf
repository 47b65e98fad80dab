<?xml version="1.0"?>
<!-- Turtlebot 2-like robot: Kobuki base (radius 0.176 m), two drive wheels (radius 0.035 m,
     0.230 m apart) and two frictionless casters, a mast and a Kinect-like sensor box.
     base_link's origin is on the ground between the wheels. The camera's eye is not a link:
     sim/camera.py places it 0.10 m ahead of the base centre, 0.30 m up, in front of every visual
     shape here, so the depth image never sees the robot itself. -->
<robot name="turtlebot">
  <material name="dark"><color rgba="0.15 0.15 0.15 1"/></material>
  <material name="grey"><color rgba="0.6 0.6 0.6 1"/></material>

  <link name="base_link">
    <inertial>
      <origin xyz="0 0 0.06"/>
      <mass value="2.4"/>
      <inertia ixx="0.0190" ixy="0" ixz="0" iyy="0.0190" iyz="0" izz="0.0370"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.065"/>
      <geometry><cylinder radius="0.176" length="0.09"/></geometry>
      <material name="dark"/>
    </visual>
    <visual>
      <origin xyz="-0.08 0 0.19"/>
      <geometry><box size="0.02 0.02 0.16"/></geometry>
      <material name="grey"/>
    </visual>
    <visual>
      <origin xyz="-0.01 0 0.29"/>
      <geometry><box size="0.07 0.26 0.04"/></geometry>
      <material name="dark"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.065"/>
      <geometry><cylinder radius="0.176" length="0.09"/></geometry>
    </collision>
  </link>

  <link name="wheel_left">
    <inertial><mass value="0.1"/><inertia ixx="0.00004" ixy="0" ixz="0" iyy="0.00006" iyz="0" izz="0.00004"/></inertial>
    <visual><origin rpy="1.5708 0 0"/><geometry><cylinder radius="0.035" length="0.02"/></geometry><material name="grey"/></visual>
    <collision><origin rpy="1.5708 0 0"/><geometry><cylinder radius="0.035" length="0.02"/></geometry></collision>
  </link>
  <joint name="wheel_left_joint" type="continuous">
    <parent link="base_link"/><child link="wheel_left"/>
    <origin xyz="0 0.115 0.035"/><axis xyz="0 1 0"/>
  </joint>

  <link name="wheel_right">
    <inertial><mass value="0.1"/><inertia ixx="0.00004" ixy="0" ixz="0" iyy="0.00006" iyz="0" izz="0.00004"/></inertial>
    <visual><origin rpy="1.5708 0 0"/><geometry><cylinder radius="0.035" length="0.02"/></geometry><material name="grey"/></visual>
    <collision><origin rpy="1.5708 0 0"/><geometry><cylinder radius="0.035" length="0.02"/></geometry></collision>
  </link>
  <joint name="wheel_right_joint" type="continuous">
    <parent link="base_link"/><child link="wheel_right"/>
    <origin xyz="0 -0.115 0.035"/><axis xyz="0 1 0"/>
  </joint>

  <link name="caster_front">
    <inertial><mass value="0.01"/><inertia ixx="0.000001" ixy="0" ixz="0" iyy="0.000001" iyz="0" izz="0.000001"/></inertial>
    <collision><geometry><sphere radius="0.015"/></geometry></collision>
  </link>
  <joint name="caster_front_joint" type="fixed">
    <parent link="base_link"/><child link="caster_front"/><origin xyz="0.13 0 0.015"/>
  </joint>

  <link name="caster_back">
    <inertial><mass value="0.01"/><inertia ixx="0.000001" ixy="0" ixz="0" iyy="0.000001" iyz="0" izz="0.000001"/></inertial>
    <collision><geometry><sphere radius="0.015"/></geometry></collision>
  </link>
  <joint name="caster_back_joint" type="fixed">
    <parent link="base_link"/><child link="caster_back"/><origin xyz="-0.13 0 0.015"/>
  </joint>
</robot>
