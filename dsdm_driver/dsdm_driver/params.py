"""The DSDM parameter set: schema, loading and validation, in one place (no ROS imports).

The values live in `config/dsdm_prototype.yaml` (a ROS 2 parameter file, `/**: ros__parameters:`);
a `Schema` knows every key's type, unit, range and meaning, and checks a file or a single runtime
change against them. Nodes declare their ROS parameters from a schema (see `ros_params.py`), so
the descriptors shown by `ros2 param describe` and the checks here cannot drift apart.

Sections: `plant.*` (physics, used by the driver's model and by the sim as the true plant) and
`driver.*` are defined here (`SCHEMA`); dsdm_sim_node extends this schema with its own `sim.*`
section (`dsdm_sim_node/sim_params.py`). One file serves every node: a schema validates the
sections it is asked for and ignores the others.

Node sections (issue 13): the top-level keys of a parameter file are node-name patterns, as in
every ROS 2 parameter file (`/**`, `/**/dsdm_driver`, `dsdm_sim`, `/arm/j1/dsdm_driver`, `*`
one token, `**` any number of tokens, nested keys joined with '/'), each with a
`ros__parameters` map. A node (`node_fqn`) gets the sections whose pattern matches its fully
qualified name, in file order, a later one overriding an earlier one, the others ignored:
exactly what rcl/rclpy do with `--params-file` (see `node_name_regex`), so one file can
describe a whole robot. Without a node (tools that are not nodes: the experiment runner,
spec_table, load_defaults) every section applies, in file order.
"""
from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass, fields, make_dataclass
from typing import Any, Iterable, Mapping, NamedTuple, Optional

import yaml

__all__ = [
    'ParameterError', 'ParamSpec', 'Schema', 'SCHEMA', 'SPECS', 'SPEC_BY_NAME', 'PlantParams',
    'DriverParams', 'float_param', 'int_param', 'bool_param', 'str_param',
    'read_parameter_file', 'load_parameter_file', 'default_parameter_file', 'config_file',
    'validate_value',
    'validate_set', 'plant_params', 'driver_params', 'load_defaults', 'NodeSection',
    'parse_parameter_file', 'node_name_regex', 'node_pattern_error', 'section_matches',
    'matching_sections', 'PARAMS_KEY', 'ACTUATORS_KEY', 'LOOP_KEYS', 'check_actuator_names',
    'joint_key', 'split_joint_values', 'joint_parameter_sets',
]


class ParameterError(ValueError):
    """A parameter file or value is unusable; the message names the key and the reason."""


@dataclass(frozen=True)
class ParamSpec:
    name: str                      # dotted name, e.g. 'plant.r1'
    kind: type                     # float, int, bool or str
    unit: str                      # SI unit, '-' for dimensionless
    description: str
    low: Optional[float] = None    # inclusive unless low_open
    high: Optional[float] = None   # inclusive
    low_open: bool = False         # True: value must be > low
    choices: tuple = ()            # allowed strings
    runtime: bool = False          # may be changed while the node runs

    @property
    def section(self) -> str:
        return self.name.split('.', 1)[0]

    @property
    def key(self) -> str:
        return self.name.split('.', 1)[1]

    def describe(self) -> str:
        rng = ''
        if self.choices:
            rng = ' one of ' + ', '.join(repr(c) for c in self.choices)
        elif self.low is not None or self.high is not None:
            lo = '-inf' if self.low is None else repr(self.low)
            hi = 'inf' if self.high is None else repr(self.high)
            rng = f" in {'(' if self.low_open else '['}{lo}, {hi}]"
        return f'{self.description} [{self.unit}]{rng}'


def float_param(name, unit, desc, low=None, high=None, low_open=False, runtime=False):
    return ParamSpec(name, float, unit, desc, low, high, low_open, (), runtime)


def int_param(name, unit, desc, low=None, high=None, runtime=False):
    return ParamSpec(name, int, unit, desc, low, high, False, (), runtime)


def bool_param(name, desc, runtime=False):
    return ParamSpec(name, bool, 'bool', desc, runtime=runtime)


def str_param(name, desc, choices=(), runtime=False):
    return ParamSpec(name, str, '-', desc, choices=tuple(choices), runtime=runtime)


_f, _i, _b, _s = float_param, int_param, bool_param, str_param

def _motor_specs(k: str) -> tuple[ParamSpec, ...]:
    """The parameters each motor has (k = '1' for M1, '2' for M2), motor side."""
    m = f'M{k}'
    return (
        _f(f'plant.i{k}', 'kg*m^2', f'{m} rotor inertia (motor side)', 0.0, 1.0, low_open=True),
        _f(f'plant.b{k}', 'N*m*s/rad', f'{m} port viscous damping', 0.0, 1.0),
        _f(f'plant.m{k}_stall_torque', 'N*m', f'{m} stall torque (torque-speed envelope at 0 '
           'speed)', 0.0, 100.0, low_open=True),
        _f(f'plant.m{k}_no_load_speed', 'rad/s', f'{m} no-load speed (envelope reaches 0 '
           'torque)', 0.0, 1e5, low_open=True),
        _f(f'plant.m{k}_coulomb_friction', 'N*m', f'{m} kinetic (Coulomb) dry friction while '
           'the rotor turns, <= static friction (0 = none)', 0.0, 100.0),
        _f(f'plant.m{k}_static_friction', 'N*m', f'{m} static (breakaway) friction: at rest the '
           'rotor sticks while the torque needed to keep it at rest is below this, >= coulomb '
           'friction (0 = no dry friction, the rotor never sticks)', 0.0, 100.0),
        # torque-speed line of the drive (sim plant): tau_avail(w) = stall*(1 - |w|/no_load)
        # when motoring; from (supply_voltage, torque_constant, terminal_resistance) when
        # supply_voltage > 0 (stall = kt*V/R, no_load = V/kt), else from the two keys above
        _f(f'plant.m{k}_supply_voltage', 'V', f'{m} drive supply voltage for the torque-speed '
           'line (0 = use stall_torque / no_load_speed)', 0.0, 1e4),
        _f(f'plant.m{k}_torque_constant', 'N*m/A', f'{m} torque constant kt (0 = unknown; '
           'needed by supply_voltage and current_limit)', 0.0, 100.0),
        _f(f'plant.m{k}_terminal_resistance', 'ohm', f'{m} terminal resistance (used with '
           'supply_voltage > 0)', 0.0, 1e4),
        _f(f'plant.m{k}_current_limit', 'A', f'{m} drive current limit: |tau| <= kt*i_max '
           '(0 = none)', 0.0, 1e4),
        _i(f'plant.m{k}_encoder_ticks', 'ticks/turn', f'{m} encoder resolution', 1, 1 << 30),
    )


def _motor_cross_check(values: Mapping[str, Any]) -> None:
    """Constraints between the motor keys above (only those whose keys are all present)."""
    for m in ('m1', 'm2'):
        c, s = f'plant.{m}_coulomb_friction', f'plant.{m}_static_friction'
        if c in values and s in values and values[c] > values[s]:
            raise ParameterError(f'{s}: {values[s]} N*m is below {c} = {values[c]} N*m '
                                 '(static friction >= Coulomb friction)')
        v, kt, r, i = (f'plant.{m}_supply_voltage', f'plant.{m}_torque_constant',
                       f'plant.{m}_terminal_resistance', f'plant.{m}_current_limit')
        if all(n in values for n in (v, kt, r)) and values[v] > 0.0 and \
                not (values[kt] > 0.0 and values[r] > 0.0):
            raise ParameterError(f'{v}: > 0 needs {kt} > 0 and {r} > 0 (the torque-speed line)')
        if i in values and kt in values and values[i] > 0.0 and not values[kt] > 0.0:
            raise ParameterError(f'{i}: > 0 needs {kt} > 0 (|tau| <= kt*i_max)')


SPECS: tuple[ParamSpec, ...] = (
    # ---- plant: physics (seed §Modeling), shared by the driver's model and the sim ----
    _f('plant.r1', '-', 'overall reduction ratio M1 -> output (HS)', 1.0, 1e5),
    _f('plant.r2', '-', 'overall reduction ratio M2 -> output (HF), > r1', 1.0, 1e5),
    _f('plant.io', 'kg*m^2', 'output inertia', 0.0, 100.0, low_open=True),
    _f('plant.bo', 'N*m*s/rad', 'output port viscous damping', 0.0, 100.0),
    *_motor_specs('1'),
    *_motor_specs('2'),
    # the two brake delays are independent (hardware logs: the engage takes a few ms; M1 first
    # moves 20-70 ms after a release request)
    _f('plant.brake_engage_delay', 's', 'brake engage request -> M1 locked (independent of '
       'the release delay)', 0.0, 1.0),
    _f('plant.brake_release_delay', 's', 'brake release request -> M1 free (independent of '
       'the engage delay)', 0.0, 1.0),
    _f('plant.brake_holding_torque', 'N*m', 'static holding torque of the brake at M1',
       0.0, 1000.0, low_open=True),
    _f('plant.brake_slip_torque', 'N*m', 'kinetic friction torque of a slipping brake at M1',
       0.0, 1000.0, low_open=True),

    # ---- driver ----
    _f('driver.control_rate', 'Hz', 'control loop rate', 10.0, 10000.0),
    _s('driver.pacing', 'realtime: own loop on absolute deadlines; feedback: one step per '
       'feedback message (lockstep sim)', ('realtime', 'feedback')),
    _b('driver.autostart', 'configure and activate at start-up'),
    _f('driver.m1_torque_limit', 'N*m', 'largest |torque| ever commanded on M1 (<= m1 stall)',
       0.0, 100.0, low_open=True, runtime=True),
    _f('driver.m2_torque_limit', 'N*m', 'largest |torque| ever commanded on M2 (<= m2 stall)',
       0.0, 100.0, low_open=True, runtime=True),
    _f('driver.w_eps', 'rad/s', '|w1| below which the brake may be engaged', 0.0, 1e4,
       low_open=True, runtime=True),
    _b('driver.preparation_enabled', 'low-gain nullspace speed loop on w1 in HS (seed eq. prep)',
       runtime=True),
    _f('driver.preparation_gain', '1/s', 'bandwidth of the preparation loop on w1', 0.0, 1e4,
       runtime=True),
    _f('driver.sync_gain', '1/s', 'bandwidth of the synchronisation loop on w1', 0.0, 1e5,
       low_open=True, runtime=True),
    _f('driver.sync_timeout', 's', 'down-shift request -> |w1| < w_eps, else sync_timeout_policy',
       0.0, 60.0, low_open=True, runtime=True),
    _s('driver.sync_timeout_policy', 'on sync timeout: abort and stay in HS (reported), or fault',
       ('stay_high_speed', 'fault'), runtime=True),
    _f('driver.engage_timeout', 's', 'brake request -> engaged, else fault', 0.0, 10.0,
       low_open=True, runtime=True),
    _f('driver.command_timeout', 's', 'no valid command -> tau_d = 0 (mode kept)', 0.0, 60.0,
       low_open=True, runtime=True),
    _f('driver.feedback_timeout', 's', 'no feedback -> fault (zero torque, brake engaged)',
       0.0, 10.0, low_open=True, runtime=True),
    _f('driver.feedback_wall_timeout', 's', 'feedback pacing: no feedback for this long in '
       'wall-clock time -> fault (sim time stands still while a lockstep sim waits, so '
       'feedback_timeout there only checks gaps between feedback stamps)', 0.0, 60.0,
       low_open=True, runtime=True),
    _b('driver.auto_downshift_on_contact', 'contact detection requests HF by itself',
       runtime=True),
    _f('driver.contact_velocity_drop', 'rad/s', 'output velocity drop within contact_window '
       'that signals a contact', 0.0, 1e3, low_open=True, runtime=True),
    _f('driver.contact_window', 's', 'window of the contact velocity-drop test', 0.0, 1.0,
       low_open=True, runtime=True),
    _f('driver.contact_min_speed', 'rad/s', 'contact detector armed above this output speed',
       0.0, 1e3, runtime=True),
    _i('driver.encoder_noise_ticks', 'ticks', 'peak count jitter of the encoders that the '
       'velocity estimator smooths (0 = ideal encoder: the drive velocity clamped to one count '
       'per period of the encoders)', 0, 1000, runtime=True),
    _i('driver.encoder_jump_ticks', 'ticks', 'a sample whose angle deviates from the '
       'prediction by more counts is implausible (rejected)', 1, 1 << 30, runtime=True),
    _i('driver.max_rejected_samples', '-', 'implausible samples (encoder jump, stuck encoder, '
       'non-finite values; each answered with the held estimate) within 1 s that fault', 1,
       100000, runtime=True),
    _i('driver.max_missing_samples', '-', 'feedback pacing: lost samples (sequence gap) over '
       'which the last effort is held; more -> fault', 0, 100000, runtime=True),
    _f('driver.hold_gain', '1/s', 'bandwidth of the output position hold by M2 in a brake '
       'fault (the "M2 holds" reaction)', 0.0, 1e4, low_open=True, runtime=True),
    _f('driver.torque_fault_threshold', 'N*m', 'M1-port torque residual (motor torque lost '
       'on M1 or M2) that faults; 0 = off', 0.0, 100.0, runtime=True),
    # the shift law (issue 12): ours, or the prototype's own (prototype_law.py) as a baseline;
    # its currents become torques through plant.m1/m2_torque_constant (> 0 needed)
    _s('driver.shift_law', 'shift logic and torque allocation, chosen at configure: "dsdm" '
       '(ours, seed section Control) or "prototype" (the authors\' ROS 1 law: PI sync on the '
       'filtered w1, brake at |w1f| < w_eps without waiting, release at once; needs '
       'plant.m1_torque_constant and plant.m2_torque_constant > 0)', ('dsdm', 'prototype')),
    _f('driver.prototype_kp', 'A*s/rad', 'prototype law: synchronisation gain on w1f '
       '(authors: 1-10 mA per rad/s)', 0.0, 100.0, runtime=True),
    _f('driver.prototype_ki', 'A*s/rad/sample', 'prototype law: synchronisation integral gain '
       '(the sum of w1f is per sample, not x dt)', 0.0, 100.0, runtime=True),
    _f('driver.prototype_kp_hs', 'A*s/rad', 'prototype law: HS internal-speed gain on '
       'w1f - w1_d (0 = off)', 0.0, 100.0, runtime=True),
    _f('driver.prototype_ki_hs', 'A*s/rad/sample', 'prototype law: HS internal-speed integral '
       'gain (per sample)', 0.0, 100.0, runtime=True),
    _f('driver.prototype_filter_rc', 's', 'prototype law: time constant of its first-order '
       'filter of the feedback m1_velocity (0 = off)', 0.0, 10.0, runtime=True),
    _f('driver.prototype_g1', 'A/A', 'prototype law: M1 part of its nullspace direction in '
       'current (authors: -1)', -1e4, 1e4, runtime=True),
    _f('driver.prototype_g2', 'A/A', 'prototype law: M2 part of its nullspace direction in '
       'current (authors: 20)', -1e4, 1e4, runtime=True),
    _f('driver.prototype_current_limit', 'A', 'prototype law: saturation of each commanded '
       'current (authors: 8 A); the torques stay within m1/m2_torque_limit anyway', 0.0, 1e4,
       low_open=True, runtime=True),
    _s('driver.joint_name', 'sensor_msgs/JointState name of the output joint (a driver with '
       'actuators names each joint after its actuator instead)'),
    _f('driver.joint_state_rate', 'Hz', 'joint_states publication rate', 0.0, 10000.0,
       low_open=True),
    _f('driver.state_rate', 'Hz', 'dsdm/state publication rate (>= control_rate: every cycle, '
       'what bags and plots want; lower it to save CPU on a many-joint robot)', 0.0, 10000.0,
       low_open=True),
    # the ros2_control path (issue 13): the topic-based hardware interface's two topics
    _s('driver.ros2_control_commands_topic', 'sensor_msgs/JointState commands as '
       'joint_state_topic_hardware_interface/JointStateTopicSystem publishes them (effort '
       '[N*m] at the output per joint, <joint>_mode position = desired mode); "" = off'),
    _s('driver.ros2_control_states_topic', 'sensor_msgs/JointState states for that plugin '
       '(output position / velocity / effort per joint, <joint>_mode position = mode in '
       'force); "" = off'),
    _f('driver.ros2_control_states_rate', 'Hz', 'publication rate of the ros2_control states '
       '(>= control_rate: every cycle; the plugin reads the newest at its controller_manager '
       'rate)', 0.0, 10000.0, low_open=True),
    _b('driver.estop_all_joints', 'several actuators: a fault of one joint faults every '
       'other joint too (a robot-wide e-stop); false = each joint on its own'),
    # real-time scheduling of the control and sender threads (realtime pacing; rt.py)
    _i('driver.rt_priority', '-', 'SCHED_FIFO priority of the control thread and its sender '
       'thread in realtime pacing (0 = the normal scheduler; ros2_control uses 50); applied '
       'when permitted, else one warning', 0, 99),
    _s('driver.cpu_affinity', 'CPUs the driver process runs on in realtime pacing, every '
       'thread of it (control loop, sender, executor, the middleware\'s): "" = as started, '
       '"1", "0,2", "2-3"'),
    _b('driver.lock_memory', 'lock the process memory in RAM (mlockall: no page fault in the '
       'loop; needs CAP_IPC_LOCK or a memlock limit)'),
)


# ------------------------------------------------------------------------------------------
# Validation

def check_value(spec: ParamSpec, value: Any) -> Any:
    """Check one value against its spec; return it converted (int -> float where needed)."""
    name = spec.name
    if spec.kind is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ParameterError(f'{name}: expected a number [{spec.unit}], got {value!r}')
        value = float(value)
        if not math.isfinite(value):
            raise ParameterError(f'{name}: must be finite, got {value!r}')
    elif spec.kind is int:
        if isinstance(value, bool) or not isinstance(value, int):
            if isinstance(value, float) and value.is_integer():
                value = int(value)
            else:
                raise ParameterError(f'{name}: expected an integer [{spec.unit}], got {value!r}')
    elif spec.kind is bool:
        if not isinstance(value, bool):
            raise ParameterError(f'{name}: expected true or false, got {value!r}')
    elif spec.kind is str:
        if not isinstance(value, str):
            hint = (f' (ROS reads an unquoted {value!r} as a number: on a command line, '
                    f'-p "{name}:=\'{value}\'"; in YAML, "{value}")'
                    if isinstance(value, (int, float)) and not isinstance(value, bool) else '')
            raise ParameterError(f'{name}: expected a string, got {value!r}{hint}')
        if spec.choices and value not in spec.choices:
            raise ParameterError(f'{name}: must be one of {", ".join(spec.choices)}, '
                                 f'got {value!r}')
    if spec.kind in (float, int):
        if spec.low is not None and (value <= spec.low if spec.low_open else value < spec.low):
            raise ParameterError(f'{name}: {value!r} {spec.unit} is out of range; must be '
                                 f'{">" if spec.low_open else ">="} {spec.low!r}')
        if spec.high is not None and value > spec.high:
            raise ParameterError(f'{name}: {value!r} {spec.unit} is out of range; must be '
                                 f'<= {spec.high!r}')
    return value


def cpu_list_check(key: str):
    """A cross check of the schema: `key` (a string parameter) is a CPU list as rt.parse_cpus
    reads it ("" = all, "1", "0,2", "2-3"); used by driver.cpu_affinity and sim.cpu_affinity."""
    def check(values: Mapping[str, Any]) -> None:
        if key in values:
            from .rt import parse_cpus
            try:
                parse_cpus(values[key])
            except ValueError as e:
                raise ParameterError(f'{key}: {e}') from None
    return check


def _cross_check(values: Mapping[str, Any]) -> None:
    """Constraints between plant.* and driver.* keys (only those whose keys are all present)."""
    def has(*names):
        return all(n in values for n in names)

    if has('plant.r1', 'plant.r2') and not values['plant.r1'] < values['plant.r2']:
        raise ParameterError(f"plant.r2: must be larger than plant.r1 (the HF ratio is the large "
                             f"one), got r1={values['plant.r1']}, r2={values['plant.r2']}")
    if has('plant.brake_slip_torque', 'plant.brake_holding_torque') and \
            values['plant.brake_slip_torque'] > values['plant.brake_holding_torque']:
        raise ParameterError('plant.brake_slip_torque: must not exceed plant.brake_holding_torque')
    _motor_cross_check(values)
    if has('driver.shift_law') and values['driver.shift_law'] == 'prototype':
        for m in ('m1', 'm2'):
            kt = f'plant.{m}_torque_constant'
            if has(kt) and not values[kt] > 0.0:
                raise ParameterError(f'{kt}: driver.shift_law "prototype" needs it > 0 (its law '
                                     'commands currents: torque = kt*i)')
    for m in ('m1', 'm2'):
        lim, stall = f'driver.{m}_torque_limit', f'plant.{m}_stall_torque'
        if has(lim, stall) and values[lim] > values[stall] * (1 + 1e-9):
            raise ParameterError(f'{lim}: {values[lim]} N*m exceeds {stall} = {values[stall]} N*m')
    # (driver.state_rate and ros2_control_states_rate at or above control_rate: every cycle)
    if has('driver.joint_state_rate', 'driver.control_rate') and \
            values['driver.joint_state_rate'] > values['driver.control_rate']:
        raise ParameterError('driver.joint_state_rate: must not exceed driver.control_rate')
    if has('driver.engage_timeout', 'plant.brake_engage_delay') and \
            values['driver.engage_timeout'] <= values['plant.brake_engage_delay']:
        raise ParameterError('driver.engage_timeout: must be longer than plant.brake_engage_delay')
    if has('driver.feedback_timeout', 'driver.control_rate') and \
            values['driver.feedback_timeout'] < 2.0 / values['driver.control_rate']:
        raise ParameterError('driver.feedback_timeout: must cover at least two control periods')
    if has('driver.w_eps', 'plant.m1_encoder_ticks', 'driver.control_rate'):
        # the brake is requested below w_eps - one count per period (estimator.py): below two
        # counts per period the encoder cannot tell |w1| < w_eps at all
        quantum = 2.0 * math.pi / values['plant.m1_encoder_ticks'] * values['driver.control_rate']
        if values['driver.w_eps'] <= 2.0 * quantum:
            raise ParameterError(
                f"driver.w_eps: {values['driver.w_eps']} rad/s is within two M1 encoder counts "
                f'per control period ({2.0 * quantum:.3g} rad/s with plant.m1_encoder_ticks and '
                'driver.control_rate): the encoder cannot resolve it')
    if has('driver.feedback_wall_timeout', 'driver.feedback_timeout') and \
            values['driver.feedback_wall_timeout'] < values['driver.feedback_timeout']:
        raise ParameterError('driver.feedback_wall_timeout: must not be shorter than '
                             'driver.feedback_timeout')




# ------------------------------------------------------------------------------------------
# The schema: specs, the typed section views, the cross-key checks

class Schema:
    """A set of parameter specs, the typed view of each section, and the checks between keys.

    The view of a section is a frozen dataclass generated from its specs (field = key, in the
    specs' order, typed by the spec), so the table above is the only list of the keys; its
    replace(**changes) validates. `extended()` gives a schema with more sections (dsdm_sim_node
    adds `sim.*`) and keeps the views it already has, so every package owns the parameters of
    its own nodes and the shared ones are defined once."""

    def __init__(self, specs: Iterable[ParamSpec], sections: Mapping[str, type | str],
                 cross_checks: Iterable = (), module: str = __name__):
        self.specs: tuple[ParamSpec, ...] = tuple(specs)
        self.by_name: dict[str, ParamSpec] = {s.name: s for s in self.specs}
        self.cross_checks = tuple(cross_checks)
        self.sections: dict[str, type] = {
            sec: self._view_class(cls, sec, module) if isinstance(cls, str) else cls
            for sec, cls in sections.items()}

    def _view_class(self, name: str, section: str, module: str) -> type:
        schema = self

        def replace(self, **changes):
            """A copy with `changes` (keys of this section), validated."""
            return schema.replace(self, changes)
        cls = make_dataclass(name, [(s.key, s.kind) for s in self.specs if s.section == section],
                             frozen=True, namespace={'replace': replace})
        cls.__module__ = module
        cls.__doc__ = f'The validated {section}.* parameters (fields: the schema\'s keys).'
        return cls

    def extended(self, specs: Iterable[ParamSpec], sections: Mapping[str, type | str],
                 cross_checks: Iterable = (), module: str = __name__) -> 'Schema':
        return Schema(self.specs + tuple(specs), {**self.sections, **sections},
                      self.cross_checks + tuple(cross_checks), module)

    def section_specs(self, sections: Iterable[str]) -> list[ParamSpec]:
        sections = tuple(sections)
        return [s for s in self.specs if s.section in sections]

    def validate_value(self, name: str, value: Any) -> Any:
        spec = self.by_name.get(name)
        if spec is None:
            raise ParameterError(f'{name}: unknown parameter')
        return check_value(spec, value)

    def cross_check(self, values: Mapping[str, Any]) -> None:
        for check in self.cross_checks:
            check(values)

    def validate_set(self, values: Mapping[str, Any], sections: Iterable[str]) -> dict[str, Any]:
        """Validate a flat {name: value} mapping holding every key of `sections`.

        Unknown keys in those sections, missing keys, wrong types, out-of-range values and
        inconsistent combinations raise ParameterError naming the key. Keys of other sections
        are ignored (one file serves the driver and the sim). Returns the converted values of
        `sections`."""
        sections = tuple(sections)
        out: dict[str, Any] = {}
        for name, value in values.items():
            if name.split('.', 1)[0] not in sections:
                continue
            out[name] = self.validate_value(name, value)
        for spec in self.specs:
            if spec.section in sections and spec.name not in out:
                raise ParameterError(f'{spec.name}: missing ({spec.describe()})')
        self.cross_check(out)
        return out

    def load_file(self, path: str, sections: Iterable[str],
                  overrides: Optional[Mapping[str, Any]] = None,
                  node_fqn: Optional[str] = None) -> dict[str, Any]:
        """Load and validate `path` for `sections`; `overrides` (flat names) win over the file.

        With `node_fqn` only the sections matching that node apply (ROS 2 rules; none matching
        is an error: this file is then the node's only source of values). An error names the
        file, the section the offending key came from, and the key. A per-joint key
        (`shoulder.plant.r1`) is refused here: it belongs to a node with `actuators`
        (load_joints)."""
        actuators, values = self.load_joints(path, sections, overrides, node_fqn)
        if actuators:
            raise ParameterError(f'{path}: {ACTUATORS_KEY} {list(actuators)}: a file for '
                                 'several actuators; this tool or node takes one')
        return values['']

    def load_joints(self, path: str, sections: Iterable[str],
                    overrides: Optional[Mapping[str, Any]] = None,
                    node_fqn: Optional[str] = None, loop_keys: Optional[Iterable[str]] = None):
        """(actuators, {joint: validated values}) of `path` (rules and errors as load_file).
        No `actuators` parameter: ((), {'': values}), exactly one unnamed actuator; otherwise
        every joint's values (joint_parameter_sets)."""
        sections = tuple(sections)
        origin: dict[str, str] = {}
        flat = read_parameter_file(path, node_fqn, origin)
        if overrides:
            flat.update(overrides)
            for name in overrides:
                origin.pop(name, None)
        try:
            actuators = check_actuator_names(flat.get(ACTUATORS_KEY))
            if not actuators:
                split_joint_values(flat, (), tuple(self.sections))   # no stray joint keys
                return (), {'': self.validate_set(flat, sections)}
            return actuators, joint_parameter_sets(self, flat, sections, actuators,
                                                   LOOP_KEYS if loop_keys is None else loop_keys,
                                                   origin)
        except ParameterError as e:
            key = str(e).split(':', 1)[0]
            if key in origin:
                raise ParameterError(f"{path}: section '{origin[key]}': {e}") from None
            if node_fqn is not None and not str(e).startswith('section '):
                applied = ', '.join(repr(p) for p in dict.fromkeys(origin.values()))
                raise ParameterError(f'{path}: {e} (sections applied to {node_fqn}: '
                                     f'{applied or "none with parameters"})') from None
            raise ParameterError(f'{path}: {e}') from None

    def view(self, section: str, values: Mapping[str, Any]):
        """The typed (frozen dataclass) view of one section of validated values."""
        cls = self.sections[section]
        return cls(**{f.name: values[f'{section}.{f.name}'] for f in fields(cls)})

    def replace(self, obj, changes: Mapping[str, Any]):
        """A copy of a section view with `changes` (keys of that section) validated."""
        section = next(k for k, v in self.sections.items() if isinstance(obj, v))
        values = {f'{section}.{f.name}': getattr(obj, f.name) for f in fields(obj)}
        for key, value in changes.items():
            values[f'{section}.{key}'] = self.validate_value(f'{section}.{key}', value)
        self.cross_check(values)
        return self.view(section, values)


# ------------------------------------------------------------------------------------------
# Files

def _flatten(prefix: str, tree: Any, out: dict[str, Any]) -> None:
    if isinstance(tree, dict):
        for k, v in tree.items():
            _flatten(f'{prefix}.{k}' if prefix else str(k), v, out)
    else:
        out[prefix] = tree


def read_yaml(path: str, what: str = 'parameter file', error=ParameterError,
              loader=yaml.SafeLoader) -> Any:
    """The YAML document of `path` (read with `loader`); `error` (a ParameterError) names the
    file and the reason."""
    try:
        with open(path, encoding='utf-8') as f:
            return yaml.load(f, Loader=loader)
    except FileNotFoundError:
        raise error(f'{path}: {what} not found') from None
    except OSError as e:
        raise error(f'{path}: cannot read: {e.strerror}') from None
    except yaml.YAMLError as e:
        raise error(f'{path}: not valid YAML: {e}') from None


# ---- ROS 2 parameter files: node sections and node-name patterns --------------------------
# What rcl and rclpy do with `--params-file` (ROS 2 Jazzy), mirrored here for `params_file`:
# - ros2/rcl rcl_yaml_param_parser/src/parse.c, parse_key(): the keys above `ros__parameters`
#   are joined with '/' into one node name (`/arm: {j1: {driver: {ros__parameters: ..}}}` is
#   `/arm/j1/driver`; a node key after `ros__parameters` in the same map is refused); a name
#   seen twice is one entry in first-seen order (find_node), later values overriding earlier
#   ones; nested maps under `ros__parameters` are dotted parameter names. _validate_name():
#   `/**` and `/*` as a whole, else every namespace token is `*`, `**` or an rmw-valid name and
#   the node name is `*`, `**` or an rmw-valid node name.
# - ros2/rclpy (jazzy) src/rclpy/node.cpp, _populate_node_parameters_from_rcl_params() (and
#   ros2/rclcpp parameter_map.cpp, is_node_name_matched()): the name gets a leading '/', every
#   "/*" becomes "(/\w+)" (so "/**" becomes "(/\w+)*"), and the entry applies to the node when
#   std::regex_match(node_fqn, regex); entries are applied in order, a later one overriding an
#   earlier one. design.ros2.org "ROS 2 command line arguments": `*` is one token, `**` zero or
#   more. Quirks that follow from it and are kept: `/*` and `*` match root-namespace nodes only;
#   `/**/driver` matches `/driver`; `/arm/**` also matches the node `/arm`.
# Checked against rclpy 7.1.6 here: test/test_param_sections.py compares with rclpy itself.

PARAMS_KEY = 'ros__parameters'
_RMW_NAME = re.compile(r'[A-Za-z_][A-Za-z0-9_]*')     # rmw: alphanumerics and '_', no digit first
_RMW_NODE_NAME_MAX = 255


class NodeSection(NamedTuple):
    pattern: str                 # the node name as written (nested keys joined with '/')
    values: dict                 # {dotted parameter name: value}


class _RosParamLoader(yaml.SafeLoader):
    """YAML as rcl reads it: a key given twice in one map is merged (a node name or a parameter
    namespace given twice is one entry, later values winning), not replaced."""

    def construct_mapping(self, node, deep=False):
        if isinstance(node, yaml.MappingNode):
            self.flatten_mapping(node)
        out: dict = {}
        for key_node, value_node in node.value:
            key = self.construct_object(key_node, deep=True)
            try:
                hash(key)
            except TypeError:
                raise yaml.constructor.ConstructorError(
                    None, None, 'found an unhashable key', key_node.start_mark) from None
            value = self.construct_object(value_node, deep=True)
            if isinstance(out.get(key), dict) and isinstance(value, dict):
                _merge(out[key], value)
            else:
                out[key] = value
        return out


def _merge(into: dict, more: dict) -> None:
    for k, v in more.items():
        if isinstance(into.get(k), dict) and isinstance(v, dict):
            _merge(into[k], v)
        else:
            into[k] = v


def node_pattern_error(pattern: str) -> Optional[str]:
    """None if `pattern` is a node name rcl accepts in a parameter file, else the reason
    (rcl_yaml_param_parser _validate_name with rmw's namespace and node name rules)."""
    if pattern in ('/**', '/*'):
        return None
    ns, sep, node = pattern.rpartition('/')
    if sep:
        for token in (ns[1:] if ns.startswith('/') else ns).split('/') if ns else ():
            if token == '':
                return 'repeated forward slash'
            if token not in ('*', '**') and not _RMW_NAME.fullmatch(token):
                return (f"namespace token {token!r}: only alphanumerics and '_', not starting "
                        "with a number, or the wildcards '*' and '**'")
    if node in ('*', '**'):
        return None
    if not node:
        return 'node name must not be empty'
    if not _RMW_NAME.fullmatch(node):
        return (f"node name {node!r}: only alphanumerics and '_', not starting with a number, "
                "or the wildcards '*' and '**'")
    if len(node) > _RMW_NODE_NAME_MAX:
        return f'node name longer than {_RMW_NODE_NAME_MAX} characters'
    return None


def node_name_regex(pattern: str) -> re.Pattern:
    r"""The regular expression rclpy/rclcpp match a node's fully qualified name against: a
    leading '/' added, every "/*" replaced by "(/\w+)" (rclpy node.cpp; see above).
    ParameterError when the pattern is not valid."""
    err = node_pattern_error(pattern)
    if err:
        raise ParameterError(f"'{pattern}': not a valid node name pattern ({err})")
    name = pattern if pattern.startswith('/') else '/' + pattern
    return re.compile(name.replace('/*', r'(/[A-Za-z0-9_]+)'))


def section_matches(pattern: str, node_fqn: str) -> bool:
    """Whether a section named `pattern` applies to the node `node_fqn` ('/ns/name')."""
    return node_name_regex(pattern).fullmatch(node_fqn) is not None


def matching_sections(sections: Iterable[NodeSection], node_fqn: str) -> list[NodeSection]:
    """The sections that apply to `node_fqn`, in file order (later ones override earlier)."""
    return [s for s in sections if section_matches(s.pattern, node_fqn)]


def _join(ns: str, key: str) -> str:
    return ns + key if ns.endswith('/') else f'{ns}/{key}'


def _has_params(body: Any) -> bool:
    return isinstance(body, dict) and any(
        str(k) == PARAMS_KEY or _has_params(v) for k, v in body.items())


def _collect(path: str, name: str, body: Any, out: dict[str, dict]) -> None:
    if not _has_params(body):
        raise ParameterError(f"{path}: section '{name}' has no '{PARAMS_KEY}' mapping")
    seen_params = False
    for key, value in body.items():
        key = str(key)
        if key == PARAMS_KEY:
            err = node_pattern_error(name)
            if err:
                raise ParameterError(f"{path}: section '{name}': not a valid node name "
                                     f'pattern ({err})')
            if not isinstance(value, dict):
                raise ParameterError(f"{path}: section '{name}': '{PARAMS_KEY}' must be a "
                                     f'mapping of parameters, got {value!r}')
            flat: dict[str, Any] = {}
            _flatten('', value, flat)
            out.setdefault(name, {}).update(flat)
            seen_params = True
        elif seen_params:
            raise ParameterError(f"{path}: section '{name}': key '{key}' after "
                                 f"'{PARAMS_KEY}' (rcl refuses it; give the node "
                                 f"'{_join(name, key)}' a section of its own)")
        else:
            _collect(path, _join(name, key), value, out)


def parse_parameter_file(path: str) -> list[NodeSection]:
    """The node sections of a ROS 2 parameter file, in file order (no validation of the
    parameters themselves). ParameterError, naming the file and the section, for a file that
    is not one: no node name above `ros__parameters`, a section without it, a bad pattern."""
    doc = read_yaml(path, loader=_RosParamLoader)
    if not isinstance(doc, dict) or not doc:
        raise ParameterError(f'{path}: expected a ROS 2 parameter file '
                             "('/**:' -> 'ros__parameters:' -> parameters)")
    by_name: dict[str, dict] = {}
    for key, body in doc.items():
        if str(key) == PARAMS_KEY:
            raise ParameterError(f"{path}: '{PARAMS_KEY}' needs a node name above it "
                                 "(e.g. '/**:' for every node)")
        _collect(path, str(key), body, by_name)
    return [NodeSection(name, values) for name, values in by_name.items()]


def read_parameter_file(path: str, node_fqn: Optional[str] = None,
                        origin: Optional[dict] = None) -> dict[str, Any]:
    """A ROS 2 parameter file as a flat {dotted name: value} dict (no validation).

    `node_fqn` given: the sections matching that node, in file order (ParameterError when none
    does); None: every section in file order. `origin`, if given, receives {name: section the
    value came from}."""
    sections = parse_parameter_file(path)
    if node_fqn is not None:
        used = matching_sections(sections, node_fqn)
        if not used:
            raise ParameterError(
                f'{path}: no section matches node {node_fqn} (sections: '
                + ', '.join(repr(s.pattern) for s in sections) + ')')
        sections = used
    flat: dict[str, Any] = {}
    for sec in sections:
        flat.update(sec.values)
        if origin is not None:
            origin.update(dict.fromkeys(sec.values, sec.pattern))
    return flat


# ------------------------------------------------------------------------------------------
# Several actuators per node (issue 13)

ACTUATORS_KEY = 'actuators'       # string array: the joints one node hosts ([] = one, unnamed)
_JOINT_NAME = re.compile(r'[A-Za-z][A-Za-z0-9_]*\Z')
# loop-wide keys: one loop serves every actuator of a node, so a joint may not differ in them
LOOP_KEYS = ('driver.control_rate', 'driver.pacing', 'driver.autostart', 'driver.rt_priority',
             'driver.cpu_affinity', 'driver.lock_memory', 'driver.feedback_wall_timeout',
             'driver.ros2_control_commands_topic', 'driver.ros2_control_states_topic',
             'driver.ros2_control_states_rate', 'driver.estop_all_joints')


def check_actuator_names(names: Any) -> tuple[str, ...]:
    """The `actuators` parameter as a tuple of names; ParameterError naming the bad one (each a
    ROS name token, unique, and not a section name such as plant/driver/sim)."""
    if names is None or names == '' or names == []:
        return ()
    if isinstance(names, str) or not all(isinstance(n, str) for n in names):
        raise ParameterError(f'{ACTUATORS_KEY}: expected a list of joint names, got {names!r}')
    seen = set()
    for n in names:
        if not _JOINT_NAME.match(n):
            raise ParameterError(f"{ACTUATORS_KEY}: '{n}' is not a valid joint name (letters, "
                                 'digits and _, starting with a letter)')
        if n in ('plant', 'driver', 'sim'):
            raise ParameterError(f"{ACTUATORS_KEY}: '{n}' is a parameter section, not a joint "
                                 'name')
        if n in seen:
            raise ParameterError(f"{ACTUATORS_KEY}: '{n}' appears twice")
        seen.add(n)
    return tuple(names)


def joint_key(name: str, known_sections: Iterable[str]) -> Optional[tuple[str, str]]:
    """('shoulder', 'plant.r1') for 'shoulder.plant.r1' when plant is a known section, else
    None (an unprefixed or unrelated key)."""
    parts = name.split('.', 2)
    if len(parts) == 3 and parts[1] in tuple(known_sections) and parts[0] not in known_sections:
        return parts[0], f'{parts[1]}.{parts[2]}'
    return None


def split_joint_values(flat: Mapping[str, Any], actuators: Iterable[str],
                       known_sections: Iterable[str] = ('plant', 'driver', 'sim')):
    """(shared, {joint: {name: value}}): the unprefixed values (every joint's defaults) and each
    joint's own `<joint>.<section>.<key>` values. A prefix that is not one of `actuators` is a
    ParameterError naming the key (a typo'd joint would otherwise be ignored)."""
    actuators = tuple(actuators)
    known = tuple(known_sections)
    shared: dict[str, Any] = {}
    own: dict[str, dict[str, Any]] = {j: {} for j in actuators}
    for name, value in flat.items():
        jk = joint_key(name, known)
        if jk is None:
            shared[name] = value
            continue
        joint, key = jk
        if joint not in own:
            have = ', '.join(actuators) if actuators else 'none: the parameter is empty'
            raise ParameterError(f"{name}: '{joint}' is not one of the {ACTUATORS_KEY} "
                                 f'({have})')
        own[joint][key] = value
    return shared, own


def joint_parameter_sets(schema: 'Schema', flat: Mapping[str, Any], sections: Iterable[str],
                         actuators: Iterable[str], loop_keys: Iterable[str] = LOOP_KEYS,
                         origin: Optional[Mapping[str, str]] = None) -> dict[str, dict]:
    """{joint: validated values of `sections`} for the `actuators` of one node: the unprefixed
    values of `flat` are every joint's defaults, `<joint>.<key>` overrides them for that joint.
    A loop-wide key (`loop_keys`: one loop serves every joint) given per joint with another
    value, an unknown or bad per-joint key, or a joint not in `actuators` is a ParameterError
    naming the prefixed key (and, with `origin` {name: section}, the file's section)."""
    sections = tuple(sections)
    shared, own = split_joint_values(flat, actuators, tuple(schema.sections))
    out: dict[str, dict] = {}
    for joint, values in own.items():
        merged = dict(shared)
        merged.update(values)
        try:
            for key in loop_keys:
                if key in values and key.split('.', 1)[0] in sections and \
                        values[key] != shared.get(key, values[key]):
                    raise ParameterError(
                        f'{key}: one loop serves every actuator of this node: set {key}, not '
                        f'per joint')
            out[joint] = schema.validate_set(merged, sections)
        except ParameterError as e:
            key = str(e).split(':', 1)[0]
            if key in values:
                name = f'{joint}.{key}'
                where = f"section '{origin[name]}': " if origin and name in origin else ''
                raise ParameterError(f'{where}{name}{str(e)[len(key):]}') from None
            raise ParameterError(f'joint {joint}: {e}') from None
    return out


def config_file(name: str) -> str:
    """config/<name>: the installed copy (share/dsdm_driver/config), or the source tree's when
    running from a checkout (which may not exist either: the caller checks)."""
    try:
        from ament_index_python.packages import get_package_share_directory
        path = os.path.join(get_package_share_directory('dsdm_driver'), 'config', name)
        if os.path.isfile(path):
            return path
    except Exception:  # noqa: BLE001 - not installed / no ament index: use the source tree
        pass
    here = os.path.dirname(os.path.abspath(__file__))
    return os.path.normpath(os.path.join(here, '..', '..', 'config', name))


def default_parameter_file() -> str:
    """The installed prototype file, or the source tree's when running from a checkout."""
    return config_file('dsdm_prototype.yaml')



SCHEMA = Schema(SPECS, {'plant': 'PlantParams', 'driver': 'DriverParams'},
                (_cross_check, cpu_list_check('driver.cpu_affinity')))
SPEC_BY_NAME: dict[str, ParamSpec] = SCHEMA.by_name
PlantParams = SCHEMA.sections['plant']       # plant.*: the physics (driver's model and sim)
DriverParams = SCHEMA.sections['driver']     # driver.*


def validate_value(name: str, value: Any) -> Any:
    """Check one plant.* or driver.* value (SCHEMA.validate_value)."""
    return SCHEMA.validate_value(name, value)


def validate_set(values: Mapping[str, Any], sections: Iterable[str] = ('plant', 'driver')):
    return SCHEMA.validate_set(values, sections)


def load_parameter_file(path: str, sections: Iterable[str] = ('plant', 'driver'),
                        overrides: Optional[Mapping[str, Any]] = None,
                        node_fqn: Optional[str] = None) -> dict[str, Any]:
    return SCHEMA.load_file(path, sections, overrides, node_fqn)


def plant_params(values: Mapping[str, Any]) -> PlantParams:
    return SCHEMA.view('plant', values)


def driver_params(values: Mapping[str, Any]) -> DriverParams:
    return SCHEMA.view('driver', values)


def load_defaults(path: Optional[str] = None) -> tuple[PlantParams, DriverParams]:
    """(PlantParams, DriverParams) of the prototype file (or `path`)."""
    values = load_parameter_file(path or default_parameter_file())
    return plant_params(values), driver_params(values)
