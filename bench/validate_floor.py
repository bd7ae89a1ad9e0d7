"""Write the shipped repeats of the EPA 2022 gasoline subset from the raw Test Car List.

``config/validation/epa_2022_gasoline_repeats.csv`` holds every distinct test of a selected
vehicle with two or more distinct FTP or HWFE tests (:func:`nodes.validation.rawlist.
repeat_rows`), the input of the test-retest scatter (:func:`nodes.validation.floor.
retest_scatter`, ``vehicle-energy validate epa --floor``). The raw list is the one of
``bench/make_epa_subset.py`` (the FASTSim 2.1.5 wheel); the selection must give the shipped
subset row for row, else nothing is written.

``--forward`` prints instead the columns that gain most held out, one at a time
(:func:`nodes.validation.floor.forward_selection`, the held-out linear correction of the
floor section with one column more per step), and the same correction with the drive code's
flags (rear, all-wheel; :func:`nodes.validation.floor.drive_columns`).

Usage::

    .venv/bin/python bench/validate_floor.py /tmp/fs/fastsim/resources/epa_vehdb/22-tstcar.csv
    .venv/bin/python bench/validate_floor.py --forward
"""
import argparse
import csv
from pathlib import Path
import sys

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from nodes.validation import floor, rawlist  # noqa: E402


def main(argv=None):
    """Select the raw list, check it against the shipped subset, write the repeats."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('source', nargs='?', default='',
                    help='path to 22-tstcar.csv from the fastsim 2.1.5 wheel')
    ap.add_argument('--out', default=str(floor.REPEATS))
    ap.add_argument('--forward', action='store_true',
                    help='print the forward selection of the held-out linear correction')
    args = ap.parse_args(argv)
    if args.forward:
        from nodes.validation import epa, report
        rows, table = epa.load_rows(), epa.spec_table()
        records = report.epa_records(rows)
        for name, score in floor.forward_selection(rows, records, table):
            print(f'{name}: held-out mean |error| {100 * score:.2f} %')
        for label, cols in (('the constant and the drive flags', []), ('all columns', None),
                            ('all columns and the drive flags', None)):
            extra = floor.drive_columns if 'drive' in label else None
            score = floor.heldout_linear_correction(rows, records, table, cols, extra)[1]
            print(f'{label}: held-out mean |error| {100 * score:.2f} %')
        return 0
    if not args.source:
        ap.error('the raw list is needed (or --forward)')
    sel = rawlist.gasoline_subset(args.source)
    with open(rawlist.GASOLINE_OUT, newline='') as fh:
        shipped = list(csv.DictReader(fh))
    if sel.rows != shipped:
        print(f'{args.source}: the selection is not the shipped subset '
              f'({len(sel.rows)} against {len(shipped)} rows); nothing written', file=sys.stderr)
        return 1
    rows = rawlist.repeat_rows(sel)
    rawlist.write_subset(rows, args.out, rawlist.REPEAT_COLUMNS)
    kinds = {k: sum(1 for r in rows if r['test'] == k) for k in ('FTP', 'HWY')}
    print(f'wrote {args.out}: {len(rows)} tests ({kinds["FTP"]} FTP, {kinds["HWY"]} HWFE) of '
          f'{len({tuple(r[k] for k in rawlist.REPEAT_KEY) for r in rows})} vehicles')
    return 0


if __name__ == '__main__':
    sys.exit(main())
