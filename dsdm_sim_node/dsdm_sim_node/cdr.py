"""CDR (XCDR1, little endian) of the fixed-layout messages on the 1 kHz path, with `struct`.

Filling a generated rclpy message field by field and converting it to C costs tens of
microseconds per message in Python; `struct.pack` of the same bytes costs about one, and
`Publisher.publish(bytes)` / raw subscriptions send and take them as they are. The layouts follow
the .msg files of dsdm_msgs (header with an empty frame_id); test_sim_node checks every packer
against `rclpy.serialization` both ways. Padding bytes are zero, so equal values give equal bytes.
"""
from __future__ import annotations

import math
import struct

_ENCAP_LE = b'\x00\x01\x00\x00'

# header(stamp.sec int32, stamp.nanosec uint32, frame_id = '' (uint32 1, NUL)), then the fields
FEEDBACK = struct.Struct('<4siII1s3xQ4d3?5x2d')
TRUTH = struct.Struct('<4siII1s3xQ6d4?4x6d?3x4I4xd')
EFFORT = struct.Struct('<4siII1s3xQ2d2?')
CLOCK = struct.Struct('<4siI')

_NAN = math.nan
_EFFORT_BODY = struct.Struct('<Q2d2?')


def stamp(t: float):
    """(sec, nanosec) of a time [s] >= 0, rounded to the nanosecond."""
    ns = int(round(t * 1e9))
    return ns // 1_000_000_000, ns % 1_000_000_000


def pack_feedback(sec, nsec, seq, m1_pos, m1_vel, m2_pos, m2_vel, brake_engaged, brake_sensed,
                  drive_enabled, m1_current=_NAN, m2_current=_NAN) -> bytes:
    return FEEDBACK.pack(_ENCAP_LE, sec, nsec, 1, b'\x00', seq, m1_pos, m1_vel, m2_pos, m2_vel,
                         brake_engaged, brake_sensed, drive_enabled, m1_current, m2_current)


def pack_truth(sec, nsec, seq, q_o, w_o, w1, w2, t1, t2, brake_requested, brake_engaged,
               brake_slipping, contact, contact_torque, obj_pos, obj_vel, t_contact, t_lock,
               t_release, watchdog_tripped, watchdog_trips, bad, saturated, late, energy) -> bytes:
    return TRUTH.pack(_ENCAP_LE, sec, nsec, 1, b'\x00', seq, q_o, w_o, w1, w2, t1, t2,
                      brake_requested, brake_engaged, brake_slipping, contact, contact_torque,
                      obj_pos, obj_vel, t_contact, t_lock, t_release, watchdog_tripped,
                      watchdog_trips, bad, saturated, late, energy)


def pack_effort(sec, nsec, seq, m1_torque, m2_torque, brake_engage, enable) -> bytes:
    return EFFORT.pack(_ENCAP_LE, sec, nsec, 1, b'\x00', seq, m1_torque, m2_torque,
                       brake_engage, enable)


def pack_clock(sec, nsec) -> bytes:
    return CLOCK.pack(_ENCAP_LE, sec, nsec)


def unpack_effort(data: bytes):
    """(sequence, m1_torque, m2_torque, brake_engage, enable) of a serialized ActuatorEffort,
    whatever its frame_id; None if it is not little-endian CDR or too short."""
    if data[:2] != b'\x00\x01' or len(data) < 16:
        return None
    n = int.from_bytes(data[12:16], 'little')        # frame_id length incl. NUL
    off = 12 + n                                     # payload offset after the string
    off = (off + 7) & ~7                             # uint64 alignment (payload-relative)
    start = 4 + off
    if len(data) < start + _EFFORT_BODY.size:
        return None
    return _EFFORT_BODY.unpack_from(data, start)


_FEEDBACK_BODY = struct.Struct('<Q4d3?5x2d')


def unpack_feedback(data: bytes):
    """(sec, nanosec, sequence, m1_pos, m1_vel, m2_pos, m2_vel, brake_engaged, brake_sensed,
    drive_enabled, m1_current, m2_current) of a serialized ActuatorFeedback, or None."""
    if data[:2] != b'\x00\x01' or len(data) < 16:
        return None
    sec, nsec, n = struct.unpack_from('<iII', data, 4)
    off = (12 + n + 7) & ~7
    start = 4 + off
    if len(data) < start + _FEEDBACK_BODY.size:
        return None
    return (sec, nsec) + _FEEDBACK_BODY.unpack_from(data, start)
