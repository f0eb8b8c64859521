"""Property-based fuzzing of the pure shift controller (issue 7), unit tier (hypothesis).

For any sequence of commands (non-finite, huge and tiny torques, unknown modes, rapid mode
toggling, stamps in the past, the near future and beyond COMMAND_MAX_LEAD, non-finite impulses)
and any plausible feedback (velocities over the motors' range, positions that follow them or
jump, brake sensed or not, engaged or not, the drive enabling and disabling itself, lost,
repeated and reordered samples, non-finite values), interleaved with ~/enable toggles and
~/clear_fault calls:
  - every effort is finite and within driver.m1/m2_torque_limit; a disabled output has zero
    torque;
  - the brake is never requested while the driver believes it open and estimates |w1| >= w_eps,
    outside the fail-safe phases (DISABLED, FAULT);
  - every phase change is in controller.TRANSITIONS (checked on each change through the
    on_transition hook, and the controller's own illegal_transitions counter stays 0).
The examples come from a fixed seed (CI deterministic) and number > 10,000 sequences.
"""
import math

from hypothesis import HealthCheck, given, seed, settings
from hypothesis import strategies as st

from dsdm_driver import controller as C
from dsdm_sim_node.sim_params import load_defaults

PP, DP, SP = load_defaults()
T = 1.0 / DP.control_rate
N_SEQUENCES = 10_500
# sequences per hypothesis example: the engine's own cost per example (its choice tree, the
# per-example PRNG seeding) was two thirds of the test's time with one sequence per example
PER_EXAMPLE = 4

# A fixed seed (not derandomize, whose examples follow the test's source text): the same
# sequences on every run and after any edit of this file.
FUZZ_SEED = 20261215
settings.register_profile(
    'dsdm-fuzz', max_examples=N_SEQUENCES // PER_EXAMPLE, deadline=None,
    database=None, print_blob=True,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
PROFILE = settings.get_profile('dsdm-fuzz')

# Each cycle is one integer of choices (decoded below; 0 decodes to the ordinary case, so
# shrinking heads there) and two floats (motor velocities, also used as torques and impulses),
# cut from the sequence's bytes (`sequences`, below).
TORQUES = (None, 0.01, -0.01, 0.03, -0.03, 0.0, -0.0, math.nan, math.inf, -math.inf, 1e300,
           -1e300, 5e-324, 0.0869565, -0.0295359, 1e-9)
MODES = (1, 2, 1, 2, 0, 3, 255, 1)
LEADS = (math.nan, 0.0, -0.5, 0.003, 0.02, C.COMMAND_MAX_LEAD + 1.0, 1e9, -1e9)
IMPULSES = (math.nan, 0.0, 0.004, -0.004, math.inf, math.nan, 1e6, -0.01)
SEQ = ('next',) * 12 + ('gap', 'repeat', 'late', 'restart')
POS = ('follow',) * 12 + ('jump', 'nan', 'stuck', 'follow')


def _bits(code, n):
    return code & ((1 << n) - 1), code >> n


def decode(code, fa, fv):
    """One cycle: (commands [(torque, mode, impulse, lead)], feedback dict or None, enable,
    clear)."""
    cmds = []
    for _ in range(2):
        ti, code = _bits(code, 4)
        mi, code = _bits(code, 3)
        li, code = _bits(code, 3)
        ii, code = _bits(code, 3)
        if ti:                                    # 0: no command
            torque = TORQUES[ti] if ti != 15 else fa * 1e-4
            cmds.append((torque, MODES[mi], IMPULSES[ii], LEADS[li]))
    none, code = _bits(code, 3)
    sq, code = _bits(code, 4)
    ps, code = _bits(code, 4)
    br, code = _bits(code, 3)
    ns, code = _bits(code, 1)
    dr, code = _bits(code, 3)
    dis, code = _bits(code, 4)
    clr, code = _bits(code, 4)
    sc, code = _bits(code, 2)
    fb = None
    if none != 7:                                 # 1 in 8 cycles without a sample
        # w1 around w_eps (+-40, +-10 rad/s), over the whole range, or exactly 0
        w1 = (fa / 15.0, fa / 60.0, fa, 0.0)[sc]
        fb = {'w1': w1, 'w2': fv, 'toggle_brake': br == 7,
              'sensed': not ns, 'drive': dr != 7, 'seq': SEQ[sq], 'pos': POS[ps]}
    return cmds, fb, dis != 15, clr == 15


# One byte string per sequence, cut into cycles of STEP_BYTES: a byte that says how unusual the
# cycle is, 7 bytes of choices (52 bits, decode()) and two velocities of 2 bytes, each with a
# byte saying what kind of value it is. One draw per sequence instead of three per cycle (the
# drawing, not the controller, was ~70 % of this test's time under cProfile). The kinds follow
# what hypothesis's own integers / floats draws favour (the ordinary cycle, zero, the range's
# ends, values next to the thresholds); bytes shrink towards zeros: the ordinary cycle at rest.
STEP_BYTES = 14
MAX_STEPS = 26
NASTY = (0.0, -0.0, 600.0, -600.0, 5e-324, -5e-324, 1.0, -1.0, 10.0, -10.0, 9.999999,
         -9.999999, 150.0, -150.0, 600.0 * (1 - 1e-16), 599.5)


def _velocity(kind: int, u: int) -> float:
    """kind < 64: 0.0; < 128: one of NASTY; else u over [-600, 600] rad/s."""
    if kind < 64:
        return 0.0
    if kind < 128:
        return NASTY[u % len(NASTY)]
    return (u - 32768) * (600.0 / 32768.0)


def _steps(blob: bytes) -> list:
    out = []
    for i in range(0, len(blob) - STEP_BYTES + 1, STEP_BYTES):
        b = blob[i:i + STEP_BYTES]
        # half the cycles ordinary (code 0), as hypothesis's integers favour small values
        code = 0 if b[0] < 128 else int.from_bytes(b[1:8], 'little') & ((1 << 52) - 1)
        out.append((code, _velocity(b[8], int.from_bytes(b[9:11], 'little')),
                    _velocity(b[11], int.from_bytes(b[12:14], 'little'))))
    return out


@st.composite
def sequences(draw):
    # the length drawn on its own: a binary draw alone is mostly a cycle or two long
    n = draw(st.integers(1, MAX_STEPS))
    return _steps(draw(st.binary(min_size=n * STEP_BYTES, max_size=n * STEP_BYTES)))
drivers = st.sampled_from([
    {}, {'sync_timeout_policy': 'fault'}, {'preparation_enabled': False},
    {'auto_downshift_on_contact': False}, {'encoder_noise_ticks': 0},
    {'pacing': 'feedback'}, {'pacing': 'feedback', 'max_missing_samples': 0},
    # short timeouts, so that 26-cycle sequences reach the brake and sync faults too
    {'engage_timeout': 0.016}, {'engage_timeout': 0.016, 'pacing': 'feedback'},
    {'engage_timeout': 0.016, 'sync_timeout': 0.005, 'sync_timeout_policy': 'fault'},
])

_counter = {'sequences': 0}
_visited = {}          # phase -> sequences that reached it (coverage of the fuzz)
_reactions = {}


class _Plant:
    """Feedback source: encoder angles integrate the velocities (the plausible case)."""

    def __init__(self):
        self.q1 = self.q2 = 0.0
        self.seq = 0
        self.sent = []
        self.brake = False          # sensed brake state, toggled now and then


@seed(FUZZ_SEED)
@settings(PROFILE)
@given(cases=st.lists(st.tuples(sequences(), drivers), min_size=PER_EXAMPLE,
                      max_size=PER_EXAMPLE))
def test_controller_invariants_hold_for_any_input(cases):
    for seq, drv in cases:
        _check_sequence(seq, drv)


def _check_sequence(seq, drv):
    """One sequence on a fresh controller: the invariants of the module doc."""
    _counter['sequences'] += 1
    c = C.ShiftController(PP, DP.replace(**drv) if drv else DP)
    bad = []
    _seen = []

    def hook(t, a, b):
        _seen.append((t, a, b))
        if b not in C.TRANSITIONS[a]:
            bad.append((t, a, b))
    c.on_transition = hook
    p = _Plant()
    reactions = set()
    t = 0.0
    for code, fa, fb_ in seq:
        cmds, fb, enable, clear = decode(code, fa, fb_)
        t = round(t + T, 9)
        for torque, mode, impulse, lead in cmds:
            c.submit_command(t, t + lead if lead == lead else math.nan, torque, mode, impulse)
        if fb is not None:
            p.q1 += fb['w1'] * T
            p.q2 += fb['w2'] * T
            q1, q2, w1, w2 = p.q1, p.q2, fb['w1'], fb['w2']
            kind = fb['pos']
            if kind == 'jump':
                q1 += 1000 * 2 * math.pi / PP.m1_encoder_ticks
            elif kind == 'nan':
                q2 = math.nan
            elif kind == 'stuck' and p.sent:
                q1, w1 = p.sent[-1][0], p.sent[-1][1]
            s = fb['seq']
            if s == 'next':
                p.seq += 1
            elif s == 'gap':
                p.seq += 3
            elif s == 'late':
                p.seq = max(0, p.seq - 2)
            elif s == 'restart':
                p.seq = 0
            p.sent.append((q1, w1))
            if fb['toggle_brake']:
                p.brake = not p.brake
            c.set_feedback(t, q1, w1, q2, w2, p.brake, fb['sensed'], fb['drive'], p.seq)
        if clear:
            c.clear_fault(t)
        o = c.step(t, enable)
        # efforts finite and within the limits
        assert math.isfinite(o.m1_torque) and math.isfinite(o.m2_torque)
        assert abs(o.m1_torque) <= DP.m1_torque_limit * (1 + 1e-12)
        assert abs(o.m2_torque) <= DP.m2_torque_limit * (1 + 1e-12)
        assert math.isfinite(o.torque_commanded)
        if not o.torque_enabled:
            assert o.m1_torque == 0.0 and o.m2_torque == 0.0 and o.brake_requested
        # the brake invariant (the driver's own estimate and belief)
        if o.brake_requested and not o.brake_engaged and o.phase not in (C.PHASE_DISABLED,
                                                                      C.PHASE_FAULT):
            assert abs(o.m1_velocity) < c.drv.w_eps, (o.phase, o.m1_velocity)
        assert o.phase in C.TRANSITIONS
        if o.fault_reaction:
            reactions.add(o.fault_reaction)
        if o.fault_reaction == C.REACTION_M2_HOLDS and o.phase == C.PHASE_FAULT:
            assert o.torque_enabled and o.brake_requested            # "M2 holds": torque on, brake asked
    assert not bad, bad
    assert c.counters.illegal_transitions == 0
    for ph in {b for _t, _a, b in _seen}:
        _visited[ph] = _visited.get(ph, 0) + 1
    for r in reactions:
        _reactions[r] = _reactions.get(r, 0) + 1


def test_the_fuzz_ran_enough_sequences():
    """Runs after the fuzz test in file order (pytest keeps definition order)."""
    assert _counter['sequences'] >= 10_000, _counter
    print(f"  {_counter['sequences']} sequences; reached: "
          + ', '.join(f'{C.PHASE_NAMES[p]} {n}' for p, n in sorted(_visited.items()))
          + f'; fault reactions {_reactions}')
    # the generator reaches every phase and both fault reactions, often
    for ph in C.TRANSITIONS:
        assert _visited.get(ph, 0) >= 50, (C.PHASE_NAMES[ph], _visited)
    assert _reactions.get(C.REACTION_FAIL_SAFE, 0) >= 50
    assert _reactions.get(C.REACTION_M2_HOLDS, 0) >= 50
