"""crossvalidate (issue 12): the leave-one-out check of a calibration. The criterion and the
counting against hand-made validate results; the command line's refusals. The whole run (twelve
identifications) is `make calibrate-check`, not a test. No rclpy import here."""
from __future__ import annotations

import numpy as np
import pytest

from dsdm_sim_node import crossvalidate as X


def shift(direction, hw, sim, corrected=None, reason=None, t=1.0):
    return {'direction': direction, 'hardware_ms': hw, 'sim_ms': sim, 't_command': t,
            'hardware_ms_stall_corrected': hw if corrected is None else corrected,
            'excluded': reason is not None, 'reason': reason}


@pytest.mark.parametrize('hw,sim,ok', [
    (40.0, 50.0, True),      # 10 ms: the absolute bound (25 % of 40 is 10 too)
    (40.0, 50.1, False),
    (20.0, 29.9, True),      # 25 % is 5 ms: the 10 ms bound is the larger
    (20.0, 30.5, False),
    (200.0, 250.0, True),    # 25 % = 50 ms
    (200.0, 149.0, False),
    (2.0, 0.0, True),
])
def test_down_shift_within_25_percent_or_10_ms_whichever_is_larger(hw, sim, ok):
    assert X.within(shift('down', hw, sim)) is ok
    bound = max(0.25 * hw, 10.0)
    assert (abs(sim - hw) <= bound) is ok


@pytest.mark.parametrize('hw,sim,ok', [(2.0, 7.0, True), (2.0, 7.1, False), (30.0, 26.0, True),
                                       (30.0, 40.0, False)])
def test_up_shift_within_5_ms(hw, sim, ok):
    assert X.within(shift('up', hw, sim)) is ok


def test_the_stall_corrected_hardware_time_is_the_one_judged():
    # the hardware's 80 ms hold a 21 ms loop stall: 59 ms is what the sim must match
    assert X.within(shift('down', 80.0, 60.0, corrected=59.0))
    assert not X.within(shift('down', 80.0, 100.0, corrected=59.0))   # 41 > 14.75
    assert X.within(shift('down', 80.0, 60.0, corrected=None)) is True   # no stall: as is


def test_shifts_without_a_time_are_not_judged_and_glitches_are_told_apart():
    assert X.within(shift('down', 50.0, None)) is None
    s = shift('up', None, 3.0)
    s['hardware_ms_stall_corrected'] = None
    assert X.within(s) is None
    # a shift validate excludes for a loop stall is judged on the corrected time; a sensor
    # glitch is reported beside
    stall = 'loop stall 21 ms inside command -> k_real (the hardware time includes it)'
    assert X.within(shift('up', 21.3, 2.1, corrected=1.76, reason=stall))
    assert not X.glitched(shift('up', 21.3, 2.1, corrected=1.76, reason=stall))
    assert X.glitched(shift('down', 50.0, 50.0, reason=stall + '; missed M1 reading x1'))
    assert X.glitched(shift('down', 50.0, 50.0, reason='raw velocity spike x2'))
    assert not X.glitched(shift('down', 50.0, 50.0))


def test_score_counts_per_direction_and_lists_the_shifts_outside():
    res = {'shifts': [shift('down', 40.0, 45.0, t=1.0), shift('down', 64.5, 40.4, t=1.97),
                      shift('up', 2.0, 3.0, t=3.0), shift('up', 2.0, 9.0, t=4.0),
                      shift('down', 50.0, 50.0, reason='raw velocity spike x1', t=5.0),
                      shift('down', None, 50.0, t=6.0)]}
    sc = X.score(res)
    assert (sc['unjudged'], sc['glitched']) == (1, 1)
    assert (sc['down']['within'], sc['down']['judged']) == (2, 3)
    assert (sc['up']['within'], sc['up']['judged']) == (1, 2)
    np.testing.assert_allclose(sc['down']['sum_abs_error_ms'], 5.0 + 24.1, atol=0.05)
    np.testing.assert_allclose(sc['up']['sum_abs_error_ms'], 1.0 + 7.0, atol=0.05)
    assert sc['down']['outside'] == [{'t_command': 1.97, 'hardware_ms': 64.5, 'sim_ms': 40.4}]
    assert [o['t_command'] for o in sc['up']['outside']] == [4.0]
    tot = X.total([sc, sc])
    assert tot['down'] == {'within': 4, 'judged': 6, 'sum_abs_error_ms': round(2 * 29.1, 1)}
    assert (tot['unjudged'], tot['glitched']) == (2, 2)


def test_command_line_refuses_too_few_logs_and_missing_files(tmp_path, capsys):
    assert X.main(['crossvalidate', 'a.npy', 'b.npy']) == 2
    assert 'at least 3 logs' in capsys.readouterr().err
    assert X.main(['crossvalidate', str(tmp_path / 'x.npy'), str(tmp_path / 'y.npy'),
                   str(tmp_path / 'z.npy')]) == 1
    err = capsys.readouterr().err
    assert 'x.npy: no such file' in err and 'Traceback' not in err
    with pytest.raises(SystemExit) as e:
        X.main(['crossvalidate', '--help'])
    assert e.value.code == 0
    assert 'Leave-one-out' in capsys.readouterr().out
