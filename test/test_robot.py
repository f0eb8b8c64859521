"""A robot of three DSDM joints (issue 13), integration tier: one driver process and one sim
process for shoulder / elbow / wrist (elbow with its own HS ratio), driven through the
ros2_control topics exactly as ros-controls' JointStateTopicSystem drives them.

The test node plays the plugin: it reads `robot_joint_states` with SensorDataQoS and, on each
state, publishes `robot_joint_commands` with rclcpp::QoS(1) in the plugin's packed layout
(joint_topic.plugin_command_arrays: every joint in `name`, `effort` for the three effort joints,
`position` for the three mode joints), each cycle (trigger_joint_command_threshold -1) or only
when the summed |state - command| exceeds the threshold (its default 1e-5). Lockstep and sim
time, so the run is deterministic:
  shoulder  HS, 0.46 N*m at the output into a stiff object: the contact down-shifts it on its
            own (auto_downshift_on_contact), its mode joint's state turns 2 while the plugin
            keeps commanding 1 (the latched HIGH_FORCE), the output torque stays the command
  elbow     HS, then HIGH_FORCE through its virtual joint elbow_mode at 0.3 s
  wrist     its drive goes silent (feedback_dropout) at 0.4 s: wrist faults, the others do not
"""
from __future__ import annotations

import math
import os
import threading
import time

import pytest

from conftest import executable, wait_for

rclpy = pytest.importorskip('rclpy')

pytestmark = pytest.mark.integration

JOINTS = ('shoulder', 'elbow', 'wrist')
STEPS = 900                    # [sim periods] 0.9 s
ELBOW_R1 = 30.0


def _robot_file(tmp_path, extra_sim: str = '') -> str:
    """The prototype file plus one section for the robot (a real robot file would be this)."""
    import pathlib
    base = pathlib.Path(__file__).resolve().parents[1] / 'config' / 'dsdm_prototype.yaml'
    robot = tmp_path / 'robot.yaml'
    robot.write_text(base.read_text() + f'''
/**:
  ros__parameters:
    actuators: [shoulder, elbow, wrist]
    elbow:
      plant:
        r1: {ELBOW_R1}
    shoulder:
      sim:
        scenario: stiff_object
      driver:
        auto_downshift_on_contact: true
    wrist:
      sim:
        fault: feedback_dropout
        fault_time: 0.4
        fault_periods: 60
{extra_sim}''')
    return str(robot)


def _matched(probe, plugin):
    """Each reader of the test sees the driver's writer, and the driver its commands."""
    subs = list(probe.subs.values()) + ([plugin.sub] if plugin else [])
    return [lambda: all(s.get_publisher_count() >= 1 for s in subs),
            *([lambda: plugin.pub.get_subscription_count() >= 1] if plugin else [])]


class _Plugin:
    """JointStateTopicSystem's side of the two topics (module doc), in a thread of its own."""

    def __init__(self, node, commands, threshold: float = -1.0):
        from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
        from sensor_msgs.msg import JointState
        from dsdm_driver.joint_topic import JointCommandLayout
        from dsdm_driver.ros_io import PolledCallbackGroup, Waiter
        self.layout = JointCommandLayout(JOINTS)
        self.commands = commands                  # t -> {'<joint>/<itf>': value}
        self.threshold = threshold
        self.JointState = JointState
        group = PolledCallbackGroup()
        self.sub = node.create_subscription(JointState, 'robot_joint_states', lambda m: None,
                                            qos_profile_sensor_data, callback_group=group)
        self.pub = node.create_publisher(
            JointState, 'robot_joint_commands',
            QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE))
        self.guard = node.create_guard_condition(lambda: None, callback_group=group)
        self._waiter = Waiter(node.context, [self.sub], self.guard)
        self.states = []                          # (t, {name: (position, velocity, effort)})
        self.sent = []                            # (t, name, position, effort)
        self.skipped = 0                          # cycles the threshold suppressed
        self._run = True
        self._th = threading.Thread(target=self._loop, daemon=True)
        self._th.start()

    def _loop(self):
        from dsdm_driver.joint_topic import plugin_command_arrays
        while self._run:
            got = self.sub.handle.take_message(self.sub.msg_type, False)
            if got is None:
                self._waiter.wait(50_000_000)
                continue
            msg = got[0]
            t = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
            st = {n: (msg.position[i], msg.velocity[i], msg.effort[i])
                  for i, n in enumerate(msg.name)}
            self.states.append((t, st))
            cmd = self.commands(t)
            # the plugin's first write() runs before its read() has any message: its state
            # interfaces are still NaN, the sum is NaN, and the command goes out
            if self.threshold >= 0.0 and len(self.states) > 1:
                # write(): the summed |state - command| over the command interfaces
                diff = 0.0
                for key, value in cmd.items():
                    joint, itf = key.split('/')
                    s = st[joint][0 if itf == 'position' else 2]
                    if s == s:
                        diff += abs(s - value)
                if diff <= self.threshold:
                    self.skipped += 1
                    continue
            name, pos, vel, eff = plugin_command_arrays(self.layout.plugin_joints(), cmd)
            out = self.JointState(name=name, position=pos, velocity=vel, effort=eff)
            out.header.stamp = msg.header.stamp
            self.pub.publish(out)
            self.sent.append((t, name, pos, eff))

    def stop(self):
        self._run = False
        self.guard.trigger()
        self._th.join(5)


def _commands(t: float) -> dict:
    # elbow: slow in HS (0.75 rad/s at 0.3 s, below the HF top speed ~1 rad/s: a faster output
    # would defer the down-shift), then 1 N*m in HF
    return {'shoulder/effort': 0.46, 'elbow/effort': 1.0 if t >= 0.3 else 0.01,
            'wrist/effort': 0.0,
            'shoulder_mode/position': 1.0, 'elbow_mode/position': 2.0 if t >= 0.3 else 1.0,
            'wrist_mode/position': 1.0}


def _start_robot(procs, namespace, robot, steps=STEPS, driver_args=(), matched=()):
    """The driver, then (once `matched` - the test's readers and writers - see it: the whole
    lockstep run takes about a second, shorter than discovery on a busy host) the sim."""
    common = ['--ros-args', '-r', f'__ns:={namespace}', '-p', f'params_file:={robot}']
    drv = procs.start([executable('dsdm_driver', 'node'), *common,
                       '-p', 'driver.pacing:=feedback', '-p', 'use_sim_time:=true',
                       '-p', 'driver.feedback_wall_timeout:=60.0', *driver_args],
                      name='robot_driver')
    wait_for(lambda: all(m() for m in matched), 60, what="the driver's topics matched")
    time.sleep(0.5)          # both ends of each match (discovery runs both ways)
    sim = procs.start([executable('dsdm_sim_node', 'node'), '--max-steps', str(steps),
                       '--wait-for', 'robot_joint_states=1', *common,
                       '-p', 'sim.pacing:=lockstep'], name='robot_sim')
    return drv, sim


def test_three_joints_through_the_ros2_control_topics(procs, namespace, tmp_path, ros):
    from dsdm_driver import constants as K
    from dsdm_driver.qos import STATE_QOS
    from dsdm_msgs.msg import State
    from tools.probe import Probe
    robot = _robot_file(tmp_path)
    probe = Probe(namespace, {j: (State, f'{j}/dsdm/state', STATE_QOS) for j in JOINTS},
                  clock_topic='shoulder', node_name='robot_probe')
    plugin = _Plugin(probe.node, _commands)
    try:
        drv, sim = _start_robot(procs, namespace, robot, matched=_matched(probe, plugin))
        rc = procs.wait(sim, 120)
        assert rc == 0, procs.log(sim)[-3000:]
        wait_for(lambda: probe.count('shoulder') and
                 probe.last('shoulder')[0].header.stamp.sec * 1e9 +
                 probe.last('shoulder')[0].header.stamp.nanosec >= (STEPS - 5) * 1e6, 30,
                 what=f'the last states ({probe.count("shoulder")} so far; sim: '
                      f'{procs.log(sim)[-1500:]}; driver: {procs.log(drv)[-1500:]})')
        states = {j: probe.messages(j) for j in JOINTS}
    finally:
        plugin.stop()
        probe.close()
    log = procs.log(drv)
    assert 'configured from' in log and '3 actuators (shoulder, elbow, wrist)' in log, log

    def at(j, t):
        return next(s for s in states[j] if s.header.stamp.sec + s.header.stamp.nanosec * 1e-9
                    >= t - 1e-9)

    # the plugin's view: the state message lists the joints, then their mode joints
    t_last, last = plugin.states[-1]
    assert list(last) == ['shoulder', 'elbow', 'wrist', 'shoulder_mode', 'elbow_mode',
                          'wrist_mode'], list(last)
    assert all(math.isnan(last[f'{j}_mode'][1]) and math.isnan(last[f'{j}_mode'][2])
               for j in JOINTS)
    assert plugin.sent and all(len(p) == 3 and len(e) == 3 for _, _, p, e in plugin.sent)

    # shoulder: contact -> down-shift by itself; the mode joint reads 2 while 1 is commanded
    sh = states['shoulder']
    i_sync = next((i for i, s in enumerate(sh) if s.phase == K.PHASE_SYNCHRONIZING), None)
    assert i_sync is not None, [(s.phase, s.mode) for s in sh[::25]]
    hf = next((s for s in sh[i_sync:] if s.phase == K.PHASE_HIGH_FORCE), None)
    assert hf is not None, [s.phase for s in sh[i_sync::10]]
    t_hf = hf.header.stamp.sec + hf.header.stamp.nanosec * 1e-9
    assert 0.05 < t_hf < 0.5, t_hf             # the object is 0.3 rad away: ~0.07 s in HS
    after = [(t, st) for t, st in plugin.states if t > t_hf + 0.01]
    assert after and all(st['shoulder_mode'][0] == 2.0 for _, st in after)
    # in HS the 0.46 N*m at the output: tau_d = 0.46 / 23 on M1; in HF the same output torque
    hs = at('shoulder', 0.1)
    np_ok = pytest.approx
    assert hs.mode == K.MODE_HIGH_SPEED and hs.torque_commanded == np_ok(0.46 / 23.0, rel=1e-6)
    late = sh[-1]
    assert late.mode == K.MODE_HIGH_FORCE and late.torque_commanded == np_ok(0.46 / 474.0,
                                                                             rel=1e-6)
    assert late.output_torque == np_ok(0.46, rel=0.02)

    # elbow: its own ratio; HF through elbow_mode at 0.3 s
    el = states['elbow']
    assert at('elbow', 0.2).torque_commanded == np_ok(0.01 / ELBOW_R1, rel=1e-6)
    assert at('elbow', 0.2).mode == K.MODE_HIGH_SPEED
    el_hf = next((s for s in el if s.phase == K.PHASE_HIGH_FORCE and
                  s.header.stamp.sec + s.header.stamp.nanosec * 1e-9 > 0.3), None)
    assert el_hf is not None, [(s.phase, s.mode_commanded) for s in el[250::25]]
    assert el[-1].mode == K.MODE_HIGH_FORCE and el[-1].mode_commanded == K.MODE_HIGH_FORCE
    assert el[-1].torque_commanded == np_ok(1.0 / 474.0, rel=1e-6)

    # wrist: faulted by its own drive's silence; the others never faulted
    wr = states['wrist']
    assert wr[-1].phase == K.PHASE_FAULT and wr[-1].fault_code == K.FAULT_FEEDBACK_LOST, \
        (wr[-1].phase, wr[-1].fault)
    for j in ('shoulder', 'elbow'):
        assert all(s.phase != K.PHASE_FAULT for s in states[j]), j
    assert 'wrist: FAULT FEEDBACK_LOST' in log, log


def test_the_plugins_default_threshold_stops_a_held_command_and_is_reported(procs, namespace,
                                                                             tmp_path, ros):
    """With trigger_joint_command_threshold 1e-5 the plugin sends nothing once the states
    equal the commands (a held mode, an effort the driver reaches): the commands time out
    (command_timeout) and the driver says why, naming the threshold."""
    from tools.probe import Probe
    robot = _robot_file(tmp_path)
    probe = Probe(namespace, {}, node_name='robot_probe2')
    # no effort commanded (initial 0 = the state's 0), modes HS: only the first states differ
    plugin = _Plugin(probe.node, lambda t: {
        'shoulder/effort': 0.0, 'elbow/effort': 0.0, 'wrist/effort': 0.0,
        'shoulder_mode/position': 1.0, 'elbow_mode/position': 1.0,
        'wrist_mode/position': 1.0}, threshold=1e-5)
    try:
        drv, sim = _start_robot(procs, namespace, robot, steps=300,
                                matched=_matched(probe, plugin))
        assert procs.wait(sim, 120) == 0, procs.log(sim)[-3000:]
        wait_for(lambda: 'trigger_joint_command_threshold' in procs.log(drv), 30,
                 what="the driver's warning about the stopped command stream (sent "
                      f"{len(plugin.sent)}, skipped {plugin.skipped}, last state "
                      f"{plugin.states[-1] if plugin.states else None}): "
                      f"{procs.log(drv)[-2000:]}")
    finally:
        plugin.stop()
        probe.close()
    assert plugin.sent and plugin.skipped > 10 * len(plugin.sent), (len(plugin.sent),
                                                                     plugin.skipped)


def test_the_robot_wide_estop_takes_every_joint_to_its_fail_safe(procs, namespace, tmp_path,
                                                                   ros):
    """driver.estop_all_joints: wrist's fault (its drive silent at 0.4 s) faults shoulder and
    elbow too, with FAULT_ROBOT_ESTOP naming wrist."""
    from dsdm_driver import constants as K
    from dsdm_driver.qos import STATE_QOS
    from dsdm_msgs.msg import State
    from tools.probe import Probe
    robot = _robot_file(tmp_path)
    probe = Probe(namespace, {j: (State, f'{j}/dsdm/state', STATE_QOS) for j in JOINTS},
                  clock_topic='shoulder', node_name='robot_probe3')
    plugin = _Plugin(probe.node, _commands)
    try:
        drv, sim = _start_robot(procs, namespace, robot, steps=600,
                                driver_args=('-p', 'driver.estop_all_joints:=true'),
                                matched=_matched(probe, plugin))
        assert procs.wait(sim, 120) == 0, procs.log(sim)[-3000:]
        wait_for(lambda: all(probe.count(j) and probe.last(j)[0].phase == K.PHASE_FAULT
                             for j in JOINTS), 30, what='every joint faulted')
        last = {j: probe.last(j)[0] for j in JOINTS}
    finally:
        plugin.stop()
        probe.close()
    assert last['wrist'].fault_code == K.FAULT_FEEDBACK_LOST, last['wrist'].fault
    for j in ('shoulder', 'elbow'):
        assert last[j].fault_code == K.FAULT_ROBOT_ESTOP, (j, last[j].fault)
        assert 'robot e-stop: joint wrist faulted' in last[j].fault, last[j].fault
    log = procs.log(drv)
    assert 'shoulder: FAULT ROBOT_ESTOP' in log and 'elbow: FAULT ROBOT_ESTOP' in log, log


@pytest.mark.parametrize('arg, words', [
    ('elbw.plant.r1:=30.0', ('elbw.plant.r1', "'elbw' is not one of the actuators")),
    ('elbow.driver.control_rate:=500.0', ('elbow.driver.control_rate', 'one loop serves'))])
def test_a_typo_in_a_joint_key_refuses_to_configure_naming_it(procs, namespace, tmp_path, arg,
                                                              words):
    import subprocess
    robot = _robot_file(tmp_path)
    r = subprocess.run([executable('dsdm_driver', 'node'), '--ros-args', '-r',
                        f'__ns:={namespace}', '-p', f'params_file:={robot}', '-p', arg],
                       capture_output=True, text=True, timeout=60)
    out = r.stdout + r.stderr
    assert r.returncode == 2, out
    assert 'cannot configure' in out and all(w in out for w in words), out
    assert 'Traceback' not in out, out


def _threads_cpus(pid: int) -> dict:
    """{thread name (tid): its Cpus_allowed_list} of every thread of process `pid`."""
    out = {}
    for tid in os.listdir(f'/proc/{pid}/task'):
        try:
            with open(f'/proc/{pid}/task/{tid}/comm') as f:
                name = f.read().strip()
            with open(f'/proc/{pid}/task/{tid}/status') as f:
                cpus = next(x.split(':', 1)[1].strip() for x in f
                            if x.startswith('Cpus_allowed_list:'))
        except (OSError, StopIteration):
            continue                              # ended meanwhile
        out[f'{name} ({tid})'] = cpus
    return out


def test_three_joints_in_realtime_take_their_commands_and_wake_once_per_cycle(
        procs, namespace, tmp_path, ros):
    """Realtime pacing, nothing timed: the robot (elbow r1 30) against the realtime sim. Each
    joint takes its own dsdm/command (the driver reads them raw, cdr.COMMAND): the torque and
    mode reach that joint's controller only (State.torque_commanded, mode_commanded); no joint
    faults; and the loop waits about once per cycle for the three samples (/diagnostics
    loop_wakeups: the wait is on the joint whose sample came last; 1.84 per cycle on this
    machine when every arrival woke it). With driver.cpu_affinity and sim.cpu_affinity (what
    config/dsdm_robot.yaml sets) every thread of each process runs on its own CPU."""
    from diagnostic_msgs.msg import DiagnosticArray
    from dsdm_driver import constants as K
    from dsdm_driver.qos import COMMAND_QOS, STATE_QOS
    from dsdm_msgs.msg import Command, State
    from rclpy.qos import QoSProfile
    from tools.probe import Probe
    robot = tmp_path / 'robot_rt.yaml'
    robot.write_text(f'/**:\n  ros__parameters:\n    actuators: [{", ".join(JOINTS)}]\n'
                     f'    elbow:\n      plant:\n        r1: {ELBOW_R1}\n')
    topics = {j: (State, f'{j}/dsdm/state', STATE_QOS) for j in JOINTS}
    topics['diagnostics'] = (DiagnosticArray, '/diagnostics', QoSProfile(depth=10))
    probe = Probe(namespace, topics, clock_topic='shoulder', node_name='robot_probe_rt')
    pubs = {j: probe.node.create_publisher(Command, f'{j}/dsdm/command', COMMAND_QOS)
            for j in JOINTS}
    # (torque [N*m at the mode's motor], mode): each joint its own
    want = {'shoulder': (0.001, K.MODE_HIGH_SPEED), 'elbow': (0.002, K.MODE_HIGH_SPEED),
            'wrist': (0.003, K.MODE_HIGH_FORCE)}
    common = ['--ros-args', '-r', f'__ns:={namespace}', '--params-file', str(robot)]
    allowed = sorted(os.sched_getaffinity(0))
    sim_cpu, drv_cpu = allowed[0], allowed[-1]          # 0 and 1 here, as the robot file
    try:
        sim = procs.start([executable('dsdm_sim_node', 'node'), '--duration', '30', *common,
                           '-p', 'sim.pacing:=realtime', '-p', 'sim.effort_timeout:=10.0',
                           '-p', f"sim.cpu_affinity:='{sim_cpu}'"], name='robot_rt_sim')
        drv = procs.start([executable('dsdm_driver', 'node'), *common,
                           '-p', 'driver.pacing:=realtime',
                           '-p', 'driver.auto_downshift_on_contact:=false',
                           '-p', f"driver.cpu_affinity:='{drv_cpu}'"],
                          name='robot_rt_driver')

        def commanded():
            for j, (torque, mode) in want.items():
                m = Command(torque=torque, mode=mode)          # unstamped: applied now
                pubs[j].publish(m)
            return all(probe.count(j) and
                       (probe.last(j)[0].torque_commanded,
                        probe.last(j)[0].mode_commanded) == want[j] for j in JOINTS)
        wait_for(commanded, 60, what="each joint's own command in its State", interval=0.02)
        n0 = probe.count('diagnostics')

        def driver_status(start):
            found = [m for m in probe.messages('diagnostics', start)
                     if any('DSDM driver' in s.name for s in m.status)]
            return found[-1] if found else None
        wait_for(lambda: probe.count('diagnostics') >= n0 + 3 and driver_status(n0 + 2), 30,
                 what="two more of the driver's diagnostics")
        last = {j: probe.last(j)[0] for j in JOINTS}
        diag = driver_status(n0)
        pinned = {'driver': _threads_cpus(drv.pid), 'sim': _threads_cpus(sim.pid)}
    finally:
        probe.close()
    # every thread, the middleware's too (those started before the loop were moved, the
    # later ones inherit)
    assert set(pinned['driver'].values()) == {str(drv_cpu)}, pinned['driver']
    assert set(pinned['sim'].values()) == {str(sim_cpu)}, pinned['sim']
    assert len(pinned['driver']) > 5 and len(pinned['sim']) > 5, pinned
    for j in JOINTS:
        assert last[j].phase != K.PHASE_FAULT and last[j].fault_code == K.FAULT_NONE, \
            (j, last[j].fault, procs.log(drv)[-2000:])
    status = {s.name.rsplit(' ', 1)[-1]: {kv.key: kv.value for kv in s.values}
              for s in diag.status if f'{namespace}/' in s.name and 'DSDM driver' in s.name}
    assert set(status) == set(JOINTS), [s.name for s in diag.status]
    for j, kv in status.items():
        cycles, wakeups = int(kv['cycles']), int(kv['loop_wakeups'])
        assert cycles > 1000, (j, kv)
        assert wakeups <= 1.5 * cycles, (j, cycles, wakeups)
