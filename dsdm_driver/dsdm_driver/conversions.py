"""The one place where the driver turns ROS messages into plain values and back.

The controller (controller.py) and the detector (contact.py) only see floats, ints and bools;
driver_node.py only moves messages. Every field mapping between them lives here, so a change in a
message is a change in this file only.

On the 1 kHz path (ActuatorFeedback in, ActuatorEffort and State out) the messages are CDR bytes
packed and unpacked with `struct` (XCDR1, little endian, the layout of dsdm_msgs/msg/*.msg with
an empty frame_id): filling a generated rclpy message and converting it to C costs tens of
microseconds per message in Python, struct about one, and `Publisher.publish(bytes)` and raw
subscriptions move the bytes as they are. test_driver_node checks every packer against
rclpy.serialization. (dsdm_sim_node has its own module for the sim's side of the same topics.)
"""
from __future__ import annotations

import math
import struct

from diagnostic_msgs.msg import DiagnosticStatus, KeyValue

from .controller import PHASE_NAMES, PHASE_FAULT, ControllerOutput, ShiftController

NS_PER_S = 1_000_000_000

__all__ = ['stamp_to_ns', 'stamp_to_seconds', 'set_stamp_ns', 'unpack_feedback',
           'feedback_to_controller', 'command_to_controller', 'pack_effort',
           'pack_failsafe_effort', 'pack_state', 'fill_joint_state', 'diagnostic_status']

_ENCAP_LE = b'\x00\x01\x00\x00'
# header = stamp (int32 sec, uint32 nanosec) + frame_id '' (uint32 length 1, NUL); the pads
# align each field to its size relative to the payload (after the 4-byte encapsulation)
_EFFORT = struct.Struct('<4siII1s3xQ2d2?')
_STATE = struct.Struct('<4siII1s3xQ3B3?2x9d?7x2d4I?7x2dII')
_FEEDBACK_BODY = struct.Struct('<Q4d3?')
_FB_HEAD = struct.Struct('<iII')


def stamp_to_ns(stamp) -> int:
    """builtin_interfaces/Time -> integer nanoseconds."""
    return stamp.sec * NS_PER_S + stamp.nanosec


def stamp_to_seconds(stamp) -> float:
    return stamp.sec + stamp.nanosec * 1e-9


def set_stamp_ns(stamp, ns: int) -> None:
    """Write integer nanoseconds into a builtin_interfaces/Time in place."""
    sec, nsec = divmod(int(ns), NS_PER_S)
    stamp.sec = sec
    stamp.nanosec = nsec


def unpack_feedback(data: bytes):
    """Serialized dsdm_msgs/ActuatorFeedback -> (stamp_ns, sequence, m1_position, m1_velocity,
    m2_position, m2_velocity, brake_engaged, brake_sensed, drive_enabled), whatever its
    frame_id; None if it is not little-endian CDR or is too short."""
    if len(data) < 16 or data[:2] != b'\x00\x01':
        return None
    sec, nsec, n = _FB_HEAD.unpack_from(data, 4)
    start = 4 + ((12 + n + 7) & ~7)          # the uint64 after the string, 8-aligned
    if len(data) < start + _FEEDBACK_BODY.size:
        return None
    return (sec * NS_PER_S + nsec,) + _FEEDBACK_BODY.unpack_from(data, start)


def feedback_to_controller(ctrl: ShiftController, t: float, fb) -> int:
    """unpack_feedback() values -> ShiftController.set_feedback at controller time t."""
    return ctrl.set_feedback(t, fb[2], fb[3], fb[4], fb[5], fb[6], fb[7], fb[8], fb[1])


def command_to_controller(ctrl: ShiftController, t_now: float, t_effect: float, msg) -> int:
    """dsdm_msgs/Command -> ShiftController.submit_command; t_effect = its stamp on the
    controller clock (NaN: apply now)."""
    return ctrl.submit_command(t_now, t_effect, msg.torque, msg.mode, msg.expected_impulse)


def pack_effort(out: ControllerOutput, stamp_ns: int) -> bytes:
    """ControllerOutput -> serialized dsdm_msgs/ActuatorEffort."""
    sec, nsec = divmod(stamp_ns, NS_PER_S)
    return _EFFORT.pack(_ENCAP_LE, sec, nsec, 1, b'\x00', out.sequence, out.m1_torque,
                        out.m2_torque, out.brake_engage, out.enable)


def pack_failsafe_effort(sequence: int, stamp_ns: int) -> bytes:
    """The fail-safe effort: zero torque, drive disabled, brake engaged."""
    sec, nsec = divmod(stamp_ns, NS_PER_S)
    return _EFFORT.pack(_ENCAP_LE, sec, nsec, 1, b'\x00', sequence, 0.0, 0.0, True, False)


_fault_cache = ['', b'\x00']


def pack_state(out: ControllerOutput, stamp_ns: int, cycle_period: float, compute_time: float,
               overruns: int) -> bytes:
    """ControllerOutput (+ the loop's self-measurement) -> serialized dsdm_msgs/State."""
    sec, nsec = divmod(stamp_ns, NS_PER_S)
    fault = out.fault
    if fault is not _fault_cache[0]:
        _fault_cache[0] = fault
        _fault_cache[1] = fault.encode('utf-8', 'replace') + b'\x00'
    fb = _fault_cache[1]
    return _STATE.pack(
        _ENCAP_LE, sec, nsec, 1, b'\x00', out.sequence,
        out.mode, out.mode_commanded, out.phase, out.enable, out.brake_engaged,
        out.brake_engage,
        out.output_position, out.output_velocity, out.m1_velocity, out.m2_velocity,
        out.m1_velocity_target, out.m1_torque, out.m2_torque, out.output_torque,
        out.torque_commanded, out.contact_detected,
        out.last_shift_duration, out.last_sync_duration,
        out.shift_count, out.rejected_commands, out.clamped_commands, out.rejected_feedback,
        out.command_stale, cycle_period, compute_time, overruns, len(fb)) + fb


def fill_joint_state(msg, out: ControllerOutput, stamp_ns: int) -> None:
    """ControllerOutput -> sensor_msgs/JointState of the output joint (name set once)."""
    set_stamp_ns(msg.header.stamp, stamp_ns)
    q = out.output_position
    msg.position = [q if q == q else 0.0]
    w = out.output_velocity
    msg.velocity = [w if w == w else 0.0]
    msg.effort = [out.output_torque]


def _fmt(v) -> str:
    if isinstance(v, bool):
        return 'true' if v else 'false'
    if isinstance(v, float):
        return 'nan' if math.isnan(v) else f'{v:.6g}'
    return str(v)


def diagnostic_status(name: str, hardware_id: str, values: dict) -> DiagnosticStatus:
    """The 1 Hz diagnostics (a plain dict of figures) -> diagnostic_msgs/DiagnosticStatus.

    Level: ERROR in a fault or when the control loop does not run, WARN when commands are stale,
    inputs were rejected in the last second or periods were missed, else OK."""
    phase = values.get('phase', 0)
    problems = []
    level = DiagnosticStatus.OK
    if phase == PHASE_FAULT:
        level = DiagnosticStatus.ERROR
        problems.append(f"fault: {values.get('fault', '')}")
    elif not values.get('loop_running', False):
        level = DiagnosticStatus.ERROR
        problems.append('control loop not running')
    for key, text in (('new_rejected_commands', 'rejected commands'),
                      ('new_rejected_feedback', 'rejected feedback'),
                      ('new_overruns', 'missed periods'),
                      ('new_sync_timeouts', 'sync timeouts')):
        if values.get(key, 0):
            problems.append(f'{values[key]} {text} in the last window')
            if level == DiagnosticStatus.OK:
                level = DiagnosticStatus.WARN
    if values.get('command_stale') and values.get('enabled'):
        problems.append('no valid command (tau_d = 0)')
        if level == DiagnosticStatus.OK:
            level = DiagnosticStatus.WARN
    st = DiagnosticStatus()
    st.level = level
    st.name = name
    st.hardware_id = hardware_id
    st.message = (PHASE_NAMES.get(phase, str(phase)) + (': ' + '; '.join(problems)
                                                         if problems else ''))
    st.values = [KeyValue(key=k, value=_fmt(v)) for k, v in values.items()]
    return st
