"""The Fast DDS profile of lockstep runs (config/fastdds_profile.xml): named in the environment
of a lockstep experiment's processes and of the test suite's, when the user has chosen none (no
ROS imports).

Fast DDS reads its XML profiles once, when the process creates its first participant, from the
file named by FASTRTPS_DEFAULT_PROFILES_FILE (FASTDDS_DEFAULT_PROFILES_FILE in later releases)
or else from DEFAULT_FASTRTPS_PROFILES.xml in the working directory. A user who set either (or
keeps such a file there), or who runs another RMW, is left alone. What the profile changes and
why: the file's own comment (writers' heartbeat 100 ms instead of 3 s).
"""
from __future__ import annotations

import os

from .params import config_file

__all__ = ['PROFILE_FILE_NAME', 'profile_path', 'apply_lockstep_profile', 'ENV_VARS']

PROFILE_FILE_NAME = 'fastdds_profile.xml'
ENV_VARS = ('FASTRTPS_DEFAULT_PROFILES_FILE', 'FASTDDS_DEFAULT_PROFILES_FILE')
_CWD_FILE = 'DEFAULT_FASTRTPS_PROFILES.xml'


def profile_path() -> str | None:
    """The installed profile (share/dsdm_driver/config), or the source tree's; None if neither
    exists."""
    path = config_file(PROFILE_FILE_NAME)
    return path if os.path.isfile(path) else None


def apply_lockstep_profile(environ=None, cwd: str | None = None, path: str | None = None):
    """Name the DSDM profile in FASTRTPS_DEFAULT_PROFILES_FILE of `environ` (a child's
    environment; os.environ: this process, before its rclpy.init, and the ones it starts) unless
    the user chose a profile or another RMW. Returns the path applied, or None (left alone)."""
    env = os.environ if environ is None else environ
    rmw = env.get('RMW_IMPLEMENTATION', '')
    if rmw and not rmw.startswith('rmw_fastrtps'):
        return None
    if any(env.get(k) for k in ENV_VARS):
        return None
    if os.path.isfile(os.path.join(os.getcwd() if cwd is None else cwd, _CWD_FILE)):
        return None
    path = profile_path() if path is None else path
    if path is None:
        return None
    env['FASTRTPS_DEFAULT_PROFILES_FILE'] = path
    return path
