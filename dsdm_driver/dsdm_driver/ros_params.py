"""ROS 2 parameters of the DSDM nodes, declared from a schema of `params.py`.

`declare_section_parameters` declares every parameter of the given sections with a descriptor
(description with unit and range, read-only unless the schema says runtime), using the values
of the parameter file as defaults, so `--ros-args -p plant.r1:=...` and `--params-file` both work
and `ros2 param describe` shows units. `RuntimeValidator` checks changes with the same rules
(`params.validate_value` + the cross-key checks) and refuses bad ones with the reason.
Floating-point parameters take integers too (as the YAML files do: `10` for 10.0), so their
descriptors allow dynamic typing; the validator checks and converts the value.
`undeclared_overrides` makes `--params-file` / `-p` as strict as `params_file`: a key of the
node's own sections that it does not declare (a typo) is named and refused; keys of the other
nodes' sections are left to them. `ros_args_error` turns rcl's failure to read a
`--params-file` into one line.
"""
from __future__ import annotations

import os
import re
from typing import Any, Iterable, Mapping

from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                ParameterType, SetParametersResult)

from .params import ParameterError, Schema

_TYPES = {float: ParameterType.PARAMETER_DOUBLE, int: ParameterType.PARAMETER_INTEGER,
          bool: ParameterType.PARAMETER_BOOL, str: ParameterType.PARAMETER_STRING}


def descriptor(spec) -> ParameterDescriptor:
    d = ParameterDescriptor(name=spec.name, type=_TYPES[spec.kind],
                            description=spec.describe(), read_only=not spec.runtime,
                            dynamic_typing=spec.kind is float)
    # ROS ranges are closed; open lower bounds are enforced by the validator instead.
    if spec.kind is float and spec.low is not None and spec.high is not None:
        d.floating_point_range = [FloatingPointRange(from_value=float(spec.low),
                                                     to_value=float(spec.high), step=0.0)]
    elif spec.kind is int and spec.low is not None and spec.high is not None \
            and spec.high < (1 << 62):
        d.integer_range = [IntegerRange(from_value=int(spec.low), to_value=int(spec.high),
                                        step=1)]
    if spec.choices:
        d.additional_constraints = 'one of: ' + ', '.join(spec.choices)
    return d


def declare_section_parameters(node, schema: Schema, sections: Iterable[str],
                               defaults: Mapping[str, Any]):
    """Declare all parameters of `sections` of `schema`; return the validated {name: value}
    in force.

    Raises ParameterError (naming the key) if an override given on the command line or in a
    --params-file is invalid.
    """
    sections = tuple(sections)
    values = {}
    for spec in schema.section_specs(sections):
        p = node.declare_parameter(spec.name, defaults[spec.name], descriptor(spec))
        values[spec.name] = p.value
    return schema.validate_set(values, sections)


class RuntimeValidator:
    """on_set_parameters callback: validate changes against the schema and the other values."""

    def __init__(self, schema: Schema, current: Mapping[str, Any], sections: Iterable[str],
                 on_change=None):
        self.schema = schema
        self.current = dict(current)
        self.sections = tuple(sections)
        self.on_change = on_change   # called with the new full {name: value} once accepted

    def __call__(self, parameters) -> SetParametersResult:
        proposed = dict(self.current)
        try:
            for p in parameters:
                spec = self.schema.by_name.get(p.name)
                if spec is None or spec.section not in self.sections:
                    continue  # not ours (use_sim_time, etc.)
                if not spec.runtime:
                    raise ParameterError(f'{p.name}: read-only at runtime (restart the node, or '
                                         'reconfigure it through its lifecycle)')
                proposed[p.name] = self.schema.validate_value(p.name, p.value)
            proposed = self.schema.validate_set(proposed, self.sections)
        except ParameterError as e:
            return SetParametersResult(successful=False, reason=str(e))
        self.current = proposed
        if self.on_change is not None:
            self.on_change(proposed)
        return SetParametersResult(successful=True)


# Parameters every node has, or that ROS itself reads (never "undeclared")
_ROS_KEYS = ('use_sim_time', 'params_file', 'start_type_description_service')


def undeclared_overrides(node, sections: Iterable[str]) -> list[str]:
    """The names given to this node (--params-file sections matching it, -p) that it does not
    declare: keys of its own `sections` and keys outside any section. Call after declaring."""
    sections = tuple(sections)
    out = []
    for name in node._parameter_overrides:
        if name in _ROS_KEYS or name.startswith('qos_overrides.') or node.has_parameter(name):
            continue
        section = name.split('.', 1)[0] if '.' in name else None
        if section is None or section in sections:
            out.append(name)
    return sorted(out)


def ros_args_error(argv, error: Exception) -> str:
    """One line for an RCLInvalidROSArgsError of rclpy.init / remove_ros_args."""
    args = list(argv)
    for i, a in enumerate(args[:-1]):
        if a == '--params-file':
            path = args[i + 1]
            if not os.path.isfile(path):
                return f'--params-file {path}: parameter file not found'
            text = str(error)
            m = re.search(r"Error: (.*?)(, at /|$)", text)
            return (f'--params-file {path}: not a valid ROS 2 parameter file'
                    + (f' ({m.group(1)})' if m else ''))
    return f'invalid ROS arguments: {error}'

