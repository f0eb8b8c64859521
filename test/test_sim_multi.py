"""Several actuators in one sim process (issue 13): the `actuators` parameter of dsdm_sim_node.

Pure: a robot file with three joints that differ in plant.r1 gives three distinct SimCores.
Integration: one sim process with `actuators:=[a, b, c]` in lockstep, answered per joint by a
small in-test node (torque on b only): every joint's feedback runs through every sequence, only
b moves, one /clock per step; a joint's runtime parameter is validated by its prefixed name.
Errors: a typo'd joint key (`elbw.sim.seed`) exits 2 with one line naming it.
"""
from __future__ import annotations

import os
import re
import subprocess
import threading

import pytest

from conftest import REPO, executable

PROTOTYPE = os.path.join(REPO, 'config', 'dsdm_prototype.yaml')


def _robot_file(tmp_path, joints: dict) -> str:
    """The prototype file plus a section for the sim node with `actuators` and each joint's
    plant.r1."""
    with open(PROTOTYPE) as f:
        text = f.read()
    text += '\ndsdm_sim:\n  ros__parameters:\n'
    text += f"    actuators: [{', '.join(joints)}]\n"
    for name, r1 in joints.items():
        text += f'    {name}:\n      plant:\n        r1: {r1}\n'
    path = tmp_path / 'robot.yaml'
    path.write_text(text)
    return str(path)


# ---- pure ---------------------------------------------------------------------------------------
def test_robot_file_gives_one_distinct_core_per_joint(tmp_path):
    from dsdm_sim_node import sim_params as SP
    from dsdm_sim_node.scenario import load_scenario
    from dsdm_sim_node.sim_core import SimCore
    from dsdm_driver import params as P
    path = _robot_file(tmp_path, {'shoulder': 20.0, 'elbow': 23.0, 'wrist': 30.0})
    actuators, values = SP.SCHEMA.load_joints(path, SP.SECTIONS, node_fqn='/dsdm_sim',
                                              loop_keys=SP.SIM_LOOP_KEYS)
    assert actuators == ('shoulder', 'elbow', 'wrist')
    cores = {}
    for j in actuators:
        sp = SP.sim_params(values[j])
        cores[j] = SimCore(P.plant_params(values[j]), sp, load_scenario(sp.scenario))
    assert {j: c.pp.r1 for j, c in cores.items()} == {'shoulder': 20.0, 'elbow': 23.0,
                                                      'wrist': 30.0}
    assert len({id(c.plant) for c in cores.values()}) == 3
    # the same torque for the same time: the ratio shows in the output speed
    for c in cores.values():
        for _ in range(50):
            c.step((c.seq, 0.01, 0.0, False, True))
    w = {j: c.plant.w_o for j, c in cores.items()}
    assert w['shoulder'] != w['elbow'] != w['wrist'] and all(v > 0.0 for v in w.values())
    # a loop-wide key may not differ per joint
    with open(path, 'a') as f:
        f.write('    wrist:\n      sim:\n        rate: 500.0\n')
    with pytest.raises(P.ParameterError, match='wrist.sim.rate'):
        SP.SCHEMA.load_joints(path, SP.SECTIONS, node_fqn='/dsdm_sim',
                              loop_keys=SP.SIM_LOOP_KEYS)


# ---- integration --------------------------------------------------------------------------------
class _Answerer:
    """An in-test stand-in for the drivers of every joint: answers each joint's feedback with
    an effort of its sequence (torque_enabled, m1 torque per joint), records each joint's
    samples (sequence, m1 position, m1 velocity) and counts /clock, in a thread."""

    def __init__(self, node, ns, torques: dict):
        from dsdm_driver.qos import CLOCK_QOS, HW_QOS
        from dsdm_driver.ros_io import PolledCallbackGroup, Waiter, take
        from dsdm_msgs.msg import ActuatorEffort, ActuatorFeedback
        from rclpy.qos import QoSProfile
        from rosgraph_msgs.msg import Clock
        self._take = take
        self.torques = dict(torques)
        group = PolledCallbackGroup()
        self.subs, self.pubs = {}, {}
        deep = QoSProfile(history=CLOCK_QOS.history, depth=1000,
                          reliability=CLOCK_QOS.reliability, durability=CLOCK_QOS.durability)
        self.clock_sub = node.create_subscription(Clock, '/clock', lambda m: None, deep,
                                                  callback_group=group, raw=True)
        for j in torques:
            self.pubs[j] = node.create_publisher(ActuatorEffort, f'{ns}/{j}/dsdm/hw/effort',
                                                 HW_QOS)
            self.subs[j] = node.create_subscription(
                ActuatorFeedback, f'{ns}/{j}/dsdm/hw/feedback', lambda m: None, HW_QOS,
                callback_group=group, raw=True)
        self.guard = node.create_guard_condition(lambda: None)
        self._waiter = Waiter(node.context, [*self.subs.values(), self.clock_sub], self.guard)
        self.samples = {j: [] for j in torques}
        self.clock_stamps = []
        self._run = True
        self._th = threading.Thread(target=self._loop, daemon=True)
        self._th.start()

    def _loop(self):
        from dsdm_driver.cdr import CLOCK, EFFORT, FEEDBACK
        i_seq = FEEDBACK.fields.index('sequence')
        i_pos = FEEDBACK.fields.index('m1_position')
        i_vel = FEEDBACK.fields.index('m1_velocity')
        while self._run:
            idle = True
            while (got := self._take(self.clock_sub)) is not None:
                self.clock_stamps.append(CLOCK.unpack(got[0])[0])
                idle = False
            for j, sub in self.subs.items():
                while (got := self._take(sub)) is not None:
                    idle = False
                    stamp_ns, v, _ = FEEDBACK.unpack(got[0])
                    seq = v[i_seq]
                    rec = self.samples[j]
                    if rec and rec[-1][0] == seq:     # a re-sent sample 0, answered already
                        continue
                    rec.append((seq, v[i_pos], v[i_vel]))
                    self.pubs[j].publish(EFFORT.pack(stamp_ns, EFFORT.ordered(
                        feedback_sequence=seq, m1_torque=self.torques[j], m2_torque=0.0,
                        brake_requested=False, torque_enabled=True)))
            if idle:
                self._waiter.wait(50_000_000)

    def stop(self):
        from dsdm_driver.cdr import CLOCK
        if not self._run:
            return
        self._run = False
        self.guard.trigger()
        self._th.join(5)
        while (got := self._take(self.clock_sub)) is not None:   # the sim flushed on exit
            self.clock_stamps.append(CLOCK.unpack(got[0])[0])


@pytest.mark.integration
def test_three_joints_in_one_lockstep_process(procs, namespace, ros):
    from rcl_interfaces.srv import SetParameters
    from rclpy.parameter import Parameter
    from tools.probe import Probe
    steps = 200
    sim = procs.start([executable('dsdm_sim_node', 'node'), '--max-steps', str(steps),
                       '--wait-for', '/clock=1',
                       '--ros-args', '-r', f'__ns:={namespace}', '-p', 'actuators:=[a, b, c]',
                       '-p', 'sim.pacing:=lockstep', '-p', 'c.sim.seed:=7',
                       # joint b without ground truth, c's at a quarter of the rate
                       '-p', 'b.sim.truth_rate:=0.0', '-p', 'c.sim.truth_rate:=250.0'],
                      name='sim_multi')
    probe = Probe(namespace, {}, node_name='sim_multi_probe')
    ans = None
    try:
        # while the sim waits for its drivers: a joint's runtime parameter, by its name
        def set_(name, value):
            req = SetParameters.Request(
                parameters=[Parameter(name, value=value).to_parameter_msg()])
            return probe.call(SetParameters, f'{namespace}/dsdm_sim/set_parameters', req,
                              30.0).results[0]
        ok = set_('b.sim.effort_timeout', 0.2)
        assert ok.successful, ok.reason
        bad = set_('b.sim.effort_timeout', -1.0)
        assert not bad.successful and 'b.sim.effort_timeout' in bad.reason, bad.reason
        shared = set_('sim.effort_timeout', 0.2)
        assert not shared.successful and 'a.sim.effort_timeout' in shared.reason, shared.reason

        ans = _Answerer(probe.node, namespace, {'a': 0.0, 'b': 0.02, 'c': 0.0})
        rc = procs.wait(sim, 60)     # still running: fails with its log
        ans.stop()
        log = procs.log(sim)
        assert rc == 0, log
        for j in 'abc':
            seqs = [s[0] for s in ans.samples[j]]
            assert seqs == list(range(steps + 1)), (j, seqs[:5], seqs[-5:], log[-2000:])
            assert f'[sim:{j}] sent_feedback=' in log, log
        b_last, a_last, c_last = ans.samples['b'][-1], ans.samples['a'][-1], ans.samples['c'][-1]
        assert b_last[1] > 0.01 and b_last[2] > 1.0, b_last       # b turned
        assert a_last[1:] == (0.0, 0.0) and c_last[1:] == (0.0, 0.0), (a_last, c_last)
        # one /clock per sample, for all joints together: 0, 1 ms, ..., 200 ms
        assert f'steps={steps}' in log and f'sent_clock={steps + 1}' in log, log
        for j in 'abc':     # sample 0 may have been sent again before its first answer
            counts = dict(re.findall(r'(\w+)=(\d+)', log.split(f'[sim:{j}] ')[1].split('\n')[0]))
            assert int(counts['sent_feedback']) >= steps + 1, counts
            truth = {'a': steps + 1, 'b': 0, 'c': (steps + 1 + 3) // 4}[j]   # samples 0, 4, ..
            assert int(counts['sent_truth']) == truth and counts['efforts'] == str(steps), \
                (j, counts)
        assert ans.clock_stamps == [k * 1_000_000 for k in range(steps + 1)], \
            (len(ans.clock_stamps), ans.clock_stamps[:3])
        assert 'late 0' in log and 'watchdog trips 0' in log, log
    finally:
        if ans is not None:
            ans.stop()
        probe.close()
        procs.stop(sim)


@pytest.mark.parametrize('actuators', [['-p', 'actuators:=[shoulder, elbow]'], []],
                         ids=['actuators', 'none'])
def test_typo_joint_key_exits_2_naming_it(actuators, namespace):
    r = subprocess.run([executable('dsdm_sim_node', 'node'), '--ros-args', '-r',
                        f'__ns:={namespace}', *actuators, '-p', 'elbw.sim.seed:=1'],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2, r.stdout + r.stderr
    err = r.stderr.strip().splitlines()
    assert len(err) == 1 and 'elbw.sim.seed' in err[0], r.stderr
    assert 'Traceback' not in r.stdout + r.stderr


def test_help_documents_actuators():
    r = subprocess.run([executable('dsdm_sim_node', 'node'), '--help'], capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 0 and 'actuators' in r.stdout and 'JOINT/dsdm/hw/feedback' in r.stdout
