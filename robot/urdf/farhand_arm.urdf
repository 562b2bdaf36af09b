<?xml version="1.0"?>
<!--
  Farhand FH-6 arm: our own 6-axis model, sized like a small industrial arm (GOOGOL GRB3016 class).
  Frames per ROS REP 103: x forward, y left, z up; metres and radians.
  Zero pose: upper arm vertical, forearm horizontal pointing +x, flange pointing +x.
  Wrist-centre reach from the shoulder axis: about 0.80 m.
  Tool: a parallel gripper holding a 15 mm peg; `tcp` is the peg tip.
-->
<robot name="farhand_fh6" version="1.2">
  <material name="grey"><color rgba="0.6 0.6 0.62 1"/></material>
  <material name="orange"><color rgba="0.95 0.5 0.1 1"/></material>
  <material name="dark"><color rgba="0.2 0.2 0.22 1"/></material>

  <link name="base_link">
    <visual>
      <origin xyz="0 0 0.05" rpy="0 0 0"/>
      <geometry><cylinder radius="0.09" length="0.10"/></geometry>
      <material name="grey"/>
    </visual>
  </link>

  <joint name="joint_1" type="revolute">
    <parent link="base_link"/>
    <child link="link_1"/>
    <origin xyz="0 0 0.10" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.967" upper="2.967" effort="150" velocity="2.6" acceleration="8.0"/>
  </joint>
  <link name="link_1">
    <visual>
      <origin xyz="0 0 0.125" rpy="0 0 0"/>
      <geometry><cylinder radius="0.07" length="0.25"/></geometry>
      <material name="orange"/>
    </visual>
  </link>

  <joint name="joint_2" type="revolute">
    <parent link="link_1"/>
    <child link="link_2"/>
    <origin xyz="0 0 0.25" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1.571" upper="1.920" effort="150" velocity="2.6" acceleration="8.0"/>
  </joint>
  <link name="link_2">
    <visual>
      <origin xyz="0 0 0.20" rpy="0 0 0"/>
      <geometry><box size="0.08 0.10 0.46"/></geometry>
      <material name="orange"/>
    </visual>
  </link>

  <joint name="joint_3" type="revolute">
    <parent link="link_2"/>
    <child link="link_3"/>
    <origin xyz="0 0 0.40" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1.571" upper="2.530" effort="100" velocity="2.6" acceleration="8.0"/>
  </joint>
  <link name="link_3">
    <visual>
      <origin xyz="0.05 0 0.025" rpy="0 1.5708 0"/>
      <geometry><cylinder radius="0.055" length="0.16"/></geometry>
      <material name="orange"/>
    </visual>
  </link>

  <joint name="joint_4" type="revolute">
    <parent link="link_3"/>
    <child link="link_4"/>
    <origin xyz="0.10 0 0.05" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-2.967" upper="2.967" effort="30" velocity="4.0" acceleration="15.0"/>
  </joint>
  <link name="link_4">
    <visual>
      <origin xyz="0.15 0 0" rpy="0 1.5708 0"/>
      <geometry><cylinder radius="0.045" length="0.30"/></geometry>
      <material name="orange"/>
    </visual>
  </link>

  <joint name="joint_5" type="revolute">
    <parent link="link_4"/>
    <child link="link_5"/>
    <origin xyz="0.30 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.094" upper="2.094" effort="30" velocity="4.0" acceleration="15.0"/>
  </joint>
  <link name="link_5">
    <visual>
      <origin xyz="0.04 0 0" rpy="0 1.5708 0"/>
      <geometry><cylinder radius="0.04" length="0.08"/></geometry>
      <material name="grey"/>
    </visual>
  </link>

  <joint name="joint_6" type="revolute">
    <parent link="link_5"/>
    <child link="link_6"/>
    <origin xyz="0.08 0 0" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-6.283" upper="6.283" effort="20" velocity="4.0" acceleration="15.0"/>
  </joint>
  <link name="link_6">
    <visual>
      <origin xyz="0.005 0 0" rpy="0 1.5708 0"/>
      <geometry><cylinder radius="0.035" length="0.01"/></geometry>
      <material name="dark"/>
    </visual>
  </link>

  <!-- tool0: the flange frame with z out of the flange (ROS-Industrial convention). -->
  <joint name="tool0_joint" type="fixed">
    <parent link="link_6"/>
    <child link="tool0"/>
    <origin xyz="0.01 0 0" rpy="0 1.5707963267948966 0"/>
  </joint>
  <link name="tool0">
    <visual>
      <origin xyz="0 0 0.03" rpy="0 0 0"/>
      <geometry><box size="0.08 0.05 0.06"/></geometry>
      <material name="dark"/>
    </visual>
  </link>

  <!-- tcp: tip of the 15 mm peg held by the gripper, 0.11 m beyond the flange. -->
  <joint name="tcp_joint" type="fixed">
    <parent link="tool0"/>
    <child link="tcp"/>
    <origin xyz="0 0 0.11" rpy="0 0 0"/>
  </joint>
  <link name="tcp">
    <visual>
      <origin xyz="0 0 -0.035" rpy="0 0 0"/>
      <geometry><cylinder radius="0.0075" length="0.07"/></geometry>
      <material name="grey"/>
    </visual>
  </link>
</robot>
