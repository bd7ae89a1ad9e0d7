"""Leave-one-ride-out choice of the heart-witness fusion constants on the validation rides.

``python bench/heart_loro.py [--jobs 2] [--rides 0 5 25]``: for every ride of
:data:`nodes.rides.validation.RIDES` (cached; see ``python -m nodes.rides.validation``) the
default ``ride`` outputs, ``fit ride`` on the first half and the calibrated second half (with
the ``heart.*`` keys of the first half) are computed once; then, for each mode (default,
calibrated), each ride is scored with the constants of :data:`GRID` that minimise the summed
RMSE of the other rides. Prints the chosen constants per fold, the summed held-out RMSE
without and with the heart rate, and a per-ride before → after line. About as long as the
validation's first-half fits (10-20 min on the loaded 2-core Intel Xeon with ``--jobs 2``).
"""
import argparse
from multiprocessing import Pool
from pathlib import Path
import tempfile

import numpy as np

from nodes.rides.calibrate import fit_ride, fragment_yaml, split_ride
from nodes.rides.evaluate import _per_interval, compare_power, evaluate_loaded
from nodes.rides.heart import heart_witness, model_from_config, ride_fragment
from nodes.rides.readers import read_ride
from nodes.rides.validation import default_cache, locate, RIDES

GRID = [dict(z=z, c_aero=c, sigma0_w=s0, coast=co) for co in (False, True)
        for z in (0.0, 0.5, 1.0) for c in (0.05, 0.1, 0.25) for s0 in (5.0, 10.0, 20.0)]


def _arrays(s, out, prep):
    return dict(t=out['t_s'], dt=out['dt_s'], est=out['cyclist_power_estimated_w'],
                meas=out['measured_power_w'], v=out['speed_mps'], slope=out['slope_rad'],
                cad=_per_interval(prep, prep.cadence_radps),
                hr=_per_interval(prep, prep.heart_rate_bpm),
                cda=s['power_comparison'].get('drafting', {}).get('floor', {}).get('cda_m2'),
                heading=None if prep.heading is None else tuple(
                    _per_interval(prep, h) for h in prep.heading))


def ride_data(i):
    """(index, name, default arrays, calibrated 2nd-half arrays, heart model of half 1)."""
    entry = RIDES[i]
    ride = read_ride(locate(entry, default_cache(), False))
    s, out, prep = evaluate_loaded(ride)
    d = _arrays(s, out, prep)
    if d['cda'] is None or s['cleaning']['elevation'].startswith('missing'):
        return i, entry[0], None, None, None        # no altitude: not assessable
    d['cda'] /= 0.78                    # the drafting floor's CdA is 0.78 x the configured one
    fit = fit_ride(ride, holdout=0.5)
    first, held = split_ride(ride, 0.5)
    keys, _ = ride_fragment(first, fit['altitude_lag']['lag_s'])
    w = fit['wind']
    with tempfile.TemporaryDirectory() as tmp:
        fp = Path(tmp) / 'fit.yaml'
        fp.write_text(fragment_yaml(fit['fragment'], ''))
        c = _arrays(*evaluate_loaded(held, calibrations=[fp], wind=(
            w['speed_mps'], w['from_deg']) if w['used'] else None))
    c['cda'] /= 0.78
    return i, entry[0], d, c, model_from_config(keys) if keys else None


def score(d, fusion, model=None):
    """(RMSE without, with the heart witness) [W] of one ride's arrays."""
    fused, _ = heart_witness(d['t'], d['dt'], d['est'], d['v'], d['slope'], d['hr'], d['cda'],
                             calibration=model, fusion=fusion, cadence_radps=d['cad'],
                             heading=d.get('heading'))
    base = compare_power(d['t'], d['dt'], d['est'], d['meas'])['rmse_w']
    return base, base if fused is None else compare_power(d['t'], d['dt'], fused,
                                                          d['meas'])['rmse_w']


def main(argv=None):
    """Run the leave-one-ride-out (module docstring)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--jobs', type=int, default=1)
    ap.add_argument('--rides', type=int, nargs='*', help='indices into RIDES (default all)')
    a = ap.parse_args(argv)
    idx = a.rides if a.rides else list(range(len(RIDES)))
    if a.jobs > 1:
        with Pool(a.jobs) as pool:
            data = pool.map(ride_data, idx)
    else:
        data = [ride_data(i) for i in idx]
    data = [x for x in data if x[2] is not None]
    for mode in ('default', 'calibrated'):
        tab = np.array([[score(d if mode == 'default' else c, g,
                               None if mode == 'default' else m) for g in GRID]
                        for _, _, d, c, m in data])        # rides x grid x (before, after)
        total = tab[:, :, 1].sum(axis=0)
        print(f'{mode}: best on all rides {GRID[int(np.argmin(total))]}')
        held = []
        for r, (i, name, *_) in enumerate(data):
            others = np.delete(tab[:, :, 1], r, axis=0).sum(axis=0)
            g = int(np.argmin(others))
            held.append(tab[r, g])
            print(f'  {name}: {GRID[g]} {tab[r, g, 0]:.1f} -> {tab[r, g, 1]:.1f} W')
        held = np.array(held)
        print(f'{mode}: summed held-out RMSE {held[:, 0].sum():.1f} -> {held[:, 1].sum():.1f} W '
              f'over {len(held)} rides')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
