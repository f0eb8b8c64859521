"""The messages of each control cycle: ActuatorEffort, State and joint_states (ROS I/O).

In realtime pacing they go out from a sender thread (ros_io.OutputSender: a dead peer's DDS
port blocks only that thread, never the control loop); in feedback (lockstep) pacing in line,
because the sim waits for the effort. Also the fail-safe effort (zero torque, brake requested)
that transitions and teardown publish, and the count of what was really published.
"""
from __future__ import annotations

import threading

from . import conversions as cv
from .pacing import periods_per_publish

__all__ = ['CycleOutput']


class CycleOutput:
    """Publishes what ShiftController.step() produced (module doc). `figures` are the loop's
    self-measurement State carries (cycle period, compute time, overruns)."""

    def __init__(self, ctrl, drv, effort_pub, state_pub, joint_pub, sender=None,
                 joint_name=None):
        self.effort_pub, self.state_pub, self.joint_pub = effort_pub, state_pub, joint_pub
        self.figures = cv.LoopFigures()
        self._source = cv.StateSource(ctrl, self.figures)
        self.cycles = 0
        self.sent_effort = 0               # published in line (the sender counts its own)
        self.sent_state = 0
        self.failsafe_sent = threading.Event()   # set when an effort with torque off went out
        self._effort_bytes = cv.pack_failsafe_effort(0, 0)   # re-sent as is to a duplicate
        self.last_seq = 0
        self._joint_state = cv.JointStatePacker(joint_name or drv.joint_name)
        self._joint_every = periods_per_publish(drv.control_rate, drv.joint_state_rate)
        self._state_every = periods_per_publish(drv.control_rate, drv.state_rate)
        self._state_phase = -1             # the phase of the last State published
        self.sender = sender          # realtime: the loop's OutputSender; feedback: None
        # realtime: the loop's ([(effort pub, bytes)], [(pub, bytes)]) of this cycle, which it
        # hands to its sender in one go for every joint; feedback pacing (None): in line
        self.batch = None

    def publish(self, out, effort_stamp_ns: int, state_stamp_ns: int, period: float,
                compute: float) -> None:
        """Effort (stamped with the time it was computed), then State (stamped with the sample
        time of the feedback it answers; every cycle at the default state_rate, else every
        N cycles and at every phase change, so no transition is missing), then joint_states
        every N cycles."""
        lf = self.figures
        lf.cycle_period, lf.compute_time = period, compute
        eb = cv.pack_effort(out, effort_stamp_ns)
        self._effort_bytes = eb
        self.last_seq = out.feedback_sequence
        self.cycles += 1
        sb = None
        if self._state_every == 1 or self.cycles % self._state_every == 0 or \
                out.phase != self._state_phase:
            sb = cv.pack_state(self._source, state_stamp_ns)
            self._state_phase = out.phase
        jb = None
        if self.cycles % self._joint_every == 0:
            jb = self._joint_state.pack(out, state_stamp_ns)
        batch = self.batch
        if batch is not None:
            batch[0].append((self.effort_pub, eb))
            others = batch[1]
            if sb is not None:
                others.append((self.state_pub, sb))
            if jb is not None:
                others.append((self.joint_pub, jb))
        else:
            self.effort_pub.publish(eb)
            self.sent_effort += 1
            if sb is not None:
                self.state_pub.publish(sb)
                self.sent_state += 1
            if jb is not None:
                self.joint_pub.publish(jb)
        if not out.torque_enabled:
            self.failsafe_sent.set()

    def resend_effort(self) -> None:
        """The last effort again (a duplicate feedback sample: lockstep start-up)."""
        self.effort_pub.publish(self._effort_bytes)
        self.sent_effort += 1

    def publish_failsafe(self, stamp_ns: int) -> None:
        self.effort_pub.publish(cv.pack_failsafe_effort(self.last_seq, stamp_ns))
        self.sent_effort += 1

    def sent_counts(self) -> tuple[int, int]:
        """(efforts, states) really published so far, the sender thread's included."""
        tx = self.sender
        if tx is None:
            return self.sent_effort, self.sent_state
        return (self.sent_effort + tx.sent.get(self.effort_pub, 0),
                self.sent_state + tx.sent.get(self.state_pub, 0))
