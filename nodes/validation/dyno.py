"""Per-second fuel of the spec-sheet model against dynamometer traces (ANL D3 2018 Camry).

Data: ``config/validation/anl_d3_2018_camry.csv`` (Argonne D3, 2018 Toyota Camry XLE 2.5 L
8-speed automatic, 1 s; provenance in that folder's README). The vehicle is built exactly as
the EPA list validation builds a car (:func:`validate_epa.vehicle_values`) from the EPA 2022
Test Car List row of the same powertrain (:data:`EPA_ROW`: Camry XLE/XSE, test group
18-AV3A, configuration 1: 2.487 L, 203 hp, 8-speed A, ETW 3625 lb, N/V 24.7, axle 2.80,
targets A/B/C), and driven on the **measured** dynamometer speed of each test.

Tests: 61811011 cold-start UDDS, the 10-minute key-off soak (engine off in the model:
:func:`soak_intervals`) and a hot UDDS (the cold-start fuel of
:func:`energy_models.generic.cold_start_fuel_j` is added once), 61811012 hot UDDS,
61811013 two HWFETs, 61811014 two US06. Per test: total fuel (model / measured − 1), the
Pearson correlation of the 1 s fuel rates and of their 10 s means, and the warm idle fuel
(median of standstill seconds with fuel flowing, after the first 600 s). Isolated flow-meter
spikes (:func:`meter_spikes`) are set to zero for the correlations and counted
(``r_1s_raw`` keeps them); the totals are the meter's as read. ``bands``: where the
difference lies (:func:`band_decomposition`, against the meter without its spikes, the
cold-start fuel not included), and for the FTP ``bands_after_soak``, its hot UDDS alone.

Usage: ``.venv/bin/python bench/validate_dyno.py``
"""
import csv
import sys

import numpy as np

from energy_models import build_powertrain, generic, simulate, validate_config
from energy_models.engine import MODE_CUTOFF, MODE_IDLE, MODE_SLIP, MODE_TRACTION
from nodes.common.config import share_dir
from nodes.validation import epa as validate_epa

DATA = share_dir() / 'config' / 'validation' / 'anl_d3_2018_camry.csv'
EPA_ROW = ('18-AV3A', '1')
TESTS = {'61811011': 'cold UDDS + hot UDDS', '61811012': 'hot UDDS',
         '61811013': 'HWFET ×2', '61811014': 'US06 ×2'}
MPH_MPS = 0.44704
SOAK_MIN_S = 300.0     # a standstill this long is the FTP's key-off soak (10 min): engine off
SPEED_BANDS_MPH = (0.0, 15.0, 30.0, 45.0, 60.0, np.inf)   # band_decomposition
CRUISE_MPS2 = 0.1      # |a| at or below: cruise; above it up to HARD_MPS2: light acceleration
HARD_MPS2 = 0.8


def soak_intervals(t_s, speed_mps, min_s=SOAK_MIN_S):
    """Intervals (n − 1 of n samples) inside standstills of at least ``min_s`` seconds.

    The cold-start test (61811011) is the FTP's UDDS, a 10-minute soak with the engine
    switched off and a hot UDDS: the test procedure, not the driver, stops the engine
    there, so the model's engine is off on those intervals (it would idle otherwise).
    """
    t = np.asarray(t_s, dtype=float)
    still = (np.asarray(speed_mps)[1:] <= 0) & (np.asarray(speed_mps)[:-1] <= 0)
    out = np.zeros(len(still), dtype=bool)
    edges = np.flatnonzero(np.diff(np.concatenate(([0], still.astype(np.int8), [0]))))
    for a, b in zip(edges[0::2], edges[1::2]):
        if t[b] - t[a] >= min_s:
            out[a:b] = True
    return out


def meter_spikes(fuel_cm3ps, min_cm3ps=1.0, zero_cm3ps=0.02):
    """Samples of a fuel-flow trace that are isolated meter spikes (boolean mask).

    A sample above ``min_cm3ps`` between two samples at or below ``zero_cm3ps``: an engine
    does not go from fuel cut-off to that flow and back within two seconds (the shipped
    traces hold two: 10.7 cm³/s for one second at 37 mph in a hot-UDDS deceleration, and
    3.2 cm³/s at standstill in US06). The comparison replaces them by the zero of their
    neighbours and counts them.
    """
    f = np.asarray(fuel_cm3ps, dtype=float)
    out = np.zeros(len(f), dtype=bool)
    if len(f) >= 3:
        out[1:-1] = (f[1:-1] > min_cm3ps) & (f[:-2] <= zero_cm3ps) & (f[2:] <= zero_cm3ps)
    return out


def load_traces(path=DATA):
    """{test: (t [s], speed [m/s], measured fuel [cm³/s])} from the shipped table."""
    out = {}
    with open(path, newline='') as fh:
        for r in csv.DictReader(fh):
            out.setdefault(r['test'], []).append(
                (float(r['time_s']), float(r['speed_mph']), float(r['fuel_cm3ps'])))
    return {k: tuple(np.array(c) for c in zip(*v)) for k, v in out.items()}


def vehicle_row():
    """The EPA 2022 list row of the same powertrain (:data:`EPA_ROW`)."""
    for r in validate_epa.load_rows():
        if (r['test_vehicle_id'], r['configuration']) == EPA_ROW:
            return r
    raise LookupError(f'EPA row {EPA_ROW} not in {validate_epa.DATA.name}')


# What the A25A-FKS spec sheet adds to the list's columns: Toyota's published 13:1
# compression ratio and its intake cam (VVT-iE, electric) that closes the intake valve late
# at part load (Atkinson cycle): engine.compression_ratio (W4), engine.atkinson (W5).
SPEC_SHEET = {'engine.compression_ratio': 13.0, 'engine.atkinson': True}


def band_decomposition(outputs, model_cm3ps, measured_cm3ps, select=None):
    """Model − measured fuel of one test by operating band, in % of the measured total.

    ``outputs``: the chain outputs of :func:`energy_models.simulate` (``speed_mps``,
    ``accel_mps2``, ``dt_s``, ``engine_mode``, ``gear``, ``engine_speed_radps``,
    ``engine_torque_nm``); ``model_cm3ps``, ``measured_cm3ps``: the fuel rates on the same
    intervals; ``select``: a mask of the intervals to decompose (default all). Every
    interval falls in exactly one band: standstill; moving with the model in fuel cut-off;
    moving and braking below the cut-off speed (the model idles); traction (or clutch /
    converter slip) by speed (:data:`SPEED_BANDS_MPH`) × acceleration (decel with fuel
    below −:data:`CRUISE_MPS2`, cruise, light to :data:`HARD_MPS2`, hard above). So the
    ``difference_pct`` of the bands sum to (model − measured) / measured of the selection.
    Per band: seconds, measured and model shares, their difference, and the model's
    fuel-weighted mean gear (1 = first), engine speed [rpm] and torque [N m] (time-weighted
    where the model burns nothing). Returns a list of dicts, empty bands left out.
    """
    o = outputs
    dt = np.asarray(o['dt_s'], dtype=float)
    sel = np.ones(len(dt), dtype=bool) if select is None else np.asarray(select, dtype=bool)
    model = np.asarray(model_cm3ps, dtype=float) * dt
    meas = np.asarray(measured_cm3ps, dtype=float) * dt
    total = float(np.sum(meas[sel]))
    v = np.asarray(o['speed_mps'], dtype=float)
    a = np.asarray(o['accel_mps2'], dtype=float)
    mode = np.asarray(o['engine_mode'])
    moving = v > 0
    traction = moving & ((mode == MODE_TRACTION) | (mode == MODE_SLIP))
    bands = [('standstill', ~moving), ('fuel cut-off (model)', moving & (mode == MODE_CUTOFF)),
             ('braking, idling (model)', moving & (mode == MODE_IDLE))]
    accel = (('decel with fuel', a < -CRUISE_MPS2), ('cruise', np.abs(a) <= CRUISE_MPS2),
             ('light accel', (a > CRUISE_MPS2) & (a <= HARD_MPS2)), ('hard accel', a > HARD_MPS2))
    mph = v / MPH_MPS
    for lo, hi in zip(SPEED_BANDS_MPH[:-1], SPEED_BANDS_MPH[1:]):
        speed = traction & (mph > lo) & (mph <= hi)
        label = f'{lo:.0f}-{hi:.0f} mph' if np.isfinite(hi) else f'> {lo:.0f} mph'
        bands += [(f'{label} {name}', speed & m) for name, m in accel]
    out = []
    for name, m in bands:
        m = m & sel
        if not m.any():
            continue
        w = model[m] if model[m].sum() > 0 else dt[m]
        w = w / w.sum()
        out.append({
            'band': name, 'seconds': float(dt[m].sum()),
            'measured_pct': 100 * float(meas[m].sum()) / total,
            'model_pct': 100 * float(model[m].sum()) / total,
            'difference_pct': 100 * float(model[m].sum() - meas[m].sum()) / total,
            'gear': float(np.sum(w * (np.asarray(o['gear'])[m] + 1))) if traction[m].all()
            else None,
            'engine_rpm': float(np.sum(w * np.asarray(o['engine_speed_radps'])[m])) * 30 / np.pi,
            'engine_torque_nm': float(np.sum(w * np.asarray(o['engine_torque_nm'])[m]))})
    return out


def band_report(bands):
    """Markdown table of :func:`band_decomposition` rows."""
    lines = ['| band | s | measured | model | model − measured | gear | rpm | N m |',
             '|---|---|---|---|---|---|---|---|']
    for b in bands:
        gear = '' if b['gear'] is None else f"{b['gear']:.1f}"
        lines.append(f"| {b['band']} | {b['seconds']:.0f} | {b['measured_pct']:.1f} % | "
                     f"{b['model_pct']:.1f} % | {b['difference_pct']:+.1f} % | {gear} | "
                     f"{b['engine_rpm']:.0f} | {b['engine_torque_nm']:.0f} |")
    return '\n'.join(lines)


def compare(traces=None, row=None, overrides=None):
    """Per-test comparison dicts (see the module docstring).

    ``overrides``: config values added to the list-built car (e.g. :data:`SPEC_SHEET`).
    """
    traces = traces or load_traces()
    row = row or vehicle_row()
    cfg = validate_config(dict(validate_epa.vehicle_values(row, specs=()), **(overrides or {})))
    pt = build_powertrain(cfg)
    cm3_per_j = 1e3 / (cfg['engine.fuel_lhv_jpkg'] * cfg['engine.fuel_density_kgpl'])
    results = []
    for test, (t, v_mph, fuel) in sorted(traces.items()):
        v = np.maximum(v_mph, 0.0) * MPH_MPS
        o = simulate(pt, t, v, 0.0).outputs
        dt = o['dt_s']
        model = o['fuel_power_w'] * cm3_per_j                  # cm³/s per interval
        model = np.where(soak_intervals(t, v), 0.0, model)      # key-off soak
        raw = 0.5 * (fuel[1:] + fuel[:-1])                      # the same intervals
        spikes = meter_spikes(fuel)
        fuel = np.where(spikes, 0.0, fuel)
        meas = 0.5 * (fuel[1:] + fuel[:-1])
        extra = 0.0
        if test == '61811011':
            extra = generic.cold_start_fuel_j(float(row['displacement_l'])) * cm3_per_j
        tot_model = float(np.sum(model * dt)) + extra
        tot_meas = float(np.sum(raw * dt))                     # the meter as read
        n10 = len(model) // 10 * 10
        idle = (o['speed_mps'] == 0) & (o['t_s'] > 600) & (meas > 0.02)
        results.append({
            'test': test, 'label': TESTS.get(test, test),
            'distance_km': float(np.sum(o['speed_mps'] * dt)) / 1e3,
            'fuel_measured_l': tot_meas / 1e3, 'fuel_model_l': tot_model / 1e3,
            'error': tot_model / tot_meas - 1.0,
            'r_1s': float(np.corrcoef(model, meas)[0, 1]),
            'r_1s_raw': float(np.corrcoef(model, raw)[0, 1]), 'meter_spikes': int(spikes.sum()),
            'spike_fuel_l': float(np.sum((raw - meas) * dt)) / 1e3,
            'r_10s': float(np.corrcoef(model[:n10].reshape(-1, 10).mean(1),
                                       meas[:n10].reshape(-1, 10).mean(1))[0, 1]),
            'idle_measured_cm3ps': float(np.median(meas[idle])) if idle.any() else float('nan'),
            'idle_model_cm3ps': float(pt.engine.idle_fuel_power() * cm3_per_j),
            'bands': band_decomposition(o, model, meas),
            'series': (o['t_s'], model, meas)})
        soak = soak_intervals(t, v)
        if soak.any():             # the FTP's hot UDDS: the intervals after the soak
            after = np.arange(len(soak)) > np.flatnonzero(soak)[-1]
            results[-1]['bands_after_soak'] = band_decomposition(o, model, meas, after)
    return results


# tests that hold one cycle twice (split at their middle standstill) and the hot UDDS run
# twice: after the FTP's soak in 61811011 and alone in 61811012
TWICE = {'61811013': 'HWFET', '61811014': 'US06'}
HOT_UDDS_TESTS = ('61811011', '61811012')


def cycle_parts(test, t_s, speed_mps):
    """[(label, boolean mask over the n − 1 intervals)] of the cycle runs of one test.

    61811011: the cold UDDS with the soak, then the hot UDDS after it
    (:func:`soak_intervals`); a test of :data:`TWICE`: the two runs, split at the middle
    of the longest standstill between 40 and 60 % of the distance; any other: the whole
    test.
    """
    t = np.asarray(t_s, dtype=float)
    v = np.asarray(speed_mps, dtype=float)
    n = len(t) - 1
    soak = soak_intervals(t, v)
    if soak.any():
        cut = np.flatnonzero(soak)[-1] + 1
        return [('cold UDDS + soak', np.arange(n) < cut), ('hot UDDS', np.arange(n) >= cut)]
    if test not in TWICE:
        return [(TESTS.get(test, test), np.ones(n, dtype=bool))]
    d = np.concatenate(([0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * np.diff(t))))
    still = (v[1:] <= 0) & (v[:-1] <= 0)
    edges = np.flatnonzero(np.diff(np.concatenate(([0], still.astype(np.int8), [0]))))
    runs = [(b - a, (a + b) // 2) for a, b in zip(edges[0::2], edges[1::2])
            if 0.4 * d[-1] <= d[a] <= 0.6 * d[-1]]
    if not runs:
        raise ValueError(f'{test}: no standstill between the two {TWICE[test]} runs')
    cut = max(runs)[1]
    return [(f'{TWICE[test]}, first', np.arange(n) < cut),
            (f'{TWICE[test]}, second', np.arange(n) >= cut)]


def repeat_parts(results, traces=None):
    """Measured fuel per distance and the model's error of every cycle run of the tests.

    ``results``: :func:`compare`; per run (:func:`cycle_parts`): test, label, km, measured
    and model L/100 km (the meter as read; the cold-start fuel, added to the test's total
    once, is in no run) and the error. The cycles run twice give the dynamometer's
    test-retest scatter beside the model's error.
    """
    traces = traces or load_traces()
    out = []
    for r in results:
        t, v_mph, fuel = traces[r['test']]
        v = np.maximum(v_mph, 0.0) * MPH_MPS
        _, model, _ = r['series']
        raw = 0.5 * (fuel[1:] + fuel[:-1])
        dt = np.diff(t)
        vi = 0.5 * (v[1:] + v[:-1])
        for label, m in cycle_parts(r['test'], t, v):
            km = float(np.sum((vi * dt)[m])) / 1e3
            meas = float(np.sum((raw * dt)[m])) / 1e3
            pred = float(np.sum((model * dt)[m])) / 1e3
            out.append({'test': r['test'], 'label': label, 'km': km,
                        'measured_l_per_100km': 100.0 * meas / km,
                        'model_l_per_100km': 100.0 * pred / km, 'error': pred / meas - 1.0})
    return out


def repeat_table(parts):
    """Markdown table of :func:`repeat_parts`, with the spread of each cycle run twice."""
    lines = ['| test | run | km | measured | model | error |', '|---|---|---|---|---|---|']
    for p in parts:
        lines.append(f"| {p['test']} | {p['label']} | {p['km']:.2f} | "
                     f"{p['measured_l_per_100km']:.3f} L/100 km | "
                     f"{p['model_l_per_100km']:.3f} L/100 km | {100 * p['error']:+.1f} % |")
    return '\n'.join(lines)


def repeat_spread(parts):
    """{cycle: (measured b / a − 1, error a, error b)} of the cycles run twice.

    The hot UDDS: after the FTP's soak (61811011) as a, alone (61811012) as b; HWFET and
    US06: the first and the second run of their tests.
    """
    def find(test, label):
        return next((p for p in parts if p['test'] == test and p['label'] == label), None)
    pairs = {'hot UDDS': (find(HOT_UDDS_TESTS[0], 'hot UDDS'),
                          find(HOT_UDDS_TESTS[1], TESTS[HOT_UDDS_TESTS[1]]))}
    for test, cyc in TWICE.items():
        pairs[cyc] = (find(test, f'{cyc}, first'), find(test, f'{cyc}, second'))
    return {cyc: (b['measured_l_per_100km'] / a['measured_l_per_100km'] - 1.0,
                  a['error'], b['error'])
            for cyc, (a, b) in pairs.items() if a and b}


def report(results):
    """Markdown table of :func:`compare` results."""
    lines = ['| test | cycle | km | fuel measured | fuel model | error | r (1 s) | r (10 s) | '
             'warm idle measured / model |', '|---|---|---|---|---|---|---|---|---|']
    for r in results:
        lines.append(f"| {r['test']} | {r['label']} | {r['distance_km']:.1f} | "
                     f"{r['fuel_measured_l']:.3f} L | {r['fuel_model_l']:.3f} L | "
                     f"{100 * r['error']:+.1f} % | {r['r_1s']:.2f} | {r['r_10s']:.2f} | "
                     f"{r['idle_measured_cm3ps']:.3f} / {r['idle_model_cm3ps']:.3f} cm³/s |")
    return '\n'.join(lines)


def main(argv=None):
    """Print the comparison table."""
    print(report(compare()))
    return 0


if __name__ == '__main__':
    sys.exit(main())
