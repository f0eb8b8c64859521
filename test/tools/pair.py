"""A sim process and a driver process in one namespace, with the probe: the harness of the
integration tests over DDS (test_driver_node.py, test_faults_dds.py).

Lockstep pairs are deterministic: every command is published ahead of the sim clock, stamped
with the instant it takes effect; the probe and the driver (autostart off) first find each
other, the schedule's first commands go out, the probe configures and activates the driver
through its lifecycle services, and only then does the sim start (it waits for its
subscribers). Experiments begin at T0 = 1 s of sim time, at rest in HIGH_SPEED.
"""
from __future__ import annotations


import pytest
from diagnostic_msgs.msg import DiagnosticArray
from sensor_msgs.msg import JointState

from dsdm_driver.constants import (PHASE_DISABLED, PHASE_ENGAGING, PHASE_FAULT,
                                   PHASE_HIGH_FORCE as PHASE_HF,
                                   PHASE_HIGH_SPEED as PHASE_HS, PHASE_RELEASING,
                                   PHASE_SYNCHRONIZING as PHASE_SYNC)
from dsdm_driver.cdr import EFFORT
from dsdm_driver.qos import HW_QOS, STATE_QOS, reliable
from dsdm_msgs.msg import ActuatorEffort, ActuatorFeedback, SimTruth, State
from dsdm_sim_node.sim_params import load_defaults

from .probe import Probe, stamp_of_raw
from .processes import executable
from .schedules import HF, HS, NAN
from .waiting import wait_for

PP, DP, SP = load_defaults()
T0 = 1.0                      # [s sim] experiments start here (the driver is idle before)

__all__ = ['Pair', 'pair_topics', 'stamp', 'constant', 'report', 'PP', 'DP', 'SP', 'T0', 'HS',
           'HF', 'NAN', 'PHASE_DISABLED', 'PHASE_HS', 'PHASE_HF', 'PHASE_SYNC',
           'PHASE_ENGAGING', 'PHASE_RELEASING', 'PHASE_FAULT']


def _effort_sequence(raw: bytes) -> int:
    return EFFORT.unpack(raw)[1][0]


def stamp(m) -> float:
    """header.stamp of a message [s]."""
    return m.header.stamp.sec + m.header.stamp.nanosec * 1e-9


def pair_topics():
    """name -> (type, topic, QoS) of what a probe may record in a driver+sim namespace."""
    deep = reliable(1000)
    return {'state': (State, 'dsdm/state', STATE_QOS),
            'effort': (ActuatorEffort, 'dsdm/hw/effort', HW_QOS),
            'truth': (SimTruth, 'dsdm/sim/truth', deep),
            'feedback': (ActuatorFeedback, 'dsdm/hw/feedback', HW_QOS),
            'diagnostics': (DiagnosticArray, '/diagnostics', deep),
            'joint_states': (JointState, 'joint_states', deep)}


class Pair:
    """A sim process and a driver process in one namespace, plus the probe."""

    def __init__(self, procs, namespace, scenario='', duration=2.0, pacing='lockstep',
                 driver_params=(), sim_params=(), topics=('state', 'effort', 'truth')):
        self.procs = procs
        self.ns = namespace
        all_topics = pair_topics()
        self.probe = Probe(namespace, {k: all_topics[k] for k in topics},
                           clock_topic='state' if 'state' in topics else topics[0])
        self.lockstep = pacing == 'lockstep'
        self.sim_args = [executable('dsdm_sim_node', 'node')]
        if self.lockstep:
            self.sim_args += ['--duration', f'{duration:.3f}']
            # started after the probe (see start()): sample 0 once it listens to the sim
            waits = {'truth': 'dsdm/sim/truth=1', 'feedback': 'dsdm/hw/feedback=2'}
            for n in topics:
                if n in waits:
                    self.sim_args += ['--wait-for', waits[n]]
        self.sim_args += ['--ros-args', '-r', f'__ns:={namespace}',
                          '-p', f'sim.pacing:={"lockstep" if self.lockstep else "realtime"}']
        if scenario:
            self.sim_args += ['-p', f'sim.scenario:={scenario}']
        for kv in sim_params:
            self.sim_args += ['-p', kv]
        self.driver_args = [executable('dsdm_driver', 'node'), '--ros-args',
                            '-r', f'__ns:={namespace}',
                            '-p', f'driver.pacing:={"feedback" if self.lockstep else "realtime"}',
                            '-p', f'driver.autostart:={"false" if self.lockstep else "true"}']
        if self.lockstep:
            # the sim exits after --duration: no wall-clock feedback fault while we read
            self.driver_args += ['-p', 'use_sim_time:=true',
                                 '-p', 'driver.feedback_wall_timeout:=30.0']
        for kv in driver_params:
            self.driver_args += ['-p', kv]
        self.sim = self.driver = None

    def start(self, schedule=None, timeout=60.0):
        """Realtime: sim and driver (autostart) at once. Lockstep: the driver first; once the
        probe and the driver have found each other, the schedule is published and the driver
        configured and activated; only then does the sim start. (The driver answers the
        feedback from configure on, so a sim started earlier would run, inactive driver and
        all, while the activation is still on its way: under load, past T0.)"""
        pr = self.probe
        if not self.lockstep:
            self.sim = self.procs.start(self.sim_args, name='sim')
        self.driver = self.procs.start(self.driver_args, name='driver')
        sim_topics = [n for n in pr.subs if n in ('truth', 'feedback')]
        wait_for(lambda: (pr.cmd_pub.get_subscription_count() > 0 and
                          (pr.clock_topic in sim_topics or
                           pr.subs[pr.clock_topic].get_publisher_count() > 0)) or self._died(),
                 timeout, what='the probe and the driver to discover each other')
        assert not self._died(), self.logs()
        if schedule:
            pr.handshake(f'{self.ns}/dsdm_driver')   # no command of the burst may be lost
            pr.play(schedule)
        if self.lockstep:
            from lifecycle_msgs.msg import Transition
            for tid in (Transition.TRANSITION_CONFIGURE, Transition.TRANSITION_ACTIVATE):
                assert self.change_state(tid), self.logs()
            self.sim = self.procs.start(self.sim_args, name='sim')
        wait_for(lambda: all(pr.subs[n].get_publisher_count() > 0 for n in sim_topics) or
                 self._died(), timeout, what='the probe to discover the sim')
        assert not self._died(), self.logs()
        if not self.lockstep:
            # the probe seeing the sim's writers is half of the match: the sim's writers must
            # see the probe's readers too, or nothing is sent to them (a discovery message
            # lost under load is repaired only at the next heartbeat, ~3 s: a realtime test
            # then finds no feedback recorded). Data arriving is the whole match.
            wait_for(lambda: all(pr.count(n) > 0 for n in sim_topics) or self._died(),
                     timeout, what="the sim's first samples at the probe")
            assert not self._died(), self.logs()
        return self

    def assert_schedule_applied(self, schedule, states) -> None:
        """Each segment of `schedule` (within the limits) is in force in the State stamped at
        its start, with the driver active: no command was lost or applied late."""
        by_stamp = {round(stamp(s), 6): s for s in states}
        checked = 0
        for t, torque, mode, _ in schedule:
            s = by_stamp.get(round(t, 6))
            if s is None:
                assert t > stamp(states[-1]), f'no State stamped {t} s'
                continue                               # after the end of the run
            checked += 1
            assert s.phase != PHASE_DISABLED, f'the driver is not active at t = {t} s: {s}'
            assert (s.mode_commanded, s.torque_commanded) == (mode, pytest.approx(torque)), (
                f'the command for t = {t} s ({torque} N*m, mode {mode}) is not in force at t: '
                f'mode {s.mode_commanded}, {s.torque_commanded} N*m')
        assert checked, 'no segment start within the run'

    def change_state(self, transition_id) -> bool:
        return self.probe.change_state(f'{self.ns}/dsdm_driver', transition_id)

    def _died(self):
        # a lockstep sim exits by itself after --duration
        return any(p is not None and p.poll() is not None and (p is self.driver or
                                                               not self.lockstep)
                   for p in (self.sim, self.driver))

    def wait_sim_done(self, timeout=120.0):
        """Lockstep: the sim exits after --duration (having flushed its feedback and truth to
        every reader); then the driver is stopped (it flushes its efforts and states to every
        reader: what answered the last samples is in the probe's queues), and the probe takes
        what is queued. Nothing is left in flight, with no fixed wait."""
        self.sim.wait(timeout)
        assert self.sim.returncode == 0, self.logs()
        assert self.procs.stop(self.driver) == 0, self.logs()
        self.probe.sync()
        # what the driver publishes as it shuts down (deactivated: a State, and fail-safe
        # efforts) answers no new sample: it repeats the last State's stamp and the last
        # effort's feedback_sequence. The run's messages are one per sample.
        for name, key in (('state', stamp_of_raw), ('effort', _effort_sequence)):
            raw = self.probe.raw.get(name, [])
            while len(raw) >= 2 and key(raw[-1][1]) == key(raw[-2][1]):
                raw.pop()

    def logs(self):
        out = []
        for p in (self.sim, self.driver):
            if p is not None:
                out.append(self.procs.log(p)[-3000:])
        return '\n----\n'.join(out)

    def close(self):
        if self.probe is None:
            return
        try:
            if self.driver is not None and self.driver.poll() is None:
                self.procs.stop(self.driver)
        finally:
            self.probe.close()
            self.probe = None


def constant(torque, mode=HS, t_start=T0, t_end=None, impulse=NAN):
    seg = [(t_start, torque, mode, impulse)]
    if t_end is not None:
        seg.append((t_end, torque, mode, impulse))
    return seg


def report(record_property, **figures):
    """Figures printed (pytest -s) and attached to the test report."""
    for k, v in figures.items():
        record_property(k, v)
    print('  ' + ', '.join(f'{k}={v:.4g}' if isinstance(v, float) else f'{k}={v}'
                           for k, v in figures.items()))


# ------------------------------------------------------------------------------------------------
