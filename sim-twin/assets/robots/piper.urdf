<?xml version="1.0"?>
<!-- AgileX Piper (6 revolute joints + parallel gripper), written for the EmbodiRSI twin
     from the vendor's published kinematics (joint origins, axes and limits of
     piper_description) with primitive collision geometry of our own.
     Link frames follow the vendor's; `tcp` marks the point between the finger pads:
     z out of the palm (approach), x along the finger travel. -->
<robot name="piper">
  <link name="base_link">
    <inertial><origin xyz="-0.0098 0 0.041"/><mass value="0.16"/><inertia ixx="2.3e-4" ixy="0" ixz="0" iyy="2.7e-4" iyz="0" izz="2.2e-4"/></inertial>
    <collision><origin xyz="0 0 0.06"/><geometry><cylinder radius="0.05" length="0.12"/></geometry></collision>
  </link>
  <link name="link1">
    <inertial><origin xyz="0.0013 0.0003 -0.0092"/><mass value="0.098"/><inertia ixx="7.8e-5" ixy="0" ixz="0" iyy="9.2e-5" iyz="0" izz="8.2e-5"/></inertial>
    <collision><origin xyz="0 0 -0.01"/><geometry><cylinder radius="0.045" length="0.05"/></geometry></collision>
  </link>
  <joint name="joint1" type="revolute">
    <origin xyz="0 0 0.123" rpy="0 0 -1.5708"/>
    <parent link="base_link"/><child link="link1"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.618" upper="2.618" effort="100" velocity="3.0"/>
  </joint>
  <link name="link2">
    <inertial><origin xyz="0.1476 -0.0174 0.0018"/><mass value="0.29"/><inertia ixx="1.5e-4" ixy="0" ixz="0" iyy="1.73e-3" iyz="0" izz="1.77e-3"/></inertial>
    <collision><origin xyz="0.1425 0 0"/><geometry><box size="0.25 0.05 0.06"/></geometry></collision>
  </link>
  <joint name="joint2" type="revolute">
    <origin xyz="0 0 0" rpy="1.5708 -0.10095 -1.5708"/>
    <parent link="link1"/><child link="link2"/>
    <axis xyz="0 0 1"/>
    <limit lower="0" upper="3.14" effort="100" velocity="3.0"/>
  </joint>
  <link name="link3">
    <inertial><origin xyz="0.0157 0.1045 0.0005"/><mass value="0.29"/><inertia ixx="2.2e-4" ixy="0" ixz="0" iyy="1.0e-4" iyz="0" izz="2.4e-4"/></inertial>
    <collision><origin xyz="0.011 0.13 0" rpy="0 0 -0.087"/><geometry><box size="0.045 0.2 0.045"/></geometry></collision>
  </link>
  <joint name="joint3" type="revolute">
    <origin xyz="0.28503 0 0" rpy="0 0 1.3826"/>
    <parent link="link2"/><child link="link3"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.967" upper="0" effort="100" velocity="3.0"/>
  </joint>
  <link name="link4">
    <inertial><origin xyz="0.0003 -0.001 -0.0047"/><mass value="0.127"/><inertia ixx="3.8e-5" ixy="0" ixz="0" iyy="4.9e-5" iyz="0" izz="4.1e-5"/></inertial>
    <collision><origin xyz="0 0 0"/><geometry><cylinder radius="0.03" length="0.05"/></geometry></collision>
  </link>
  <joint name="joint4" type="revolute">
    <origin xyz="0.021984 0.25075 0" rpy="-1.5708 0 0"/>
    <parent link="link3"/><child link="link4"/>
    <axis xyz="0 0 -1"/>
    <limit lower="-1.832" upper="1.832" effort="100" velocity="3.0"/>
  </joint>
  <link name="link5">
    <inertial><origin xyz="0.0001 0.0567 -0.002"/><mass value="0.145"/><inertia ixx="4.4e-5" ixy="0" ixz="0" iyy="5.6e-5" iyz="0" izz="4.9e-5"/></inertial>
    <collision><origin xyz="0 0.05 0"/><geometry><box size="0.05 0.06 0.05"/></geometry></collision>
  </link>
  <joint name="joint5" type="revolute">
    <origin xyz="0 0 0" rpy="1.5708 -0.087266 0"/>
    <parent link="link4"/><child link="link5"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.22" upper="1.22" effort="100" velocity="3.0"/>
  </joint>
  <link name="link6">
    <inertial><origin xyz="0 0.0003 0.0342"/><mass value="0.15"/><inertia ixx="4.3e-5" ixy="0" ixz="0" iyy="1.0e-4" iyz="0" izz="1.18e-4"/></inertial>
    <collision><origin xyz="0 0 0.045"/><geometry><box size="0.1 0.05 0.07"/></geometry></collision>
  </link>
  <joint name="joint6" type="revolute">
    <origin xyz="0 0.091 0.0014165" rpy="-1.5708 -1.5708 0"/>
    <parent link="link5"/><child link="link6"/>
    <axis xyz="0 0 -1"/>
    <limit lower="-3.14" upper="3.14" effort="100" velocity="3.0"/>
  </joint>
  <!-- Finger pads: the inner faces meet on the gripper's centre plane when closed. -->
  <link name="link7">
    <inertial><origin xyz="0 -0.025 0.005"/><mass value="0.026"/><inertia ixx="1e-5" ixy="0" ixz="0" iyy="6e-6" iyz="0" izz="1.4e-5"/></inertial>
    <collision><origin xyz="0 -0.025 0.005"/><geometry><box size="0.02 0.05 0.01"/></geometry></collision>
  </link>
  <joint name="joint7" type="prismatic">
    <origin xyz="0 0 0.13503" rpy="1.5708 0 1.5708"/>
    <parent link="link6"/><child link="link7"/>
    <axis xyz="0 0 -1"/>
    <limit lower="-0.038" upper="0" effort="100" velocity="0.1"/>
  </joint>
  <link name="link8">
    <inertial><origin xyz="0 0.025 0.005"/><mass value="0.026"/><inertia ixx="1e-5" ixy="0" ixz="0" iyy="6e-6" iyz="0" izz="1.4e-5"/></inertial>
    <collision><origin xyz="0 0.025 0.005"/><geometry><box size="0.02 0.05 0.01"/></geometry></collision>
  </link>
  <joint name="joint8" type="prismatic">
    <origin xyz="0 0 0.13503" rpy="-1.5708 0 1.5708"/>
    <parent link="link6"/><child link="link8"/>
    <axis xyz="0 0 1"/>
    <limit lower="0" upper="0.038" effort="100" velocity="0.1"/>
  </joint>
  <link name="tcp"/>
  <joint name="tcp_joint" type="fixed">
    <origin xyz="0 0 0.11" rpy="0 0 0"/>
    <parent link="link6"/><child link="tcp"/>
  </joint>
</robot>
