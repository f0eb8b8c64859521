"""The DSDM model of the seed paper (§Modeling), once: the driver controls with it, the sim
integrates it, the tests check it. Pure Python on floats (numpy only for the matrix views).

Signals and units (SI; README, "Topics and messages"):
    w_o  output velocity [rad/s]         w1, w2  M1 / M2 rotor velocity, motor side [rad/s]
    tau1, tau2  motor electromagnetic torques, motor side [N*m]
    tau_o  external torque on the output [N*m]; p_o  output impulse  = integral tau_o dt [N*m*s]
    State vector w = [w_o, w1]; w2 follows from the kinematics (eq. kinematic):
        w1/R1 + w2/R2 = w_o   =>   w2 = R2*(w_o - w1/R1)
    Static relation (eq. static): R1*tau1 = R2*tau2 = -tau_o.

Modes (dsdm_msgs/msg/Command.msg; the seed's k labels are swapped in its sub-section titles):
    HIGH_SPEED (HS, brake open, 2 DoF):  H*dw/dt = -D*w + B*[tau1, tau2, tau_o]   (eq. f2)
    HIGH_FORCE (HF, brake closed, 1 DoF): (I_o + R2^2 I2)*dw_o/dt
                                              = -(b_o + R2^2 b2)*w_o + R2*tau2 + tau_o  (eq. f1)
Jump maps: brake lock h_d (eq. downshiftmap_nonideal / _ideal), release h_u (eq. upshiftmap),
contact impulse h2 in HS (eq. h2, simplified eq. hfimp) and h1 in HF (eq. h1).
"""
from __future__ import annotations

import math

import numpy as np

from .constants import MODE_HIGH_FORCE, MODE_HIGH_SPEED
from .params import PlantParams

__all__ = ['DsdmModel', 'saturate_motor_torque', 'MODE_HIGH_SPEED', 'MODE_HIGH_FORCE']


def saturate_motor_torque(tau: float, w: float, stall: float, no_load: float) -> float:
    """Clip a motor torque into the linear torque-speed envelope of a DC motor.

    Driving (tau and w of the same sign) the motor can give at most
    stall*(1 - |w|/no_load) (0 beyond the no-load speed); braking (opposite signs, or w = 0) it
    can give up to the stall torque. Returns the clipped torque (the sign of tau is kept).
    """
    if tau != tau:  # NaN: the drive applies nothing
        return 0.0
    if tau * w > 0.0:
        limit = stall * (1.0 - abs(w) / no_load)
        if limit < 0.0:
            limit = 0.0
    else:
        limit = stall
    if tau > limit:
        return limit
    if tau < -limit:
        return -limit
    return tau


class DsdmModel:
    """Equations of the seed for one parameter set; constants are computed once.

    Matrix views (`H`, `D`, `B`) are numpy arrays for tests and analysis; the `*_accel` methods
    are the scalar closed forms the 1 kHz paths use (2x2 inverse written out).
    """

    def __init__(self, p: PlantParams):
        self.p = p
        r1, r2 = p.r1, p.r2
        self.r1, self.r2 = r1, r2
        k = r2 / r1
        # H (eq. H): generalized inertia of [w_o, w1]
        self.h11 = p.io + r2 * r2 * p.i2
        self.h12 = -(r2 * r2 / r1) * p.i2
        self.h22 = p.i1 + k * k * p.i2
        # D (eq. D): damping
        self.d11 = p.bo + r2 * r2 * p.b2
        self.d12 = -(r2 * r2 / r1) * p.b2
        self.d22 = p.b1 + k * k * p.b2
        # H^-1 written out
        det = self.h11 * self.h22 - self.h12 * self.h12
        self.hdet = det
        self.hi11 = self.h22 / det
        self.hi12 = -self.h12 / det
        self.hi22 = self.h11 / det
        # HF (eq. f1): 1-DoF inertia and damping at the output
        self.i_hf = p.io + r2 * r2 * p.i2
        self.b_hf = p.bo + r2 * r2 * p.b2
        # nullspace projection (eq. dyn_null_proj): [tau1, tau2] = [I1, -(R2/R1) I2] * u
        self.null1 = p.i1
        self.null2 = -k * p.i2
        # eq. downshiftmap_nonideal: w_o+ = w_o- - w1-/(R1*(I_o/(I2 R2^2) + 1))
        self.lock_gain = 1.0 / (r1 * (p.io / (p.i2 * r2 * r2) + 1.0))
        # preparation set-point (seed §Synchronization): w1_d = -R1 p_o/(I_o + I1 R1^2)
        self.prep_gain = -r1 / (p.io + p.i1 * r1 * r1)

    # ---- matrix views (eq. f2) --------------------------------------------------------
    @property
    def H(self) -> np.ndarray:
        return np.array([[self.h11, self.h12], [self.h12, self.h22]])

    @property
    def D(self) -> np.ndarray:
        return np.array([[self.d11, self.d12], [self.d12, self.d22]])

    @property
    def B(self) -> np.ndarray:
        k = self.r2 / self.r1
        return np.array([[0.0, self.r2, 1.0], [1.0, -k, 0.0]])

    def hs_dynamics(self, w, tau) -> np.ndarray:
        """eq. f2: dw/dt = -H^-1 D w + H^-1 B tau, with w = [w_o, w1], tau = [tau1, tau2, tau_o]."""
        w = np.asarray(w, dtype=float)
        tau = np.asarray(tau, dtype=float)
        return np.linalg.solve(self.H, -self.D @ w + self.B @ tau)

    def hf_dynamics(self, w, tau) -> np.ndarray:
        """eq. f1: [dw_o/dt, 0] with M1 locked (tau1 is taken by the brake)."""
        return np.array([self.hf_accel(float(w[0]), float(tau[1]), float(tau[2])), 0.0])

    # ---- scalar closed forms ------------------------------------------------------------
    def hs_accel(self, w_o: float, w1: float, tau1: float, tau2: float, tau_o: float):
        """eq. f2 as (dw_o/dt, dw1/dt)."""
        k = self.r2 / self.r1
        f_o = -self.d11 * w_o - self.d12 * w1 + self.r2 * tau2 + tau_o
        f_1 = -self.d12 * w_o - self.d22 * w1 + tau1 - k * tau2
        return (self.hi11 * f_o + self.hi12 * f_1, self.hi12 * f_o + self.hi22 * f_1)

    def hf_accel(self, w_o: float, tau2: float, tau_o: float) -> float:
        """eq. f1: dw_o/dt in HF."""
        return (-self.b_hf * w_o + self.r2 * tau2 + tau_o) / self.i_hf

    def brake_reaction(self, w_o: float, tau1: float, tau2: float, tau_o: float) -> float:
        """Torque the locked brake must apply on M1 [N*m] to keep w1 = 0 (HF, w1 = 0).

        From the second row of eq. f2 with dw1/dt = 0 and dw_o/dt from eq. f1:
        tau_b = h12*dw_o/dt + d12*w_o - tau1 + (R2/R1)*tau2.
        """
        a_o = self.hf_accel(w_o, tau2, tau_o)
        return self.h12 * a_o + self.d12 * w_o - tau1 + (self.r2 / self.r1) * tau2

    def output_held_accel(self, w1: float, tau1: float, tau2: float) -> float:
        """dw1/dt while the output is held still (rigid contact, w_o = 0, brake open): the second
        row of eq. f2 with w_o = dw_o/dt = 0,  (I1 + (R2/R1)^2 I2)*dw1/dt = -d22*w1 + tau1
        - (R2/R1)*tau2. tau1 includes any torque acting at the M1 port (e.g. brake friction)."""
        return (-self.d22 * w1 + tau1 - (self.r2 / self.r1) * tau2) / self.h22

    def output_held_reaction(self, w1: float, tau1: float, tau2: float,
                             tau_ext: float = 0.0) -> float:
        """Torque [N*m] a rigid contact must apply on the output to keep w_o = 0 (brake open),
        with tau_ext any other external torque on the output. From the first row of eq. f2 with
        w_o = dw_o/dt = 0:  tau_c = h12*dw1/dt + d12*w1 - R2*tau2 - tau_ext."""
        a1 = self.output_held_accel(w1, tau1, tau2)
        return self.h12 * a1 + self.d12 * w1 - self.r2 * tau2 - tau_ext

    def output_impulse_for(self, dw_o: float, locked: bool) -> float:
        """Output impulse p_o [N*m*s] that changes w_o by dw_o: the inverse of eq. h2 (brake open,
        p_o = dw_o/(H^-1)_11) or of eq. h1 (brake locked, p_o = (I_o + R2^2 I2)*dw_o)."""
        return dw_o * self.i_hf if locked else dw_o / self.hi11

    def with_output_load(self, inertia: float, damping: float = 0.0) -> 'DsdmModel':
        """The same actuator rigidly carrying a load at its output (e.g. a pushed object):
        I_o -> I_o + inertia, b_o -> b_o + damping; every equation above then holds as is."""
        return DsdmModel(self.p.replace(io=self.p.io + inertia, bo=self.p.bo + damping))

    # ---- kinematics -----------------------------------------------------------------------
    def w2(self, w_o: float, w1: float) -> float:
        """eq. kinematic solved for w2."""
        return self.r2 * (w_o - w1 / self.r1)

    def output_velocity(self, w1: float, w2: float) -> float:
        """eq. kinematic: w_o = w1/R1 + w2/R2 (also q_o from the two motor angles)."""
        return w1 / self.r1 + w2 / self.r2

    # ---- jump maps --------------------------------------------------------------------------
    def h_d(self, w_o: float, w1: float):
        """Brake lock (down-shift HS->HF), eq. downshiftmap_nonideal; identity on w_o if w1 = 0
        (eq. downshiftmap_ideal). Exact: the brake impulse acts on the w1 coordinate only, so
        the first row of H*w is conserved."""
        return (w_o - w1 * self.lock_gain, 0.0)

    def lock_impulse(self, w_o: float, w1: float) -> float:
        """Angular impulse [N*m*s] the brake applies on M1 when it locks at (w_o, w1)."""
        w_o_plus, _ = self.h_d(w_o, w1)
        return self.h12 * (w_o_plus - w_o) + self.h22 * (0.0 - w1)

    @staticmethod
    def h_u(w_o: float, w1: float):
        """Brake release (up-shift HF->HS), eq. upshiftmap: no jump, M1 starts from rest."""
        return (w_o, 0.0)

    def h2(self, w_o: float, w1: float, p_o: float):
        """Output impulse p_o in HS (brake open), eq. h2: w+ = w- + H^-1 [p_o, 0]."""
        return (w_o + self.hi11 * p_o, w1 + self.hi12 * p_o)

    def h2_simplified(self, w_o: float, w1: float, p_o: float):
        """eq. hfimp, valid when R2^2 I2 >> R1^2 I1: M2 keeps its speed, M1 takes the jump."""
        g = p_o / (self.p.io + self.p.i1 * self.r1 * self.r1)
        return (w_o + g, w1 + self.r1 * g)

    def h1(self, w_o: float, w1: float, p_o: float):
        """Output impulse p_o in HF (brake holds), eq. h1."""
        return (w_o + p_o / self.i_hf, 0.0)

    def delta_w1_impact(self, p_o: float) -> float:
        """eq. dsdm_impact_gen_delta_w1: the jump of w1 at an HS impact (delta w2 = 0)."""
        return self.r1 * p_o / (self.p.io + self.p.i1 * self.r1 * self.r1)

    # ---- nullspace, inertias, preparation ---------------------------------------------------
    def nullspace_torques(self, u: float):
        """eq. prep / dyn_null_proj: motor torques [tau1, tau2] that accelerate w1 at u [rad/s^2]
        and leave dw_o/dt unchanged (H*[0, u] = B*[tau1, tau2, 0])."""
        return (self.null1 * u, self.null2 * u)

    def output_inertia_hs(self) -> float:
        """Output-referred inertia in HS with both motors free: 1/(H^-1)_11
        = I_o + R1^2 I1 * R2^2 I2 / (R1^2 I1 + R2^2 I2)  (seed table: 0.004 kg*m^2)."""
        return 1.0 / self.hi11

    def output_inertia_hf(self) -> float:
        """Output-referred inertia in HF: I_o + R2^2 I2  (seed table: 0.22 kg*m^2)."""
        return self.i_hf

    def output_inertia_m2_held(self) -> float:
        """Output inertia in HS with M2 held still: I_o + R1^2 I1 (eq. dsdm_output_R, k = 1)."""
        return self.p.io + self.p.i1 * self.r1 * self.r1

    def nullspace_output_model(self):
        """(I_T, b_T) of eq. output: the 1-DoF input-output model through M1 and M2."""
        p = self.p
        q = (self.r1 / self.r2) ** 2 * p.i1 / p.i2
        return (p.io + self.r1 ** 2 * p.i1 + q * p.io, p.bo + q * p.bo)

    def preparation_setpoint(self, expected_impulse: float) -> float:
        """w1_d = -R1 p_o/(I_o + I1 R1^2) (seed §Synchronization); NaN/inf impulse -> 0."""
        if not math.isfinite(expected_impulse):
            return 0.0
        return self.prep_gain * expected_impulse

    def kinetic_energy(self, w_o: float, w1: float) -> float:
        """0.5 w^T H w [J] (valid in both modes; w1 = 0 in HF)."""
        return 0.5 * (self.h11 * w_o * w_o + 2.0 * self.h12 * w_o * w1 + self.h22 * w1 * w1)
