"""The one CDR codec of the 1 kHz messages, its layouts derived from the generated message types.

On the 1 kHz path (ActuatorFeedback, ActuatorEffort, State, SimTruth, Clock, Command) messages
travel as CDR bytes: `Publisher.publish(bytes)` and raw subscriptions move them as they are, and one
`struct` call packs or unpacks a message. Filling a generated rclpy message field by field and
converting it to C costs far more per message (`make bench` measures both: "CDR codec").

A `Codec` is built from a generated message class at import: its fields and their types come
from `get_fields_and_field_types()` (the .msg file, through rosidl), so a changed message
changes the codec with it, and a type this codec cannot lay out fails at import, naming the
field. Supported: an optional leading std_msgs/Header (or a builtin_interfaces/Time), primitive
fields (bool, byte, char, [u]int8..64, float32, float64), and at most one string, as the last
field. Encoding: XCDR1 ("classic" CDR) little endian, the 4-byte encapsulation header 00 01 00
00, each primitive aligned to its size (at most 8) relative to the payload, as Fast DDS writes
it; padding bytes are zero, so equal values give equal bytes. Decoding accepts any frame_id (the
alignment of what follows depends on its length) and refuses big-endian or short data (None).
test_cdr.py checks every codec against rclpy.serialization both ways. No rclpy import here.
"""
from __future__ import annotations

import struct

__all__ = ['Codec', 'JointStateCodec', 'NS_PER_S', 'ENCAPSULATION_LE', 'FEEDBACK', 'EFFORT', 'STATE', 'TRUTH',
           'CLOCK', 'COMMAND']

NS_PER_S = 1_000_000_000
ENCAPSULATION_LE = b'\x00\x01\x00\x00'       # CDR_LE, options 0

# rosidl primitive type -> (struct code, alignment [bytes])
_PRIMITIVES = {
    'boolean': ('?', 1), 'octet': ('B', 1), 'byte': ('B', 1), 'char': ('B', 1),
    'uint8': ('B', 1), 'int8': ('b', 1), 'uint16': ('H', 2), 'int16': ('h', 2),
    'uint32': ('I', 4), 'int32': ('i', 4), 'uint64': ('Q', 8), 'int64': ('q', 8),
    'float': ('f', 4), 'float32': ('f', 4), 'double': ('d', 8), 'float64': ('d', 8),
}
_STAMP = struct.Struct('<iI')               # builtin_interfaces/Time: int32 sec, uint32 nanosec
_U32 = struct.Struct('<I')


def _layout(fields, start: int) -> tuple[str, int]:
    """struct format of `fields` [(code, align)] placed from payload offset `start`, and the
    offset after them."""
    fmt, off = [], start
    for code, align in fields:
        pad = (-off) % align
        if pad:
            fmt.append(f'{pad}x')
        fmt.append(code)
        off += pad + struct.calcsize(code)
    return ''.join(fmt), off


class Codec:
    """CDR of one message type (see the module doc).

    fields      names of the primitive fields, in order (the values of pack/unpack)
    text_field  name of the trailing string field, or None
    header      'header' (std_msgs/Header: stamp + frame_id), 'time' (a leading
                builtin_interfaces/Time, e.g. rosgraph_msgs/Clock) or None
    pack(stamp_ns, values, text='')  -> bytes (frame_id empty)
    unpack(data) -> (stamp_ns, values, text) or None (not little-endian CDR, or too short)
    ordered(**values) -> the values tuple, by field name
    """

    def __init__(self, msg_type):
        self.type_name = f'{msg_type.__module__.split(".")[0]}/{msg_type.__name__}'
        items = list(msg_type.get_fields_and_field_types().items())
        self.header = None
        if items and items[0][1] in ('std_msgs/Header', 'builtin_interfaces/Time'):
            self.header = 'header' if items[0][1] == 'std_msgs/Header' else 'time'
            items = items[1:]
        self.text_field = None
        if items and items[-1][1] == 'string':
            self.text_field = items[-1][0]
            items = items[:-1]
        prims = []
        for name, typ in items:
            if typ not in _PRIMITIVES:
                raise TypeError(f'{self.type_name}.{name}: type {typ} is not supported by the '
                                'CDR codec (primitives, a leading Header, a trailing string)')
            prims.append(_PRIMITIVES[typ])
        self.fields = tuple(name for name, _ in items)
        self._prims = tuple(prims)
        # the body's layout depends on where it starts modulo 8 (after a frame_id of any
        # length): built on first use for each of the 8 cases
        self._body = [None] * 8
        if self.header == 'header':
            self._fixed = 12 + 1                    # stamp, frame_id length, '' (its NUL)
            prefix = '<4siII1s'
        elif self.header == 'time':
            self._fixed = 8
            prefix = '<4siI'
        else:
            self._fixed = 0
            prefix = '<4s'
        fmt, self._end = _layout(self._prims, self._fixed)
        self._pack = struct.Struct(prefix + fmt)
        if self.text_field is not None:
            pad = (-self._end) % 4                 # the string's uint32 length is 4-aligned
            self._pack = struct.Struct(self._pack.format + (f'{pad}x' if pad else '') + 'I')
        self.size = self._pack.size                # bytes of pack() without the text

    def ordered(self, **values) -> tuple:
        """The values of pack() from keyword arguments (every field, by name)."""
        missing = set(self.fields) - set(values)
        extra = set(values) - set(self.fields)
        if missing or extra:
            raise TypeError(f'{self.type_name}: missing {sorted(missing)}, unknown {sorted(extra)}')
        return tuple(values[name] for name in self.fields)

    def _body_struct(self, start: int) -> struct.Struct:
        s = self._body[start % 8]
        if s is None:
            fmt, _ = _layout(self._prims, start % 8)
            s = self._body[start % 8] = struct.Struct('<' + fmt)
        return s

    def pack(self, stamp_ns: int, values, text: str | bytes | None = None) -> bytes:
        sec, nsec = divmod(stamp_ns, NS_PER_S)
        if self.header == 'header':
            head = (ENCAPSULATION_LE, sec, nsec, 1, b'\x00')
        elif self.header == 'time':
            head = (ENCAPSULATION_LE, sec, nsec)
        else:
            head = (ENCAPSULATION_LE,)
        if self.text_field is None:
            return self._pack.pack(*head, *values)
        raw = text.encode('utf-8', 'replace') if isinstance(text, str) else (text or b'')
        return self._pack.pack(*head, *values, len(raw) + 1) + raw + b'\x00'

    def unpack(self, data: bytes):
        if len(data) < 4 or data[:2] != b'\x00\x01':
            return None
        stamp_ns = 0
        if self.header is not None:
            if len(data) < 4 + 8:
                return None
            sec, nsec = _STAMP.unpack_from(data, 4)
            stamp_ns = sec * NS_PER_S + nsec
        start = 8 if self.header == 'time' else 0
        if self.header == 'header':
            if len(data) < 4 + 12:
                return None
            n = _U32.unpack_from(data, 12)[0]        # frame_id length incl. its NUL
            start = 12 + n
        body = self._body_struct(start)             # its leading pad aligns the first field
        if len(data) < 4 + start + body.size:
            return None
        values = body.unpack_from(data, 4 + start)
        if self.text_field is None:
            return stamp_ns, values, None
        end = start + body.size
        end += (-end) % 4
        if len(data) < 4 + end + 4:
            return None
        n = _U32.unpack_from(data, 4 + end)[0]
        raw = data[4 + end + 4:4 + end + 4 + max(n - 1, 0)]
        return stamp_ns, values, raw.decode('utf-8', 'replace')


# The codecs of the 1 kHz topics (importing the generated classes does not import rclpy).
def _codecs():
    from dsdm_msgs.msg import ActuatorEffort, ActuatorFeedback, Command, SimTruth, State
    from rosgraph_msgs.msg import Clock
    return (Codec(ActuatorFeedback), Codec(ActuatorEffort), Codec(State), Codec(SimTruth),
            Codec(Clock), Codec(Command))


FEEDBACK, EFFORT, STATE, TRUTH, CLOCK, COMMAND = _codecs()


class JointStateCodec:
    """sensor_msgs/JointState with fixed joint names (the driver's ros2_control states): the
    names and the empty frame_id packed once, then per message the stamp and three float64
    arrays of len(names) (NaN allowed) in one struct call. Same encoding as Codec (XCDR1 LE,
    each item aligned to its size relative to the payload); test_cdr.py checks it against
    rclpy.serialization."""

    def __init__(self, names):
        names = [n.encode() for n in names]
        n = len(names)
        body = bytearray(_U32.pack(1) + b'\x00')         # frame_id '': length 1, the NUL
        off = 8 + len(body)                              # payload offset after the stamp
        pad = (-off) % 4
        body += b'\x00' * pad + _U32.pack(n)
        off += pad + 4
        for raw in names:                                # sequence<string>
            pad = (-off) % 4
            body += b'\x00' * pad + _U32.pack(len(raw) + 1) + raw + b'\x00'
            off += pad + 4 + len(raw) + 1
        self._head = bytes(body)
        fmt = []
        for _ in range(3):                               # position, velocity, effort
            pad = (-off) % 4
            fmt.append(f'{pad}xI' if pad else 'I')
            off += pad + 4
            pad = (-off) % 8 if n else 0
            if pad:
                fmt.append(f'{pad}x')
            fmt.append(f'{n}d')
            off += pad + 8 * n
        self._stamp_head = struct.Struct('<iI')
        self._arrays = struct.Struct('<' + ''.join(fmt))
        self.n = n

    def pack(self, stamp_ns: int, position, velocity, effort) -> bytes:
        sec, nsec = divmod(stamp_ns, NS_PER_S)
        n = self.n
        return b''.join((ENCAPSULATION_LE, self._stamp_head.pack(sec, nsec), self._head,
                         self._arrays.pack(n, *position, n, *velocity, n, *effort)))
