"""ROS 2 parameters of the DSDM nodes, declared from a schema of `params.py`.

`declare_section_parameters` declares every parameter of the given sections with a descriptor
(description with unit and range, read-only unless the schema says runtime), using the values
of the parameter file as defaults, so `--ros-args -p plant.r1:=...` and `--params-file` both work
and `ros2 param describe` shows units. `RuntimeValidator` checks changes with the same rules
(`params.validate_value` + the cross-key checks) and refuses bad ones with the reason.
Floating-point parameters take integers too (as the YAML files do: `10` for 10.0), so their
descriptors allow dynamic typing; the validator checks and converts the value.
`undeclared_overrides` makes `--params-file` / `-p` as strict as `params_file`: a key of the
node's own sections that it does not declare (a typo) is named and refused, with the section and
file it came from; keys of the other nodes' sections are left to them. `ros_args_error` turns
rcl's failure to read a `--params-file` into one line naming the section.

Node sections (issue 13, params.py): the defaults a node declares are the sections of its
`params_file` that match its fully qualified name, in file order, exactly as rcl/rclpy apply
`--params-file` (rclpy filters those itself). A `params_file` with no section for the node is an
error (it is the node's only source of values); a `--params-file` with none is only a warning
naming the node and the sections seen (one file describing a whole robot is normal, and
`--params-file` only overrides). The `--params-file` paths are read from the process's
`--ros-args` (sys.argv, what our executables give rclpy.init).
"""
from __future__ import annotations

import os
import re
import sys
from typing import Any, Iterable, Mapping, Optional

from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                ParameterType, SetParametersResult)

from .params import ParameterError, Schema, matching_sections, parse_parameter_file

_TYPES = {float: ParameterType.PARAMETER_DOUBLE, int: ParameterType.PARAMETER_INTEGER,
          bool: ParameterType.PARAMETER_BOOL, str: ParameterType.PARAMETER_STRING}


def descriptor(spec, name: Optional[str] = None) -> ParameterDescriptor:
    """The ROS descriptor of a spec (`name`: the declared name when it differs, e.g. a joint's
    'elbow.plant.r1')."""
    d = ParameterDescriptor(name=name or spec.name, type=_TYPES[spec.kind],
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


def node_file_values(node, schema: Schema, sections: Iterable[str]) -> dict[str, Any]:
    """The validated values of the node's `params_file` for `sections`: the file's sections
    that match the node's fully qualified name, in file order (ParameterError naming the file,
    the section and the key; or the node and the sections seen when none matches)."""
    path = node.get_parameter('params_file').value
    return schema.load_file(path, tuple(sections), node_fqn=node.get_fully_qualified_name())


def declare_section_parameters(node, schema: Schema, sections: Iterable[str],
                               defaults: Optional[Mapping[str, Any]] = None):
    """Declare all parameters of `sections` of `schema`; return the validated {name: value}
    in force.

    The declared defaults are the node's `params_file` sections matching the node
    (node_file_values) when the node has a `params_file` parameter; `defaults` only otherwise.
    The --params-file files of the command line are checked like params_file (check_params_files).
    Raises ParameterError (naming the key) if the file or an override given on the command line
    or in a --params-file is invalid.
    """
    sections = tuple(sections)
    if node.has_parameter('params_file'):
        defaults = node_file_values(node, schema, sections)
    elif defaults is None:
        raise ValueError('declare_section_parameters: no params_file parameter and no defaults')
    check_params_files(node)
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


def params_files(argv: Optional[Iterable[str]] = None) -> list[str]:
    """The `--params-file` paths among the ROS arguments of `argv` (default sys.argv): those in
    a `--ros-args` block (up to `--` or the end), in order, as rcl reads them."""
    args = list(sys.argv if argv is None else argv)
    out, ros, i = [], False, 0
    while i < len(args):
        a = args[i]
        if a == '--ros-args':
            ros = True
        elif a == '--':
            ros = False
        elif ros and a == '--params-file' and i + 1 < len(args):
            out.append(args[i + 1])
            i += 1
        i += 1
    return out


def check_params_files(node, argv: Optional[Iterable[str]] = None) -> None:
    """The --params-file files given to this process, read as params_file is: a file that is
    not a ROS 2 parameter file (a section without `ros__parameters`, which rcl lets through
    silently) raises ParameterError naming the section; a file with no section matching this
    node is logged as a warning naming the node and the sections seen (the file may describe
    other nodes of the robot: normal)."""
    fqn = node.get_fully_qualified_name()
    for path in params_files(argv):
        try:
            sections = parse_parameter_file(path)
        except ParameterError as e:
            raise ParameterError(f'--params-file {e}') from None
        if not matching_sections(sections, fqn):
            node.get_logger().warning(
                f'--params-file {path}: no section matches this node ({fqn}); sections: '
                + ', '.join(repr(s.pattern) for s in sections) + ' (ignored here)')


def _override_origin(node, argv=None) -> dict[str, str]:
    """{parameter name: "section 'S' of FILE"} for the --params-file sections that match the
    node (the last one setting a name wins, as in rcl)."""
    fqn = node.get_fully_qualified_name()
    origin: dict[str, str] = {}
    for path in params_files(argv):
        try:
            sections = matching_sections(parse_parameter_file(path), fqn)
        except ParameterError:
            continue
        for sec in sections:
            origin.update(dict.fromkeys(sec.values, f"section '{sec.pattern}' of {path}"))
    return origin


def undeclared_overrides(node, sections: Iterable[str]) -> list[str]:
    """The names given to this node (--params-file sections matching it, -p) that it does not
    declare: keys of its own `sections` and keys outside any section, each followed by the
    section and file it came from when it came from a --params-file (for the error message:
    "driver.w_epss (section '/**' of robot.yaml)"). Call after declaring."""
    sections = tuple(sections)
    out = []
    for name in node._parameter_overrides:
        if name in _ROS_KEYS or name.startswith('qos_overrides.') or node.has_parameter(name):
            continue
        section = name.split('.', 1)[0] if '.' in name else None
        if section is None or section in sections:
            out.append(name)
    if not out:
        return []
    origin = _override_origin(node)
    return [f'{n} ({origin[n]})' if n in origin else n for n in sorted(out)]


def ros_args_error(argv, error: Exception) -> str:
    """One line for an RCLInvalidROSArgsError of rclpy.init / remove_ros_args: a missing
    --params-file, or the reason (naming the section) a --params-file is not valid."""
    paths = params_files(argv)
    for path in paths:
        if not os.path.isfile(path):
            return f'--params-file {path}: parameter file not found'
    for path in paths:
        try:
            parse_parameter_file(path)
        except ParameterError as e:
            return f'--params-file {e}'
    text = str(error)
    f = re.search(r"'--params-file (.*?)'", text)     # rcl: "Couldn't parse params file: '...'"
    if f or (paths and 'params file' in text):
        m = re.search(r"Error: (.*?)(, at /|$)", text)
        return (f'--params-file {f.group(1) if f else paths[0]}: not a valid ROS 2 parameter '
                'file' + (f' ({m.group(1)})' if m else ''))
    return f'invalid ROS arguments: {error}'
