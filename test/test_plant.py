"""The hybrid plant of dsdm_sim_node (issue 3), in-process and deterministic: exact integration,
the seed's table, the brake (lock map, delays, slip), impacts, events inside sub-steps,
environments, sensors and scenario files."""
import math

import pytest

from dsdm_driver.model import DsdmModel, saturate_motor_torque
from dsdm_sim_node.sim_params import load_defaults
from dsdm_sim_node import environments as envs
from dsdm_sim_node.plant import LOCKED, OPEN, SLIPPING, Plant
from dsdm_sim_node.scenario import ScenarioError, list_scenarios, load_scenario, validate
from dsdm_sim_node.sensors import Sensors
from dsdm_sim_node.spec_table import measure_spec_table

PP, _, SP = load_defaults()
MODEL = DsdmModel(PP)
UNDAMPED = PP.replace(b1=0.0, b2=0.0, bo=0.0)


def plant(params=PP, **kw):
    return Plant(params, 1000.0, 20, **kw)


# ---- exact integration ---------------------------------------------------------------------
@pytest.mark.parametrize('locked', [False, True])
def test_energy_conserved_without_damping(locked):
    p = plant(UNDAMPED, w_o=0.8, w1=0.0 if locked else -120.0, brake_engaged=locked)
    e0 = p.kinetic_energy()
    for _ in range(10000):                      # 10 s of sim time
        p.step(0.0, 0.0, locked)
    assert abs(p.kinetic_energy() - e0) / e0 < 1e-6
    assert p.t == pytest.approx(10.0, abs=1e-12)


def test_work_of_the_torques_equals_the_energy_change():
    p = plant(UNDAMPED, w_o=0.1, w1=2.0)
    e0 = p.kinetic_energy()
    work = 0.0
    for k in range(2000):
        t1, t2 = 1e-3 * math.sin(k * 0.01), 2e-4 * math.cos(k * 0.013)
        th1, th2 = p.theta1, p.theta2
        p.step(t1, t2)
        assert p.tau1_applied == pytest.approx(t1, rel=1e-12, abs=1e-18)   # inside the
        assert p.tau2_applied == pytest.approx(t2, rel=1e-12, abs=1e-18)   # envelope
        work += t1 * (p.theta1 - th1) + t2 * (p.theta2 - th2)
    assert p.kinetic_energy() - e0 == pytest.approx(work, rel=1e-8)


def test_output_angle_is_the_encoder_kinematics():
    p = plant(w_o=0.4, w1=3.0)
    for _ in range(300):
        p.step(0.01, 0.001)
    assert p.q_o == pytest.approx(p.theta1 / PP.r1 + p.theta2 / PP.r2, rel=1e-12)
    assert p.w_o == pytest.approx(p.w1 / PP.r1 + p.w2 / PP.r2, rel=1e-12)


@pytest.mark.parametrize('make_env', [
    lambda: envs.FixedObstacle(0.4),
    lambda: envs.HeavyObject(0.4, inertia=0.5, static_friction=4.0, kinetic_friction=3.0),
    lambda: envs.CompliantObject(0.4, stiffness=10.0, damping=0.05),
])
def test_fast_path_is_bit_identical_to_the_general_path(make_env):
    runs = []
    for fast in (True, False):
        p = plant(environment=make_env())
        p.fast = fast
        p.event_log = []
        for k in range(1800):
            lock = k > 900
            p.step(0.0 if lock else 0.03, 0.02 if lock else 0.001 * math.sin(k * 0.01), lock)
        runs.append((p.q_o, p.theta1, p.w_o, p.w1, p.contact_torque, p.event_log))
    assert runs[0] == runs[1]
    assert runs[0][5]                            # it did touch and lock


# ---- the seed's table ------------------------------------------------------------------------
def test_spec_table_within_0_1_percent():
    """The README's claim: every figure of the seed's Table I within 0.1 % on the plant."""
    table = measure_spec_table(PP, SP)
    for key, row in table.items():
        if math.isnan(row['seed']):
            continue
        assert abs(row['error_pct']) < 0.1, (key, row)
    assert 220.0 < table['hs_max_velocity_m2_adding']['sim'] < 240.0


# ---- brake -------------------------------------------------------------------------------
def test_locked_brake_holds_m1_exactly_and_follows_the_hf_equation():
    p = plant(w_o=0.2, brake_engaged=True)
    tau2 = 0.001                                  # inside the envelope all along
    w_inf = PP.r2 * tau2 / MODEL.b_hf
    for k in range(1, 801):
        p.step(0.05, tau2, True)                  # M1's torque goes into the brake
        assert p.w1 == 0.0
        t = k * 1e-3
        ref = w_inf + (0.2 - w_inf) * math.exp(-MODEL.b_hf / MODEL.i_hf * t)
        assert p.w_o == pytest.approx(ref, rel=1e-9)
    assert p.brake == LOCKED


def test_engage_at_100_rad_s_gives_the_seed_impulsive_deceleration():
    p = plant(w_o=1.0, w1=100.0)
    before = []
    for k in range(40):
        before.append((p.t, p.w_o, p.w1))
        p.step(0.0, 0.0, True)                   # request at t = 0, locks 15 ms later
        if p.brake == LOCKED:
            break
    t_lock, wo_m, wo_p, w1_m = p.last_lock
    assert t_lock == pytest.approx(PP.brake_engage_delay, abs=1e-9)
    seed = -w1_m / (PP.r1 * (PP.io / (PP.i2 * PP.r2 ** 2) + 1.0))
    assert wo_p - wo_m == pytest.approx(seed, rel=0.02)
    # as the 1 kHz samples see it: the jump across the period of the lock
    t_prev, wo_prev, w1_prev = before[-1]
    seed_sampled = -w1_prev / (PP.r1 * (PP.io / (PP.i2 * PP.r2 ** 2) + 1.0))
    assert p.w_o - wo_prev == pytest.approx(seed_sampled, rel=0.02)
    assert p.w1 == 0.0 and abs(seed) > 3.0


def test_brake_delays_and_release():
    p = plant()
    p.event_log = []
    for _ in range(30):
        p.step(0.0, 0.0, True)
    assert p.brake == LOCKED
    for _ in range(30):
        p.step(0.0, 0.0, False)
    assert p.brake == OPEN
    (t_lock, tag_l), (t_rel, tag_r) = p.event_log
    assert (tag_l, tag_r) == ('brake_lock', 'brake_release')
    assert t_lock == pytest.approx(PP.brake_engage_delay, abs=1e-9)
    assert t_rel == pytest.approx(0.030 + PP.brake_release_delay, abs=1e-9)
    # a request withdrawn before the delay has elapsed does nothing
    q = plant()
    for _ in range(5):
        q.step(0.0, 0.0, True)
    for _ in range(30):
        q.step(0.0, 0.0, False)
    assert q.brake == OPEN and math.isnan(q.last_brake_lock_time)


def test_power_off_closes_the_brake():
    p = plant(w_o=0.1)
    for _ in range(20):
        p.step(0.05, 0.01, False, enable=False)
    assert p.brake == LOCKED and p.tau1_applied == 0.0 and p.tau2_applied == 0.0


def test_torque_beyond_holding_makes_the_brake_slip_and_it_resticks():
    weak = PP.replace(brake_holding_torque=0.5, brake_slip_torque=0.4)
    p = plant(weak, environment=envs.FixedObstacle(0.001), brake_engaged=True)
    p.event_log = []
    # M2 at stall against the obstacle: the brake must give (R2/R1)*tau2 = 0.61 > 0.5 N*m
    slipped = False
    for _ in range(100):
        p.step(0.0, PP.m2_stall_torque, True)
        slipped |= p.brake == SLIPPING
    assert slipped and p.brake == SLIPPING and p.w1 != 0.0
    assert p.env.held                          # output pressed on the obstacle, M1 turning
    assert any(tag == 'slip' for _, tag in p.event_log)
    # while slipping, M1 obeys its equation with the brake friction 0.4 N*m against it
    # (M2's torque through the envelope at its speed)
    for dt in (1e-5,) * 3:
        t2 = saturate_motor_torque(PP.m2_stall_torque, p.w2, PP.m2_stall_torque,
                                   PP.m2_no_load_speed)
        a1 = MODEL.output_held_accel(p.w1, -math.copysign(0.4, p.w1), t2)
        w1_before = p.w1
        p.step(0.0, PP.m2_stall_torque, True, dt=dt)
        assert (p.w1 - w1_before) / dt == pytest.approx(a1, abs=0.5)
    assert 0.4 / MODEL.h22 > 900.0          # the scale of that check
    # a holdable torque: M1 decelerates to 0 and the brake sticks again
    for _ in range(200):
        p.step(0.0, 0.005, True)
    assert p.brake == LOCKED and p.w1 == 0.0
    assert any(tag == 'stick' for _, tag in p.event_log)


# ---- impacts and events ------------------------------------------------------------------------
def test_hs_rigid_impact_with_m1_prepared_transfers_the_jump_to_m1():
    # the output moves on M2 (w1 = 0), M1 kept at 0 by a nullspace speed loop as the driver's
    # preparation controller does (seed eq. prep), until it hits a rigid obstacle
    p = plant(w_o=1.0, w1=0.0, environment=envs.FixedObstacle(0.05))
    samples = []
    while p.last_impact is None:
        samples.append((p.w_o, p.w1, p.w2))
        p.step(*MODEL.nullspace_torques(300.0 * (0.0 - p.w1)))
    t, wo_m, w1_m, wo_p, w1_p, p_o = p.last_impact
    assert abs(w1_m) < 0.5 and wo_m > 0.9           # w1 ~ 0 next to its jump of ~23 rad/s
    assert wo_p == pytest.approx(0.0, abs=1e-12)          # plastic
    assert w1_p - w1_m == pytest.approx(MODEL.delta_w1_impact(p_o), rel=0.02)
    dw2 = MODEL.w2(wo_p, w1_p) - MODEL.w2(wo_m, w1_m)
    assert abs(dw2) < 0.05 * abs(w1_p - w1_m)
    # and as the 1 kHz samples see it
    wo_b, w1_b, w2_b = samples[-1]
    assert p.w1 - w1_b == pytest.approx(MODEL.delta_w1_impact(-MODEL.output_inertia_hs() * wo_b),
                                        rel=0.02)
    assert abs(p.w2 - w2_b) < 0.1 * abs(p.w1 - w1_b)   # (the loop kept pushing after the impact)


def test_events_are_located_inside_the_substep():
    # constant speed (no damping, no torque): the impact instant is position / speed
    p = plant(UNDAMPED, w_o=0.7, w1=3.0, environment=envs.FixedObstacle(0.012345))
    p.event_log = []
    for _ in range(30):
        p.step(0.0, 0.0)
    (t_imp, tag), = p.event_log
    assert tag == 'impact'
    assert t_imp == pytest.approx(0.012345 / 0.7, abs=1e-12)
    assert (t_imp / p.h) % 1.0 > 1e-3                      # not on a sub-step boundary
    assert p.q_o == 0.012345
    # the brake locks at request + delay, not at the next tick
    q = plant(PP.replace(brake_engage_delay=0.0123456))
    q.event_log = []
    for _ in range(20):
        q.step(0.0, 0.0, True)
    assert q.event_log[0] == (pytest.approx(0.0123456, abs=1e-12), 'brake_lock')


def test_restitution_bounces_and_contact_separates_when_pulling():
    p = plant(w_o=1.0, environment=envs.FixedObstacle(0.02, restitution=0.5))
    while p.last_impact is None:
        p.step(0.0, 0.0)
    assert p.last_impact[3] == pytest.approx(-0.5 * p.last_impact[1], rel=1e-9)
    assert not p.env.held
    q = plant(environment=envs.FixedObstacle(0.01))
    for _ in range(200):
        q.step(0.02, 0.0)                       # pushes: held
    assert q.env.held and q.contact_torque < 0.0
    q.step(-0.02, 0.0)                          # pulls: separates at once
    assert not q.env.held and q.w_o < 0.0


def test_heavy_object_hs_cannot_push_it_hf_can():
    env = envs.HeavyObject(0.02, inertia=0.5, static_friction=4.0, kinetic_friction=3.0)
    p = plant(environment=env)
    for _ in range(500):
        p.step(PP.m1_stall_torque, 0.0)          # HS, M2 free: far below static friction
    q_hs = env.q
    assert env.state in ('stuck', 'apart') and abs(env.u) < 1e-9
    for _ in range(40):
        p.step(0.0, 0.02, True)                  # lock (15 ms), then HF: R2*0.02 = 9.5 N*m
    for _ in range(500):
        p.step(0.0, 0.02, True)
    assert p.brake == LOCKED and env.state == 'carried'
    assert env.q > q_hs + 0.05 and p.w_o > 0.1
    assert p.contact_torque == pytest.approx(-3.0 - 0.5 * 0.0, abs=0.5)


def test_compliant_object_equilibrium():
    env = envs.CompliantObject(0.01, stiffness=10.0, damping=0.5)
    p = plant(environment=env)
    for _ in range(3000):
        p.step(0.02, 0.0)
    tau_out = -p.contact_torque
    assert p.env.contact
    assert (p.q_o - 0.01) * 10.0 == pytest.approx(tau_out, rel=1e-3)


def test_bad_and_saturated_inputs_are_counted():
    p = plant()
    p.step(math.nan, 0.0)
    p.step(0.0, math.inf)
    assert p.bad_inputs == 2 and p.tau1_applied == 0.0 and p.tau2_applied == 0.0
    p.step(5.0, 0.0)
    assert p.saturated_inputs == 1       # the envelope (M1 speeds up within the period)
    assert p.tau1_applied == pytest.approx(PP.m1_stall_torque, rel=0.02)


# ---- sensors ------------------------------------------------------------------------------------
def _sp(**kw):
    return SP.replace(**kw)


def test_encoder_quantisation_and_raw_velocity():
    s = Sensors(PP, _sp(velocity_filter_cutoff=0.0))
    res = 2 * math.pi / PP.m1_encoder_ticks
    a1, v1, a2, v2, _ = s.sample(0.0105, -0.0105)
    assert a1 == math.floor(0.0105 / res) * res and a2 == math.floor(-0.0105 / res) * res
    b1, u1, *_ = s.sample(0.0105 + 50 * res + res / 3, 0.0)
    assert b1 - a1 == pytest.approx(50 * res, rel=1e-12)
    assert u1 == pytest.approx(50 * res * 1000.0, rel=1e-12)


def test_velocity_filter_is_first_order():
    fc = 50.0
    s = Sensors(PP, _sp(velocity_filter_cutoff=fc))
    w = 100.0
    s.sample(0.0, 0.0)
    alpha = 1 - math.exp(-2 * math.pi * fc * 1e-3)
    for k in range(1, 40):
        _, v1, *_ = s.sample(w * k * 1e-3, 0.0)
    # a ramp through the encoder: the filter converges to w with the first-order time constant
    assert v1 == pytest.approx(w, rel=0.05)
    s2 = Sensors(PP, _sp(velocity_filter_cutoff=fc))
    s2.sample(0.0, 0.0)
    _, v_first, *_ = s2.sample(w * 1e-3, 0.0)
    res = 2 * math.pi / PP.m1_encoder_ticks
    raw = math.floor(w * 1e-3 / res) * res * 1000.0
    assert v_first == pytest.approx(alpha * raw, rel=1e-12)


def test_noise_is_seeded_and_latency_is_whole_periods():
    def run(seed, latency=0):
        s = Sensors(PP, _sp(velocity_noise=0.5, encoder_noise_ticks=2, seed=seed,
                            latency_periods=latency))
        return [s.sample(0.01 * k, -0.02 * k) for k in range(100)]
    assert run(5) == run(5)
    assert run(5) != run(6)
    assert run(5, latency=3)[3:] == run(5)[:-3]
    assert run(5, latency=3)[:3] == [run(5)[0]] * 3


def test_brake_flag_only_when_sensed():
    assert Sensors(PP, _sp(brake_sensed=True)).sample(0, 0, brake_engaged=True)[4] is True
    assert Sensors(PP, _sp(brake_sensed=False)).sample(0, 0, brake_engaged=True)[4] is False


# ---- scenarios ----------------------------------------------------------------------------------
def test_every_scenario_file_loads_and_runs():
    names = list_scenarios()
    for want in ('free_motion', 'fixed_ground', 'stiff_object', 'compliant_object',
                 'constant_speed_shift'):
        assert want in names
    for name in names:
        sc = load_scenario(name)
        c = sc.command
        assert abs(c['torque']) <= PP.m2_stall_torque
        assert c['duration'] > 0
        p = Plant(PP, 1000.0, 20, sc.build_environment(), **sc.plant_kwargs())
        for _ in range(100):
            p.step(c['torque'], 0.0)
    stiff = load_scenario('stiff_object').environment
    assert 2.0 < stiff['static_friction'] < PP.r2 * load_scenario('stiff_object').command['torque']


@pytest.mark.parametrize('doc,key', [
    ({'environment': {'type': 'wall'}}, 'environment.type'),
    ({'environment': {'type': 'fixed_obstacle'}}, 'environment.position'),
    ({'environment': {'type': 'fixed_obstacle', 'position': 0.1, 'restitution': 2}},
     'environment.restitution'),
    ({'environment': {'type': 'heavy_object', 'position': 0.1, 'inertia': 1,
                      'static_friction': 1, 'kinetic_friction': 2}},
     'environment.kinetic_friction'),
    ({'initial': {'output_speed': 1}}, 'initial.output_speed'),
    ({'command': {'mode': 3}}, 'command.mode'),
    ({'command': {'driver': {'w_eps': -1}}}, 'driver.w_eps'),
    ({'command': {'driver': {'nope': 1}}}, 'command.driver.nope'),
    ({'command': {'changes': [{'mode': 2}]}}, 'command.changes[0].time'),
    ({'extra': 1}, 'extra'),
])
def test_scenario_errors_name_the_key(doc, key):
    with pytest.raises(ScenarioError) as e:
        validate(doc, 'x.yaml')
    assert key in str(e.value) and str(e.value).startswith('x.yaml: ')


def test_unknown_scenario_name_lists_the_known_ones():
    with pytest.raises(ScenarioError) as e:
        load_scenario('no_such_scenario')
    assert 'sim.scenario' in str(e.value) and 'fixed_ground' in str(e.value)


# ---- the drive's effort watchdog (sim_core) ------------------------------------------------------
def test_the_effort_watchdog_is_armed_by_an_enabling_effort_and_reports_what_it_applied():
    from dsdm_sim_node.sim_core import SimCore
    core = SimCore(PP, SP)
    n = int(round(3 * SP.effort_timeout * SP.rate))
    for _ in range(n):                      # no driver yet: nothing to trip
        core.step(None)
    assert core.watchdog_trips == 0 and core.drive_enabled and core.effort_sequence == -1
    core.step((core.seq, 0.0, 0.0, True, False))     # a fail-safe effort: not armed either
    for _ in range(n):
        core.step(None)
    assert core.watchdog_trips == 0 and core.effort_sequence == n
    core.step((core.seq, 0.001, 0.0, False, True))   # torque on: armed
    k = 0
    while not core.watchdog_tripped:
        core.step(None)
        k += 1
    assert k == int(round(SP.effort_timeout * SP.rate)) and core.watchdog_trips == 1
    assert not core.drive_enabled and not core.watchdog_armed
    core.step((core.seq, 0.001, 0.0, False, True))   # the stream is back: re-armed
    assert core.drive_enabled and core.watchdog_armed and core.effort_sequence == core.seq - 1

