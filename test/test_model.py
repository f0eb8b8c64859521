"""The seed's model (dsdm_driver/model.py) against closed forms (issue 3): nullspace, jump maps,
impacts, energy, inertias, and the helper equations the sim adds (held output, loads)."""
import math
import random

import numpy as np
import pytest

from dsdm_driver.model import DsdmModel, saturate_motor_torque
from dsdm_sim_node.sim_params import load_defaults

PP, _, _ = load_defaults()
M = DsdmModel(PP)


def _states(n=200, seed=3):
    rng = random.Random(seed)
    for _ in range(n):
        yield (rng.uniform(-20, 20), rng.uniform(-500, 500), rng.uniform(-0.09, 0.09),
               rng.uniform(-0.03, 0.03), rng.uniform(-5, 5))


def test_matrices_are_the_seed_equations():
    r1, r2, i1, i2, io = PP.r1, PP.r2, PP.i1, PP.i2, PP.io
    H = np.array([[io + r2 ** 2 * i2, -(r2 ** 2 / r1) * i2],
                  [-(r2 ** 2 / r1) * i2, i1 + (r2 / r1) ** 2 * i2]])
    D = np.array([[PP.bo + r2 ** 2 * PP.b2, -(r2 ** 2 / r1) * PP.b2],
                  [-(r2 ** 2 / r1) * PP.b2, PP.b1 + (r2 / r1) ** 2 * PP.b2]])
    B = np.array([[0.0, r2, 1.0], [1.0, -r2 / r1, 0.0]])
    assert np.allclose(M.H, H, rtol=1e-14) and np.allclose(M.D, D, rtol=1e-14)
    assert np.allclose(M.B, B, rtol=1e-14)
    for wo, w1, t1, t2, to in _states(20):
        ref = np.linalg.solve(H, -D @ [wo, w1] + B @ [t1, t2, to])
        got = M.hs_accel(wo, w1, t1, t2, to)
        assert np.allclose(got, ref, rtol=1e-10, atol=1e-9)
        assert np.allclose(M.hs_dynamics([wo, w1], [t1, t2, to]), ref, rtol=1e-12)


def test_nullspace_leaves_output_acceleration_unchanged():
    rng = random.Random(7)
    for wo, w1, t1, t2, to in _states():
        u = rng.uniform(-1e5, 1e5)
        n1, n2 = M.nullspace_torques(u)
        a0, b0 = M.hs_accel(wo, w1, t1, t2, to)
        a1, b1 = M.hs_accel(wo, w1, t1 + n1, t2 + n2, to)
        scale = max(abs(a0), abs(M.hi11 * (PP.r2 * t2 + to)), 1e-300)
        assert abs(a1 - a0) <= 1e-12 * scale, (a0, a1)
        # and it does accelerate M1 by u
        assert b1 - b0 == pytest.approx(u, rel=1e-9)
        # matrix form: H [0, u] = B [n1, n2, 0]
        assert np.allclose(M.H @ [0.0, u], M.B @ [n1, n2, 0.0], rtol=1e-12, atol=1e-15 * abs(u))


def test_lock_map_with_w1_zero_is_identity():
    for wo, *_ in _states(50):
        assert M.h_d(wo, 0.0) == (wo, 0.0)


def test_nonideal_lock_map_is_the_seed_formula_and_conserves_output_momentum():
    r1, r2, i2, io = PP.r1, PP.r2, PP.i2, PP.io
    for wo, w1, *_ in _states(50):
        wo_p, w1_p = M.h_d(wo, w1)
        assert w1_p == 0.0
        assert wo_p == pytest.approx(wo - w1 / (r1 * (io / (i2 * r2 ** 2) + 1.0)), rel=1e-12,
                                     abs=1e-12)
        # the brake impulse acts on M1 only: the first row of H w is conserved
        assert (M.h11 * wo_p) == pytest.approx(M.h11 * wo + M.h12 * w1, rel=1e-12, abs=1e-15)


def test_release_map_has_no_jump():
    assert M.h_u(1.5, 0.0) == (1.5, 0.0)


def test_h2_is_inverse_inertia_times_impulse():
    Hi = np.linalg.inv(M.H)
    for wo, w1, _, _, p in _states(50):
        p *= 1e-2
        got = M.h2(wo, w1, p)
        ref = np.array([wo, w1]) + Hi @ [p, 0.0]
        assert np.allclose(got, ref, rtol=1e-12, atol=1e-12)


def test_h2_reduces_to_the_seed_simplified_form():
    # default prototype (R2^2 I2 / R1^2 I1 = 425): within 0.5 %
    p_o = 0.01
    d_full = np.subtract(M.h2(0.0, 0.0, p_o), (0.0, 0.0))
    d_simple = np.subtract(M.h2_simplified(0.0, 0.0, p_o), (0.0, 0.0))
    assert np.allclose(d_full, d_simple, rtol=5e-3)
    # and converges as R2^2 I2 >> R1^2 I1 grows
    errs = []
    for scale in (1.0, 10.0, 100.0, 1000.0):
        m = DsdmModel(PP.replace(i2=PP.i2 * scale, io=PP.io))
        full = np.array(m.h2(0.0, 0.0, p_o))
        simple = np.array(m.h2_simplified(0.0, 0.0, p_o))
        errs.append(np.max(np.abs(full - simple) / np.abs(simple)))
    assert all(b < a for a, b in zip(errs, errs[1:])), errs
    assert errs[-1] < 1e-5
    # eq. dsdm_impact_gen_delta_w1: delta w1 = R1 p_o / (I_o + I1 R1^2), delta w2 ~ 0
    wo_p, w1_p = M.h2(0.0, 0.0, p_o)
    assert w1_p == pytest.approx(M.delta_w1_impact(p_o), rel=5e-3)
    assert abs(M.w2(wo_p, w1_p)) < 0.06 * abs(w1_p)


def test_h1_uses_hf_inertia():
    assert M.h1(0.3, 0.0, 0.022) == pytest.approx((0.3 + 0.022 / M.i_hf, 0.0), rel=1e-14)


def test_no_jump_map_increases_kinetic_energy():
    rng = random.Random(11)
    for wo, w1, *_ in _states(300):
        e0 = M.kinetic_energy(wo, w1)
        assert M.kinetic_energy(*M.h_d(wo, w1)) <= e0 * (1 + 1e-12)
        e = rng.uniform(0.0, 1.0)          # any passive contact: restitution in [0, 1]
        p_hs = M.output_impulse_for(-(1.0 + e) * wo, locked=False)
        assert M.kinetic_energy(*M.h2(wo, w1, p_hs)) <= e0 * (1 + 1e-12)
        e_hf = M.kinetic_energy(wo, 0.0)
        p_hf = M.output_impulse_for(-(1.0 + e) * wo, locked=True)
        assert M.kinetic_energy(*M.h1(wo, 0.0, p_hf)) <= e_hf * (1 + 1e-12)
        assert M.kinetic_energy(*M.h_u(wo, 0.0)) == e_hf


def test_output_inertias_match_the_table():
    assert M.output_inertia_hs() == pytest.approx(0.004, rel=0.01)
    assert M.output_inertia_hf() == pytest.approx(0.22, rel=0.01)
    assert M.output_inertia_hs() == pytest.approx(1.0 / np.linalg.inv(M.H)[0, 0], rel=1e-12)


def test_preparation_setpoint_cancels_m1_jump_in_the_simplified_map():
    p_o = -0.02
    w1_d = M.preparation_setpoint(p_o)
    assert M.h2_simplified(0.5, w1_d, p_o)[1] == pytest.approx(0.0, abs=1e-12)
    assert M.preparation_setpoint(math.nan) == 0.0


def test_brake_reaction_keeps_m1_still():
    for wo, _, t1, t2, to in _states(50):
        tb = M.brake_reaction(wo, t1, t2, to)
        a_o, a_1 = M.hs_accel(wo, 0.0, t1 + tb, t2, to)
        assert a_1 == pytest.approx(0.0, abs=1e-9 * (1 + abs(tb) / M.h22))
        assert a_o == pytest.approx(M.hf_accel(wo, t2, to), rel=1e-9, abs=1e-9)


def test_output_held_equations_keep_the_output_still():
    for _, w1, t1, t2, to in _states(50):
        lam = M.output_held_reaction(w1, t1, t2, to)
        a_o, a_1 = M.hs_accel(0.0, w1, t1, t2, to + lam)
        assert a_o == pytest.approx(0.0, abs=1e-9)
        assert a_1 == pytest.approx(M.output_held_accel(w1, t1, t2), rel=1e-9, abs=1e-6)


def test_output_impulse_inverts_h2_and_h1_and_loads_add_inertia():
    for locked, jump in ((False, M.h2), (True, M.h1)):
        p = M.output_impulse_for(-0.7, locked)
        assert jump(1.0, 0.0, p)[0] == pytest.approx(0.3, rel=1e-12)
    loaded = M.with_output_load(0.5, 0.01)
    assert loaded.i_hf == pytest.approx(M.i_hf + 0.5, rel=1e-14)
    assert loaded.b_hf == pytest.approx(M.b_hf + 0.01, rel=1e-14)
    assert loaded.h22 == M.h22


def test_motor_envelope():
    st, nl = 0.087, 560.0
    assert saturate_motor_torque(1.0, 0.0, st, nl) == st
    assert saturate_motor_torque(1.0, 280.0, st, nl) == pytest.approx(st / 2)
    assert saturate_motor_torque(1.0, -280.0, st, nl) == st       # braking: full torque
    assert saturate_motor_torque(-1.0, 600.0, st, nl) == -st
    assert saturate_motor_torque(1.0, 600.0, st, nl) == 0.0
    assert saturate_motor_torque(0.01, 100.0, st, nl) == 0.01
    assert saturate_motor_torque(math.nan, 0.0, st, nl) == 0.0
