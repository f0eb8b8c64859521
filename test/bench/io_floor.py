"""The rclpy I/O floor of a 1 kHz driver: the same DDS traffic as dsdm_driver, no control.

    python -m bench.io_floor --ns NS --duration S      (from test/)

Each period on absolute deadlines (pacing.DeadlineLoop), like the driver's realtime loop: take
the newest raw feedback (polled, no executor), publish one ActuatorEffort and one State as
pre-serialised CDR (the driver's message sizes), and nothing else. Prints one JSON line with the
process CPU per cycle. `make bench` runs it against the realtime sim: what the driver costs above
this floor is the cost of its own code.
"""
from __future__ import annotations

import argparse
import json
import sys
import time

import rclpy
from rclpy.serialization import serialize_message

from dsdm_driver.pacing import DeadlineLoop
from dsdm_driver.qos import HW_QOS, STATE_QOS
from dsdm_driver.ros_io import PolledCallbackGroup, take_latest
from dsdm_msgs.msg import ActuatorEffort, ActuatorFeedback, State


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog='io_floor')
    ap.add_argument('--ns', required=True)
    ap.add_argument('--duration', type=float, default=10.0)
    ap.add_argument('--rate', type=float, default=1000.0)
    a = ap.parse_args(argv)
    rclpy.init()
    node = rclpy.create_node('io_floor', namespace=a.ns)
    try:
        sub = node.create_subscription(ActuatorFeedback, 'dsdm/hw/feedback', lambda m: None,
                                       HW_QOS, callback_group=PolledCallbackGroup(), raw=True)
        eff = node.create_publisher(ActuatorEffort, 'dsdm/hw/effort', HW_QOS)
        st = node.create_publisher(State, 'dsdm/state', STATE_QOS)
        effort = serialize_message(ActuatorEffort(torque_enabled=True, brake_requested=True))
        state = serialize_message(State(fault=''))
        deadline = time.monotonic() + 30.0
        while take_latest(sub)[0] is None:          # wait for the sim
            if time.monotonic() > deadline:
                print(json.dumps({'error': 'no feedback'}), flush=True)
                return 1
            time.sleep(0.01)
        loop = DeadlineLoop(a.rate)
        loop.start()
        c0, t0 = time.process_time(), time.monotonic()
        n = 0
        while time.monotonic() - t0 < a.duration:
            loop.wait()
            take_latest(sub)
            eff.publish(effort)
            st.publish(state)
            n += 1
        c1, t1 = time.process_time(), time.monotonic()
        print(json.dumps({'cycles': n, 'rate_hz': n / (t1 - t0),
                          'cpu_per_cycle_us': 1e6 * (c1 - c0) / n, 'overruns': loop.overruns}),
              flush=True)
        return 0
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    sys.exit(main())
