"""The bag programs on bad input (integration: they run as processes; replay opens DDS).

Every case gives exactly one clear error or warning line naming the file, the documented exit
code (0 done, 1 bag unreadable or damaged after doing what was possible, 2 bad command line) and
never a traceback. Also: every program answers --help.
"""
import os
import shutil
import subprocess

import pytest

from conftest import executable
from tools import bag_fixtures as fx
from tools.bag_synth import write_run

pytestmark = pytest.mark.integration
PROGRAMS = ('record', 'replay', 'info', 'report')


def run(prog, *args, timeout=60):
    r = subprocess.run([executable('dsdm_driver', prog), *map(str, args)], capture_output=True,
                       text=True, timeout=timeout)
    assert 'Traceback' not in r.stdout + r.stderr, r.stdout + r.stderr
    return r


def lines(text, word):
    return [x for x in text.splitlines() if word in x]


@pytest.mark.parametrize('prog', PROGRAMS)
def test_help(prog):
    r = run(prog, '--help')
    assert r.returncode == 0 and r.stdout.startswith('usage:'), r.stdout + r.stderr


@pytest.fixture(scope='module')
def bags(tmp_path_factory):
    root = tmp_path_factory.mktemp('bags')
    write_run(str(root / 'good'))
    data = (root / 'good' / 'good_0.mcap').read_bytes()
    os.makedirs(root / 'cut')
    (root / 'cut' / 'cut_0.mcap').write_bytes(data[:len(data) * 2 // 3])
    (root / 'text.mcap').write_text('this is not an MCAP file\n')
    fx.jazzy_bare_fastwrite(str(root / 'unknown.mcap'))
    from dsdm_driver.bag.writer import BagWriter
    w = BagWriter(str(root / 'empty'))
    w.add_topic('/dsdm/state', 'dsdm_msgs/msg/State', [])
    w.close()
    return root


@pytest.mark.parametrize('prog', ('replay', 'info', 'report'))
def test_missing_bag(prog, bags):
    r = run(prog, bags / 'nope')
    assert r.returncode == 1
    assert r.stderr.count('error:') == 1 and 'does not exist' in r.stderr, r.stderr


@pytest.mark.parametrize('prog', ('replay', 'info', 'report'))
def test_not_an_mcap_file(prog, bags):
    r = run(prog, bags / 'text.mcap')
    assert r.returncode == 1
    assert r.stderr.count('error:') == 1 and 'not an MCAP file' in r.stderr, r.stderr
    assert 'text.mcap' in r.stderr


def test_truncated_bag(bags):
    cut = bags / 'cut' / 'cut_0.mcap'
    r = run('info', bags / 'cut')
    assert r.returncode == 1
    warn = lines(r.stderr, 'warning:')
    assert len(warn) == 1 and str(cut) in warn[0] and 'offset' in warn[0], r.stderr
    n = int(lines(r.stdout, 'Messages:')[0].split()[-1])
    assert 0 < n < 1890
    r = run('replay', bags / 'cut', '--rate', '50')
    assert r.returncode == 1
    assert f'published {n} messages' in r.stdout, r.stdout
    err = lines(r.stderr, 'error:')
    assert len(err) == 1 and str(cut) in err[0] and 'offset' in err[0], r.stderr
    r = run('report', bags / 'cut', '-o', bags / 'cut_report')
    assert r.returncode == 1 and len(lines(r.stderr, 'error:')) == 1, r.stderr
    assert (bags / 'cut_report' / 'summary.json').exists()


def test_unknown_type(bags):
    r = run('replay', bags / 'unknown.mcap', '--rate', '20')
    assert r.returncode == 0, r.stderr
    warn = lines(r.stderr, 'warning:')
    assert len(warn) == 1 and '/thing' in warn[0] and 'nonexistent_msgs/msg/Thing' in warn[0]
    assert 'published 25 messages' in r.stdout
    r = run('info', bags / 'unknown.mcap')
    assert r.returncode == 0 and 'Type: nonexistent_msgs/msg/Thing | Count: 5' in r.stdout
    r = run('report', bags / 'unknown.mcap')
    assert r.returncode == 1 and r.stderr.count('error:') == 1
    assert 'no dsdm_msgs/msg/State topic' in r.stderr


def test_empty_bag(bags):
    r = run('info', bags / 'empty')
    assert r.returncode == 0 and 'Messages:          0\n' in r.stdout and r.stderr == ''
    r = run('replay', bags / 'empty')
    assert r.returncode == 0
    assert len(lines(r.stderr, 'warning:')) == 1 and 'no messages' in r.stderr, r.stderr
    r = run('report', bags / 'empty')
    assert r.returncode == 1 and r.stderr.count('error:') == 1 and 'no messages' in r.stderr


def test_bad_command_lines(bags, tmp_path):
    for prog, args in (('replay', [bags / 'good', '--rate', '-1']),
                       ('replay', [bags / 'good', '--remap', 'nonsense']),
                       ('record', []), ('record', ['--max-size', '-3', '/x']),
                       ('info', []), ('report', [])):
        r = run(prog, *args)
        assert r.returncode == 2, (prog, args, r.stderr)
        assert len(lines(r.stderr, 'error:')) == 1, r.stderr
    shutil.copytree(bags / 'empty', tmp_path / 'exists')
    r = run('record', '-o', tmp_path / 'exists', '/x')
    assert r.returncode == 1 and 'already exists' in r.stderr
