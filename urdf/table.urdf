<?xml version="1.0"?>
<!-- The support surface of every scene: a static slab whose top face is the plane z = 0.
     The Panda's base stands at the origin; objects are placed in front of it (+x). -->
<robot name="table">
  <link name="top">
    <inertial>
      <origin xyz="0 0 0"/>
      <mass value="0"/>
      <inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/>
    </inertial>
    <visual>
      <origin xyz="0.35 0 -0.02"/>
      <geometry><box size="1.3 1.4 0.04"/></geometry>
      <material name="wood"><color rgba="0.72 0.62 0.5 1"/></material>
    </visual>
    <collision>
      <origin xyz="0.35 0 -0.02"/>
      <geometry><box size="1.3 1.4 0.04"/></geometry>
    </collision>
  </link>
</robot>
