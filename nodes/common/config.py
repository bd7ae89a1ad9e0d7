"""Vehicle config files: ROS 2 parameter YAML in, validated :class:`Config` out.

A vehicle file is a ROS parameters file, so ``--ros-args --params-file`` and the CLI read the
same thing::

    /**:
      ros__parameters:
        vehicle: {powertrain: bev, mass_kg: 1477.0}
        battery: {capacity_ah: 66.2, ocv_v: [360.0]}

Nested keys flatten with dots (``battery.capacity_ah``), exactly as ROS does. The node-name
key may be ``/**``, a node name (``energy_estimator``) or a namespaced name; parameters that
belong to the ROS node rather than the vehicle (``node.*``, ``use_sim_time``) are split off.
"""
import copy
import hashlib
from pathlib import Path
import sys

import yaml

from energy_models import validate_config
from energy_models.params import ConfigError

NODE_PREFIXES = ('node.', 'topics.', 'qos.', 'qos_overrides.')
MAX_YAML_DEPTH = 64                 # nesting of mappings/sequences in a YAML file
MAX_YAML_BYTES = 16 * 1024 * 1024   # a parameters file is kilobytes


class _BoundedLoader(yaml.SafeLoader):
    """PyYAML's safe loader without aliases and with bounded nesting.

    Aliases (``*name``) are refused, as rcl's parameter-file parser refuses them: expanded
    by a flattener they turn a few hundred bytes into gigabytes (an "alias bomb"). Nesting
    deeper than :data:`MAX_YAML_DEPTH` is refused before Python's recursion limit is hit.
    """

    def __init__(self, stream):
        super().__init__(stream)
        self._depth = 0

    def compose_node(self, parent, index):
        """Compose one node, refusing aliases and excessive depth."""
        if self.check_event(yaml.AliasEvent):
            ev = self.peek_event()
            raise yaml.composer.ComposerError(
                None, None, f'YAML aliases (*{ev.anchor}) are not supported (ROS parameter '
                'files do not allow them either)', ev.start_mark)
        self._depth += 1
        try:
            if self._depth > MAX_YAML_DEPTH:
                raise yaml.composer.ComposerError(
                    None, None, f'nested deeper than {MAX_YAML_DEPTH} levels',
                    self.peek_event().start_mark)
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1


def load_yaml(text, what='YAML'):
    """Parse YAML ``text`` safely (no tags, no aliases, bounded depth and size).

    Raises ``yaml.YAMLError`` (a ConfigError-like message is the caller's) for bad input.
    """
    if len(text) > MAX_YAML_BYTES:
        raise yaml.YAMLError(f'{what} is {len(text)} bytes, more than the '
                             f'{MAX_YAML_BYTES} allowed')
    return yaml.load(text, Loader=_BoundedLoader)


def read_text(path):
    """Text of a (small) input file, refusing one larger than :data:`MAX_YAML_BYTES`."""
    path = Path(path)
    try:
        size = path.stat().st_size
        if size > MAX_YAML_BYTES:
            raise ConfigError(f'{path}: {size} bytes, more than the {MAX_YAML_BYTES} a '
                              'parameters file may have')
        return path.read_text(encoding='utf-8-sig')
    except UnicodeDecodeError as exc:
        raise ConfigError(f'{path}: not UTF-8 text ({exc.reason} at byte {exc.start})') \
            from None
    except IsADirectoryError:
        raise ConfigError(f'{path}: is a directory') from None


def load_yaml_file(path, what, error=ConfigError):
    """Parsed YAML of the file ``path``, bounded (:func:`read_text`, :func:`load_yaml`).

    ``what`` names the file in the not-found error (``FileNotFoundError``); invalid YAML is
    raised as ``error`` with a one-line message.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f'{what} not found: {path}')
    try:
        return load_yaml(read_text(path), str(path))
    except yaml.YAMLError as exc:
        raise error(f'{path}: invalid YAML: {_one_line(exc)}') from None


ROS_RESERVED = ('use_sim_time', 'start_type_description_service')


def share_dir():
    """Directory holding this package's ``config/`` (installed share/ or the source tree)."""
    candidates = []
    try:
        from ament_index_python.packages import get_package_share_directory
        candidates.append(Path(get_package_share_directory('vehicle_energy')))
    except Exception:  # noqa: BLE001 - ament index absent or package not registered
        pass
    candidates += [Path(sys.prefix) / 'share' / 'vehicle_energy',
                   Path(__file__).resolve().parents[2]]
    for c in candidates:
        if (c / 'config').is_dir():
            return c
    raise FileNotFoundError('cannot find the vehicle_energy config/ directory')


def config_path(name_or_path):
    """Resolve a config argument: an existing path, or a bundled name (``bev_compact``)."""
    p = Path(name_or_path)
    if p.is_file():
        return p
    bundled = share_dir() / 'config' / (p.name if p.suffix else p.name + '.yaml')
    if bundled.is_file():
        return bundled
    if p.is_dir():
        raise FileNotFoundError(f'config {name_or_path!r} is a directory: give a YAML file or '
                                f'the name of a bundled config in {bundled.parent}')
    raise FileNotFoundError(f'config {name_or_path!r} not found (no such file, and no bundled '
                            f'config of that name in {bundled.parent})')


def flatten(tree, prefix=''):
    """Flatten nested dicts into dotted keys (ROS parameter naming)."""
    flat = {}
    for key, value in tree.items():
        name = f'{prefix}{key}'
        if isinstance(value, dict):
            flat.update(flatten(value, name + '.'))
        else:
            flat[name] = value
    return flat


_PARSED = {}                # (path, SHA-1 of the text) -> flat parameters: one parse per content
_PARSED_MAX = 64


def read_parameters(path):
    """All parameters of a ROS params YAML file as a flat dict (every node section merged).

    Parsed files are kept per process by path and content (the file is read every time,
    parsed once per content), so evaluating thousands of files with one vehicle file parses
    it once; callers get their own copy.
    """
    path = Path(path)
    text = read_text(path)
    key = (str(path), hashlib.sha1(text.encode()).hexdigest())
    if key in _PARSED:
        return copy.deepcopy(_PARSED[key])
    flat = _parse_parameters(path, text)
    if len(_PARSED) >= _PARSED_MAX:
        _PARSED.clear()
    _PARSED[key] = copy.deepcopy(flat)
    return flat


def _parse_parameters(path, text):
    try:
        doc = load_yaml(text, str(path))
    except yaml.YAMLError as exc:
        raise ConfigError(f'{path}: not valid YAML: {_one_line(exc)}') from None
    if not isinstance(doc, dict):
        raise ConfigError(f'{path}: expected a ROS parameters file (/**: ros__parameters: ...)')
    flat = {}
    for node, body in doc.items():
        if not isinstance(body, dict) or 'ros__parameters' not in body:
            raise ConfigError(f'{path}: section {node!r} has no ros__parameters')
        flat.update(flatten(body['ros__parameters'] or {}))
    return flat


def _one_line(exc):
    return ' '.join(str(exc).split())


def split_node_parameters(flat):
    """(vehicle parameters, node parameters) of a flat parameter dict."""
    vehicle, node = {}, {}
    for k, v in flat.items():
        (node if k.startswith(NODE_PREFIXES) or k in ROS_RESERVED else vehicle)[k] = v
    return vehicle, node


def parse_override(text):
    """``key=value`` from ``--set`` into (key, value), the value parsed as a YAML scalar/list."""
    if '=' not in text:
        raise ConfigError(f'--set {text!r}: expected key=value (e.g. battery.soc_init=0.6)')
    key, raw = text.split('=', 1)
    try:
        value = load_yaml(raw, f'--set {key}')
    except yaml.YAMLError:
        value = raw
    return key.strip(), value


def load_config(name_or_path, overrides=()):
    """Validated vehicle config from a file (or bundled name) and ``key=value`` overrides."""
    path = config_path(name_or_path)
    vehicle, _ = split_node_parameters(read_parameters(path))
    node = {}
    for item in overrides:
        key, value = parse_override(item) if isinstance(item, str) else item
        (node if key.startswith('node.') else vehicle)[key] = value
    if node:            # not used here, but validated as everywhere else
        from nodes.estimator.core import validate_node_params
        validate_node_params(node)
    try:
        return validate_config(vehicle)
    except ConfigError as exc:
        raise ConfigError(f'{path}: {exc}') from None


def node_parameters(config, overrides=()):
    """The ``node.*`` parameters of a vehicle file (input age limit, gap, stamps).

    ``overrides`` are ``key=value`` strings; the ``node.*`` ones are applied. Every
    ``node.*`` value is validated as the node validates it (names, types, ranges: a
    ConfigError names the parameter and its allowed range); defaults are filled in.
    """
    path = config_path(config)
    params = split_node_parameters(read_parameters(path))[1]
    for item in overrides:
        key, value = parse_override(item)
        if key.startswith('node.'):
            params[key] = value
    from nodes.estimator.core import validate_node_params   # the node's own validation
    node = {k: v for k, v in params.items() if k.startswith('node.')}
    try:
        params.update(validate_node_params(node))
    except ConfigError as exc:
        raise ConfigError(f'{exc} (node.* parameters of {path.name} and --set)') from None
    return params
