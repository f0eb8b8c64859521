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

from tools.pair import (DP, HF, HS, NAN, PHASE_DISABLED, PHASE_ENGAGING,  # noqa: E402
                        PHASE_FAULT, PHASE_HF, PHASE_HS, PHASE_SYNC, PP, T0, constant, report,
                        stamp)

pytestmark = pytest.mark.integration

R2 = PP.r2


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
    assert truth and stamp(truth[0]) < T0 - 0.1, 'truth recording started too late'
    # the run is the deterministic experiment: at rest in HS when tau_d starts, at T0
    s0 = next(s for s in states if stamp(s) >= T0 - 1e-9)
    assert abs(stamp(s0) - T0) < 1e-6 and s0.torque_commanded == TAU_D, s0
    assert s0.phase == PHASE_HS and abs(s0.output_velocity) < 1e-6
    # true contact instant and brake lock instant
    first = next(m for m in truth if m.contact)
    t_contact = first.last_contact_time
    locks = [m for m in truth if m.brake_engaged and stamp(m) > T0]
    assert locks, f'the brake never engaged\n{pair.logs()}'
    t_lock = locks[0].last_brake_lock_time
    assert t_contact < t_lock
    shift = t_lock - t_contact
    # |w1| < w_eps at the lock: the last true sample before it (the lock map needs w1 ~ 0)
    before = [m for m in truth if stamp(m) <= t_lock]
    w1_at_lock = before[-1].m1_velocity
    assert abs(w1_at_lock) < DP.w_eps
    # the driver's own view
    hf = [s for s in states if s.phase == PHASE_HF and stamp(s) > T0]
    assert hf and hf[0].contact_detected is False
    detected = next(s for s in states if s.contact_detected)
    assert all(s.fault == '' for s in states)
    # never a brake request while M1 turns (outside the fail-safe phases)
    for s in states:
        if s.brake_requested and s.phase in (PHASE_SYNC, PHASE_ENGAGING, PHASE_HS):
            assert abs(s.m1_velocity) < DP.w_eps, s
    end = truth[-1]
    figures = dict(contact_time=t_contact, detection_delay=stamp(detected) - t_contact,
                   contact_to_engaged=shift, w1_at_lock=w1_at_lock,
                   driver_shift_duration=hf[-1].last_shift_duration,
                   final_contact_torque=-end.contact_torque)
    if max_shift is not None:
        assert shift <= max_shift, figures
    if static:
        # the static contact torque settles at R2*tau_d (within 5 %)
        tail = [-m.contact_torque for m in truth if stamp(m) > stamp(end) - 0.2]
        mean = sum(tail) / len(tail)
        figures['static_contact_torque'] = mean
        assert mean == pytest.approx(R2 * TAU_D, rel=0.05), figures
    else:
        # the heavy object is pushed along in HF (HS could not move it)
        at_lock = next(m for m in truth if stamp(m) >= t_lock)
        figures['object_pushed'] = end.object_position - at_lock.object_position
        assert figures['object_pushed'] > 0.3 and end.object_velocity > 0.1, figures
        # pushing: the actuator delivers what M2 can at that speed, against kinetic friction
        assert -end.contact_torque > 3.0 * 0.95
    report(record_property, **figures)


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
    schedule = _constant_speed_schedule(t_shift)
    # both pairs at once (each in its namespace; lockstep waits on round trips, not on the CPU)
    pairs = {prep: pair_factory('free_motion', duration=t_shift + 0.3, driver_params=(
        f'driver.preparation_enabled:={"true" if prep else "false"}',
        'driver.auto_downshift_on_contact:=false')).start(schedule) for prep in (True, False)}
    for prep, pair in pairs.items():
        pair.wait_sim_done()
        states = pair.probe.messages('state')
        pair.assert_schedule_applied(schedule, states)
        at = next(s for s in states if stamp(s) >= t_shift)
        assert at.phase in (PHASE_SYNC, PHASE_ENGAGING), at
        before = next(s for s in states if stamp(s) >= t_shift - 0.001)
        end = states[-1]
        assert end.phase == PHASE_HF and end.shift_count >= 1, end
        hf = next(s for s in states if s.phase == PHASE_HF and stamp(s) > t_shift)
        results[prep] = dict(shift=hf.last_shift_duration, sync=hf.last_sync_duration,
                             w_o=before.output_velocity, w1=before.m1_velocity)
        pair.close()
    on, off = results[True], results[False]
    ratio = off['shift'] / on['shift']
    report(record_property, prep_on_shift=on['shift'], prep_off_shift=off['shift'],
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
    assert stamp(end) >= t_end - 0.002                           # it kept running
    clamped = [s for s in states if abs(stamp(s) - t_clamp) < 0.0005]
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
    live = [s for s in states if T0 <= stamp(s) <= t_last]
    assert live and not any(s.command_stale for s in live)
    stale = next(s for s in states if stamp(s) > t_last and s.command_stale)
    delay = stamp(stale) - t_last
    report(record_property, stale_after=delay)
    assert DP.command_timeout - 1e-9 <= delay <= DP.command_timeout + 0.005
    assert stale.torque_commanded == 0.0 and stale.mode_commanded == HS
    assert stale.phase == PHASE_HS and stale.fault == ''
    after = [s for s in states if stamp(s) >= stamp(stale)]
    assert all(s.torque_commanded == 0.0 and s.command_stale for s in after)


# ------------------------------------------------------------------------------------------------
FB_TIMEOUT_RT = 0.03   # [s] realtime test: above the scheduling stalls of a shared 2-core VM


def _running_in_hs(pr, ns, tries=3, steady=200):
    """Wait until the driver runs in HS, `steady` states in a row. The realtime sim stalls for
    tens of ms at start-up (it builds its plant configurations on first use), which the
    driver rightly reports as missing feedback: such a start-up fault is cleared here, before
    anything is measured."""
    from std_srvs.srv import Trigger

    def settled():
        last = pr.last('state', steady) if pr.count('state') >= steady else []
        if last and last[-1].phase == PHASE_FAULT:
            return 'fault'
        return len(last) == steady and all(s.phase == PHASE_HS for s in last) and 'hs'
    for _ in range(tries):
        try:
            if wait_for(settled, 30, interval=0.1, what='the driver running') == 'hs':
                return
        except AssertionError:
            break
        pr.call(Trigger, f'{ns}/dsdm_driver/clear_fault', Trigger.Request())
    raise AssertionError(f"driver not running in HS: {pr.last('state')}")


# The goal, fault within feedback_timeout + 5 ms, is a wall-clock figure: it is measured
# over repeated kills by `make bench` (bench/watchdog.py), not asserted here, where a scheduling
# stall of the shared 2-core VM (up to ~90 ms measured by the bench's C loop) may land on it.
# This test bounds it loosely: the fault comes from the watchdog, not from something later.
FAULT_SLACK_RT = 0.1   # [s]


def _realtime_pair(pair_factory, topics=('state', 'effort', 'feedback')):
    """A realtime sim + driver pair running in HS at 0.001 N*m (wall-clock schedule)."""
    # sim.effort_timeout: the sim node (as of this writing) dies when its effort watchdog
    # trips at start-up before the driver is heard and then logs the stream's return
    pair = pair_factory('', pacing='realtime', sim_params=('sim.effort_timeout:=10.0',),
                        driver_params=(f'driver.feedback_timeout:={FB_TIMEOUT_RT}',
                                       # the realtime sim's velocity estimate spikes when its
                                       # loop skips periods (one finite difference over several
                                       # periods): that looks like a contact; not tested here
                                       'driver.auto_downshift_on_contact:=false'),
                        topics=topics)
    pair.start()
    wall_sched = [(time.time(), 0.001, HS, NAN), (time.time() + 600, 0.001, HS, NAN)]
    pair.probe.play(wall_sched, lead=0.05, resend=0.02, clock='wall')
    _running_in_hs(pair.probe, pair.ns)
    return pair


def test_realtime_diagnostics_parameters_enable_and_deactivate(pair_factory):
    """Realtime pacing, nothing timed: diagnostics at 1 Hz with the loop's figures and every
    counter, joint_states, runtime parameters validated and applied, ~/enable, and the
    fail-safe at once on lifecycle deactivate."""
    from lifecycle_msgs.msg import Transition
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters
    from std_srvs.srv import SetBool

    from dsdm_driver.counters import COUNTERS
    pair = _realtime_pair(pair_factory, ('state', 'effort', 'diagnostics', 'joint_states'))
    pr, ns = pair.probe, pair.ns
    wait_for(lambda: pr.count('diagnostics') >= 2, 10, what='two diagnostics messages')
    diag = pr.messages('diagnostics')[-1].status[0]
    keys = {kv.key: kv.value for kv in diag.values}
    for k in ('achieved_rate_hz', 'period_jitter_std', 'overruns', 'compute_p50', 'compute_p99',
              'fault', 'fault_code', 'late_fraction', *(e.name for e in COUNTERS)):
        assert k in keys, keys
    assert float(keys['achieved_rate_hz']) > 0.0 and keys['loop_running'] == 'true'
    js = pr.last('joint_states', 5)
    assert js and all(list(m.name) == [DP.joint_name] for m in js)
    assert len(js[-1].position) == len(js[-1].velocity) == len(js[-1].effort) == 1

    def set_param(name, value):
        req = SetParameters.Request(parameters=[Parameter(
            name=name, value=ParameterValue(type=ParameterType.PARAMETER_DOUBLE,
                                            double_value=value))])
        return pr.call(SetParameters, f'{ns}/dsdm_driver/set_parameters', req).results[0]
    bad = set_param('driver.w_eps', -1.0)
    assert not bad.successful and 'w_eps' in bad.reason
    assert set_param('driver.preparation_gain', 25.0).successful
    # ~/enable false -> fail-safe; true -> running again (the loop answers both)
    r = pr.call(SetBool, f'{ns}/dsdm_driver/enable', SetBool.Request(data=False))
    assert r.success and 'disabled' in r.message
    wait_for(lambda: any(not e.torque_enabled and e.brake_requested and e.m1_torque == 0.0
                         for e in pr.last('effort', 20)), 5, what='fail-safe efforts')
    assert pr.call(SetBool, f'{ns}/dsdm_driver/enable', SetBool.Request(data=True)).success
    _running_in_hs(pr, ns)
    assert pr.last('effort')[0].torque_enabled
    # lifecycle deactivate: the fail-safe goes out at once
    n_eff = pr.count('effort')
    assert pair.change_state(Transition.TRANSITION_DEACTIVATE)
    wait_for(lambda: any(not e.torque_enabled and e.brake_requested
                         for e in pr.messages('effort', n_eff)), 2,
             what='fail-safe effort after deactivate')
    pr.stop_playing()


def test_use_sim_time_follows_the_sims_clock_and_can_be_turned_off(pair_factory):
    """use_sim_time (the pair's lockstep driver has it): the driver's ROS clock is the sim's
    /clock, which the control loop polls (ros_io.PolledSimTime, no executor wake-up per
    message): /diagnostics, on a 1 s timer of that clock, is stamped about once per second of
    sim time. Set false at run time, the clock is the system's again."""
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters
    pair = pair_factory('free_motion', duration=3.5, topics=('state', 'diagnostics'))
    pair.start(constant(0.0, HS, T0, 3.5))
    pr, ns = pair.probe, pair.ns

    def stamps():
        return [stamp(m) for m in pr.messages('diagnostics')
                if any(s.hardware_id == ns for s in m.status)]
    assert pair.procs.wait(pair.sim, 120) == 0, pair.logs()
    pr.sync()
    sim = stamps()
    # the timer runs in the executor thread, some sim steps after its sim second (the lockstep
    # does not wait for it; on a loaded host two periods may run at once): sim-time stamps,
    # in order, about one per second
    assert 2 <= len(sim) <= 4 and all(0.9 < t <= 3.5 + 1e-9 for t in sim), sim
    assert sim == sorted(sim) and sim[-1] - sim[0] > 0.8 * (len(sim) - 1), sim
    req = SetParameters.Request(parameters=[Parameter(
        name='use_sim_time', value=ParameterValue(type=ParameterType.PARAMETER_BOOL,
                                                  bool_value=False))])
    assert pr.call(SetParameters, f'{ns}/dsdm_driver/set_parameters', req).results[0].successful
    wait_for(lambda: stamps()[-1] > 1e9, 10, what='diagnostics stamped with the system clock')
    assert abs(stamps()[-1] - time.time()) < 5.0


@pytest.mark.flaky(reruns=2)   # wall clock on a shared 2-core VM: the only timed test here
def test_realtime_watchdog_fault_and_clear(pair_factory, record_property):
    """Realtime pacing on both sides. The sim is killed: FAULT (FEEDBACK_TIMEOUT), zero torque
    and the brake engaged feedback_timeout (+ FAULT_SLACK_RT) after its last feedback;
    ~/clear_fault is refused while the feedback is missing and recovers once a sim runs
    again."""
    from std_srvs.srv import Trigger

    from dsdm_driver.constants import FAULT_FEEDBACK_TIMEOUT, REACTION_FAIL_SAFE
    pair = _realtime_pair(pair_factory)
    pr, ns = pair.probe, pair.ns
    assert pr.last('state')[0].phase != PHASE_FAULT, pr.last('state')
    n_state = pr.count('state')
    os.killpg(pair.sim.pid, signal.SIGKILL)
    pair.sim.wait(5)
    t_kill = time.time()
    wait_for(lambda: any(s.phase == PHASE_FAULT for s in pr.last('state', 20)), 5,
             what='FAULT after the sim was killed')
    wait_for(lambda: pr.count('effort') and stamp(pr.last('effort')[0]) > t_kill + 0.05, 5,
             what='the efforts after the fault')
    # The reaction as the driver measured it: the silence its watchdog saw when it faulted
    # ("no feedback for X ms"). The probe's own view (last feedback -> first fail-safe effort
    # it received) is reported only: this probe keeps 10 samples per topic (deeper, its Python
    # executor loads the 2-core VM enough to stall the realtime pair), so when it falls behind
    # it drops samples and that figure is inflated (3 s seen once in CI).
    fault = next(s for s in pr.messages('state', n_state) if s.phase == PHASE_FAULT)
    assert (fault.fault_code, fault.fault_reaction) == (FAULT_FEEDBACK_TIMEOUT,
                                                        REACTION_FAIL_SAFE), fault
    m = re.search(r'no feedback for ([0-9.]+) ms', fault.fault)
    assert m, fault.fault
    silence = float(m.group(1)) * 1e-3
    fb = pr.messages('feedback')
    last_fb = stamp(fb[-1])
    assert last_fb <= t_kill + 0.001
    efforts = pr.messages('effort')
    failsafe = next(e for e in efforts if stamp(e) > last_fb and not e.torque_enabled)
    report(record_property, fault_after_silence=silence,
           probe_last_feedback_to_failsafe=stamp(failsafe) - last_fb)
    assert FB_TIMEOUT_RT <= silence <= FB_TIMEOUT_RT + FAULT_SLACK_RT
    assert failsafe.brake_requested and failsafe.m1_torque == 0.0 and failsafe.m2_torque == 0.0
    later = [e for e in efforts if stamp(e) > stamp(failsafe)]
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
    def cleared():
        return pr.call(Trigger, f'{ns}/dsdm_driver/clear_fault', Trigger.Request()).success
    wait_for(cleared, 10, interval=0.1, what='~/clear_fault accepted')
    wait_for(lambda: pr.last('state')[0].phase not in (PHASE_FAULT, PHASE_DISABLED), 5,
             what='running after clear_fault')
    assert pr.last('effort')[0].torque_enabled
    pr.stop_playing()
    pair.procs.stop(pair.sim)
