<?xml version="1.0" ?>
<!-- Generated from kamambare.urdf.xacro by `kamambare urdf`. Do not edit: edit the xacro file and regenerate. -->
<!--
  Kamambaré: a gripping, climbing quadruped (Bernardi, PhD thesis, EP-USP, 2011).

  Generate the plain URDF with `kamambare urdf` (or `python scripts/generate_urdf.py`);
  the committed urdf/kamambare.urdf must equal what this file produces (a test checks).

  Frames and names (relied on by kamambare and its tests):
    * root link `platform`, origin at the platform centre P, z = platform normal.
    * `leg{l}_E`: the vertex E_l, |P E_l| = L1 in the platform plane, z = platform
      normal, x radially away from P.  Legs l = 1..4 go consecutively
      (counter-clockwise seen from +z) round the square, so 1&3 and 2&4 are diagonal.
    * revolute joints `leg{l}_q{i}`:
        q1 at E_l, axis z (normal to the platform);
        q2 at D_l (L2 along x after q1), axis -y: q2 > 0 lifts the leg;
        q3 at C_l (L3 further), axis -y (parallel to q2): q3 > 0 lifts link 4;
        q4 at B_l (L4 further), axis x (along the link): the gripper roll psi_l.
      In leg{l}_E the gripper point is then eq. (2.20):
        A = [(c23 L4b + c2 L3 + L2) c1, (c23 L4b + c2 L3 + L2) s1, s23 L4b + s2 L3],
      L4b = L4 + L5, and q4 does not move A.
    * `leg{l}_A`: the gripper point A_l, L5 beyond B_l along link 5.

  Inertia (table 6.2 gives one moment per body; masses at the bodies' centres):
    * platform: a thin square plate; the table's value is Izz (normal axis) and
      Ixx = Iyy = Izz / 2 by the perpendicular-axis theorem;
    * links 2..5: the table's values fit no uniform rod of the printed length and mass,
      so they are used as isotropic tensors Ixx = Iyy = Izz = I.

  Joint limits [rad] (table C.1 is written in the foot-to-platform convention of
  eq. 2.9 and for the support stage only; here in the convention of eq. 2.20):
    * q1 in [-pi/2, pi/2]: C.1 gives a window pi wide ([0, pi] / [-pi, 0]); centred on
      the radial direction, where x of leg{l}_E points.
    * q2 in [-pi/4, 3pi/4]: C.1's |q2| in [pi/4, 3pi/4], widened down to -pi/4 because the
      support stances use q2 of about 0.5-0.6 rad and the swing passes below horizontal.
    * q3 in [-17pi/18, 0]: C.1's |q3| in [pi/4, 3pi/4] widened to 170 deg because a
      support stage that lowers the platform folds the knee past 3pi/4.
    * q4 in [-pi/4, pi/4] as C.1 gives it.
  effort = K_m * 3.5 A * 719 (joint-side torque at the support-stage current limit),
  velocity = no-load speed / 719.

  Each joint has a Mabuchi RS-540 through a Tamiya 70103 gearbox at 719:1, declared as a
  ROS transmission so actuator-aware tools see the motors.
-->
<robot name="kamambare">
  <material name="platform_grey">
    <color rgba="0.55 0.57 0.60 1"/>
  </material>
  <material name="leg_orange">
    <color rgba="0.95 0.50 0.10 1"/>
  </material>
  <material name="gripper_dark">
    <color rgba="0.15 0.15 0.18 1"/>
  </material>
  <link name="platform">
    <inertial>
      <origin rpy="0 0 0" xyz="0 0 0"/>
      <mass value="5.25"/>
      <inertia ixx="0.01466225" ixy="0" ixz="0" iyy="0.01466225" iyz="0" izz="0.0293245"/>
    </inertial>
    <visual>
      <geometry>
        <box size="0.42 0.42 0.02"/>
      </geometry>
      <material name="platform_grey"/>
    </visual>
    <collision>
      <geometry>
        <box size="0.42 0.42 0.02"/>
      </geometry>
    </collision>
  </link>
  <link name="leg1_E"/>
  <joint name="leg1_E_fixed" type="fixed">
    <parent link="platform"/>
    <child link="leg1_E"/>
    <origin rpy="0 0 -0.7853981633974483" xyz="0.21213203435596426 -0.21213203435596423 0"/>
  </joint>
  <link name="leg1_link2">
    <inertial>
      <origin rpy="0 0 0" xyz="0.05 0 0"/>
      <mass value="0.06"/>
      <inertia ixx="1.625e-05" ixy="0" ixz="0" iyy="1.625e-05" iyz="0" izz="1.625e-05"/>
    </inertial>
    <visual>
      <origin rpy="0 1.5707963267948966 0" xyz="0.05 0 0"/>
      <geometry>
        <cylinder length="0.1" radius="0.012"/>
      </geometry>
      <material name="leg_orange"/>
    </visual>
    <collision>
      <origin rpy="0 1.5707963267948966 0" xyz="0.05 0 0"/>
      <geometry>
        <cylinder length="0.1" radius="0.012"/>
      </geometry>
    </collision>
  </link>
  <joint name="leg1_q1" type="revolute">
    <parent link="leg1_E"/>
    <child link="leg1_link2"/>
    <origin rpy="0 0 0" xyz="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit effort="16.6089" lower="-1.5707963267948966" upper="1.5707963267948966" velocity="2.446859368581758"/>
    <dynamics damping="0" friction="0"/>
  </joint>
  <transmission name="leg1_q1_transmission">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="leg1_q1">
      <hardwareInterface>hardware_interface/EffortJointInterface</hardwareInterface>
    </joint>
    <actuator name="leg1_q1_motor">
      <!-- Mabuchi RS-540 12 V through a Tamiya 70103 gearbox -->
      <mechanicalReduction>719</mechanicalReduction>
      <hardwareInterface>hardware_interface/EffortJointInterface</hardwareInterface>
    </actuator>
  </transmission>
  <link name="leg1_link3">
    <inertial>
      <origin rpy="0 0 0" xyz="0.15 0 0"/>
      <mass value="0.25"/>
      <inertia ixx="0.0013083" ixy="0" ixz="0" iyy="0.0013083" iyz="0" izz="0.0013083"/>
    </inertial>
    <visual>
      <origin rpy="0 1.5707963267948966 0" xyz="0.15 0 0"/>
      <geometry>
        <cylinder length="0.3" radius="0.012"/>
      </geometry>
      <material name="leg_orange"/>
    </visual>
    <collision>
      <origin rpy="0 1.5707963267948966 0" xyz="0.15 0 0"/>
      <geometry>
        <cylinder length="0.3" radius="0.012"/>
      </geometry>
    </collision>
  </link>
  <joint name="leg1_q2" type="revolute">
    <parent link="leg1_link2"/>
    <child link="leg1_link3"/>
    <origin rpy="0 0 0" xyz="0.1 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit effort="16.6089" lower="-0.7853981633974483" upper="2.356194490192345" velocity="2.446859368581758"/>
    <dynamics damping="0" friction="0"/>
  </joint>
  <transmission name="leg1_q2_transmission">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="leg1_q2">
      <hardwareInterface>hardware_interface/EffortJointInterface</hardwareInterface>
    </joint>
    <actuator name="leg1_q2_motor">
      <!-- Mabuchi RS-540 12 V through a Tamiya 70103 gearbox -->
      <mechanicalReduction>719</mechanicalReduction>
      <hardwareInterface>hardware_interface/EffortJointInterface</hardwareInterface>
    </actuator>
  </transmission>
  <link name="leg1_link4">
    <inertial>
      <origin rpy="0 0 0" xyz="0.1 0 0"/>
      <mass value="0.2"/>
      <inertia ixx="0.000176" ixy="0" ixz="0" iyy="0.000176" iyz="0" izz="0.000176"/>
    </inertial>
    <visual>
      <origin rpy="0 1.5707963267948966 0" xyz="0.1 0 0"/>
      <geometry>
        <cylinder length="0.2" radius="0.012"/>
      </geometry>
      <material name="leg_orange"/>
    </visual>
    <collision>
      <origin rpy="0 1.5707963267948966 0" xyz="0.1 0 0"/>
      <geometry>
        <cylinder length="0.2" radius="0.012"/>
      </geometry>
    </collision>
  </link>
  <joint name="leg1_q3" type="revolute">
    <parent link="leg1_link3"/>
    <child link="leg1_link4"/>
    <origin rpy="0 0 0" xyz="0.3 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit effort="16.6089" lower="-2.9670597283903604" upper="0" velocity="2.446859368581758"/>
    <dynamics damping="0" friction="0"/>
  </joint>
  <transmission name="leg1_q3_transmission">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="leg1_q3">
      <hardwareInterface>hardware_interface/EffortJointInterface</hardwareInterface>
    </joint>
    <actuator name="leg1_q3_motor">
      <!-- Mabuchi RS-540 12 V through a Tamiya 70103 gearbox -->
      <mechanicalReduction>719</mechanicalReduction>
      <hardwareInterface>hardware_interface/EffortJointInterface</hardwareInterface>
    </actuator>
  </transmission>
  <link name="leg1_gripper">
    <inertial>
      <origin rpy="0 0 0" xyz="0.1 0 0"/>
      <mass value="0.25"/>
      <inertia ixx="1.25e-05" ixy="0" ixz="0" iyy="1.25e-05" iyz="0" izz="1.25e-05"/>
    </inertial>
    <visual>
      <origin rpy="0 1.5707963267948966 0" xyz="0.1 0 0"/>
      <geometry>
        <cylinder length="0.2" radius="0.009600000000000001"/>
      </geometry>
      <material name="gripper_dark"/>
    </visual>
    <collision>
      <origin rpy="0 1.5707963267948966 0" xyz="0.1 0 0"/>
      <geometry>
        <cylinder length="0.2" radius="0.009600000000000001"/>
      </geometry>
    </collision>
  </link>
  <joint name="leg1_q4" type="revolute">
    <parent link="leg1_link4"/>
    <child link="leg1_gripper"/>
    <origin rpy="0 0 0" xyz="0.2 0 0"/>
    <axis xyz="1 0 0"/>
    <limit effort="16.6089" lower="-0.7853981633974483" upper="0.7853981633974483" velocity="2.446859368581758"/>
    <dynamics damping="0" friction="0"/>
  </joint>
  <transmission name="leg1_q4_transmission">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="leg1_q4">
      <hardwareInterface>hardware_interface/EffortJointInterface</hardwareInterface>
    </joint>
    <actuator name="leg1_q4_motor">
      <!-- Mabuchi RS-540 12 V through a Tamiya 70103 gearbox -->
      <mechanicalReduction>719</mechanicalReduction>
      <hardwareInterface>hardware_interface/EffortJointInterface</hardwareInterface>
    </actuator>
  </transmission>
  <link name="leg1_A"/>
  <joint name="leg1_A_fixed" type="fixed">
    <parent link="leg1_gripper"/>
    <child link="leg1_A"/>
    <origin rpy="0 0 0" xyz="0.2 0 0"/>
  </joint>
  <link name="leg2_E"/>
  <joint name="leg2_E_fixed" type="fixed">
    <parent link="platform"/>
    <child link="leg2_E"/>
    <origin rpy="0 0 0.7853981633974483" xyz="0.21213203435596426 0.21213203435596423 0"/>
  </joint>
  <link name="leg2_link2">
    <inertial>
      <origin rpy="0 0 0" xyz="0.05 0 0"/>
      <mass value="0.06"/>
      <inertia ixx="1.625e-05" ixy="0" ixz="0" iyy="1.625e-05" iyz="0" izz="1.625e-05"/>
    </inertial>
    <visual>
      <origin rpy="0 1.5707963267948966 0" xyz="0.05 0 0"/>
      <geometry>
        <cylinder length="0.1" radius="0.012"/>
      </geometry>
      <material name="leg_orange"/>
    </visual>
    <collision>
      <origin rpy="0 1.5707963267948966 0" xyz="0.05 0 0"/>
      <geometry>
        <cylinder length="0.1" radius="0.012"/>
      </geometry>
    </collision>
  </link>
  <joint name="leg2_q1" type="revolute">
    <parent link="leg2_E"/>
    <child link="leg2_link2"/>
    <origin rpy="0 0 0" xyz="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit effort="16.6089" lower="-1.5707963267948966" upper="1.5707963267948966" velocity="2.446859368581758"/>
    <dynamics damping="0" friction="0"/>
  </joint>
  <transmission name="leg2_q1_transmission">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="leg2_q1">
      <hardwareInterface>hardware_interface/EffortJointInterface</hardwareInterface>
    </joint>
    <actuator name="leg2_q1_motor">
      <!-- Mabuchi RS-540 12 V through a Tamiya 70103 gearbox -->
      <mechanicalReduction>719</mechanicalReduction>
      <hardwareInterface>hardware_interface/EffortJointInterface</hardwareInterface>
    </actuator>
  </transmission>
  <link name="leg2_link3">
    <inertial>
      <origin rpy="0 0 0" xyz="0.15 0 0"/>
      <mass value="0.25"/>
      <inertia ixx="0.0013083" ixy="0" ixz="0" iyy="0.0013083" iyz="0" izz="0.0013083"/>
    </inertial>
    <visual>
      <origin rpy="0 1.5707963267948966 0" xyz="0.15 0 0"/>
      <geometry>
        <cylinder length="0.3" radius="0.012"/>
      </geometry>
      <material name="leg_orange"/>
    </visual>
    <collision>
      <origin rpy="0 1.5707963267948966 0" xyz="0.15 0 0"/>
      <geometry>
        <cylinder length="0.3" radius="0.012"/>
      </geometry>
    </collision>
  </link>
  <joint name="leg2_q2" type="revolute">
    <parent link="leg2_link2"/>
    <child link="leg2_link3"/>
    <origin rpy="0 0 0" xyz="0.1 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit effort="16.6089" lower="-0.7853981633974483" upper="2.356194490192345" velocity="2.446859368581758"/>
    <dynamics damping="0" friction="0"/>
  </joint>
  <transmission name="leg2_q2_transmission">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="leg2_q2">
      <hardwareInterface>hardware_interface/EffortJointInterface</hardwareInterface>
    </joint>
    <actuator name="leg2_q2_motor">
      <!-- Mabuchi RS-540 12 V through a Tamiya 70103 gearbox -->
      <mechanicalReduction>719</mechanicalReduction>
      <hardwareInterface>hardware_interface/EffortJointInterface</hardwareInterface>
    </actuator>
  </transmission>
  <link name="leg2_link4">
    <inertial>
      <origin rpy="0 0 0" xyz="0.1 0 0"/>
      <mass value="0.2"/>
      <inertia ixx="0.000176" ixy="0" ixz="0" iyy="0.000176" iyz="0" izz="0.000176"/>
    </inertial>
    <visual>
      <origin rpy="0 1.5707963267948966 0" xyz="0.1 0 0"/>
      <geometry>
        <cylinder length="0.2" radius="0.012"/>
      </geometry>
      <material name="leg_orange"/>
    </visual>
    <collision>
      <origin rpy="0 1.5707963267948966 0" xyz="0.1 0 0"/>
      <geometry>
        <cylinder length="0.2" radius="0.012"/>
      </geometry>
    </collision>
  </link>
  <joint name="leg2_q3" type="revolute">
    <parent link="leg2_link3"/>
    <child link="leg2_link4"/>
    <origin rpy="0 0 0" xyz="0.3 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit effort="16.6089" lower="-2.9670597283903604" upper="0" velocity="2.446859368581758"/>
    <dynamics damping="0" friction="0"/>
  </joint>
  <transmission name="leg2_q3_transmission">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="leg2_q3">
      <hardwareInterface>hardware_interface/EffortJointInterface</hardwareInterface>
    </joint>
    <actuator name="leg2_q3_motor">
      <!-- Mabuchi RS-540 12 V through a Tamiya 70103 gearbox -->
      <mechanicalReduction>719</mechanicalReduction>
      <hardwareInterface>hardware_interface/EffortJointInterface</hardwareInterface>
    </actuator>
  </transmission>
  <link name="leg2_gripper">
    <inertial>
      <origin rpy="0 0 0" xyz="0.1 0 0"/>
      <mass value="0.25"/>
      <inertia ixx="1.25e-05" ixy="0" ixz="0" iyy="1.25e-05" iyz="0" izz="1.25e-05"/>
    </inertial>
    <visual>
      <origin rpy="0 1.5707963267948966 0" xyz="0.1 0 0"/>
      <geometry>
        <cylinder length="0.2" radius="0.009600000000000001"/>
      </geometry>
      <material name="gripper_dark"/>
    </visual>
    <collision>
      <origin rpy="0 1.5707963267948966 0" xyz="0.1 0 0"/>
      <geometry>
        <cylinder length="0.2" radius="0.009600000000000001"/>
      </geometry>
    </collision>
  </link>
  <joint name="leg2_q4" type="revolute">
    <parent link="leg2_link4"/>
    <child link="leg2_gripper"/>
    <origin rpy="0 0 0" xyz="0.2 0 0"/>
    <axis xyz="1 0 0"/>
    <limit effort="16.6089" lower="-0.7853981633974483" upper="0.7853981633974483" velocity="2.446859368581758"/>
    <dynamics damping="0" friction="0"/>
  </joint>
  <transmission name="leg2_q4_transmission">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="leg2_q4">
      <hardwareInterface>hardware_interface/EffortJointInterface</hardwareInterface>
    </joint>
    <actuator name="leg2_q4_motor">
      <!-- Mabuchi RS-540 12 V through a Tamiya 70103 gearbox -->
      <mechanicalReduction>719</mechanicalReduction>
      <hardwareInterface>hardware_interface/EffortJointInterface</hardwareInterface>
    </actuator>
  </transmission>
  <link name="leg2_A"/>
  <joint name="leg2_A_fixed" type="fixed">
    <parent link="leg2_gripper"/>
    <child link="leg2_A"/>
    <origin rpy="0 0 0" xyz="0.2 0 0"/>
  </joint>
  <link name="leg3_E"/>
  <joint name="leg3_E_fixed" type="fixed">
    <parent link="platform"/>
    <child link="leg3_E"/>
    <origin rpy="0 0 2.356194490192345" xyz="-0.21213203435596423 0.21213203435596426 0"/>
  </joint>
  <link name="leg3_link2">
    <inertial>
      <origin rpy="0 0 0" xyz="0.05 0 0"/>
      <mass value="0.06"/>
      <inertia ixx="1.625e-05" ixy="0" ixz="0" iyy="1.625e-05" iyz="0" izz="1.625e-05"/>
    </inertial>
    <visual>
      <origin rpy="0 1.5707963267948966 0" xyz="0.05 0 0"/>
      <geometry>
        <cylinder length="0.1" radius="0.012"/>
      </geometry>
      <material name="leg_orange"/>
    </visual>
    <collision>
      <origin rpy="0 1.5707963267948966 0" xyz="0.05 0 0"/>
      <geometry>
        <cylinder length="0.1" radius="0.012"/>
      </geometry>
    </collision>
  </link>
  <joint name="leg3_q1" type="revolute">
    <parent link="leg3_E"/>
    <child link="leg3_link2"/>
    <origin rpy="0 0 0" xyz="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit effort="16.6089" lower="-1.5707963267948966" upper="1.5707963267948966" velocity="2.446859368581758"/>
    <dynamics damping="0" friction="0"/>
  </joint>
  <transmission name="leg3_q1_transmission">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="leg3_q1">
      <hardwareInterface>hardware_interface/EffortJointInterface</hardwareInterface>
    </joint>
    <actuator name="leg3_q1_motor">
      <!-- Mabuchi RS-540 12 V through a Tamiya 70103 gearbox -->
      <mechanicalReduction>719</mechanicalReduction>
      <hardwareInterface>hardware_interface/EffortJointInterface</hardwareInterface>
    </actuator>
  </transmission>
  <link name="leg3_link3">
    <inertial>
      <origin rpy="0 0 0" xyz="0.15 0 0"/>
      <mass value="0.25"/>
      <inertia ixx="0.0013083" ixy="0" ixz="0" iyy="0.0013083" iyz="0" izz="0.0013083"/>
    </inertial>
    <visual>
      <origin rpy="0 1.5707963267948966 0" xyz="0.15 0 0"/>
      <geometry>
        <cylinder length="0.3" radius="0.012"/>
      </geometry>
      <material name="leg_orange"/>
    </visual>
    <collision>
      <origin rpy="0 1.5707963267948966 0" xyz="0.15 0 0"/>
      <geometry>
        <cylinder length="0.3" radius="0.012"/>
      </geometry>
    </collision>
  </link>
  <joint name="leg3_q2" type="revolute">
    <parent link="leg3_link2"/>
    <child link="leg3_link3"/>
    <origin rpy="0 0 0" xyz="0.1 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit effort="16.6089" lower="-0.7853981633974483" upper="2.356194490192345" velocity="2.446859368581758"/>
    <dynamics damping="0" friction="0"/>
  </joint>
  <transmission name="leg3_q2_transmission">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="leg3_q2">
      <hardwareInterface>hardware_interface/EffortJointInterface</hardwareInterface>
    </joint>
    <actuator name="leg3_q2_motor">
      <!-- Mabuchi RS-540 12 V through a Tamiya 70103 gearbox -->
      <mechanicalReduction>719</mechanicalReduction>
      <hardwareInterface>hardware_interface/EffortJointInterface</hardwareInterface>
    </actuator>
  </transmission>
  <link name="leg3_link4">
    <inertial>
      <origin rpy="0 0 0" xyz="0.1 0 0"/>
      <mass value="0.2"/>
      <inertia ixx="0.000176" ixy="0" ixz="0" iyy="0.000176" iyz="0" izz="0.000176"/>
    </inertial>
    <visual>
      <origin rpy="0 1.5707963267948966 0" xyz="0.1 0 0"/>
      <geometry>
        <cylinder length="0.2" radius="0.012"/>
      </geometry>
      <material name="leg_orange"/>
    </visual>
    <collision>
      <origin rpy="0 1.5707963267948966 0" xyz="0.1 0 0"/>
      <geometry>
        <cylinder length="0.2" radius="0.012"/>
      </geometry>
    </collision>
  </link>
  <joint name="leg3_q3" type="revolute">
    <parent link="leg3_link3"/>
    <child link="leg3_link4"/>
    <origin rpy="0 0 0" xyz="0.3 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit effort="16.6089" lower="-2.9670597283903604" upper="0" velocity="2.446859368581758"/>
    <dynamics damping="0" friction="0"/>
  </joint>
  <transmission name="leg3_q3_transmission">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="leg3_q3">
      <hardwareInterface>hardware_interface/EffortJointInterface</hardwareInterface>
    </joint>
    <actuator name="leg3_q3_motor">
      <!-- Mabuchi RS-540 12 V through a Tamiya 70103 gearbox -->
      <mechanicalReduction>719</mechanicalReduction>
      <hardwareInterface>hardware_interface/EffortJointInterface</hardwareInterface>
    </actuator>
  </transmission>
  <link name="leg3_gripper">
    <inertial>
      <origin rpy="0 0 0" xyz="0.1 0 0"/>
      <mass value="0.25"/>
      <inertia ixx="1.25e-05" ixy="0" ixz="0" iyy="1.25e-05" iyz="0" izz="1.25e-05"/>
    </inertial>
    <visual>
      <origin rpy="0 1.5707963267948966 0" xyz="0.1 0 0"/>
      <geometry>
        <cylinder length="0.2" radius="0.009600000000000001"/>
      </geometry>
      <material name="gripper_dark"/>
    </visual>
    <collision>
      <origin rpy="0 1.5707963267948966 0" xyz="0.1 0 0"/>
      <geometry>
        <cylinder length="0.2" radius="0.009600000000000001"/>
      </geometry>
    </collision>
  </link>
  <joint name="leg3_q4" type="revolute">
    <parent link="leg3_link4"/>
    <child link="leg3_gripper"/>
    <origin rpy="0 0 0" xyz="0.2 0 0"/>
    <axis xyz="1 0 0"/>
    <limit effort="16.6089" lower="-0.7853981633974483" upper="0.7853981633974483" velocity="2.446859368581758"/>
    <dynamics damping="0" friction="0"/>
  </joint>
  <transmission name="leg3_q4_transmission">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="leg3_q4">
      <hardwareInterface>hardware_interface/EffortJointInterface</hardwareInterface>
    </joint>
    <actuator name="leg3_q4_motor">
      <!-- Mabuchi RS-540 12 V through a Tamiya 70103 gearbox -->
      <mechanicalReduction>719</mechanicalReduction>
      <hardwareInterface>hardware_interface/EffortJointInterface</hardwareInterface>
    </actuator>
  </transmission>
  <link name="leg3_A"/>
  <joint name="leg3_A_fixed" type="fixed">
    <parent link="leg3_gripper"/>
    <child link="leg3_A"/>
    <origin rpy="0 0 0" xyz="0.2 0 0"/>
  </joint>
  <link name="leg4_E"/>
  <joint name="leg4_E_fixed" type="fixed">
    <parent link="platform"/>
    <child link="leg4_E"/>
    <origin rpy="0 0 -2.356194490192345" xyz="-0.21213203435596423 -0.21213203435596426 0"/>
  </joint>
  <link name="leg4_link2">
    <inertial>
      <origin rpy="0 0 0" xyz="0.05 0 0"/>
      <mass value="0.06"/>
      <inertia ixx="1.625e-05" ixy="0" ixz="0" iyy="1.625e-05" iyz="0" izz="1.625e-05"/>
    </inertial>
    <visual>
      <origin rpy="0 1.5707963267948966 0" xyz="0.05 0 0"/>
      <geometry>
        <cylinder length="0.1" radius="0.012"/>
      </geometry>
      <material name="leg_orange"/>
    </visual>
    <collision>
      <origin rpy="0 1.5707963267948966 0" xyz="0.05 0 0"/>
      <geometry>
        <cylinder length="0.1" radius="0.012"/>
      </geometry>
    </collision>
  </link>
  <joint name="leg4_q1" type="revolute">
    <parent link="leg4_E"/>
    <child link="leg4_link2"/>
    <origin rpy="0 0 0" xyz="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit effort="16.6089" lower="-1.5707963267948966" upper="1.5707963267948966" velocity="2.446859368581758"/>
    <dynamics damping="0" friction="0"/>
  </joint>
  <transmission name="leg4_q1_transmission">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="leg4_q1">
      <hardwareInterface>hardware_interface/EffortJointInterface</hardwareInterface>
    </joint>
    <actuator name="leg4_q1_motor">
      <!-- Mabuchi RS-540 12 V through a Tamiya 70103 gearbox -->
      <mechanicalReduction>719</mechanicalReduction>
      <hardwareInterface>hardware_interface/EffortJointInterface</hardwareInterface>
    </actuator>
  </transmission>
  <link name="leg4_link3">
    <inertial>
      <origin rpy="0 0 0" xyz="0.15 0 0"/>
      <mass value="0.25"/>
      <inertia ixx="0.0013083" ixy="0" ixz="0" iyy="0.0013083" iyz="0" izz="0.0013083"/>
    </inertial>
    <visual>
      <origin rpy="0 1.5707963267948966 0" xyz="0.15 0 0"/>
      <geometry>
        <cylinder length="0.3" radius="0.012"/>
      </geometry>
      <material name="leg_orange"/>
    </visual>
    <collision>
      <origin rpy="0 1.5707963267948966 0" xyz="0.15 0 0"/>
      <geometry>
        <cylinder length="0.3" radius="0.012"/>
      </geometry>
    </collision>
  </link>
  <joint name="leg4_q2" type="revolute">
    <parent link="leg4_link2"/>
    <child link="leg4_link3"/>
    <origin rpy="0 0 0" xyz="0.1 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit effort="16.6089" lower="-0.7853981633974483" upper="2.356194490192345" velocity="2.446859368581758"/>
    <dynamics damping="0" friction="0"/>
  </joint>
  <transmission name="leg4_q2_transmission">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="leg4_q2">
      <hardwareInterface>hardware_interface/EffortJointInterface</hardwareInterface>
    </joint>
    <actuator name="leg4_q2_motor">
      <!-- Mabuchi RS-540 12 V through a Tamiya 70103 gearbox -->
      <mechanicalReduction>719</mechanicalReduction>
      <hardwareInterface>hardware_interface/EffortJointInterface</hardwareInterface>
    </actuator>
  </transmission>
  <link name="leg4_link4">
    <inertial>
      <origin rpy="0 0 0" xyz="0.1 0 0"/>
      <mass value="0.2"/>
      <inertia ixx="0.000176" ixy="0" ixz="0" iyy="0.000176" iyz="0" izz="0.000176"/>
    </inertial>
    <visual>
      <origin rpy="0 1.5707963267948966 0" xyz="0.1 0 0"/>
      <geometry>
        <cylinder length="0.2" radius="0.012"/>
      </geometry>
      <material name="leg_orange"/>
    </visual>
    <collision>
      <origin rpy="0 1.5707963267948966 0" xyz="0.1 0 0"/>
      <geometry>
        <cylinder length="0.2" radius="0.012"/>
      </geometry>
    </collision>
  </link>
  <joint name="leg4_q3" type="revolute">
    <parent link="leg4_link3"/>
    <child link="leg4_link4"/>
    <origin rpy="0 0 0" xyz="0.3 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit effort="16.6089" lower="-2.9670597283903604" upper="0" velocity="2.446859368581758"/>
    <dynamics damping="0" friction="0"/>
  </joint>
  <transmission name="leg4_q3_transmission">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="leg4_q3">
      <hardwareInterface>hardware_interface/EffortJointInterface</hardwareInterface>
    </joint>
    <actuator name="leg4_q3_motor">
      <!-- Mabuchi RS-540 12 V through a Tamiya 70103 gearbox -->
      <mechanicalReduction>719</mechanicalReduction>
      <hardwareInterface>hardware_interface/EffortJointInterface</hardwareInterface>
    </actuator>
  </transmission>
  <link name="leg4_gripper">
    <inertial>
      <origin rpy="0 0 0" xyz="0.1 0 0"/>
      <mass value="0.25"/>
      <inertia ixx="1.25e-05" ixy="0" ixz="0" iyy="1.25e-05" iyz="0" izz="1.25e-05"/>
    </inertial>
    <visual>
      <origin rpy="0 1.5707963267948966 0" xyz="0.1 0 0"/>
      <geometry>
        <cylinder length="0.2" radius="0.009600000000000001"/>
      </geometry>
      <material name="gripper_dark"/>
    </visual>
    <collision>
      <origin rpy="0 1.5707963267948966 0" xyz="0.1 0 0"/>
      <geometry>
        <cylinder length="0.2" radius="0.009600000000000001"/>
      </geometry>
    </collision>
  </link>
  <joint name="leg4_q4" type="revolute">
    <parent link="leg4_link4"/>
    <child link="leg4_gripper"/>
    <origin rpy="0 0 0" xyz="0.2 0 0"/>
    <axis xyz="1 0 0"/>
    <limit effort="16.6089" lower="-0.7853981633974483" upper="0.7853981633974483" velocity="2.446859368581758"/>
    <dynamics damping="0" friction="0"/>
  </joint>
  <transmission name="leg4_q4_transmission">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="leg4_q4">
      <hardwareInterface>hardware_interface/EffortJointInterface</hardwareInterface>
    </joint>
    <actuator name="leg4_q4_motor">
      <!-- Mabuchi RS-540 12 V through a Tamiya 70103 gearbox -->
      <mechanicalReduction>719</mechanicalReduction>
      <hardwareInterface>hardware_interface/EffortJointInterface</hardwareInterface>
    </actuator>
  </transmission>
  <link name="leg4_A"/>
  <joint name="leg4_A_fixed" type="fixed">
    <parent link="leg4_gripper"/>
    <child link="leg4_A"/>
    <origin rpy="0 0 0" xyz="0.2 0 0"/>
  </joint>
</robot>
