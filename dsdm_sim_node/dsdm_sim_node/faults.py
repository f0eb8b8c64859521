"""Injected faults of the simulated drive (pure Python, no rclpy).

A fault has a type, an onset `time` [s sim] (lockstep runs are deterministic, so the onset is
the same control step on every run) and, where it matters, a `duration` [s] (0 = until the end
of the run) and one more argument. One fault comes from the sim.fault_* parameters
(`from_params`), any number from a scenario's `faults:` list (`validate_list`), e.g.

    faults:
      - {type: encoder_jump, time: 0.2, motor: m1, ticks: 500}
      - {type: feedback_dropout, time: 0.4, periods: 3}

Types (what the drive does; FAULTS.md has the driver's detection and reaction):
  brake_no_engage   from `time` for `duration`: an engage request (also the power-off one) does
                    not close the brake; it stays open. When the fault ends with the request
                    still on, the brake engages after its normal delay.
  brake_late        engage requests made from `time` for `duration` close the brake `delay` [s]
                    later than plant.brake_engage_delay.
  brake_slip        from `time` for `duration`: the brake holds only `holding_torque` [N*m at M1]
                    (its slip torque becomes min(plant.brake_slip_torque, holding_torque)): it
                    slips under load.
  encoder_jump      at `time` the count of `motor` (m1 | m2) jumps by `ticks` counts; the offset
                    stays (duration 0: counts lost or gained for good) or is removed again after
                    `duration` (a glitch: 0.001 = one sample). The drive's velocity, a filtered
                    finite difference of the counts, sees the jump too.
  encoder_frozen    from `time` for `duration`: the reading of `motor` (angle and drive velocity)
                    repeats the value it had at `time` (a stalled encoder interface).
  feedback_dropout  at `time`: `periods` samples are not published (the drive keeps applying
                    the effort in force; its watchdog counts sim time).
  sequence_gap      at `time`: the feedback sequence jumps by `periods` (samples keep coming).
  torque_loss       from `time` for `duration`: `motor` gives no torque (power stage failure)
                    while the drive still reports itself enabled.
  restart           at `time` the drive restarts: `periods` samples without feedback, drive off
                    (zero torque, the power-off brake engages), then the sequence starts again
                    from 0 and the drive stays disabled until it receives an effort. The plant
                    (the physics) keeps moving throughout.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from dsdm_driver.params import ParameterError

FAULT_TYPES = ('brake_no_engage', 'brake_late', 'brake_slip', 'encoder_jump', 'encoder_frozen',
               'feedback_dropout', 'sequence_gap', 'torque_loss', 'restart')
MOTORS = ('m1', 'm2')
_EPS = 1e-9

# key -> (kind, low, high, unit, description); which keys a type uses
KEYS = {
    'type': (str, None, None, '-', 'one of ' + ', '.join(FAULT_TYPES)),
    'time': (float, 0.0, 1e6, 's', 'onset, sim time'),
    'duration': (float, 0.0, 1e6, 's', 'how long it lasts (0 = until the end)'),
    'motor': (str, None, None, '-', 'm1 or m2'),
    'ticks': (int, -(1 << 30), 1 << 30, 'counts', 'size of an encoder jump'),
    'periods': (int, 1, 1 << 30, '-', 'missing samples / sequence jump / restart silence'),
    'delay': (float, 0.0, 10.0, 's', 'extra brake engage delay'),
    'holding_torque': (float, 0.0, 1e3, 'N*m', 'brake holding torque while slipping'),
}
USES = {
    'brake_no_engage': ('duration',),
    'brake_late': ('duration', 'delay'),
    'brake_slip': ('duration', 'holding_torque'),
    'encoder_jump': ('duration', 'motor', 'ticks'),
    'encoder_frozen': ('duration', 'motor'),
    'feedback_dropout': ('periods',),
    'sequence_gap': ('periods',),
    'torque_loss': ('duration', 'motor'),
    'restart': ('periods',),
}


class FaultError(ParameterError):
    """A fault description is unusable; the message names the key."""


@dataclass(frozen=True)
class Fault:
    type: str
    time: float
    duration: float = 0.0
    motor: str = 'm1'
    ticks: int = 0
    periods: int = 1
    delay: float = 0.0
    holding_torque: float = 0.0

    @property
    def motor_index(self) -> int:
        return 0 if self.motor == 'm1' else 1

    def started(self, t: float) -> bool:
        return t >= self.time - _EPS

    def active(self, t: float) -> bool:
        """From `time` for `duration` (0 = for ever)."""
        return self.started(t) and (self.duration <= 0.0 or t < self.time + self.duration - _EPS)

    def describe(self) -> str:
        extra = {k: getattr(self, k) for k in USES[self.type]}
        args = ', '.join(f'{k}={v:g}' if isinstance(v, float) else f'{k}={v}'
                         for k, v in extra.items())
        return f'{self.type} at {self.time:g} s' + (f' ({args})' if args else '')


def _value(where: str, key: str, value):
    kind, lo, hi, unit, desc = KEYS[key]
    if kind is str:
        if not isinstance(value, str):
            raise FaultError(f'{where}.{key}: expected a string ({desc}), got {value!r}')
        allowed = FAULT_TYPES if key == 'type' else MOTORS
        if value not in allowed:
            raise FaultError(f'{where}.{key}: must be one of {", ".join(allowed)}, '
                             f'got {value!r}')
        return value
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise FaultError(f'{where}.{key}: expected a number [{unit}] ({desc}), got {value!r}')
    if kind is int:
        if isinstance(value, float):
            if not value.is_integer():
                raise FaultError(f'{where}.{key}: expected an integer [{unit}], got {value!r}')
            value = int(value)
    else:
        value = float(value)
        if not math.isfinite(value):
            raise FaultError(f'{where}.{key}: must be finite, got {value!r}')
    if value < lo or value > hi:
        raise FaultError(f'{where}.{key}: {value!r} {unit} is out of range [{lo}, {hi}]')
    return value


def make(where: str, spec: dict) -> Fault:
    """One fault from a mapping {type, time, ...}; errors name `where`.key."""
    if not isinstance(spec, dict):
        raise FaultError(f'{where}: expected a mapping with type and time, got {spec!r}')
    if 'type' not in spec:
        raise FaultError(f'{where}.type: missing (one of {", ".join(FAULT_TYPES)})')
    kind = _value(where, 'type', spec['type'])
    if 'time' not in spec:
        raise FaultError(f'{where}.time: missing [s] (onset, sim time)')
    out = {'type': kind, 'time': _value(where, 'time', spec['time'])}
    for key, value in spec.items():
        if key in ('type', 'time'):
            continue
        if key not in KEYS:
            raise FaultError(f'{where}.{key}: unknown key (expected '
                             f'{", ".join(("type", "time") + USES[kind])})')
        if key not in USES[kind]:
            raise FaultError(f'{where}.{key}: not used by {kind} (it uses '
                             f'{", ".join(USES[kind]) or "no other key"})')
        out[key] = _value(where, key, value)
    if kind == 'encoder_jump' and out.get('ticks', 0) == 0:
        raise FaultError(f'{where}.ticks: missing or 0 (the size of the jump [counts])')
    if kind == 'brake_late' and out.get('delay', 0.0) <= 0.0:
        raise FaultError(f'{where}.delay: missing or 0 (the extra engage delay [s])')
    return Fault(**out)


def validate_list(where: str, doc) -> tuple:
    """The scenario's `faults:` list -> tuple of Fault (in onset order)."""
    if doc is None:
        return ()
    if not isinstance(doc, list):
        raise FaultError(f'{where}: expected a list of faults, got {doc!r}')
    faults = [make(f'{where}[{i}]', spec) for i, spec in enumerate(doc)]
    return tuple(sorted(faults, key=lambda f: f.time))


def from_params(sp) -> tuple:
    """The fault of the sim.fault_* parameters (sim.fault '' = none)."""
    if not sp.fault:
        return ()
    spec = {'type': sp.fault, 'time': sp.fault_time}
    every = {'duration': sp.fault_duration, 'motor': sp.fault_motor, 'ticks': sp.fault_ticks,
             'periods': sp.fault_periods, 'delay': sp.fault_delay,
             'holding_torque': sp.fault_holding_torque}
    for key in USES[sp.fault]:
        spec[key] = every[key]
    try:
        return (make('sim.fault', spec),)
    except FaultError as e:
        # name the parameter, not the mapping key
        text = str(e).replace('sim.fault.', 'sim.fault_')
        raise FaultError(text.replace('sim.fault_type', 'sim.fault')) from None
