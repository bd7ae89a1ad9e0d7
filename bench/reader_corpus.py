"""Run the readers on the third-party test files of the reference libraries, against them.

The source distributions of python-can, cantools, gpxpy and of four packages that ship real
FIT rides are downloaded with ``pip download`` (registry only) into a cache directory
(``$VEHICLE_ENERGY_CACHE/corpus``, default ``~/.cache/vehicle_energy/corpus``); their test
files are extracted there and read:

* **can**: every CAN log of python-can's ``test/data`` through the reader ``vehicle-energy can
  decode`` uses for its suffix, frame by frame against python-can's reader (timestamp to 1 us,
  identifier, 11/29-bit flag, error and remote flags, data and its length, channel); then cut
  and damaged copies of each file: ours must read them or refuse them with one line. Also
  every candump line of cantools' ``tests/test_logreader.py`` (console output of several
  candump versions and options), one per ``.log`` file, against ``cantools.logreader``.
* **dbc**: every DBC of cantools' ``tests/files/dbc``: 64 random frames per message (valid
  multiplexer values in most of them) decoded by :class:`nodes.can.decode.Decoder` from the
  cantools database and from the compiled cache table, against
  ``Message.decode(decode_choices=False)`` to 1e-9 relative; frames cantools cannot decode
  are checked against an independent bit extraction.
* **fit**: every FIT file of the ride packages (activities, settings, workouts, damaged ones)
  through ``nodes.rides.readers.read_ride`` against fitdecode's raw ``record`` messages
  (count, speed, power), plus cut copies.
* **gpx**: gpxpy's test files against gpxpy (imported from its sdist): timed track points,
  latitude, longitude, elevation, time and GPX 1.0 speed; plus cut copies.
* **bags**: rosbags written by the writers of rosbags, mcap, mcap-ros2-support and pybag-sdk
  (no registry package ships a recorded bag), read by ours against a raw rosbags loop, then
  evaluated, with damaged copies: see ``bench/bag_corpus.py`` and docs/bags.md.

Differences of a kind listed in :data:`EXPLAINED` are deliberate and documented (docs/can.md,
"Third-party files"); any other difference, and any exception other than the one-line errors
of the readers, is unexplained and makes the exit status 1.

    python bench/reader_corpus.py [--only can,dbc,fit,gpx,bags] [--cache DIR] [--offline] [--json]
"""
import argparse
from collections import Counter
import io
import json
import math
import os
from pathlib import Path
import subprocess
import sys
import tarfile
import time
import warnings

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

#: sdist -> (version, member globs, sections using them). Licences: python-can LGPL-3.0,
#: cantools MIT, gpxpy Apache-2.0, anyconfig-fit-backend MIT, cycling-dynamics MIT, pyfitness MIT,
#: scikit-cycling BSD-3. Nothing of them is stored in the repository.
PACKAGES = {
    'python-can': ('4.6.1', ('*/test/data/*.asc', '*/test/data/*.asc.gz', '*/test/data/*.blf',
                             '*/test/data/*.trc', '*/test/data/*.log', '*/test/data/*.csv',
                             '*/test/data/*.mf4'), ('can',)),
    'cantools': ('45.0.0', ('*/tests/files/dbc/*.dbc', '*/tests/files/dbc/*.DBC',
                            '*/tests/test_logreader.py'), ('dbc', 'can')),
    'gpxpy': ('1.6.2', ('*/test_files/*.gpx', '*/gpxpy/*.py'), ('gpx',)),
    'anyconfig-fit-backend': ('0.2.0', ('*/tests/res/*.fit', '*/tests/res/*/*.fit',
                                        '*/tests/res/*/*/*.fit'), ('fit',)),
    'cycling-dynamics': ('0.0.11', ('*/tests/test_data/*.fit',), ('fit',)),
    'pyfitness': ('0.2.0', ('*/tests/testdata/*.fit', '*/tests/testdata/*/*.fit',
                            '*/tests/testdata/*/*/*.fit'), ('fit',)),
    'scikit-cycling': ('0.1.3', ('*/skcycling/datasets/*/*.fit',), ('fit',)),
}

#: Deliberate, documented differences (kind -> what it is).
EXPLAINED = {
    'remote_dlc': 'remote frame: python-can keeps the requested DLC, the frame arrays keep '
                  '0 data bytes (remote frames are counted, never decoded)',
    'fd_flags': 'CAN FD flags (FD of 0-8 bytes, BRS, ESI) and the Rx/Tx direction are not '
                'kept (not used by the decoder)',
    'mux_unknown': 'frame with a multiplexer value the DBC does not define: cantools raises '
                   'for the whole frame, we decode the other signals (checked by bit '
                   'extraction) and leave the selected ones NaN',
    'unpack_failed': 'message cantools cannot decode at all (overlapping signals): each '
                     'signal decoded from its own bits (checked by bit extraction)',
    'beyond_length': 'signal lying past the DBC message length: not decoded (NaN), a load '
                     'note names it; cantools cannot decode the message',
    'shadowed_id': 'a second message with the identifier of an earlier one: frames decode '
                   'as the first in DBC order (cantools decode_message takes the last)',
    'dbc_repaired': 'DBC cantools refuses (a message with an impossible identifier): that '
                    'message skipped with a load note, the rest decoded',
    'no_records': 'FIT/GPX file without timed records (settings, workout, empty file): one '
                  'error line',
    'untimed_points': 'GPX track points without a time: not samples of a ride',
    'damaged_read': 'damaged or cut copy: read up to the damage with a warning or counted '
                    'bad lines',
    'damaged_refused': 'damaged or cut copy: refused with one error line (python-can raises '
                       'or reads no frame)',
    'damaged_equal': 'damaged copy python-can reads too: equal frame for frame',
    'error_frame': 'candump error frame (error flag 0x20000000 in the ID, printed with '
                   'ERRORFRAME): an error frame (counted, never decoded), dropped by cantools\' '
                   'log parser; python-can reads those without the bus-error class as data',
    'bad_line': 'a line that is no frame (candump\'s "(t) can0 ERROR"): a counted bad line; '
                'ignored by cantools\' log parser',
    'untimed_candump': 'plain candump output without timestamps: refused with one line '
                       'naming the formats to record (cantools reads it without times)',
    'peak_trace_line': 'a PEAK trace line (cantools\' parser takes those too) in a .log file: '
                       'not candump; PEAK traces are read as .trc files',
}


def default_cache():
    """Cache directory of the corpus ($VEHICLE_ENERGY_CACHE or ~/.cache/vehicle_energy)."""
    base = os.environ.get('VEHICLE_ENERGY_CACHE')
    return Path(base or Path.home() / '.cache' / 'vehicle_energy') / 'corpus'


def _sdist_dirs(cache):
    """Where sdists may already be: this cache, then the ride-validation cache."""
    rides = Path(os.environ.get('VEHICLE_ENERGY_CACHE')
                 or Path.home() / '.cache' / 'vehicle_energy') / 'rides' / 'sdists'
    return [Path(cache) / 'sdists', rides]


def find_sdist(cache, package, version):
    """Path of a cached sdist of ``package==version``, or None."""
    stems = {f'{package}-{version}'.lower(), f'{package.replace("-", "_")}-{version}'.lower()}
    for folder in _sdist_dirs(cache):
        for path in sorted(folder.glob('*.tar.gz')) if folder.is_dir() else ():
            if path.name[:-len('.tar.gz')].lower() in stems:
                return path
    return None


def fetch(cache, package, version):
    """Download ``package==version`` as an sdist with pip (registry only); returns its path."""
    target = Path(cache) / 'sdists'
    target.mkdir(parents=True, exist_ok=True)
    cmd = [sys.executable, '-m', 'pip', 'download', f'{package}=={version}', '--no-deps',
           '--no-binary', ':all:', '-d', str(target), '-q']
    done = subprocess.run(cmd, capture_output=True, text=True)
    found = find_sdist(cache, package, version)
    if found is None and package == 'scikit-cycling':
        # its build metadata cannot be prepared on Python 3.11: the ride validation fetches
        # it from the simple index with a checked sha256
        from nodes.rides.validation import fetch_sdist
        found = fetch_sdist(package, version, target)
    if found is None:
        raise RuntimeError(f'pip download {package}=={version} failed: '
                           f'{(done.stderr or done.stdout).strip()[-300:]}')
    return found


def extract(cache, sdist, patterns):
    """Extract the members matching ``patterns`` (fnmatch) into ``cache/files``."""
    import fnmatch
    out = Path(cache) / 'files'
    paths = []
    with tarfile.open(sdist) as tar:
        for member in tar.getmembers():
            name = member.name
            if not member.isfile() or '..' in Path(name).parts or name.startswith('/'):
                continue
            if any(fnmatch.fnmatch(name, p) for p in patterns):
                dest = out / name
                if not dest.is_file() or dest.stat().st_size != member.size:
                    dest.parent.mkdir(parents=True, exist_ok=True)
                    dest.write_bytes(tar.extractfile(member).read())
                paths.append(dest)
    return sorted(paths)


def cached_sdist(cache, package, version, download=True):
    """The sdist of ``package==version`` in ``cache``, fetched with pip when missing.

    Without ``download`` a missing one is a FileNotFoundError naming it (``--offline``).
    """
    sdist = find_sdist(cache, package, version)
    if sdist is None:
        if not download:
            raise FileNotFoundError(f'{package}=={version} not in {cache} (run without '
                                    '--offline to download it)')
        sdist = fetch(cache, package, version)
    return sdist


def corpus(cache, sections, download=True):
    """Map each section to its files (downloading and extracting what is missing)."""
    files = {s: [] for s in sections}
    for package, (version, patterns, used_by) in PACKAGES.items():
        wanted = [u for u in used_by if u in sections]
        if not wanted:
            continue
        found = extract(cache, cached_sdist(cache, package, version, download), patterns)
        for section in wanted:
            files[section].extend(found)
    return files


class Tally:
    """Counts of one section: files, items compared, equal, differences by kind, errors."""

    def __init__(self, name):
        """Start empty."""
        self.name, self.files, self.items, self.equal = name, 0, 0, 0
        self.kinds, self.errors, self.examples = Counter(), Counter(), []

    def diff(self, kind, where, count=1):
        """Count ``count`` differences of ``kind``; keep a few examples of each."""
        self.kinds[kind] += count
        if sum(1 for k, _ in self.examples if k == kind) < 3:
            self.examples.append((kind, where))

    def error(self, kind, where):
        """Count an unexplained failure (a traceback, a crash)."""
        self.errors[kind] += 1
        self.examples.append((kind, where))

    def unexplained(self):
        """Differences of kinds not in :data:`EXPLAINED`, plus errors."""
        return sum(n for k, n in self.kinds.items() if k not in EXPLAINED) + sum(
            self.errors.values())

    def as_dict(self):
        """Plain-JSON form."""
        return {'files': self.files, 'compared': self.items, 'equal': self.equal,
                'differences': dict(self.kinds), 'errors': dict(self.errors),
                'unexplained': self.unexplained(),
                'examples': [f'{k}: {w}' for k, w in self.examples[:30]]}


def _one_line_error(exc, path=None):
    """Whether a reader's exception is one of its clear one-line errors (naming ``path``)."""
    from nodes.can.logreport import LogDamaged
    text = str(exc)
    return isinstance(exc, (LogDamaged, ValueError, FileNotFoundError)) and \
        '\n' not in text and text.strip() != '' and (path is None or Path(path).name in text)


# ----------------------------------------------------------------- CAN logs

def _python_can(path):
    from nodes.can import logs
    with logs.open_reader(path) as reader:
        return list(reader)


def compare_frames(tally, where, ref, frames, channel):
    """Compare python-can messages with our frame arrays, field by field."""
    if len(ref) != len(frames):
        tally.diff('frame_count', f'{where}: python-can {len(ref)}, ours {len(frames)}')
    for k, msg in enumerate(ref[:len(frames)]):
        tally.items += 1
        data = bytes(msg.data or b'')
        n = int(frames.dlc[k])
        kinds = []
        if abs(msg.timestamp - float(frames.timestamp[k])) > 1e-6:
            kinds.append('timestamp')
        if msg.arbitration_id != int(frames.arbitration_id[k]):
            kinds.append('arbitration_id')
        if msg.is_extended_id != bool(frames.is_extended[k]):
            kinds.append('extended')
        if msg.is_error_frame != bool(frames.is_error[k]):
            kinds.append('error_flag')
        if msg.is_remote_frame != bool(frames.is_remote[k]):
            kinds.append('remote_flag')
        if n != len(data) or bytes(frames.data[k, :n]) != data:
            kinds.append('data')
        if str(msg.channel) != str(channel[k]):
            kinds.append('channel')
        for kind in kinds:
            tally.diff(kind, f'{where} frame {k}')
        if not kinds:
            tally.equal += 1
        if msg.is_remote_frame and msg.dlc != n:
            tally.diff('remote_dlc', f'{where} frame {k}: DLC {msg.dlc}, ours {n}')
        if (msg.is_fd and len(data) <= 8) or msg.bitrate_switch or msg.error_state_indicator \
                or not msg.is_rx:
            tally.kinds['fd_flags'] += 1


def _damaged_copies(path, raw):
    """(label, suffix, bytes) of cut and overwritten copies of one log or ride file."""
    suffix = ''.join(Path(path).suffixes[-2:]) if path.name.endswith('.gz') \
        else Path(path).suffix
    n = len(raw)
    out = [('empty', suffix, b'')]
    for frac in (0.33, 0.5, 0.9):
        out.append((f'cut at {frac:.0%}', suffix, raw[:max(1, int(n * frac))]))
    out.append(('last byte cut', suffix, raw[:-1]))
    mid = n // 2
    out.append(('bytes overwritten', suffix, raw[:mid] + b'\xff#,x\x00' + raw[mid + 5:]))
    out.append(('text garbled', suffix, raw[:mid] + b'?#,x ' + raw[mid + 5:]))
    out.append(('text garbled early', suffix, raw[:mid // 2] + b'Zz9 .' + raw[mid // 2 + 5:]))
    if n > 64:
        out.append(('header overwritten', suffix, raw[:4] + b'\x00' * 8 + raw[12:]))
    return out


def _read_ours_can(path):
    from nodes.can import logs
    from nodes.can.logreport import LogReport
    report = LogReport()
    frames, channel = logs.read_log_channels(path, report)
    return frames, channel, report


def candump_lines(source):
    """Return the candump/PEAK lines cantools' ``test_logreader.py`` parses (in order)."""
    import ast
    lines = []
    for node in ast.walk(ast.parse(Path(source).read_text(encoding='utf-8'))):
        if not isinstance(node, ast.Call) or not node.args:
            continue
        arg = node.args[0]
        if not (isinstance(arg, ast.Constant) and isinstance(arg.value, str)):
            continue
        name = getattr(node.func, 'attr', getattr(node.func, 'id', ''))
        if name == 'parse':
            lines.append(arg.value)
        elif name == 'StringIO':
            lines.extend(arg.value.splitlines())
    return [line for line in dict.fromkeys(lines) if line.strip()]


def _cantools_seconds(stamp):
    """Return a cantools logreader timestamp (datetime, timedelta) in seconds."""
    import datetime as dt
    if isinstance(stamp, dt.timedelta):
        return stamp.total_seconds()
    return stamp.timestamp()                   # naive: local time, as candump -tA prints


def run_candump_lines(tally, source, scratch):
    """Each line of cantools' logreader tests as a one-line ``.log``, against its parser."""
    import cantools
    path = Path(scratch) / 'line.log'
    tally.files += 1
    for line in candump_lines(source):
        ref = cantools.logreader.Parser().parse(line)
        path.write_text(line + '\n')
        try:
            frames, channel, report = _read_ours_can(path)
        except Exception as exc:  # noqa: BLE001
            untimed = ref is not None and ref.timestamp_format.name == 'MISSING'
            peak = ref is not None and str(ref.channel).startswith('pcan')
            if _one_line_error(exc, path) and 'without timestamps' in str(exc) and (
                    untimed or peak or ref is None):
                tally.diff('untimed_candump' if not peak else 'peak_trace_line',
                           f'{line.strip()[:60]}: {exc}')
            else:
                tally.error(f'candump line: ours {type(exc).__name__}',
                            f'{line.strip()[:60]}: {exc}')
            continue
        tally.items += 1
        if ref is None:
            if len(frames) == 1 and frames.is_error[0]:
                tally.diff('error_frame', line.strip()[:60])
            elif len(frames) == 0 and report.bad_lines == 1:
                tally.diff('bad_line', f'{line.strip()[:60]}: {report.bad[0]["error"]}')
            else:
                tally.diff('line_ignored_by_cantools', f'{line.strip()[:60]}: ours '
                           f'{len(frames)} frame(s)')
            continue
        if len(frames) != 1:
            tally.diff('frame_count', f'{line.strip()[:60]}: ours {len(frames)}')
            continue
        n = int(frames.dlc[0])
        same = (int(frames.arbitration_id[0]) == ref.frame_id
                and bytes(frames.data[0, :n]) == bytes(ref.data)
                and str(channel[0]) == str(ref.channel)
                and abs(float(frames.timestamp[0]) - _cantools_seconds(ref.timestamp)) <= 1e-6)
        if same:
            tally.equal += 1
        else:
            tally.diff('candump_line', f'{line.strip()[:60]}: ours id {frames.arbitration_id[0]}'
                       f' data {bytes(frames.data[0, :n]).hex()} channel {channel[0]} t '
                       f'{frames.timestamp[0]}')


def _damaged_can(tally, where, copy):
    """One damaged copy: ours reads it (equal to python-can where that reads it) or refuses."""
    import logging
    logging.disable(logging.WARNING)        # python-can's TRC reader logs every bad line
    try:
        ref = _python_can(copy)
    except Exception:  # noqa: BLE001 - python-can rejects the copy
        ref = None
    finally:
        logging.disable(logging.NOTSET)
    try:
        frames, channel, report = _read_ours_can(copy)
    except Exception as exc:  # noqa: BLE001
        if not _one_line_error(exc, copy):
            tally.error(f'damaged: ours {type(exc).__name__}', f'{where}: {exc!r}')
        elif ref:
            tally.diff('damaged_refused_python_can_reads', f'{where}: {exc}')
        else:
            tally.diff('damaged_refused', f'{where}: {exc}')
        return
    if ref is None:
        tally.diff('damaged_read', f'{where}: python-can raises; ours {len(frames)} frames, '
                   f'{report.bad_lines} bad lines, truncated {report.truncated}')
        return
    check = Tally('damaged')
    compare_frames(check, where, ref, frames, channel)
    bad = {k: n for k, n in check.kinds.items() if k not in EXPLAINED}
    if bad:
        tally.diff('damaged_differs', f'{where}: {bad} {check.examples[:2]}')
    else:
        tally.diff('damaged_equal', f'{where}: {len(frames)} frames')


def run_can(files, scratch):
    """Section ``can``: python-can's logs and damaged copies of them, candump lines."""
    tally = Tally('can')
    from nodes.can import logs
    for path in files:
        if path.name == 'test_logreader.py':
            run_candump_lines(tally, path, scratch)
            continue
        try:
            logs.log_format(path)
        except ValueError:
            continue
        tally.files += 1
        where = path.name
        try:
            ref = _python_can(path)
        except Exception as exc:  # noqa: BLE001 - python-can rejects the file
            ref = None
            ref_error = f'{type(exc).__name__}: {exc}'
        try:
            frames, channel, report = _read_ours_can(path)
        except Exception as exc:  # noqa: BLE001
            if ref is None and _one_line_error(exc, path):
                tally.diff('damaged_refused', f'{where}: {exc}')
            else:
                tally.error(f'ours {type(exc).__name__}', f'{where}: {exc}')
            continue
        if ref is None:
            tally.diff('damaged_read', f'{where}: python-can {ref_error}; ours '
                       f'{len(frames)} frames, {report.bad_lines} bad lines')
            continue
        compare_frames(tally, where, ref, frames, channel)
        raw = path.read_bytes()
        for label, suffix, data in _damaged_copies(path, raw):
            copy = Path(scratch) / f'damaged{suffix}'
            copy.write_bytes(data)
            _damaged_can(tally, f'{where} ({label})', copy)
    return tally


# ----------------------------------------------------------------- DBC

def raw_bits(payload, signal):
    """Raw unsigned value of a signal from a payload, by Python integers (independent)."""
    nbits = 8 * len(payload)
    mask = (1 << signal.length) - 1
    if signal.byte_order == 'little_endian':
        if signal.start + signal.length > nbits:
            return None
        return (int.from_bytes(payload, 'little') >> signal.start) & mask
    msb = 8 * (signal.start // 8) + (7 - signal.start % 8)
    lsb = msb + signal.length - 1
    if lsb >= nbits:
        return None
    return (int.from_bytes(payload, 'big') >> (nbits - 1 - lsb)) & mask


def physical(raw, signal):
    """Physical value of a raw value (two's complement, IEEE float, scale and offset)."""
    import struct
    if signal.is_float:
        fmt = {16: '<e', 32: '<f', 64: '<d'}[signal.length]
        size = signal.length // 8
        raw = struct.unpack(fmt, raw.to_bytes(size, 'little'))[0]
    elif signal.is_signed and raw >> (signal.length - 1):
        raw -= 1 << signal.length
    return raw * signal.scale + signal.offset


def put_bits(row, signal, raw):
    """Write a raw value into a payload row (uint8 array) in place."""
    nbits = 8 * len(row)
    for k in range(signal.length):
        bit = (raw >> k) & 1
        if signal.byte_order == 'little_endian':
            pos = signal.start + k
            byte, shift = pos // 8, pos % 8
        else:
            msb = 8 * (signal.start // 8) + (7 - signal.start % 8)
            pos = msb + signal.length - 1 - k
            byte, shift = pos // 8, 7 - pos % 8
        if pos >= nbits or byte >= len(row):
            return
        row[byte] = (int(row[byte]) & ~(1 << shift)) | (bit << shift)


def _selected(signal, values, by_name):
    """Whether a signal is selected by its multiplexer chain in a frame (independent)."""
    while signal.multiplexer_signal is not None:
        mux = by_name[signal.multiplexer_signal]
        if values.get(mux.name) not in set(signal.multiplexer_ids or ()):
            return False
        signal = mux
    return True


def random_frames(message, rng, n=64):
    """``n`` random payloads of a message; most with valid multiplexer values."""
    length = int(message.length)
    data = rng.integers(0, 256, size=(n, max(8, length)), dtype=np.uint8)
    data[:, length:] = 0
    muxes = [s for s in message.signals if s.is_multiplexer]
    for row in data[:int(n * 0.8)]:
        for mux in muxes:                      # DBC order: outer multiplexers first
            ids = sorted({i for s in message.signals if s.multiplexer_signal == mux.name
                          for i in (s.multiplexer_ids or ())})
            if ids:
                put_bits(row, mux, int(rng.choice(ids)))
    return data


def _close(expected, got):
    if math.isnan(expected) or math.isnan(got):
        return math.isnan(expected) and math.isnan(got)
    return expected == got or abs(got - expected) <= 1e-9 * abs(expected)


def _decode_all(database, messages, frames_by_message):
    """Decode every message's frames with :class:`Decoder` (J1939 masking off)."""
    from nodes.can import frames as frames_mod
    from nodes.can.decode import Decoder
    decoder = Decoder(database, j1939_mask=False)
    parts, t0 = [], 0
    starts = {}
    for message in messages:
        data = frames_by_message[message.name]
        n = len(data)
        starts[message.name] = t0
        parts.append(frames_mod.FrameArrays(
            timestamp=np.arange(t0, t0 + n, dtype=np.float64),
            arbitration_id=np.full(n, message.frame_id, np.uint32),
            is_extended=np.full(n, bool(message.is_extended_frame)),
            dlc=np.full(n, int(message.length), np.uint8), data=data,
            is_error=np.zeros(n, bool), is_remote=np.zeros(n, bool)))
        t0 += n
    out = decoder.decode(frames_mod.concatenate(parts)) if parts else {}
    return out, starts


def _check_message(tally, where, message, data, decoded, start, independent):
    """Compare one message's decoded frames with cantools (or bit extraction) per frame."""
    by_name = {s.name: s for s in message.signals}
    length = int(message.length)
    rows = {}
    if decoded is not None:
        rows = {int(t) - start: i for i, t in enumerate(decoded.timestamp.tolist())}
    for k in range(len(data)):
        payload = bytes(data[k, :length])
        kind = None
        try:
            expected = message.decode(payload, decode_choices=False, scaling=True)
        except Exception as exc:  # noqa: BLE001 - cantools DecodeError
            text = str(exc)
            kind = 'mux_unknown' if 'multiplexer' in text else 'unpack_failed'
            expected = None
        if independent is not None:           # signals past the message length
            kind = 'beyond_length'
        i = rows.get(k)
        if i is None:
            tally.diff('frame_not_decoded', f'{where} frame {k}')
            continue
        if expected is None:
            raws = {s.name: raw_bits(payload, s) for s in message.signals}
            values = {s.name: raws[s.name] for s in message.signals if s.is_multiplexer}
            expected = {}
            for s in message.signals:
                ok = raws[s.name] is not None and _selected(s, values, by_name) and \
                    s.name not in (independent or ())
                expected[s.name] = physical(raws[s.name], s) if ok else math.nan
            tally.diff(kind, f'{where} frame {k}')
        bad = [s for s, v in expected.items() if not _close(float(v), float(
            decoded.values[s][i]))]
        extra = [s for s, v in decoded.values.items()
                 if s not in expected and not math.isnan(v[i])]
        tally.items += 1
        if bad or extra:
            tally.diff('value', f'{where} frame {k}: {(bad + extra)[:3]}')
        else:
            tally.equal += 1


def run_dbc(files, seed=1):
    """Section ``dbc``: cantools' test DBCs, random frames of every message."""
    import cantools
    from nodes.can import dbc as dbc_mod
    from nodes.can.dbc_cache import compile_database
    from nodes.can.vectorized import signals_past_length
    tally = Tally('dbc')
    rng = np.random.default_rng(seed)
    for path in [p for p in files if p.suffix.lower() == '.dbc']:
        tally.files += 1
        where = path.name
        try:
            cantools.database.load_file(str(path), database_format='dbc', strict=False)
            refused = None
        except Exception as exc:  # noqa: BLE001
            refused = f'{type(exc).__name__}: {" ".join(str(exc).split())}'
        notes = []
        try:
            database = dbc_mod.load_dbc(path, warn=notes.append)
        except Exception as exc:  # noqa: BLE001
            if isinstance(exc, dbc_mod.DbcError) and refused is not None:
                tally.diff('dbc_refused', f'{where}: {exc}')
            else:
                tally.error(f'load {type(exc).__name__}', f'{where}: {exc}')
            continue
        if refused is not None:
            tally.diff('dbc_repaired', f'{where}: {len(notes)} note(s), '
                       f'{len(database.messages)} message(s) left')
        beyond = {}
        for m in database.messages:
            names = signals_past_length(m)
            if names:
                beyond[m.name] = set(names)
                if not any(f'message {m.name}: signal(s) {", ".join(names)} ' in note
                           for note in dbc_mod.load_notes(database)):
                    tally.diff('note_missing', f'{where}: {m.name} {names}')
        data = {m.name: random_frames(m, rng) for m in database.messages}
        first = {}
        for m in database.messages:
            first.setdefault((m.frame_id, bool(m.is_extended_frame)), m.name)
        compiled = compile_database(database)
        for label, db in (('cantools', database), ('compiled', compiled)):
            if db is None:
                continue
            decoded, starts = _decode_all(db, database.messages, data)
            for m in database.messages:
                owner = first[(m.frame_id, bool(m.is_extended_frame))]
                if owner != m.name:
                    tally.diff('shadowed_id', f'{where}: {m.name} decodes as {owner}')
                    continue
                _check_message(tally, f'{where} {m.name} ({label})', m, data[m.name],
                               decoded.get(m.name), starts[m.name], beyond.get(m.name))
    return tally


# ----------------------------------------------------------------- FIT and GPX

def _fitdecode_records(path):
    """Read fitdecode's ``record`` messages: (count, speeds and powers of timed ones, error)."""
    import fitdecode
    speeds, powers, total = [], [], 0
    error = None

    def get(frame, *names):
        for name in names:
            if frame.has_field(name):
                v = frame.get_value(name, fallback=None)
                v = v[0] if isinstance(v, (tuple, list)) and v else v
                if v is not None and not isinstance(v, (tuple, list)):
                    return float(v)
        return math.nan
    with warnings.catch_warnings():
        warnings.simplefilter('ignore')
        try:
            with fitdecode.FitReader(str(path), check_crc=fitdecode.CrcCheck.WARN) as fit:
                for frame in fit:
                    if frame.frame_type == fitdecode.FIT_FRAME_DATA and frame.name == 'record':
                        total += 1
                        if frame.has_field('timestamp') and \
                                frame.get_value('timestamp', fallback=None) is not None:
                            speeds.append(get(frame, 'enhanced_speed', 'speed'))
                            powers.append(get(frame, 'power'))
        except fitdecode.FitError as exc:
            error = f'{type(exc).__name__}: {exc}'
    return total, np.array(speeds), np.array(powers), error


def _read_ride(path):
    from nodes.rides.readers import read_ride
    return read_ride(path)


def _damaged_rides(tally, path, scratch, limit_bytes=300_000):
    raw = path.read_bytes()
    if len(raw) > limit_bytes:
        return
    for label, suffix, data in _damaged_copies(path, raw):
        copy = Path(scratch) / f'damaged{suffix}'
        copy.write_bytes(data)
        try:
            ride = _read_ride(copy)
        except Exception as exc:  # noqa: BLE001
            if _one_line_error(exc, copy):
                tally.diff('damaged_refused', f'{path.name} ({label}): {exc}')
            else:
                tally.error(f'damaged: ours {type(exc).__name__}', f'{path.name} ({label}): '
                            f'{exc!r}')
            continue
        tally.diff('damaged_read', f'{path.name} ({label}): {len(ride)} samples, '
                   f'warnings {ride.warnings[:1]}')


def run_fit(files, scratch):
    """Section ``fit``: FIT files of the ride packages against fitdecode."""
    tally = Tally('fit')
    for path in files:
        tally.files += 1
        where = path.name
        total, speed, power, error = _fitdecode_records(path)
        try:
            ride = _read_ride(path)
        except Exception as exc:  # noqa: BLE001
            if _one_line_error(exc, path) and len(speed) == 0:
                tally.diff('no_records', f'{where}: {exc}')
            else:
                tally.error(f'ours {type(exc).__name__}', f'{where}: {exc}')
            _damaged_rides(tally, path, scratch)
            continue
        tally.items += len(speed)
        if len(ride) != len(speed):
            tally.diff('record_count', f'{where}: fitdecode {len(speed)}, ours {len(ride)}')
        elif not np.array_equal(speed, ride.speed_mps, equal_nan=True):
            tally.diff('speed', where)
        elif not np.array_equal(power, ride.power_w, equal_nan=True):
            tally.diff('power', where)
        else:
            tally.equal += len(speed)
        if error is not None and not ride.warnings:
            tally.diff('damage_not_reported', f'{where}: {error}')
        if total != len(speed):
            tally.diff('untimed_points', f'{where}: {total - len(speed)} records without time',
                       total - len(speed))
        _damaged_rides(tally, path, scratch)
    return tally


def run_gpx(files, scratch):
    """Section ``gpx``: gpxpy's test files against gpxpy."""
    tally = Tally('gpx')
    sources = [p for p in files if p.suffix == '.py']
    if sources:
        sys.path.insert(0, str(sources[0].parent.parent))
    import gpxpy
    for path in [p for p in files if p.suffix == '.gpx']:
        tally.files += 1
        where = path.name
        try:
            with open(path, encoding='utf-8') as fh:
                gpx = gpxpy.parse(fh)
            points = [p for t in gpx.tracks for s in t.segments for p in s.points]
        except Exception as exc:  # noqa: BLE001
            points = None
            tally.diff('gpxpy_refused', f'{where}: {exc}')
        timed = [p for p in points or () if p.time is not None]
        try:
            ride = _read_ride(path)
        except Exception as exc:  # noqa: BLE001
            if _one_line_error(exc, path) and not timed:
                tally.diff('no_records', f'{where}: {exc}')
            else:
                tally.error(f'ours {type(exc).__name__}', f'{where}: {exc}')
            _damaged_rides(tally, path, scratch)
            continue
        if points is not None and len(points) > len(timed):
            tally.diff('untimed_points', f'{where}: {len(points) - len(timed)}',
                       len(points) - len(timed))
        tally.items += len(timed)
        lat = np.array([p.latitude for p in timed])
        lon = np.array([p.longitude for p in timed])
        ele = np.array([math.nan if p.elevation is None else p.elevation for p in timed])
        t = np.array([p.time.timestamp() for p in timed])
        speed = np.array([math.nan if p.speed is None else p.speed for p in timed])
        if len(ride) != len(timed):
            tally.diff('point_count', f'{where}: gpxpy {len(timed)}, ours {len(ride)}')
        elif not (np.array_equal(lat, ride.lat_deg) and np.array_equal(lon, ride.lon_deg)
                  and np.array_equal(ele, ride.elevation_m, equal_nan=True)
                  and np.array_equal(speed, ride.speed_mps, equal_nan=True)
                  and np.allclose(t - t[0], ride.t_s, rtol=0, atol=1e-6)):
            tally.diff('point_values', where)
        else:
            tally.equal += len(timed)
        _damaged_rides(tally, path, scratch)
    return tally


# ----------------------------------------------------------------- main

# ----------------------------------------------------------------- bags

def run_bags(files, scratch, cache=None, download=True):
    """Section ``bags``: bags of third-party writers and damaged copies (bag_corpus.py)."""
    from bench import bag_corpus
    EXPLAINED.update(bag_corpus.EXPLAINED)
    return bag_corpus.run_bags(files, scratch, cache, download)


SECTIONS = {'can': run_can, 'dbc': run_dbc, 'fit': run_fit, 'gpx': run_gpx, 'bags': run_bags}


def run(sections, cache=None, download=True):
    """Run the sections; returns the list of :class:`Tally`."""
    import tempfile
    cache = Path(cache or default_cache())
    files = corpus(cache, sections, download)
    tallies = []
    with tempfile.TemporaryDirectory() as scratch:
        for name in sections:
            t0 = time.perf_counter()
            fn = SECTIONS[name]
            if name == 'dbc':
                tally = fn(files[name])
            elif name == 'bags':
                tally = fn(files[name], scratch, cache, download)
            else:
                tally = fn(files[name], scratch)
            tally.seconds = time.perf_counter() - t0
            tallies.append(tally)
    return tallies


def table(tallies):
    """Return the result table as Markdown."""
    out = io.StringIO()
    out.write('| files | kind | compared | equal | differences (explained) | unexplained |\n')
    out.write('|---|---:|---:|---:|---|---:|\n')
    for t in tallies:
        kinds = ', '.join(f'{k} {n}' for k, n in sorted(t.kinds.items()))
        errors = ', '.join(f'{k} {n}' for k, n in sorted(t.errors.items()))
        out.write(f'| {t.name} | {t.files} | {t.items} | {t.equal} | {kinds or "-"}'
                  f'{"; errors: " + errors if errors else ""} | {t.unexplained()} |\n')
    return out.getvalue()


def main(argv=None):
    """Command line: run, print the table (or JSON), exit 1 on an unexplained difference."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--only', default='can,dbc,fit,gpx,bags',
                    help='comma-separated sections (can, dbc, fit, gpx, bags)')
    ap.add_argument('--cache', default=None, help='cache directory (default: %(default)s)')
    ap.add_argument('--offline', action='store_true', help='do not download: use the cache')
    ap.add_argument('--json', action='store_true', help='print JSON instead of the table')
    args = ap.parse_args(argv)
    sections = [s.strip() for s in args.only.split(',') if s.strip()]
    unknown = [s for s in sections if s not in SECTIONS]
    if unknown:
        ap.error(f'unknown section(s) {unknown} (known: {", ".join(SECTIONS)})')
    try:
        tallies = run(sections, args.cache, not args.offline)
    except (FileNotFoundError, RuntimeError) as exc:
        print(f'reader_corpus: error: {exc}', file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps({t.name: t.as_dict() for t in tallies}, indent=1))
    else:
        print(table(tallies), end='')
        for t in tallies:
            bad = [f'{k}: {w}' for k, w in t.examples if k not in EXPLAINED]
            for line in bad[:20]:
                print(f'unexplained ({t.name}) {line}')
    return 1 if any(t.unexplained() for t in tallies) else 0


if __name__ == '__main__':
    sys.exit(main())
