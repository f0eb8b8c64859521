"""Figures of `validate --plot DIR`: one per shift, hardware against sim around its command.

A shift time that disagrees is decided somewhere in the few hundred ms around the command: the
approach (how fast the output arrives at the object), the contact (M1 collapsing into it, the
bounce), the synchronisation (M1 brought below w_eps). Each figure shows them on one time axis,
in ms from the command, from the piece's start (at most validate.LEAD_S before the command)
to POST_S after the later of the two brake commands:

- the output angle: the log's `a` and the sim's (its counts' q1/R1 + q2/R2, started at the
  log's angle at the piece's start), with the surface the replay inferred;
- M1's velocity as the law sees it: the log's filtered w1 (glitch samples left out) and the
  sim's counts through the same filter (validate.filtered), M1 from the angles
  (validate.m1_velocity_from_angles), the sim's true w1 thin, and the
  band |w1| < w_eps (driver.w_eps) where the brake may be commanded;
- M2's velocity, logged and the sim's filtered;
- vertical lines: the command, the hardware's k_real, the sim's brake request (down) or
  release request (up).

The title gives both times and the issue's criterion (crossvalidate.within).
"""

import math
import os

import numpy as np

POST_S = 0.06     # [s] shown after the later brake command
NO_TIME_S = 0.25  # [s] shown after the command when neither side commanded the brake
MIN_SPAN = 1.0    # [rad, rad/s] least span of an axis


def plot_shifts(log, events, segs, traces, shifts: list[dict], filt: list[dict], w_eps: float,
                ratios: tuple[float, float], out_dir: str, controller: str) -> list[str]:
    """Write one PNG per shift into out_dir (created); return the paths, in shift order.
    ratios: the profile's (R1, R2). OSError where out_dir cannot be made or written."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    from .crossvalidate import (DOWN_ABS_MS, DOWN_REL, UP_ABS_MS, hardware_ms, name_of,
                                within)
    from .validate import LEAD_S, m1_velocity_from_angles
    os.makedirs(out_dir, exist_ok=True)
    t = log.t
    w1_hw = np.where(log.glitch, np.nan, log.m1_velocity)
    w1_out = m1_velocity_from_angles(log, *ratios)
    stem = name_of(log.source)
    files = []
    for k, (e, s) in enumerate(zip(events, shifts)):
        si = s['segment']
        seg, tr, f = segs[si], traces[si], filt[si]
        t_cmd = t[e.index]
        hw = hardware_ms(s)
        sim = s['sim_ms']
        marks = [x for x in (hw, sim) if x is not None and math.isfinite(x)]
        t_hi = t_cmd + (max(marks) / 1e3 + POST_S if marks else NO_TIME_S)
        t_lo = max(t[seg.start], t_cmd - LEAD_S)
        t_hi = min(t_hi, t[seg.end - 1])
        lw = (t >= t_lo) & (t <= t_hi)
        ls = (tr.t >= t_lo) & (tr.t <= t_hi)
        x_hw, x_sim = (t[lw] - t_cmd) * 1e3, (tr.t[ls] - t_cmd) * 1e3
        fig, ax = plt.subplots(3, 1, figsize=(8.0, 7.0), sharex=True)
        q_sim = tr.qo - tr.qo[0] + log.output_position[seg.start]
        ax[0].plot(x_hw, log.output_position[lw], color='0.25', lw=1.2, label='hardware a')
        ax[0].plot(x_sim, q_sim[ls], color='C1', lw=1.0, label='sim')
        surface = seg.environment.get('position') if seg.environment else None
        if surface is not None and math.isfinite(surface):
            ax[0].axhline(surface, color='C2', lw=0.8, ls=':',
                          label=f'surface (inferred, {seg.environment.get("type", "")})')
        ax[0].set_ylabel('output angle [rad]')
        ax[1].axhspan(-w_eps, w_eps, color='C2', alpha=0.12, lw=0,
                      label=f'|w1| < w_eps ({w_eps:g} rad/s)')
        ax[1].plot(x_hw, w1_hw[lw], color='0.25', lw=1.2, label='hardware (filtered, logged)')
        ax[1].plot(x_hw, w1_out[lw], color='C0', lw=0.7, alpha=0.8,
                   label='hardware (R1 (da - w2/R2), from the angles)')
        ax[1].plot(x_sim, f['w1'][ls], color='C1', lw=1.0, label='sim (same filter)')
        ax[1].plot(x_sim, tr.w1[ls], color='C1', lw=0.5, alpha=0.5, label='sim (true)')
        ax[1].set_ylabel('M1 velocity [rad/s]')
        ax[2].plot(x_hw, log.m2_velocity[lw], color='0.25', lw=1.2, label='hardware')
        ax[2].plot(x_sim, f['w2'][ls], color='C1', lw=1.0, label='sim')
        ax[2].set_ylabel('M2 velocity [rad/s]')
        ax[2].set_xlabel('time from the command [ms]')
        down = s['direction'] == 'down'
        for a in ax:
            lo, hi = a.get_ylim()
            if hi - lo < MIN_SPAN:         # a motor at rest: no axis of 1e-25 rad/s
                mid = 0.5 * (lo + hi)
                a.set_ylim(mid - 0.5 * MIN_SPAN, mid + 0.5 * MIN_SPAN)
            a.axvline(0.0, color='k', lw=0.8)
            if hw is not None and math.isfinite(hw):
                a.axvline(hw, color='0.25', lw=0.8, ls='--')
            if sim is not None:
                a.axvline(sim, color='C1', lw=0.8, ls='--')
            a.grid(alpha=0.3)
            a.legend(fontsize=7, loc='best')
        ok = within(s)
        verdict = {True: 'within', False: 'OUTSIDE', None: 'not judged'}[ok]
        crit = (f'{DOWN_REL:.0%} or {DOWN_ABS_MS:g} ms' if down else f'{UP_ABS_MS:g} ms')
        ax[0].set_title(
            f'{stem} t={t_cmd:.3f} s, {s["direction"]} ({controller}):\nhardware '
            f'{"-" if hw is None else f"{hw:.1f}"} ms (k_real, dashed grey), sim '
            f'{"-" if sim is None else f"{sim:.1f}"} ms (brake '
            f'{"request" if down else "release"}, dashed orange): {verdict} ({crit})',
            fontsize=8)
        fig.tight_layout()
        path = os.path.join(out_dir, f'{stem}_shift{k:02d}_{s["direction"]}_{t_cmd:.2f}s.png')
        fig.savefig(path, dpi=90)
        plt.close(fig)
        files.append(path)
    return files
