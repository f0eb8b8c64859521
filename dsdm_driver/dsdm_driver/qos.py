"""QoS profiles of the DSDM topics, in one place.

Hardware topics are reliable, keep-last, volatile: in lockstep a lost feedback or effort would
stall a step until lockstep_timeout, and at 1 kHz on loopback reliability costs little. Depth 10
absorbs a scheduling hiccup without unbounded latency (the consumers take the newest).
"""
from rclpy.qos import (DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy)


def reliable(depth: int) -> QoSProfile:
    """Reliable, volatile, keep-last `depth`: every DSDM topic (they differ in depth only)."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)


HW_QOS = reliable(10)
# Commands may be published ahead of time, stamped with the instant they take effect (see the
# commander): a deeper queue keeps a burst of such commands until the driver takes them.
COMMAND_QOS = reliable(200)
STATE_QOS = reliable(100)
# The sim's ground truth (dsdm/sim/truth): deep, for recorders and tests that read it after
# the run; /clock (lockstep): the newest matters.
TRUTH_QOS = reliable(10000)
CLOCK_QOS = reliable(10)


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
