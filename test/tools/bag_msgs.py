"""Test helper: messages with every field set, built and compared without rclpy.

`typestore()` is rosbags' Jazzy store plus our dsdm_msgs types parsed from the installed .msg
files; `filled(typename, seed)` makes a rosbags message with distinct values in every field;
`cdr(msg)` is rosbags' CDR serialiser (an implementation independent of rclpy and of the mcap
packages); `plain(obj)` turns a message from any of the readers (rclpy, rosbags, mcap_ros2)
into nested dicts / lists of Python values so they can be compared field for field.
"""
from __future__ import annotations

import dataclasses
import functools
import os

import numpy as np
from ament_index_python.packages import get_package_share_directory
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Nodetype

DSDM_TYPES = ['dsdm_msgs/msg/Command', 'dsdm_msgs/msg/State', 'dsdm_msgs/msg/ActuatorFeedback',
              'dsdm_msgs/msg/ActuatorEffort', 'dsdm_msgs/msg/SimTruth']
STD_TYPES = ['sensor_msgs/msg/JointState', 'sensor_msgs/msg/Imu']


@functools.lru_cache(maxsize=None)
def typestore():
    ts = get_typestore(Stores.ROS2_JAZZY)
    share = get_package_share_directory('dsdm_msgs')
    add = {}
    for t in DSDM_TYPES:
        with open(os.path.join(share, 'msg', t.rsplit('/', 1)[1] + '.msg')) as f:
            add.update(get_types_from_msg(f.read(), t))
    ts.register(add)
    return ts


_INT_RANGES = {'int8': 127, 'uint8': 255, 'int16': 32767, 'uint16': 65535, 'int32': 2**31 - 1,
               'uint32': 2**32 - 1, 'int64': 2**63 - 1, 'uint64': 2**64 - 1, 'byte': 255,
               'char': 255}


def _value(kind, seed: int, i: int):
    node, detail = kind
    v = seed * 100 + i + 1
    if node == Nodetype.BASE:
        t = detail[0]
        if t in ('float32', 'float64'):
            return float(v) + 0.25
        if t in _INT_RANGES:
            return v % (_INT_RANGES[t] + 1)
        if t == 'bool':
            return bool((v + seed) % 2)
        if t == 'string':
            return f'text {v}'
        raise AssertionError(f'unhandled base type {t}')
    if node == Nodetype.NAME:
        return filled(detail, seed * 7 + i)
    if node in (Nodetype.ARRAY, Nodetype.SEQUENCE):
        sub, length = detail
        n = length if node == Nodetype.ARRAY else 2
        items = [_value(sub, seed, i * 10 + j) for j in range(n)]
        if sub[0] == Nodetype.BASE and sub[1][0] not in ('string',):
            dtype = {'float32': np.float32, 'float64': np.float64, 'bool': np.bool_}.get(
                sub[1][0], getattr(np, sub[1][0], None) if sub[1][0] not in ('byte', 'char')
                else np.uint8)
            return np.array(items, dtype=dtype)
        return items
    raise AssertionError(f'unhandled node {node}')


def filled(typename: str, seed: int):
    ts = typestore()
    _, fields = ts.fielddefs[typename]
    return ts.types[typename](**{name: _value(kind, seed, i)
                                 for i, (name, kind) in enumerate(fields)})


def cdr(msg) -> bytes:
    return bytes(typestore().serialize_cdr(msg, msg.__msgtype__))


def plain(obj):
    """Nested dict/list of Python scalars from an rclpy, rosbags or mcap_ros2 message."""
    if hasattr(obj, 'get_fields_and_field_types'):          # rclpy
        return {k: plain(getattr(obj, k)) for k in obj.get_fields_and_field_types()}
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):   # rosbags
        return {f.name: plain(getattr(obj, f.name)) for f in dataclasses.fields(obj)
                if not f.name.startswith('__') and not f.name.isupper()}   # not constants
    if hasattr(obj, '__slots__') and not isinstance(obj, (str, bytes)):   # mcap_ros2
        return {k: plain(getattr(obj, k)) for k in obj.__slots__}
    if isinstance(obj, (list, tuple)) or (hasattr(obj, 'tolist') and not np.isscalar(obj)):
        return [plain(x) for x in (obj.tolist() if hasattr(obj, 'tolist') else obj)]
    if hasattr(obj, 'tolist'):   # array.array, numpy scalar
        return obj.tolist()
    if isinstance(obj, (bytes, bytearray)):
        return list(obj)
    return obj


def to_rclpy(value, template):
    """Fill an rclpy message instance `template` from plain(rosbags message) and return it."""
    for name in template.get_fields_and_field_types():
        v = value[name]
        cur = getattr(template, name)
        if isinstance(v, dict):
            to_rclpy(v, cur)
        elif isinstance(v, list) and v and isinstance(v[0], dict):
            T = type(cur[0]) if cur else None
            raise AssertionError(f'sequences of messages not needed here ({name}, {T})')
        else:
            setattr(template, name, v)
    return template
