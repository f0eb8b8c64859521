"""Bag format, unit tier (no rclpy, no processes): schema text and type hashes as rosbag2 stores
them, QoS and metadata.yaml encodings of every version, BagWriter output read back by our reader
and by two independent readers (rosbags AnyReader, mcap-ros2-support DecoderFactory), splitting,
truncated and corrupt files, and bags laid out like rosbag2's own (tools/bag_fixtures.py)."""
import json
import os
import re
import time
from pathlib import Path

import pytest
import yaml
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.highlevel import AnyReader
from rosbags.rosbag2.metadata import parse_qos

from dsdm_driver.bag import metadata as md
from dsdm_driver.bag import schema as sc
from dsdm_driver.bag.info import format_info
from dsdm_driver.bag.reader import BagError, open_bag
from dsdm_driver.bag.writer import BagWriteError, BagWriter
from tools import bag_fixtures as fx
from tools.bag_msgs import DSDM_TYPES, STD_TYPES, cdr, filled, plain, typestore

SEP = '=' * 80


def _msg_file(type_name):
    pkg, ns, name = sc.split_type(type_name)
    from ament_index_python.packages import get_package_share_directory
    with open(os.path.join(get_package_share_directory(pkg), ns, name + '.msg'), 'rb') as f:
        return f.read().decode()


# ---- schema text and type hash -----------------------------------------------------------

def test_schema_text_is_rosbag2_layout():
    """Root .msg verbatim, then each dependency once, depth first, sorted, with rosbag2's
    delimiter ('\\n' + 80 '=' + 'MSG: pkg/Type')."""
    enc, text = sc.message_definition('dsdm_msgs/msg/State')
    assert enc == 'ros2msg'
    expected = (_msg_file('dsdm_msgs/msg/State')
                + f'\n{SEP}\nMSG: std_msgs/Header\n' + _msg_file('std_msgs/msg/Header')
                + f'\n{SEP}\nMSG: builtin_interfaces/Time\n'
                + _msg_file('builtin_interfaces/msg/Time'))
    assert text == expected
    # Imu: three direct dependencies in std::set order, Header's own dependency nested, and
    # Vector3 (used three times) once
    _, imu = sc.message_definition('sensor_msgs/msg/Imu')
    headers = re.findall(r'^MSG: (\S+)$', imu, flags=re.M)
    assert headers == ['geometry_msgs/Quaternion', 'geometry_msgs/Vector3', 'std_msgs/Header',
                       'builtin_interfaces/Time']
    assert imu.count(SEP) == 4
    assert imu.startswith(_msg_file('sensor_msgs/msg/Imu'))


def test_schema_dependency_rules(tmp_path, monkeypatch):
    """rosbag2's field-type regex: arrays and bounded types, same-package short names,
    constants and comments ignored; IDL fallback; unknown type -> empty 'unknown' schema."""
    share = tmp_path / 'share'
    (share / 'pa' / 'msg').mkdir(parents=True)
    (share / 'pb' / 'msg').mkdir(parents=True)
    (share / 'pa' / 'msg' / 'A.msg').write_text(
        '# Header in a comment pb/Nope x\nuint8 K = 3\nB[] many\npb/C[3] three\n'
        'pb/C[<=4] bounded\nstring<=8 s\nfloat64 x  # pb/Nope\n')
    (share / 'pa' / 'msg' / 'B.msg').write_text('pb/C c\n')
    (share / 'pb' / 'msg' / 'C.msg').write_text('int32 v\n')
    (share / 'pb' / 'msg' / 'D.idl').write_text('#include "pb/msg/E.idl"\nmodule pb {};\n')
    (share / 'pb' / 'msg' / 'E.idl').write_text('module pb { module msg { }; };\n')
    monkeypatch.setattr(sc, '_share', lambda pkg: str(share / pkg))
    for f in (sc._load_spec, sc.message_definition):
        f.cache_clear()
    try:
        enc, text = sc.message_definition('pa/msg/A')
        assert enc == 'ros2msg'
        assert re.findall(r'^MSG: (\S+)$', text, flags=re.M) == ['pa/B', 'pb/C']
        assert text.count(SEP) == 2          # pb/C reached twice, written once
        enc, text = sc.message_definition('pb/msg/D')
        assert enc == 'ros2idl'
        assert text.startswith(f'{SEP}\nIDL: pb/msg/D\n#include')
        assert f'{SEP}\nIDL: pb/msg/E\n' in text
        assert sc.message_definition('pb/msg/Missing') == ('unknown', '')
        assert sc.message_definition('not a type') == ('unknown', '')
    finally:
        for f in (sc._load_spec, sc.message_definition):
            f.cache_clear()


@pytest.mark.parametrize('type_name', DSDM_TYPES + STD_TYPES + ['std_msgs/msg/String'])
def test_type_hash_is_the_installed_rihs01(type_name):
    """The hash from the installed type description equals rosbags' own RIHS01 computation."""
    h = sc.type_hash(type_name)
    assert re.fullmatch(r'RIHS01_[0-9a-f]{64}', h)
    assert h == typestore().hash_rihs01(type_name)


def test_type_hash_and_import_of_unknown_types():
    assert sc.type_hash('nonexistent_msgs/msg/Thing') == ''
    assert sc.import_type('nonexistent_msgs/msg/Thing') is None
    assert sc.import_type('garbage') is None
    assert sc.full_type_name('std_msgs/String') == 'std_msgs/msg/String'
    assert sc.is_service_event_topic('/add/_service_event', 'pkg/srv/Add_Event')
    assert not sc.is_service_event_topic('/add/_service_event', 'pkg/msg/Add')


# ---- QoS and metadata encodings ----------------------------------------------------------

def test_qos_encodings_v9_strings_v8_ints_and_foxy_infinity():
    p = md.qos_profile(history='keep_last', depth=7, reliability='best_effort',
                       durability='transient_local', deadline_ns=1_500_000_000)
    assert p['history'] == 'keep_last' and p['reliability'] == 'best_effort'
    assert p['deadline'] == {'sec': 1, 'nsec': 500_000_000}
    assert p['lifespan'] == {'sec': 9223372036, 'nsec': 854775807}
    v8 = md.encode_qos_list([p], version=8)
    assert isinstance(v8, str) and 'reliability: 2' in v8 and 'durability: 1' in v8
    assert md.decode_qos_list(v8) == [p]
    assert md.encode_qos_list([p], version=9) == [p]
    assert md.decode_qos_list(md.channel_qos_string([p])) == [p]
    foxy = md.decode_qos_list(fx.QOS_FOXY_STRING)[0]
    assert foxy['deadline'] == {'sec': 9223372036, 'nsec': 854775807}
    assert foxy['history'] == 'keep_last' and foxy['durability'] == 'transient_local'
    # rosbags parses our encodings to the same profile
    for enc in (md.channel_qos_string([p]), v8, [p]):
        q = parse_qos(enc)[0]
        assert (q.history.name, q.depth, q.reliability.name, q.durability.name) == \
            ('KEEP_LAST', 7, 'BEST_EFFORT', 'TRANSIENT_LOCAL')
        assert (q.deadline.sec, q.deadline.nsec) == (1, 500_000_000)
    with pytest.raises(md.MetadataError):
        md.decode_qos_list('- [not, a, mapping')


def _write_bag(path, n=50, chunk_size=4096, **kw):
    """A bag with every dsdm type + JointState + Imu; returns {topic: [rosbags msg]}."""
    w = BagWriter(str(path), chunk_size=chunk_size, **kw)
    q = md.qos_profile(history='unknown', depth=0)
    sent = {}
    types = DSDM_TYPES + STD_TYPES
    for t in types:
        w.add_topic('/' + t.replace('/msg/', '_').lower(), t, [q])
    t0 = 1_700_000_000_000_000_000
    for i in range(n):
        for k, t in enumerate(types):
            topic = '/' + t.replace('/msg/', '_').lower()
            m = filled(t, i * 10 + k)
            sent.setdefault(topic, []).append(m)
            lt = t0 + i * 1_000_000 + k * 1000
            w.write(topic, cdr(m), lt, lt - 500, i)
    md_final = w.close()
    return sent, md_final


def test_metadata_yaml_v9_keys_and_counts(tmp_path):
    bag = tmp_path / 'run1'
    sent, final = _write_bag(bag)
    assert sorted(os.listdir(bag)) == ['metadata.yaml', 'run1_0.mcap']
    doc = yaml.safe_load((bag / 'metadata.yaml').read_text())
    info = doc['rosbag2_bagfile_information']
    assert tuple(info) == md.REQUIRED_KEYS_V9
    assert info['version'] == 9 and info['storage_identifier'] == 'mcap'
    assert info['ros_distro'] == 'jazzy'
    assert info['compression_format'] == '' and info['compression_mode'] == ''
    assert info['relative_file_paths'] == ['run1_0.mcap']
    total = sum(len(v) for v in sent.values())
    assert info['message_count'] == total
    for t in info['topics_with_message_count']:
        tm = t['topic_metadata']
        assert set(tm) == {'name', 'type', 'serialization_format', 'offered_qos_profiles',
                           'type_description_hash'}
        assert t['message_count'] == len(sent[tm['name']])
        assert tm['serialization_format'] == 'cdr'
        assert isinstance(tm['offered_qos_profiles'], list)
        assert tm['type_description_hash'] == sc.type_hash(tm['type'])
    # the counts and times agree with the MCAP file itself
    with open(bag / 'run1_0.mcap', 'rb') as f:
        r = make_reader(f)
        header = r.get_header()
        s = r.get_summary()
        assert header.profile == 'ros2'
        st = s.statistics
        assert st.message_count == total
        assert info['starting_time']['nanoseconds_since_epoch'] == st.message_start_time
        assert info['duration']['nanoseconds'] == st.message_end_time - st.message_start_time
        assert info['files'] == [{'path': 'run1_0.mcap',
                                  'starting_time': info['starting_time'],
                                  'duration': info['duration'], 'message_count': total}]
        by_topic = {c.topic: st.channel_message_counts[c.id] for c in s.channels.values()}
        assert by_topic == {k: len(v) for k, v in sent.items()}
        for c in s.channels.values():
            assert c.message_encoding == 'cdr'
            assert set(c.metadata) == {'offered_qos_profiles', 'topic_type_hash'}
            schema = s.schemas[c.schema_id]
            assert schema.encoding == 'ros2msg'
            assert schema.data.decode() == sc.message_definition(schema.name)[1]
            assert c.metadata['topic_type_hash'] == sc.type_hash(schema.name)
        assert s.chunk_indexes and all(ci.message_index_offsets for ci in s.chunk_indexes)
        recs = [m for m in r.iter_metadata() if m.name == 'rosbag2']
        assert len(recs) == 1
        inner = yaml.safe_load(recs[0].metadata['serialized_metadata'])
        assert inner == info


def test_three_readers_agree_field_for_field(tmp_path):
    bag = tmp_path / 'three'
    sent, _ = _write_bag(bag, n=20)
    # ours: same bytes, same order, same times
    b = open_bag(str(bag))
    got = b.read_all()
    assert b.problems == []
    assert {k: len(v) for k, v in got.items()} == {k: len(v) for k, v in sent.items()}
    for topic, msgs in got.items():
        assert [m.data for m in msgs] == [cdr(x) for x in sent[topic]]
        assert [m.publish_time for m in msgs] == [m.log_time - 500 for m in msgs]
        assert [m.sequence for m in msgs] == list(range(len(msgs)))
    # rosbags (types from the bag's own schema text)
    seen = {}
    with AnyReader([Path(bag)]) as r:
        for conn, ts, raw in r.messages():
            seen.setdefault(conn.topic, []).append(plain(r.deserialize(raw, conn.msgtype)))
    assert seen == {k: [plain(m) for m in v] for k, v in sent.items()}
    # mcap-ros2-support
    seen = {}
    with open(bag / 'three_0.mcap', 'rb') as f:
        for _, channel, _, decoded in make_reader(
                f, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
            seen.setdefault(channel.topic, []).append(plain(decoded))
    assert seen == {k: [plain(m) for m in v] for k, v in sent.items()}


def test_split_on_size_and_duration(tmp_path):
    sent, final = _write_bag(tmp_path / 'big', n=300, chunk_size=2048, max_bytes=100_000)
    files = final['relative_file_paths']
    assert len(files) >= 3 and files[0] == 'big_0.mcap' and files[1] == 'big_1.mcap'
    for f in files:   # schemas, channels, summary and the rosbag2 record included
        assert os.path.getsize(tmp_path / 'big' / f) <= 100_000 + 4096
    assert sum(f['message_count'] for f in final['files']) == final['message_count']
    b = open_bag(str(tmp_path / 'big'))
    got = b.read_all()
    assert {k: [m.data for m in v] for k, v in got.items()} == \
        {k: [cdr(x) for x in v] for k, v in sent.items()}
    with AnyReader([tmp_path / 'big']) as r:
        assert sum(1 for _ in r.messages()) == final['message_count']
    # duration split: 200 ms of messages, 50 ms per file
    _, final = _write_bag(tmp_path / 'dur', n=200, max_duration_ns=50_000_000)
    assert len(final['files']) == 4
    assert all(f['duration']['nanoseconds'] < 50_000_000 for f in final['files'])
    with pytest.raises(BagWriteError, match='already exists'):
        BagWriter(str(tmp_path / 'dur'))


# ---- damaged files -----------------------------------------------------------------------

def _chunk_ends(path):
    """Byte offsets just after each chunk's message indexes (where a flushed file may end)."""
    with open(path, 'rb') as f:
        s = make_reader(f).get_summary()
    idx = sorted(s.chunk_indexes, key=lambda c: c.chunk_start_offset)
    ends = [ci.chunk_start_offset + ci.chunk_length + ci.message_index_length for ci in idx]
    return ends, idx


def test_truncated_file_reads_up_to_its_last_whole_chunk(tmp_path):
    bag = tmp_path / 'cut'
    sent, final = _write_bag(bag, n=100, chunk_size=2048)
    path = bag / 'cut_0.mcap'
    data = path.read_bytes()
    ends, idx = _chunk_ends(path)
    per_chunk = []
    with open(path, 'rb') as f:
        r = make_reader(f)
        for ci in idx:
            per_chunk.append(sum(1 for _ in r.iter_messages(start_time=ci.message_start_time,
                                                           end_time=ci.message_end_time + 1)))
    all_msgs = [m.data for m in open_bag(str(bag)).messages()]
    for k in (1, 3, len(idx) // 2):
        end, start_of_next = ends[k - 1], idx[k].chunk_start_offset
        for cut in sorted({end, (end + start_of_next) // 2, start_of_next + 20}):
            os.makedirs(tmp_path / f'c{k}_{cut}')
            (tmp_path / f'c{k}_{cut}' / 'x_0.mcap').write_bytes(data[:cut])
            b = open_bag(str(tmp_path / f'c{k}_{cut}'))
            got = [m.data for m in b.messages()]
            assert got == all_msgs[:len(got)]               # a prefix, in order
            assert len(got) >= sum(per_chunk[:k])           # every whole chunk
            assert len(b.problems) == 1
            assert str(tmp_path / f'c{k}_{cut}' / 'x_0.mcap') in b.problems[0]
            assert 'offset' in b.problems[0]
            d = b.describe()
            assert d['message_count'] == len(got) and d['source'] == 'scan'
            assert d['finalised'] == {str(tmp_path / f'c{k}_{cut}' / 'x_0.mcap'): False}


def test_corrupt_chunk_is_reported_with_its_offset(tmp_path):
    bag = tmp_path / 'bad'
    _write_bag(bag, n=60, chunk_size=2048)
    path = bag / 'bad_0.mcap'
    ends, idx = _chunk_ends(path)
    data = bytearray(path.read_bytes())
    victim = idx[2]
    data[victim.chunk_start_offset + victim.chunk_length - 40] ^= 0xFF
    path.write_bytes(bytes(data))
    b = open_bag(str(bag))
    n = sum(1 for _ in b.messages())
    assert n > 0
    assert len(b.problems) == 1
    assert f'offset {victim.chunk_start_offset}' in b.problems[0] and 'CRC' in b.problems[0]


def test_open_bag_errors_are_one_clear_line(tmp_path):
    cases = {}
    with pytest.raises(BagError) as e:
        open_bag(str(tmp_path / 'nope'))
    cases['missing'] = str(e.value)
    (tmp_path / 'text.mcap').write_text('hello, not a bag\n')
    with pytest.raises(BagError) as e:
        open_bag(str(tmp_path / 'text.mcap'))
    cases['not mcap'] = str(e.value)
    (tmp_path / 'empty_dir').mkdir()
    with pytest.raises(BagError) as e:
        open_bag(str(tmp_path / 'empty_dir'))
    cases['no bag'] = str(e.value)
    fx.sqlite_bag(str(tmp_path / 'sq'))
    with pytest.raises(BagError) as e:
        open_bag(str(tmp_path / 'sq'))
    cases['sqlite'] = str(e.value)
    (tmp_path / 'badmeta').mkdir()
    (tmp_path / 'badmeta' / 'metadata.yaml').write_text('rosbag2_bagfile_information: [1, 2\n')
    with pytest.raises(BagError) as e:
        open_bag(str(tmp_path / 'badmeta'))
    cases['bad yaml'] = str(e.value)
    _write_bag(tmp_path / 'lost', n=2)
    os.remove(tmp_path / 'lost' / 'lost_0.mcap')
    with pytest.raises(BagError) as e:
        open_bag(str(tmp_path / 'lost'))
    cases['missing file'] = str(e.value)
    assert 'does not exist' in cases['missing']
    assert 'not an MCAP file' in cases['not mcap'] and 'text.mcap' in cases['not mcap']
    assert 'no metadata.yaml and no .mcap' in cases['no bag']
    assert 'sqlite3' in cases['sqlite']
    assert 'metadata.yaml' in cases['bad yaml']
    assert 'lost_0.mcap' in cases['missing file'] and 'missing' in cases['missing file']
    assert all('\n' not in v for v in cases.values())


# ---- bags as rosbag2 writes them ---------------------------------------------------------

@pytest.mark.parametrize('version', [4, 5, 6, 7, 8, 9])
def test_metadata_of_every_rosbag2_version_parses(version):
    """metadata.yaml as rosbag2_storage/yaml.hpp writes each version: QoS a YAML string of
    ints before v9, files from v5, custom_data v6, type_description_hash v7, ros_distro v8."""
    q = md.qos_profile(reliability='best_effort', durability='transient_local', depth=3)
    topics = [{'name': '/a', 'type': 'std_msgs/msg/String', 'offered_qos_profiles': [q],
               'type_description_hash': sc.type_hash('std_msgs/msg/String'),
               'message_count': 4}]
    files = [md.file_info('b_0.mcap', 10, 40, 4)]
    info = md.bag_metadata(topics, files, version=version, ros_distro='iron')
    text = md.dump_metadata_file(info)
    raw = yaml.safe_load(text)['rosbag2_bagfile_information']
    assert ('files' in raw) == (version >= 5) and ('custom_data' in raw) == (version >= 6)
    assert ('ros_distro' in raw) == (version >= 8)
    tm = raw['topics_with_message_count'][0]['topic_metadata']
    assert ('type_description_hash' in tm) == (version >= 7)
    assert isinstance(tm['offered_qos_profiles'], list if version >= 9 else str)
    got = md.parse_metadata(text)
    assert got['version'] == version and got['message_count'] == 4
    assert got['starting_time_ns'] == 10 and got['duration_ns'] == 30
    assert got['topics'][0]['offered_qos_profiles'] == [q]
    assert got['topics'][0]['message_count'] == 4


def test_reads_rosbag2_humble_v6_bag(tmp_path):
    """tools/bag_fixtures.humble_v6: Humble's layout (v6 metadata, integer QoS strings in
    metadata.yaml and in the channels, a rosbag2 record with only ROS_DISTRO, no CRCs,
    publish_time = log_time) and a Foxy-era QoS offer with the old infinite durations."""
    exp = fx.humble_v6(str(tmp_path / 'h'))
    b = open_bag(str(tmp_path / 'h'))
    got = b.read_all()
    assert {k: len(v) for k, v in got.items()} == exp['counts']
    assert [m.data for m in got['/chatter']] == [fx.string_cdr(f'hello {i}') for i in range(20)]
    d = b.describe()
    assert d['version'] == 6 and d['ros_distro'] == '' and d['source'] == 'metadata.yaml'
    qos = {t.name: t.offered_qos_profiles[0] for t in d['topics']}
    assert qos['/chatter']['reliability'] == 'reliable' and qos['/chatter']['history'] == \
        'unknown'
    assert qos['/imu']['reliability'] == 'best_effort'
    assert qos['/imu']['deadline'] == md.time_dict(md.INFINITE_NS)   # Foxy infinity
    # channel QoS (integer strings) decoded too, and rosbags agrees the fixture is valid
    assert b.topics['/chatter'].offered_qos_profiles == [qos['/chatter']]
    with AnyReader([tmp_path / 'h']) as r:
        assert sum(1 for _ in r.messages()) == 40


def test_reads_rosbag2_iron_v8_zstd_bag(tmp_path):
    """tools/bag_fixtures.iron_v8_zstd: Iron's layout (v8 metadata with type hashes, integer
    QoS strings, zstd chunks without CRC as the zstd_fast preset, serialized_metadata v8), read
    with and without its metadata.yaml."""
    exp = fx.iron_v8_zstd(str(tmp_path / 'i'))
    b = open_bag(str(tmp_path / 'i'))
    got = b.read_all()
    assert {k: len(v) for k, v in got.items()} == exp['counts']
    assert b.problems == []
    d = b.describe()
    assert d['ros_distro'] == 'iron' and d['version'] == 8
    assert d['topics'][0].type_description_hash == sc.type_hash('std_msgs/msg/String')
    os.remove(tmp_path / 'i' / 'metadata.yaml')      # the MCAP alone is enough
    d = open_bag(str(tmp_path / 'i')).describe()
    assert d['source'] == 'summary' and d['ros_distro'] == 'iron' and d['version'] == 8
    assert d['message_count'] == 30
    assert d['topics'][0].offered_qos_profiles[0]['reliability'] == 'reliable'


def test_reads_bare_mcap_with_several_rosbag2_records(tmp_path):
    """tools/bag_fixtures.jazzy_bare_fastwrite: a bare .mcap of Jazzy's fastwrite preset (no
    chunks), three rosbag2 records (the last serialized_metadata wins), an unknown type and a
    service event topic with .srv schema text."""
    path = str(tmp_path / 'bare.mcap')
    exp = fx.jazzy_bare_fastwrite(path)
    b = open_bag(path)
    got = b.read_all()
    assert {k: len(v) for k, v in got.items()} == exp['counts']
    assert b.problems == []
    d = b.describe()
    assert d['ros_distro'] == 'jazzy'         # the last serialized_metadata wins
    assert d['files'] == ['bare.mcap'] and d['storage_id'] == 'mcap'
    text = format_info(d)
    assert 'Messages:          30\n' in text           # the service event is not a message
    assert 'Service:           1\n' in text
    assert ('Service information: Service: /add | Type: example_interfaces/srv/AddTwoInts | '
            'Event Count: 1 | Serialization Format: cdr') in text
    # mcap's own reader agrees on the counts
    with open(path, 'rb') as f:
        assert sum(1 for _ in make_reader(f).iter_messages()) == 31


def test_info_text_layout_like_ros2_bag_info(tmp_path, monkeypatch):
    monkeypatch.setenv('TZ', 'UTC')
    time.tzset()
    try:
        _write_bag(tmp_path / 'fmt', n=3)
        text = format_info(open_bag(str(tmp_path / 'fmt')).describe())
    finally:
        monkeypatch.delenv('TZ')
        time.tzset()
    lines = text.split('\n')
    assert lines[0] == ''
    assert lines[1] == 'Files:             fmt_0.mcap'
    assert re.fullmatch(r'Bag size:          \d+\.\d KiB', lines[2])
    assert lines[3] == 'Storage id:        mcap'
    assert lines[4] == 'ROS Distro:        jazzy'
    assert lines[5] == 'Duration:          0.002006000s'
    assert lines[6] == 'Start:             Nov 14 2023 22:13:20.000000000 (1700000000.000000000)'
    assert lines[7] == 'End:               Nov 14 2023 22:13:20.002006000 (1700000000.002006000)'
    assert lines[8] == 'Messages:          21'
    assert lines[9] == ('Topic information: Topic: /dsdm_msgs_actuatoreffort | Type: '
                        'dsdm_msgs/msg/ActuatorEffort | Count: 3 | Serialization Format: cdr')
    assert lines[10].startswith(' ' * 19 + 'Topic: /dsdm_msgs_actuatorfeedback | ')
    assert lines[-3] == 'Service:           0' and lines[-2] == 'Service information: '


def test_empty_bag(tmp_path):
    w = BagWriter(str(tmp_path / 'empty'))
    w.add_topic('/dsdm/state', 'dsdm_msgs/msg/State', [])
    final = w.close()
    assert final['message_count'] == 0
    assert final['starting_time']['nanoseconds_since_epoch'] == md.NO_MESSAGES_START_NS
    b = open_bag(str(tmp_path / 'empty'))
    assert list(b.messages()) == [] and b.problems == []
    d = b.describe()
    assert d['message_count'] == 0 and d['duration_ns'] == 0 and d['start_ns'] == 0
    with AnyReader([tmp_path / 'empty']) as r:
        assert sum(1 for _ in r.messages()) == 0
    json.dumps(md.parse_metadata((tmp_path / 'empty' / 'metadata.yaml').read_text()))
