"""Point the ROS 2 wheels' CMake exports at this venv's Python and numpy include directories.

The PyPI wheels were built in a manylinux container; their `*__rosidl_generator_pyExport.cmake`
files name `/opt/python/cp311-cp311/include/python3.11` and that interpreter's numpy include dir.
CMake refuses to generate a rosidl package while those directories do not exist. Idempotent:
files already fixed are left alone.

Usage: python fix_cmake_exports.py VENV
"""
import pathlib
import sys
import sysconfig

import numpy

BUILD_PREFIX = '/opt/python/cp311-cp311'
REPLACEMENTS = {
    BUILD_PREFIX + '/lib/python3.11/site-packages/numpy/_core/include': numpy.get_include(),
    BUILD_PREFIX + '/include/python3.11': sysconfig.get_paths()['include'],
}


def main(argv):
    if len(argv) != 2:
        print(__doc__)
        return 2
    venv = pathlib.Path(argv[1])
    include = pathlib.Path(sysconfig.get_paths()['include'])
    if not (include / 'Python.h').is_file():
        print(f'Python.h not found in {include}: install the Python 3.11 development headers '
              '(e.g. apt install python3.11-dev)')
        return 1
    fixed = 0
    for path in (venv / 'share').glob('*/cmake/*.cmake'):
        text = path.read_text()
        if BUILD_PREFIX not in text:
            continue
        for old, new in REPLACEMENTS.items():
            text = text.replace(old, new)
        if BUILD_PREFIX in text:
            print(f'{path}: unknown {BUILD_PREFIX} path left after the fix')
            return 1
        path.write_text(text)
        fixed += 1
    print(f'fixed {fixed} CMake export files')
    return 0


if __name__ == '__main__':
    sys.exit(main(sys.argv))
