<?xml version="1.0"?>
<!-- Trossen / Interbotix ViperX 300 6DoF (the arm of the original ALOHA), written for
     the EmbodiRSI twin from its published kinematics (joint origins, axes and limits
     of the vx300s description) with primitive collision geometry of our own.
     `tcp` marks the point between the finger pads: z out of the palm, x along the finger travel. -->
<robot name="vx300s">
  <link name="base_link">
    <inertial><origin xyz="0 0 0.03"/><mass value="0.97"/><inertia ixx="3e-3" ixy="0" ixz="0" iyy="3e-3" iyz="0" izz="4e-3"/></inertial>
    <collision><origin xyz="0 0 0.035"/><geometry><box size="0.13 0.13 0.07"/></geometry></collision>
  </link>
  <link name="shoulder_link">
    <inertial><origin xyz="0.0003 0 0.0116"/><mass value="0.8"/><inertia ixx="1.2e-3" ixy="0" ixz="0" iyy="1.14e-3" iyz="0" izz="9.4e-4"/></inertial>
    <collision><origin xyz="0 0 0.02"/><geometry><cylinder radius="0.04" length="0.045"/></geometry></collision>
  </link>
  <joint name="waist" type="revolute">
    <origin xyz="0 0 0.079"/>
    <parent link="base_link"/><child link="shoulder_link"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.14158" upper="3.14158" effort="10" velocity="3.14"/>
  </joint>
  <link name="upper_arm_link">
    <inertial><origin xyz="0.0207 0 0.2265"/><mass value="0.79"/><inertia ixx="9.1e-3" ixy="0" ixz="0" iyy="8.9e-3" iyz="0" izz="7.6e-4"/></inertial>
    <collision><origin xyz="0.03 0 0.15" rpy="0 0.196 0"/><geometry><box size="0.045 0.05 0.29"/></geometry></collision>
  </link>
  <joint name="shoulder" type="revolute">
    <origin xyz="0 0 0.04805"/>
    <parent link="shoulder_link"/><child link="upper_arm_link"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1.85005" upper="1.25664" effort="20" velocity="3.14"/>
  </joint>
  <link name="upper_forearm_link">
    <inertial><origin xyz="0.1057 0 0"/><mass value="0.32"/><inertia ixx="1.5e-4" ixy="0" ixz="0" iyy="1.34e-3" iyz="0" izz="1.44e-3"/></inertial>
    <collision><origin xyz="0.1 0 0"/><geometry><box size="0.2 0.045 0.045"/></geometry></collision>
  </link>
  <joint name="elbow" type="revolute">
    <origin xyz="0.05955 0 0.3"/>
    <parent link="upper_arm_link"/><child link="upper_forearm_link"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1.76278" upper="1.6057" effort="15" velocity="3.14"/>
  </joint>
  <link name="lower_forearm_link">
    <inertial><origin xyz="0.0513 0.0068 0"/><mass value="0.41"/><inertia ixx="1.6e-4" ixy="0" ixz="0" iyy="5.5e-4" iyz="0" izz="5.9e-4"/></inertial>
    <collision><origin xyz="0.05 0 0"/><geometry><box size="0.1 0.04 0.04"/></geometry></collision>
  </link>
  <joint name="forearm_roll" type="revolute">
    <origin xyz="0.2 0 0"/>
    <parent link="upper_forearm_link"/><child link="lower_forearm_link"/>
    <axis xyz="1 0 0"/>
    <limit lower="-3.14158" upper="3.14158" effort="2" velocity="3.14"/>
  </joint>
  <link name="wrist_link">
    <inertial><origin xyz="0.0467 0 0.0106"/><mass value="0.115"/><inertia ixx="5.5e-5" ixy="0" ixz="0" iyy="4.6e-5" iyz="0" izz="4.3e-5"/></inertial>
    <collision><origin xyz="0.035 0 0"/><geometry><box size="0.06 0.04 0.04"/></geometry></collision>
  </link>
  <joint name="wrist_angle" type="revolute">
    <origin xyz="0.1 0 0"/>
    <parent link="lower_forearm_link"/><child link="wrist_link"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1.8675" upper="2.23402" effort="5" velocity="3.14"/>
  </joint>
  <link name="gripper_link">
    <inertial><origin xyz="0.0396 0 0.004"/><mass value="0.25"/><inertia ixx="6.9e-4" ixy="0" ixz="0" iyy="6.5e-4" iyz="0" izz="4.7e-4"/></inertial>
    <collision><origin xyz="0.03 0 0"/><geometry><box size="0.06 0.11 0.04"/></geometry></collision>
  </link>
  <joint name="wrist_rotate" type="revolute">
    <origin xyz="0.069744 0 0"/>
    <parent link="wrist_link"/><child link="gripper_link"/>
    <axis xyz="1 0 0"/>
    <limit lower="-3.14158" upper="3.14158" effort="1" velocity="3.14"/>
  </joint>
  <!-- Finger pads: the inner faces meet on the gripper's centre plane when the
       finger coordinates are at their closed ends (+-0.021 m). -->
  <link name="left_finger_link">
    <inertial><origin xyz="0.03 -0.016 0"/><mass value="0.035"/><inertia ixx="2.5e-5" ixy="0" ixz="0" iyy="1.4e-5" iyz="0" izz="1.2e-5"/></inertial>
    <collision><origin xyz="0.03 -0.016 0"/><geometry><box size="0.05 0.01 0.025"/></geometry></collision>
  </link>
  <joint name="left_finger" type="prismatic">
    <origin xyz="0.0687 0 0"/>
    <parent link="gripper_link"/><child link="left_finger_link"/>
    <axis xyz="0 1 0"/>
    <limit lower="0.021" upper="0.057" effort="5" velocity="0.2"/>
  </joint>
  <link name="right_finger_link">
    <inertial><origin xyz="0.03 0.016 0"/><mass value="0.035"/><inertia ixx="2.5e-5" ixy="0" ixz="0" iyy="1.4e-5" iyz="0" izz="1.2e-5"/></inertial>
    <collision><origin xyz="0.03 0.016 0"/><geometry><box size="0.05 0.01 0.025"/></geometry></collision>
  </link>
  <joint name="right_finger" type="prismatic">
    <origin xyz="0.0687 0 0"/>
    <parent link="gripper_link"/><child link="right_finger_link"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.057" upper="-0.021" effort="5" velocity="0.2"/>
  </joint>
  <link name="tcp"/>
  <!-- tcp axes as on the Piper: z out of the palm (approach), x along the finger travel. -->
  <joint name="tcp_joint" type="fixed">
    <origin xyz="0.1 0 0" rpy="1.5708 0 1.5708"/>
    <parent link="gripper_link"/><child link="tcp"/>
  </joint>
</robot>
