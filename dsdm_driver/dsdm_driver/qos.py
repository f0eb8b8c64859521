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
# are specified with) but another depth. Depth is not part of QoS matching, and readers take the
# newest, so nothing else changes.
# Lockstep: a lockstep sim waits for the driver, not for recorders: a recorder that lags (4 pairs
# on a loaded 2-core machine: hundreds of samples) would otherwise lose what a 10-deep writer
# history overwrote.
WRITER_DEPTH = 1000
# Realtime: a deep history stalls the writing process. When a reader's ACKNACK acknowledges what
# a volatile reliable writer sent, Fast DDS 2.14 removes those changes from the writer's history,
# each found by a linear search of it (History::find_change_nts, WriterHistory::matches_change:
# 14 % of the driver's shared-memory listener thread in `perf record`), on the thread that also
# receives every sample. At 1 kHz and 1000 deep that took 4-5 ms once a second (perf sched: the
# listener running 4.1-5.0 ms at 1.0 s intervals), in which the process received nothing: the
# drive's next 2-5 samples then came at once, ~0.5-1 % of the cycles without exactly one fresh
# sample. 200 deep: no such run over 0.5 ms, and a recorder may still lag 0.2 s.
REALTIME_WRITER_DEPTH = 200


def writer_qos(qos: QoSProfile, realtime: bool = False) -> QoSProfile:
    """`qos` with the writer history of its pacing: at least WRITER_DEPTH deep in lockstep,
    REALTIME_WRITER_DEPTH deep in realtime."""
    depth = REALTIME_WRITER_DEPTH if realtime else max(qos.depth, WRITER_DEPTH)
    return QoSProfile(history=qos.history, depth=depth,
                      reliability=qos.reliability, durability=qos.durability)
