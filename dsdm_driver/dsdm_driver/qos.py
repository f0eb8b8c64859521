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
