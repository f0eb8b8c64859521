"""`ros2 run dsdm_driver node`: the DSDM driver, a lifecycle node running the shift controller.

Topics (relative, so `--ros-args -r __ns:=/arm/j2` namespaces a driver+sim pair):
  subscribes  dsdm/command (Command, COMMAND_QOS), dsdm/hw/feedback (ActuatorFeedback, HW_QOS)
  publishes   dsdm/hw/effort (ActuatorEffort, HW_QOS) and dsdm/state (State, STATE_QOS) every
              control cycle, joint_states (sensor_msgs/JointState) at driver.joint_state_rate,
              /diagnostics (diagnostic_msgs/DiagnosticArray) at 1 Hz
Services:     ~/enable (std_srvs/SetBool), ~/clear_fault (std_srvs/Trigger), and the lifecycle
              services (~/change_state, ~/get_state, ...)

Lifecycle: the application side (dsdm/command, dsdm/state, joint_states, /diagnostics, the
services) exists from start-up, so commanders and monitors can connect before the hardware is.
configure = load and validate `params_file` (plant.* and driver.*, declared as ROS parameters
with descriptors; a bad file or value refuses to configure and names the key), connect the
hardware (dsdm/hw/effort, dsdm/hw/feedback) and start the control loop, which answers the
hardware with the fail-safe (zero torque, brake engaged) until activated; activate = torque
enabled (unless ~/enable false); deactivate / cleanup / shutdown = the fail-safe effort is
published at once. `driver.autostart` configures and activates at start.
Restart: when the first feedback sample shows the drive disabled while the plant moves (its
effort watchdog tripped because the previous driver stopped answering under way; its power-off
brake is then closed), the driver comes up with the torque off (~/enable false: fail-safe
efforts, brake engaged) and stays so until ~/enable true; it then takes over in HIGH_FORCE.

Pacing (driver.pacing):
  realtime  the control loop runs in its own thread on absolute deadlines at driver.control_rate
            (pacing.DeadlineLoop) with the newest feedback; the controller clock is the monotonic
            clock; missed periods are skipped and counted.
  feedback  one control step per feedback message (lockstep with the sim), the controller clock
            is the feedback stamp; no feedback for driver.feedback_wall_timeout (wall) -> FAULT.
In both, subscriptions are taken without an executor (ros_io.PolledCallbackGroup); the executor
in the main thread serves only services, parameters, lifecycle and the 1 Hz diagnostics. Nothing
is logged per cycle: rejected input is counted and warned about at most once per second.
"""
from __future__ import annotations

import argparse
import math
import signal
import sys
import threading
import time

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.exceptions import (InvalidParameterTypeException, InvalidParameterValueException,
                              ParameterException)
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.lifecycle import LifecycleNode, TransitionCallbackReturn
from rclpy.serialization import serialize_message
from rcl_interfaces.msg import ParameterDescriptor
from sensor_msgs.msg import JointState
from std_srvs.srv import SetBool, Trigger

from dsdm_msgs.msg import ActuatorEffort, ActuatorFeedback, Command, State

from . import conversions as cv
from . import params as prm
from .controller import (COMMAND_MAX_LEAD, FEEDBACK_DUPLICATE, FEEDBACK_REJECTED,
                         PHASE_DISABLED, PHASE_FAULT, PHASE_NAMES, ShiftController)
from .pacing import DeadlineLoop, LoopStats
from .qos import COMMAND_QOS, HW_QOS, STATE_QOS, writer_qos
from .ros_io import (OutputSender, PolledCallbackGroup, Waiter, flush_publishers, name_os_thread,
                     take_all, take_latest)
from .ros_params import RuntimeValidator, declare_section_parameters

SECTIONS = ('plant', 'driver')
NODE_NAME = 'dsdm_driver'
WARN_PERIOD_S = 1.0        # throttle of the bad-input warnings
TRANSITION_WAIT_S = 0.2    # how long a transition waits for the loop to publish the fail-safe


class DriverNode(LifecycleNode):
    """The DSDM driver: lifecycle, hardware topics and the 1 kHz loop around ShiftController."""

    def __init__(self, **kwargs):
        super().__init__(NODE_NAME, **kwargs)
        self.declare_parameter(
            'params_file', prm.default_parameter_file(),
            ParameterDescriptor(description='ROS 2 parameter file with the plant.* and driver.* '
                                'sections (read and validated on configure)'))
        self._polled = PolledCallbackGroup()
        self._ctrl: ShiftController | None = None
        self._values = None
        self._pending_driver = None        # runtime parameter change for the loop to apply
        self._validator = None
        self._param_cb = None
        self._active = False
        self._torque_enabled = True        # ~/enable
        self._thread = None
        self._running = False
        self._guard = None
        self._pubs = []
        self._subs = []
        self._timer = None
        self._stats = LoopStats(4096)
        self._clear_request = None         # [event, result] for ~/clear_fault
        self._failsafe_event = threading.Event()
        self._cycles = 0
        self._overruns = 0
        self._last_seq = 0
        self._diag_prev = {}
        self._diag_t = time.monotonic()
        self._diag_cycles = 0
        self._warn_t = -math.inf
        self._warned = (0, 0)
        self._faults_logged = 0
        self._first_feedback = True        # the restart rule (module doc) is checked once
        self.sent_effort = 0               # messages published (the node's own count; printed
        self.sent_state = 0                # at exit: what a recorder must have received)
        self.configure_error = ''
        # the application side lives as long as the node (a commander and monitors can connect
        # before the hardware is); the hardware side is connected on configure
        self._state_pub = self.create_publisher(State, 'dsdm/state', writer_qos(STATE_QOS))
        self._joint_pub = self.create_publisher(JointState, 'joint_states', 10)
        self._diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self._cmd_sub = self.create_subscription(Command, 'dsdm/command', lambda m: None,
                                                 COMMAND_QOS, callback_group=self._polled)
        self._effort_pub = None
        self._output_tx = None
        self.create_service(SetBool, '~/enable', self._on_enable)
        self.create_service(Trigger, '~/clear_fault', self._on_clear_fault)

    # ---- parameters ---------------------------------------------------------------------------
    def autostart_requested(self) -> bool:
        """driver.autostart from a command-line override or the parameter file (peeked before
        configure; an unreadable file makes configure fail with the reason)."""
        ov = self._parameter_overrides.get('driver.autostart')
        if ov is not None:
            return bool(ov.value)
        try:
            flat = prm.read_parameter_file(self.get_parameter('params_file').value)
        except prm.ParameterError:
            return True
        v = flat.get('driver.autostart', True)
        return v if isinstance(v, bool) else True

    def _load_parameters(self):
        """(values, None) or (None, reason). Declares plant.*/driver.* on the first success."""
        path = self.get_parameter('params_file').value
        try:
            file_values = prm.load_parameter_file(path, SECTIONS)
        except prm.ParameterError as e:
            return None, str(e)
        try:
            if self.has_parameter('plant.r1'):
                # declared by an earlier configure: the declared values (command line, runtime
                # changes) are in force; validate them again
                current = {s.name: self.get_parameter(s.name).value
                           for s in prm.SCHEMA.section_specs(SECTIONS)}
                return prm.validate_set(current, SECTIONS), None
            return declare_section_parameters(self, prm.SCHEMA, SECTIONS, file_values), None
        except prm.ParameterError as e:
            return None, f'{path} with the command-line overrides: {e}'
        except (InvalidParameterTypeException, InvalidParameterValueException,
                ParameterException) as e:
            return None, f'{path} with the command-line overrides: {e}'

    def _on_parameters_changed(self, values) -> None:
        self._values = values
        self._pending_driver = prm.driver_params(values)

    # ---- lifecycle ----------------------------------------------------------------------------
    def on_configure(self, state) -> TransitionCallbackReturn:
        values, err = self._load_parameters()
        if values is None:
            self.configure_error = err
            self.get_logger().error(f'cannot configure: {err}')
            return TransitionCallbackReturn.FAILURE
        self.configure_error = ''
        self._values = values
        plant = prm.plant_params(values)
        drv = prm.driver_params(values)
        self._drv = drv
        self._ctrl = ShiftController(plant, drv)
        self._validator = RuntimeValidator(prm.SCHEMA, values, SECTIONS,
                                           self._on_parameters_changed)
        self._param_cb = self.add_on_set_parameters_callback(self._validator)
        self._use_sim_time = bool(self.get_parameter('use_sim_time').value)
        # hardware interface (a plain publisher: the fail-safe must go out in every state)
        self._effort_pub = self.create_publisher(ActuatorEffort, 'dsdm/hw/effort',
                                                 writer_qos(HW_QOS))
        self._pubs = [self._effort_pub]
        self._fb_sub = self.create_subscription(ActuatorFeedback, 'dsdm/hw/feedback',
                                                lambda m: None, HW_QOS,
                                                callback_group=self._polled, raw=True)
        self._subs = [self._fb_sub]
        # commands that arrived while unconfigured wait in the queue and are taken now
        self._guard = self.create_guard_condition(lambda: None, callback_group=self._polled)
        self._timer = self.create_timer(1.0, self._publish_diagnostics)
        # the last effort sent (re-sent as is to a duplicate feedback), joint_states message
        self._effort_bytes = cv.pack_failsafe_effort(0, 0)
        self._joint_msg = JointState()
        self._joint_msg.name = [drv.joint_name]
        self._cmds = []
        self._stats.reset()
        self._cycles = 0
        self._overruns = 0
        self._running = True
        target = self._run_realtime if drv.pacing == 'realtime' else self._run_feedback
        # realtime: the messages go out from their own thread, so a dead peer's DDS port cannot
        # stall the loop (ros_io.OutputSender); lockstep: in line (the sim waits for them)
        self._output_tx = OutputSender(self._effort_pub, on_slow=self._on_slow_publish) \
            if drv.pacing == 'realtime' else None
        self._thread = threading.Thread(target=self._loop_guarded, args=(target,),
                                        name='dsdm_control', daemon=True)
        self._thread.start()
        self.get_logger().info(
            f"configured from {self.get_parameter('params_file').value}: pacing {drv.pacing}"
            + (f' at {drv.control_rate:g} Hz' if drv.pacing == 'realtime' else '')
            + ', torque off until activated')
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state) -> TransitionCallbackReturn:
        self._active = True
        self.get_logger().info('active: torque enabled' if self._torque_enabled else
                               'active: torque disabled by ~/enable')
        return TransitionCallbackReturn.SUCCESS

    def on_deactivate(self, state) -> TransitionCallbackReturn:
        self._active = False
        self._failsafe_now()
        self.get_logger().info('inactive: zero torque, brake engaged')
        return TransitionCallbackReturn.SUCCESS

    def on_cleanup(self, state) -> TransitionCallbackReturn:
        self._teardown()
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state) -> TransitionCallbackReturn:
        self._teardown()
        return TransitionCallbackReturn.SUCCESS

    def on_error(self, state) -> TransitionCallbackReturn:
        self._teardown()
        return TransitionCallbackReturn.SUCCESS

    def _failsafe_now(self) -> None:
        """Make sure a fail-safe effort goes out now (the loop's next cycle does it too)."""
        if not self._pubs:
            return
        self._failsafe_event.clear()
        if self._guard is not None:
            self._guard.trigger()
        if not self._failsafe_event.wait(TRANSITION_WAIT_S):
            self._publish_failsafe()

    def _flush(self, pubs, timeout_s: float = 3.0) -> None:
        """Bounded wait for the readers' acknowledgements before a publisher goes away."""
        flush_publishers(self.context, pubs, timeout_s)

    def _sent_counts(self) -> tuple[int, int]:
        """(efforts, states) really published so far, the sender thread's included."""
        tx = self._output_tx
        if tx is None:
            return self.sent_effort, self.sent_state
        return (self.sent_effort + tx.sent.get(self._effort_pub, 0),
                self.sent_state + tx.sent.get(self._state_pub, 0))

    def _on_slow_publish(self, topic: str, seconds: float) -> None:
        # an event (a dead peer's port), not per cycle: the loop itself kept running
        self.get_logger().warn(
            f'{topic}: one publish blocked in DDS for {1e3 * seconds:.0f} ms (a peer that died '
            f'holding a shared-memory port?); the control loop was not held up')

    def _publish_failsafe(self) -> None:
        self._effort_pub.publish(cv.pack_failsafe_effort(self._last_seq, self._ros_now_ns()))
        self.sent_effort += 1

    def _teardown(self) -> None:
        self._active = False
        if self._thread is not None:
            self._failsafe_now()
            self._running = False
            if self._guard is not None:
                self._guard.trigger()
            self._thread.join(2.0)
            self._thread = None
        if self._output_tx is not None:
            if not self._output_tx.stop():
                self.get_logger().warn('a publish is still blocked in DDS at shutdown')
            self.sent_effort, self.sent_state = self._sent_counts()
            self._output_tx = None
        if self._pubs:
            self._publish_failsafe()
        self._flush([self._effort_pub] if self._pubs else [])
        if self._param_cb is not None:
            self.remove_on_set_parameters_callback(self._param_cb)
            self._param_cb = None
        if self._timer is not None:
            self.destroy_timer(self._timer)
            self._timer = None
        for s in self._subs:
            self.destroy_subscription(s)
        for p in self._pubs:
            self.destroy_publisher(p)
        if self._guard is not None:
            self.destroy_guard_condition(self._guard)
            self._guard = None
        self._subs, self._pubs = [], []
        self._effort_pub = None
        self._ctrl = None

    # ---- services -----------------------------------------------------------------------------
    def _on_enable(self, req, resp):
        self._torque_enabled = bool(req.data)
        resp.success = True
        if self._ctrl is None or not self._active:
            resp.message = (f"torque {'enabled' if req.data else 'disabled'}; the node is not "
                            'active: takes effect on activate')
        else:
            resp.message = ('torque enabled' if req.data else
                            'torque disabled: zero torque, brake engaged')
        self.get_logger().info(f'~/enable: {resp.message}')
        return resp

    def _on_clear_fault(self, req, resp):
        if self._ctrl is None or self._thread is None:
            resp.success = False
            resp.message = 'not configured'
            return resp
        request = [threading.Event(), (False, 'the control loop did not answer')]
        self._clear_request = request
        if self._guard is not None:
            self._guard.trigger()
        request[0].wait(1.0)
        resp.success, resp.message = request[1]
        self.get_logger().info(f'~/clear_fault: {resp.message}')
        return resp

    # ---- the control loop ---------------------------------------------------------------------
    def _ros_now_ns(self) -> int:
        if self._use_sim_time:
            return self.get_clock().now().nanoseconds
        return time.time_ns()

    def _loop_guarded(self, target) -> None:
        name_os_thread(b'dsdm_control')     # visible in top -H, /proc/<pid>/task/*/comm
        try:
            target()
        except Exception as e:  # noqa: BLE001 - never die silently with torque on
            self._running = False
            try:
                self._publish_failsafe()
            except Exception:  # noqa: BLE001
                pass
            if rclpy.ok():
                self.get_logger().fatal(f'control loop stopped: {type(e).__name__}: {e}')

    def _service_requests(self, t: float, feedback_fresh: bool = True) -> None:
        """Apply, in the loop's thread, what services and parameter changes asked for."""
        if self._pending_driver is not None:
            drv, self._pending_driver = self._pending_driver, None
            self._drv = drv
            self._ctrl.set_params(drv)
        req = self._clear_request
        if req is not None:
            self._clear_request = None
            if feedback_fresh:
                req[1] = self._ctrl.clear_fault(t)
            else:
                req[1] = (False, 'feedback still missing: the fault stays latched')
            req[0].set()

    def _take_commands(self, t: float, realtime: bool, offset_s: float) -> None:
        cmds = self._cmds
        try:
            if not take_all(self._cmd_sub, cmds):
                return
        except Exception:  # noqa: BLE001 - an undecodable command must not stop the loop
            self._ctrl.filter.rejected += 1
            if not cmds:
                return
        ctrl = self._ctrl
        for msg, _info in cmds:
            st = msg.header.stamp
            if st.sec == 0 and st.nanosec == 0:
                t_eff = math.nan                       # unstamped: apply now
            elif realtime:
                t_eff = cv.stamp_to_seconds(st) - offset_s
            else:
                t_eff = cv.stamp_to_seconds(st)
            cv.command_to_controller(ctrl, t, t_eff, msg)
        cmds.clear()

    def _publish_cycle(self, out, effort_stamp_ns: int, state_stamp_ns: int, period: float,
                       compute: float) -> None:
        """Effort (stamped with the time it was computed; realtime: handed to the sender thread),
        then State (stamped with the sample time of the feedback it answers), then joint_states
        every N cycles."""
        eb = cv.pack_effort(out, effort_stamp_ns)
        sb = cv.pack_state(out, state_stamp_ns, period, compute, self._overruns)
        self._effort_bytes = eb
        self._last_seq = out.sequence
        self._cycles += 1
        joint = self._cycles % self._joint_every == 0
        if joint:
            cv.fill_joint_state(self._joint_msg, out, state_stamp_ns)
        tx = self._output_tx
        if tx is not None:
            others = [(self._state_pub, sb)]
            if joint:   # serialized here: the message object is reused next time
                others.append((self._joint_pub, serialize_message(self._joint_msg)))
            tx.submit(eb, others)
        else:
            self._effort_pub.publish(eb)
            self._state_pub.publish(sb)
            self.sent_effort += 1
            self.sent_state += 1
            if joint:
                self._joint_pub.publish(self._joint_msg)
        if not out.enable:
            self._failsafe_event.set()
        if out.faults != self._faults_logged:         # an event, logged once
            self._faults_logged = out.faults
            how = ('M2 holds the output, brake requested' if out.fault_reaction == 'hold'
                   else 'zero torque, brake engaged')
            self.get_logger().error(f'FAULT ({how}; latched until ~/clear_fault): '
                                    f'{out.fault}')

    def _enabled(self) -> bool:
        """Torque on this cycle: active and ~/enable true."""
        return self._active and self._torque_enabled

    def _check_restart(self, fb) -> None:
        """On the first decoded feedback sample: a drive that reports itself disabled while
        the plant moves has lost its previous driver under way: come up with the torque off.
        (Disabled at rest, e.g. a cold start, is taken over as usual.)"""
        self._first_feedback = False
        m = self._ctrl.model
        w1, w2 = fb[3], fb[5]
        w_o = m.output_velocity(w1, w2) if math.isfinite(w1) and math.isfinite(w2) else 0.0
        moving = abs(w_o) >= max(self._drv.contact_min_speed, 0.05) or \
            (math.isfinite(w1) and abs(w1) >= self._drv.w_eps)
        if not fb[8] and moving:            # drive_enabled false, and the plant moves
            self._torque_enabled = False
            self.get_logger().warn(
                f'the drive reports itself disabled while the plant moves (output '
                f'{w_o:.2f} rad/s): its effort watchdog tripped, a previous driver stopped '
                'answering under way; its power-off brake is engaged. Torque stays off until '
                '~/enable true, which takes over in HIGH_FORCE')

    def _warn_bad_input(self, out) -> None:
        now = time.monotonic()
        if now - self._warn_t < WARN_PERIOD_S:
            return
        cur = (out.rejected_commands, out.rejected_feedback)
        if cur != self._warned:
            self._warn_t = now
            dc, df = cur[0] - self._warned[0], cur[1] - self._warned[1]
            self._warned = cur
            self.get_logger().warn(
                f'rejected input: {dc} command(s) (non-finite torque, unknown mode, or stamped '
                f'more than {COMMAND_MAX_LEAD:g} s ahead of the driver clock), '
                f'{df} feedback sample(s) (undecodable, out of order, non-finite, encoder jump '
                f'or stuck encoder) since the last warning; totals {cur[0]} / {cur[1]} '
                f'(implausible {out.implausible_samples}, stuck {out.stuck_samples}, '
                f'non-finite {out.nonfinite_samples}, re-based {out.encoder_rebases}, lost '
                f'{out.lost_samples} in {out.feedback_gaps} gap(s))')

    def _joint_divider(self, rate: float) -> int:
        return max(1, int(round(rate / self._drv.joint_state_rate)))

    def _run_realtime(self) -> None:
        drv = self._drv
        ctrl = self._ctrl
        loop = DeadlineLoop(drv.control_rate)
        self._joint_every = self._joint_divider(drv.control_rate)
        stats = self._stats
        fb_sub = self._fb_sub
        mono_ns = time.monotonic_ns
        loop.start()
        last_out = None
        fb_stamp_ns = 0
        while self._running:
            self._overruns += loop.wait()
            if not self._running:
                break
            start_ns = mono_ns()
            t = start_ns * 1e-9
            wall_ns = self._ros_now_ns()
            self._service_requests(t)
            self._take_commands(t, True, wall_ns * 1e-9 - t)
            got, _n = take_latest(fb_sub)
            if got is not None:
                fb = cv.unpack_feedback(got[0])
                if fb is None:
                    ctrl.count_rejected_feedback()
                else:
                    if self._first_feedback:
                        self._check_restart(fb)
                    cv.feedback_to_controller(ctrl, t, fb)
                    fb_stamp_ns = fb[0]
            out = ctrl.step(t, self._enabled())
            compute = (mono_ns() - start_ns) * 1e-9
            period = loop.last_period
            self._publish_cycle(out, wall_ns, fb_stamp_ns or wall_ns,
                                period if period == period else 0.0, compute)
            stats.add(period if period == period else 0.0, (mono_ns() - start_ns) * 1e-9)
            if out.rejected_commands or out.rejected_feedback:
                self._warn_bad_input(out)
            last_out = out
        del last_out

    def _run_feedback(self) -> None:
        ctrl = self._ctrl
        fb_sub = self._fb_sub
        waiter = Waiter(self.context, [fb_sub], self._guard)
        stats = self._stats
        mono_ns = time.monotonic_ns
        self._joint_every = self._joint_divider(self._drv.control_rate)  # nominal sample rate
        last_fb_mono = mono_ns()
        last_stamp = math.nan
        last_stamp_ns = 0
        have_fb = False
        while self._running:
            wall_timeout = self._drv.feedback_wall_timeout
            remaining = wall_timeout - (mono_ns() - last_fb_mono) * 1e-9
            waiter.wait(int(max(remaining, 0.0) * 1e9) + 1_000_000)
            if not self._running:
                break
            got, _n = take_latest(fb_sub)
            now_ns = mono_ns()
            if got is None:
                # woken by the wall-clock watchdog or by a service / transition. The controller
                # clock is the feedback stamp: it stands still without feedback.
                silent = (now_ns - last_fb_mono) * 1e-9
                self._service_requests(last_stamp if have_fb else 0.0, silent < wall_timeout)
                if not have_fb:
                    continue
                enable = self._enabled()
                if silent >= wall_timeout and enable and \
                        ctrl.phase not in (PHASE_DISABLED, PHASE_FAULT):
                    ctrl.fault(f'no feedback for {silent:.3f} s (wall clock; '
                               f'feedback_wall_timeout {wall_timeout:g} s)')
                out = ctrl.step(last_stamp, enable)
                self._publish_cycle(out, last_stamp_ns, last_stamp_ns, 0.0,
                                    (mono_ns() - now_ns) * 1e-9)
                if silent >= wall_timeout:
                    last_fb_mono = now_ns - int(wall_timeout * 1e9)  # re-arm: wake again later
                continue
            fb = cv.unpack_feedback(got[0])
            if fb is None:
                ctrl.count_rejected_feedback()
                continue
            if self._first_feedback:
                self._check_restart(fb)
            start_ns = now_ns
            stamp_ns = fb[0]
            t = stamp_ns * 1e-9
            self._service_requests(t)
            self._take_commands(t, False, 0.0)
            status = cv.feedback_to_controller(ctrl, t, fb)
            if status == FEEDBACK_DUPLICATE:
                # the sim re-published a sample already answered (lockstep start-up, before it
                # heard us): answer it again with the same effort
                self._effort_pub.publish(self._effort_bytes)
                self.sent_effort += 1
                last_fb_mono = now_ns
                continue
            if status == FEEDBACK_REJECTED and not ctrl.held_sample:
                self._warn_bad_input(ctrl.out)   # out of order, undecodable: not answered
                continue
            # accepted, or in order but implausible (answered with the held estimate: the
            # lockstep sim waits for this sequence)
            last_fb_mono = now_ns
            period = t - last_stamp if have_fb else 0.0
            have_fb = True
            last_stamp, last_stamp_ns = t, stamp_ns
            out = ctrl.step(t, self._enabled())
            compute = (mono_ns() - start_ns) * 1e-9
            self._publish_cycle(out, stamp_ns, stamp_ns, period, compute)
            stats.add(period, (mono_ns() - start_ns) * 1e-9)
            if out.rejected_commands or out.rejected_feedback:
                self._warn_bad_input(out)

    # ---- diagnostics (1 Hz, executor thread) --------------------------------------------------
    def diagnostics_values(self) -> dict:
        ctrl = self._ctrl
        now = time.monotonic()
        window = now - self._diag_t
        cycles = self._cycles - self._diag_cycles
        self._diag_t, self._diag_cycles = now, self._cycles
        drv = self._drv
        summary = self._stats.summary(1.1 / drv.control_rate)
        self._stats.reset()
        o = ctrl.out
        prev = self._diag_prev
        cur = {'rejected_commands': o.rejected_commands, 'rejected_feedback': o.rejected_feedback,
               'overruns': self._overruns, 'sync_timeouts': o.sync_timeouts}
        v = {
            'pacing': drv.pacing,
            'loop_running': bool(self._thread is not None and self._thread.is_alive()),
            'lifecycle_active': self._active,
            'enabled': o.enable,
            'phase': o.phase,
            'phase_name': PHASE_NAMES.get(o.phase, str(o.phase)),
            'fault': o.fault,
            'achieved_rate_hz': cycles / window if window > 0 else 0.0,
            'target_rate_hz': drv.control_rate,
            'cycles': self._cycles,
        }
        for k in ('period_mean', 'period_p50', 'period_p99', 'period_max', 'period_std',
                  'late_fraction', 'compute_p50', 'compute_p99', 'compute_max'):
            v[k] = summary.get(k, math.nan)
        v['period_jitter_std'] = v.pop('period_std')
        v['overruns'] = self._overruns
        v.update({
            'command_stale': o.command_stale,
            'mode': o.mode, 'mode_commanded': o.mode_commanded,
            'torque_commanded': o.torque_commanded,
            'rejected_commands': o.rejected_commands, 'clamped_commands': o.clamped_commands,
            'rejected_feedback': o.rejected_feedback, 'duplicate_feedback': o.duplicate_feedback,
            'command_queue_overflows': o.command_queue_overflows,
            'nullspace_saturations': o.nullspace_saturations,
            'main_saturations': o.main_saturations,
            'shift_count': o.shift_count, 'downshifts': o.downshift_count,
            'upshifts': o.upshift_count,
            'last_shift_duration': o.last_shift_duration,
            'last_sync_duration': o.last_sync_duration,
            'last_release_duration': o.last_release_duration,
            'mean_shift_duration': (o.shift_duration_sum / o.downshift_count
                                    if o.downshift_count else math.nan),
            'max_shift_duration': o.shift_duration_max,
            'sync_timeouts': o.sync_timeouts, 'resyncs': o.resyncs,
            'aborted_shifts': o.aborted_shifts, 'contacts_detected': o.contacts_detected,
            'auto_downshifts': o.auto_downshifts, 'faults': o.faults,
            'fault_reaction': o.fault_reaction,
            'feedback_restarts': o.feedback_restarts, 'lost_samples': o.lost_samples,
            'feedback_gaps': o.feedback_gaps, 'implausible_samples': o.implausible_samples,
            'stuck_samples': o.stuck_samples, 'nonfinite_samples': o.nonfinite_samples,
            'held_samples': o.held_samples, 'encoder_rebases': o.encoder_rebases,
            'estimator_resets': o.estimator_resets,
            'illegal_transitions': o.illegal_transitions,
            'torque_residual': o.torque_residual,
        })
        v['sent_effort'], v['sent_state'] = self._sent_counts()
        tx = self._output_tx
        if tx is not None:     # realtime: the sender thread (efforts replaced, messages dropped)
            v.update({'output_tx_replaced_efforts': tx.replaced,
                      'output_tx_dropped': tx.dropped,
                      'output_tx_max_publish': tx.max_publish_s})
        for k, c in cur.items():
            v['new_' + k] = c - prev.get(k, 0)
        self._diag_prev = cur
        return v

    def _publish_diagnostics(self) -> None:
        if self._ctrl is None:
            return
        arr = DiagnosticArray()
        arr.header.stamp = self.get_clock().now().to_msg()
        name = f'{self.get_fully_qualified_name()}: DSDM driver'
        arr.status = [cv.diagnostic_status(name, self.get_namespace(), self.diagnostics_values())]
        self._diag_pub.publish(arr)


# ------------------------------------------------------------------------------------------------
def _usage() -> str:
    lines = ['parameters (plant.* and driver.* from the file named by params_file; any of them '
             'can be overridden with -p name:=value):',
             f'  params_file  ROS 2 parameter file (default: {prm.default_parameter_file()})']
    for s in prm.SCHEMA.section_specs(SECTIONS):
        rt = ' (runtime)' if s.runtime else ''
        lines.append(f'  {s.name}  {s.describe()}{rt}')
    return '\n'.join(lines)


def _parser() -> argparse.ArgumentParser:
    return argparse.ArgumentParser(
        prog='ros2 run dsdm_driver node',
        usage='%(prog)s [-h] [--ros-args [-p NAME:=VALUE] [--params-file FILE] '
              '[-r __ns:=/NS] ...]',
        description='DSDM actuator driver: the seed\'s shift controller at 1 kHz behind '
                    'dsdm/command and dsdm/state, talking to the drives (or dsdm_sim_node) on '
                    'dsdm/hw/feedback and dsdm/hw/effort. A lifecycle node; with '
                    'driver.autostart it configures and activates itself.',
        epilog=_usage(), formatter_class=argparse.RawDescriptionHelpFormatter)


def _interrupt(signum, frame):
    raise KeyboardInterrupt


def main(argv=None):
    argv = list(sys.argv if argv is None else argv)
    _parser().parse_args(rclpy.utilities.remove_ros_args(argv)[1:])
    # SIGINT / SIGTERM end the spin in this thread while the context is still up, so that the
    # fail-safe effort (zero torque, brake engaged) is published before the node goes away
    rclpy.init(args=argv, signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
    signal.signal(signal.SIGINT, _interrupt)
    signal.signal(signal.SIGTERM, _interrupt)
    node = None
    rc = 0
    executor = SingleThreadedExecutor()
    try:
        node = DriverNode()
        executor.add_node(node)
        if node.autostart_requested():
            if node.trigger_configure() != TransitionCallbackReturn.SUCCESS:
                return 2          # the reason, naming the key, is logged by on_configure
            node.trigger_activate()
        while rclpy.ok():
            executor.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            try:
                if node._thread is not None:
                    node._teardown()
            except Exception:  # noqa: BLE001 - shutting down anyway
                pass
            node._flush([node._state_pub])
            executor.remove_node(node)
            node.destroy_node()
            print(f'[driver] sent_effort={node.sent_effort} sent_state={node.sent_state}',
                  flush=True)
        rclpy.try_shutdown()
    return rc


if __name__ == '__main__':
    sys.exit(main())
