"""Benchmark of the sim (not a test): the plant's cost per control period in-process, and the
lockstep rate of the sim node + the test responder against a bare rclpy ping-pong measured in the
same run (the goal: the pair reaches >= 70 % of the ping-pong's round-trip rate).

    python -m bench.sim_bench [--steps N] [--pingpong-count N] [--rounds N] [--skip-lockstep]
    (from test/)

Needs the workspace environment (`make bench` sets it, with ROS_AUTOMATIC_DISCOVERY_RANGE=
LOCALHOST and its own ROS_DOMAIN_ID). Absolute timings are noisy on these VMs: read the ratios.
`run_sim_bench()` returns the figures as a dict.
"""
from __future__ import annotations

import argparse
import os
import re
import signal
import subprocess
import sys
import time

from dsdm_sim_node import environments as envs
from dsdm_sim_node.plant import Plant
from dsdm_sim_node.sim_params import load_defaults
from tools import processes as P

from .pingpong import format_result, run_pingpong


def _plant_cost(make, inputs, periods=3000, repeats=5):
    """Median over `repeats` of the mean wall time [s] of one plant.step (one 1 ms period)."""
    costs = []
    for _ in range(repeats):
        p = make()
        for _ in range(50):
            p.step(*inputs(p))
        t0 = time.perf_counter()
        for _ in range(periods):
            p.step(*inputs(p))
        costs.append((time.perf_counter() - t0) / periods)
    costs.sort()
    return costs[len(costs) // 2]


def plant_costs(pp, sp) -> dict:
    """{case: seconds per 1 ms period} for the plant in-process."""
    R, n = sp.rate, sp.substeps
    return {
        'HS free (brake open)': _plant_cost(lambda: Plant(pp, R, n, w_o=0.5, w1=5.0),
                                            lambda p: (0.01, 0.002, False, True)),
        'HF free (brake locked)': _plant_cost(lambda: Plant(pp, R, n, brake_engaged=True),
                                              lambda p: (0.0, 0.002, True, True)),
        'HS pushing a fixed obstacle': _plant_cost(
            lambda: Plant(pp, R, n, envs.FixedObstacle(1e-4)),
            lambda p: (0.02, 0.0, False, True)),
        'HF pushing a fixed obstacle': _plant_cost(
            lambda: Plant(pp, R, n, envs.FixedObstacle(1e-4), brake_engaged=True),
            lambda p: (0.0, 0.02, True, True)),
        'HF carrying a heavy object': _plant_cost(
            lambda: Plant(pp, R, n, envs.HeavyObject(1e-4, 0.5, 4.0, 3.0), brake_engaged=True),
            lambda p: (0.0, 0.02, True, True), periods=1000),
        'HS in a compliant object': _plant_cost(
            lambda: Plant(pp, R, n, envs.CompliantObject(1e-4, 10.0, 0.05)),
            lambda p: (0.02, 0.0, False, True), periods=1000),
        'general path, HS free (fast path off)': _plant_cost(
            lambda: _slow(Plant(pp, R, n, w_o=0.5, w1=5.0)),
            lambda p: (0.01, 0.002, False, True), periods=1000),
    }


def _slow(p):
    p.fast = False
    return p


def lockstep_rate(steps: int, ns: str, timeout: float = 300.0) -> dict:
    """Run the sim node (lockstep, --max-steps) against the test responder; the sim's own
    count of steps per wall second (from its first answered sample to its last)."""
    exe = P.executable('dsdm_sim_node', 'node')
    sim = subprocess.Popen([exe, '--max-steps', str(steps), '--ros-args', '-r', f'__ns:={ns}'],
                           stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                           stdin=subprocess.DEVNULL, text=True)
    resp = subprocess.Popen(P.python_module('tools.responder', '--ns', ns, '--tau1', '0.005'),
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            stdin=subprocess.DEVNULL, env=P.env())
    try:
        try:
            out, _ = sim.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            sim.kill()
            out, _ = sim.communicate()
            raise RuntimeError(f'sim node did not finish {steps} steps in {timeout} s '
                               f'(responder rc {resp.poll()}):\n{out}') from None
    finally:
        if sim.poll() is None:
            sim.kill()
            sim.wait()
        P.reap(resp, first=signal.SIGTERM)
    m = re.search(r'\[sim\] steps=(\d+) wall=([0-9.]+) rate=([0-9.]+)', out)
    if sim.returncode != 0 or not m:
        raise RuntimeError(f'sim node failed (rc {sim.returncode}):\n{out}')
    return {'steps': int(m.group(1)), 'wall': float(m.group(2)), 'rate': float(m.group(3))}


def _median(xs):
    xs = sorted(xs)
    return xs[len(xs) // 2]


def run_sim_bench(steps: int = 10000, pingpong_count: int = 5000, rounds: int = 3,
                  skip_lockstep: bool = False, out=print) -> dict:
    """Plant costs, then `rounds` interleaved rounds of (ping-pong executor, ping-pong waitset,
    lockstep sim + responder); rates are the medians over the rounds, ratios of the medians."""
    pp, _, sp = load_defaults()
    res = {'plant': plant_costs(pp, sp)}
    out(f'plant.step, one {1e3 / sp.rate:g} ms period with {sp.substeps} sub-steps '
        f'(in-process, median of 5):')
    for k, v in res['plant'].items():
        out(f'  {k:40s} {v * 1e6:7.1f} us')
    if skip_lockstep:
        return res
    ns = f'/simbench_{os.getpid()}'
    pps = {'executor': [], 'waitset': []}
    lss = []
    for r in range(rounds):
        for mode in pps:
            pps[mode].append(run_pingpong(mode, pingpong_count, ns=f'{ns}_pp_{mode}_{r}'))
            out('  round %d %s' % (r + 1, format_result(pps[mode][-1])))
        lss.append(lockstep_rate(steps, f'{ns}_ls_{r}'))
        out(f"  round {r + 1} lockstep sim + responder: {lss[-1]['rate']:7.0f} steps/s "
            f"({lss[-1]['steps']} steps in {lss[-1]['wall']:.2f} s)")
    ls_rate = _median([x['rate'] for x in lss])
    res.update(pingpong=pps, lockstep=lss, lockstep_rate=ls_rate)
    out(f'medians over {rounds} rounds:')
    for mode, rs in pps.items():
        rate = _median([x['rate'] for x in rs])
        res[f'pingpong_{mode}_rate'] = rate
        out(f"  ping-pong {mode:8s} {rate:7.0f} round trips/s   p50 "
            f"{_median([x['p50'] for x in rs]) * 1e6:5.0f} us   p99 "
            f"{_median([x['p99'] for x in rs]) * 1e6:5.0f} us")
    out(f'  lockstep sim + responder {ls_rate:7.0f} steps/s')
    for mode in pps:
        ratio = ls_rate / res[f'pingpong_{mode}_rate']
        res[f'ratio_{mode}'] = ratio
        out(f'  lockstep / ping-pong {mode:8s} = {100 * ratio:5.1f} %'
            + ('   (goal >= 70 %)' if mode == 'executor' else '   (same receive path)'))
    return res


def main(argv=None):
    ap = argparse.ArgumentParser(prog='python -m bench.sim_bench',
                                 description=__doc__.split('\n\n')[0])
    ap.add_argument('--steps', type=int, default=10000, help='lockstep periods (default 10000)')
    ap.add_argument('--pingpong-count', type=int, default=5000)
    ap.add_argument('--rounds', type=int, default=3, help='interleaved rounds (default 3)')
    ap.add_argument('--skip-lockstep', action='store_true', help='only the in-process figures')
    a = ap.parse_args(argv)
    try:
        run_sim_bench(a.steps, a.pingpong_count, a.rounds, a.skip_lockstep,
                      out=lambda s: print(s, flush=True))
    except RuntimeError as e:
        print(f'sim_bench: error: {e}', file=sys.stderr)
        return 1
    return 0


if __name__ == '__main__':
    sys.exit(main())
