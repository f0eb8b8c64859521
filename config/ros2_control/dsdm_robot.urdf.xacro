<?xml version="1.0"?>
<!--
  A minimal robot for the DSDM ros2_control path: three DSDM actuators (shoulder, elbow, wrist)
  in a serial chain, each with its virtual mode joint, and the <ros2_control> block of
  dsdm_robot.ros2_control.xacro. Geometry and inertias are placeholders; replace them with your
  robot's.

    xacro dsdm_robot.urdf.xacro > dsdm_robot.urdf
    xacro dsdm_robot.urdf.xacro joint_commands_topic:=/arm/robot_joint_commands \
                                joint_states_topic:=/arm/robot_joint_states

  Actuator joints are continuous (the DSDM output turns freely; revolute would add position
  limits, and ros2_control's limiter zeroes an effort that pushes past them). Their <limit>s are
  enforced by ros2_control on the effort command:
    effort 14 N*m    = the HIGH_FORCE maximum R2 * tau2_max = 474 * 0.0295 (seed table; HIGH_SPEED
                       gives at most R1 * tau1_max = 2 N*m, the driver clamps per mode and counts it)
    velocity 25 rad/s: a little above the HIGH_SPEED top speed 220 RPM = 23 rad/s; beyond it the
                       limiter zeroes an effort that pushes faster.
  Mode joints: a URDF joint needs a child link, so each <j>_mode moves a massless dummy link
  <j>_mode_link (no geometry, nothing physical hangs on it). They are revolute with limits
  [1, 2] (the mode numbers); ros2_control's limits are switched off for them in the ros2_control
  block. robot_state_publisher will publish a TF for the dummy links: harmless.
-->
<robot xmlns:xacro="http://www.ros.org/wiki/xacro" name="dsdm_robot">
  <xacro:arg name="joint_commands_topic" default="/robot_joint_commands"/>
  <xacro:arg name="joint_states_topic" default="/robot_joint_states"/>
  <xacro:arg name="initial_mode" default="2.0"/>

  <!-- a relative include resolves next to this file (source tree or an installed copy) -->
  <xacro:include filename="dsdm_robot.ros2_control.xacro"/>

  <xacro:macro name="box_link" params="name length">
    <link name="${name}">
      <visual>
        <origin xyz="0 0 ${length / 2}" rpy="0 0 0"/>
        <geometry>
          <box size="0.05 0.05 ${length}"/>
        </geometry>
      </visual>
      <inertial>
        <origin xyz="0 0 ${length / 2}" rpy="0 0 0"/>
        <mass value="0.5"/>
        <inertia ixx="0.005" ixy="0" ixz="0" iyy="0.005" iyz="0" izz="0.0005"/>
      </inertial>
    </link>
  </xacro:macro>

  <!-- the actuator joint <name> (output of the DSDM actuator) and its virtual mode joint -->
  <xacro:macro name="dsdm_joint" params="name parent child z axis">
    <joint name="${name}" type="continuous">
      <parent link="${parent}"/>
      <child link="${child}"/>
      <origin xyz="0 0 ${z}" rpy="0 0 0"/>
      <axis xyz="${axis}"/>
      <!-- effort [N*m] at the output, velocity [rad/s] at the output -->
      <limit effort="14.0" velocity="25.0"/>
    </joint>
    <link name="${name}_mode_link"/>
    <joint name="${name}_mode" type="revolute">
      <parent link="${parent}"/>
      <child link="${name}_mode_link"/>
      <axis xyz="0 0 1"/>
      <!-- position = mode number: 1 = HIGH_SPEED, 2 = HIGH_FORCE (not an angle) -->
      <limit lower="1.0" upper="2.0" effort="0.0" velocity="1000.0"/>
    </joint>
  </xacro:macro>

  <link name="base_link"/>
  <xacro:box_link name="upper_arm" length="0.3"/>
  <xacro:box_link name="forearm" length="0.25"/>
  <xacro:box_link name="hand" length="0.1"/>

  <xacro:dsdm_joint name="shoulder" parent="base_link" child="upper_arm" z="0.0" axis="0 1 0"/>
  <xacro:dsdm_joint name="elbow" parent="upper_arm" child="forearm" z="0.3" axis="0 1 0"/>
  <xacro:dsdm_joint name="wrist" parent="forearm" child="hand" z="0.25" axis="0 0 1"/>

  <xacro:dsdm_ros2_control name="DsdmSystem" joints="shoulder elbow wrist"
                           joint_commands_topic="$(arg joint_commands_topic)"
                           joint_states_topic="$(arg joint_states_topic)"
                           initial_mode="$(arg initial_mode)"/>
</robot>
