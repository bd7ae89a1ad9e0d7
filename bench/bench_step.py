"""CPU cost of the online step, ``step_many`` and the batch path, against another code tree.

For each powertrain configuration this measures, in a fresh process per measurement:

* ``step``: CPU µs per ``OnlineEstimator.step`` call over the first ``--steps`` samples of
  ``udds`` (the e-bike and the bicycle on the cycle scaled to 35 % speed), the whole loop
  timed with ``time.process_time`` (so other processes on the machine do not count);
* ``step_many(100)``: CPU µs per sample of ``step_many`` on consecutive 100-sample slices;
* batch: CPU ms of ``simulate`` on the whole ``udds`` cycle (best of 5).

With ``--before DIR`` (a checkout or ``git archive`` export of the code to compare with) the
two trees are measured in alternating rounds and the minimum over the rounds is reported for
each, with the ratio; the 1-minute load average before and after the run is stated, since the
machine may be shared. Writes markdown to stdout and JSON to ``bench/results/step.json``.

    python bench/bench_step.py [--quick] [--before DIR] [--rounds 3] [--steps 1000]
                               [--configs ...]
"""
import argparse
import json
import os
import subprocess
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
CONFIGS = ('icev_compact', 'bev_compact', 'hev_parallel', 'hev_series', 'ebike', 'bicycle')
DEFAULT_OUT = os.path.join(HERE, 'results', 'step.json')
QUICK_OUT = os.path.join(HERE, 'results', 'step_quick.json')     # keeps the full results


def child(tree, config, n_steps):
    """Measure one tree and config in this process; returns the figures as a dict."""
    sys.path.insert(0, tree)
    import numpy as np
    from energy_models import build_powertrain, OnlineEstimator, simulate
    from nodes.common.config import load_config
    from nodes.common.cycles import load_cycle
    _, t, v, s = load_cycle('udds')
    if config in ('ebike', 'bicycle'):
        v = v * 0.35
    pt = build_powertrain(load_config(config))
    simulate(pt, t, v, s)                    # warm-up (and any compile or cache load)
    n = min(n_steps, len(t))
    tt, vv, ss = t[:n].tolist(), v[:n].tolist(), s[:n].tolist()
    est = OnlineEstimator(pt)
    est.step(tt[0], vv[0], ss[0])
    c0 = time.process_time()
    for k in range(1, n):
        est.step(tt[k], vv[k], ss[k])
    step_us = (time.process_time() - c0) / (n - 1) * 1e6
    est = OnlineEstimator(pt)
    est.step(t[0], v[0], s[0])
    batch = 100
    m = min(len(t), max(n, 10 * batch + 1))
    c0 = time.process_time()
    count = 0
    for k in range(1, m - batch + 1, batch):
        est.step_many(t[k:k + batch], v[k:k + batch], s[k:k + batch])
        count += batch
    many_us = (time.process_time() - c0) / count * 1e6
    best = float('inf')
    for _ in range(5):
        c0 = time.process_time()
        simulate(pt, t, v, s)
        best = min(best, time.process_time() - c0)
    return dict(step_us=step_us, step_many100_us=many_us, batch_udds_ms=best * 1e3,
                numpy=np.__version__)


def measure(tree, config, n_steps):
    """Run :func:`child` in a fresh interpreter (the tree's own imports)."""
    env = dict(os.environ, PYTHONPATH=tree, OMP_NUM_THREADS='1', OPENBLAS_NUM_THREADS='1')
    out = subprocess.run([sys.executable, os.path.abspath(__file__), '--child', tree, config,
                          '--steps', str(n_steps)], capture_output=True, text=True, env=env,
                         check=False)
    if out.returncode:
        raise RuntimeError(f'{config} in {tree}: {out.stderr.strip().splitlines()[-1:]}')
    return json.loads(out.stdout.strip().splitlines()[-1])


def load_average():
    """1-minute load average (None where the platform has none)."""
    try:
        return round(os.getloadavg()[0], 2)
    except OSError:
        return None


def run(trees, configs, rounds, n_steps):
    """Alternating rounds over the trees; minimum of each figure per tree and config."""
    load0 = load_average()
    best = {name: {c: {} for c in configs} for name in trees}
    for _ in range(rounds):
        for config in configs:
            for name, tree in trees.items():
                got = measure(tree, config, n_steps)
                cur = best[name][config]
                for key, x in got.items():
                    if isinstance(x, float):
                        cur[key] = min(cur.get(key, x), x)
    return dict(load_before=load0, load_after=load_average(), rounds=rounds, steps=n_steps,
                trees={name: os.path.abspath(t) for name, t in trees.items()}, results=best)


def markdown(report):
    """The results as a markdown table (before → after where there is a before)."""
    res = report['results']
    names = list(res)
    lines = [f"load average {report['load_before']} → {report['load_after']}, "
             f"min of {report['rounds']} alternating rounds, CPU time", '',
             '| config | step µs | step_many(100) µs/sample | batch udds ms |',
             '|---|---:|---:|---:|']
    for config in res[names[-1]]:
        cells = []
        for key in ('step_us', 'step_many100_us', 'batch_udds_ms'):
            vals = [res[n][config][key] for n in names]
            cells.append(' → '.join(f'{x:.1f}' for x in vals))
        lines.append(f'| {config} | ' + ' | '.join(cells) + ' |')
    return '\n'.join(lines)


def main(argv=None):
    """Command line: see the module docstring."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--before', help='code tree to compare with (measured first)')
    parser.add_argument('--rounds', type=int, default=3)
    parser.add_argument('--steps', type=int, default=1000)
    parser.add_argument('--configs', nargs='+', default=list(CONFIGS))
    parser.add_argument('--quick', action='store_true', help='one round of 300 steps')
    parser.add_argument('--out', help='JSON output (default bench/results/step.json, '
                                      'step_quick.json with --quick)')
    parser.add_argument('--child', nargs=2, metavar=('TREE', 'CONFIG'), help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:
        print(json.dumps(child(args.child[0], args.child[1], args.steps)))
        return 0
    if args.quick:
        args.rounds, args.steps = 1, 300
    out_path = args.out or (QUICK_OUT if args.quick else DEFAULT_OUT)
    trees = {'before': args.before} if args.before else {}
    trees['after'] = ROOT
    report = run(trees, args.configs, args.rounds, args.steps)
    print(markdown(report))
    os.makedirs(os.path.dirname(out_path), exist_ok=True)
    with open(out_path, 'w') as fh:
        json.dump(report, fh, indent=1)
    return 0


if __name__ == '__main__':
    sys.exit(main())
