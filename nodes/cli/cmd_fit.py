"""``vehicle-energy fit``: calibrate model coefficients from measured data (least squares).

``fit engine MAP.csv``    speed, torque, fuel power or fuel rate → k_e0..k_e4 (+ full load)
``fit motor MAP.csv``     speed, torque, electric power or efficiency → k_m0..k_m7, base speed
``fit roadload RUN.csv``  time, speed of a coast-down → C0, C1, C2 (needs the mass)
``fit ride RIDE.fit``      a ride with a power meter → CdA, C_rr, mass, drivetrain efficiency
                          (virtual elevation + least squares on power; see nodes.rides.calibrate)
``fit trip LOG``          time, speed (grade) and fuel rate or battery power (CSV or bag) →
                          C0 scale, Willans/motor-loss scale, auxiliary power (needs --config)
``fit tests TESTS.csv``   measured fuel per distance of whole tests (a bundled cycle or a trace
                          CSV per row) → the engine efficiency factor (W10) (needs --config)

Columns are found by name (``speed``/``rpm``, ``torque``, ``fuel_rate``, ``fuel_power``,
``power``, ``efficiency``, ``time``, ``grade``...) with the unit taken from the header
(``speed [rpm]``, ``torque (Nm)``, ``fuel_g_s``, ``speed_kmh``) or ``--units role=unit``.
The physics is in :mod:`energy_models.fitting`; this module reads files, converts units,
prints the goodness of fit and writes a config fragment (ROS ``ros__parameters`` YAML).
"""
import csv
import json
import math
from pathlib import Path
import re
import sys

from nodes.common.lazy import lazy

from nodes.can.units import to_si
from nodes.cli.args import add_overrides
from nodes.cli.main import CliError

np = lazy('numpy')
yaml = lazy('yaml')
fitting = lazy('energy_models.fitting')

# extra units beyond the CAN table: name -> (factor, offset, si)
_EXTRA_UNITS = {
    'lbf': (4.44822, 0.0, 'N'), 'n': (1.0, 0.0, 'N'), 'kn': (1e3, 0.0, 'N'),
    'lbft': (1.35581795, 0.0, 'N·m'), 'lbf*ft': (1.35581795, 0.0, 'N·m'),
    'ftlb': (1.35581795, 0.0, 'N·m'), 'lb-ft': (1.35581795, 0.0, 'N·m'),
    'hp': (745.699872, 0.0, 'W'), 'ps': (735.49875, 0.0, 'W'),
    'min': (60.0, 0.0, 's'), 'h': (3600.0, 0.0, 's'),
    'radps': (1.0, 0.0, 'rad/s'), 'rad/sec': (1.0, 0.0, 'rad/s'), 'rev/min': (
        2 * math.pi / 60, 0.0, 'rad/s'),
    'mps': (1.0, 0.0, 'm/s'), 'kmph': (1 / 3.6, 0.0, 'm/s'),
    'gps': (1e-3, 0.0, 'kg/s'), 'g_s': (1e-3, 0.0, 'kg/s'), 'kgph': (1 / 3600, 0.0, 'kg/s'),
    'kg_h': (1 / 3600, 0.0, 'kg/s'), 'lph': (1e-3 / 3600, 0.0, 'm^3/s'),
    'l_h': (1e-3 / 3600, 0.0, 'm^3/s'), 'gal/h': (3.785411784e-3 / 3600, 0.0, 'm^3/s'),
    'g/h': (1e-3 / 3600, 0.0, 'kg/s'), 'mg/s': (1e-6, 0.0, 'kg/s'),
    'g/kwh': (1e-3 / 3.6e6, 0.0, 'kg/J'), 'gpkwh': (1e-3 / 3.6e6, 0.0, 'kg/J'),
    'pct': (0.01, 0.0, '1'), 'percent': (0.01, 0.0, '1'), '-': (1.0, 0.0, '1'),
    'frac': (1.0, 0.0, '1'), 'nm': (1.0, 0.0, 'N·m'), 'kw': (1e3, 0.0, 'W'),
    'w': (1.0, 0.0, 'W'), 'mph': (0.44704, 0.0, 'm/s'), 'kmh': (1 / 3.6, 0.0, 'm/s'),
    'kph': (1 / 3.6, 0.0, 'm/s'),
}

# role -> (name patterns, SI unit expected, default unit when the header has none)
ROLES = {
    'speed': (r'^(engine_|motor_|machine_)?(speed|rpm|omega|n)(?![a-z0-9])', 'rad/s', 'rad/s'),
    'torque': (r'^(engine_|motor_|machine_)?(torque|trq)(?![a-z0-9])', 'N·m', 'N·m'),
    'fuel_power': (r'^fuel_?power(?![a-z0-9])', 'W', 'W'),
    'fuel_rate': (r'^fuel(_?(rate|flow|mass_?flow|consumption))?(?![a-z0-9])', 'kg/s', 'g/s'),
    'bsfc': (r'^bsfc(?![a-z0-9])', 'kg/J', 'g/kWh'),
    'electric_power': (r'^(electric(al)?_?power|p_?el|power|battery_?power|dc_?power)(?![a-z0-9])',
                       'W', 'W'),
    'efficiency': (r'^(eff(iciency)?|eta)(?![a-z0-9])', '1', '-'),
    'time': (r'^(t|time|timestamp)(?![a-z0-9])', 's', 's'),
    'vehicle_speed': (r'^(v|speed|vehicle_?speed|velocity)(?![a-z0-9])', 'm/s', 'm/s'),
    'grade': (r'^(grade|slope)(?![a-z0-9])', '1', '-'),
    'run': (r'^(run|pass|segment)(_?(id|no|index))?(?![a-z0-9])', '1', '-'),
}


def unit_factor(unit, si=None):
    """(factor, offset, si_unit) converting ``unit`` to SI; CliError when unknown/mismatched."""
    key = ''.join(str(unit).split())
    conv = _EXTRA_UNITS.get(key.lower()) or to_si(key)
    if conv is None or conv[2] is None:
        raise CliError(f'unknown unit {unit!r}')
    if si and conv[2] != si and not (si == '1' and conv[2] == '1'):
        raise CliError(f'unit {unit!r} is {conv[2]}, expected a unit of {si}')
    return conv


def split_header(name):
    """(base name, unit or None) of a header such as ``speed [rpm]`` or ``fuel_g_s``."""
    text = name.strip()
    m = re.match(r'^(.*?)\s*[\[(]\s*([^\])]*)\s*[\])]\s*$', text)
    if m:
        return m.group(1).strip().lower().replace(' ', '_'), m.group(2).strip()
    base = text.lower().replace(' ', '_')
    for n_parts in (2, 1):
        parts = base.rsplit('_', n_parts)
        if len(parts) == n_parts + 1:
            tail = '_'.join(parts[1:]) if n_parts == 2 else parts[1]
            cand = tail if n_parts == 1 else tail.replace('_', '/')
            for c in (tail, cand):
                if c in _EXTRA_UNITS or to_si(c) is not None:
                    return parts[0], c
    return base, None


def read_table(path):
    """Columns of a CSV (comma, semicolon or tab separated) as dict header -> float array."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f'{path}: ' + ('is a directory, not a CSV file' if path.is_dir()
                                               else 'no such file'))
    try:
        text = path.read_text(encoding='utf-8-sig')
    except UnicodeDecodeError as exc:
        raise CliError(f'{path}: not a text CSV file ({exc.reason} at byte {exc.start})') \
            from None
    lines = [ln for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith('#')]
    if len(lines) < 2:
        raise CliError(f'{path}: needs a header row and data rows')
    try:
        dialect = csv.Sniffer().sniff(lines[0], delimiters=',;\t')
    except csv.Error:
        dialect = csv.excel
    rows = list(csv.reader(lines, dialect))
    header = [h.strip() for h in rows[0]]
    cols = {h: [] for h in header}
    for r in rows[1:]:
        for i, h in enumerate(header):
            cell = r[i].strip() if i < len(r) else ''
            try:
                cols[h].append(float(cell.replace(',', '.')) if dialect.delimiter != ','
                               else float(cell))
            except ValueError:
                cols[h].append(float('nan'))
    return {h: np.array(v, dtype=float) for h, v in cols.items()}


def pick(table, role, units=None, required=True, exclude=()):
    """(SI array, header, unit used) of the column for ``role``; CliError when absent."""
    pattern, si, default = ROLES[role]
    found = None
    for header in table:
        if header in exclude:
            continue
        base, unit = split_header(header)
        full = header.strip().lower().replace(' ', '_')
        if re.search(pattern, base) or re.search(pattern, full):
            found = (header, unit)
            break
    if found is None:
        if required:
            raise CliError(f'no {role} column (looked for a header matching {pattern!r}; '
                           f'have {list(table)})')
        return None, None, None
    header, unit = found
    base = split_header(header)[0]
    if unit is None and base in ('rpm', 'kmh', 'kph', 'mph'):
        unit = base                              # a column named after its unit ("rpm")
    unit = (units or {}).get(role) or unit or default
    f, off, _ = unit_factor(unit, si)
    return table[header] * f + off, header, unit


def parse_units(items):
    """``['speed=rpm', 'fuel_rate=g/s,torque=lbft']`` → dict role -> unit."""
    out = {}
    for item in items or ():
        for part in item.split(','):
            if not part.strip():
                continue
            if '=' not in part:
                raise CliError(f'--units {part!r}: expected role=unit (roles: {", ".join(ROLES)})')
            k, v = part.split('=', 1)
            k = k.strip()
            if k not in ROLES:
                raise CliError(f'--units {k!r}: unknown role (roles: {", ".join(ROLES)})')
            out[k] = v.strip()
    return out


def fragment(coefficients, comment=''):
    """Config fragment, ROS params YAML nesting the dotted names of ``coefficients``."""
    tree = {}
    for name, value in coefficients.items():
        node = tree
        parts = name.split('.')
        for p in parts[:-1]:
            node = node.setdefault(p, {})
        node[parts[-1]] = _round(value)
    body = yaml.safe_dump({'/**': {'ros__parameters': tree}}, sort_keys=False,
                          default_flow_style=False, allow_unicode=True)
    return (f'# {comment}\n' if comment else '') + body


def _round(x):
    if isinstance(x, (list, tuple, np.ndarray)):
        return [_round(v) for v in x]
    if isinstance(x, (float, np.floating)):
        return float(f'{float(x):.6g}')
    return x


# ------------------------------------------------------------------ subcommands


def _fuel_power(table, units, lhv, density, notes, brake_power=None):
    pf, header, unit = pick(table, 'fuel_power', units, required=False)
    if pf is not None:
        return pf
    bsfc, _, unit = pick(table, 'bsfc', units, required=False)
    if bsfc is not None and brake_power is not None:
        notes.append(f'fuel power = BSFC [{unit}] × T ω × LHV {lhv / 1e6:g} MJ/kg')
        return bsfc * brake_power * lhv
    rate, header, unit = pick(table, 'fuel_rate', units, required=False)
    if rate is not None:
        si = unit_factor(unit)[2]
        if si == 'm^3/s':
            rate = rate * density * 1e3
            notes.append(f'fuel volume rate × density {density:g} kg/L')
        notes.append(f'fuel power = fuel rate [{unit}] × LHV {lhv / 1e6:g} MJ/kg')
        return rate * lhv
    raise CliError('engine map: no fuel column (fuel_power [W/kW], fuel_rate [g/s, kg/h, '
                   'L/h] or bsfc [g/kWh])')


def fit_engine(args):
    """Willans and full-load fits of an engine map."""
    units = parse_units(args.units)
    table = read_table(args.file)
    notes = []
    w, _, _ = pick(table, 'speed', units)
    t, _, _ = pick(table, 'torque', units)
    pf = _fuel_power(table, units, args.lhv, args.density, notes, brake_power=t * w)
    res = fitting.fit_willans(t, w, pf, n_terms=args.terms, affine_only=not args.all_points,
                              affine_margin=args.affine_margin)
    res.notes[:0] = notes
    out = dict(res.coefficients)
    d = res.data
    extra = {'t_eta_nm_by_rpm': {f'{w * 60 / (2 * math.pi):.0f}': round(float(t), 2)
                                 for w, t in zip(d['t_eta_speeds'], d['t_eta_nm'])}}
    above = ~d['used']
    if above.any():
        extra['excluded_points'] = [
            {'rpm': round(float(w) * 60 / (2 * math.pi), 1), 'torque_nm': round(float(t), 2),
             'fuel_power_w': round(float(p), 1), 'willans_w': round(float(f), 1)}
            for w, t, p, f in zip(d['speed_radps'][above], d['torque_nm'][above],
                                  d['fuel_power_w'][above], d['fitted_w'][above])]
    if args.full_load != 'none':
        ew, et = fitting.envelope(w, t)
        try:
            fl = fitting.fit_full_load(ew, et, args.full_load)
            out.update(fl.coefficients)
            extra['full_load'] = fl.summary()
        except fitting.FitError as exc:
            res.notes.append(f'full load not fitted: {exc}')
    return res, out, extra, 'engine map'


def fit_motor(args):
    """Quadratic motor fit of a motor map."""
    units = parse_units(args.units)
    table = read_table(args.file)
    w, _, _ = pick(table, 'speed', units)
    t, _, _ = pick(table, 'torque', units)
    p, _, _ = pick(table, 'electric_power', units, required=False)
    eff = None
    if p is None:
        eff, _, _ = pick(table, 'efficiency', units, required=False)
        if eff is None:
            raise CliError('motor map: no electric power or efficiency column')
    res = fitting.fit_motor(t, w, p, eff, n_terms=args.terms)
    return res, dict(res.coefficients), {}, 'motor map'


def _vehicle(args):
    if not args.config:
        return None
    from nodes.common.config import load_config
    return load_config(args.config, args.overrides)


def fit_roadload(args):
    """C0..C2 from a coast-down run."""
    units = parse_units(args.units)
    table = read_table(args.file)
    t, th, _ = pick(table, 'time', units)
    v, _, _ = pick(table, 'vehicle_speed', units, exclude=(th,))
    cfg = _vehicle(args)
    if args.mass_kg:
        m = args.mass_kg
        mt = m + (args.rotating_mass_kg or 0.0)
    elif cfg is not None:
        m = cfg['vehicle.mass_kg']
        mt = m + cfg['vehicle.rotating_mass_kg']
    else:
        raise CliError('roadload: give the vehicle mass (--mass-kg) or a --config')
    grade, _, _ = pick(table, 'grade', units, required=False)
    slope = 0.0
    if grade is not None:
        slope = float(np.arctan(np.nanmean(grade)))
    runs, _, _ = pick(table, 'run', units, required=False)
    res = fitting.fit_road_load(t, v, mt, m, slope, fit_c1=not args.no_c1, run=runs)
    c = res.coefficients
    lbf, mph = 4.44822, 0.44704
    extra = {'epa_equivalent': {'a_lbf': c['road_load.c0_n'] / lbf,
                                'b_lbf_per_mph': c['road_load.c1_nspm'] * mph / lbf,
                                'c_lbf_per_mph2': c['road_load.c2_ns2pm2'] * mph ** 2 / lbf},
             'power_rmse_w': res.data['power_rmse_w']}
    if 'std_coefficients' in res.data:
        extra['std'] = res.data['std_coefficients']
    return res, dict(c), extra, 'coast-down'


def _trip_series(args, units):
    path = Path(args.file)
    if path.is_dir() or path.suffix in ('.db3', '.mcap'):
        return _bag_series(path, args)
    table = read_table(path)
    t, th, _ = pick(table, 'time', units)
    v, vh, _ = pick(table, 'vehicle_speed', units, exclude=(th,))
    grade, _, _ = pick(table, 'grade', units, required=False)
    slope = np.arctan(np.nan_to_num(grade)) if grade is not None else np.zeros_like(t)
    notes = []
    meas, kind = None, None
    try:
        meas = _fuel_power(table, units, args.lhv, args.density, notes)
        kind = 'fuel'
    except CliError:
        meas, _, _ = pick(table, 'electric_power', units, required=False,
                          exclude=(th, vh))
        kind = 'battery'
    if meas is None:
        raise CliError('trip: no fuel rate/fuel power or battery power column')
    return t, v, slope, meas, kind


def _bag_series(path, args):
    from nodes.bags.bag_io import decode_float64, open_bag
    topics = {'speed': args.speed_topic, 'power': args.power_topic}
    data = {}
    with open_bag(path) as reader:
        for key, topic in topics.items():
            conns = [c for c in reader.connections if c.topic.lstrip('/') == topic.lstrip('/')]
            if not conns:
                raise CliError(f'{path}: no topic {topic!r}')
            stamps, raws = [], []
            for _, ts, raw in reader.messages(connections=conns):
                stamps.append(ts * 1e-9)
                raws.append(raw)
            data[key] = (np.array(stamps), decode_float64(raws))
    t, v = data['speed']
    tp, p = data['power']
    meas = np.interp(t, tp, p, left=np.nan, right=np.nan) * args.power_scale
    kind = 'fuel' if 'fuel' in args.power_topic else 'battery'
    return t - t[0], v, np.zeros_like(t), meas, kind


def fit_trip(args):
    """Refine a vehicle config against a logged trip."""
    from energy_models import build_powertrain, Config, simulate
    from energy_models.road_load import RoadLoad
    units = parse_units(args.units)
    cfg = _vehicle(args)
    if cfg is None:
        raise CliError('trip: give the vehicle --config to refine')
    t, v, slope, meas, kind = _trip_series(args, units)
    ok = np.isfinite(t) & np.isfinite(v)
    t, v, slope, meas = t[ok], np.maximum(v[ok], 0.0), slope[ok], meas[ok]
    if len(t) < 20:
        raise CliError(f'trip: {len(t)} usable samples; need at least 20')
    road = RoadLoad.from_config(cfg)
    base = dict(cfg.values)
    base.update({'road_load.model': 'coefficients', 'road_load.c0_n': road.c0_n,
                 'road_load.c1_nspm': road.c1_nspm, 'road_load.c2_ns2pm2': road.c2_ns2pm2})
    engine = cfg.powertrain in ('icev', 'hev_parallel', 'hev_series') and kind == 'fuel'
    aux_key = 'engine.aux_power_w' if engine else 'electrical.aux_power_w'
    loss_keys = ['engine.k_e0', 'engine.k_e1', 'engine.k_e2', 'engine.k_e3', 'engine.k_e4'] \
        if engine else ['motor.k_m0', 'motor.k_m1', 'motor.k_m2', 'motor.k_m4', 'motor.k_m5',
                        'motor.k_m6']
    names = ['c0_scale', 'engine_fuel_scale' if engine else 'motor_loss_scale', aux_key]
    out_key = 'fuel_power_w' if engine else 'terminal_power_w'

    def values(p):
        vals = dict(base)
        vals['road_load.c0_n'] = base['road_load.c0_n'] * p[0]
        for k in loss_keys:
            vals[k] = base[k] * p[1]
        vals[aux_key] = p[2]
        return vals

    def run(p, ts):               # the validated config with scaled numbers (no re-derivation)
        res = simulate(build_powertrain(Config(values(p), cfg.schema)), ts, v, slope)
        o = res.outputs
        return o['t_s'], o['dt_s'], o[out_key]
    x0 = [1.0, 1.0, base[aux_key]]
    bounds = [(0.3, 3.0), (0.5, 2.0), (0.0, 20000.0)]
    res = fitting.fit_trip(run, names, x0, bounds, t, meas, window_s=args.window_s,
                           holdout_fraction=args.holdout)
    p = [res.coefficients[n] for n in names]
    fitted = values(p)
    coeffs = {k: fitted[k] for k in ['road_load.model', 'road_load.c0_n', 'road_load.c1_nspm',
                                     'road_load.c2_ns2pm2'] + loss_keys + [aux_key]}
    extra = {'scales': res.coefficients, 'report': res.data['report']}
    res.notes.append(f'fitted on the first {100 * (1 - args.holdout):.0f} % of the trip, '
                     f'held out the rest; residuals are {args.window_s:g} s window means')
    return res, coeffs, extra, 'trip'


MPG_L_PER_100KM = 1e5 / 1609.344 * 3.785411784   # L/100 km × mpg (US gallon, statute mile)


def _tests(path):
    """Measured tests of ``fit tests``: a list of dicts for ``family.calibrate_vehicle``.

    CSV columns: ``cycle`` (a bundled cycle name or a trace CSV, relative to the file) and
    the measured fuel, ``fuel_l_per_100km`` (or ``l_per_100km``) or ``mpg``. A bad row is a
    one-line error naming the row (the header is row 1).
    """
    from nodes.common.cycles import load_cycle
    try:
        with open(path, newline='', encoding='utf-8-sig') as fh:
            rows = list(csv.DictReader(fh))
    except (OSError, UnicodeDecodeError) as exc:
        raise CliError(f'{path}: {getattr(exc, "strerror", None) or exc}') from None
    if not rows or 'cycle' not in rows[0]:
        raise CliError(f'{path}: needs a header with cycle and fuel_l_per_100km or mpg, and '
                       'a row per test')
    keys = [k for k in ('fuel_l_per_100km', 'l_per_100km', 'mpg') if k in rows[0]]
    if not keys:
        raise CliError(f'{path}: no measured fuel column (fuel_l_per_100km, l_per_100km or '
                       'mpg)')
    tests = []
    for i, row in enumerate(rows, start=2):
        text = (row.get(keys[0]) or '').strip()
        try:
            value = float(text)
        except ValueError:
            raise CliError(f'{path} row {i}: {keys[0]} = {text!r} is not a number') from None
        if not math.isfinite(value) or value <= 0:
            raise CliError(f'{path} row {i}: {keys[0]} = {text!r} must be > 0')
        fuel = MPG_L_PER_100KM / value if keys[0] == 'mpg' else value
        name = (row.get('cycle') or '').strip()
        trace = Path(path).parent / name
        try:
            _, t, v, slope = load_cycle(str(trace) if trace.is_file() else name)
        except (OSError, ValueError) as exc:
            raise CliError(f'{path} row {i}: {exc}') from None
        tests.append({'name': name, 't_s': t, 'speed_mps': v, 'slope_rad': slope,
                      'fuel_l_per_100km': fuel})
    return tests


def fit_tests(args):
    """Engine efficiency factor (W10) from measured fuel per distance of whole tests."""
    from nodes.validation import family
    cfg = _vehicle(args)
    if cfg is None:
        raise CliError('tests: give the vehicle --config to calibrate')
    if cfg.powertrain != 'icev':
        raise CliError(f'tests: the efficiency factor calibrates an engine-only vehicle '
                       f'(powertrain icev), not {cfg.powertrain}')
    tests = _tests(args.file)
    try:
        frag, rep = family.calibrate_vehicle(dict(cfg.values), tests)
    except ValueError as exc:
        raise CliError(f'tests: {exc}') from None
    f = frag['engine']['efficiency_factor']
    meas = np.array([m for _, m, _ in rep])
    cal = np.array([c for _, _, c in rep])
    res = fitting.FitResult(coefficients={'engine.efficiency_factor': f},
                            r2=fitting.r_squared(meas, cal) if len(rep) > 2 else float('nan'),
                            rmse=fitting.rmse(meas, cal), unit='L/100 km', n_used=len(rep),
                            data={'names': [t['name'] for t in tests],
                                  'model': np.array([p for p, _, _ in rep]),
                                  'measured': meas, 'calibrated': cal})
    res.notes.append('whole tests as driven, warm engine: a cold start (FTP bag 1) is not in '
                     'the model, give hot-start or stabilised results')
    report = [{'test': t['name'], 'model_l_per_100km': p, 'measured_l_per_100km': m,
               'calibrated_l_per_100km': c} for t, (p, m, c) in zip(tests, rep)]
    return res, {'engine.efficiency_factor': f}, {'tests': report}, 'tests'


FITS = {'engine': fit_engine, 'motor': fit_motor, 'roadload': fit_roadload, 'trip': fit_trip,
        'tests': fit_tests}


def register(sub):
    """Add the ``fit`` sub-parser."""
    p = sub.add_parser(
        'fit', help='calibrate coefficients from an engine/motor map, coast-down, trip or '
                    'measured tests',
        description='Least-squares calibration: Willans engine (2.24) from an engine map, '
                    'quadratic motor (2.36) from a motor map, road load C0..C2 (2.3) from a '
                    'coast-down (integrating 2.1), refinement against a logged trip, or '
                    'the engine efficiency factor (W10) from measured tests. '
                    'Prints the goodness of fit and a config fragment to paste.')
    p.add_argument('kind', choices=sorted(FITS) + ['ride'])
    p.add_argument('file', help='CSV (or, for trip, a rosbag directory/.db3/.mcap; for ride, '
                                'a FIT/TCX/GPX/CSV ride with a power meter; for tests, a CSV '
                                'of cycle and measured fuel_l_per_100km or mpg per test)')
    p.add_argument('--units', action='append', default=[], metavar='ROLE=UNIT',
                   help='units of columns whose header has none, e.g. speed=rpm,'
                        'fuel_rate=g/s,torque=lbft (roles: ' + ', '.join(ROLES) + ')')
    p.add_argument('--config', '-c',
                   help='vehicle config (mass for roadload; base for trip and tests)')
    add_overrides(p, what='a parameter of --config')
    p.add_argument('--json', action='store_true', help='print one JSON object')
    p.add_argument('--plot', metavar='PNG', help='plot data and fit')
    p.add_argument('--out', metavar='YAML', help='write the config fragment to this file')
    p.add_argument('--lhv', type=float, default=42.6e6,
                   help='fuel lower heating value [J/kg] for fuel rates (default 42.6e6)')
    p.add_argument('--density', type=float, default=0.745,
                   help='fuel density [kg/L] for volume rates (default 0.745)')
    p.add_argument('--terms', type=int, default=None,
                   help='engine: 3..5 Willans terms; motor: 5 or 7 terms')
    p.add_argument('--all-points', action='store_true',
                   help='engine: also fit points above T_e,η (convex region)')
    p.add_argument('--affine-margin', type=float, default=1.0,
                   help='engine: keep points up to this factor × T_e,η (default 1.0)')
    p.add_argument('--full-load', choices=('none', 'natural', 'turbo'), default='natural',
                   help='engine: full-load form fitted to the map envelope')
    p.add_argument('--mass-kg', type=float, help='roadload: test mass m [kg]')
    p.add_argument('--rotating-mass-kg', type=float, default=0.0,
                   help='roadload: equivalent rotating mass m_r [kg]')
    p.add_argument('--no-c1', action='store_true', help='roadload: fix C1 = 0')
    p.add_argument('--window-s', type=float, default=None,
                   help='trip/ride: residual window [s] (default 10 trip, 30 ride)')
    p.add_argument('--holdout', type=float, default=None,
                   help='trip/ride: held-out final fraction (default 0.3 trip, 0.5 ride)')
    p.add_argument('--wind', choices=('auto', 'on', 'off'), default='auto',
                   help='ride: fit a steady wind with CdA/Crr from the heading of the positions '
                        '(auto: kept only when it predicts the later part of the fitted part '
                        'better and is steady over the fitted part; default auto)')
    p.add_argument('--held-out', choices=('last', 'first'), default='last',
                   help='ride: which part of the ride is held out (last: fit on the start, '
                        'the default; first: fit on the end and score the start)')
    p.add_argument('--prior', action='append', default=[], metavar='FIT.yaml',
                   help="ride: the rider's earlier fit ride calibrations (repeatable): their "
                        'median CdA and C_rr become a Gaussian prior (sigma 20 %%)')
    p.add_argument('--speed-topic', default='vehicle/speed', help='trip bag: speed topic')
    p.add_argument('--power-topic', default='powertrain/fuel_power',
                   help='trip bag: measured power topic (Float64 W)')
    p.add_argument('--power-scale', type=float, default=1.0,
                   help='trip bag: factor to W of the power topic')
    p.set_defaults(func=run)


def run(args):
    """Execute ``fit``."""
    if args.kind == 'ride':
        return run_fit_ride(args)
    args.window_s = 10.0 if args.window_s is None else args.window_s
    args.holdout = 0.3 if args.holdout is None else args.holdout
    if args.kind == 'motor' and args.terms not in (None, 5, 7):
        raise CliError('--terms for motor: 5 or 7')
    if args.kind == 'engine' and args.terms not in (None, 3, 4, 5):
        raise CliError('--terms for engine: 3, 4 or 5')
    if args.kind == 'motor' and args.terms is None:
        args.terms = 7
    try:
        res, coeffs, extra, what = FITS[args.kind](args)
    except fitting.FitError as exc:
        raise CliError(str(exc)) from None
    text = fragment(coeffs, f'vehicle-energy fit {args.kind} {Path(args.file).name}: '
                            f'R² {res.r2:.4f}, RMSE {res.rmse:.4g} {res.unit}')
    if args.out:
        from nodes.common.outputs import write_text
        write_text(args.out, text)
    if args.plot:
        plot_fit(args.kind, res, args.plot)
    if args.json:
        out = dict(kind=args.kind, file=str(args.file), **res.summary(),
                   coefficients_yaml=text, **fitting._py(_jsonable(extra)))
        out['coefficients'] = {k: fitting._py(v) for k, v in coeffs.items()}
        print(json.dumps(out, indent=1, allow_nan=True).replace('NaN', 'null'))
    else:
        print(f'{what}: {res.n_used} point(s) used, {res.n_excluded} excluded; '
              f'R² = {res.r2:.4f}, RMSE = {res.rmse:.4g} {res.unit}')
        for n in res.notes:
            print(f'note: {n}')
        for k, v in extra.items():
            if k == 'excluded_points':
                print(f'excluded above T_e,η: {len(v)} point(s) (listed with --json)')
                continue
            print(f'{k}: {json.dumps(fitting._py(_jsonable(v)))}')
        print(text, end='')
        if args.plot:
            print(f'plot: {args.plot}')
    return 0


def _jsonable(x):
    if isinstance(x, dict):
        return {k: _jsonable(v) for k, v in x.items()}
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def plot_fit(kind, res, path):
    """PNG of data and fit: Willans lines vs map, motor power, coast-down, trip windows, tests."""
    from nodes.common.plots import _pyplot
    plt = _pyplot()
    d = res.data
    fig, ax = plt.subplots(figsize=(8, 5))
    if kind == 'engine':
        w = d['speed_radps']
        for x in np.unique(np.round(w, 1))[:12]:
            m = np.isclose(np.round(w, 1), x)
            o = np.argsort(d['torque_nm'][m])
            tt = d['torque_nm'][m][o]
            line, = ax.plot(tt, d['fitted_w'][m][o] / 1e3, '-', lw=0.8,
                            label=f'{x * 60 / (2 * math.pi):.0f} rpm')
            ax.plot(tt, d['fuel_power_w'][m][o] / 1e3, 'o', ms=3, color=line.get_color())
        bad = ~d['used']
        ax.plot(d['torque_nm'][bad], d['fuel_power_w'][bad] / 1e3, 'kx', label='> T_e,η')
        ax.set_xlabel('torque [N·m]')
        ax.set_ylabel('fuel power [kW]')
        ax.set_title('Willans lines (2.24) vs map')
    elif kind == 'motor':
        ax.scatter(d['electric_power_w'] / 1e3, d['fitted_w'] / 1e3, s=6)
        lim = [d['electric_power_w'].min() / 1e3, d['electric_power_w'].max() / 1e3]
        ax.plot(lim, lim, 'k-', lw=0.6)
        ax.set_xlabel('map electric power [kW]')
        ax.set_ylabel('quadratic model (2.36) [kW]')
    elif kind == 'tests':
        x = np.arange(len(d['names']))
        for j, (key, label) in enumerate((('model', 'model (factor 1)'),
                                          ('measured', 'measured'),
                                          ('calibrated', 'calibrated (W10)'))):
            ax.bar(x + (j - 1) * 0.27, d[key], 0.27, label=label)
        ax.set_xticks(x, d['names'], fontsize=7)
        ax.set_ylabel('fuel [L/100 km]')
    elif kind == 'roadload':
        ax.plot(d['t_s'], d['speed_mps'] * 3.6, '.', ms=3, label='measured')
        ax.plot(d['t_s'], d['fitted_mps'] * 3.6, '-', label='integrated (2.1) fit')
        ax.set_xlabel('time [s]')
        ax.set_ylabel('speed [km/h]')
    else:
        ax.plot(d['t_end'], d['measured_w'] / 1e3, lw=0.5, label='measured')
        ax.plot(d['t_end'], d['simulated_w'] / 1e3, lw=0.5, label='refined model')
        ax.axvline(d['t_split'], color='k', lw=0.8, ls='--', label='held out →')
        ax.set_xlabel('time [s]')
        ax.set_ylabel('power [kW]')
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    from nodes.common.outputs import save_figure
    try:
        save_figure(fig, path, dpi=100)
    finally:
        plt.close(fig)
    return path


def run_fit_ride(args):
    """``vehicle-energy fit ride`` (arguments of the ``fit`` parser; --holdout, --out)."""
    from nodes.rides.calibrate import fit_ride, fragment_yaml, WIND_KEEP_RATIO
    holdout = 0.5 if args.holdout is None else args.holdout
    try:
        res = fit_ride(args.file, args.config or 'bicycle', holdout,
                       30.0 if args.window_s is None else args.window_s, args.overrides,
                       wind=getattr(args, 'wind', 'auto'),
                       held_out=getattr(args, 'held_out', 'last'),
                       priors=getattr(args, 'prior', []))
    except (ValueError, FileNotFoundError) as exc:
        raise CliError(str(exc)) from None
    from nodes.rides.heart import add_heart_keys       # heart.* keys: ride --calibration
    heart_line = add_heart_keys(res, args.file)
    ls, ho = res['least_squares'], res['held_out']
    head = (f"vehicle-energy fit ride {Path(args.file).name}: CdA {ls['cda_m2']:.3f} m^2, "
            f"Crr {ls['crr']:.4f}, mass {ls['mass_kg']:.1f} kg, efficiency "
            f"{ls['efficiency']:.3f}")
    wd = res['wind']
    if wd['used']:
        head += (f"\nwind of the day (not in the fragment): {wd['speed_mps']:.1f} m/s from "
                 f"{wd['from_deg']:.0f} deg (use: ride --wind {wd['speed_mps']:g}@"
                 f"{wd['from_deg']:g})")
    elif wd['mode'] == 'auto' and wd.get('inner_rmse_w'):
        inner = wd['inner_rmse_w']
        change = inner.get('wind_change_mps')
        if inner['wind'] < WIND_KEEP_RATIO * inner['still_air'] and change is not None:
            head += (f"\nno wind fitted: not steady (the winds fitted on the two parts of the "
                     f"fitted part differ by {change:.1f} m/s)")
        else:
            head += (f"\nno wind fitted: it did not predict the later fitted part better "
                     f"({inner['wind']:.1f} W with, {inner['still_air']:.1f} W without)")
    if ho:
        head += (f"\nheld-out {res['holdout']:.0%} ({res['held_out_part']} part): RMSE "
                 f"{ho['calibrated']['rmse_w']:.1f} W "
                 f"on {ho['calibrated']['windows']} x {res['window_s']:g} s windows "
                 f"(default config {ho['default']['rmse_w']:.1f} W)")
    text = fragment_yaml(res['fragment'], head + '\n' + heart_line)
    if args.out:
        out = Path(args.out)
        if out.exists() and not out.read_text().startswith('# vehicle-energy fit ride'):
            raise CliError(f'{out} exists and was not written by fit ride: not overwritten')
        out.write_text(text)
    if args.json:
        print(json.dumps(dict(res, coefficients_yaml=text), indent=1, default=float))
        return 0
    for w in res['warnings']:
        print(f'warning: {w}')
    ve = res['virtual_elevation']
    if ve['cda_m2'] is not None:
        print(f"virtual elevation (mass {ve['mass_kg']:.1f} kg): CdA {ve['cda_m2']:.3f} m^2, "
              f"Crr {ve['crr']:.4f}, elevation RMSE {ve['rmse_m']:.2f} m")
    print(f"least squares on {res['window_s']:g} s power windows: fit RMSE "
          f"{ls['fit_rmse_w']:.1f} W")
    if ho:
        from nodes.cli.cmd_ride import residual_lines
        lines = residual_lines(ho['calibrated'].get('residuals') or {})
        if lines:
            print('held-out part, calibrated:\n' + '\n'.join(lines))
    print(text, end='')
    if args.out:
        print(f'fragment: {args.out} (use: vehicle-energy ride RIDE --calibration {args.out})')
    return 0


if __name__ == '__main__':           # pragma: no cover
    from nodes.cli.main import main
    sys.exit(main(['fit'] + sys.argv[1:]))
