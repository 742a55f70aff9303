<?xml version="1.0"?>
<!-- Written for lastcot's tests: a made-up 6-joint arm (waist, shoulder, elbow, forearm roll,
     wrist angle, wrist rotate) whose link names match configs/aloha.yaml (Interbotix naming with
     robot_name vx300s). Its link lengths are round numbers, NOT the ViperX 300's: use the real
     vx300s URDF (interbotix_xsarm_descriptions, xacro-expanded) for real data. -->
<robot name="sixdof_test_arm">
  <link name="vx300s/base_link"/>
  <link name="vx300s/shoulder_link"/>
  <link name="vx300s/upper_arm_link"/>
  <link name="vx300s/upper_forearm_link"/>
  <link name="vx300s/lower_forearm_link"/>
  <link name="vx300s/wrist_link"/>
  <link name="vx300s/gripper_link"/>
  <link name="vx300s/ee_gripper_link"/>
  <joint name="waist" type="revolute">
    <parent link="vx300s/base_link"/><child link="vx300s/shoulder_link"/>
    <origin xyz="0 0 0.08" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-3.14" upper="3.14" effort="10" velocity="3"/>
  </joint>
  <joint name="shoulder" type="revolute">
    <parent link="vx300s/shoulder_link"/><child link="vx300s/upper_arm_link"/>
    <origin xyz="0 0 0.04" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-1.9" upper="1.9" effort="10" velocity="3"/>
  </joint>
  <joint name="elbow" type="revolute">
    <parent link="vx300s/upper_arm_link"/><child link="vx300s/upper_forearm_link"/>
    <origin xyz="0.06 0 0.3" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-2.1" upper="1.6" effort="10" velocity="3"/>
  </joint>
  <joint name="forearm_roll" type="revolute">
    <parent link="vx300s/upper_forearm_link"/><child link="vx300s/lower_forearm_link"/>
    <origin xyz="0.2 0 0" rpy="0 0 0"/><axis xyz="1 0 0"/>
    <limit lower="-3.14" upper="3.14" effort="10" velocity="3"/>
  </joint>
  <joint name="wrist_angle" type="revolute">
    <parent link="vx300s/lower_forearm_link"/><child link="vx300s/wrist_link"/>
    <origin xyz="0.1 0 0" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-1.7" upper="2.1" effort="10" velocity="3"/>
  </joint>
  <joint name="wrist_rotate" type="revolute">
    <parent link="vx300s/wrist_link"/><child link="vx300s/gripper_link"/>
    <origin xyz="0.07 0 0" rpy="0 0 0"/><axis xyz="1 0 0"/>
    <limit lower="-3.14" upper="3.14" effort="10" velocity="3"/>
  </joint>
  <joint name="ee_gripper" type="fixed">
    <parent link="vx300s/gripper_link"/><child link="vx300s/ee_gripper_link"/>
    <origin xyz="0.1 0 0" rpy="0 0 0"/>
  </joint>
</robot>
