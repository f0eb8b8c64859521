"""A high-level commander for experiments: plays a (time -> torque, mode, impulse) schedule.

Like the seed's experiments, the high-level loop is open: a constant tau_d with mode changes at
given times. The commander follows ROS time (sim time from /clock with use_sim_time, wall time
otherwise) and publishes each command ahead of time, stamped with the instant it takes effect:
on a grid of `resend_period` and at every segment boundary, up to `lead` seconds ahead. The
driver applies a queued command when its clock reaches the stamp, so in lockstep the command
stream hits the same control steps on every run (deterministic), whatever the DDS latency.

With --start-on-truth (realtime experiments), the schedule's t = 0 is the stamp of the sim's
first dsdm/sim/truth sample, i.e. sample 0 of the run, instead of the commander's first
publication: the schedule then meets the plant at the same instants as in lockstep, however long
the processes took to discover each other. Nothing is published before that sample.

Schedule file (YAML): a list of segments, each applying from its time `t` until the next:
    - {t: 0.0, torque: 0.02, mode: 1, expected_impulse: .nan}   # [s], [N*m], MODE_*, [N*m*s]
"""
from __future__ import annotations

import argparse
import math
import sys
from bisect import bisect_right

import rclpy
import yaml
from rclpy.clock import Clock, ClockType
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.time import Time

from dsdm_driver.conversions import stamp_to_seconds
from dsdm_driver.qos import COMMAND_QOS, TRUTH_QOS
from dsdm_driver.ros_io import PolledSimTime
from dsdm_msgs.msg import Command, SimTruth

VALID_MODES = (Command.MODE_HIGH_SPEED, Command.MODE_HIGH_FORCE)


class ScheduleError(ValueError):
    pass


def parse_schedule(segments) -> list[tuple[float, float, int, float]]:
    """Validate a list of {t, torque, mode[, expected_impulse]} into sorted tuples."""
    if not isinstance(segments, list) or not segments:
        raise ScheduleError('schedule: expected a non-empty list of segments')
    out = []
    for i, seg in enumerate(segments):
        if not isinstance(seg, dict):
            raise ScheduleError(f'schedule[{i}]: expected a mapping with t, torque, mode')
        unknown = set(seg) - {'t', 'torque', 'mode', 'expected_impulse'}
        if unknown:
            raise ScheduleError(f'schedule[{i}]: unknown key(s) {sorted(unknown)}')
        try:
            t = float(seg['t'])
            torque = float(seg['torque'])
            mode = int(seg['mode'])
            impulse = float(seg.get('expected_impulse', math.nan))
        except KeyError as e:
            raise ScheduleError(f'schedule[{i}]: missing {e.args[0]}') from None
        except (TypeError, ValueError):
            raise ScheduleError(f'schedule[{i}]: t, torque, mode must be numbers') from None
        if not (math.isfinite(t) and t >= 0.0):
            raise ScheduleError(f'schedule[{i}].t: must be a finite time >= 0 s')
        if not math.isfinite(torque):
            raise ScheduleError(f'schedule[{i}].torque: must be finite [N*m]')
        if mode not in VALID_MODES:
            raise ScheduleError(f'schedule[{i}].mode: must be 1 (HIGH_SPEED) or 2 (HIGH_FORCE)')
        out.append((t, torque, mode, impulse))
    out.sort(key=lambda s: s[0])
    return out


class Schedule:
    """Segment lookup by time (pure)."""

    def __init__(self, segments):
        self.segments = parse_schedule(segments)
        self.times = [s[0] for s in self.segments]

    def at(self, t: float):
        i = bisect_right(self.times, t) - 1
        return self.segments[max(i, 0)]

    def stamps_between(self, t0: float, t1: float, grid: float):
        """Deterministic publication instants in (t0, t1]: the grid plus segment starts."""
        n0 = math.floor(t0 / grid + 1e-9) + 1
        n1 = math.floor(t1 / grid + 1e-9)
        pts = {round(n * grid, 9) for n in range(n0, n1 + 1)}
        pts.update(t for t in self.times if t0 < t <= t1)
        return sorted(pts)


class CommanderNode(PolledSimTime, Node):
    def __init__(self, schedule: Schedule, lead: float, resend_period: float, duration: float,
                 wait_subscribers: int = 1, settle: float = 0.5, start_on_truth: bool = False):
        super().__init__('commander')
        self.wait_subscribers = wait_subscribers
        self.settle_ns = int(settle * 1e9)
        self.matched_ns = None        # [ns steady] when wait_subscribers were first matched
        self.steady = Clock(clock_type=ClockType.STEADY_TIME)
        # Schedule times are relative to the start: sim time starts at 0; on wall time the
        # schedule starts at the first publication.
        self.sim_time = self.get_parameter('use_sim_time').value
        self.base = 0.0 if self.sim_time else math.nan
        self.schedule = schedule
        self.lead = lead
        self.grid = resend_period
        self.duration = duration
        self.pub = self.create_publisher(Command, 'dsdm/command', COMMAND_QOS)
        self.start_on_truth = start_on_truth and not self.sim_time
        self.ready_said = False
        self.truth_sub = None
        if self.start_on_truth:
            self.truth_sub = self.create_subscription(SimTruth, 'dsdm/sim/truth',
                                                      self._on_truth, TRUTH_QOS)
        self.published_until = -1.0   # [s] last stamp published
        self.sent = 0
        self.done = False
        self.msg = Command()
        # Ticks on the steady clock (a sim-time timer would not fire before the first /clock);
        # what is published is decided on ROS time (sim time with use_sim_time).
        self.timer = self.create_timer(0.005, self._tick, clock=self.steady)

    def _on_truth(self, msg):
        if self.base != self.base:
            self.base = stamp_to_seconds(msg.header.stamp)

    def _tick(self):
        self.poll_sim_time()       # use_sim_time: the newest /clock (ros_io.PolledSimTime)
        if self.truth_sub is not None and self.base == self.base:
            self.destroy_subscription(self.truth_sub)    # one sample was all it needed
            self.truth_sub = None
        if self.pub.get_subscription_count() < self.wait_subscribers:
            return  # not everyone listens yet: publishing would be lost (volatile QoS)
        if self.published_until < 0.0:
            # Our writer has matched the readers, but a reader may not yet have matched our
            # writer (discovery runs both ways): Fast DDS drops what a VOLATILE reader gets in
            # that window for good. Give the other side `settle` seconds to catch up.
            t_ns = self.steady.now().nanoseconds
            if self.matched_ns is None:
                self.matched_ns = t_ns
            if t_ns - self.matched_ns < self.settle_ns:
                return
            if self.start_on_truth and self.base != self.base:
                if not self.ready_said:
                    # a plain line on stdout, flushed: the experiment runner starts the sim
                    print('[commander] ready: waiting for the first dsdm/sim/truth sample',
                          flush=True)
                    self.ready_said = True
                return
        now_abs = self.get_clock().now().nanoseconds * 1e-9
        if self.base != self.base:
            self.base = now_abs
        now = now_abs - self.base
        horizon = now + self.lead
        if self.duration > 0.0:
            horizon = min(horizon, self.duration)
        start = self.published_until
        if start < 0.0:
            # first publication: the command in force now, stamped now
            self._publish(max(now, 0.0))
            start = max(now, 0.0)
        for t in self.schedule.stamps_between(start, horizon, self.grid):
            self._publish(t)
        if self.published_until < 0.0:
            # a plain line on stdout, flushed: the experiment runner waits for it
            print(f'[commander] commanding from t = {start + self.base:.3f} s '
                  f'({"sim" if self.sim_time else "wall"} time), {self.sent} commands ahead',
                  flush=True)
        self.published_until = max(start, horizon)
        if self.duration > 0.0 and now >= self.duration:
            self.done = True

    def _publish(self, t: float):
        _, torque, mode, impulse = self.schedule.at(t)
        m = self.msg
        m.header.stamp = Time(nanoseconds=int(round((t + self.base) * 1e9))).to_msg()
        m.torque = torque
        m.mode = mode
        m.expected_impulse = impulse
        self.pub.publish(m)
        self.sent += 1


def _parser():
    p = argparse.ArgumentParser(
        prog='ros2 run dsdm_sim_node commander',
        description='Play a torque/mode schedule on dsdm/command (seed-style open-loop '
                    'high-level controller). Follows sim time with -p use_sim_time:=true.')
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument('--schedule', help='YAML file: list of {t, torque, mode, expected_impulse}')
    src.add_argument('--constant', nargs=2, metavar=('TORQUE', 'MODE'),
                     help='one constant command: tau_d [N*m] and mode (1 = HS, 2 = HF)')
    p.add_argument('--lead', type=float, default=0.3,
                   help='publish commands this far ahead of the clock [s] (default 0.3)')
    p.add_argument('--resend-period', type=float, default=0.01,
                   help='grid of re-sent commands [s], keeps the driver watchdog fed '
                        '(default 0.01)')
    p.add_argument('--duration', type=float, default=0.0,
                   help='stop after this time of the schedule [s] (0 = never)')
    p.add_argument('--wait-subscribers', type=int, default=1, metavar='N',
                   help='start once dsdm/command has N subscribers (default 1)')
    p.add_argument('--start-on-truth', action='store_true',
                   help='wall time only: t = 0 of the schedule is the stamp of the first '
                        'dsdm/sim/truth sample (the start of a realtime sim run); nothing is '
                        'published before it')
    p.add_argument('--settle', type=float, default=0.5, metavar='SECONDS',
                   help='then wait this long (steady clock) before the first command, so '
                        'that every subscriber has matched the commander too: what a '
                        'volatile subscriber receives before that is lost (default 0.5)')
    return p


def main(argv=None):
    argv = sys.argv if argv is None else argv
    args = _parser().parse_args(rclpy.utilities.remove_ros_args(argv)[1:])
    try:
        if args.schedule:
            try:
                with open(args.schedule) as f:
                    segments = yaml.safe_load(f)
            except (OSError, yaml.YAMLError) as e:
                raise ScheduleError(f'{args.schedule}: {e}') from None
        else:
            segments = [{'t': 0.0, 'torque': args.constant[0], 'mode': args.constant[1]}]
        schedule = Schedule(segments)
        if not (0.0 < args.resend_period <= 1.0) or not (0.0 <= args.lead <= 10.0):
            raise ScheduleError('--resend-period must be in (0, 1] s and --lead in [0, 10] s')
        if not (0.0 <= args.settle <= 60.0):
            raise ScheduleError('--settle must be in [0, 60] s')
    except ScheduleError as e:
        print(f'commander: {e}', file=sys.stderr)
        return 2
    rclpy.init(args=argv)
    node = CommanderNode(schedule, args.lead, args.resend_period, args.duration,
                         max(1, args.wait_subscribers), args.settle, args.start_on_truth)
    try:
        while rclpy.ok() and not node.done:
            rclpy.spin_once(node, timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
