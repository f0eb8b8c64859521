"""Injected faults (issue 7), unit tier: the real sim core with the fault injected and the real
controller, in lockstep exactly as the nodes run it (tools/closed_loop.py), deterministic.

One test per injected fault: detection, reaction and recovery within the times of the fault table
(FAULTS.md; the figures are printed with pytest -s). Plus the fault descriptions themselves
(sim.fault_* parameters, the scenario `faults:` list) and their validation. The same faults run
over DDS in test_faults_dds.py.
"""
import math

import pytest

from dsdm_driver import controller as C
from dsdm_sim_node import faults as F
from dsdm_sim_node.scenario import ScenarioError, validate
from tools.closed_loop import DP, PP, SP, Fault, constant, run, scenario_schedule

T = 1.0 / SP.rate
CSS = scenario_schedule('constant_speed_shift')       # 1 rad/s in HS, HF asked for at 0.3 s
T_SHIFT = 0.3
FS, HOLD = C.REACTION_FAIL_SAFE, C.REACTION_M2_HOLDS


def _fault_row(r):
    return r.first(lambda x: x.phase == C.PHASE_FAULT)


def _failsafe(row):
    return (not row.enable and row.brake_request and row.m1_torque == 0.0 and
            row.m2_torque == 0.0)


def _report(**kw):
    print('  ' + ', '.join(f'{k}={v * 1e3:.1f} ms' if isinstance(v, float) else f'{k}={v}'
                           for k, v in kw.items()))


def _no_illegal(r):
    assert r.ctrl.counters.illegal_transitions == 0
    for t, a, b in r.transitions:
        assert b in C.TRANSITIONS[a], (t, a, b)


# ---- brake faults: "M2 holds" -------------------------------------------------------------------
def test_brake_that_does_not_engage_faults_and_m2_holds():
    """The brake ignores the request for 150 ms. Detection: engage_timeout after the request
    (+1 period); reaction: HOLD (brake still requested, drive enabled, M2 decelerates and holds
    the output, M1 keeps w1 ~ 0); recovery: the brake engages when it recovers, on a w1 below
    w_eps, and clear_fault resumes in HIGH_FORCE."""
    r = run('constant_speed_shift', 0.55, CSS, [Fault('brake_no_engage', 0.25, duration=0.15)],
            clear_at=[0.5])
    req = r.first(lambda x: x.phase == C.PHASE_ENGAGING)
    f = _fault_row(r)
    detect = f.t - req.t
    assert DP.engage_timeout < detect <= DP.engage_timeout + 2 * T
    assert f.reaction == HOLD and 'not engaged' in f.fault
    hold = [x for x in r.rows if x.phase == C.PHASE_FAULT]
    assert all(x.enable and x.brake_request for x in hold)
    # M2 brakes the output while the brake is open: w_o falls monotonically (within noise)
    before_lock = [x for x in hold if not x.brake_engaged]
    assert before_lock[-1].true_wo < f.true_wo - 0.3
    # M1 held near 0 throughout, so the late brake locks smoothly
    assert max(abs(x.true_w1) for x in hold) < DP.w_eps
    lock = r.core.plant.last_lock
    assert lock is not None and abs(lock[3]) < DP.w_eps and 0.40 <= lock[0] <= 0.42
    # after the lock the output is held: within HOLD_MAX_ERROR + a little of where it stopped
    locked = [x for x in hold if x.brake_engaged]
    q_end = [x.true_qo for x in locked if x.t > lock[0] + 0.05]
    assert max(q_end) - min(q_end) < C.HOLD_MAX_ERROR
    assert all(abs(x.m2_torque) <= DP.m2_torque_limit for x in r.rows)
    back = r.first(lambda x: x.phase == C.PHASE_HIGH_FORCE, after=0.5)
    assert back is not None and back.t <= 0.5 + 1e-9 and back.enable
    _no_illegal(r)
    _report(detection=detect, w_o_at_fault=f'{f.true_wo:.3f} rad/s',
            w_o_at_lock=f'{r.at(lock[0]).true_wo:.3f} rad/s', w1_at_lock=f'{lock[3]:.2f} rad/s')


@pytest.mark.parametrize('delay,faults', [(0.030, False), (0.080, True)])
def test_late_brake(delay, faults):
    """engage delay 15 ms + `delay`: within engage_timeout (60 ms) the shift is just longer;
    beyond it, the brake-not-engaged fault (HOLD), then a smooth late lock."""
    r = run('constant_speed_shift', 0.5, CSS, [Fault('brake_late', 0.25, delay=delay)],
            clear_at=[0.45])
    n = r.ctrl.counters
    lock = r.core.plant.last_lock
    assert lock is not None and abs(lock[3]) < DP.w_eps
    t_req = r.first(lambda x: x.phase == C.PHASE_ENGAGING).t
    assert lock[0] - t_req == pytest.approx(PP.brake_engage_delay + delay, abs=1.5 * T)
    if not faults:
        assert n.faults == 0 and n.last_shift_duration == pytest.approx(
            PP.brake_engage_delay + delay, abs=2 * T)
        _report(shift=n.last_shift_duration)
    else:
        f = _fault_row(r)
        assert f.reaction == HOLD and f.t - t_req <= DP.engage_timeout + 2 * T
        assert r.first(lambda x: x.phase == C.PHASE_HIGH_FORCE, after=0.45) is not None
        _report(detection=f.t - t_req, late_lock_after_request=lock[0] - t_req)
    _no_illegal(r)


def test_unsensed_brake_that_does_not_hold_m1_faults():
    """No brake sensor: the driver assumes it locked after brake_engage_delay. It did not:
    the HF torque on M2 spins M1 up, and once M1 has turned more than jitter explains since the
    assumed lock ("w1 not held at 0") -> HOLD."""
    r = run('constant_speed_shift', 0.45, CSS, [Fault('brake_no_engage', 0.25)],
            sim={'brake_sensed': False})
    hf = r.first(lambda x: x.phase == C.PHASE_HIGH_FORCE, after=T_SHIFT)
    f = _fault_row(r)
    assert hf is not None and f is not None and f.t > hf.t
    assert 'does not hold M1' in f.fault and f.reaction == HOLD
    assert abs(f.true_w1) < DP.w_eps                      # caught before M1 got fast
    assert not any(x.brake_engaged for x in r.rows if x.t >= T_SHIFT)
    assert max(abs(x.true_w1) for x in r.rows if x.t >= f.t) < DP.w_eps
    _no_illegal(r)
    _report(detection_after_assumed_lock=f.t - hf.t, w1_at_fault=f'{f.true_w1:.2f} rad/s')


def test_brake_slip_under_load_faults_and_the_hold_stops_it():
    """HF pressing on the ground with R2*tau_d = 9.5 N*m needs 0.41 N*m of brake at M1; the
    brake holds only 0.2: it slips. Detection: M1 turned > 2*(1+2N) counts since the lock;
    reaction HOLD: the PD on the output angle stops pressing and M1 helps: the slip stops."""
    r = run('fixed_ground', 0.45, constant(0.02),
            [Fault('brake_slip', 0.2, holding_torque=0.2)], clear_at=[0.4])
    slip = r.first(lambda x: x.brake_slipping, after=0.2)
    f = _fault_row(r)
    assert slip is not None and f is not None
    detect = f.t - slip.t
    assert 0 < detect <= 0.015 and f.reaction == HOLD and 'slips' in f.fault
    stopped = r.first(lambda x: not x.brake_slipping, after=f.t)
    assert stopped is not None and stopped.t - f.t <= 0.010
    assert all(x.enable and x.brake_request for x in r.rows if x.phase == C.PHASE_FAULT)
    assert r.first(lambda x: x.phase not in (C.PHASE_FAULT, C.PHASE_DISABLED),
                   after=0.4).t <= 0.4 + 1e-9
    _no_illegal(r)
    _report(detection_after_slip_onset=detect, slip_stopped_after_fault=stopped.t - f.t)


# ---- encoder faults ---------------------------------------------------------------------------
def test_encoder_glitch_is_rejected_and_held():
    r = run('constant_speed_shift', 0.25, CSS,
            [Fault('encoder_jump', 0.2, motor='m1', ticks=500, duration=T)])
    n = r.ctrl.counters
    g = r.at(0.2)
    assert g.answered and g.held == 1 and g.rejected == 1 and g.phase == C.PHASE_HIGH_SPEED
    assert n.implausible_samples == 1 and n.faults == 0 and n.encoder_rebases == 0
    prev = r.at(0.199)
    assert (g.m1_torque, g.m2_torque) == pytest.approx((prev.m1_torque, prev.m2_torque),
                                                       abs=2e-4)


def test_persistent_encoder_jump_is_rebased():
    r = run('constant_speed_shift', 0.25, CSS, [Fault('encoder_jump', 0.2, motor='m2',
                                                      ticks=-300)])
    n = r.ctrl.counters
    assert n.implausible_samples == 1 and n.encoder_rebases == 1 and n.faults == 0
    # the output angle carries the offset (-300 counts of M2 / R2), the velocity does not
    off = r.at(0.21).output_position - r.at(0.21).true_qo
    assert off == pytest.approx(-300 * 2 * math.pi / PP.m2_encoder_ticks / PP.r2, abs=1e-3)
    assert abs(r.at(0.21).output_velocity - r.at(0.21).true_wo) < 0.05


def test_repeated_encoder_glitches_fault_after_max_rejected_samples():
    glitches = [Fault('encoder_jump', 0.2 + 0.1 * i, motor='m1', ticks=500, duration=T)
                for i in range(DP.max_rejected_samples)]
    r = run('constant_speed_shift', 0.5, CSS, glitches, clear_at=[0.45])
    f = _fault_row(r)
    assert f.t == pytest.approx(0.2 + 0.1 * (DP.max_rejected_samples - 1), abs=1e-9)
    assert f.reaction == FS and _failsafe(f) and 'implausible' in f.fault
    assert r.first(lambda x: x.phase != C.PHASE_FAULT, after=0.45) is not None
    _report(fault_at_glitch=DP.max_rejected_samples, detection=f.t - glitches[-1].time)


@pytest.mark.parametrize('motor,prep', [('m1', False), ('m2', True)])
def test_frozen_encoder_faults(motor, prep):
    """The reading of the motor carrying the motion (M1 without preparation, M2 with it)
    repeats: every repeated sample is rejected, the fault follows at the third (2 ms)."""
    r = run('constant_speed_shift', 0.3, CSS, [Fault('encoder_frozen', 0.2, motor=motor)],
            drv={'preparation_enabled': prep})
    f = _fault_row(r)
    assert f is not None and 'stuck' in f.fault and f.reaction == FS and _failsafe(f)
    detect = f.t - 0.2
    assert detect == pytest.approx(DP.max_rejected_samples * T, abs=1e-9)
    _report(motor=motor, detection=detect)


# ---- the sample stream --------------------------------------------------------------------------
@pytest.mark.parametrize('kind', ['feedback_dropout', 'sequence_gap'])
@pytest.mark.parametrize('periods', [1, 2, 5])
def test_lost_samples(kind, periods):
    """At most max_missing_samples (1) lost samples: held (the drive keeps the last effort),
    no fault. More: FAULT (fail-safe) at the first sample after the gap."""
    r = run('constant_speed_shift', 0.3, CSS, [Fault(kind, 0.2, periods=periods)],
            clear_at=[0.25])
    n = r.ctrl.counters
    assert n.lost_samples == periods
    f = _fault_row(r)
    if periods <= DP.max_missing_samples:
        assert f is None and n.faults == 0
        return
    last = r.first(lambda x: x.answered and x.t >= 0.2 - 1e-9)   # first answer after the gap
    assert f is last and 'lost' in f.fault and _failsafe(f) and f.reaction == FS
    silent = periods if kind == 'feedback_dropout' else 0
    assert f.t == pytest.approx(0.2 + silent * T, abs=1e-9)
    assert r.first(lambda x: x.phase not in (C.PHASE_FAULT, C.PHASE_DISABLED),
                   after=0.25).t == pytest.approx(0.25)
    _report(kind=kind, periods=periods, detection_after_last_sample=f.t - (0.2 - T))


def test_drive_restart_is_detected_and_recovered():
    """The drive reboots at 0.2 s: 20 periods without feedback (drive off: power-off brake),
    then its sequence restarts at 0, disabled. Detection at its first sample; fail-safe;
    clear_fault resumes in HIGH_FORCE (the brake closed while it was off)."""
    r = run('constant_speed_shift', 0.4, CSS, [Fault('restart', 0.2, periods=20)],
            clear_at=[0.3])
    f = _fault_row(r)
    assert f.t == pytest.approx(0.2 + 20 * T, abs=1e-9)
    assert 'restarted' in f.fault and _failsafe(f) and not f.drive_enabled
    assert r.ctrl.counters.feedback_restarts == 1
    assert all(not x.answered for x in r.rows if 0.2 - 1e-9 <= x.t < f.t - 1e-9)
    back = r.first(lambda x: x.phase not in (C.PHASE_FAULT, C.PHASE_DISABLED), after=0.3)
    assert back.t == pytest.approx(0.3) and back.phase == C.PHASE_HIGH_FORCE
    assert r.first(lambda x: x.drive_enabled, after=0.3).t <= 0.3 + 2 * T
    _no_illegal(r)
    _report(detection_after_last_sample=f.t - (0.2 - T))


def test_driver_restart_while_the_plant_moves_comes_up_disabled_with_the_brake_engaged():
    """The driver dies at 0.2 s (no answers: the drive's watchdog trips after effort_timeout,
    its power-off brake closes), a new one starts at 0.25 s and answers with the fail-safe
    (DISABLED) until enabled at 0.3 s; it then resumes in HIGH_FORCE, not HS."""
    r = run('constant_speed_shift', 0.4, CSS, restart_driver=(0.2, 0.25, 0.3),
            sim={'effort_timeout': 0.02})          # the drive's watchdog trips in the gap
    up = [x for x in r.rows if 0.25 - 1e-9 <= x.t < 0.3 - 1e-9]
    assert up and all(x.answered and x.phase == C.PHASE_DISABLED and _failsafe(x) for x in up)
    assert all(x.brake_engaged for x in up)                  # the drive's watchdog closed it
    trip = r.core.watchdog_trips
    assert trip == 1
    on = r.at(0.3)
    assert on.phase == C.PHASE_HIGH_FORCE and on.enable and r.ctrl.counters.faults == 0
    assert r.ctrl.counters.illegal_transitions == 0


@pytest.mark.parametrize('motor', ['m1', 'm2'])
def test_motor_torque_loss(motor):
    """M1 lost while it accelerates the output in HS (tau1 = 0.02 N*m): the M1-port residual
    faults (HOLD). M2 lost during a synchronisation (M2 at its limit): FAULT fail-safe."""
    if motor == 'm1':
        r = run('free_motion', 0.2, constant(0.02), [Fault('torque_loss', 0.05, motor='m1')],
                drv={'preparation_enabled': False})
        onset, reaction, bound = 0.05, HOLD, 0.020
    else:
        r = run('constant_speed_shift', 0.4, CSS, [Fault('torque_loss', 0.3, motor='m2')],
                drv={'preparation_enabled': False})
        onset, reaction, bound = 0.3, FS, 0.005
    f = _fault_row(r)
    assert f is not None and f.reaction == reaction and motor.upper() in f.fault
    detect = f.t - onset
    assert 0 < detect <= bound
    _no_illegal(r)
    _report(motor=motor, detection=detect)


def test_torque_residual_is_quiet_without_faults():
    for scen, sched, secs in (('fixed_ground', constant(0.02), 0.5),
                              ('stiff_object', constant(0.02), 0.5),
                              ('constant_speed_shift', CSS, 0.8)):
        for sim in ({}, {'encoder_noise_ticks': 1, 'seed': 3}, {'velocity_noise': 5.0}):
            r = run(scen, secs, sched, sim=sim)
            assert r.ctrl.counters.faults == 0, (scen, sim, r.ctrl.out.fault)


# ---- fault descriptions -----------------------------------------------------------------------
def test_fault_parameters_and_scenario_list():
    assert F.from_params(SP) == ()
    sp = SP.replace(fault='encoder_jump', fault_time=0.5, fault_ticks=300, fault_motor='m2')
    (f,) = F.from_params(sp)
    assert (f.type, f.time, f.ticks, f.motor) == ('encoder_jump', 0.5, 300, 'm2')
    with pytest.raises(F.FaultError, match='sim.fault_ticks'):
        F.from_params(SP.replace(fault='encoder_jump'))            # no size given
    with pytest.raises(F.FaultError, match='sim.fault_delay'):
        F.from_params(SP.replace(fault='brake_late'))
    doc = {'faults': [{'type': 'feedback_dropout', 'time': 0.4, 'periods': 3},
                      {'type': 'encoder_jump', 'time': 0.2, 'motor': 'm1', 'ticks': 50}]}
    sc = validate(doc, 'x.yaml')
    assert [x.type for x in sc.faults] == ['encoder_jump', 'feedback_dropout']   # by time


@pytest.mark.parametrize('spec,key', [
    ({'type': 'melt', 'time': 0.1}, 'faults[0].type'),
    ({'time': 0.1}, 'faults[0].type'),
    ({'type': 'restart'}, 'faults[0].time'),
    ({'type': 'restart', 'time': -1.0}, 'faults[0].time'),
    ({'type': 'restart', 'time': 0.1, 'ticks': 3}, 'faults[0].ticks'),
    ({'type': 'torque_loss', 'time': 0.1, 'motor': 'm3'}, 'faults[0].motor'),
    ({'type': 'feedback_dropout', 'time': 0.1, 'periods': 0}, 'faults[0].periods'),
    ({'type': 'brake_slip', 'time': 0.1, 'holding_torque': 'weak'}, 'faults[0].holding_torque'),
])
def test_scenario_fault_errors_name_the_key(spec, key):
    with pytest.raises(ScenarioError, match=key.replace('[', r'\[').replace(']', r'\]')):
        validate({'faults': [spec]}, 'x.yaml')


def test_sim_fault_parameters_are_validated_like_the_others():
    from dsdm_driver.params import ParameterError
    from dsdm_sim_node.sim_params import SCHEMA
    validate_value = SCHEMA.validate_value
    with pytest.raises(ParameterError, match='sim.fault: must be one of'):
        validate_value('sim.fault', 'gremlins')
    with pytest.raises(ParameterError, match='sim.fault_time'):
        validate_value('sim.fault_time', -0.1)
    with pytest.raises(ParameterError, match='sim.fault_periods'):
        validate_value('sim.fault_periods', 0)
