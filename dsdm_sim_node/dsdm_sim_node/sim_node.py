"""`ros2 run dsdm_sim_node node`: the simulated DSDM actuator(s) behind the hardware topics.

Topics (relative, so `--ros-args -r __ns:=/arm/joint2` gives one actuator per namespace):
  sub  dsdm/hw/effort    dsdm_msgs/ActuatorEffort    (HW_QOS) torques, brake request, enable
  pub  dsdm/hw/feedback  dsdm_msgs/ActuatorFeedback  (HW_QOS) encoders, velocities, brake, 1/period
  pub  dsdm/sim/truth    dsdm_msgs/SimTruth          ground truth, right after each feedback
  pub  /clock            rosgraph_msgs/Clock         lockstep only (sim.publish_clock)

Several actuators in one process (issue 13): with the parameter `actuators: [shoulder, elbow]`
(params file or `-p actuators:="[shoulder, elbow]"`) the node simulates one independent joint
per name (a SimJoint: its own SimCore, publishers and effort subscription) on the topics
`<joint>/dsdm/hw/effort`, `<joint>/dsdm/hw/feedback` and `<joint>/dsdm/sim/truth` (still
relative: the namespace prefixes them), with one /clock for the process. A joint's parameters are
the unprefixed plant.* / sim.* overlaid with its own `<joint>.plant.*` / `<joint>.sim.*` (a
scenario and faults per joint: `elbow.sim.scenario`, `elbow.sim.fault`); the loop-wide keys
(sim_params.SIM_LOOP_KEYS: pacing, rate, publish_clock, rt_priority, cpu_affinity,
lockstep_timeout) are the node's. No `actuators`: one unnamed joint on the topics above, the
node of before.

Pacing (sim.pacing; README, "Topics and messages"):
  lockstep  publish /clock, then every joint's feedback k and truth k; wait for every joint's
            effort answering k (at most sim.lockstep_timeout of wall time for all of them, then
            a joint without one steps without it: the effort watchdog runs on sim time);
            integrate one period of every joint; k += 1. Deterministic, faster than real time.
            Stamps are sim time from 0.
  realtime  1 kHz on absolute deadlines (pacing.DeadlineLoop, in its own thread): take each
            joint's newest effort, integrate one period of every joint, publish. Stamps are the
            node clock at the sample.
The effort subscriptions are polled (ros_io.PolledCallbackGroup, raw CDR), the messages on the
1 kHz path are CDR bytes (dsdm_driver/cdr.py); the executor in the main thread only serves
parameters.

Parameters: every plant.* and sim.* key of the schema (sim_params.py), with defaults from
`params_file` (default: the installed config/dsdm_prototype.yaml); sim.scenario names a file of
config/scenarios. With `actuators`, `<joint>.plant.*` / `<joint>.sim.*` too (dsdm_driver/ros_joint_params.py).
Runtime changes are validated (sim.effort_timeout, sim.lockstep_timeout; a joint's
`<joint>.sim.effort_timeout`).
"""
from __future__ import annotations

import argparse
import signal
import sys
import threading
import time
import traceback

import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node

from dsdm_driver import params as P
from dsdm_driver import ros_params
from dsdm_driver.qos import CLOCK_QOS, HW_QOS, TRUTH_QOS, writer_qos
from dsdm_driver.pacing import periods_per_publish
from dsdm_driver.ros_io import PolledCallbackGroup, SignalWake, flush_publishers, take
from dsdm_msgs.msg import ActuatorEffort, ActuatorFeedback, SimTruth
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.utilities import remove_ros_args
from rosgraph_msgs.msg import Clock

from dsdm_driver.cdr import EFFORT
from . import faults
from dsdm_driver import ros_joint_params as JP
from . import sim_params as SP
from .scenario import load_scenario
from .sim_core import SimCore


SECTIONS = SP.SECTIONS
WAIT_FOR_SETTLE_S = 0.25   # [s wall] after --wait-for is satisfied, before sample 0
# [s wall] at exit, until every reliable reader has acknowledged the last samples: after a run
# that ended by itself the bag's completeness is the point, and a recorder that lost samples
# (its shared-memory port full under load) is repaired only at the writer's next heartbeats,
# seconds apart (seen: the last 31 truth samples of four lockstep pairs not back in 5 s);
# after Ctrl-C / SIGTERM the user is waiting
FLUSH_END_OF_RUN_S = 20.0
FLUSH_S = 5.0
# [s] the main thread's spin timeout: its services, subscriptions, SIGINT (rclpy), SIGTERM
# (SignalWake) and the run's end end or wake it, so it only bounds the idle wake-ups
IDLE_SPIN_S = 1.0

USAGE = """\
usage: node [--max-steps N] [--duration S] [--wait-for TOPIC=N ...] [--wait-for-effort]
            [--help] [--ros-args ...]

The simulated DSDM actuator (hybrid plant, brake, motors, encoders, environment) behind the
hardware topics dsdm/hw/effort -> dsdm/hw/feedback, plus dsdm/sim/truth and /clock (lockstep).
With the parameter actuators (e.g. -p actuators:="[shoulder, elbow]") one process simulates
one independent joint per name, on JOINT/dsdm/hw/effort -> JOINT/dsdm/hw/feedback and
JOINT/dsdm/sim/truth (relative: the namespace prefixes them), with one /clock.

options:
  --max-steps N   stop after N periods and exit 0 (default: run until SIGINT)
  --duration S    stop after S seconds of sim time and exit 0
  --wait-for TOPIC=N
                  before the first sample, wait until TOPIC (relative names resolve in the
                  node's namespace) has N subscribers, e.g. dsdm/hw/feedback=2 for a driver and
                  a recorder (repeatable; 60 s at most, then exit 2)
  --wait-for-effort
                  realtime: also wait until a driver's effort has arrived (on every joint's
                  effort topic; a realtime driver publishes fail-safe efforts before it hears
                  a drive), so that discovery is done both ways before sample 0 and nothing of
                  the run is lost to it (60 s at most, then exit 2)
  -h, --help      show this help and exit

ROS parameters (--ros-args -p NAME:=VALUE, or --params-file FILE):
  params_file     parameter file with the plant.* and sim.* defaults (default: the installed
                  config/dsdm_prototype.yaml)
  actuators       joint names this process simulates (string array; default: none = one
                  unnamed actuator on the topics above); each joint JOINT takes the plant.* and
                  sim.* values, overridden by its own JOINT.plant.* / JOINT.sim.* (e.g.
                  -p elbow.sim.scenario:=stiff_object, -p elbow.plant.r1:=30.0); sim.pacing,
                  sim.rate, sim.publish_clock, sim.rt_priority and sim.lockstep_timeout serve
                  every joint (one loop) and are not set per joint
  sim.scenario    scenario name in config/scenarios (free_motion, fixed_ground, stiff_object,
                  compliant_object, constant_speed_shift) or a path; "" = free motion
  sim.pacing      lockstep | realtime;  plant.*, sim.*: see config/dsdm_prototype.yaml
  sim.fault       injected fault (brake_no_engage, brake_late, brake_slip, encoder_jump,
                  encoder_frozen, feedback_dropout, sequence_gap, torque_loss, restart) at
                  sim.fault_time [s sim], with sim.fault_duration/_motor/_ticks/_periods/
                  _delay/_holding_torque; a scenario's faults: list gives several
                  (per joint: JOINT.sim.fault, ...)
exit status: 0 done or interrupted, 2 bad parameters or scenario (one error line on stderr).
"""

ACTUATORS_DESCRIPTION = (
    'joints this process simulates, each on JOINT/dsdm/hw/{effort,feedback} and '
    'JOINT/dsdm/sim/truth with its own JOINT.plant.* / JOINT.sim.* parameters (the unprefixed '
    'ones are their defaults); not set or [] = one unnamed actuator on dsdm/hw/*')


def _parse(argv):
    args = remove_ros_args(args=list(argv))[1:]
    ap = argparse.ArgumentParser(prog='node', add_help=False)
    ap.add_argument('-h', '--help', action='store_true')
    ap.add_argument('--max-steps', type=int, default=0)
    ap.add_argument('--duration', type=float, default=0.0)
    ap.add_argument('--wait-for', action='append', default=[])
    ap.add_argument('--wait-for-effort', action='store_true')
    ns, rest = ap.parse_known_args(args)
    return ns, rest


class _Fail(Exception):
    pass


def _joint_error(joint: str, e: Exception) -> str:
    """A scenario or fault error of one joint, naming the joint's parameter."""
    text = str(e)
    if not joint:
        return text
    return f'{joint}.{text}' if text.startswith('sim.') else f'{joint}.sim.scenario: {text}'


class SimJoint:
    """One simulated actuator of the node: its SimCore, its publishers and effort subscription,
    its effort intake and counters. `name` '' is the single unnamed actuator (topics without a
    prefix)."""

    def __init__(self, node: 'SimNode', name: str, values, scenario):
        self.name = name
        self.values = values
        self.pp = P.plant_params(values)
        self.sp = SP.sim_params(values)
        self.scenario = scenario
        prefix = f'{name}/' if name else ''
        self.label = f'{name}: ' if name else ''
        self.core = SimCore(self.pp, self.sp, scenario, log=self._log)
        self._logger = node.get_logger()
        # the writer histories of the pacing (qos.writer_qos): deep in lockstep, which does not
        # wait for recorders; shallower in realtime, where a deep one stalls this process
        self.fb_topic = prefix + 'dsdm/hw/feedback'
        self.effort_topic = prefix + 'dsdm/hw/effort'
        realtime = self.sp.pacing == 'realtime'
        self.pub_fb = node.create_publisher(ActuatorFeedback, self.fb_topic,
                                            writer_qos(HW_QOS, realtime))
        self.pub_truth = node.create_publisher(SimTruth, prefix + 'dsdm/sim/truth',
                                               writer_qos(TRUTH_QOS, realtime))
        self.sub_effort = node.create_subscription(
            ActuatorEffort, self.effort_topic, lambda m: None, HW_QOS,
            callback_group=PolledCallbackGroup(), raw=True)
        self.sent_feedback = self.sent_truth = 0
        # dsdm/sim/truth every `truth_every` samples (sim.truth_rate; 0: none)
        self.truth_every = periods_per_publish(self.sp.rate, self.sp.truth_rate)
        self._truth_phase = 0
        self.effort = None            # lockstep: the answer to the current sample, once taken
        self.answered = False         # lockstep: an effort has answered one of its samples
        self.unanswered = 0           # lockstep: samples stepped without an answer (timeout)
        self._effort_publishers = 0

    def _log(self, level, text):
        # one call site per severity: rclpy refuses a call site whose severity changes
        if level == 'warn':
            self._logger.warning(self.label + text)
        else:
            self._logger.info(self.label + text)

    def on_params(self, values):
        self.values = values
        self.core.effort_timeout = values['sim.effort_timeout']

    def check_effort_publishers(self) -> None:
        """Like a drive that sees two masters: more than one publisher on its effort topic (two
        drivers in one namespace, or a replay) is reported once, when it appears."""
        n = self.sub_effort.get_publisher_count()
        if n > 1 and self._effort_publishers <= 1:
            self._logger.error(
                f'{n} publishers on {self.sub_effort.topic_name}: more than one driver '
                'commands this drive; it applies whichever effort answers the sample')
        self._effort_publishers = n

    def take_efforts(self, want_seq):
        """Drain the subscription; return the effort answering want_seq (or, with
        want_seq None, the newest one), else None."""
        core = self.core
        found = None
        sub = self.sub_effort
        while True:
            got = take(sub)
            if got is None:
                return found
            e = EFFORT.unpack(got[0])
            if e is None:
                core.bad_efforts += 1
                continue
            e = e[1]              # (feedback_sequence, m1_torque, m2_torque, brake, enable)
            if want_seq is None:
                if found is not None and e[0] < found[0]:
                    core.late_efforts += 1
                    continue
                found = e
            elif e[0] == want_seq:
                found = e
            elif e[0] < want_seq:
                core.late_efforts += 1

    def publish_sample(self):
        """Feedback (unless an injected fault silences this sample) and truth."""
        core = self.core
        if core.silent:
            core.sample()                  # the drive still samples its encoders
        else:
            self.pub_fb.publish(core.feedback())
            self.sent_feedback += 1
        if self.truth_every:
            if self._truth_phase == 0:
                self.pub_truth.publish(core.truth())
                self.sent_truth += 1
            self._truth_phase = (self._truth_phase + 1) % self.truth_every

    def resend_feedback(self):
        self.pub_fb.publish(self.core.feedback())
        self.sent_feedback += 1


class _EffortWaiter:
    """Block until one of the given effort subscriptions has data, the guard fires or the
    timeout (ros_io.Waiter over a subset: the joints still waiting for their answer, so that a
    joint that has answered does not wake the wait again). The wait set is built once."""

    def __init__(self, context, n_subs, guard):
        self._guard = guard
        self._ws = _rclpy.WaitSet(n_subs, 1, 0, 0, 0, 0, context.handle)

    def wait(self, joints, timeout_ns: int) -> None:
        ws = self._ws
        ws.clear_entities()
        for j in joints:
            ws.add_subscription(j.sub_effort.handle)
        ws.add_guard_condition(self._guard.handle)
        ws.wait(timeout_ns)


class SimNode(Node):
    """The sim node; `run_loop()` is the 1 kHz loop (call it in its own thread). `joints` are
    its actuators (SimJoint; one unnamed one without the `actuators` parameter)."""

    def __init__(self, max_steps: int = 0, duration: float = 0.0, wait_for=(),
                 wait_for_effort: bool = False, **node_kwargs):
        super().__init__('dsdm_sim', **node_kwargs)
        self.waiting_for_driver = False    # lockstep: polling for a feedback subscriber
        self.wait_wants = list(wait_for)
        self.wait_effort = wait_for_effort
        self.error_text = ''
        try:
            pf = self.declare_parameter('params_file', P.default_parameter_file()).value
            self.actuators = JP.declare_actuators(self, ACTUATORS_DESCRIPTION)
            if self.actuators:
                values, joint_values = JP.declare_joint_parameters(
                    self, SP.SCHEMA, SECTIONS, self.actuators, SP.SIM_LOOP_KEYS)
            else:
                defaults = SP.SCHEMA.load_file(pf, SECTIONS,
                                               node_fqn=self.get_fully_qualified_name())
                values = ros_params.declare_section_parameters(self, SP.SCHEMA, SECTIONS,
                                                               defaults)
                joint_values = {'': values}
            unknown = JP.undeclared_joint_overrides(self, SECTIONS, self.actuators,
                                                    SP.SIM_LOOP_KEYS)
            if unknown:
                raise _Fail(f"unknown parameter(s) {', '.join(unknown)} (from --params-file "
                            'or -p): not parameters of dsdm_sim_node (see --help)')
            self.values = values
            scenarios = {}
            for name, v in joint_values.items():
                sp = SP.sim_params(v)
                try:
                    scenarios[name] = load_scenario(sp.scenario)
                    faults.from_params(sp)       # validated here: errors name the parameter
                except P.ParameterError as e:
                    raise _Fail(_joint_error(name, e)) from None
        except P.ParameterError as e:
            raise _Fail(str(e)) from None
        except Exception as e:  # noqa: BLE001 - rclpy's own override errors
            if type(e).__module__.startswith('rclpy'):
                raise _Fail(str(e)) from None
            raise
        self.joints = tuple(SimJoint(self, name, v, scenarios[name])
                            for name, v in joint_values.items())
        j0 = self.joints[0]
        self.sp = j0.sp                    # the loop-wide keys are the same for every joint
        self.pp = j0.pp
        self.scenario = j0.scenario
        steps = max_steps
        if duration > 0.0:
            d = int(round(duration * self.sp.rate))
            steps = min(steps, d) if steps else d
        self.max_steps = steps
        self.lockstep_timeout = self.sp.lockstep_timeout
        if self.actuators:
            self.add_on_set_parameters_callback(JP.refuse_shared_runtime(
                SP.SCHEMA, SECTIONS, self.actuators, SP.SIM_LOOP_KEYS))
        self.add_on_set_parameters_callback(
            ros_params.RuntimeValidator(SP.SCHEMA, values, SECTIONS, self._on_params))
        for j in self.joints:
            if j.name:
                self.add_on_set_parameters_callback(JP.JointRuntimeValidator(
                    j.name, SP.SCHEMA, j.values, SECTIONS, j.on_params))
        self.publish_clock = self.sp.publish_clock and self.sp.pacing == 'lockstep'
        self.pub_clock = (self.create_publisher(Clock, '/clock', CLOCK_QOS)
                          if self.publish_clock else None)
        self.guard = self.create_guard_condition(lambda: None)
        self.waiter = _EffortWaiter(self.context, len(self.joints), self.guard)
        self.create_timer(1.0, self._check_effort_publishers)
        self.stop = threading.Event()
        self.sent_clock = 0
        self.error = None
        self.done = threading.Event()
        self.wall = 0.0
        self.steps = 0                     # periods integrated
        self.overruns = 0
        self._t0 = None                    # perf_counter at the first answered sample
        self._loop = None
        log = self.get_logger()
        if not self.actuators:
            log.info(f'{self.sp.pacing} at {self.sp.rate:g} Hz x {self.sp.substeps} sub-steps, '
                     f'scenario {self.scenario.name}: {j0.core.plant.env.describe()}'
                     + (f', {self.max_steps} steps' if self.max_steps else ''))
        else:
            log.info(f'{self.sp.pacing} at {self.sp.rate:g} Hz, {len(self.joints)} actuators '
                     f'({", ".join(self.actuators)})'
                     + (f', {self.max_steps} steps' if self.max_steps else ''))
            for j in self.joints:
                log.info(f'{j.name}: {j.sp.substeps} sub-steps, scenario {j.scenario.name}: '
                         f'{j.core.plant.env.describe()}')

    # ---- totals (the exit summary) ---------------------------------------------------------
    @property
    def core(self) -> SimCore:
        """The first joint's core (the only one without `actuators`)."""
        return self.joints[0].core

    @property
    def sent_feedback(self) -> int:
        return sum(j.sent_feedback for j in self.joints)

    @property
    def sent_truth(self) -> int:
        return sum(j.sent_truth for j in self.joints)

    def _check_effort_publishers(self) -> None:
        for j in self.joints:
            j.check_effort_publishers()

    def wait_for_subscribers(self, wants, timeout=60.0):
        """Block until every (topic, n) has n subscribers; False on timeout or stop."""
        deadline = time.monotonic() + timeout
        while not self.stop.is_set():
            missing = [(t, n) for t, n in wants if self.count_subscribers(t) < n]
            if not missing:
                # this node sees the subscriptions; the other publishers on these topics (the
                # driver's effort and state for a recorder) match them moments later: settle,
                # so that sample 0 and its answer reach every reader
                self.stop.wait(WAIT_FOR_SETTLE_S)
                return True
            if time.monotonic() > deadline:
                self.error_text = 'timed out waiting for subscribers: ' + ', '.join(
                    f'{t} has {self.count_subscribers(t)} of {n}' for t, n in missing)
                return False
            self.stop.wait(0.01)
        return False

    def wait_for_first_effort(self, timeout=60.0) -> bool:
        """Block until an effort has arrived on every joint's topic (taken and dropped: sample 0
        has not been sent, so it answers nothing); then settle as wait_for_subscribers does.
        False on timeout or stop."""
        pending = list(self.joints)
        self._wait_efforts(pending, timeout, newest=True)  # taken: the newest, all drained
        for j in self.joints:
            j.effort = None
        if pending:
            if not self.stop.is_set():
                self.error_text = (
                    'timed out waiting for an effort on '
                    + ', '.join(j.effort_topic for j in pending)
                    + ': is a realtime driver running in this namespace?')
            return False
        self.stop.wait(WAIT_FOR_SETTLE_S)
        return True

    def _on_params(self, values):
        self.values = values
        self.lockstep_timeout = values['sim.lockstep_timeout']
        if not self.actuators:
            self.joints[0].on_params(values)

    def flush_publishers(self, timeout_s: float = FLUSH_S) -> None:
        """Before exiting: wait (bounded) until every reliable reader (a recorder that lags
        the lockstep) has acknowledged what was published; a process that exits takes its
        unacknowledged samples with it."""
        pubs = [p for j in self.joints for p in (j.pub_fb, j.pub_truth)] + [self.pub_clock]
        for topic in flush_publishers(self.context, pubs, timeout_s):
            text = f'{topic}: not every reader acknowledged the last samples before exit'
            if self.context.ok():
                self.get_logger().warning(text)
            else:                          # Ctrl-C shut the context down meanwhile
                print(f'[dsdm_sim] {text}', file=sys.stderr)

    def request_stop(self):
        self.stop.set()
        self.guard.trigger()

    # ---- effort intake -------------------------------------------------------------------
    def _wait_efforts(self, pending: list, timeout_s: float, newest: bool = False) -> None:
        """Take, for each joint of `pending`, the effort answering its current sample (or, with
        `newest`, its newest effort) into joint.effort, removing the joint from `pending`;
        at most timeout_s of wall time for all of them (or until stop). The joints left in
        `pending` got none."""
        deadline = time.monotonic() + timeout_s
        waiter = self.waiter
        while not self.stop.is_set():
            i = 0
            while i < len(pending):
                j = pending[i]
                e = j.take_efforts(None if newest else j.core.seq)
                if e is None:
                    i += 1
                    continue
                j.effort = e
                j.answered = True
                del pending[i]
            if not pending:
                return
            rem = deadline - time.monotonic()
            if rem <= 0.0:
                return
            waiter.wait(pending, int(rem * 1e9))

    # ---- loops -----------------------------------------------------------------------------
    def run_loop(self):
        try:
            if self.wait_wants and not self.wait_for_subscribers(self.wait_wants):
                return
            if self.wait_effort and self.sp.pacing == 'realtime' and \
                    not self.wait_for_first_effort():
                return
            if self.sp.pacing == 'lockstep':
                self._lockstep()
            else:
                self._realtime()
        except Exception as e:  # noqa: BLE001 - reported by main(), exit status 1
            # Ctrl-C: rclpy's signal handler shuts the context down before main() asks this
            # thread to stop, and the next rcl call here fails: that is a stop, not an error
            if not self.stop.is_set() and self.context.ok():
                self.error = e
                traceback.print_exc()
        finally:
            # the summary holds however the loop ended (a Ctrl-C included)
            if self._t0 is not None:
                self.wall = time.perf_counter() - self._t0
            self.overruns = self._loop.overruns if self._loop is not None else 0
            self.done.set()

    def _publish_samples(self):
        """/clock (one for all joints: they share sim time), then each joint's feedback (unless
        an injected fault silences its sample) and truth."""
        if self.pub_clock is not None:
            self.pub_clock.publish(self.joints[0].core.clock())
            self.sent_clock += 1
        for j in self.joints:
            j.publish_sample()

    def _wait_for_drivers(self):
        """A driver must be there before sample 0, or it would be lost: every joint's feedback
        topic needs a subscriber."""
        joints = self.joints
        t_log = time.monotonic() + 2.0
        self.waiting_for_driver = True
        while not self.stop.is_set():
            missing = [j for j in joints if j.pub_fb.get_subscription_count() == 0]
            if not missing:
                break
            if time.monotonic() > t_log:
                self.get_logger().info('lockstep: waiting for a subscriber of '
                                       + ', '.join(j.fb_topic for j in missing))
                t_log = float('inf')
            self.stop.wait(0.005)
        self.waiting_for_driver = False

    def _lockstep(self):
        joints = self.joints
        self._wait_for_drivers()
        if self.stop.is_set():             # stopped while waiting: no sample 0
            return
        starting = True                    # until every joint's driver has answered once
        t_log = time.monotonic() + 2.0
        pending = []
        self._t0 = time.perf_counter()
        self._publish_samples()
        while not self.stop.is_set():
            if self.max_steps and self.steps >= self.max_steps:
                break
            # the joints whose answer is awaited (a sample an injected fault did not publish:
            # nobody answers it)
            pending.clear()
            for j in joints:
                if j.effort is None and not j.core.silent:
                    pending.append(j)
            if pending:
                self._wait_efforts(pending, min(0.1, self.lockstep_timeout) if starting
                                   else self.lockstep_timeout)
                if pending and not starting and not self.stop.is_set():
                    self._count_unanswered(pending)    # left without an answer
            if starting:
                # until a joint's first answer, re-send its sample (discovery may still be
                # going on); the lockstep starts when every joint has answered
                late = [j for j in pending if not j.answered]
                if late:
                    if not self.stop.is_set():
                        for j in late:
                            j.resend_feedback()
                        if time.monotonic() > t_log:
                            self._log_no_answer_yet(late)
                            t_log = float('inf')
                    continue
                if all(j.answered or j.core.silent for j in joints):
                    starting = not all(j.answered for j in joints)
                    if not starting:
                        if t_log == float('inf'):       # "no answer yet" was logged
                            self.get_logger().info(
                                'lockstep: answered after '
                                f'{time.perf_counter() - self._t0:.1f} s (wall); running')
                        self._t0 = time.perf_counter()
            if self.stop.is_set():
                break
            for j in joints:
                j.core.step(j.effort)
                j.effort = None
            self.steps += 1
            self._publish_samples()

    def _log_no_answer_yet(self, late) -> None:
        """Start-up without an answer for a while: which effort topics, and whether a driver's
        effort publisher is matched at all (discovery), so a stuck start says why."""
        topics = ', '.join(f'{j.effort_topic} ({j.sub_effort.get_publisher_count()} '
                           'publishers)' for j in late)
        self.get_logger().info(f'lockstep: no answer yet on {topics}: sample 0 is re-sent '
                               'until a driver answers it')

    def _count_unanswered(self, late) -> None:
        """The joints of `late` step without an answer to their sample: counted (the summary's
        `unanswered`), the first one of each joint logged (a driver that died or stopped
        answering slows the run to one sample per sim.lockstep_timeout)."""
        for j in late:
            j.unanswered += 1
            if j.unanswered == 1:
                self.get_logger().warning(
                    f'lockstep: no answer to sample {j.core.seq} on {j.effort_topic} within '
                    f'{self.lockstep_timeout:g} s (wall): stepping without it; the summary '
                    'counts them (unanswered)')

    def _realtime(self):
        from dsdm_driver import rt
        from dsdm_driver.pacing import DeadlineLoop
        problems = rt.go_realtime(self.sp.rt_priority, rt.parse_cpus(self.sp.cpu_affinity),
                                  False)
        if problems:
            self.get_logger().warning('real-time scheduling: ' + '; '.join(problems))
        joints = self.joints
        now_ns = self.get_clock().now().nanoseconds
        for j in joints:
            j.core.stamp_offset_ns = now_ns
        loop = DeadlineLoop(self.sp.rate)
        self._t0 = time.perf_counter()
        self._publish_samples()
        loop.start()
        self._loop = loop
        while not self.stop.is_set():
            if self.max_steps and self.steps >= self.max_steps:
                break
            skipped = loop.wait()
            if self.max_steps:
                skipped = min(skipped, self.max_steps - self.steps - 1)
            for j in joints:
                core = j.core
                core.step(j.take_efforts(None))
                for _ in range(skipped):   # periods the loop missed still pass in sim time;
                    core.sample()          # the drive samples its encoders every period
                    core.step(None)
            self.steps += 1 + skipped
            self._publish_samples()


def _summary(node: SimNode, say) -> None:
    """The exit summary: the totals over the joints (one joint: its own), and with
    `actuators` one line per joint."""
    steps = node.steps
    wall = node.wall
    rate = steps / wall if wall > 0 else 0.0
    joints = node.joints
    cores = [j.core for j in joints]
    say(
        f'done: {steps} steps in {wall:.3f} s wall ({rate:.0f} steps/s), sim time '
        f'{cores[0].plant.t:.3f} s, efforts {sum(c.efforts for c in cores)}, late '
        f'{sum(c.late_efforts for c in cores)}, bad {sum(c.bad_efforts for c in cores)}, '
        f'saturated {sum(c.plant.saturated_inputs for c in cores)}, watchdog trips '
        f'{sum(c.watchdog_trips for c in cores)}')
    if node.actuators:
        for j in joints:
            c = j.core
            say(f'  {j.name}: efforts {c.efforts}, late {c.late_efforts}, bad {c.bad_efforts}, '
                f'saturated {c.plant.saturated_inputs}, watchdog trips {c.watchdog_trips}')
    print(f'[sim] steps={steps} wall={wall:.6f} rate={rate:.1f} '
          f'sent_feedback={node.sent_feedback} sent_truth={node.sent_truth} '
          f'sent_clock={node.sent_clock} restarts={sum(c.restarts for c in cores)} '
          f'dropped={sum(c.dropped_samples for c in cores)} '
          f'unanswered={sum(j.unanswered for j in joints)}', flush=True)
    if node.actuators:
        for j in joints:
            c = j.core
            print(f'[sim:{j.name}] sent_feedback={j.sent_feedback} sent_truth={j.sent_truth} '
                  f'efforts={c.efforts} late={c.late_efforts} bad={c.bad_efforts} '
                  f'watchdog_trips={c.watchdog_trips} restarts={c.restarts} '
                  f'dropped={c.dropped_samples} unanswered={j.unanswered}', flush=True)


def main(argv=None):
    argv = sys.argv if argv is None else argv
    try:
        opts, rest = _parse(argv)
    except SystemExit as e:      # argparse error: it printed the reason
        return 2 if e.code else 0
    except _rclpy.RCLInvalidROSArgsError as e:
        print(f'dsdm_sim_node: error: {ros_params.ros_args_error(argv, e)}', file=sys.stderr)
        return 2
    if opts.help:
        print(USAGE, end='')
        return 0
    if rest:
        print(f'node: error: unknown argument {rest[0]!r} (see --help)', file=sys.stderr)
        return 2
    wants = []
    for w in opts.wait_for:
        topic, _, n = w.rpartition('=')
        if not topic or not n.isdigit():
            print(f'node: error: --wait-for {w!r}: expected TOPIC=N', file=sys.stderr)
            return 2
        wants.append((topic, int(n)))
    rclpy.init(args=argv)
    node = None
    rc = 0
    try:
        try:
            node = SimNode(max_steps=opts.max_steps, duration=opts.duration, wait_for=wants,
                           wait_for_effort=opts.wait_for_effort)
        except _Fail as e:
            print(f'dsdm_sim_node: error: {e}', file=sys.stderr)
            return 2
        signal.signal(signal.SIGTERM, lambda *_: node.request_stop())
        th = threading.Thread(target=node.run_loop, name='sim_loop', daemon=True)
        th.start()
        ex = SingleThreadedExecutor(context=node.context)
        ex.add_node(node)
        waker = SignalWake(node)        # SIGTERM (a Python handler) is served at once
        # and the run's end: the experiment harness stops the driver when this process logs
        # its summary
        threading.Thread(target=lambda: (node.done.wait(), waker.wake()), name='sim_done',
                         daemon=True).start()
        try:
            while not node.done.is_set():
                ex.spin_once(timeout_sec=IDLE_SPIN_S)
        except (KeyboardInterrupt, ExternalShutdownException):
            pass
        finally:
            waker.close()
        finished = not node.stop.is_set()   # the run's end (--max-steps, --duration), no signal
        node.request_stop()
        th.join(5.0)
        say = (node.get_logger().info if node.context.ok() else
               (lambda text: print(f'[dsdm_sim] {text}', file=sys.stderr)))
        _summary(node, say)
        if node.error_text:
            print(f'dsdm_sim_node: error: {node.error_text}', file=sys.stderr)
            rc = 2
        if node.error is not None:
            print(f'dsdm_sim_node: error: the sim loop failed: {node.error!r}', file=sys.stderr)
            rc = 1
        node.flush_publishers(FLUSH_END_OF_RUN_S if finished else FLUSH_S)
        ex.remove_node(node)
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return rc


if __name__ == '__main__':
    sys.exit(main())
