"""``vehicle-energy make-bag``, ``evaluate`` and ``replay``: rosbags in and out.

- ``make-bag``: a bag from a drive cycle (speed, slope and, for engine/electric configs,
  CAN-like machine torque/speed topics from the backward model), resampled to ``--rate``,
  optionally with noise, NaNs and dropouts.
- ``evaluate``: the estimator over a bag offline (:mod:`nodes.bags.evaluate`).
- ``replay``: the bag into the live ``energy_estimator`` over DDS, lock-stepped
  (:mod:`nodes.bags.replay`).
"""
import contextlib
import json
from pathlib import Path
import sys

from nodes.common import report
from nodes.common.lazy import lazy_function
from nodes.common.outputs import StagedDirectory

STORAGES = ('sqlite3', 'mcap')      # nodes.bags.bag_io.STORAGES (tested), without its import
make_bag = lazy_function('nodes.bags.synth', 'make_bag')
parse_noise = lazy_function('nodes.bags.synth', 'parse_noise')


def _common(p):
    p.add_argument('--config', required=True, help='vehicle YAML file or bundled name')
    p.add_argument('--set', action='append', default=[], metavar='KEY=VALUE',
                   help='override a config parameter, node.* ones included (repeatable)')


def _force(p, what):
    p.add_argument('--force', action='store_true',
                   help=f'replace {what} (only a directory this package wrote, never '
                        'anything else)')


def register(sub):
    """Add ``make-bag``, ``evaluate`` and ``replay``."""
    p = sub.add_parser('make-bag', help='write a rosbag from a drive cycle (demos and tests)')
    p.add_argument('--cycle', required=True, help='bundled cycle name (udds, ...) or CSV')
    _common(p)
    p.add_argument('--out', required=True, help='bag directory to create')
    p.add_argument('--storage', choices=STORAGES, default='sqlite3')
    p.add_argument('--rate', type=float, default=None, metavar='HZ',
                   help='resample the cycle to this rate (linear interpolation)')
    p.add_argument('--noise', default='', metavar='SPEC',
                   help='Gaussian noise std devs, e.g. speed=0.1,slope=0.002,torque=2,'
                        'machine_speed=1 (SI units)')
    p.add_argument('--dropout', type=float, default=0.0, metavar='P',
                   help='drop each message with probability P')
    p.add_argument('--nan', type=float, default=0.0, metavar='P',
                   help='replace each value by NaN with probability P')
    p.add_argument('--seed', type=int, default=0)
    p.add_argument('--speed-type', choices=('float64', 'twist', 'both'), default='float64',
                   help='vehicle/speed as Float64 or TwistStamped (both: Float64 on '
                        'vehicle/speed and TwistStamped on vehicle/twist)')
    p.add_argument('--no-machines', action='store_true',
                   help='no powertrain torque/speed topics')
    p.add_argument('--start', type=float, default=10.0, metavar='S',
                   help='bag time of the first sample [s]')
    p.add_argument('--compress', choices=('message', 'file'), default=None,
                   help='zstd compression mode')
    p.add_argument('--json', action='store_true', help='print what was written as JSON')
    _force(p, 'an earlier bag of make-bag at --out')
    p.set_defaults(func=run_make_bag)

    p = sub.add_parser('evaluate', help='run the estimator over a rosbag offline')
    p.add_argument('bag', help='rosbag2 directory (sqlite3 or mcap), or a ride file '
                               '(.fit, .gpx, .csv) for a bicycle/e-bike config')
    _common(p)
    p.add_argument('--topics', default=None, metavar='MAP.yaml', help='topic map')
    p.add_argument('--out', default=None, metavar='DIR',
                   help='write summary.json, outputs.csv/.parquet, outputs_bag/, evaluate.png')
    p.add_argument('--json', action='store_true', help='print the summary as one JSON object')
    p.add_argument('--chunk', type=int, default=200_000, metavar='N',
                   help='messages per chunk (memory bound)')
    p.add_argument('--no-bag', action='store_true', help='do not write the output bag')
    p.add_argument('--out-storage', choices=STORAGES, default='mcap',
                   help='storage of outputs_bag/ (default mcap, as ros2 bag in Jazzy)')
    p.add_argument('--no-table', action='store_true', help='do not write the table')
    p.add_argument('--no-plot', action='store_true', help='do not write the plot')
    _force(p, 'an earlier output of evaluate at --out')
    p.set_defaults(func=run_evaluate)

    p = sub.add_parser('replay', help='play a rosbag into the live energy_estimator over DDS')
    p.add_argument('bag', help='rosbag2 directory (sqlite3 or mcap)')
    _common(p)
    p.add_argument('--rate', type=float, default=0.0, metavar='X',
                   help='speed-up relative to bag time (0: as fast as lock-step allows)')
    p.add_argument('--out', default=None, metavar='DIR',
                   help='write summary.json and the recorded outputs bag')
    p.add_argument('--json', action='store_true', help='print the summary as one JSON object')
    p.add_argument('--timeout', type=float, default=10.0, metavar='S',
                   help='give up when the node does not answer for this long')
    p.add_argument('--domain-id', type=int, default=None, metavar='N',
                   help='ROS_DOMAIN_ID of the replay (default: the environment\'s)')
    p.add_argument('--executor', choices=('events', 'single'), default='events',
                   help="rclpy executor: the C++ EventsExecutor (fast) or the "
                        "SingleThreadedExecutor")
    _force(p, 'an earlier output of replay at --out')
    p.set_defaults(func=run_replay)


def run_make_bag(args):
    """``make-bag``."""
    if not 0.0 <= args.dropout < 1.0 or not 0.0 <= args.nan < 1.0:
        raise ValueError('--dropout and --nan are probabilities in [0, 1)')
    info = make_bag(args.out, args.cycle, args.config, overrides=args.set,
                    storage=args.storage, rate_hz=args.rate, noise=parse_noise(args.noise),
                    dropout=args.dropout, nan_fraction=args.nan, seed=args.seed,
                    speed_type=args.speed_type, machines=not args.no_machines,
                    start_s=args.start, compression=args.compress, force=args.force)
    if args.json:
        print(json.dumps(info))
    else:
        msgs = ', '.join(f'{t} {n}' for t, n in info['messages'].items())
        print(f'wrote {info["bag"]} ({info["storage"]}): {info["cycle"]}, '
              f'{info["samples"]} samples over {info["duration_s"]:.0f} s; {msgs}')
    return 0


def _print_notes(rep):
    for note in rep.get('notes', []):
        print(f'note: {note}', file=sys.stderr)
    if rep.get('missing_topics'):
        print('note: topics not in the bag: ' + ', '.join(rep['missing_topics']),
              file=sys.stderr)
    bad = {k: rep[k] for k in ('bad_speed', 'repeated_stamp', 'late_samples', 'time_jumps')
           if rep.get(k)}
    if bad:
        print('note: speed samples: ' + ', '.join(f'{k}={v}' for k, v in bad.items()),
              file=sys.stderr)


def _staged(args, *inputs):
    """The output directory of ``--out`` staged under a temporary name (or a null context)."""
    if not args.out:
        return contextlib.nullcontext(None)
    return StagedDirectory(args.out, force=args.force, info={'command': args.command},
                           inputs=[i for i in inputs if i])


def _inputs(args):
    """Files and directories a run reads (an output must not overlap them)."""
    from nodes.common.config import config_path
    ins = [args.bag, getattr(args, 'topics', None)]
    try:
        ins.append(config_path(args.config))
    except FileNotFoundError:
        pass
    return ins


def _write_summary(out, summary, rep):
    if out is not None:
        (Path(out) / 'summary.json').write_text(report.dumps(dict(summary, bag_report=rep)) +
                                                '\n')


def _emit(args, summary, rep, label):
    _print_notes(rep)
    doc = dict(summary, bag_report=rep)
    if args.json:
        print(report.dumps(doc))
    else:
        print(report.table([dict(summary, cycle=label)]))
        if args.out:
            print(f'outputs in {args.out}')


RIDE_SUFFIXES = ('.fit', '.gpx', '.csv')


def run_evaluate(args):
    """``evaluate``: a rosbag, or a recorded ride file (FIT/GPX/CSV: see ``ride``)."""
    path = Path(args.bag)
    if path.is_file() and path.suffix.lower() in RIDE_SUFFIXES:
        return _evaluate_ride(args, path)
    from nodes.bags.evaluate import evaluate_file
    with _staged(args, *_inputs(args)) as out:
        res = evaluate_file(args.bag, args.config, args.set, args.topics, out_dir=out,
                            chunk_messages=args.chunk, table=not args.no_table,
                            bag_out=not args.no_bag, plot=not args.no_plot,
                            storage=args.out_storage)
        _write_summary(out, res.summary, res.report)
    _emit(args, res.summary, res.report, Path(args.bag).name)
    return 0


def _evaluate_ride(args, path):
    """Hand a ride file to ``vehicle-energy ride`` with the evaluate options mapped."""
    import argparse
    from nodes.cli import cmd_ride
    with _staged(args, *_inputs(args)) as out:
        ride_args = argparse.Namespace(
            file=str(path), config=args.config, overrides=list(args.set), max_gap_s=10.0,
            window_s=30.0, behaviour=False, estimate_only=False, json=args.json,
            plot=str(out / 'ride.png') if out and not args.no_plot else None,
            csv=str(out / 'outputs.csv') if out and not args.no_table else None)
        return cmd_ride.run(ride_args)


def run_replay(args):
    """``replay``."""
    from nodes.cli.main import CliError
    from nodes.bags.replay import replay_bag, ReplayError
    try:
        from nodes.estimator.core import StartupError
    except ImportError:         # pragma: no cover - node helper absent
        StartupError = ReplayError
    try:
        with _staged(args, *_inputs(args)) as out:
            res = replay_bag(args.bag, args.config, overrides=args.set, rate=args.rate,
                             out_dir=out, timeout_s=args.timeout, executor=args.executor,
                             domain_id=args.domain_id)
            _write_summary(out, res.summary, res.report)
    except (ReplayError, StartupError) as exc:
        raise CliError(str(exc)) from None
    _emit(args, res.summary, res.report, Path(args.bag).name)
    return 0
