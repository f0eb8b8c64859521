"""report: shift table, summary.json and plots of a run.

The bag comes from tools/bag_synth.py (a realistic 1 kHz State / SimTruth / Command stream with
known shift instants) until the driver and sim produce real runs. Every figure in summary.json
is recomputed here straight from the bag's own messages (plain loops over the deserialised
messages, not the analysis code) and compared with what the generator put in.
"""
import json
import math
import subprocess

import pytest

from conftest import executable
from tools.bag_synth import write_run


def _messages(bag, topic, T):
    from rclpy.serialization import deserialize_message

    from dsdm_driver.bag.reader import open_bag
    return [deserialize_message(m.data, T) for m in open_bag(str(bag)).messages([topic])]


def _t(msg):
    return msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9


def _expected_from_messages(bag, ns):
    """The report's figures, recomputed with plain loops over the bag's messages."""
    from dsdm_msgs.msg import SimTruth, State
    states = _messages(bag, f'{ns}/dsdm/state', State)
    truths = _messages(bag, f'{ns}/dsdm/sim/truth', SimTruth)
    t0 = _t(states[0])
    shifting = (State.PHASE_SYNCHRONIZING, State.PHASE_ENGAGING)
    events = []
    for i in range(1, len(states)):
        if states[i].phase in shifting and states[i - 1].phase not in shifting:
            ev = {'request_time': _t(states[i]) - t0}
            j = next(k for k in range(i, len(states)) if states[k].phase == State.PHASE_ENGAGING)
            ev['sync_time'] = _t(states[j]) - t0
            k = next(k for k in range(i, len(states)) if states[k].brake_engaged)
            ev['engage_time'] = _t(states[k]) - t0
            # the true lock: the first truth sample reporting a new lock instant
            tr = next(x for x in truths if _t(x) >= _t(states[i]) and x.brake_engaged)
            lock = tr.last_brake_lock_time
            ev['true_lock_time'] = lock - t0
            before = [x for x in truths if _t(x) <= lock and not x.brake_engaged]
            ev['m1_speed_at_engagement'] = abs(before[-1].m1_velocity)
            onsets = [x.last_contact_time for x in truths
                      if not math.isnan(x.last_contact_time) and x.last_contact_time <= lock
                      and (not events or x.last_contact_time > events[-1]['true_lock_time'] + t0)]
            ev['contact_time'] = onsets[-1] - t0 if onsets else math.nan
            ev['contact_to_hf'] = lock - onsets[-1] if onsets else math.nan
            ev['trigger'] = 'contact' if states[i].contact_detected else 'command'
            # the driver's own figures, published in State after the shift
            ev['driver_sync'] = states[k].last_sync_duration
            ev['driver_shift'] = states[k].last_shift_duration
            events.append(ev)
    ups = []
    for i in range(1, len(states)):
        if states[i].phase == State.PHASE_RELEASING and \
                states[i - 1].phase != State.PHASE_RELEASING:
            j = next(k for k in range(i, len(states)) if states[k].phase ==
                     State.PHASE_HIGH_SPEED)
            ups.append({'request_time': _t(states[i]) - t0,
                        'duration': _t(states[j]) - _t(states[i])})
    return events, ups


def _close(a, b, tol=1e-9):
    if a is None:
        return b is None or (isinstance(b, float) and math.isnan(b))
    return abs(a - b) <= tol


def test_report_figures_match_the_bags_own_messages(tmp_path):
    from dsdm_driver.bag.report import analyse
    ns = '/arm/j2'
    gen = write_run(str(tmp_path / 'run'), ns=ns)
    result = analyse(str(tmp_path / 'run'))
    assert result['topics'] == {'state': f'{ns}/dsdm/state', 'truth': f'{ns}/dsdm/sim/truth',
                                'command': f'{ns}/dsdm/command'}
    assert result['time_base'] == 'header.stamp' and result['problems'] == []
    events, ups = _expected_from_messages(tmp_path / 'run', ns)
    assert len(events) == 2 and len(result['downshifts']) == 2
    for got, exp, g in zip(result['downshifts'], events, gen['downshifts']):
        assert got['outcome'] == 'engaged' and got['trigger'] == exp['trigger'] == g['trigger']
        for key in ('request_time', 'sync_time', 'engage_time', 'true_lock_time',
                    'm1_speed_at_engagement', 'contact_time', 'contact_to_hf'):
            assert _close(got[key], exp[key]), (key, got[key], exp[key])
        for key in ('request_time', 'sync_time', 'engage_time', 'true_lock_time',
                    'm1_speed_at_engagement', 'contact_time'):
            assert _close(got[key], g[key], 1e-6), (key, got[key], g[key])
        assert _close(got['sync_duration'], exp['driver_sync'], 1e-6)
        assert _close(got['engage_duration'], exp['driver_shift'], 1e-6)
        assert got['m1_speed_source'] == 'sim truth'
    assert _close(result['downshifts'][1]['contact_to_hf'], 0.6264 - 0.6003, 1e-6)
    assert result['downshifts'][0]['contact_time'] is None      # commanded, no contact
    assert [x for u in result['upshifts'] for x in (u['request_time'], u['duration'])] == \
        pytest.approx([x for u in ups for x in (u['request_time'], u['duration'])])
    s = result['summary']
    assert s['downshifts'] == s['downshifts_engaged'] == 2 and s['upshifts'] == 1
    assert s['contact_to_hf']['count'] == 1
    assert _close(s['engage_duration']['max'], max(e['engage_time'] - e['request_time']
                                                   for e in events), 1e-9)
    assert result['truth'] == {'samples': 900, 'contacts': 1, 'brake_locks': 2}
    assert result['commands'] == 90


def test_report_without_truth_uses_the_driver_estimates(tmp_path):
    from dsdm_driver.bag.report import analyse
    write_run(str(tmp_path / 'hw'), with_truth=False, with_command=False)
    result = analyse(str(tmp_path / 'hw'))
    assert set(result['topics']) == {'state'} and 'truth' not in result
    second = result['downshifts'][1]
    assert second['trigger'] == 'contact' and second['contact_time'] is None
    assert second['m1_speed_source'] == 'driver estimate'
    assert second['m1_speed_at_engagement'] == pytest.approx(second[
        'm1_speed_at_engagement_driver'])
    assert second['detection_time'] == pytest.approx(0.603)


@pytest.mark.integration
def test_report_program_writes_table_json_and_plots(tmp_path):
    write_run(str(tmp_path / 'demo'))
    r = subprocess.run([executable('dsdm_driver', 'report'), str(tmp_path / 'demo'), '-o',
                        str(tmp_path / 'out')], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr
    out = tmp_path / 'out'
    files = sorted(p.name for p in out.iterdir())
    assert files == ['overview.png', 'shift_1.png', 'shift_2.png', 'shifts.txt',
                     'summary.json']
    for png in ('overview.png', 'shift_1.png', 'shift_2.png'):
        data = (out / png).read_bytes()
        assert data[:8] == b'\x89PNG\r\n\x1a\n' and len(data) > 20_000
    summary = json.loads((out / 'summary.json').read_text())
    from dsdm_driver.bag.report import analyse
    fresh = analyse(str(tmp_path / 'demo'))
    assert summary['downshifts'] == fresh['downshifts']
    table = (out / 'shifts.txt').read_text()
    assert table == r.stdout[:len(table)]
    rows = [x for x in table.splitlines() if x.strip()[:1].isdigit()]
    assert len(rows) == 2 and 'contact' in rows[1] and '26.1' in rows[1]


def test_plot_titles_name_the_run():
    """The prep_on and prep_off bags of one scenario are both called bag/: the plots' titles
    carry the run's directory too, so the two overviews can be told apart."""
    from dsdm_driver.bag.report import run_name
    on = run_name('/tmp/runs/constant_speed_shift/prep_on/bag/')
    off = run_name('/tmp/runs/constant_speed_shift/prep_off/bag')
    assert on == 'prep_on/bag' and off == 'prep_off/bag'
