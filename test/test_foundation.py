"""Foundation: packages resolve like `ros2 run`, executables answer --help, every dsdm_msgs type
crosses DDS between two processes, and the message constants hold the fixed conventions."""
import math
import os
import subprocess
import sys
import time

import pytest

from conftest import REPO, executable, wait_for

EXECUTABLES = [('dsdm_driver', 'node'), ('dsdm_sim_node', 'node')]


@pytest.mark.parametrize('package,exe', EXECUTABLES)
def test_help_resolved_like_ros2run(package, exe):
    path = executable(package, exe)
    r = subprocess.run([path, '--help'], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert 'usage' in r.stdout.lower()
    assert 'Traceback' not in r.stdout + r.stderr


def test_constants_follow_design_conventions():
    from dsdm_msgs.msg import Command, State
    assert Command.MODE_HIGH_SPEED == 1 and Command.MODE_HIGH_FORCE == 2
    assert not hasattr(State, 'MODE_HIGH_SPEED')           # one home: Command.MODE_*
    phases = {n: getattr(State, n) for n in dir(State) if n.startswith('PHASE_')}
    assert phases == {'PHASE_DISABLED': 0, 'PHASE_HIGH_SPEED': 1, 'PHASE_HIGH_FORCE': 2,
                      'PHASE_SYNCHRONIZING': 3, 'PHASE_ENGAGING': 4, 'PHASE_RELEASING': 5,
                      'PHASE_FAULT': 6}
    from dsdm_driver import model
    assert model.MODE_HIGH_SPEED == Command.MODE_HIGH_SPEED
    assert model.MODE_HIGH_FORCE == Command.MODE_HIGH_FORCE


def _filled(t, seed):
    """An instance of message type t with every field set to a distinct non-default value."""
    m = t()
    for i, (name, typ) in enumerate(sorted(t.get_fields_and_field_types().items())):
        v = seed * 100 + i + 1
        if typ == 'std_msgs/Header':
            m.header.stamp.sec = v
            m.header.stamp.nanosec = v * 7
            m.header.frame_id = f'frame{v}'
        elif typ == 'double':
            setattr(m, name, v + 0.25)
        elif typ in ('uint8', 'uint32', 'uint64', 'int64'):
            setattr(m, name, v % 250)
        elif typ == 'boolean':
            setattr(m, name, bool((v + seed) % 2))
        elif typ == 'string':
            setattr(m, name, f'text {v}')
        else:
            raise AssertionError(f'unhandled field type {typ} in {t.__name__}.{name}')
    return m


@pytest.mark.integration
def test_every_message_type_crosses_dds(procs, namespace, ros):
    import rclpy
    from dsdm_msgs import msg as dm
    types = [dm.Command, dm.State, dm.ActuatorFeedback, dm.ActuatorEffort, dm.SimTruth]
    echo = procs.start([sys.executable, os.path.join(REPO, 'test', 'tools', 'echo_node.py'),
                        namespace], name='echo')
    node = rclpy.create_node('foundation_probe', namespace=namespace)
    try:
        got = {t.__name__: [] for t in types}
        pubs = {}
        for t in types:
            pubs[t.__name__] = node.create_publisher(t, f'in/{t.__name__}', 10)
            node.create_subscription(t, f'out/{t.__name__}',
                                     lambda m, k=t.__name__: got[k].append(m), 10)
        wait_for(lambda: all(p.get_subscription_count() > 0 for p in pubs.values()) and
                 all(node.count_publishers(f'{namespace}/out/{t.__name__}') > 0 for t in types),
                 30, what='echo process to match every topic')
        sent = {t.__name__: _filled(t, s) for s, t in enumerate(types)}
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and not all(got.values()):
            for k, p in pubs.items():
                if not got[k]:
                    p.publish(sent[k])
            rclpy.spin_once(node, timeout_sec=0.1)
        assert echo.poll() is None, procs.log(echo)
        for k, m in sent.items():
            assert got[k], f'{k} did not come back'
            assert got[k][0] == m, f'{k} changed in transit'
        # NaN survives too (a documented value of several fields)
        c = dm.Command(torque=1.0, mode=dm.Command.MODE_HIGH_SPEED, expected_impulse=math.nan)
        got['Command'].clear()
        # (earlier copies of the filled Command may still be in flight: wait for this one)
        wait_for(lambda: (pubs['Command'].publish(c), rclpy.spin_once(node, timeout_sec=0.05),
                          any(m.torque == 1.0 for m in got['Command']))[-1], 10,
                 what='NaN command echo')
        back = next(m for m in got['Command'] if m.torque == 1.0)
        assert math.isnan(back.expected_impulse) and back.mode == dm.Command.MODE_HIGH_SPEED
    finally:
        node.destroy_node()
