"""Leave-one-out check of a calibration: how the calibrated plant does on runs it was not
identified from (issue 12: "the same holds for runs of the same actuator that you have not
seen").

    ros2 run dsdm_sim_node crossvalidate LOG.npy... [--base FILE] [--set KEY=VALUE ...]
                                         [--out DIR] [--json FILE]

For each log: `identify` (the mode-wise regression, as `make calibrate`: --velocity-filter
report and the same --set facts) from every *other* log, then `validate --controller prototype`
of the held-out log on that profile; beside it, the same log validated on the profile identified
from all of them (in-sample). Per shift the issue's criterion: a down-shift (HS -> HF) within
25 % or 10 ms (whichever is larger) of the hardware's command -> brake-commanded time (less the
loop stall when one falls inside it), an up-shift within 5 ms. Every shift is judged; those
validate flags for a sensor glitch of the log are counted beside. Needs at least three logs.
`make calibrate-check` runs it on the prototype's twelve.

Exit codes (as the bag tools): 0 done (whatever the figures), 1 an input or a fit failed (the
reason on stderr), 2 bad arguments.
"""
from __future__ import annotations

import contextlib
import io
import json
import os
import sys
import tempfile

from dsdm_driver.bag import cli

from . import identify, import_log, validate

PROG = 'crossvalidate'

DOWN_REL, DOWN_ABS_MS, UP_ABS_MS = 0.25, 10.0, 5.0    # the criterion


def hardware_ms(shift: dict):
    """The hardware's command -> brake-commanded time that is judged [ms]: less the loop stall
    when one falls inside it (validate flags those shifts `excluded` with that reason: this is
    the time the README's table gives them); None where the log has none."""
    hw = shift.get('hardware_ms_stall_corrected')
    return shift.get('hardware_ms') if hw is None else hw


def within(shift: dict) -> bool | None:
    """The issue's criterion for one validated shift, on hardware_ms(); None where it cannot
    be judged (no time on either side)."""
    hw, sim = hardware_ms(shift), shift.get('sim_ms')
    if hw is None or sim is None:
        return None
    err = abs(sim - hw)
    if shift['direction'] == 'down':
        return err <= max(DOWN_REL * hw, DOWN_ABS_MS)
    return err <= UP_ABS_MS


def glitched(shift: dict) -> bool:
    """validate flagged the shift for a sensor glitch of the log (a missed M1 reading, a raw
    velocity spike), not only for a loop stall: reported beside the counts, still judged."""
    reasons = [r for r in (shift.get('reason') or '').split('; ') if r]
    return any(not r.startswith('loop stall') for r in reasons)


def score(result: dict) -> dict:
    """Counts of one validate result: per direction, shifts within / judged, the sum of
    |sim - hardware| [ms], and the shifts outside (t_command, hardware, sim)."""
    out = {'unjudged': 0, 'glitched': 0}
    for d in ('down', 'up'):
        out[d] = {'within': 0, 'judged': 0, 'sum_abs_error_ms': 0.0, 'outside': []}
    for s in result['shifts']:
        ok = within(s)
        if ok is None:
            out['unjudged'] += 1
            continue
        out['glitched'] += glitched(s)
        hw = hardware_ms(s)
        d = out[s['direction']]
        d['judged'] += 1
        d['sum_abs_error_ms'] += abs(s['sim_ms'] - hw)
        if ok:
            d['within'] += 1
        else:
            d['outside'].append({'t_command': s['t_command'], 'hardware_ms': hw,
                                 'sim_ms': s['sim_ms']})
    for d in ('down', 'up'):
        out[d]['sum_abs_error_ms'] = round(out[d]['sum_abs_error_ms'], 1)
    return out


class StepError(Exception):
    """An import, identification or validation that failed (the tool's own message)."""


def _quiet(main, argv: list[str], what: str) -> str:
    """Run a tool's main(argv) (import_log's with its program name first, identify's without,
    as each parses) with its output captured; its text, or StepError with it."""
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf), contextlib.redirect_stderr(buf):
        rc = main(argv)
    if rc != 0:
        raise StepError(f'{what} failed (exit {rc}): {buf.getvalue().strip()[-600:]}')
    return buf.getvalue()


def name_of(path: str) -> str:
    return os.path.splitext(os.path.basename(path))[0]


def run(logs: list[str], out_dir: str, base: str | None, sets: list[str],
        say=lambda s: None) -> dict:
    """The whole check (module doc), as one JSON-able dict; StepError."""
    names = [name_of(p) for p in logs]
    if len(set(names)) != len(names):
        raise StepError('two logs have the same file name: ' + ', '.join(names))
    bags = {}
    for path, nm in zip(logs, names):
        bags[nm] = os.path.join(out_dir, 'bags', nm)
        if not os.path.exists(bags[nm]):
            _quiet(import_log.main, ['import_log', path, '-o', bags[nm]],
                   f'import_log {path}')
    base_args = ['--base', base] if base else []
    set_args = [a for kv in sets for a in ('--set', kv)]

    def profile(members: list[str], file: str) -> str:
        _quiet(identify.main, [bags[m] for m in members] + ['-o', file, '--velocity-filter',
               'report'] + base_args + set_args, f'identify -> {file}')
        return file

    def check(path: str, params: str) -> dict:
        try:
            res = validate.run_validation(path, params, validate.SHIFT_LAW_PROTOTYPE)
        except validate.ValidateError as e:
            raise StepError(f'validate {path} on {params}: {e}') from None
        return score(res)

    say(f'identifying the in-sample profile from all {len(names)} logs')
    everyone = profile(names, os.path.join(out_dir, 'profile_all.yaml'))
    rows = []
    for path, nm in zip(logs, names):
        others = [m for m in names if m != nm]
        held = profile(others, os.path.join(out_dir, f'profile_without_{nm}.yaml'))
        row = {'log': nm, 'held_out': check(path, held), 'in_sample': check(path, everyone)}
        rows.append(row)
        say(format_row(row))
    totals = {k: total([r[k] for r in rows]) for k in ('held_out', 'in_sample')}
    return {'logs': names, 'rows': rows, 'totals': totals,
            'criterion': {'down': f'within {DOWN_REL:.0%} or {DOWN_ABS_MS:g} ms, the larger',
                          'up': f'within {UP_ABS_MS:g} ms'}}


def total(scores: list[dict]) -> dict:
    """The sum of several score() results (several logs)."""
    out = {k: sum(s[k] for s in scores) for k in ('unjudged', 'glitched')}
    for d in ('down', 'up'):
        out[d] = {k: sum(s[d][k] for s in scores)
                  for k in ('within', 'judged')}
        out[d]['sum_abs_error_ms'] = round(sum(s[d]['sum_abs_error_ms'] for s in scores), 1)
    return out


def _cell(s: dict) -> str:
    down, up = s['down'], s['up']
    return (f"{down['within']}/{down['judged']} down ({down['sum_abs_error_ms']:.0f} ms), "
            f"{up['within']}/{up['judged']} up")


def format_row(row: dict) -> str:
    h = row['held_out']
    outside = ', '.join(f"{o['t_command']:.2f} s {o['hardware_ms']:.1f} vs {o['sim_ms']:.1f} ms"
                        for d in ('down', 'up') for o in h[d]['outside'])
    return (f"  {row['log']:28s} held out: {_cell(h):34s} in-sample: {_cell(row['in_sample'])}"
            + (f'; outside (held out): {outside}' if outside else ''))


def parse_args(argv):
    p = cli.Parser(prog=PROG, description=(
        'Leave-one-out check of a calibration from prototype logs: each log validated '
        '(--controller prototype) on a profile identified from the other logs, beside the '
        'profile identified from all of them. See dsdm_sim_node/crossvalidate.py.'))
    p.add_argument('logs', nargs='+', metavar='LOG.npy', help='prototype logs (at least 3)')
    p.add_argument('--base', metavar='FILE', help='base parameter file of identify (default: '
                   "the driver's default profile)")
    p.add_argument('--set', action='append', default=[], metavar='KEY=VALUE',
                   help="identify's --set: facts of the hardware, not fitted (repeatable)")
    p.add_argument('--out', metavar='DIR', help='keep the bags and profiles here; a bag of '
                   'the same name already there is reused (default: a temporary directory, '
                   'removed at the end)')
    p.add_argument('--json', metavar='FILE', help='write the results to this JSON file')
    return p.parse_args(argv)


@cli.guarded(PROG)
def main(argv=None) -> int:
    a = parse_args(cli.user_args(argv))
    if len(a.logs) < 3:
        cli.error(PROG, f'need at least 3 logs (one held out, two to identify from), got '
                        f'{len(a.logs)}')
        return cli.EXIT_USAGE
    for path in a.logs:
        if not os.path.isfile(path):
            cli.error(PROG, f'{path}: no such file')
            return cli.EXIT_ERROR
    say = (lambda s: print(s, flush=True))
    with contextlib.ExitStack() as stack:
        out = a.out or stack.enter_context(tempfile.TemporaryDirectory(prefix='crossvalidate-'))
        os.makedirs(out, exist_ok=True)
        try:
            res = run(a.logs, out, a.base, a.set, say)
        except StepError as e:
            cli.error(PROG, str(e))
            return cli.EXIT_ERROR
    for k, label in (('held_out', 'held out (identified without the log)'),
                     ('in_sample', 'in-sample (identified from all)')):
        t = res['totals'][k]
        say(f'{label}: {_cell(t)}; {t["glitched"]} of them with a sensor glitch flagged by '
            f'validate, {t["unjudged"]} without a time to judge')
    if a.json:
        with open(a.json, 'w') as f:
            json.dump(res, f, indent=1)
        say(f'wrote {a.json}')
    return cli.EXIT_OK


if __name__ == '__main__':
    sys.exit(main())
