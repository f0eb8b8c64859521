<?xml version="1.0"?>
<!--
  The <ros2_control> block of a robot whose DSDM actuators are hosted by one dsdm_driver process,
  reached through ros-controls' topic-based hardware interface
  (package joint_state_topic_hardware_interface, plugin
  joint_state_topic_hardware_interface/JointStateTopicSystem).

  Usage, from a robot's .urdf.xacro (see dsdm_robot.urdf.xacro next to this file):

    <xacro:include filename="dsdm_robot.ros2_control.xacro"/>
    <xacro:dsdm_ros2_control joints="shoulder elbow wrist"/>

  Parameters of the macro:
    name                  name of the ros2_control system (default DsdmSystem)
    joints                the driver's actuators, space-separated, in the driver's order
                          (its `actuators` parameter); the URDF must have a joint <j> and a
                          joint <j>_mode for each (plus a link each)
    joint_commands_topic  where the plugin publishes commands; the driver subscribes
                          `robot_joint_commands` relative to its namespace: with the driver in
                          the root namespace that is the plugin's default /robot_joint_commands
    joint_states_topic    where the plugin reads states; the driver publishes
                          `robot_joint_states` (root namespace: /robot_joint_states)
    initial_mode          the mode command before the mode controller writes one:
                          2.0 = HIGH_FORCE (brake closed, the power-off state), 1.0 = HIGH_SPEED

  Per actuator <j>:
    joint <j>       command effort [N*m at the output]; states position [rad],
                    velocity [rad/s], effort [N*m] (all at the output)
    joint <j>_mode  command position = desired mode (1.0 HIGH_SPEED, 2.0 HIGH_FORCE);
                    state position = mode in force. No velocity/effort state interfaces: the
                    driver publishes NaN there, which the plugin skips (a finite value for an
                    undeclared interface makes its read() fail).

  Why the settings:
  - trigger_joint_command_threshold -1: publish every controller_manager cycle. The plugin
    publishes only when the summed |state - command| exceeds the threshold (default 1e-5;
    plugin 1.0.0 summed position interfaces only, i.e. only the mode joints here); an effort
    that equals the reported output torque, or a mode already in force, would stop the stream
    and the driver's command watchdog (driver.command_timeout, 0.2 s) would zero the torque.
  - initial_value on the command interfaces: ros2_control starts a command interface at NaN
    until a controller writes it, and the plugin forwards that NaN; with these, the driver gets
    0 N*m and initial_mode until the controllers command something.
  - <limits enable="false"/> on the mode joints: ros2_control (Jazzy) enforces the URDF limits
    on command interfaces, and the position limiter also rate-limits by velocity * period; a mode
    number must jump from 1 to 2, not ramp through 1.5 (which the driver rejects). The actuator
    joints keep their limits (effort clamp and the velocity rule from the URDF).
  The parameter names are those read by JointStateTopicSystem::on_init
  (joint_commands_topic, joint_states_topic, trigger_joint_command_threshold,
  sum_wrapped_joint_states, the last one not used here).
-->
<robot xmlns:xacro="http://www.ros.org/wiki/xacro">

  <!-- actuator joint <name>: effort command, output position/velocity/effort states -->
  <xacro:macro name="dsdm_actuator_joint" params="name">
    <joint name="${name}">
      <command_interface name="effort">
        <param name="initial_value">0.0</param>
      </command_interface>
      <state_interface name="position"/>
      <state_interface name="velocity"/>
      <state_interface name="effort"/>
    </joint>
  </xacro:macro>

  <!-- virtual joint <name>_mode: the desired mode as a position command, the mode in force as
       the position state -->
  <xacro:macro name="dsdm_mode_joint" params="name initial_mode">
    <joint name="${name}_mode">
      <limits enable="false"/>
      <command_interface name="position">
        <param name="initial_value">${initial_mode}</param>
      </command_interface>
      <state_interface name="position"/>
    </joint>
  </xacro:macro>

  <!-- xacro has no loop: recurse over the list of names -->
  <xacro:macro name="dsdm_actuator_joints" params="names">
    <xacro:if value="${len(names) > 0}">
      <xacro:dsdm_actuator_joint name="${names[0]}"/>
      <xacro:dsdm_actuator_joints names="${names[1:]}"/>
    </xacro:if>
  </xacro:macro>

  <xacro:macro name="dsdm_mode_joints" params="names initial_mode">
    <xacro:if value="${len(names) > 0}">
      <xacro:dsdm_mode_joint name="${names[0]}" initial_mode="${initial_mode}"/>
      <xacro:dsdm_mode_joints names="${names[1:]}" initial_mode="${initial_mode}"/>
    </xacro:if>
  </xacro:macro>

  <xacro:macro name="dsdm_ros2_control"
               params="name:=DsdmSystem joints:='shoulder elbow wrist'
                       joint_commands_topic:=/robot_joint_commands
                       joint_states_topic:=/robot_joint_states
                       initial_mode:=2.0">
    <ros2_control name="${name}" type="system">
      <hardware>
        <plugin>joint_state_topic_hardware_interface/JointStateTopicSystem</plugin>
        <param name="joint_commands_topic">${joint_commands_topic}</param>
        <param name="joint_states_topic">${joint_states_topic}</param>
        <param name="trigger_joint_command_threshold">-1</param>
      </hardware>
      <!-- the actuators first, then their mode joints: the order of the command message's
           name (the plugin lists its joints in this order) -->
      <xacro:dsdm_actuator_joints names="${joints.split()}"/>
      <xacro:dsdm_mode_joints names="${joints.split()}" initial_mode="${initial_mode}"/>
    </ros2_control>
  </xacro:macro>

</robot>
