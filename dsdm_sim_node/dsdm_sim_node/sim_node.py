import sys


def main(argv=None):
    print('usage: node [--ros-args ...]')
    return 0
