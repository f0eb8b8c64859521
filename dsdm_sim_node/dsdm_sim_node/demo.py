"""`make demo`: the seed's experiments in simulation, each as real processes, with a report.

    python -m dsdm_sim_node.demo [--realtime] [--out runs] [--only NAME|PATH ...]

Runs, one bag per scenario under runs/<scenario>/ (see experiment.py for the processes):
  1. stiff_object          constant tau_d in HS from rest, contact with a stiff heavy object,
                           contact-triggered down-shift, then HF pushes it
  2. fixed_ground          the same against a fixed obstacle
  3. compliant_object      the same against a compliant object (the seed's balloon)
  4. constant_speed_shift  a commanded down-shift at constant speed, preparation controller off
                           and on (two bags: prep_off/, prep_on/)
  5. spec_table            the seed's Table measured on the simulated plant
  6. calibrated            stiff_object and compliant_object on the plant calibrated from the
                           prototype's logs (config/dsdm_prototype_hw.yaml), in-process
                           lockstep, under our law and under the prototype's, beside the
                           hardware's own down-shifts at such contacts (from the logs, when
                           --hardware-logs has them)
and prints one table per scenario with the seed's or the authors' hardware figure alongside.
`--only` picks some of them; any other scenario (a name of config/scenarios or a file's path)
runs as one more experiment with the same table. Exit status 0 when every run did what its
scenario is for (it ran to its end, no driver fault, no drive watchdog trip, the down-shift it
asks for completed: experiment.completion_problems), whatever its figures; 1 otherwise, with the
reason printed; 2 for an unknown scenario.
"""
from __future__ import annotations

import argparse
import math
import os
import sys
import time

from dsdm_driver.bag.analysis import from_json

from .experiment import run_experiment

CONTACT_SCENARIOS = (
    ('stiff_object', 'seed: HF engaged < 30 ms after the impact (Fig. contact_exp)', 0.030),
    ('fixed_ground', 'seed: HF engaged very quickly (Fig. dsdm_fixed_down)', 0.030),
    ('compliant_object', "authors' hardware: ~50-65 ms at such contacts (Fig. ballon_exp)", None),
)


def _ms(x):
    return f'{1e3 * x:7.1f}' if x is not None and math.isfinite(x) else '      -'


def _num(x, fmt='{:7.2f}'):
    return fmt.format(x) if x is not None and math.isfinite(x) else '      -'


def _first_engaged(summary):
    for e in summary.get('downshifts', []):
        if e.get('outcome') == 'engaged':
            return e
    return None




def expected_contact_torque(scenario, r2):
    """(value [N*m], label) of the static contact torque after the shift: R2*tau_d against a
    fixed or compliant obstacle; the kinetic friction when HF pushes a heavy object along."""
    tau = r2 * scenario.command['torque']
    env = scenario.environment
    if env.get('type') == 'heavy_object' and tau > env['static_friction']:
        return env['kinetic_friction'], 'kinetic friction, pushed'
    return tau, '= R2*tau_d'


def contact_table(name, res, seed_text, expected):
    lines = [f'== {name} ==  ({seed_text})']
    if not res.ok:
        return lines + [f'   FAILED: {res.error}']
    e = _first_engaged(res.summary)
    if e is None:
        return lines + ['   no completed down-shift in the bag']
    f = res.figures
    lines += [
        '   contact -> HF engaged [ms]  sync [ms]  brake engaged [ms]  |w1| at lock [rad/s]  '
        'contact torque after [N*m] (expected)',
        f'   {_ms(from_json(e["contact_to_hf"])):>26}  {_ms(from_json(e["sync_duration"])):>9}  '
        f'{_ms(from_json(e["engage_duration"])):>18}  {_num(from_json(e["m1_speed_at_engagement"])):>20}  '
        f'{_num(from_json(f.get("contact_torque_after_shift"))):>14} ({expected[0]:.2f} '
        f'{expected[1]})',
    ]
    disp = from_json(f.get('object_displacement'))
    if math.isfinite(disp) and abs(disp) > 1e-6:
        lines.append(f'   object pushed by {disp:.3f} rad after the shift')
    lines.append(f'   bag: {res.bag}   plots: {os.path.join(res.out_dir, "report")}')
    return lines


# The prototype law's gains in the authors' stiff-object runs, as `validate` fits them from the
# logs (stiff_no1/no5/no6: kp 9.6-9.8 mA per rad/s, ki 0.19-0.2 mA, filter 20-23 ms)
AUTHORS_CONTACT_LAW = dict(shift_law='prototype', prototype_kp=0.0097, prototype_ki=0.0002,
                           prototype_filter_rc=0.021)
# [Hz] the authors' loop (validate.sample_rate of their logs): their integral is a per-sample
# sum, so their law runs at their rate (at 1 kHz its integral would act twice as fast)
AUTHORS_RATE = 500.0
CALIBRATED = (('stiff_object', ('stiff',)), ('compliant_object', ('compliant', 'ballon')))


def hardware_downshifts(folder: str, kinds) -> list[float]:
    """[ms] command -> brake commanded of the logs' down-shifts made with M1 turning (above
    w_eps at the command), stall-free, in the logs of `folder` whose names hold one of `kinds`."""
    import glob
    from . import hardware_log as hl
    out = []
    for path in sorted(glob.glob(os.path.join(folder, '*.npy'))):
        if not any(k in os.path.basename(path) for k in kinds):
            continue
        try:
            log = hl.load(path)
        except (OSError, ValueError):
            continue
        out += [e.brake_delay_ms for e in hl.shift_events(log) if e.direction == 'down'
                and e.m1_speed_at_command >= 10.0 and not e.glitch and
                math.isfinite(e.brake_delay_ms)]
    return out


def calibrated_contact(name: str, law: str, params: tuple) -> dict:
    """One contact scenario on the calibrated plant, in-process lockstep: full M1 torque (the
    authors' f = 0.2 saturates their 8 A drive) from rest, then the contact. Our law shifts on
    its own detector; the prototype's is commanded HF once the driver reports the contact, as
    the authors' high-level loop did. Contact -> brake commanded / engaged [s]."""
    from dsdm_driver.constants import MODE_HIGH_FORCE, MODE_HIGH_SPEED
    from . import closed_loop as CL
    pp, dp, sp = params
    tau = dp.m1_torque_limit
    st = {'hf': law == 'dsdm'}

    def schedule(t):
        return tau, MODE_HIGH_FORCE if st['hf'] and law == 'prototype' else MODE_HIGH_SPEED, \
            math.nan

    def on_cycle(t, c, o, core):
        if o.contact_detected:
            st['hf'] = True
    drv, sim = {}, {}
    if law == 'prototype':
        drv = dict(AUTHORS_CONTACT_LAW, control_rate=AUTHORS_RATE)
        sim = dict(rate=AUTHORS_RATE)
    r = CL.run(name, 1.0, schedule, on_cycle=on_cycle, drv=drv, sim=sim, pp=pp, dp=dp, sp=sp)
    t0 = r.first_contact
    req = r.first(lambda x: x.brake_request, after=t0) if math.isfinite(t0) else None
    eng = r.first(lambda x: x.brake_engaged, after=t0) if math.isfinite(t0) else None
    before = [x for x in r.rows if x.t < t0] if math.isfinite(t0) else []
    w1 = before[-1] if before else None               # the last sample before the contact
    return {'commanded': req.t - t0 if req else math.nan,
            'engaged': eng.t - t0 if eng else math.nan,
            'w1_at_contact': abs(w1.true_w1) if w1 else math.nan,
            'faults': r.ctrl.counters.faults}


def calibrated_tables(hardware_logs: str) -> tuple[list, bool]:
    from .sim_params import load_defaults
    path = os.path.join(os.path.dirname(P_default()), 'dsdm_prototype_hw.yaml')
    try:
        params = load_defaults(path)
    except Exception as e:      # noqa: BLE001 - one line, whatever the file's problem
        return [[f'== calibrated ==  FAILED: {path}: {e}']], False
    lines = [f'== calibrated plant ==  ({os.path.basename(path)}: identified from the '
             "prototype's logs; full M1 torque from rest)",
             '   scenario           law        contact -> brake commanded [ms]  -> engaged [ms]'
             '  |w1| at contact   hardware, command -> brake commanded [ms]']
    ok = True
    for name, kinds in CALIBRATED:
        hw = hardware_downshifts(hardware_logs, kinds)
        hw_text = (f'{min(hw):.0f}-{max(hw):.0f} (median {sorted(hw)[len(hw) // 2]:.0f}, '
                   f'{len(hw)} shifts)' if hw else f'no logs in {hardware_logs}')
        for law in ('dsdm', 'prototype'):
            f = calibrated_contact(name, law, params)
            ok &= math.isfinite(f['engaged']) and f['faults'] == 0
            lines.append(f'   {name:18s} {law:9s}  {_ms(f["commanded"]):>31}  '
                         f'{_ms(f["engaged"]):>14}  {_num(f["w1_at_contact"], "{:7.0f}"):>15}   '
                         f'{hw_text if law == "dsdm" else ""}')
    lines.append('   (the prototype law with the gains of the authors\' stiff runs: kp 9.7 mA per '
                 'rad/s, ki 0.2 mA, filter 21 ms; `validate` replays each logged run instead)')
    return [lines], ok


def P_default() -> str:
    from dsdm_driver.params import default_parameter_file
    return default_parameter_file()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog='make demo', description=__doc__.split('\n\n')[0])
    ap.add_argument('--realtime', action='store_true', help='1 kHz wall clock, not lockstep')
    ap.add_argument('--out', default='runs', help='output directory (default runs/)')
    ap.add_argument('--only', nargs='*', default=None, metavar='NAME',
                    help='run only these (stiff_object, fixed_ground, compliant_object, '
                         'constant_speed_shift, spec_table, calibrated); any other scenario '
                         'name or path runs as an extra experiment')
    ap.add_argument('--hardware-logs', default=os.path.join('..', 'shared', 'hardware_logs'),
                    metavar='DIR', help="the prototype's .npy logs, for the hardware figures of "
                    'the calibrated table (default ../shared/hardware_logs)')
    args = ap.parse_args(argv)
    from .sim_params import load_defaults

    from .scenario import ScenarioError, load_scenario
    from .spec_table import format_table, measure_spec_table

    plant, _, _ = load_defaults()
    want = (lambda n: args.only is None or n in args.only)
    known = [n for n, _, _ in CONTACT_SCENARIOS] + ['constant_speed_shift', 'spec_table',
                                                     'calibrated']
    extra = []
    for name in [n for n in (args.only or []) if n not in known]:
        try:
            extra.append(load_scenario(name))
        except ScenarioError as e:
            print(f'demo: {e} (known: {", ".join(known)}, or a scenario file)', file=sys.stderr)
            return 2
    t0 = time.monotonic()
    print(f'DSDM demo: the seed\'s experiments in simulation '
          f'({"1 kHz wall clock" if args.realtime else "lockstep"}), output in {args.out}/')
    tables, ok = [], True
    for name, seed_text, _goal in CONTACT_SCENARIOS:
        if not want(name):
            continue
        res = run_experiment(name, os.path.join(args.out, name), realtime=args.realtime)
        ok &= res.ok
        expected = expected_contact_torque(load_scenario(name), plant.r2)
        print(f'     done in {res.wall_time:.1f} s' + ('' if res.ok else f': {res.error}'))
        tables.append(contact_table(name, res, seed_text, expected))
    for scenario in extra:
        res = run_experiment(scenario.path or scenario.name,
                             os.path.join(args.out, scenario.name), realtime=args.realtime)
        ok &= res.ok
        print(f'     done in {res.wall_time:.1f} s' + ('' if res.ok else f': {res.error}'))
        tables.append(contact_table(scenario.name, res, scenario.description,
                                    expected_contact_torque(scenario, plant.r2)))
    if want('constant_speed_shift'):
        rows = []
        for tag, prep in (('prep_off', False), ('prep_on', True)):
            res = run_experiment('constant_speed_shift',
                                 os.path.join(args.out, 'constant_speed_shift', tag),
                                 realtime=args.realtime,
                                 driver_overrides={'driver.preparation_enabled': prep})
            ok &= res.ok
            print(f'     {tag} done in {res.wall_time:.1f} s' + ('' if res.ok else
                                                                f': {res.error}'))
            rows.append((tag, res))
        lines = ["== constant_speed_shift ==  (authors' hardware: immediate with the preparation "
                 'controller, 250-280 ms without)',
                 '   preparation   request -> sync [ms]  request -> HF engaged [ms]  '
                 '|w1| at lock [rad/s]']
        shift = {}
        for tag, res in rows:
            e = _first_engaged(res.summary) if res.ok else None
            if e is None:
                lines.append(f'   {tag:12s}  FAILED: {res.error or "no completed down-shift"}')
                continue
            shift[tag] = from_json(e['engage_duration'])
            lines.append(f'   {tag:12s}  {_ms(from_json(e["sync_duration"])):>19}  '
                         f'{_ms(shift[tag]):>26}  {_num(from_json(e["m1_speed_at_engagement"])):>20}')
        if len(shift) == 2 and shift['prep_on'] > 0:
            lines.append(f'   shift with preparation is {shift["prep_off"] / shift["prep_on"]:.1f}x '
                         'shorter')
        tables.append(lines)
    if want('spec_table'):
        print('  spec_table: the seed\'s Table measured on the simulated plant')
        tables.append(["== spec_table ==  (seed Table I vs simulation)"] +
                      ['   ' + ln for ln in format_table(measure_spec_table()).splitlines()])
    if want('calibrated'):
        print('  calibrated: stiff and compliant contacts on the plant calibrated from the '
              "prototype's logs, both laws")
        more, good = calibrated_tables(args.hardware_logs)
        ok &= good
        tables += more
    print()
    for t in tables:
        print('\n'.join(t))
        print()
    print(f'demo {"finished" if ok else "FAILED"} in {time.monotonic() - t0:.0f} s')
    return 0 if ok else 1


if __name__ == '__main__':
    sys.exit(main())
