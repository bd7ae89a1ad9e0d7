"""Leave-one-ride-out choice of the heart witness's priors (H5), states (H6) and fusion (H4).

``python bench/heart_states_loro.py [--jobs 2] [--cache FILE]``: the ride arrays of
:func:`bench.heart_loro.ride_data` (default ``ride`` outputs and the calibrated second half
with the first half's heart model) for every ride of :data:`nodes.rides.validation.RIDES`,
pickled in ``--cache`` (computed when the file is absent: 15-30 min on the loaded 2-core
Intel Xeon with ``--jobs 2``; a file this run did not write is only read); then, for each
mode (default, calibrated), each ride is scored with the options of :data:`GRID` (on top of
the (H4) constants of :data:`nodes.rides.heart.FUSION` / ``FUSION_CALIBRATED``) that
minimise the summed RMSE of the other rides. Prints the chosen options per fold, the summed
held-out RMSE, the per-ride before → after (before: the (H4) constants alone, the product
before these options), and the target counts.
"""
import argparse
from itertools import product
from multiprocessing import Pool
from pathlib import Path
import pickle

import numpy as np

from bench.heart_loro import ride_data, score
from nodes.rides.heart import FUSION, FUSION_CALIBRATED, STATES_OFF
from nodes.rides.validation import RIDES


def _grid():
    ident = [dict(prior=0.0)] + [dict(prior=s, always_prior=a, param_sd=p)
                                 for s in (1.0, 2.0) for a in (False, True)
                                 for p in (False, True)]
    states = [dict(seg_windows=0)] + [dict(seg_windows=n, sd_draft=d, sd_wind_mps=w)
                                      for n, d, w in ((20, 0.05, 0.0), (20, 0.15, 1.0),
                                                      (40, 0.15, 1.0), (20, 0.3, 3.0))]
    fusion = [dict(fuse=True), dict(fuse=True, z_up=1.0), dict(fuse=False)]
    return [dict(STATES_OFF, **a, **b, **c) for a, b, c in product(ident, states, fusion)
            if not (c['fuse'] is False and b['seg_windows'] == 0)]


GRID = _grid()


def _score_all(args):
    d, c, m = args
    return ([score(d, dict(FUSION, **g)) for g in GRID],
            [score(c, dict(FUSION_CALIBRATED, **g), m) for g in GRID])


def main(argv=None):
    """Run the leave-one-ride-out (module docstring)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--jobs', type=int, default=1)
    ap.add_argument('--cache', default='heart_rides.pkl')
    a = ap.parse_args(argv)
    cache = Path(a.cache)
    if cache.exists():
        data = pickle.loads(cache.read_bytes())
    else:
        with Pool(a.jobs) as pool:
            data = pool.map(ride_data, range(len(RIDES)))
        cache.write_bytes(pickle.dumps(data))
    data = [x for x in data if x[2] is not None]
    jobs = [(d, c, m) for _, _, d, c, m in data]
    if a.jobs > 1:
        with Pool(a.jobs) as pool:
            tabs = pool.map(_score_all, jobs)
    else:
        tabs = [_score_all(j) for j in jobs]
    base = {'default': FUSION, 'calibrated': FUSION_CALIBRATED}
    for mi, mode in enumerate(('default', 'calibrated')):
        tab = np.array([t[mi] for t in tabs])           # rides x grid x (speed only, heart)
        off = GRID.index(dict(STATES_OFF, prior=0.0, seg_windows=0, fuse=True))
        total = tab[:, :, 1].sum(axis=0)
        print(f'{mode} ({base[mode]}): best on all rides {GRID[int(np.argmin(total))]}'
              f' summed {total.min():.1f} W; before {total[off]:.1f} W')
        held = []
        for r, (i, name, *_) in enumerate(data):
            others = np.delete(tab[:, :, 1], r, axis=0).sum(axis=0)
            g = int(np.argmin(others))
            held.append((tab[r, off, 1], tab[r, g, 1]))
            ch = {k: v for k, v in GRID[g].items() if STATES_OFF.get(k) != v}
            print(f'  {name}: {ch} {tab[r, off, 0]:.1f} | {tab[r, off, 1]:.1f} -> '
                  f'{tab[r, g, 1]:.1f} W')
        held = np.array(held)
        print(f'{mode}: summed held-out RMSE {held[:, 0].sum():.1f} -> {held[:, 1].sum():.1f} W '
              f'over {len(held)} rides; < 25 W: {(held[:, 0] < 25).sum()} -> '
              f'{(held[:, 1] < 25).sum()}; < 45 W: {(held[:, 0] < 45).sum()} -> '
              f'{(held[:, 1] < 45).sum()}')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
