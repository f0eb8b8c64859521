"""Test helper: write a realistic DSDM run (State, SimTruth, Command at 1 kHz) into a bag with
BagWriter, with known shift instants, so `report` can be checked before the driver and sim exist.

The run (sim time t = k / 1000 s, stamps = sim time, log_time = a fixed epoch + t):
  * HS, constant tau_d; the preparation controller keeps w1 near 0;
  * event 1, commanded: at t = 0.150 s the command switches to HF; the driver synchronises
    (|w1| decays from 60 rad/s, tau 4 ms) until |w1| < 10 rad/s, requests the brake; the brake
    locks 15 ms later (at a sub-period instant); HF;
  * up-shift at t = 0.300 s: RELEASING for 20 ms, then HS; w1 spins up again;
  * event 2, contact: the output hits an object at t = 0.6003 s (true onset); the driver detects
    it 3 cycles later and down-shifts (same sync / lock law); HF until the end (t = 0.9 s).
Everything is deterministic. `expected` holds the instants the generator used.
"""
from __future__ import annotations

import math

from rclpy.serialization import serialize_message

from dsdm_driver.bag import metadata as md
from dsdm_driver.bag.writer import BagWriter
from dsdm_msgs.msg import Command, SimTruth, State

EPOCH_NS = 1_700_000_000_000_000_000
RATE = 1000
W_EPS = 10.0
ENGAGE_DELAY = 0.015
RELEASE_DELAY = 0.020


def _stamp(msg, t):
    ns = int(round(t * 1e9))
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(ns, 1_000_000_000)


def write_run(path: str, ns: str = '', duration: float = 0.9, with_truth: bool = True,
              with_command: bool = True, chunk_size: int = 64 * 1024) -> dict:
    """Write the run to bag `path`; return the generator's expected instants."""
    w = BagWriter(path, chunk_size=chunk_size)
    q = md.qos_profile(history='unknown', depth=0)
    ts, tt, tc = f'{ns}/dsdm/state', f'{ns}/dsdm/sim/truth', f'{ns}/dsdm/command'
    w.add_topic(ts, 'dsdm_msgs/msg/State', [q])
    if with_truth:
        w.add_topic(tt, 'dsdm_msgs/msg/SimTruth', [q])
    if with_command:
        w.add_topic(tc, 'dsdm_msgs/msg/Command', [q])
    n = int(round(duration * RATE))
    phase, mode, brake, w1 = State.PHASE_HIGH_SPEED, Command.MODE_HIGH_SPEED, False, 2.0
    mode_cmd = Command.MODE_HIGH_SPEED
    t_req = t_sync = t_lock = None
    contact_onset, lock_time, release_time = math.nan, math.nan, math.nan
    contact = False
    detected = False
    shift_count = 0
    last_shift, last_sync = math.nan, math.nan
    expected = {'downshifts': [], 'upshifts': []}
    cur = None
    release_start = None
    for k in range(n):
        t = k / RATE
        # commands: HF at 0.150, HS at 0.300, HS otherwise (the contact triggers event 2)
        if with_command and k % 10 == 0:
            c = Command(torque=0.05, mode=(Command.MODE_HIGH_FORCE if 0.150 <= t < 0.300
                                           else Command.MODE_HIGH_SPEED),
                        expected_impulse=math.nan)
            _stamp(c, t)
            w.write(tc, serialize_message(c), EPOCH_NS + int(round(t * 1e9)) - 200_000,
                    EPOCH_NS + int(round(t * 1e9)) - 250_000)
        # plant "truth": contact at 0.6003
        if not contact and t >= 0.6003:
            contact, contact_onset = True, 0.6003
        want_hf = (0.150 <= t < 0.300)
        # the driver
        if phase == State.PHASE_HIGH_SPEED:
            if want_hf and mode_cmd != Command.MODE_HIGH_FORCE:
                mode_cmd = Command.MODE_HIGH_FORCE
            if not want_hf and mode_cmd != Command.MODE_HIGH_SPEED:
                mode_cmd = Command.MODE_HIGH_SPEED
            if contact and k >= int(round(0.6003 * RATE)) + 3:
                detected = True
            if mode_cmd == Command.MODE_HIGH_FORCE or detected:
                phase, t_req = State.PHASE_SYNCHRONIZING, t
                w1 = 60.0
                cur = {'request_time': t, 'trigger': 'contact' if detected else 'command',
                       'contact_time': contact_onset if detected else math.nan,
                       'detection_time': t if detected else math.nan}
        elif phase == State.PHASE_SYNCHRONIZING:
            w1 = 60.0 * math.exp(-(t - t_req) / 0.004)
            if abs(w1) < W_EPS:
                phase, t_sync = State.PHASE_ENGAGING, t
                t_lock = t_sync + ENGAGE_DELAY + 0.0004
                cur['sync_time'] = t
                cur['true_lock_time'] = t_lock
                cur['m1_speed_at_engagement'] = None   # filled at the lock
                last_sync = t - t_req
        elif phase == State.PHASE_ENGAGING:
            w1 = 60.0 * math.exp(-(t - t_req) / 0.004)
            if t >= t_lock:
                if cur['m1_speed_at_engagement'] is None:
                    cur['m1_speed_at_engagement'] = abs(60.0 * math.exp(
                        -((k - 1) / RATE - t_req) / 0.004))
                brake, lock_time = True, t_lock
                phase, mode = State.PHASE_HIGH_FORCE, Command.MODE_HIGH_FORCE
                w1 = 0.0
                shift_count += 1
                last_shift = t - t_req
                cur['engage_time'] = t
                expected['downshifts'].append(cur)
                cur = None
        elif phase == State.PHASE_HIGH_FORCE:
            if not want_hf and not detected and mode_cmd == Command.MODE_HIGH_FORCE:
                mode_cmd = Command.MODE_HIGH_SPEED
                phase, release_start = State.PHASE_RELEASING, t
        elif phase == State.PHASE_RELEASING:
            if t - release_start >= RELEASE_DELAY:
                brake, release_time = False, t
                phase, mode = State.PHASE_HIGH_SPEED, Command.MODE_HIGH_SPEED
                shift_count += 1
                expected['upshifts'].append({'request_time': release_start, 'done_time': t})
        locked = brake
        w_o = 0.8 if not contact else 0.05
        w2 = 474 * (w_o - (0.0 if locked else w1) / 23)
        s = State()
        _stamp(s, t)
        s.feedback_sequence = k
        s.mode, s.mode_commanded, s.phase, s.torque_enabled = mode, mode_cmd, phase, True
        s.brake_engaged = brake
        s.brake_requested = phase in (State.PHASE_ENGAGING, State.PHASE_HIGH_FORCE)
        s.output_position = 0.8 * t
        s.output_velocity = w_o
        s.m1_velocity = 0.0 if locked else w1
        s.m2_velocity = w2
        s.m1_velocity_target = 0.0 if phase in (State.PHASE_HIGH_SPEED,
                                                State.PHASE_SYNCHRONIZING) else math.nan
        s.m1_torque = 0.0 if locked else -0.01 * w1
        s.m2_torque = 0.02 if locked else 0.001 * w1
        s.output_torque = 0.05 * (474 if locked else 23)
        s.torque_commanded = 0.05
        s.contact_detected = detected
        s.last_shift_duration, s.last_sync_duration = last_shift, last_sync
        s.shift_count = shift_count
        w.write(ts, serialize_message(s), EPOCH_NS + int(round(t * 1e9)) + 300_000,
                EPOCH_NS + int(round(t * 1e9)) + 250_000)
        if with_truth:
            tr = SimTruth()
            _stamp(tr, t)
            tr.feedback_sequence = k
            tr.output_velocity, tr.m1_velocity, tr.m2_velocity = w_o, (0.0 if locked else w1), w2
            tr.m1_torque_applied, tr.m2_torque_applied = s.m1_torque, s.m2_torque
            tr.brake_requested, tr.brake_engaged = s.brake_requested, brake
            tr.contact = contact
            tr.contact_torque = -1.0 if contact else 0.0
            tr.object_position = tr.object_velocity = math.nan
            tr.last_contact_time = contact_onset
            tr.last_brake_lock_time = lock_time
            tr.last_brake_release_time = release_time
            w.write(tt, serialize_message(tr), EPOCH_NS + int(round(t * 1e9)) + 100_000,
                    EPOCH_NS + int(round(t * 1e9)) + 50_000)
    w.close()
    return expected
