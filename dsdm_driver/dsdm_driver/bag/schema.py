"""Message definitions and type hashes exactly as rosbag2 (Jazzy) stores them in MCAP.

Schema text (rosbag2_cpp LocalMessageDefinitionSource): the installed `<share>/<pkg>/msg/<T>.msg`
text verbatim, then every dependency once, depth first, each dependency set in sorted order; each
appended dependency is preceded by "\\n", a line of 80 '=' and `MSG: pkg/Type`. Dependencies are
the field types found by rosbag2's regular expression (a field type at the start of a line that
is not a primitive; a bare `Type` means `<same package>/Type`). When no .msg exists the .idl is
used the same way (`IDL: ` headers, schema encoding ros2idl); when the type name is not
understood the schema is empty with encoding "unknown".

Type hash: Jazzy's rosidl installs `<share>/<pkg>/msg/<T>.json` with the RIHS01 hash of the type
description; `type_hash()` reads it (a hash reported by the graph for a live publisher is the
same string and takes precedence in `record`).

No rclpy import here; package share directories come from ament_index_python.
"""
from __future__ import annotations

import functools
import importlib
import json
import os
import re

from ament_index_python.packages import PackageNotFoundError, get_package_share_directory

SEPARATOR = '=' * 80
ENCODING_MSG = 'ros2msg'
ENCODING_IDL = 'ros2idl'
ENCODING_UNKNOWN = 'unknown'

# rosbag2_cpp/local_message_definition_source.cpp, verbatim
_MSG_FIELD_TYPE_REGEX = re.compile(r'(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+')
_IDL_FIELD_TYPE_REGEX = re.compile(r'(?:^|\n)#include\s+(?:"|<)([a-zA-Z0-9_/]+)\.idl(?:"|>)')
_PRIMITIVE_TYPES = frozenset({
    'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16', 'uint16', 'int32',
    'uint32', 'int64', 'uint64', 'string'})
_ROS_NAME = r'[a-zA-Z][a-zA-Z0-9_]*'
_NO_NS = re.compile(rf'^({_ROS_NAME})/({_ROS_NAME})$')
_WITH_NS = re.compile(rf'^({_ROS_NAME})/({_ROS_NAME})/({_ROS_NAME})$')
_MAX_DEPTH = 50


class DefinitionNotFound(Exception):
    """No installed definition file for a type."""


def split_type(type_name: str) -> tuple[str, str, str]:
    """'pkg/msg/Type' or 'pkg/Type' -> (pkg, namespace, Type); ValueError when not a type name."""
    m = _NO_NS.match(type_name)
    if m:
        return m.group(1), 'msg', m.group(2)
    m = _WITH_NS.match(type_name)
    if m:
        return m.group(1), m.group(2), m.group(3)
    raise ValueError(f'not a ROS type name: {type_name!r}')


def _share(pkg: str) -> str:
    try:
        return get_package_share_directory(pkg)
    except (PackageNotFoundError, ValueError, LookupError) as e:
        raise DefinitionNotFound(f'package {pkg!r} is not installed') from e


@functools.lru_cache(maxsize=None)
def _load_spec(type_name: str, fmt: str) -> tuple[str, tuple[str, ...]]:
    """(file text, sorted dependencies) of one definition, like rosbag2's load_message_spec."""
    pkg, ns, name = split_type(type_name)
    path = os.path.join(_share(pkg), ns, name + ('.msg' if fmt == 'msg' else '.idl'))
    try:
        with open(path, 'rb') as f:
            text = f.read().decode('utf-8')
    except OSError as e:
        raise DefinitionNotFound(type_name) from e
    deps = set()
    if fmt == 'msg':
        for m in _MSG_FIELD_TYPE_REGEX.finditer(text):
            t = m.group(1)
            if t in _PRIMITIVE_TYPES:
                continue
            deps.add(t if '/' in t else f'{pkg}/{t}')
    else:
        deps.update(m.group(1) for m in _IDL_FIELD_TYPE_REGEX.finditer(text))
    return text, tuple(sorted(deps))   # std::set<std::string> order


def _delimiter(type_name: str, fmt: str) -> str:
    return f'{SEPARATOR}\n{"MSG" if fmt == "msg" else "IDL"}: {type_name}\n'


def _full_text(root: str, fmt: str) -> str:
    seen: set[str] = set()

    def append(type_name: str, depth: int) -> str:
        if depth <= 0:
            raise RuntimeError(f'reached max recursion depth resolving definition of {root}')
        text, deps = _load_spec(type_name, fmt)
        out = [text]
        for dep in deps:
            if dep not in seen:
                seen.add(dep)
                out.append('\n')
                out.append(_delimiter(dep, fmt))
                out.append(append(dep, depth - 1))
        return ''.join(out)

    return append(root, _MAX_DEPTH)


@functools.lru_cache(maxsize=None)
def message_definition(type_name: str) -> tuple[str, str]:
    """(schema encoding, schema text) for an MCAP Schema record of `type_name`, as rosbag2."""
    try:
        split_type(type_name)
    except ValueError:
        return ENCODING_UNKNOWN, ''
    try:
        return ENCODING_MSG, _full_text(type_name, 'msg')
    except DefinitionNotFound:
        pass
    try:
        return ENCODING_IDL, _delimiter(type_name, 'idl') + _full_text(type_name, 'idl')
    except DefinitionNotFound:
        return ENCODING_UNKNOWN, ''


@functools.lru_cache(maxsize=None)
def type_hash(type_name: str) -> str:
    """RIHS01_... hash of `type_name` from the installed type description JSON, or ''."""
    try:
        pkg, ns, name = split_type(type_name)
    except ValueError:
        return ''
    full = f'{pkg}/{ns}/{name}'
    candidates = [name]
    if ns in ('srv', 'action'):  # service/action parts live in the service's own description
        for suffix in ('_Event', '_Request', '_Response', '_Goal', '_Result', '_Feedback'):
            if name.endswith(suffix):
                candidates.append(name[:-len(suffix)])
    try:
        share = _share(pkg)
    except DefinitionNotFound:
        return ''
    for base in candidates:
        try:
            with open(os.path.join(share, ns, base + '.json'), 'rb') as f:
                desc = json.load(f)
        except (OSError, ValueError):
            continue
        for h in desc.get('type_hashes', []):
            if h.get('type_name') == full:
                return h.get('hash_string', '')
    return ''


def import_type(type_name: str):
    """The Python class of a ROS type name ('pkg/msg/Type'), or None when it is not installed."""
    try:
        pkg, ns, name = split_type(type_name)
        return getattr(importlib.import_module(f'{pkg}.{ns}'), name)
    except (ValueError, ImportError, AttributeError):
        return None


def has_header_first(type_name: str) -> bool:
    """True when the type's first field is a std_msgs/Header (its CDR starts with the stamp)."""
    t = import_type(type_name)
    if t is None or not hasattr(t, 'get_fields_and_field_types'):
        return False
    fields = list(t.get_fields_and_field_types().values())
    return bool(fields) and fields[0] == 'std_msgs/Header'


def full_type_name(type_name: str) -> str:
    """'pkg/Type' -> 'pkg/msg/Type'; full names unchanged."""
    pkg, ns, name = split_type(type_name)
    return f'{pkg}/{ns}/{name}'


SERVICE_EVENT_SUFFIX = '/_service_event'


def is_service_event_topic(topic: str, type_name: str) -> bool:
    """rosbag2_cpp::is_service_event_topic: `<service>/_service_event` of type `pkg/srv/X_Event`."""
    return (topic.endswith(SERVICE_EVENT_SUFFIX) and len(topic) > len(SERVICE_EVENT_SUFFIX)
            and '/srv/' in type_name and type_name.endswith('_Event'))
