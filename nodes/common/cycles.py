"""Drive cycles: the bundled standard cycles by name, or a user CSV."""
import csv
from pathlib import Path
import warnings

from nodes.common.lazy import lazy, lazy_function

# imported on first use: the CLI lists BUNDLED in its help without loading numpy or the models
np = lazy('numpy')
share_dir = lazy_function('nodes.common.config', 'share_dir')
_profile = lazy('energy_models.profile')

BUNDLED = {
    'udds': 'udds.csv', 'hwfet': 'hwfet.csv', 'us06': 'us06.csv', 'wltc3b': 'wltc_3b.csv',
    'nrel13': 'NREL13.csv', 'longhaul': 'longHaulDriveCycle.csv',
}
TIME_COLUMNS = ('cycSecs', 'time_s', 't_s', 'time', 't')
SPEED_COLUMNS = ('cycMps', 'speed_mps', 'v_mps', 'speed', 'v')
GRADE_COLUMNS = ('cycGrade', 'grade', 'grade_frac')
SLOPE_COLUMNS = ('slope_rad', 'slope')
CHUNK_ROWS = 200_000            # samples per chunk when a CSV is streamed


def _pick(header, names, path, required=True):
    for n in names:
        if n in header:
            return n
    if required:
        raise ValueError(f'{path}: no column among {names} (has {header})')
    return None


def _resolve(name_or_path):
    key = str(name_or_path).lower()
    if key in BUNDLED:
        return key, share_dir() / 'config' / 'cycles' / BUNDLED[key]
    path = Path(name_or_path)
    if path.is_dir():
        raise FileNotFoundError(f'cycle {name_or_path!r} is a directory: give a bundled cycle '
                                f'({", ".join(BUNDLED)}) or a CSV file')
    if not path.is_file():
        raise FileNotFoundError(f'cycle {name_or_path!r}: not a bundled cycle '
                                f'({", ".join(BUNDLED)}) and no such file')
    return path.stem, path


def iter_cycle(name_or_path, rows=CHUNK_ROWS):
    """Yield ``(name, t_s, speed_mps, slope_rad)`` of a cycle in chunks of ``rows`` samples.

    The CSV is read a chunk at a time (memory bounded by ``rows``, whatever the file's
    length); columns as in :func:`load_cycle`. A UTF-8 byte-order mark is accepted; time
    stamps beyond ±:data:`energy_models.profile.MAX_STAMP_S` are refused (``ValueError``
    naming the row and the number of such rows in the chunk).
    """
    name, path = _resolve(name_or_path)
    try:
        yield from _iter_csv(name, path, rows)
    except UnicodeDecodeError as exc:      # a binary file (a FIT ride, a BLF log) as a cycle
        raise ValueError(f'{path}: not a text CSV file ({exc.reason} at byte {exc.start})') \
            from None


def _iter_csv(name, path, rows):
    with open(path, newline='', encoding='utf-8-sig') as fh:
        header = [h.strip() for h in next(csv.reader([fh.readline()]), [])]
        if not header or header == ['']:
            raise ValueError(f'{path}: empty file')
        col = {h: i for i, h in enumerate(header)}
        it = col[_pick(header, TIME_COLUMNS, path)]
        iv = col[_pick(header, SPEED_COLUMNS, path)]
        slope_col = _pick(header, SLOPE_COLUMNS, path, required=False)
        grade_col = _pick(header, GRADE_COLUMNS, path, required=False)
        first_row = 2
        while True:
            try:
                with warnings.catch_warnings():     # "input contained no data" at the end
                    warnings.simplefilter('ignore', UserWarning)
                    data = np.loadtxt(fh, delimiter=',', ndmin=2, usecols=range(len(header)),
                                      max_rows=rows)
            except ValueError as exc:
                raise ValueError(f'{path}: non-numeric value near row {first_row} or after '
                                 f'({exc})') from None
            if data.shape[0] == 0:
                if first_row == 2:
                    raise ValueError(f'{path}: no data rows')
                return
            t = data[:, it]
            bad = ~(np.abs(t) <= _profile.MAX_STAMP_S)
            if bad.any():
                i = int(np.flatnonzero(bad)[0])
                raise ValueError(f'{path}: row {first_row + i}: time {t[i]!r} s is not a '
                                 f'plausible stamp (|t| <= {_profile.MAX_STAMP_S:g} s; '
                                 f'{int(bad.sum())} such rows in this part of the file)')
            if slope_col:
                slope = data[:, col[slope_col]]
            elif grade_col:
                slope = np.arctan(data[:, col[grade_col]])
            else:
                slope = np.zeros_like(t)
            yield name, t.copy(), data[:, iv].copy(), np.ascontiguousarray(slope)
            first_row += data.shape[0]
            if data.shape[0] < rows:
                return


def load_cycle(name_or_path):
    """(name, t_s, speed_mps, slope_rad) of a bundled cycle or a CSV file.

    CSV: a header row; time [s] (``cycSecs``/``time_s``), speed [m/s] (``cycMps``/
    ``speed_mps``), optional grade as rise/run (``cycGrade``/``grade``, α = atan(grade)) or
    slope [rad] (``slope_rad``). The whole file in memory: :func:`iter_cycle` streams it.
    """
    parts = list(iter_cycle(name_or_path))
    name = parts[0][0]
    return (name,) + tuple(np.concatenate([p[k] for p in parts]) if len(parts) > 1
                           else parts[0][k] for k in (1, 2, 3))
