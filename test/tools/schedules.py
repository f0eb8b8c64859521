"""Command schedules of the tests: schedule(t) -> (torque, mode, expected_impulse) or None.

`constant` and `scenario_schedule` for the in-process closed loop (tools/closed_loop.py), and
`random_schedule` for fuzz-like runs; `segments` gives the (t, torque, mode, impulse) list the
probe plays over DDS (tools/probe.py)."""
from __future__ import annotations

import math
import random

from dsdm_driver.model import MODE_HIGH_FORCE as HF
from dsdm_driver.model import MODE_HIGH_SPEED as HS
from dsdm_sim_node.scenario import load_scenario

NAN = math.nan

__all__ = ['HS', 'HF', 'NAN', 'constant', 'scenario_schedule', 'random_schedule', 'segments']


def constant(torque, mode=HS, t0=0.0, impulse=NAN, before=None):
    """(torque, mode, impulse) from t0 on; before t0 `before` (None: no command)."""
    return lambda t: (torque, mode, impulse) if t >= t0 - 1e-12 else before


def scenario_schedule(name):
    """The command section of a scenario file (its first command, then its `changes`)."""
    sc = load_scenario(name).command

    def schedule(t):
        cmd = [sc['torque'], sc['mode'], sc['expected_impulse']]
        for ch in sc['changes']:
            if ch['time'] <= t + 1e-12:
                cmd = [ch.get('torque', cmd[0]), ch.get('mode', cmd[1]),
                       ch.get('expected_impulse', cmd[2])]
        return tuple(cmd)
    return schedule


def segments(seed=7, seconds=3.0, modes=(HS, HF, HS), bad=False, impulses=False):
    """Random piecewise-constant commands (seeded): [(t, torque, mode, impulse)], torques in
    +-0.03 N*m, a mode drawn from `modes`, segments 5-150 ms long. `bad` adds rejected (NaN
    torque, unknown mode) and clamped (+-1 N*m) ones, `impulses` expected impulses."""
    rng = random.Random(seed)
    segs, t = [], 0.0
    while t < seconds:
        tau = rng.uniform(-0.03, 0.03)
        mode = rng.choice(modes)
        imp = rng.uniform(-0.02, 0.02) if impulses and rng.random() < 0.5 else NAN
        if bad:
            r = rng.random()
            if r < 0.1:
                tau = NAN
            elif r < 0.2:
                mode = 7
            elif r < 0.3:
                tau = rng.choice((-1.0, 1.0))
        segs.append((t, tau, mode, imp))
        t += rng.uniform(0.005, 0.15)
    return segs


def random_schedule(seed=7, seconds=3.0, modes=(HS, HF, HS), bad=False, impulses=False):
    """segments() as a schedule(t)."""
    segs = segments(seed, seconds, modes, bad, impulses)

    def schedule(t):
        cur = segs[0]
        for sg in segs:
            if sg[0] <= t:
                cur = sg
        return cur[1], cur[2], cur[3]
    return schedule
