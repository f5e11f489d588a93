<?xml version="1.0"?>
<!--
  Katana 6M180 (Neuronics) for pybullet, written for seds_opt from primitive shapes.

  Only public numbers are used: the joint origins, joint limits and speed limits of the
  Katana 300/400 6M180 (katana_description, "from the katana manual"; KNI 4.3.0), and the link
  masses and centres of mass computed from its meshes. Geometry and inertia tensors are our own:
  boxes and cylinders of about the real size, inertias of those solids with the public masses.

  Kinematics (all joint axes are the local z axis):
    J1 pan (0, 0, 0.2015) | J2 lift rpy (pi/2, 0, 0) | J3 lift (0.19, 0, 0) |
    J4 lift (0.139, 0, 0) rpy (pi, 0, 0) | J5 wrist roll (0.1523, 0, 0) rpy (pi/2, 0, -pi/2).
  At q = 0 the arm is stretched along +x and the tool frame sits at (0.6318, 0, 0.2015).
  The gripper and the tool frame lie on the wrist-roll axis (the 6M180 has no angled gripper).

  The effort values are the public (Gazebo, gravity-off) ones and cannot hold the arm against
  gravity; seds_opt.sim.robot.KatanaArm drives the joints with its own force limit instead.
  Load with pybullet.URDF_USE_INERTIA_FROM_FILE, otherwise pybullet recomputes the inertias.
  Inertial frames have zero rpy on purpose: calculateJacobian measures localPosition in the axes of
  the inertial frame, so this keeps link-frame and inertial-frame axes the same.
-->
<robot name="katana_6m180">
  <material name="katana_grey"><color rgba="0.55 0.57 0.60 1"/></material>
  <material name="katana_blue"><color rgba="0.15 0.35 0.70 1"/></material>
  <material name="katana_dark"><color rgba="0.15 0.15 0.15 1"/></material>

  <link name="katana_base_link">
    <inertial>
      <origin xyz="0 0 0.07" rpy="0 0 0"/>
      <mass value="1.4048"/>
      <inertia ixx="0.0040154" ixy="0" ixz="0" iyy="0.0040154" iyz="0" izz="0.0034418"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.07" rpy="0 0 0"/>
      <geometry><cylinder radius="0.07" length="0.14"/></geometry>
      <material name="katana_grey"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.07" rpy="0 0 0"/>
      <geometry><cylinder radius="0.07" length="0.14"/></geometry>
    </collision>
  </link>

  <joint name="katana_motor1_pan_joint" type="revolute">
    <parent link="katana_base_link"/>
    <child link="katana_motor1_pan_link"/>
    <origin xyz="0 0 0.2015" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.025528" upper="2.891097" effort="1.5" velocity="2.208932"/>
    <dynamics damping="0.0" friction="0.0"/>
  </joint>

  <link name="katana_motor1_pan_link">
    <inertial>
      <origin xyz="0 0 -0.0165" rpy="0 0 0"/>
      <mass value="0.7479"/>
      <inertia ixx="0.0011779" ixy="0" ixz="0" iyy="0.0011779" iyz="0" izz="0.0013462"/>
    </inertial>
    <visual>
      <origin xyz="0 0 -0.0165" rpy="0 0 0"/>
      <geometry><cylinder radius="0.06" length="0.09"/></geometry>
      <material name="katana_blue"/>
    </visual>
    <collision>
      <origin xyz="0 0 -0.0165" rpy="0 0 0"/>
      <geometry><cylinder radius="0.06" length="0.09"/></geometry>
    </collision>
  </link>

  <joint name="katana_motor2_lift_joint" type="revolute">
    <parent link="katana_motor1_pan_link"/>
    <child link="katana_motor2_lift_link"/>
    <origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-0.135228" upper="2.168572" effort="0.6" velocity="1.190799"/>
    <dynamics damping="0.0" friction="0.0"/>
  </joint>

  <link name="katana_motor2_lift_link">
    <inertial>
      <origin xyz="0.0924 0.0053 0.0002" rpy="0 0 0"/>
      <mass value="0.8017"/>
      <inertia ixx="0.0004944" ixy="0" ixz="0" iyy="0.0027391" iyz="0" izz="0.0025788"/>
    </inertial>
    <visual>
      <origin xyz="0.095 0 0" rpy="0 0 0"/>
      <geometry><box size="0.19 0.05 0.07"/></geometry>
      <material name="katana_grey"/>
    </visual>
    <collision>
      <origin xyz="0.095 0 0" rpy="0 0 0"/>
      <geometry><box size="0.19 0.05 0.07"/></geometry>
    </collision>
  </link>

  <joint name="katana_motor3_lift_joint" type="revolute">
    <parent link="katana_motor2_lift_link"/>
    <child link="katana_motor3_lift_link"/>
    <origin xyz="0.19 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.221804" upper="2.054223" effort="0.25" velocity="1.190799"/>
    <dynamics damping="0.0" friction="0.0"/>
  </joint>

  <link name="katana_motor3_lift_link">
    <inertial>
      <origin xyz="0.0580 0.0090 -0.0002" rpy="0 0 0"/>
      <mass value="0.7924"/>
      <inertia ixx="0.0003714" ixy="0" ixz="0" iyy="0.0015136" iyz="0" izz="0.0014095"/>
    </inertial>
    <visual>
      <origin xyz="0.0695 0 0" rpy="0 0 0"/>
      <geometry><box size="0.139 0.045 0.06"/></geometry>
      <material name="katana_blue"/>
    </visual>
    <collision>
      <origin xyz="0.0695 0 0" rpy="0 0 0"/>
      <geometry><box size="0.139 0.045 0.06"/></geometry>
    </collision>
  </link>

  <joint name="katana_motor4_lift_joint" type="revolute">
    <parent link="katana_motor3_lift_link"/>
    <child link="katana_motor4_lift_link"/>
    <origin xyz="0.139 0 0" rpy="3.141592653589793 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.033309" upper="1.876133" effort="0.1" velocity="2.208932"/>
    <dynamics damping="0.0" friction="0.0"/>
  </joint>

  <link name="katana_motor4_lift_link">
    <inertial>
      <origin xyz="0.0504 0.0058 0" rpy="0 0 0"/>
      <mass value="0.6915"/>
      <inertia ixx="0.0002608" ixy="0" ixz="0" iyy="0.0011179" iyz="0" izz="0.0010906"/>
    </inertial>
    <visual>
      <origin xyz="0.065 0 0" rpy="0 0 0"/>
      <geometry><box size="0.13 0.045 0.05"/></geometry>
      <material name="katana_grey"/>
    </visual>
    <collision>
      <origin xyz="0.065 0 0" rpy="0 0 0"/>
      <geometry><box size="0.13 0.045 0.05"/></geometry>
    </collision>
  </link>

  <joint name="katana_motor5_wrist_roll_joint" type="revolute">
    <parent link="katana_motor4_lift_link"/>
    <child link="katana_motor5_wrist_roll_link"/>
    <origin xyz="0.1523 0 0" rpy="1.5707963267948966 0 -1.5707963267948966"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.993240" upper="2.870985" effort="0.01" velocity="2.208932"/>
    <dynamics damping="0.0" friction="0.0"/>
  </joint>

  <!-- Wrist roll link: its z axis is the wrist-roll axis; the gripper points along its -z axis. -->
  <link name="katana_motor5_wrist_roll_link">
    <inertial>
      <origin xyz="-0.0031 0 0.0017" rpy="0 0 0"/>
      <mass value="0.2562"/>
      <inertia ixx="0.0001206" ixy="0" ixz="0" iyy="0.0001206" iyz="0" izz="0.0001153"/>
    </inertial>
    <visual>
      <origin xyz="0 0 -0.00515" rpy="0 0 0"/>
      <geometry><cylinder radius="0.03" length="0.0543"/></geometry>
      <material name="katana_dark"/>
    </visual>
    <collision>
      <origin xyz="0 0 -0.00515" rpy="0 0 0"/>
      <geometry><cylinder radius="0.03" length="0.0543"/></geometry>
    </collision>
  </link>

  <joint name="katana_gripper_joint" type="fixed">
    <parent link="katana_motor5_wrist_roll_link"/>
    <child link="katana_gripper_link"/>
    <origin xyz="0 0 -0.0323" rpy="0 1.5707963267948966 0"/>
  </joint>

  <!-- Gripper body: its x axis is the approach direction (along the wrist-roll axis). -->
  <link name="katana_gripper_link">
    <inertial>
      <origin xyz="0.017 0 0" rpy="0 0 0"/>
      <mass value="0.0552"/>
      <inertia ixx="0.0000239" ixy="0" ixz="0" iyy="0.0000127" iyz="0" izz="0.0000219"/>
    </inertial>
    <visual>
      <origin xyz="0.017 0 0" rpy="0 0 0"/>
      <geometry><box size="0.034 0.06 0.04"/></geometry>
      <material name="katana_dark"/>
    </visual>
    <collision>
      <origin xyz="0.017 0 0" rpy="0 0 0"/>
      <geometry><box size="0.034 0.06 0.04"/></geometry>
    </collision>
  </link>

  <joint name="katana_r_finger_joint" type="revolute">
    <parent link="katana_gripper_link"/>
    <child link="katana_r_finger_link"/>
    <origin xyz="0.034 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-0.44" upper="0.30" effort="0.5" velocity="0.718834"/>
    <dynamics damping="0.0" friction="0.0"/>
  </joint>

  <link name="katana_r_finger_link">
    <inertial>
      <origin xyz="0.0425 0.025 0" rpy="0 0 0"/>
      <mass value="0.0252"/>
      <inertia ixx="0.00000105" ixy="0" ixz="0" iyy="0.0000160" iyz="0" izz="0.0000154"/>
    </inertial>
    <visual>
      <origin xyz="0.0425 0.025 0" rpy="0 0 0"/>
      <geometry><box size="0.085 0.01 0.02"/></geometry>
      <material name="katana_grey"/>
    </visual>
    <collision>
      <origin xyz="0.0425 0.025 0" rpy="0 0 0"/>
      <geometry><box size="0.085 0.01 0.02"/></geometry>
    </collision>
  </link>

  <!-- Mirror image of the right finger (rpy pi about x), so positive angles open both fingers. -->
  <joint name="katana_l_finger_joint" type="revolute">
    <parent link="katana_gripper_link"/>
    <child link="katana_l_finger_link"/>
    <origin xyz="0.034 0 0" rpy="3.141592653589793 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-0.44" upper="0.30" effort="0.5" velocity="0.718834"/>
    <dynamics damping="0.0" friction="0.0"/>
  </joint>

  <link name="katana_l_finger_link">
    <inertial>
      <origin xyz="0.0425 0.025 0" rpy="0 0 0"/>
      <mass value="0.0252"/>
      <inertia ixx="0.00000105" ixy="0" ixz="0" iyy="0.0000160" iyz="0" izz="0.0000154"/>
    </inertial>
    <visual>
      <origin xyz="0.0425 0.025 0" rpy="0 0 0"/>
      <geometry><box size="0.085 0.01 0.02"/></geometry>
      <material name="katana_grey"/>
    </visual>
    <collision>
      <origin xyz="0.0425 0.025 0" rpy="0 0 0"/>
      <geometry><box size="0.085 0.01 0.02"/></geometry>
    </collision>
  </link>

  <!-- Tool centre point (TCP) between the finger tips, on the wrist-roll axis; x is the approach axis. -->
  <joint name="katana_gripper_tool_frame_joint" type="fixed">
    <parent link="katana_motor5_wrist_roll_link"/>
    <child link="katana_gripper_tool_frame"/>
    <origin xyz="0 0 -0.1505" rpy="0 1.5707963267948966 0"/>
  </joint>

  <!-- A massless frame; the token mass (1 g) keeps pybullet from substituting its default of 1 kg. -->
  <link name="katana_gripper_tool_frame">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.001"/>
      <inertia ixx="1e-8" ixy="0" ixz="0" iyy="1e-8" iyz="0" izz="1e-8"/>
    </inertial>
  </link>
</robot>
