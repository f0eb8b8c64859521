"""Test helper process: republish every dsdm_msgs type from <ns>/in/<Type> to <ns>/out/<Type>.

Usage: echo_node.py NAMESPACE   (runs until SIGINT/SIGTERM)
"""
import sys

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node

from dsdm_msgs import msg as dm

TYPES = [dm.Command, dm.State, dm.ActuatorFeedback, dm.ActuatorEffort, dm.SimTruth]


class Echo(Node):
    def __init__(self, ns):
        super().__init__('echo', namespace=ns)
        self._keep = []
        for t in TYPES:
            pub = self.create_publisher(t, f'out/{t.__name__}', 10)
            self._keep.append(self.create_subscription(
                t, f'in/{t.__name__}', lambda m, pub=pub: pub.publish(m), 10))
        self.get_logger().info('echo ready')


def main():
    rclpy.init()
    node = Echo(sys.argv[1])
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    main()
