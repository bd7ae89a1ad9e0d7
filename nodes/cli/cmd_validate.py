"""``vehicle-energy validate``: the models against public measured data shipped with them.

``validate epa``    gasoline cars and light trucks of the EPA 2022 Test Car List
``validate bev``    its battery-electric vehicles (energy from the wall)
``validate hev``    its full hybrids (charge-sustaining FTP and HWFE)
                    (all three: ``--list RAW.csv`` for the raw list of any model year,
                    :mod:`nodes.validation.rawlist`)
``validate dyno``   per-second fuel against the ANL D3 2018 Camry dynamometer traces
``validate all``    everything; ``--write docs/validation.md`` rebuilds that page and its plot
                    (``--list RAW.csv``: a section for another model year's raw list)

The logic is in :mod:`nodes.validation`; this module parses arguments and prints. Another
module can mount further subcommands: when ``nodes.rides.validation`` exists and has
``register(validate_subparsers)``, it is called with this command's sub-parsers.
"""
import importlib
import json
import math
from pathlib import Path

from nodes.cli.args import add_commands
from nodes.cli.main import CliError

EXTENSIONS = ('nodes.rides.validation',)


def register(subparsers):
    """Add the ``validate`` sub-parser with its own subcommands."""
    p = subparsers.add_parser('validate', help='validate the models on shipped public data',
                              description='The models against public measured data '
                                          'shipped with them (and, for rides, downloaded).')
    sub = add_commands(p, 'validate_command', 'DATA')
    for name, helptext in (('epa', 'EPA Test Car List, gasoline (city and highway)'),
                           ('bev', 'EPA Test Car List, battery-electric (wall energy)'),
                           ('hev', 'EPA Test Car List, full hybrids (charge-sustaining)')):
        q = sub.add_parser(name, help=helptext)
        q.add_argument('--worst', type=int, default=10, help='list the N largest errors')
        q.add_argument('--plot', default='', help='predicted-vs-measured PNG to write')
        q.add_argument('--json', action='store_true', help='summary as JSON')
        q.add_argument('--list', default='', metavar='RAW.csv', dest='raw_list',
                       help='a raw EPA Test Car List of any model year (CSV or .xlsx) '
                            'instead of the shipped 2022 subset (selected and averaged as '
                            'documented in config/validation/README.md)')
        if name == 'epa':
            q.add_argument('--specs', default='', metavar='TABLE.csv',
                           help='engine spec table to join (default: the shipped '
                                'config/validation/engine_specs.csv)')
            q.add_argument('--no-specs', action='store_true',
                           help="the list's columns alone (no engine spec table)")
            q.add_argument('--no-geometry', action='store_true',
                           help="the spec table without its geometry and rating columns "
                                "(bore, stroke, valve train, rated speed, peak torque, "
                                "redline)")
            q.add_argument('--family-calibration', action='store_true',
                           help='also the engine-family calibration: one efficiency factor '
                                'per family fitted on measured tests of training siblings '
                                '(uses measured data, not specs)')
            q.add_argument('--floor', action='store_true',
                           help='also the floor no spec-sheet model can go below: the '
                                'test-retest scatter and the spec twins of the list '
                                '(nodes.validation.floor)')
            q.add_argument('--engine-factors', nargs='?', const='shipped', default='',
                           metavar='TABLE.csv',
                           help='also the vehicles whose engine family has a line of an '
                                'engine factor table (default: the shipped '
                                'config/validation/engine_factors.csv, fitted on the measured '
                                'tests of the 2022 list) with its efficiency factor applied '
                                '(measured data, not specs)')
            q.add_argument('--write-engine-factors', default='', metavar='NEW.csv',
                           help='fit one efficiency factor per engine family on every vehicle '
                                'of the list and write the table to a new file')
            q.add_argument('--information', action='store_true',
                           help='also what the specifications can tell: corrections learned '
                                'from other vehicles, kept out of the vehicle\'s engine '
                                'family, model or make (nodes.validation.information)')
            q.add_argument('--limit', type=int, default=0, metavar='N',
                           help='the first N vehicles of the list only')
        q.set_defaults(func=_list_command(name))
    q = sub.add_parser('dyno', help='per-second fuel against ANL D3 dynamometer traces')
    q.add_argument('--json', action='store_true', help='results as JSON')
    q.add_argument('--spec-sheet', action='store_true',
                   help='add the engine spec-sheet facts the list lacks (13:1 compression, '
                        'Atkinson part load: nodes.validation.dyno.SPEC_SHEET)')
    q.set_defaults(func=_dyno)
    q = sub.add_parser('all', help='every validation; --write rebuilds docs/validation.md')
    q.add_argument('--write', default='', metavar='PAGE.md',
                   help='write the page (and PAGE.png next to it)')
    q.add_argument('--list', action='append', default=[], metavar='RAW.csv', dest='raw_lists',
                   help='add a section for the raw EPA Test Car List of another model year '
                        '(CSV or .xlsx; repeatable), run with the constants as tuned')
    q.set_defaults(func=_all)
    for module_name in EXTENSIONS:
        try:
            module = importlib.import_module(module_name)
        except ImportError as exc:
            if getattr(exc, 'name', None) in (module_name, module_name.rsplit('.', 1)[0]):
                continue                                # not installed: nothing to mount
            raise
        if hasattr(module, 'register'):
            module.register(sub)


def _check_png(path):
    if path and Path(path).suffix.lower() != '.png':
        raise CliError(f'--plot {path}: must end in .png')


def _list_command(name):
    def run(args):
        from nodes.validation import report
        _check_png(args.plot)
        listed = nogeo = family_text = fam = floor_text = info = factors = None
        selection = _raw_selection(args.raw_list, name)
        if name == 'epa':
            from nodes.validation import epa
            specs = _specs(args)
            if args.limit < 0:
                raise CliError(f'--limit {args.limit}: must be >= 0')
            whole = selection.rows if selection else None
            rows = (whole or epa.load_rows())[:args.limit or None]
            records = report.epa_records(rows, specs=specs, geometry=not args.no_geometry,
                                         siblings=whole)
            if specs != ():
                listed = report.epa_records(rows, specs=(), siblings=whole)
            if specs != () and not args.no_geometry:
                nogeo = report.epa_records(rows, specs=specs, geometry=False, siblings=whole)
            if args.family_calibration:
                text, cal = report.family_section(rows, records, epa.spec_table(specs))
                family_text = text.split('\n', 2)[2]
                from nodes.validation import family
                fam = family.summary(cal)
            if args.engine_factors or args.write_engine_factors:
                factors = _engine_factors(args, rows, records, epa.spec_table(specs),
                                          selection)
            if args.information:
                if len(rows) < 2:
                    raise CliError(f'--information: {len(rows)} vehicle(s); needs a training '
                                   'and a held-out one (--limit 2 or more)')
                info = report.information_rows(rows, records, epa.spec_table(specs))
            if args.floor:
                from nodes.validation import rawlist
                floor_text, floor_summary = _floor(
                    rows, records, epa.spec_table(specs), not args.no_geometry, whole,
                    rawlist.repeat_rows(selection) if selection else None)
        elif name == 'hev':
            from nodes.validation import hev
            rows = selection.rows if selection else None
            records = hev.records(rows)
        else:
            rows = selection.rows if selection else None
            records = report.bev_records(rows)
        if records and not any('error_text' not in r for r in records):
            where = args.raw_list or 'the shipped list'
            raise CliError(f'{where}: none of the {len(records)} vehicles is representable '
                           f"(first: {records[0]['name']}: {records[0]['error_text']})")
        unit = 'kWh/100 mi' if name == 'bev' else 'mpg'
        if args.plot:
            kind = {'epa': 'gasoline'}.get(name, name)
            report.plot_predicted_vs_measured(args.plot, [(name.upper(), records, unit, kind)])
        s = report.summary(records)
        if listed is not None:
            s['list_columns_alone'] = report.summary(listed)
        if nogeo is not None:
            s['without_geometry'] = report.summary(nogeo)
        if fam is not None:
            s['family_calibration'] = {k: {'mean_abs': v[0], 'n': v[1]} for k, v in fam.items()}
        if floor_text is not None:
            s['floor'] = floor_summary
        if factors is not None:
            s['engine_factors'] = factors
        if info is not None:
            s['information'] = [{'correction': c, 'scored': n,
                                 'before': None if math.isnan(b) else b,
                                 'after': None if math.isnan(a) else a}
                                for c, n, b, a in info]
        joined = None
        if name == 'epa' and specs != ():
            joined = sum(1 for r in records if r.get('spec_line'))
            s['spec_table_joined'] = joined
        if name == 'hev':
            s['charge_sustaining'] = report.hev_summary(records)
        if selection is not None:
            s['selection'] = dict(selection.as_dict(), list=str(args.raw_list))
        failed = [(r['name'], r['error_text']) for r in records if 'error_text' in r]
        if failed:
            s['not_representable'] = [{'name': n, 'error': e} for n, e in failed]
        if args.json:
            print(json.dumps(s, indent=2))
        else:
            if selection is not None:
                print(f'{args.raw_list}:', *selection.report_lines(), sep='\n', end='\n\n')
            if joined is not None:
                print(f'engine spec table (2022 engine families): {joined} of {len(records)} '
                      'vehicles joined; the rest use the list-only rule', end='\n\n')
            if listed is not None:
                print("mean |error| over both cycles, the list's columns alone against the "
                      'spec table', report.comparison_table(listed, records), sep='\n\n',
                      end='\n\n')
                if nogeo is not None:
                    print('mean |error| over both cycles, the spec table without and with '
                          'its geometry', report.comparison_table(
                              nogeo, records, ('table without geometry', 'with the geometry')),
                          sep='\n\n', end='\n\n')
                for key in ('aspiration', 'cycle', 'deactivation', 'geometry'):
                    print(report.error_table(records, key, f'by {key}'), end='\n\n')
            group = {'epa': 'transmission', 'bev': 'drive', 'hev': 'architecture'}[name]
            print(report.error_table(records, 'class', 'by class'), end='\n\n')
            print(report.error_table(records, 'group', f'by {group}'), end='\n\n')
            if name == 'hev':
                print(report.error_table(records, 'make', 'by maker'), end='\n\n')
                print(_hev_balance(s['charge_sustaining']), end='\n\n')
            if name == 'bev':
                print(report.error_table(records, 'machine', 'by machine type'), end='\n\n')
            print(report.worst_table(records, args.worst, unit))
            print(f"\n{s['representable']}/{s['n']} representable; mean |error| over both "
                  f"cycles {100 * s['both']['mean_abs']:.2f} %")
            for n, e in failed:
                print(f'not representable: {n}: {e}')
            if family_text:
                print('\nengine-family calibration (measured tests of siblings, not specs)',
                      family_text, sep='\n\n')
            if floor_text:
                print('', floor_text, sep='\n')
            if factors is not None:
                print('', _engine_factor_text(factors), sep='\n')
            if info is not None:
                print('\nwhat the specifications can tell (mean |error| over both cycles of '
                      'the vehicles scored)')
                for c, n, b, a in info:
                    print(f'  {c}: {n} scored, {report.pct_text(b)} -> {report.pct_text(a)}')
            if name == 'bev':
                for row, why in report.bev_excluded(rows):
                    print(f"excluded {row['make']} {row['model']} "
                          f"({row['test_vehicle_id']}/{row['configuration']}): {why}")
        if args.plot:
            print(f'plot: {args.plot}')
        return 0
    return run


def _hev_balance(cs):
    """Lines of the charge-sustaining figures of ``validate hev``."""
    return '\n'.join(
        f"{c.upper()}: net |ΔSoC| median {100 * v['median_abs_dsoc']:.1f} points, largest "
        f"{100 * v['max_abs_dsoc']:.1f}; net stored-energy change within SAE J1711's 1 % "
        f"of the fuel energy in {100 * v['within_j1711']:.0f} % of the runs (before the "
        'correction; the fuel is then corrected by ζ_ref ΔE_b)'
        for c, v in cs.items()) + '\nHWFET mean error without the correction: ' \
        f"{100 * cs['hwfet']['uncorrected_mean']:+.1f} %"


def _engine_factors(args, rows, records, table, selection):
    """``--engine-factors`` / ``--write-engine-factors`` of ``validate epa``: a JSON dict.

    Writing fits one factor per family on every vehicle of ``rows`` and refuses an existing
    file; applying joins the table's families (:func:`nodes.validation.family.
    calibrated_records` with the table's factors) and compares the joined vehicles' errors;
    ``selection``: the raw list's (``--list``), None for the shipped 2022 subset.
    """
    from energy_models.params import ConfigError
    from nodes.validation import family, report
    out = {}
    if args.write_engine_factors:
        lines = family.factor_table_lines(rows, records, table)
        try:
            family.write_factor_table(args.write_engine_factors, lines)
        except FileExistsError:
            raise CliError(f'--write-engine-factors {args.write_engine_factors}: exists; '
                           'not overwritten (give a new file)') from None
        except OSError as exc:
            raise CliError(f'--write-engine-factors {args.write_engine_factors}: '
                           f'{exc.strerror or exc}') from None
        out['written'] = {'path': args.write_engine_factors, 'families': len(lines)}
    if args.engine_factors:
        path = None if args.engine_factors == 'shipped' else args.engine_factors
        if path is None and (args.no_specs or args.no_geometry):
            raise CliError('--engine-factors: the shipped factors are of the model with the '
                           'engine spec table and its geometry; drop --no-specs/--no-geometry '
                           'or give a table fitted with them (--write-engine-factors)')
        if path is not None and not Path(path).is_file():
            raise CliError(f'--engine-factors {path}: no such file')
        try:
            table_f = family.load_factor_table(path)
        except ConfigError as exc:
            raise CliError(str(exc)) from None
        cal = family.calibrated_records(rows, records, table, table_f)
        ok = [(r, c) for r, c in zip(records, cal) if 'udds_err' in r]
        joined = [(r, c) for r, c in ok if c['family_sibling']]
        shipped = Path('config', 'validation', family.FACTOR_TABLE.name)
        out.update(table=str(path or shipped),
                   in_sample=path is None and (selection is None
                                               or selection.model_year == '2022'),
                   vehicles=len(ok), joined=len(joined),
                   joined_before=report.mean_abs_or_nan(_errs(r for r, _ in joined)),
                   joined_after=report.mean_abs_or_nan(_errs(c for _, c in joined)),
                   all_before=report.mean_abs_or_nan(_errs(r for r, _ in ok)),
                   all_after=report.mean_abs_or_nan(_errs(c for _, c in ok)))
        for k in ('joined_before', 'joined_after', 'all_before', 'all_after'):
            out[k] = None if math.isnan(out[k]) else out[k]
    return out


def _errs(recs):
    """Both cycles' errors of records."""
    return [r[f'{c}_err'] for r in recs for c in ('udds', 'hwfet')]


def _engine_factor_text(f):
    """The lines ``validate epa`` prints for :func:`_engine_factors`."""
    from nodes.validation import report
    lines = []
    if 'written' in f:
        lines.append(f"engine factor table: {f['written']['families']} families written to "
                     f"{f['written']['path']}")
    if 'joined' in f:
        def pct(x):
            return report.pct_text(math.nan if x is None else x)
        lines.append(
            f"engine factor table {f['table']} (measured tests, not specs"
            + ('; in-sample: fitted on this list' if f['in_sample'] else '') + f"): "
            f"{f['joined']} of {f['vehicles']} vehicles joined; mean |error| over both cycles "
            f"of those {pct(f['joined_before'])} -> {pct(f['joined_after'])}, of all "
            f"{pct(f['all_before'])} -> {pct(f['all_after'])}")
    return '\n'.join(lines)


def _floor(rows, records, table, geometry, whole, repeats):
    """(markdown, JSON summary) of ``validate epa --floor`` (:mod:`nodes.validation.floor`).

    ``repeats``: the repeated tests of a raw list (``--list``), None for the shipped ones.
    """
    from nodes.validation import floor
    study = floor.floor_study(rows, records, table, repeats, geometry=geometry, siblings=whole)
    text = floor.floor_section(rows, records, table, study)
    keep = {k: v for k, v in study.items() if k not in ('sets', 'noise')}
    return text.split('\n', 2)[2], keep


def _raw_selection(path, name):
    """The selection of a raw Test Car List (``--list``), or None without one."""
    if not path:
        return None
    from nodes.validation import rawlist
    try:
        sel = {'epa': rawlist.gasoline_subset, 'bev': rawlist.bev_subset,
               'hev': rawlist.hybrid_subset}[name](path)
    except rawlist.ListError as exc:
        raise CliError(str(exc)) from None
    if not sel.rows:
        what = {'epa': 'gasoline car or light truck', 'bev': 'battery-electric vehicle',
                'hev': 'full hybrid'}[name]
        most = max(sel.dropped_tests.items(), key=lambda kv: kv[1], default=('', 0))
        raise CliError(f'{path}: no {what} passes the filter ({sel.tests_read} tests read'
                       + (f'; most left out as {most[0]}: {most[1]}' if most[1] else '')
                       + '; the filter is in config/validation/README.md)')
    return sel


def _specs(args):
    """The spec table argument of ``validate epa``: None (shipped), () or a checked path."""
    from energy_models.params import ConfigError
    from nodes.validation import engine_specs
    if args.no_specs:
        if args.specs:
            raise CliError('--specs and --no-specs exclude each other')
        return ()
    if not args.specs:
        return None
    path = Path(args.specs)
    if not path.is_file():
        raise CliError(f'--specs {path}: no such file')
    try:
        return engine_specs.load_table(path)
    except (ConfigError, UnicodeDecodeError) as exc:
        raise CliError(f'--specs {path}: {exc}') from None


def _dyno(args):
    from nodes.validation import dyno
    results = dyno.compare(overrides=dyno.SPEC_SHEET if args.spec_sheet else None)
    if args.json:
        print(json.dumps([{k: v for k, v in r.items() if k != 'series'} for r in results],
                         indent=2))
    else:
        print(dyno.report(results))
    return 0


def _all(args):
    from nodes.validation import report
    out = Path(args.write) if args.write else None
    if out is not None:
        if out.suffix != '.md':
            raise CliError(f'--write {out}: must end in .md')
        if out.exists() and report.GENERATED not in out.read_text(errors='replace'):
            raise CliError(f'--write {out}: exists and was not written by this command '
                           '(refusing to overwrite it)')
    plot = out.with_suffix('.png') if out is not None else None
    sections = []
    for path in args.raw_lists:
        _raw_selection(path, 'epa')                # a clear error before the long run
        try:
            sections.append(report.list_sections(path))
        except ValueError as exc:
            raise CliError(str(exc)) from None
    text, records = report.page(plot.name if plot else '')
    text = '\n'.join([text.rstrip('\n'), ''] + [t + '\n' for t, _ in sections])
    if out is None:
        print(text)
        return 0
    panels = [('gasoline, EPA 2022 (mpg)', records['gasoline'], 'mpg', 'gasoline'),
              ('BEV, EPA 2022 (kWh/100 mi)', records['bev'], 'kWh/100 mi', 'bev'),
              ('full hybrids, EPA 2022 (mpg)', records['hev'], 'mpg', 'hev')]
    panels += [(f"gasoline, EPA {r['year']} (mpg)", r['gasoline'], 'mpg', 'gasoline')
               for _, r in sections if report.summary(r['gasoline'])['representable']]
    report.plot_predicted_vs_measured(plot, panels)
    out.write_text(text)
    print(f'wrote {out} and {plot}')
    return 0
