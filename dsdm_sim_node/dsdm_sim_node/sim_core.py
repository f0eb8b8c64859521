"""The simulated drive without ROS: plant + sensors + the drive's own defences (pure Python).

`SimCore` is what `sim_node` runs once per period, and what tests and benchmarks run in-process:
  - `feedback()` / `truth()`: the ActuatorFeedback and SimTruth of the current sample `seq`, as
    CDR bytes (dsdm_driver/cdr.py, the one codec), taken once per sample;
  - `step(effort)`: apply an effort (feedback_sequence, m1_torque, m2_torque, brake_requested,
    torque_enabled: the fields of ActuatorEffort, EFFORT_FIELDS) or None
    (no answer this period) and integrate one period. Like a real drive it has an effort watchdog,
    armed by the first effort that enables the torque (not at power-up: a driver may take a while
    to be heard) and disarmed by one that disables it: while armed, no effort for
    `effort_timeout` [s of sim time] -> zero torque, brake engaged (power-off), drive disabled,
    until the next effort. Non-finite torques are applied as zero and counted (`bad_efforts`);
    the plant saturates torques to the motor envelope and counts it. The feedback reports the
    sequence of the last effort applied (`effort_sequence`, -1 before the first one).
Injected faults (faults.py; sim.fault_* and the scenario's faults: list) are applied here: the
brake and torque faults through the plant, the encoder faults through the sensors, and the
sample-stream faults as `silent` (this sample is not published: nobody answers it, call
step(None)), sequence jumps and the restart of the drive. `fault_events` lists (t, text).
"""
from __future__ import annotations

import math

from dsdm_driver.cdr import CLOCK, EFFORT, FEEDBACK, TRUTH

from . import faults as flt
from .plant import Plant
from .scenario import Scenario
from .sensors import Sensors

_isfinite = math.isfinite
_NAN = math.nan

# The values this module packs and unpacks, in the messages' field order (checked at import
# against the generated types: a changed .msg must be changed here too).
FEEDBACK_FIELDS = ('sequence', 'm1_position', 'm1_velocity', 'm2_position', 'm2_velocity',
                   'brake_engaged', 'brake_sensed', 'drive_enabled', 'effort_sequence',
                   'm1_current', 'm2_current')
EFFORT_FIELDS = ('feedback_sequence', 'm1_torque', 'm2_torque', 'brake_requested',
                 'torque_enabled')
TRUTH_FIELDS = (
    'feedback_sequence', 'output_position', 'output_velocity', 'm1_velocity', 'm2_velocity',
    'm1_torque_applied', 'm2_torque_applied', 'brake_requested', 'brake_engaged',
    'brake_slipping', 'contact', 'contact_torque', 'object_position', 'object_velocity',
    'last_contact_time', 'last_brake_lock_time', 'last_brake_release_time', 'watchdog_tripped',
    'watchdog_trips', 'bad_efforts', 'saturated_efforts', 'late_efforts', 'kinetic_energy')
for _codec, _fields in ((FEEDBACK, FEEDBACK_FIELDS), (EFFORT, EFFORT_FIELDS),
                        (TRUTH, TRUTH_FIELDS)):
    if _codec.fields != _fields:
        raise ImportError(f'{_codec.type_name} has the fields {_codec.fields}; sim_core.py '
                          f'expects {_fields}')


class SimCore:
    def __init__(self, plant_params, sim_params, scenario: Scenario | None = None, log=None):
        self.pp = plant_params
        self.sp = sim_params
        self.scenario = scenario or Scenario()
        self.plant = Plant(plant_params, sim_params.rate, sim_params.substeps,
                           self.scenario.build_environment(), **self.scenario.plant_kwargs())
        self.sensors = Sensors(plant_params, sim_params)
        self.period = self.plant.period
        self.effort_timeout = float(sim_params.effort_timeout)
        self.log = log or (lambda level, text: None)
        self.seq = 0
        self.stamp_offset_ns = 0       # realtime: sample stamps on the node's clock
        # the effort in force; before the first one: no torque, brake as the scenario starts
        self._effort = (0.0, 0.0, self.plant.brake_request, True)
        self._effort_t = 0.0
        self.efforts = 0
        self.effort_sequence = -1      # feedback_sequence of the last effort applied
        self.watchdog_armed = False    # by an effort that enables the torque
        self.watchdog_tripped = False
        self.watchdog_trips = 0
        self.bad_efforts = 0
        self.late_efforts = 0
        self._sample = None
        self._sample_seq = -1
        # injected faults
        self.faults = tuple(sorted(flt.from_params(sim_params) + tuple(self.scenario.faults),
                                   key=lambda f: f.time))
        self._fired = [False] * len(self.faults)
        self._brake_fault = (False, 0.0, None)
        self.torque_lost = [False, False]
        self.silent_left = 0           # samples (from the current one) that are not published
        self.rebooting = False         # restart fault: the drive is down
        self.restarts = 0
        self.dropped_samples = 0
        self.fault_events = []         # (t, text)
        self._faults_at(self.plant.t)

    # ---- samples -----------------------------------------------------------------------------
    def _stamp_ns(self) -> int:
        return self.stamp_offset_ns + int(round(self.plant.t * 1e9))

    def sample(self):
        """(m1_pos, m1_vel, m2_pos, m2_vel, brake_engaged) of the current sample, taken once."""
        if self._sample_seq != self.seq:
            self._sample = self.sensors.sample_plant(self.plant)
            self._sample_seq = self.seq
        return self._sample

    @property
    def drive_enabled(self) -> bool:
        return self._effort[3] and not self.watchdog_tripped and not self.rebooting

    @property
    def silent(self) -> bool:
        """The current sample is not published (dropout, restart): nobody answers it."""
        return self.silent_left > 0

    # ---- injected faults ---------------------------------------------------------------------
    def _faults_at(self, t: float) -> None:
        """Apply the faults for the sample at t and the period that starts there."""
        if not self.faults:
            return
        blocked, extra, hold = False, 0.0, None
        lost = [False, False]
        offset = [0, 0]
        freeze = [False, False]
        for i, f in enumerate(self.faults):
            if not f.started(t):
                continue
            if not self._fired[i]:
                self._fired[i] = True
                self._onset(f, t)
            act = f.active(t)
            if f.type == 'brake_no_engage' and act:
                blocked = True
            elif f.type == 'brake_late' and act:
                extra += f.delay
            elif f.type == 'brake_slip' and act:
                hold = f.holding_torque if hold is None else min(hold, f.holding_torque)
            elif f.type == 'torque_loss' and act:
                lost[f.motor_index] = True
            elif f.type == 'encoder_jump' and act:
                offset[f.motor_index] += f.ticks
            elif f.type == 'encoder_frozen' and act:
                freeze[f.motor_index] = True
        if (blocked, extra, hold) != self._brake_fault:
            self._brake_fault = (blocked, extra, hold)
            self.plant.set_brake_fault(blocked, extra, hold)
        self.torque_lost = lost
        self.sensors.offset_ticks = offset
        self.sensors.freeze = freeze

    def _onset(self, f, t: float) -> None:
        self.fault_events.append((t, f.describe()))
        self.log('warn', f'injected fault at t={t:.3f} s: {f.describe()}')
        if f.type == 'feedback_dropout':
            self.silent_left = max(self.silent_left, f.periods)
            self.dropped_samples += f.periods
        elif f.type == 'sequence_gap':
            self.seq += f.periods
        elif f.type == 'restart':
            # the drive goes down: zero torque, power-off brake, no feedback for `periods`
            self.silent_left = max(self.silent_left, f.periods)
            self.rebooting = True
            self._effort = (0.0, 0.0, True, False)

    def _reboot_done(self) -> None:
        """The drive is back: its sequence starts from 0, its sensors from scratch, and it
        stays disabled (zero torque, brake engaged) until it receives an effort."""
        self.rebooting = False
        self.restarts += 1
        self.seq = 0
        self._sample_seq = -1
        offset, freeze = self.sensors.offset_ticks, self.sensors.freeze
        self.sensors = Sensors(self.pp, self.sp)
        self.sensors.offset_ticks, self.sensors.freeze = offset, freeze
        self._effort = (0.0, 0.0, True, False)
        self._effort_t = self.plant.t
        self.effort_sequence = -1
        self.watchdog_armed = False
        self.watchdog_tripped = False
        self.fault_events.append((self.plant.t, 'restart done: sequence from 0, drive disabled'))
        self.log('warn', f'drive restarted at t={self.plant.t:.3f} s: sequence from 0, drive '
                         'disabled until an effort arrives')

    def feedback(self) -> bytes:
        a1, v1, a2, v2, brake = self.sample()
        return FEEDBACK.pack(self._stamp_ns(), (self.seq, a1, v1, a2, v2, brake,
                                                self.sensors.brake_sensed, self.drive_enabled,
                                                self.effort_sequence, _NAN, _NAN))

    def clock(self) -> bytes:
        return CLOCK.pack(self._stamp_ns(), ())

    def truth_values(self):
        p = self.plant
        obj_q, obj_v = p.env.object_state()
        # the event instants on the stamps' clock (realtime: the node's clock; lockstep: sim
        # time, offset 0), so a bag's stamps and events compare
        off = self.stamp_offset_ns * 1e-9
        return (self.seq, p.q_o, p.w_o, p.w1, p.w2, p.tau1_applied, p.tau2_applied,
                p.brake_request, p.brake_engaged, p.brake_slipping, p.env.contact,
                p.contact_torque, obj_q, obj_v, p.last_contact_time + off,
                p.last_brake_lock_time + off, p.last_brake_release_time + off,
                self.watchdog_tripped, self.watchdog_trips,
                self.bad_efforts, p.saturated_inputs, self.late_efforts, p.kinetic_energy())

    def truth(self) -> bytes:
        return TRUTH.pack(self._stamp_ns(), self.truth_values())

    # ---- one period --------------------------------------------------------------------------
    def step(self, effort=None) -> None:
        p = self.plant
        t = p.t
        if self.rebooting:
            effort = None                  # the drive is down: nothing reaches it
        if effort is not None:
            seq, t1, t2, brake, enable = effort
            if not (_isfinite(t1) and _isfinite(t2)):
                self.bad_efforts += 1
                t1 = t1 if _isfinite(t1) else 0.0
                t2 = t2 if _isfinite(t2) else 0.0
            self._effort = (t1, t2, bool(brake), bool(enable))
            self._effort_t = t
            self.efforts += 1
            self.effort_sequence = seq
            self.watchdog_armed = bool(enable)
            if self.watchdog_tripped:
                self.watchdog_tripped = False
                self.log('info', f'effort stream back at t={t:.3f} s: drive enabled again')
        elif self.watchdog_armed and not self.watchdog_tripped and \
                t - self._effort_t >= self.effort_timeout - 1e-12:
            self.watchdog_tripped = True
            self.watchdog_armed = False
            self.watchdog_trips += 1
            self.log('warn', f'effort watchdog: no effort for {self.effort_timeout * 1e3:.1f} ms '
                             f'at t={t:.3f} s: zero torque, brake engaged')
        if self.watchdog_tripped or self.rebooting:
            p.step(0.0, 0.0, True, False)
        else:
            t1, t2, brake, enable = self._effort
            if self.torque_lost[0]:
                t1 = 0.0                   # injected torque loss: the power stage gives nothing
            if self.torque_lost[1]:
                t2 = 0.0
            p.step(t1, t2, brake, enable)
        self.seq += 1
        if self.silent_left:
            self.silent_left -= 1
            if not self.silent_left and self.rebooting:
                self._reboot_done()
        self._faults_at(p.t)
