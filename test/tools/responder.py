"""Test helper process: a minimal stand-in for the driver in lockstep.

It answers every dsdm/hw/feedback sample with one dsdm/hw/effort of the same sequence:
m1_torque = --tau1, m2_torque = --tau2 - --kd2 * m2_velocity (a little feedback, so the run
depends on what the sim reports), brake_requested after --brake-at samples, torque_enabled true; with
--nan-every K every K-th answer carries a NaN torque; with --answer-count N it falls silent after
N answers (and keeps running, like a driver that hung). No executor: it takes the raw messages
through a wait set and packs the answer with struct, as the sim does.

Usage: responder.py [--ns NS] [--tau1 T] [--tau2 T] [--kd2 K] [--brake-at N] [--nan-every K]
                    [--answer-count N]     (runs until SIGINT/SIGTERM)
"""
import argparse
import math
import sys

import rclpy
from rclpy.node import Node

from dsdm_driver.qos import HW_QOS
from dsdm_driver.ros_io import PolledCallbackGroup, SignalStop, Waiter, take
from dsdm_msgs.msg import ActuatorEffort, ActuatorFeedback
from dsdm_driver.cdr import EFFORT, FEEDBACK


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument('--ns', default='')
    ap.add_argument('--tau1', type=float, default=0.01)
    ap.add_argument('--tau2', type=float, default=0.0)
    ap.add_argument('--kd2', type=float, default=0.0)
    ap.add_argument('--brake-at', type=int, default=-1)
    ap.add_argument('--nan-every', type=int, default=0)
    ap.add_argument('--answer-count', type=int, default=-1)
    a = ap.parse_args(rclpy.utilities.remove_ros_args(sys.argv)[1:])
    rclpy.init()
    node = Node('responder', namespace=a.ns or None)
    sub = node.create_subscription(ActuatorFeedback, 'dsdm/hw/feedback', lambda m: None, HW_QOS,
                                   callback_group=PolledCallbackGroup(), raw=True)
    pub = node.create_publisher(ActuatorEffort, 'dsdm/hw/effort', HW_QOS)
    guard = node.create_guard_condition(lambda: None)
    waiter = Waiter(node.context, [sub], guard)
    stop = SignalStop(guard)
    node.get_logger().info('responder ready')
    answered = 0
    last_seq = -1
    try:
        while stop.running:
            got = take(sub)
            if got is None:
                waiter.wait(200_000_000)
                continue
            fb = FEEDBACK.unpack(got[0])
            if fb is None:
                continue
            stamp_ns, v = fb[0], dict(zip(FEEDBACK.fields, fb[1]))
            seq = v['sequence']
            if seq == last_seq:          # a re-sent sample 0 that was already answered
                continue
            last_seq = seq
            if 0 <= a.answer_count <= answered:
                continue
            m2_vel = v['m2_velocity']
            t1 = a.tau1
            t2 = a.tau2 - a.kd2 * m2_vel
            if a.nan_every and (answered + 1) % a.nan_every == 0:
                t1 = math.nan
            brake = 0 <= a.brake_at <= seq
            pub.publish(EFFORT.pack(stamp_ns, EFFORT.ordered(
                feedback_sequence=seq, m1_torque=t1, m2_torque=t2, brake_requested=brake,
                torque_enabled=True)))
            answered += 1
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    main()
