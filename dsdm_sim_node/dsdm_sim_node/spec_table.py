"""`spec_table`: the seed's Table (Specifications of the DSDM prototype) measured on the sim.

Each figure is measured on the in-process plant (plant.py) with the default parameters, driven
the way a bench test of the real actuator would be, at the control rate with the drive's
zero-order hold:
  HS max torque   brake open, output against a rigid fixed obstacle, M1 at its stall torque and
                  M2 holding its angle (a stiff PD servo): steady contact torque [N*m]. (With M2
                  free, M1 only spins M2 backwards through the differential: the HS torque needs
                  M2's reaction R1*tau1/R2.)
  HS max velocity brake open, free, M1 at full torque (envelope), M2 held still: steady output
                  speed [RPM] -- this is the figure compared with the seed's 220 RPM. Also
                  reported, not compared: M2 adding its own full speed (the seed's "up to" case).
  HF max torque   brake locked, against the obstacle, M2 at its stall torque: contact torque.
  HF max velocity brake locked, free, M2 at full torque: steady output speed [RPM].
  HS / HF inertia output-referred inertia: a small constant test torque on the output for
                  0.1 ms from rest, motors unpowered (HS: brake open, both motors free),
                  I = tau*t/delta w_o.

    spec_table [--params-file FILE]      prints seed value, simulated value, error %
`measure_spec_table()` returns the same as a dict (the demo calls it).
"""
from __future__ import annotations

import argparse
import math
import sys

from .sim_params import load_defaults

from . import environments as envs
from .plant import Plant

RPM = 60.0 / (2.0 * math.pi)
SEED = {   # the seed's Table I
    'hs_max_torque': (2.0, 'N*m', 'HS max torque (M2 holding)'),
    'hs_max_velocity': (220.0, 'RPM', 'HS max velocity (M2 held still)'),
    'hf_max_torque': (14.0, 'N*m', 'HF max torque'),
    'hf_max_velocity': (10.0, 'RPM', 'HF max velocity'),
    'hs_inertia': (0.004, 'kg*m^2', 'HS output inertia'),
    'hf_inertia': (0.22, 'kg*m^2', 'HF output inertia'),
}


class _HoldM2:
    """A stiff PD servo holding M2 at its initial angle (motor side) at the control rate."""

    def __init__(self, plant, kp=0.05, kd=3e-4):
        self.plant, self.kp, self.kd = plant, kp, kd
        self.theta = plant.theta2

    def __call__(self):
        p = self.plant
        return -self.kp * (p.theta2 - self.theta) - self.kd * p.w2


def _settle(plant, inputs, seconds, value, window=0.05):
    """Run until `value()` is steady (|change| over `window` < 1e-6 relative) or `seconds`."""
    n_win = max(1, int(round(window * plant.rate)))
    last = None
    for k in range(int(round(seconds * plant.rate))):
        plant.step(*inputs())
        if (k + 1) % n_win == 0:
            v = value()
            if last is not None and abs(v - last) <= 1e-6 * max(1e-12, abs(v)):
                return v
            last = v
    return value()


def measure_spec_table(plant_params=None, sim_params=None) -> dict:
    """{key: {'label', 'unit', 'seed', 'sim', 'error_pct'}} for the keys of SEED, plus
    'hs_max_velocity_m2_adding' (no seed value to compare, the seed's "up to")."""
    if plant_params is None or sim_params is None:
        pp, _, sp = load_defaults()
        plant_params = plant_params or pp
        sim_params = sim_params or sp
    pp, sp = plant_params, sim_params
    st1, st2 = pp.m1_stall_torque, pp.m2_stall_torque

    def plant(env=None, locked=False):
        return Plant(pp, sp.rate, sp.substeps, env, brake_engaged=locked)

    out = {}
    # HS max torque
    p = plant(envs.FixedObstacle(0.02))
    hold = _HoldM2(p)
    out['hs_max_torque'] = -_settle(p, lambda: (st1, hold(), False, True), 2.0,
                                    lambda: p.contact_torque)
    # HS max velocity, M2 held still; and M2 adding its speed
    p = plant()
    hold = _HoldM2(p)
    out['hs_max_velocity'] = _settle(p, lambda: (st1, hold(), False, True), 5.0,
                                     lambda: p.w_o) * RPM
    p = plant()
    out['hs_max_velocity_m2_adding'] = _settle(p, lambda: (st1, st2, False, True), 5.0,
                                               lambda: p.w_o) * RPM
    # HF max torque and velocity (brake locked from the start)
    p = plant(envs.FixedObstacle(0.002), locked=True)
    out['hf_max_torque'] = -_settle(p, lambda: (0.0, st2, True, True), 2.0,
                                    lambda: p.contact_torque)
    p = plant(locked=True)
    out['hf_max_velocity'] = _settle(p, lambda: (0.0, st2, True, True), 10.0,
                                     lambda: p.w_o) * RPM
    # inertias: test torque on the output, motors unpowered, 0.1 ms from rest (damping then
    # takes < 0.05 % of the test torque)
    tau, dt = 1e-3, 1e-4
    for key, locked in (('hs_inertia', False), ('hf_inertia', True)):
        p = plant(envs.ExternalTorque(tau), locked=locked)
        p.step(0.0, 0.0, locked, True, dt=dt)
        out[key] = tau * dt / p.w_o
    table = {}
    for key, value in out.items():
        seed = SEED.get(key)
        if seed is None:
            table[key] = {'label': 'HS max velocity (M2 adding its speed)', 'unit': 'RPM',
                          'seed': math.nan, 'sim': value, 'error_pct': math.nan}
            continue
        table[key] = {'label': seed[2], 'unit': seed[1], 'seed': seed[0], 'sim': value,
                      'error_pct': 100.0 * (value - seed[0]) / seed[0]}
    return table


def format_table(table: dict) -> str:
    lines = [f"{'quantity':38s} {'unit':>7s} {'seed':>9s} {'sim':>10s} {'error':>8s}"]
    for key in ('hs_max_torque', 'hs_max_velocity', 'hs_max_velocity_m2_adding',
                'hf_max_torque', 'hf_max_velocity', 'hs_inertia', 'hf_inertia'):
        r = table[key]
        seed = '-' if math.isnan(r['seed']) else f"{r['seed']:.4g}"
        err = '-' if math.isnan(r['error_pct']) else f"{r['error_pct']:+.2f} %"
        lines.append(f"{r['label']:38s} {r['unit']:>7s} {seed:>9s} {r['sim']:>10.5g} {err:>8s}")
    return '\n'.join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(prog='spec_table', description='The seed\'s specification '
                                 'table, measured on the simulated plant.')
    ap.add_argument('--params-file', default=None,
                    help='parameter file (default: the installed config/dsdm_prototype.yaml)')
    a = ap.parse_args(argv)
    from dsdm_driver.params import ParameterError
    try:
        pp, _, sp = load_defaults(a.params_file)
    except ParameterError as e:
        print(f'spec_table: error: {e}', file=sys.stderr)
        return 2
    print(format_table(measure_spec_table(pp, sp)))
    return 0


if __name__ == '__main__':
    sys.exit(main())
