"""The M1-port torque residual (pure): does each motor give the torque the driver commanded?

The generalised momentum of the M1 coordinate, p = I1*w1 - (R2/R1)*I2*w2 (row 2 of H*w, seed
eq. f2), changes only by tau1 - (R2/R1)*tau2 - b1*w1 + (R2/R1)*b2*w2: an output contact or
impact (row 1 of B) cannot excite it. Over two windows of TORQUE_RESIDUAL_WINDOW in HS and
SYNCHRONIZING (brake open, not requested) its mismatch / window > driver.torque_fault_threshold
means a motor does not give the commanded torque: M1 (residual ~ -tau1) -> "M2 holds", M2
(~ +(R2/R1)*tau2) -> fail-safe.

Computed at the angle level: Q = I1*theta1 - (R2/R1)*I2*theta2 is the integral of p, so the
second difference of Q over two windows of m samples equals the double integral of the M1-port
torque F, which the driver knows from the torques it commanded (held over each period) and the
encoder increments (damping): no velocity estimate, hence no lag and no drive velocity noise;
quantisation gives (R2/R1)*I2*q*few / (mT)^2 ~ 2e-3 N*m for 2000-count encoders and m*T = 10 ms.

Dry friction (plant.m*_coulomb_friction / m*_static_friction) adds an unknown torque to the port:
up to the breakaway level of M1 and (R2/R1) times that of M2 while a rotor sticks, whose share
the encoders cannot tell. A residual is a fault only beyond threshold + that band
(`friction_band`): with the real prototype's M2 held by its gearbox in HS (static ~0.03 N*m,
x20 at the port) the check then catches only a loss larger than the band, and says so. A rotor
that slides (turned more than SLIDE_SPEED over the period) has its Coulomb friction of known
sign in F: -c1 sgn(w1) + (R2/R1) c2 sgn(w2). Left out, a sliding M2 alone (the authors'
nullspace motion in HS, M2 at 640 rad/s) put 20 x 0.028 = 0.57 N*m at the port, within 3 % of
the band: the replay of nullspace_no1 faulted on it. No dry friction (the seed table): band 0,
no Coulomb term, the check as before.
"""
from __future__ import annotations

import math

from .constants import (FAULT_M1_TORQUE_LOST, FAULT_M2_TORQUE_LOST, FAULT_TORQUE_LOST,
                        PHASE_HIGH_SPEED, PHASE_SYNCHRONIZING, REACTION_FAIL_SAFE,
                        REACTION_M2_HOLDS)

__all__ = ['TorqueResidual', 'TORQUE_RESIDUAL_WINDOW', 'near_envelope']

# Half window of the M1-port torque residual [s] (two of them: 20 ms): long enough that encoder
# quantisation stays well below the threshold, short enough to catch a lost motor in ~10 ms.
TORQUE_RESIDUAL_WINDOW = 0.010
# [rad/s] a rotor that turned faster than this over a period slides: its Coulomb friction has the
# sign of its motion (module doc); ~3 encoder counts per ms, well above quantisation
SLIDE_SPEED = 10.0


def near_envelope(tau: float, w: float, stall: float, no_load: float) -> bool:
    """tau drives (same sign as w) above 90 % of the linear envelope at |w|."""
    return tau * w > 0.0 and abs(tau) > 0.9 * stall * (1.0 - abs(w) / no_load)


# efforts remembered by the feedback sequence they answer (the drive applies one a few periods
# late at most: controller.EFFORT_LAG_MAX resets the residual beyond that)
_APPLIED_RING = 16


class TorqueResidual:
    """The residual observer (module doc). The controller tells it the torques it commanded for
    the interval that ends at the next sample (`commanded`, with the sequence the effort
    answers), and with each sample which of those efforts the drive applied over the interval
    that sample closes (`applied`: its effort_sequence); the feedback monitor feeds it accepted
    consecutive samples (`update`) and resets it on gaps (`reset`). A residual beyond the
    threshold calls on_fault(reason, reaction, fault_code).

    Why `applied`: a realtime drive applies an effort one or two periods after the sample it
    answers, depending on when it arrives; with the commanded torque changing, integrating the
    newest command instead of the applied one gives a residual of the torque step (seen as
    spurious M2_TORQUE_LOST faults in a soak with a new command every 20 ms). In lockstep the
    applied effort is always the newest, so nothing changes there."""

    def __init__(self, plant, on_fault):
        self.plant = plant
        self._on_fault = on_fault
        self._p = [0.0] * 3
        self._f = [0.0] * 3
        self._n = 0
        self._mom = self._int = 0.0
        self.threshold = 0.0
        self.friction_band = 0.0       # [N*m] dry friction the port may carry (module doc)
        self._c1 = self._c2 = 0.0      # [N*m] Coulomb friction of M1, of M2 at the port
        self._period = 1e-3
        self.value = math.nan          # last residual [N*m]
        # torques commanded for the interval that ends at the next sample
        self.tau1 = 0.0
        self.tau2 = 0.0
        self.torque_on = False
        self._ring_seq = [-1] * _APPLIED_RING     # the commanded torques by answered sequence
        self._ring = [(0.0, 0.0, False)] * _APPLIED_RING

    def set_params(self, drv) -> None:
        self.threshold = drv.torque_fault_threshold
        p = self.plant
        self.friction_band = (max(p.m1_coulomb_friction, p.m1_static_friction) +
                              p.r2 / p.r1 * max(p.m2_coulomb_friction, p.m2_static_friction))
        self._c1, self._c2 = p.m1_coulomb_friction, p.r2 / p.r1 * p.m2_coulomb_friction
        self._period = 1.0 / drv.control_rate
        n = 2 * max(1, int(round(TORQUE_RESIDUAL_WINDOW * drv.control_rate))) + 1
        if n != len(self._p):
            self._p = [0.0] * n
            self._f = [0.0] * n
        self._n = 0

    def reset(self) -> None:
        self._n = 0

    def commanded(self, tau1: float, tau2: float, torque_on: bool, sequence: int = -1) -> None:
        """The torques of the effort answering feedback `sequence` (-1: not known)."""
        self.tau1, self.tau2, self.torque_on = tau1, tau2, torque_on
        if sequence >= 0:
            i = sequence % _APPLIED_RING
            self._ring_seq[i] = sequence
            self._ring[i] = (tau1, tau2, torque_on)

    def applied(self, effort_sequence) -> None:
        """The drive's effort_sequence of the sample about to be fed (None: not reported: the
        newest command is taken as applied). An effort this observer was not told about (its
        torques unknown) restarts the windows."""
        if effort_sequence is None or effort_sequence < 0:
            return
        i = effort_sequence % _APPLIED_RING
        if self._ring_seq[i] == effort_sequence:
            self.tau1, self.tau2, self.torque_on = self._ring[i]
        else:
            self._n = 0
            self.torque_on = False

    def update(self, phase: int, q1: float, q2: float, dq1: float, dq2: float, dt: float,
               w1: float, w2: float) -> None:
        """One accepted sample: angles q1, q2 [rad], their increments since the last sample,
        the sample period dt [s], and the velocity estimates w1, w2 of the previous sample."""
        p = self.plant
        if not (self.torque_on and phase in (PHASE_HIGH_SPEED, PHASE_SYNCHRONIZING)
                and self.threshold > 0.0 and dt > 0.0) or \
                near_envelope(self.tau1, w1, p.m1_stall_torque, p.m1_no_load_speed) or \
                near_envelope(self.tau2, w2, p.m2_stall_torque, p.m2_no_load_speed):
            # (a drive rightly gives less than commanded where its torque-speed envelope,
            # evaluated at its own speed during the period, binds: not a lost motor)
            self._n = 0
            return
        k = p.r2 / p.r1
        q_m = p.i1 * q1 - k * p.i2 * q2
        f = (self.tau1 - k * self.tau2) * dt - p.b1 * dq1 + k * p.b2 * dq2
        if self._c1 or self._c2:
            s = SLIDE_SPEED * dt           # sliding rotors' Coulomb friction (module doc)
            if dq1 > s:
                f -= self._c1 * dt
            elif dq1 < -s:
                f += self._c1 * dt
            if dq2 > s:
                f += self._c2 * dt
            elif dq2 < -s:
                f -= self._c2 * dt
        size = len(self._p)                # 2m + 1
        if self._n == 0:
            self._mom = 0.0                # integral of F since the window origin [N*m*s]
            self._int = 0.0                # its integral [N*m*s^2]
        else:
            self._int += dt * (self._mom + 0.5 * f)
            self._mom += f
        i = self._n % size
        self._p[i] = q_m
        self._f[i] = self._int
        self._n += 1
        if self._n < size:
            return
        m = (size - 1) // 2
        i1 = (self._n - 1 - m) % size
        i2 = self._n % size                # oldest = 2m samples back
        d2q = q_m - 2.0 * self._p[i1] + self._p[i2]
        d2s = self._int - 2.0 * self._f[i1] + self._f[i2]
        w = m * self._period
        r = (d2q - d2s) / (w * w)
        self.value = r
        if abs(r) > self.threshold + self.friction_band:
            self._report(r, w, k)

    def _report(self, r: float, w: float, k: float) -> None:
        # which motor: a lost tau1 gives r ~ -tau1*x, a lost tau2 r ~ +(R2/R1)*tau2*x with
        # 0 < x <= 1 (the share of the windows since the loss): the motor for which x is in
        # (0, 1.2] (the larger torque if both); neither: unknown -> fail-safe
        t1, t2 = -self.tau1, k * self.tau2
        x1 = r / t1 if t1 != 0.0 else -1.0
        x2 = r / t2 if t2 != 0.0 else -1.0
        ok1, ok2 = 0.0 < x1 <= 1.2, 0.0 < x2 <= 1.2
        if ok1 and ok2:
            ok1 = abs(t1) >= abs(t2)
            ok2 = not ok1
        which = 'M1' if ok1 else ('M2' if ok2 else 'M1 or M2')
        code = FAULT_M1_TORQUE_LOST if ok1 else (FAULT_M2_TORQUE_LOST if ok2 else
                                                 FAULT_TORQUE_LOST)
        self._on_fault(f'{which} does not give its torque: M1-port torque residual '
                       f'{r:+.4f} N*m over {2e3 * w:.0f} ms (torque_fault_threshold '
                       f'{self.threshold:g} N*m'
                       f'{f" + dry friction {self.friction_band:.3g}" if self.friction_band else ""}'
                       f'; commanded tau1 {self.tau1:+.4f}, tau2 '
                       f'{self.tau2:+.4f} N*m)',
                       REACTION_M2_HOLDS if ok1 else REACTION_FAIL_SAFE, code)
