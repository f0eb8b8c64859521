"""record (integration: real processes over DDS on loopback).

- every dsdm_msgs type plus sensor_msgs JointState and Imu, published by this test process, is
  recorded by the `record` executable and read back field for field by three readers: ours
  (bytes + rclpy deserialize_message), rosbags AnyReader and mcap-ros2-support DecoderFactory;
  metadata.yaml keys/counts, the publishers' offered QoS and type hash are in the bag; the bag is
  split on --max-duration;
- SIGKILL mid-recording: `info` and `replay` read the file up to its last whole chunk and say it
  was not finalised (exit 1);
- no loss: 3 topics x 1 kHz x 30 s (DSDM_BAG_NOLOSS_SECONDS overrides), counted by the publisher.
"""
import json
import os
import signal
import struct
import subprocess
import time
from pathlib import Path

import pytest
from rclpy.duration import Duration
import yaml

from conftest import executable, python_module, wait_for
from tools.bag_msgs import DSDM_TYPES, STD_TYPES, filled, plain, to_rclpy

pytestmark = pytest.mark.integration


def _types():
    from dsdm_msgs import msg as dm
    from sensor_msgs.msg import Imu, JointState
    return list(zip(DSDM_TYPES + STD_TYPES, [dm.Command, dm.State, dm.ActuatorFeedback,
                                              dm.ActuatorEffort, dm.SimTruth, JointState, Imu]))


def _rclpy_node(name, namespace):
    import rclpy
    return rclpy, rclpy.create_node(name, namespace=namespace)


def test_recorded_bag_is_read_back_field_for_field_by_three_readers(procs, namespace, tmp_path,
                                                                    ros):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from rclpy.serialization import deserialize_message
    from rosbags.highlevel import AnyReader

    from dsdm_driver.bag import schema as sc
    from dsdm_driver.bag.metadata import REQUIRED_KEYS_V9
    from dsdm_driver.bag.reader import open_bag
    from dsdm_driver.qos import STATE_QOS
    bag = tmp_path / 'rec'
    types = _types()
    topic = {name: f'{namespace}/rec/{name.rsplit("/", 1)[1].lower()}' for name, _ in types}
    rclpy, node = _rclpy_node('bag_probe', namespace)
    try:
        odd = QoSProfile(depth=50, reliability=ReliabilityPolicy.BEST_EFFORT,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
        pubs = {name: node.create_publisher(T, topic[name],
                                            odd if name.endswith('JointState') else STATE_QOS)
                for name, T in types}
        rec = procs.start([executable('dsdm_driver', 'record'), '-o', str(bag),
                           '--max-duration', '0.4', *topic.values()], name='record')
        wait_for(lambda: all(p.get_subscription_count() > 0 for p in pubs.values()), 30,
                 what='the recorder to subscribe to every topic')
        hashes = {name: str(node.get_publishers_info_by_topic(topic[name])[0].topic_type_hash)
                  for name, _ in types}
        sent = {name: [] for name, _ in types}
        for i in range(12):
            for k, (name, T) in enumerate(types):
                p = plain(filled(name, i * 10 + k))
                pubs[name].publish(to_rclpy(p, T()))
                sent[name].append(p)
            time.sleep(0.1)                      # pacing: 10 Hz, distinct log times
        for p in pubs.values():                  # every message is in the recorder's reader
            assert p.wait_for_all_acked(Duration(seconds=10))
        rec.send_signal(signal.SIGTERM)          # SIGTERM finalises like SIGINT
        assert rec.wait(30) == 0, procs.log(rec)
    finally:
        node.destroy_node()
    log = procs.log(rec)
    assert 'Traceback' not in log and 'stopped (SIGTERM)' in log, log
    # metadata.yaml: every v9 key, counts that match, several files (--max-duration)
    info = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert tuple(info) == REQUIRED_KEYS_V9
    assert len(info['relative_file_paths']) >= 2, info['relative_file_paths']
    assert sorted(os.listdir(bag)) == sorted(info['relative_file_paths'] + ['metadata.yaml'])
    assert info['message_count'] == 12 * len(types)
    assert sum(f['message_count'] for f in info['files']) == info['message_count']
    by_topic = {t['topic_metadata']['name']: t for t in info['topics_with_message_count']}
    for name, _ in types:
        t = by_topic[topic[name]]
        assert t['message_count'] == 12
        assert t['topic_metadata']['type'] == name
        assert t['topic_metadata']['type_description_hash'] == hashes[name] == sc.type_hash(name)
    js = by_topic[topic['sensor_msgs/msg/JointState']]['topic_metadata']['offered_qos_profiles']
    assert js[0]['reliability'] == 'best_effort' and js[0]['durability'] == 'transient_local'
    st = by_topic[topic['dsdm_msgs/msg/State']]['topic_metadata']['offered_qos_profiles']
    assert st[0]['reliability'] == 'reliable' and st[0]['durability'] == 'volatile'
    # reader 1: ours, bytes deserialised by rclpy
    b = open_bag(str(bag))
    got = b.read_all()
    assert b.problems == []
    for name, T in types:
        msgs = got[topic[name]]
        assert [plain(deserialize_message(m.data, T)) for m in msgs] == sent[name], name
        assert all(m.log_time >= m.publish_time > 0 for m in msgs)
    # reader 2: rosbags, with the types from the bag's schemas
    seen = {}
    with AnyReader([Path(bag)]) as r:
        for conn, _, raw in r.messages():
            seen.setdefault(conn.msgtype, []).append(plain(r.deserialize(raw, conn.msgtype)))
    assert seen == sent
    # reader 3: mcap-ros2-support, file by file
    seen = {}
    for f in info['relative_file_paths']:
        with open(bag / f, 'rb') as fh:
            for schema, _, _, decoded in make_reader(
                    fh, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
                seen.setdefault(schema.name, []).append(plain(decoded))
    assert seen == sent


def test_sigkill_leaves_a_bag_readable_up_to_its_last_whole_chunk(procs, namespace, tmp_path):
    from rclpy.serialization import deserialize_message

    from dsdm_driver.bag.reader import open_bag
    from dsdm_msgs.msg import State
    bag = tmp_path / 'killed'
    rec = procs.start([executable('dsdm_driver', 'record'), '-o', str(bag), '--flush-interval',
                       '0.25', f'{namespace}/dsdm/state'], name='record')
    pub = procs.start(python_module('bench.bag', 'publish', '--ns', namespace, '--topics', 1,
                                    '--duration', 30), name='load')
    wait_for(lambda: 'publishing' in procs.log(pub), 30, what='the load to start')
    # ~2 s of 1 kHz States flushed to disk (a State is ~190 bytes of CDR, ~230 in the MCAP)
    mcap = bag / 'killed_0.mcap'
    wait_for(lambda: mcap.exists() and mcap.stat().st_size > 2000 * 230, 60,
             what='the recorder to flush ~2 s of data')
    os.killpg(rec.pid, signal.SIGKILL)
    rec.wait(5)
    procs.stop(pub)
    assert not (bag / 'metadata.yaml').exists()
    # our reader: a contiguous run of the published sequence numbers
    b = open_bag(str(bag))
    seqs = [deserialize_message(m.data, State).feedback_sequence for m in b.messages()]
    assert len(seqs) >= 1000, len(seqs)          # ~2.5 s at 1 kHz, minus at most one flush
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))
    assert len(b.problems) == 1 and 'not finalised' in b.problems[0], b.problems
    r = subprocess.run([executable('dsdm_driver', 'info'), str(bag)], capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 1
    assert f'Messages:          {len(seqs)}\n' in r.stdout
    assert 'killed_0.mcap' in r.stderr and 'offset' in r.stderr, r.stderr
    assert 'Traceback' not in r.stdout + r.stderr
    r = subprocess.run([executable('dsdm_driver', 'replay'), str(bag), '--rate', '100'],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 1, r.stdout + r.stderr
    assert f'published {len(seqs)} messages' in r.stdout
    assert r.stderr.count('error:') == 1 and 'killed_0.mcap' in r.stderr
    assert 'Traceback' not in r.stdout + r.stderr


def test_no_loss_three_topics_at_1khz(procs, namespace, tmp_path):
    """The long one: 3 x 1 kHz for 15 s, 45,000 messages (DSDM_BAG_NOLOSS_SECONDS=60 for a
    minute); the bag holds exactly what was published."""
    from rclpy.serialization import deserialize_message

    from bench.bag import TOPICS
    from dsdm_driver.bag.reader import open_bag
    from dsdm_msgs.msg import ActuatorEffort, ActuatorFeedback, State
    duration = float(os.environ.get('DSDM_BAG_NOLOSS_SECONDS', '15'))
    bag = tmp_path / 'noloss'
    names = [f'{namespace}/{t}' for t in TOPICS]
    rec = procs.start([executable('dsdm_driver', 'record'), '-o', str(bag), *names],
                      name='record')
    pub = procs.start(python_module('bench.bag', 'publish', '--ns', namespace, '--duration',
                                    duration), name='load')
    pub.wait(duration + 120)
    out = procs.log(pub).strip().splitlines()
    sent = json.loads(out[-1])['sent']
    # the load waited for every acknowledgement: all is in the reader, which the recorder
    # drains on SIGINT before it finalises the bag
    assert procs.stop(rec) == 0
    log = procs.log(rec)
    assert 'were lost' not in log and 'LOST' not in log, log[-2000:]
    assert sum(sent.values()) >= 3 * 0.5 * duration * 1000, sent   # the load really ran
    t_read = time.monotonic()
    b = open_bag(str(bag))
    got = b.read_all()
    assert b.problems == []
    assert {k: len(v) for k, v in got.items()} == sent
    for name, T, field in zip(names, (State, ActuatorFeedback, ActuatorEffort),
                              ('feedback_sequence', 'sequence', 'feedback_sequence')):
        msgs = got[name]
        # the load leaves frame_id empty: the uint64 sequence right after the header is at byte
        # 20 of the CDR (4 encapsulation + 8 stamp + 4+1 frame_id, aligned to 8); checked here
        for m in msgs[:3] + msgs[-3:]:
            assert getattr(deserialize_message(m.data, T), field) == \
                struct.unpack_from('<Q', m.data, 20)[0]
        seqs = [struct.unpack_from('<Q', m.data, 20)[0] for m in msgs]
        assert seqs == list(range(sent[name])), name
    print(f'read and checked {sum(sent.values())} messages in {time.monotonic() - t_read:.1f} s')
