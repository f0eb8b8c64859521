"""The lockstep Fast DDS profile (config/fastdds_profile.xml, dsdm_driver/dds_profile.py): unit
tier, no rclpy. Applied only when the user chose no profile and runs Fast DDS, by `experiment` to
lockstep runs only; the file is what the README says (reliable writers' heartbeat every 100 ms,
the rest Fast DDS's defaults)."""
import os
import xml.etree.ElementTree as ET

import pytest

from dsdm_driver import dds_profile as D

NS = '{http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles}'


def test_applied_when_the_user_chose_nothing(tmp_path):
    env = {}
    got = D.apply_lockstep_profile(env, cwd=str(tmp_path))
    assert got is not None and env == {'FASTRTPS_DEFAULT_PROFILES_FILE': got}
    assert os.path.isfile(got) and os.path.basename(got) == D.PROFILE_FILE_NAME
    env = {'RMW_IMPLEMENTATION': 'rmw_fastrtps_cpp'}
    assert D.apply_lockstep_profile(env, cwd=str(tmp_path)) == got
    assert env['FASTRTPS_DEFAULT_PROFILES_FILE'] == got


@pytest.mark.parametrize('env', [
    {'FASTRTPS_DEFAULT_PROFILES_FILE': '/home/user/mine.xml'},
    {'FASTDDS_DEFAULT_PROFILES_FILE': '/home/user/mine.xml'},
    {'RMW_IMPLEMENTATION': 'rmw_cyclonedds_cpp'},
    {'RMW_IMPLEMENTATION': 'rmw_zenoh_cpp'},
])
def test_a_profile_or_rmw_the_user_chose_is_left_alone(tmp_path, env):
    before = dict(env)
    assert D.apply_lockstep_profile(env, cwd=str(tmp_path)) is None
    assert env == before


def test_a_profile_file_in_the_working_directory_is_left_alone(tmp_path):
    (tmp_path / 'DEFAULT_FASTRTPS_PROFILES.xml').write_text('<profiles/>')
    env = {}
    assert D.apply_lockstep_profile(env, cwd=str(tmp_path)) is None
    assert env == {}


def test_the_installed_profile_sets_only_the_writers_heartbeat_to_100_ms():
    path = D.profile_path()
    assert path is not None and 'share' in path.split(os.sep), path   # the installed copy
    root = ET.parse(path).getroot()
    assert root.tag == f'{NS}profiles'
    writers = root.findall(f'{NS}data_writer')
    assert len(writers) == 1 and writers[0].get('is_default_profile') == 'true'
    assert [c.tag for c in root] == [f'{NS}data_writer']          # no other profile
    times = writers[0].findall(f'{NS}times')
    assert len(times) == 1 and [c.tag for c in writers[0]] == [f'{NS}times']
    hb = times[0].find(f'{NS}heartbeatPeriod')
    assert [c.tag for c in times[0]] == [f'{NS}heartbeatPeriod']
    period = int(hb.find(f'{NS}sec').text) + int(hb.find(f'{NS}nanosec').text) * 1e-9
    assert period == pytest.approx(0.1)



def test_experiment_gives_it_to_lockstep_runs_only(monkeypatch):
    from dsdm_sim_node.experiment import child_environment
    for k in D.ENV_VARS:
        monkeypatch.delenv(k, raising=False)
    monkeypatch.delenv('RMW_IMPLEMENTATION', raising=False)
    lock, rt = child_environment(False), child_environment(True)
    assert lock['FASTRTPS_DEFAULT_PROFILES_FILE'] == D.profile_path()
    assert not any(k in rt for k in D.ENV_VARS)
    assert lock['ROS_AUTOMATIC_DISCOVERY_RANGE'] == rt['ROS_AUTOMATIC_DISCOVERY_RANGE'] == \
        'LOCALHOST'
    monkeypatch.setenv('FASTDDS_DEFAULT_PROFILES_FILE', '/home/user/mine.xml')
    lock = child_environment(False)
    assert 'FASTRTPS_DEFAULT_PROFILES_FILE' not in lock
    assert lock['FASTDDS_DEFAULT_PROFILES_FILE'] == '/home/user/mine.xml'
