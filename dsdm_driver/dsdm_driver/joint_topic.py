"""The DSDM joints as the ros2_control topic-based hardware interface sees them (pure: no rclpy).

ros-controls' `joint_state_topic_hardware_interface/JointStateTopicSystem` (package
joint_state_topic_hardware_interface, repository topic_based_hardware_interfaces) is a ros2_control
SystemInterface that talks to the hardware through two sensor_msgs/JointState topics. This module
is the DSDM side of that contract, on plain values: it is fed the fields of a JointState (`name`,
`position`, `velocity`, `effort`) and fills them. The node owns the messages and the topics.

Joints (issue 13). For each actuator `<j>` of the driver (`actuators`, e.g. shoulder, elbow, wrist):

  joint `<j>`       command interface `effort`   [N*m] desired torque at the OUTPUT of the actuator
                    state interfaces  `position` [rad] output angle q_o
                                      `velocity` [rad/s] output velocity w_o
                                      `effort`   [N*m] output torque (State.output_torque)
  joint `<j>_mode`  command interface `position` desired mode as a number: 1.0 = HIGH_SPEED,
                                                 2.0 = HIGH_FORCE (Command.MODE_*)
                    state interface   `position` mode in force (State.mode) as 1.0 / 2.0

The output torque is converted to the motor-side Command.torque by the driver:
output_effort_to_motor_torque(effort, R_k) = effort / R_k, with R_k the ratio of the mode in
force (the output torque is R_k * Command.torque in the mode the actuator is in; so the effort
stays the output torque across a shift, an automatic down-shift on contact included, which
latches HIGH_FORCE while the plugin keeps commanding HIGH_SPEED: ros2_control_io.py).

Commands: plugin -> driver, topic `joint_commands_topic` (default `/robot_joint_commands`)
-----------------------------------------------------------------------------------------------
What the plugin's write() sends, every controller_manager cycle whose summed
|state - command| over all command interfaces exceeds `trigger_joint_command_threshold`
(default 1e-5; -1 = every cycle; plugin 1.0.0 summed over position interfaces only, 1.1.0 over
position, velocity and effort):

  name     = every joint of its <ros2_control> block, in URDF order
  position = the position command of each joint that HAS a position command interface, in joint
             order (here: the `<j>_mode` joints)
  velocity = the same for velocity interfaces (here: none, so empty)
  effort   = the same for effort interfaces (here: the `<j>` joints)

so `position`/`effort` are NOT parallel to `name` (the "packed" layout). A standard JointState
with arrays parallel to `name` (a test tool, `ros2 topic pub`) is accepted too. For each array
JointCommandLayout.decode decides:

  len == 0                       -> that interface is not commanded (None for every actuator)
  len == len(name)               -> parallel: entry i belongs to name[i]; entries of joints that do
                                    not have that command interface are ignored (e.g. a position
                                    given for an effort joint). When every joint in `name` has the
                                    interface, packed and parallel are the same mapping, so this
                                    case also covers the plugin.
  len == count of joints in name -> packed (the plugin): the k-th entry belongs to the k-th joint
         having that interface        of `name` that has that interface
  anything else                  -> rejected (the reason gives the counts)

A message is rejected as a whole (JointCommandRejected, with a reason for people) for: a joint
name that is not one of ours, a duplicate name, an array length as above, a non-finite effort,
a mode position farther than MODE_TOLERANCE (0.25) from 1 and from 2 (NaN included). With
`nan_means_unset=True`, a NaN (not +-inf) effort or mode is taken as "not commanded" (None) instead:
ros2_control starts every command interface at NaN (Handle: `initial_value.empty() ?
quiet_NaN()`) and the plugin forwards it until a controller writes one, so with an unclaimed
interface the strict default rejects every message (the example URDF gives initial_value to the
command interfaces for that reason). The commanded joints may be a subset of ours (a URDF
listing only some actuators): the others get None.

States: driver -> plugin, topic `joint_states_topic` (default `/robot_joint_states`)
-----------------------------------------------------------------------------------------------
JointStateLayout: name = [<j0>, <j1>, ..., <j0>_mode, <j1>_mode, ...] (actuators, then their
mode joints, the order of the example URDF), arrays parallel to name (the plugin's read()
indexes position/velocity/effort with the index in `name`, so they must be parallel, or empty):

  position = output angle [rad] ...,         mode in force (1.0 / 2.0) ...
  velocity = output velocity [rad/s] ...,    NaN ...
  effort   = output torque [N*m] ...,        NaN ...

The plugin's read() copies only finite values (`std::isfinite`) and only for names of its
joints (others are skipped), into `<name>/position|velocity|effort`. A finite value for an
interface the joint does not declare makes read() fail (set_state on a missing interface throws;
the plugin's test `topic_based_system_2dof_velocity_only_inconsistent_topic` expects ERROR): so
the mode joints, which have only a position state interface, get NaN velocity and effort, and
the actuator joints must declare position, velocity and effort. NaN is our "not available"
(State.msg): an output angle of NaN (before the first feedback) leaves the state interface at its
previous value, or at its URDF initial_value (NaN when none) before the first finite one.

QoS
---
The plugin publishes commands with rclcpp::QoS(1): reliable, volatile, keep-last 1. Subscribe
reliable (or best effort), volatile, keep-last; depth 1 is enough (the newest command counts).
The plugin reads states with rclcpp::SensorDataQoS(): best effort, volatile, keep-last 5. Publish
states RELIABLE, volatile, keep-last (e.g. 10): a reliable writer matches a best-effort reader
(it just sends it best effort, no retransmissions) and also matches reliable readers such as
`ros2 topic echo` or a bag recorder, which a best-effort writer would not. Publish once per
driver control cycle (the controller_manager reads the newest message each of its cycles).
"""
from __future__ import annotations

import math
from typing import Iterable, NamedTuple, Optional, Sequence

from .constants import MODE_HIGH_FORCE, MODE_HIGH_SPEED

__all__ = ['MODE_JOINT_SUFFIX', 'MODE_TOLERANCE', 'PLUGIN', 'DEFAULT_COMMANDS_TOPIC',
           'DEFAULT_STATES_TOPIC', 'JointCommand', 'JointCommandRejected', 'JointCommandLayout',
           'JointStateLayout', 'mode_from_position', 'position_from_mode',
           'output_effort_to_motor_torque', 'mode_joint_name', 'plugin_command_arrays']

PLUGIN = 'joint_state_topic_hardware_interface/JointStateTopicSystem'
# the driver's topics, relative to its namespace (in the root namespace they are the plugin's
# defaults /robot_joint_commands and /robot_joint_states)
DEFAULT_COMMANDS_TOPIC = 'robot_joint_commands'
DEFAULT_STATES_TOPIC = 'robot_joint_states'

MODE_JOINT_SUFFIX = '_mode'
# a mode position within this of MODE_HIGH_SPEED (1) or MODE_HIGH_FORCE (2) is that mode
MODE_TOLERANCE = 0.25

EFFORT = 'effort'
POSITION = 'position'
VELOCITY = 'velocity'

_NAN = math.nan
# how an array maps onto `name` (JointCommandLayout._layout)
_NOT_COMMANDED, _PARALLEL, _PACKED = 0, 1, 2
_MODE_POSITION = {MODE_HIGH_SPEED: float(MODE_HIGH_SPEED), MODE_HIGH_FORCE: float(MODE_HIGH_FORCE)}


def mode_joint_name(actuator: str) -> str:
    """The virtual joint carrying the mode of `actuator`: `<actuator>_mode`."""
    return actuator + MODE_JOINT_SUFFIX


def mode_from_position(value) -> Optional[int]:
    """A mode joint position -> MODE_HIGH_SPEED (1) or MODE_HIGH_FORCE (2), or None when it is
    not within MODE_TOLERANCE of either (NaN and +-inf included)."""
    v = float(value)
    if abs(v - MODE_HIGH_SPEED) <= MODE_TOLERANCE:
        return MODE_HIGH_SPEED
    if abs(v - MODE_HIGH_FORCE) <= MODE_TOLERANCE:
        return MODE_HIGH_FORCE
    return None


def position_from_mode(mode) -> float:
    """MODE_HIGH_SPEED -> 1.0, MODE_HIGH_FORCE -> 2.0, None (not available) -> NaN; any other
    value is a ValueError."""
    if mode is None:
        return _NAN
    try:
        return _MODE_POSITION[mode]
    except KeyError:
        raise ValueError(f'{mode!r} is not a mode (MODE_HIGH_SPEED {MODE_HIGH_SPEED}, '
                         f'MODE_HIGH_FORCE {MODE_HIGH_FORCE})') from None


def output_effort_to_motor_torque(effort: float, ratio: float) -> float:
    """Output torque [N*m] -> motor-side Command.torque [N*m]: effort / ratio.

    Command.torque is the motor-side torque of the motor active in Command.mode (M1 in HS, M2 in
    HF) and the output torque is R_k * Command.torque (seed torque routing), so `ratio` is R_k of
    the mode put in the same Command: R1 (23) for MODE_HIGH_SPEED, R2 (474) for MODE_HIGH_FORCE.
    NaN and +-inf pass through (the driver's command validation rejects them)."""
    return effort / ratio


class JointCommand(NamedTuple):
    """One actuator's part of a decoded command message: effort [N*m at the output] and mode
    (MODE_*), each None when the message did not command it."""
    effort: Optional[float]
    mode: Optional[int]


class JointCommandRejected(ValueError):
    """A command message that cannot be decoded; `reason` says why, for people."""

    def __init__(self, reason: str):
        super().__init__(reason)
        self.reason = reason


class JointCommandLayout:
    """Decodes the JointState commands of the topic-based hardware interface for `actuators`.

    Joint `<j>` has command interface `effort`, joint `<j>_mode` command interface `position`.
    `nan_means_unset`: take a NaN effort or mode as "not commanded" (None) instead of rejecting
    the message (see the module docstring)."""

    def __init__(self, actuators: Iterable[str], nan_means_unset: bool = False):
        self.actuators = _check_actuators(actuators)
        self.mode_joints = tuple(mode_joint_name(a) for a in self.actuators)
        # the joints in the order of the example URDF: actuators, then their mode joints
        self.joint_names = self.actuators + self.mode_joints
        self.nan_means_unset = bool(nan_means_unset)
        # name -> (actuator index, is the mode joint)
        self._index = {}
        for i, a in enumerate(self.actuators):
            self._index[a] = (i, False)
            self._index[self.mode_joints[i]] = (i, True)
        self._n = len(self.actuators)
        self._nothing = tuple(JointCommand(None, None) for _ in self.actuators)

    def command_interface(self, joint: str) -> str:
        """The command interface of one of our joints: 'effort' or 'position' (KeyError
        otherwise)."""
        return POSITION if self._index[joint][1] else EFFORT

    def plugin_joints(self) -> list:
        """[(joint, (command interfaces,)), ...] as the example URDF declares them: the input of
        plugin_command_arrays."""
        return [(j, (self.command_interface(j),)) for j in self.joint_names]

    def decode(self, names: Sequence[str], position: Sequence[float] = (),
               velocity: Sequence[float] = (), effort: Sequence[float] = ()) -> tuple:
        """A JointState command's fields -> a tuple of JointCommand(effort, mode) aligned with
        `actuators` (None = not carried by the message). Raises JointCommandRejected."""
        index = self._index
        n_names = len(names)
        n_mode = 0
        seen = set()
        for name in names:
            entry = index.get(name)
            if entry is None:
                raise JointCommandRejected(
                    f"joint {name!r} is not a DSDM joint (ours: {', '.join(self.joint_names)})")
            if name in seen:
                raise JointCommandRejected(f'joint {name!r} appears twice in name')
            seen.add(name)
            if entry[1]:
                n_mode += 1
        n_effort = n_names - n_mode
        eff_layout = _layout(EFFORT, len(effort), n_names, n_effort)
        pos_layout = _layout(POSITION, len(position), n_names, n_mode)
        _layout(VELOCITY, len(velocity), n_names, 0)   # nothing of ours takes a velocity
        if eff_layout == _NOT_COMMANDED and pos_layout == _NOT_COMMANDED:
            return self._nothing

        efforts = [None] * self._n
        modes = [None] * self._n
        k_eff = k_pos = 0
        nan_unset = self.nan_means_unset
        for i, name in enumerate(names):
            a, is_mode = index[name]
            if is_mode:
                if pos_layout == _NOT_COMMANDED:
                    continue
                v = float(position[k_pos if pos_layout == _PACKED else i])
                k_pos += 1
                mode = mode_from_position(v)
                if mode is None:
                    if nan_unset and v != v:
                        continue
                    raise JointCommandRejected(
                        f'joint {name!r}: position {v!r} is not a mode ({MODE_HIGH_SPEED}.0 = '
                        f'HIGH_SPEED, {MODE_HIGH_FORCE}.0 = HIGH_FORCE, +-{MODE_TOLERANCE})')
                modes[a] = mode
            else:
                if eff_layout == _NOT_COMMANDED:
                    continue
                v = float(effort[k_eff if eff_layout == _PACKED else i])
                k_eff += 1
                if not math.isfinite(v):
                    if nan_unset and v != v:
                        continue
                    raise JointCommandRejected(
                        f'joint {name!r}: effort {v!r} is not finite')
                efforts[a] = v
        return tuple(JointCommand(efforts[a], modes[a]) for a in range(self._n))

    def try_decode(self, names, position=(), velocity=(), effort=()):
        """(decode(...), None), or (None, reason) for a rejected message."""
        try:
            return self.decode(names, position, velocity, effort), None
        except JointCommandRejected as e:
            return None, e.reason


def _layout(field: str, length: int, n_names: int, n_with: int) -> int:
    """How an array of `length` entries maps onto a `name` of n_names joints, n_with of which
    have the command interface `field`. Parallel wins when both fit: that happens only when
    n_with == n_names, where packed and parallel are the same mapping."""
    if length == 0:
        return _NOT_COMMANDED
    if length == n_names:
        return _PARALLEL
    if length == n_with:
        return _PACKED
    packed = (f' or {n_with} (packed, as the topic-based hardware interface sends)'
              if n_with else '')
    raise JointCommandRejected(
        f'{field} has {length} entries; name has {n_names} joints, {n_with} of them with the '
        f"command interface '{field}': expected 0, {n_names} (parallel to name){packed}")


class JointStateLayout:
    """The JointState the driver publishes for the plugin's read(), for `actuators`.

    `names`: [<j0>, ..., <jN-1>, <j0>_mode, ..., <jN-1>_mode]. Set msg.name = list(names) once,
    size msg.position/velocity/effort once (new_arrays()), then fill() them in place each cycle
    (rclpy keeps sequence<double> fields as array.array('d'), item writes are cheap).
    `mode_unused`: what the mode joints get in velocity and effort. NaN (default) is skipped by
    the plugin; a finite value needs velocity and effort state interfaces on the mode joints."""

    def __init__(self, actuators: Iterable[str], mode_unused: float = _NAN):
        self.actuators = _check_actuators(actuators)
        self.mode_joints = tuple(mode_joint_name(a) for a in self.actuators)
        self.names = self.actuators + self.mode_joints
        self.size = len(self.names)
        self.mode_unused = float(mode_unused)
        self._n = len(self.actuators)

    def new_arrays(self) -> tuple:
        """Three lists of `size` NaN: position, velocity, effort."""
        return [_NAN] * self.size, [_NAN] * self.size, [_NAN] * self.size

    def fill(self, position, velocity, effort, per_actuator_values) -> None:
        """Write one cycle into the preallocated `position`, `velocity`, `effort` (lists,
        array.array('d') or numpy arrays of `size`). per_actuator_values[i] = (output_position
        [rad], output_velocity [rad/s], output_torque [N*m], mode in force (MODE_* or None)) of
        actuators[i]. NaN stays NaN; a mode that is None or not a MODE_* gives NaN."""
        n = self._n
        unused = self.mode_unused
        get_mode = _MODE_POSITION.get
        for i in range(n):
            q, w, tau, mode = per_actuator_values[i]
            position[i] = q
            velocity[i] = w
            effort[i] = tau
            j = n + i
            position[j] = get_mode(mode, _NAN)
            velocity[j] = unused
            effort[j] = unused


def plugin_command_arrays(joints, commands) -> tuple:
    """A replica of JointStateTopicSystem::write()'s message, for tests and tools.

    joints: [(joint name, command interface names), ...] in URDF order (e.g.
    JointCommandLayout.plugin_joints()); commands: {'<joint>/<interface>': value}. Returns
    (name, position, velocity, effort) as write() fills them: every joint in name, each value
    pushed to the array of its interface in joint order; other interfaces are skipped."""
    name, position, velocity, effort = [], [], [], []
    arrays = {POSITION: position, VELOCITY: velocity, EFFORT: effort}
    for joint, interfaces in joints:
        name.append(joint)
        for itf in interfaces:
            target = arrays.get(itf)
            if target is not None:
                target.append(float(commands[f'{joint}/{itf}']))
    return name, position, velocity, effort


def _check_actuators(actuators) -> tuple:
    names = tuple(actuators)
    if not names:
        raise ValueError('actuators: at least one actuator name is needed')
    for a in names:
        if not isinstance(a, str) or not a:
            raise ValueError(f'actuators: {a!r} is not a joint name')
    every = names + tuple(mode_joint_name(a) for a in names)
    if len(set(every)) != len(every):
        dup = sorted({n for n in every if every.count(n) > 1})
        raise ValueError(f'actuators: joint names collide: {", ".join(dup)} (the mode joint of '
                         f'<j> is <j>{MODE_JOINT_SUFFIX})')
    return names
