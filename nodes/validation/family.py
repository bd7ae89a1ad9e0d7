"""Engine-family calibration from measured tests: one efficiency factor per family (W10).

A user method, not a spec-sheet model: it uses **measured fuel of other vehicles** (or the
user's own tests of the vehicle), never only its specifications. The model's fuel power is
divided by the factor f (``engine.efficiency_factor``, (W10)), so a fuel economy scales by
f exactly and a fuel per distance by 1/f. For tests i with predicted and measured fuel
per distance q_p,i and q_m,i the least-squares fit in logarithms is

    ln f = mean_i ln(q_p,i / q_m,i)        (the geometric mean of the ratios)

(:func:`fit_efficiency_factor`); :func:`config_fragment` gives the config values that carry
it. In the EPA validation a vehicle's family is its engine spec table line (make,
displacement, cylinders, model pattern and power range of one engine), else make,
displacement to 0.1 L and cylinders (:func:`family_key`); :func:`family_factors` fits one
factor per family on the training rows only, :func:`calibrated_records` applies it to the
rows whose family has a training sibling (the others keep the spec-only figure).
"""
import csv
import math
from pathlib import Path

import numpy as np

from nodes.common.config import share_dir
from nodes.validation import engine_specs, testlist

FACTOR_RANGE = (0.5, 2.0)      # engine.efficiency_factor's schema range


def fit_efficiency_factor(predicted, measured):
    """Efficiency factor f [-] from predicted and measured fuel per distance of some tests.

    ``predicted``, ``measured``: sequences of the same length of fuel per distance (any one
    unit: L/100 km, g/km, kWh per mile of fuel) of the same tests, positive and finite.
    Returns f with ln f = mean ln(predicted/measured), so the calibrated model's fuel is
    predicted/f. Raises ValueError on an empty, unequal or non-positive input and when f
    falls outside :data:`FACTOR_RANGE` (the model and the tests disagree beyond a
    calibration: check the vehicle data).
    """
    p = np.asarray(predicted, dtype=float).ravel()
    m = np.asarray(measured, dtype=float).ravel()
    if not len(p) or p.shape != m.shape:
        raise ValueError(f'need equal, non-empty predicted and measured (got {len(p)} and '
                         f'{len(m)})')
    if not (np.all(np.isfinite(p)) and np.all(np.isfinite(m)) and np.all(p > 0)
            and np.all(m > 0)):
        raise ValueError('predicted and measured fuel must be positive and finite')
    f = float(np.exp(np.mean(np.log(p / m))))
    if not FACTOR_RANGE[0] <= f <= FACTOR_RANGE[1]:
        raise ValueError(f'efficiency factor {f:.3g} outside {FACTOR_RANGE[0]:g}-'
                         f'{FACTOR_RANGE[1]:g}: model and tests disagree beyond a calibration')
    return f


def config_fragment(factor):
    """The config values of a fitted factor: ``{'engine': {'efficiency_factor': f}}``."""
    return {'engine': {'efficiency_factor': round(float(factor), 5)}}


def calibrate_vehicle(values, tests):
    """Fit a vehicle's efficiency factor on its own measured tests: a config fragment.

    ``values``: the vehicle's flat config values (as for
    :func:`energy_models.validate_config`; without ``engine.efficiency_factor`` or with 1);
    ``tests``: measured tests, each a dict with the measured ``fuel_l_per_100km`` and either
    ``cycle`` (a bundled cycle name: ``udds``, ``hwfet``, ...) or the trace driven,
    ``t_s`` and ``speed_mps`` (and optionally ``slope_rad``). The model is run on each test;
    :func:`fit_efficiency_factor` on the predicted and measured fuel per distance. Returns
    (fragment, report): :func:`config_fragment` and a list of (predicted, measured,
    calibrated) L/100 km per test. Raises ValueError on a test without fuel or trace.
    """
    from energy_models import build_powertrain, simulate, validate_config
    pt = build_powertrain(validate_config(dict(values, **{'engine.efficiency_factor': 1.0})))
    predicted, measured = [], []
    for i, test in enumerate(tests):
        if 'cycle' in test:
            t, v, slope = testlist.cycle(test['cycle'])
        elif 't_s' in test and 'speed_mps' in test:
            t = np.asarray(test['t_s'], dtype=float)
            v = np.asarray(test['speed_mps'], dtype=float)
            slope = np.asarray(test.get('slope_rad', np.zeros_like(t)), dtype=float)
        else:
            raise ValueError(f'test {i}: needs cycle or t_s and speed_mps')
        if 'fuel_l_per_100km' not in test:
            raise ValueError(f'test {i}: needs fuel_l_per_100km (measured)')
        predicted.append(simulate(pt, t, v, slope).summary['fuel_l_per_100km'])
        measured.append(float(test['fuel_l_per_100km']))
    f = fit_efficiency_factor(predicted, measured)
    return config_fragment(f), [(p, m, p / f) for p, m in zip(predicted, measured)]


def family_key(row, table):
    """Engine family of a list row: its spec table line, else make, displacement, cylinders.

    A line is named by its join fields (make, model pattern, displacement, cylinders, power
    range: those that decide which rows it takes, so the key does not depend on the line's
    position and carries over to another year's list): ``('line', make, pattern, L, cyl,
    hp_min, hp_max)``; without a line ``('engine', MAKE, L to 0.1, cyl)``.
    """
    spec = engine_specs.engine_spec(row, table) if table else {}
    if spec:
        return ('line', spec['make'], spec['model_pattern'], spec['displacement_l'],
                int(spec['cylinders'] or 0), spec['hp_min'], spec['hp_max'])
    disp = testlist.number(row, 'displacement_l')
    return ('engine', row['make'].strip().upper(), round(disp, 1),
            int(testlist.number(row, 'cylinders', 0)))


def family_factors(rows, records, table, splits=('training',)):
    """One factor per family fitted on the records of ``splits`` (default: training) only.

    ``records``: :func:`nodes.validation.report.epa_records` of ``rows`` (predicted and
    measured fuel economy per cycle); fuel per distance is 1/mpg. Returns {key: (f, n)}
    with n the number of vehicles of the family fitted on.
    """
    tests = {}
    for row, rec in zip(rows, records):
        if rec.get('split') not in splits or 'udds_err' not in rec:
            continue
        t = tests.setdefault(family_key(row, table), ([], [], [0]))
        for cyc in ('udds', 'hwfet'):
            t[0].append(1.0 / rec[f'{cyc}_pred'])
            t[1].append(1.0 / rec[f'{cyc}_meas'])
        t[2][0] += 1
    out = {}
    for key, (p, m, n) in tests.items():
        try:
            out[key] = (fit_efficiency_factor(p, m), n[0])
        except ValueError:
            continue
    return out


def calibrated_records(rows, records, table, factors=None):
    """Records with the family factor applied where the family has one.

    ``factors``: {family key: (f, n)}, e.g. :func:`load_factor_table`; None: fitted on the
    training records (:func:`family_factors`), so a training vehicle is calibrated with its
    own family's factor (in-sample) and a held-out vehicle only with the factor of its
    training siblings. Each record gets ``family_sibling`` (True: a factor applied) and
    ``family_factor``; fuel economy is f × the spec-only prediction ((W10): fuel divided by
    f), the measured values unchanged.
    """
    if factors is None:
        factors = family_factors(rows, records, table)
    out = []
    for row, rec in zip(rows, records):
        r = dict(rec)
        fit = factors.get(family_key(row, table))
        r['family_sibling'] = fit is not None
        r['family_factor'] = fit[0] if fit else 1.0
        if fit and 'udds_err' in r:
            for cyc in ('udds', 'hwfet'):
                r[f'{cyc}_pred'] = rec[f'{cyc}_pred'] * fit[0]
                r[f'{cyc}_err'] = r[f'{cyc}_pred'] / r[f'{cyc}_meas'] - 1.0
        out.append(r)
    return out


def summary(records):
    """Mean |error| over both cycles: held-out with and without a training sibling, all."""
    def mean_abs(rs):
        e = [abs(r[f'{c}_err']) for r in rs for c in ('udds', 'hwfet') if 'udds_err' in r]
        return (float(np.mean(e)) if e else math.nan), len(rs)
    held = [r for r in records if r['split'] == 'held-out']
    return {'all': mean_abs(records), 'held_out': mean_abs(held),
            'held_out_sibling': mean_abs([r for r in held if r['family_sibling']]),
            'held_out_no_sibling': mean_abs([r for r in held if not r['family_sibling']])}


# the engine factor table: one line per family, keyed by the family's join fields
FACTOR_TABLE = share_dir() / 'config' / 'validation' / 'engine_factors.csv'
FACTOR_COLUMNS = ('kind', 'make', 'model_pattern', 'displacement_l', 'cylinders', 'hp_min',
                  'hp_max', 'engine', 'efficiency_factor', 'vehicles')


def _cell(x):
    """A key field as table text: '' for None, integers without a decimal point."""
    if x is None:
        return ''
    if isinstance(x, float) and x.is_integer():
        return str(int(x))
    return str(x)


def factor_table_lines(rows, records, table, splits=('training', 'held-out')):
    """Lines of the engine factor table fitted on the records of ``splits`` (default: all).

    One dict per family (:data:`FACTOR_COLUMNS`), sorted by make and displacement; the
    spec table's engine name where the family is a line of it.
    """
    names = {}
    for row in rows:
        spec = engine_specs.engine_spec(row, table) if table else {}
        names.setdefault(family_key(row, table), spec.get('engine', ''))
    out = []
    for key, (f, n) in family_factors(rows, records, table, splits).items():
        if key[0] == 'line':
            fields = dict(zip(('make', 'model_pattern', 'displacement_l', 'cylinders',
                               'hp_min', 'hp_max'), key[1:]))
        else:
            fields = dict(zip(('make', 'displacement_l', 'cylinders'), key[1:]),
                          model_pattern='', hp_min=None, hp_max=None)
        line = {k: _cell(v) for k, v in fields.items()}
        line.update(kind=key[0], engine=names.get(key, ''), efficiency_factor=f'{f:.4f}',
                    vehicles=str(n))
        out.append({k: line[k] for k in FACTOR_COLUMNS})
    return sorted(out, key=lambda e: (e['make'].upper(), float(e['displacement_l']),
                                      e['engine'], e['model_pattern']))


def write_factor_table(path, lines):
    """Write :func:`factor_table_lines` as CSV to a new file ``path`` (never overwritten).

    Raises FileExistsError when ``path`` exists: the run did not create it.
    """
    with open(path, 'x', newline='') as fh:
        w = csv.DictWriter(fh, FACTOR_COLUMNS, lineterminator='\n')
        w.writeheader()
        w.writerows(lines)


def load_factor_table(path=None):
    """{family key: (f, vehicles)} of an engine factor table (default: the shipped one).

    A bad line is a :class:`~energy_models.params.ConfigError` naming the file, the line (the
    header is line 1) and the field: an unknown kind, a missing make or displacement, a
    factor outside :data:`FACTOR_RANGE` or a repeated key.
    """
    from energy_models.params import ConfigError
    path = Path(path or FACTOR_TABLE)
    name = path.name
    out = {}
    for line, _, p in engine_specs.table_lines(testlist.load_rows(path), FACTOR_COLUMNS,
                                               name):
        num = {k: engine_specs.table_number(p, k, line, name)
               for k in ('displacement_l', 'cylinders', 'hp_min', 'hp_max',
                         'efficiency_factor', 'vehicles')}
        if p['kind'] not in ('line', 'engine'):
            raise ConfigError(f'{name} line {line}: kind = {p["kind"]!r}, allowed line, engine')
        if not p['make'] or num['displacement_l'] is None:
            raise ConfigError(f'{name} line {line}: make and displacement_l are required')
        f = num['efficiency_factor']
        if f is None or not FACTOR_RANGE[0] <= f <= FACTOR_RANGE[1]:
            raise ConfigError(f'{name} line {line}: efficiency_factor = '
                              f'{p["efficiency_factor"]!r}, allowed {FACTOR_RANGE[0]:g}-'
                              f'{FACTOR_RANGE[1]:g}')
        cyl = int(num['cylinders'] or 0)
        if p['kind'] == 'line':
            key = ('line', p['make'], p['model_pattern'], num['displacement_l'], cyl,
                   num['hp_min'], num['hp_max'])
        else:
            key = ('engine', p['make'].upper(), round(num['displacement_l'], 1), cyl)
        if key in out:
            raise ConfigError(f'{name} line {line}: the same family as an earlier line')
        out[key] = (f, int(num['vehicles'] or 0))
    return out
