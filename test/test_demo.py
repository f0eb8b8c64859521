"""End-to-end: the demo's scenarios, each as real sim + driver + commander + recorder processes
in lockstep at reduced duration. Each run's summary.json is checked against its own bag, read by
an independent reader (rosbags AnyReader with the types from the bag's schema text), and the
headline figures of the seed are checked: contact -> HF <= 30 ms on the stiff object and the
ground, |w1| < w_eps at lock, the static contact torque, the pushed object, the preparation
controller's effect on a constant-speed shift."""
import json
import math
import os
from pathlib import Path

import numpy as np
import pytest
from rosbags.highlevel import AnyReader

from dsdm_sim_node.sim_params import load_defaults
from dsdm_msgs.msg import State
from dsdm_sim_node.experiment import run_experiment
from dsdm_sim_node.scenario import load_scenario

pytestmark = [pytest.mark.integration, pytest.mark.e2e]

PLANT, DRV, _ = load_defaults()
SHIFTING = (State.PHASE_SYNCHRONIZING, State.PHASE_ENGAGING)


def _stamp(msg):
    return msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9


def _read(bag):
    """{topic suffix: [messages]} with rosbags (independent of our reader)."""
    out = {}
    with AnyReader([Path(bag)]) as r:
        for conn, _, raw in r.messages():
            key = conn.topic.split('/', 2)[2]          # strip the run's namespace
            out.setdefault(key, []).append(r.deserialize(raw, conn.msgtype))
    return out


def _recompute(bag):
    """The first down-shift's figures straight from the messages."""
    m = _read(bag)
    states, truth = m['dsdm/state'], m['dsdm/sim/truth']
    t0 = _stamp(states[0])
    t = np.array([_stamp(s) - t0 for s in states])
    phase = np.array([s.phase for s in states])
    i_req = int(np.flatnonzero(np.isin(phase, SHIFTING))[0])
    i_eng = i_req + int(np.flatnonzero([s.brake_engaged for s in states[i_req:]])[0])
    i_sync = i_req + int(np.flatnonzero(phase[i_req:] == State.PHASE_ENGAGING)[0])
    # truth event times are sim time; the report's times are relative to the first state
    locks = sorted({x.last_brake_lock_time - t0 for x in truth
                    if math.isfinite(x.last_brake_lock_time)})
    contacts = sorted({x.last_contact_time - t0 for x in truth
                       if math.isfinite(x.last_contact_time)})
    lock = next(x for x in locks if x >= t[i_req] - 1e-9)
    before = [x for x in truth if _stamp(x) - t0 <= lock + 1e-12 and not x.brake_engaged]
    return {'request_time': t[i_req], 'engage_time': t[i_eng], 'sync_time': t[i_sync],
            'true_lock_time': lock, 'contact_time': contacts[0] if contacts else math.nan,
            'm1_speed_at_engagement': abs(before[-1].m1_velocity), 'messages': m}


def _check_summary(res):
    assert res.ok, res.error
    report = os.path.join(res.out_dir, 'report')
    with open(os.path.join(report, 'summary.json')) as f:
        summary = json.load(f)
    for png in ('overview.png', 'shift_1.png'):
        assert os.path.getsize(os.path.join(report, png)) > 20_000, png
    ev = summary['downshifts'][0]
    assert ev['outcome'] == 'engaged'
    ref = _recompute(res.bag)
    for k in ('request_time', 'engage_time', 'sync_time', 'true_lock_time',
              'm1_speed_at_engagement'):
        assert ev[k] == pytest.approx(ref[k], abs=1e-9), k
    if math.isfinite(ref['contact_time']):
        assert ev['contact_time'] == pytest.approx(ref['contact_time'], abs=1e-9)
        assert ev['contact_to_hf'] == pytest.approx(ref['true_lock_time'] - ref['contact_time'],
                                                    abs=1e-9)
    # every message of the run is in the bag: one state and one truth per sim step
    n = len(ref['messages']['dsdm/hw/feedback'])
    assert len(ref['messages']['dsdm/state']) >= n - 1
    assert len(ref['messages']['dsdm/sim/truth']) == n
    return ev, ref


@pytest.mark.parametrize('name,duration', [('stiff_object', 0.5), ('fixed_ground', 0.6),
                                           ('compliant_object', 0.6)])
def test_contact_scenario(tmp_path, name, duration):
    res = run_experiment(name, str(tmp_path / name), duration=duration, progress=lambda *_: None)
    ev, ref = _check_summary(res)
    assert ev['trigger'] == 'contact'
    assert ev['m1_speed_at_engagement'] < DRV.w_eps
    tau_d = load_scenario(name).command['torque']
    if name in ('stiff_object', 'fixed_ground'):
        assert ev['contact_to_hf'] <= 0.030          # the seed's headline result
    else:
        assert ev['contact_to_hf'] <= 0.150          # completes (authors: ~50-65 ms)
    truth = ref['messages']['dsdm/sim/truth']
    if name == 'fixed_ground':
        tail = [-x.contact_torque for x in truth[-50:]]
        assert np.mean(tail) == pytest.approx(PLANT.r2 * tau_d, rel=0.05)
        assert res.figures['contact_torque_after_shift'] == pytest.approx(PLANT.r2 * tau_d,
                                                                          rel=0.05)
    if name == 'stiff_object':
        obj = [x.object_position for x in truth]
        assert obj[-1] - obj[0] > 0.1                 # HF pushes the heavy object along
        assert res.figures['object_displacement'] == pytest.approx(obj[-1] - obj[0], abs=1e-9)


def test_constant_speed_shift_with_and_without_preparation(tmp_path):
    ev = {}
    for prep in (False, True):
        res = run_experiment('constant_speed_shift', str(tmp_path / str(prep)), duration=0.45,
                             driver_overrides={'driver.preparation_enabled': prep},
                             progress=lambda *_: None)
        ev[prep], _ = _check_summary(res)
        assert ev[prep]['trigger'] == 'command'
    on, off = ev[True], ev[False]
    # with the preparation controller M2 already carries the speed: synchronisation is
    # immediate (the authors' "immediate"), the shift is the brake's engage delay
    assert on['sync_duration'] <= 0.001 and off['sync_duration'] >= 0.005
    assert on['engage_duration'] <= PLANT.brake_engage_delay + 0.002
    # request -> engaged includes the 15 ms brake delay in both: see README (benchmarks) for
    # why about 2x is what M2's torque-speed envelope allows at this speed
    assert off['engage_duration'] >= 1.8 * on['engage_duration']


def _demo(tmp_path, *args, timeout=600):
    import subprocess
    import sys
    return subprocess.run([sys.executable, '-m', 'dsdm_sim_node.demo', '--out', str(tmp_path),
                           *args], capture_output=True, text=True, timeout=timeout)


def test_demo_fails_with_the_reason_on_a_broken_scenario(tmp_path):
    """A scenario whose down-shift faults: the demo exits 1 and prints the driver's fault."""
    path = os.path.join(os.path.dirname(__file__), 'data', 'broken_stiff_object.yaml')
    r = _demo(tmp_path, '--only', path)
    assert r.returncode == 1, r.stdout + r.stderr
    assert 'demo FAILED' in r.stdout
    assert 'FAILED: the driver faulted:' in r.stdout and 'sync' in r.stdout, r.stdout


def test_demo_unknown_scenario_is_a_usage_error(tmp_path):
    r = _demo(tmp_path, '--only', 'no_such_scenario', timeout=60)
    assert r.returncode == 2
    assert 'no_such_scenario' in r.stderr and 'Traceback' not in r.stderr


@pytest.mark.realtime
def test_demo_realtime_end_to_end(tmp_path):
    """`make demo REALTIME=1` for the stiff object: the realtime sim and driver at their
    default timeouts, start-up included (the drive arms its watchdog on the first enabling
    effort; the driver enables the torque once the drive answers): the contact down-shift
    completes, nothing faults, exit 0."""
    r = _demo(tmp_path, '--realtime', '--only', 'stiff_object')
    assert r.returncode == 0, r.stdout + r.stderr
    assert 'demo finished' in r.stdout and 'FAILED' not in r.stdout
    with open(tmp_path / 'stiff_object' / 'report' / 'summary.json') as f:
        summary = json.load(f)
    assert summary['summary']['downshifts_engaged'] >= 1
    assert summary['driver']['faults'] == []
    first = summary['downshifts'][0]
    assert first['trigger'] == 'contact'
    # the true contact and lock instants are on the stamps' clock (wall time here): the seed's
    # contact -> HF figure is a few tens of ms, as in lockstep
    assert 0.0 < first['contact_to_hf'] < 0.1, first


def test_completion_problems_name_each_reason():
    """What makes a finished run a failure (pure: no processes): a commanded HIGH_FORCE or a
    contact with the detector on asks for a down-shift; a driver fault or a drive watchdog trip
    where the scenario injects none."""
    from dsdm_sim_node.experiment import completion_problems, expects_downshift
    from dsdm_sim_node.scenario import load_scenario
    css, stiff, free = (load_scenario(n) for n in ('constant_speed_shift', 'stiff_object',
                                                   'free_motion'))
    assert expects_downshift(css, {}) and expects_downshift(stiff, {})
    assert not expects_downshift(free, {})
    assert not expects_downshift(stiff, {'auto_downshift_on_contact': False})
    assert not expects_downshift(stiff, {'driver.auto_downshift_on_contact': False})
    done = {'summary': {'downshifts_engaged': 1}, 'driver': {'faults': []}}
    assert completion_problems(css, {}, done, 0) == []
    none = {'summary': {'downshifts_engaged': 0}, 'driver': {'faults': ['no feedback']}}
    problems = completion_problems(css, {}, none, 2)
    assert len(problems) == 3
    assert any('the driver faulted: no feedback' in p for p in problems)
    assert any('watchdog tripped 2 time(s)' in p for p in problems)
    assert any('no completed down-shift' in p for p in problems)


def test_calibrated_contacts_under_both_laws():
    """The demo's calibrated table: on the plant identified from the prototype's logs, both
    laws complete the stiff and the compliant down-shift without a fault, ours well within
    the seed's 30 ms at the stiff object, the prototype's slower (its sync law and filter)."""
    from dsdm_sim_node import demo
    params = load_defaults(os.path.join(os.path.dirname(demo.P_default()),
                                        'dsdm_prototype_hw.yaml'))
    got = {(name, law): demo.calibrated_contact(name, law, params)
           for name, _ in demo.CALIBRATED for law in ('dsdm', 'prototype')}
    for key, f in got.items():
        assert f['faults'] == 0 and math.isfinite(f['engaged']), (key, f)
        assert f['w1_at_contact'] > 100.0, (key, f)        # M1 turning fast at the contact
    assert got[('stiff_object', 'dsdm')]['engaged'] < 0.030
    assert got[('stiff_object', 'prototype')]['commanded'] > \
        got[('stiff_object', 'dsdm')]['commanded']
    logs = os.path.join(os.path.dirname(__file__), '..', '..', 'shared', 'hardware_logs')
    if os.path.isdir(logs):
        hw = demo.hardware_downshifts(logs, ('stiff',))
        assert len(hw) >= 3 and all(40.0 < x < 120.0 for x in hw), hw
