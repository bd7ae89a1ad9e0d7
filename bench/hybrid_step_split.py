"""Where the hybrids' one-interval model step spends its time, cold (one per 10 ms) and hot.

``python bench/hybrid_step_split.py [--configs hev_parallel hev_series] [--samples 300]
[--period-s 0.01] [--out FILE]``

Runs ``OnlineEstimator.step`` on a gentle speed ramp, one sample per ``--period-s`` (cold
CPU caches, as at 100 Hz) and back to back (hot), and times, by wrapping the functions the
step calls (no copy of their bodies): the whole step, the vectors' part
(``StepVectors.run``: the compiled call, the outputs list and its view) and the compiled
call inside it (``StepVectors.call``: the entry of the ``*_packed`` wrapper of ``*_online``:
interval, fused kernel, outputs, running totals). Derived: the Python glue of ``run``
around the call (``run - kernel``) and the rest of ``step`` (guard, counters, key and
state checks, the StepResult). The wrappers add a few µs to each piece they time. Prints
medians in µs; ``--out`` writes them as JSON.
"""
import argparse
import math
import os
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))
sys.path.insert(1, HERE)
from _results import finish, print_cold_hot  # noqa: E402


def _timed(fn, times, key):
    ns = time.perf_counter_ns

    def wrapper(*args):
        t0 = ns()
        r = fn(*args)
        times.setdefault(key, []).append(ns() - t0)
        return r
    return wrapper


def run(config, n, period_s):
    """Medians (µs) of every piece over ``n`` samples one per ``period_s`` (0: back to back)."""
    from energy_models import build_powertrain, OnlineEstimator
    from energy_models import step_vectors
    from nodes.common.config import load_config
    pt = build_powertrain(load_config(config))
    est = OnlineEstimator(pt)
    for k in range(3):                  # first sample, warm-up of the fused entry
        est.step(0.01 * k, 8.0)
    times = {}
    vec = est._vec                      # its compiled call (the packed wrapper's entry)
    saved = (step_vectors.StepVectors.run, vec.call)
    step_vectors.StepVectors.run = _timed(saved[0], times, 'run')
    vec.call = _timed(saved[1], times, 'kernel')
    try:
        ns = time.perf_counter_ns
        for k in range(3, n + 3):
            if period_s:
                time.sleep(period_s)
            t0 = ns()
            est.step(0.01 * k, 8.0 + 4.0 * math.sin(0.01 * k))
            times.setdefault('step', []).append(ns() - t0)
    finally:
        step_vectors.StepVectors.run, vec.call = saved
    med = {k: float(np.median(v)) / 1e3 for k, v in times.items()}
    med['run_glue'] = med['run'] - med['kernel']
    med['step_rest'] = med['step'] - med['run']
    return med


def main(argv=None):
    """Command line: print the table; write the JSON."""
    p = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    p.add_argument('--configs', nargs='+', default=['hev_parallel', 'hev_series'])
    p.add_argument('--samples', type=int, default=300)
    p.add_argument('--period-s', type=float, default=0.01)
    p.add_argument('--out', default=None, help='JSON output path')
    a = p.parse_args(argv)
    res = {'uptime': os.getloadavg(), 'samples': a.samples, 'period_s': a.period_s,
           'cases': {}}
    cols = ('step', 'run', 'kernel', 'run_glue', 'step_rest')
    for config in a.configs:
        cold, hot = run(config, a.samples, a.period_s), run(config, a.samples, 0.0)
        res['cases'][config] = {'cold': cold, 'hot': hot}
        print_cold_hot(config, cold, hot, cols)
    return finish(res, a.out)


if __name__ == '__main__':
    sys.exit(main())
