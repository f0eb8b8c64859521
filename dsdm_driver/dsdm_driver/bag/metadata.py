"""rosbag2 metadata.yaml (versions 4..9) and QoS profile encoding, as rosbag2_storage (Jazzy).

A QoS profile here is a plain dict with rosbag2's keys, in its order: history, depth,
reliability, durability, deadline {sec, nsec}, lifespan, liveliness, liveliness_lease_duration,
avoid_ros_namespace_conventions. `normalize_qos` accepts both encodings rosbag2 ever wrote and
returns the v9 one (policy names as strings: keep_last, reliable, volatile, automatic, ...):
- v9 (Jazzy): `offered_qos_profiles` is a YAML list in metadata.yaml and a YAML string in the MCAP
  channel metadata, policies as the rmw strings;
- v4..v8: a YAML string (in both places) with the policies as rmw enum integers; Foxy's
  "infinite" durations ({2147483647, 4294967295} and friends) mean infinite.

metadata.yaml layout (rosbag2_storage/yaml.hpp): rosbag2_bagfile_information: version,
storage_identifier, duration {nanoseconds}, starting_time {nanoseconds_since_epoch},
message_count, topics_with_message_count [{topic_metadata {name, type, serialization_format,
offered_qos_profiles, type_description_hash (v7+)}, message_count}], compression_format,
compression_mode, relative_file_paths, files [{path, starting_time, duration, message_count}]
(v5+), custom_data (v6+), ros_distro (v8+).
No rclpy import here.
"""
from __future__ import annotations

import yaml

VERSION = 9
ROS_DISTRO = 'jazzy'
STORAGE_ID = 'mcap'

# rmw enum values (rmw/types.h) and rmw_qos_*_policy_to_str names
HISTORY = {0: 'system_default', 1: 'keep_last', 2: 'keep_all', 3: 'unknown'}
RELIABILITY = {0: 'system_default', 1: 'reliable', 2: 'best_effort', 3: 'unknown',
               4: 'best_available'}
DURABILITY = {0: 'system_default', 1: 'transient_local', 2: 'volatile', 3: 'unknown',
              4: 'best_available'}
LIVELINESS = {0: 'system_default', 1: 'automatic', 2: 'manual_by_node', 3: 'manual_by_topic',
              4: 'unknown', 5: 'best_available'}
_POLICIES = {'history': HISTORY, 'reliability': RELIABILITY, 'durability': DURABILITY,
             'liveliness': LIVELINESS}
_TIMES = ('deadline', 'lifespan', 'liveliness_lease_duration')

INFINITE_NS = 0x7FFFFFFFFFFFFFFF          # RMW_DURATION_INFINITE = {9223372036, 854775807}
_FOXY_INFINITES = {(0x7FFFFFFF, 0xFFFFFFFF), (0x7FFFFFFF, 0x7FFFFFFF),
                   divmod(0x7FFFFFFFFFFFFFFF, 1_000_000_000)}
NO_MESSAGES_START_NS = 0x7FFFFFFFFFFFFFFF  # rosbag2's starting_time before the first message


class MetadataError(ValueError):
    """metadata.yaml (or a rosbag2 metadata record) that cannot be understood."""


def time_dict(ns: int) -> dict:
    return {'sec': int(ns) // 1_000_000_000, 'nsec': int(ns) % 1_000_000_000}


def time_ns(d) -> int:
    sec, nsec = int(d['sec']), int(d['nsec'])
    if (sec, nsec) in _FOXY_INFINITES:
        return INFINITE_NS
    return sec * 1_000_000_000 + nsec


def qos_profile(history='keep_last', depth=10, reliability='reliable', durability='volatile',
                deadline_ns=INFINITE_NS, lifespan_ns=INFINITE_NS, liveliness='automatic',
                liveliness_lease_duration_ns=INFINITE_NS,
                avoid_ros_namespace_conventions=False) -> dict:
    """A v9 QoS dict from policy names (or rmw ints) and durations in ns."""
    return normalize_qos({
        'history': history, 'depth': depth, 'reliability': reliability,
        'durability': durability, 'deadline': time_dict(deadline_ns),
        'lifespan': time_dict(lifespan_ns), 'liveliness': liveliness,
        'liveliness_lease_duration': time_dict(liveliness_lease_duration_ns),
        'avoid_ros_namespace_conventions': avoid_ros_namespace_conventions})


def _policy(key: str, value) -> str:
    names = _POLICIES[key]
    if isinstance(value, bool):
        raise MetadataError(f'QoS {key}: {value!r} is not a policy')
    if isinstance(value, int):
        return names.get(value, 'unknown')
    s = str(value).strip().lower()
    try:                       # an integer written as a string
        return names.get(int(s), 'unknown')
    except ValueError:
        pass
    if s.startswith('rmw_qos_policy_'):
        s = s.split('_', 4)[-1]
    return s if s in names.values() else 'unknown'


def normalize_qos(profile: dict) -> dict:
    """One profile from any rosbag2 version (ints or strings) -> the v9 dict."""
    if not isinstance(profile, dict):
        raise MetadataError(f'QoS profile is not a mapping: {profile!r}')
    try:
        out = {'history': _policy('history', profile.get('history', 'unknown')),
               'depth': int(profile.get('depth', 0)),
               'reliability': _policy('reliability', profile.get('reliability', 'unknown')),
               'durability': _policy('durability', profile.get('durability', 'unknown'))}
        for key in ('deadline', 'lifespan'):
            out[key] = time_dict(time_ns(profile[key])) if key in profile else time_dict(0)
        out['liveliness'] = _policy('liveliness', profile.get('liveliness', 'unknown'))
        out['liveliness_lease_duration'] = time_dict(time_ns(
            profile['liveliness_lease_duration'])) if 'liveliness_lease_duration' in profile \
            else time_dict(0)
        out['avoid_ros_namespace_conventions'] = bool(
            profile.get('avoid_ros_namespace_conventions', False))
    except (KeyError, TypeError, ValueError) as e:
        raise MetadataError(f'bad QoS profile {profile!r}: {e}') from None
    return out


def decode_qos_list(value) -> list[dict]:
    """offered_qos_profiles as found in metadata.yaml or MCAP channel metadata (YAML list, YAML
    string of a list, '' or None) -> list of v9 dicts."""
    if value is None or value == '':
        return []
    if isinstance(value, str):
        try:
            value = yaml.safe_load(value)
        except yaml.YAMLError as e:
            why = ' '.join(str(e).split())
            raise MetadataError(f'offered_qos_profiles is not YAML: {why}') from None
        if value is None:
            return []
    if not isinstance(value, list):
        raise MetadataError(f'offered_qos_profiles is not a list: {value!r}')
    return [normalize_qos(p) for p in value]


def _encode_profile(p: dict, version: int) -> dict:
    p = normalize_qos(p)
    if version >= 9:
        return p
    ints = {}
    for key, value in p.items():
        if key in _POLICIES:
            inv = {v: k for k, v in _POLICIES[key].items()}
            ints[key] = inv[value]
        else:
            ints[key] = value
    return ints


def encode_qos_list(profiles: list[dict], version: int = VERSION):
    """The metadata.yaml value: a list of dicts (v9) or a YAML string with ints (v4..v8)."""
    items = [_encode_profile(p, version) for p in profiles]
    if version >= 9:
        return items
    return dump_yaml(items).rstrip('\n') if items else ''


def channel_qos_string(profiles: list[dict], version: int = VERSION) -> str:
    """The MCAP channel metadata value `offered_qos_profiles` (always a YAML string)."""
    items = [_encode_profile(p, version) for p in profiles]
    return dump_yaml(items).rstrip('\n') if items else ''


# ---- YAML in rosbag2's (yaml-cpp) block style -------------------------------------------------

class _Dumper(yaml.SafeDumper):
    def increase_indent(self, flow=False, indentless=False):   # lists indented under their key
        return super().increase_indent(flow, False)


def _none(dumper, _):
    return dumper.represent_scalar('tag:yaml.org,2002:null', '~')


def _str(dumper, s):
    if s == '':
        return dumper.represent_scalar('tag:yaml.org,2002:str', '', style='"')
    if '\n' in s:
        return dumper.represent_scalar('tag:yaml.org,2002:str', s, style='"')
    return dumper.represent_scalar('tag:yaml.org,2002:str', s)


_Dumper.add_representer(type(None), _none)
_Dumper.add_representer(str, _str)


def dump_yaml(obj) -> str:
    return yaml.dump(obj, Dumper=_Dumper, default_flow_style=False, sort_keys=False,
                     allow_unicode=True, width=1 << 30)


# ---- bag metadata ------------------------------------------------------------------------------

def file_info(path: str, start_ns: int, end_ns: int, count: int) -> dict:
    return {'path': path,
            'starting_time': {'nanoseconds_since_epoch': int(start_ns if count else
                                                              NO_MESSAGES_START_NS)},
            'duration': {'nanoseconds': int(end_ns - start_ns) if count else 0},
            'message_count': int(count)}


def bag_metadata(topics: list[dict], files: list[dict], version: int = VERSION,
                 ros_distro: str = ROS_DISTRO, custom_data: dict | None = None) -> dict:
    """The mapping under `rosbag2_bagfile_information`.

    topics: [{name, type, serialization_format, offered_qos_profiles (v9 dicts),
              type_description_hash, message_count}]
    files:  [file_info(...)] in order.
    """
    counted = [f for f in files if f['message_count']]
    if counted:
        start = min(f['starting_time']['nanoseconds_since_epoch'] for f in counted)
        end = max(f['starting_time']['nanoseconds_since_epoch'] + f['duration']['nanoseconds']
                  for f in counted)
    else:
        start, end = NO_MESSAGES_START_NS, NO_MESSAGES_START_NS
    twmc = []
    for t in topics:
        tm = {'name': t['name'], 'type': t['type'],
              'serialization_format': t.get('serialization_format', 'cdr'),
              'offered_qos_profiles': encode_qos_list(t.get('offered_qos_profiles', []),
                                                      version)}
        if version >= 7:
            tm['type_description_hash'] = t.get('type_description_hash', '')
        twmc.append({'topic_metadata': tm, 'message_count': int(t.get('message_count', 0))})
    md = {'version': version, 'storage_identifier': STORAGE_ID,
          'duration': {'nanoseconds': int(end - start)},
          'starting_time': {'nanoseconds_since_epoch': int(start)},
          'message_count': sum(int(f['message_count']) for f in files),
          'topics_with_message_count': twmc,
          'compression_format': '', 'compression_mode': '',
          'relative_file_paths': [f['path'] for f in files]}
    if version >= 5:
        md['files'] = files
    if version >= 6:
        md['custom_data'] = dict(custom_data) if custom_data else None
    if version >= 8:
        md['ros_distro'] = ros_distro
    return md


def dump_metadata_file(md: dict) -> str:
    """Text of metadata.yaml."""
    return dump_yaml({'rosbag2_bagfile_information': md})


def serialized_metadata(md: dict) -> str:
    """Value of `serialized_metadata` in the MCAP `rosbag2` metadata record (the inner mapping)."""
    return dump_yaml(md)


REQUIRED_KEYS_V9 = ('version', 'storage_identifier', 'duration', 'starting_time',
                    'message_count', 'topics_with_message_count', 'compression_format',
                    'compression_mode', 'relative_file_paths', 'files', 'custom_data',
                    'ros_distro')


def parse_metadata(text: str, source: str = 'metadata.yaml', wrapped: bool = True) -> dict:
    """Parse metadata.yaml (wrapped=True) or a serialized_metadata string -> normalized dict:
    {version, storage_identifier, starting_time_ns, duration_ns, message_count,
     relative_file_paths, files [{path, starting_time_ns, duration_ns, message_count}],
     topics [{name, type, serialization_format, offered_qos_profiles (v9), type_description_hash,
              message_count}], custom_data, ros_distro, compression_format, compression_mode}."""
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as e:
        why = ' '.join(str(e).split())
        raise MetadataError(f'{source}: not YAML ({why})') from None
    if wrapped:
        if not isinstance(doc, dict) or 'rosbag2_bagfile_information' not in doc:
            raise MetadataError(f'{source}: no rosbag2_bagfile_information mapping')
        doc = doc['rosbag2_bagfile_information']
    if not isinstance(doc, dict):
        raise MetadataError(f'{source}: metadata is not a mapping')
    try:
        version = int(doc['version'])
        if version > VERSION:
            raise MetadataError(f'{source}: metadata version {version} is newer than {VERSION}')
        topics = []
        for x in doc.get('topics_with_message_count') or []:
            tm = x['topic_metadata']
            qos = tm.get('offered_qos_profiles', '') if version >= 4 else ''
            topics.append({'name': tm['name'], 'type': tm['type'],
                           'serialization_format': tm.get('serialization_format', 'cdr'),
                           'offered_qos_profiles': decode_qos_list(qos),
                           'type_description_hash': tm.get('type_description_hash', '') or '',
                           'message_count': int(x.get('message_count', 0))})
        files = []
        for f in doc.get('files') or []:
            files.append({'path': str(f['path']),
                          'starting_time_ns': int(f['starting_time']['nanoseconds_since_epoch']),
                          'duration_ns': int(f['duration']['nanoseconds']),
                          'message_count': int(f['message_count'])})
        return {
            'version': version,
            'storage_identifier': str(doc.get('storage_identifier', '')),
            'starting_time_ns': int(doc['starting_time']['nanoseconds_since_epoch']),
            'duration_ns': int(doc['duration']['nanoseconds']),
            'message_count': int(doc['message_count']),
            'relative_file_paths': [str(p) for p in doc.get('relative_file_paths') or []],
            'files': files,
            'topics': topics,
            'custom_data': doc.get('custom_data') or {},
            'ros_distro': str(doc.get('ros_distro') or ''),
            'compression_format': str(doc.get('compression_format') or ''),
            'compression_mode': str(doc.get('compression_mode') or ''),
        }
    except MetadataError:
        raise
    except (KeyError, TypeError, ValueError) as e:
        raise MetadataError(f'{source}: missing or bad key {e}') from None
