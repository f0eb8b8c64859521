"""The driver's ros2_control path (ROS I/O): the two sensor_msgs/JointState topics of ros-controls'
topic-based hardware interface (joint_state_topic_hardware_interface/JointStateTopicSystem).

driver.ros2_control_commands_topic (default `robot_joint_commands`): the plugin's commands,
decoded by joint_topic.JointCommandLayout (packed or parallel arrays; `<joint>` effort [N*m] at
the output, `<joint>_mode` position = desired mode). Taken by the control loop, newest first, at
the start of a cycle: each actuator it commands gets a Command(torque = effort / R_k, mode =
the commanded mode), R_k the ratio of the mode in force (State.mode: the effort stays the output
torque across a shift, also an automatic down-shift on contact, which latches HIGH_FORCE while
the plugin keeps sending HIGH_SPEED: phase_machine.py), unstamped (applied now), through the
same ShiftController.submit_command
as dsdm/command, so the same clamps and counters apply (clamped_commands, rejected_commands). A
message that cannot be decoded is rejected as a whole and counted on every joint's
rejected_commands, its reason logged (throttled). An actuator the message does not command keeps
its last commanded torque and mode; the commands time out like dsdm/command (command_timeout).

driver.ros2_control_states_topic (default `robot_joint_states`): joint_topic.JointStateLayout, at
driver.ros2_control_states_rate: per joint output position / velocity / torque, per mode joint
the mode in force. QoS: commands reliable keep-last 1 (the plugin's rclcpp::QoS(1)); states
reliable keep-last 10 (matches the plugin's SensorDataQoS reader and a recorder).

The plugin publishes a command only while the summed |state - command| exceeds its
trigger_joint_command_threshold (default 1e-5): a held torque equal to the measured one then
stops the stream and the driver's command_timeout zeroes it. `stream_stopped` tells the node,
which warns once; the shipped config sets the threshold to -1 (every cycle).
"""
from __future__ import annotations

import math
import time

from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import JointState

from .cdr import JointStateCodec
from .constants import MODE_HIGH_FORCE
from .joint_topic import JointCommandLayout, JointStateLayout, output_effort_to_motor_torque
from .pacing import periods_per_publish
from .ros_io import take_latest

__all__ = ['Ros2ControlIO', 'COMMANDS_QOS', 'STATES_QOS']

COMMANDS_QOS = QoSProfile(depth=1, history=HistoryPolicy.KEEP_LAST,
                          reliability=ReliabilityPolicy.RELIABLE)
STATES_QOS = QoSProfile(depth=10, history=HistoryPolicy.KEEP_LAST,
                        reliability=ReliabilityPolicy.RELIABLE)
_NAN = math.nan


class Ros2ControlIO:
    """The two topics for the loop's channels (module doc). Created on configure; `take` and
    `publish` run in the control thread, `check` in the executor (1 Hz)."""

    def __init__(self, node, channels, drv, polled):
        self.channels = channels
        self.joints = [ch.joint for ch in channels]
        self.commands = JointCommandLayout(self.joints, nan_means_unset=True)
        self.states = JointStateLayout(self.joints)
        self.sub = self.pub = None
        if drv.ros2_control_commands_topic:
            # raw: decoded only when a message is there (an empty take of a typed
            # subscription creates and destroys a message every cycle)
            self.sub = node.create_subscription(JointState, drv.ros2_control_commands_topic,
                                                lambda m: None, COMMANDS_QOS,
                                                callback_group=polled, raw=True)
        if drv.ros2_control_states_topic:
            self.pub = node.create_publisher(JointState, drv.ros2_control_states_topic,
                                             STATES_QOS)
            # packed by cdr.JointStateCodec (names once; ~2 us against ~20 us for rclpy's
            # serialization of a filled message)
            self._codec = JointStateCodec(self.states.names)
            self._arrays = self.states.new_arrays()
            self._values = [(_NAN, _NAN, _NAN, None)] * len(channels)
        self._every = periods_per_publish(drv.control_rate, drv.ros2_control_states_rate)
        self._cycles = 0
        self.batch = None                  # realtime: the loop's batch (cycle_output.py)
        self.logger = node.get_logger()
        self.received = 0                  # command messages taken
        self.rejected = 0                  # of them, not decodable
        self.last_rx = None                # [s monotonic] the newest command message
        self.sent = 0                      # state messages published (in line)
        self._reason = ''                  # the last rejection, logged at 1 Hz by check()
        self._reason_logged = 0
        self._stop_warned = False
        self._mode = [None] * len(channels)              # the last commanded mode per joint
        self._effort = [0.0] * len(channels)             # [N*m] the last commanded effort

    def entities(self) -> list:
        return [e for e in (self.sub, self.pub) if e is not None]

    # ---- control thread ---------------------------------------------------------------------
    def take(self, t=None) -> None:
        """The newest command message, if any, to the controllers (module doc), at controller
        time t (None: each joint's own clock, its last sample's stamp: feedback pacing)."""
        if self.sub is None:
            return
        msg, _n = take_latest(self.sub)
        if msg is None:
            return
        self.received += 1
        self.last_rx = time.monotonic()
        try:
            msg = deserialize_message(msg[0], JointState)
        except Exception as e:  # noqa: BLE001 - undecodable bytes: rejected, the loop goes on
            msg, reason = None, f'not a sensor_msgs/JointState ({type(e).__name__})'
        if msg is not None:
            got, reason = self.commands.try_decode(msg.name, msg.position, msg.velocity,
                                                   msg.effort)
        else:
            got = None
        if got is None:
            self.rejected += 1
            self._reason = reason
            for ch in self.channels:
                ch.ctrl.counters.rejected_commands += 1
            return
        for i, (effort, mode) in enumerate(got):
            if effort is None and mode is None:
                continue
            ch = self.channels[i]
            if mode is not None:
                self._mode[i] = mode
            if effort is not None:
                self._effort[i] = effort
            in_force = ch.ctrl.out.mode
            k = self._mode[i] or in_force             # no mode commanded yet: the one in force
            p = ch.ctrl.model.p
            ratio = p.r2 if in_force == MODE_HIGH_FORCE else p.r1
            t_ch = t if t is not None else (ch.last_stamp if ch.last_stamp == ch.last_stamp
                                            else 0.0)
            ch.ctrl.submit_command(t_ch, _NAN,
                                   output_effort_to_motor_torque(self._effort[i], ratio), k,
                                   _NAN)

    def publish(self, stamp_ns: int) -> None:
        """Every driver.ros2_control_states_rate: the joints' states (control thread)."""
        if self.pub is None:
            return
        self._cycles += 1
        if self._cycles % self._every:
            return
        (pos, vel, eff), vals = self._arrays, self._values
        for i, ch in enumerate(self.channels):
            o = ch.ctrl.out
            vals[i] = (o.output_position, o.output_velocity, o.output_torque, o.mode)
        self.states.fill(pos, vel, eff, vals)
        data = self._codec.pack(stamp_ns, pos, vel, eff)
        if self.batch is not None:         # realtime: the loop's sender takes it
            self.batch[1].append((self.pub, data))
        else:
            self.pub.publish(data)
            self.sent += 1

    # ---- executor (1 Hz) --------------------------------------------------------------------
    def check(self, command_timeout: float) -> None:
        """Log what went wrong since the last call: rejected messages (their last reason), and
        once, a command stream that stopped (the plugin's threshold, module doc)."""
        if self.rejected != self._reason_logged:
            self.logger.warn(f'{self.sub.topic_name}: {self.rejected - self._reason_logged} '
                             f'command message(s) rejected, the last: {self._reason}')
            self._reason_logged = self.rejected
        if self.last_rx is None:
            return
        silent = time.monotonic() - self.last_rx
        if silent > command_timeout and not self._stop_warned:
            self._stop_warned = True
            self.logger.warn(
                f'{self.sub.topic_name}: no command for {silent:.1f} s after {self.received}: '
                'the commands time out (torque 0, mode kept). If controller_manager still runs, '
                'its JointStateTopicSystem sends nothing while |state - command| is below '
                'trigger_joint_command_threshold: set it to -1 (every cycle), as '
                'config/ros2_control does')
        elif silent <= command_timeout:
            self._stop_warned = False
