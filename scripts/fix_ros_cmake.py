#!/usr/bin/env python3
"""Rewrite the build machine's paths baked into the ROS wheels' exported CMake targets.

The ros-* wheels' <prefix>/share/*/cmake/*.cmake files name include directories
of the machine that built them (/opt/python/cp311-cp311/...). CMake's generate
step then fails with "Imported target ... includes non-existent path". This
script points them at this interpreter's Python and numpy include directories.
Idempotent: a second run changes nothing. Run it with the venv's interpreter
after every dependency install.
"""
import sys
import sysconfig
from pathlib import Path

import numpy

REWRITES = {
    '/opt/python/cp311-cp311/lib/python3.11/site-packages/numpy/_core/include': numpy.get_include(),
    '/opt/python/cp311-cp311/include/python3.11': sysconfig.get_paths()['include'],
}


def main():
    share = Path(sys.prefix) / 'share'
    changed = 0
    for path in sorted(share.rglob('*.cmake')):  # share/<pkg>/cmake/*.cmake and any deeper
        if not path.is_file():
            continue
        text = path.read_text()
        new = text
        for old, repl in REWRITES.items():
            new = new.replace(old, repl)
        if new != text:
            path.write_text(new)
            changed += 1
    print(f'fix_ros_cmake: {changed} file(s) changed under {share}')


if __name__ == '__main__':
    main()
