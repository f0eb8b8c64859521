"""Unit tests of the parts of the shift controller, each on its own (no rclpy, no plant):
the command filter, the feedback monitor, the torque residual, the torque allocator and the
"M2 holds" reaction, the phase machine, and the counters record that State and /diagnostics
are generated from. (The coordinator and the closed loop: test_controller.py; the recorded
trajectories, bit-identical across the refactor: test_trajectories.py.)"""
import math

import numpy as np
import pytest

from dsdm_driver import constants as K
from dsdm_driver.allocator import (HOLD_MAX_ERROR, OutputHold, TorqueAllocator,
                                   motor_torque_bounds, nullspace_scale)
from dsdm_driver.command_filter import (COMMAND_ACCEPTED, COMMAND_SUPERSEDED, CommandFilter)
from dsdm_driver.contact import ContactDetector
from dsdm_driver.counters import COUNTERS, Counters
from dsdm_driver.feedback_monitor import (FEEDBACK_ACCEPTED, FEEDBACK_DUPLICATE,
                                          FEEDBACK_REJECTED, REORDER_WINDOW, FeedbackMonitor,
                                          drive_lost_its_driver)
from dsdm_driver.model import DsdmModel
from dsdm_driver.phase_machine import TRANSITIONS, PhaseMachine, ShiftRequest
from dsdm_driver.residual import TorqueResidual
from dsdm_sim_node.sim_params import load_defaults

PP, DP, SP = load_defaults()
M = DsdmModel(PP)
T = 1.0 / DP.control_rate
HS, HF = K.MODE_HIGH_SPEED, K.MODE_HIGH_FORCE
NAN = math.nan
Q1 = 2 * math.pi / PP.m1_encoder_ticks


class Faults(list):
    """A fault sink: (reason, reaction, code) in order."""

    def __call__(self, reason, reaction, code):
        self.append((reason, reaction, code))

    @property
    def codes(self):
        return [c for _, _, c in self]


# ---- command filter -------------------------------------------------------------------------
def _filter():
    return CommandFilter(DP.m1_torque_limit, DP.m2_torque_limit, 1.0, Counters())


def test_a_stamped_command_older_than_the_one_in_force_is_dropped_and_counted():
    f = _filter()
    assert f.submit(1.0, 1.0, 0.01, HS, NAN) == COMMAND_ACCEPTED
    f.apply_due(1.0)
    assert f.submit(1.001, 0.999, 0.02, HF, NAN) == COMMAND_SUPERSEDED    # late, older stamp
    f.apply_due(1.001)
    assert (f.torque, f.mode) == (0.01, HS) and f.counters.superseded_commands == 1
    # a late command newer than the one in force still applies (at once)
    assert f.submit(1.002, 1.0005, 0.015, HS, NAN) == COMMAND_ACCEPTED
    f.apply_due(1.002)
    assert f.torque == 0.015 and f.stamp_in_force == 1.0005
    # and one between its stamp and now is newer than it: applied, not superseded
    assert f.submit(1.003, 1.001, 0.016, HS, NAN) == COMMAND_ACCEPTED
    # unstamped commands are never superseded; queued future ones keep their order
    assert f.submit(1.004, NAN, 0.005, HS, NAN) == COMMAND_ACCEPTED
    f.submit(1.004, 1.006, 0.007, HS, NAN)
    f.submit(1.004, 1.005, 0.006, HS, NAN)
    seen = []
    for t in (1.004, 1.005, 1.006):
        f.apply_due(t)
        seen.append(f.torque)
    assert seen == [0.005, 0.006, 0.007] and f.counters.superseded_commands == 1


# ---- feedback monitor -----------------------------------------------------------------------
class _Monitor:
    def __init__(self, **drv):
        self.faults = Faults()
        self.rebases = []
        self.hold_lost = []
        self.counters = Counters()
        self.residual = TorqueResidual(PP, self.faults)
        d = DP.replace(**drv)
        self.residual.set_params(d)
        self.m = FeedbackMonitor(PP, self.counters, self.residual, self.faults,
                                 lambda a, b: self.rebases.append((a, b)),
                                 lambda: self.hold_lost.append(1))
        self.m.set_params(d)
        self.t, self.seq, self.q1, self.q2 = 0.0, 0, 0.0, 0.0

    def feed(self, w1=10.0, w2=0.0, seq=None, q1=None, phase=K.PHASE_HIGH_SPEED, **kw):
        self.q1 += w1 * T
        self.q2 += w2 * T
        s = self.seq if seq is None else seq
        st = self.m.accept(phase, self.t, self.q1 if q1 is None else q1, w1, self.q2, w2,
                           False, True, True, s, **kw)
        self.seq = s + 1
        self.t = round(self.t + T, 9)
        return st


def test_monitor_sequence_duplicate_late_gap_restart():
    h = _Monitor(pacing='feedback')
    for _ in range(5):
        assert h.feed() == FEEDBACK_ACCEPTED
    assert h.feed(seq=4) == FEEDBACK_DUPLICATE                    # re-sent: re-answer
    assert h.feed(seq=2) == FEEDBACK_REJECTED                     # late: a newer one in force
    assert h.feed(seq=6) == FEEDBACK_ACCEPTED                     # one lost: tolerated
    assert h.counters.lost_samples == 1 and not h.faults
    assert h.feed(seq=10) == FEEDBACK_ACCEPTED                    # 3 lost: fault
    assert h.faults.codes == [K.FAULT_FEEDBACK_LOST]
    assert h.counters.duplicate_feedback == 1
    g = _Monitor()
    for _ in range(REORDER_WINDOW + 5):
        g.feed()
    assert g.feed(seq=0) == FEEDBACK_ACCEPTED                     # counter back: restart
    assert g.faults.codes == [K.FAULT_DRIVE_RESTARTED] and g.counters.feedback_restarts == 1
    assert not g.m.estimated                            # the estimators start from scratch



def test_restart_rule_fires_only_for_a_drive_another_driver_answered():
    """The first sample: disabled + moving after another driver's answers (effort_sequence > 0)
    is a tripped watchdog; a drive that applied nothing (-1) or only a starting driver's
    pre-feedback efforts (feedback_sequence 0, torque off: realtime start-up) is taken over."""
    w1, w2 = 0.0, 400.0                               # [rad/s] M2 turns the output
    w_o = M.output_velocity(w1, w2)
    assert abs(w_o) > max(DP.contact_min_speed, 0.05)             # the plant moves
    lost, got = drive_lost_its_driver(M, DP, w1, w2, False, 1234)
    assert lost
    np.testing.assert_allclose(got, w_o)
    for seq in (-1, 0):
        assert not drive_lost_its_driver(M, DP, w1, w2, False, seq)[0]
    assert not drive_lost_its_driver(M, DP, w1, w2, True, 1234)[0]       # enabled: answered
    assert not drive_lost_its_driver(M, DP, 0.0, 0.0, False, 1234)[0]    # at rest: cold start
    assert drive_lost_its_driver(M, DP, DP.w_eps * 2, 0.0, False, 7)[0]  # M1 still turning
    assert not drive_lost_its_driver(M, DP, NAN, NAN, False, 7)[0]       # nothing readable


def test_monitor_rejects_holds_and_rebases_encoder_jumps():
    h = _Monitor()
    for _ in range(5):
        h.feed()
    q = h.q1
    assert h.feed(q1=q + 500 * Q1) == FEEDBACK_REJECTED and h.m.held_sample     # a glitch
    assert h.counters.implausible_samples == 1 and h.m.answer_seq == 5
    assert h.feed() == FEEDBACK_ACCEPTED                                     # back on track
    # a jump that persists: rejected once, then re-based by its offset
    off = -300 * Q1
    h.q1 += off
    assert h.feed() == FEEDBACK_REJECTED
    assert h.feed() == FEEDBACK_ACCEPTED and h.counters.encoder_rebases == 1
    assert h.rebases and h.rebases[0][0] == pytest.approx(off, abs=10.0 * T + Q1)
    assert h.m.w1 == pytest.approx(10.0, abs=4.0)                 # the velocity stays continuous
    assert not h.faults


def test_monitor_faults_on_max_rejected_within_one_second_and_drops_the_hold():
    h = _Monitor(max_rejected_samples=3)
    for _ in range(3):
        h.feed()
    for i in range(3):
        assert h.feed(q1=NAN) == FEEDBACK_REJECTED
    assert h.faults.codes == [K.FAULT_FEEDBACK_IMPLAUSIBLE] and h.counters.nonfinite_samples == 3
    assert h.feed(q1=NAN, phase=K.PHASE_FAULT) == FEEDBACK_REJECTED   # faulted: no measurement
    assert h.hold_lost == [1] and len(h.faults) == 1
    # a stuck reading while moving is implausible too
    g = _Monitor()
    for _ in range(3):
        g.feed()
    assert g.feed(q1=g.q1) == FEEDBACK_REJECTED and g.counters.stuck_samples == 1   # repeated


# ---- torque residual ------------------------------------------------------------------------
def _residual_run(tau1, tau2, lost=None, n=60, plant=PP, w_o=0.5, w1=20.0, coulomb=True):
    """HS free motion integrated with the model (eq. f2), each sliding rotor slowed by its
    plant.m*_coulomb_friction; `lost` = 'm1' / 'm2': that motor gives nothing from sample 20 on
    while the residual believes it does. coulomb=False: the observer without its Coulomb
    term (as before 2026-12-21)."""
    faults = Faults()
    r = TorqueResidual(plant, faults)
    r.set_params(DP)
    if not coulomb:
        r._c1 = r._c2 = 0.0
    q1, q2 = 0.0, 0.0
    w2 = M.w2(w_o, w1)
    c1, c2 = plant.m1_coulomb_friction, plant.m2_coulomb_friction
    for k in range(n):
        r.commanded(tau1, tau2, True)
        a1, a2 = (0.0 if lost == 'm1' and k >= 20 else tau1,
                  0.0 if lost == 'm2' and k >= 20 else tau2)
        a1 -= math.copysign(c1, w1) if w1 else 0.0
        a2 -= math.copysign(c2, w2) if w2 else 0.0
        dwo, dw1 = M.hs_accel(w_o, w1, a1, a2, 0.0)
        w_o, w1 = w_o + dwo * T, w1 + dw1 * T
        w2_new = M.w2(w_o, w1)
        dq1, dq2 = w1 * T, w2_new * T
        q1, q2 = q1 + dq1, q2 + dq2
        r.update(K.PHASE_HIGH_SPEED, q1, q2, dq1, dq2, T, w1, w2)
        w2 = w2_new
    return r, faults


def test_residual_is_zero_when_the_motors_give_their_torque():
    r, faults = _residual_run(0.02, 0.001)
    # (explicit Euler here, the trapezoid of the observer there: 0.1 % of tau1)
    assert not faults and abs(r.value) < 0.01 * DP.torque_fault_threshold


@pytest.mark.parametrize('motor,code,reaction', [
    ('m1', K.FAULT_M1_TORQUE_LOST, K.REACTION_M2_HOLDS),
    ('m2', K.FAULT_M2_TORQUE_LOST, K.REACTION_FAIL_SAFE)])
def test_residual_finds_the_motor_that_lost_its_torque(motor, code, reaction):
    r, faults = _residual_run(0.02, 0.002 if motor == 'm2' else 0.0, lost=motor)
    assert faults and faults[0][2] == code and faults[0][1] == reaction
    assert motor.upper() in faults[0][0]


def test_residual_allows_the_dry_friction_band_and_still_sees_a_larger_loss():
    """With dry friction the port carries an unknown torque up to the breakaway levels (M1's
    plus R2/R1 times M2's): a lost torque within that band is no fault, a larger one is."""
    fr = PP.replace(m1_coulomb_friction=0.001, m1_static_friction=0.001,
                    m2_coulomb_friction=0.0005, m2_static_friction=0.0008)
    band = 0.001 + PP.r2 / PP.r1 * 0.0008
    r, faults = _residual_run(0.015, 0.0, lost='m1', plant=fr)     # lost 0.015 < thr + band
    np.testing.assert_allclose(r.friction_band, band, rtol=1e-12)
    assert not faults and abs(r.value) > DP.torque_fault_threshold
    r, faults = _residual_run(0.05, 0.0, lost='m1', plant=fr)      # lost 0.05 > thr + band
    assert faults and faults[0][2] == K.FAULT_M1_TORQUE_LOST and 'dry friction' in faults[0][0]
    seed = TorqueResidual(PP, Faults())
    seed.set_params(DP)
    assert seed.friction_band == 0.0               # no dry friction: the check as before


def test_a_sliding_m2s_coulomb_friction_is_no_residual():
    """The authors' nullspace motion: M2 sliding at ~600 rad/s in HS with the calibrated
    profile's Coulomb friction (0.028 N*m, x20.4 at the M1 port: 0.57 N*m, within 3 % of the
    band). The observer's Coulomb term of a sliding rotor takes it out of the residual; without
    it the residual is that friction (the replay of nullspace_no1 faulted on it)."""
    fr = PP.replace(m1_coulomb_friction=0.025, m1_static_friction=0.025,
                    m2_coulomb_friction=0.028, m2_static_friction=0.028,
                    m2_no_load_speed=2000.0, m2_stall_torque=0.2)    # M2 fast, as on the hardware
    # w2 = R2 (w_o - w1 / R1): about -970 rad/s; each motor's torque about its friction, so
    # that neither rotor stops within the run (a sticking rotor is the band's case)
    w_o, w1, tau1, tau2 = -1.0, 24.0, 0.03, -0.028
    r, faults = _residual_run(tau1, tau2, plant=fr, w_o=w_o, w1=w1)
    assert not faults and abs(r.value) < 0.01 * DP.torque_fault_threshold, r.value
    old, _ = _residual_run(tau1, tau2, plant=fr, w_o=w_o, w1=w1, coulomb=False)
    known = 0.025 + fr.r2 / fr.r1 * 0.028           # M1's and M2's Coulomb at the port
    np.testing.assert_allclose(abs(old.value), known, rtol=0.02)


# ---- allocator and "M2 holds" -----------------------------------------------------------------
def _alloc():
    hold = OutputHold(M)
    a = TorqueAllocator(PP, M, Counters(), hold)
    a.set_params(DP)
    return a, hold


def test_allocator_routes_tau_d_by_phase_eq_torquerooting():
    a, _ = _alloc()
    a.set_params(DP.replace(preparation_enabled=False))
    a.allocate(K.PHASE_HIGH_SPEED, HS, 0.01, NAN, 5.0, 0.0, 0.0, 0.0)
    assert (a.tau1, a.tau2, a.enable, a.request) == (0.01, 0.0, True, False)
    a.allocate(K.PHASE_HIGH_FORCE, HF, 0.02, NAN, 0.0, 5.0, 0.0, 0.0)
    assert (a.tau1, a.tau2, a.request) == (0.0, 0.02, True)
    a.allocate(K.PHASE_FAULT, HS, 0.01, NAN, 5.0, 0.0, 0.0, 0.0)
    assert (a.tau1, a.tau2, a.enable, a.request, a.tau_d) == (0.0, 0.0, False, True, 0.0)


def test_allocator_nullspace_term_leaves_the_output_acceleration_unchanged():
    a, _ = _alloc()
    rng = np.random.default_rng(4)
    for _ in range(200):
        w1, w2 = rng.uniform(-300, 300, 2)
        tau_d = rng.uniform(-0.03, 0.03)
        a.allocate(K.PHASE_SYNCHRONIZING, HS, tau_d, NAN, w1, w2, 0.0, 0.0)
        with_ns = M.hs_accel(0.0, 0.0, a.tau1, a.tau2, 0.0)[0]
        main = M.hs_accel(0.0, 0.0, a.main1, a.main2, 0.0)[0]
        np.testing.assert_allclose(with_ns, main, rtol=0, atol=1e-9)
        lo1, hi1 = motor_torque_bounds(DP.m1_torque_limit, PP.m1_stall_torque,
                                       PP.m1_no_load_speed, w1)
        assert min(lo1, a.main1) - 1e-15 <= a.tau1 <= max(hi1, a.main1) + 1e-15
        assert 0.0 <= a.nullspace_scale <= 1.0


def test_nullspace_scale_is_the_largest_alpha_that_fits():
    assert nullspace_scale(0.0, 1.0, -1.0, 0.5, 0.0, -2.0, -1.0, 1.0) == 0.5
    assert nullspace_scale(0.0, 0.1, -1.0, 1.0, 0.0, 0.1, -1.0, 1.0) == 1.0
    assert nullspace_scale(1.0, 1.0, -1.0, 1.0, 0.0, 0.0, -1.0, 1.0) == 0.0


def test_output_hold_is_a_critically_damped_pd_with_anti_windup():
    hold = OutputHold(M)
    hold.start(True, 0.0, 0.0)
    c = DP.hold_gain
    # at rest 1 mrad off: tau2 = -I_HF*c^2*e/R2 (eq. f1 with w1 held at 0)
    e = 0.001
    q1 = e * M.r1
    np.testing.assert_allclose(hold.m2_torque(c, q1, 0.0, 0.0, 0.0),
                               -M.i_hf * c * c * e / M.r2, rtol=1e-12)
    # beyond HOLD_MAX_ERROR the set-point slides along
    hold.m2_torque(c, 0.05 * M.r1, 0.0, 0.0, 0.0)
    assert hold.q_hold == pytest.approx(0.05 - HOLD_MAX_ERROR)


# ---- phase machine ----------------------------------------------------------------------------
def _machine(**drv):
    faults = Faults()
    cnt = Counters()
    req = ShiftRequest(ContactDetector(4, 0.5, 0.3))
    m = PhaseMachine(cnt, req, faults)
    d = DP.replace(**drv)
    w_req = d.w_eps - 3.14
    m.set_params(d, w_req, 6 * Q1, d.engage_timeout + PP.brake_release_delay)
    seen = []
    m.on_transition = lambda t, a, b: seen.append((a, b))
    return m, faults, seen


def test_downshift_sync_engage_lock_and_upshift():
    m, faults, seen = _machine()
    m.resume(False, 0.0)
    step = lambda t, target, w1, engaged: m.advance(t, target, HS, w1, w1, engaged, True,
                                                    True, Q1)
    step(0.001, HF, 50.0, False)
    assert m.phase == K.PHASE_SYNCHRONIZING
    step(0.002, HF, 3.0, False)                         # |w1| < w_request: brake requested
    assert m.phase == K.PHASE_ENGAGING and m.counters.last_sync_duration == pytest.approx(0.001)
    step(0.003, HF, 20.0, False)                        # M1 sped up: withdrawn
    assert m.phase == K.PHASE_SYNCHRONIZING and m.counters.resyncs == 1
    step(0.004, HF, 1.0, False)
    step(0.020, HF, 0.5, True)                          # locked
    assert m.phase == K.PHASE_HIGH_FORCE and m.counters.downshift_count == 1
    assert m.counters.last_shift_duration == pytest.approx(0.019)
    step(0.021, HS, 0.0, True)
    step(0.045, HS, 0.0, False)
    assert m.phase == K.PHASE_HIGH_SPEED and m.counters.upshift_count == 1
    assert all(b in TRANSITIONS[a] for a, b in seen) and m.counters.illegal_transitions == 0
    assert not faults


@pytest.mark.parametrize('policy,phase', [('stay_high_speed', K.PHASE_HIGH_SPEED),
                                          ('fault', K.PHASE_HIGH_SPEED)])
def test_sync_timeout_policies(policy, phase):
    m, faults, _ = _machine(sync_timeout=0.01, sync_timeout_policy=policy)
    m.resume(False, 0.0)
    m.advance(0.001, HF, HF, 200.0, 200.0, False, True, True, Q1)
    m.advance(0.020, HF, HF, 200.0, 200.0, False, True, True, Q1)
    assert m.counters.sync_timeouts == 1
    if policy == 'fault':
        assert faults.codes == [K.FAULT_SYNC_TIMEOUT]
    else:
        assert m.phase == phase and m.request.inhibited and not faults
        assert m.request.target(HF) == HS            # no retry until the command changes


def test_brake_slip_in_high_force_faults_m2_holds():
    m, faults, _ = _machine()
    m.q1 = 0.0
    m.resume(True, 0.0)                               # HIGH_FORCE, M1 locked at 0
    m.q1 = 3 * Q1
    m.advance(0.001, HF, HF, 0.0, 0.0, True, True, True, Q1)
    assert not faults
    m.q1 = 7 * Q1                                     # beyond 2*(1+2N) counts
    m.advance(0.002, HF, HF, 5.0, 5.0, True, True, True, Q1)
    assert faults.codes == [K.FAULT_BRAKE_SLIP] and faults[0][1] == K.REACTION_M2_HOLDS


# ---- counters -----------------------------------------------------------------------------------
def test_state_and_diagnostics_are_generated_from_the_counters_record():
    from dsdm_driver import conversions as cv
    from dsdm_driver.controller import ControllerOutput, ShiftController
    from dsdm_driver.diagnostics import DiagnosticsWindow
    names = [e.name for e in COUNTERS]
    assert len(set(names)) == len(names) and set(Counters.__slots__) == set(names)
    # the output carries no counter: they live in one record
    assert not set(ControllerOutput.__slots__) & set(names)
    # every counter State carries comes from the record, by name
    c = ShiftController(PP, DP)
    for f in cv.STATE.fields:
        if f in names:
            assert f not in ControllerOutput.__slots__
    c.counters.superseded_commands = 3
    v = DiagnosticsWindow(0.0).values(1.0, None, c, {}, {})
    assert all(n in v for n in names) and v['superseded_commands'] == 3
    assert v['new_superseded_commands'] == 3 and v['fault_name'] == 'NONE'


def _residual_faults(lag: int, tell_applied: bool) -> list:
    """The M1 rotor alone (I1 dw1/dt = tau1 - b1 w1, q2 = 0) under a torque stepping between
    +-0.08 N*m every 20 periods, the drive applying each effort `lag` periods after the one the
    residual assumes; the residual told (or not) which effort the drive applied."""
    faults = Faults()
    r = TorqueResidual(PP, faults)
    r.set_params(DP.replace(torque_fault_threshold=0.015))
    q1 = w1 = 0.0
    sub = 50
    history = []
    for k in range(400):
        tau = 0.08 if (k // 20) % 2 == 0 else -0.08
        history.append(tau)
        r.commanded(tau, 0.0, True, k)                  # the effort answering sample k
        applied_k = max(0, k - lag)
        applied = history[applied_k]
        q_prev, w_prev = q1, w1
        for _ in range(sub):                            # the period after sample k
            w1 += (applied - PP.b1 * w1) / PP.i1 * (T / sub)
            q1 += w1 * (T / sub)
        if tell_applied:
            r.applied(applied_k)
        r.update(K.PHASE_HIGH_SPEED, q1, 0.0, q1 - q_prev, 0.0, T, w_prev, 0.0)
    return faults


def test_torque_residual_integrates_the_effort_the_drive_applied():
    """A realtime drive applies an effort one period late now and then: the residual must use
    that effort's torques (the sample's effort_sequence), not the newest command."""
    assert _residual_faults(0, False) == [] and _residual_faults(0, True) == []
    for lag in (1, 2, 3):
        assert _residual_faults(lag, True) == [], lag       # told: no fault
    assert _residual_faults(3, False)                       # the old way: a spurious fault
