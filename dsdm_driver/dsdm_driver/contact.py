"""Encoder-based contact detector for the contact-triggered down-shift (pure, no ROS).

The seed's experiments: "contact detection is done based on encoder measurements and triggers
automatically the down-shift commands". The detector sees only what the encoders give (the
output velocity w_o = w1/R1 + w2/R2 from the drive's motor velocity estimates) plus the motor
torques the driver itself commanded; it never sees the simulator's truth.

Test (a model-based velocity-drop residual):
    over the last `window` seconds (N samples), with v = w_o and
    dv_pred = sum of the model's free-motion output acceleration (eq. f2, tau_o = 0, with the
              torques commanded in each interval) times the interval,
    residual r = (v_now - v_then) - dv_pred
    contact  <=>  |v_then| >= min_speed  and  sign(v_then) * r <= -velocity_drop

i.e. the output lost more than `velocity_drop` [rad/s] of speed in the direction of motion
within the window beyond what the commanded torques explain. Subtracting the model's prediction
is what makes it better than a plain velocity-drop test: a high-level controller that brakes on
purpose (negative tau_d) does not trigger it, and an accelerating actuator that hits an object
triggers it as early as a coasting one. Defaults (driver.contact_*): 0.5 rad/s within 4 ms,
armed above 0.3 rad/s. Encoder quantisation (2000 ticks/turn, 1 kHz finite differences) puts
~0.14 rad/s of noise on w_o through M1, so 0.5 rad/s keeps a 3x margin against false alarms,
while a stiff contact removes several rad/s within one period and is seen on the first sample
after it (a compliant one after the spring force has eaten 0.5 rad/s, which is what the
down-shift needs anyway). Memory is a preallocated ring; update() allocates nothing.
"""
from __future__ import annotations

import math

__all__ = ['ContactDetector', 'window_samples']


def window_samples(window_s: float, rate_hz: float) -> int:
    """Number of sample intervals spanning `window_s` at `rate_hz` (at least 1)."""
    return max(1, int(round(window_s * rate_hz)))


class ContactDetector:
    """Model-based velocity-drop residual over a window of N samples (see module doc)."""

    __slots__ = ('n', 'velocity_drop', 'min_speed', '_v', '_p', '_idx', '_count', '_cum',
                 '_last_t', 'residual', 'fired')

    def __init__(self, n_samples: int, velocity_drop: float, min_speed: float):
        self.n = 1
        self.velocity_drop = velocity_drop
        self.min_speed = min_speed
        self.residual = math.nan      # last residual sign(v_then)*r [rad/s] (diagnostics)
        self.fired = False            # last update() result
        self.resize(n_samples)

    def resize(self, n_samples: int) -> None:
        """Change the window length (allocates; call on parameter changes only)."""
        self.n = max(1, int(n_samples))
        self._v = [0.0] * (self.n + 1)
        self._p = [0.0] * (self.n + 1)
        self.reset()

    def set_thresholds(self, velocity_drop: float, min_speed: float) -> None:
        self.velocity_drop = velocity_drop
        self.min_speed = min_speed

    def reset(self) -> None:
        """Forget the history (after a shift or a gap): the test re-arms after N samples."""
        self._idx = 0
        self._count = 0
        self._cum = 0.0
        self._last_t = math.nan
        self.residual = math.nan
        self.fired = False

    def update(self, t: float, output_velocity: float, predicted_accel: float) -> bool:
        """Add the sample (t, w_o); `predicted_accel` [rad/s^2] is the model's output
        acceleration over the interval that ends at t (commanded torques, no contact).
        Returns True when the residual test fires on this sample."""
        if self._count:
            dt = t - self._last_t
            if dt > 0.0:
                self._cum += predicted_accel * dt
        self._last_t = t
        size = self.n + 1
        i = self._idx
        self._v[i] = output_velocity
        self._p[i] = self._cum
        self._idx = (i + 1) % size
        if self._count < size:
            self._count += 1
        if self._count < size:
            self.fired = False
            return False
        j = self._idx            # oldest sample = the one written N samples ago
        v_then = self._v[j]
        r = (output_velocity - v_then) - (self._cum - self._p[j])
        s = 1.0 if v_then >= 0.0 else -1.0
        self.residual = s * r
        self.fired = abs(v_then) >= self.min_speed and self.residual <= -self.velocity_drop
        return self.fired
