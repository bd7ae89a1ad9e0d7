"""Engine spec-sheet table of the EPA gasoline validation (``config/validation/engine_specs.csv``).

The EPA Test Car List names displacement, cylinders and rated power, not the engine's
technology. The table gives, per engine family, what the manufacturers publish: aspiration,
geometric compression ratio, valve-timing cycle (Otto, Atkinson, Miller), injection, cylinder
deactivation and standard stop-start. It is a spec-sheet input like the rated power, not a
per-make correction: each field maps to a physical input of the generic engine whose
constants are global (:func:`spec_values`).

Join (:func:`engine_spec`): the first line of the table whose make equals the row's exactly
(the list writes some makes in two ways, e.g. ``AUDI`` and ``Audi`` rows of different
submitters; the table follows it), whose displacement is within
:data:`DISPLACEMENT_TOL_L` of the list's, whose cylinders equal the list's (empty on either
side = any), whose ``model_pattern`` (a regular expression, case-insensitive) is found in
the list's model (empty = any) and whose ``hp_min`` <= rated hp <= ``hp_max`` (empty =
unbounded). An empty field is unknown: the list-only rule applies for it.
"""
import math
from pathlib import Path
import re

from energy_models.params import ConfigError
from nodes.common.config import share_dir
from nodes.validation import testlist

TABLE = share_dir() / 'config' / 'validation' / 'engine_specs.csv'
COLUMNS = ('make', 'model_pattern', 'displacement_l', 'cylinders', 'hp_min', 'hp_max',
           'engine', 'aspiration', 'compression_ratio', 'cycle', 'injection',
           'cylinder_deactivation', 'stop_start', 'source')
CHOICES = {'aspiration': ('natural', 'turbo', 'supercharged', 'twincharged',
                          'electric-assist-turbo'),
           'cycle': ('otto', 'atkinson', 'miller'), 'injection': ('pfi', 'di', 'dual'),
           'cylinder_deactivation': ('Y', 'N'), 'stop_start': ('Y', 'N')}
# published engine geometry and ratings, joined by line (bench/make_engine_specs.py); a
# table without them is read as if they were empty
GEOMETRY_COLUMNS = ('bore_mm', 'stroke_mm', 'valvetrain', 'rated_power_rpm', 'peak_torque_nm',
                    'peak_torque_rpm_low', 'peak_torque_rpm_high', 'redline_rpm',
                    'geometry_source')
GEOMETRY_RANGES = {'bore_mm': (30.0, 200.0), 'stroke_mm': (30.0, 200.0),
                   'rated_power_rpm': (2500.0, 12000.0), 'peak_torque_nm': (10.0, 3000.0),
                   'peak_torque_rpm_low': (500.0, 12000.0),
                   'peak_torque_rpm_high': (500.0, 12000.0), 'redline_rpm': (2500.0, 12000.0)}
VALVETRAINS = ('dohc', 'sohc', 'ohv')
DISPLACEMENT_TOL_L = 0.05
COMPRESSION_RANGE = (6.0, 25.0)          # engine.compression_ratio's schema range
BOOSTED = ('turbo', 'supercharged', 'twincharged', 'electric-assist-turbo')
# a 48 V belt or crank starter-generator named in the engine line (the list does not name
# these mild hybrids): an electrically assisted turbocharger or compressor runs from it too
MILD_HYBRID_ENGINE = re.compile(r'48 ?v\b|\bisg\b|eq ?boost|\bmhev\b|mild hybrid', re.I)

_TABLE = []


def table_number(entry, key, line, name, positive=False):
    """The number in column ``key`` of a spec-table line, None when empty.

    Not a number, not finite (or, with ``positive``, not > 0): a :class:`ConfigError` naming
    the table ``name``, the line and the column.
    """
    text = (entry.get(key) or '').strip()
    if not text:
        return None
    try:
        value = float(text)
    except ValueError:
        raise ConfigError(f'{name} line {line}: {key} = {text!r} is not a number') \
            from None
    if not math.isfinite(value):
        raise ConfigError(f'{name} line {line}: {key} = {text!r} is not finite')
    if positive and value <= 0:
        raise ConfigError(f'{name} line {line}: {key} = {text!r} must be > 0')
    return value


def table_lines(entries, columns, name):
    """(line number, entry, fields) of each spec-table line; the header is line 1.

    ``fields``: every column of ``columns`` stripped (empty = ''), and ``line``; a column
    absent from the table is a :class:`ConfigError` naming the table.
    """
    for line, e in enumerate(entries, start=2):
        missing = [k for k in columns if k not in e]
        if missing:
            raise ConfigError(f'{name}: missing columns {", ".join(missing)}')
        p = {k: (e.get(k) or '').strip() for k in columns}
        p['line'] = line
        yield line, e, p


def model_regex(p, name):
    """The compiled ``model_pattern`` of a table line (case-insensitive), or a ConfigError."""
    try:
        return re.compile(p['model_pattern'], re.IGNORECASE)
    except re.error as exc:
        raise ConfigError(f'{name} line {p["line"]}: model_pattern '
                          f'{p["model_pattern"]!r}: {exc}') from None


def parse(entries, name=TABLE.name):
    """Checked table lines: numbers as floats (None = empty), choices checked, regex compiled.

    A bad line is a :class:`ConfigError` naming its line (the header is line 1) and field.
    """
    out = []
    for line, e, p in table_lines(entries, COLUMNS, name):
        for key in ('displacement_l', 'cylinders', 'hp_min', 'hp_max', 'compression_ratio'):
            p[key] = table_number(e, key, line, name)
        _parse_geometry(e, p, line, name)
        if p['displacement_l'] is None:
            raise ConfigError(f'{name} line {line}: displacement_l is required')
        cr = p['compression_ratio']
        if cr is not None and not COMPRESSION_RANGE[0] <= cr <= COMPRESSION_RANGE[1]:
            raise ConfigError(f'{name} line {line}: compression_ratio = {cr:g} outside '
                              f'{COMPRESSION_RANGE[0]:g}-{COMPRESSION_RANGE[1]:g}')
        for key, allowed in CHOICES.items():
            if p[key] and p[key] not in allowed:
                raise ConfigError(f'{name} line {line}: {key} = {p[key]!r}, allowed '
                                  f'{", ".join(allowed)} or empty')
        p['regex'] = model_regex(p, name)
        out.append(p)
    return out


def _parse_geometry(e, p, line, name):
    """The geometry columns of a line into ``p``: numbers in range, choices, consistency."""
    for key in GEOMETRY_COLUMNS:
        p[key] = (e.get(key) or '').strip()
    for key, (lo, hi) in GEOMETRY_RANGES.items():
        p[key] = table_number(e, key, line, name)
        if p[key] is not None and not lo <= p[key] <= hi:
            raise ConfigError(f'{name} line {line}: {key} = {p[key]:g} outside {lo:g}-{hi:g}')
    if p['valvetrain'] and p['valvetrain'] not in VALVETRAINS:
        raise ConfigError(f"{name} line {line}: valvetrain = {p['valvetrain']!r}, allowed "
                          f"{', '.join(VALVETRAINS)} or empty")
    if (p['bore_mm'] is None) != (p['stroke_mm'] is None):
        raise ConfigError(f'{name} line {line}: bore_mm and stroke_mm go together')
    lo, hi = p['peak_torque_rpm_low'], p['peak_torque_rpm_high']
    if lo is not None and hi is not None and hi < lo:
        raise ConfigError(f'{name} line {line}: peak_torque_rpm_high = {hi:g} below '
                          f'peak_torque_rpm_low = {lo:g}')
    top = p['redline_rpm']
    for key in ('rated_power_rpm', 'peak_torque_rpm_high', 'peak_torque_rpm_low'):
        if top is not None and p[key] is not None and p[key] >= top:
            raise ConfigError(f'{name} line {line}: {key} = {p[key]:g} not below '
                              f'redline_rpm = {top:g}')


def bore_stroke_displacement_l(spec):
    """Swept volume [L] of a line's bore, stroke and cylinders (π/4 B² S z), None if unknown."""
    if spec.get('bore_mm') is None or not spec.get('cylinders'):
        return None
    return math.pi / 4 * spec['bore_mm'] ** 2 * spec['stroke_mm'] * spec['cylinders'] * 1e-6


def load_table(path=None):
    """Parsed lines of the table at ``path`` (default: the shipped one, read once)."""
    if path is not None and path != TABLE:
        return parse(testlist.load_rows(path), Path(path).name)
    if not _TABLE:
        _TABLE.extend(parse(testlist.load_rows(TABLE)) if TABLE.exists() else [])
    return _TABLE


def engine_spec(row, table):
    """The first table line that fits the list row (see the module docstring), or {}.

    A table without a ``cylinders`` column (the hybrid spec table) joins on the others.
    """
    make = row['make'].strip()
    disp = testlist.number(row, 'displacement_l')
    cyl = testlist.number(row, 'cylinders', 0.0)
    hp = testlist.number(row, 'rated_hp')
    model = row.get('model', '')
    for e in table:
        if e['make'] != make:
            continue
        if abs(e['displacement_l'] - disp) > DISPLACEMENT_TOL_L + 1e-9:
            continue
        if e.get('cylinders') is not None and cyl and int(e['cylinders']) != int(cyl):
            continue
        if e['model_pattern'] and not e['regex'].search(model):
            continue
        if e['hp_min'] is not None and hp < e['hp_min']:
            continue
        if e['hp_max'] is not None and hp > e['hp_max']:
            continue
        return e
    return {}


def aspiration(spec, guessed_turbo):
    """Generic-engine aspiration: the table's (any boosted kind: turbo), else the guess.

    Superchargers, twin-charging and electrically assisted turbochargers all give the
    boosted full-load shape (2.26) and the boosted engines' lower typical compression; the
    generic engine has one boosted model.
    """
    kind = spec.get('aspiration', '')
    if kind:
        return 'turbo' if kind in BOOSTED else 'natural'
    return 'turbo' if guessed_turbo else 'natural'


def mild_hybrid(spec):
    """Whether a table line describes a 48 V mild hybrid (starter-generator).

    Aspiration ``electric-assist-turbo`` (the electric compressor or turbocharger assist
    needs the 48 V system) or an engine name with 48 V, ISG, EQ Boost, MHEV or "mild
    hybrid" (:data:`MILD_HYBRID_ENGINE`).
    """
    return bool(spec) and (spec.get('aspiration') == 'electric-assist-turbo'
                           or bool(MILD_HYBRID_ENGINE.search(spec.get('engine', ''))))


def geometry_values(spec):
    """Generic-engine config values of a line's published geometry and ratings (W7)-(W9).

    Bore and stroke (with the valve train; empty: DOHC) give the friction (W7)-(W8); the
    rated-power speed replaces the default rated speed; the peak torque and its speed range
    give the full load (W9) (a torque without its speed is not used; the model ignores
    it where it contradicts the rated power);
    the redline is the maximum and design speed. Empty fields are left out.
    """
    rpm = 2 * math.pi / 60
    out = {}
    if spec.get('bore_mm') is not None:
        out['engine.bore_m'] = spec['bore_mm'] * 1e-3
        out['engine.stroke_m'] = spec['stroke_mm'] * 1e-3
        if spec.get('valvetrain'):
            out['engine.valvetrain'] = spec['valvetrain']
    if spec.get('rated_power_rpm') is not None:
        out['engine.rated_speed_radps'] = spec['rated_power_rpm'] * rpm
    if spec.get('redline_rpm') is not None:
        out['engine.redline_speed_radps'] = spec['redline_rpm'] * rpm
    if spec.get('peak_torque_nm') is not None and spec.get('peak_torque_rpm_low') is not None:
        out['engine.peak_torque_nm'] = spec['peak_torque_nm']
        out['engine.peak_torque_low_speed_radps'] = spec['peak_torque_rpm_low'] * rpm
        hi = spec.get('peak_torque_rpm_high')
        out['engine.peak_torque_high_speed_radps'] = (hi or spec['peak_torque_rpm_low']) * rpm
    return out


def spec_values(spec, guessed_turbo, mild_hybrid, geometry=True):
    """Generic-engine config values of the fields a table line gives (empty: left out).

    The list-only rule stays for every field left empty:

    - aspiration: :func:`aspiration`;
    - compression ratio: ``engine.compression_ratio`` (W4) (empty: the typical ratio);
    - cycle atkinson or miller: ``engine.atkinson`` (W5). A Miller engine (early or late
      intake closing, usually turbocharged) is throttled at part load like any spark-ignition
      engine: below the open throttle its wastegate is open, the manifold is below ambient
      and its pumping loop is an aspirated engine's; the valve timing takes over load control
      from the throttle there exactly as in the Atkinson engine, so it gets the same pumping
      cut. Above the open throttle the boost gives no pumping loss to cut, and (W5) cuts
      none there (i_r);
    - cylinder deactivation Y: ``engine.cylinder_deactivation`` (W6);
    - stop-start Y/N: ``engine.stop_start`` (a 48 V mild hybrid the list names stops anyway);
      empty: the list's mild-hybrid flag;
    - injection: no model input. Direct injection's charge cooling lets an engine run a
      higher compression ratio at the same knock limit; the table gives that ratio, so (W4)
      carries the effect, and at part load (homogeneous charge) port and direct injection
      burn alike;
    - with ``geometry``: the published geometry and ratings (:func:`geometry_values`).
    """
    out = {}
    if spec.get('aspiration'):
        out['engine.aspiration'] = aspiration(spec, guessed_turbo)
    if spec.get('compression_ratio'):
        out['engine.compression_ratio'] = spec['compression_ratio']
    if spec.get('cycle'):
        out['engine.atkinson'] = spec['cycle'] in ('atkinson', 'miller')
    if spec.get('cylinder_deactivation'):
        out['engine.cylinder_deactivation'] = spec['cylinder_deactivation'] == 'Y'
    if spec.get('stop_start'):
        out['engine.stop_start'] = bool(mild_hybrid or spec['stop_start'] == 'Y')
    if geometry:
        out.update(geometry_values(spec))
    return out


def labels(spec, guessed_turbo):
    """Group labels of a row for the report: aspiration, cycle, deactivation, stop-start."""
    if not spec:
        guess = 'turbo' if guessed_turbo else 'natural'
        return {'aspiration': f'not in the table ({guess}, guessed)',
                'cycle': 'not in the table', 'deactivation': 'not in the table',
                'injection': 'not in the table', 'stop_start': 'not in the table'}
    asp = spec['aspiration'] or f"unknown ({'turbo' if guessed_turbo else 'natural'}, guessed)"
    yes_no = {'Y': 'yes', 'N': 'no'}
    return {'aspiration': asp, 'cycle': spec['cycle'] or 'unknown',
            'deactivation': yes_no.get(spec['cylinder_deactivation'], 'unknown'),
            'injection': spec['injection'] or 'unknown',
            'stop_start': yes_no.get(spec['stop_start'], 'unknown')}
