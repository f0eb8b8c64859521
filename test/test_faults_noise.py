"""Robustness of the driver to sensor noise (issue 7), unit tier: no rclpy, no processes.

The velocity estimator (dsdm_driver/estimator.py) against closed forms, and the closed loop of
the real controller with the real sim core (tools/closed_loop.py, lockstep semantics) with
seeded noise: drive velocity noise (sim.velocity_noise) and count jitter
(sim.encoder_noise_ticks). The figures the report quotes are printed (pytest -s).

Before the fix (the committed driver, same seeds 1-4, in-process): with sim.encoder_noise_ticks 1
fixed_ground contact -> HF took 145.7 ms / never / never / 455.7 ms (47-192 brake-request edges),
the constant-speed shift without preparation 85 ms / 39 ms / never; with sim.velocity_noise
5 rad/s stiff_object never engaged in 3 of 4 runs (195-248 edges, the contact "detected"
40-69 ms before the real one). After: the assertions below (FAULTS.md has the table).
"""
import math
import random

import numpy as np
import pytest

from dsdm_driver import controller as C
from dsdm_driver.estimator import VelocityEstimator, velocity_quantum
from dsdm_driver.params import ParameterError, validate_set
from dsdm_sim_node.sim_params import load_defaults
from tools.closed_loop import constant, random_schedule, run, scenario_schedule

PP, DP, SP = load_defaults()
Q = 2 * math.pi / PP.m1_encoder_ticks          # one count [rad]
T = 1.0 / DP.control_rate
QUANTUM = velocity_quantum(PP.m1_encoder_ticks, DP.control_rate)


# ---- the estimator against closed forms ---------------------------------------------------------
def test_quantum_is_one_count_per_period():
    assert QUANTUM == pytest.approx(2 * math.pi / 2000 * 1000)        # 3.14 rad/s
    c = C.ShiftController(PP, DP)
    assert c.w_request == pytest.approx(DP.w_eps - QUANTUM)          # request margin


def test_ideal_encoder_gives_the_drive_velocity_clamped_to_one_count():
    e = VelocityEstimator(PP.m1_encoder_ticks, noise_ticks=0)
    assert e.update(0.0, 12.5, T) == 12.5                           # first sample: the drive's
    theta = 0.0
    for v_drive in (40.0, 40.0 + 0.5 * QUANTUM, 40.0 + 7.0, 40.0 - 9.0):
        theta += 40.0 * T                                           # encoders say 40 rad/s
        w = e.update(theta, v_drive, T)
        assert w == pytest.approx(min(max(v_drive, 40.0 - QUANTUM), 40.0 + QUANTUM))


def test_jitter_smoothing_divides_the_variance_by_three_and_big_changes_pass_at_once():
    rng = random.Random(3)
    e = VelocityEstimator(PP.m1_encoder_ticks, noise_ticks=1)
    assert e.beta == 0.5
    w_true, theta, prev_count, out, raw = 100.0, 0.0, None, [], []
    for _ in range(4000):
        theta += w_true * T
        count = math.floor(theta / Q) + rng.randint(-1, 1)
        fd = (count - prev_count) * Q / T if prev_count is not None else w_true
        prev_count = count
        out.append(e.update(count * Q, fd, T))
        raw.append(fd)
    out, raw = np.array(out[10:]), np.array(raw[10:])
    # first-order smoothing with beta: variance * beta / (2 - beta) = / 3 for white input
    # (the finite difference of jitter is not white: lag-1 correlation -1/2 makes it ~/4)
    ratio = np.var(out) / np.var(raw)
    assert 0.15 < ratio < 1.0 / 3.0 + 0.02, ratio
    assert abs(np.mean(out) - w_true) < 0.2
    # a change larger than the band (1 + 2N counts per period) is followed in the same sample
    theta += 0.0
    w = e.update(theta, 0.0, T)                   # the motor stopped dead (e.g. a rigid impact)
    assert w == pytest.approx(0.0, abs=QUANTUM)


def test_plausibility_stuck_reading_and_rebase():
    e = VelocityEstimator(PP.m1_encoder_ticks, noise_ticks=1, jump_ticks=200)
    e.update(0.0, 50.0, T)
    assert e.plausible(50.0 * T + 199 * Q, T) and not e.plausible(50.0 * T + 201 * Q, T)
    e.note_raw(1.0, 50.0)
    assert e.stuck(1.0, 50.0, T)                                 # repeated while moving
    assert not e.stuck(1.0, 0.0, T) and not e.stuck(1.0 + Q, 50.0, T)
    e2 = VelocityEstimator(PP.m1_encoder_ticks, noise_ticks=0, jump_ticks=200)
    e2.update(0.0, 10.0, T)
    jumped = 10.0 * T + 500 * Q
    e2.note_raw(jumped, 10.0)                                    # a rejected jump ...
    assert e2.follows_raw(jumped + 10.0 * T, T)                 # ... that persists
    off = e2.rebase()
    assert off == pytest.approx(jumped)
    assert e2.update(jumped + 10.0 * T, 10.0, T) == pytest.approx(10.0)


def test_plausibility_after_a_gap_uses_the_samples_own_velocity():
    """After a 0.333 s gap (a DDS stall) in which M2 accelerated at a constant 4500 rad/s^2,
    the constant-velocity prediction is off by 250 rad (79,400 counts, more than the 200 counts
    per period spanned, 66,600, that the check allows: the session's "encoder jump of -78776
    counts"); the trapezoid with the sample's own velocity is exact. A jump on top of that is
    still one."""
    e = VelocityEstimator(PP.m2_encoder_ticks, noise_ticks=0, jump_ticks=200)
    e.update(0.0, 100.0, T)
    k = 333
    dt, a = k * T, 4500.0
    v_end = 100.0 + a * dt
    theta = 100.0 * dt + 0.5 * a * dt * dt                 # constant acceleration
    assert not e.plausible(theta, dt, k)                   # constant velocity: a "jump"
    assert e.plausible(theta, dt, k, v_end)                # the trapezoid: exact
    assert abs(e.deviation(theta, dt, k, v_end)) < 1e-9
    assert not e.plausible(theta + 1.01 * k * 200 * e.q, dt, k, v_end)
    # over one period the prediction stays the estimate's velocity (v_end not used)
    assert e.deviation(0.5, T, 1.0, 1e6) == e.deviation(0.5, T)


def test_w_eps_must_exceed_two_counts_per_period():
    from dsdm_driver.params import load_parameter_file, default_parameter_file
    values = load_parameter_file(default_parameter_file())
    values['driver.w_eps'] = 2 * QUANTUM * 0.99
    with pytest.raises(ParameterError, match='driver.w_eps.*encoder'):
        validate_set(values, ('plant', 'driver'))


# ---- closed loop with noise -------------------------------------------------------------------
def _contact_run(scenario, sim):
    r = run(scenario, 0.3, constant(0.02), sim=sim)
    t_contact = r.first_contact
    lock = r.core.plant.last_brake_lock_time
    edges = sum(1 for a, b in zip(r.rows, r.rows[1:]) if a.brake_request != b.brake_request)
    detect = next(x.t for x in r.rows if x.phase == C.PHASE_SYNCHRONIZING)
    # the invariant: never a brake request with |w1| >= w_eps (the driver's estimate) outside
    # the fail-safe phases
    bad = [x for x in r.rows if x.brake_request and x.phase not in (C.PHASE_DISABLED,
           C.PHASE_FAULT, C.PHASE_HIGH_FORCE) and abs(x.m1_velocity) >= DP.w_eps]
    return dict(c2hf=lock - t_contact, edges=edges, detect=detect - t_contact, bad=len(bad),
                fault=r.ctrl.out.fault, resyncs=r.ctrl.counters.resyncs,
                w1_at_lock=r.core.plant.last_lock[3])


NOISES = {
    'clean': {},
    'velocity_noise_0.02': {'velocity_noise': 0.02},
    'velocity_noise_5': {'velocity_noise': 5.0},
    'encoder_noise_1': {'encoder_noise_ticks': 1},
    'both': {'encoder_noise_ticks': 1, 'velocity_noise': 2.0},
}


@pytest.mark.parametrize('noise', list(NOISES))
@pytest.mark.parametrize('scenario', ['stiff_object', 'fixed_ground'])
def test_contact_shift_with_noise(scenario, noise, record_property):
    results = [_contact_run(scenario, dict(NOISES[noise], seed=seed)) for seed in (1, 2, 3, 4)]
    worst = max(r['c2hf'] for r in results)
    print(f'  {scenario} {noise}: contact->HF {[round(1e3 * r["c2hf"], 2) for r in results]} ms, '
          f'request edges {[r["edges"] for r in results]}, detection after contact '
          f'{[round(1e3 * r["detect"], 1) for r in results]} ms')
    record_property('contact_to_hf_max_ms', round(1e3 * worst, 2))
    for r in results:
        assert r['fault'] == '' and r['bad'] == 0, r
        assert 0.0 <= r['detect'] <= 0.002, r            # never before the real contact
        assert abs(r['w1_at_lock']) < DP.w_eps, r
    if noise == 'both':
        assert max(r['edges'] for r in results) <= 3 and worst <= 0.045
    else:
        assert all(r['edges'] == 1 and r['resyncs'] == 0 for r in results), results
        assert worst <= 0.030, results                   # the clean-sensor bound holds


@pytest.mark.parametrize('noise', ['clean', 'velocity_noise_5', 'encoder_noise_1'])
def test_constant_speed_shift_without_preparation_does_not_chatter(noise):
    shifts = []
    for seed in (1, 2, 3):
        r = run('constant_speed_shift', 0.55, scenario_schedule('constant_speed_shift'),
                sim=dict(NOISES[noise], seed=seed), drv={'preparation_enabled': False})
        o, n = r.ctrl.out, r.ctrl.counters
        edges = sum(1 for a, b in zip(r.rows, r.rows[1:]) if a.brake_request != b.brake_request)
        shifts.append(round(1e3 * n.last_shift_duration, 1))
        assert o.fault == '' and n.downshift_count == 1, o.fault
        assert edges == 1 and n.resyncs == 0, (noise, seed, edges)
        assert n.last_shift_duration <= 0.040
    print(f'  constant_speed_shift prep off {noise}: shift {shifts} ms')


def test_no_false_faults_under_noise_and_random_commands():
    schedule = random_schedule(seed=7, seconds=3.0)
    for sim in ({'encoder_noise_ticks': 1}, {'velocity_noise': 5.0}):
        r = run('free_motion', 3.0, schedule, sim=dict(sim, seed=2))
        o, n = r.ctrl.out, r.ctrl.counters
        assert n.faults == 0 and n.illegal_transitions == 0, o.fault
        assert n.downshift_count >= 3 and n.upshift_count >= 3
        for x in r.rows:
            assert abs(x.m1_torque) <= DP.m1_torque_limit and abs(x.m2_torque) <= \
                DP.m2_torque_limit
