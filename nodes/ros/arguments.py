"""Checks of ``--ros-args`` before rcl parses them (ROS-free).

rcl has two silent behaviours a user cannot see from the node:

- a ``-p name:=value`` whose YAML type differs from the type the ``--params-file`` gives the
  same parameter is dropped, and the file's value is used (``-p vehicle.mass_kg:=heavy``
  beside a file with ``mass_kg: 1477.0`` runs with 1477 kg);
- a parameter file nested tens of thousands of levels deep takes rcl's parser many seconds.

:func:`check_ros_arguments` reads the parameter files with the package's bounded YAML loader
(:func:`nodes.common.config.load_yaml`: no aliases, bounded depth and size) and compares
every ``-p`` override's type with the file's, so both are refused with one line naming the
parameter instead. Integers and floats count as the same kind (rcl accepts that change).
:func:`preflight` is what both executables (``energy_estimator``, ``can_bridge``) run on their
command line before ``rclpy.init``.
"""
from pathlib import Path
import sys

import yaml

from energy_models.params import ConfigError


def split_ros_arguments(argv):
    """(parameter files, ``name:=value`` overrides) of the ``--ros-args`` sections of argv."""
    files, params = [], []
    in_ros = False
    i = 0
    argv = list(argv)
    while i < len(argv):
        a = argv[i]
        if a == '--ros-args':
            in_ros = True
        elif a == '--':
            in_ros = False
        elif in_ros and a in ('-p', '--param') and i + 1 < len(argv):
            params.append(argv[i + 1])
            i += 1
        elif in_ros and a == '--params-file' and i + 1 < len(argv):
            files.append(argv[i + 1])
            i += 1
        i += 1
    return files, params


def kind_of(value):
    """The ROS parameter kind of a YAML value: bool, number, string, list of ..., empty."""
    if value is None:
        return 'empty'
    if isinstance(value, bool):
        return 'bool'
    if isinstance(value, (int, float)):
        return 'number'
    if isinstance(value, str):
        return 'string'
    if isinstance(value, (list, tuple)):
        kinds = {kind_of(v) for v in value}
        return 'list' if not kinds else 'list of ' + '/'.join(sorted(kinds))
    return type(value).__name__


def _file_parameters(path):
    from nodes.common.config import flatten, load_yaml, read_text
    try:
        doc = load_yaml(read_text(path), str(path))
    except yaml.YAMLError as exc:
        raise ConfigError(f'--params-file {path}: not valid YAML: '
                          f'{" ".join(str(exc).split())}') from None
    flat = {}
    if isinstance(doc, dict):
        for body in doc.values():
            if isinstance(body, dict) and isinstance(body.get('ros__parameters'), dict):
                flat.update(flatten(body['ros__parameters']))
    return flat


def check_ros_arguments(argv):
    """Raise ConfigError for parameter files or ``-p`` overrides rcl would mishandle."""
    from nodes.common.config import load_yaml
    files, params = split_ros_arguments(argv)
    in_file = {}
    for f in files:
        if not Path(f).is_file():       # rcl: two lines ("Couldn't parse params file ...")
            raise ConfigError(f'--params-file {f}: '
                              + ('is a directory' if Path(f).is_dir() else 'no such file'))
        for k, v in _file_parameters(f).items():
            in_file[k] = (v, f)
    for p in params:
        if ':=' not in p:
            continue
        name, raw = p.split(':=', 1)
        name = name.rsplit(':', 1)[-1]          # node_name:param:=value
        try:
            value = load_yaml(raw, f'-p {name}')
        except yaml.YAMLError as exc:
            raise ConfigError(f'-p {p}: not a valid YAML value ({" ".join(str(exc).split())})'
                              ) from None
        if name not in in_file:
            continue
        fv, f = in_file[name]
        if kind_of(value) != kind_of(fv) and kind_of(fv) != 'empty':
            raise ConfigError(
                f'-p {name}:={raw}: a {kind_of(value)}, but --params-file {f} gives {name} '
                f'as a {kind_of(fv)} ({fv!r}); ROS would silently keep the file\'s value: give '
                f'a {kind_of(fv)}')


def preflight(argv, node_name):
    """Check ``argv`` (:func:`check_ros_arguments`) before ``rclpy.init``.

    Returns None when rcl may have it, else 2 after one line ``NODE: error: ...`` on stderr.
    """
    try:
        check_ros_arguments(argv)       # what rcl would drop silently or parse for seconds
    except ValueError as exc:
        print(f'{node_name}: error: {exc}', file=sys.stderr)
        return 2
    return None
