"""QoS profiles of the DSDM topics, in one place.

Hardware topics are reliable, keep-last, volatile: in lockstep a lost feedback or effort would
stall a step until lockstep_timeout, and at 1 kHz on loopback reliability costs little. Depth 10
absorbs a scheduling hiccup without unbounded latency (the consumers take the newest).
"""
from rclpy.qos import (DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy)

HW_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                    reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
# Commands may be published ahead of time, stamped with the instant they take effect (see the
# commander): a deeper queue keeps a burst of such commands until the driver takes them.
COMMAND_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=200,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE)
STATE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                       reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.VOLATILE)


# Writer histories of the 1 kHz publishers: the topic's profile (what readers and the interface
# are specified with) but this deep. A lockstep sim waits for the driver, not for recorders: a
# recorder that lags (4 pairs on a loaded 2-core machine: hundreds of samples) would otherwise
# lose what a 10-deep writer history overwrote. Depth is not part of QoS matching, and readers
# take the newest, so nothing else changes.
WRITER_DEPTH = 1000


def writer_qos(qos: QoSProfile) -> QoSProfile:
    """`qos` with a writer history at least WRITER_DEPTH deep."""
    return QoSProfile(history=qos.history, depth=max(qos.depth, WRITER_DEPTH),
                      reliability=qos.reliability, durability=qos.durability)
