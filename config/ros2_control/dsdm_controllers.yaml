# controller_manager configuration for the DSDM robot of dsdm_robot.urdf.xacro (three DSDM
# actuators shoulder, elbow, wrist behind one dsdm_driver, reached through
# joint_state_topic_hardware_interface/JointStateTopicSystem). Give this file to ros2_control_node
# (its parameters) and to the spawners (--param-file).
#
# Joints and units:
#   shoulder, elbow, wrist    command effort [N*m] = desired torque at the actuator OUTPUT
#                             (the driver divides by R_k of the mode in force: Command.torque is
#                             motor-side); states position [rad], velocity [rad/s], effort [N*m],
#                             all at the output
#   <j>_mode                  command position = desired mode: 1.0 = HIGH_SPEED (brake open, ratio
#                             R1 = 23), 2.0 = HIGH_FORCE (brake closed, ratio R2 = 474);
#                             state position = mode in force
controller_manager:
  ros__parameters:
    # [Hz] read -> update controllers -> write, each cycle. With the plugin's
    # trigger_joint_command_threshold -1 every cycle publishes one command message, so the driver
    # gets commands at this rate (its control loop runs at driver.control_rate, 1000 Hz).
    update_rate: 1000

    # publishes /joint_states (sensor_msgs/JointState) from every state interface: the actuators'
    # output position [rad], velocity [rad/s], effort [N*m] and the mode joints' mode in force
    joint_state_broadcaster:
      type: joint_state_broadcaster/JointStateBroadcaster

    # forwards std_msgs/Float64MultiArray on /dsdm_effort_controller/commands to the effort
    # command interfaces: data = [shoulder, elbow, wrist] output torques [N*m]
    dsdm_effort_controller:
      type: effort_controllers/JointGroupEffortController

    # forwards std_msgs/Float64MultiArray on /dsdm_mode_controller/commands to the mode joints'
    # position command interfaces: data = [shoulder_mode, elbow_mode, wrist_mode], each 1.0
    # (HIGH_SPEED) or 2.0 (HIGH_FORCE); the driver rejects anything farther than 0.25 from both
    dsdm_mode_controller:
      type: position_controllers/JointGroupPositionController

dsdm_effort_controller:
  ros__parameters:
    # the effort joints, in the order of the commands' data [N*m at the output]
    joints:
      - shoulder
      - elbow
      - wrist

dsdm_mode_controller:
  ros__parameters:
    # the virtual mode joints, in the order of the commands' data [1.0 HS / 2.0 HF]
    joints:
      - shoulder_mode
      - elbow_mode
      - wrist_mode
