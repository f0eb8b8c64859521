"""Per-joint parameters of a node with several actuators (issue 13), pure (no rclpy): the
unprefixed values are every joint's defaults, `<joint>.<section>.<key>` overrides them for that
joint, loop-wide keys cannot differ, and every mistake names the prefixed key."""
import pytest

from dsdm_driver import params as P

SECTIONS = ('plant', 'driver')
BASE = P.read_parameter_file(P.default_parameter_file())


def _sets(extra: dict, actuators=('shoulder', 'elbow', 'wrist')):
    flat = dict(BASE, actuators=list(actuators), **extra)
    return P.joint_parameter_sets(P.SCHEMA, flat, SECTIONS, actuators)


def test_each_joint_gets_the_defaults_and_its_own_overrides():
    got = _sets({'elbow.plant.r1': 30.0, 'wrist.driver.w_eps': 12.0})
    assert list(got) == ['shoulder', 'elbow', 'wrist']
    assert [got[j]['plant.r1'] for j in got] == [BASE['plant.r1'], 30.0, BASE['plant.r1']]
    assert [got[j]['driver.w_eps'] for j in got] == [BASE['driver.w_eps']] * 2 + [12.0]
    # each is a complete, validated set: typed views build
    assert P.plant_params(got['elbow']).r1 == 30.0
    assert P.driver_params(got['shoulder']).control_rate == BASE['driver.control_rate']


@pytest.mark.parametrize('key, value, words', [
    ('elbw.plant.r1', 30.0, ("elbw.plant.r1", "'elbw' is not one of the actuators")),
    ('elbow.plant.typo', 1.0, ('elbow.plant.typo', 'unknown parameter')),
    ('elbow.plant.r1', -1.0, ('elbow.plant.r1', 'out of range')),
    ('elbow.driver.control_rate', 500.0, ('elbow.driver.control_rate', 'one loop serves')),
    ('wrist.driver.pacing', 'feedback', ('wrist.driver.pacing', 'one loop serves')),
])
def test_mistakes_name_the_prefixed_key(key, value, words):
    with pytest.raises(P.ParameterError) as e:
        _sets({key: value})
    for w in words:
        assert w in str(e.value), str(e.value)


def test_a_loop_key_given_per_joint_with_the_same_value_is_accepted():
    got = _sets({'elbow.driver.control_rate': BASE['driver.control_rate']})
    assert got['elbow']['driver.control_rate'] == BASE['driver.control_rate']


def test_a_cross_check_failing_for_one_joint_names_the_joint():
    # r1 must stay below r2: elbow's own r1 above the shared r2
    with pytest.raises(P.ParameterError) as e:
        _sets({'elbow.plant.r1': BASE['plant.r2'] + 1.0})
    assert 'elbow' in str(e.value), str(e.value)


@pytest.mark.parametrize('names, words', [
    ('shoulder', 'expected a list'), (['a', 'a'], "'a' appears twice"),
    (['plant'], 'a parameter section'), (['1st'], 'not a valid joint name'),
    (['a-b'], 'not a valid joint name')])
def test_bad_actuator_lists_are_refused(names, words):
    with pytest.raises(P.ParameterError) as e:
        P.check_actuator_names(names)
    assert words in str(e.value) and 'actuators' in str(e.value)


def test_no_actuators_is_one_unnamed_joint_and_refuses_joint_keys(tmp_path):
    assert P.check_actuator_names(None) == () and P.check_actuator_names([]) == ()
    path = P.default_parameter_file()
    acts, values = P.SCHEMA.load_joints(path, SECTIONS)
    assert acts == () and list(values) == [''] and \
        values[''] == P.SCHEMA.load_file(path, SECTIONS)
    with pytest.raises(P.ParameterError) as e:
        P.SCHEMA.load_file(path, SECTIONS, overrides={'elbow.plant.r1': 30.0})
    assert "elbow.plant.r1: 'elbow' is not one of the actuators" in str(e.value)


def test_a_robot_file_with_node_sections(tmp_path):
    robot = tmp_path / 'robot.yaml'
    robot.write_text(open(P.default_parameter_file()).read() + '''
/arm/dsdm_driver:
  ros__parameters:
    actuators: [shoulder, elbow]
    elbow:
      plant:
        r1: 30.0
/other/dsdm_driver:
  ros__parameters:
    driver:
      w_eps: 12.0
''')
    acts, got = P.SCHEMA.load_joints(str(robot), SECTIONS, node_fqn='/arm/dsdm_driver')
    assert acts == ('shoulder', 'elbow') and got['elbow']['plant.r1'] == 30.0
    assert got['shoulder']['driver.w_eps'] == BASE['driver.w_eps']     # /other's not applied
    acts, got = P.SCHEMA.load_joints(str(robot), SECTIONS, node_fqn='/other/dsdm_driver')
    assert acts == () and got['']['driver.w_eps'] == 12.0
    bad = tmp_path / 'bad.yaml'
    bad.write_text(robot.read_text().replace('    elbow:\n      plant:',
                                             '    elbw:\n      plant:'))
    with pytest.raises(P.ParameterError) as e:
        P.SCHEMA.load_joints(str(bad), SECTIONS, node_fqn='/arm/dsdm_driver')
    assert "section '/arm/dsdm_driver'" in str(e.value) and 'elbw.plant.r1' in str(e.value)


def test_the_shipped_robot_file_configures_the_driver_and_the_sim():
    """config/dsdm_robot.yaml over the prototype file (the nodes' params_file), as each node
    reads it through its section /**: three joints, the elbow's own ratio in both the model
    and the plant, the robot's rates (State at 100 Hz, no ground truth) and CPUs (the driver
    on 1, the sim on 0)."""
    import pathlib
    from dsdm_sim_node import sim_params as SP
    path = str(pathlib.Path(__file__).resolve().parents[1] / 'config' / 'dsdm_robot.yaml')
    for fqn, schema, sections, loop_keys in (
            ('/arm/dsdm_driver', P.SCHEMA, SECTIONS, P.LOOP_KEYS),
            ('/arm/dsdm_sim', SP.SCHEMA, SP.SECTIONS, SP.SIM_LOOP_KEYS)):
        flat = dict(BASE, **P.read_parameter_file(path, fqn))
        acts = P.check_actuator_names(flat[P.ACTUATORS_KEY])
        assert acts == ('shoulder', 'elbow', 'wrist')
        got = P.joint_parameter_sets(schema, flat, sections, acts, loop_keys, {})
        assert [got[j]['plant.r1'] for j in acts] == [BASE['plant.r1'], 30.0, BASE['plant.r1']]
        if schema is P.SCHEMA:
            assert {got[j]['driver.state_rate'] for j in acts} == {100.0}
            assert P.driver_params(got['elbow']).state_rate == 100.0
            assert {got[j]['driver.cpu_affinity'] for j in acts} == {'1'}
        else:
            assert {SP.sim_params(got[j]).truth_rate for j in acts} == {0.0}
            assert {SP.sim_params(got[j]).cpu_affinity for j in acts} == {'0'}
