"""Unit tests of the parameter schema and loader (no rclpy)."""
import math
import os

import pytest
import yaml

from conftest import REPO
from dsdm_driver import params as P
from dsdm_sim_node import sim_params as S

ALL = ('plant', 'driver', 'sim')

PROTO = os.path.join(REPO, 'config', 'dsdm_prototype.yaml')


def _write(tmp_path, flat_overrides=None, drop=(), raw=None):
    """A copy of the prototype file with some keys changed or removed."""
    path = tmp_path / 'p.yaml'
    if raw is not None:
        path.write_text(raw)
        return str(path)
    with open(PROTO) as f:
        doc = yaml.safe_load(f)
    body = doc['/**']['ros__parameters']
    for name, value in (flat_overrides or {}).items():
        sec, key = name.split('.', 1)
        body[sec][key] = value
    for name in drop:
        sec, key = name.split('.', 1)
        del body[sec][key]
    path.write_text(yaml.safe_dump(doc))
    return str(path)


def test_prototype_file_is_complete_and_valid():
    values = S.SCHEMA.load_file(PROTO, ALL)
    assert set(values) == set(S.SCHEMA.by_name)
    assert set(P.load_parameter_file(PROTO)) == set(P.SPEC_BY_NAME)   # plant.* + driver.*
    plant, drv, sim = S.load_defaults(PROTO)
    assert (plant.r1, plant.r2) == (23.0, 474.0)
    assert drv.control_rate == 1000.0 and drv.w_eps == 10.0
    assert sim.substeps >= 10


def test_prototype_reproduces_the_seed_derivation():
    plant, drv = P.load_defaults(PROTO)
    # the seed's Table I: R2^2 I2 / (R1^2 I1) ~ 425, the torques, the brake holds M2 at stall
    np_ratio = plant.r2 ** 2 * plant.i2 / (plant.r1 ** 2 * plant.i1)
    assert abs(np_ratio - 425) < 1
    assert abs(plant.r1 * plant.m1_stall_torque - 2.0) < 1e-3
    assert abs(plant.r2 * plant.m2_stall_torque - 14.0) < 1e-3
    assert plant.brake_holding_torque > plant.r2 / plant.r1 * plant.m2_stall_torque
    assert drv.m1_torque_limit <= plant.m1_stall_torque
    assert drv.m2_torque_limit <= plant.m2_stall_torque


def test_every_key_of_the_file_carries_a_unit_comment():
    lines = [ln for ln in open(PROTO).read().splitlines()
             if ':' in ln and not ln.strip().startswith('#')]
    leaf = [ln for ln in lines if ln.split(':', 1)[1].strip() and '/**' not in ln]
    missing = [ln.strip() for ln in leaf if '#' not in ln]
    assert not missing, f'parameter lines without a comment: {missing}'


def test_every_spec_has_unit_and_description():
    for s in S.SCHEMA.specs:
        assert s.unit and s.description, s.name
        assert s.section in ALL, s.name
    # each package owns its section: the driver's schema knows no sim.* key
    assert {s.section for s in P.SCHEMA.specs} == {'plant', 'driver'}


def test_the_fault_choices_are_the_fault_types():
    from dsdm_sim_node.faults import FAULT_TYPES
    assert S.SCHEMA.by_name['sim.fault'].choices == ('',) + FAULT_TYPES


@pytest.mark.parametrize('name', ['plant.r1', 'driver.w_eps', 'sim.substeps'])
def test_missing_key_is_named(tmp_path, name):
    with pytest.raises(P.ParameterError, match=f'{name}: missing'):
        S.SCHEMA.load_file(_write(tmp_path, drop=[name]), ALL)


@pytest.mark.parametrize('name,value,pattern', [
    ('plant.i1', -1e-6, 'out of range'),           # negative inertia
    ('plant.io', 0.0, 'out of range'),             # zero inertia
    ('driver.control_rate', 0.0, 'out of range'),  # zero rate
    ('plant.r1', 'twenty', 'expected a number'),   # wrong type
    ('sim.substeps', 2.5, 'expected an integer'),
    ('driver.autostart', 'yes', 'expected true or false'),
    ('driver.pacing', 'fast', 'must be one of'),
    ('plant.r1', 474.0, 'larger than plant.r1'),   # R1 >= R2
    ('driver.m1_torque_limit', 1.0, 'exceeds plant.m1_stall_torque'),
    ('driver.engage_timeout', 0.01, 'longer than plant.brake_engage_delay'),
])
def test_bad_values_are_refused_with_the_key(tmp_path, name, value, pattern):
    with pytest.raises(P.ParameterError) as e:
        S.SCHEMA.load_file(_write(tmp_path, {name: value}), ALL)
    assert pattern in str(e.value)
    assert 'p.yaml' in str(e.value)


def test_unknown_key_in_a_used_section_is_refused(tmp_path):
    with pytest.raises(P.ParameterError, match='plant.r3: unknown parameter'):
        P.load_parameter_file(_write(tmp_path, {'plant.r3': 1.0}))


def test_sections_are_independent(tmp_path):
    # The driver does not care about a broken sim section, and vice versa.
    path = _write(tmp_path, drop=['sim.rate'])
    P.load_parameter_file(path, sections=('plant', 'driver'))
    with pytest.raises(P.ParameterError, match='sim.rate'):
        S.SCHEMA.load_file(path, ('plant', 'sim'))


@pytest.mark.parametrize('raw,pattern', [
    ('plant: [1, 2', 'not valid YAML'),
    ('', 'expected a ROS 2 parameter file'),
    ('/**:\n  params: {}\n', "has no 'ros__parameters'"),
])
def test_malformed_files(tmp_path, raw, pattern):
    with pytest.raises(P.ParameterError, match=pattern):
        P.load_parameter_file(_write(tmp_path, raw=raw))


def test_missing_file():
    with pytest.raises(P.ParameterError, match='not found'):
        P.load_parameter_file('/nonexistent/dsdm.yaml')


def test_non_finite_values_refused():
    for v in (math.nan, math.inf, -math.inf):
        with pytest.raises(P.ParameterError, match='finite'):
            P.validate_value('driver.w_eps', v)


def test_replace_validates():
    plant, drv = P.load_defaults(PROTO)
    assert drv.replace(w_eps=5.0).w_eps == 5.0
    with pytest.raises(P.ParameterError, match='driver.w_eps'):
        drv.replace(w_eps=-1.0)
    with pytest.raises(P.ParameterError, match='plant.r2'):
        plant.replace(r2=10.0)


def test_int_accepted_for_float():
    assert P.validate_value('plant.r1', 23) == 23.0
    assert isinstance(P.validate_value('plant.r1', 23), float)
