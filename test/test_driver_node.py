"""The driver node (issue 4) against the real sim node, over DDS.

Lockstep runs (sim.pacing lockstep, driver.pacing feedback) are deterministic: every command is
published ahead of the sim clock, stamped with the instant it takes effect, and the driver applies
it at exactly that control step. To make discovery timing irrelevant, the probe (this process)
and the driver (autostart off) first find each other, the schedule's first commands go out, the
probe configures and activates the driver through its lifecycle services, and only then does the
sim start (it waits for its subscribers). Experiments begin at T0 = 1 s of sim time, at rest in
HIGH_SPEED.

The watchdog test for a killed sim runs in realtime pacing (the wall-clock case it is about).
Assertions are on sim time or on stamps, never on wall-clock speed. Figures (shift times) are
printed (pytest -s shows them) and attached to the test report as user properties.
"""
from __future__ import annotations

import math
import os
import re
import signal
import subprocess
import time

import pytest

from conftest import REPO, executable, wait_for

rclpy = pytest.importorskip('rclpy')

from tools.probe import Probe  # noqa: E402
from dsdm_sim_node.sim_params import load_defaults  # noqa: E402
from dsdm_driver.qos import HW_QOS, STATE_QOS  # noqa: E402

pytestmark = pytest.mark.integration

PP, DP, SP = load_defaults()
R2 = PP.r2
T0 = 1.0                      # [s sim] experiments start here (the driver is idle before)
HS, HF = 1, 2
NAN = math.nan
PHASE_DISABLED, PHASE_HS, PHASE_HF, PHASE_SYNC, PHASE_ENGAGING, PHASE_RELEASING, PHASE_FAULT = \
    range(7)


@pytest.fixture(scope='module')
def ros():
    rclpy.init()
    yield
    rclpy.try_shutdown()


def _truth_qos():
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)


def _stamp(m) -> float:
    return m.header.stamp.sec + m.header.stamp.nanosec * 1e-9


def _topics():
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import JointState
    from dsdm_msgs.msg import ActuatorEffort, ActuatorFeedback, SimTruth, State
    return {'state': (State, 'dsdm/state', STATE_QOS),
            'effort': (ActuatorEffort, 'dsdm/hw/effort', HW_QOS),
            'truth': (SimTruth, 'dsdm/sim/truth', _truth_qos()),
            'feedback': (ActuatorFeedback, 'dsdm/hw/feedback', HW_QOS),
            'diagnostics': (DiagnosticArray, '/diagnostics', _truth_qos()),
            'joint_states': (JointState, 'joint_states', _truth_qos())}


class Pair:
    """A sim process and a driver process in one namespace, plus the probe."""

    def __init__(self, procs, namespace, scenario='', duration=2.0, pacing='lockstep',
                 driver_params=(), sim_params=(), topics=('state', 'effort', 'truth')):
        self.procs = procs
        self.ns = namespace
        all_topics = _topics()
        self.probe = Probe(namespace, {k: all_topics[k] for k in topics},
                           clock_topic='state' if 'state' in topics else topics[0])
        self.lockstep = pacing == 'lockstep'
        self.sim_args = [executable('dsdm_sim_node', 'node')]
        if self.lockstep:
            self.sim_args += ['--duration', f'{duration:.3f}']
            # started after the probe (see start()): sample 0 once it listens to the sim
            waits = {'truth': 'dsdm/sim/truth=1', 'feedback': 'dsdm/hw/feedback=2'}
            for n in topics:
                if n in waits:
                    self.sim_args += ['--wait-for', waits[n]]
        self.sim_args += ['--ros-args', '-r', f'__ns:={namespace}',
                          '-p', f'sim.pacing:={"lockstep" if self.lockstep else "realtime"}']
        if scenario:
            self.sim_args += ['-p', f'sim.scenario:={scenario}']
        for kv in sim_params:
            self.sim_args += ['-p', kv]
        self.driver_args = [executable('dsdm_driver', 'node'), '--ros-args',
                            '-r', f'__ns:={namespace}',
                            '-p', f'driver.pacing:={"feedback" if self.lockstep else "realtime"}',
                            '-p', f'driver.autostart:={"false" if self.lockstep else "true"}']
        if self.lockstep:
            # the sim exits after --duration: no wall-clock feedback fault while we read
            self.driver_args += ['-p', 'use_sim_time:=true',
                                 '-p', 'driver.feedback_wall_timeout:=30.0']
        for kv in driver_params:
            self.driver_args += ['-p', kv]
        self.sim = self.driver = None

    def start(self, schedule=None, timeout=60.0):
        """Realtime: sim and driver (autostart) at once. Lockstep: the driver first; once the
        probe and the driver have found each other, the schedule is published and the driver
        configured and activated; only then does the sim start. (The driver answers the
        feedback from configure on, so a sim started earlier would run, inactive driver and
        all, while the activation is still on its way: under load, past T0.)"""
        pr = self.probe
        if not self.lockstep:
            self.sim = self.procs.start(self.sim_args, name='sim')
        self.driver = self.procs.start(self.driver_args, name='driver')
        sim_topics = [n for n in pr.subs if n in ('truth', 'feedback')]
        wait_for(lambda: (pr.cmd_pub.get_subscription_count() > 0 and
                          (pr.clock_topic in sim_topics or
                           pr.subs[pr.clock_topic].get_publisher_count() > 0)) or self._died(),
                 timeout, what='the probe and the driver to discover each other')
        assert not self._died(), self.logs()
        if schedule:
            pr.handshake(f'{self.ns}/dsdm_driver')   # no command of the burst may be lost
            pr.play(schedule)
        if self.lockstep:
            from lifecycle_msgs.msg import Transition
            for tid in (Transition.TRANSITION_CONFIGURE, Transition.TRANSITION_ACTIVATE):
                assert self.change_state(tid), self.logs()
            self.sim = self.procs.start(self.sim_args, name='sim')
        wait_for(lambda: all(pr.subs[n].get_publisher_count() > 0 for n in sim_topics) or
                 self._died(), timeout, what='the probe to discover the sim')
        assert not self._died(), self.logs()
        return self

    def assert_schedule_applied(self, schedule, states) -> None:
        """Each segment of `schedule` (within the limits) is in force in the State stamped at
        its start, with the driver active: no command was lost or applied late."""
        by_stamp = {round(_stamp(s), 6): s for s in states}
        checked = 0
        for t, torque, mode, _ in schedule:
            s = by_stamp.get(round(t, 6))
            if s is None:
                assert t > _stamp(states[-1]), f'no State stamped {t} s'
                continue                               # after the end of the run
            checked += 1
            assert s.phase != PHASE_DISABLED, f'the driver is not active at t = {t} s: {s}'
            assert (s.mode_commanded, s.torque_commanded) == (mode, pytest.approx(torque)), (
                f'the command for t = {t} s ({torque} N*m, mode {mode}) is not in force at t: '
                f'mode {s.mode_commanded}, {s.torque_commanded} N*m')
        assert checked, 'no segment start within the run'

    def change_state(self, transition_id) -> bool:
        return self.probe.change_state(f'{self.ns}/dsdm_driver', transition_id)

    def _died(self):
        # a lockstep sim exits by itself after --duration
        return any(p is not None and p.poll() is not None and (p is self.driver or
                                                               not self.lockstep)
                   for p in (self.sim, self.driver))

    def wait_sim_done(self, timeout=120.0):
        """Lockstep: the sim exits after --duration; give the recorder a moment to drain."""
        self.sim.wait(timeout)
        assert self.sim.returncode == 0, self.logs()
        time.sleep(0.3)

    def logs(self):
        out = []
        for p in (self.sim, self.driver):
            if p is not None:
                out.append(self.procs.log(p)[-3000:])
        return '\n----\n'.join(out)

    def close(self):
        if self.probe is None:
            return
        try:
            if self.driver is not None and self.driver.poll() is None:
                self.procs.stop(self.driver)
        finally:
            self.probe.close()
            self.probe = None


@pytest.fixture
def pair_factory(procs, namespace, ros):
    made = []

    def make(*args, **kw):
        p = Pair(procs, namespace + f'_{len(made)}', *args, **kw)
        made.append(p)
        return p
    yield make
    for p in made:
        p.close()


def constant(torque, mode=HS, t_start=T0, t_end=None, impulse=NAN):
    seg = [(t_start, torque, mode, impulse)]
    if t_end is not None:
        seg.append((t_end, torque, mode, impulse))
    return seg


def _report(record_property, **figures):
    for k, v in figures.items():
        record_property(k, v)
    print('  ' + ', '.join(f'{k}={v:.4g}' if isinstance(v, float) else f'{k}={v}'
                           for k, v in figures.items()))


# ------------------------------------------------------------------------------------------------
def test_help_lists_every_driver_parameter():
    r = subprocess.run([executable('dsdm_driver', 'node'), '--help'], capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 0 and 'usage' in r.stdout.lower()
    for name in ('params_file', 'driver.pacing', 'driver.sync_timeout_policy',
                 'driver.feedback_wall_timeout', 'plant.brake_engage_delay'):
        assert name in r.stdout
    assert 'Traceback' not in r.stdout + r.stderr


@pytest.mark.parametrize('pattern,replacement,key', [
    (r'\n      w_eps: [^\n]*', '\n      w_eps: -3.0', 'driver.w_eps'),             # range
    (r'\n      r2: [^\n]*', '\n      r2: 20.0', 'plant.r2'),                    # r2 < r1
    (r'\n      pacing: "realtime"[^\n]*', '\n      pacing: "sometimes"', 'driver.pacing'),
    (r'\n      sync_gain: [^\n]*', '', 'driver.sync_gain'),                       # missing
    (r'\n      w_eps: [^\n]*', '\n      w_eps: "ten"', 'driver.w_eps'),            # type
])
def test_bad_parameter_file_refuses_to_configure_and_names_the_key(tmp_path, pattern,
                                                                   replacement, key):
    import re
    src = open(os.path.join(REPO, 'config', 'dsdm_prototype.yaml')).read()
    edited, n = re.subn(pattern, replacement, src, count=1)
    assert n == 1
    bad = tmp_path / 'bad.yaml'
    bad.write_text(edited)
    r = subprocess.run([executable('dsdm_driver', 'node'), '--ros-args', '-r',
                        f'__ns:=/badfile{os.getpid()}', '-p', f'params_file:={bad}'],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2, r.stdout + r.stderr
    assert key in r.stderr, r.stderr
    assert 'Traceback' not in r.stdout + r.stderr


# ------------------------------------------------------------------------------------------------
# The seed's three contact experiments: from rest in HS, constant tau_d, contact-triggered shift.
TAU_D = 0.02
EXPERIMENTS = {
    # scenario: (sim seconds after T0, max contact->engaged [s] or None, static torque check)
    'stiff_object': (1.0, 0.030, False),
    'fixed_ground': (1.0, 0.030, True),
    'compliant_object': (2.6, None, True),
}


@pytest.mark.parametrize('scenario', list(EXPERIMENTS))
def test_contact_experiment_downshifts(pair_factory, scenario, record_property):
    span, max_shift, static = EXPERIMENTS[scenario]
    schedule = constant(TAU_D, HS, T0, T0 + span)
    pair = pair_factory(scenario, duration=T0 + span).start(schedule)
    pair.wait_sim_done()
    pr = pair.probe
    pair.assert_schedule_applied(schedule[:1], pr.messages('state'))
    states, truth = pr.messages('state'), pr.messages('truth')
    assert truth and _stamp(truth[0]) < T0 - 0.1, 'truth recording started too late'
    # the run is the deterministic experiment: at rest in HS when tau_d starts, at T0
    s0 = next(s for s in states if _stamp(s) >= T0 - 1e-9)
    assert abs(_stamp(s0) - T0) < 1e-6 and s0.torque_commanded == TAU_D, s0
    assert s0.phase == PHASE_HS and abs(s0.output_velocity) < 1e-6
    # true contact instant and brake lock instant
    first = next(m for m in truth if m.contact)
    t_contact = first.last_contact_time
    locks = [m for m in truth if m.brake_engaged and _stamp(m) > T0]
    assert locks, f'the brake never engaged\n{pair.logs()}'
    t_lock = locks[0].last_brake_lock_time
    assert t_contact < t_lock
    shift = t_lock - t_contact
    # |w1| < w_eps at the lock: the last true sample before it (the lock map needs w1 ~ 0)
    before = [m for m in truth if _stamp(m) <= t_lock]
    w1_at_lock = before[-1].m1_velocity
    assert abs(w1_at_lock) < DP.w_eps
    # the driver's own view
    hf = [s for s in states if s.phase == PHASE_HF and _stamp(s) > T0]
    assert hf and hf[0].contact_detected is False
    detected = next(s for s in states if s.contact_detected)
    assert all(s.fault == '' for s in states)
    # never a brake request while M1 turns (outside the fail-safe phases)
    for s in states:
        if s.brake_requested and s.phase in (PHASE_SYNC, PHASE_ENGAGING, PHASE_HS):
            assert abs(s.m1_velocity) < DP.w_eps, s
    end = truth[-1]
    figures = dict(contact_time=t_contact, detection_delay=_stamp(detected) - t_contact,
                   contact_to_engaged=shift, w1_at_lock=w1_at_lock,
                   driver_shift_duration=hf[-1].last_shift_duration,
                   final_contact_torque=-end.contact_torque)
    if max_shift is not None:
        assert shift <= max_shift, figures
    if static:
        # the static contact torque settles at R2*tau_d (within 5 %)
        tail = [-m.contact_torque for m in truth if _stamp(m) > _stamp(end) - 0.2]
        mean = sum(tail) / len(tail)
        figures['static_contact_torque'] = mean
        assert mean == pytest.approx(R2 * TAU_D, rel=0.05), figures
    else:
        # the heavy object is pushed along in HF (HS could not move it)
        at_lock = next(m for m in truth if _stamp(m) >= t_lock)
        figures['object_pushed'] = end.object_position - at_lock.object_position
        assert figures['object_pushed'] > 0.3 and end.object_velocity > 0.1, figures
        # pushing: the actuator delivers what M2 can at that speed, against kinetic friction
        assert -end.contact_torque > 3.0 * 0.95
    _report(record_property, **figures)


# ------------------------------------------------------------------------------------------------
def _constant_speed_schedule(t_shift):
    # accelerate to ~1 rad/s (R1*0.003 N*m on 0.004 kg*m^2 for 58 ms), then about the torque
    # that holds it in HS; at t_shift ask for HF with the torque that holds it in HF
    # (b_HF*w_o/R2, b_HF = b_o + R2^2 b2 = 0.856 N*m*s/rad)
    from dsdm_driver.model import DsdmModel
    b_hf = DsdmModel(PP).b_hf
    return [(T0, 0.003, HS, NAN), (T0 + 0.058, 0.0002, HS, NAN),
            (t_shift, b_hf * 1.0 / R2, HF, NAN), (t_shift + 0.3, b_hf * 1.0 / R2, HF, NAN)]


def test_constant_speed_downshift_prep_on_vs_off(pair_factory, record_property):
    """Commanded down-shift at ~1 rad/s in free motion, with and without the preparation
    controller. With it, w1 is already ~0 (M2 carries the speed), so the shift is the brake's
    engage delay (15 ms) plus one sample. Without it, M2 must first spin up from rest to
    R2*(w_o - w_eps/R1) = 270 rad/s through the nullspace; its rotor alone (I2 = 9.64e-7 kg*m^2)
    at up to stall torque reaches that in ~17 ms (time constant I2/(stall/no_load + b2) =
    16 ms towards its 496 rad/s top speed), so request->engaged is ~2x longer, not 5x. The 5x of
    the authors' hardware (immediate vs 250-280 ms) is not reachable with these parameters: the
    ratio is (t_sync + 16 ms)/16 ms, and t_sync is long only when M2 must reach near its top
    speed (w_o -> 1.48 rad/s), where the preparation controller itself can no longer hold
    |w1| < w_eps against the encoder noise either; the best ratio over speeds is ~3x."""
    t_shift = T0 + 0.6
    results = {}
    for prep in (True, False):
        schedule = _constant_speed_schedule(t_shift)
        pair = pair_factory('free_motion', duration=t_shift + 0.3, driver_params=(
            f'driver.preparation_enabled:={"true" if prep else "false"}',
            'driver.auto_downshift_on_contact:=false')).start(schedule)
        pair.wait_sim_done()
        states = pair.probe.messages('state')
        pair.assert_schedule_applied(schedule, states)
        at = next(s for s in states if _stamp(s) >= t_shift)
        assert at.phase in (PHASE_SYNC, PHASE_ENGAGING), at
        before = next(s for s in states if _stamp(s) >= t_shift - 0.001)
        end = states[-1]
        assert end.phase == PHASE_HF and end.shift_count >= 1, end
        hf = next(s for s in states if s.phase == PHASE_HF and _stamp(s) > t_shift)
        results[prep] = dict(shift=hf.last_shift_duration, sync=hf.last_sync_duration,
                             w_o=before.output_velocity, w1=before.m1_velocity)
        pair.close()
    on, off = results[True], results[False]
    ratio = off['shift'] / on['shift']
    _report(record_property, prep_on_shift=on['shift'], prep_off_shift=off['shift'],
            ratio=ratio, speed=on['w_o'], w1_prep_on=on['w1'], w1_prep_off=off['w1'])
    # about the same speed (the viscous drag differs: M1's in one case, M2's in the other)
    assert 0.85 < on['w_o'] < 1.2 and 0.85 < off['w_o'] < 1.2
    assert abs(on['w1']) < DP.w_eps < abs(off['w1'])
    assert on['sync'] <= 0.001                                     # brake requested at once
    assert on['shift'] <= PP.brake_engage_delay + 0.0025
    assert ratio >= 1.8


# ------------------------------------------------------------------------------------------------
def test_bad_commands_during_motion_are_rejected_or_clamped(pair_factory):
    from dsdm_driver.model import saturate_motor_torque
    t_end = T0 + 0.5
    pair = pair_factory('free_motion', duration=t_end).start(constant(0.003, HS, T0, t_end))
    pr = pair.probe
    assert pr.wait_sim_time(T0 + 0.1, 60.0), pair.logs()
    bad = [(math.nan, HS), (math.inf, HS), (-math.inf, HF), (0.003, 0), (0.003, 3),
           (0.003, 255)]
    for torque, mode in bad:
        pr.send_command(NAN, torque, mode)                        # unstamped: apply now
    t_clamp = round(pr.sim_now + 0.05, 3)
    pr.send_command(t_clamp, 1e9, HS)                             # ahead: applied at t_clamp
    pr.send_command(t_clamp + 0.005, -1e9, HF)
    pr.send_command(t_clamp + 0.010, 0.003, HS)
    pair.wait_sim_done()
    states, efforts = pr.messages('state'), pr.messages('effort')
    for e in efforts:
        assert math.isfinite(e.m1_torque) and math.isfinite(e.m2_torque), e
        assert abs(e.m1_torque) <= DP.m1_torque_limit * (1 + 1e-12), e
        assert abs(e.m2_torque) <= DP.m2_torque_limit * (1 + 1e-12), e
    end = states[-1]
    assert end.rejected_commands == len(bad)
    assert end.clamped_commands == 2
    assert end.fault == '' and end.phase in (PHASE_HS, PHASE_SYNC, PHASE_ENGAGING, PHASE_HF)
    assert _stamp(end) >= t_end - 0.002                           # it kept running
    clamped = [s for s in states if abs(_stamp(s) - t_clamp) < 0.0005]
    assert clamped and clamped[0].torque_commanded == pytest.approx(DP.m1_torque_limit)
    # the drive got torques it can apply (the driver's envelope = the drive's)
    for s in states:
        if s.torque_enabled and s.phase == PHASE_HS:
            assert saturate_motor_torque(s.m1_torque, s.m1_velocity, PP.m1_stall_torque,
                                         PP.m1_no_load_speed) == pytest.approx(s.m1_torque)


def test_command_watchdog_zeroes_tau_d(pair_factory, record_property):
    t_last = T0 + 0.3
    pair = pair_factory('free_motion', duration=t_last + 0.4).start(
        constant(0.002, HS, T0, t_last))
    pair.wait_sim_done()
    states = pair.probe.messages('state')
    live = [s for s in states if T0 <= _stamp(s) <= t_last]
    assert live and not any(s.command_stale for s in live)
    stale = next(s for s in states if _stamp(s) > t_last and s.command_stale)
    delay = _stamp(stale) - t_last
    _report(record_property, stale_after=delay)
    assert DP.command_timeout - 1e-9 <= delay <= DP.command_timeout + 0.005
    assert stale.torque_commanded == 0.0 and stale.mode_commanded == HS
    assert stale.phase == PHASE_HS and stale.fault == ''
    after = [s for s in states if _stamp(s) >= _stamp(stale)]
    assert all(s.torque_commanded == 0.0 and s.command_stale for s in after)


# ------------------------------------------------------------------------------------------------
FB_TIMEOUT_RT = 0.03   # [s] realtime test: above the scheduling stalls of a shared 2-core VM


def _running_in_hs(pr, ns, tries=3):
    """Wait until the driver runs in HS. The realtime sim stalls for tens of ms at start-up
    (it builds its plant configurations on first use), which the driver rightly reports as
    missing feedback: such a start-up fault is cleared here, before anything is measured."""
    from std_srvs.srv import Trigger
    for _ in range(tries):
        try:
            wait_for(lambda: pr.last('state')[0].phase in (PHASE_HS, PHASE_FAULT)
                     if pr.count('state') else False, 30, what='the driver running')
        except AssertionError:
            break
        if pr.last('state')[0].phase == PHASE_HS:
            time.sleep(0.3)
            if pr.last('state')[0].phase == PHASE_HS:
                return
        pr.call(Trigger, f'{ns}/dsdm_driver/clear_fault', Trigger.Request())
        time.sleep(0.2)
    raise AssertionError(f"driver not running in HS: {pr.last('state')}")


# The goal, fault within feedback_timeout + 5 ms, is a wall-clock figure: it is measured
# over repeated kills by `make bench` (bench/watchdog.py), not asserted here, where a scheduling
# stall of the shared 2-core VM (up to ~90 ms measured by the bench's C loop) may land on it.
# This test bounds it loosely: the fault comes from the watchdog, not from something later.
FAULT_SLACK_RT = 0.1   # [s]


@pytest.mark.flaky(reruns=2)
def test_realtime_watchdog_fault_and_clear(pair_factory, record_property):
    """Realtime pacing on both sides. The sim is killed: FAULT, zero torque and the brake
    engaged feedback_timeout (+ FAULT_SLACK_RT) after its last feedback; ~/clear_fault is
    refused while the feedback is missing and recovers once a sim runs again. Also: diagnostics at 1 Hz,
    ~/enable, lifecycle deactivate, a runtime parameter change."""
    from dsdm_msgs.msg import ActuatorFeedback  # noqa: F401
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters
    from std_srvs.srv import SetBool, Trigger
    # sim.effort_timeout: the sim node (as of this writing) dies when its effort watchdog
    # trips at start-up before the driver is heard and then logs the stream's return
    pair = pair_factory('', pacing='realtime', sim_params=('sim.effort_timeout:=10.0',),
                        driver_params=(f'driver.feedback_timeout:={FB_TIMEOUT_RT}',
                                       # the realtime sim's velocity estimate spikes when its
                                       # loop skips periods (one finite difference over several
                                       # periods): that looks like a contact; not tested here
                                       'driver.auto_downshift_on_contact:=false'),
                        topics=('state', 'effort', 'feedback', 'diagnostics', 'joint_states'))
    pair.start()
    pr = pair.probe
    ns = pair.ns
    wall_sched = [(time.time(), 0.001, HS, NAN), (time.time() + 600, 0.001, HS, NAN)]
    pr.play(wall_sched, lead=0.05, resend=0.02, clock='wall')
    _running_in_hs(pr, ns)
    wait_for(lambda: pr.count('diagnostics') >= 2, 10, what='two diagnostics messages')
    diag = pr.messages('diagnostics')[-1].status[0]
    keys = {kv.key: kv.value for kv in diag.values}
    for k in ('achieved_rate_hz', 'period_jitter_std', 'overruns', 'compute_p50', 'compute_p99',
              'fault', 'shift_count', 'rejected_commands', 'late_fraction'):
        assert k in keys, keys
    assert float(keys['achieved_rate_hz']) > 0.0 and keys['loop_running'] == 'true'
    js = pr.last('joint_states', 5)
    assert js and all(list(m.name) == [DP.joint_name] for m in js)
    assert len(js[-1].position) == len(js[-1].velocity) == len(js[-1].effort) == 1
    # runtime parameters: validated, applied
    def set_param(name, value):
        req = SetParameters.Request(parameters=[Parameter(
            name=name, value=ParameterValue(type=ParameterType.PARAMETER_DOUBLE,
                                            double_value=value))])
        return pr.call(SetParameters, f'{ns}/dsdm_driver/set_parameters', req).results[0]
    bad = set_param('driver.w_eps', -1.0)
    assert not bad.successful and 'w_eps' in bad.reason
    assert set_param('driver.preparation_gain', 25.0).successful
    # ~/enable false -> fail-safe; true -> running again
    r = pr.call(SetBool, f'{ns}/dsdm_driver/enable', SetBool.Request(data=False))
    assert r.success
    wait_for(lambda: any(not e.torque_enabled and e.brake_requested and e.m1_torque == 0.0
                         for e in pr.last('effort', 20)), 5, what='fail-safe efforts')
    assert pr.call(SetBool, f'{ns}/dsdm_driver/enable', SetBool.Request(data=True)).success
    _running_in_hs(pr, ns)
    assert pr.last('effort')[0].torque_enabled
    # kill the sim
    assert pr.last('state')[0].phase != PHASE_FAULT, pr.last('state')
    n_state = pr.count('state')
    os.killpg(pair.sim.pid, signal.SIGKILL)
    pair.sim.wait(5)
    t_kill = time.time()
    wait_for(lambda: any(s.phase == PHASE_FAULT for s in pr.last('state', 20)), 5,
             what='FAULT after the sim was killed')
    time.sleep(0.1)
    # The reaction as the driver measured it: the silence its watchdog saw when it faulted
    # ("no feedback for X ms"). The probe's own view (last feedback -> first fail-safe effort
    # it received) is reported only: this probe keeps 10 samples per topic (deeper, its Python
    # executor loads the 2-core VM enough to stall the realtime pair), so when it falls behind
    # it drops samples and that figure is inflated (3 s seen once in CI).
    fault = next(s for s in pr.messages('state', n_state) if s.phase == PHASE_FAULT)
    m = re.search(r'no feedback for ([0-9.]+) ms', fault.fault)
    assert m, fault.fault
    silence = float(m.group(1)) * 1e-3
    fb = pr.messages('feedback')
    last_fb = _stamp(fb[-1])
    assert last_fb <= t_kill + 0.001
    efforts = pr.messages('effort')
    failsafe = next(e for e in efforts if _stamp(e) > last_fb and not e.torque_enabled)
    _report(record_property, fault_after_silence=silence,
            probe_last_feedback_to_failsafe=_stamp(failsafe) - last_fb)
    assert FB_TIMEOUT_RT <= silence <= FB_TIMEOUT_RT + FAULT_SLACK_RT
    assert failsafe.brake_requested and failsafe.m1_torque == 0.0 and failsafe.m2_torque == 0.0
    later = [e for e in efforts if _stamp(e) > _stamp(failsafe)]
    assert later and all(not e.torque_enabled and e.brake_requested and e.m1_torque == 0.0 and
                         e.m2_torque == 0.0 for e in later)
    # clear refused while the feedback is missing
    r = pr.call(Trigger, f'{ns}/dsdm_driver/clear_fault', Trigger.Request())
    assert not r.success and 'missing' in r.message
    # a sim again: clear_fault recovers
    pair.sim = pair.procs.start(pair.sim_args, name='sim2')
    n_fb = pr.count('feedback')
    wait_for(lambda: pr.count('feedback') > n_fb + 100, 30, what='feedback from the new sim')
    # the new process stalls while it warms up (the driver may see a gap > feedback_timeout
    # then, and refuse): retried for a few seconds
    deadline = time.monotonic() + 10.0
    while True:
        r = pr.call(Trigger, f'{ns}/dsdm_driver/clear_fault', Trigger.Request())
        if r.success or time.monotonic() > deadline:
            break
        time.sleep(0.1)
    assert r.success, r.message
    wait_for(lambda: pr.last('state')[0].phase not in (PHASE_FAULT, PHASE_DISABLED), 5,
             what='running after clear_fault')
    assert pr.last('effort')[0].torque_enabled
    # lifecycle deactivate: the fail-safe goes out at once
    from lifecycle_msgs.msg import Transition
    n_eff = pr.count('effort')
    assert pair.change_state(Transition.TRANSITION_DEACTIVATE)
    wait_for(lambda: any(not e.torque_enabled and e.brake_requested
                         for e in pr.messages('effort', n_eff)), 2,
             what='fail-safe effort after deactivate')
    pr.stop_playing()
    pair.procs.stop(pair.sim)
