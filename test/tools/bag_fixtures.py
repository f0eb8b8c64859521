"""Test helper: bags laid out like the ones rosbag2 itself writes, built with the `mcap` package
directly (not with our BagWriter), following rosbag2's sources:

* rosbag2_storage/yaml.hpp + qos.cpp: metadata.yaml per version (v4..v8: offered_qos_profiles is
  a YAML *string* with the rmw enums as integers; v9: a YAML list with policy names; v7 added
  type_description_hash, v8 ros_distro);
* rosbag2_storage_mcap/mcap_storage.cpp: profile "ros2", schema name = type, encoding ros2msg,
  channel metadata offered_qos_profiles (+ topic_type_hash from Iron on), log_time = receive
  time, publish_time = send time; McapWriterOptions presets: default (chunked, no chunk CRC,
  no compression), "fastwrite" (no chunking), "zstd_fast" (zstd chunks, no chunk CRC);
  read_metadata(): every `rosbag2` Metadata record is decoded in turn, older ones carry only
  {ROS_DISTRO}, newer ones {serialized_metadata};
* rosbag2_cpp local_message_definition_source.cpp: the schema text (we reuse schema.py here,
  whose layout test_bag_format checks against rosbag2's rules independently).

CDR payloads come from rosbags' serializer (an independent implementation), so no rclpy.
"""
from __future__ import annotations

import os

from mcap.writer import CompressionType, IndexType, Writer
from rosbags.typesys import Stores, get_typestore

from dsdm_driver.bag import metadata as md
from dsdm_driver.bag import schema as sc

TS = get_typestore(Stores.ROS2_JAZZY)
EPOCH = 1_690_000_000_000_000_000

# a Humble-era offer as recorded by rosbag2 (rmw ints; Fast DDS reported depth 0, history unknown)
QOS_INT_STRING = ('- history: 3\n  depth: 0\n  reliability: 1\n  durability: 2\n  deadline:\n'
                  '    sec: 9223372036\n    nsec: 854775807\n  lifespan:\n    sec: 9223372036\n'
                  '    nsec: 854775807\n  liveliness: 1\n  liveliness_lease_duration:\n'
                  '    sec: 9223372036\n    nsec: 854775807\n  avoid_ros_namespace_conventions: '
                  'false')
# a Foxy-era best-effort, transient-local offer with Fast DDS's old "infinite"
QOS_FOXY_STRING = ('- history: 1\n  depth: 5\n  reliability: 2\n  durability: 1\n  deadline:\n'
                   '    sec: 2147483647\n    nsec: 4294967295\n  lifespan:\n    sec: 2147483647\n'
                   '    nsec: 4294967295\n  liveliness: 1\n  liveliness_lease_duration:\n'
                   '    sec: 2147483647\n    nsec: 4294967295\n  avoid_ros_namespace_conventions:'
                   ' false')


def string_cdr(text: str) -> bytes:
    return bytes(TS.serialize_cdr(TS.types['std_msgs/msg/String'](data=text),
                                  'std_msgs/msg/String'))


def imu_cdr(x: float) -> bytes:
    T = TS.types
    header = T['std_msgs/msg/Header'](stamp=T['builtin_interfaces/msg/Time'](sec=1, nanosec=2),
                                      frame_id='imu')
    import numpy as np
    q = T['geometry_msgs/msg/Quaternion'](x=x, y=0.0, z=0.0, w=1.0)
    v = T['geometry_msgs/msg/Vector3'](x=x, y=2.0, z=3.0)
    m = T['sensor_msgs/msg/Imu'](header=header, orientation=q,
                                 orientation_covariance=np.zeros(9), angular_velocity=v,
                                 angular_velocity_covariance=np.zeros(9),
                                 linear_acceleration=v,
                                 linear_acceleration_covariance=np.zeros(9))
    return bytes(TS.serialize_cdr(m, 'sensor_msgs/msg/Imu'))


def _schema(w: Writer, type_name: str, text: str | None = None) -> int:
    enc, t = sc.message_definition(type_name)
    if text is not None:
        enc, t = 'ros2msg', text
    return w.register_schema(type_name, enc, t.encode())


def _metadata_yaml(path, version, topics, files, distro=None, storage='mcap'):
    info = md.bag_metadata(topics, files, version=version, ros_distro=distro or 'jazzy')
    info['storage_identifier'] = storage
    if version < 9:
        for t, src in zip(info['topics_with_message_count'], topics):
            t['topic_metadata']['offered_qos_profiles'] = src['qos_string']
    with open(os.path.join(path, 'metadata.yaml'), 'w') as f:
        f.write(md.dump_metadata_file(info))


def humble_v6(path: str) -> dict:
    """A Humble bag: metadata.yaml v6 (custom_data, no type hash, no ros_distro), QoS as an
    integer YAML string; MCAP channel metadata offered_qos_profiles only; a `rosbag2` record
    with only ROS_DISTRO; chunked without CRCs; publish_time = log_time (Humble wrote that)."""
    os.makedirs(path)
    name = os.path.basename(path)
    fname = f'{name}_0.mcap'
    with open(os.path.join(path, fname), 'wb') as f:
        w = Writer(f, compression=CompressionType.NONE, enable_crcs=False,
                   index_types=IndexType.ALL)
        w.start(profile='ros2', library='libmcap 0.8.0')
        w.add_metadata('rosbag2', {'ROS_DISTRO': 'humble'})
        sid = _schema(w, 'std_msgs/msg/String')
        cid = w.register_channel('/chatter', 'cdr', sid, {'offered_qos_profiles': QOS_INT_STRING})
        sid2 = _schema(w, 'sensor_msgs/msg/Imu')
        cid2 = w.register_channel('/imu', 'cdr', sid2, {'offered_qos_profiles': QOS_FOXY_STRING})
        for i in range(20):
            t = EPOCH + i * 50_000_000
            w.add_message(cid, t, string_cdr(f'hello {i}'), t, 0)
            w.add_message(cid2, t + 1000, imu_cdr(float(i)), t + 1000, 0)
        w.finish()
    topics = [{'name': '/chatter', 'type': 'std_msgs/msg/String', 'qos_string': QOS_INT_STRING,
               'message_count': 20},
              {'name': '/imu', 'type': 'sensor_msgs/msg/Imu', 'qos_string': QOS_FOXY_STRING,
               'message_count': 20}]
    files = [md.file_info(fname, EPOCH, EPOCH + 19 * 50_000_000 + 1000, 40)]
    _metadata_yaml(path, 6, topics, files)
    return {'counts': {'/chatter': 20, '/imu': 20}, 'distro': '', 'version': 6}


def iron_v8_zstd(path: str) -> dict:
    """An Iron bag: metadata.yaml v8 (type_description_hash, ros_distro iron; QoS still integer
    strings), zstd chunks without CRC (preset zstd_fast), channel metadata with topic_type_hash,
    a `rosbag2` record with serialized_metadata (v8) written before the summary."""
    os.makedirs(path)
    name = os.path.basename(path)
    fname = f'{name}_0.mcap'
    h = sc.type_hash('std_msgs/msg/String')
    with open(os.path.join(path, fname), 'wb') as f:
        w = Writer(f, compression=CompressionType.ZSTD, enable_crcs=False, chunk_size=512)
        w.start(profile='ros2', library='libmcap 1.1.0')
        sid = _schema(w, 'std_msgs/msg/String')
        cid = w.register_channel('/chatter', 'cdr', sid, {'offered_qos_profiles': QOS_INT_STRING,
                                                          'topic_type_hash': h})
        for i in range(30):
            t = EPOCH + i * 10_000_000
            w.add_message(cid, t, string_cdr(f'iron {i}'), t - 5000, 0)
        topics = [{'name': '/chatter', 'type': 'std_msgs/msg/String',
                   'qos_string': QOS_INT_STRING, 'type_description_hash': h,
                   'message_count': 30}]
        files = [md.file_info(fname, EPOCH, EPOCH + 29 * 10_000_000, 30)]
        inner = md.bag_metadata([dict(t, offered_qos_profiles=md.decode_qos_list(QOS_INT_STRING))
                                 for t in topics], files, version=8, ros_distro='iron')
        inner['topics_with_message_count'][0]['topic_metadata']['offered_qos_profiles'] = \
            QOS_INT_STRING
        w.add_metadata('rosbag2', {'serialized_metadata': md.serialized_metadata(inner)})
        w.finish()
    _metadata_yaml(path, 8, topics, files, distro='iron')
    return {'counts': {'/chatter': 30}, 'distro': 'iron', 'version': 8}


SRV_EVENT_TEXT = ('int64 a\nint64 b\n---\nint64 sum\n')


def jazzy_bare_fastwrite(path: str) -> dict:
    """A bare .mcap as `ros2 bag record -s mcap --storage-preset-profile fastwrite` leaves it
    (no chunks, messages in the data section, no metadata.yaml needed to play it), with three
    `rosbag2` records: an old {ROS_DISTRO}, then two {serialized_metadata} v9 (the last wins,
    as in rosbag2's read_metadata), a topic of a type not installed here, and a service event
    topic whose schema is the .srv text."""
    with open(path, 'wb') as f:
        w = Writer(f, use_chunking=False, compression=CompressionType.NONE)
        w.start(profile='ros2', library='libmcap 1.4.0')
        w.add_metadata('rosbag2', {'ROS_DISTRO': 'humble'})
        q9 = md.channel_qos_string([md.qos_profile(history='unknown', depth=0)])
        sid = _schema(w, 'std_msgs/msg/String')
        cid = w.register_channel('/chatter', 'cdr', sid, {
            'offered_qos_profiles': q9, 'topic_type_hash': sc.type_hash('std_msgs/msg/String')})
        sid2 = _schema(w, 'nonexistent_msgs/msg/Thing', text='float64 x\n')
        cid2 = w.register_channel('/thing', 'cdr', sid2, {'offered_qos_profiles': q9,
                                                          'topic_type_hash': ''})
        sid3 = w.register_schema('example_interfaces/srv/AddTwoInts_Event', 'ros2msg',
                                 SRV_EVENT_TEXT.encode())
        cid3 = w.register_channel('/add/_service_event', 'cdr', sid3,
                                  {'offered_qos_profiles': q9, 'topic_type_hash': ''})
        for i in range(25):
            t = EPOCH + i * 20_000_000
            w.add_message(cid, t, string_cdr(f'bare {i}'), t - 1000, i)
            if i % 5 == 0:
                w.add_message(cid2, t + 10, b'\x00\x01\x00\x00' + bytes(8), t, 0)
        w.add_message(cid3, EPOCH + 1, b'\x00\x01\x00\x00' + bytes(8), EPOCH, 0)
        for distro in ('iron', 'jazzy'):
            info = md.bag_metadata([], [md.file_info(os.path.basename(path), EPOCH,
                                                     EPOCH + 24 * 20_000_000, 31)],
                                   ros_distro=distro)
            w.add_metadata('rosbag2', {'serialized_metadata': md.serialized_metadata(info)})
        w.finish()
    return {'counts': {'/chatter': 25, '/thing': 5, '/add/_service_event': 1},
            'distro': 'jazzy', 'version': 9}


def sqlite_bag(path: str) -> None:
    """A bag directory whose metadata says sqlite3 (not supported: a clear error)."""
    os.makedirs(path)
    with open(os.path.join(path, 'x_0.db3'), 'wb') as f:
        f.write(b'SQLite format 3\x00' + bytes(100))
    _metadata_yaml(path, 5, [], [md.file_info('x_0.db3', 0, 0, 0)], storage='sqlite3')
