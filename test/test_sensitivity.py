"""sensitivity (issue 12): a validation score under small variations of the replay lead and of
plant parameters. On the synthetic log of test_validate (the sim's own run, so hardware == sim
by construction) every shift is within in every small variant; a plant far off (M1 30 times
heavier) moves the impact's down-shift outside, and the per-variant and per-shift counts say so,
as validate itself (run_validation, crossvalidate.within) judges each variant on its own.
The command line refuses bad leads, scales and files with one line. No rclpy import here.
"""
from __future__ import annotations

import json
import math

import pytest

from dsdm_sim_node import crossvalidate as X
from dsdm_sim_node import sensitivity as S
from dsdm_sim_node import validate as V
from test_validate import cli_main, prototype_params, synthetic_log


@pytest.fixture(scope='module')
def params(tmp_path_factory) -> str:
    return prototype_params(tmp_path_factory.mktemp('sensitivity') / 'params.yaml')


@pytest.fixture(scope='module')
def synthetic(params, tmp_path_factory):
    """test_validate's synthetic stiff run: (path of the log, time of the contact)."""
    return synthetic_log(params, tmp_path_factory)


def _main(capsys, *args):
    return cli_main(S.main, 'sensitivity', capsys, *args)


def test_variants_are_the_product_of_the_leads_and_the_factors():
    vs = S.variants([0.1, 0.2], {'plant.i2': [1.0, 2.0], 'plant.i1': [0.5, 1.0, 1.5]})
    assert len(vs) == 2 * 2 * 3
    assert {(v['lead'], v['scale']['plant.i1'], v['scale']['plant.i2']) for v in vs} == {
        (lead, a, b) for lead in (0.1, 0.2) for a in (0.5, 1.0, 1.5) for b in (1.0, 2.0)}


def test_scaled_plant_scales_the_named_keys_and_refuses_bad_ones(params):
    pp = V.load_params(params)[0]
    q = V.scaled_plant(pp, {'plant.i1': 2.0, 'b2': 0.5})
    assert q.i1 == pytest.approx(2.0 * pp.i1, rel=1e-12)
    assert q.b2 == pytest.approx(0.5 * pp.b2, rel=1e-12)
    assert q.i2 == pp.i2 and q.r1 == pp.r1
    assert V.scaled_plant(pp, None) is pp
    for bad in ({'plant.no_such_key': 1.0}, {'i1': 0.0}, {'i1': -1.0}, {'i1': math.nan},
                {'i1': math.inf}):
        with pytest.raises(V.ValidateError):
            V.scaled_plant(pp, bad)


def test_the_sims_own_run_is_within_in_every_small_variant(synthetic, params):
    path, _ = synthetic
    vs = S.variants([0.13, 0.17], {'plant.i1': [0.97, 1.03]})
    res = S.run([path], params, 'prototype', vs, jobs=1)
    shifts = V.run_validation(path, params, 'prototype')['shifts']
    assert [s['direction'] for s in shifts] == ['down', 'up', 'down']
    assert len(res['shifts']) == 3
    for s in res['shifts']:
        assert (s['judged'], s['within']) == (4, 4), s
    for d, n in (('down', 2), ('up', 1)):
        m = res['summary'][d]
        assert (m['judged'], m['mean'], m['min'], m['max']) == (n, n, n, n)
        assert (m['robust'], m['never'], m['fragile']) == (n, 0, 0)
    assert 'none' in S.format_report(res)


def test_a_plant_far_off_is_counted_outside_as_validate_judges_it(synthetic, params):
    path, _ = synthetic
    vs = S.variants([V.LEAD_S], {'plant.i1': [1.0, 30.0]})
    res = S.run([path], params, 'prototype', vs, jobs=1)
    # each variant's counts are validate's own verdicts on that variant
    for row in res['variants']:
        own = V.run_validation(path, params, 'prototype', plant_scale=row['variant']['scale'])
        assert own['plant_scale'] == row['variant']['scale']
        score = X.score(own)
        for d in ('down', 'up'):
            assert row[d]['within'] == score[d]['within']
            assert row[d]['judged'] == score[d]['judged']
    heavy = V.run_validation(path, params, 'prototype', plant_scale={'plant.i1': 30.0})
    impact = heavy['shifts'][0]
    assert impact['direction'] == 'down' and X.within(impact) is False   # the premise
    first = res['shifts'][0]
    assert (first['within'], first['judged']) == (1, 2)
    assert first['sim_ms_max'] == pytest.approx(impact['sim_ms'])
    assert res['summary']['down']['fragile'] == 1
    assert res['summary']['down']['min'] == res['summary']['down']['max'] - 1
    report = S.format_report(res)
    assert 'within 1/2' in report and 'fragile' in report


def test_command_line_with_worker_processes_writes_the_json(synthetic, params, tmp_path,
                                                            capsys):
    path, _ = synthetic
    out = tmp_path / 'sens.json'
    rc, text, err = _main(capsys, path, '--params', params, '--lead', '0.14,0.16', '--scale',
                          'i1=0.98,1.02', '--jobs', '2', '--json', out)
    assert rc == 0, err
    assert '4 variant(s)' in text and 'down-shifts within: mean 2.0 of 2' in text
    res = json.loads(out.read_text())
    assert len(res['variants']) == 4 and len(res['shifts']) == 3
    assert {tuple(sorted(r['variant']['scale'])) for r in res['variants']} == {('plant.i1',)}
    assert all(s['within'] == s['judged'] == 4 for s in res['shifts'])


@pytest.mark.parametrize('args,rc,needle', [
    (['--lead', '0'], 2, '--lead'),
    (['--lead', '0.1,x'], 2, 'not a number'),
    (['--lead', '0.1,0.1'], 2, 'repeats'),
    (['--scale', 'i1'], 2, 'KEY=F'),
    (['--scale', 'i1=1,nan'], 2, 'finite'),
    (['--scale', 'i1=1', '--scale', 'plant.i1=2'], 2, 'twice'),
    (['--scale', 'no_such_key=1,2'], 1, 'no_such_key'),
    (['--jobs', '0'], 2, '--jobs'),
])
def test_bad_arguments_one_line_and_exit_code(synthetic, params, capsys, args, rc,
                                              needle):
    path, _ = synthetic
    got, out, err = _main(capsys, path, '--params', params, *args)
    assert got == rc and needle in err and len(err.strip().splitlines()) == 1, err


def test_a_missing_or_repeated_log_is_refused(synthetic, params, tmp_path, capsys):
    got, out, err = _main(capsys, tmp_path / 'absent.npy', '--params', params)
    assert got == 1 and 'no such file' in err
    path, _ = synthetic
    got, out, err = _main(capsys, path, path, '--params', params, '--jobs', '1')
    assert got == 1 and 'given twice' in err and len(err.strip().splitlines()) == 1
