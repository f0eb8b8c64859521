"""The driver's control loop: one thread that owns the ShiftController (ROS I/O, no Node).

Pacing (driver.pacing):
  realtime  phase-locked to the drive (pacing.PhaseLock): a cycle runs when the drive's
            sample arrives; a sample that is not there 3/4 of a period after it was due is
            replaced by a cycle on the absolute-deadline grid at driver.control_rate (before the
            drive answers, while it is silent), so each cycle consumes exactly one fresh sample
            when the drive streams, and timeouts keep their timing when it does not. The
            controller clock is the monotonic clock; missed periods are counted. The thread
            gets driver.rt_priority (SCHED_FIFO), driver.cpu_affinity, driver.lock_memory
            (rt.py). The messages go out from a sender thread (ros_io.OutputSender), so a dead
            peer's DDS port cannot stall the loop.
  feedback  one control step per feedback message (lockstep with the sim), the controller clock
            is the feedback stamp; no feedback for driver.feedback_wall_timeout (wall) ->
            FAULT. The messages go out in line (the sim waits for them).
Subscriptions are taken without an executor (ros_io.PolledCallbackGroup). What services and
parameter changes ask for arrives through a Handoff (handoff.py) and is applied at the start of
a cycle, in this thread. Nothing is logged per cycle: rejected input is counted and warned
about at most once per second; a fault is logged once, when it latches.
"""
from __future__ import annotations

import math
import threading
import time

import rclpy

from . import conversions as cv
from .constants import FAULT_NAMES, PHASE_DISABLED, PHASE_FAULT, REACTION_M2_HOLDS
from .controller import COMMAND_MAX_LEAD, FEEDBACK_DUPLICATE, FEEDBACK_REJECTED
from .cycle_output import CycleOutput
from . import rt
from .pacing import LoopStats, PhaseLock
from .ros_io import Waiter, name_os_thread, take_all, take_latest

__all__ = ['ControlLoop', 'WARN_PERIOD_S', 'TRANSITION_WAIT_S']

WARN_PERIOD_S = 1.0        # throttle of the bad-input warnings
TRANSITION_WAIT_S = 0.2    # how long a transition waits for the loop to publish the fail-safe


class ControlLoop:
    """The loop of one configured driver (module doc).

    node: the DriverNode (its context, clock and logger); ctrl: the ShiftController, used by
    this thread only once started; pubs/subs: the effort, state and joint_states publishers and
    the command and feedback subscriptions; handoff: the executor's requests; active():
    lifecycle active; torque_enabled: ~/enable (the restart rule may turn it off here)."""

    def __init__(self, node, ctrl, drv, handoff, effort_pub, state_pub, joint_pub, cmd_sub,
                 fb_sub, guard, active, torque_enabled: bool):
        self.node = node
        self.ctrl = ctrl
        self.drv = drv
        self.handoff = handoff
        self.cmd_sub, self.fb_sub = cmd_sub, fb_sub
        self.guard = guard
        self.active = active
        self.torque_enabled = torque_enabled
        self.use_sim_time = bool(node.get_parameter('use_sim_time').value)
        self.stats = LoopStats(4096)
        self.output = CycleOutput(ctrl, drv, effort_pub, state_pub, joint_pub,
                                  drv.pacing == 'realtime', self._on_slow_publish,
                                  self._sender_scheduling)
        self._cmds = []
        self.samples = 0                   # feedback samples decoded
        self.drive_answers = False         # the newest sample says the drive applies our efforts
        self._first_feedback = True        # the restart rule is checked once
        self._warn_t = -math.inf
        self._warned = (0, 0)
        self._faults_logged = 0
        self._running = False
        self._thread = None
        self.phase = None                  # realtime pacing: the PhaseLock (its counters)
        self.scheduling = 'normal (feedback pacing)'   # the control thread's policy, in words

    # ---- the thread -------------------------------------------------------------------------
    def start(self) -> None:
        self._running = True
        target = self._run_realtime if self.drv.pacing == 'realtime' else self._run_feedback
        self._thread = threading.Thread(target=self._guarded, args=(target,),
                                        name='dsdm_control', daemon=True)
        self._thread.start()

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def stop(self, timeout: float = 2.0) -> bool:
        """End the loop and the sender thread; False if a publish is still blocked in DDS
        (its publisher is then destroyed only after that publish returns: ros_io)."""
        self._running = False
        if self.guard is not None:
            self.guard.trigger()
        if self._thread is not None:
            self._thread.join(timeout)
        return self.output.stop()

    def _guarded(self, target) -> None:
        name_os_thread(b'dsdm_control')     # visible in top -H, /proc/<pid>/task/*/comm
        try:
            target()
        except Exception as e:  # noqa: BLE001 - never die silently with torque on
            self._running = False
            try:
                self.publish_failsafe()
            except Exception:  # noqa: BLE001
                pass
            if rclpy.ok(context=self.node.context):
                self.node.get_logger().fatal(f'control loop stopped: {type(e).__name__}: {e}')

    def failsafe_now(self) -> None:
        """Make sure a fail-safe effort goes out now (the loop's next cycle does it too)."""
        self.output.failsafe_sent.clear()
        if self.guard is not None:
            self.guard.trigger()
        if not self.output.failsafe_sent.wait(TRANSITION_WAIT_S):
            self.publish_failsafe()

    def publish_failsafe(self) -> None:
        self.output.publish_failsafe(self._ros_now_ns())

    def _ros_now_ns(self) -> int:
        if self.use_sim_time:
            return self.node.get_clock().now().nanoseconds
        return time.time_ns()

    def _on_slow_publish(self, topic: str, seconds: float) -> None:
        # an event (a dead peer's port), not per cycle: the control loop itself kept running
        self.node.get_logger().warn(
            f'{topic}: one publish blocked in DDS for {1e3 * seconds:.0f} ms (a peer that died '
            f'holding a shared-memory port?); the control loop was not held up')

    # ---- the two pacings --------------------------------------------------------------------
    def _run_realtime(self) -> None:
        ctrl, stats, mono_ns = self.ctrl, self.stats, time.monotonic_ns
        self._apply_realtime_scheduling()
        lock = self.phase = PhaseLock(self.drv.control_rate)
        waiter = Waiter(self.node.context, [self.fb_sub], self.guard)
        fb_stamp_ns = 0
        lock.start(mono_ns())
        while self._running:
            wait_ns = lock.timeout_ns(mono_ns())
            if wait_ns:
                waiter.wait(wait_ns)
            if not self._running:
                break
            got, n = take_latest(self.fb_sub)
            start_ns = mono_ns()
            t = start_ns * 1e-9
            if got is None and lock.timeout_ns(start_ns):
                # woken by a service request or a transition, not by the drive: serve it and
                # wait on for the sample
                self._service_requests(t)
                continue
            self.output.figures.overruns += lock.cycle(start_ns, n)
            wall_ns = self._ros_now_ns()
            self._service_requests(t)
            self._take_commands(t, wall_ns * 1e-9 - t)
            if got is not None:
                fb = cv.unpack_feedback(got[0])
                if fb is None:
                    ctrl.count_rejected_feedback()
                else:
                    self._feedback(ctrl, t, fb)
                    fb_stamp_ns = fb[0]
            out = ctrl.step(t, self._enabled())
            period = lock.last_period if lock.last_period == lock.last_period else 0.0
            self._publish_cycle(out, wall_ns, fb_stamp_ns or wall_ns, period,
                                (mono_ns() - start_ns) * 1e-9)
            stats.add(period, (mono_ns() - start_ns) * 1e-9)

    def _sender_scheduling(self) -> None:
        # the sender thread carries the efforts: the control thread's scheduling, no memory
        # lock of its own (mlockall is per process); its problems are the control thread's
        drv = self.drv
        rt.apply_to_this_thread(drv.rt_priority, rt.parse_cpus(drv.cpu_affinity), False)

    def _apply_realtime_scheduling(self) -> None:
        """driver.rt_priority / cpu_affinity / lock_memory on this thread (rt.py), once; what
        is not permitted is one warning, and the loop runs on as it is."""
        drv = self.drv
        problems = rt.go_realtime(drv.rt_priority, rt.parse_cpus(drv.cpu_affinity),
                                  drv.lock_memory)
        self.scheduling = rt.describe_this_thread()
        if problems:
            self.node.get_logger().warn('real-time scheduling: ' + '; '.join(problems))

    def _run_feedback(self) -> None:
        ctrl, stats, mono_ns = self.ctrl, self.stats, time.monotonic_ns
        waiter = Waiter(self.node.context, [self.fb_sub], self.guard)
        last_fb_mono = mono_ns()
        self._last_stamp = math.nan
        self._last_stamp_ns = 0
        while self._running:
            wall_timeout = self.drv.feedback_wall_timeout
            remaining = wall_timeout - (mono_ns() - last_fb_mono) * 1e-9
            waiter.wait(int(max(remaining, 0.0) * 1e9) + 1_000_000)
            if not self._running:
                break
            got, _n = take_latest(self.fb_sub)
            now_ns = mono_ns()
            if got is None:
                # woken by the wall-clock watchdog or by a service / transition
                last_fb_mono = self._idle_wake(now_ns, last_fb_mono, wall_timeout)
                continue
            fb = cv.unpack_feedback(got[0])
            if fb is None:
                ctrl.count_rejected_feedback()
                continue
            stamp_ns = fb[0]
            t = stamp_ns * 1e-9
            self._service_requests(t)
            self._take_commands(t, None)
            status = self._feedback(ctrl, t, fb)
            if status == FEEDBACK_DUPLICATE:
                # the sim re-published a sample already answered (lockstep start-up, before it
                # heard us): answer it again with the same effort
                self.output.resend_effort()
                last_fb_mono = now_ns
                continue
            if status == FEEDBACK_REJECTED and not ctrl.held_sample:
                self._warn_bad_input()             # out of order, undecodable: not answered
                continue
            # accepted, or in order but implausible (answered with the held estimate: the
            # lockstep sim waits for this sequence)
            last_fb_mono = now_ns
            period = t - self._last_stamp if self._last_stamp == self._last_stamp else 0.0
            self._last_stamp, self._last_stamp_ns = t, stamp_ns
            out = ctrl.step(t, self._enabled())
            self._publish_cycle(out, stamp_ns, stamp_ns, period, (mono_ns() - now_ns) * 1e-9)
            stats.add(period, (mono_ns() - now_ns) * 1e-9)

    def _idle_wake(self, now_ns: int, last_fb_mono: int, wall_timeout: float) -> int:
        """Feedback pacing without a sample: serve requests; after feedback_wall_timeout of
        silence, fault (the controller clock, the feedback stamp, stands still meanwhile).
        Returns the new reference of the wall-clock watchdog."""
        ctrl = self.ctrl
        silent = (now_ns - last_fb_mono) * 1e-9
        have_fb = self._last_stamp == self._last_stamp
        self._service_requests(self._last_stamp if have_fb else 0.0, silent < wall_timeout)
        if not have_fb:
            return last_fb_mono
        enable = self._enabled()
        if silent >= wall_timeout and enable and \
                ctrl.phase not in (PHASE_DISABLED, PHASE_FAULT):
            ctrl.fault(f'no feedback for {silent:.3f} s (wall clock; feedback_wall_timeout '
                       f'{wall_timeout:g} s)')
        out = ctrl.step(self._last_stamp, enable)
        self._publish_cycle(out, self._last_stamp_ns, self._last_stamp_ns, 0.0,
                            (time.monotonic_ns() - now_ns) * 1e-9)
        if silent >= wall_timeout:
            return now_ns - int(wall_timeout * 1e9)      # re-arm: wake again later
        return last_fb_mono

    # ---- per cycle ----------------------------------------------------------------------------
    def _enabled(self) -> bool:
        """Torque on this cycle: lifecycle active, ~/enable true, and the drive applies our
        efforts (its feedback says which one it applied last): until then, fail-safe efforts."""
        return self.active() and self.torque_enabled and self.drive_answers

    def _feedback(self, ctrl, t: float, fb) -> int:
        """A decoded sample to the controller (and the start-up checks)."""
        self.samples += 1
        self.drive_answers = cv.feedback_effort_sequence(fb) >= 0
        self._check_restart(fb)
        return cv.feedback_to_controller(ctrl, t, fb)

    def _service_requests(self, t: float, feedback_fresh: bool = True) -> None:
        """Apply, in this thread, what services and parameter changes asked for."""
        drv = self.handoff.take_params()
        if drv is not None:
            self.drv = drv
            self.ctrl.set_params(drv)
        for req in self.handoff.take_requests():
            if req.kind == 'clear_fault':
                req.answer(self.ctrl.clear_fault(t) if feedback_fresh else
                           (False, 'feedback still missing: the fault stays latched'))
            elif req.kind == 'enable':
                req.answer(self._enable(bool(req.args[0])))

    def _enable(self, on: bool) -> tuple[bool, str]:
        """~/enable: refused while faulted (the fault stays latched until ~/clear_fault)."""
        o = self.ctrl.out
        if on and self.ctrl.phase == PHASE_FAULT:
            return False, (f'refused: faulted ({FAULT_NAMES.get(o.fault_code, o.fault_code)}: '
                           f'{o.fault}); call ~/clear_fault first')
        self.torque_enabled = on
        return True, ('torque enabled' if on else 'torque disabled: zero torque, brake engaged')

    def _take_commands(self, t: float, offset_s) -> None:
        """Every queued command to the controller; stamps on the controller clock (realtime:
        the wall-clock stamp minus `offset_s`; feedback pacing, offset None: as they are)."""
        cmds = self._cmds
        try:
            if not take_all(self.cmd_sub, cmds):
                return
        except Exception:  # noqa: BLE001 - an undecodable command must not stop the loop
            self.ctrl.counters.rejected_commands += 1
            if not cmds:
                return
        for msg, _info in cmds:
            st = msg.header.stamp
            if st.sec == 0 and st.nanosec == 0:
                t_eff = math.nan                       # unstamped: apply now
            else:
                t_eff = cv.stamp_to_seconds(st) - (offset_s or 0.0)
            cv.command_to_controller(self.ctrl, t, t_eff, msg)
        cmds.clear()

    def _publish_cycle(self, out, effort_stamp_ns: int, state_stamp_ns: int, period: float,
                       compute: float) -> None:
        self.output.publish(out, effort_stamp_ns, state_stamp_ns, period, compute)
        cnt = self.ctrl.counters
        if cnt.faults != self._faults_logged:      # an event, logged once
            self._log_fault(out)
        for _t, text in self.ctrl.take_notes():    # aborted / deferred shifts: rare events
            self.node.get_logger().warn(text)
        if cnt.rejected_commands or cnt.rejected_feedback:
            self._warn_bad_input()

    def _log_fault(self, out) -> None:
        self._faults_logged = self.ctrl.counters.faults
        how = ('M2 holds the output, brake requested' if out.fault_reaction == REACTION_M2_HOLDS
               else 'zero torque, brake engaged')
        self.node.get_logger().error(
            f'FAULT {FAULT_NAMES.get(out.fault_code, out.fault_code)} ({how}; latched until '
            f'~/clear_fault): {out.fault}')

    def _check_restart(self, fb) -> None:
        """The restart rule, on the first decoded feedback sample (drive_lost_its_driver)."""
        if not self._first_feedback:
            return
        self._first_feedback = False
        w1, w2, drive_enabled = cv.feedback_drive(fb)
        lost, w_o = drive_lost_its_driver(self.ctrl.model, self.drv, w1, w2, drive_enabled)
        if lost:
            self.torque_enabled = False
            self.node.get_logger().warn(
                f'the drive reports itself disabled while the plant moves (output '
                f'{w_o:.2f} rad/s): its effort watchdog tripped, a previous driver stopped '
                'answering under way; its power-off brake is engaged. Torque stays off until '
                '~/enable true, which takes over in HIGH_FORCE')

    def _warn_bad_input(self) -> None:
        now = time.monotonic()
        if now - self._warn_t < WARN_PERIOD_S:
            return                          # throttled: nothing built in the 1 kHz path
        c, warned = self.ctrl.counters, self._warned
        if c.rejected_commands != warned[0] or c.rejected_feedback != warned[1]:
            self._warn_t = now
            self.node.get_logger().warn(bad_input_report(c, warned))
            self._warned = (c.rejected_commands, c.rejected_feedback)


def drive_lost_its_driver(model, drv, w1: float, w2: float, drive_enabled: bool):
    """(lost, w_o): the first feedback sample shows the drive disabled while the plant moves
    (its effort watchdog tripped: a previous driver stopped answering under way). Disabled at
    rest, e.g. a cold start, is taken over as usual."""
    w_o = model.output_velocity(w1, w2) if math.isfinite(w1) and math.isfinite(w2) else 0.0
    moving = abs(w_o) >= max(drv.contact_min_speed, 0.05) or \
        (math.isfinite(w1) and abs(w1) >= drv.w_eps)
    return (not drive_enabled and moving), w_o


def bad_input_report(c, warned: tuple) -> str:
    """The throttled warning about rejected input since the last one (counts `warned`)."""
    dc, df = c.rejected_commands - warned[0], c.rejected_feedback - warned[1]
    return (f'rejected input: {dc} command(s) (non-finite torque, unknown mode, or stamped more '
            f'than {COMMAND_MAX_LEAD:g} s ahead of the driver clock), {df} feedback sample(s) '
            '(undecodable, out of order, non-finite, encoder jump or stuck encoder) since the '
            f'last warning; totals {c.rejected_commands} / {c.rejected_feedback} (implausible '
            f'{c.implausible_samples}, stuck {c.stuck_samples}, non-finite '
            f'{c.nonfinite_samples}, re-based {c.encoder_rebases}, lost {c.lost_samples} in '
            f'{c.feedback_gaps} gap(s))')
