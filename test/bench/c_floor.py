"""The C floor of a 1 kHz driver (c_floor.c): the I/O of io_floor.py through rcl, no Python.

    python -m bench.c_floor --ns NS [--joints a,b,c] [--duration S] [--rate HZ] [--wait S]
                                                                                 (from test/)

The CLI waits (--wait, 30 s like io_floor) for the first feedback of every joint before the timed
loop, so that discovery does not eat into it; run() does not unless asked (wait=0).

c_floor.c is compiled at bench time with `cc` against the rcl headers and libraries of the ROS 2
wheels (the venv, sys.prefix) and the type supports of dsdm_msgs (the colcon workspace,
<repo>/install/dsdm_msgs): `build(out_dir)` compiles it once per source change (cached by mtime),
`run(...)` runs it and returns its JSON line. Each period on absolute deadlines, for every joint:
take the newest raw feedback, publish one pre-serialised ActuatorEffort and one State (the
traffic of dsdm_driver): what rclpy (io_floor) costs above this is Python's cost; what this
costs is the stack's (rcl + rmw_fastrtps_cpp) on this machine.

The wheels' libraries depend on each other through plain sonames (and on vendored ros_*.libs):
the binary gets an RPATH to every directory found, and run() also passes LD_LIBRARY_PATH (the
type supports are dlopen()ed by name). From a shell, `. .setup/env.sh` sets the same path.
"""
from __future__ import annotations

import argparse
import glob
import json
import os
import shutil
import signal
import subprocess
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
SOURCE = os.path.join(HERE, 'c_floor.c')
REPO = os.path.dirname(os.path.dirname(HERE))
DEFAULT_OUT = os.path.join(REPO, 'build', 'c_floor')
EXE_NAME = 'c_floor'

# the libraries the program links (its own symbols); their dependencies come through LD paths
_ROS_LIBS = ['rcl', 'rmw', 'rcutils', 'rosidl_runtime_c']
_MSG_LIBS = ['dsdm_msgs__rosidl_typesupport_c', 'dsdm_msgs__rosidl_generator_c']

__all__ = ['build', 'run', 'main', 'ld_library_dirs']


def _ros_prefixes() -> list[str]:
    """The venv (sys.prefix) first, then AMENT_PREFIX_PATH: where the rcl headers may be."""
    out = []
    for p in [sys.prefix, *os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep)]:
        if p and os.path.isdir(p) and p not in out:
            out.append(p)
    return out


def _site_packages(prefix: str) -> list[str]:
    return sorted(glob.glob(os.path.join(prefix, 'lib', 'python3*', 'site-packages')))


def _find_lib(name: str, prefixes: list[str]) -> str | None:
    """The directory holding lib<name>.so: <prefix>/lib, else anywhere in site-packages."""
    for p in prefixes:
        d = os.path.join(p, 'lib')
        if os.path.exists(os.path.join(d, f'lib{name}.so')):
            return d
    for p in prefixes:
        for sp in _site_packages(p):
            hits = glob.glob(os.path.join(sp, '**', f'lib{name}.so'), recursive=True)
            if hits:
                return os.path.dirname(sorted(hits)[0])
    return None


def _msgs_prefix() -> str | None:
    """The install prefix of dsdm_msgs: the repo's colcon workspace, else the ament index."""
    p = os.path.join(REPO, 'install', 'dsdm_msgs')
    if os.path.isdir(os.path.join(p, 'include', 'dsdm_msgs')):
        return p
    try:
        from ament_index_python.packages import get_package_prefix
        return get_package_prefix('dsdm_msgs')
    except Exception:
        return None


def _layout() -> dict:
    """Include dirs, link dirs and runtime library dirs, or RuntimeError(reason)."""
    prefixes = _ros_prefixes()
    ros = next((p for p in prefixes
                if os.path.isfile(os.path.join(p, 'include', 'rcl', 'rcl', 'rcl.h'))), None)
    if ros is None:
        raise RuntimeError(f'rcl headers (include/rcl/rcl/rcl.h) not found under {prefixes}')
    msgs = _msgs_prefix()
    if msgs is None:
        raise RuntimeError('dsdm_msgs is not built (no install/dsdm_msgs): run `make build`')
    # every package's include dir (<prefix>/include/<pkg>, the ROS 2 Humble+ layout), except
    # Python's own headers
    includes = [d for d in sorted(glob.glob(os.path.join(ros, 'include', '*')))
                if os.path.isdir(d) and not os.path.basename(d).startswith('python')]
    includes.append(os.path.join(ros, 'include'))
    msg_inc = os.path.join(msgs, 'include', 'dsdm_msgs')
    if not os.path.isfile(os.path.join(msg_inc, 'dsdm_msgs', 'msg', 'actuator_feedback.h')):
        raise RuntimeError(f'dsdm_msgs C headers not found in {msg_inc}')
    includes.append(msg_inc)

    link_dirs = []
    for name in _ROS_LIBS:
        d = _find_lib(name, [ros] + [p for p in prefixes if p != ros])
        if d is None:
            raise RuntimeError(f'lib{name}.so not found under {prefixes}')
        if d not in link_dirs:
            link_dirs.append(d)
    msg_lib = os.path.join(msgs, 'lib')
    for name in _MSG_LIBS:
        if not os.path.exists(os.path.join(msg_lib, f'lib{name}.so')):
            raise RuntimeError(f'lib{name}.so not found in {msg_lib}: run `make build`')
    link_dirs.append(msg_lib)
    py_dir, py_lib = _libpython()
    link_dirs.append(py_dir)
    return {'includes': includes, 'link_dirs': link_dirs, 'python_lib': py_lib,
            'ld_dirs': _with_vendored(link_dirs, prefixes)}


def _libpython() -> tuple[str, str]:
    """(directory, -l name) of this interpreter's shared libpython. The wheels' librcl needs
    the rosidl_generator_py libraries of rcl_interfaces & co. (DT_NEEDED), which refer to the
    Python C API, so even a C program must load libpython (it never initialises it)."""
    import sysconfig
    name = sysconfig.get_config_var('LDLIBRARY') or ''
    ver = sysconfig.get_config_var('LDVERSION') or f'{sys.version_info[0]}.{sys.version_info[1]}'
    dirs = [sysconfig.get_config_var('LIBDIR'), os.path.join(sys.base_prefix, 'lib'),
            sysconfig.get_config_var('LIBPL')]
    if not name.endswith('.so'):
        name = f'libpython{ver}.so'
    for d in dirs:
        if d and os.path.exists(os.path.join(d, name)):
            return d, name[3:-3]
    raise RuntimeError(f'no shared {name} for {sys.executable} (in {dirs}): the wheels\' '
                       'librcl depends on generator_py libraries that need it')


def _with_vendored(dirs: list[str], prefixes: list[str]) -> list[str]:
    """`dirs` plus the wheels' vendored-library dirs (site-packages/ros_*.libs: lttng, tinyxml2,
    ssl, ... under hashed sonames) and the other ament prefixes' lib dirs (the workspace)."""
    out = list(dirs)
    for p in prefixes:
        for sp in _site_packages(p):
            out += sorted(d for d in glob.glob(os.path.join(sp, 'ros_*.libs')) if os.path.isdir(d))
        d = os.path.join(p, 'lib')
        if os.path.isdir(d) and glob.glob(os.path.join(d, 'lib*.so*')):
            out.append(d)
    seen, uniq = set(), []
    for d in out:
        if d not in seen:
            seen.add(d)
            uniq.append(d)
    return uniq


def ld_library_dirs() -> list[str]:
    """The directories the binary loads its libraries from (LD_LIBRARY_PATH)."""
    return _layout()['ld_dirs']


def _env(base: dict | None = None) -> dict:
    e = dict(os.environ if base is None else base)
    dirs = ld_library_dirs()
    old = e.get('LD_LIBRARY_PATH')
    e['LD_LIBRARY_PATH'] = os.pathsep.join(dirs + ([old] if old else []))
    return e


def build(out_dir: str = DEFAULT_OUT) -> str:
    """Compile c_floor.c into out_dir (unless a binary newer than the source and this file is
    there); return its path, or raise RuntimeError(reason)."""
    cc = shutil.which('cc') or shutil.which('gcc')
    if cc is None:
        raise RuntimeError('no C compiler (cc/gcc) on PATH')
    exe = os.path.join(out_dir, EXE_NAME)
    stamp = max(os.path.getmtime(SOURCE), os.path.getmtime(os.path.abspath(__file__)))
    if os.path.isfile(exe) and os.access(exe, os.X_OK) and os.path.getmtime(exe) >= stamp:
        return exe
    lay = _layout()
    os.makedirs(out_dir, exist_ok=True)
    tmp = f'{exe}.tmp{os.getpid()}'
    cmd = [cc, '-O2', '-std=gnu11', '-Wall', '-Wextra', '-Wno-unused-parameter', '-o', tmp,
           SOURCE]
    cmd += [f'-I{d}' for d in lay['includes']]
    cmd += [f'-L{d}' for d in lay['link_dirs']]
    cmd += ['-Wl,--disable-new-dtags']            # RPATH, not RUNPATH: it covers dependencies
    cmd += [f'-Wl,-rpath,{d}' for d in lay['ld_dirs']]
    cmd += [f'-Wl,-rpath-link,{d}' for d in lay['ld_dirs']]
    cmd += [f'-l{n}' for n in _ROS_LIBS + _MSG_LIBS] + ['-ldl']
    # not referenced by the program itself: keep it against --as-needed
    cmd += ['-Wl,--no-as-needed', f"-l{lay['python_lib']}", '-Wl,--as-needed']
    try:
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=120,
                           env=_env())
    except subprocess.TimeoutExpired:
        raise RuntimeError('cc timed out building c_floor') from None
    if r.returncode != 0:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        tail = (r.stderr or r.stdout).strip()[-3000:]
        raise RuntimeError(f'cc failed building c_floor (exit {r.returncode}):\n{tail}')
    os.replace(tmp, exe)
    return exe


def _reap(p: subprocess.Popen) -> None:
    """Stop the process we started if it still runs: SIGINT, SIGTERM, SIGKILL; then wait."""
    if p.poll() is not None:
        return
    for sig, grace in ((signal.SIGINT, 5.0), (signal.SIGTERM, 3.0), (signal.SIGKILL, 5.0)):
        try:
            p.send_signal(sig)
        except ProcessLookupError:
            return
        try:
            p.wait(grace)
            return
        except subprocess.TimeoutExpired:
            continue


def run_raw(args: list[str], timeout: float, out_dir: str = DEFAULT_OUT,
            exe: str | None = None, cpus=None) -> subprocess.CompletedProcess:
    """Run the binary with `args`; (returncode, stdout, stderr), the process reaped. cpus: a
    set of CPUs the process (every thread: they inherit it) runs on; None / empty: all."""
    exe = exe or build(out_dir)
    pin = (lambda: os.sched_setaffinity(0, cpus)) if cpus else None
    p = subprocess.Popen([exe, *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True, env=_env(), preexec_fn=pin)
    try:
        out, err = p.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        _reap(p)
        out, err = p.communicate()
        raise RuntimeError(f'c_floor ran past {timeout:g} s: {out}{err}') from None
    finally:
        _reap(p)
    return subprocess.CompletedProcess(p.args, p.returncode, out, err)


def run(ns: str, joints=None, duration: float = 10.0, rate: float = 1000.0,
        wait: float = 0.0, out_dir: str = DEFAULT_OUT, exe: str | None = None,
        cpus=None) -> dict:
    """Run c_floor (built by build(out_dir) unless `exe`) and return its JSON figures.

    joints: None / '' / [] = one actuator on the unprefixed topics; else names (a list or
    'a,b,c'): <ns>/<joint>/dsdm/hw/... . wait: seconds to wait for every joint's first
    feedback before the timed loop (0 = start at once). cpus: the CPUs it runs on (as the
    driver's driver.cpu_affinity); None: all. RuntimeError if it fails."""
    if isinstance(joints, (list, tuple)):
        joints = ','.join(joints)
    args = ['--ns', ns, '--duration', repr(float(duration)), '--rate', repr(float(rate)),
            '--wait', repr(float(wait))]
    if joints:
        args += ['--joints', joints]
    r = run_raw(args, duration + wait + 30.0, out_dir, exe, cpus)
    lines = [x for x in r.stdout.splitlines() if x.startswith('{')]
    res = json.loads(lines[-1]) if lines else None
    if r.returncode != 0 or res is None or 'error' in res:
        raise RuntimeError(f'c_floor failed (exit {r.returncode}): {r.stdout}{r.stderr}'.strip())
    return res


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog='c_floor')
    ap.add_argument('--ns', required=True)
    ap.add_argument('--joints', default='')
    ap.add_argument('--duration', type=float, default=10.0)
    ap.add_argument('--rate', type=float, default=1000.0)
    ap.add_argument('--wait', type=float, default=30.0,
                    help='seconds to wait for the first feedback of every joint, as io_floor '
                         '(default: %(default)s; 0: start at once, e.g. with no sim)')
    ap.add_argument('--out', default=DEFAULT_OUT, help='build directory (default: %(default)s)')
    a = ap.parse_args(argv)
    try:
        res = run(a.ns, a.joints, a.duration, a.rate, a.wait, a.out)
    except RuntimeError as e:
        print(json.dumps({'error': str(e)}), flush=True)
        return 1
    print(json.dumps(res), flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
