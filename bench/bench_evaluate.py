"""Benchmark of ``vehicle-energy evaluate`` and ``replay`` (numbers go to docs/bags.md).

In one run, on the same bag of >= 1 million messages (``make-bag`` of UDDS at 200 Hz for the
ICEV example: speed, slope, engine torque and speed topics):

- ``baseline``: a plain rosbags loop, ``AnyReader.messages()`` + ``deserialize`` of every
  message: the physical limit of a rosbags-based design;
- ``evaluate``: the offline evaluation, summary only;
- ``evaluate+outputs``: the same writing the table (CSV + Parquet), the output bag (MCAP, the
  default, or ``--out-storage sqlite3``) and the plot;
- ``evaluate (half bag)``, ``evaluate+outputs (half bag)``: a bag half as long, to show that
  peak memory does not grow with it.

The three modes alternate over ``--repeats`` rounds (best wall time of each), so that they see
the same machine load; the load average is recorded.

Each measurement runs in a fresh child process so that its peak RSS (``ru_maxrss``) is its
own. Then ``replay`` of UDDS at 1 Hz and 10 Hz through the live node gives the real-time
factor (bag duration / wall time, lock-stepped, as fast as possible).

    .venv/bin/python bench/bench_evaluate.py [--storage sqlite3|mcap] [--rate 200] [--json]
        [--out-storage mcap|sqlite3] [--repeats 3] [--before-tree DIR]
"""
import argparse
import json
import os
from pathlib import Path
import resource
import subprocess
import sys
import tempfile
import time

REPO = Path(__file__).resolve().parents[1]
TREE = os.environ.get('VE_BENCH_TREE', str(REPO))    # --before-tree: another source tree
sys.path.insert(0, TREE)


def child(mode, bag, out, out_storage='mcap'):
    """One measurement in this (child) process; prints a JSON line.

    Imports happen before the clock starts (they are a fixed cost, not throughput).
    """
    from rosbags.highlevel import AnyReader
    from energy_models import build_powertrain
    from nodes.bags import bag_io
    from nodes.common.config import load_config
    from nodes.bags.evaluate import evaluate_bag
    if mode == 'evaluate+outputs':
        import matplotlib.pyplot  # noqa: F401
        import pyarrow.parquet  # noqa: F401
    pt = build_powertrain(load_config('icev_compact'))
    cpu0 = cpu_s()
    t0 = time.perf_counter()
    if mode == 'baseline':
        n = 0
        with AnyReader([Path(bag)], default_typestore=bag_io.jazzy_typestore()) as r:
            for conn, _, raw in r.messages():
                r.deserialize(raw, conn.msgtype)
                n += 1
        extra = {}
    else:
        kw = {} if TREE != str(REPO) else dict(storage=out_storage)   # older tree: its own
        res = evaluate_bag(bag, pt, progress=False,
                           out_dir=out if mode == 'evaluate+outputs' else None, **kw)
        n = res.report['messages_read']
        extra = dict(fuel_l_per_100km=res.summary['fuel_l_per_100km'],
                     intervals=res.report['intervals'])
    wall = time.perf_counter() - t0
    cpu = cpu_s() - cpu0
    rss_mb = peak_rss_mb()
    print(json.dumps(dict(mode=mode, messages=n, wall_s=wall, cpu_s=cpu, msgs_per_s=n / wall,
                          peak_rss_mb=rss_mb, **extra)))


def cpu_s():
    """User + system CPU time of this process, all threads [s]."""
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def peak_rss_mb():
    """Peak resident set of this process [MB] (VmHWM: its own, not the parent's before exec)."""
    try:
        for line in Path('/proc/self/status').read_text().splitlines():
            if line.startswith('VmHWM:'):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def run_child(mode, bag, out, tree=None, out_storage='mcap'):
    """Run :func:`child` in a fresh interpreter (of ``tree``'s code); returns its result."""
    env = dict(os.environ)
    if tree:
        env['VE_BENCH_TREE'] = env['PYTHONPATH'] = str(tree)
    if Path(out).exists():
        import shutil
        shutil.rmtree(out)           # a previous round's outputs (this run's own)
    r = subprocess.run([sys.executable, __file__, '--child', mode, str(bag), str(out),
                        out_storage],
                       capture_output=True, text=True, check=True, cwd=tree or REPO, env=env)
    return json.loads(r.stdout.strip().splitlines()[-1])


def machine():
    """CPU model (lscpu), core count and Python version."""
    from machine_info import machine as info
    return info()


def bench_replay(tmp, rates=(1.0, 10.0)):
    """Real-time factor of ``replay`` of UDDS (BEV example) at the given bag rates."""
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    os.environ.setdefault('ROS_DOMAIN_ID', '63')
    from nodes.bags.synth import make_bag
    from nodes.bags.replay import replay_bag
    out = []
    for hz in rates:
        bag = make_bag(Path(tmp) / f'replay_{hz:g}hz', 'udds', 'bev_compact', rate_hz=hz)['bag']
        res = replay_bag(bag, 'bev_compact')
        rep = res.report
        out.append(dict(rate_hz=hz, messages=rep['messages_played'], wall_s=rep['wall_s'],
                        real_time_factor=rep['real_time_factor'],
                        msgs_per_s=rep['messages_played'] / rep['wall_s']))
    return out


def main(argv=None):
    """Run the benchmark; prints a table (or JSON)."""
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--storage', choices=('sqlite3', 'mcap'), default='sqlite3')
    ap.add_argument('--rate', type=float, default=200.0, help='make-bag rate [Hz]')
    ap.add_argument('--no-replay', action='store_true')
    ap.add_argument('--quick', action='store_true',
                    help='smoke run: 20 Hz bag (~110 k messages), replay at 1 Hz only')
    ap.add_argument('--json', action='store_true')
    ap.add_argument('--repeats', type=int, default=3,
                    help='rounds of the alternating modes (best wall time; default 3)')
    ap.add_argument('--before-tree', metavar='DIR',
                    help='also run both evaluate modes with the code of another source tree '
                         '(e.g. a checkout of the previous version), in the same rounds')
    ap.add_argument('--out-storage', choices=('mcap', 'sqlite3'), default='mcap',
                    help='storage of the output bag of evaluate+outputs (default mcap)')
    ap.add_argument('--child', nargs=4, metavar=('MODE', 'BAG', 'OUT', 'OUT_STORAGE'),
                    help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        child(*args.child)
        return 0
    from nodes.bags.synth import make_bag
    if args.quick:
        args.rate = min(args.rate, 20.0)
    with tempfile.TemporaryDirectory(prefix='bench_evaluate_') as tmp:
        t0 = time.perf_counter()
        info = make_bag(Path(tmp) / 'big', 'udds', 'icev_compact', storage=args.storage,
                        rate_hz=args.rate)
        make_s = time.perf_counter() - t0
        n = sum(info['messages'].values())
        load0 = os.getloadavg()
        # the modes alternate, best wall time of --repeats rounds (the same machine load)
        best, rounds = {}, []
        modes = [('baseline', None), ('evaluate', None), ('evaluate+outputs', None)]
        if args.before_tree:
            modes += [('evaluate', args.before_tree), ('evaluate+outputs', args.before_tree)]
        for _ in range(args.repeats):
            got = {}
            for m, tree in modes:
                r = run_child(m, info['bag'], Path(tmp) / 'out', tree, args.out_storage)
                label = m if tree is None else f'before: {m}'
                r['mode'] = label
                r['load_1min'] = os.getloadavg()[0]
                got[label] = r
                if label not in best or r['wall_s'] < best[label]['wall_s']:
                    best[label] = r
            rounds.append({
                'load_1min': got['evaluate+outputs']['load_1min'],
                'outputs_over_summary_wall': got['evaluate+outputs']['wall_s'] /
                got['evaluate']['wall_s'],
                'outputs_over_summary_cpu': got['evaluate+outputs']['cpu_s'] /
                got['evaluate']['cpu_s'],
                **({'before_outputs_over_summary_wall': got['before: evaluate+outputs']['wall_s']
                    / got['before: evaluate']['wall_s'],
                    'before_outputs_over_summary_cpu': got['before: evaluate+outputs']['cpu_s']
                    / got['before: evaluate']['cpu_s']} if args.before_tree else {})})
        results = list(best.values())
        # memory bound: the same evaluations on a bag half as long peak at the same RSS
        half = make_bag(Path(tmp) / 'half', 'udds', 'icev_compact', storage=args.storage,
                        rate_hz=args.rate / 2)
        for m in ('evaluate', 'evaluate+outputs'):
            r = run_child(m, half['bag'], Path(tmp) / 'out_half', None, args.out_storage)
            r['mode'] = f'{m} (half bag)'
            results.append(r)
        base = results[0]['msgs_per_s']
        for r in results:
            r['ratio_to_baseline'] = r['msgs_per_s'] / base
        outputs_over_summary = best['evaluate+outputs']['wall_s'] / best['evaluate']['wall_s']
        cpu_ratio = best['evaluate+outputs']['cpu_s'] / best['evaluate']['cpu_s']
        replay = [] if args.no_replay else bench_replay(
            tmp, rates=(1.0,) if args.quick else (1.0, 10.0))
    import statistics
    medians = {f'median_{k}': statistics.median(r[k] for r in rounds)
               for k in rounds[0] if k != 'load_1min'}
    doc = dict(machine=machine(), storage=args.storage, out_storage=args.out_storage, **medians,
               bag_messages=n,
               make_bag_s=make_s, results=results, replay=replay, quick=args.quick,
               repeats=args.repeats, outputs_over_summary=outputs_over_summary,
               outputs_over_summary_cpu=cpu_ratio, rounds=rounds,
               load_before=load0, load_after=os.getloadavg())
    res_dir = REPO / 'bench' / 'results'
    res_dir.mkdir(parents=True, exist_ok=True)
    name = (f'evaluate{"_quick" if args.quick else ""}'
            f'{"_mcap" if args.storage == "mcap" else ""}'
            f'{"_out_sqlite3" if args.out_storage == "sqlite3" else ""}'
            f'{f"_{args.rate:g}hz" if args.rate != 200 and not args.quick else ""}')
    (res_dir / f'{name}.json').write_text(json.dumps(doc, indent=2) + '\n')
    if args.json:
        print(json.dumps(doc, indent=2))
        return 0
    m = doc['machine']
    print(f'machine: {m["cpu"]}, {m["cores"]} cores, Python {m["python"]}')
    print(f'bag: {n} messages ({args.storage}), make-bag {make_s:.1f} s; load average '
          f'{load0[0]:.1f} before, {doc["load_after"][0]:.1f} after')
    print(f'evaluate with --out (table, output bag {args.out_storage}, plot) / summary only: '
          f'{outputs_over_summary:.2f}x wall, {cpu_ratio:.2f}x CPU (best of {args.repeats})')
    print('median of the rounds: ' + ', '.join(f'{k[7:]} {x:.2f}' for k, x in medians.items()))
    for k, r in enumerate(rounds):
        print(f'round {k}: load {r["load_1min"]:.1f}: ' + ', '.join(
            f'{key} {x:.2f}' for key, x in r.items() if key != 'load_1min'))
    print('| mode | messages | msgs/s | ratio to baseline | wall s | CPU s | peak RSS MB |')
    print('| --- | ---: | ---: | ---: | ---: | ---: | ---: |')
    for r in results:
        print(f'| {r["mode"]} | {r["messages"]} | {r["msgs_per_s"]:.0f} | '
              f'{r["ratio_to_baseline"]:.2f} | {r["wall_s"]:.2f} | {r["cpu_s"]:.2f} '
              f'| {r["peak_rss_mb"]:.0f} |')
    for r in replay:
        print(f'replay UDDS at {r["rate_hz"]:g} Hz: {r["messages"]} messages in '
              f'{r["wall_s"]:.1f} s, {r["msgs_per_s"]:.0f} msgs/s, real-time factor '
              f'{r["real_time_factor"]:.0f}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
