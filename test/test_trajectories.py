"""The controller's recorded closed-loop trajectories are bit-identical to the stored ones.

Every output field of every control cycle, for every scenario, injected fault, noise profile and
random or bad command stream of `tools/trajectory_digest.py` (53 cases, ~8 s), compared with
`test/data/trajectories.json`. A refactor must leave them unchanged; a deliberate change of
behaviour re-writes the digests (`python -m tools.trajectory_digest --write`) in its own commit.
"""
import json

from tools import trajectory_digest as TD


def test_recorded_trajectories_are_bit_identical():
    with open(TD.STORE) as f:
        stored = json.load(f)
    assert len(stored) >= 50
    fresh = TD.digest_all()
    assert set(fresh) == set(stored), 'the cases changed: re-write the digests on purpose'
    problems = TD.compare(stored, fresh)
    assert not problems, '\n'.join(problems[:40])


def test_the_digest_sees_a_one_ulp_change():
    """A digest that could not fail would prove nothing: nudge one torque by one ulp."""
    import math
    name = 'constant_speed_shift/feedback'
    kw = TD.cases()[name]
    base, _ = TD.run_case(**kw)
    get = TD.FIELDS['m2_torque']
    try:
        TD.FIELDS['m2_torque'] = lambda c, o: math.nextafter(o.m2_torque, math.inf) \
            if abs(o.time - 0.4) < 1e-6 else o.m2_torque
        nudged, _ = TD.run_case(**kw)
    finally:
        TD.FIELDS['m2_torque'] = get
    assert nudged['m2_torque'] != base['m2_torque']
    assert nudged['m1_torque'] == base['m1_torque']
