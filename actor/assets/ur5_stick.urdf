<?xml version="1.0"?>
<!--
  UR5-class 6-DoF arm with a thin stick end-effector, for the pusher task (seed 001).

  Kinematics, link masses and effort/velocity limits follow the Universal Robots UR5 as
  published in the ROS-Industrial `universal_robot` description (ur5.urdf.xacro, DH
  parameters d1 = 0.089159, a2 = -0.425, a3 = -0.39225, d4 = 0.10915, d5 = 0.09465,
  d6 = 0.0823; masses 3.7 / 8.393 / 2.275 / 1.219 / 1.219 / 0.1879 kg). Inertia tensors
  are solid-cylinder approximations (I = m(3r^2 + l^2)/12 across, m r^2/2 along the axis)
  about the centre of each link, with the collision cylinders' radii and lengths.

  Joint position limits: the three wrist joints have the real arm's +-2 pi; the base, the
  shoulder and the elbow are narrowed to ranges that suit a tabletop pushing task
  (shoulder_pan and elbow +-pi, shoulder_lift [-pi, 0], the upper arm above the table), so
  that "far" (every joint at mid-range) is the arm standing straight up. The wrists had
  +-pi too until issue 31: a policy learnt to rest wrist_1 against that stop after its push
  (in 78 % of its steps), a stop the real arm does not have there.

  The stick is 8 cm x 0.5 cm x 0.5 cm along the flange's +y axis. The `stick` link's
  frame sits at the stick's tip, so the end-effector position is that link's origin.
-->
<robot name="ur5_stick">
  <link name="base_link">
    <inertial>
      <origin xyz="0 0 0.03" rpy="0 0 0"/>
      <mass value="4.0"/>
      <inertia ixx="0.00443333" ixy="0" ixz="0" iyy="0.00443333" iyz="0" izz="0.0072"/>
    </inertial>
    <collision>
      <origin xyz="0 0 0.03" rpy="0 0 0"/>
      <geometry><cylinder radius="0.075" length="0.06"/></geometry>
    </collision>
  </link>

  <joint name="shoulder_pan_joint" type="revolute">
    <parent link="base_link"/>
    <child link="shoulder_link"/>
    <origin xyz="0 0 0.089159" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.14159265" upper="3.14159265" effort="150.0" velocity="3.15"/>
  </joint>

  <link name="shoulder_link">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="3.7"/>
      <inertia ixx="0.010267495893" ixy="0" ixz="0" iyy="0.010267495893" iyz="0" izz="0.00666"/>
    </inertial>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><cylinder radius="0.06" length="0.15"/></geometry>
    </collision>
  </link>

  <joint name="shoulder_lift_joint" type="revolute">
    <parent link="shoulder_link"/>
    <child link="upper_arm_link"/>
    <origin xyz="0 0.13585 0" rpy="0 1.57079633 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-3.14159265" upper="0.0" effort="150.0" velocity="3.15"/>
  </joint>

  <link name="upper_arm_link">
    <inertial>
      <origin xyz="0 0 0.2125" rpy="0 0 0"/>
      <mass value="8.393"/>
      <inertia ixx="0.13245" ixy="0" ixz="0" iyy="0.13245" iyz="0" izz="0.01224"/>
    </inertial>
    <collision>
      <origin xyz="0 0 0.2125" rpy="0 0 0"/>
      <geometry><cylinder radius="0.054" length="0.36"/></geometry>
    </collision>
  </link>

  <joint name="elbow_joint" type="revolute">
    <parent link="upper_arm_link"/>
    <child link="forearm_link"/>
    <origin xyz="0 -0.1197 0.425" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-3.14159265" upper="3.14159265" effort="150.0" velocity="3.15"/>
  </joint>

  <link name="forearm_link">
    <inertial>
      <origin xyz="0 0 0.196125" rpy="0 0 0"/>
      <mass value="2.275"/>
      <inertia ixx="0.03032" ixy="0" ixz="0" iyy="0.03032" iyz="0" izz="0.0023"/>
    </inertial>
    <collision>
      <origin xyz="0 0 0.196125" rpy="0 0 0"/>
      <geometry><cylinder radius="0.045" length="0.33"/></geometry>
    </collision>
  </link>

  <joint name="wrist_1_joint" type="revolute">
    <parent link="forearm_link"/>
    <child link="wrist_1_link"/>
    <origin xyz="0 0 0.39225" rpy="0 1.57079633 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-6.28318531" upper="6.28318531" effort="28.0" velocity="3.2"/>
  </joint>

  <link name="wrist_1_link">
    <inertial>
      <origin xyz="0 0.093 0" rpy="0 0 0"/>
      <mass value="1.219"/>
      <inertia ixx="0.00195" ixy="0" ixz="0" iyy="0.00195" iyz="0" izz="0.000975"/>
    </inertial>
    <collision>
      <origin xyz="0 0.093 0" rpy="1.57079633 0 0"/>
      <geometry><cylinder radius="0.04" length="0.09"/></geometry>
    </collision>
  </link>

  <joint name="wrist_2_joint" type="revolute">
    <parent link="wrist_1_link"/>
    <child link="wrist_2_link"/>
    <origin xyz="0 0.093 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.28318531" upper="6.28318531" effort="28.0" velocity="3.2"/>
  </joint>

  <link name="wrist_2_link">
    <inertial>
      <origin xyz="0 0 0.09465" rpy="0 0 0"/>
      <mass value="1.219"/>
      <inertia ixx="0.00195" ixy="0" ixz="0" iyy="0.00195" iyz="0" izz="0.000975"/>
    </inertial>
    <collision>
      <origin xyz="0 0 0.09465" rpy="0 0 0"/>
      <geometry><cylinder radius="0.04" length="0.09"/></geometry>
    </collision>
  </link>

  <joint name="wrist_3_joint" type="revolute">
    <parent link="wrist_2_link"/>
    <child link="wrist_3_link"/>
    <origin xyz="0 0 0.09465" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-6.28318531" upper="6.28318531" effort="28.0" velocity="3.2"/>
  </joint>

  <link name="wrist_3_link">
    <inertial>
      <origin xyz="0 0.06573 0" rpy="0 0 0"/>
      <mass value="0.1879"/>
      <inertia ixx="0.0000731" ixy="0" ixz="0" iyy="0.0000731" iyz="0" izz="0.0000962"/>
    </inertial>
    <collision>
      <origin xyz="0 0.06573 0" rpy="1.57079633 0 0"/>
      <geometry><cylinder radius="0.032" length="0.033"/></geometry>
    </collision>
  </link>

  <!-- The stick: its link frame is at the tip; the box reaches 8 cm back to the flange. -->
  <joint name="stick_joint" type="fixed">
    <parent link="wrist_3_link"/>
    <child link="stick"/>
    <origin xyz="0 0.1623 0" rpy="0 0 0"/>
  </joint>

  <link name="stick">
    <inertial>
      <origin xyz="0 -0.04 0" rpy="0 0 0"/>
      <mass value="0.01"/>
      <inertia ixx="5.35e-6" ixy="0" ixz="0" iyy="4.2e-8" iyz="0" izz="5.35e-6"/>
    </inertial>
    <collision>
      <origin xyz="0 -0.04 0" rpy="0 0 0"/>
      <geometry><box size="0.005 0.08 0.005"/></geometry>
    </collision>
  </link>
</robot>
