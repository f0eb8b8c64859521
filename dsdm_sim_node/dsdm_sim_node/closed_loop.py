"""In-process lockstep of the real sim core and the real shift controller, as the nodes do it.

(The one home of the closed loop: the tests and digests reach it through test/tools/closed_loop.py,
the installed tools such as `validate` import it from here.)

`run(...)` steps SimCore (plant, sensors, drive defences, injected faults) and ShiftController
one period at a time exactly like sim_node's lockstep loop and driver_node's "feedback" pacing:
a silenced sample (dropout, restart) is not answered and the sim steps without an effort; a
sample the controller rejects out of order is not answered either (the lockstep sim would step
without one after lockstep_timeout); an in-order rejected sample (implausible) is answered with
the held estimate. Deterministic: no threads, no DDS. Returns a Run with one Row per period.
This is the one closed loop of the tests, the benchmarks and the trajectory digests.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

from dsdm_driver import controller as C
from dsdm_driver.constants import MODE_HIGH_FORCE as HF
from dsdm_driver.constants import MODE_HIGH_SPEED as HS

from .faults import Fault
from .scenario import Scenario, load_scenario
from .sim_core import SimCore
from .sim_params import load_defaults

NAN = math.nan
PP, DP, SP = load_defaults()       # the installed prototype file: the default parameter sets


@dataclass
class Row:
    t: float                    # sample time [s sim]
    answered: bool              # the driver published an effort for this sample
    phase: int
    fault: str
    reaction: int               # State.REACTION_*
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


def _row(t, answered, ctrl, o, core) -> Row:
    p = core.plant
    n = ctrl.counters
    return Row(t, answered, o.phase, o.fault, o.fault_reaction, o.torque_enabled,
               o.brake_requested, o.m1_torque, o.m2_torque, o.m1_velocity, o.output_velocity,
               o.output_position, p.w1, p.w_o, p.q_o, p.brake_engaged, p.brake_slipping,
               core.drive_enabled, p.tau1_applied, p.tau2_applied, n.rejected_feedback,
               n.held_samples, n.lost_samples, p.last_contact_time)


def _within(window, t) -> bool:
    return window is not None and window[0] - 1e-9 <= t < window[1] - 1e-9


def run(scenario='', seconds=0.5, schedule=None, faults=(), sim=None, drv=None, clear_at=(),
        restart_driver=None, enable=lambda t: True, pacing='feedback', ahead=0.0, mute=None,
        efforts_lost=None, on_cycle=None, on_event=None, rows=True, pp=None, dp=None,
        sp=None, effort_lag=None) -> Run:
    """Run `seconds` of sim time.

    pp, dp, sp: the base PlantParams, DriverParams, SimParams (default: PP, DP, SP, the
    installed prototype file); `drv` and `sim` override fields of dp and sp.

    scenario: name or Scenario; schedule(t) -> (torque, mode, impulse) or None (no command);
    faults: Fault objects (added to the scenario's); sim/drv: parameter overrides (drv on top
    of the scenario's); pacing: the controller's driver.pacing; clear_at: times [s] of
    ~/clear_fault calls; enable(t): ~/enable and the lifecycle.
    restart_driver = (t_kill, t_start, t_enable): the driver process dies at t_kill (no
    answers), a new one starts at t_start (answers, disabled) and is enabled at t_enable.
    mute = (t0, t1): the driver hears no feedback ("feedback" pacing: it does not run, so
    nothing answers; "realtime": its loop runs on without samples).
    efforts_lost = (t0, t1): the driver runs, its efforts do not reach the drive.
    effort_lag(t) -> k (0, 1, 2, ...): the drive applies over the period after the sample at t
    the effort that answered the sample k periods earlier (a realtime drive's effort arriving
    late; 0 = lockstep), and each sample reports that effort's sequence (effort_sequence), as
    the sim node does; None: lockstep, effort_sequence not passed.
    ahead > 0: each command is submitted `ahead` s before it takes effect (stamped, queued).
    on_cycle(t, ctrl, out, core): after every control step; on_event(kind, value): each
    feedback status, clear_fault answer and silent sample, in order; rows=False: no Row list.
    """
    sc = load_scenario(scenario) if isinstance(scenario, str) else scenario
    if faults:
        sc = replace(sc, faults=tuple(sc.faults) + tuple(faults))
    pp = PP if pp is None else pp
    d = (DP if dp is None else dp).replace(pacing=pacing, **sc.command.get('driver', {}))
    if drv:
        d = d.replace(**drv)
    sp = SP if sp is None else sp
    sp = sp.replace(**sim) if sim else sp
    core = SimCore(pp, sp, sc)
    res = Run([], None, core)
    event = on_event or (lambda kind, value: None)

    def make_ctrl():
        c = C.ShiftController(pp, d)
        c.on_transition = lambda t, a, b: res.transitions.append((t, a, b))
        return c
    c = res.ctrl = make_ctrl()
    clears = sorted(clear_at)
    alive = True
    answers = []                 # effort_lag: the newest efforts, newest last
    for _ in range(int(round(seconds * sp.rate))):
        t = core.plant.t
        en = enable(t)
        if restart_driver is not None:
            t_kill, t_start, t_enable = restart_driver
            if alive and t_kill - 1e-9 <= t < t_start - 1e-9:
                alive = False
            elif not alive and t >= t_start - 1e-9:
                alive = True
                c = res.ctrl = make_ctrl()
            en = en and not (t_kill - 1e-9 <= t < t_enable - 1e-9)
        muted = _within(mute, t)
        o = c.out
        effort = None
        answered = False
        if not alive or (muted and pacing == 'feedback'):
            core.sample()
            event('dead', None)
        else:
            if schedule is not None:
                cmd = schedule(t + ahead)
                if cmd is not None:
                    c.submit_command(t, t + ahead if ahead else NAN, *cmd)
            if core.silent or muted:
                core.sample()
                event('silent', None)
                if muted:
                    o = c.step(t, en)
                    answered = True
            else:
                a1, v1, a2, v2, br = core.sample()
                st = c.set_feedback(t, a1, v1, a2, v2, br, core.sensors.brake_sensed,
                                    core.drive_enabled, core.seq,
                                    **({} if effort_lag is None else
                                       {'effort_sequence': core.effort_sequence}))
                event('feedback', (st, c.held_sample))
                while clears and clears[0] <= t + 1e-9:
                    clears.pop(0)
                    event('clear_fault', c.clear_fault(t))
                if st != C.FEEDBACK_REJECTED or c.held_sample:
                    o = c.step(t, en)
                    answered = True
            if answered:
                effort = (o.feedback_sequence, o.m1_torque, o.m2_torque, o.brake_requested,
                          o.torque_enabled)
                if on_cycle is not None:
                    on_cycle(t, c, o, core)
        if rows:
            res.rows.append(_row(t, answered, c, o, core))
        if _within(efforts_lost, t):
            effort = None
        if effort_lag is not None and effort is not None:
            answers.append(effort)
            del answers[:-8]
            effort = answers[max(0, len(answers) - 1 - int(effort_lag(t)))]
        core.step(effort)
    return res


__all__ = ['run', 'Run', 'Row', 'Fault', 'Scenario', 'PP', 'DP', 'SP', 'HS', 'HF', 'NAN']
