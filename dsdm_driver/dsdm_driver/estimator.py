"""Motor velocity from the encoder counts, robust to sensor noise (pure, no ROS, plain floats).

Why the driver estimates the velocity itself: the drive's velocity field (ActuatorFeedback
m*_velocity) may carry noise the encoder angles do not have (sim.velocity_noise, a drive's own
estimator), and with count jitter (sim.encoder_noise_ticks) a one-period finite difference of a
2000-tick encoder at 1 kHz moves in steps of one tick per period = 2*pi/2000*1000 = 3.14 rad/s,
up to (1 + 2N) ticks per period with +-N ticks of jitter: 9.4 rad/s for N = 1, about w_eps
(10 rad/s) itself. Decisions on |w1| < w_eps taken on such a signal chatter (the brake request
was withdrawn and re-issued every few periods and the shift never completed), and a contact
detector fed with it fires on noise.

One `VelocityEstimator` per motor, with q = 2*pi/ticks (one count [rad]), T the sample period
(from the sequence numbers: `dt` = (sequence difference) / control_rate) and N =
driver.encoder_noise_ticks (the count jitter the encoder is specified with):

    fd     = (theta_k - theta_prev) / dt            finite difference of the encoder angles
    v      = clamp(v_drive, fd - q/dt, fd + q/dt)   the drive's velocity where it agrees with
                                                    the encoders to their resolution (one
                                                    count, floor quantisation), else the
                                                    nearest value that does: drive velocity
                                                    noise is bounded by one count per period
    band   = (1 + 2N) * q / dt                      what quantisation and jitter (+-N at each
                                                    end) can put on fd
    w_hat  = v                        if N == 0 or |v - w_hat| > band   (a change larger than
                                                    the encoders' noise: followed at once)
           = w_hat + beta*(v - w_hat) otherwise, beta = 1/(1 + N)

With N = 0 (an ideal encoder) the estimate is the drive's velocity clamped into the encoder's
resolution, i.e. exactly the drive's velocity when the two agree. With N >= 1 the first-order
smoothing divides the jitter's variance by (2 - beta)/beta = 3 (N = 1; ~1 ms of lag) while any
real change beyond the band (an impact: tens of rad/s within a period) goes through in the same
sample. Measured on stiff_object and fixed_ground, 20 seeds each (test_faults_noise.py and
FAULTS.md): with sim.encoder_noise_ticks 1 the brake request never chatters with N = 1 (40/40),
while N = 0 withdrew it once or twice in 21/40 runs.

`v` (before the smoothing: no lag, within one count of the encoders) is kept as well, for the
contact detector: its threshold covers the band (controller.contact_drop_floor) and its
model-based prediction has no lag, so it compares against `v`; against the smoothed estimate,
which lags N periods while the band holds it and none when a change goes through at once, every
change of acceleration left a residual (false contacts under abrupt torque reversals: 15 per
minute with 0.6 of M1's limit reversed every 20 ms on a joint with R1 = 30).

Plausibility (`plausible`): a sample whose angle deviates from the prediction
theta_prev + w_hat*dt by more than driver.encoder_jump_ticks counts (per period the sample
spans: after a gap of k periods, k times that) is impossible for the motor
(the default, 200 counts = 0.63 rad in 1 ms, is more than M1 turns in one period at its no-load
speed, 178 counts): an encoder glitch. The caller rejects the whole sample (the estimator keeps
its state) and faults after driver.max_rejected_samples such samples within a second. A jump
that persists (the next sample continues the rejected one: `follows_raw`, counts lost or gained
for good) is re-based (`rebase`): the velocity stays continuous, the angle takes the offset.
Stuck encoder (`stuck`): the bridge repeats a reading (angle and drive velocity bit-identical to
the previous sample) while that velocity says the motor turns by two counts or more per period:
a live encoder cannot do that.

update() allocates nothing that lives on; tests in test_faults_noise.py.
"""
from __future__ import annotations

import math

__all__ = ['VelocityEstimator', 'velocity_quantum']

TWO_PI = 2.0 * math.pi


def velocity_quantum(ticks_per_turn: int, rate_hz: float) -> float:
    """One encoder count per sample period [rad/s]: the resolution of a one-period finite
    difference (3.14 rad/s for 2000 counts at 1 kHz)."""
    return TWO_PI / ticks_per_turn * rate_hz


class VelocityEstimator:
    """Velocity of one motor from its encoder angle and the drive's velocity (module doc)."""

    __slots__ = ('q', 'noise_ticks', 'jump', 'beta', 'valid', 'theta', 'w', 'v', 'v_raw',
                 'theta_raw', 'resets')

    def __init__(self, ticks_per_turn: int, noise_ticks: int = 0, jump_ticks: int = 200):
        self.q = TWO_PI / ticks_per_turn
        self.noise_ticks = 0
        self.jump = 0.0
        self.beta = 1.0
        self.set_params(noise_ticks, jump_ticks)
        self.resets = 0            # samples followed at once (beyond the band; diagnostics)
        self.reset()

    def set_params(self, noise_ticks: int, jump_ticks: int) -> None:
        self.noise_ticks = int(noise_ticks)
        self.jump = float(jump_ticks) * self.q
        self.beta = 1.0 / (1.0 + self.noise_ticks)

    def reset(self) -> None:
        """Forget the history: the next sample starts the estimate (from the drive's velocity)."""
        self.valid = False
        self.theta = 0.0
        self.w = 0.0
        self.v = 0.0               # the last sample's velocity before the smoothing (`v`)
        self.v_raw = math.nan
        self.theta_raw = math.nan

    def deviation(self, theta: float, dt: float, periods: float = 1.0,
                  v_end: float = math.nan) -> float:
        """[rad] theta minus its prediction dt after the estimate. Over one period the
        prediction is the estimate's velocity; after a gap (periods > 1) with the sample's own
        velocity v_end, the mean of the two (the trapezoid: exact for a constant
        acceleration; over a gap of 0.33 s, a DDS stall here, M2 changes speed by hundreds of
        rad/s, and a constant-velocity prediction is off by tens of thousands of counts)."""
        w = self.w if periods <= 1.0 or v_end != v_end else 0.5 * (self.w + v_end)
        return theta - (self.theta + w * dt)

    def plausible(self, theta: float, dt: float, periods: float = 1.0,
                  v_end: float = math.nan) -> bool:
        """False when theta deviates from the prediction (deviation()) by more than
        encoder_jump_ticks per sample period it spans (`periods` = dt / T: after a gap of k
        periods the motor may have changed speed k times as long)."""
        if not self.valid:
            return True
        return abs(self.deviation(theta, dt, periods, v_end)) <= self.jump * max(1.0, periods)

    def stuck(self, theta: float, v_drive: float, dt: float) -> bool:
        """True when the reading repeats the previous one exactly while its velocity says the
        motor turns by two counts or more per period (a frozen encoder interface)."""
        return (theta == self.theta_raw and v_drive == self.v_raw and
                abs(v_drive) * dt >= 2.0 * self.q)

    def follows_raw(self, theta: float, dt: float, periods: float = 1.0) -> bool:
        """True when theta continues the previous raw reading (dt [s] after it) within
        encoder_jump_ticks per period: after a rejected jump, the new count offset persists."""
        return theta == theta and abs(theta - (self.theta_raw + self.w * dt)) <= \
            self.jump * max(1.0, periods)

    def rebase(self) -> float:
        """Take the previous raw reading as the new reference (a persistent count offset);
        returns the offset [rad] applied to the reference."""
        off = self.theta_raw - self.theta
        self.theta = self.theta_raw
        return off

    def note_raw(self, theta: float, v_drive: float) -> None:
        """Remember the raw reading (for stuck()), also for samples that are rejected."""
        self.theta_raw = theta
        self.v_raw = v_drive

    def update(self, theta: float, v_drive: float, dt: float) -> float:
        """Add an accepted sample taken dt [s] after the previous accepted one; returns the
        estimate [rad/s]."""
        if not self.valid or not dt > 0.0:
            self.valid = True
            self.theta = theta
            self.w = self.v = v_drive if v_drive == v_drive else 0.0
            return self.w
        fd = (theta - self.theta) / dt
        band = (1 + 2 * self.noise_ticks) * self.q / dt
        cb = self.q / dt
        v = v_drive
        if not v == v:             # NaN velocity field: the encoders alone
            v = fd
        elif v > fd + cb:
            v = fd + cb
        elif v < fd - cb:
            v = fd - cb
        self.v = v
        w = self.w
        if self.beta >= 1.0 or abs(v - w) > band:
            if self.beta < 1.0:
                self.resets += 1
            w = v
        else:
            w += self.beta * (v - w)
        self.w = w
        self.theta = theta
        return w
