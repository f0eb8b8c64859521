"""record: write ROS 2 topics into a rosbag2-compatible MCAP bag (no rosbag2 needed).

    record [-o DIR] [TOPIC ...] [--all] [--max-duration S] [--max-size MB] [--stop-after S]

Topic types come from the graph (a topic is subscribed once a publisher of an installed type
appears; discovery repeats every `--discovery-period`). Subscriptions are RAW (the CDR bytes as
sent, never deserialised) in a PolledCallbackGroup and are drained with take_all after a Waiter
wakes up, so no executor runs per message (ros_io.py says why). Each batch is written in receive-time
order with log_time = received_timestamp and publish_time = source_timestamp (rmw, ns since
epoch). QoS requested like rosbag2 (reliable / transient_local only when every publisher offers
it) with a deep keep-last history (`--qos-depth`), and the publishers' offered profiles and type
hash go into the bag. Lost messages are detected from gaps in the publisher sequence numbers
(topics with one publisher) and reported. Progress is printed once a second.

SIGINT / SIGTERM finalise the bag (summary, metadata.yaml). After SIGKILL the open file is
readable by `info` / `replay` up to its last whole chunk (chunks are flushed every
`--flush-interval` seconds).
"""
from __future__ import annotations

import sys
import time

from . import cli
from . import schema as sc
from .writer import DEFAULT_CHUNK_SIZE, BagWriteError, BagWriter

PROG = 'record'
_NULL_HASH = 'RIHS01_' + '0' * 64


def parse_args(argv):
    p = cli.Parser(prog='record', description='Record topics into a rosbag2-compatible MCAP bag '
                   'directory (DIR/DIR_0.mcap + metadata.yaml v9).')
    p.add_argument('topics', nargs='*', metavar='TOPIC',
                   help='topics to record (relative names resolve in the node namespace)')
    p.add_argument('-a', '--all', action='store_true', help='record every (non-hidden) topic')
    p.add_argument('-o', '--output', metavar='DIR',
                   help='bag directory to create (default rosbag2_YYYY_MM_DD-HH_MM_SS)')
    p.add_argument('--max-duration', type=float, default=0.0, metavar='S',
                   help='start a new file after S seconds of messages (0 = never)')
    p.add_argument('--max-size', type=float, default=0.0, metavar='MB',
                   help='start a new file before one exceeds MB megabytes (10^6 B; 0 = never)')
    p.add_argument('--stop-after', type=float, default=0.0, metavar='S',
                   help='finalise and exit after S seconds (0 = run until SIGINT/SIGTERM)')
    p.add_argument('--include-hidden', action='store_true',
                   help='with --all, also record hidden topics (a name token starting with _)')
    p.add_argument('--qos-depth', type=int, default=1000, metavar='N',
                   help='keep-last depth of the recording subscriptions (default 1000)')
    p.add_argument('--chunk-size', type=int, default=DEFAULT_CHUNK_SIZE // 1024, metavar='KIB',
                   help='MCAP chunk size in KiB (default %(default)s)')
    p.add_argument('--flush-interval', type=float, default=0.5, metavar='S',
                   help='close the open chunk at least every S seconds (default %(default)s)')
    p.add_argument('--discovery-period', type=float, default=0.5, metavar='S',
                   help='look for new topics every S seconds (default %(default)s)')
    p.add_argument('--compression', choices=('none', 'zstd', 'lz4'), default='none',
                   help='MCAP chunk compression (rosbag2 default: none)')
    a = p.parse_args(argv)
    if not a.topics and not a.all:
        p.error('give topics to record or --all')
    for name in ('max_duration', 'max_size', 'stop_after'):
        if getattr(a, name) < 0:
            p.error(f'--{name.replace("_", "-")} must be >= 0')
    if a.qos_depth < 1 or a.chunk_size < 1 or a.flush_interval <= 0 or a.discovery_period <= 0:
        p.error('--qos-depth, --chunk-size, --flush-interval and --discovery-period must be > 0')
    return a


def qos_to_dict(q) -> dict:
    """rclpy QoSProfile (as offered by a publisher) -> rosbag2 v9 QoS dict."""
    from .metadata import qos_profile
    return qos_profile(history=int(q.history), depth=int(q.depth),
                       reliability=int(q.reliability), durability=int(q.durability),
                       deadline_ns=q.deadline.nanoseconds, lifespan_ns=q.lifespan.nanoseconds,
                       liveliness=int(q.liveliness),
                       liveliness_lease_duration_ns=q.liveliness_lease_duration.nanoseconds,
                       avoid_ros_namespace_conventions=bool(q.avoid_ros_namespace_conventions))


def _hidden(topic: str) -> bool:
    return any(tok.startswith('_') for tok in topic.split('/') if tok)


class _Recorded:
    __slots__ = ('name', 'sub', 'count', 'last_seq', 'lost', 'single_publisher')

    def __init__(self, name, sub):
        self.name, self.sub = name, sub
        self.count = 0
        self.last_seq = None
        self.lost = 0
        self.single_publisher = True


def _make_node_class():
    from rclpy.node import Node
    from rclpy.qos import (DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy)

    from ..ros_io import PolledCallbackGroup, Waiter

    class Recorder(Node):
        """Subscribes raw to the requested topics and writes every message to a BagWriter."""

        def __init__(self, args, writer: BagWriter):
            super().__init__('dsdm_bag_recorder')
            self.args = args
            self.writer = writer
            self.group = PolledCallbackGroup()
            self.recorded: dict[str, _Recorded] = {}
            self.warned: set[str] = set()
            self.requested = [self.resolve_topic_name(t) for t in args.topics]
            self.guard = self.create_guard_condition(lambda: None)
            self.waiter = None
            self._QoSProfile, self._History = QoSProfile, HistoryPolicy
            self._Reliability, self._Durability = ReliabilityPolicy, DurabilityPolicy
            self._Waiter = Waiter
            self.discover()

        def _warn_once(self, key: str, msg: str) -> None:
            if key not in self.warned:
                self.warned.add(key)
                cli.warn(PROG, msg)

        def discover(self) -> None:
            graph = dict(self.get_topic_names_and_types())
            if self.args.all:
                names = [n for n in graph if self.args.include_hidden or not _hidden(n)]
            else:
                names = self.requested
            changed = False
            for name in names:
                rec = self.recorded.get(name)
                if rec is not None:
                    single = self.count_publishers(name) <= 1
                    if single != rec.single_publisher:
                        rec.single_publisher = single
                        rec.last_seq = None       # sequence numbers are per publisher
                    continue
                types = graph.get(name)
                if not types:
                    continue                      # no publisher yet: look again later
                if len(types) > 1:
                    self._warn_once(name, f'topic {name} has several types {types}: skipped')
                    continue
                type_name = types[0]
                msg_type = sc.import_type(type_name)
                if msg_type is None:
                    self._warn_once(name, f'topic {name}: type {type_name} is not installed '
                                          f'here; not recorded')
                    continue
                infos = self.get_publishers_info_by_topic(name)
                if not infos:
                    continue
                offered = [qos_to_dict(i.qos_profile) for i in infos]
                rel = self._Reliability.RELIABLE if all(
                    i.qos_profile.reliability == self._Reliability.RELIABLE for i in infos) \
                    else self._Reliability.BEST_EFFORT
                dur = self._Durability.TRANSIENT_LOCAL if all(
                    i.qos_profile.durability == self._Durability.TRANSIENT_LOCAL
                    for i in infos) else self._Durability.VOLATILE
                qos = self._QoSProfile(history=self._History.KEEP_LAST,
                                       depth=self.args.qos_depth, reliability=rel,
                                       durability=dur)
                graph_hash = str(infos[0].topic_type_hash)
                type_hash = graph_hash if graph_hash.startswith('RIHS01_') and \
                    graph_hash != _NULL_HASH else ''
                self.writer.add_topic(name, type_name, offered, type_hash or None)
                sub = self.create_subscription(msg_type, name, lambda _m: None, qos,
                                               callback_group=self.group, raw=True)
                rec = _Recorded(name, sub)
                rec.single_publisher = len(infos) == 1
                self.recorded[name] = rec
                changed = True
                cli.say(PROG, f'subscribed to {name} [{type_name}]')
            if changed:
                self.waiter = self._Waiter(self.context, [r.sub for r in
                                                          self.recorded.values()], self.guard)

        def wait(self, timeout_s: float) -> None:
            if self.waiter is None:
                time.sleep(min(timeout_s, 0.05))
            else:
                self.waiter.wait(int(timeout_s * 1e9))

        def drain(self) -> int:
            """Take every queued message of every topic, write them in receive order."""
            batch = []
            for rec in self.recorded.values():
                handle, mtype = rec.sub.handle, rec.sub.msg_type
                while True:
                    got = handle.take_message(mtype, True)
                    if got is None:
                        break
                    data, info = got
                    seq = info.get('publication_sequence_number')
                    if seq is not None and rec.single_publisher:
                        if rec.last_seq is not None and seq > rec.last_seq + 1:
                            rec.lost += seq - rec.last_seq - 1
                        rec.last_seq = seq
                    rec.count += 1
                    batch.append((info['received_timestamp'], info['source_timestamp'],
                                  rec.name, data))
            if len(batch) > 1:
                batch.sort(key=lambda x: x[0])
            write = self.writer.write
            for recv, src, name, data in batch:
                write(name, data, recv, src)
            return len(batch)

    return Recorder


def default_output_name() -> str:
    return time.strftime('rosbag2_%Y_%m_%d-%H_%M_%S')


@cli.guarded(PROG)
def main(argv=None) -> int:
    args = parse_args(cli.user_args(argv))
    import rclpy

    out = args.output or default_output_name()
    try:
        writer = BagWriter(out, max_bytes=int(args.max_size * 1e6),
                           max_duration_ns=int(args.max_duration * 1e9),
                           chunk_size=args.chunk_size * 1024,
                           flush_interval=args.flush_interval, compression=args.compression)
    except BagWriteError as e:
        cli.error(PROG, str(e))
        return cli.EXIT_ERROR

    stop = cli.init_ros(argv)           # our own loop, no executor
    Recorder = _make_node_class()
    node = None
    rc = cli.EXIT_OK
    try:
        node = Recorder(args, writer)
        cli.say(PROG, f'recording to {writer.uri} '
                      f'({"all topics" if args.all else ", ".join(node.requested)})')
        t_start = time.monotonic()
        next_discovery = t_start + args.discovery_period
        next_progress = t_start + 1.0
        last_total, last_t = 0, t_start
        while stop['why'] is None:
            node.wait(0.1)
            node.drain()
            now = time.monotonic()
            writer.maybe_flush(now)
            if now >= next_discovery:
                node.discover()
                next_discovery = now + args.discovery_period
            if now >= next_progress:
                total = writer.message_count
                rate = (total - last_total) / max(1e-9, now - last_t)
                last_total, last_t = total, now
                per_topic = ', '.join(f'{r.name}: {r.count}' for r in node.recorded.values())
                waiting = [t for t in node.requested if t not in node.recorded]
                if waiting:
                    sep = ' | ' if per_topic else ''
                    per_topic += f'{sep}waiting for {", ".join(waiting)}'
                lost = sum(r.lost for r in node.recorded.values())
                cli.say(PROG, f'{now - t_start:6.1f} s | {total} msgs ({rate:.0f}/s) | '
                              f'{cli.format_size(writer.bytes_total)} | {per_topic or "-"}'
                              f'{f" | LOST {lost}" if lost else ""}')
                next_progress += 1.0
            if args.stop_after and now - t_start >= args.stop_after:
                stop['why'] = 'stop-after'
        node.drain()
    except BagWriteError as e:
        cli.error(PROG, str(e))
        rc = cli.EXIT_ERROR
    except OSError as e:
        cli.error(PROG, f'writing {writer.uri} failed: {e.strerror or e}')
        rc = cli.EXIT_ERROR
    finally:
        try:
            final = writer.close()
        except OSError as e:
            cli.error(PROG, f'finalising {writer.uri} failed: {e.strerror or e}')
            final, rc = None, cli.EXIT_ERROR
        lost = sum(r.lost for r in node.recorded.values()) if node else 0
        if final is not None:
            cli.say(PROG, f'stopped ({stop["why"] or "error"}): wrote {writer.uri}: '
                          f'{final["message_count"]} messages in '
                          f'{len(final["relative_file_paths"])} file(s), '
                          f'{cli.format_size(writer.bytes_total)}')
        if lost:
            per = ', '.join(f'{r.name}: {r.lost}' for r in node.recorded.values() if r.lost)
            cli.warn(PROG, f'{lost} messages were lost before the recorder took them ({per})')
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return rc


if __name__ == '__main__':
    sys.exit(main())
