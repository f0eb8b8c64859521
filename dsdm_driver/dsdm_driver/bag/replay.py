"""replay: publish a bag's messages again with their recorded timing (like `ros2 bag play`).

    replay BAG [--rate R] [--loop] [--topics T ...] [--clock [HZ]] [--remap FROM:=TO ...]
               [--start-offset S] [--qos-from-bag] [--delay S] [--wait-for-subscribers [S]]

Timing: message i is published at wall time t_start + (log_time_i - log_time_first) / R on
CLOCK_MONOTONIC absolute deadlines (clock_nanosleep), so errors do not accumulate. The CDR
bytes are published as they are (publish of raw bytes, never deserialised). --clock publishes
rosgraph_msgs/Clock with the bag time at HZ (default 40, as rosbag2) on /clock.
Reads our bags and rosbag2's (see reader.py). A topic whose type is not installed is skipped
with one warning; service event topics are skipped. A truncated or corrupt file is replayed up to
its last readable record, then one error names the file and byte offset and the exit code is 1.
At the end a summary line gives the count, the wall time and the timing error percentiles
(lateness of each publish against its deadline, over the last 100 000 messages).
--follow-clock replaces wall-clock timing for lockstep simulations: each message goes out once
the /clock published by the sim reaches its header.stamp minus LEAD (the way the commander
publishes ahead), so a recorded dsdm/command stream hits the same control steps again.
Live hardware is protected: a bag's .../dsdm/hw/effort, .../dsdm/hw/feedback and .../dsdm/state
are not replayed into a namespace where something else already publishes one of them (a live
drive, a driver): they are left out with a warning, before playing (after a discovery wait) and
as soon as such a publisher appears while playing. --allow-live publishes them anyway.
"""
from __future__ import annotations

import collections
import math
import struct
import sys
import time

from . import cli
from . import schema as sc

PROG = 'replay'
DEFAULT_DEPTH = 100
PROTECTED = ('dsdm/hw/effort', 'dsdm/hw/feedback', 'dsdm/state')   # the live system's topics
LIVE_DISCOVERY_S = 1.5      # discovery wait before deciding whether a namespace is live
LIVE_CHECK_S = 0.5          # how often that is checked again while playing
ERROR_WINDOW = 100_000      # timing-error percentiles over the latest messages


def parse_args(argv):
    p = cli.Parser(prog='replay', description='Publish a bag again with its recorded timing.')
    p.add_argument('bag', metavar='BAG', help='bag directory or .mcap file')
    p.add_argument('-r', '--rate', type=float, default=1.0, help='playback speed factor')
    p.add_argument('-l', '--loop', action='store_true', help='play again and again')
    p.add_argument('--topics', nargs='+', metavar='T', default=None,
                   help='only these topics (names as in the bag)')
    p.add_argument('--clock', nargs='?', type=float, const=40.0, default=None, metavar='HZ',
                   help='publish /clock with the bag time at HZ (default 40)')
    p.add_argument('--follow-clock', nargs='?', type=float, const=0.3, default=None,
                   metavar='LEAD', help='lockstep replay: publish each message once the /clock '
                   'of a running simulation reaches its header.stamp minus LEAD seconds '
                   '(default 0.3, like the commander); ignores --rate')
    p.add_argument('--remap', action='append', default=[], metavar='FROM:=TO',
                   help='publish bag topic FROM on TO (repeatable)')
    p.add_argument('--start-offset', type=float, default=0.0, metavar='S',
                   help='start S seconds after the beginning of the bag')
    p.add_argument('--qos-from-bag', action='store_true',
                   help='offer the QoS the original publishers offered (from the bag)')
    p.add_argument('--delay', type=float, default=0.0, metavar='S',
                   help='wait S seconds after creating the publishers before playing')
    p.add_argument('--allow-live', action='store_true',
                   help='also replay .../dsdm/hw/* and .../dsdm/state into a namespace where a '
                   'live drive or driver publishes them (by default they are left out there)')
    p.add_argument('--wait-for-subscribers', nargs='?', type=float, const=10.0, default=None,
                   metavar='S', help='before playing, wait up to S s (default 10) until every '
                   'publisher has a subscriber')
    a = p.parse_args(argv)
    if not (a.rate > 0 and math.isfinite(a.rate)):
        p.error('--rate must be a positive number')
    if a.start_offset < 0 or a.delay < 0:
        p.error('--start-offset and --delay must be >= 0')
    if a.clock is not None and not a.clock > 0:
        p.error('--clock HZ must be > 0')
    if a.follow_clock is not None and (a.clock is not None or not a.follow_clock >= 0):
        p.error('--follow-clock LEAD must be >= 0 and cannot be combined with --clock')
    remaps = {}
    for r in a.remap:
        if ':=' not in r or not r.split(':=', 1)[0] or not r.split(':=', 1)[1]:
            p.error(f'--remap {r!r}: expected FROM:=TO')
        src, dst = r.split(':=', 1)
        remaps[src] = dst
    a.remaps = remaps
    return a


def qos_from_dicts(profiles: list[dict]):
    """rosbag2's adapt_offer_to_recorded_offers: the recorded offer when all publishers agreed
    (history made keep-last), else the default profile."""
    from rclpy.duration import Duration
    from rclpy.qos import (DurabilityPolicy, HistoryPolicy, LivelinessPolicy, QoSProfile,
                           ReliabilityPolicy)
    from .metadata import INFINITE_NS, time_ns
    if not profiles:
        return default_qos()
    keys = ('reliability', 'durability', 'deadline', 'liveliness', 'liveliness_lease_duration')
    if any(any(p[k] != profiles[0][k] for k in keys) for p in profiles[1:]):
        cli.warn(PROG, 'publishers of a topic offered different QoS; using the default')
        return default_qos()
    p = profiles[0]
    rel = {'reliable': ReliabilityPolicy.RELIABLE, 'best_effort': ReliabilityPolicy.BEST_EFFORT}
    dur = {'transient_local': DurabilityPolicy.TRANSIENT_LOCAL,
           'volatile': DurabilityPolicy.VOLATILE}
    liv = {'automatic': LivelinessPolicy.AUTOMATIC,
           'manual_by_topic': LivelinessPolicy.MANUAL_BY_TOPIC}
    depth = p['depth'] if p['history'] == 'keep_last' and p['depth'] > 0 else DEFAULT_DEPTH

    def dur_of(key):
        ns = time_ns(p[key])
        return None if ns in (0, INFINITE_NS) else Duration(nanoseconds=ns)

    q = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                   reliability=rel.get(p['reliability'], ReliabilityPolicy.RELIABLE),
                   durability=dur.get(p['durability'], DurabilityPolicy.VOLATILE),
                   liveliness=liv.get(p['liveliness'], LivelinessPolicy.SYSTEM_DEFAULT))
    for key in ('deadline', 'lifespan', 'liveliness_lease_duration'):
        d = dur_of(key)
        if d is not None:
            setattr(q, key, d)
    return q


def default_qos():
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    # reliable + volatile matches reliable and best-effort, volatile subscribers
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=DEFAULT_DEPTH,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)


def _pct(values, q):
    if not values:
        return math.nan
    v = sorted(values)
    return v[min(len(v) - 1, max(0, int(math.ceil(q * len(v))) - 1))]


def _cdr_endian(data) -> str:
    return '<' if data[1] & 1 else '>'    # encapsulation CDR_LE = 00 01, CDR_BE = 00 00


def _header_stamp_ns(data) -> int:
    """header.stamp [ns] of a CDR message whose first field is a std_msgs/Header."""
    sec, nsec = struct.unpack_from(_cdr_endian(data) + 'iI', data, 4)
    return sec * 1_000_000_000 + nsec


def _clock_ns(data) -> int:
    """rosgraph_msgs/Clock CDR -> ns."""
    return _header_stamp_ns(data)      # same layout: builtin_interfaces/Time first


def _make_node_class():
    from rclpy.node import Node
    from rosgraph_msgs.msg import Clock

    from ..pacing import sleep_until_ns
    from ..ros_io import PolledCallbackGroup

    class Replayer(Node):
        """Publishers for the bag's topics; play_once() publishes the messages on time,
        play_following_clock() when an external /clock says so."""

        def __init__(self, args, bag, stop, topic_infos):
            super().__init__('dsdm_bag_player')
            self.args, self.bag, self.stop = args, bag, stop
            self.topic_infos = topic_infos
            self.publishers_by_topic = {}
            self.skipped: set[str] = set()
            self.bag_clock_pub = self.create_publisher(Clock, '/clock', 10) \
                if args.clock is not None else None
            self._clock_type = Clock
            self._sleep_until_ns = sleep_until_ns
            self.errors_ns = collections.deque(maxlen=ERROR_WINDOW)   # the latest lateness
            self.published = 0
            self.bag_clock_sub = None
            self.clock_waiter = None
            self.polled_group = PolledCallbackGroup()
            self.blocked: set[str] = set()     # bag topics not replayed: live hardware there
            self._next_live_check = 0.0
            self._topics = []

        def publisher_for(self, topic: str, type_name: str):
            pub = self.publishers_by_topic.get(topic)
            if pub is not None or topic in self.skipped:
                return pub
            info = self.bag.topics.get(topic) or self.topic_infos.get(topic)
            if sc.is_service_event_topic(topic, type_name):
                self.skipped.add(topic)
                cli.say(PROG, f'skipping service event topic {topic}')
                return None
            if info is not None and info.serialization_format not in ('cdr', ''):
                self.skipped.add(topic)
                cli.warn(PROG, f'topic {topic}: serialization {info.serialization_format!r} '
                               f'is not cdr; skipped')
                return None
            msg_type = sc.import_type(type_name)
            if msg_type is None:
                self.skipped.add(topic)
                cli.warn(PROG, f'topic {topic}: type {type_name or "(none)"} is not installed '
                               f'here; its messages are skipped')
                return None
            qos = default_qos()
            if self.args.qos_from_bag:
                profiles = info.offered_qos_profiles if info is not None else []
                meta = self.bag.metadata
                if meta:
                    for t in meta['topics']:
                        if t['name'] == topic and t['offered_qos_profiles']:
                            profiles = t['offered_qos_profiles']
                qos = qos_from_dicts(profiles)
            name = self.args.remaps.get(topic, topic)
            pub = self.create_publisher(msg_type, name, qos)
            self.publishers_by_topic[topic] = pub
            return pub

        def subscribe_clock(self) -> None:
            """The /clock subscription of --follow-clock (made early: discovery takes time)."""
            if self.bag_clock_sub is None:
                from rclpy.qos import QoSProfile
                from ..ros_io import Waiter
                self.bag_clock_sub = self.create_subscription(
                    self._clock_type, '/clock', lambda _m: None, QoSProfile(depth=100),
                    callback_group=self.polled_group, raw=True)
                self.clock_waiter = Waiter(self.context, [self.bag_clock_sub])

        def _protected(self, topic: str):
            """The namespace prefix of a bag topic that is a live-system topic, else None."""
            out = self.args.remaps.get(topic, topic)
            for suffix in PROTECTED:
                if out == suffix or out.endswith('/' + suffix):
                    return out[:len(out) - len(suffix)]
            return None

        def _live_publisher(self, prefix: str):
            """A topic of the live system in this namespace that someone else publishes."""
            ours = {p.topic_name for p in self.publishers_by_topic.values()}
            for suffix in PROTECTED:
                name = self.resolve_topic_name(prefix + suffix)
                if self.count_publishers(name) - (1 if name in ours else 0) > 0:
                    return name
            return None

        def guard_live(self, topics, force: bool = False) -> None:
            """Leave out the protected topics of a namespace where the live system publishes
            (checked every LIVE_CHECK_S; never with --allow-live)."""
            now = time.monotonic()
            if self.args.allow_live or (not force and now < self._next_live_check):
                return
            self._next_live_check = now + LIVE_CHECK_S
            for topic in topics:
                prefix = self._protected(topic)
                if prefix is None or topic in self.blocked:
                    continue
                live = self._live_publisher(prefix)
                if live is not None:
                    self.blocked.add(topic)
                    cli.warn(PROG, f'{topic} is not replayed: {live} has a live publisher '
                                   '(a drive or a driver runs there); --allow-live replays it '
                                   'anyway')

        def prepare(self, topics) -> None:
            if self.args.follow_clock is not None:
                self.subscribe_clock()
            names = [name for name, _ in topics]
            if not self.args.allow_live and any(self._protected(n) is not None for n in names):
                deadline = time.monotonic() + LIVE_DISCOVERY_S    # let discovery report them
                while time.monotonic() < deadline and not self.stop['why']:
                    time.sleep(0.05)
                self.guard_live(names, force=True)
            self._topics = names
            for name, type_name in topics:
                if name not in self.blocked:
                    self.publisher_for(name, type_name)
            if self.args.wait_for_subscribers is not None and self.publishers_by_topic:
                deadline = time.monotonic() + self.args.wait_for_subscribers
                while not self.stop['why'] and time.monotonic() < deadline:
                    if all(p.get_subscription_count() > 0
                           for p in self.publishers_by_topic.values()):
                        break
                    time.sleep(0.02)
                else:
                    if not self.stop['why']:
                        missing = [t for t, p in self.publishers_by_topic.items()
                                   if p.get_subscription_count() == 0]
                        cli.warn(PROG, f'no subscriber yet for {", ".join(missing)}; '
                                       f'playing anyway')
            if self.args.delay:
                self._sleep_until_ns(time.monotonic_ns() + int(self.args.delay * 1e9))

        def _publish_clock(self, bag_ns: int) -> None:
            m = self._clock_type()
            m.clock.sec, m.clock.nanosec = divmod(int(bag_ns), 1_000_000_000)
            self.bag_clock_pub.publish(m)

        def _sleep_until(self, target_ns: int, t_wall0: int, t_bag0: int) -> None:
            """Sleep to target (monotonic ns), publishing /clock ticks and watching for stop."""
            rate = self.args.rate
            period = int(1e9 / self.args.clock) if self.bag_clock_pub is not None else None
            while not self.stop['why']:
                now = time.monotonic_ns()
                if now >= target_ns:
                    return
                wake = min(target_ns, now + 100_000_000)
                if period is not None:
                    tick = self.next_clock
                    if tick <= now:
                        self._publish_clock(t_bag0 + int((now - t_wall0) * rate))
                        self.next_clock = tick + period * ((now - tick) // period + 1)
                        continue
                    wake = min(wake, tick)
                self._sleep_until_ns(wake)

        def _publisher(self, m, wanted, cache):
            """The publisher of message m's topic (cached), or None: not wanted or not
            playable."""
            if wanted is not None and m.topic not in wanted:
                return None
            self.guard_live(self._topics)
            if m.topic in self.blocked:
                return None
            pub = cache.get(m.topic)
            if pub is None:
                pub = self.publisher_for(m.topic, m.type)
                if pub is not None:
                    cache[m.topic] = pub
            return pub

        def play_once(self, start_time) -> bool:
            """One pass over the bag; False when stopped by a signal."""
            rate = self.args.rate
            wanted = set(self.args.topics) if self.args.topics else None
            t_bag0 = t_wall0 = None
            pub_raw = {}
            for m in self.bag.messages(start_time=start_time):
                if t_bag0 is None:
                    t_bag0 = start_time if start_time is not None else m.log_time
                    t_wall0 = time.monotonic_ns()
                    self.next_clock = t_wall0
                pub = self._publisher(m, wanted, pub_raw)
                if pub is None:
                    continue
                target = t_wall0 + int((m.log_time - t_bag0) / rate)
                self._sleep_until(target, t_wall0, t_bag0)
                if self.stop['why']:
                    return False
                pub.publish(m.data)
                self.errors_ns.append(time.monotonic_ns() - target)
                self.published += 1
            return not self.stop['why']

        def play_following_clock(self, start_time) -> bool:
            """One pass paced by an external /clock (a lockstep simulation owns time):
            message i goes out once clock >= stamp_i - lead, stamp_i = its header.stamp
            (read from the CDR bytes), or for header-less types its log_time offset from the
            first message added to the first clock value seen."""
            lead = int(self.args.follow_clock * 1e9)
            wanted = set(self.args.topics) if self.args.topics else None
            self.subscribe_clock()
            sub = self.bag_clock_sub
            now = None
            log0 = clock0 = None
            pub_raw, stamped = {}, {}
            for m in self.bag.messages(start_time=start_time):
                if log0 is None:
                    log0 = m.log_time
                pub = self._publisher(m, wanted, pub_raw)
                if pub is None:
                    continue
                if m.topic not in stamped:
                    stamped[m.topic] = sc.has_header_first(m.type)
                due = _header_stamp_ns(m.data) if stamped[m.topic] else None
                while not self.stop['why']:
                    if now is not None:
                        if clock0 is None:
                            clock0 = now
                        if due is None:
                            due = clock0 + (m.log_time - log0)
                        if now >= due - lead:
                            break
                    self.clock_waiter.wait(100_000_000)
                    while True:
                        got = sub.handle.take_message(sub.msg_type, True)
                        if got is None:
                            break
                        t = _clock_ns(got[0])
                        now = t if now is None else max(now, t)
                if self.stop['why']:
                    return False
                pub.publish(m.data)
                self.published += 1
            return not self.stop['why']

        def flush(self, timeout_s: float = 2.0) -> None:
            from rclpy.duration import Duration
            for pub in self.publishers_by_topic.values():
                try:
                    pub.wait_for_all_acked(Duration(seconds=timeout_s))
                except Exception:  # noqa: BLE001 - best effort at shutdown
                    pass

    return Replayer


@cli.guarded(PROG)
def main(argv=None) -> int:
    args = parse_args(cli.user_args(argv))
    bag, d = cli.open_described(PROG, args.bag)
    if bag is None:
        return cli.EXIT_ERROR
    import rclpy
    stop = cli.init_ros(argv)
    Replayer = _make_node_class()
    node = None
    rc = cli.EXIT_OK
    try:
        node = Replayer(args, bag, stop, {t.name: t for t in d['topics']})
        topics = [(t.name, t.type) for t in d['topics']
                  if args.topics is None or t.name in args.topics]
        if args.topics:
            for t in set(args.topics) - {name for name, _ in topics}:
                cli.warn(PROG, f'topic {t} is not in the bag')
        if d['message_count'] == 0 and not d['problems']:
            cli.warn(PROG, f'{args.bag} has no messages; nothing to play')
            return cli.EXIT_OK
        node.prepare(topics)
        start = None
        if args.start_offset:
            start = d['start_ns'] + int(args.start_offset * 1e9)
        t0 = time.monotonic()
        passes = 0
        while True:
            done = node.play_following_clock(start) if args.follow_clock is not None \
                else node.play_once(start)
            passes += 1
            if not done or not args.loop or bag.problems or node.published == 0:
                break
        wall = time.monotonic() - t0
        node.flush()
        errs = node.errors_ns
        pace = f'following /clock, lead {args.follow_clock:g} s' if args.follow_clock \
            is not None else f'rate {args.rate:g}'
        timing = (f'; timing error p50 {_pct(errs, .5) / 1e6:.3f} ms, p99 '
                  f'{_pct(errs, .99) / 1e6:.3f} ms, max {max(errs) / 1e6:.3f} ms') if errs else ''
        stopped = f' (stopped by {stop["why"]})' if stop['why'] else ''
        cli.say(PROG, f'published {node.published} messages on {len(node.publishers_by_topic)} '
                      f'topics in {wall:.3f} s ({pace}, {passes} pass(es)){timing}{stopped}')
        for problem in bag.problems:
            cli.error(PROG, problem)
        if bag.problems:
            rc = cli.EXIT_ERROR
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return rc


if __name__ == '__main__':
    sys.exit(main())
