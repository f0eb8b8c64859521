"""Scenario files (`config/scenarios/*.yaml`): initial state, environment, and the command the
experiment runner gives the driver (pure Python, no rclpy).

Format (every key documented with its unit in the files themselves):

    name: fixed_ground                 # defaults to the file name
    description: "..."
    initial:                           # all optional, default 0 / false
      output_position: 0.0             # [rad] q_o
      output_velocity: 0.0             # [rad/s] w_o
      m1_velocity: 0.0                 # [rad/s] w1 (w2 = R2*(w_o - w1/R1) follows)
      m1_position: 0.0                 # [rad] theta1 (theta2 = R2*(q_o - theta1/R1) follows)
      brake_engaged: false             # start with M1 locked (HF); m1_velocity must then be 0
    environment:
      type: fixed_obstacle             # free | fixed_obstacle | heavy_object | compliant_object
      ...                              #   | external_torque; parameters per type, see ENV_KEYS
    command:                           # read by the experiment runner, ignored by the sim
      torque: 0.02                     # [N*m] tau_d, motor side of the active motor
      mode: high_speed                 # high_speed | high_force (or 1 | 2)
      expected_impulse: .nan           # [N*m*s] p_o for the preparation controller (NaN = none)
      duration: 1.0                    # [s] sim time of the experiment
      changes:                         # optional, later commands: [{time [s], torque?, mode?,
        - {time: 0.5, mode: high_force}   #   expected_impulse?}], in increasing time
      driver: {}                       # optional driver.* parameter overrides for the run
    faults:                            # optional injected faults (faults.py), sim time onsets:
      - {type: encoder_jump, time: 0.2, motor: m1, ticks: 500}

`load_scenario('fixed_ground')` finds config/scenarios/fixed_ground.yaml (installed share first,
then the source tree); a value containing '/' or ending in .yaml is a path. Every error names the
file and the key.
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from typing import Any


from dsdm_driver.constants import MODE_HIGH_FORCE, MODE_HIGH_SPEED
from dsdm_driver.params import SPEC_BY_NAME, ParameterError, read_yaml, validate_value

from . import environments as envs
from . import faults as flt

MODE_NAMES = {'high_speed': MODE_HIGH_SPEED, 'high_force': MODE_HIGH_FORCE}

# type -> {key: (required, low, high, low_open, unit, description)}
ENV_KEYS = {
    'free': {},
    'fixed_obstacle': {
        'position': (True, None, None, False, 'rad', 'obstacle surface, output angle'),
        'restitution': (False, 0.0, 1.0, False, '-', 'coefficient of restitution'),
    },
    'heavy_object': {
        'position': (True, None, None, False, 'rad', 'object face, output angle'),
        'inertia': (True, 0.0, 1e4, True, 'kg*m^2', 'object inertia about the output axis'),
        'static_friction': (True, 0.0, 1e5, False, 'N*m', 'static friction torque'),
        'kinetic_friction': (True, 0.0, 1e5, False, 'N*m', 'kinetic friction torque'),
        'restitution': (False, 0.0, 1.0, False, '-', 'coefficient of restitution'),
    },
    'compliant_object': {
        'position': (True, None, None, False, 'rad', 'surface at rest, output angle'),
        'stiffness': (True, 0.0, 1e7, True, 'N*m/rad', 'spring stiffness'),
        'damping': (False, 0.0, 1e5, False, 'N*m*s/rad', 'damper'),
    },
    'external_torque': {
        'torque': (True, -1e4, 1e4, False, 'N*m', 'constant torque on the output'),
    },
}
INITIAL_KEYS = {'output_position': 'rad', 'output_velocity': 'rad/s', 'm1_velocity': 'rad/s',
                'm1_position': 'rad', 'brake_engaged': 'bool'}
COMMAND_KEYS = {'torque', 'mode', 'expected_impulse', 'duration', 'changes', 'driver'}


class ScenarioError(ParameterError):
    """A scenario file is unusable; the message names the file and the key."""


@dataclass
class Scenario:
    name: str = 'free_motion'
    description: str = 'free motion (no scenario file)'
    path: str = ''
    initial: dict = field(default_factory=dict)
    environment: dict = field(default_factory=lambda: {'type': 'free'})
    command: dict = field(default_factory=dict)
    faults: tuple = ()

    def build_environment(self) -> envs.Environment:
        e = dict(self.environment)
        kind = e.pop('type')
        q0 = self.initial.get('output_position', 0.0)
        if kind == 'free':
            return envs.Environment()
        if kind == 'fixed_obstacle':
            return envs.FixedObstacle(e['position'], e.get('restitution', 0.0), q0=q0)
        if kind == 'heavy_object':
            return envs.HeavyObject(e['position'], e['inertia'], e['static_friction'],
                                    e['kinetic_friction'], e.get('restitution', 0.0), q0=q0)
        if kind == 'compliant_object':
            return envs.CompliantObject(e['position'], e['stiffness'], e.get('damping', 0.0),
                                        q0=q0)
        if kind == 'external_torque':
            return envs.ExternalTorque(e['torque'])
        raise ScenarioError(f'{self.path}: environment.type: unknown {kind!r}')

    def plant_kwargs(self) -> dict:
        """Keyword arguments of plant.Plant for the initial state."""
        i = self.initial
        return dict(q_o=i.get('output_position', 0.0), w_o=i.get('output_velocity', 0.0),
                    w1=i.get('m1_velocity', 0.0), theta1=i.get('m1_position', 0.0),
                    brake_engaged=i.get('brake_engaged', False))


def scenario_dirs() -> list[str]:
    dirs = []
    try:
        from ament_index_python.packages import get_package_share_directory
        dirs.append(os.path.join(get_package_share_directory('dsdm_sim_node'), 'config',
                                 'scenarios'))
    except Exception:  # noqa: BLE001 - not installed: the source tree only
        pass
    here = os.path.dirname(os.path.abspath(__file__))
    dirs.append(os.path.normpath(os.path.join(here, '..', '..', 'config', 'scenarios')))
    return dirs


def list_scenarios() -> list[str]:
    names = set()
    for d in scenario_dirs():
        if os.path.isdir(d):
            names.update(f[:-5] for f in os.listdir(d) if f.endswith('.yaml'))
    return sorted(names)


def resolve(name: str) -> str:
    if '/' in name or name.endswith('.yaml'):
        return name
    for d in scenario_dirs():
        path = os.path.join(d, name + '.yaml')
        if os.path.isfile(path):
            return path
    known = ', '.join(list_scenarios()) or 'none'
    raise ScenarioError(f'sim.scenario: no scenario named {name!r} (known: {known})')


def _num(where, key, value, low=None, high=None, low_open=False, unit='-'):
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ScenarioError(f'{where}: {key}: expected a number [{unit}], got {value!r}')
    value = float(value)
    if not math.isfinite(value):
        raise ScenarioError(f'{where}: {key}: must be finite, got {value!r}')
    if low is not None and (value <= low if low_open else value < low):
        raise ScenarioError(f'{where}: {key}: {value!r} {unit} must be '
                            f'{">" if low_open else ">="} {low!r}')
    if high is not None and value > high:
        raise ScenarioError(f'{where}: {key}: {value!r} {unit} must be <= {high!r}')
    return value


def _mapping(where, key, value):
    if value is None:
        return {}
    if not isinstance(value, dict):
        raise ScenarioError(f'{where}: {key}: expected a mapping, got {value!r}')
    return value


def _mode(where, key, value):
    if isinstance(value, str) and value in MODE_NAMES:
        return MODE_NAMES[value]
    if not isinstance(value, bool) and value in (1, 2):
        return int(value)
    raise ScenarioError(f'{where}: {key}: must be high_speed or high_force (1 or 2), got {value!r}')


def _impulse(where, key, value):
    if value is None or (isinstance(value, str) and value.lower() in ('nan', '.nan', 'none')):
        return math.nan
    if isinstance(value, float) and math.isnan(value):
        return math.nan
    return _num(where, key, value, unit='N*m*s')


def validate(doc: Any, where: str) -> Scenario:
    if not isinstance(doc, dict):
        raise ScenarioError(f'{where}: expected a mapping with initial/environment/command')
    unknown = set(doc) - {'name', 'description', 'initial', 'environment', 'command', 'faults'}
    if unknown:
        raise ScenarioError(f'{where}: {sorted(unknown)[0]}: unknown key (expected name, '
                            'description, initial, environment, command, faults)')
    sc = Scenario(path=where)
    sc.name = str(doc.get('name') or os.path.splitext(os.path.basename(where))[0])
    sc.description = str(doc.get('description', ''))
    # initial
    ini = _mapping(where, 'initial', doc.get('initial'))
    out = {}
    for key, value in ini.items():
        if key not in INITIAL_KEYS:
            raise ScenarioError(f'{where}: initial.{key}: unknown key (expected one of '
                                f'{", ".join(INITIAL_KEYS)})')
        if INITIAL_KEYS[key] == 'bool':
            if not isinstance(value, bool):
                raise ScenarioError(f'{where}: initial.{key}: expected true or false, '
                                    f'got {value!r}')
            out[key] = value
        else:
            out[key] = _num(where, f'initial.{key}', value, unit=INITIAL_KEYS[key])
    if out.get('brake_engaged') and out.get('m1_velocity', 0.0) != 0.0:
        raise ScenarioError(f'{where}: initial.m1_velocity: must be 0 when initial.brake_engaged '
                            'is true (M1 is locked)')
    sc.initial = out
    # environment
    env = _mapping(where, 'environment', doc.get('environment')) or {'type': 'free'}
    kind = env.get('type', 'free')
    if kind not in ENV_KEYS:
        raise ScenarioError(f'{where}: environment.type: must be one of {", ".join(ENV_KEYS)}, '
                            f'got {kind!r}')
    spec = ENV_KEYS[kind]
    e_out = {'type': kind}
    for key, value in env.items():
        if key == 'type':
            continue
        if key not in spec:
            raise ScenarioError(f'{where}: environment.{key}: unknown key for {kind} (expected '
                                f'{", ".join(spec) or "none"})')
        _, lo, hi, lo_open, unit, _ = spec[key]
        e_out[key] = _num(where, f'environment.{key}', value, lo, hi, lo_open, unit)
    for key, (required, *_rest) in spec.items():
        if required and key not in e_out:
            raise ScenarioError(f'{where}: environment.{key}: missing ({_rest[4]} '
                                f'[{_rest[3]}], required for {kind})')
    if kind == 'heavy_object' and e_out['kinetic_friction'] > e_out['static_friction']:
        raise ScenarioError(f'{where}: environment.kinetic_friction: must not exceed '
                            'environment.static_friction')
    sc.environment = e_out
    # command
    cmd = _mapping(where, 'command', doc.get('command'))
    for key in cmd:
        if key not in COMMAND_KEYS:
            raise ScenarioError(f'{where}: command.{key}: unknown key (expected one of '
                                f'{", ".join(sorted(COMMAND_KEYS))})')
    c_out = {
        'torque': _num(where, 'command.torque', cmd.get('torque', 0.0), -100.0, 100.0,
                       unit='N*m'),
        'mode': _mode(where, 'command.mode', cmd.get('mode', 'high_speed')),
        'expected_impulse': _impulse(where, 'command.expected_impulse',
                                     cmd.get('expected_impulse')),
        'duration': _num(where, 'command.duration', cmd.get('duration', 1.0), 0.0, 3600.0,
                         True, 's'),
    }
    changes = cmd.get('changes') or []
    if not isinstance(changes, list):
        raise ScenarioError(f'{where}: command.changes: expected a list, got {changes!r}')
    c_changes, last = [], -math.inf
    for i, ch in enumerate(changes):
        w = f'command.changes[{i}]'
        ch = _mapping(where, w, ch)
        bad = set(ch) - {'time', 'torque', 'mode', 'expected_impulse'}
        if bad:
            raise ScenarioError(f'{where}: {w}.{sorted(bad)[0]}: unknown key')
        if 'time' not in ch:
            raise ScenarioError(f'{where}: {w}.time: missing [s]')
        t = _num(where, f'{w}.time', ch['time'], 0.0, c_out['duration'], unit='s')
        if t < last:
            raise ScenarioError(f'{where}: {w}.time: changes must be in increasing time')
        last = t
        one = {'time': t}
        if 'torque' in ch:
            one['torque'] = _num(where, f'{w}.torque', ch['torque'], -100.0, 100.0, unit='N*m')
        if 'mode' in ch:
            one['mode'] = _mode(where, f'{w}.mode', ch['mode'])
        if 'expected_impulse' in ch:
            one['expected_impulse'] = _impulse(where, f'{w}.expected_impulse',
                                               ch['expected_impulse'])
        c_changes.append(one)
    c_out['changes'] = c_changes
    drv = _mapping(where, 'command.driver', cmd.get('driver'))
    d_out = {}
    for key, value in drv.items():
        name = f'driver.{key}'
        if name not in SPEC_BY_NAME:
            raise ScenarioError(f'{where}: command.driver.{key}: not a driver parameter')
        try:
            d_out[key] = validate_value(name, value)
        except ParameterError as e:
            raise ScenarioError(f'{where}: command.{e}') from None
    c_out['driver'] = d_out
    sc.command = c_out
    try:
        sc.faults = flt.validate_list('faults', doc.get('faults'))
    except flt.FaultError as e:
        raise ScenarioError(f'{where}: {e}') from None
    return sc


def load_scenario(name: str) -> Scenario:
    """The scenario `name` (see module docstring); '' = free motion."""
    if not name:
        return Scenario()
    path = resolve(name)
    return validate(read_yaml(path, 'scenario file', ScenarioError), path)
