<?xml version="1.0"?>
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
<robot name="kamambare" xmlns:xacro="http://www.ros.org/wiki/xacro">

  <!-- table 2.2 [m] -->
  <xacro:property name="L1" value="0.3"/>
  <xacro:property name="L2" value="0.1"/>
  <xacro:property name="L3" value="0.3"/>
  <xacro:property name="L4" value="0.2"/>
  <xacro:property name="L5" value="0.2"/>
  <!-- table 6.2 [kg], [kg m^2] -->
  <xacro:property name="platform_mass" value="5.25"/>
  <xacro:property name="platform_I" value="2932.45e-5"/>
  <xacro:property name="platform_side" value="0.42"/>
  <xacro:property name="platform_thickness" value="0.02"/>
  <xacro:property name="m2" value="0.06"/>
  <xacro:property name="I2" value="1.625e-5"/>
  <xacro:property name="m3" value="0.25"/>
  <xacro:property name="I3" value="130.83e-5"/>
  <xacro:property name="m4" value="0.2"/>
  <xacro:property name="I4" value="17.6e-5"/>
  <xacro:property name="m5" value="0.25"/>
  <xacro:property name="I5" value="1.25e-5"/>
  <!-- motor and gearbox (table D.1, appendix E) -->
  <xacro:property name="gear_ratio" value="719"/>
  <xacro:property name="K_m" value="6.6e-3"/>
  <xacro:property name="I_limit" value="3.5"/>
  <xacro:property name="no_load_speed" value="${16800 * 2 * pi / 60}"/>
  <xacro:property name="effort" value="${K_m * I_limit * gear_ratio}"/>
  <xacro:property name="velocity" value="${no_load_speed / gear_ratio}"/>
  <xacro:property name="link_radius" value="0.012"/>

  <material name="platform_grey"><color rgba="0.55 0.57 0.60 1"/></material>
  <material name="leg_orange"><color rgba="0.95 0.50 0.10 1"/></material>
  <material name="gripper_dark"><color rgba="0.15 0.15 0.18 1"/></material>

  <xacro:macro name="isotropic_inertial" params="mass I x">
    <inertial>
      <origin xyz="${x} 0 0" rpy="0 0 0"/>
      <mass value="${mass}"/>
      <inertia ixx="${I}" ixy="0" ixz="0" iyy="${I}" iyz="0" izz="${I}"/>
    </inertial>
  </xacro:macro>

  <!-- a link drawn as a cylinder along its local x axis, from 0 to length -->
  <xacro:macro name="rod_link" params="name length mass I material radius">
    <link name="${name}">
      <xacro:isotropic_inertial mass="${mass}" I="${I}" x="${length / 2}"/>
      <visual>
        <origin xyz="${length / 2} 0 0" rpy="0 ${pi / 2} 0"/>
        <geometry><cylinder radius="${radius}" length="${length}"/></geometry>
        <material name="${material}"/>
      </visual>
      <collision>
        <origin xyz="${length / 2} 0 0" rpy="0 ${pi / 2} 0"/>
        <geometry><cylinder radius="${radius}" length="${length}"/></geometry>
      </collision>
    </link>
  </xacro:macro>

  <xacro:macro name="motor_transmission" params="joint">
    <transmission name="${joint}_transmission">
      <type>transmission_interface/SimpleTransmission</type>
      <joint name="${joint}">
        <hardwareInterface>hardware_interface/EffortJointInterface</hardwareInterface>
      </joint>
      <actuator name="${joint}_motor">
        <!-- Mabuchi RS-540 12 V through a Tamiya 70103 gearbox -->
        <mechanicalReduction>${gear_ratio}</mechanicalReduction>
        <hardwareInterface>hardware_interface/EffortJointInterface</hardwareInterface>
      </actuator>
    </transmission>
  </xacro:macro>

  <xacro:macro name="revolute" params="name parent child x axis lower upper">
    <joint name="${name}" type="revolute">
      <parent link="${parent}"/>
      <child link="${child}"/>
      <origin xyz="${x} 0 0" rpy="0 0 0"/>
      <axis xyz="${axis}"/>
      <limit lower="${lower}" upper="${upper}" effort="${effort}" velocity="${velocity}"/>
      <dynamics damping="0" friction="0"/>
    </joint>
    <xacro:motor_transmission joint="${name}"/>
  </xacro:macro>

  <!-- one leg: l is the leg number, angle the direction of E_l from P [rad] -->
  <xacro:macro name="leg" params="l angle">
    <link name="leg${l}_E"/>
    <joint name="leg${l}_E_fixed" type="fixed">
      <parent link="platform"/>
      <child link="leg${l}_E"/>
      <origin xyz="${L1 * cos(angle)} ${L1 * sin(angle)} 0" rpy="0 0 ${angle}"/>
    </joint>

    <!-- link 2 (E-D) -->
    <xacro:rod_link name="leg${l}_link2" length="${L2}" mass="${m2}" I="${I2}"
                    material="leg_orange" radius="${link_radius}"/>
    <joint name="leg${l}_q1" type="revolute">
      <parent link="leg${l}_E"/>
      <child link="leg${l}_link2"/>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <axis xyz="0 0 1"/>
      <limit lower="${-pi / 2}" upper="${pi / 2}" effort="${effort}" velocity="${velocity}"/>
      <dynamics damping="0" friction="0"/>
    </joint>
    <xacro:motor_transmission joint="leg${l}_q1"/>

    <!-- link 3 (D-C) -->
    <xacro:rod_link name="leg${l}_link3" length="${L3}" mass="${m3}" I="${I3}"
                    material="leg_orange" radius="${link_radius}"/>
    <xacro:revolute name="leg${l}_q2" parent="leg${l}_link2" child="leg${l}_link3"
                    x="${L2}" axis="0 -1 0" lower="${-pi / 4}" upper="${3 * pi / 4}"/>

    <!-- link 4 (C-B) -->
    <xacro:rod_link name="leg${l}_link4" length="${L4}" mass="${m4}" I="${I4}"
                    material="leg_orange" radius="${link_radius}"/>
    <xacro:revolute name="leg${l}_q3" parent="leg${l}_link3" child="leg${l}_link4"
                    x="${L3}" axis="0 -1 0" lower="${-17 * pi / 18}" upper="0"/>

    <!-- link 5 (B-A): the gripper, rolling about its own axis -->
    <xacro:rod_link name="leg${l}_gripper" length="${L5}" mass="${m5}" I="${I5}"
                    material="gripper_dark" radius="${link_radius * 0.8}"/>
    <xacro:revolute name="leg${l}_q4" parent="leg${l}_link4" child="leg${l}_gripper"
                    x="${L4}" axis="1 0 0" lower="${-pi / 4}" upper="${pi / 4}"/>

    <link name="leg${l}_A"/>
    <joint name="leg${l}_A_fixed" type="fixed">
      <parent link="leg${l}_gripper"/>
      <child link="leg${l}_A"/>
      <origin xyz="${L5} 0 0" rpy="0 0 0"/>
    </joint>
  </xacro:macro>

  <link name="platform">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="${platform_mass}"/>
      <inertia ixx="${platform_I / 2}" ixy="0" ixz="0" iyy="${platform_I / 2}" iyz="0"
               izz="${platform_I}"/>
    </inertial>
    <visual>
      <geometry><box size="${platform_side} ${platform_side} ${platform_thickness}"/></geometry>
      <material name="platform_grey"/>
    </visual>
    <collision>
      <geometry><box size="${platform_side} ${platform_side} ${platform_thickness}"/></geometry>
    </collision>
  </link>

  <!-- legs on the square's vertices, numbered consecutively round the platform -->
  <xacro:leg l="1" angle="${-pi / 4}"/>
  <xacro:leg l="2" angle="${pi / 4}"/>
  <xacro:leg l="3" angle="${3 * pi / 4}"/>
  <xacro:leg l="4" angle="${-3 * pi / 4}"/>
</robot>
