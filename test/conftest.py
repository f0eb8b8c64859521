"""Shared test harness.

Tiers (markers): unit tests of the pure modules (no rclpy, no processes); `integration` tests that
start real node processes over DDS on loopback; `e2e` checks of the main job.

`make test` has sourced the workspace and set ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and a
run-specific ROS_DOMAIN_ID. The `procs` fixture starts node processes in their own process group,
logs their output to a file, and always reaps them (SIGINT, then SIGTERM, then SIGKILL of the
group), even when the test fails. A session-end check fails the run if any process started here
is still alive.
"""
from __future__ import annotations

import itertools
import os
import subprocess
import sys

import pytest

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(REPO, 'test'))

from tools.processes import executable as _executable  # noqa: E402
from tools.processes import python_module, reap as _reap, start as _start  # noqa: E402,F401
from tools.waiting import wait_for  # noqa: E402,F401
from dsdm_driver.dds_profile import apply_lockstep_profile  # noqa: E402

# Every process of the test run (this one and the nodes it starts) gets the DSDM Fast DDS profile
# unless the user chose one: a writer's wait for its readers' acknowledgements (each lockstep
# sim and driver at exit) ends at the next heartbeat, 0.1 s instead of up to 3 s (README, "DDS
# tuning"). Set before any rclpy.init of this process.
apply_lockstep_profile()

_STARTED: list[subprocess.Popen] = []
_ns_counter = itertools.count()


def pytest_configure(config):
    config.addinivalue_line('markers', 'integration: starts real node processes over DDS')
    config.addinivalue_line('markers', 'e2e: end-to-end check of the main job')
    config.addinivalue_line('markers', 'realtime: 1 kHz wall-clock sim and driver processes')


@pytest.fixture(scope='session', autouse=True)
def _ros_environment():
    # Never leave loopback, never share a domain with another run.
    assert os.environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE') == 'LOCALHOST', \
        'run the tests with `make test` (it sets ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST)'
    assert os.environ.get('ROS_DOMAIN_ID'), 'run the tests with `make test` (ROS_DOMAIN_ID)'
    yield
    alive = [p for p in _STARTED if p.poll() is None]
    for p in alive:
        _reap(p)
    assert not alive, f'processes left running after the tests: {[p.args for p in alive]}'


class Procs:
    """Start processes for one test; `stop` and the fixture teardown reap them."""

    def __init__(self, tmp_path):
        self.tmp_path = tmp_path
        self.procs: list[subprocess.Popen] = []
        self.logs: dict[int, str] = {}

    def start(self, args, name=None, env=None, **kw) -> subprocess.Popen:
        """Start `args` (an executable, or python_module(...)) in its own process group,
        with test/ on PYTHONPATH; output to a log file read by log()."""
        name = name or os.path.basename(str(args[0]))
        log = str(self.tmp_path / f'{name}.{len(self.procs)}.log')
        p = _start(args, log, env, **kw)
        self.procs.append(p)
        _STARTED.append(p)
        self.logs[p.pid] = log
        return p

    def log(self, p) -> str:
        with open(self.logs[p.pid], 'rb') as f:
            return f.read().decode(errors='replace')

    def stop(self, p, grace: float = 5.0) -> int:
        _reap(p, grace)
        return p.returncode

    def wait(self, p, timeout: float) -> int:
        """p's exit status; if it is still running after `timeout` s, it is stopped (SIGINT
        first: a node prints its summary) and the test fails with the tail of every log of the
        test, so that a hang in CI says which process waited for what."""
        try:
            return p.wait(timeout)
        except subprocess.TimeoutExpired:
            _reap(p)
            logs = '\n'.join(f'--- {os.path.basename(self.logs[q.pid])} (exit {q.poll()}) ---\n'
                             + self.log(q)[-3000:] for q in self.procs)
            pytest.fail(f'{p.args[0]} still running after {timeout:g} s\n{logs}')

    def stop_all(self):
        for p in reversed(self.procs):
            if p.poll() is None:
                _reap(p)


@pytest.fixture
def procs(tmp_path):
    pr = Procs(tmp_path)
    try:
        yield pr
    finally:
        pr.stop_all()


@pytest.fixture
def namespace():
    """A namespace unique to this test, so tests never hear each other."""
    return f'/t{os.getpid()}_{next(_ns_counter)}'


def executable(package: str, exe: str) -> str:
    """Resolve an executable exactly as `ros2 run` does: <package prefix>/lib/<package>/<exe>."""
    path = _executable(package, exe)
    assert os.path.isfile(path) and os.access(path, os.X_OK), f'{path} is not an executable'
    return path


@pytest.fixture
def ros():
    """rclpy's default context for this test (the probe and test nodes use it), shut down
    after it whatever happens."""
    import rclpy
    rclpy.init()
    try:
        yield rclpy
    finally:
        rclpy.try_shutdown()


@pytest.fixture
def pair_factory(procs, namespace, ros):
    """make(...) -> tools.pair.Pair in a namespace of its own; every pair closed after the
    test (its driver stopped, its probe destroyed; the procs fixture reaps the rest)."""
    from tools.pair import Pair
    made = []

    def make(*args, **kw):
        p = Pair(procs, namespace + f'_{len(made)}', *args, **kw)
        made.append(p)
        return p
    try:
        yield make
    finally:
        for p in made:
            p.close()
