"""The ros2_control topic-based hardware interface contract (dsdm_driver.joint_topic, issue 13).
Unit tier: no rclpy, no processes.

Commands are built the way joint_state_topic_hardware_interface's write() builds them
(plugin_command_arrays replicates it: every joint in `name`, each command value pushed to the
array of its interface in joint order), and also written out by hand, so the test does not only
check the replica against itself. The config/ros2_control files are checked against the module.
"""
from __future__ import annotations

import array
import math
import os
import xml.etree.ElementTree as ET

import numpy as np
import pytest
import yaml

from conftest import REPO
from dsdm_driver.constants import MODE_HIGH_FORCE, MODE_HIGH_SPEED
from dsdm_driver.joint_topic import (DEFAULT_COMMANDS_TOPIC, DEFAULT_STATES_TOPIC, MODE_TOLERANCE,
                                     PLUGIN, JointCommand, JointCommandLayout,
                                     JointCommandRejected, JointStateLayout, mode_from_position,
                                     output_effort_to_motor_torque, plugin_command_arrays,
                                     position_from_mode)

ACT = ('shoulder', 'elbow', 'wrist')
HS, HF = float(MODE_HIGH_SPEED), float(MODE_HIGH_FORCE)
RC_DIR = os.path.join(REPO, 'config', 'ros2_control')


def layout(**kw):
    return JointCommandLayout(ACT, **kw)


def rejected(L, *fields) -> str:
    with pytest.raises(JointCommandRejected) as e:
        L.decode(*fields)
    assert e.value.reason == str(e.value)
    return e.value.reason


# ---- commands: the plugin's packed layout ----

def test_packed_layout_of_three_actuators_as_the_plugin_sends_it():
    L = layout()
    cmd = {'shoulder/effort': 1.5, 'elbow/effort': -0.25, 'wrist/effort': 0.0,
           'shoulder_mode/position': HS, 'elbow_mode/position': HF,
           'wrist_mode/position': HS}
    name, position, velocity, effort = plugin_command_arrays(L.plugin_joints(), cmd)
    # what write() puts in the message for the URDF of config/ros2_control (by hand)
    assert name == ['shoulder', 'elbow', 'wrist', 'shoulder_mode', 'elbow_mode', 'wrist_mode']
    assert position == [1.0, 2.0, 1.0] and effort == [1.5, -0.25, 0.0] and velocity == []
    got = L.decode(name, position, velocity, effort)
    assert got == (JointCommand(1.5, MODE_HIGH_SPEED), JointCommand(-0.25, MODE_HIGH_FORCE),
                   JointCommand(0.0, MODE_HIGH_SPEED))
    assert isinstance(got, tuple) and got[1].effort == -0.25 and got[1].mode == MODE_HIGH_FORCE


def test_packed_layout_follows_the_order_of_name_whatever_it_is():
    # a URDF that interleaves the joints: the k-th effort belongs to the k-th effort joint
    joints = [('wrist_mode', ('position',)), ('elbow', ('effort',)), ('shoulder', ('effort',)),
              ('elbow_mode', ('position',)), ('wrist', ('effort',)),
              ('shoulder_mode', ('position',))]
    cmd = {'shoulder/effort': 3.0, 'elbow/effort': 2.0, 'wrist/effort': 1.0,
           'shoulder_mode/position': HF, 'elbow_mode/position': HS, 'wrist_mode/position': HS}
    name, position, velocity, effort = plugin_command_arrays(joints, cmd)
    assert effort == [2.0, 3.0, 1.0] and position == [HS, HS, HF]
    assert layout().decode(name, position, velocity, effort) == (
        (3.0, MODE_HIGH_FORCE), (2.0, MODE_HIGH_SPEED), (1.0, MODE_HIGH_SPEED))


def test_a_robot_listing_a_subset_of_our_joints_leaves_the_others_none():
    # the plugin lists only its own joints: a URDF with two of our three actuators
    joints = [('shoulder', ('effort',)), ('wrist', ('effort',)),
              ('shoulder_mode', ('position',)), ('wrist_mode', ('position',))]
    cmd = {'shoulder/effort': 0.5, 'wrist/effort': -0.5, 'shoulder_mode/position': HF,
           'wrist_mode/position': HS}
    name, position, velocity, effort = plugin_command_arrays(joints, cmd)
    assert layout().decode(name, position, velocity, effort) == (
        (0.5, MODE_HIGH_FORCE), (None, None), (-0.5, MODE_HIGH_SPEED))
    # only the mode joint of one actuator, only the effort of another
    assert layout().decode(['elbow', 'wrist_mode'], [HF], [], [4.0]) == (
        (None, None), (4.0, None), (None, MODE_HIGH_FORCE))


def test_a_message_with_only_efforts_or_only_modes():
    L = layout()
    # the effort joints alone (a URDF without mode joints): len(effort) == len(name) == count
    assert L.decode(list(ACT), [], [], [1.0, 2.0, 3.0]) == ((1.0, None), (2.0, None), (3.0, None))
    # every joint named, the position array empty: nothing commands a mode
    name = list(L.joint_names)
    assert L.decode(name, [], [], [1.0, 2.0, 3.0]) == ((1.0, None), (2.0, None), (3.0, None))
    assert L.decode(name, [HS, HF, HF], [], []) == (
        (None, MODE_HIGH_SPEED), (None, MODE_HIGH_FORCE), (None, MODE_HIGH_FORCE))
    assert L.decode(['shoulder_mode', 'elbow_mode', 'wrist_mode'], [HF, HS, HF]) == (
        (None, MODE_HIGH_FORCE), (None, MODE_HIGH_SPEED), (None, MODE_HIGH_FORCE))
    assert L.decode([], [], [], []) == ((None, None),) * 3
    assert L.decode(name) == ((None, None),) * 3


# ---- commands: a standard JointState, arrays parallel to name ----

def test_parallel_layout_ignores_the_entries_of_joints_without_that_interface():
    L = layout()
    name = ['shoulder', 'shoulder_mode', 'elbow', 'elbow_mode', 'wrist', 'wrist_mode']
    # position entries of effort joints and effort entries of mode joints are not ours: 99.0
    position = [99.0, HF, 99.0, HS, 99.0, HF]
    effort = [0.1, 99.0, 0.2, 99.0, 0.3, 99.0]
    velocity = [7.0] * 6                       # nothing of ours takes a velocity: ignored
    assert L.decode(name, position, velocity, effort) == (
        (0.1, MODE_HIGH_FORCE), (0.2, MODE_HIGH_SPEED), (0.3, MODE_HIGH_FORCE))
    # NaN in an ignored slot is not looked at
    position[0] = effort[1] = math.nan
    assert L.decode(name, position, [], effort)[0] == (0.1, MODE_HIGH_FORCE)


def test_parallel_and_packed_are_told_apart_by_the_counts():
    L = layout()
    name = ['shoulder', 'shoulder_mode']
    # effort: 2 entries = len(name) -> parallel (entry 1 belongs to shoulder_mode: ignored)
    assert L.decode(name, [HS, HS], [], [5.0, 6.0])[0] == (5.0, MODE_HIGH_SPEED)
    # effort: 1 entry = joints with an effort interface -> packed
    assert L.decode(name, [HS], [], [5.0])[0] == (5.0, MODE_HIGH_SPEED)
    # mixed: packed position, parallel effort
    assert L.decode(name, [HF], [], [5.0, -1.0])[0] == (5.0, MODE_HIGH_FORCE)


def test_inputs_may_be_numpy_or_array_array():
    L = layout()
    name = list(L.joint_names)
    got = L.decode(name, np.array([HS, HF, HS]), array.array('d'),
                   array.array('d', [0.5, 0.25, 0.125]))
    assert got == ((0.5, MODE_HIGH_SPEED), (0.25, MODE_HIGH_FORCE), (0.125, MODE_HIGH_SPEED))
    assert all(type(c.effort) is float for c in got)


# ---- commands: rejections ----

def test_an_unknown_joint_is_rejected_with_its_name():
    reason = rejected(layout(), ['shoulder', 'gripper_finger'], [], [], [1.0, 2.0])
    assert "'gripper_finger'" in reason and 'not a DSDM joint' in reason
    assert 'shoulder_mode' in reason                  # it lists ours


def test_a_duplicate_joint_is_rejected():
    reason = rejected(layout(), ['elbow', 'elbow'], [], [], [1.0, 2.0])
    assert "'elbow'" in reason and 'twice' in reason


@pytest.mark.parametrize('n', [1, 2, 4, 5, 7])
def test_an_array_that_fits_neither_layout_is_rejected(n):
    L = layout()
    name = list(L.joint_names)                 # 6 joints, 3 with an effort interface
    reason = rejected(L, name, [], [], [0.0] * n)
    assert reason.startswith(f'effort has {n} entries') and '0, 6' in reason and '3' in reason
    reason = rejected(L, name, [HS] * n, [], [])
    assert reason.startswith(f'position has {n} entries')
    # velocity: no joint of ours has it, only 0 or len(name) entries are understood
    assert rejected(L, name, [], [0.0] * n, []).startswith(f'velocity has {n} entries')


@pytest.mark.parametrize('bad', [math.nan, math.inf, -math.inf])
def test_a_non_finite_effort_is_rejected(bad):
    L = layout()
    reason = rejected(L, list(L.joint_names), [HS, HS, HS], [], [1.0, bad, 0.0])
    assert "'elbow'" in reason and 'not finite' in reason
    assert rejected(L, ['elbow'], [], [], np.array([bad])).startswith("joint 'elbow'")


@pytest.mark.parametrize('bad', [1.6, 1.26, 0.74, 2.26, 0.0, 3.0, -1.0, math.nan, math.inf])
def test_a_mode_position_that_is_not_a_mode_is_rejected(bad):
    L = layout()
    reason = rejected(L, list(L.joint_names), [HS, HF, bad], [], [0.0, 0.0, 0.0])
    assert "'wrist_mode'" in reason and repr(float(bad)) in reason and 'not a mode' in reason


def test_mode_tolerance_edges_are_accepted():
    L = layout()
    for v, mode in [(0.75, MODE_HIGH_SPEED), (1.25, MODE_HIGH_SPEED), (1.75, MODE_HIGH_FORCE),
                    (2.25, MODE_HIGH_FORCE), (1.0 + 1e-9, MODE_HIGH_SPEED)]:
        assert L.decode(['wrist_mode'], [v])[2] == (None, mode), v


def test_nan_means_unset_takes_a_nan_as_not_commanded_but_still_rejects_inf():
    # ros2_control starts command interfaces at NaN and the plugin forwards them: e.g. the
    # mode controller was never commanded, or a Float64MultiArray with a NaN in it
    L = layout(nan_means_unset=True)
    name = list(L.joint_names)
    nan = math.nan
    assert L.decode(name, [nan, nan, nan], [], [1.0, nan, 3.0]) == (
        (1.0, None), (None, None), (3.0, None))
    assert L.decode(name, [HF, nan, HS], [], [nan, nan, nan]) == (
        (None, MODE_HIGH_FORCE), (None, None), (None, MODE_HIGH_SPEED))
    assert 'not finite' in rejected(L, name, [], [], [1.0, math.inf, 0.0])
    assert 'not a mode' in rejected(L, name, [1.6, HS, HS], [], [])
    assert 'not a mode' in rejected(L, name, [-math.inf, HS, HS], [], [])
    # the strict default rejects the same message
    assert 'not a mode' in rejected(layout(), name, [nan, nan, nan], [], [1.0, 2.0, 3.0])


def test_try_decode_returns_the_reason_instead_of_raising():
    L = layout()
    assert L.try_decode(['elbow'], [], [], [1.0]) == (((None, None), (1.0, None),
                                                       (None, None)), None)
    got, reason = L.try_decode(['nope'], [], [], [1.0])
    assert got is None and "'nope'" in reason


def test_actuator_names_are_checked():
    with pytest.raises(ValueError, match='collide'):
        JointCommandLayout(['a', 'a_mode'])
    with pytest.raises(ValueError, match='collide'):
        JointStateLayout(['a', 'a'])
    with pytest.raises(ValueError, match='at least one'):
        JointCommandLayout([])
    with pytest.raises(ValueError, match='not a joint name'):
        JointCommandLayout(['a', ''])
    L = layout()
    assert L.command_interface('elbow') == 'effort'
    assert L.command_interface('elbow_mode') == 'position'


# ---- modes and torques ----

def test_mode_numbers():
    assert (MODE_HIGH_SPEED, MODE_HIGH_FORCE) == (1, 2)          # DESIGN.md conventions
    assert mode_from_position(1.0) == MODE_HIGH_SPEED and mode_from_position(2) == MODE_HIGH_FORCE
    assert mode_from_position(np.float64(1.9)) == MODE_HIGH_FORCE
    assert MODE_TOLERANCE == 0.25
    for v in (1.5, 1.26, 0.5, math.nan, math.inf, -2.0):
        assert mode_from_position(v) is None, v
    assert position_from_mode(MODE_HIGH_SPEED) == 1.0
    assert position_from_mode(MODE_HIGH_FORCE) == 2.0
    assert math.isnan(position_from_mode(None))
    with pytest.raises(ValueError):
        position_from_mode(0)
    for m in (MODE_HIGH_SPEED, MODE_HIGH_FORCE):
        assert mode_from_position(position_from_mode(m)) == m


def test_output_effort_to_motor_torque_divides_by_the_ratio_of_the_mode():
    r1, r2 = 23.0, 474.0
    # the seed table: 14 N*m at the output in HF is M2's 0.0295 N*m; 2 N*m in HS is M1's 0.087
    assert output_effort_to_motor_torque(14.0, r2) == pytest.approx(0.029536, abs=1e-6)
    assert output_effort_to_motor_torque(2.0, r1) == pytest.approx(0.086957, abs=1e-6)
    tau = output_effort_to_motor_torque(-3.3, r1)
    assert r1 * tau == pytest.approx(-3.3, rel=1e-15)        # output torque = R_k * torque
    assert math.isnan(output_effort_to_motor_torque(math.nan, r1))


# ---- states ----

def _plugin_read(state_interfaces, name, position, velocity, effort, store):
    """What JointStateTopicSystem::read() does with a state message: for each name that is one
    of its joints, copy each finite value to '<joint>/<interface>'; a finite value for an
    interface the joint does not declare makes read() fail (set_state throws)."""
    for i, n in enumerate(name):
        if n not in state_interfaces:
            continue
        for itf, arr in (('position', position), ('velocity', velocity), ('effort', effort)):
            if len(arr) and math.isfinite(arr[i]):
                if itf not in state_interfaces[n]:
                    raise LookupError(f'{n}/{itf}')
                store[f'{n}/{itf}'] = arr[i]


def test_state_layout_names_and_fill():
    S = JointStateLayout(ACT)
    assert S.names == ('shoulder', 'elbow', 'wrist', 'shoulder_mode', 'elbow_mode', 'wrist_mode')
    assert S.size == 6
    p, v, e = S.new_arrays()
    assert all(math.isnan(x) for x in p + v + e)
    values = [(0.5, -1.0, 2.0, MODE_HIGH_SPEED), (-0.25, 0.0, -14.0, MODE_HIGH_FORCE),
              (math.nan, math.nan, math.nan, None)]       # wrist: before its first feedback
    S.fill(p, v, e, values)
    nan = math.nan
    np.testing.assert_array_equal(p, [0.5, -0.25, nan, 1.0, 2.0, nan])
    np.testing.assert_array_equal(v, [-1.0, 0.0, nan, nan, nan, nan])
    np.testing.assert_array_equal(e, [2.0, -14.0, nan, nan, nan, nan])
    # in place, into what rclpy keeps a sequence<double> as, and into numpy
    pa, va, ea = (array.array('d', [0.0] * 6) for _ in range(3))
    S.fill(pa, va, ea, values)
    np.testing.assert_array_equal(pa, p)
    pn, vn, en = np.zeros(6), np.zeros(6), np.zeros(6)
    S.fill(pn, vn, en, values)
    np.testing.assert_array_equal(en, e)
    # a finite filler for the mode joints' velocity/effort (URDFs that declare them)
    Z = JointStateLayout(ACT, mode_unused=0.0)
    Z.fill(p, v, e, values)
    assert v[3:] == [0.0, 0.0, 0.0] and e[3:] == [0.0, 0.0, 0.0]


def test_state_round_trip_through_the_plugin_read():
    S = JointStateLayout(ACT)
    L = layout()
    # the state interfaces of the example URDF: actuators p/v/e, mode joints position only
    state_itfs = {j: ('position', 'velocity', 'effort') for j in ACT}
    state_itfs.update({f'{j}_mode': ('position',) for j in ACT})
    p, v, e = S.new_arrays()
    values = [(0.1, 0.2, 0.3, MODE_HIGH_FORCE), (1.1, 1.2, 1.3, MODE_HIGH_SPEED),
              (2.1, 2.2, 2.3, MODE_HIGH_FORCE)]
    S.fill(p, v, e, values)
    store = {}
    _plugin_read(state_itfs, list(S.names), p, v, e, store)    # no LookupError: NaN skipped
    for j, (q, w, tau, mode) in zip(ACT, values):
        assert (store[f'{j}/position'], store[f'{j}/velocity'], store[f'{j}/effort']) == \
            (q, w, tau)
        assert mode_from_position(store[f'{j}_mode/position']) == mode
    # a NaN (not available) leaves the previous value in the plugin's state interface
    S.fill(p, v, e, [(math.nan, 0.0, 0.0, None)] + values[1:])
    _plugin_read(state_itfs, list(S.names), p, v, e, store)
    assert store['shoulder/position'] == 0.1 and store['shoulder_mode/position'] == 2.0
    # with 0.0 for the mode joints' velocity the plugin's read() would fail on this URDF
    Z = JointStateLayout(ACT, mode_unused=0.0)
    Z.fill(p, v, e, values)
    with pytest.raises(LookupError, match='shoulder_mode/velocity'):
        _plugin_read(state_itfs, list(Z.names), p, v, e, store)
    # the plugin commands what it reads back: the mode in force, as a position, decodes
    name, pos, vel, eff = plugin_command_arrays(
        L.plugin_joints(), {**{f'{j}/effort': store[f'{j}/effort'] for j in ACT},
                            **{f'{j}_mode/position': store[f'{j}_mode/position'] for j in ACT}})
    assert L.decode(name, pos, vel, eff) == tuple(
        (tau, mode) for (_, _, tau, mode) in values)


# ---- the config/ros2_control files agree with the module ----

def _xml(name):
    return ET.parse(os.path.join(RC_DIR, name)).getroot()


def test_the_ros2_control_xacro_is_well_formed_and_declares_our_interfaces():
    root = _xml('dsdm_robot.ros2_control.xacro')
    X = '{http://www.ros.org/wiki/xacro}'
    macros = {m.get('name'): m for m in root.iter(X + 'macro')}
    system = macros['dsdm_ros2_control']
    rc = system.find('ros2_control')
    assert rc.get('type') == 'system'
    hw = rc.find('hardware')
    assert hw.findtext('plugin') == PLUGIN
    params = {p.get('name'): p.text for p in hw.findall('param')}
    # the parameter names JointStateTopicSystem::on_init reads
    assert set(params) == {'joint_commands_topic', 'joint_states_topic',
                           'trigger_joint_command_threshold'}
    assert float(params['trigger_joint_command_threshold']) == -1.0
    defaults = system.get('params')
    assert f'joint_commands_topic:=/{DEFAULT_COMMANDS_TOPIC}' in defaults
    assert f'joint_states_topic:=/{DEFAULT_STATES_TOPIC}' in defaults
    effort_joint = macros['dsdm_actuator_joint'].find('joint')
    assert [c.get('name') for c in effort_joint.findall('command_interface')] == ['effort']
    assert [s.get('name') for s in effort_joint.findall('state_interface')] == \
        ['position', 'velocity', 'effort']
    mode_joint = macros['dsdm_mode_joint'].find('joint')
    assert mode_joint.get('name') == '${name}_mode'
    assert [c.get('name') for c in mode_joint.findall('command_interface')] == ['position']
    assert [s.get('name') for s in mode_joint.findall('state_interface')] == ['position']
    assert mode_joint.find('limits').get('enable') == 'false'
    initial = {c.get('name'): c.find('param') for c in
               effort_joint.findall('command_interface') + mode_joint.findall('command_interface')}
    assert initial['effort'].get('name') == 'initial_value' and float(initial['effort'].text) == 0
    assert initial['position'].text == '${initial_mode}'


def test_the_urdf_xacro_has_a_joint_and_a_link_for_every_interface_joint():
    root = _xml('dsdm_robot.urdf.xacro')
    X = '{http://www.ros.org/wiki/xacro}'
    inc = root.find(X + 'include')
    assert os.path.exists(os.path.join(RC_DIR, inc.get('filename')))
    use = root.find(X + 'dsdm_ros2_control')
    assert tuple(use.get('joints').split()) == ACT
    assert {j.get('name') for j in root.iter(X + 'dsdm_joint')} == set(ACT)
    dsdm_joint = next(m for m in root.iter(X + 'macro') if m.get('name') == 'dsdm_joint')
    joints = {j.get('name'): j for j in dsdm_joint.findall('joint')}
    assert set(joints) == {'${name}', '${name}_mode'}
    assert joints['${name}'].get('type') == 'continuous'
    mode = joints['${name}_mode']
    assert mode.get('type') == 'revolute'
    assert (float(mode.find('limit').get('lower')), float(mode.find('limit').get('upper'))) == \
        (HS, HF)
    assert mode.find('child').get('link') in {k.get('name') for k in dsdm_joint.findall('link')}


def test_the_controllers_yaml_matches_the_joints():
    with open(os.path.join(RC_DIR, 'dsdm_controllers.yaml')) as f:
        cfg = yaml.safe_load(f)
    cm = cfg['controller_manager']['ros__parameters']
    assert cm['update_rate'] == 1000
    types = {k: v['type'] for k, v in cm.items() if isinstance(v, dict)}
    assert types == {'joint_state_broadcaster': 'joint_state_broadcaster/JointStateBroadcaster',
                     'dsdm_effort_controller': 'effort_controllers/JointGroupEffortController',
                     'dsdm_mode_controller': 'position_controllers/JointGroupPositionController'}
    L = layout()
    assert tuple(cfg['dsdm_effort_controller']['ros__parameters']['joints']) == L.actuators
    assert tuple(cfg['dsdm_mode_controller']['ros__parameters']['joints']) == L.mode_joints
