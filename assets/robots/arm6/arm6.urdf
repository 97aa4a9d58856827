<?xml version="1.0"?>
<!--
  A 6-axis industrial arm with UR5-class dimensions (shoulder height 0.089159 m, upper arm 0.425 m,
  forearm 0.39225 m, wrist offsets 0.10915 / 0.09465 / 0.0823 m; reach about 0.85 m), in primitive
  collision geometry, written for bevy_shotcrete. Not a model of any vendor's robot.

  Frames (URDF, Z up): at all joints zero the arm lies stretched along +X; the pitch joints turn about +Y,
  so a positive shoulder_lift lowers the arm. tool0's +Z is the flange normal; a 0.3 m spray lance is
  part of tool0's collision geometry (mount the nozzle tip at tool0 xyz 0 0 0.31).
-->
<robot name="arm6">
  <link name="base_link">
    <collision><origin xyz="0 0 0.045" rpy="0 0 0"/><geometry><cylinder radius="0.075" length="0.09"/></geometry></collision>
  </link>
  <joint name="shoulder_pan_joint" type="revolute">
    <parent link="base_link"/><child link="shoulder_link"/>
    <origin xyz="0 0 0.089159" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-6.283185" upper="6.283185" effort="150" velocity="3.15"/>
  </joint>
  <link name="shoulder_link">
    <collision><origin xyz="0 0.068 0" rpy="1.570796 0 0"/><geometry><cylinder radius="0.06" length="0.136"/></geometry></collision>
  </link>
  <joint name="shoulder_lift_joint" type="revolute">
    <parent link="shoulder_link"/><child link="upper_arm_link"/>
    <origin xyz="0 0.13585 0" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-6.283185" upper="6.283185" effort="150" velocity="3.15"/>
  </joint>
  <link name="upper_arm_link">
    <collision><origin xyz="0.2125 0 0" rpy="0 1.570796 0"/><geometry><cylinder radius="0.054" length="0.425"/></geometry></collision>
  </link>
  <joint name="elbow_joint" type="revolute">
    <parent link="upper_arm_link"/><child link="forearm_link"/>
    <origin xyz="0.425 -0.1197 0" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-3.141593" upper="3.141593" effort="150" velocity="3.15"/>
  </joint>
  <link name="forearm_link">
    <collision><origin xyz="0.196125 0 0" rpy="0 1.570796 0"/><geometry><cylinder radius="0.04" length="0.39225"/></geometry></collision>
  </link>
  <joint name="wrist_1_joint" type="revolute">
    <parent link="forearm_link"/><child link="wrist_1_link"/>
    <origin xyz="0.39225 0 0" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-6.283185" upper="6.283185" effort="28" velocity="3.2"/>
  </joint>
  <link name="wrist_1_link">
    <collision><origin xyz="0 0.0465 0" rpy="1.570796 0 0"/><geometry><cylinder radius="0.04" length="0.093"/></geometry></collision>
  </link>
  <joint name="wrist_2_joint" type="revolute">
    <parent link="wrist_1_link"/><child link="wrist_2_link"/>
    <origin xyz="0 0.093 0" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-6.283185" upper="6.283185" effort="28" velocity="3.2"/>
  </joint>
  <link name="wrist_2_link">
    <collision><origin xyz="0 0 -0.047325" rpy="0 0 0"/><geometry><cylinder radius="0.04" length="0.09465"/></geometry></collision>
  </link>
  <joint name="wrist_3_joint" type="revolute">
    <parent link="wrist_2_link"/><child link="wrist_3_link"/>
    <origin xyz="0 0 -0.09465" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-6.283185" upper="6.283185" effort="28" velocity="3.2"/>
  </joint>
  <link name="wrist_3_link">
    <collision><origin xyz="0 0.04115 0" rpy="1.570796 0 0"/><geometry><cylinder radius="0.0375" length="0.0823"/></geometry></collision>
  </link>
  <joint name="tool0_joint" type="fixed">
    <parent link="wrist_3_link"/><child link="tool0"/>
    <origin xyz="0 0.0823 0" rpy="-1.570796326794897 0 0"/>
  </joint>
  <link name="tool0">
    <!-- The spray lance along the flange normal. -->
    <collision><origin xyz="0 0 0.15" rpy="0 0 0"/><geometry><cylinder radius="0.025" length="0.3"/></geometry></collision>
  </link>
</robot>
