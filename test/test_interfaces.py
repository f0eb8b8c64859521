"""Truthful, protected interfaces (issue 11), each over DDS with the real nodes: an impossible
lifecycle transition is refused (not a crash), a second driver on one drive is reported, a
replay does not drive live hardware, parameter files given with --params-file are as strict as
params_file, an integer is a valid value of a double parameter, the sim's Ctrl-C summary, and
the driver says what it waits for. (~/enable while faulted: test_faults_dds; aborted and
deferred shifts: test_controller.)"""
from __future__ import annotations

import os
import signal
import subprocess
import time

import pytest

from conftest import executable, wait_for

pytestmark = pytest.mark.integration


def _driver(procs, ns, *params, name='driver'):
    args = [executable('dsdm_driver', 'node'), '--ros-args', '-r', f'__ns:={ns}']
    for p in params:
        args += ['-p', p]
    return procs.start(args, name=name)


def _sim(procs, ns, *params, name='sim'):
    args = [executable('dsdm_sim_node', 'node'), '--ros-args', '-r', f'__ns:={ns}',
            '-p', 'sim.pacing:=realtime', '-p', 'sim.effort_timeout:=10.0']
    for p in params:
        args += ['-p', p]
    return procs.start(args, name=name)


def _call(node, srv_type, name, request, timeout=30.0):
    import rclpy
    cli = node.create_client(srv_type, name)
    assert cli.wait_for_service(timeout_sec=timeout), f'{name} not available'
    fut = cli.call_async(request)
    rclpy.spin_until_future_complete(node, fut, timeout_sec=timeout)
    assert fut.done(), f'{name} did not answer'
    return fut.result()


def test_an_impossible_lifecycle_transition_is_refused_not_a_crash(procs, namespace, ros):
    from lifecycle_msgs.msg import Transition
    from lifecycle_msgs.srv import ChangeState, GetState
    drv = _driver(procs, namespace, 'driver.pacing:=feedback')
    node = ros.create_node('lifecycle_probe', namespace=namespace)
    try:
        srv = f'{namespace}/dsdm_driver'
        wait_for(lambda: _call(node, GetState, f'{srv}/get_state',
                               GetState.Request()).current_state.label == 'active', 30,
                 what='the driver active')
        for transition in (Transition(id=Transition.TRANSITION_CLEANUP),   # active: no cleanup
                           Transition(label='configure')):
            r = _call(node, ChangeState, f'{srv}/change_state',
                      ChangeState.Request(transition=transition))
            assert not r.success
        assert _call(node, GetState, f'{srv}/get_state',
                     GetState.Request()).current_state.label == 'active'
        assert drv.poll() is None, procs.log(drv)
        r = _call(node, ChangeState, f'{srv}/change_state', ChangeState.Request(
            transition=Transition(id=Transition.TRANSITION_DEACTIVATE)))
        assert r.success                                   # a possible one still works
    finally:
        node.destroy_node()
    log = procs.log(drv)
    assert "transition 2 is not possible in state 'active'" in log, log
    assert "'configure' is not possible" in log and 'Traceback' not in log, log


def test_two_drivers_on_one_drive_are_reported_by_both_and_by_the_drive(procs, namespace):
    sim = _sim(procs, namespace)
    timeouts = ('driver.feedback_timeout:=1.0', 'driver.feedback_wall_timeout:=1.0')
    a = _driver(procs, namespace, *timeouts, name='driver_a')
    b = _driver(procs, namespace, *timeouts, name='driver_b')
    for p in (a, b):
        wait_for(lambda: 'other publisher(s) on' in procs.log(p), 30,
                 what='the driver to report the other one')
    wait_for(lambda: '2 publishers on' in procs.log(sim), 30,
             what='the drive to report two drivers')
    assert 'another driver' in procs.log(a)


def _effort_bag(path, topic, n=200):
    from dsdm_driver.bag import metadata as md
    from dsdm_driver.bag.writer import BagWriter
    from dsdm_driver.cdr import EFFORT
    w = BagWriter(str(path))
    w.add_topic(topic, 'dsdm_msgs/msg/ActuatorEffort', [md.qos_profile()])
    for i in range(n):
        t = 1_000_000_000 + i * 1_000_000
        w.write(topic, EFFORT.pack(t, (i, 0.05, 0.0, False, True)), t, t)
    w.close()


def test_replay_never_drives_live_hardware_unless_asked(procs, namespace, tmp_path):
    """A bag of efforts into a namespace where a drive runs (it publishes its feedback): left
    out with a warning by default; --allow-live replays them."""
    topic = f'{namespace}/dsdm/hw/effort'
    _effort_bag(tmp_path / 'efforts', topic)
    _sim(procs, namespace)
    replay = [executable('dsdm_driver', 'replay'), str(tmp_path / 'efforts'), '--rate', '10']
    out = subprocess.run(replay, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stdout + out.stderr
    assert f'{topic} is not replayed' in out.stderr and '--allow-live' in out.stderr, out.stderr
    assert 'published 0 messages' in out.stdout, out.stdout
    out = subprocess.run(replay + ['--allow-live'], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0 and 'published 200 messages' in out.stdout, out.stdout
    # and without a live system there, a bag of efforts replays as before
    other = tmp_path / 'other'
    _effort_bag(other, f'{namespace}_empty/dsdm/hw/effort')
    out = subprocess.run([executable('dsdm_driver', 'replay'), str(other), '--rate', '10'],
                         capture_output=True, text=True, timeout=120)
    assert 'published 200 messages' in out.stdout and 'not replayed' not in out.stderr


def _params(tmp_path, text):
    path = tmp_path / 'params.yaml'
    path.write_text(text)
    return str(path)


def test_params_file_is_as_strict_as_params_file(procs, namespace, tmp_path):
    typo = _params(tmp_path, '/**:\n  ros__parameters:\n    driver:\n      w_epss: 8.0\n'
                   '    sim:\n      ratee: 500.0\n')
    for exe, key in (('dsdm_driver', 'driver.w_epss'), ('dsdm_sim_node', 'sim.ratee')):
        r = subprocess.run([executable(exe, 'node'), '--ros-args', '-r', f'__ns:={namespace}',
                            '--params-file', typo], capture_output=True, text=True, timeout=60)
        assert r.returncode == 2, (exe, r.stdout + r.stderr)
        assert f'unknown parameter(s) {key}' in r.stdout + r.stderr and \
            'Traceback' not in r.stdout + r.stderr, (exe, r.stdout + r.stderr)
    for exe in ('dsdm_driver', 'dsdm_sim_node'):
        r = subprocess.run([executable(exe, 'node'), '--ros-args', '--params-file',
                            '/nonexistent/robot.yaml'], capture_output=True, text=True,
                           timeout=60)
        err = r.stdout + r.stderr
        assert r.returncode == 2 and 'Traceback' not in err, (exe, err)
        assert err.strip().splitlines() == [
            f'{exe}: error: --params-file /nonexistent/robot.yaml: parameter file not found'], err
    # the full project file (plant, driver, sim sections under /**) is fine for the sim: the
    # driver.* keys are the driver's (and the driver ignores sim.* likewise)
    from dsdm_driver.params import default_parameter_file
    r = subprocess.run([executable('dsdm_sim_node', 'node'), '--max-steps', '5', '--ros-args',
                        '-r', f'__ns:={namespace}', '--params-file', default_parameter_file(),
                        '-p', 'sim.pacing:=realtime'],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and 'steps=5' in r.stdout, r.stdout + r.stderr


def test_an_integer_is_a_valid_value_of_a_double_parameter(procs, namespace, ros):
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import GetParameters, SetParameters
    _driver(procs, namespace, 'driver.pacing:=feedback', 'driver.w_eps:=9')   # an int, too
    node = ros.create_node('param_probe', namespace=namespace)
    try:
        srv = f'{namespace}/dsdm_driver'
        wait_for(lambda: _call(node, GetParameters, f'{srv}/get_parameters',
                               GetParameters.Request(names=['driver.w_eps'])).values, 30,
                 what='the driver configured')

        def set_(value: ParameterValue):
            return _call(node, SetParameters, f'{srv}/set_parameters', SetParameters.Request(
                parameters=[Parameter(name='driver.w_eps', value=value)])).results[0]
        r = set_(ParameterValue(type=ParameterType.PARAMETER_INTEGER, integer_value=8))
        assert r.successful, r.reason
        r = set_(ParameterValue(type=ParameterType.PARAMETER_STRING, string_value='fast'))
        assert not r.successful and 'driver.w_eps: expected a number' in r.reason
        r = set_(ParameterValue(type=ParameterType.PARAMETER_INTEGER, integer_value=-3))
        assert not r.successful and 'out of range' in r.reason
    finally:
        node.destroy_node()


def test_the_sims_ctrl_c_summary_counts_what_it_ran(procs, namespace):
    sim = _sim(procs, namespace)
    wait_for(lambda: 'realtime at' in procs.log(sim), 30, what='the sim running')
    time.sleep(0.5)                                  # let it run half a second, on purpose
    os.killpg(sim.pid, signal.SIGINT)
    assert sim.wait(10) == 0, procs.log(sim)
    log = procs.log(sim)
    line = next(x for x in log.splitlines() if x.startswith('[sim] steps='))
    steps, wall = int(line.split('steps=')[1].split()[0]), float(line.split('wall=')[1].split()[0])
    assert steps >= 200 and wall >= 0.2 and 0.5 < steps / wall / 1000 < 1.5, line


def test_a_driver_without_a_drive_says_what_it_waits_for(procs, namespace):
    drv = _driver(procs, namespace)
    wait_for(lambda: 'waiting for the drive' in procs.log(drv), 30, what='the waiting message')
    assert 'nobody publishes' in procs.log(drv) and 'torque stays off' in procs.log(drv)
    _sim(procs, namespace)
    wait_for(lambda: 'drive connected after' in procs.log(drv), 60, what='the drive connected')


def test_an_idle_driver_is_ok_in_diagnostics():
    from diagnostic_msgs.msg import DiagnosticStatus

    from dsdm_driver.diagnostics import diagnostic_status
    st = diagnostic_status('d', 'ns', {'phase': 1, 'loop_running': True, 'enabled': True,
                                       'command_stale': True, 'fault': ''})
    assert st.level == DiagnosticStatus.OK and 'idle' in st.message
