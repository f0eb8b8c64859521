"""identify: the output-error fit recovers known plant parameters from bags the sim wrote, and
the command line's contract. No rclpy needed for the fit (bags are written with our codecs)."""
import math
import os
import re
import subprocess

import numpy as np
import pytest

from dsdm_driver.bag import metadata as md
from dsdm_driver.bag.writer import BagWriter
from dsdm_driver.cdr import EFFORT, FEEDBACK
from dsdm_driver.params import default_parameter_file, load_defaults
from dsdm_sim_node import identify as I
from dsdm_sim_node.plant import Plant
from tools.processes import executable

PP0, _ = load_defaults()
TRUE = dict(i1=1.2e-6, i2=0.8e-6, io=3.0e-3, b1=4.0e-6, b2=3.0e-6,
            m2_coulomb_friction=2.0e-4, m2_static_friction=3.0e-4)
KEYS = ('i1', 'i2', 'io', 'b1', 'b2', 'm2_coulomb_friction')


def _write_bag(path, pp, locked: bool, seconds=0.8, seed=1):
    """A bag of the free plant driven by random torque steps (100 ms each), encoders
    quantised to counts, 1 kHz; the effort of sample k is applied until sample k+1."""
    rng = np.random.default_rng(seed)
    plant = Plant(pp, 1000.0, 20, brake_engaged=locked)
    n = int(seconds * 1000)
    w = BagWriter(path)
    tf = w.add_topic('/dsdm/hw/feedback', 'dsdm_msgs/msg/ActuatorFeedback', [md.qos_profile()])
    te = w.add_topic('/dsdm/hw/effort', 'dsdm_msgs/msg/ActuatorEffort', [md.qos_profile()])
    tau1 = tau2 = 0.0
    q = I.TICK
    t0 = 1_700_000_000_000_000_000
    for k in range(n):
        if k % 100 == 0:
            tau1 = 0.0 if locked else float(rng.uniform(-0.03, 0.03))
            tau2 = float(rng.uniform(-0.004, 0.004))
        stamp = t0 + k * 1_000_000
        th1 = round(plant.theta1 / q) * q
        th2 = round(plant.theta2 / q) * q
        w.write(tf, FEEDBACK.pack(stamp, (k, th1, plant.w1, th2, plant.w2, locked, True, True,
                                          k - 1, 0.0, 0.0)), stamp, stamp, k)
        w.write(te, EFFORT.pack(stamp, (k, tau1, tau2, locked, True)), stamp, stamp, k)
        plant.step(tau1, tau2, locked, True)
    w.close()
    return path


@pytest.fixture(scope='module')
def bags(tmp_path_factory):
    d = tmp_path_factory.mktemp('identify')
    pp = PP0.replace(**TRUE)
    return [_write_bag(str(d / 'hs'), pp, False, seed=1), _write_bag(str(d / 'hf'), pp, True,
                                                                     seed=2)]


def test_windows_keep_a_steady_brake_and_leave_stalls_out(bags):
    rec = I.read_record(bags[0])
    ws = I.windows(rec, 0.2)
    assert len(ws) >= 3 and all(not w.locked for w in ws)
    assert all(rec.t[w.i0] >= I.SETTLE_S - 1e-9 for w in ws)
    rec.t[600:] += 0.05                       # a 50 ms stall at sample 600
    ws2 = I.windows(rec, 0.2)
    assert all(not (w.i0 < 600 < w.i1) for w in ws2)


def test_the_true_parameters_replay_the_bag_to_the_count(bags):
    wins = [w for b in bags for w in I.windows(I.read_record(b), 0.2)]
    _, per = I.residuals(PP0.replace(**TRUE), wins)
    assert max(per) < 1.0                      # rms under one encoder count per window


def test_the_fit_recovers_known_parameters(bags):
    wins = [w for b in bags for w in I.windows(I.read_record(b), 0.2)]
    start = PP0.replace(**{**TRUE, **{k: TRUE[k] * f for k, f in
                                      zip(KEYS, (1.2, 0.8, 1.15, 0.8, 1.25, 0.85))}})
    res = I.fit(start, wins, KEYS)
    for k in KEYS:
        np.testing.assert_allclose(res.values[k], TRUE[k], rtol=0.05, err_msg=k)
        assert res.sigma[k] < 0.05 * TRUE[k]
    assert res.cost_end < 1.0 < res.cost_start and not res.excluded


REG = dict(i1=3.0e-5, i2=1.5e-5, io=3.49e-3, b1=1.5e-4, b2=2.0e-4, m1_coulomb_friction=0.02,
           m1_static_friction=0.02, m2_coulomb_friction=0.04, m2_static_friction=0.06,
           m1_stall_torque=0.3, m2_stall_torque=0.3, m1_no_load_speed=5000.0,
           m2_no_load_speed=5000.0)


def _write_mode_bag(path, pp, locked, seconds=3.0, seed=5):
    """Like _write_bag with the prototype's habits: in HS only M1 is driven (M2 held by its
    friction), in HF M2 turns one way with torque steps around its friction."""
    rng = np.random.default_rng(seed)
    plant = Plant(pp, 1000.0, 10, brake_engaged=locked)
    w = BagWriter(path)
    tf = w.add_topic('/dsdm/hw/feedback', 'dsdm_msgs/msg/ActuatorFeedback', [md.qos_profile()])
    te = w.add_topic('/dsdm/hw/effort', 'dsdm_msgs/msg/ActuatorEffort', [md.qos_profile()])
    t0, q = 1_700_000_000_000_000_000, I.TICK
    tau1 = tau2 = 0.0
    for k in range(int(seconds * 1000)):
        if k % 150 == 0:
            tau1 = 0.0 if locked else float(rng.uniform(0.03, 0.2))
            tau2 = float(rng.uniform(0.08, 0.2)) if locked else 0.0
        stamp = t0 + k * 1_000_000
        w.write(tf, FEEDBACK.pack(stamp, (k, round(plant.theta1 / q) * q, plant.w1,
                                          round(plant.theta2 / q) * q, plant.w2, locked, True,
                                          True, k - 1, 0.0, 0.0)), stamp, stamp, k)
        w.write(te, EFFORT.pack(stamp, (k, tau1, tau2, locked, True)), stamp, stamp, k)
        plant.step(tau1, tau2, locked, True)
    w.close()
    return path


def test_stage_one_regression_recovers_the_mode_dynamics(tmp_path):
    pp = PP0.replace(**REG)
    recs = [I.read_record(_write_mode_bag(str(tmp_path / 'hs'), pp, False)),
            I.read_record(_write_mode_bag(str(tmp_path / 'hf'), pp, True))]
    vals, rep = I.regression(PP0.replace(io=REG['io'], bo=pp.bo), recs)
    j_hs, j_hf = REG['i1'] + REG['io'] / pp.r1 ** 2, REG['i2'] + REG['io'] / pp.r2 ** 2
    np.testing.assert_allclose(rep['hs']['inertia'], j_hs, rtol=0.05)
    np.testing.assert_allclose(rep['hf']['inertia'], j_hf, rtol=0.05)
    for k in ('m1_coulomb_friction', 'm2_coulomb_friction'):
        np.testing.assert_allclose(vals[k], REG[k], rtol=0.1, err_msg=k)
    np.testing.assert_allclose(vals['b2'], REG['b2'], rtol=0.1)


def test_m2_breaks_away_along_its_torque_and_a_lower_breakaway_sets_its_coulomb(tmp_path,
                                                                             monkeypatch):
    """m2_breakaway counts only starts in the direction of M2's torque (one the other way is
    M2 back-driven); a breakaway below the HF line's Coulomb intercept (the prototype's case)
    becomes M2's Coulomb and static friction, the line's viscous term kept."""
    n = 200
    t = np.arange(n) * 0.002
    theta2 = np.where(t < 0.2, 0.0, (t - 0.2) * 40.0)        # at rest, then turning forward
    for tau, counted in ((0.03, [0.03]), (-0.03, []), (0.0, [])):
        rec = I.Record('r', t, np.zeros(n), theta2, np.zeros(n), np.zeros(n),
                       np.zeros(n, bool), np.zeros(n), np.full(n, tau), np.zeros(n, bool),
                       np.ones(n, bool))
        np.testing.assert_allclose(I.m2_breakaway(rec), counted, err_msg=str(tau))
    pp = PP0.replace(**REG)
    recs = [I.read_record(_write_mode_bag(str(tmp_path / 'hs'), pp, False)),
            I.read_record(_write_mode_bag(str(tmp_path / 'hf'), pp, True))]
    base = PP0.replace(io=REG['io'], bo=pp.bo)
    line, _ = I.regression(base, recs)
    monkeypatch.setattr(I, 'm2_breakaway', lambda rec: [0.02, 0.021, 0.019])
    low, _ = I.regression(base, recs)
    assert low['m2_coulomb_friction'] == low['m2_static_friction'] == 0.02
    assert low['b2'] == line['b2'] and line['m2_coulomb_friction'] > 0.035


def test_the_profile_keeps_the_comments_and_loads(tmp_path):
    out = str(tmp_path / 'fit.yaml')
    I.write_profile(default_parameter_file(), {'plant.i1': 1.5e-6, 'sim.velocity_filter_tau':
                                               0.02}, out, 'made by a test\nsecond line')
    text = open(out).read()
    assert text.startswith('# made by a test\n# second line\n')
    line = next(x for x in text.split('\n') if x.strip().startswith('i1:'))
    assert '1.5e-06' in line and '# [kg*m^2] identified (base file: 9.64e-7)' in line, line
    pp, _ = load_defaults(out)
    assert pp.i1 == 1.5e-6
    with pytest.raises(I.IdentifyError, match='no key plant.nope'):
        I.write_profile(default_parameter_file(), {'plant.nope': 1.0}, out, '')


def test_brake_delays_from_the_counts():
    t = np.arange(400) * 0.001
    q1 = np.where(t < 0.112, t * 20.0, 0.112 * 20.0)   # M1 turning slowly, stopped at 112 ms
    req = t >= 0.100
    n = len(t)
    rec = I.Record('r', t, q1, np.zeros(n), np.zeros(n), np.zeros(n), req, np.full(n, 0.01),
                   np.zeros(n), req, np.ones(n, bool))
    d = I.brake_delays(rec)
    np.testing.assert_allclose(d['engage'], [0.011], atol=1.5e-3)


def test_the_command_line(bags, tmp_path):
    exe = executable('dsdm_sim_node', 'identify')
    out = str(tmp_path / 'my_actuator.yaml')
    # the program's contract (the fit itself: test_the_fit_recovers_known_parameters)
    r = subprocess.run([exe, *bags, '-o', out, '--refine', '--keys', 'i1,io',
                        '--max-windows', '4', '--json', str(tmp_path / 'fit.json')],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    assert 'i1' in r.stdout and '+-1 sigma' in r.stdout and os.path.exists(out)
    load_defaults(out)
    for args, code, what in (([str(tmp_path / 'nope')], 1, 'nope'),
                             ([bags[0], '--keys', 'i1,bogus'], 2, 'bogus'),
                             ([bags[0], '--window', '0'], 2, '--window')):
        r = subprocess.run([exe, *args, '-o', out], capture_output=True, text=True, timeout=60)
        assert r.returncode == code and what in r.stderr and 'Traceback' not in r.stderr, \
            r.stderr


def test_velocity_filter_of_a_record():
    rng = np.random.default_rng(0)
    t = np.arange(2000) * 0.00175
    w = 100 * np.sin(t * 3) + rng.normal(0, 1, len(t))
    q = np.cumsum(w * 0.00175)
    from dsdm_driver.prototype_law import first_order_filter
    dt = np.full(len(t), 0.00175)
    raw = np.diff(q, prepend=q[0]) / dt
    filt = first_order_filter(dt, raw, 0.03)
    n = len(t)
    rec = I.Record('r', t, q, np.zeros(n), filt, np.zeros(n), np.zeros(n, bool), np.zeros(n),
                   np.zeros(n), np.zeros(n, bool), np.ones(n, bool))
    rc, rms = I.velocity_filter(rec)
    assert math.isclose(rc, 0.03, rel_tol=0.02) and rms < 0.5


def test_the_median_over_records_has_a_bootstrap_uncertainty():
    """median_sigma: 0 for records that agree, NaN for one record, proportional to the
    records' spread, deterministic; regression() prints and reports it for every value."""
    assert I.median_sigma([3.0, 3.0, 3.0]) == 0.0
    assert math.isnan(I.median_sigma([3.0]))
    x = np.array([1.0, 2.0, 2.5, 4.0, 7.0, 3.0, 2.2])
    s = I.median_sigma(x)
    assert s > 0.0 and s == I.median_sigma(x)
    np.testing.assert_allclose(I.median_sigma(10.0 * x + 5.0), 10.0 * s, rtol=1e-12)
    # of the order of the textbook large-sample value 1.2533 * sd / sqrt(n) for a normal sample
    rng = np.random.default_rng(3)
    big = rng.normal(0.0, 2.0, 400)
    np.testing.assert_allclose(I.median_sigma(big), 1.2533 * 2.0 / math.sqrt(400), rtol=0.3)
    # the JSON report: an uncertainty from one record is null, not NaN
    assert I.json_ready({'a': math.nan, 'b': [1.0, math.inf], 'c': (2, 'x')}) == \
        {'a': None, 'b': [1.0, None], 'c': [2, 'x']}


def test_stage_one_prints_each_value_with_its_uncertainty(tmp_path):
    pp = PP0.replace(**REG)
    recs = [I.read_record(_write_mode_bag(str(tmp_path / f'hs{k}'), pp, False, seed=k))
            for k in range(3)]
    recs += [I.read_record(_write_mode_bag(str(tmp_path / f'hf{k}'), pp, True, seed=k))
             for k in range(2)]
    said = []
    vals, rep = I.regression(PP0.replace(io=REG['io'], bo=pp.bo), recs, said.append)
    assert set(rep['sigma']) == set(vals)
    assert rep['records'] == {'hs': 3, 'hf': 2}
    for k in ('i1', 'i2', 'b1', 'b2', 'm1_coulomb_friction'):
        assert rep['sigma'][k] >= 0.0, k
    # the same plant in every record: the spread is a few % of the value at most
    assert rep['sigma']['i1'] < 0.05 * vals['i1'] and rep['sigma']['i2'] < 0.05 * vals['i2']
    lines = [s for s in said if s.startswith('stage 1, H')]
    assert len(lines) == 2, said
    for s in lines:        # J, Coulomb, viscous: each a value ± its sigma
        assert len(re.findall(r'[0-9] ± [0-9]', s)) == 3, s
    assert 'median of 3 records' in lines[1] and 'median of 2 records' in lines[0]
