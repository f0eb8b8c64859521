"""info: what `ros2 bag info` prints, for our bags and rosbag2's.

    info BAG          (a bag directory, with or without metadata.yaml, or a bare .mcap)

Layout and formats follow rosbag2_py's format_bag_meta_data (Jazzy): Files, Bag size, Storage
id, ROS Distro, Duration, Start, End, Messages, Topic information (sorted by name; service event
topics listed under Service information). A file that was not finalised (recording killed) or
is truncated / corrupt is described up to its last readable record and named on stderr; the exit
code is then 1 (0 when everything was read, also for an empty bag; 2 for a bad command line).
"""
from __future__ import annotations

import sys
import time

from . import cli
from .schema import is_service_event_topic

PROG = 'info'
_INDENT = ' ' * 19


def _time_parts(ns: int) -> tuple[str, str]:
    sec, frac = divmod(int(ns), 1_000_000_000)
    t = time.localtime(sec)
    day = time.strftime('%b', t) + ' ' + f'{t.tm_mday:2d}' + ' ' + time.strftime('%Y', t)
    return f'{day} {time.strftime("%H:%M:%S", t)}.{frac:09d}', f'{sec}.{frac:09d}'


def format_time_point(ns: int) -> str:
    human, secs = _time_parts(ns)
    return f'{human} ({secs})'


def format_duration(ns: int) -> str:
    sec, frac = divmod(int(ns), 1_000_000_000)
    return f'{sec}.{frac:09d}s'


def format_info(d: dict) -> str:
    """The text of `ros2 bag info` for a Bag.describe() dict."""
    lines = ['']
    files = d['files'] or ['']
    lines.append('Files:             ' + files[0])
    lines += [_INDENT + f for f in files[1:]]
    lines.append('Bag size:          ' + cli.format_size(d['bag_size']))
    lines.append('Storage id:        ' + (d['storage_id'] or 'mcap'))
    lines.append('ROS Distro:        ' + (d['ros_distro'] or 'unknown'))
    lines.append('Duration:          ' + format_duration(d['duration_ns']))
    lines.append('Start:             ' + format_time_point(d['start_ns']))
    lines.append('End:               ' + format_time_point(d['start_ns'] + d['duration_ns']))
    topics = sorted(d['topics'], key=lambda t: t.name)
    services = [t for t in topics if is_service_event_topic(t.name, t.type)]
    plain = [t for t in topics if not is_service_event_topic(t.name, t.type)]
    lines.append('Messages:          ' + str(d['message_count'] -
                                             sum(t.message_count for t in services)))
    rows = [f'Topic: {t.name} | Type: {t.type} | Count: {t.message_count} | '
            f'Serialization Format: {t.serialization_format}' for t in plain]
    lines.append('Topic information: ' + (rows[0] if rows else ''))
    lines += [_INDENT + r for r in rows[1:]]
    lines.append('Service:           ' + str(len(services)))
    srows = [f'Service: {t.name[:-len("/_service_event")]} | '
             f'Type: {t.type[:-len("_Event")]} | Event Count: {t.message_count} | '
             f'Serialization Format: {t.serialization_format}' for t in services]
    lines.append('Service information: ' + (srows[0] if srows else ''))
    lines += [' ' * 21 + r for r in srows[1:]]
    return '\n'.join(lines) + '\n'


def parse_args(argv):
    p = cli.Parser(prog='info', description='Describe a bag like `ros2 bag info`.')
    p.add_argument('bag', metavar='BAG', help='bag directory or .mcap file')
    return p.parse_args(argv)


@cli.guarded(PROG)
def main(argv=None) -> int:
    args = parse_args(cli.user_args(argv))
    bag, d = cli.open_described(PROG, args.bag)
    if bag is None:
        return cli.EXIT_ERROR
    sys.stdout.write(format_info(d))
    sys.stdout.flush()
    for problem in d['problems']:
        cli.warn(PROG, problem)
    return cli.EXIT_ERROR if d['problems'] else cli.EXIT_OK


if __name__ == '__main__':
    sys.exit(main())
