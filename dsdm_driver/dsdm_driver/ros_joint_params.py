"""ROS 2 parameters of a node that hosts several actuators (issue 13), from a schema.

The node declares `actuators` (a string array: its joints; none = one unnamed actuator, exactly
the node of before) and, for each joint, `<joint>.<section>.<key>` beside the unprefixed
`<section>.<key>` (every joint's defaults), all with the spec's descriptors, so
`-p elbow.sim.scenario:=stiff_object` and a `--params-file` with `elbow: {plant: {r1: 30.0}}`
work and `ros2 param describe` shows units. A joint's values are the unprefixed ones overlaid
with its own (params.joint_parameter_sets), from the node's `params_file` sections and then the
-p / --params-file overrides; keys one loop serves for every joint (`loop_keys`) may not differ
per joint and are not declared per joint. A per-joint key of a joint that is not one of
`actuators` (`elbw.sim.seed`) is refused by name, like any unknown key
(dsdm_driver/ros_params.undeclared_overrides).

Generic over the schema (dsdm_driver/ros_params.py's helpers are used unchanged); the sim node
uses it with sim_params.SCHEMA, ('plant', 'sim') and SIM_LOOP_KEYS.
"""
from __future__ import annotations

from typing import Any, Iterable, Mapping

from rcl_interfaces.msg import ParameterDescriptor, ParameterType, SetParametersResult

from . import ros_params
from .params import (ACTUATORS_KEY, ParameterError, Schema, check_actuator_names,
                                joint_key, joint_parameter_sets, read_parameter_file,
                                split_joint_values)

__all__ = ['declare_actuators', 'declare_joint_parameters', 'joint_descriptor',
           'undeclared_joint_overrides', 'JointRuntimeValidator', 'refuse_shared_runtime']


def declare_actuators(node, description: str) -> tuple[str, ...]:
    """Declare the read-only parameter `actuators` (a string array: the joints the node hosts)
    and return it checked (params.check_actuator_names). Its default is the `actuators` of the
    node's `params_file` sections, else none (left unset: rclpy types an empty list as a byte
    array); -p / --params-file override it. ParameterError naming the key (and the file's
    section) when it is not a list of joint names."""
    path = node.get_parameter('params_file').value if node.has_parameter('params_file') else ''
    default = None
    if path:
        origin: dict[str, str] = {}
        flat = read_parameter_file(path, node.get_fully_qualified_name(), origin)
        try:
            default = list(check_actuator_names(flat.get(ACTUATORS_KEY))) or None
        except ParameterError as e:
            raise ParameterError(f"{path}: section '{origin[ACTUATORS_KEY]}': {e}") from None
    d = ParameterDescriptor(name=ACTUATORS_KEY, type=ParameterType.PARAMETER_STRING_ARRAY,
                            description=description, read_only=True,
                            # checked below (a clear error for `-p actuators:=a`), and unset
                            # or `[]` (a byte array to rclpy) is "none"
                            dynamic_typing=True)
    value = node.declare_parameter(ACTUATORS_KEY, default, d).value
    return check_actuator_names(list(value) if isinstance(value, (list, tuple)) else value)


def joint_descriptor(spec, joint: str) -> ParameterDescriptor:
    """The descriptor of `<joint>.<spec.name>`: the spec's, named with the prefix."""
    return ros_params.descriptor(spec, f'{joint}.{spec.name}')


def declare_joint_parameters(node, schema: Schema, sections: Iterable[str],
                             actuators: Iterable[str], loop_keys: Iterable[str] = ()):
    """For a node with `actuators`: declare the unprefixed parameters of `sections` (every
    joint's defaults) and each joint's `<joint>.<section>.<key>` (all but `loop_keys`, one value
    for the whole node); return (the validated unprefixed values, {joint: its validated
    values}).

    Raises ParameterError naming the (prefixed) key, with the file and section it came from
    when it came from the params_file, or the --params-file section: a bad value, a per-joint
    key of a joint that is not one of `actuators` (`elbw.sim.seed`), a loop-wide key that
    differs per joint."""
    sections = tuple(sections)
    actuators = tuple(actuators)
    loop_keys = tuple(loop_keys)
    path = node.get_parameter('params_file').value
    origin: dict[str, str] = {}
    flat = read_parameter_file(path, node.get_fully_qualified_name(), origin)
    overrides = {name: p.value for name, p in node._parameter_overrides.items()}
    for name in overrides:
        origin.pop(name, None)
    flat.update(overrides)
    flat[ACTUATORS_KEY] = list(actuators)
    try:
        shared, _ = split_joint_values(flat, actuators, tuple(schema.sections))
        shared = schema.validate_set(shared, sections)
        joints = joint_parameter_sets(schema, flat, sections, actuators, loop_keys, origin)
    except ParameterError as e:
        text = str(e)
        key = text.split(':', 1)[0]
        if text.startswith('section '):                    # joint_parameter_sets: from the file
            raise ParameterError(f'{path}: {text}') from None
        if key in origin:
            raise ParameterError(f"{path}: section '{origin[key]}': {text}") from None
        where = ros_params._override_origin(node).get(key)   # a --params-file, else -p
        raise ParameterError(f'{text} ({where})' if where else text) from None
    ros_params.check_params_files(node)
    specs = schema.section_specs(sections)
    for spec in specs:
        node.declare_parameter(spec.name, shared[spec.name], ros_params.descriptor(spec))
    for joint in actuators:
        values = joints[joint]
        for spec in specs:
            if spec.name not in loop_keys:
                node.declare_parameter(f'{joint}.{spec.name}', values[spec.name],
                                       joint_descriptor(spec, joint))
    return shared, joints


def undeclared_joint_overrides(node, sections: Iterable[str], actuators: Iterable[str],
                               loop_keys: Iterable[str] = ()) -> list[str]:
    """ros_params.undeclared_overrides plus the per-joint keys of `sections` given to the node
    that it does not declare (`elbw.sim.seed`, or any with no actuators), except a joint's
    loop-wide key (not declared per joint; joint_parameter_sets checked it equals the
    node's)."""
    sections = tuple(sections)
    actuators = tuple(actuators)
    loop_keys = tuple(loop_keys)
    out = ros_params.undeclared_overrides(node, sections)
    extra = []
    for name in node._parameter_overrides:
        jk = joint_key(name, sections)
        if jk is None or node.has_parameter(name) or (jk[0] in actuators and jk[1] in loop_keys):
            continue
        extra.append(name)
    if extra:
        origin = ros_params._override_origin(node)
        out += [f'{n} ({origin[n]})' if n in origin else n for n in sorted(extra)]
    return out


class _Renamed:
    __slots__ = ('name', 'value')

    def __init__(self, name, value):
        self.name = name
        self.value = value


class JointRuntimeValidator:
    """on_set_parameters callback for one joint's parameters (`<joint>.<section>.<key>`): a
    ros_params.RuntimeValidator of the joint's values, given the names without the prefix; its
    reasons name the prefixed parameter. Changes of other names pass through."""

    def __init__(self, joint: str, schema: Schema, current: Mapping[str, Any],
                 sections: Iterable[str], on_change=None):
        self.prefix = f'{joint}.'
        self.validator = ros_params.RuntimeValidator(schema, current, sections, on_change)

    def __call__(self, parameters) -> SetParametersResult:
        n = len(self.prefix)
        mine = [_Renamed(p.name[n:], p.value) for p in parameters
                if p.name.startswith(self.prefix)]
        if not mine:
            return SetParametersResult(successful=True)
        result = self.validator(mine)
        if not result.successful:
            result.reason = self.prefix + result.reason
        return result


def refuse_shared_runtime(schema: Schema, sections: Iterable[str], actuators: Iterable[str],
                          loop_keys: Iterable[str] = (), loop_runtime: bool = True):
    """on_set_parameters callback of a node with actuators: a runtime change of an unprefixed
    per-joint key (`sim.effort_timeout`: the joints' defaults, read at start) is refused, naming
    the per-joint parameters to set instead; loop-wide keys pass (the node applies them), or
    with loop_runtime False are refused too (read once at start-up)."""
    sections = tuple(sections)
    actuators = tuple(actuators)
    loop_keys = tuple(loop_keys)

    def check(parameters) -> SetParametersResult:
        for p in parameters:
            spec = schema.by_name.get(p.name)
            if spec is None or spec.section not in sections or not spec.runtime:
                continue        # not ours, or refused as read-only anyway
            if p.name in loop_keys:
                if loop_runtime:
                    continue    # the loop's: the node applies it
                return SetParametersResult(
                    successful=False,
                    reason=f'{p.name}: one loop serves the actuators {", ".join(actuators)}: '
                           'read at start-up (restart the node, or reconfigure it)')
            return SetParametersResult(
                successful=False,
                reason=f'{p.name}: this node hosts the actuators {", ".join(actuators)}: set '
                       f'<joint>.{p.name} (e.g. {actuators[0]}.{p.name}); the unprefixed value '
                       'is only their default at start')
        return SetParametersResult(successful=True)
    return check
