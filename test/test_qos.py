"""qos.writer_qos: the writer histories of the 1 kHz publishers, by pacing.

Lockstep keeps them deep (a lagging recorder loses nothing while the sim waits for the driver);
realtime keeps them shallow: acknowledging a 1000-deep history cost the driver's receive thread
4-5 ms once a second (qos.py, README "Pacing"), `python -m bench.driver` measures the effect.
Only the depth changes: reliability, durability and history kind stay the topic's, so readers
match as before.
"""
from __future__ import annotations

import pytest

pytest.importorskip('rclpy')

from dsdm_driver import qos as Q  # noqa: E402


@pytest.mark.parametrize('topic', [Q.HW_QOS, Q.STATE_QOS, Q.TRUTH_QOS, Q.COMMAND_QOS])
def test_writer_depth_follows_the_pacing_and_nothing_else_changes(topic):
    lock, rt = Q.writer_qos(topic), Q.writer_qos(topic, realtime=True)
    assert lock.depth == max(topic.depth, Q.WRITER_DEPTH)
    assert rt.depth == Q.REALTIME_WRITER_DEPTH
    for w in (lock, rt):
        assert (w.history, w.reliability, w.durability) == \
            (topic.history, topic.reliability, topic.durability)


def test_realtime_writers_are_shallow_enough_and_deeper_than_a_readers_queue():
    # the ACKNACK cost grows with the depth (1000: 4-5 ms); 200 measured without stalls
    assert Q.HW_QOS.depth < Q.REALTIME_WRITER_DEPTH <= 200 < Q.WRITER_DEPTH
