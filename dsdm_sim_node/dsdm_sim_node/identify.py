"""identify: fit the plant parameters of an actuator from bags of its hardware topics.

    identify BAG [BAG ...] -o my_actuator.yaml [--base FILE] [--namespace NS] [--plots DIR]
             [--window S] [--max-windows N] [--keys K,K,...] [--json OUT]

Input: bags with `dsdm/hw/feedback` and `dsdm/hw/effort` (recorded with `record` on hardware or
the sim, or made from the prototype's logs by `import_log`). Output error: the logged efforts
are replayed through the plant (`plant.Plant`, the sim's own integrator: one home for the
equations) in short windows, each started from the measured state, and the parameters are
those whose simulated motor angles match the measured ones best. Angles, not velocities: the
encoder counts are exact integrals, while a drive's velocity estimate is filtered (its time
constant is fitted apart, below) and glitches (a missed sample reading 0, one-sample spikes)
are velocity artefacts that the counts do not have.

Windows (`windows`): `--window` seconds (0.2) of one brake state, held since 50 ms before and
the whole window (brake delays are not fitted here), no gap between samples over 10 ms (the
prototype's loop stalls ~20 ms at mode changes, then bursts), and some motion (a motor at
rest the whole window says nothing about inertia). Contacts with the environment are not in
the free plant: the fit uses a robust loss (soft L1, scale 3 ticks) and, after a first pass,
leaves out the windows whose error exceeds 4x the median (printed, with the reason).

Parameters (`FIT_KEYS`, or `--keys`): inertias i1, i2, io; viscous b1, b2, bo; dry friction
(Coulomb) m1/m2_coulomb_friction and m2 static friction (stage 1: the median |tau2| at which
M2 starts from rest along its torque, `m2_breakaway`; M2's Coulomb friction is taken down to
it when the HF line's intercept is higher); the torque-speed lines (stall torque,
no-load speed) of M1 and M2. All are fitted in log space (positive by construction); the
uncertainty printed is one standard deviation from the Jacobian at the optimum (the windows
taken as independent). Stage 1's values are medians over the records; theirs is one standard
deviation of the median under a bootstrap over the records (`median_sigma`, seeded), also in
the profile's comments ("identified ± ..."): what one record more or less can move. Only
kt / I matters to the motion: with efforts computed from currents with an assumed torque
constant (import_log --kt1/--kt2), the inertias and frictions come out
on that scale. Measured apart: the brake engage delay (request -> M1's counts stop) and
release delay (request -> M1's first count, when its torque would move it), and the drive's
velocity filter (`sim.velocity_filter_tau`: the first-order filter that maps the counts'
velocity onto the logged one).

The profile written is the base file (default: the installed prototype file) with the fitted
values in place and a header saying where they come from; its unit comments are kept.
Exit codes: 0 done, 1 a bag could not be used or the fit failed, 2 bad command line.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import re
import sys
import time

import numpy as np
import yaml

from dsdm_driver import params as P
from dsdm_driver.bag import cli
from dsdm_driver.bag.analysis import json_ready
from dsdm_driver.cdr import EFFORT, FEEDBACK
from dsdm_driver.prototype_law import fit_filter_rc

from .plant import Plant

PROG = 'identify'
TICK = 2.0 * math.pi / 2000.0     # [rad] one encoder count (the prototype's 2000 per turn)
GAP_S = 0.010                     # a longer gap between samples is a stall: no window over it
SETTLE_S = 0.050                  # the brake state must be held this long before a window
MIN_TRAVEL_TICKS = 20             # a window where neither motor turns this much is left out
OUTLIER_FACTOR = 4.0              # second pass: windows above 4x the median error left out
FIT_KEYS = ('i1', 'i2', 'io', 'b1', 'b2', 'bo', 'm1_coulomb_friction', 'm2_coulomb_friction',
            'm2_static_friction', 'm1_stall_torque', 'm1_no_load_speed', 'm2_stall_torque',
            'm2_no_load_speed')
# plant rate of the replay: the logged efforts are held between samples (1.5-2 ms apart on the
# prototype); 2 kHz puts each change within 0.5 ms of its instant
REPLAY_RATE = 2000.0
REPLAY_SUBSTEPS = 2


class IdentifyError(Exception):
    """A bag that cannot be used, or a fit that cannot be made; str() is the user's line."""


@dataclasses.dataclass
class Record:
    """One bag's hardware stream, per feedback sample (efforts matched to the sample they
    answer: the torque applied from this sample to the next)."""
    name: str
    t: np.ndarray            # [s] feedback stamps from the first
    theta1: np.ndarray       # [rad] motor angles
    theta2: np.ndarray
    w1: np.ndarray           # [rad/s] the drive's velocity estimates
    w2: np.ndarray
    brake: np.ndarray        # bool: brake engaged (sensed, or as commanded when not sensed)
    tau1: np.ndarray         # [N*m] effort applied after this sample (NaN: none known)
    tau2: np.ndarray
    brake_request: np.ndarray  # bool
    enabled: np.ndarray      # bool: torque enabled


def read_record(path: str, namespace: str = '') -> Record:
    """The hardware stream of a bag (IdentifyError with the reason when it has none)."""
    from dsdm_driver.bag.reader import BagError, open_bag
    try:
        bag = open_bag(path)
        topics = bag.describe()['topics']
    except BagError as e:
        raise IdentifyError(str(e)) from None
    ns = '/' + namespace.strip('/') if namespace.strip('/') else ''

    def pick(suffix, type_name):
        names = sorted(t.name for t in topics if t.type == type_name and
                       t.name.endswith(suffix) and t.name.startswith(ns + '/'))
        if not names:
            raise IdentifyError(f'{path}: no {type_name} topic {ns}/{suffix} '
                                '(record dsdm/hw/feedback and dsdm/hw/effort, or use import_log)')
        return names[0]
    fb_topic = pick('dsdm/hw/feedback', 'dsdm_msgs/msg/ActuatorFeedback')
    eff_topic = pick('dsdm/hw/effort', 'dsdm_msgs/msg/ActuatorEffort')
    fb, eff = [], []
    for m in bag.messages([fb_topic, eff_topic]):
        if m.topic == fb_topic:
            u = FEEDBACK.unpack(m.data)
            if u is not None:
                fb.append((u[0] or m.log_time, *u[1]))
        else:
            u = EFFORT.unpack(m.data)
            if u is not None:
                eff.append((u[0] or m.log_time, *u[1]))
    if len(fb) < 10 or not eff:
        raise IdentifyError(f'{path}: {len(fb)} feedback and {len(eff)} effort messages: '
                            'too few to identify anything')
    f = FEEDBACK.fields
    e = EFFORT.fields
    fbs = sorted(fb, key=lambda r: r[0])
    col = {name: np.array([r[1 + i] for r in fbs]) for i, name in enumerate(f)}
    stamp = np.array([r[0] for r in fbs], dtype=np.int64)
    seq = col['sequence'].astype(np.int64)
    n = len(fbs)
    tau1, tau2 = np.full(n, np.nan), np.full(n, np.nan)
    req, en = np.zeros(n, bool), np.zeros(n, bool)
    index = {int(s): i for i, s in enumerate(seq)}
    ecol = {name: [r[1 + i] for r in eff] for i, name in enumerate(e)}
    for k, s in enumerate(ecol['feedback_sequence']):       # the effort answering sample s
        i = index.get(int(s))
        if i is not None:
            tau1[i], tau2[i] = ecol['m1_torque'][k], ecol['m2_torque'][k]
            req[i], en[i] = ecol['brake_requested'][k], ecol['torque_enabled'][k]
    return Record(os.path.basename(os.path.normpath(path)), (stamp - stamp[0]) * 1e-9,
                  col['m1_position'].astype(float), col['m2_position'].astype(float),
                  col['m1_velocity'].astype(float), col['m2_velocity'].astype(float),
                  col['brake_engaged'].astype(bool), tau1, tau2, req, en)


@dataclasses.dataclass
class Window:
    record: Record
    i0: int
    i1: int                  # exclusive
    locked: bool             # brake engaged through the window
    w1_0: float              # [rad/s] initial velocities from the counts
    w2_0: float


def velocity_at(t, theta, i: int, half: float = 0.008) -> float:
    """[rad/s] the slope of a straight line through the angles within +-half of sample i
    (the counts, not the drive's filtered estimate)."""
    lo, hi = np.searchsorted(t, t[i] - half), np.searchsorted(t, t[i] + half)
    tt, qq = t[lo:hi], theta[lo:hi]
    if len(tt) < 3:
        return 0.0
    return float(np.polyfit(tt - t[i], qq, 1)[0])


def windows(rec: Record, length: float = 0.2, max_windows: int = 0) -> list[Window]:
    """The windows of `rec` that the fit can use (module doc), in time order."""
    t = rec.t
    n = len(t)
    gap = np.r_[False, np.diff(t) > GAP_S]
    ok_tau = np.isfinite(rec.tau1) & np.isfinite(rec.tau2) & rec.enabled
    out = []
    i = 0
    while i < n:
        j = int(np.searchsorted(t, t[i] + length))
        if j >= n:
            break
        if t[i] - t[0] < SETTLE_S:
            i += 1
            continue
        k0 = max(0, int(np.searchsorted(t, t[i] - SETTLE_S)) - 1)
        seg = slice(k0, j + 1)
        steady = (rec.brake[seg].all() or not rec.brake[seg].any()) and \
            (rec.brake_request[seg].all() or not rec.brake_request[seg].any()) and \
            rec.brake[k0] == rec.brake_request[k0]
        usable = steady and not gap[k0 + 1:j + 1].any() and ok_tau[i:j].all()
        travel = max(abs(rec.theta1[j] - rec.theta1[i]), abs(rec.theta2[j] - rec.theta2[i]))
        if usable and travel >= MIN_TRAVEL_TICKS * TICK:
            out.append(Window(rec, i, j + 1, bool(rec.brake[i]),
                              velocity_at(t, rec.theta1, i), velocity_at(t, rec.theta2, i)))
            i = j
        else:
            i += max(1, (j - i) // 4)
    return evenly(out, max_windows) if max_windows else out


def evenly(items: list, n: int) -> list:
    """At most n of `items`, evenly spread over them, in order (all when there are fewer)."""
    if len(items) <= n:
        return items
    pick = np.linspace(0, len(items) - 1, n).round().astype(int)
    return [items[k] for k in sorted(set(pick))]


def simulate(pp, win: Window, w1_0: float | None = None, w2_0: float | None = None
             ) -> tuple[np.ndarray, np.ndarray]:
    """Motor angles [rad] at the window's samples, relative to its first, replaying its
    efforts through the free plant from the window's initial velocities (or those given)."""
    rec = win.record
    t = rec.t[win.i0:win.i1] - rec.t[win.i0]
    w1 = 0.0 if win.locked else (win.w1_0 if w1_0 is None else w1_0)
    w2 = win.w2_0 if w2_0 is None else w2_0
    plant = Plant(pp, REPLAY_RATE, REPLAY_SUBSTEPS, w_o=w1 / pp.r1 + w2 / pp.r2, w1=w1,
                  brake_engaged=win.locked)
    period = plant.period
    steps = int(math.ceil(t[-1] / period)) + 1
    th1 = np.empty(steps + 1)
    th2 = np.empty(steps + 1)
    th1[0], th2[0] = plant.theta1, plant.theta2
    tau1, tau2 = rec.tau1[win.i0:win.i1], rec.tau2[win.i0:win.i1]
    # the effort in force at each step: the last sample at or before the step's start
    idx = np.searchsorted(t, np.arange(steps) * period + 1e-9, side='right') - 1
    req = win.locked
    for s in range(steps):
        k = idx[s]
        plant.step(tau1[k], tau2[k], req, True)
        th1[s + 1], th2[s + 1] = plant.theta1, plant.theta2
    grid = np.arange(steps + 1) * period
    return np.interp(t, grid, th1) - th1[0], np.interp(t, grid, th2) - th2[0]


# [rad/s] the perturbation of an initial velocity for its sensitivity (variable projection)
VELOCITY_STEP = 1.0


def window_residual(pp, win: Window) -> np.ndarray:
    """[counts] simulated - measured angles of one window, with the initial velocities
    projected out: a velocity estimated from counts over a few ms is off by ~0.4 rad/s, which
    over 0.2 s is tens of counts, more than the parameters' own effect. Each window's initial
    velocities are therefore nuisance parameters, solved for every parameter set by linearised
    variable projection (the angles respond to them almost linearly: exactly so without dry
    friction): r = r0 - S (S^T S)^-1 S^T r0, S the responses to a 1 rad/s change."""
    rec = win.record
    m1 = rec.theta1[win.i0:win.i1] - rec.theta1[win.i0]
    m2 = rec.theta2[win.i0:win.i1] - rec.theta2[win.i0]
    s1, s2 = simulate(pp, win)
    r0 = np.r_[s1 - m1, s2 - m2] / TICK
    cols = []
    free = (('w2',) if win.locked else ('w1', 'w2'))
    for which in free:
        kw = {'w1_0': win.w1_0 + (VELOCITY_STEP if which == 'w1' else 0.0),
              'w2_0': win.w2_0 + (VELOCITY_STEP if which == 'w2' else 0.0)}
        p1, p2 = simulate(pp, win, **kw)
        cols.append((np.r_[p1 - s1, p2 - s2]) / TICK)
    S = np.stack(cols, axis=1)
    if not (np.all(np.isfinite(S)) and np.all(np.isfinite(r0))):
        return np.full(len(r0), 1e6)
    delta, *_ = np.linalg.lstsq(S, r0, rcond=None)
    return r0 - S @ delta


def residuals(pp, wins) -> tuple[np.ndarray, list[float]]:
    """(all residuals [counts], rms per window [counts])."""
    res, per = [], []
    for w in wins:
        r = window_residual(pp, w)
        res.append(r)
        per.append(float(np.sqrt(np.mean(r * r))))
    return (np.concatenate(res) if res else np.zeros(0)), per


@dataclasses.dataclass
class FitResult:
    values: dict              # key -> fitted value
    sigma: dict               # key -> one standard deviation (same unit)
    start: dict               # key -> the base value the fit started from
    window_rms: list          # [ticks] per window used
    excluded: list            # (record name, t0, rms, reason)
    used: list                # (record name, t0, t1, locked)
    evaluations: int
    seconds: float
    cost_start: float         # rms [ticks] over the windows used, before / after
    cost_end: float


def fit(base_pp, wins: list[Window], keys=FIT_KEYS, say=lambda s: None) -> FitResult:
    """Output-error fit (module doc) of `keys` of base_pp on `wins`."""
    from scipy.optimize import least_squares
    keys = tuple(keys)
    x0 = np.array([math.log(max(getattr(base_pp, k), 1e-12)) for k in keys])
    count = [0]
    t_start = time.monotonic()

    def params_of(x):
        vals = {k: float(math.exp(v)) for k, v in zip(keys, x)}
        for m in ('m1', 'm2'):            # static >= Coulomb (breakaway at least the slide)
            c, s = f'{m}_coulomb_friction', f'{m}_static_friction'
            if c in vals or s in vals:
                vals[s] = max(vals.get(s, getattr(base_pp, s)),
                              vals.get(c, getattr(base_pp, c)))
        try:
            return base_pp.replace(**vals)
        except P.ParameterError:
            return None

    def fun(x, ws):
        count[0] += 1
        pp = params_of(x)
        if pp is None:
            return np.full(sum(2 * (w.i1 - w.i0) for w in ws), 1e3)
        return residuals(pp, ws)[0]

    # within 1000x of the start either way, and inside the schema's range of each key
    lo, hi = x0 - math.log(1e3), x0 + math.log(1e3)
    for n, k in enumerate(keys):
        spec = P.SCHEMA.by_name[f'plant.{k}']
        if spec.high is not None and spec.high > 0:
            hi[n] = min(hi[n], math.log(spec.high))
        if spec.low is not None and spec.low > 0:
            lo[n] = max(lo[n], math.log(spec.low) + (1e-9 if spec.low_open else 0.0))
        x0[n] = min(max(x0[n], lo[n] + 1e-9), hi[n] - 1e-9)
    bounds = (lo, hi)
    r0 = residuals(base_pp, wins)[0]
    cost_start = float(np.sqrt(np.mean(r0 ** 2))) if r0.size else math.nan
    say(f'{len(wins)} windows, {sum(w.i1 - w.i0 for w in wins)} samples, {len(keys)} '
        f'parameters; rms error at the start {cost_start:.1f} ticks')
    # xtol 1e-4 in log space: 0.01 % of each value, far below its uncertainty
    opts = dict(loss='soft_l1', f_scale=3.0, bounds=bounds, x_scale=1.0, diff_step=1e-3,
                max_nfev=60 * len(keys), xtol=1e-4, ftol=1e-6)
    sol = least_squares(fun, x0, args=(wins,), **opts)
    first = params_of(sol.x)
    if first is None:
        raise IdentifyError('the fit ended on parameters the schema refuses (a cross-check '
                            'between keys); fit fewer keys (--keys) or start closer (--base)')
    _, per = residuals(first, wins)
    med = float(np.median(per)) if per else 0.0
    keep = [w for w, e in zip(wins, per) if e <= OUTLIER_FACTOR * max(med, 1.0)]
    excluded = [(w.record.name, float(w.record.t[w.i0]), e,
                 f'error {e:.0f} ticks > {OUTLIER_FACTOR:g}x the median {med:.1f} (a contact, '
                 'or what the free plant does not model)')
                for w, e in zip(wins, per) if e > OUTLIER_FACTOR * max(med, 1.0)]
    if excluded and len(keep) >= max(3, len(keys) // 2):
        say(f'second pass without {len(excluded)} window(s) (see "left out")')
        sol = least_squares(fun, sol.x, args=(keep,), **opts)
    else:
        keep, excluded = wins, []
    pp = params_of(sol.x)
    if pp is None:
        raise IdentifyError('the fit ended on parameters the schema refuses (a cross-check '
                            'between keys); fit fewer keys (--keys) or start closer (--base)')
    res, per = residuals(pp, keep)
    m, nk = len(res), len(keys)
    s2 = float(np.sum(res ** 2)) / max(1, m - nk)
    try:
        cov = np.linalg.pinv(sol.jac.T @ sol.jac) * s2
        rel = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    except np.linalg.LinAlgError:
        rel = np.full(nk, math.nan)
    sigma = {k: getattr(pp, k) * float(np.expm1(r)) if math.isfinite(r) else math.nan
             for k, r in zip(keys, rel)}
    # a static friction raised to its fitted Coulomb friction belongs to the result too
    derived = [f'{m}_static_friction' for m in ('m1', 'm2') if f'{m}_static_friction' not in
               keys and getattr(pp, f'{m}_static_friction') !=
               getattr(base_pp, f'{m}_static_friction')]
    values = {k: getattr(pp, k) for k in (*keys, *derived)}
    sigma.update({k: math.nan for k in derived})
    return FitResult(values, sigma, {k: getattr(base_pp, k) for k in values}, per, excluded,
                     [(w.record.name, float(w.record.t[w.i0]), float(w.record.t[w.i1 - 1]),
                       w.locked) for w in keep], count[0], time.monotonic() - t_start,
                     cost_start, float(np.sqrt(np.mean(res ** 2))) if m else math.nan)


# ---- stage 1: mode-wise regression (the starting point, and the result on hardware) ---------
def _smooth_rate(t, x, half: float) -> np.ndarray:
    """Central difference of x over +-half [s] at every sample (counts -> velocity,
    velocity -> acceleration: the mean rate over the interval, no filter lag)."""
    lo = np.searchsorted(t, t - half)
    hi = np.clip(np.searchsorted(t, t + half) - 1, 0, len(t) - 1)
    return (x[hi] - x[lo]) / np.maximum(t[hi] - t[lo], 1e-6)


@dataclasses.dataclass
class ModeFit:
    """One motor's 1-DoF dynamics in one configuration: J dw/dt = tau - tau_c sgn(w) - b w,
    at the motor [kg*m^2, N*m, N*m*s/rad]; samples used, rms of the fit [rad/s^2]. Of the
    median over records (_per_record): how many records, and each quantity's 1-sigma
    uncertainty (median_sigma; NaN from one record)."""
    inertia: float
    coulomb: float
    viscous: float
    samples: int
    rms: float
    records: int = 1
    inertia_sigma: float = math.nan
    coulomb_sigma: float = math.nan
    viscous_sigma: float = math.nan


BOOTSTRAP_RESAMPLES = 2000
BOOTSTRAP_SEED = 12          # fixed: identify gives the same uncertainties on the same bags


def median_sigma(values) -> float:
    """1-sigma uncertainty of the median of `values` (one per record): the standard deviation
    of the medians of BOOTSTRAP_RESAMPLES resamples of the records with replacement (seeded:
    deterministic). NaN for fewer than two values: one record shows no spread."""
    v = np.asarray(values, dtype=float)
    if v.size < 2:
        return math.nan
    rng = np.random.default_rng(BOOTSTRAP_SEED)
    picks = rng.integers(0, v.size, size=(BOOTSTRAP_RESAMPLES, v.size))
    return float(np.std(np.median(v[picks], axis=1)))


def _regress(tau, w, a, what: str, q=None) -> ModeFit:
    """a = (tau - tau_c sgn w - b w - k q) / J by least squares, twice: the second pass
    without the samples beyond 3 sigma of the first (impacts, glitches). q: the output angle
    [rad], whose term takes up a load that grows with the angle (an object pushed, a spring,
    a balloon), so that a run with a contact in this mode does not lend it to the inertia;
    None: no such term."""
    if len(a) < 50:
        raise IdentifyError(f'{what}: {len(a)} usable samples, too few to fit its dynamics')
    cols = [tau, -np.sign(w), -w] + ([] if q is None else [-(q - np.median(q))])
    full = np.stack(cols, axis=1)
    m = np.ones(len(a), bool)
    for _ in range(2):
        if m.sum() < 50:
            raise IdentifyError(f'{what}: {int(m.sum())} usable samples, too few to fit '
                                'its dynamics')
        c, *_ = np.linalg.lstsq(full[m], a[m], rcond=None)
        r = full @ c - a
        sd = float(np.sqrt(np.mean(r[m] ** 2)))
        m = np.abs(r) <= 3.0 * sd
    if not c[0] > 0.0:
        raise IdentifyError(f'{what}: the torques do not accelerate the motor (1/J = '
                            f'{c[0]:.3g}): wrong torque signs in the bag?')
    j = 1.0 / c[0]
    return ModeFit(j, max(0.0, c[1] * j), max(0.0, c[2] * j), int(m.sum()), sd)


def mode_samples(rec: Record, r1: float = 23.0, r2: float = 474.0):
    """(HF: tau2, w2, a2, q_o) on samples with the brake engaged and M2 turning; (HS: tau1,
    w1, a1, q_o) with the brake open, M2 held by its friction (|w2| < 0.5 rad/s) and M1
    turning; velocities and accelerations from the counts, q_o the output angle from them;
    no sample near a stall. The ratios are the caller's (r1, r2)."""
    t = rec.t
    w1, w2 = _smooth_rate(t, rec.theta1, 0.010), _smooth_rate(t, rec.theta2, 0.010)
    a1, a2 = _smooth_rate(t, w1, 0.015), _smooth_rate(t, w2, 0.015)
    gap = np.r_[False, np.diff(t) > GAP_S]
    near_gap = np.convolve(gap.astype(float), np.ones(41), 'same') > 0   # +-20 samples
    ok = ~near_gap & np.isfinite(rec.tau1) & np.isfinite(rec.tau2) & rec.enabled
    steady = rec.brake == rec.brake_request
    # M2 faster than 150 rad/s (output > 0.3 rad/s): free motion, not a push on an object
    hf = ok & steady & rec.brake & (np.abs(w2) > 150.0)
    hs = ok & steady & ~rec.brake & (np.abs(w2) < 0.5) & (np.abs(w1) > 5.0)
    q_o = rec.theta1 / r1 + rec.theta2 / r2
    return ((rec.tau2[hf], w2[hf], a2[hf], q_o[hf]), (rec.tau1[hs], w1[hs], a1[hs], q_o[hs]))


def m2_breakaway(rec: Record) -> list:
    """[N*m] |tau2| where M2 starts from rest with the brake open (HS held, then a sync or a
    nullspace motion): the first of 3 samples in a row with M2 counts after >= 50 ms without,
    M2 moving the way its torque pushes (a start the other way, or under no torque, is M2
    back-driven through the differential, at an impact: not its breakaway)."""
    d2 = np.r_[0.0, np.diff(rec.theta2)]
    moving = np.abs(d2) >= 0.5 * TICK
    out = []
    rest = 0.0
    for i in range(1, len(rec.t) - 3):
        dt = rec.t[i] - rec.t[i - 1]
        if not moving[i]:
            rest += dt
            continue
        tau = float(rec.tau2[i - 1])
        if rest >= 0.05 and moving[i:i + 3].all() and not rec.brake[i] and \
                math.isfinite(tau) and tau != 0.0 and \
                math.copysign(1.0, tau) == math.copysign(1.0, rec.theta2[i + 2] -
                                                         rec.theta2[i - 1]):
            out.append(abs(tau))
        rest = 0.0
    return out


def _per_record(recs, which: int, what: str, say, r1: float, r2: float) -> ModeFit:
    """The mode's fit in each record with enough samples, then the median of each quantity
    over the records: a run with contacts in that mode (an HF push on an object) spoils its
    own fit, not the others'."""
    fits = []
    for r in recs:
        tau, w, a, q = mode_samples(r, r1, r2)[which]
        try:
            f = _regress(tau, w, a, f'{r.name} {what}', q)
        except IdentifyError:
            continue
        fits.append(f)
        say(f'  {r.name} {what}: J {f.inertia:.4g}, Coulomb {f.coulomb:.4g}, viscous '
            f'{f.viscous:.4g} ({f.samples} samples, rms {f.rms:.0f} rad/s^2)')
    if not fits:
        raise IdentifyError(f'no record has enough {what} samples to fit its dynamics')
    med = {k: float(np.median([getattr(f, k) for f in fits]))
           for k in ('inertia', 'coulomb', 'viscous', 'rms')}
    sig = {k: median_sigma([getattr(f, k) for f in fits])
           for k in ('inertia', 'coulomb', 'viscous')}
    return ModeFit(med['inertia'], med['coulomb'], med['viscous'],
                   sum(f.samples for f in fits), med['rms'], len(fits), sig['inertia'],
                   sig['coulomb'], sig['viscous'])


def _pm(value: float, sigma: float, unit: str) -> str:
    return f'{value:.4g}' + (f' ± {sigma:.2g}' if sigma == sigma else ' (± n/a)') + f' {unit}'


def regression(base_pp, recs: list[Record], say=lambda s: None) -> tuple[dict, dict]:
    """Stage 1 (module doc): the plant values from the mode-wise fits, and a report dict.
    What one configuration cannot separate is split with the base file's output inertia io
    and output damping bo: I1 = J_HS - io/R1^2, I2 = J_HF - io/R2^2 (likewise b1, b2)."""
    r1, r2 = base_pp.r1, base_pp.r2
    fhf = _per_record(recs, 0, 'HF (brake engaged, M2 turning)', say, r1, r2)
    fhs = _per_record(recs, 1, 'HS (brake open, M2 held, M1 turning)', say, r1, r2)
    p = base_pp
    vals = {'i1': fhs.inertia - p.io / p.r1 ** 2, 'i2': fhf.inertia - p.io / p.r2 ** 2,
            'b1': max(fhs.viscous - p.bo / p.r1 ** 2, 0.0),
            'b2': max(fhf.viscous - p.bo / p.r2 ** 2, 0.0),
            'm1_coulomb_friction': fhs.coulomb, 'm2_coulomb_friction': fhf.coulomb}
    if not (vals['i1'] > 0.0 and vals['i2'] > 0.0):
        raise IdentifyError(f'the base file\'s output inertia io = {p.io:g} kg*m^2 is more '
                            f'than the measured HS / HF inertias allow ({fhs.inertia:.3g} at M1,'
                            f' {fhf.inertia:.3g} at M2): give a --base with a smaller io')
    # M2's friction at low speed: the HF fit runs at w2 > 150 rad/s, and its Coulomb term is
    # the intercept of that line; where the starts from rest measure a lower breakaway, M2
    # slides at low speed on no more than that (the prototype's: 1.2 A against the line's
    # 2.1 A), and the sim's synchronisations, which start M2 from rest, need it
    brk = [x for r in recs for x in m2_breakaway(r)]
    breakaway = float(np.median(brk)) if brk else math.nan
    coulomb_line = vals['m2_coulomb_friction']
    if breakaway < coulomb_line:
        vals['m2_coulomb_friction'] = breakaway
    vals['m2_static_friction'] = max(breakaway if brk else 0.0, vals['m2_coulomb_friction'])
    vals['m1_static_friction'] = max(p.m1_static_friction, vals['m1_coulomb_friction'])
    brk_sigma = median_sigma(brk)
    # one standard deviation of each written value (i1 = J_HS - io/R1^2 etc.: J's own)
    sigma = {'i1': fhs.inertia_sigma, 'i2': fhf.inertia_sigma, 'b1': fhs.viscous_sigma,
             'b2': fhf.viscous_sigma, 'm1_coulomb_friction': fhs.coulomb_sigma,
             'm2_coulomb_friction': brk_sigma if breakaway < coulomb_line
             else fhf.coulomb_sigma,
             'm2_static_friction': brk_sigma if brk else math.nan,
             'm1_static_friction': fhs.coulomb_sigma}
    for what, f, at in (('HF', fhf, 'M2'), ('HS with M2 held', fhs, 'M1')):
        say(f'stage 1, {what} (median of {f.records} records, ± 1 sigma over them): J '
            f'{_pm(f.inertia, f.inertia_sigma, "kg*m^2")}, Coulomb '
            f'{_pm(f.coulomb, f.coulomb_sigma, "N*m")}, viscous '
            f'{_pm(f.viscous, f.viscous_sigma, "N*m*s/rad")} at {at}')
    say(f'stage 1, M2 breakaway: {len(brk)} starts from rest along the torque, median '
        f'{_pm(breakaway, brk_sigma, "N*m")}' + (
            f' (below the HF line\'s Coulomb intercept {coulomb_line:.4g}: M2\'s Coulomb '
            'friction set to it, its viscous term kept)' if breakaway < coulomb_line else ''))
    return vals, {'hf': dataclasses.asdict(fhf), 'hs': dataclasses.asdict(fhs),
                  'm2_breakaway_n': len(brk),
                  'sigma': {k: sigma[k] for k in vals}, 'records': {'hf': fhf.records,
                                                                    'hs': fhs.records}}


# ---- measured apart: brake delays and the drive's velocity filter ---------------------------
def brake_delays(rec: Record, max_delay: float = 0.2) -> dict:
    """Engage: request -> the last sample with M1 counts (M1 stopped by the brake), for the
    requests made with M1 turning slower than 50 rad/s (a faster M1 is slowed first); release:
    request -> M1's first count, for the releases with an M1 torque. Lists of [s]."""
    t, q1 = rec.t, rec.theta1
    moving = np.r_[False, np.abs(np.diff(q1)) >= 0.5 * TICK]
    req = rec.brake_request.astype(int)
    edges = np.flatnonzero(np.diff(req)) + 1
    engage, release = [], []
    for e in edges:
        end = int(np.searchsorted(t, t[e] + max_delay))
        if req[e]:
            if abs(velocity_at(t, q1, e)) > 50.0:
                continue
            mv = np.flatnonzero(moving[e:end])
            # M1 stopped: no count for 10 ms after the last one
            last = e + (mv[-1] if mv.size else 0)
            if mv.size and t[end - 1] - t[last] >= 0.010:
                engage.append(float(t[last] - t[e]))
            elif not mv.size:
                engage.append(0.0)
        else:
            if not np.nanmax(np.abs(rec.tau1[e:end]), initial=0.0) > 0.0:
                continue
            mv = np.flatnonzero(moving[e:end])
            if mv.size:
                release.append(float(t[e + mv[0]] - t[e]))
    return {'engage': engage, 'release': release}


def velocity_filter(rec: Record) -> tuple[float, float]:
    """(time constant [s], rms [rad/s]): the first-order filter from the counts' velocity
    (per sample) to the drive's M1 estimate, on the samples that are not glitches."""
    dt = np.diff(rec.t, prepend=rec.t[0] - np.median(np.diff(rec.t)))
    raw = np.diff(rec.theta1, prepend=rec.theta1[0]) / np.maximum(dt, 1e-6)
    valid = (rec.w1 != 0.0) & (dt <= GAP_S)
    return fit_filter_rc(dt, raw, rec.w1, valid=valid)


# ---- the profile --------------------------------------------------------------------------
def write_profile(base_path: str, values: dict, out_path: str, header: str,
                  notes: dict | None = None) -> None:
    """The base file with `values` (dotted names: plant.*, driver.*, sim.*) in place, each
    written line's comment saying where the value comes from (notes[name], default
    'identified') and what the base had; every other line as it was; header lines (without
    '#') at the top."""
    from .sim_params import SCHEMA as SIM_SCHEMA
    with open(base_path) as f:
        lines = f.read().split('\n')
    section, done = None, set()
    pat = re.compile(r'^(\s+)([A-Za-z_0-9]+):(\s*)([^#\n]*?)(\s*#.*)?$')
    for n, line in enumerate(lines):
        m = pat.match(line)
        if not m:
            continue
        indent, key, _, value, _ = m.groups()
        if value == '':
            section = key if len(indent) == 4 else section
            continue
        full = f'{section}.{key}'
        if full in values:
            v = values[full]
            text = f'{v:.4g}' if isinstance(v, float) else str(v)
            if isinstance(v, float) and not re.search(r'[.e]', text):
                text += '.0'
            spec = SIM_SCHEMA.by_name.get(full)
            unit = f'[{spec.unit}] ' if spec else ''
            why = (notes or {}).get(full, 'identified')
            lines[n] = f'{indent}{key}: {text:<14s} # {unit}{why} (base file: {value})'
            done.add(full)
    missing = sorted(set(values) - done)
    if missing:
        raise IdentifyError(f'{base_path}: no key {", ".join(missing)} to write the fit into')
    import textwrap
    head = [f'# {w}' for h in header.split('\n') for w in (textwrap.wrap(h, 96) or [''])]
    with open(out_path, 'w') as f:
        f.write('\n'.join(head + lines))


def plot_windows(wins, pp, out_dir: str, per_file: int = 8) -> list[str]:
    """Measured vs simulated motor velocities (from the angles) of the windows, a few per
    figure; returns the files written."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    os.makedirs(out_dir, exist_ok=True)
    files = []
    for f0 in range(0, len(wins), per_file):
        chunk = wins[f0:f0 + per_file]
        fig, axes = plt.subplots(len(chunk), 2, figsize=(11, 2.0 * len(chunk)), squeeze=False)
        for row, w in zip(axes, chunk):
            rec = w.record
            t = rec.t[w.i0:w.i1]
            s1, s2 = simulate(pp, w)
            for ax, meas, sim, name in ((row[0], rec.theta1, s1, 'M1'),
                                        (row[1], rec.theta2, s2, 'M2')):
                m = meas[w.i0:w.i1] - meas[w.i0]
                ax.plot(t[1:], np.diff(m) / np.diff(t), lw=0.5, color='0.6',
                        label='measured (counts)')
                ax.plot(t[1:], np.diff(sim) / np.diff(t), lw=1.0, label='simulated')
                ax.set_ylabel(f'{name} [rad/s]', fontsize=7)
                ax.set_title(f'{rec.name} t={t[0]:.2f} s {"HF" if w.locked else "HS"}',
                             fontsize=7)
                ax.tick_params(labelsize=6)
        axes[0][0].legend(fontsize=6)
        fig.tight_layout()
        path = os.path.join(out_dir, f'identify_windows_{f0 // per_file + 1:02d}.png')
        fig.savefig(path, dpi=90)
        plt.close(fig)
        files.append(path)
    return files


# ---- command line -------------------------------------------------------------------------
def parse_args(argv):
    ap = argparse.ArgumentParser(prog=PROG, description=__doc__.split('\n\n')[0] + ' ' +
                                 __doc__.split('\n\n')[2].split('.')[0] + '.')
    ap.add_argument('bags', nargs='+', metavar='BAG', help='bag directories or .mcap files')
    ap.add_argument('-o', '--output', required=True, metavar='FILE',
                    help='the parameter file to write (YAML, the base file with the fit)')
    ap.add_argument('--base', metavar='FILE', help='parameter file to start from and to '
                    'complete (default: the installed prototype file)')
    ap.add_argument('--namespace', default='', metavar='NS', help="the actuator's namespace "
                    'in the bags')
    ap.add_argument('--window', type=float, default=0.2, metavar='S',
                    help='window length [s] (default 0.2)')
    ap.add_argument('--max-windows', type=int, default=60, metavar='N',
                    help='windows at most, spread over the bags (default 60; 0 = all)')
    ap.add_argument('--keys', default=','.join(FIT_KEYS), metavar='K,K',
                    help=f'plant keys to fit (default: {",".join(FIT_KEYS)})')
    ap.add_argument('--set', action='append', default=[], metavar='KEY=VALUE',
                    help='a fact known apart, applied to the base first (ratio, torque '
                    'constant, drive current limit); repeatable')
    ap.add_argument('--refine', action='store_true',
                    help='after the mode-wise regression, the output-error fit of --keys on '
                    'windows of the bags (slow: minutes)')
    ap.add_argument('--velocity-filter', choices=('write', 'report'), default='write',
                    help='write the fitted velocity filter as sim.velocity_filter_tau (a '
                    "drive's own estimate) or only report it (a filter in the driver software,"
                    " as in the prototype's logs)")
    ap.add_argument('--plots', metavar='DIR', help='write measured vs simulated plots here '
                    '(--refine)')
    ap.add_argument('--json', metavar='FILE', help='also write the results as JSON')
    a = ap.parse_args(argv)
    a.keys = tuple(k.strip() for k in a.keys.split(',') if k.strip())
    unknown = [k for k in a.keys if f'plant.{k}' not in P.SCHEMA.by_name]
    if unknown:
        ap.error(f'--keys: not plant parameters: {", ".join(unknown)}')
    if not 0.02 <= a.window <= 5.0:
        ap.error('--window must be within 0.02 .. 5 s')
    return a


def _fmt(v: float) -> str:
    return f'{v:.4g}'


def report(res: FitResult, say) -> None:
    say(f'fit: {res.evaluations} evaluations in {res.seconds:.1f} s; rms error '
        f'{res.cost_start:.1f} -> {res.cost_end:.1f} ticks over {len(res.used)} windows')
    unit = {k: P.SCHEMA.by_name[f'plant.{k}'].unit for k in res.values}
    say(f'{"parameter":24s} {"value":>11s} {"+-1 sigma":>11s} {"start":>11s}  unit')
    for k, v in res.values.items():
        say(f'{k:24s} {_fmt(v):>11s} {_fmt(res.sigma[k]):>11s} {_fmt(res.start[k]):>11s}  '
            f'{unit[k]}')
    by_rec: dict[str, list] = {}
    for (name, t0, t1, locked), e in zip(res.used, res.window_rms):
        by_rec.setdefault(name, []).append((t0, t1, locked, e))
    for name, rows in by_rec.items():
        say(f'  {name}: ' + ', '.join(f'{t0:.2f}-{t1:.2f} s {"HF" if lk else "HS"} '
                                      f'{e:.1f}' for t0, t1, lk, e in rows) + ' (rms ticks)')
    for name, t0, e, why in res.excluded:
        say(f'  left out: {name} t={t0:.2f} s: {why}')


def report_apart(delays: dict, filt: list, say) -> None:
    for what in ('engage', 'release'):
        v = delays[what]
        if v:
            say(f'brake {what} delay: median {1e3 * float(np.median(v)):.1f} ms '
                f'(min {1e3 * min(v):.1f}, max {1e3 * max(v):.1f}, {len(v)} events)')
        else:
            say(f'brake {what} delay: no usable event (left as in the base file)')
    for name, rc, rms in filt:
        say(f'velocity filter {name}: time constant {1e3 * rc:.1f} ms (rms {rms:.2f} rad/s)')


def _apply_sets(base_pp, sets) -> tuple:
    """--set SECTION.KEY=VALUE: facts known apart (ratios, torque constants, drive limits, the
    driver's torque limits to match). Returns (base plant with the plant.* ones, every value
    to write)."""
    from .sim_params import SCHEMA as SIM_SCHEMA
    changes, written = {}, {}
    for item in sets:
        key, eq, text = item.partition('=')
        spec = SIM_SCHEMA.by_name.get(key.strip())
        if not eq or spec is None:
            raise IdentifyError(f'--set {item}: not KEY=VALUE with a plant.*, driver.* or sim.* '
                                'parameter')
        try:
            value = P.check_value(spec, yaml.safe_load(text.strip()))
        except (P.ParameterError, ValueError, yaml.YAMLError) as e:
            raise IdentifyError(f'--set {item}: {e}') from None
        written[spec.name] = value
        if spec.section == 'plant':
            changes[spec.key] = value
    try:
        return base_pp.replace(**changes), written
    except P.ParameterError as e:
        raise IdentifyError(f'--set: {e}') from None


@cli.guarded(PROG)
def main(argv=None) -> int:
    a = parse_args(sys.argv[1:] if argv is None else argv)
    say = (lambda s: print(s, flush=True))
    base_path = a.base or P.default_parameter_file()
    try:
        base_pp, _ = P.load_defaults(base_path)
    except P.ParameterError as e:
        cli.error(PROG, str(e))
        return cli.EXIT_ERROR
    if os.path.exists(a.output) and os.path.isdir(a.output):
        cli.error(PROG, f'{a.output} is a directory')
        return cli.EXIT_USAGE
    res, stage1 = None, {}
    try:
        base_pp, values = _apply_sets(base_pp, a.set)
        set_keys = set(values)
        recs = [read_record(b, a.namespace) for b in a.bags]
        for r in recs:
            say(f'{r.name}: {len(r.t)} samples over {r.t[-1]:.1f} s')
        try:
            found, stage1 = regression(base_pp, recs, say)
            values.update({f'plant.{k}': v for k, v in found.items()})
            start_pp = base_pp.replace(**found)
        except (IdentifyError, P.ParameterError) as e:
            if not a.refine:
                raise IdentifyError(f'stage 1: {e} (try --refine: the output-error fit)') \
                    from None
            cli.warn(PROG, f'stage 1 skipped: {e}')
            start_pp = base_pp
        wins = []
        if a.refine:
            per_bag = max(1, a.max_windows // len(recs)) if a.max_windows else 0
            for r in recs:
                w = windows(r, a.window, per_bag)
                say(f'{r.name}: {len(w)} windows for the output-error fit')
                wins += w
            if len(wins) < 3:
                raise IdentifyError(f'only {len(wins)} usable windows in the bags (need >= 3:'
                                    ' motion, a steady brake, no stall)')
            res = fit(start_pp, wins, a.keys, say)
            values.update({f'plant.{k}': v for k, v in res.values.items()})
        delays = {'engage': [], 'release': []}
        for r in recs:
            d = brake_delays(r)
            delays['engage'] += d['engage']
            delays['release'] += d['release']
        filt = [(r.name, *velocity_filter(r)) for r in recs]
    except IdentifyError as e:
        cli.error(PROG, str(e))
        return cli.EXIT_ERROR
    if res is not None:
        report(res, say)
    report_apart(delays, filt, say)
    for what in ('engage', 'release'):
        if delays[what]:
            # at least one control period: a delay below it is no delay the plant can time
            values[f'plant.brake_{what}_delay'] = max(float(np.median(delays[what])), 0.001)
    if a.velocity_filter == 'write':
        values['sim.velocity_filter_tau'] = float(np.median([rc for _, rc, _ in filt]))
    how = ('mode-wise regression' if stage1 else '') + \
        (' + output-error fit' if res is not None else '')
    header = (f'Identified by `identify` ({how.strip(" +")}) from '
              f'{", ".join(r.name for r in recs)} on {time.strftime("%Y-%m-%d")}'
              + (f': rms angle error {res.cost_end:.1f} counts over {len(res.used)} windows '
                 f'({len(res.excluded)} left out)' if res is not None else '') + '.\n'
              f'Written: {", ".join(values)}; the rest as in {os.path.basename(base_path)}.')
    notes = {k: 'set (--set)' for k in set_keys}
    refined = set(res.values) if res is not None else set()
    for k, sg in (stage1.get('sigma') or {}).items():
        name = f'plant.{k}'
        if name in values and name not in set_keys and k not in refined and sg == sg:
            notes[name] = f'identified ± {sg:.2g}'      # 1 sigma over the records
    try:
        write_profile(base_path, values, a.output, header, notes)
        P.load_defaults(a.output)          # what we wrote must load
    except (OSError, IdentifyError, P.ParameterError) as e:
        cli.error(PROG, f'{a.output}: {e}')
        return cli.EXIT_ERROR
    say(f'wrote {a.output}')
    if a.plots and wins:
        files = plot_windows(wins, start_pp.replace(**res.values), a.plots)
        say(f'plots: {", ".join(files)}')
    if a.json:
        out = {'stage1': stage1, 'brake_delays_s': delays, 'velocity_filter': filt,
               'written': values}
        if res is not None:
            out.update({'values': res.values, 'sigma': res.sigma, 'start': res.start,
                        'rms_ticks': res.cost_end, 'windows': res.used,
                        'window_rms': res.window_rms, 'excluded': res.excluded})
        with open(a.json, 'w') as f:
            json.dump(json_ready(out), f, indent=1)   # NaN sigma -> null
    return cli.EXIT_OK


if __name__ == '__main__':
    sys.exit(main())
