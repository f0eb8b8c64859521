"""The robot bench's own logic (bench/robot.py), no processes: the robot file's settings it
runs with, the CPUs it reads from them, the baseline line of its table, and a baseline revision
that is not in the clone."""
import pytest

from bench import robot as R


def test_the_robot_file_gives_its_rates_and_cpus_as_ros_strings():
    params = R.robot_file_params()
    assert 'driver.state_rate:=100.0' in params and 'sim.truth_rate:=0.0' in params
    # quoted: ROS would read an unquoted 1 as an integer, which the parameter refuses
    assert "driver.cpu_affinity:='1'" in params and "sim.cpu_affinity:='0'" in params
    assert R._param_cpus(params, 'driver.cpu_affinity') == {1}
    assert R._param_cpus(params, 'sim.cpu_affinity') == {0}
    assert R._param_cpus(['driver.state_rate:=100.0'], 'driver.cpu_affinity') == set()
    # each node gets its own section's keys only
    assert R.node_params(params, 'sim') == ['-p', 'sim.truth_rate:=0.0',
                                            '-p', "sim.cpu_affinity:='0'"]


def _shared(n, us):
    nan = float('nan')
    return {'joints': n, 'total_cpu_fraction': 0.9, 'driver_cpu_fraction': 0.5,
            'sim_cpu_fraction': 0.4, 'driver_cpu_per_joint_cycle_us': us, 'rate_hz_min': 999.0,
            'late_fraction_max': 0.05, 'baseline_late_fraction': 0.04, 'late_ratio_to_c': 1.25,
            'baseline_cpu_per_period_us': nan}


def test_the_table_puts_the_robot_beside_the_baseline_driver():
    res = {'shared': [_shared(3, 150.0)], 'c_floor': [{'joints': 3, 'cpu_per_joint_cycle_us': 75}],
           'pairs': [], 'baseline': [dict(_shared(1, 400.0), pinned={}),
                                     dict(_shared(1, 300.0), pinned={'driver': [1], 'sim': [0]})]}
    text = R.table(res)
    assert '| 3 | 0.90 core (0.50 + 0.40) | 150 |' in text
    lines = [x for x in text.splitlines() if x.startswith('Baseline')]
    assert len(lines) == 2
    assert 'as started' in lines[0] and '400 µs' in lines[0] and '3 joints 0.38' in lines[0]
    assert 'driver CPUs 1, sim 0' in lines[1] and '3 joints 0.50' in lines[1]


def test_a_revision_the_clone_lacks_is_one_clear_error(tmp_path):
    with pytest.raises(RuntimeError, match='revision nosuchrev0 not in this clone'):
        R.baseline_tree('nosuchrev0', str(tmp_path))
    assert not any(tmp_path.iterdir())          # nothing set up
