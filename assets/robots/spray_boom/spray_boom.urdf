<?xml version="1.0"?>
<!--
  A shotcrete spraying boom on a carrier, in primitive collision geometry, written for bevy_shotcrete after
  the layout of tunnelling spraying machines (slew, lift, a telescopic stage, nozzle rotation and tilt).
  Not a model of any vendor's machine.

  Frames (URDF, Z up, X forward): the boom pivot is 2.0 m above the ground, 0.5 m ahead of the carrier's
  origin. The boom is 4.0 m, its telescopic stage slides out 0 to 4.0 m, and the nozzle head is 1.0 m
  from the wrist to the nozzle tool frame: the nozzle is 5.0 to 9.0 m from the pivot, so the machine
  reaches about 9.5 m ahead and 10.9 m high. lift_joint turns about +Y: negative raises the boom.
  The tool frame nozzle_tool sprays along its +Z.
-->
<robot name="spray_boom">
  <link name="carrier">
    <collision><origin xyz="-1.6 0 0.8" rpy="0 0 0"/><geometry><box size="4.0 2.4 1.6"/></geometry></collision>
  </link>
  <joint name="slew_joint" type="revolute">
    <parent link="carrier"/><child link="turret"/>
    <origin xyz="0.5 0 1.8" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-0.872665" upper="0.872665" effort="50000" velocity="0.3"/>
  </joint>
  <link name="turret">
    <collision><origin xyz="0 0 0" rpy="0 0 0"/><geometry><box size="0.6 0.6 0.4"/></geometry></collision>
  </link>
  <joint name="lift_joint" type="revolute">
    <parent link="turret"/><child link="boom"/>
    <origin xyz="0 0 0.2" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-1.396263" upper="0.349066" effort="80000" velocity="0.3"/>
  </joint>
  <link name="boom">
    <collision><origin xyz="2.0 0 0" rpy="0 0 0"/><geometry><box size="4.0 0.35 0.35"/></geometry></collision>
  </link>
  <joint name="telescope_joint" type="prismatic">
    <parent link="boom"/><child link="boom_extension"/>
    <origin xyz="0.5 0 0" rpy="0 0 0"/><axis xyz="1 0 0"/>
    <limit lower="0.0" upper="4.0" effort="30000" velocity="0.5"/>
  </joint>
  <link name="boom_extension">
    <collision><origin xyz="1.75 0 0" rpy="0 0 0"/><geometry><box size="3.5 0.25 0.25"/></geometry></collision>
  </link>
  <joint name="wrist_rotate_joint" type="revolute">
    <parent link="boom_extension"/><child link="wrist"/>
    <origin xyz="3.5 0 0" rpy="0 0 0"/><axis xyz="1 0 0"/>
    <limit lower="-3.141593" upper="3.141593" effort="5000" velocity="1.0"/>
  </joint>
  <link name="wrist">
    <collision><origin xyz="0.1 0 0" rpy="0 0 0"/><geometry><box size="0.3 0.3 0.3"/></geometry></collision>
  </link>
  <joint name="wrist_tilt_joint" type="revolute">
    <parent link="wrist"/><child link="nozzle_head"/>
    <origin xyz="0.2 0 0" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-2.094395" upper="2.094395" effort="5000" velocity="1.0"/>
  </joint>
  <link name="nozzle_head">
    <collision><origin xyz="0.4 0 0" rpy="0 1.570796 0"/><geometry><cylinder radius="0.08" length="0.8"/></geometry></collision>
  </link>
  <joint name="nozzle_tool_joint" type="fixed">
    <parent link="nozzle_head"/><child link="nozzle_tool"/>
    <origin xyz="0.8 0 0" rpy="0 1.570796326794897 0"/>
  </joint>
  <link name="nozzle_tool"/>
</robot>
