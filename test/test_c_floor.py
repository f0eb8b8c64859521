"""bench/c_floor: the C program (rcl, 1 kHz take + 2 publishes per joint) builds against the
wheels and the workspace, runs its deadline loop and reports its JSON; bad arguments exit 2.

No sim here (nothing publishes feedback in this test's namespace): taken == 0. Skipped when there
is no C compiler; any other build failure is a failure.
"""
from __future__ import annotations

import shutil

import pytest

from bench import c_floor

pytestmark = pytest.mark.integration


@pytest.fixture(scope='module')
def exe(tmp_path_factory):
    if not (shutil.which('cc') or shutil.which('gcc')):
        pytest.skip('no C compiler (cc/gcc) on PATH: bench.c_floor cannot be built')
    return c_floor.build(str(tmp_path_factory.mktemp('c_floor')))


def test_runs_without_sim(exe, namespace):
    res = c_floor.run(namespace, None, duration=1.0, exe=exe)
    assert res['joints'] == 1
    assert res['taken'] == 0
    assert res['cycles'] > 500, res
    assert res['published'] == 2 * res['cycles']
    assert res['cpu_per_cycle_us'] > 0
    assert res['cpu_per_joint_cycle_us'] == pytest.approx(res['cpu_per_cycle_us'], rel=1e-3)
    assert 0.0 <= res['late_fraction'] <= 1.0
    assert res['mean_rate_hz'] > 500
    # the driver's message sizes (io_floor: rclpy serialize_message of the same messages)
    assert (res['effort_bytes'], res['state_bytes']) == (46, 185)


def test_joints(exe, namespace):
    res = c_floor.run(namespace, ['a', 'b'], duration=0.5, exe=exe)
    assert res['joints'] == 2 and res['taken'] == 0
    assert res['cycles'] > 250, res
    assert res['published'] == 4 * res['cycles']


@pytest.mark.parametrize('args', [[], ['--ns'], ['--ns', '/x', '--joints', 'a,,b'],
                                  ['--ns', '/x', '--rate', '0'], ['--ns', '/x', '--bogus', '1'],
                                  ['--ns', '/x', '--duration', 'ten']])
def test_bad_args(exe, args):
    r = c_floor.run_raw(args, timeout=10.0, exe=exe)
    assert r.returncode == 2, (r.stdout, r.stderr)
    assert 'usage: c_floor' in r.stderr
    assert r.stdout == ''
