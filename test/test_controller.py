"""Unit tests of the pure shift controller and contact detector (issue 4): no rclpy, no
processes. Closed-loop tests run the controller in-process against the real plant of
dsdm_sim_node (SimCore: plant + sensors + drive defences), deterministic."""
import math
import random
import tracemalloc

import numpy as np
import pytest

from dsdm_driver import controller as C
from dsdm_driver.contact import ContactDetector, window_samples
from dsdm_driver.model import MODE_HIGH_FORCE, MODE_HIGH_SPEED, DsdmModel, saturate_motor_torque
from dsdm_sim_node.sim_params import load_defaults
from tools import closed_loop as CL
from tools.schedules import random_schedule, scenario_schedule

PP, DP, SP = load_defaults()
M = DsdmModel(PP)
HS, HF = MODE_HIGH_SPEED, MODE_HIGH_FORCE
NAN = math.nan
DT = 1.0 / DP.control_rate


def ctrl(**drv):
    return C.ShiftController(PP, DP.replace(**drv) if drv else DP)


class Script:
    """Feeds hand-made feedback to a controller, one control period per call."""

    def __init__(self, c, w1=0.0, w2=0.0, brake=False, sensed=True, drive=True):
        self.c, self.t, self.seq = c, 0.0, 0
        self.w1, self.w2, self.brake, self.sensed, self.drive = w1, w2, brake, sensed, drive
        self.q1 = self.q2 = 0.0
        # the drive's side (None: not reported): its stamps and the effort it applied
        self.stamp = self.applied = None

    def step(self, enable=True, feedback=True, **kw):
        for k, v in kw.items():
            setattr(self, k, v)
        if feedback:
            self.q1 += self.w1 * DT
            self.q2 += self.w2 * DT
            drive = () if self.stamp is None else (self.stamp, self.applied)
            self.c.set_feedback(self.t, self.q1, self.w1, self.q2, self.w2, self.brake,
                                self.sensed, self.drive, self.seq, *drive)
            self.seq += 1
            if self.stamp is not None:
                self.stamp = round(self.stamp + DT, 9)
        o = self.c.step(self.t, enable)
        self.t = round(self.t + DT, 9)
        return o

    def command(self, torque, mode, impulse=NAN, at=NAN):
        return self.c.submit_command(self.t, at, torque, mode, impulse)

    def ask_high_force(self):
        """One cycle in HS with no torque, then HF commanded: the output of that cycle."""
        self.command(0.0, HS)
        self.step()
        self.command(0.0, HF)
        return self.step()


def closed_loop(scenario='', seconds=1.0, schedule=None, drv=None, record=None):
    """The one closed loop (tools/closed_loop.py) with the prototype's pacing;
    record(t, out, core) is called every step. Returns (controller, core)."""
    r = CL.run(scenario, seconds, schedule, drv=drv, pacing=DP.pacing, rows=False,
               on_cycle=None if record is None else lambda t, c, o, core: record(t, o, core))
    return r.ctrl, r.core


def constant(torque, mode=HS, t0=0.0, impulse=NAN):
    return lambda t: (torque if t >= t0 else 0.0, mode, impulse)     # zero torque before t0


# ---- conventions --------------------------------------------------------------------------------
def test_phase_constants_mirror_the_state_message():
    from dsdm_msgs.msg import State
    for name in ('DISABLED', 'HIGH_SPEED', 'HIGH_FORCE', 'SYNCHRONIZING', 'ENGAGING',
                 'RELEASING', 'FAULT'):
        assert getattr(C, 'PHASE_' + name) == getattr(State, 'PHASE_' + name)
        assert C.PHASE_NAMES[getattr(State, 'PHASE_' + name)] == name
    # the pure modules never import rclpy
    import dsdm_driver.controller as mod
    assert 'rclpy' not in mod.__dict__ and 'rclpy' not in open(mod.__file__).read()
    import dsdm_driver.contact as cmod
    assert 'rclpy' not in open(cmod.__file__).read()


# ---- routing and the nullspace ------------------------------------------------------------------
def test_steady_routing_eq_torquerooting():
    c = ctrl(preparation_enabled=False)
    s = Script(c, w1=40.0, w2=0.0)
    s.command(0.01, HS)
    o = s.step()
    assert o.phase == C.PHASE_HIGH_SPEED
    assert (o.m1_torque, o.m2_torque) == (0.01, 0.0)
    assert o.output_torque == pytest.approx(PP.r1 * 0.01, rel=1e-2)
    assert math.isnan(o.m1_velocity_target)
    c = ctrl()
    s = Script(c, brake=True)
    s.command(0.02, HF)
    o = s.step()
    assert o.phase == C.PHASE_HIGH_FORCE and o.brake_requested
    assert (o.m1_torque, o.m2_torque) == (0.0, 0.02)
    assert o.output_torque == pytest.approx(PP.r2 * 0.02)


def test_preparation_term_is_in_the_nullspace():
    rng = random.Random(4)
    for _ in range(300):
        c = ctrl(preparation_gain=rng.uniform(1.0, 200.0))
        w1, w2 = rng.uniform(-300, 300), rng.uniform(-300, 300)
        tau_d = rng.uniform(-0.05, 0.05)
        imp = rng.choice([NAN, rng.uniform(-0.01, 0.01)])
        s = Script(c, w1=w1, w2=w2)
        s.command(tau_d, HS, imp)
        o = s.step()
        assert o.phase == C.PHASE_HIGH_SPEED
        # the main loop, clipped only where the motor cannot give it (envelope at w1)
        lo1, hi1 = C.motor_torque_bounds(DP.m1_torque_limit, PP.m1_stall_torque,
                                         PP.m1_no_load_speed, w1, 0.0)
        main = min(max(tau_d, lo1), hi1)
        n1, n2 = o.m1_torque - main, o.m2_torque
        # eq. dyn_null_proj: [tau1, tau2] - main = [I1, -(R2/R1) I2] * u
        u = n1 / PP.i1
        assert n2 == pytest.approx(-(PP.r2 / PP.r1) * PP.i2 * u, rel=1e-9, abs=1e-15)
        w_o = M.output_velocity(w1, w2)
        a_main = M.hs_accel(w_o, w1, main, 0.0, 0.0)
        a_all = M.hs_accel(w_o, w1, o.m1_torque, o.m2_torque, 0.0)
        assert a_all[0] == pytest.approx(a_main[0], rel=1e-9, abs=1e-9)     # output untouched
        if o.nullspace_scale == 1.0:
            want = c.drv.preparation_gain * (M.preparation_setpoint(imp) - w1)
            assert a_all[1] - a_main[1] == pytest.approx(want, rel=1e-9, abs=1e-9)


def test_preparation_leaves_the_output_trajectory_within_1_percent():
    """HS free motion in closed loop with the plant: preparation on vs off."""
    runs = {}
    for prep in (True, False):
        log = []
        closed_loop('free_motion', 0.4, constant(0.005, HS, 0.02),
                    drv=dict(preparation_enabled=prep),
                    record=lambda t, o, core: log.append((core.plant.q_o, core.plant.w_o,
                                                          core.plant.w1)))
        runs[prep] = np.array(log)
    on, off = runs[True], runs[False]
    assert np.max(np.abs(on[:, 0] - off[:, 0])) < 0.01 * np.max(np.abs(off[:, 0]))
    assert np.max(np.abs(on[:, 1] - off[:, 1])) < 0.01 * np.max(np.abs(off[:, 1]))
    assert np.max(np.abs(on[:, 2] - off[:, 2])) > 10.0          # while w1 differs
    assert abs(on[-1, 2]) < abs(off[-1, 2]) - 10.0              # prep holds w1 lower


# ---- the phase machine --------------------------------------------------------------------------
def test_downshift_and_upshift_sequence_and_timings():
    c = ctrl()
    s = Script(c, w1=25.0, w2=50.0)                   # w_o 1.19 rad/s: HF can hold it
    s.command(0.0, HS)
    assert s.step().phase == C.PHASE_HIGH_SPEED
    s.command(0.01, HF)
    t_req = s.t
    o = s.step()
    assert o.phase == C.PHASE_SYNCHRONIZING and not o.brake_requested
    assert o.m1_velocity_target == 0.0
    # the HF command's tau_d goes to M2 while synchronising (plus the nullspace term)
    assert o.mode_commanded == HF and o.mode == HS
    for _ in range(3):
        assert not s.step(w1=20.0).brake_requested
    t_sync = s.t
    o = s.step(w1=5.0)
    o = s.step(w1=4.0)          # the one-period prediction must agree too
    assert o.phase == C.PHASE_ENGAGING and o.brake_requested
    assert c.counters.last_sync_duration == pytest.approx(s.t - DT - t_req) or \
        c.counters.last_sync_duration == pytest.approx(t_sync + DT - t_req)
    for _ in range(5):
        assert s.step(w1=1.0).phase == C.PHASE_ENGAGING
    t_eng = s.t
    o = s.step(w1=0.0, brake=True)
    assert o.phase == C.PHASE_HIGH_FORCE and o.mode == HF
    assert c.counters.last_shift_duration == pytest.approx(t_eng - t_req)
    assert (o.m1_torque, o.m2_torque) == (0.0, 0.01)
    assert c.counters.shift_count == 1 and c.counters.downshift_count == 1
    # up-shift: release at once
    s.command(0.003, HS)
    t_rel = s.t
    o = s.step()
    assert o.phase == C.PHASE_RELEASING and not o.brake_requested
    assert math.isnan(o.m1_velocity_target) and o.output_torque == 0.0
    for _ in range(3):
        assert s.step().phase == C.PHASE_RELEASING
    o = s.step(brake=False)
    assert o.phase == C.PHASE_HIGH_SPEED and c.counters.shift_count == 2
    assert c.counters.last_release_duration == pytest.approx(s.t - DT - t_rel)
    assert o.m1_torque == pytest.approx(0.003, abs=2e-5)


def test_unsensed_brake_follows_the_delays():
    c = ctrl()
    s = Script(c, sensed=False, brake=False)
    s.command(0.0, HS)
    s.step()
    # the power-off brake is assumed closed at start: releasing for brake_release_delay
    n = 0
    while s.step().phase == C.PHASE_RELEASING:
        n += 1
    assert n == pytest.approx(PP.brake_release_delay / DT, abs=1)
    s.command(0.0, HF)
    o = s.step()
    assert o.phase == C.PHASE_ENGAGING          # w1 = 0: brake at once
    n = 0
    while o.phase == C.PHASE_ENGAGING:
        o = s.step()
        n += 1
    assert o.phase == C.PHASE_HIGH_FORCE
    assert n == pytest.approx(PP.brake_engage_delay / DT, abs=1)



def test_unsensed_brake_delay_runs_from_when_the_drive_applied_the_request():
    """An unsensed brake is believed closed brake_engage_delay after the drive applied the
    request (effort_sequence), on the drive's stamps: an effort that reaches the drive 0.2 s
    late does not make the driver believe a brake that is still open."""
    c = ctrl(pacing='realtime')
    s = Script(c, sensed=False, brake=False)
    s.stamp, s.applied = 50.0, -1
    s.command(0.0, HS)
    s.step()
    while s.step(applied=s.seq - 1).phase == C.PHASE_RELEASING:
        pass                                    # the drive applies every answer at once
    s.command(0.0, HF)
    s.applied = s.seq - 1
    assert s.step().phase == C.PHASE_ENGAGING  # w1 = 0: the brake is requested now
    request_seq = s.seq - 1
    for _ in range(200):                        # the request has not reached the drive
        assert s.step().phase == C.PHASE_ENGAGING
    s.applied = request_seq                     # now it has
    n = 0
    o = s.step()
    while o.phase == C.PHASE_ENGAGING:
        s.applied += 1
        o = s.step()
        n += 1
    assert o.phase == C.PHASE_HIGH_FORCE and c.counters.faults == 0
    assert n == pytest.approx(PP.brake_engage_delay / DT, abs=1)

def test_brake_request_is_withdrawn_when_m1_speeds_up_while_engaging():
    c = ctrl()
    s = Script(c, w1=0.0)
    assert s.ask_high_force().phase == C.PHASE_ENGAGING
    o = s.step(w1=12.0)
    assert o.phase == C.PHASE_SYNCHRONIZING and not o.brake_requested and c.counters.resyncs == 1
    o = s.step(w1=3.0)
    o = s.step(w1=2.0)
    assert o.phase == C.PHASE_ENGAGING and o.brake_requested


def test_abort_downshift_when_hs_is_commanded_again():
    c = ctrl()
    s = Script(c, w1=15.0)
    assert s.ask_high_force().phase == C.PHASE_SYNCHRONIZING
    s.command(0.0, HS)
    o = s.step()
    assert o.phase == C.PHASE_HIGH_SPEED and c.counters.aborted_shifts == 1 and not o.brake_requested


# ---- fail-safe, faults, watchdogs ---------------------------------------------------------------
def test_disabled_is_fail_safe_even_with_m1_turning():
    c = ctrl()
    s = Script(c, w1=300.0)
    s.command(0.05, HS)
    o = s.step(enable=False)
    assert o.phase == C.PHASE_DISABLED
    assert (o.m1_torque, o.m2_torque, o.torque_enabled, o.brake_requested) == (0.0, 0.0, False, True)
    o = s.step(enable=True)
    assert o.phase == C.PHASE_HIGH_SPEED and o.torque_enabled    # brake not engaged -> released -> HS


def test_no_feedback_yet_is_disabled_not_a_fault():
    c = ctrl()
    o = c.step(0.0, True)
    assert o.phase == C.PHASE_DISABLED and not o.torque_enabled and o.brake_requested
    o = c.step(5.0, True)
    assert o.phase == C.PHASE_DISABLED and o.fault == ''


def test_first_feedback_holds_the_mode_the_actuator_is_in():
    for brake, mode, phase in ((False, HS, C.PHASE_HIGH_SPEED), (True, HF, C.PHASE_HIGH_FORCE)):
        c = ctrl()
        o = Script(c, brake=brake).step()
        assert o.mode_commanded == mode and o.phase == phase and o.command_stale


def test_feedback_watchdog_faults_and_clear_fault_needs_feedback_back():
    c = ctrl()
    s = Script(c, w1=20.0)
    s.command(0.01, HS)
    s.step()
    s.t = round(s.t + DP.feedback_timeout, 9)
    o = s.step(feedback=False)
    assert o.phase == C.PHASE_FAULT and 'feedback' in o.fault
    assert (o.m1_torque, o.m2_torque, o.torque_enabled, o.brake_requested) == (0.0, 0.0, False, True)
    assert o.torque_commanded == 0.0
    ok, msg = c.clear_fault(s.t)
    assert not ok and 'missing' in msg
    o = s.step(feedback=False)
    assert o.phase == C.PHASE_FAULT                      # latched
    s.step()                                             # feedback is back (still FAULT)
    assert c.phase == C.PHASE_FAULT
    ok, msg = c.clear_fault(s.t)
    assert ok and 'feedback' in msg
    o = s.step()
    assert o.phase == C.PHASE_HIGH_SPEED and o.fault == '' and c.counters.faults == 1


def test_feedback_gap_is_a_fault_only_with_stamp_time():
    for pacing, faults in (('feedback', True), ('realtime', False)):
        c = ctrl(pacing=pacing, feedback_timeout=0.01)
        s = Script(c)
        s.command(0.0, HS)
        s.step()
        s.t = round(s.t + 0.05, 9)                       # the next sample 50 ms later
        s.step()
        assert (c.phase == C.PHASE_FAULT) == faults, pacing


def test_command_watchdog_zeroes_tau_d_and_keeps_the_mode():
    c = ctrl()
    s = Script(c, brake=True)
    s.command(0.02, HF)
    t_cmd = s.t
    o = s.step()
    assert o.torque_commanded == 0.02 and not o.command_stale
    while s.t - t_cmd <= DP.command_timeout + 1e-9:
        o = s.step()
        assert o.torque_commanded == 0.02
    o = s.step()
    assert o.command_stale and o.torque_commanded == 0.0 and o.m2_torque == 0.0
    assert o.mode_commanded == HF and o.phase == C.PHASE_HIGH_FORCE
    s.command(0.01, HF)
    o = s.step()
    assert not o.command_stale and o.m2_torque == 0.01


def test_drive_that_disables_itself_is_a_fault():
    c = ctrl()
    s = Script(c)
    s.command(0.0, HS)
    s.step(drive=True)
    o = s.step(drive=False, brake=True)
    assert o.phase == C.PHASE_FAULT and 'drive' in o.fault


@pytest.mark.parametrize('policy', ['stay_high_speed', 'fault'])
def test_sync_timeout_policy(policy):
    # w_o 0.87 rad/s (HF can hold it), but the scripted w1 does not follow the torques (the
    # torque residual, which would call that a lost motor, is off here)
    c = ctrl(sync_timeout_policy=policy, sync_timeout=0.05, torque_fault_threshold=0.0)
    s = Script(c, w1=20.0, w2=0.0)
    s.command(0.0, HS)
    s.step()
    s.command(0.0, HF)
    o = s.step()
    assert o.phase == C.PHASE_SYNCHRONIZING
    for _ in range(int(0.05 / DT)):
        o = s.step()
        assert not o.brake_requested
    o = s.step()
    assert c.counters.sync_timeouts == 1
    if policy == 'fault':
        assert o.phase == C.PHASE_FAULT and 'sync timeout' in o.fault
        assert o.brake_requested and not o.torque_enabled          # the fail-safe may close it now
        return
    assert o.phase == C.PHASE_HIGH_SPEED and not o.brake_requested and o.fault == ''
    for _ in range(100):                                 # no retry while HF stays commanded
        o = s.step()
        assert o.phase == C.PHASE_HIGH_SPEED and o.m2_torque == pytest.approx(
            o.m2_torque) and c.counters.sync_timeouts == 1
    assert o.mode_commanded == HF and o.mode == HS     # reported
    s.command(0.0, HS)
    s.step()
    s.command(0.0, HF)
    assert s.step().phase == C.PHASE_SYNCHRONIZING      # the next request tries again
    if policy == 'stay_high_speed':
        notes = [text for _, text in c.take_notes()]
        assert len(notes) == 1 and 'sync_timeout' in notes[0] and c.take_notes() == []


def test_hf_request_faster_than_hf_can_hold_is_deferred_until_the_output_slows():
    """HF commanded at 16 rad/s of output speed (w1 = 200 rad/s, M2 at 480): with w1 = 0 the
    output speed is w2/R2, and M2 cannot reach 474*16 rad/s: the shift would only time out.
    It is deferred (counted, noted once with the speeds), and starts once the output slowed
    below M2's no-load speed / R2."""
    c = ctrl()
    top = c.machine.hf_top_speed          # M2's no-load speed / R2 + the estimate's noise
    assert top == pytest.approx(PP.m2_no_load_speed / PP.r2 +
                                0.5 * C.contact_drop_floor(PP, DP))
    s = Script(c, w1=350.0, w2=480.0)
    s.command(0.0, HS)
    s.step()
    for _ in range(50):
        s.command(0.0, HF)
        o = s.step()
        assert o.phase == C.PHASE_HIGH_SPEED and not o.brake_requested
    assert c.counters.deferred_shifts == 1 and c.counters.sync_timeouts == 0
    notes = c.take_notes()
    assert len(notes) == 1 and 'deferred' in notes[0][1] and f'{top:.3f}' in notes[0][1]
    for _ in range(3):                                   # slowed: w_o below the top speed
        s.command(0.0, HF)
        o = s.step(w1=10.0, w2=400.0)
    assert o.phase in (C.PHASE_SYNCHRONIZING, C.PHASE_ENGAGING), o.output_velocity
    assert c.counters.deferred_shifts == 1


def test_an_aborted_shift_is_noted_with_its_reason():
    c = ctrl()
    s = Script(c, w1=15.0)
    assert s.ask_high_force().phase == C.PHASE_SYNCHRONIZING
    s.command(0.0, HS)
    assert s.step().phase == C.PHASE_HIGH_SPEED
    (t, text), = c.take_notes()
    assert 'aborted' in text and 'HIGH_SPEED commanded again' in text


def test_engage_timeout_is_a_fault():
    c = ctrl()
    s = Script(c)
    s.command(0.0, HS)
    s.step()
    s.command(0.0, HF)
    assert s.step().phase == C.PHASE_ENGAGING
    for _ in range(int(DP.engage_timeout / DT) + 1):
        o = s.step()                                     # the sensed brake never closes
    assert o.phase == C.PHASE_FAULT and 'engage' in o.fault


def test_brake_timeouts_run_on_the_drive_clock():
    """engage_timeout counts from the sample showing that the drive applied the request
    (effort_sequence) to the newest sample's stamp: an effort that reaches the drive 0.3 s late,
    or samples that stall 0.3 s, are no brake failure; a brake that then stays open is one,
    engage_timeout (on the drive's clock) after the drive applied the request."""
    n_timeout = int(DP.engage_timeout / DT)
    # 1) the effort carrying the request reaches the drive 0.3 s late
    c = ctrl(pacing='realtime')
    s = Script(c)
    s.stamp, s.applied = 100.0, -1             # the drive's own clock; nothing applied yet
    s.command(0.0, HS)
    s.step()
    s.command(0.0, HF)
    request_seq = s.seq
    s.applied = request_seq - 1
    assert s.step().phase == C.PHASE_ENGAGING
    for _ in range(300):                        # samples flow; the request is not applied yet
        assert s.step().phase == C.PHASE_ENGAGING
    s.applied = request_seq                     # now it is; the sensed brake stays open
    for _ in range(n_timeout - 1):
        o = s.step()
        assert o.phase == C.PHASE_ENGAGING, o.fault
        s.applied += 1
    for _ in range(3):
        o = s.step()
    assert o.phase == C.PHASE_FAULT and 'engage' in o.fault
    # 2) the samples stall for 0.3 s while the brake engages: no verdict without samples, and
    # the next one shows it engaged
    c = ctrl(pacing='realtime')                 # feedback_timeout 0.5 s > the stall
    s = Script(c)
    s.stamp, s.applied = 100.0, -1
    s.command(0.0, HS)
    s.step()
    s.command(0.0, HF)
    s.applied = s.seq - 1
    assert s.step().phase == C.PHASE_ENGAGING
    s.applied = s.seq - 1
    s.step()                                    # the drive has applied the request
    for _ in range(300):
        assert s.step(feedback=False).phase == C.PHASE_ENGAGING
    s.stamp = round(s.stamp + 0.3, 9)           # the stalled samples arrive: the newest
    s.applied = s.seq - 1
    assert s.step(brake=True).phase == C.PHASE_HIGH_FORCE
    assert c.counters.faults == 0


def test_torque_residual_waits_while_the_drive_has_not_applied_the_efforts():
    """The M1/M2 torque residual compares commanded with observed torques: while the drive's
    applied effort (effort_sequence) lags its samples by more than EFFORT_LAG_MAX (an effort
    stalled in DDS), its window restarts with every sample instead of judging the wrong torques."""
    c = ctrl(pacing='realtime')
    s = Script(c, w1=20.0)
    s.stamp, s.applied = 100.0, -1
    s.command(0.01, HS)
    for _ in range(5):
        s.applied = s.seq - 1                   # the drive applies each answer at once
        s.step()
    assert c.residual._n >= 4                   # the window fills
    for i in range(50):                         # the efforts stall: applied stays behind
        assert s.step().phase == C.PHASE_HIGH_SPEED
        assert i < 1 or c.residual._n <= 1      # (a lag of EFFORT_LAG_MAX is normal)
    assert c.counters.faults == 0
    s.applied = s.seq - 1                       # flowing again: the window fills again
    s.step()
    s.applied = s.seq - 1
    s.step()
    assert c.residual._n >= 2


def test_duplicate_and_out_of_order_feedback():
    c = ctrl()
    assert c.set_feedback(0.0, 0, 0, 0, 0, False, True, True, 5) == C.FEEDBACK_ACCEPTED
    c.submit_command(0.0, NAN, 0.0, HS)
    c.step(0.0, True)
    assert c.set_feedback(0.0, 0, 0, 0, 0, False, True, True, 5) == C.FEEDBACK_DUPLICATE
    assert c.set_feedback(0.001, 0, 0, 0, 0, False, True, True, 4) == C.FEEDBACK_REJECTED
    assert c.set_feedback(0.001, NAN, 0, 0, 0, False, True, True, 6) == C.FEEDBACK_REJECTED
    assert c.set_feedback(0.001, 0, math.inf, 0, 0, False, True, True, 6) == C.FEEDBACK_REJECTED
    assert c.set_feedback(0.001, 0, 0, 0, 0, False, True, True, 6) == C.FEEDBACK_ACCEPTED
    c.step(0.001, True)
    assert c.counters.rejected_feedback == 3 and c.counters.duplicate_feedback == 1
    # in a fail-safe phase a restarted plant (sequence from 0) is accepted
    c.step(0.001, False)
    assert c.set_feedback(0.002, 0, 0, 0, 0, False, True, True, 0) == C.FEEDBACK_ACCEPTED


# ---- command filter -----------------------------------------------------------------------------
def test_command_filter_rejects_and_clamps():
    c = ctrl()
    s = Script(c, brake=False)
    assert s.command(0.01, HS) == C.COMMAND_ACCEPTED
    s.step()
    for torque, mode in ((NAN, HS), (math.inf, HS), (-math.inf, HF), (0.01, 0), (0.01, 3),
                         (0.01, 255)):
        assert s.command(torque, mode) == C.COMMAND_REJECTED
        o = s.step()
        assert o.torque_commanded == 0.01 and o.mode_commanded == HS
    assert c.counters.rejected_commands == 6
    assert s.command(1e9, HS) == C.COMMAND_CLAMPED
    assert s.step().torque_commanded == DP.m1_torque_limit
    assert s.command(-1e9, HF) == C.COMMAND_CLAMPED
    o = s.step()
    assert o.torque_commanded == -DP.m2_torque_limit and c.counters.clamped_commands == 2
    assert s.command(0.0, HS, impulse=1e9) == C.COMMAND_CLAMPED      # w1_d beyond no-load
    assert abs(M.preparation_setpoint(c.filter.expected_impulse)) <= PP.m1_no_load_speed
    assert s.command(0.0, HS, at=s.t + 100.0) == C.COMMAND_REJECTED   # clock mismatch


def test_future_commands_apply_at_their_stamp_in_order():
    c = ctrl()
    s = Script(c)
    s.command(0.001, HS)
    s.step()
    t = s.t
    s.command(0.003, HS, at=t + 0.003)       # published ahead, out of order
    s.command(0.002, HS, at=t + 0.002)
    seen = [s.step().torque_commanded for _ in range(5)]
    assert seen == [0.001, 0.001, 0.002, 0.003, 0.003]
    # overflow: the earliest takes effect at once, counted
    for i in range(C.COMMAND_QUEUE_SIZE + 3):
        s.command(0.001 * (i % 5), HS, at=s.t + 1.0 + i * 0.01)
    assert c.filter.queued == C.COMMAND_QUEUE_SIZE
    s.step()
    assert c.counters.command_queue_overflows == 3


# ---- saturation ---------------------------------------------------------------------------------
def test_saturation_never_exceeds_limits_and_the_drive_never_clips():
    rng = random.Random(11)
    checked = 0
    for _ in range(3000):
        c = ctrl(preparation_gain=rng.choice([20.0, 500.0, 5000.0]),
                 sync_gain=rng.choice([300.0, 3000.0]))
        w1, w2 = rng.uniform(-560, 560), rng.uniform(-530, 530)
        tau = rng.uniform(-0.2, 0.2)
        mode = rng.choice([HS, HF])
        s = Script(c, w1=w1, w2=w2, brake=False)
        if mode == HF:
            s.command(0.0, HS)
            s.step()
        s.command(tau, mode)
        o = s.step()
        assert abs(o.m1_torque) <= DP.m1_torque_limit + 1e-15
        assert abs(o.m2_torque) <= DP.m2_torque_limit + 1e-15
        # what the driver sends is what the drive applies (its envelope at this speed)
        assert saturate_motor_torque(o.m1_torque, w1, PP.m1_stall_torque,
                                     PP.m1_no_load_speed) == pytest.approx(o.m1_torque)
        assert saturate_motor_torque(o.m2_torque, w2, PP.m2_stall_torque,
                                     PP.m2_no_load_speed) == pytest.approx(o.m2_torque)
        if o.phase in (C.PHASE_HIGH_SPEED, C.PHASE_SYNCHRONIZING, C.PHASE_ENGAGING):
            # the part beyond the main loop stays in the nullspace (scaled, not clipped)
            hs_cmd = o.mode_commanded == HS
            m1 = max(-DP.m1_torque_limit, min(DP.m1_torque_limit, o.torque_commanded)) \
                if hs_cmd else 0.0
            lo1, hi1 = C.motor_torque_bounds(DP.m1_torque_limit, PP.m1_stall_torque,
                                             PP.m1_no_load_speed, w1, 0.0)
            m1 = min(max(m1, lo1), hi1)
            m2 = 0.0
            if not hs_cmd and o.phase != C.PHASE_HIGH_SPEED:
                lo2, hi2 = C.motor_torque_bounds(DP.m2_torque_limit, PP.m2_stall_torque,
                                                 PP.m2_no_load_speed, w2, 0.0)
                m2 = min(max(o.torque_commanded, lo2), hi2)
            n1, n2 = o.m1_torque - m1, o.m2_torque - m2
            assert n2 * PP.i1 == pytest.approx(-n1 * (PP.r2 / PP.r1) * PP.i2, rel=1e-6,
                                               abs=1e-20)
            checked += 1
    assert checked > 1000


# ---- the brake invariant in closed loop ---------------------------------------------------------
@pytest.mark.parametrize('scenario,seconds', [('fixed_ground', 0.4), ('stiff_object', 0.4),
                                              ('compliant_object', 0.6),
                                              ('constant_speed_shift', 0.8)])
def test_brake_never_requested_while_m1_turns_closed_loop(scenario, seconds):
    schedule = scenario_schedule(scenario)
    bad = []
    prev = {'req': True}

    def record(t, o, core):
        if o.brake_requested and o.phase not in (C.PHASE_FAULT, C.PHASE_DISABLED):
            if not prev['req'] or o.phase == C.PHASE_ENGAGING:
                if abs(o.m1_velocity) >= DP.w_eps:
                    bad.append((t, o.phase, o.m1_velocity))
        prev['req'] = o.brake_requested
        if core.plant.last_lock is not None and core.plant.last_lock[0] >= t:
            w1_minus = core.plant.last_lock[3]
            if abs(w1_minus) >= DP.w_eps:
                bad.append(('lock', t, w1_minus))
    c, core = closed_loop(scenario, seconds, schedule, record=record)
    assert not bad
    assert c.out.fault == ''


def test_brake_invariant_under_random_commands():
    schedule = random_schedule(seed=7, seconds=3.0)
    bad = []

    def record(t, o, core):
        if o.phase == C.PHASE_ENGAGING and abs(o.m1_velocity) >= DP.w_eps:
            bad.append((t, o.m1_velocity))
        assert abs(o.m1_torque) <= DP.m1_torque_limit and abs(o.m2_torque) <= \
            DP.m2_torque_limit
    c, core = closed_loop('free_motion', 3.0, schedule, record=record)
    assert not bad
    assert c.counters.downshift_count >= 3 and c.counters.upshift_count >= 3


# ---- contact-triggered shifts in closed loop (the integration tests repeat them over DDS) -------
@pytest.mark.parametrize('scenario', ['fixed_ground', 'stiff_object'])
def test_contact_shift_within_30_ms_in_process(scenario):
    first = {}

    def record(t, o, core):
        if core.plant.env.contact and 'contact' not in first:
            first['contact'] = core.plant.last_contact_time
    c, core = closed_loop(scenario, 0.5, constant(0.02))
    c2, core2 = closed_loop(scenario, 0.5, constant(0.02), record=record)
    assert core.plant.last_brake_lock_time == core2.plant.last_brake_lock_time  # deterministic
    assert core2.plant.last_brake_lock_time - first['contact'] <= 0.030
    assert c2.out.phase == C.PHASE_HIGH_FORCE and c2.counters.auto_downshifts == 1


def test_auto_downshift_latches_hf_until_the_commanded_mode_changes():
    c, core = closed_loop('fixed_ground', 0.4, constant(0.02))
    assert c.out.phase == C.PHASE_HIGH_FORCE and c.out.mode_commanded == HS
    s = Script(c, brake=True)
    s.t, s.seq = core.plant.t, core.seq
    for _ in range(50):                                  # the commander keeps sending HS
        s.command(0.02, HS)
        assert s.step().phase == C.PHASE_HIGH_FORCE
    s.command(0.02, HF)                                  # acknowledges HF ...
    assert s.step().phase == C.PHASE_HIGH_FORCE
    s.command(0.005, HS)                                 # ... then asks for HS: up-shift
    assert s.step().phase == C.PHASE_RELEASING


def test_no_contact_detection_in_free_motion():
    c, core = closed_loop('free_motion', 1.0, constant(0.01))
    assert c.counters.contacts_detected == 0 and c.out.phase == C.PHASE_HIGH_SPEED


def _late_drive(t):
    """A realtime drive: most efforts applied on time, some one or two periods late (the soak
    measured 1-3 periods at times)."""
    k = int(round(t * 1000.0))
    return 2 if k % 7 == 3 else (1 if k % 3 == 0 else 0)


def _reversals(t):
    """Free motion under abrupt torque reversals every 20 ms (+-60 % of M1's limit)."""
    return (0.6 * DP.m1_torque_limit * (1.0 if int(t / 0.02) % 2 == 0 else -1.0), HS, math.nan)


def test_late_efforts_and_torque_reversals_are_no_contact():
    """The detector predicts the motion from the torques the drive applied over each period
    (the sample's effort_sequence), not the newest command: with a drive that applies some
    efforts late, every reversal of the torque would otherwise look like an impact."""
    r = CL.run('free_motion', 1.0, _reversals, pacing=DP.pacing, effort_lag=_late_drive,
               rows=False)
    assert r.ctrl.counters.contacts_detected == 0
    assert r.ctrl.counters.faults == 0 and r.ctrl.out.phase == C.PHASE_HIGH_SPEED


def test_random_torque_reversals_on_a_faster_joint_are_no_contact():
    """A joint with R1 = 30 under random torques (+-60 % of M1's limit, a new one every 20 ms):
    the detector tests the velocity before the estimator's smoothing, which has no lag against
    the model's prediction (estimator.py; on the smoothed estimate: 4 false contacts in these
    30 s)."""
    import random
    rng = random.Random(1)
    taus = [rng.uniform(-0.6, 0.6) * DP.m1_torque_limit for _ in range(1600)]
    r = CL.run('free_motion', 30.0, lambda t: (taus[int(t / 0.02)], HS, math.nan),
               pacing=DP.pacing, rows=False, pp=PP.replace(r1=30.0),
               drv=dict(auto_downshift_on_contact=False))
    assert r.ctrl.counters.contacts_detected == 0 and r.ctrl.counters.faults == 0
    # the same drive still shows a real contact at once
    r = CL.run('stiff_object', 0.6, lambda t: (0.02, HS, math.nan), pacing=DP.pacing,
               effort_lag=_late_drive, rows=False)
    assert r.ctrl.counters.contacts_detected >= 1 and r.ctrl.counters.auto_downshifts == 1


# ---- the contact detector on synthetic encoder data ---------------------------------------------
class Encoders:
    """2000-tick encoders, finite-difference velocity and a first-order filter, like a drive."""

    def __init__(self, cutoff=300.0, ticks=2000):
        self.res = 2 * math.pi / ticks
        self.a = -math.expm1(-2 * math.pi * cutoff * DT)
        self.prev = None
        self.v = 0.0

    def __call__(self, theta, w_true):
        q = math.floor(theta / self.res) * self.res
        if self.prev is None:
            self.v = w_true
        else:
            self.v += self.a * ((q - self.prev) / DT - self.v)
        self.prev = q
        return self.v


def run_detector(profile, seconds, predicted=lambda t: 0.0, noise_ticks=False):
    """profile(t) -> true output velocity w_o (M1 carries it: w1 = R1*w_o). Returns the first
    detection time (or None)."""
    d = ContactDetector(window_samples(DP.contact_window, DP.control_rate),
                        DP.contact_velocity_drop, DP.contact_min_speed)
    enc = Encoders()
    theta = 0.0
    t = 0.0
    while t < seconds:
        w_o = profile(t)
        theta += PP.r1 * w_o * DT
        v1 = enc(theta, PP.r1 * w_o)
        if d.update(t, v1 / PP.r1, predicted(t)):
            return t
        t = round(t + DT, 9)
    return None


def test_detector_sees_a_rigid_stop_on_the_next_sample():
    t_hit = 0.3
    t = run_detector(lambda t: 3.0 if t < t_hit else 0.0, 1.0)
    assert t is not None and 0.0 <= t - t_hit <= 2 * DT


def test_detector_sees_a_compliant_contact():
    t_hit, decel = 0.3, 400.0           # spring-like: the output loses 400 rad/s^2
    t = run_detector(lambda t: 3.0 if t < t_hit else max(0.0, 3.0 - decel * (t - t_hit)), 1.0)
    assert t is not None
    # 0.5 rad/s lost beyond the window's start: ~ drop/decel after the window fills
    assert t - t_hit <= DP.contact_velocity_drop / decel + DP.contact_window + 2 * DT


def test_detector_ignores_quantisation_noise_acceleration_and_slow_speed():
    assert run_detector(lambda t: 2.37, 10.0) is None                      # cruising
    assert run_detector(lambda t: 0.5 + 30.0 * t, 0.5, lambda t: 30.0) is None  # accelerating
    assert run_detector(lambda t: 0.2 if t < 0.3 else 0.0, 1.0) is None      # below min speed


def test_detector_model_residual_ignores_commanded_braking():
    """A plain velocity-drop test fires when the commander brakes on purpose; the model-based
    residual (the predicted acceleration of the commanded torques) does not."""
    braking = lambda t: max(0.3, 5.0 - 200.0 * t)    # noqa: E731 - 200 rad/s^2, commanded
    assert run_detector(braking, 0.05) is not None                        # naive: false alarm
    assert run_detector(braking, 0.02, predicted=lambda t: -200.0) is None   # residual: quiet


# ---- the 1 kHz path allocates nothing that lives on ---------------------------------------------
def test_step_keeps_no_memory():
    c = ctrl()
    s = Script(c, w1=30.0, w2=200.0)
    s.command(0.01, HS)
    for _ in range(200):
        s.step()
    tracemalloc.start()
    snap0 = tracemalloc.take_snapshot()
    for i in range(3000):
        if i % 10 == 0:
            s.command(0.01, HS)
        s.step(w1=30.0 + (i % 7))
    snap1 = tracemalloc.take_snapshot()
    tracemalloc.stop()
    grown = sum(st.size_diff for st in snap1.compare_to(snap0, 'filename')
                if 'dsdm_driver' in str(st.traceback))
    assert grown < 2000, grown
    assert c.out is s.step()            # the same output object every cycle
