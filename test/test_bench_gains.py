"""bench.driver --gains (issue 12): the constant-speed down-shift it times is the seed's
preparation argument on the installed profile (unit tier: in-process lockstep, no processes)."""
import math

import pytest

from bench.driver import constant_speed_shift, shift_gain_table
from tools import closed_loop as CL


def test_constant_speed_shift_is_immediate_with_the_preparation_only():
    cmd_on, lock_on = constant_speed_shift(CL.PP, CL.DP, CL.SP)
    cmd_off, lock_off = constant_speed_shift(CL.PP, CL.DP, CL.SP, preparation_enabled=False)
    # with the preparation M2 already carries the speed: the brake is asked for at the command
    # and holds after its engage delay; without, w1 must first be synchronised
    assert cmd_on == pytest.approx(0.0, abs=1e-9)
    assert lock_on == pytest.approx(CL.PP.brake_engage_delay, abs=1.5e-3)
    assert 0.010 < cmd_off < 0.040 and lock_off == pytest.approx(cmd_off + lock_on, abs=2e-3)


def test_the_table_covers_every_gain_and_a_low_sync_gain_is_slower():
    t = shift_gain_table(scenarios=('stiff_object',), preparation_gains=(None, 20.0),
                         sync_gains=(10.0, 300.0))
    assert set(t) == {('stiff_object', 'prep', None), ('stiff_object', 'prep', 20.0),
                      ('stiff_object', 'sync', 10.0), ('stiff_object', 'sync', 300.0),
                      ('constant_speed', 'prep', None), ('constant_speed', 'prep', 20.0),
                      ('constant_speed', 'sync', 10.0), ('constant_speed', 'sync', 300.0)}
    assert all(math.isfinite(v) for k, v in t.items() if k[0] == 'stiff_object')
    assert t[('stiff_object', 'sync', 10.0)] > t[('stiff_object', 'sync', 300.0)] + 0.02
    assert t[('constant_speed', 'sync', 10.0)][0] > t[('constant_speed', 'sync', 300.0)][0]
