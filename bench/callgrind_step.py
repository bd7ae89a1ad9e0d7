"""Instructions per ``OnlineEstimator.step`` counted by callgrind, against another code tree.

CPU time on a shared host moves by ±30 % between runs; the number of instructions executed
does not. For each configuration and tree this runs, under ``valgrind --tool=callgrind``,
``--steps`` online steps over ``udds`` (repeated end to end with 1 s between the copies; the
e-bike and the bicycle at 35 % speed) and counts only the instructions executed inside the
loop over the samples (``--toggle-collect=starmap_next``: the samples are fed through
``itertools.starmap``, which nothing else in the process uses). Imports, configuration and
the first samples are not counted. Not run by ``make bench`` (it needs valgrind, and takes
~20 s per configuration and tree).

    python bench/callgrind_step.py [--before DIR] [--steps 2000] [--configs ...]

Writes markdown to stdout and JSON to ``bench/results/step_callgrind.json``.
"""
import argparse
import collections
import itertools
import json
import os
import re
import subprocess
import sys
import sysconfig
import tempfile

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
CONFIGS = ('icev_compact', 'bev_compact', 'ebike', 'bicycle')
DEFAULT_OUT = os.path.join(HERE, 'results', 'step_callgrind.json')


def child(tree, config, n_steps):
    """Step the estimator ``n_steps`` times through ``itertools.starmap`` (the counted part)."""
    sys.path.insert(0, tree)
    from energy_models import build_powertrain, OnlineEstimator
    from nodes.common.config import load_config
    from nodes.common.cycles import load_cycle
    _, t, v, s = load_cycle('udds')
    if config in ('ebike', 'bicycle'):
        v = v * 0.35
    est = OnlineEstimator(build_powertrain(load_config(config)))
    tt, vv, ss = t.tolist(), v.tolist(), s.tolist()
    m = len(tt)
    for k in range(5):
        est.step(tt[k], vv[k], ss[k])
    period = tt[-1] - tt[0] + 1.0
    args = [(tt[k % m] + period * (k // m), vv[k % m], ss[k % m]) for k in range(5, 5 + n_steps)]
    collections.deque(itertools.starmap(est.step, args), maxlen=0)
    bad = {k: c for k, c in est.state.counters.items() if k not in ('ok', 'first') and c}
    if bad:
        raise SystemExit(f'samples not integrated: {bad}')


def count(tree, config, n_steps):
    """Instructions counted by callgrind in :func:`child` run on ``tree``."""
    # the interpreter binary itself (a virtual environment's symlinked python is not traced
    # to the end by valgrind here), with this environment's packages on the path
    exe = os.path.realpath(sys.executable)
    site = sysconfig.get_paths()['purelib']
    env = dict(os.environ, PYTHONPATH=os.pathsep.join((tree, site)), OMP_NUM_THREADS='1',
               OPENBLAS_NUM_THREADS='1')
    with tempfile.TemporaryDirectory() as tmp:
        out = os.path.join(tmp, 'callgrind.out')
        run = subprocess.run(['valgrind', '--tool=callgrind', '--toggle-collect=starmap_next',
                              f'--callgrind-out-file={out}', exe, os.path.abspath(__file__),
                              '--child', tree, config, '--steps', str(n_steps)],
                             capture_output=True, text=True, env=env, check=False)
        if run.returncode:
            raise RuntimeError(f'{config} in {tree}: {run.stderr.strip().splitlines()[-1:]}')
        match = re.search(r'Collected\s*:\s*(\d+)', run.stderr)
        if not match:
            raise RuntimeError(f'{config} in {tree}: no instruction count from callgrind')
        return int(match.group(1))


def main(argv=None):
    """Count both trees per configuration; print the table, write the JSON."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--before', help='code tree to compare with')
    parser.add_argument('--steps', type=int, default=2000)
    parser.add_argument('--configs', nargs='+', default=list(CONFIGS))
    parser.add_argument('--out', default=DEFAULT_OUT)
    parser.add_argument('--child', nargs=2, metavar=('TREE', 'CONFIG'), help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:
        child(args.child[0], args.child[1], args.steps)
        return
    trees = ([('before', os.path.abspath(args.before))] if args.before else []) \
        + [('after', ROOT)]
    rows = {}
    for config in args.configs:
        rows[config] = {name: count(tree, config, args.steps) / args.steps
                        for name, tree in trees}
    print(f'instructions per step (callgrind, {args.steps} steps of udds)\n')
    if args.before:
        print('| config | before | after | after / before |\n|---|---:|---:|---:|')
        for config, r in rows.items():
            print(f"| {config} | {r['before']:,.0f} | {r['after']:,.0f} | "
                  f"{r['after'] / r['before']:.3f} |")
    else:
        print('| config | instructions per step |\n|---|---:|')
        for config, r in rows.items():
            print(f"| {config} | {r['after']:,.0f} |")
    os.makedirs(os.path.dirname(args.out), exist_ok=True)
    with open(args.out, 'w') as fh:
        json.dump(dict(steps=args.steps, instructions_per_step=rows,
                       before=args.before), fh, indent=1)


if __name__ == '__main__':
    main()
