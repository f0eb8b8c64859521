"""One actuator of a driver: its ShiftController and everything around it that the control loop
does per cycle for that joint (ROS I/O, no Node).

A driver hosts one JointChannel per actuator (`actuators` parameter; one unnamed channel
without it). The control loop (control_loop.py) owns the thread and the pacing and calls, per
cycle and per channel: service_requests (what ~/enable, ~/clear_fault and parameter changes
posted to this joint's Handoff), take_commands (dsdm/command), feedback (the decoded sample),
ctrl.step, publish_cycle. Nothing here is shared between joints, so a fault of one joint stays
in its channel (unless the driver's robot-wide e-stop spreads it: ControlLoop).

The executor thread reads a few figures (samples, drive_answers, torque_enabled, output) and
keeps its own per-joint bookkeeping here (diag, rivals, waiting_since): the driver node's
diagnostics and start-up messages, never touched by the loop.
"""
from __future__ import annotations

import math
import time

from . import conversions as cv
from .constants import FAULT_NAMES, PHASE_FAULT, REACTION_M2_HOLDS
from .controller import COMMAND_MAX_LEAD
from .cycle_output import CycleOutput
from .diagnostics import DiagnosticsWindow
from .feedback_monitor import drive_lost_its_driver
from .ros_io import take_all

__all__ = ['JointChannel', 'WARN_PERIOD_S', 'bad_input_report']

WARN_PERIOD_S = 1.0        # throttle of the bad-input warnings


class JointChannel:
    """One actuator (module doc). name: the joint ('' = the single, unnamed actuator of a
    driver without `actuators`); ctrl/drv: its controller and parameters; handoff: the
    executor's requests for this joint; pubs/subs: its effort, state and joint_states
    publishers and its command and feedback subscriptions; logger: the node's logger."""

    def __init__(self, name, ctrl, drv, handoff, effort_pub, state_pub, joint_pub, cmd_sub,
                 fb_sub, logger, torque_enabled: bool = True):
        self.name = name
        self.ctrl = ctrl
        self.drv = drv
        self.handoff = handoff
        self.effort_pub, self.state_pub = effort_pub, state_pub
        self.cmd_sub, self.fb_sub = cmd_sub, fb_sub
        self.logger = logger
        self.prefix = f'{name}: ' if name else ''     # of every log line of this joint
        self.torque_enabled = torque_enabled
        # the joint's name in sensor_msgs/JointState: the actuator's (driver.joint_name for
        # the single, unnamed actuator)
        self.joint = name or drv.joint_name
        # (realtime: the loop gives it its sender and batch)
        self.output = CycleOutput(ctrl, drv, effort_pub, state_pub, joint_pub,
                                  joint_name=self.joint)
        self._cmds = []
        self.samples = 0                   # feedback samples decoded
        self.drive_answers = False         # the newest sample says the drive applies our efforts
        self.pending = None                # realtime: the newest sample taken, not yet used
        self.pending_n = 0                 # how many arrived since the last cycle
        self.fresh = [0, 0, 0]             # realtime: cycles with 0, 1, >= 2 fresh samples
        self.last_stamp = math.nan         # feedback pacing: the last sample's stamp [s]
        self.last_stamp_ns = 0
        self.last_fb_mono = 0              # feedback pacing: wall clock of the last sample
        self.fb_stamp_ns = 0               # realtime: the stamp of the last sample used
        self._first_feedback = True        # the restart rule is checked once
        self._warn_t = -math.inf
        self._warned = (0, 0)
        self._faults_logged = 0
        # executor-side bookkeeping (DriverNode)
        self.diag = DiagnosticsWindow(time.monotonic())
        self.rivals = 0                    # other effort publishers seen on this drive
        self.waiting_since = None          # [s monotonic] waiting for the drive since
        self.next_wait_log = 0.0

    # ---- per cycle ----------------------------------------------------------------------------
    def enabled(self, active: bool) -> bool:
        """Torque on this cycle: lifecycle active, ~/enable true, and the drive applies our
        efforts (its feedback says which one it applied last): until then, fail-safe efforts."""
        return active and self.torque_enabled and self.drive_answers

    def feedback(self, t: float, fb) -> int:
        """A decoded sample to the controller (and the start-up checks)."""
        self.samples += 1
        self.drive_answers = cv.feedback_effort_sequence(fb) >= 0
        if self._first_feedback:
            self._check_restart(fb)
        return cv.feedback_to_controller(self.ctrl, t, fb)

    def service_requests(self, t: float, feedback_fresh: bool = True) -> None:
        """Apply, in the loop's thread, what services and parameter changes asked for."""
        drv = self.handoff.take_params()
        if drv is not None:
            self.drv = drv
            self.ctrl.set_params(drv)
        for req in self.handoff.take_requests():
            if req.kind == 'clear_fault':
                req.answer(self.ctrl.clear_fault(t) if feedback_fresh else
                           (False, 'feedback still missing: the fault stays latched'))
            elif req.kind == 'enable':
                req.answer(self.enable(bool(req.args[0])))

    def enable(self, on: bool) -> tuple[bool, str]:
        """~/enable: refused while faulted (the fault stays latched until ~/clear_fault)."""
        o = self.ctrl.out
        if on and self.ctrl.phase == PHASE_FAULT:
            return False, (f'{self.prefix}refused: faulted '
                           f'({FAULT_NAMES.get(o.fault_code, o.fault_code)}: {o.fault}); call '
                           '~/clear_fault first')
        self.torque_enabled = on
        return True, self.prefix + ('torque enabled' if on else
                                    'torque disabled: zero torque, brake engaged')

    def take_commands(self, t: float, offset_s) -> None:
        """Every queued command to the controller; stamps on the controller clock (realtime:
        the wall-clock stamp minus `offset_s`; feedback pacing, offset None: as they are)."""
        cmds = self._cmds
        try:
            if not take_all(self.cmd_sub, cmds):
                return
        except Exception:  # noqa: BLE001 - a failed take must not stop the loop: counted
            self.ctrl.counters.rejected_commands += 1
            if not cmds:
                return
        for data, _info in cmds:
            cmd = cv.unpack_command(data)
            if cmd is None:        # not CDR: counted, the loop goes on
                self.ctrl.counters.rejected_commands += 1
                continue
            stamp_ns = cmd[0]
            # unstamped (0): apply now
            t_eff = stamp_ns * 1e-9 - (offset_s or 0.0) if stamp_ns else math.nan
            cv.command_to_controller(self.ctrl, t, t_eff, cmd)
        cmds.clear()

    def publish_cycle(self, out, effort_stamp_ns: int, state_stamp_ns: int, period: float,
                      compute: float) -> None:
        self.output.publish(out, effort_stamp_ns, state_stamp_ns, period, compute)
        cnt = self.ctrl.counters
        if cnt.faults != self._faults_logged:      # an event, logged once
            self._log_fault(out)
        for _t, text in self.ctrl.take_notes():    # aborted / deferred shifts: rare events
            self.logger.warn(self.prefix + text)
        if cnt.rejected_commands or cnt.rejected_feedback:
            self.warn_bad_input()

    def publish_failsafe(self, stamp_ns: int) -> None:
        self.output.publish_failsafe(stamp_ns)

    def _log_fault(self, out) -> None:
        self._faults_logged = self.ctrl.counters.faults
        how = ('M2 holds the output, brake requested' if out.fault_reaction == REACTION_M2_HOLDS
               else 'zero torque, brake engaged')
        self.logger.error(
            f'{self.prefix}FAULT {FAULT_NAMES.get(out.fault_code, out.fault_code)} ({how}; '
            f'latched until ~/clear_fault): {out.fault}')

    def _check_restart(self, fb) -> None:
        """The restart rule, on the first decoded feedback sample (drive_lost_its_driver)."""
        self._first_feedback = False
        w1, w2, drive_enabled = cv.feedback_drive(fb)
        lost, w_o = drive_lost_its_driver(self.ctrl.model, self.drv, w1, w2, drive_enabled,
                                          cv.feedback_effort_sequence(fb))
        if lost:
            self.torque_enabled = False
            self.logger.warn(
                f'{self.prefix}the drive reports itself disabled while the plant moves (output '
                f'{w_o:.2f} rad/s): its effort watchdog tripped, a previous driver stopped '
                'answering under way; its power-off brake is engaged. Torque stays off until '
                '~/enable true, which takes over in HIGH_FORCE')

    def warn_bad_input(self) -> None:
        now = time.monotonic()
        if now - self._warn_t < WARN_PERIOD_S:
            return                          # throttled: nothing built in the 1 kHz path
        c, warned = self.ctrl.counters, self._warned
        if c.rejected_commands != warned[0] or c.rejected_feedback != warned[1]:
            self._warn_t = now
            self.logger.warn(self.prefix + bad_input_report(c, warned))
            self._warned = (c.rejected_commands, c.rejected_feedback)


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
