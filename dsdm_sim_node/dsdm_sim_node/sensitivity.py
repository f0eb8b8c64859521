"""sensitivity: how much of a validation score survives small changes that should not matter.

    ros2 run dsdm_sim_node sensitivity LOG_OR_BAG... --params FILE
                                       [--controller {prototype,dsdm}] [--lead S,S,...]
                                       [--scale KEY=F,F,...]... [--jobs N] [--json OUT]

The replay of a shift is sensitive where the sim's |w1| passes w_eps slowly or bounces about it
(the brake criterion of the prototype's law): a change well inside what the logs can tell, a
different replay lead or an inertia a few per cent off, can move a shift's time by tens of ms.
One in-sample count (`validate`, `make calibrate-check`) then says little about runs not seen.
This runs `validate` (run_validation, unchanged) on every log for every variant, the product of
the --lead values and of each --scale key's factors (default: the leads 0.13, 0.15, 0.17 s,
validate's 0.15 +- 0.02, times plant.i1 x 0.95, 1, 1.05, well inside its identified +-27 %),
and judges every shift by the issue's criterion (crossvalidate.within: a down-shift within 25 %
or 10 ms, whichever is larger, an up-shift within 5 ms). Printed: each variant's counts; each
shift that is not within in every variant, with in how many it is and the range of its sim time;
the mean, least and most of the counts over the variants, and how many shifts are within in all
of them (robust), in none (a real miss) or in some (fragile: the count's luck).

`make calibrate-sensitivity` runs it on the prototype's twelve logs and config/dsdm_prototype_hw.yaml.

Exit codes (as the other tools): 0 done (whatever the figures), 1 an input or a replay failed
(the log and the variant on stderr), 2 bad arguments.
"""
from __future__ import annotations

import argparse
import concurrent.futures
import itertools
import json
import multiprocessing
import os
import sys

from dsdm_driver.bag import cli

from . import crossvalidate, validate

PROG = 'sensitivity'
DEFAULT_LEADS = (0.13, 0.15, 0.17)           # [s] validate.LEAD_S +- 0.02
DEFAULT_SCALE = {'plant.i1': (0.95, 1.0, 1.05)}


def variants(leads, scales: dict) -> list[dict]:
    """Every combination of a lead and one factor per scaled key: [{'lead', 'scale'}]."""
    keys = sorted(scales)
    out = []
    for lead in leads:
        for factors in itertools.product(*(scales[k] for k in keys)):
            out.append({'lead': float(lead), 'scale': dict(zip(keys, map(float, factors)))})
    return out


def label(v: dict) -> str:
    return ' '.join([f"lead {v['lead']:g} s"] + [f'{k} x{f:g}' for k, f in v['scale'].items()])


def judge(result: dict) -> list[dict]:
    """The shifts of one run_validation result as {t_command, direction, hardware_ms,
    sim_ms, within (True / False / None: no time to judge)}."""
    return [{'t_command': s['t_command'], 'direction': s['direction'],
             'hardware_ms': crossvalidate.hardware_ms(s), 'sim_ms': s['sim_ms'],
             'within': crossvalidate.within(s)} for s in result['shifts']]


def _one(task):
    """One replay (a worker's job): (log, variant index, judged shifts or None, its
    crossvalidate.score or None, error or None)."""
    path, params, controller, k, v = task
    try:
        res = validate.run_validation(path, params, controller, lead=v['lead'],
                                      plant_scale=v['scale'])
    except validate.ValidateError as e:
        return path, k, None, None, str(e)
    return path, k, judge(res), crossvalidate.score(res), None


class SensitivityError(Exception):
    pass


def run(logs: list[str], params: str, controller: str, vs: list[dict], jobs: int = 1,
        say=lambda s: None) -> dict:
    """Every log under every variant (module doc), as one JSON-able dict; SensitivityError."""
    twice = sorted({p for p in logs if logs.count(p) > 1})
    if twice:
        raise SensitivityError('a log is given twice: ' + ', '.join(twice))
    if not vs:
        raise SensitivityError('no variant to run')
    tasks = [(p, params, controller, k, v) for k, v in enumerate(vs) for p in logs]
    results, scores = {}, {}
    rows = []

    def collect(done):
        # in task order (variant by variant): a variant's line as soon as its last log is in
        for path, k, shifts, score, err in done:
            if err is not None:
                raise SensitivityError(f'validate {path} ({label(vs[k])}): {err}')
            results[(path, k)], scores[(path, k)] = shifts, score
            if path != logs[-1]:
                continue
            tot = crossvalidate.total([scores[(p, k)] for p in logs])
            count = {d: {'within': tot[d]['within'], 'judged': tot[d]['judged']}
                     for d in ('down', 'up')}
            rows.append({'variant': vs[k], **count})
            say(f"  {k:2d}  {label(vs[k]):40s} down {count['down']['within']}/"
                f"{count['down']['judged']}, up {count['up']['within']}/"
                f"{count['up']['judged']}")

    if jobs > 1 and len(tasks) > 1:
        ctx = multiprocessing.get_context('spawn')     # no fork of a threaded parent
        with concurrent.futures.ProcessPoolExecutor(min(jobs, len(tasks)),
                                                    mp_context=ctx) as ex:
            try:
                collect(ex.map(_one, tasks))
            except SensitivityError:
                ex.shutdown(wait=False, cancel_futures=True)   # not the rest of the replays
                raise
    else:
        collect(_one(t) for t in tasks)
    shifts = []
    for p in logs:
        base = results[(p, 0)]
        for i, s0 in enumerate(base):
            per = [results[(p, k)][i] if i < len(results[(p, k)]) else None
                   for k in range(len(vs))]
            if any(q is None or q['direction'] != s0['direction'] or
                   abs(q['t_command'] - s0['t_command']) > 1e-9 for q in per):
                raise SensitivityError(f'{p}: the variants found different shifts (the shifts '
                                       'come from the log, not the sim: a bug)')
            judged = [q for q in per if q['within'] is not None]
            sims = [q['sim_ms'] for q in per if q['sim_ms'] is not None]
            shifts.append({
                'log': crossvalidate.name_of(p), 't_command': s0['t_command'],
                'direction': s0['direction'], 'hardware_ms': s0['hardware_ms'],
                'within': sum(bool(q['within']) for q in judged), 'judged': len(judged),
                'sim_ms_min': min(sims) if sims else None,
                'sim_ms_max': max(sims) if sims else None})
    summary = {}
    for d in ('down', 'up'):
        w = [r[d]['within'] for r in rows]
        mine = [s for s in shifts if s['direction'] == d and s['judged']]
        summary[d] = {
            'judged': max(r[d]['judged'] for r in rows) if rows else 0,
            'mean': round(sum(w) / len(w), 2) if w else None,
            'min': min(w) if w else None, 'max': max(w) if w else None,
            'robust': sum(s['within'] == s['judged'] for s in mine),
            'never': sum(s['within'] == 0 for s in mine),
            'fragile': sum(0 < s['within'] < s['judged'] for s in mine)}
    return {'params': os.path.abspath(params), 'controller': controller,
            'logs': [crossvalidate.name_of(p) for p in logs],
            'variants': rows, 'shifts': shifts, 'summary': summary,
            'criterion': {'down': f'within {crossvalidate.DOWN_REL:.0%} or '
                                  f'{crossvalidate.DOWN_ABS_MS:g} ms, the larger',
                          'up': f'within {crossvalidate.UP_ABS_MS:g} ms'}}


def format_report(res: dict) -> str:
    n = len(res['variants'])
    lines = [f'shifts not within in every one of the {n} variants '
             '(within in how many; the sim\'s time over the variants, beside the hardware\'s):']
    shaky = [s for s in res['shifts'] if s['judged'] and s['within'] < s['judged']]
    for s in shaky:
        sim = ('-' if s['sim_ms_min'] is None else
               f"{s['sim_ms_min']:.1f} to {s['sim_ms_max']:.1f}")
        tag = 'never within' if s['within'] == 0 else 'fragile'
        lines.append(f"  {s['log']:28s} {s['t_command']:8.2f} s {s['direction']:4s} hw "
                     f"{s['hardware_ms']:7.1f} ms  within {s['within']}/{s['judged']}  sim "
                     f"{sim} ms  ({tag})")
    if not shaky:
        lines.append('  none')
    for d in ('down', 'up'):
        m = res['summary'][d]
        lines.append(f"{d}-shifts within: mean {m['mean']} of {m['judged']} (least {m['min']}, "
                     f"most {m['max']}); within in every variant {m['robust']}, in none "
                     f"{m['never']}, in some {m['fragile']}")
    return '\n'.join(lines)


def _float_list(text: str) -> list[float]:
    """Comma-separated finite numbers > 0 (cli.positive_float each), none repeated."""
    try:
        out = [cli.positive_float(part) for part in text.split(',')]
    except argparse.ArgumentTypeError as e:
        raise ValueError(str(e)) from None
    if len(set(out)) != len(out):
        raise ValueError(f'{text!r} repeats a value')
    return out


def parse_args(argv):
    p = cli.Parser(prog=PROG, description=(
        'How robust a validation score is: validate every log under small variations (the '
        'replay lead, plant parameters scaled by a few per cent) and count, per shift, in how '
        'many variants it is within the issue\'s criterion. See '
        'dsdm_sim_node/sensitivity.py.'))
    p.add_argument('logs', nargs='+', metavar='LOG_OR_BAG', help='prototype logs or bags')
    p.add_argument('--params', required=True, metavar='FILE',
                   help='parameter file of the sim plant and the driver (as validate\'s)')
    p.add_argument('--controller', default=validate.SHIFT_LAW_PROTOTYPE,
                   choices=validate.CONTROLLERS, help='shift law of the replay (default '
                   f'{validate.SHIFT_LAW_PROTOTYPE}, the issue\'s criterion)')
    p.add_argument('--lead', default=','.join(f'{x:g}' for x in DEFAULT_LEADS), metavar='S,S',
                   help='replay leads [s], comma-separated (default %(default)s)')
    p.add_argument('--scale', action='append', default=[], metavar='KEY=F,F',
                   help='a plant parameter and its factors, e.g. plant.i2=0.9,1,1.1 '
                        '(repeatable; the variants are the product; default '
                        'plant.i1=0.95,1,1.05)')
    p.add_argument('--jobs', type=int, default=min(2, os.cpu_count() or 1), metavar='N',
                   help='replays run at once, in worker processes (default %(default)s)')
    p.add_argument('--json', metavar='OUT', help='write the results to this JSON file')
    return p.parse_args(argv)


@cli.guarded(PROG)
def main(argv=None) -> int:
    a = parse_args(cli.user_args(argv))
    try:
        leads = _float_list(a.lead)
    except ValueError as e:
        cli.error(PROG, f'--lead: {e}')
        return cli.EXIT_USAGE
    scales = {}
    for item in a.scale:
        key, sep, vals = item.partition('=')
        key = key.strip()
        if not sep or not key:
            cli.error(PROG, f'--scale {item!r}: expected KEY=F,F,... (e.g. plant.i1=0.9,1)')
            return cli.EXIT_USAGE
        key = validate.plant_key(key)
        if key in scales:
            cli.error(PROG, f'--scale {key} given twice')
            return cli.EXIT_USAGE
        try:
            scales[key] = _float_list(vals)
        except ValueError as e:
            cli.error(PROG, f'--scale {key}: {e}')
            return cli.EXIT_USAGE
    if not scales:
        scales = {k: list(v) for k, v in DEFAULT_SCALE.items()}
    if a.jobs < 1:
        cli.error(PROG, f'--jobs must be >= 1, got {a.jobs}')
        return cli.EXIT_USAGE
    for path in a.logs + [a.params]:
        if not os.path.exists(path):
            cli.error(PROG, f'{path}: no such file')
            return cli.EXIT_ERROR
    try:
        # a bad key or factor fails here, once, not in every worker
        validate.scaled_plant(validate.load_params(a.params)[0],
                              {k: v[0] for k, v in scales.items()})
    except validate.ValidateError as e:
        cli.error(PROG, str(e))
        return cli.EXIT_ERROR
    vs = variants(leads, scales)
    cli.say(PROG, f'{len(a.logs)} log(s) x {len(vs)} variant(s) on {a.params}, controller '
                  f'{a.controller}, {a.jobs} at once; per variant, the shifts within:')
    try:
        res = run(a.logs, a.params, a.controller, vs, a.jobs,
                  say=lambda s: print(s, flush=True))
    except SensitivityError as e:
        cli.error(PROG, str(e))
        return cli.EXIT_ERROR
    print(format_report(res), flush=True)
    if a.json:
        try:
            with open(a.json, 'w') as fh:
                json.dump(validate.jsonable(res), fh, indent=1, allow_nan=False)
                fh.write('\n')
        except (OSError, ValueError) as e:
            cli.error(PROG, f'writing {a.json} failed: {getattr(e, "strerror", None) or e}')
            return cli.EXIT_ERROR
        cli.say(PROG, f'wrote {os.path.abspath(a.json)}')
    return cli.EXIT_OK


if __name__ == '__main__':
    sys.exit(main())
