"""The sim node (issue 3) as a real process over DDS: lockstep with a minimal responder is
bit-identical run to run, the effort watchdog, NaN efforts, realtime pacing, --help, and clean
errors for bad parameters. Plus the commander's argument errors and start-up settle. (The CDR
of the 1 kHz messages: test_cdr.py.)"""
import math
import os
import subprocess
import sys
import threading
import time

import pytest

from conftest import REPO, executable, wait_for

RESPONDER = os.path.join(REPO, 'test', 'tools', 'responder.py')


# ---- helpers ------------------------------------------------------------------------------------
def _sim_args(ns, *args, params=()):
    ros = ['--ros-args', '-r', f'__ns:={ns}']
    for kv in params:
        ros += ['-p', kv]
    return [executable('dsdm_sim_node', 'node'), *args, *ros]


def _responder(procs, ns, *args):
    return procs.start([sys.executable, RESPONDER, '--ns', ns, *args], name='responder')


_RECORDERS = []


class TruthRecorder:
    """Takes every dsdm/sim/truth message (raw CDR) in a thread of the test process."""

    def __init__(self, node, ns):
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
        from dsdm_driver.ros_io import PolledCallbackGroup, Waiter, take
        from dsdm_msgs.msg import SimTruth
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=20000,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE)
        self.sub = node.create_subscription(SimTruth, f'{ns}/dsdm/sim/truth', lambda m: None,
                                            qos, callback_group=PolledCallbackGroup(), raw=True)
        self.guard = node.create_guard_condition(lambda: None)
        self._waiter = Waiter(node.context, [self.sub], self.guard)
        self._take = take
        self.data = []
        self._run = True
        self._th = threading.Thread(target=self._loop, daemon=True)
        self._th.start()
        _RECORDERS.append(self)

    def _loop(self):
        while self._run:
            got = self._take(self.sub)
            if got is None:
                self._waiter.wait(50_000_000)
                continue
            self.data.append(bytes(got[0]))

    def stop(self):
        """After the sim exited (it flushed its truth to every reader): everything is in the
        reader's queue; take the rest here."""
        self.halt()
        while True:
            got = self._take(self.sub)
            if got is None:
                return self.data
            self.data.append(bytes(got[0]))

    def halt(self):
        if not self._run:
            return
        self._run = False
        self.guard.trigger()
        self._th.join(5)

    def messages(self):
        from rclpy.serialization import deserialize_message
        from dsdm_msgs.msg import SimTruth
        return [deserialize_message(b, SimTruth) for b in self.data]


@pytest.fixture
def ros_node(ros):
    node = ros.create_node('sim_test_probe')
    try:
        yield node
    finally:
        while _RECORDERS:                 # never destroy the node under a running recorder
            _RECORDERS.pop().halt()
        node.destroy_node()


def _start_responder(procs, ns, sim, rec, responder_args, match_timeout=30.0):
    """The responder, once the lockstep runs: sample 1 reached the recorder, so the sim and the
    responder matched each other both ways (the sim publishes sample 0 once it sees the
    responder's reader, and sample 1 only after the responder's first answer). A responder that
    died fails the test with its log. One that is alive but unmatched after `match_timeout` s
    (a DDS discovery miss between two fresh participants, seen on loaded CI hosts both ways:
    the sim never saw the reader, and the sim saw it but the responder never got sample 0) is
    replaced once, with a warning, rather than waiting out the sim's 180 s; a second miss
    fails."""
    for attempt in (1, 2):
        resp = _responder(procs, ns, *responder_args)
        deadline = time.monotonic() + match_timeout
        while time.monotonic() < deadline:
            if len(rec.data) >= 2 or sim.poll() is not None:
                return resp
            assert resp.poll() is None, f'responder exited:\n{procs.log(resp)}'
            time.sleep(0.02)
        unmatched = (f'no answer from the responder reached the sim after {match_timeout} s\n'
                     f'sim:\n{procs.log(sim)}\nresponder:\n{procs.log(resp)}')
        assert attempt == 1, unmatched
        print(f'WARNING: {unmatched}\nstarting another responder', file=sys.stderr)
        procs.stop(resp)
    return resp


def _run_lockstep(procs, node, ns, steps, sim_params=(), responder_args=(), timeout=180):
    rec = TruthRecorder(node, ns)
    # the sim waits until its truth writer has matched the recorder (and settles) before
    # sample 0, and the lockstep until the responder answers
    sim = procs.start(_sim_args(ns, '--max-steps', str(steps), '--wait-for',
                                'dsdm/sim/truth=1', params=sim_params), name='sim')
    wait_for(lambda: rec.sub.get_publisher_count() > 0 or sim.poll() is not None, 60,
             what='sim truth publisher')
    assert sim.poll() is None, procs.log(sim)
    resp = _start_responder(procs, ns, sim, rec, responder_args)
    rc = procs.wait(sim, timeout)     # still running: fails with the sim's and responder's logs
    rec.stop()
    procs.stop(resp)
    assert rc == 0, procs.log(sim)
    return rec, procs.log(sim)


def _stamp(m):
    return m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec


# ---- integration --------------------------------------------------------------------------------
@pytest.mark.integration
def test_lockstep_is_bit_identical_on_two_runs(procs, ros_node, namespace):
    params = ['sim.scenario:=fixed_ground', 'sim.seed:=42', 'sim.velocity_noise:=0.02',
              'sim.encoder_noise_ticks:=1']
    resp = ['--tau1', '0.02', '--tau2', '0.004', '--kd2', '2e-5', '--brake-at', '400']
    runs = []
    for k in range(2):
        rec, log = _run_lockstep(procs, ros_node, f'{namespace}_{k}', 2500, params, resp)
        runs.append(rec.data)
        msgs = rec.messages()
        assert [m.feedback_sequence for m in msgs] == list(range(2501)), log
        assert _stamp(msgs[-1]) == pytest.approx(2.5, abs=1e-9)
        assert 'steps=2500' in log
    assert runs[0] == runs[1]
    # and the run did something: contact with the ground, brake locked, noise seeded
    last = msgs[-1]
    assert last.contact and last.brake_engaged and not math.isnan(last.last_contact_time)
    assert last.late_efforts == 0 and last.watchdog_trips == 0


@pytest.mark.integration
def test_effort_watchdog_zero_torque_and_brake(procs, ros_node, namespace):
    from dsdm_sim_node.sim_params import load_defaults
    pp, _, sp = load_defaults()
    sp = sp.replace(effort_timeout=0.02)      # short, to trip well within the 300 steps
    rec, log = _run_lockstep(procs, ros_node, namespace, 300,
                             ['sim.lockstep_timeout:=0.005', 'sim.effort_timeout:=0.02'],
                             ['--tau1', '0.01', '--answer-count', '100'])
    msgs = rec.messages()
    assert [m.feedback_sequence for m in msgs] == list(range(301))
    # the last answer was to sample 99: applied over [0.099, 0.100] s of sim time
    t_last = 0.099
    tripped = [m for m in msgs if m.watchdog_tripped]
    assert tripped, log
    first = tripped[0]
    assert _stamp(first) <= t_last + sp.effort_timeout + 0.002 + 1e-9
    assert first.m1_torque_applied == 0.0 and first.m2_torque_applied == 0.0
    assert first.brake_requested
    engaged = [m for m in msgs if m.brake_engaged]
    assert engaged and _stamp(engaged[0]) <= _stamp(first) + pp.brake_engage_delay + 1e-3
    assert all(m.m1_torque_applied == 0.0 for m in msgs if _stamp(m) > _stamp(first))
    before = [m for m in msgs if 0.0 < _stamp(m) <= t_last]
    assert sum(m.m1_torque_applied > 0.0 for m in before) >= len(before) - 2
    assert msgs[-1].watchdog_trips == 1
    assert log.count('effort watchdog') == 1, log
    # samples 100..299 stepped without an answer: counted, the first one logged
    assert 'unanswered=200' in log, log
    assert log.count('lockstep: no answer to sample 100 on dsdm/hw/effort within 0.005 s') == 1
    assert log.count('lockstep: no answer to sample') == 1, log


@pytest.mark.integration
def test_nan_efforts_are_zero_torque_and_counted(procs, ros_node, namespace):
    rec, log = _run_lockstep(procs, ros_node, namespace, 200, [],
                             ['--tau1', '0.01', '--nan-every', '10'])
    msgs = rec.messages()
    assert msgs[-1].bad_efforts == 20
    by_seq = {m.feedback_sequence: m for m in msgs}
    # the 10th answer (to sample 9) carried the NaN: the period 9 -> 10 had no M1 torque
    assert by_seq[10].m1_torque_applied == 0.0 and by_seq[11].m1_torque_applied > 0.0
    assert 'bad 20' in log


@pytest.mark.integration
def test_realtime_pacing_runs_without_a_driver_and_its_watchdog_waits_to_be_armed(procs,
                                                                                  namespace):
    """Like a real drive: the effort watchdog is armed by the first effort that enables the
    torque, not at power-up (before the driver's are heard, nothing is on to switch off)."""
    p = procs.start(_sim_args(namespace, '--max-steps', '300',
                              params=['sim.pacing:=realtime']), name='sim_rt')
    rc = p.wait(60)
    log = procs.log(p)
    assert rc == 0, log
    assert 'steps=300' in log and 'effort watchdog' not in log and 'watchdog trips 0' in log
    rate = float(log.split('[sim] steps=300 wall=')[1].split()[0])
    assert 0.25 < rate < 1.0          # ~0.3 s of wall time for 300 periods at 1 kHz


def test_help():
    r = subprocess.run([executable('dsdm_sim_node', 'node'), '--help'], capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 0 and '--max-steps' in r.stdout and 'sim.scenario' in r.stdout


@pytest.mark.parametrize('params,needle', [
    (['params_file:=/nonexistent/dsdm.yaml'], 'parameter file not found'),
    (['sim.scenario:=no_such_scenario'], 'sim.scenario'),
    (['sim.substeps:=3'], 'sim.substeps'),
    (['plant.r2:=10.0'], 'plant.r2'),
])
def test_bad_parameters_exit_2_with_one_line(params, needle, namespace):
    r = subprocess.run(_sim_args(namespace, params=params), capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 2, r.stdout + r.stderr
    err = r.stderr.strip().splitlines()
    assert len(err) == 1 and needle in err[0], r.stderr
    assert 'Traceback' not in r.stdout + r.stderr


def test_bad_parameter_file_content_exit_2(tmp_path, namespace):
    with open(os.path.join(REPO, 'config', 'dsdm_prototype.yaml')) as f:
        text = f.read()
    bad = tmp_path / 'bad.yaml'
    bad.write_text(text.replace('r1: 23.0', 'r1: -23.0'))
    r = subprocess.run(_sim_args(namespace, params=[f'params_file:={bad}']),
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and 'plant.r1' in r.stderr and 'Traceback' not in r.stderr
    r = subprocess.run(_sim_args(namespace, '--bogus'), capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 2 and 'Traceback' not in r.stderr


@pytest.mark.integration
def test_runtime_parameter_changes_are_validated(procs, ros_node, namespace):
    from rcl_interfaces.srv import GetParameters, SetParameters
    from rclpy.parameter import Parameter
    from tools.probe import Probe
    sim = procs.start(_sim_args(namespace), name='sim_params')   # lockstep, waits for a driver
    # Probe.call: sends a request again that the sim's fresh service reader lost (setting the
    # same value twice is harmless)
    pr = Probe(namespace, {}, node_name='sim_params_probe')
    try:
        def set_(name, value):
            req = SetParameters.Request(parameters=[Parameter(name,
                                                              value=value).to_parameter_msg()])
            return pr.call(SetParameters, f'{namespace}/dsdm_sim/set_parameters', req,
                           30.0).results[0]
        ok = set_('sim.effort_timeout', 0.05)
        assert ok.successful, ok.reason
        bad = set_('sim.effort_timeout', -1.0)
        assert not bad.successful and 'sim.effort_timeout' in bad.reason
        ro = set_('plant.r1', 20.0)
        assert not ro.successful and 'read-only' in ro.reason
        got = pr.call(GetParameters, f'{namespace}/dsdm_sim/get_parameters',
                      GetParameters.Request(names=['sim.effort_timeout', 'plant.r1']), 30.0)
        values = [v.double_value for v in got.values]
        assert values == [0.05, 23.0]
    finally:
        pr.close()
    assert procs.stop(sim) == 0, procs.log(sim)


# ---- the commander -------------------------------------------------------------------------
@pytest.mark.parametrize('args,needle', [
    (['--constant', '0.01', '1', '--settle', '-1'], '--settle'),
    (['--constant', '0.01', '1', '--lead', '11'], '--lead'),
    (['--constant', '0.01', '7'], 'mode'),
    (['--schedule', '/nonexistent/schedule.yaml'], '/nonexistent/schedule.yaml'),
])
def test_commander_bad_arguments_exit_2_with_one_line(args, needle, namespace):
    r = subprocess.run([executable('dsdm_sim_node', 'commander'), *args, '--ros-args', '-r',
                        f'__ns:={namespace}'], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2, r.stdout + r.stderr
    err = r.stderr.strip().splitlines()
    assert len(err) == 1 and needle in err[0] and 'Traceback' not in r.stderr, r.stderr


@pytest.mark.integration
def test_commander_settles_after_matching_then_streams(procs, ros_node, namespace):
    """The commander's first command comes --settle seconds after its subscriber matched (the
    other side of discovery may lag; a volatile reader drops what it gets before), then the
    grid follows."""
    from dsdm_driver.qos import COMMAND_QOS
    from dsdm_msgs.msg import Command
    arrivals = []
    sub = ros_node.create_subscription(Command, f'{namespace}/dsdm/command',
                                       lambda m: arrivals.append((time.monotonic(), m)),
                                       COMMAND_QOS)
    try:
        procs.start([executable('dsdm_sim_node', 'commander'), '--constant', '0.01', '1',
                     '--settle', '1.0', '--resend-period', '0.05', '--ros-args', '-r',
                     f'__ns:={namespace}'], name='commander')
        import rclpy
        t_matched = None
        deadline = time.monotonic() + 60.0
        while len(arrivals) < 10 and time.monotonic() < deadline:
            rclpy.spin_once(ros_node, timeout_sec=0.005)
            if t_matched is None and sub.get_publisher_count() > 0:
                t_matched = time.monotonic()
        assert t_matched is not None and len(arrivals) >= 10, arrivals
        assert arrivals[0][0] - t_matched >= 0.9, arrivals[0][0] - t_matched
        assert all(m.torque == 0.01 and m.mode == Command.MODE_HIGH_SPEED for _, m in arrivals)
    finally:
        ros_node.destroy_subscription(sub)


@pytest.mark.integration
def test_ctrl_c_while_waiting_for_a_driver_exits_0_without_traceback(procs, namespace):
    """rclpy's SIGINT handler shuts the context down under the sim's loop thread: that must be
    a stop (exit 0), not "the sim loop failed" (it was, about 1 time in 6, before the fix)."""
    import signal as _signal
    for i in range(2):
        sim = procs.start(_sim_args(f'{namespace}_{i}'), name=f'sim_int{i}')
        wait_for(lambda: 'waiting for a subscriber' in procs.log(sim) or sim.poll() is not None,
                 60, what='the sim waiting for a driver')
        os.killpg(sim.pid, _signal.SIGINT)
        sim.wait(20)
        log = procs.log(sim)
        assert sim.returncode == 0 and 'Traceback' not in log and 'error' not in log, log


@pytest.mark.integration
def test_a_lockstep_start_without_an_answer_says_so_once_and_runs_when_one_comes(procs,
                                                                               namespace):
    """A responder that is matched but never answers: after 2 s the sim says once which
    effort topic it waits on and how many publishers it has (so a stuck start tells a discovery
    miss, 0, from a driver that does not answer, 1); replaced by one that answers, the sim
    says after how long and runs its steps, none of them unanswered."""
    sim = procs.start(_sim_args(namespace, '--max-steps', '50'), name='sim')
    mute = _responder(procs, namespace, '--answer-count', '0')
    wait_for(lambda: 'no answer yet' in procs.log(sim) or sim.poll() is not None, 60,
             what='the sim saying it has no answer')
    log = procs.log(sim)
    assert sim.poll() is None, log
    assert 'lockstep: no answer yet on dsdm/hw/effort (1 publishers): sample 0 is re-sent' \
        in log, log
    procs.stop(mute)
    _responder(procs, namespace)
    assert procs.wait(sim, 60) == 0, procs.log(sim)
    log = procs.log(sim)
    assert log.count('no answer yet') == 1 and 'lockstep: answered after' in log, log
    assert 'steps=50 ' in log and 'unanswered=0' in log, log


@pytest.mark.integration
def test_context_shut_down_under_the_loop_is_a_stop_not_an_error(namespace):
    """The deterministic form of the Ctrl-C race above: the context goes away (as rclpy's
    SIGINT handler does it) while the loop thread waits for a driver and polls rcl."""
    import rclpy
    from dsdm_sim_node.sim_node import SimNode
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    node = SimNode(namespace=namespace, context=ctx)
    th = threading.Thread(target=node.run_loop, daemon=True)
    try:
        th.start()
        wait_for(lambda: node.waiting_for_driver, 10, what='the loop polling for a driver')
        assert not node.done.is_set()
        ctx.shutdown()
        assert node.done.wait(5.0)
        assert node.error is None, node.error
    finally:
        node.request_stop()
        th.join(5.0)
        rclpy.try_shutdown(context=ctx)
