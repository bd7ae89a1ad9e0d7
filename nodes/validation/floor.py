"""How low can a spec-sheet model go on the EPA list? The floor the list itself measures.

Two parts of the measured fuel economy no model of the list's inputs can reproduce:

- **Test-retest scatter** (:func:`retest_scatter`): the raw list repeats tests of one test
  vehicle and configuration (the filter averages them harmonically,
  :mod:`nodes.validation.rawlist`); the shipped repeats
  (``config/validation/epa_2022_gasoline_repeats.csv``, :func:`load_repeats`) give the
  spread of one test about another. A pair of distinct tests whose results differ by more
  than :data:`MODE_GAP` (|ln ratio|) is not a repeat of one test but a test in another
  driver-selectable mode (most of the list's pairs above it, 15-41 %, are the Hyundai N,
  Genesis, Kia Stinger, Subaru WRX and BRZ pairs with consecutive test numbers); they are
  counted apart. With the single-test standard deviation s of ln(fuel economy) estimated from the
  pair differences d (s = mean |d| √π / 2 for normal d = x₁ − x₂), a perfect model's
  expected |error| on a vehicle with n averaged tests is s √(2 / (π n)).
- **Spec twins** (:func:`twin_groups`): vehicles whose model inputs are identical
  (:func:`signature`: the flat config values of :func:`nodes.validation.epa.vehicle_values`
  with the spec table, but the name, and the mild-hybrid flag: the prediction is then the
  same but for the inertia of the trace driven) but whose measured results differ. For a
  group with measured m_i and one prediction p the sum of |p/m_i − 1| is convex and
  piecewise linear in p with its kinks at the m_i, so its minimum over p
  (:func:`group_floor`, evaluated at every m_i) bounds from below the group's summed
  |error| of *every* model that gives the group one prediction; for a pair a ≤ b it is
  |a − b| / b (|a−p| + |b−p| ≥ |a−b|). The per-vehicle inertia factor of the trace driven
  (:func:`nodes.validation.epa.driven_inertia_factor`) is moved to the measurement side:
  m_i* = m_i p_ref / p_i with the model's own predictions, so the errors p_i/m_i − 1 =
  p_ref/m_i* − 1 are unchanged and the bound holds for every model that scales like this
  one with the inertia driven. **Near-twins** (``tolerance`` > 0): the same discrete
  inputs, and test mass, road load at 20 and 60 mph, rated power, N/V and axle ratio
  within ``tolerance`` of every other member; the same transfer m_i p_ref / p_i carries
  the model's response to those small differences (a model that bounds the group lower
  must predict a different ratio for nearly identical inputs).

The floor of a set of vehicles is the groups' minimal summed |error| shared equally by
their members (a singleton contributes 0), over city and highway (:func:`floor_records`);
the decomposition of each twin's error into its group's mean (what a better model of the
inputs could remove) and its deviation from it (what none can) is in the same records.
``vehicle-energy validate epa --floor`` prints it; ``validate all --write`` puts it on the
validation page (:func:`floor_section`).
"""
import collections
import csv
import math

import numpy as np

from nodes.common.config import share_dir
from nodes.validation import epa, rawlist

REPEATS = share_dir() / 'config' / 'validation' / 'epa_2022_gasoline_repeats.csv'
MODE_GAP = 0.08          # |ln(fe_1 / fe_2)| above this: another mode, not a repeat
# continuous inputs of a near-twin: flat config key or a derived quantity
NEAR_KEYS = ('vehicle.mass_kg', 'vehicle.rotating_mass_kg', 'engine.rated_power_w',
             'gearbox.nv_ratio_rpm_per_mph', 'gearbox.axle_ratio', 'road_load.epa_a_lbf',
             'road_load.epa_b_lbf_per_mph', 'road_load.epa_c_lbf_per_mph2')
ROAD_LOAD_MPH = (20.0, 60.0)
CYCLES = ('udds', 'hwfet')


def load_repeats(path=REPEATS):
    """Rows of the shipped repeats (:data:`nodes.validation.rawlist.REPEAT_COLUMNS`)."""
    with open(path, newline='') as fh:
        return list(csv.DictReader(fh))


def hot_udds_mpg(bag2, bag3):
    """Hot-UDDS fuel economy [mpg] of one FTP from its bags 3 and 2, as the validation."""
    d1, d2 = epa.bag_distances()
    return (d1 + d2) / (d1 / bag3 + d2 / bag2)


def _test_values(repeats):
    """{(vehicle key, cycle): [value per distinct test]} of the repeats (udds: hot UDDS)."""
    out = collections.defaultdict(list)
    for r in repeats:
        key = tuple(r[k] for k in rawlist.REPEAT_KEY)
        if r['test'] == 'FTP':
            out[key, 'udds'].append(hot_udds_mpg(float(r['bag2_mpg']), float(r['bag3_mpg'])))
        else:
            out[key, 'hwfet'].append(float(r['fe_mpg']))
    return out


def retest_scatter(repeats, rows=None):
    """The test-retest scatter per cycle and what it costs a perfect model.

    ``repeats``: rows of :func:`load_repeats`; ``rows``: the subset the validation runs on
    (default the shipped one; the number of distinct tests of each vehicle comes from
    ``repeats``, 1 for a vehicle not in it). Per cycle: ``pairs`` (pairs of distinct tests
    of one vehicle: every pair of a group), ``mode_pairs`` (|d| > :data:`MODE_GAP`, left
    out), ``mean_abs_d``, ``median_abs_d`` (|ln ratio| of the kept pairs), ``sigma``
    (single-test s = mean |d| √π / 2) and ``perfect`` (mean over the rows of
    s √(2/(π n)), n the row's distinct tests). ``both``: ``perfect`` over both cycles.
    """
    values = _test_values(repeats)
    rows = epa.load_rows() if rows is None else rows
    out = {}
    for cyc in CYCLES:
        d = []
        modes = 0
        for (key, c), vals in values.items():
            if c != cyc:
                continue
            lx = np.log(vals)
            for i in range(len(lx)):
                for j in range(i + 1, len(lx)):
                    dij = abs(lx[i] - lx[j])
                    if dij > MODE_GAP:
                        modes += 1
                    else:
                        d.append(dij)
        d = np.array(d)
        sigma = float(d.mean() * math.sqrt(math.pi) / 2.0) if len(d) else math.nan
        n = [max(1, len(values.get((tuple(r[k] for k in rawlist.REPEAT_KEY), cyc), ())))
             for r in rows]
        per_row = [sigma * math.sqrt(2.0 / (math.pi * k)) for k in n]
        out[cyc] = {'pairs': int(len(d)), 'mode_pairs': modes,
                    'max_abs_d': float(d.max()) if len(d) else math.nan,
                    'mean_abs_d': float(d.mean()) if len(d) else math.nan,
                    'median_abs_d': float(np.median(d)) if len(d) else math.nan,
                    'sigma': sigma, 'perfect': float(np.mean(per_row)) if rows else math.nan,
                    'repeated': sum(1 for k in n if k > 1), 'per_row': per_row}
    out['both'] = 0.5 * (out['udds']['perfect'] + out['hwfet']['perfect'])
    out['per_row'] = [0.5 * (u + h)
                      for u, h in zip(out['udds']['per_row'], out['hwfet']['per_row'])]
    return out


def signature(row, table, geometry=True, siblings=None):
    """(discrete inputs, continuous inputs) of a row as the model sees them.

    Discrete: every flat config value of :func:`nodes.validation.epa.vehicle_values` but
    the name and :data:`NEAR_KEYS`, and the mild-hybrid flag; continuous: the test mass,
    the road load [N] at :data:`ROAD_LOAD_MPH`, rated power, N/V and axle ratio. Two rows
    with equal discrete and continuous parts give the same prediction on the target trace.
    """
    v = epa.vehicle_values(row, specs=table, geometry=geometry, siblings=siblings)
    v.pop('vehicle.name')
    discrete = tuple(sorted((k, val) for k, val in v.items() if k not in NEAR_KEYS))
    discrete += (('mild', epa.is_mild_hybrid(row, table)),)
    a, b, c = (v[k] for k in NEAR_KEYS[-3:])
    cont = (v['vehicle.mass_kg'], v['engine.rated_power_w'],
            v['gearbox.nv_ratio_rpm_per_mph'], v['gearbox.axle_ratio'])
    cont += tuple(a + b * mph + c * mph * mph for mph in ROAD_LOAD_MPH)
    return discrete, cont


def _near(x, y, tolerance):
    return all((a == b) if tolerance == 0 else
               abs(a - b) <= tolerance * max(abs(a), abs(b)) for a, b in zip(x, y))


def twin_groups(signatures, tolerance=0.0):
    """Groups (lists of indices, two or more) of rows with the same inputs.

    ``signatures``: :func:`signature` per row. ``tolerance`` 0: identical inputs;
    otherwise equal discrete inputs and every continuous one within ``tolerance``
    (relative) of every other member's: rows are taken in order of test mass and each joins
    the first group it is near to all members of (a greedy partition; any partition gives a
    valid bound).
    """
    by_key = collections.defaultdict(list)
    for i, (disc, cont) in enumerate(signatures):
        by_key[disc].append(i)
    out = []
    for members in by_key.values():
        groups = []
        for i in sorted(members, key=lambda k: signatures[k][1]):
            for g in groups:
                if all(_near(signatures[i][1], signatures[j][1], tolerance) for j in g):
                    g.append(i)
                    break
            else:
                groups.append([i])
        out += [g for g in groups if len(g) > 1]
    return sorted(out)


def group_floor(measured):
    """min over p of Σ_i |p/m_i − 1| for measured values ``m_i`` (> 0) and one prediction.

    Convex and piecewise linear in p with kinks at the m_i: the minimum is at one of them.
    A pair a ≤ b gives (b − a)/b. Raises ValueError on a non-positive value.
    """
    m = np.asarray(measured, dtype=float)
    if not len(m) or np.any(~np.isfinite(m)) or np.any(m <= 0):
        raise ValueError('measured values must be positive and finite')
    return float(min(np.abs(p / m - 1.0).sum() for p in m))


def floor_records(records, groups):
    """Per-record floor share and error decomposition for the twin ``groups``.

    ``records``: :func:`nodes.validation.report.epa_records` (predicted and measured per
    cycle); ``groups``: :func:`twin_groups` indices into them. For each group the first
    member is the reference: m_i* = m_i p_ref / p_i (:mod:`nodes.validation.floor`). Each
    record gets ``floor`` (its share of the groups' minimal |error| sum, mean of both
    cycles; 0 outside a group), ``twin_group`` (index or -1), and per cycle
    ``<c>_group_err`` (the group's mean error, what a better model could remove) and
    ``<c>_spread_err`` (error minus it).
    """
    out = [dict(r, floor=0.0, twin_group=-1) for r in records]
    for r in out:
        for c in CYCLES:
            if f'{c}_err' in r:
                r[f'{c}_group_err'], r[f'{c}_spread_err'] = r[f'{c}_err'], 0.0
    for gi, g in enumerate(groups):
        rs = [out[i] for i in g if 'error_text' not in out[i]]
        if len(rs) < 2:
            continue
        share = 0.0
        for c in CYCLES:
            ref = rs[0][f'{c}_pred']
            star = [r[f'{c}_meas'] * ref / r[f'{c}_pred'] for r in rs]
            share += group_floor(star) / len(rs)
            mean = float(np.mean([r[f'{c}_err'] for r in rs]))
            for r in rs:
                r[f'{c}_group_err'], r[f'{c}_spread_err'] = mean, r[f'{c}_err'] - mean
        for r in rs:
            r['floor'], r['twin_group'] = share / 2.0, gi
    return out


def mean_abs(records, key):
    """Mean over records and both cycles of |record[<cycle>_<key>]|."""
    e = [abs(r[f'{c}_{key}']) for r in records for c in CYCLES if f'{c}_{key}' in r]
    return float(np.mean(e)) if e else math.nan


# the floors of the page: exact twins, near-twins within 5 % (the table per class and
# transmission), and wider tolerances (the decomposition: how the spread about a group's
# mean approaches the test-retest scatter as the groups grow)
TOLERANCES = (0.0, 0.05, 0.02, 0.10, 0.20)


DISTINCT_LABEL = f'near-twins ({100 * TOLERANCES[1]:g} %), different test vehicles only'


def _label(tol):
    return 'exact twins' if tol == 0 else f'near-twins ({100 * tol:g} %)'


def floor_table(base, sets, labels, noise):
    """Markdown: per class and transmission, the mean |error| beside the floors.

    ``base``: the validation records; ``sets``: floor records (:func:`floor_records`) per
    twin floor; ``labels``: a header per set; ``noise``: a perfect model's expected |error|
    per record (:func:`retest_scatter` ``per_row``).
    """
    from nodes.validation.report import CLASS_LABEL
    head = ' | '.join(f'floor, {lab}' for lab in labels)
    lines = ['| group | n | mean abs, both cycles | held-out | test-retest (a perfect model) | '
             f'{head} | vehicles in twin groups |',
             '|---|---|---|---|---|' + '---|' * len(sets) + '---|']
    groups = [('class', v, CLASS_LABEL[v]) for v in ('Car', 'Truck', 'Both')]
    groups += [('group', lab, lab) for lab in epa.KIND_LABEL.values()]
    for key, value, label in groups + [('class', None, 'all')]:
        idx = [i for i, r in enumerate(base) if 'error_text' not in r
               and (value is None or r[key] == value)]
        if not idx:
            continue
        held = [base[i] for i in idx if base[i]['split'] == 'held-out']
        fl = [float(np.mean([s[i]['floor'] for i in idx])) for s in sets]
        twins = [sum(1 for i in idx if s[i]['twin_group'] >= 0) for s in sets]
        lines.append(f'| {label} | {len(idx)} | '
                     f'{100 * mean_abs([base[i] for i in idx], "err"):.2f} % | '
                     f'{100 * mean_abs(held, "err"):.2f} % | '
                     f'{100 * float(np.mean([noise[i] for i in idx])):.2f} % | '
                     + ' | '.join(f'{100 * f:.2f} %' for f in fl) + ' | '
                     + ' / '.join(str(t) for t in twins) + ' |')
    return '\n'.join(lines)


def decomposition_table(sets, labels):
    """Markdown: the twins' error split into their group's mean and the spread about it."""
    lines = ['| twin groups | groups | vehicles | mean abs error | its floor share | '
             'group mean (a better model could remove) | spread about it |',
             '|---|---|---|---|---|---|---|']
    for s, lab in zip(sets, labels):
        tw = [r for r in s if r['twin_group'] >= 0]
        if not tw:
            lines.append(f'| {lab} | 0 | 0 | – | – | – | – |')
            continue
        lines.append(f"| {lab} | {len({r['twin_group'] for r in tw})} | {len(tw)} | "
                     f"{100 * mean_abs(tw, 'err'):.2f} % | "
                     f"{100 * float(np.mean([r['floor'] for r in tw])):.2f} % | "
                     f"{100 * mean_abs(tw, 'group_err'):.2f} % | "
                     f"{100 * mean_abs(tw, 'spread_err'):.2f} % |")
    return '\n'.join(lines)


def heldout_linear_correction(rows, records, table, columns=None, extra=None):
    """Held-out mean |error| after a linear correction fitted on the training rows only.

    The columns of :func:`nodes.validation.report.feature_columns` (list and spec table;
    ``columns``: their indices, default all) and a constant, per cycle, fitted by least
    absolute deviations (iteratively reweighted least squares, 50 steps) on the training
    records, scored on the held-out ones: what a spec-sheet correction of this form at most
    gains out of sample. ``extra``: a function of the rows giving more columns (arrays).
    Returns (before, after).
    """
    from nodes.validation.report import feature_columns
    pairs = [(r, x) for r, x in zip(rows, records) if 'udds_err' in x]
    rs, recs = [r for r, _ in pairs], [x for _, x in pairs]
    cols = feature_columns(rs, table)
    cols = cols if columns is None else [cols[i] for i in columns]
    cols = cols + (list(extra(rs)) if extra else [])
    train = np.array([r['split'] == 'training' for r in recs], dtype=bool)
    if not train.any() or train.all():
        return math.nan, math.nan          # nothing to fit on or nothing held out
    x = np.column_stack([np.ones(len(rs))] + cols)
    before, after = [], []
    for cyc in CYCLES:
        y = np.array([r[f'{cyc}_err'] for r in recs])
        b = np.linalg.lstsq(x[train], y[train], rcond=None)[0]
        for _ in range(50):
            w = np.sqrt(1.0 / np.maximum(np.abs(y[train] - x[train] @ b), 1e-3))
            b = np.linalg.lstsq(x[train] * w[:, None], y[train] * w, rcond=None)[0]
        before.append(np.abs(y[~train]))
        after.append(np.abs(y[~train] - x[~train] @ b))
    return float(np.concatenate(before).mean()), float(np.concatenate(after).mean())


def drive_columns(rows):
    """Flags of rear-wheel and all-wheel drive (the list's drive code; not a model input)."""
    return [np.array([(r.get('drive') or '').strip() in codes for r in rows]) * 1.0
            for codes in (('R',), ('A', '4', 'P'))]


def forward_selection(rows, records, table, steps=6):
    """The columns that gain most held out, one at a time: [(name, held-out mean |error|)].

    Greedy: each step adds the column of :data:`nodes.validation.report.FEATURE_NAMES`
    whose :func:`heldout_linear_correction` with the columns chosen so far is lowest. The
    first entry is the constant alone (the median shift per cycle).
    """
    from nodes.validation.report import FEATURE_NAMES
    n = len(FEATURE_NAMES) if table else len(FEATURE_NAMES) - 5
    chosen = []
    out = [('constant', heldout_linear_correction(rows, records, table, [])[1])]
    for _ in range(min(steps, n)):
        score, best = min((heldout_linear_correction(rows, records, table, chosen + [i])[1], i)
                          for i in range(n) if i not in chosen)
        chosen.append(best)
        out.append((FEATURE_NAMES[best], score))
    return out


def concentration_table(rows, frecs):
    """Markdown: the removable part (group mean error, signed) by engine and drive feature."""
    def kw_l(r):
        v = float(r['rated_hp']) * epa.HP_W / 1e3 / float(r['displacement_l'])
        lo = 25 * int(v // 25)
        return f'{lo}-{lo + 25} kW/L'
    feats = (('aspiration', lambda r, x: x['aspiration']),
             ('cylinders', lambda r, x: (r.get('cylinders') or '?').strip() or '?'),
             ('specific power', lambda r, x: kw_l(r)),
             ('drive', lambda r, x: r.get('drive', '?')))
    lines = ['| feature | value | n | mean abs error | group mean, city | group mean, '
             'highway | mean abs group mean |', '|---|---|---|---|---|---|---|']
    for name, f in feats:
        groups = collections.defaultdict(list)
        for r, x in zip(rows, frecs):
            if 'udds_err' in x:
                groups[f(r, x)].append(x)
        for value, xs in sorted(groups.items(), key=lambda kv: (-len(kv[1]), kv[0])):
            if len(xs) < 10:
                continue
            lines.append(f'| {name} | {value} | {len(xs)} | {100 * mean_abs(xs, "err"):.2f} % | '
                         f"{100 * np.mean([x['udds_group_err'] for x in xs]):+.1f} % | "
                         f"{100 * np.mean([x['hwfet_group_err'] for x in xs]):+.1f} % | "
                         f"{100 * mean_abs(xs, 'group_err'):.2f} % |")
    return '\n'.join(lines)


def check_twins(rows, groups, table, geometry=True, siblings=None):
    """Largest relative difference of the predictions within the exact ``groups`` [-].

    Run with the inertia of the target trace (``drive_quality_share`` 0), where identical
    inputs must give identical predictions: the check that :func:`signature` holds every
    input the model reads.
    """
    vc = epa.VehicleConstants(drive_quality_share=0.0)
    worst = 0.0
    for g in groups:
        ps = [epa.predict(rows[i], vc, table, geometry, siblings) for i in g]
        for c in CYCLES:
            worst = max(worst, max(p[c] for p in ps) / min(p[c] for p in ps) - 1.0)
    return worst


def floor_study(rows, records, table, repeats=None, geometry=True, siblings=None):
    """Everything of the floor: scatter, twin floors, decomposition, the held-out correction.

    ``records``: :func:`nodes.validation.report.epa_records` of ``rows`` with ``table``;
    ``repeats``: :func:`load_repeats` (default the shipped ones). Returns a dict (JSON-ready
    but ``sets``: the floor records per tolerance of :data:`TOLERANCES`).
    """
    repeats = load_repeats() if repeats is None else repeats
    scatter = retest_scatter(repeats, rows)
    sigs = [signature(r, table, geometry, siblings) for r in rows]
    groups = {tol: twin_groups(sigs, tol) for tol in TOLERANCES}
    sets = [floor_records(records, groups[tol]) for tol in TOLERANCES]
    # near-twins that are different test vehicles (no configuration of one vehicle): the
    # spread of production vehicles and laboratories, not of one car's modes
    distinct = floor_records(records, [g for g in groups[TOLERANCES[1]] if len(
        {rows[i]['test_vehicle_id'] for i in g}) == len(g)])
    mode_twins = collections.Counter()
    mode_share = 0.0
    mode_members = set()
    for g in groups[0.0]:
        rs = [records[i] for i in g if 'udds_err' in records[i]]
        if rs and any(math.log(max(r[f'{c}_meas'] for r in rs) / min(r[f'{c}_meas'] for r in rs))
                      > MODE_GAP for c in CYCLES):
            mode_twins[rows[g[0]]['make'].upper()] += 1
            mode_share += sum(sets[0][i]['floor'] for i in g)
            mode_members.update(g)
    out = {'same_vehicle': sum(len(g) for g in groups[0.0]
                               if len({rows[i]['test_vehicle_id'] for i in g}) == 1),
           'mode_twins': dict(sorted(mode_twins.items(), key=lambda kv: (-kv[1], kv[0]))),
           'mode_floor': mode_share / max(1, len(rows)),
           'mode_vehicles': len(mode_members),
           'mode_mean_abs': mean_abs([records[i] for i in mode_members], 'err'),
           'without_mode_mean_abs': mean_abs([r for i, r in enumerate(records)
                                              if i not in mode_members], 'err'),
           'scatter': {c: {k: v for k, v in scatter[c].items() if k != 'per_row'}
                       for c in CYCLES},
           'perfect_model_mean_abs': scatter['both'], 'noise': scatter['per_row'],
           'twin_check': check_twins(rows, groups[0.0], table, geometry, siblings),
           'sets': sets, 'distinct_set': distinct,
           'mean_abs': mean_abs([r for r in records if 'udds_err' in r], 'err'),
           'heldout_linear': heldout_linear_correction(rows, records, table)}
    for label, s in [(_label(t), x) for t, x in zip(TOLERANCES, sets)] + [
            (DISTINCT_LABEL, distinct)]:
        ok = [r for r in s if 'udds_err' in r]
        held = [r for r in ok if r['split'] == 'held-out']
        tw = [r for r in ok if r['twin_group'] >= 0]
        out[label] = {
            'groups': len({r['twin_group'] for r in tw}), 'vehicles': len(tw),
            'floor_all': float(np.mean([r['floor'] for r in ok])),
            'floor_held_out': float(np.mean([r['floor'] for r in held])) if held else math.nan,
            'twins_mean_abs': mean_abs(tw, 'err'),
            'twins_floor': float(np.mean([r['floor'] for r in tw])) if tw else math.nan,
            'twins_group_mean_abs': mean_abs(tw, 'group_err'),
            'twins_spread_mean_abs': mean_abs(tw, 'spread_err')}
    return out


def scatter_table(study):
    """Markdown: the test-retest scatter per cycle."""
    lines = ['| cycle | vehicles repeated | pairs of distinct tests | other-mode pairs (left out) '
             '| median \\|d\\| | mean \\|d\\| | single test s | a perfect model\'s mean '
             '\\|error\\| |', '|---|---|---|---|---|---|---|---|']
    for c, label in (('udds', 'city (hot UDDS, bags 3 + 2)'), ('hwfet', 'highway (HWFE)')):
        s = study['scatter'][c]
        lines.append(f"| {label} | {s['repeated']} | {s['pairs']} | {s['mode_pairs']} | "
                     f"{100 * s['median_abs_d']:.2f} % | {100 * s['mean_abs_d']:.2f} % | "
                     f"{100 * s['sigma']:.2f} % | {100 * s['perfect']:.2f} % |")
    return '\n'.join(lines)


TARGET = 0.04       # the target: mean |error| below 4 % over both cycles


def verdict(st):
    """The conclusion of the floor section, from the figures of :func:`floor_study`."""
    near = st[_label(TOLERANCES[1])]
    dist = st[DISTINCT_LABEL]
    before, after = st['heldout_linear']
    floor_max = max(st['perfect_model_mean_abs'], near['floor_all'])
    out = [f'the measurements {"do not exclude" if floor_max < TARGET else "exclude"} '
           f'< {100 * TARGET:g} %.']
    if near['vehicles']:
        gm, sp = near['twins_group_mean_abs'], near['twins_spread_mean_abs']
        noise = st['perfect_model_mean_abs']
        out.append(f'Near-twins differ by {100 * sp:.2f} % about their group\'s mean (a '
                   f"perfect model's mean |error|: {100 * noise:.2f} %) while "
                   f'the model misses their group by {100 * gm:.2f} %'
                   + (f"; near-twins that are different test vehicles (production spread and "
                      f"laboratory included) differ by {100 * dist['twins_spread_mean_abs']:.2f}"
                      ' %' if dist['vehicles'] else '')
                   + (': most of the error is the model\'s, not the list\'s.' if gm > sp
                      else ': most of their error is the list\'s scatter.'))
    if after == after:
        out.append('Whether spec-sheet inputs can remove it is another question: the best '
                   'linear correction on every list and spec-table column, fitted on the '
                   'training rows (least absolute deviations), changes the held-out error '
                   f'from {100 * before:.2f} to {100 * after:.2f} %; what separates the '
                   'groups (engine calibration, friction, the mode mix of multi-mode cars) is '
                   'not in these columns. The engine-family calibration from measured tests of '
                   'siblings (`--family-calibration`) is the method that uses them.')
    return ' '.join(out)


def floor_section(rows, records, table, study=None):
    """Markdown section of the validation page: the floor beside the figures."""
    st = floor_study(rows, records, table) if study is None else study
    labels = [_label(t) for t in TOLERANCES]
    order = sorted(range(len(TOLERANCES)), key=lambda i: TOLERANCES[i])
    wide = [st[labels[i]]['twins_spread_mean_abs'] for i in order if TOLERANCES[i] >= 0.05]
    gm = [st[labels[i]]['twins_group_mean_abs'] for i in order if TOLERANCES[i] >= 0.05]
    ex, near = st[labels[0]], st[labels[1]]
    before, after = st['heldout_linear']
    return '\n'.join([
        '## The floor: what no spec-sheet model can reproduce', '',
        'Two parts of the measured fuel economy lie beyond any model of the list\'s inputs '
        '(`nodes.validation.floor`, `vehicle-energy validate epa --floor`). **Test-retest '
        'scatter**: the list repeats tests of one test vehicle and configuration (the filter '
        'averages them; every distinct test, by test number, in '
        '`config/validation/epa_2022_gasoline_repeats.csv`). A pair whose results differ by '
        f'more than {100 * MODE_GAP:g} % (|ln ratio|) is a test in another driver-selectable '
        'mode, not a repeat, and is left out of the scatter (the largest kept pair differs '
        f'by {100 * max(st["scatter"][c]["max_abs_d"] for c in CYCLES):.1f} %); '
        'the single-test standard deviation s = mean |d| √π / 2 of the kept pair '
        'differences d gives a perfect model\'s expected |error| s √(2/(π n)) on a vehicle '
        'of n averaged tests.', '', scatter_table(st), '',
        '**Spec twins**: vehicles whose every model input is identical (the flat config of '
        '`nodes.validation.epa.vehicle_values` with the spec table, but the name: run with '
        'the inertia of the target trace their predictions are '
        + ('identical' if st['twin_check'] == 0 else f"within {st['twin_check']:.1e}")
        + ') but whose measured results differ. For a group '
        'with measured m_i and one prediction p, Σ|p/m_i − 1| is convex and piecewise '
        'linear in p, its minimum at one of the m_i (a pair a ≤ b: (b − a)/b, since '
        '|a−p| + |b−p| ≥ |a−b|); it bounds from below the group\'s summed |error| of every '
        'model giving the group one prediction. The inertia of each trace driven is moved '
        'to the measured side with the model\'s own factor (m_i · p_ref/p_i, the errors '
        'unchanged). Near-twins: the same discrete inputs and test mass, road load at 20 '
        'and 60 mph, rated power, N/V and axle ratio within 5 % of every other member, '
        'carried over with the model\'s response to those differences. A vehicle without a '
        'twin contributes 0: the twin floors bound the whole list\'s error from below, the '
        'test-retest figure is the expected error of a perfect model.', '',
        floor_table(records, st['sets'][:2], labels[:2], st['noise']), '',
        f"The exact twins are {ex['vehicles']} vehicles in {ex['groups']} groups, "
        f"{st['same_vehicle']} of the {ex['vehicles']} one test vehicle in several "
        f"configurations; {sum(st['mode_twins'].values())} groups differ by more than "
        f"{100 * MODE_GAP:g} % on a "
        f"cycle ({', '.join(f'{m} {n}' for m, n in st['mode_twins'].items())}; the BMW M "
        'cars, for one, are one test vehicle each in two configurations 20-35 % apart, '
        'presumably its default and its sport mode: the list names no mode). '
        'Their error against their floor, and how much of it is the group\'s mean (a '
        'part a better model of the same inputs could remove):', '',
        decomposition_table([st['sets'][i] for i in order] + [st['distinct_set']],
                            [labels[i] for i in order] + [DISTINCT_LABEL]),
        '', f"The {sum(st['mode_twins'].values())} groups more than {100 * MODE_GAP:g} % apart "
        f"make {100 * st['mode_floor']:.2f} points of the exact twins' floor over all "
        f"vehicles ({100 * ex['floor_all']:.2f} %); their {st['mode_vehicles']} vehicles have "
        f"{100 * st['mode_mean_abs']:.2f} % mean |error|, the others "
        f"{100 * st['without_mode_mean_abs']:.2f} %. With a tolerance of 5 % or more the "
        f"spread about the group mean stays at {100 * min(wide):.1f}-{100 * max(wide):.1f} "
        f"%, near the test-retest scatter, while the group means carry {100 * min(gm):.1f}-"
        f"{100 * max(gm):.1f} %: configurations sharing the discrete inputs (engine line, "
        'gearbox, technology) share their error. Over all vehicles these floors are '
        + ', '.join(f"{100 * st[labels[i]]['floor_all']:.2f} %" for i in order)
        + ' (' + ', '.join(f'{100 * TOLERANCES[i]:g}' for i in order) + ' %).', '',
        '**Where the removable part sits** (near-twins: the group mean error; a vehicle '
        'without a near-twin: its error; groups of 10 or more):', '',
        concentration_table(rows, st['sets'][1]), '',
        f"**So.** Against the mean |error| of {100 * st['mean_abs']:.2f} %, the list "
        f"measures a floor of {100 * st['perfect_model_mean_abs']:.2f} % (test-retest, a "
        f"perfect model) and {100 * ex['floor_all']:.2f} % (exact twins; "
        f"{100 * near['floor_all']:.2f} % with near-twins) over all vehicles: "
        + verdict(st)])
