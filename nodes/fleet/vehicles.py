"""Which vehicle, and which config, each source of a fleet run belongs to.

``VEHICLES.yaml``::

    default:                       # optional: sources no rule below claims
      config: icev_compact
      id: '{parent}'               # '{parent}': name of the source's directory; or a fixed id
    metadata_key: vehicle_id       # read bag metadata.yaml custom_data[vehicle_id] (opt-in)
    manifest: manifest.csv         # CSV: path,vehicle_id (paths relative to the CSV or absolute)
    vehicles:
      van-01:
        config: bev_compact        # vehicle YAML (relative to this file) or bundled name
        set: [battery.soc_init=0.8]
        paths: ['*/van-01/*']      # fnmatch patterns on the source path or URL
        topics: topics.yaml        # bag topic map (optional)
        can_map: ev_example_map    # CAN signal map (CAN logs; its dbc: key may name the DBC)
        dbc: ev_example            # optional DBC when the map names none

The vehicle id comes from, first match wins: the manifest, the bag's metadata, a vehicle's
``paths`` patterns, then ``default``. The config comes from that vehicle's entry (or
``default``). A source nobody claims becomes an error row. ``--config`` alone is the same as a
``default`` with that config and ``id: '{parent}'``.
"""
import csv
from dataclasses import dataclass, field
import fnmatch
import hashlib
import json
import os
from pathlib import Path

import yaml

FIELDS = ('config', 'set', 'topics', 'can_map', 'dbc')
TOP_KEYS = ('default', 'vehicles', 'manifest', 'metadata_key')
DEFAULT_METADATA_KEY = 'vehicle_id'


class VehiclesError(ValueError):
    """A VEHICLES.yaml or manifest that cannot be used (one-line message)."""


@dataclass(frozen=True)
class Assignment:
    """The vehicle of a source and everything its evaluation reads besides the file."""

    vehicle_id: str
    config: str
    overrides: tuple = ()
    topics: str = None
    can_map: str = None
    dbc: str = None


@dataclass
class VehicleMap:
    """Rules mapping sources to :class:`Assignment` s (see the module docstring)."""

    vehicles: dict = field(default_factory=dict)
    default: dict = None
    manifest: dict = field(default_factory=dict)
    metadata_key: str = None

    def assign(self, url, metadata=None):
        """The :class:`Assignment` of source ``url`` (``metadata``: its bag metadata, if any).

        Raises VehiclesError when no rule claims the source.
        """
        vid = self.manifest.get(_norm(url))
        how = 'manifest'
        if vid is None and metadata and self.metadata_key:
            vid = (metadata.get('custom_data') or {}).get(self.metadata_key)
            how = 'metadata'
        if vid is None:
            for name, spec in self.vehicles.items():
                if any(fnmatch.fnmatch(url, p) for p in spec.get('paths', ())):
                    vid, how = name, 'paths'
                    break
        if vid is None and self.default is not None:
            vid = _default_id(self.default.get('id', '{parent}'), url)
            how = 'default'
        if vid is None:
            raise VehiclesError('no vehicle: not in the manifest, no metadata '
                                f'{self.metadata_key!r}, no paths pattern and no default')
        spec = self.vehicles.get(vid) or self.default
        if spec is None or not spec.get('config'):
            raise VehiclesError(f'vehicle {vid!r} (from the {how}) has no config: add it under '
                                'vehicles: or give a default config')
        return Assignment(str(vid), spec['config'], tuple(spec.get('set') or ()),
                          spec.get('topics'), spec.get('can_map'), spec.get('dbc'))


def _norm(url):
    return url if '://' in url else os.path.abspath(url)


def _default_id(template, url):
    parent = url.rstrip('/').rsplit('/', 2)
    parent = parent[-2] if len(parent) >= 2 else ''
    return str(template).replace('{parent}', parent or 'unknown')


def _resolve(value, base):
    """A file named relative to ``base`` becomes absolute; a bundled name stays as it is."""
    if value is None:
        return None
    p = Path(str(value)).expanduser()
    if not p.is_absolute() and (base / p).exists():
        return str((base / p).resolve())
    return str(p.resolve()) if p.exists() else str(value)


def _spec(doc, where, base):
    if not isinstance(doc, dict):
        raise VehiclesError(f'{where}: expected a mapping of {", ".join(FIELDS)}')
    unknown = set(doc) - set(FIELDS) - {'paths', 'id'}
    if unknown:
        raise VehiclesError(f'{where}: unknown keys {sorted(unknown)} '
                            f'(known: {", ".join(FIELDS)}, paths, id)')
    out = dict(doc)
    for k in ('config', 'topics', 'can_map', 'dbc'):
        out[k] = _resolve(doc.get(k), base)
    sets = doc.get('set') or []
    if isinstance(sets, str):
        sets = [sets]
    out['set'] = [str(s) for s in sets]
    paths = doc.get('paths') or []
    out['paths'] = [paths] if isinstance(paths, str) else [str(p) for p in paths]
    return out


def read_manifest(path):
    """``{absolute path or URL: vehicle id}`` from a CSV with ``path`` and ``vehicle_id``."""
    path = Path(path)
    try:
        with open(path, newline='') as fh:
            rows = list(csv.DictReader(fh))
    except OSError as exc:
        raise VehiclesError(f'manifest {path}: {exc.strerror or exc}') from None
    if rows and not {'path', 'vehicle_id'} <= set(rows[0]):
        raise VehiclesError(f'manifest {path}: needs the columns path,vehicle_id '
                            f'(has {", ".join(rows[0])})')
    out = {}
    for row in rows:
        p = row['path'].strip()
        if '://' not in p and not os.path.isabs(p):
            p = str(path.parent / p)
        out[_norm(p)] = row['vehicle_id'].strip()
    return out


def load_vehicles(path=None, config=None, overrides=(), topics=None, can_map=None, dbc=None):
    """The :class:`VehicleMap` of ``--vehicles`` and/or the ``--config`` default.

    Command-line ``--config``/``--set``/``--topics``/``--can-map``/``--dbc`` make (or complete)
    the default entry.
    """
    vmap = VehicleMap()
    if path is not None:
        path = Path(path)
        try:
            doc = yaml.safe_load(path.read_text())
        except OSError as exc:
            raise VehiclesError(f'{path}: {exc.strerror or exc}') from None
        except yaml.YAMLError as exc:
            raise VehiclesError(f'{path}: not valid YAML ({" ".join(str(exc).split())})') \
                from None
        if not isinstance(doc, dict):
            raise VehiclesError(f'{path}: expected a mapping with {", ".join(TOP_KEYS)}')
        unknown = set(doc) - set(TOP_KEYS)
        if unknown:
            raise VehiclesError(f'{path}: unknown keys {sorted(unknown)} '
                                f'(known: {", ".join(TOP_KEYS)})')
        base = path.parent.resolve()
        vehicles = doc.get('vehicles') or {}
        if not isinstance(vehicles, dict):
            raise VehiclesError(f'{path}: vehicles: must map vehicle ids to their entries')
        vmap.vehicles = {str(k): _spec(v or {}, f'{path}: vehicle {k}', base)
                         for k, v in vehicles.items()}
        if doc.get('default') is not None:
            vmap.default = _spec(doc['default'], f'{path}: default', base)
        if doc.get('manifest'):
            vmap.manifest = read_manifest(_resolve(doc['manifest'], base))
        if doc.get('metadata_key') is not None:
            vmap.metadata_key = str(doc['metadata_key'] or DEFAULT_METADATA_KEY)
    cli = {k: v for k, v in dict(config=config, topics=topics, can_map=can_map,
                                 dbc=dbc).items() if v is not None}
    if cli or overrides:
        d = dict(vmap.default or {'id': '{parent}'})
        d.update({k: _resolve(v, Path.cwd()) for k, v in cli.items()})
        d['set'] = list(d.get('set') or []) + list(overrides)
        vmap.default = d
    if not vmap.vehicles and vmap.default is None:
        raise VehiclesError('give --vehicles VEHICLES.yaml or --config VEHICLE.yaml')
    return vmap


def _file_digest(name, resolver):
    """SHA-256 of the file a config argument names (bundled names resolved), or the name."""
    if name is None:
        return None
    try:
        path = resolver(name)
        return hashlib.sha256(Path(path).read_bytes()).hexdigest()
    except (OSError, ValueError):
        return f'unresolved:{name}'


def config_hash(assignment, kind, options=None):
    """16 hex digits identifying what a source's result depends on besides the file itself.

    The bytes of the vehicle config, topic map, signal map and DBC (bundled names resolved),
    the overrides, the vehicle id, the source kind and the evaluation ``options``.
    """
    from nodes.common.config import config_path
    from nodes.can.paths import bundled

    doc = dict(kind=kind, vehicle_id=assignment.vehicle_id,
               config=_file_digest(assignment.config, config_path),
               overrides=list(assignment.overrides),
               topics=_file_digest(assignment.topics, Path),
               can_map=_file_digest(assignment.can_map, lambda n: bundled(n, '.yaml')),
               dbc=_file_digest(assignment.dbc, lambda n: bundled(n, '.dbc')),
               options=options or {})
    text = json.dumps(doc, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]
