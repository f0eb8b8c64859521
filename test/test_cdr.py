"""The one CDR codec of the 1 kHz messages (dsdm_driver/cdr.py) against rclpy.serialization,
both ways, for every message it serves; the driver's and the sim's packers built on it.
(No graph, no processes: rclpy is imported only for its serializer, the reference.)"""
import math
import random

import pytest
from rclpy.serialization import deserialize_message, serialize_message

from dsdm_driver import cdr
from dsdm_driver import controller as C
from dsdm_driver import conversions as cv
from dsdm_msgs.msg import ActuatorEffort, ActuatorFeedback, Command, SimTruth, State
from dsdm_sim_node.sim_core import SimCore
from dsdm_sim_node.sim_params import load_defaults
from rosgraph_msgs.msg import Clock

PP, DP, SP = load_defaults()
TYPES = (ActuatorFeedback, ActuatorEffort, State, SimTruth, Command, Clock)


def _random_value(rng, typ):
    if typ == 'boolean':
        return rng.random() < 0.5
    if typ.startswith('uint'):
        return rng.randrange(0, 2 ** int(typ[4:] or 8))
    if typ.startswith('int'):
        bits = int(typ[3:])
        return rng.randrange(-2 ** (bits - 1), 2 ** (bits - 1))
    return rng.choice([rng.uniform(-1e3, 1e3), 0.0, -0.0, math.nan, math.inf, 1e-300])


def _same(a, b):
    return a == b or (isinstance(a, float) and a != a and b != b)


@pytest.mark.parametrize('msg_type', TYPES, ids=lambda t: t.__name__)
def test_codec_round_trips_with_rclpy_serialization(msg_type):
    codec = cdr.Codec(msg_type)
    types = msg_type.get_fields_and_field_types()
    rng = random.Random(hash(msg_type.__name__) & 0xffff)
    for i in range(200):
        values = tuple(_random_value(rng, types[f]) for f in codec.fields)
        stamp = rng.randrange(0, (2 ** 31 - 1) * 10 ** 9)
        text = rng.choice(['', 'x', 'feedback gap é', 'y' * 37]) if codec.text_field else None
        # ours -> rclpy
        m = deserialize_message(codec.pack(stamp, values, text), msg_type)
        for f, v in zip(codec.fields, values):
            assert _same(getattr(m, f), v), (f, getattr(m, f), v)
        if codec.text_field:
            assert getattr(m, codec.text_field) == text
        t = m.header.stamp if codec.header == 'header' else m.clock
        assert cv.stamp_to_ns(t) == stamp
        # rclpy -> ours, whatever the frame_id (it shifts the alignment of what follows)
        if codec.header == 'header':
            m.header.frame_id = 'f' * (i % 11)
        got = codec.unpack(serialize_message(m))
        assert got is not None and got[0] == stamp
        assert all(_same(a, b) for a, b in zip(got[1], values)), (got, values)
        if codec.text_field:
            assert got[2] == text


def test_codec_refuses_what_it_cannot_read_or_lay_out():
    codec = cdr.FEEDBACK
    assert codec.unpack(b'\x00\x01\x00\x00') is None                 # too short
    assert codec.unpack(b'\x01\x00' + bytes(80)) is None             # big endian
    good = codec.pack(0, codec.ordered(sequence=1, m1_position=0.0, m1_velocity=0.0,
                                       m2_position=0.0, m2_velocity=0.0, brake_engaged=True,
                                       brake_sensed=True, drive_enabled=True,
                                       effort_sequence=-1, m1_current=0.0, m2_current=0.0))
    assert codec.unpack(good[:-1]) is None                          # cut short
    from sensor_msgs.msg import JointState
    with pytest.raises(TypeError, match='JointState.name'):
        cdr.Codec(JointState)                                       # arrays: not laid out
    with pytest.raises(TypeError, match='missing'):
        codec.ordered(sequence=1)


def test_driver_packers_take_their_fields_by_name():
    rng = random.Random(3)
    c = C.ShiftController(PP, DP)
    loop = cv.LoopFigures()
    src = cv.StateSource(c, loop)
    for i in range(50):
        c.set_feedback(i * 1e-3, rng.uniform(-9, 9), rng.uniform(-500, 500), rng.uniform(-9, 9),
                       rng.uniform(-500, 500), rng.random() < 0.5, True, True, i)
        c.submit_command(i * 1e-3, math.nan, rng.uniform(-0.03, 0.03), rng.choice([1, 2]))
        o = c.step(i * 1e-3, rng.random() < 0.9)
        o.fault = rng.choice(['', 'x', 'feedback gap é', 'y' * 37])
        loop.cycle_period, loop.compute_time, loop.overruns = 1e-3, 2e-5, i
        stamp = rng.randrange(0, (2 ** 31 - 1) * 10 ** 9)
        m = deserialize_message(cv.pack_state(src, stamp), State)
        for f in cv.STATE.fields:
            want = getattr(o, f) if hasattr(o, f) else (
                getattr(c.counters, f) if f in c.counters.__slots__ else getattr(loop, f))
            assert _same(getattr(m, f), want), f
        assert m.fault == o.fault and cv.stamp_to_ns(m.header.stamp) == stamp
        e = deserialize_message(cv.pack_effort(o, stamp), ActuatorEffort)
        for f in cv.EFFORT.fields:
            assert getattr(e, f) == getattr(o, f), f
    e = deserialize_message(cv.pack_failsafe_effort(9, 10 ** 9), ActuatorEffort)
    assert (e.feedback_sequence, e.m1_torque, e.m2_torque, e.brake_requested,
            e.torque_enabled) == (9, 0.0, 0.0, True, False)


def test_driver_reads_commands_and_packs_joint_states_as_rclpy_does():
    """dsdm/command as the driver's raw subscription gets it (cv.unpack_command: the torque,
    mode and impulse it hands to submit_command, whatever the frame_id), and joint_states
    (cv.JointStatePacker: NaN position / velocity, not yet estimated, go out as 0)."""
    from sensor_msgs.msg import JointState
    rng = random.Random(5)
    for i in range(50):
        m = Command(torque=rng.uniform(-1, 1), mode=rng.choice([0, 1, 2, 7]),
                    expected_impulse=rng.choice([math.nan, rng.uniform(0, 3)]))
        m.header.stamp.sec, m.header.stamp.nanosec = rng.randrange(0, 2 ** 31), i
        m.header.frame_id = 'x' * (i % 9)
        stamp_ns, values = cv.unpack_command(serialize_message(m))
        assert stamp_ns == cv.stamp_to_ns(m.header.stamp)
        got = dict(zip(cv.COMMAND.fields, values))
        assert got['torque'] == m.torque and got['mode'] == m.mode
        assert _same(got['expected_impulse'], m.expected_impulse)
    assert cv.unpack_command(b'\x00\x01\x00\x00' + bytes(10)) is None     # cut short
    c = C.ShiftController(PP, DP)
    o = c.step(0.0, False)                        # no feedback yet: NaN estimates
    packer = cv.JointStatePacker('elbow')
    for k in range(2):
        js = deserialize_message(packer.pack(o, 5 * 10 ** 9 + k), JointState)
        assert js.name == ['elbow'] and cv.stamp_to_ns(js.header.stamp) == 5 * 10 ** 9 + k
        want_q = o.output_position if o.output_position == o.output_position else 0.0
        want_w = o.output_velocity if o.output_velocity == o.output_velocity else 0.0
        assert list(js.position) == [want_q] and list(js.velocity) == [want_w]
        assert list(js.effort) == [o.output_torque]
        c.set_feedback(1e-3, 0.2, 10.0, 0.1, -3.0, False, False, True, 1)
        o = c.step(1e-3, True)


def test_sim_packers_match_the_messages():
    core = SimCore(PP, SP)
    core.step((0, 0.01, 0.0, False, True))
    fb = deserialize_message(core.feedback(), ActuatorFeedback)
    a1, v1, a2, v2, brake = core.sample()
    assert (fb.sequence, fb.m1_position, fb.m1_velocity, fb.m2_position, fb.m2_velocity,
            fb.brake_engaged) == (core.seq, a1, v1, a2, v2, brake)
    assert math.isnan(fb.m1_current) and math.isnan(fb.m2_current)
    t = deserialize_message(core.truth(), SimTruth)
    for f, v in zip(cdr.TRUTH.fields, core.truth_values()):
        assert _same(getattr(t, f), v), f
    assert deserialize_message(core.clock(), Clock).clock.nanosec == 1_000_000


@pytest.mark.parametrize('names', [['dsdm_joint', 'dsdm_joint_mode'], ['a'],
                                   ['shoulder', 'elbow', 'wrist', 'shoulder_mode',
                                    'elbow_mode', 'wrist_mode']])
def test_joint_state_codec_reads_back_as_rclpy_does(names):
    """The ros2_control states (cdr.JointStateCodec) deserialise to the message rclpy would
    have written (byte equality does not hold: Fast DDS leaves its padding bytes unset)."""
    import math
    from rclpy.serialization import deserialize_message, serialize_message
    from sensor_msgs.msg import JointState
    from dsdm_driver.cdr import JointStateCodec
    n = len(names)
    pos = [0.25 * i - 1.0 for i in range(n)]
    vel = [math.nan] * n
    eff = [1.5 * i for i in range(n)]
    got = deserialize_message(JointStateCodec(names).pack(12 * 10 ** 9 + 345, pos, vel, eff),
                              JointState)
    want = JointState(name=names, position=pos, velocity=vel, effort=eff)
    want.header.stamp.sec, want.header.stamp.nanosec = 12, 345
    assert len(serialize_message(want)) == len(JointStateCodec(names).pack(0, pos, vel, eff))
    assert got.header.stamp == want.header.stamp and got.header.frame_id == ''
    assert list(got.name) == names
    assert list(got.position) == pos and list(got.effort) == eff
    assert all(math.isnan(v) for v in got.velocity) and len(got.velocity) == n
