"""Many actuators (issue 7), integration tier: 4 namespaced driver + sim pairs at once (lockstep),
commands to one never move another, and one recorder of all of them loses nothing.

Start-up is ordered like the experiment runner's, so that the recording is complete from the
first sample: the recorder subscribes to the 5 topics of every pair, each sim waits (--wait-for)
until its driver and the recorder listen, and only then starts its lockstep. Only j0 is commanded
(by this process, its whole schedule stamped in sim time and published before the sims start;
only j0's sim publishes /clock). At the end every
publisher's own count (the sims' sent_feedback / sent_truth, the drivers' sent_effort /
sent_state, this process's commands) is compared with what the bag holds.
"""
from __future__ import annotations

import math
import re

import pytest
from rclpy.duration import Duration

from conftest import executable, wait_for

rclpy = pytest.importorskip('rclpy')

pytestmark = pytest.mark.integration

N_PAIRS = 4
DURATION = 0.6          # [s sim] per pair
TOPICS = ('dsdm/command', 'dsdm/state', 'dsdm/hw/feedback', 'dsdm/hw/effort', 'dsdm/sim/truth')
# subscribers each sim waits for: its driver and the recorder (j0's truth: also this process;
# the recorder subscribes to a topic once it has a publisher: only j0 has a commander)
WAIT_FOR = ('dsdm/hw/feedback=2', 'dsdm/hw/effort=2', 'dsdm/state=1')


def _counts(log: str, prefix: str) -> dict:
    m = re.findall(rf'\[{prefix}\] (.*)', log)
    assert m, log[-2000:]
    return {k: float(v) for k, v in re.findall(r'(\w+)=([0-9.]+)', m[-1])}


def test_four_pairs_isolated_and_one_recorder_loses_nothing(procs, namespace, tmp_path, ros):
    from dsdm_driver.bag.reader import open_bag
    from tools.probe import Probe
    from dsdm_driver.qos import HW_QOS
    from dsdm_msgs.msg import SimTruth
    from rclpy.serialization import deserialize_message
    nss = [f'{namespace}/j{i}' for i in range(N_PAIRS)]
    bag = tmp_path / 'multi'
    rec = procs.start([executable('dsdm_driver', 'record'), '-o', str(bag),
                       '--discovery-period', '0.1',
                       *[f'{ns}/{t}' for ns in nss for t in TOPICS]], name='record')
    probe = Probe(nss[0], {'truth': (SimTruth, 'dsdm/sim/truth', HW_QOS)}, clock_topic='truth')
    sims, drivers = [], []
    try:
        for i, ns in enumerate(nss):
            drivers.append(procs.start(
                [executable('dsdm_driver', 'node'), '--ros-args', '-r', f'__ns:={ns}',
                 '-p', 'driver.pacing:=feedback', '-p', 'use_sim_time:=true',
                 '-p', 'driver.feedback_wall_timeout:=60.0'], name=f'driver{i}'))
        # j0 only: accelerate in HS from 0.1 s, then coast. The whole stamped schedule (4 ms
        # grid, 151 commands) is published before any sim starts, once j0's driver and the
        # recorder listen (volatile: nothing published before is kept): the driver queues them
        # and applies each at its stamp, however fast the lockstep then runs
        wait_for(lambda: probe.cmd_pub.get_subscription_count() >= 2, 60,
                 what="j0's driver and the recorder on dsdm/command")
        probe.handshake(f'{nss[0]}/dsdm_driver')
        probe.play([(0.1, 0.004, 1, math.nan), (0.4, 0.0, 1, math.nan),
                    (DURATION, 0.0, 1, math.nan)], lead=10.0, resend=0.004)
        wait_for(lambda: len(probe.sent) >= int(round((DURATION - 0.1) / 0.004)), 30,
                 what='the schedule published')
        for i, ns in enumerate(nss):
            args = [executable('dsdm_sim_node', 'node'), '--duration', f'{DURATION}']
            for w in WAIT_FOR + (f'dsdm/sim/truth={2 if i == 0 else 1}',
                                 f'dsdm/command={2 if i == 0 else 1}'):
                args += ['--wait-for', w]
            args += ['--ros-args', '-r', f'__ns:={ns}', '-p', 'sim.pacing:=lockstep',
                     '-p', f'sim.publish_clock:={"true" if i == 0 else "false"}']
            sims.append(procs.start(args, name=f'sim{i}'))
        for s in sims:
            assert procs.wait(s, 180) == 0, procs.log(s)[-3000:]
        # nothing left in flight to the recorder: the sims flushed at exit, the commands are
        # acknowledged, and each driver flushes its efforts and states when it stops
        probe.stop_playing()
        sent_cmd = len(probe.sent)
        assert probe.cmd_pub.wait_for_all_acked(Duration(seconds=10))
        for d in drivers:
            assert procs.stop(d) == 0, procs.log(d)[-2000:]
        assert procs.stop(rec) == 0, procs.log(rec)[-2000:]
    finally:
        probe.close()
    log = procs.log(rec)
    b = open_bag(str(bag))
    got = b.read_all()
    assert 'were lost' not in log and 'LOST' not in log, log[-2000:]
    assert b.problems == []
    table = []
    for i, ns in enumerate(nss):
        sc = _counts(procs.log(sims[i]), 'sim')
        dc = _counts(procs.log(drivers[i]), 'driver')
        want = {f'{ns}/dsdm/hw/feedback': int(sc['sent_feedback']),
                f'{ns}/dsdm/sim/truth': int(sc['sent_truth']),
                f'{ns}/dsdm/hw/effort': int(dc['sent_effort']),
                f'{ns}/dsdm/state': int(dc['sent_state']),
                f'{ns}/dsdm/command': sent_cmd if i == 0 else 0}
        have = {k: len(got.get(k, [])) for k in want}
        table.append((ns.rsplit('/', 1)[1], want, have))
        assert have == want, (ns, want, have)
        assert int(sc['steps']) == int(round(DURATION * 1000))
        assert want[f'{ns}/dsdm/sim/truth'] == int(sc['steps']) + 1
    for name, want, have in table:
        print(f'  {name}: ' + ', '.join(f'{k.split("/dsdm/")[1]} {have[k]}/{want[k]}'
                                        for k in want))
    print(f'  total recorded {sum(sum(h.values()) for _, _, h in table)} = sent '
          f'{sum(sum(w.values()) for _, w, _ in table)}')
    # commands to j0 moved j0 only: the others stay exactly at rest
    for i, ns in enumerate(nss):
        truth = [deserialize_message(m.data, SimTruth) for m in got[f'{ns}/dsdm/sim/truth']]
        moved = max(abs(t.output_velocity) for t in truth)
        if i == 0:
            assert moved > 1.0 and truth[-1].output_position > 0.1, moved
        else:
            assert moved == 0.0 and all(t.output_position == 0.0 for t in truth), (ns, moved)
            assert all(abs(t.m1_torque_applied) < 1e-12 and abs(t.m2_torque_applied) < 1e-12
                       for t in truth)
