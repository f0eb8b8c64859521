"""Command-line plumbing shared by record / replay / info / report (no rclpy import).

Exit codes: 0 success; 1 the bag could not be read (or only partly: truncated / corrupt /
not finalised, after doing what was possible) or a runtime failure; 2 bad command line.
Errors and warnings are single lines on stderr, prefixed with the program name; no tracebacks.
"""
from __future__ import annotations

import argparse
import sys

EXIT_OK = 0
EXIT_ERROR = 1
EXIT_USAGE = 2


def split_args(argv) -> tuple[list[str], list[str]]:
    """(program arguments, arguments for rclpy.init) from argv (program name first).

    Only `--ros-args ... [--]` sections go to rclpy. We do not use rclpy's remove_ros_args: it
    also takes the legacy `FROM:=TO` remap syntax, which is what `replay --remap FROM:=TO` and
    rosbag2's own --remap look like."""
    argv = list(sys.argv if argv is None else argv)
    prog, rest = argv[:1], argv[1:]
    user, ros = [], []
    i = 0
    while i < len(rest):
        if rest[i] == '--ros-args':
            j = i + 1
            while j < len(rest) and rest[j] != '--':
                j += 1
            ros += rest[i:j]
            i = j + 1
        else:
            user.append(rest[i])
            i += 1
    return user, prog + ros


def user_args(argv) -> list[str]:
    """argv without the program name and without --ros-args sections."""
    return split_args(argv)[0]


def ros_args(argv) -> list[str]:
    """What to give rclpy.init(args=...): the program name and the --ros-args sections."""
    return split_args(argv)[1]


class Parser(argparse.ArgumentParser):
    """argparse that prints one-line usage errors (exit 2) and never a traceback."""

    def error(self, message):
        self.print_usage(sys.stderr)
        sys.stderr.write(f'{self.prog}: error: {message}\n')
        raise SystemExit(EXIT_USAGE)


def positive_float(text: str) -> float:
    """argparse type: a finite number > 0 (the message says which rule it broke)."""
    import math
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'not a number: {text!r}') from None
    if not (math.isfinite(v) and v > 0.0):
        raise argparse.ArgumentTypeError(f'must be a finite number > 0, got {text}')
    return v


def warn(prog: str, msg: str) -> None:
    sys.stderr.write(f'[{prog}] warning: {msg}\n')
    sys.stderr.flush()


def error(prog: str, msg: str) -> None:
    sys.stderr.write(f'[{prog}] error: {msg}\n')
    sys.stderr.flush()


def say(prog: str, msg: str) -> None:
    sys.stdout.write(f'[{prog}] {msg}\n')
    sys.stdout.flush()


def format_size(n: int) -> str:
    """rosbag2's format_file_size: B, KiB, MiB, GiB, TiB with one decimal above bytes."""
    size = float(n)
    units = ['B', 'KiB', 'MiB', 'GiB', 'TiB']
    i = 0
    while size >= 1024 and i < 4:
        size /= 1024
        i += 1
    return f'{size:.0f} {units[i]}' if i == 0 else f'{size:.1f} {units[i]}'


def init_ros(argv) -> dict:
    """rclpy.init with the --ros-args of argv and our own SIGINT / SIGTERM handlers (the tools
    run their own loops, no executor: rclpy's handler would shut the context down under
    them). Returns {'why': None}; a signal sets 'why' to its name, and the loops stop."""
    import signal

    import rclpy
    from rclpy.signals import SignalHandlerOptions
    stop = {'why': None}

    def on_signal(signum, _frame):
        stop['why'] = signal.Signals(signum).name
    rclpy.init(args=ros_args(argv), signal_handler_options=SignalHandlerOptions.NO)
    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    return stop


def open_described(prog: str, path: str):
    """(bag, bag.describe()) of `path`, or (None, None) after one error line."""
    from .reader import BagError, open_bag
    try:
        bag = open_bag(path)
        return bag, bag.describe()
    except BagError as e:
        error(prog, str(e))
        return None, None


def guarded(prog: str):
    """Decorator for main(): an unexpected exception becomes one error line and exit 1
    (set DSDM_DEBUG=1 to see the traceback); Ctrl-C outside our own handling exits 130."""
    def wrap(fn):
        import functools
        import os

        @functools.wraps(fn)
        def main(argv=None):
            try:
                return fn(argv)
            except KeyboardInterrupt:
                return 130
            except SystemExit:
                raise
            except Exception as e:  # noqa: BLE001 - the user gets one line, never a traceback
                if os.environ.get('DSDM_DEBUG'):
                    raise
                error(prog, f'unexpected {type(e).__name__}: {e}')
                return EXIT_ERROR
        return main
    return wrap
