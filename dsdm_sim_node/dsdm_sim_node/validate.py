"""validate: replay a hardware run's commands closed loop on the sim, compare it shift by shift.

    validate LOG_OR_BAG --params FILE --controller {prototype,dsdm} [--json OUT] [--plot DIR]
             [--lead S | --whole] [--namespace NS]

Input: a prototype .npy log (hardware_log.py: our signs, SI) or a bag with dsdm/command,
dsdm/hw/feedback and dsdm/hw/effort (made by import_log, or recorded by `record`; bag_to_log).
The run's commands (effort f and commanded mode k, at their logged times) drive the real shift
controller (dsdm_driver, driver.shift_law = --controller) and the real sim core in lockstep,
in-process (closed_loop.py, the one closed loop of the tests), on the plant of --params with
the contact environment that the run itself implies (below). Printed per shift, hardware vs
sim: command -> brake commanded [ms] (hardware: k_real follows; sim: the controller requests
the brake, or withdraws the request for an up-shift), command -> brake engaged / released [ms]
(sim only: the prototype has no brake sensor, n/a), |w1| at the command and at the brake
command; then the RMS error of w1, w2 and the output velocity over the run. --json writes all
of it: one object per shift under "shifts", plus the law, the impacts, the pieces, the RMS.
--plot writes one figure per shift, hardware against sim around its command (validate_plot.py).

Commands. f is the authors' effort unit: their driver commanded i_ff = G1 f / 1000 [A] to M1
(HS and while synchronising) and G2 f / 1000 to M2 (HF locked), G1 = 42467, G2 = 802467 mA per
unit. As a torque command (Command.torque: motor-side torque of the motor active in the
commanded mode) that is kt1 G1 f / 1000 in HS and kt2 G2 f / 1000 in HF, import_log's
conversion (kt from plant.m*_torque_constant, or import_log's nominal values when the profile
has none, printed). The driver's prototype law takes an HF command's tau_d as the output torque
R2 tau_d, which it gives M1 (i_ff = R2 tau_d / (R1 kt1)) while it synchronises: 299x what the
prototype gave M1 there. So with --controller prototype the replay sends, while the law
synchronises under an HF command, the torque R1/R2 kt1 G1 f / 1000 (M1 gets exactly G1 f, as on
the prototype), and kt2 G2 f / 1000 once it has locked (M2 gets G2 f; the first locked cycle
still has the synchronising value). --controller dsdm gets the logged commands as they are: its
own law keeps an HF command's tau_d on M2 while it synchronises. The command filter clamps them
to driver.m*_torque_limit like any command (the count is printed per piece). A row's command is
applied from the first sim cycle at least half a median sample period after the row's time: on
average one sample later. The authors' logger writes the new k before their driver has run on
it (k_real follows one sample later at the earliest, and the first currents of the new k
appear on the next row); the next row's own time is not used, since a loop stall after the row
(~21 ms, see Glitches) is the hardware's reaction to the brake command, not a delay of the
command. Commands carry no expected impulse (the logs do not say when a contact was expected),
except the HS set-point below; driver.auto_downshift_on_contact is off (the log's modes are
replayed).

Pieces (default). A free-running replay of a 20-60 s run drifts away from the hardware long
before its later shifts (the outer loops that computed f saw the hardware, not the sim), so the
run is cut `--lead` seconds (LEAD_S) before every shift command and each piece is simulated
from the measured state at its start: angles from the encoder counts, motor velocities from
their centred difference over +-VEL_HALF samples and the output's from the kinematics (at the
log's first samples, where there is none, the logged velocities), the brake as k_real says (M1
at rest when it is closed); with --controller prototype the law's velocity filter is set to the
logged w1 (its output on the hardware) after the first cycle. A cut comes no sooner than
SETTLE_S after the previous shift's k_real change (or its command, when k_real never
followed), never inside a sample gap over 10 ms, and not at all when there is no room (that
shift then stays in the previous piece). `--whole` replays the run in one piece from its first
sample instead. Every piece starts a new controller.

Rates. --controller prototype runs the sim and the driver at the log's sample rate, samples per
second with the loop stalls left out (sample_rate: 500 Hz in all twelve logs; the law's
integral is a per-sample sum and its gains were used at that rate; not 1 / the median gap,
~570 Hz, since the gaps are bimodal around 1.6 and 2.6 ms), with
sim.velocity_filter_tau = 0 (the law filters m1_velocity itself with the fitted filter_rc, the
filter that made the logged w1). --controller dsdm runs at the profile's sim.rate (1 kHz).

Law (--controller prototype). From the run's own log, with prototype_law's fits: filter_rc =
fit_filter_rc (raw counts velocity -> logged filtered w1, glitch samples left out); kp, ki =
fit_sync_gains on the samples where HF is commanded and k_real is still HS; kp_hs, ki_hs =
fit_hs_gains on HS commanded and in force, with w1_d = 0 (no expected impulse logged). Both
fits are given each segment from its second row: the row that logs a new k still carries the
old law's currents (the fits leave it out) and the law's sum starts on the next row (the fits'
sum would otherwise start on the left-out row: on a sim-made log that biases kp by -2 % and ki
by -10 %). Each fit falls back to the authors' defaults (PrototypeLawParams, printed "default
(why)") when it has no unsaturated samples, or when its proportional gain comes out negative (a
law that would push M1 away from its set-point: the run's set-point was not w1_d = 0); a
negative integral gain is set to 0 (printed). The HS law's set-point w1_d ("With w1_d from the
preparation set-point", the logs' README) is not logged, but M2's HS current is the law's alone
(i2 = g2 kp_hs (w1f - w1_d)): when w1_d = 0 leaves more than SETPOINT_MIN_RMS_A of it
unexplained, fit_hs_setpoint reads w1_d from it row by row (compliant_no1, manual_no1,
speed_no1: constant, -47 / -32 / -13 rad/s; nullspace_no1: it moves, -385..+309 rad/s, its M2
at up to 640 rad/s in HS) and the replay gives it to the law as each HS command's expected
impulse (p_o = w1_d / prep_gain of the plant's model: the law's preparation set-point), with
kp_hs refitted beside it and ki_hs = 0 (printed). Nothing comes from a table of known files.
--controller dsdm uses the profile's driver.* gains; filter_rc is still fitted: the comparison
filters the sim's velocities with it (below).

Speed loop (either controller). In the speed experiments (cstspd_shifts, speed, nullspace) f
came from the authors' outer speed loop on the logged output velocity da: f moves as
kp (setpoint - da) + ki * integral dt, the same gains in all three (kp 0.020, ki 0.20-0.21,
R2 >= 0.996, fit_speed_loop on the HS samples with a set-point, SPEED_LOOP_SETTLE_S after each
k_real change left out: the loop rescales f there). Replayed as logged, such an f drives the
sim open loop: a friction 10 % off lets the output drift (cstspd: 1.6 instead of 1.0 rad/s by
the command, and the synchronisation then has 50 % more w1 to remove). So a run with such a
loop (R2 >= SPEED_LOOP_MIN_R2) has it closed on the sim from each piece's start (f from the
logged f there, the sim's output velocity through filter_rc) until the shift's brake command;
then, and in HF, f as logged. Printed; a run without one (or another law: position loops,
joystick), and a bag (our topics carry no set-point), replays f as logged.

Drives (either controller). Under a saturated current command the prototype's motors stopped
accelerating at speeds that differ between runs (M1 ~230 rad/s in the stiff, compliant and
balloon runs, ~470 in manual_no1; M2 ~640 everywhere): a plant property of the run, taken from
the run like the law (fit_drive_speeds: the flat stretches under a saturated current command)
and printed. What holds a motor there, a drive out of voltage (a torque-speed line) or a
speed-proportional load at the full current, the plateau alone cannot tell; the run's own free
motion at speed on a lower command can (on a line the motor keeps its speed until the command
falls below the line, under a load it slows at once): both are replayed open loop over those
windows (identify's output error) and the replay uses the one that fits clearly better
(_line_or_load; the line when nothing tells them apart), or the profile's line when the run
shows no plateau.

Environment inference (rules; the constants below). The output velocity w_o is the centred
difference of the encoder-derived output angle over +-VEL_HALF samples (the logged da is
filtered).
  1. Impact: with the brake open (k_real HS) and |w_o| >= V_IMPACT, the speed falls to
     COLLAPSE_RATIO of itself within COLLAPSE_S while the effort f keeps pushing the same way
     (sign f = sign w_o, and |f| at the drop >= EFFORT_KEEP times |f| at its start: the
     collapse is not the commander letting go). The extreme q_x is the furthest angle reached
     until REBOUND_S after the drop (or until w_o first turns back, if sooner); the output must
     not pass it by more than PASS_TOL in the REBOUND_S after it (else it was a dip of the
     estimate, e.g. a repeated log row, and no candidate; the sampled extreme may fall a little
     short of the surface: the push brings the output back to it). The approach speed v is the
     highest speed in the COLLAPSE_S before the drop; the rebound speed the faster of the
     fastest reverse w_o in the REBOUND_S after the extreme (a gradual bounce) and the speed at
     the extreme of a parabola fitted to the angles of the FIT_S after it (a sudden one, which
     the centred difference smooths); restitution e = rebound / v, clipped to [0, E_MAX].
  2. Confirmation: an object is there only if, within BLOCK_S after the drop, the output comes
     to rest (|w_o| < REST_SPEED for REST_S) while f still pushes towards it, no further back
     than REST_BACK from q_x (an output that moves on is no object; printed as rejected).
  3. Kind: the deflection d = (rest angle - q_x) along the push. d <= STIFF_DEFLECTION: a stiff
     obstacle (fixed_obstacle, restitution e) at the furthest of q_x and the rest angle.
     Otherwise a compliant object (balloon): the push torque F at rest (R2 kt2 |i2| in HF,
     R1 kt1 |i1| in HS, from the logged commanded current) on the spring k beyond the contact
     point q_c, and the impact's penetration q_x - q_c = g v sqrt(m / k) (m the HS output
     inertia of the profile; g <= 1 the first maximum of the damped spring, from the damping
     ratio zeta = -ln e / sqrt(pi^2 + ln^2 e), 1 when e = 0, that rebounds with e) give k (a
     quadratic in sqrt k) and q_c; damping c = 2 zeta sqrt(k m). The push of the actuator
     during the impact itself is neglected (HS: at most R1 tau1max ~ 2 N*m).
  4. Heavy objects (sliding under the push) are not inferred: an output that keeps moving is
     rule 2's "moves on". No confirmed impact: free motion.
  Each piece uses the confirmed impact inside it, else the last one before it, else the first
  one after it (the object was already there), else free motion. A piece that starts beyond
  the surface (along the push) by up to SURFACE_TOL starts touching it (surface moved to the
  start); further beyond, the object is not in its way: free motion (printed).

Glitches. Shifts whose command -> k_real interval holds a loop stall (a sample gap over 10 ms:
the authors' loop stalls ~21 ms at most k_real changes, then bursts), a missed M1 reading (0)
or a spike (hardware_log.shift_events' flags), and shifts whose k_real never followed, are
printed and written with excluded = true and the reason, and left out of the summary. Their
hardware time includes the stall: hardware_ms_stall_corrected (hardware_ms minus each stall's
excess over the median gap inside the interval) is given beside it. The sim has no stall.

Comparison of velocities. The logged w1, w2 and da are the authors' first-order filter of the
counts' velocity; the sim's encoder counts go through the same chain (their difference over
each period, then the fitted filter_rc from the logged value at each piece's start), compared
at the log's sample times, glitch samples left out. |w1| of the sim at the command and at the
brake command is that filtered value too (the JSON also has the true |w1| at the brake).

Exit codes (as the bag tools, dsdm_driver/bag/cli.py): 0 done; 1 the input or the parameter
file cannot be used (one error line); 2 bad command line. No rclpy import.
"""
from __future__ import annotations

import dataclasses
import json
import math
import os
import sys

import numpy as np

from dsdm_driver.bag import cli
from dsdm_driver.constants import MODE_HIGH_FORCE, MODE_HIGH_SPEED, PHASE_FAULT
from dsdm_driver.model import DsdmModel
from dsdm_driver.params import ParameterError
from dsdm_driver.prototype_law import (SHIFT_LAW_DSDM, SHIFT_LAW_PROTOTYPE, PrototypeLawParams,
                                       first_order_filter, fit_filter_rc, fit_hs_gains,
                                       fit_sync_gains)

from . import closed_loop
from . import hardware_log as hl
from .scenario import Scenario
from .sim_params import SCHEMA

PROG = 'validate'
CONTROLLERS = (SHIFT_LAW_PROTOTYPE, SHIFT_LAW_DSDM)
KT1_NOMINAL = 0.0302     # [N*m/A] import_log's nominal kt (Maxon 90 W class), when the profile
KT2_NOMINAL = 0.0234     # has none (kt = 0): only to turn f into a torque command

# ---- inference rules (module doc) -------------------------------------------------------------
VEL_HALF = 3              # [samples] each side of the centred differences (the logger
#                           repeats a row now and then: a shorter one dips at each repeat)
V_IMPACT = 3.0            # [rad/s] least output speed of an impact
COLLAPSE_S = 0.030        # [s] the speed falls ...
COLLAPSE_RATIO = 0.3      # ... to this fraction of itself within COLLAPSE_S
EFFORT_KEEP = 0.8         # |f| at the drop >= this x |f| at its start (constant effort)
REBOUND_S = 0.040         # [s] window of the extreme and of the rebound
E_MAX = 0.9               # restitution clipped to [0, E_MAX]
PASS_TOL = 0.02           # [rad] the output may come back past the extreme by this much
FIT_S = 0.010             # [s] the parabola fit of the angle after the extreme
BLOCK_S = 1.0             # [s] the output must come to rest within this after the drop
REST_SPEED = 0.05         # [rad/s] at rest below this ...
REST_S = 0.050            # [s] ... for this long
REST_BACK = 0.2           # [rad] the rest no further back than this from the extreme
STIFF_DEFLECTION = 0.02   # [rad] push deflection up to this: a stiff obstacle
SURFACE_TOL = 0.05        # [rad] a piece starting beyond the surface by up to this touches it
# ---- segments ---------------------------------------------------------------------------------
LEAD_S = 0.15             # [s] a piece starts this long before its shift command
SETTLE_S = 0.05           # [s] ... and no sooner than this after the previous k_real change


class ValidateError(Exception):
    """The input or the parameters cannot be used; str() is the one-line reason."""


# ---- input ------------------------------------------------------------------------------------
def _bag_topics(bag, namespace: str):
    topics = bag.describe()['topics']
    ns = '/' + namespace.strip('/') if namespace.strip('/') else ''

    def pick(suffix, type_name):
        names = sorted(t.name for t in topics if t.type == type_name
                       and t.name.endswith(suffix) and t.name.startswith(ns + '/'))
        if not names:
            raise ValidateError(f'{bag.path}: no {type_name} topic {ns}/{suffix} (a bag of '
                                'dsdm/command, dsdm/hw/feedback and dsdm/hw/effort is needed: '
                                'import_log or record)')
        return names[0]
    return (pick('dsdm/command', 'dsdm_msgs/msg/Command'),
            pick('dsdm/hw/feedback', 'dsdm_msgs/msg/ActuatorFeedback'),
            pick('dsdm/hw/effort', 'dsdm_msgs/msg/ActuatorEffort'))


def bag_to_log(path: str, pp, namespace: str = '') -> hl.HardwareLog:
    """A bag of dsdm/command + dsdm/hw/feedback + dsdm/hw/effort as a HardwareLog (through the
    prototype's raw 15-column layout, so that every check and glitch flag of hardware_log
    applies). One row per feedback sample: the command in force (the newest by log time), the
    effort answering the sample (by feedback_sequence); commanded currents = effort torque / kt
    and f = 1000 torque / (kt_k G_k) with the kt the bag was made with (import_log's custom
    data), else the profile's, else the nominal ones; k_real = the effort's brake request (the
    driver's commanded brake, as on the prototype); the output angle = m1/R1 + m2/R2 with the
    profile's ratios; counts = angle differences in the profile's M1/M2 encoder counts."""
    from dsdm_driver.bag.reader import BagError, open_bag
    from dsdm_driver.cdr import EFFORT, FEEDBACK, Codec
    from dsdm_msgs.msg import Command
    command = Codec(Command)
    try:
        bag = open_bag(path)
        t_cmd, t_fb, t_eff = _bag_topics(bag, namespace)
        meta = bag.metadata or {}
        meta = meta.get('rosbag2_bagfile_information', meta)
        custom = meta.get('custom_data') or {}
        cmds, fbs, effs = [], [], {}
        for m in bag.messages([t_cmd, t_fb, t_eff]):
            if m.topic == t_cmd:
                u = command.unpack(m.data)
                if u is not None:
                    cmds.append((m.log_time, u[1][0], u[1][1]))
            elif m.topic == t_fb:
                u = FEEDBACK.unpack(m.data)
                if u is not None:
                    fbs.append((u[0] or m.log_time, m.log_time, u[1]))
            else:
                u = EFFORT.unpack(m.data)
                if u is not None:
                    effs[int(u[1][0])] = u[1]
    except BagError as e:
        raise ValidateError(str(e)) from None
    if len(fbs) < 10 or not cmds or not effs:
        raise ValidateError(f'{path}: {len(fbs)} feedback, {len(cmds)} command and {len(effs)} '
                            'effort messages: too few to validate anything')
    kt = []
    for k, key, nominal in ((1, 'dsdm.import_log.kt1_nm_per_a', KT1_NOMINAL),
                            (2, 'dsdm.import_log.kt2_nm_per_a', KT2_NOMINAL)):
        try:
            kt.append(float(custom[key]))
        except (KeyError, TypeError, ValueError):
            v = getattr(pp, f'm{k}_torque_constant')
            kt.append(v if v > 0.0 else nominal)
    kt1, kt2 = kt
    fbs.sort(key=lambda r: r[0])
    stamps = np.array([r[0] for r in fbs], dtype=np.int64)
    keep = np.concatenate([[True], np.diff(stamps) > 0])      # one row per stamp
    fbs = [r for r, k in zip(fbs, keep) if k]
    f = FEEDBACK.fields
    col = {name: np.array([r[2][i] for r in fbs], dtype=float) for i, name in enumerate(f)}
    n = len(fbs)
    recv = np.array([r[1] for r in fbs], dtype=np.int64)
    cmds.sort(key=lambda r: r[0])
    c_t = np.array([c[0] for c in cmds], dtype=np.int64)
    ci = np.searchsorted(c_t, recv, side='right') - 1
    torque = np.array([cmds[max(i, 0)][1] if i >= 0 else 0.0 for i in ci])
    mode = np.array([cmds[i][2] if i >= 0 else MODE_HIGH_SPEED for i in ci])
    tau1, tau2, brake = np.zeros(n), np.zeros(n), np.zeros(n, bool)
    last = (0.0, 0.0, False)
    for i, s in enumerate(col['sequence'].astype(np.int64)):
        e = effs.get(int(s))
        if e is not None:
            last = (e[1], e[2], bool(e[3]))
        tau1[i], tau2[i], brake[i] = last
    hs = mode != MODE_HIGH_FORCE
    effort = np.where(hs, 1000.0 * torque / (kt1 * hl.G1_MA_PER_F),
                      1000.0 * torque / (kt2 * hl.G2_MA_PER_F))
    res1 = 2.0 * math.pi / pp.m1_encoder_ticks
    res2 = 2.0 * math.pi / pp.m2_encoder_ticks
    q1, q2 = col['m1_position'], col['m2_position']
    ticks1 = np.concatenate([[0.0], np.round(np.diff(q1) / res1)])
    ticks2 = np.concatenate([[0.0], np.round(np.diff(q2) / res2)])
    w1, w2 = col['m1_velocity'], col['m2_velocity']
    cur1 = np.nan_to_num(col['m1_current'])
    cur2 = np.nan_to_num(col['m2_current'])
    C = hl.COL
    raw = np.zeros((n, len(hl.COLUMNS)))
    raw[:, C['a']] = q1 / pp.r1 + q2 / pp.r2
    raw[:, C['da']] = w1 / pp.r1 + w2 / pp.r2
    raw[:, C['f']] = effort
    raw[:, C['k']] = np.where(hs, 0.0, 1.0)
    raw[:, C['t']] = stamps[keep] * 1e-9
    raw[:, C['w1']] = w1 / hl.MOTOR_SIGN_M1
    raw[:, C['w2']] = w2 / hl.MOTOR_SIGN_M2
    raw[:, C['i1']] = cur1 / hl.BOARD_CURRENT_SCALE
    raw[:, C['i2']] = cur2 / hl.BOARD_CURRENT_SCALE
    raw[:, C['k_real']] = np.where(brake, 1.0, 0.0)
    raw[:, C['id1']] = 1000.0 * (tau1 / kt1) / hl.CURRENT_SIGN_M1
    raw[:, C['id2']] = 1000.0 * (tau2 / kt2) / hl.CURRENT_SIGN_M2
    raw[:, C['w1_raw']] = ticks1 / hl.MOTOR_SIGN_M1
    raw[:, C['w2_raw']] = ticks2 / hl.MOTOR_SIGN_M2
    try:
        return hl.from_array(raw, os.path.basename(os.path.normpath(path)))
    except ValueError as e:
        raise ValidateError(str(e)) from None


def load_run(path: str, pp, namespace: str = '') -> hl.HardwareLog:
    """A .npy log (hardware_log.load) or a bag (a folder, or an .mcap file)."""
    if not os.path.exists(path):
        raise ValidateError(f'{path}: no such file')
    if os.path.isdir(path) or path.endswith('.mcap'):
        return bag_to_log(path, pp, namespace)
    try:
        return hl.load(path)
    except ValueError as e:
        raise ValidateError(str(e)) from None
    except OSError as e:
        raise ValidateError(f'{path}: cannot read it ({e.strerror or e})') from None


def load_params(path: str):
    """(PlantParams, DriverParams, SimParams) of a parameter file; ValidateError."""
    if not os.path.isfile(path):
        raise ValidateError(f'{path}: no such parameter file')
    try:
        values = SCHEMA.load_file(path, ('plant', 'driver', 'sim'))
        return (SCHEMA.view('plant', values), SCHEMA.view('driver', values),
                SCHEMA.view('sim', values))
    except ParameterError as e:
        raise ValidateError(str(e)) from None


# ---- the run's own law ------------------------------------------------------------------------
@dataclasses.dataclass
class LawFit:
    kp: float
    ki: float
    kp_hs: float
    ki_hs: float
    filter_rc: float
    notes: dict            # name -> how it was obtained (fitted ... / default: why)

    def driver_overrides(self) -> dict:
        return dict(prototype_kp=self.kp, prototype_ki=self.ki, prototype_kp_hs=self.kp_hs,
                    prototype_ki_hs=self.ki_hs, prototype_filter_rc=self.filter_rc)


def raw_m1_velocity(log: hl.HardwareLog) -> np.ndarray:
    """[rad/s] the counts of each sample over its gap (what the authors' filter filtered)."""
    return log.m1_ticks * hl.RAD_PER_TICK / hl.gaps(log.t)


def fit_law(log: hl.HardwareLog) -> LawFit:
    """The run's prototype-law gains and velocity filter (module doc, "Law")."""
    d = PrototypeLawParams()
    notes = {}
    valid = ~(log.m1_zero | log.m1_spike | log.stall)
    rc, rms = fit_filter_rc(hl.gaps(log.t), raw_m1_velocity(log), log.m1_velocity, valid=valid)
    notes['filter_rc'] = f'fitted (rms {rms:.2f} rad/s)'
    i1, i2 = log.m1_current_command, log.m2_current_command
    i_ff = hl.G1_MA_PER_F * log.effort / 1000.0
    hs_cmd = log.mode_command == MODE_HIGH_SPEED
    hs_real = log.mode_real == MODE_HIGH_SPEED
    out = {}
    for names, fit, mask, defaults in (
            (('kp', 'ki'), fit_sync_gains, ~hs_cmd & hs_real, (d.kp, d.ki)),
            (('kp_hs', 'ki_hs'), fit_hs_gains, hs_cmd & hs_real, (d.kp_hs, d.ki_hs))):
        # the row that logs a new k still carries the old law's currents: the law's sum starts
        # on the next row. The fits leave a segment's first row out of the fit but start their
        # sum with it, so they are given the segments from their second row on.
        mask = mask & np.concatenate([[False], mask[:-1]])
        try:
            p, i, err, n = fit(log.m1_velocity, mask, i1, i2, i_ff)
        except ValueError as e:
            why = str(e)
            p = i = math.nan
        else:
            why = None if p >= 0.0 else f'fitted {names[0]} {p:.3g} < 0'
        if why is not None:
            out[names[0]], out[names[1]] = defaults
            for nm, v in zip(names, defaults):
                notes[nm] = f'default ({why})'
            continue
        out[names[0]] = p
        notes[names[0]] = f'fitted ({n} samples, rms {err:.3f} A)'
        if i < 0.0:
            out[names[1]] = 0.0
            notes[names[1]] = f'fitted {i:.3g} < 0, set to 0'
        else:
            out[names[1]] = i
            notes[names[1]] = notes[names[0]]
    return LawFit(out['kp'], out['ki'], out['kp_hs'], out['ki_hs'], rc, notes)


# ---- the HS law's set-point ------------------------------------------------------------------
SETPOINT_MIN_SAMPLES = 100   # HS samples (unsaturated M2 current) needed to infer w1_d
SETPOINT_MIN_RMS_A = 0.05    # [A] M2 current the law with w1_d = 0 must leave unexplained
SETPOINT_MIN_KP_HS = 1e-5    # [A*s/rad] below: the HS law is off, w1_d cannot be seen


@dataclasses.dataclass
class HsSetpoint:
    """The run's HS nullspace set-point w1_d (module doc, "Law"): per log row [rad/s], or None
    when the logged M2 current is the law's with w1_d = 0; kp_hs: the HS gain it goes with."""
    w1_desired: np.ndarray | None
    note: str
    kp_hs: float = math.nan

    @property
    def used(self) -> bool:
        return self.w1_desired is not None


def fit_hs_setpoint(log: hl.HardwareLog, law: LawFit) -> HsSetpoint:
    """w1_d from the logged M2 current: in HS the law commands M2 exactly g2 u_hs, u_hs =
    kp_hs (w1f - w1_d) with the authors' ki_hs = 0, so w1_d = w1f - i2 / (g2 kp_hs) on every
    HS row (glitch and stall rows, and each stretch's first row, which still carries the old
    law's currents, hold the row before). Used when w1_d = 0 leaves more than
    SETPOINT_MIN_RMS_A of M2's current unexplained (a constant set-point, or one that moves:
    nullspace_no1); the replay then gives it to the law as the commands' preparation set-point
    (expected impulse), with ki_hs = 0. The gain fitted with w1_d = 0 is then biased by the
    set-point: kp_hs is refitted with a constant set-point (i2 = g2 kp_hs w1f + c) when that
    explains the current, else a set-point that moves and kp_hs cannot both be fitted and
    kp_hs is the authors' (PrototypeLawParams, their configured 1 mA per rad/s)."""
    d = PrototypeLawParams()
    kp = law.kp_hs
    if not kp >= SETPOINT_MIN_KP_HS:
        return HsSetpoint(None, f'none (kp_hs {kp:.3g}: the HS law is off)')
    hs = (log.mode_command == MODE_HIGH_SPEED) & (log.mode_real == MODE_HIGH_SPEED)
    rows = hs & np.concatenate([[False], hs[:-1]]) & ~(log.m1_zero | log.m1_spike | log.stall)
    i2, w1f = log.m2_current_command, log.m1_velocity
    free = rows & (np.abs(i2) < 0.999 * d.current_limit)
    n = int(np.count_nonzero(free))
    if n < SETPOINT_MIN_SAMPLES:
        return HsSetpoint(None, f'none ({n} HS samples, {SETPOINT_MIN_SAMPLES} needed)')
    rms = float(np.sqrt(np.mean((i2[free] - d.g2 * kp * w1f[free]) ** 2)))
    if rms <= SETPOINT_MIN_RMS_A:
        return HsSetpoint(None, f'w1_d = 0 (M2 current explained to {rms:.3f} A rms)')
    a = np.c_[d.g2 * w1f[free], np.ones(n)]
    coef = np.linalg.lstsq(a, i2[free], rcond=None)[0]
    const_rms = float(np.sqrt(np.mean((i2[free] - a @ coef) ** 2)))
    if coef[0] > 0.0 and const_rms <= SETPOINT_MIN_RMS_A:
        kp, how = float(coef[0]), f'kp_hs {coef[0]:.4g} fitted with it constant'
    else:
        kp, how = d.kp_hs, f"it moves: the authors' kp_hs {d.kp_hs:g}"
    raw = np.where(rows, w1f - i2 / (d.g2 * kp), np.nan)
    idx = np.where(rows, np.arange(len(raw)), 0)
    np.maximum.accumulate(idx, out=idx)           # hold the last HS row's value
    w1d = np.where(np.isnan(raw[idx]), 0.0, raw[idx])
    q = np.percentile(w1d[free], [5, 50, 95])
    return HsSetpoint(w1d, f'from the M2 current ({n} samples; w1_d = 0 would leave '
                           f'{rms:.2f} A rms; {how}): median {q[1]:.1f} rad/s, 5-95 % '
                           f'{q[0]:.1f}..{q[2]:.1f}', kp)


# ---- the outer speed loop ----------------------------------------------------------------------
SPEED_LOOP_MIN_SAMPLES = 200  # HS samples with a speed set-point needed to fit the loop
SPEED_LOOP_MIN_R2 = 0.98      # the PI must explain f's changes this well, or f is replayed as is
SPEED_LOOP_SETTLE_S = 0.15    # [s] left out after each k_real change (the loop rescales f there)


@dataclasses.dataclass
class SpeedLoop:
    """The run's outer speed loop (module doc, "Speed loop"): f moves as
    kp (setpoint - da) + ki * integral of it dt. kp is nan when the run shows none."""
    kp: float              # [f per rad/s]
    ki: float              # [f per rad]
    r2: float              # [-] of the fit (nan: no fit)
    samples: int
    note: str

    @property
    def used(self) -> bool:
        return self.kp == self.kp


def fit_speed_loop(log: hl.HardwareLog) -> SpeedLoop:
    """Least squares of f's change over each stretch of HS in force with a set-point (from
    SPEED_LOOP_SETTLE_S after its k_real change) on the speed error's change and integral."""
    t = log.t
    e = log.setpoint - log.output_velocity
    dt = np.diff(t, prepend=t[0])
    hs = (log.mode_real == MODE_HIGH_SPEED) & (log.setpoint != 0.0) & ~log.stall
    last_change = np.maximum.accumulate(np.where(
        np.concatenate([[True], np.diff(log.mode_real.astype(int)) != 0]), t, -np.inf))
    mask = hs & (t - last_change >= SPEED_LOOP_SETTLE_S)
    idx = np.flatnonzero(mask)
    rows, ys = [], []
    for run in np.split(idx, np.flatnonzero(np.diff(idx) > 1) + 1):
        if len(run) < 20:
            continue
        integral = np.cumsum(e[run] * dt[run])
        rows.append(np.c_[e[run] - e[run[0]], integral - integral[0]])
        ys.append(log.effort[run] - log.effort[run[0]])
    n = int(sum(len(y) for y in ys))
    none = SpeedLoop(math.nan, math.nan, math.nan, n, '')
    if n < SPEED_LOOP_MIN_SAMPLES:
        none.note = (f'none ({n} HS samples with a set-point): f replayed as logged')
        return none
    x, y = np.vstack(rows), np.concatenate(ys)
    (kp, ki), *_ = np.linalg.lstsq(x, y, rcond=None)
    spread = float(np.sum((y - y.mean()) ** 2))
    r2 = 1.0 - float(np.sum((y - x @ np.array([kp, ki])) ** 2)) / spread if spread > 0 else 0.0
    if not (r2 >= SPEED_LOOP_MIN_R2 and kp > 0.0 and ki >= 0.0):
        none.r2 = r2
        none.note = (f'none (a PI of the speed error explains f to R2 {r2:.3f}, kp {kp:.3g}, '
                     f'ki {ki:.3g}: not a speed loop): f replayed as logged')
        return none
    return SpeedLoop(float(kp), float(ki), r2, n,
                     f'fitted ({n} HS samples, R2 {r2:.4f}): closed on the sim in HS and '
                     'while synchronising')


# ---- the drives' top speeds ------------------------------------------------------------------
PLATEAU_WINDOW_S = 0.06      # [s] a plateau window: the command saturated throughout
PLATEAU_FLAT = 400.0         # [rad/s^2] |slope| below this is flat (free acceleration: ~6000)
PLATEAU_MIN_SPEED = 100.0    # [rad/s] slower is a motor held by a contact, not by its drive
PLATEAU_MIN_WINDOWS = 2      # flat windows needed before the run's plateau is believed
PLATEAU_SATURATED = 0.95     # [-] of plant.m*_current_limit: a command this high is saturated
NO_LINE_SPEED = 1e5          # [rad/s] the no-load speed of "no line" (the schema's largest)
LOAD_WINDOWS = 12            # at most this many of the run's windows judge line against load
LOAD_MARGIN = 0.9            # the load is taken when it fits them this much better, else the line


@dataclasses.dataclass
class DriveFit:
    """The top speed each drive reached in this run under a saturated current command."""
    m1_plateau: float        # [rad/s] median speed of the flat windows (nan: none seen)
    m2_plateau: float
    overrides: dict          # plant.* for this run's replay (the no-load speeds that hold it)
    notes: dict              # 'm1' / 'm2' -> how it was obtained


def _plateau(t, w, saturated, window: float) -> tuple[float, int]:
    """(median speed, windows) of the consecutive `window`-long stretches where `saturated`
    holds throughout and |w| is flat (PLATEAU_FLAT) above PLATEAU_MIN_SPEED."""
    n = len(t)
    speeds = []
    i = 0
    while i < n:
        j = int(np.searchsorted(t, t[i] + window))
        if j < n and j - i > 10 and saturated[i:j].all():
            aw = np.abs(w[i:j])
            slope = np.polyfit(t[i:j] - t[i], aw, 1)[0]
            if abs(slope) < PLATEAU_FLAT and aw.mean() > PLATEAU_MIN_SPEED:
                speeds.append(float(aw.mean()))
            i = j
        else:
            i += 1
    return (float(np.median(speeds)) if speeds else math.nan), len(speeds)


def fit_drive_speeds(log: hl.HardwareLog, pp) -> DriveFit:
    """The motors' top speeds in this run, and the torque-speed lines that hold them there.

    A current-controlled drive out of voltage cannot push its commanded current: the motor
    stops accelerating where the current it still gets only balances its friction. The
    prototype's motors stopped at different speeds in different runs (M1 at ~230 rad/s in the
    stiff, compliant and balloon runs, ~470 in manual_no1; M2 at ~640 in all), or a
    speed-proportional load held them there (below); like the law's gains, taken from the run
    itself: windows of PLATEAU_WINDOW_S where the motor's current command is saturated
    (PLATEAU_SATURATED of plant.m*_current_limit at least, driving, M1 with its brake open),
    the loop did not stall, and the speed is flat. M1's speed comes from the logged output
    position (the driver's own complete sum) and M2's drive velocity, w1 = R1 (w_o - w2 / R2),
    not from M1's readings, which glitch at speed. Two overrides hold the motor at the
    plateau: the line stall (1 - w / w_nl) that leaves exactly the profile's friction (Coulomb
    + viscous) there, or no line (w_nl = NO_LINE_SPEED) and the viscous friction that takes the
    full current there; _line_or_load picks one from the run's own motion. A run with no
    plateau, or one that friction alone explains, keeps the profile's line."""
    t = log.t
    n = len(t)
    w1 = m1_velocity_from_angles(log, pp.r1, pp.r2)
    w2 = log.m2_velocity
    inside = np.zeros(n, bool)               # where the centred difference exists
    inside[VEL_HALF:n - VEL_HALF] = True
    ok = ~(log.stall | log.m2_spike) & inside
    over, notes, plateaus = {}, {}, {}
    records = None
    for m, cmd, w, extra in (
            ('m1', log.m1_current_command, w1, log.mode_real != MODE_HIGH_FORCE),
            ('m2', log.m2_current_command, w2, np.ones(n, bool))):
        limit = getattr(pp, f'{m}_current_limit')
        if not limit > 0.0:
            plateaus[m] = math.nan
            notes[m] = f'profile (no plant.{m}_current_limit)'
            continue
        sat = ok & extra & (np.abs(cmd) >= PLATEAU_SATURATED * limit) & \
            (np.sign(cmd) == np.sign(w))
        wp, k = _plateau(t, w, sat, PLATEAU_WINDOW_S)
        plateaus[m] = wp
        if k < PLATEAU_MIN_WINDOWS:
            notes[m] = f'profile (no plateau under a saturated command: {k} flat window(s))'
            continue
        stall = getattr(pp, f'{m}_stall_torque')
        kt = getattr(pp, f'{m}_torque_constant')
        if kt > 0.0:
            stall = min(stall, kt * limit)
        friction = getattr(pp, f'{m}_coulomb_friction') + getattr(pp, f'b{m[1]}') * wp
        if not (stall > 0.0 and friction < stall):
            notes[m] = (f'profile (plateau {wp:.0f} rad/s, which the profile\'s friction '
                        f'{friction:.3g} N*m alone explains)')
            continue
        w_nl = wp / (1.0 - friction / stall)
        line = {f'{m}_no_load_speed': float(w_nl), f'{m}_stall_torque': float(stall)}
        if getattr(pp, f'{m}_supply_voltage') > 0.0:
            line[f'{m}_supply_voltage'] = 0.0     # the line from stall / no-load instead
        # the same plateau held by a viscous load at the full current (no line)
        b_load = (stall * (1.0 - wp / NO_LINE_SPEED) - getattr(pp, f'{m}_coulomb_friction')) / wp
        load = dict(line, **{f'{m}_no_load_speed': NO_LINE_SPEED, f'b{m[1]}': float(b_load)})
        head = f'plateau {wp:.0f} rad/s in {k} windows of {PLATEAU_WINDOW_S * 1e3:.0f} ms'
        if records is None:
            records = _record(log, pp)
        verdict, why = _line_or_load(records, pp, m, w, cmd, limit, wp, line, load,
                                     extra)
        if verdict == 'load':
            over.update(load)
            notes[m] = f'{head} -> a load: viscous {b_load:.3g} N*m*s/rad, no line ({why})'
        else:
            over.update(line)
            notes[m] = f'{head} -> no-load speed {w_nl:.0f} rad/s ({why})'
    return DriveFit(plateaus['m1'], plateaus['m2'], over, notes)


def m1_velocity_from_angles(log: hl.HardwareLog, r1: float, r2: float) -> np.ndarray:
    """[rad/s] M1's velocity from the logged output angle (the driver's own complete sum of
    the counts, centred over VEL_HALF samples each side) and M2's drive velocity,
    w1 = R1 (w_o - w2 / R2): M1's own readings glitch at speed in some runs. NaN within
    VEL_HALF of either end."""
    t = log.t
    n = len(t)
    h = VEL_HALF
    wo = np.full(n, np.nan)
    if n > 2 * h:
        wo[h:-h] = (log.output_position[2 * h:] - log.output_position[:-2 * h]) / \
            (t[2 * h:] - t[:-2 * h])
    return r1 * (wo - log.m2_velocity / r2)


def _record(log: hl.HardwareLog, pp):
    """The run as identify's Record: the commanded currents as the torques (kt i)."""
    from .identify import Record
    locked = log.mode_real == MODE_HIGH_FORCE
    kt1, kt2 = _kt(pp)
    return Record(log.source, log.t, log.m1_position, log.m2_position, log.m1_velocity,
                  log.m2_velocity, locked, kt1 * log.m1_current_command,
                  kt2 * log.m2_current_command, locked.copy(), np.ones(len(log), bool))


def _line_or_load(rec, pp, m: str, w, cmd, limit: float, wp: float, line: dict, load: dict,
                  free) -> tuple[str, str]:
    """Which of the two explanations of a plateau (a drive out of voltage: a line; or a
    viscous load at the full current) fits the run's own free motion at speed better.

    Under a saturated command both give the same motion (an acceleration falling linearly to 0
    at the plateau), so only windows where the motor runs fast (above half its plateau) on a
    command below saturation tell them apart: on a line the motor holds its speed until the
    command falls below the line, under a load it slows at once. Those windows of identify's
    (0.2 s, one brake state, no stall; M1 with its brake open) are replayed open loop through
    the plant on both (identify's output error, initial velocities projected out, on this
    motor's angle), and the load is taken when its median window error is below LOAD_MARGIN
    of the line's; with no such window, or no clear winner, the line."""
    from . import identify
    fast = np.abs(w) > 0.5 * wp
    telling = fast & (np.abs(cmd) < PLATEAU_SATURATED * limit) & free
    wins = [x for x in identify.windows(rec)
            if (m == 'm2' or not x.locked) and telling[x.i0:x.i1].any()]
    if not wins:
        return 'line', 'no window at speed on an unsaturated command to tell a load from it'
    wins = identify.evenly(wins, LOAD_WINDOWS)
    err = {}
    for name, o in (('line', line), ('load', load)):
        try:
            q = pp.replace(**o)
        except ParameterError:
            err[name] = math.inf
            continue
        per = []
        for x in wins:
            r = identify.window_residual(q, x)      # [M1's counts, M2's counts]
            r = r[:len(r) // 2] if m == 'm1' else r[len(r) // 2:]
            per.append(float(np.sqrt(np.mean(r * r))))
        err[name] = float(np.median(per))
    verdict = 'load' if err['load'] < LOAD_MARGIN * err['line'] else 'line'
    return verdict, (f'{len(wins)} windows at speed: median error {err["line"]:.0f} counts on '
                     f'the line, {err["load"]:.0f} under the load')


# ---- environment inference --------------------------------------------------------------------
@dataclasses.dataclass
class Impact:
    index: int             # sample where the collapse starts
    t: float               # [s] time of the extreme
    side: float            # +1: the object blocks motion towards larger angles
    speed: float           # [rad/s] approach speed
    extreme: float         # [rad] furthest output angle at the impact
    rebound: float         # [rad/s] fastest reverse speed after it
    restitution: float
    confirmed: bool
    rest_position: float = math.nan   # [rad] where the push brought the output to rest
    push_torque: float = math.nan     # [N*m] output torque of that push
    kind: str = ''                    # fixed_obstacle | compliant_object ('' if not confirmed)
    position: float = math.nan        # [rad] the surface
    stiffness: float = math.nan       # [N*m/rad] compliant only
    damping: float = math.nan         # [N*m*s/rad]
    why: str = ''                     # not confirmed: why

    def environment(self, position: float | None = None) -> dict:
        """The scenario's environment mapping (surface at `position` if given)."""
        q = self.position if position is None else position
        if self.kind == 'compliant_object':
            return {'type': 'compliant_object', 'position': q, 'stiffness': self.stiffness,
                    'damping': self.damping}
        return {'type': 'fixed_obstacle', 'position': q, 'restitution': self.restitution}

    def describe(self) -> str:
        head = (f't={self.t:.3f} s: approach {self.speed:.2f} rad/s towards '
                f'{"+" if self.side > 0 else "-"}, extreme {self.extreme:.4f} rad, rebound '
                f'{self.rebound:.2f} rad/s')
        if not self.confirmed:
            return f'{head}: rejected ({self.why})'
        rest = (f'rest {self.rest_position:.4f} rad under {self.push_torque:.2f} N*m')
        if self.kind == 'compliant_object':
            return (f'{head}, {rest}: compliant object at {self.position:.4f} rad, stiffness '
                    f'{self.stiffness:.4g} N*m/rad, damping {self.damping:.4g} N*m*s/rad '
                    f'(restitution {self.restitution:.2f})')
        return (f'{head}, {rest}: stiff obstacle at {self.position:.4f} rad, restitution '
                f'{self.restitution:.2f}')


def centred_velocity(t: np.ndarray, q: np.ndarray, half: int = VEL_HALF) -> np.ndarray:
    """[rad/s] (q[i+half] - q[i-half]) / (t[i+half] - t[i-half]), one-sided at the ends."""
    n = len(t)
    i = np.arange(n)
    lo, hi = np.clip(i - half, 0, n - 1), np.clip(i + half, 0, n - 1)
    return (q[hi] - q[lo]) / (t[hi] - t[lo])


def _start_speed(t, q, m: int, hi: int) -> float:
    """[rad/s] d/dt at t[m] of the least-squares parabola through the samples (m, hi) (0 with
    fewer than 3)."""
    if hi - (m + 1) < 3:
        return 0.0
    tt = t[m + 1:hi] - t[m]
    return float(np.polyfit(tt, q[m + 1:hi], 2)[1])


def _damping_ratio(e: float) -> float:
    """zeta of the spring-damper impact whose rebound velocity ratio is e (1 when e = 0)."""
    if e <= 0.0:
        return 1.0
    le = math.log(e)
    return -le / math.sqrt(math.pi ** 2 + le * le)


def _kt(pp):
    kt1 = pp.m1_torque_constant if pp.m1_torque_constant > 0.0 else KT1_NOMINAL
    kt2 = pp.m2_torque_constant if pp.m2_torque_constant > 0.0 else KT2_NOMINAL
    return kt1, kt2


def find_impacts(log: hl.HardwareLog, pp) -> list[Impact]:
    """Every impact candidate of rule 1, confirmed or not (module doc)."""
    t, a, f = log.t, log.output_position, log.effort
    w = centred_velocity(t, a)
    hs = log.mode_real == MODE_HIGH_SPEED
    kt1, kt2 = _kt(pp)
    m_hs = DsdmModel(pp).output_inertia_hs()
    n = len(t)
    out = []
    i = 0
    while i < n:
        if not (hs[i] and abs(w[i]) >= V_IMPACT and f[i] * w[i] > 0.0):
            i += 1
            continue
        s = 1.0 if w[i] > 0.0 else -1.0
        j_end = int(np.searchsorted(t, t[i] + COLLAPSE_S, side='right'))
        sw = s * w[i:j_end]
        drop = np.flatnonzero(sw <= COLLAPSE_RATIO * sw[0])
        if not drop.size:
            i += 1
            continue
        j = i + int(drop[0])
        if s * f[j] < EFFORT_KEEP * s * f[i]:
            i = j + 1                           # the effort fell: the commander slowed it
            continue
        k1 = int(np.searchsorted(t, t[j] + REBOUND_S, side='right'))
        back = np.flatnonzero(s * w[i:k1] <= 0.0)     # the first rebound ends the advance
        k1 = i + int(back[0]) + 1 if back.size else k1
        m = i + int(np.argmax(s * a[i:k1]))
        k2 = int(np.searchsorted(t, t[m] + REBOUND_S, side='right'))
        if np.max(s * a[m:k2]) > s * a[m] + PASS_TOL or k2 >= n:
            i = j + 1                           # the output went on: a dip, not an impact
            continue
        k0 = int(np.searchsorted(t, t[j] - COLLAPSE_S))
        speed = float(np.max(s * w[k0:j + 1]))
        # rebound: the fastest reverse w_o after the extreme (a gradual bounce), or the speed
        # at the extreme of a parabola through the angles of the FIT_S after it (a sudden one,
        # which the centred difference smooths)
        k4 = int(np.searchsorted(t, t[m] + FIT_S, side='right'))
        rebound = max(0.0, float(-np.min(s * w[m:k2])), -s * _start_speed(t, a, m, k4))
        e = min(max(rebound / speed, 0.0), E_MAX)
        imp = Impact(i, float(t[m]), s, speed, float(a[m]), rebound, e, False)
        # rule 2: at rest, still pushed, within BLOCK_S
        k3 = int(np.searchsorted(t, t[j] + BLOCK_S, side='right'))
        run0 = -1
        rest = -1
        for r in range(j, k3):
            ok = abs(w[r]) < REST_SPEED and s * f[r] > 0.0 and s * (a[r] - a[m]) >= -REST_BACK
            if not ok:
                run0 = -1
                continue
            if run0 < 0:
                run0 = r
            if t[r] - t[run0] >= REST_S:
                rest = r
                break
        if rest < 0:
            imp.why = (f'the output did not come to rest against it within {BLOCK_S:g} s '
                       'while pushed')
        else:
            imp.confirmed = True
            q_rest = float(a[rest])
            if log.mode_real[rest] == MODE_HIGH_FORCE:
                tau = pp.r2 * kt2 * log.m2_current_command[rest]
            else:
                tau = pp.r1 * kt1 * log.m1_current_command[rest]
            push = max(0.0, s * float(tau))
            d = s * (q_rest - imp.extreme)
            imp.rest_position, imp.push_torque = q_rest, push
            if d <= STIFF_DEFLECTION or push <= 0.0:
                imp.kind = 'fixed_obstacle'
                imp.position = s * max(s * imp.extreme, s * q_rest)
            else:
                # the damping ratio that rebounds with e; the impact's penetration
                # q_x - q_c = g v sqrt(m/k), g = exp(-zeta phi / sqrt(1 - zeta^2)),
                # phi = atan(sqrt(1 - zeta^2) / zeta) (the damped spring's first maximum;
                # g = 1 undamped, 1/e critically damped); with F = k (q_rest - q_c),
                # x = sqrt(k) solves d x^2 + g v sqrt(m) x - F = 0
                zeta = _damping_ratio(e)
                if zeta < 1.0:
                    r = math.sqrt(1.0 - zeta * zeta)
                    g = math.exp(-zeta * math.atan2(r, zeta) / r)
                else:
                    g = math.exp(-1.0)
                b = g * speed * math.sqrt(m_hs)
                x = (-b + math.sqrt(b * b + 4.0 * d * push)) / (2.0 * d)
                k = x * x
                imp.kind = 'compliant_object'
                imp.stiffness = k
                imp.position = imp.extreme - s * b / x
                imp.damping = 2.0 * zeta * math.sqrt(k * m_hs)
        out.append(imp)
        i = max(j, k1) + 1
    return out


# ---- segments ---------------------------------------------------------------------------------
@dataclasses.dataclass
class Segment:
    start: int             # first sample
    end: int               # one past the last sample
    impact: Impact | None  # the object of this piece (None: free motion)
    environment: dict
    note: str


def cut_points(log: hl.HardwareLog, events, lead: float) -> list[int]:
    """Sample indices where pieces start (module doc, "Pieces"); 0 first."""
    t = log.t
    gap = hl.gaps(t)
    cuts = [0]
    for k, e in enumerate(events):
        lo_t = 0.0
        if k:
            p = events[k - 1]
            lo_t = t[p.follow_index if p.follow_index >= 0 else p.index] + SETTLE_S
        want = t[e.index] - lead
        if want < lo_t:
            continue                      # no room: this shift stays in the previous piece
        c = int(np.searchsorted(t, want))
        while c > cuts[-1] and gap[c] > hl.STALL_GAP_S:
            c -= 1                        # never start inside a stall
        if c > cuts[-1] and c < e.index:
            cuts.append(c)
    return cuts


def segments(log: hl.HardwareLog, events, impacts: list[Impact], lead: float | None,
             ) -> list[Segment]:
    cuts = [0] if lead is None else cut_points(log, events, lead)
    bounds = list(zip(cuts, cuts[1:] + [len(log)]))
    confirmed = [m for m in impacts if m.confirmed]
    out = []
    for a, b in bounds:
        t0, t1 = log.t[a], log.t[b - 1]
        inside = [m for m in confirmed if t0 <= m.t <= t1]
        before = [m for m in confirmed if m.t < t0]
        after = [m for m in confirmed if m.t > t1]
        imp = inside[0] if inside else (before[-1] if before else (after[0] if after else None))
        if imp is None:
            out.append(Segment(a, b, None, {'type': 'free'}, 'free motion (no confirmed impact)'))
            continue
        which = 'its impact' if inside else ('the last impact before' if before
                                             else 'the first impact after')
        q0 = log.output_position[a]
        beyond = imp.side * (q0 - imp.position)
        if beyond > SURFACE_TOL:
            out.append(Segment(a, b, None, {'type': 'free'},
                               f'free motion (starts {beyond:.3f} rad beyond the surface of '
                               f'{which}, at t={imp.t:.3f} s)'))
            continue
        pos = imp.position
        note = f'{which} (t={imp.t:.3f} s)'
        if beyond >= 0.0:
            pos = q0 + imp.side * 1e-9
            note += f', surface moved {beyond:.4f} rad to the start (touching)'
        out.append(Segment(a, b, imp, imp.environment(pos), note))
    return out


# ---- the closed loop --------------------------------------------------------------------------
@dataclasses.dataclass
class SimTrace:
    t: np.ndarray          # [s] log time of each cycle
    w1: np.ndarray         # true velocities [rad/s]
    w2: np.ndarray
    wo: np.ndarray
    v1: np.ndarray         # [rad/s] the encoder counts' velocity (difference over the period,
    v2: np.ndarray         #   the true velocity on the first cycle), as the prototype's drive
    vo: np.ndarray         #   estimated it before its filter; vo = v1/R1 + v2/R2
    qo: np.ndarray         # [rad] output angle from the counts, q1/R1 + q2/R2 (offset: the
    #                        sim's own zero; validate_plot aligns it with the log's)
    brake_requested: np.ndarray
    brake_engaged: np.ndarray
    faults: int
    fault_text: str
    clamped: int           # commands the driver clamped


def initial_state(log: hl.HardwareLog, i: int, pp) -> dict:
    """Scenario `initial` at sample i from the counts (module doc, "Pieces")."""
    t = log.t
    n = len(t)
    lo, hi = i - VEL_HALF, i + VEL_HALF
    if lo < 0 or hi >= n:
        # no centred difference at the ends: the drive's own (filtered) velocities
        w1, wo = log.m1_velocity[i], log.output_velocity[i]
    else:
        # each motor from its own counts, the output from the kinematics (w2 from w_o - w1/R1
        # would multiply the error of either by R2)
        dt = t[hi] - t[lo]
        w1 = (log.m1_position[hi] - log.m1_position[lo]) / dt
        w2 = (log.m2_position[hi] - log.m2_position[lo]) / dt
        wo = w1 / pp.r1 + w2 / pp.r2
    locked = bool(log.mode_real[i] == MODE_HIGH_FORCE)
    return {'output_position': float(log.output_position[i]), 'output_velocity': float(wo),
            'm1_velocity': 0.0 if locked else float(w1),
            'm1_position': float(log.m1_position[i]), 'brake_engaged': locked}


def effort_torques(f, pp):
    """(M1 torque in HS, M2 torque in HF) [N*m] the effort f (a value or an array) stands for
    (module doc)."""
    kt1, kt2 = _kt(pp)
    return kt1 * hl.G1_MA_PER_F * f / 1000.0, kt2 * hl.G2_MA_PER_F * f / 1000.0


def command_torques(log: hl.HardwareLog, pp) -> tuple[np.ndarray, np.ndarray]:
    """effort_torques of every logged f."""
    return effort_torques(log.effort, pp)


def simulate(log: hl.HardwareLog, seg: Segment, controller: str, pp, dp, sp, rate: float,
             drv: dict, speed_loop: SpeedLoop | None = None,
             filter_rc: float = 0.0, setpoint: HsSetpoint | None = None) -> SimTrace:
    t_log = log.t
    n = len(t_log)
    start, end = seg.start, seg.end
    t0 = t_log[start]
    t_stop = t_log[end] if end < n else t_log[-1] + 1.0 / rate
    # a row's command takes effect half a median sample period after it (module doc)
    eff = t_log + 0.5 * float(np.median(np.diff(t_log)))
    tau_hs, tau_hf = command_torques(log, pp)
    mode = log.mode_command
    sync_scale = pp.r1 / pp.r2
    proto = controller == SHIFT_LAW_PROTOTYPE
    # the HS law's set-point as the command's expected impulse (w1_d = prep_gain p_o)
    impulses = (setpoint.w1_desired / DsdmModel(pp).prep_gain
                if proto and setpoint is not None and setpoint.used else None)
    k0 = max(start - 1, 0)
    state = {'locked': bool(log.mode_real[start] == MODE_HIGH_FORCE), 'k': k0}
    # the outer speed loop, closed on the sim from the piece's start until the shift's brake
    # command
    # (module doc, "Speed loop"): f = f0 + kp (e - e0) + ki * integral of e, e = set-point -
    # the sim's output velocity through the drives' filter
    outer = (speed_loop is not None and speed_loop.used and not state['locked'] and
             log.setpoint[k0] != 0.0)
    if outer:
        loop_e0 = float(log.setpoint[k0] - log.output_velocity[k0])
        loop = {'da': float(log.output_velocity[k0]), 'integral': 0.0}
        loop_alpha = (1.0 / rate) / (filter_rc + 1.0 / rate) if filter_rc > 0.0 else 1.0

    def schedule(t_sim):
        # the row in force at log time tl: the last one whose command took effect by then
        tl = t0 + t_sim + 1e-9
        k = state['k']
        while k + 1 < n and eff[k + 1] <= tl:
            k += 1
        state['k'] = k
        m = int(mode[k])
        if outer and state['outer']:
            f = float(log.effort[k0] + speed_loop.kp * (log.setpoint[k] - loop['da'] - loop_e0)
                      + speed_loop.ki * loop['integral'])
            t_hs, t_hf = effort_torques(f, pp)
        else:
            t_hs, t_hf = float(tau_hs[k]), float(tau_hf[k])
        if m == MODE_HIGH_SPEED:
            return t_hs, m, math.nan if impulses is None else float(impulses[k])
        if proto and not state['locked']:
            return t_hs * sync_scale, m, math.nan
        return t_hf, m, math.nan
    state['outer'] = outer

    ts, w1, w2, wo, q1, q2, req, eng = [], [], [], [], [], [], [], []
    faults = [0, '']

    w1f0 = float(log.m1_velocity[start])

    def on_cycle(t_sim, c, o, core):
        p = core.plant
        if proto:
            if not ts:
                # the law's filter state is measured too: the logged w1 is its output
                c.law.w1f = w1f0
            state['locked'] = bool(c.law.brake)
        if state['outer']:
            if o.brake_requested and mode[state['k']] == MODE_HIGH_FORCE:
                state['outer'] = False          # shifted: the logged f from here on
            else:
                loop['da'] += loop_alpha * (p.w_o - loop['da'])
                loop['integral'] += (log.setpoint[state['k']] - loop['da']) / rate
        ts.append(t0 + t_sim)
        w1.append(p.w1)
        w2.append(p.w2)
        wo.append(p.w_o)
        a1, _, a2, _, _ = core.sample()
        q1.append(a1)
        q2.append(a2)
        req.append(o.brake_requested)
        eng.append(p.brake_engaged)
        if o.phase == PHASE_FAULT and not faults[0]:
            faults[0] = 1
            faults[1] = f'{o.fault} at t={t0 + t_sim:.3f} s'
    sc = Scenario(name=f'{log.source}[{start}:{end}]', description='validate piece',
                  initial=initial_state(log, start, pp), environment=dict(seg.environment))
    r = closed_loop.run(sc, t_stop - t0, schedule, pp=pp, dp=dp, sp=sp,
                        sim=dict(rate=rate, **({'velocity_filter_tau': 0.0} if proto else {}),
                                 fault=''),
                        drv=dict(drv, control_rate=rate, auto_downshift_on_contact=False),
                        on_cycle=on_cycle, rows=False)
    w1, w2 = np.array(w1), np.array(w2)
    v1 = np.concatenate([w1[:1], np.diff(q1) * rate])
    v2 = np.concatenate([w2[:1], np.diff(q2) * rate])
    return SimTrace(np.array(ts), w1, w2, np.array(wo), v1, v2, v1 / pp.r1 + v2 / pp.r2,
                    np.array(q1) / pp.r1 + np.array(q2) / pp.r2, np.array(req, bool),
                    np.array(eng, bool), r.ctrl.counters.faults, faults[1],
                    r.ctrl.counters.clamped_commands)


# ---- comparison -------------------------------------------------------------------------------
def _first(mask: np.ndarray, lo: int, hi: int) -> int:
    idx = np.flatnonzero(mask[lo:hi])
    return lo + int(idx[0]) if idx.size else -1


def sample_rate(log: hl.HardwareLog) -> float:
    """[Hz] samples per second of the run, its loop stalls left out: the rate of the law's
    per-sample integral. Not 1 / the median gap: the prototype's gaps are bimodal (~1.6 and
    ~2.6 ms at a mean of 2.000 ms in all twelve logs, a 500 Hz loop), and 1 / median (~570 Hz)
    would sum 14 % more samples per second than the hardware did."""
    gaps = np.diff(log.t)
    steady = gaps[gaps <= hl.STALL_GAP_S]
    # a run slower than a stall's gap throughout (not the prototype's): its median rate
    return 1.0 / float(np.mean(steady) if steady.size else np.median(gaps))


def stall_excess_ms(log: hl.HardwareLog, e) -> float:
    """[ms] the stalls' excess over the median gap inside (command, k_real follows]: the gaps
    over hl.STALL_GAP_S, less one median gap each."""
    if e.follow_index < 0:
        return math.nan
    gap = hl.gaps(log.t)
    med = float(np.median(np.diff(log.t)))
    inside = gap[e.index + 1:e.follow_index + 1]
    return float(np.sum(inside[inside > hl.STALL_GAP_S] - med)) * 1e3


def _num(v, nd=2):
    return None if v is None or not math.isfinite(v) else round(float(v), nd)


def filtered(log, segs, traces, rc: float, rate: float) -> tuple[list[dict], dict]:
    """The sim's counts' velocities through the logged filter (module doc, "Comparison of
    velocities"): per piece {'w1', 'w2', 'wo'} at the sim's cycles, and the same at the log's
    samples (NaN outside the pieces)."""
    n = len(log)
    t = log.t
    filt = []
    sim_at_log = {k: np.full(n, np.nan) for k in ('w1', 'w2', 'wo')}
    logged = _logged(log)
    for seg, tr in zip(segs, traces):
        dt = np.full(len(tr.t), 1.0 / rate)
        f = {}
        for k, v in (('w1', tr.v1), ('w2', tr.v2), ('wo', tr.vo)):
            f[k] = first_order_filter(dt, v, rc, logged[k][seg.start])
            sl = slice(seg.start, seg.end)
            sim_at_log[k][sl] = np.interp(t[sl], tr.t, f[k])
        filt.append(f)
    return filt, sim_at_log


def _logged(log) -> dict:
    return {'w1': log.m1_velocity, 'w2': log.m2_velocity, 'wo': log.output_velocity}


def compare(log, events, segs, traces, filt: list[dict], sim_at_log: dict,
            rate: float) -> tuple[list[dict], dict]:
    """(one dict per shift, {rms}) (module doc); filt, sim_at_log: filtered()'s."""
    t = log.t
    logged = _logged(log)
    good = ~log.glitch
    rms = {}
    for k, name in (('w1', 'w1'), ('w2', 'w2'), ('wo', 'output_velocity')):
        m = good & np.isfinite(sim_at_log[k])
        rms[name] = float(np.sqrt(np.mean((sim_at_log[k][m] - logged[k][m]) ** 2))) \
            if m.any() else math.nan
    rms['samples'] = int((good & np.isfinite(sim_at_log['w1'])).sum())
    shifts = []
    for k, e in enumerate(events):
        si = next(q for q, s in enumerate(segs) if s.start <= e.index < s.end)
        tr, f = traces[si], filt[si]
        t_cmd = t[e.index]
        t_next = t[events[k + 1].index] if k + 1 < len(events) else math.inf
        # the first cycle at the command (a quarter period of slack: the log's times carry the
        # round-off of its epoch stamps)
        lo = int(np.searchsorted(tr.t, t_cmd - 0.25 / rate))
        hi = int(np.searchsorted(tr.t, t_next - 0.25 / rate))
        down = e.direction == 'down'
        b = _first(tr.brake_requested if down else ~tr.brake_requested, lo, hi)
        mech = _first(tr.brake_engaged if down else ~tr.brake_engaged, lo, hi)
        sim_ms = (tr.t[b] - t_cmd) * 1e3 if b >= 0 else math.nan
        mech_ms = (tr.t[mech] - t_cmd) * 1e3 if mech >= 0 else math.nan
        reasons = []
        if not math.isfinite(e.brake_delay_ms):
            reasons.append('k_real never followed')
        if e.stall:
            reasons.append(f'loop stall {e.longest_gap_ms:.0f} ms inside command -> k_real '
                           '(the hardware time includes it)')
        if e.m1_zero:
            reasons.append(f'missed M1 reading x{e.m1_zero}')
        if e.spikes:
            reasons.append(f'raw velocity spike x{e.spikes}')
        notes = []
        if e.k_real_reversals:
            notes.append(f'hardware reopened the brake x{e.k_real_reversals}')
        if tr.faults:
            notes.append(f'sim controller fault: {tr.fault_text}')
        if b < 0:
            notes.append('sim never ' + ('requested the brake' if down else
                                         'released the brake') + ' before the next command')
        stall = stall_excess_ms(log, e)
        shifts.append({
            'index': e.index,
            't_command': round(float(t_cmd), 4),
            'direction': e.direction,
            'hardware_ms': _num(e.brake_delay_ms),
            'hardware_ms_stall_corrected': _num(e.brake_delay_ms - stall)
            if math.isfinite(stall) else None,
            'sim_ms': _num(sim_ms),
            'sim_locked_ms': _num(mech_ms) if down else None,
            'sim_released_ms': None if down else _num(mech_ms),
            'error_ms': _num(sim_ms - e.brake_delay_ms),
            'w1_at_command_hw': _num(e.m1_speed_at_command),
            'w1_at_command_sim': _num(abs(f['w1'][lo])) if lo < len(tr.t) else None,
            'w1_at_brake_hw': _num(e.m1_speed_at_follow),
            'w1_at_brake_sim': _num(abs(f['w1'][b])) if b >= 0 else None,
            'w1_at_brake_sim_true': _num(abs(tr.w1[b])) if b >= 0 else None,
            'excluded': bool(reasons),
            'reason': '; '.join(reasons) or None,
            'notes': '; '.join(notes) or None,
            'segment': si,
        })
    return shifts, rms


# ---- the whole validation ---------------------------------------------------------------------
def plant_key(key: str) -> str:
    """'plant.NAME' of a plant key given with or without its section."""
    return key if key.startswith('plant.') else f'plant.{key}'


def scaled_plant(pp, scale: dict | None):
    """pp with each plant.KEY of `scale` (KEY -> factor, with or without the 'plant.' prefix)
    multiplied by its factor, validated; ValidateError for an unknown or non-numeric key, a
    factor that is not finite and > 0, or a result the schema refuses."""
    if not scale:
        return pp
    changes = {}
    for key, factor in scale.items():
        name = plant_key(key)[len('plant.'):]
        value = getattr(pp, name, None)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValidateError(f'plant.{name}: no numeric plant parameter of that name')
        if not (isinstance(factor, (int, float)) and math.isfinite(factor) and factor > 0.0):
            raise ValidateError(f'plant.{name}: the factor must be finite and > 0, got {factor!r}')
        changes[name] = float(value) * float(factor)
    try:
        return pp.replace(**changes)
    except ParameterError as e:
        raise ValidateError(f'the scaled plant: {e}') from None


def run_validation(path: str, params: str, controller: str, lead: float | None = LEAD_S,
                   namespace: str = '', say=lambda s: None, plot_dir: str | None = None,
                   plant_scale: dict | None = None) -> dict:
    """Everything validate prints and writes, as one JSON-able dict; ValidateError. With
    plot_dir, one figure per shift there too (validate_plot; their paths in 'plots'). With
    plant_scale (plant key -> factor), the profile's plant with those keys scaled
    (scaled_plant; the sensitivity check's variants)."""
    pp, dp, sp = load_params(params)
    pp = scaled_plant(pp, plant_scale)
    log = load_run(path, pp, namespace)
    events = hl.shift_events(log)
    med_gap = float(np.median(np.diff(log.t)))
    law = fit_law(log)
    speed_loop = fit_speed_loop(log)
    proto = controller == SHIFT_LAW_PROTOTYPE
    setpoint = fit_hs_setpoint(log, law) if proto else HsSetpoint(None, 'not used (dsdm)')
    if setpoint.used:
        # the law's HS gains go with the set-point (fit_hs_setpoint)
        for nm in ('kp_hs', 'ki_hs'):
            law.notes[nm] = (f'with the set-point below (w1_d = 0 gave {getattr(law, nm):.3g}, '
                             f'{law.notes[nm]})')
        law.kp_hs, law.ki_hs = setpoint.kp_hs, 0.0
    rate = float(round(sample_rate(log))) if proto else float(sp.rate)
    drv = dict(shift_law=controller)
    if proto:
        drv.update(law.driver_overrides())
        kt1, kt2 = pp.m1_torque_constant, pp.m2_torque_constant
        if not (kt1 > 0.0 and kt2 > 0.0):
            raise ValidateError(f'{params}: plant.m1_torque_constant and '
                                'plant.m2_torque_constant must be > 0 for --controller '
                                f'prototype (its law commands currents), got {kt1!r}, {kt2!r}')
    try:
        dp.replace(**drv, control_rate=rate, auto_downshift_on_contact=False)
        sp.replace(rate=rate)
    except ParameterError as e:
        raise ValidateError(str(e)) from None
    kt = _kt(pp)
    say(f'{log.source}: {len(log)} samples, {log.t[-1]:.2f} s, median gap {med_gap * 1e3:.2f} ms; '
        f'{len(events)} shifts; controller {controller} at {rate:g} Hz on {params}')
    if kt != (pp.m1_torque_constant, pp.m2_torque_constant):
        say(f'  f -> torque with the nominal kt {kt[0]} / {kt[1]} N*m/A (the profile has none)')
    if proto:
        say('  law (from this run): ' + ', '.join(
            f'{nm} {getattr(law, nm):.4g} [{law.notes[nm]}]'
            for nm in ('kp', 'ki', 'kp_hs', 'ki_hs', 'filter_rc')))
        say(f'  HS set-point (from this run): {setpoint.note}')
    else:
        say(f'  law: the profile\'s driver.* (dsdm); logged velocity filter for the comparison: '
            f'filter_rc {law.filter_rc:.4g} s [{law.notes["filter_rc"]}]')
    say('  outer speed loop (from this run): ' + (
        f'kp {speed_loop.kp:.4g}, ki {speed_loop.ki:.4g} [{speed_loop.note}]'
        if speed_loop.used else speed_loop.note))
    drives = fit_drive_speeds(log, pp)
    say('  drives (from this run): ' + '; '.join(f'{m.upper()} {drives.notes[m]}'
                                                for m in ('m1', 'm2')))
    if drives.overrides:
        try:
            pp = pp.replace(**drives.overrides)
        except ParameterError as e:
            raise ValidateError(f'the drives fitted from this run: {e}') from None
    impacts = find_impacts(log, pp)
    say(f'  environment: {sum(m.confirmed for m in impacts)} confirmed impact(s) of '
        f'{len(impacts)} candidate(s)' + ('; free motion' if not any(m.confirmed
                                                                      for m in impacts) else ''))
    for m in impacts:
        say('    impact ' + m.describe())
    segs = segments(log, events, impacts, lead)
    say(f'  replay: {len(segs)} piece(s)' + (f' (cut {lead:g} s before each shift)'
                                             if lead is not None else ' (whole run)'))
    traces = []
    for q, s in enumerate(segs):
        tr = simulate(log, s, controller, pp, dp, sp, rate, drv, speed_loop, law.filter_rc,
                      setpoint)
        traces.append(tr)
        extra = f'; {tr.clamped} commands clamped' if tr.clamped else ''
        extra += f'; controller fault: {tr.fault_text}' if tr.faults else ''
        say(f'    piece {q}: t {log.t[s.start]:.3f}-{log.t[s.end - 1]:.3f} s, {s.note}{extra}')
    filt, sim_at_log = filtered(log, segs, traces, law.filter_rc, rate)
    shifts, rms = compare(log, events, segs, traces, filt, sim_at_log, rate)
    plots = []
    if plot_dir is not None:
        from . import validate_plot
        try:
            plots = validate_plot.plot_shifts(log, events, segs, traces, shifts, filt,
                                              dp.w_eps, (pp.r1, pp.r2), plot_dir,
                                              controller)
        except OSError as e:
            raise ValidateError(f'--plot {plot_dir}: {e.strerror or e}') from None
        say(f'  plots: {len(plots)} figure(s), one per shift, in {os.path.abspath(plot_dir)}')
    inc = [s for s in shifts if not s['excluded'] and s['error_ms'] is not None]
    summary = {'shifts': len(shifts), 'included': len(inc),
               'mean_abs_error_ms': _num(float(np.mean([abs(s['error_ms']) for s in inc])))
               if inc else None}
    for d in ('down', 'up'):
        e = [abs(s['error_ms']) for s in inc if s['direction'] == d]
        summary[f'mean_abs_error_ms_{d}'] = _num(float(np.mean(e))) if e else None
    return {
        'source': log.source, 'input': os.path.abspath(path), 'params': os.path.abspath(params),
        'plant_scale': {plant_key(k): float(f) for k, f in (plant_scale or {}).items()},
        'controller': controller, 'rate_hz': rate, 'samples': len(log),
        'duration_s': round(float(log.t[-1]), 4),
        'law': {nm: getattr(law, nm) for nm in ('kp', 'ki', 'kp_hs', 'ki_hs', 'filter_rc')},
        'law_notes': law.notes, 'law_used': proto,
        'hs_setpoint': {'used': setpoint.used, 'note': setpoint.note},
        'speed_loop': {'kp': _num(speed_loop.kp, 6), 'ki': _num(speed_loop.ki, 6),
                       'r2': _num(speed_loop.r2, 4), 'samples': speed_loop.samples,
                       'used': speed_loop.used, 'note': speed_loop.note},
        'drives': {'m1_plateau': _num(drives.m1_plateau, 1),
                   'm2_plateau': _num(drives.m2_plateau, 1),
                   'overrides': drives.overrides, 'notes': drives.notes},
        'kt_for_commands': list(kt),
        'impacts': [dict(dataclasses.asdict(m), description=m.describe()) for m in impacts],
        'segments': [{'start_s': round(float(log.t[s.start]), 4),
                      'end_s': round(float(log.t[s.end - 1]), 4), 'environment': s.environment,
                      'note': s.note, 'controller_faults': tr.faults,
                      'clamped_commands': tr.clamped} for s, tr in zip(segs, traces)],
        'rms': rms, 'summary': summary, 'shifts': shifts,
        'plots': [os.path.abspath(f) for f in plots],
    }


def format_table(res: dict) -> str:
    def f(v, w=7, nd=1):
        return f'{"-":>{w}}' if v is None else f'{v:{w}.{nd}f}'
    lines = [f'  {"#":>2} {"t_cmd[s]":>9} {"dir":4} {"hw_ms":>7} {"hw_corr":>7} {"sim_ms":>7} '
             f'{"lock_ms":>7} {"|w1|cmd hw/sim":>15} {"|w1|brake hw/sim":>16}  note']
    for k, s in enumerate(res['shifts']):
        mech = s['sim_locked_ms'] if s['direction'] == 'down' else s['sim_released_ms']
        note = ('EXCLUDED: ' + s['reason']) if s['excluded'] else ''
        if s['notes']:
            note = (note + '; ' if note else '') + s['notes']
        lines.append(
            f'  {k:2d} {s["t_command"]:9.3f} {s["direction"]:4} {f(s["hardware_ms"])} '
            f'{f(s["hardware_ms_stall_corrected"])} {f(s["sim_ms"])} {f(mech)} '
            f'{f(s["w1_at_command_hw"], 7)}/{f(s["w1_at_command_sim"], 7)} '
            f'{f(s["w1_at_brake_hw"], 8)}/{f(s["w1_at_brake_sim"], 7)}  {note}')
    lines.append('  (hw: command -> k_real; hardware has no brake sensor: engaged/released n/a; '
                 'lock_ms: sim command -> brake engaged (down) / released (up))')
    r = res['rms']
    lines.append(f'  rms over {r["samples"]} samples: w1 {r["w1"]:.2f}, w2 {r["w2"]:.2f}, '
                 f'output velocity {r["output_velocity"]:.3f} rad/s')
    s = res['summary']
    lines.append(f'  mean |sim - hw| over {s["included"]} included shift(s): '
                 f'{f(s["mean_abs_error_ms"], 1)} ms (down {f(s["mean_abs_error_ms_down"], 1)}, '
                 f'up {f(s["mean_abs_error_ms_up"], 1)})')
    return '\n'.join(lines)


# ---- command line -----------------------------------------------------------------------------
def parse_args(argv):
    p = cli.Parser(prog=PROG, description=(
        'Replay a hardware run\'s commands closed loop on the sim (real shift controller, real '
        'sim core, the contact environment inferred from the run) and compare each shift, '
        'hardware vs sim: command -> brake commanded, command -> brake engaged (sim), |w1|; and '
        'the RMS error of the velocities. See dsdm_sim_node/validate.py for the rules.'))
    p.add_argument('input', metavar='LOG_OR_BAG',
                   help='prototype .npy log, or a bag (folder or .mcap) with dsdm/command, '
                        'dsdm/hw/feedback, dsdm/hw/effort')
    p.add_argument('--params', required=True, metavar='FILE',
                   help='parameter file of the sim plant and the driver (plant.*, driver.*, '
                        'sim.*), e.g. config/dsdm_prototype.yaml with torque constants')
    p.add_argument('--controller', required=True, choices=CONTROLLERS,
                   help='shift law of the replay: "prototype" (the authors\' law, gains and '
                        'filter fitted from this run) or "dsdm" (ours, the profile\'s gains)')
    p.add_argument('--json', metavar='OUT', help='write the results to this JSON file')
    p.add_argument('--plot', metavar='DIR',
                   help='write one figure per shift into DIR (created): output angle, M1 and '
                        'M2 velocities, hardware against sim, around the command')
    g = p.add_mutually_exclusive_group()
    g.add_argument('--lead', type=cli.positive_float, default=LEAD_S, metavar='S',
                   help=f'cut the run S seconds before each shift command and start each piece '
                        f'from the measured state (default {LEAD_S})')
    g.add_argument('--whole', action='store_true', help='replay the run in one piece instead')
    p.add_argument('--namespace', default='', metavar='NS',
                   help='bag input: the topics\' namespace (default none: /dsdm/...)')
    return p.parse_args(argv)


@cli.guarded(PROG)
def main(argv=None) -> int:
    args = parse_args(cli.user_args(argv))
    try:
        res = run_validation(args.input, args.params, args.controller,
                             None if args.whole else args.lead, args.namespace,
                             say=lambda s: cli.say(PROG, s), plot_dir=args.plot)
    except ValidateError as e:
        cli.error(PROG, str(e))
        return cli.EXIT_ERROR
    sys.stdout.write(format_table(res) + '\n')
    if args.json:
        try:
            with open(args.json, 'w') as fh:
                json.dump(jsonable(res), fh, indent=1, allow_nan=False)
                fh.write('\n')
        except OSError as e:
            cli.error(PROG, f'writing {args.json} failed: {e.strerror or e}')
            return cli.EXIT_ERROR
        except ValueError as e:
            cli.error(PROG, f'writing {args.json} failed: {e}')
            return cli.EXIT_ERROR
        cli.say(PROG, f'wrote {os.path.abspath(args.json)}')
    return cli.EXIT_OK


def jsonable(v):
    """v with numpy scalars as Python ones and every non-finite float as None (strict JSON)."""
    if isinstance(v, dict):
        return {str(k): jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [jsonable(x) for x in v]
    if isinstance(v, (np.floating, np.integer, np.bool_)):
        v = v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


if __name__ == '__main__':
    sys.exit(main())
