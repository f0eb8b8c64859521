"""The one place where the driver turns ROS messages into plain values and back.

The controller (controller.py and its parts) only sees floats, ints and bools; driver_node.py
and control_loop.py only move messages. Every field mapping between them lives here, and it is
by name: the effort's fields are ControllerOutput attributes of the same names, and State's
fields come by name from the ControllerOutput, the Counters record or the loop's
self-measurement (`LoopFigures`) - checked at import, so a field added to State.msg without a
source fails at start-up, naming it. On the 1 kHz path the messages are CDR bytes (cdr.py).
"""
from __future__ import annotations

from operator import attrgetter

from .cdr import COMMAND, EFFORT, FEEDBACK, NS_PER_S, STATE, Codec, JointStateCodec
from .controller import ControllerOutput, ShiftController
from .counters import Counters

__all__ = ['COMMAND', 'EFFORT', 'FEEDBACK', 'STATE', 'LoopFigures', 'StateSource',
           'stamp_to_ns', 'stamp_to_seconds', 'set_stamp_ns', 'unpack_feedback',
           'feedback_to_controller', 'unpack_command', 'command_to_controller', 'pack_effort',
           'pack_failsafe_effort', 'pack_state', 'JointStatePacker', 'feedback_drive',
           'feedback_effort_sequence']

class LoopFigures:
    """The control loop's self-measurement of the cycle, as State carries it."""

    __slots__ = ('cycle_period', 'compute_time', 'overruns')

    def __init__(self):
        self.cycle_period = 0.0     # [s] since the previous cycle started
        self.compute_time = 0.0     # [s] computing and publishing this cycle
        self.overruns = 0           # missed periods (realtime pacing) since start


class StateSource:
    """What one State message is made of: the controller's output and counters, the loop's
    figures."""

    __slots__ = ('out', 'counters', 'loop')

    def __init__(self, ctrl: ShiftController, loop: LoopFigures):
        self.out, self.counters, self.loop = ctrl.out, ctrl.counters, loop


def _paths(codec: Codec, sources: dict) -> list[str]:
    """The dotted source path of every field of `codec` ({prefix: names it offers})."""
    out = []
    for name in codec.fields:
        src = next((prefix for prefix, names in sources.items() if name in names), None)
        if src is None:
            raise TypeError(f'{codec.type_name}.{name}: no ControllerOutput, Counters or loop '
                            'field of that name (conversions.py)')
        out.append(f'{src}.{name}' if src else name)
    return out


_EFFORT_VALUES = attrgetter(*_paths(EFFORT, {'': ControllerOutput.__slots__}))
_STATE_VALUES = attrgetter(*_paths(STATE, {'out': ControllerOutput.__slots__,
                                           'counters': Counters.__slots__,
                                           'loop': LoopFigures.__slots__}))
# the index of each feedback value the controller takes, by name
_FB = {name: i for i, name in enumerate(FEEDBACK.fields)}
_FB_SEQ, _FB_Q1, _FB_W1, _FB_Q2, _FB_W2, _FB_BRAKE, _FB_SENSED, _FB_DRIVE, _FB_EFFORT = (
    _FB[n] for n in ('sequence', 'm1_position', 'm1_velocity', 'm2_position', 'm2_velocity',
                     'brake_engaged', 'brake_sensed', 'drive_enabled', 'effort_sequence'))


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
    """Serialized ActuatorFeedback -> (stamp_ns, values in FEEDBACK.fields order), whatever its
    frame_id; None if it is not little-endian CDR or is too short."""
    got = FEEDBACK.unpack(data)
    return None if got is None else (got[0], got[1])


def feedback_effort_sequence(fb) -> int:
    """The sequence of the last effort the drive applied (-1: none yet)."""
    return fb[1][_FB_EFFORT]


def feedback_drive(fb):
    """(w1, w2, drive_enabled) of unpack_feedback() values."""
    v = fb[1]
    return v[_FB_W1], v[_FB_W2], v[_FB_DRIVE]


def feedback_to_controller(ctrl: ShiftController, t: float, fb) -> int:
    """unpack_feedback() values -> ShiftController.set_feedback at controller time t (the
    sample's stamp and effort_sequence go along for the brake timers)."""
    v = fb[1]
    return ctrl.set_feedback(t, v[_FB_Q1], v[_FB_W1], v[_FB_Q2], v[_FB_W2], v[_FB_BRAKE],
                             v[_FB_SENSED], v[_FB_DRIVE], v[_FB_SEQ], fb[0] * 1e-9,
                             v[_FB_EFFORT])


_CMD = {name: i for i, name in enumerate(COMMAND.fields)}
_CMD_TORQUE, _CMD_MODE, _CMD_IMPULSE = (_CMD[n] for n in ('torque', 'mode', 'expected_impulse'))


def unpack_command(data: bytes):
    """Serialized dsdm_msgs/Command -> (stamp_ns, values in COMMAND.fields order), whatever
    its frame_id; None if it is not little-endian CDR or is too short."""
    got = COMMAND.unpack(data)
    return None if got is None else (got[0], got[1])


def command_to_controller(ctrl: ShiftController, t_now: float, t_effect: float, cmd) -> int:
    """unpack_command() values -> ShiftController.submit_command; t_effect = its stamp on
    the controller clock (NaN: apply now)."""
    v = cmd[1]
    return ctrl.submit_command(t_now, t_effect, v[_CMD_TORQUE], v[_CMD_MODE], v[_CMD_IMPULSE])


def pack_effort(out: ControllerOutput, stamp_ns: int) -> bytes:
    """ControllerOutput -> serialized ActuatorEffort (its fields by name)."""
    return EFFORT.pack(stamp_ns, _EFFORT_VALUES(out))


def pack_failsafe_effort(sequence: int, stamp_ns: int) -> bytes:
    """The fail-safe effort: zero torque, torque disabled, brake requested."""
    return EFFORT.pack(stamp_ns, EFFORT.ordered(feedback_sequence=sequence, m1_torque=0.0,
                                                m2_torque=0.0, brake_requested=True,
                                                torque_enabled=False))


class _TextCache:
    """The fault text's bytes, encoded once per distinct text (not once per cycle)."""

    __slots__ = ('text', 'raw')

    def __init__(self):
        self.text, self.raw = '', b''

    def __call__(self, text: str) -> bytes:
        if text is not self.text:
            self.text, self.raw = text, text.encode('utf-8', 'replace')
        return self.raw


_fault_text = _TextCache()


def pack_state(src: StateSource, stamp_ns: int) -> bytes:
    """Serialized State of one cycle (its fields by name from `src`)."""
    return STATE.pack(stamp_ns, _STATE_VALUES(src), _fault_text(src.out.fault))


class JointStatePacker:
    """ControllerOutput -> serialized sensor_msgs/JointState of the output joint (its name
    packed once, cdr.JointStateCodec): position and velocity NaN (not yet estimated) go out
    as 0, the torque as it is."""

    __slots__ = ('_codec', '_pos', '_vel', '_eff')

    def __init__(self, joint_name: str):
        self._codec = JointStateCodec([joint_name])
        self._pos, self._vel, self._eff = [0.0], [0.0], [0.0]

    def pack(self, out: ControllerOutput, stamp_ns: int) -> bytes:
        q, w = out.output_position, out.output_velocity
        self._pos[0] = q if q == q else 0.0
        self._vel[0] = w if w == w else 0.0
        self._eff[0] = out.output_torque
        return self._codec.pack(stamp_ns, self._pos, self._vel, self._eff)
