"""In-process lockstep of the real sim core and the real shift controller, as the nodes do it.

`run(...)` steps SimCore (plant, sensors, drive defences, injected faults) and ShiftController
one period at a time exactly like sim_node's lockstep loop and driver_node's "feedback" pacing:
a silenced sample (dropout, restart) is not answered and the sim steps without an effort; a
sample the controller rejects out of order is not answered either (the lockstep sim would step
without one after lockstep_timeout); an in-order rejected sample (implausible) is answered with
the held estimate. Deterministic: no threads, no DDS. Returns a Run with one Row per period.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

from dsdm_driver import controller as C
from dsdm_driver.params import load_defaults
from dsdm_sim_node.faults import Fault
from dsdm_sim_node.scenario import Scenario, load_scenario
from dsdm_sim_node.sim_core import SimCore

PP, DP, SP = load_defaults()
NAN = math.nan
HS, HF = 1, 2


@dataclass
class Row:
    t: float                    # sample time [s sim]
    answered: bool              # the driver published an effort for this sample
    phase: int
    fault: str
    reaction: str
    enable: bool
    brake_request: bool
    m1_torque: float
    m2_torque: float
    m1_velocity: float          # driver's estimate (State.m1_velocity)
    output_velocity: float      # driver's estimate
    output_position: float      # driver's estimate
    true_w1: float
    true_wo: float
    true_qo: float
    brake_engaged: bool         # true mechanical state
    brake_slipping: bool
    drive_enabled: bool         # what the drive reports
    tau1_applied: float
    tau2_applied: float
    rejected: int
    held: int
    lost: int
    contact_time: float         # onset of the last contact (NaN before the first)


@dataclass
class Run:
    rows: list
    ctrl: C.ShiftController
    core: SimCore
    transitions: list = field(default_factory=list)   # (t, from, to)

    def first(self, pred, after=-math.inf):
        return next((r for r in self.rows if r.t >= after and pred(r)), None)

    def at(self, t):
        return next(r for r in self.rows if r.t >= t - 1e-9)

    @property
    def first_contact(self) -> float:
        """Onset [s] of the first contact (NaN if none)."""
        return next((r.contact_time for r in self.rows if r.contact_time == r.contact_time),
                    math.nan)


def constant(torque, mode=HS, t0=0.0, impulse=NAN):
    return lambda t: (torque, mode, impulse) if t >= t0 - 1e-12 else None


def random_schedule(seed=7, seconds=3.0, modes=(HS, HF, HS)):
    """Random piecewise-constant commands: torques in +-0.03 N*m, a mode drawn from `modes`,
    segments 5-150 ms long (seeded)."""
    import random
    rng = random.Random(seed)
    segs, t = [], 0.0
    while t < seconds:
        segs.append((t, rng.uniform(-0.03, 0.03), rng.choice(modes)))
        t += rng.uniform(0.005, 0.15)

    def schedule(t):
        cur = segs[0]
        for sg in segs:
            if sg[0] <= t:
                cur = sg
        return cur[1], cur[2], NAN
    return schedule


def scenario_schedule(name):
    sc = load_scenario(name).command

    def schedule(t):
        cmd = [sc['torque'], sc['mode'], sc['expected_impulse']]
        for ch in sc['changes']:
            if ch['time'] <= t + 1e-12:
                cmd = [ch.get('torque', cmd[0]), ch.get('mode', cmd[1]),
                       ch.get('expected_impulse', cmd[2])]
        return tuple(cmd)
    return schedule


def run(scenario='', seconds=0.5, schedule=None, faults=(), sim=None, drv=None,
        clear_at=(), restart_driver=None, enable=lambda t: True) -> Run:
    """scenario: name or Scenario; faults: Fault objects (added to the scenario's);
    sim/drv: parameter overrides; clear_at: times [s] of ~/clear_fault calls;
    restart_driver: (t_kill, t_start, t_enable): the driver process dies at t_kill (no answers),
    a new one starts at t_start (answers, disabled) and is enabled at t_enable."""
    sc = load_scenario(scenario) if isinstance(scenario, str) else scenario
    if faults:
        sc = replace(sc, faults=tuple(sc.faults) + tuple(faults))
    d = DP.replace(pacing='feedback', **sc.command.get('driver', {}))   # lockstep pacing
    if drv:
        d = d.replace(**drv)
    sp = SP.replace(**sim) if sim else SP
    core = SimCore(PP, sp, sc)
    res = Run([], None, core)

    def make_ctrl():
        c = C.ShiftController(PP, d)
        c.on_transition = lambda t, a, b: res.transitions.append((t, a, b))
        return c
    c = make_ctrl()
    res.ctrl = c
    clears = sorted(clear_at)
    alive = True
    for _ in range(int(round(seconds * sp.rate))):
        t = core.plant.t
        if restart_driver is not None:
            t_kill, t_start, t_enable = restart_driver
            if alive and t >= t_kill - 1e-9 and t < t_start - 1e-9:
                alive = False
            elif not alive and t >= t_start - 1e-9:
                alive = True
                c = make_ctrl()
                res.ctrl = c
        en = enable(t) and (restart_driver is None or t >= restart_driver[2] - 1e-9
                            or t < restart_driver[0] - 1e-9)
        if alive and schedule is not None:
            cmd = schedule(t)
            if cmd is not None:
                c.submit_command(t, NAN, *cmd)
        answered = False
        o = c.out
        if core.silent or not alive:
            core.sample()
            effort = None
        else:
            a1, v1, a2, v2, br = core.sample()
            st = c.set_feedback(t, a1, v1, a2, v2, br, core.sensors.brake_sensed,
                                core.drive_enabled, core.seq)
            while clears and clears[0] <= t + 1e-9:
                clears.pop(0)
                c.clear_fault(t)
            if st == C.FEEDBACK_REJECTED and not c.held_sample:
                effort = None
            else:
                o = c.step(t, en)
                effort = (o.sequence, o.m1_torque, o.m2_torque, o.brake_engage, o.enable)
                answered = True
        p = core.plant
        res.rows.append(Row(
            t, answered, o.phase, o.fault, o.fault_reaction, o.enable, o.brake_engage,
            o.m1_torque, o.m2_torque, o.m1_velocity, o.output_velocity, o.output_position,
            p.w1, p.w_o, p.q_o, p.brake_engaged, p.brake_slipping, core.drive_enabled,
            p.tau1_applied, p.tau2_applied, o.rejected_feedback, o.held_samples,
            o.lost_samples, p.last_contact_time))
        core.step(effort)
    return res


__all__ = ['run', 'Run', 'Row', 'Fault', 'Scenario', 'constant', 'scenario_schedule', 'PP',
           'DP', 'SP', 'HS', 'HF', 'NAN']
