"""Injected faults and bad parameters over DDS (issue 7), integration tier: the real sim node with
the fault injected (sim.fault_* parameters or a scenario file's faults: list) and the real
driver node, in lockstep (deterministic in sim time), plus parameter files and runtime changes
end-to-end on the nodes. Detection times are asserted on stamps (sim time), never wall clock.
The same faults are covered sample by sample in-process in test_faults.py.
"""
from __future__ import annotations

import math
import os
import signal
import subprocess

import pytest
import yaml

from conftest import REPO, executable, wait_for

rclpy = pytest.importorskip('rclpy')

from tools.pair import (PHASE_DISABLED, PHASE_FAULT, PHASE_HF, PHASE_HS, T0,  # noqa: E402
                        constant, stamp)

pytestmark = pytest.mark.integration
HS, HF = 1, 2
T = 1e-3


def _scenario_with_faults(tmp_path, faults, base='free_motion'):
    with open(os.path.join(REPO, 'config', 'scenarios', f'{base}.yaml')) as f:
        doc = yaml.safe_load(f)
    doc['faults'] = faults
    doc['name'] = f'{base}_faults'
    path = tmp_path / f'{base}_faults.yaml'
    path.write_text(yaml.safe_dump(doc))
    return str(path)


def _wait_phase(pr, phase, after=0.0, timeout=60.0):
    def seen():
        for s in pr.last('state', 50):
            if s.phase == phase and stamp(s) >= after:
                return s
        return None
    return wait_for(seen, timeout, what=f'phase {phase} after {after} s')


def _clear(pair):
    from std_srvs.srv import Trigger
    return pair.probe.call(Trigger, f'{pair.ns}/dsdm_driver/clear_fault', Trigger.Request())


def _limits_ok(efforts):
    from dsdm_sim_node.sim_params import load_defaults
    _, dp, _ = load_defaults()
    for e in efforts:
        assert math.isfinite(e.m1_torque) and math.isfinite(e.m2_torque), e
        assert abs(e.m1_torque) <= dp.m1_torque_limit * (1 + 1e-12), e
        assert abs(e.m2_torque) <= dp.m2_torque_limit * (1 + 1e-12), e


# ------------------------------------------------------------------------------------------------
def test_encoder_glitch_held_and_dropout_faults_then_clear(pair_factory, tmp_path):
    """A 500-count glitch is rejected and its sample still answered (the lockstep never waits);
    3 missing samples fault at the first sample after the gap; ~/clear_fault recovers."""
    t_glitch, t_drop = T0 + 0.1, T0 + 0.2
    sc = _scenario_with_faults(tmp_path, [
        {'type': 'encoder_jump', 'time': t_glitch, 'motor': 'm1', 'ticks': 500,
         'duration': 0.001},
        {'type': 'feedback_dropout', 'time': t_drop, 'periods': 3}])
    end = T0 + 1.2
    pair = pair_factory(sc, duration=end, topics=('state', 'effort', 'truth', 'feedback'))
    pair.start(constant(0.002, HS, T0, end))
    pr = pair.probe
    f = _wait_phase(pr, PHASE_FAULT, after=T0)
    # ~/enable true while faulted: refused, with the fault (it changes nothing)
    from std_srvs.srv import SetBool
    r = pr.call(SetBool, f'{pair.ns}/dsdm_driver/enable', SetBool.Request(data=True))
    assert not r.success and 'FEEDBACK_LOST' in r.message and 'clear_fault' in r.message, r
    r = _clear(pair)
    assert r.success, r.message
    pair.wait_sim_done()
    states, efforts, fbs = pr.messages('state'), pr.messages('effort'), pr.messages('feedback')
    truth = pr.messages('truth')
    _limits_ok(efforts)
    # the glitch: rejected, counted, answered (an effort carries its sequence), no fault
    g = next(s for s in states if abs(stamp(s) - t_glitch) < 1e-6)
    assert g.rejected_feedback == 1 and g.phase == PHASE_HS and g.fault == ''
    assert g.feedback_sequence in {e.feedback_sequence for e in efforts}
    # nobody made the sim wait (later, the ~/clear_fault call wakes the loop, which may then
    # re-send its last effort: counted late by the sim, harmless)
    assert next(m for m in truth if stamp(m) >= t_drop - 1e-6).late_efforts == 0
    # the dropout: no feedback for 3 periods, FAULT at the first sample after
    stamps = [stamp(m) for m in fbs]
    assert not any(t_drop - 1e-6 < t < t_drop + 3 * T - 1e-6 for t in stamps)
    assert f.fault.startswith('lost 3 feedback sample')
    first = next(s for s in states if s.phase == PHASE_FAULT)
    assert stamp(first) == pytest.approx(t_drop + 3 * T, abs=1e-6)
    assert not first.torque_enabled and first.brake_requested
    # recovery after ~/clear_fault; until then the fail-safe
    after = [s for s in states if stamp(s) > stamp(first) and s.phase not in
             (PHASE_FAULT, PHASE_DISABLED)]
    fe = [e for e in efforts if stamp(first) - 1e-9 <= stamp(e) < stamp(after[0]) - 1e-9]
    assert fe and all(not e.torque_enabled and e.brake_requested for e in fe)
    assert after and after[-1].torque_enabled and after[-1].fault == ''
    print(f'  dropout detected {1e3 * (stamp(first) - (t_drop - T)):.1f} ms after the last '
          f'sample; recovered at {stamp(after[0]):.3f} s')


def test_drive_restart_and_sequence_gap_over_dds(pair_factory, tmp_path):
    """The drive restarts (20 silent periods, sequence from 0, disabled): FAULT at its first
    sample, the lockstep goes on with the new sequence; clear -> HIGH_FORCE (its power-off
    brake closed). Later a sequence gap of 5 faults at once."""
    t_restart, t_gap = T0 + 0.1, T0 + 1.4
    sc = _scenario_with_faults(tmp_path, [
        {'type': 'restart', 'time': t_restart, 'periods': 20},
        {'type': 'sequence_gap', 'time': t_gap, 'periods': 5}])
    end = T0 + 1.6
    pair = pair_factory(sc, duration=end)
    pair.start(constant(0.002, HF, T0, end))
    pr = pair.probe
    f = _wait_phase(pr, PHASE_FAULT, after=T0)
    assert 'restarted' in f.fault, f.fault
    r = _clear(pair)
    assert r.success, r.message
    f2 = _wait_phase(pr, PHASE_FAULT, after=t_gap - 1e-6)
    assert 'lost 5' in f2.fault, f2.fault
    pair.wait_sim_done()
    states, efforts = pr.messages('state'), pr.messages('effort')
    _limits_ok(efforts)
    first = next(s for s in states if s.phase == PHASE_FAULT)
    assert stamp(first) == pytest.approx(t_restart + 20 * T, abs=1e-6)
    assert first.feedback_sequence == 0                 # the restarted drive's first sample
    resumed = next(s for s in states if stamp(s) > stamp(first) and s.phase not in
                   (PHASE_FAULT, PHASE_DISABLED))
    assert resumed.phase == PHASE_HF and resumed.torque_enabled
    gap = next(s for s in states if stamp(s) >= t_gap - 1e-6 and s.phase == PHASE_FAULT)
    assert stamp(gap) == pytest.approx(t_gap, abs=1e-6)
    print(f'  restart detected at its first sample ({1e3 * (stamp(first) - t_restart):.0f} '
          f'ms after the drive went down), resumed in HF at {stamp(resumed):.3f} s')


def test_brake_that_does_not_engage_m2_holds_over_dds(pair_factory):
    """sim.fault brake_no_engage: the HF request times out after engage_timeout; the efforts
    then keep the torque enabled with the brake requested (the HOLD reaction)."""
    t_hf = T0 + 0.1
    end = T0 + 0.35
    pair = pair_factory('free_motion', duration=end, sim_params=(
        'sim.fault:=brake_no_engage', f'sim.fault_time:={T0:.3f}'))
    pair.start(constant(0.0, HS, T0, t_hf) + constant(0.01, HF, t_hf, end))
    pair.wait_sim_done()
    pr = pair.probe
    states, efforts, truth = pr.messages('state'), pr.messages('effort'), pr.messages('truth')
    _limits_ok(efforts)
    req = next(s for s in states if stamp(s) >= t_hf - 1e-9 and s.brake_requested)
    f = next(s for s in states if s.phase == PHASE_FAULT)
    from dsdm_sim_node.sim_params import load_defaults
    _, dp, _ = load_defaults()
    assert dp.engage_timeout - 1e-6 <= stamp(f) - stamp(req) <= dp.engage_timeout + 0.002
    assert 'not engaged' in f.fault and f.torque_enabled and f.brake_requested
    held = [e for e in efforts if stamp(e) > stamp(f)]
    assert held and all(e.torque_enabled and e.brake_requested for e in held)
    assert not any(m.brake_engaged for m in truth if stamp(m) >= t_hf)   # it never closed
    at_fault = next(m for m in truth if stamp(m) >= stamp(f) - 1e-9)
    # M2 holds: the output slows down (M1-limited without the brake, ~9 rad/s^2 on the HF
    # inertia), M1 stays near 0
    assert abs(truth[-1].output_velocity) < max(0.1, 0.5 * abs(at_fault.output_velocity))
    assert all(abs(m.m1_velocity) < dp.w_eps for m in truth if stamp(m) >= stamp(f))
    print(f'  brake fault detected {1e3 * (stamp(f) - stamp(req)):.0f} ms after the request; '
          f'M2 holds: w_o {at_fault.output_velocity:.3f} -> {truth[-1].output_velocity:.3f} '
          f'rad/s in {stamp(truth[-1]) - stamp(f):.2f} s')


def test_driver_restart_while_moving_comes_up_disabled_with_the_brake_engaged(pair_factory):
    """The driver is killed while the output moves in HS. The sim keeps stepping without efforts
    (lockstep_timeout 50 ms wall), so the drive's watchdog trips after effort_timeout of sim
    time: zero torque, its power-off brake closes. A new driver (autostart) finds the drive
    disabled: it comes up with the torque off (fail-safe efforts, brake engaged) and stays so;
    ~/enable true then takes over in HIGH_FORCE."""
    from std_srvs.srv import SetBool
    # the sim is stopped by Ctrl-C once past HF (below): its --duration only has to outlast
    # the test. (4 s of sim time ran out on a slow host while the new driver started and the
    # enable call went through: the lockstep sim runs fast once a driver answers.)
    end = T0 + 120.0
    pair = pair_factory('free_motion', duration=end, sim_params=('sim.lockstep_timeout:=0.05',
                                                                   'sim.effort_timeout:=0.1'))
    pair.start(constant(0.003, HS, T0, end))
    pr = pair.probe
    wait_for(lambda: pr.count('truth') and stamp(pr.last('truth')[0]) >= T0 + 0.3, 60,
             what='the plant moving')
    pr.stop_playing()
    moving = pr.last('truth')[0]
    assert abs(moving.output_velocity) > 0.2 and not moving.brake_engaged
    os.killpg(pair.driver.pid, signal.SIGKILL)
    pair.driver.wait(5)
    t_dead = stamp(pr.last('truth')[0])
    wait_for(lambda: pr.last('truth')[0].brake_engaged and pr.last('truth')[0].watchdog_tripped,
             60, what="the drive's watchdog to close the brake")
    n_eff = pr.count('effort')
    args = ['driver.autostart:=true' if a == 'driver.autostart:=false' else a
            for a in pair.driver_args]
    pair.driver = pair.procs.start(args, name='driver2')
    wait_for(lambda: pr.count('effort') > n_eff + 200, 60, what='the new driver answering')
    r = pr.call(SetBool, f'{pair.ns}/dsdm_driver/enable', SetBool.Request(data=True))
    assert r.success
    s = _wait_phase(pr, PHASE_HF, after=t_dead, timeout=60.0)
    # The checks need the run up to HF, not to the sim's --duration: at that end of run the
    # sim would wait for the killed driver's reader to acknowledge (FLUSH_END_OF_RUN_S), which
    # it never does until DDS drops it with its participant's 20 s lease. Ctrl-C waits 5 s.
    wait_for(lambda: stamp(pr.last('truth')[0]) > stamp(s), 30, what='the truth past HF')
    assert pair.procs.stop(pair.sim) == 0, pair.logs()
    assert pair.procs.stop(pair.driver) == 0, pair.logs()
    pr.sync()
    efforts = pr.messages('effort', n_eff)
    truth = [m for m in pr.messages('truth') if stamp(m) > t_dead]
    _limits_ok(efforts)
    first_on = next(e for e in efforts if e.torque_enabled)
    before = [e for e in efforts if stamp(e) < stamp(first_on)]
    assert len(before) >= 200 and all(not e.torque_enabled and e.brake_requested and e.m1_torque == 0.0
                                      and e.m2_torque == 0.0 for e in before)
    assert all(m.brake_engaged for m in truth if stamp(m) >= stamp(before[0]))
    assert s.fault == '' and s.torque_enabled and s.phase == PHASE_HF
    trip = next(m for m in truth if m.watchdog_tripped)
    log = pair.procs.log(pair.driver)
    assert 'stays off until ~/enable true' in log, log
    print(f'  drive watchdog tripped {1e3 * (stamp(trip) - t_dead):.0f} ms (sim) after the '
          f'driver died; the new driver answered {len(before)} samples with the fail-safe '
          f'until ~/enable, then HF at {stamp(first_on):.3f} s')


# ---- parameters end-to-end on the nodes -------------------------------------------------------
def _edited_file(tmp_path, section, key, value=None, drop=False):
    with open(os.path.join(REPO, 'config', 'dsdm_prototype.yaml')) as f:
        doc = yaml.safe_load(f)
    body = doc['/**']['ros__parameters'][section]
    if drop:
        del body[key]
    else:
        body[key] = value
    path = tmp_path / 'bad.yaml'
    path.write_text(yaml.safe_dump(doc))
    return str(path)


@pytest.mark.parametrize('section,key,value,drop', [
    ('plant', 'i1', -1e-6, False),            # negative inertia
    ('driver', 'control_rate', 0.0, False),   # zero rate
    ('driver', 'hold_gain', None, True),      # missing key (new in issue 7)
    ('driver', 'encoder_noise_ticks', 'one', False),   # wrong type
    ('driver', 'w_eps', 5.0, False),          # within two encoder counts per period
])
def test_driver_refuses_to_configure_and_names_the_key(tmp_path, section, key, value, drop):
    bad = _edited_file(tmp_path, section, key, value, drop)
    r = subprocess.run([executable('dsdm_driver', 'node'), '--ros-args', '-r',
                        f'__ns:=/badp{os.getpid()}', '-p', f'params_file:={bad}'],
                       capture_output=True, text=True, timeout=60)
    out = r.stdout + r.stderr
    assert r.returncode == 2, out
    assert f'{section}.{key}' in out and 'Traceback' not in out, out


@pytest.mark.parametrize('override,key', [
    ('sim.fault:=gremlins', 'sim.fault'),
    ('sim.fault_periods:=0', 'sim.fault_periods'),
    ('sim.fault:=encoder_jump', 'sim.fault_ticks'),          # a jump of 0 counts
])
def test_sim_refuses_bad_fault_parameters_and_names_the_key(override, key):
    r = subprocess.run([executable('dsdm_sim_node', 'node'), '--max-steps', '1', '--ros-args',
                        '-r', f'__ns:=/bads{os.getpid()}', '-p', override],
                       capture_output=True, text=True, timeout=60)
    out = r.stdout + r.stderr
    assert r.returncode == 2, out
    assert key in r.stderr and 'Traceback' not in out, out


def test_lifecycle_configure_refuses_a_bad_override_and_runtime_changes_are_validated(
        procs, namespace, ros):
    """autostart off: ~/change_state configure FAILS with a bad -p override (and says which
    key); a good node validates runtime changes like the file: type, range, cross-key checks,
    read-only keys; good changes are applied."""
    from lifecycle_msgs.msg import Transition
    from lifecycle_msgs.srv import ChangeState
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import GetParameters, SetParameters
    from tools.probe import Probe
    node = executable('dsdm_driver', 'node')
    bad = procs.start([node, '--ros-args', '-r', f'__ns:={namespace}_bad', '-p',
                       'driver.autostart:=false', '-p', 'driver.hold_gain:=-1.0'], name='bad')
    good = procs.start([node, '--ros-args', '-r', f'__ns:={namespace}', '-p',
                        'driver.pacing:=feedback', '-p', 'driver.feedback_wall_timeout:=30.0'],
                       name='good')
    pr = Probe(namespace, {})
    try:
        req = ChangeState.Request(transition=Transition(id=Transition.TRANSITION_CONFIGURE))
        res = pr.call(ChangeState, f'{namespace}_bad/dsdm_driver/change_state', req, 30.0)
        assert not res.success
        wait_for(lambda: 'driver.hold_gain' in procs.log(bad), 10, what='the reason logged')
        assert 'Traceback' not in procs.log(bad)

        def setp(name, value):
            v = ParameterValue()
            if isinstance(value, bool):
                v.type, v.bool_value = ParameterType.PARAMETER_BOOL, value
            elif isinstance(value, int):
                v.type, v.integer_value = ParameterType.PARAMETER_INTEGER, value
            elif isinstance(value, float):
                v.type, v.double_value = ParameterType.PARAMETER_DOUBLE, value
            else:
                v.type, v.string_value = ParameterType.PARAMETER_STRING, value
            r = pr.call(SetParameters, f'{namespace}/dsdm_driver/set_parameters',
                        SetParameters.Request(parameters=[Parameter(name=name, value=v)]), 30.0)
            return r.results[0]
        r = setp('driver.w_eps', 'ten')                             # type
        assert not r.successful
        r = setp('driver.hold_gain', -1.0)                          # range
        assert not r.successful and 'driver.hold_gain' in r.reason
        r = setp('driver.w_eps', 5.0)                               # cross-key: encoder
        assert not r.successful and 'driver.w_eps' in r.reason and 'encoder' in r.reason
        r = setp('driver.engage_timeout', 0.01)                     # cross-key: brake delay
        assert not r.successful and 'engage_timeout' in r.reason
        r = setp('driver.control_rate', 500.0)                      # read-only
        assert not r.successful
        r = setp('driver.max_missing_samples', 2)                   # good
        assert r.successful, r.reason
        g = pr.call(GetParameters, f'{namespace}/dsdm_driver/get_parameters',
                    GetParameters.Request(names=['driver.max_missing_samples', 'driver.w_eps']))
        assert [g.values[0].integer_value, g.values[1].double_value] == [2, 10.0]
    finally:
        pr.close()
