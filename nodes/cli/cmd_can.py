"""``vehicle-energy can``: decode CAN logs with a DBC, per-ID statistics, energy from CAN.

Subcommands::

    vehicle-energy can decode LOG --dbc DBC [--map MAP.yaml] [--out FILE.csv|.parquet|DIR] [--json]
    vehicle-energy can stats LOG [--dbc DBC] [--json]
    vehicle-energy can evaluate LOG --config VEHICLE.yaml [--dbc DBC] [--map MAP.yaml] [--json]

``--dbc`` and ``--map`` accept a path or the name of a bundled file in ``config/can/``
(``j1939_minimal``, ``ev_example``; maps ``j1939_map``, ``ev_example_map``). A map may name its
DBC (``dbc:`` key), so ``--map`` alone is enough.
"""
import sys

from nodes.cli.args import add_commands
from nodes.common.report import dumps
from nodes.can.dbc import load_notes
from nodes.can.logreport import require_frames, warn_stderr


def _cache_summary(database):
    """The ``dbc_cache`` JSON object of a load; its notes also go to stderr as warnings."""
    from nodes.can.dbc_cache import cache_info
    info = cache_info(database) if database is not None else None
    if info is None:
        return None
    for note in info.notes:
        print(f'warning: {note}', file=sys.stderr)
    return info.as_dict()


def _source_address(args, bound):
    if args.source_address is not None:
        return args.source_address
    return bound.map.source_address if bound is not None else None


def _add_common(p, dbc_required):
    p.add_argument('log', help='CAN log: .asc .blf .trc .log (candump) .csv .mf4 [.gz]')
    p.add_argument('--dbc', required=False,
                   help='DBC file or bundled name' + ('' if dbc_required else ' (optional)'))
    p.add_argument('--channel', default=None,
                   help='use frames of this log channel only (default: all)')
    p.add_argument('--reader', choices=('auto', 'python-can'), default='auto',
                   help="log reader: the vectorised readers (auto) or python-can's "
                        '(the reference; stops at the first damaged record)')
    p.add_argument('--no-dbc-cache', action='store_true',
                   help='parse the DBC with cantools every time; neither read nor write the '
                        'compiled-DBC cache (~/.cache/vehicle_energy/dbc)')


def _source_address_arg(text):
    value = int(text, 0)
    if not 0 <= value <= 253:
        raise ValueError(f'--source-address {text}: expected 0..253')
    return value


def register(sub):
    """Add the ``can`` sub-parser with its ``decode``, ``stats`` and ``evaluate`` commands."""
    p = sub.add_parser('can', help='decode CAN logs with a DBC; statistics; energy from CAN',
                       description='Decode CAN logs (ASC, BLF, TRC, candump, CSV, MF4) '
                                   'with a DBC.')
    can_sub = add_commands(p, 'can_command', 'CAN_COMMAND')

    d = can_sub.add_parser('decode', help='decode a log into signal time series',
                           description='Decode every frame of a log (vectorised), optionally '
                                       'map signals to SI topics, write CSV/Parquet/bag.')
    _add_common(d, True)
    d.add_argument('--map', help='signal map YAML (DBC signal -> topic, SI units)')
    d.add_argument('--out', help='FILE.csv, FILE.parquet, or a new directory for a rosbag2 '
                                 '(std_msgs/Float64 per topic)')
    d.add_argument('--bag-storage', choices=('sqlite3', 'mcap'), default='sqlite3',
                   help='storage plugin of a bag --out (default sqlite3)')
    d.add_argument('--source-address', type=_source_address_arg, default=None,
                   help='J1939: decode only frames from this source address (e.g. 0x00)')
    d.add_argument('--json', action='store_true', help='print one JSON object of statistics')
    d.set_defaults(func=run_decode)

    s = can_sub.add_parser('stats', help='per-identifier frame counts, rates and DLCs',
                           description='Count frames per identifier (named from the DBC if '
                                       'given), error frames and the time span of a log.')
    _add_common(s, False)
    s.add_argument('--json', action='store_true', help='print one JSON object')
    s.set_defaults(func=run_stats, map=None)

    from nodes.can import evaluate
    evaluate.register(can_sub, _add_common, _source_address_arg)


def run_decode(args):
    """Execute ``can decode``."""
    from nodes.can.offline import decode_log, write_series
    from nodes.can.inputs import load_inputs
    database, bound = load_inputs(args)
    result = decode_log(args.log, database, bound, _source_address(args, bound), args.channel,
                        reader=args.reader)
    require_frames(result.log)
    warn_stderr(result.log)
    summary = result.summary()
    summary.update(log=str(args.log), dbc=str(args.dbc or bound.map.dbc),
                   dbc_notes=load_notes(database), dbc_cache=_cache_summary(database))
    if args.out:
        write_series(args.out, result.series(), args.bag_storage)
        summary['out'] = str(args.out)
    if args.json:
        print(dumps(summary))
        return 0
    print(f"{args.log}: {summary['frames']} frames, {summary['decoded_frames']} decoded, "
          f"{summary['unknown_frames']} unknown ({len(summary['unknown_ids'])} IDs), "
          f"{summary['short_frames']} short, {summary['error_frames']} error frames")
    rows = summary.get('topics') or summary['signals']
    width = max((len(k) for k in rows), default=10)
    for name, st in rows.items():
        if st['count']:
            print(f"  {name:<{width}}  n={st['count']:<7d} min={st['min']:<12.6g} "
                  f"max={st['max']:<12.6g} mean={st['mean']:.6g}")
        else:
            print(f'  {name:<{width}}  no values')
    if args.out:
        print(f'wrote {args.out}')
    return 0


def message_namer(database):
    """Return ``name_of(arbitration_id, is_extended)``: DBC name (decoder rules) or None."""
    from nodes.can import j1939
    from nodes.can.dbc import message_index
    index = message_index(database) if database is not None else None
    transport = {j1939.PGN_TP_CM: 'TP.CM', j1939.PGN_TP_DT: 'TP.DT'}

    def name_of(arbitration_id, is_extended):
        message = index.lookup(arbitration_id, is_extended) if index is not None else None
        if message is not None:
            return message.name
        if is_extended and index is not None:
            return transport.get(int(j1939.pgn_of([arbitration_id])[0]))
        return None
    return name_of


def run_stats(args):
    """Execute ``can stats``."""
    from nodes.can import stats
    from nodes.can.decode import format_id
    from nodes.can.logreport import LogReport
    from nodes.can.logs import read_log
    from nodes.can.inputs import load_inputs
    database, _ = load_inputs(args, require_dbc=False)
    report = LogReport()
    frames = read_log(args.log, args.channel, report, args.reader)
    warn_stderr(report)
    table = stats.id_table(frames)
    name_of = message_namer(database)
    for row in table:
        row['name'] = name_of(row['id'], row['extended'])
        row['id'] = format_id(row['id'], row['extended'])
    start, end = stats.time_span(frames)
    out = {'log': str(args.log), 'frames': len(frames),
           'error_frames': int(frames.is_error.sum()),
           'remote_frames': int((frames.is_remote & ~frames.is_error).sum()),
           'start_time': start, 'end_time': end,
           'duration_s': None if start is None else end - start,
           'bad_lines': report.bad_lines, 'log_read': report.as_dict(), 'ids': table,
           'dbc_notes': load_notes(database) if database is not None else [],
           'dbc_cache': _cache_summary(database)}
    if args.json:
        print(dumps(out))
        return 0
    print(f"{args.log}: {out['frames']} frames, {out['error_frames']} error frames, "
          f"{len(table)} identifiers, {out['duration_s'] or 0.0:.3f} s")
    for row in table:
        rate = f"{row['rate_hz']:.1f} Hz" if row['rate_hz'] else '-'
        print(f"  {row['id']:>10}  {row['name'] or '':<20} {row['frames']:>8d}  {rate:>10}  "
              f"dlc {','.join(map(str, row['dlc']))}")
    return 0


if __name__ == '__main__':    # pragma: no cover
    from nodes.cli.main import main
    sys.exit(main(['can'] + sys.argv[1:]))
