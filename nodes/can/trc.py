"""PEAK TRC logs (``.trc``) with numpy, equal to python-can's ``TRCReader``.

The header (``;$FILEVERSION``, ``;$STARTTIME``, ``;$COLUMNS``) is read by python-can's reader.
Data lines of version 2.x files whose ``D`` column is the last one and whose length column is
``L`` are parsed with numpy in fixed-column layouts; every other line (version 1.x files, CAN
FD ``l`` lengths, status and error records) goes through python-can's own column parser for
its version, line by line. A line it cannot parse is a bad line (python-can itself would stop
at a ``ValueError`` and silently drop an ``IndexError``).
"""
from datetime import datetime, timedelta, timezone
import io

import numpy as np

from nodes.can import fixedcols
from nodes.can import textscan as ts
from nodes.can.logreport import LogDamaged
from nodes.can.textlog import (
    add_leftover_rows, concat_rows, fast_rows, int_channels, merge, parsed_blocks, slow_lines)

_TYPES = {b'DT', b'FD', b'FB', b'FE', b'BI', b'RR'}
_TYPE_CODES = np.array([np.frombuffer(t, '<u2')[0] for t in sorted(_TYPES)])
_RR = np.frombuffer(b'RR', '<u2')[0]
_DT = np.frombuffer(b'DT', '<u2')[0]
_HEADER_LINES = 400
#: Day zero of ``;$STARTTIME`` (days since 1899-12-30 UTC, as python-can reads it).
_EPOCH_1899 = datetime(1899, 12, 30, tzinfo=timezone.utc)
_VERSIONS = {'1.1': 'V1_1', '1.3': 'V1_3', '2.0': 'V2_0', '2.1': 'V2_1'}
#: Every record type of TRC 2.x (data, FD, remote, status, error, event, error counter...).
_ALL_TYPES = {'DT', 'FD', 'FB', 'FE', 'BI', 'RR', 'ST', 'EC', 'ER', 'EV', 'SP', 'SB', 'SR'}


class _State:
    """python-can's TRCReader after its header: version, start time, columns.

    The header is read as ``TRCReader._extract_header`` reads it; python-can itself is
    imported only when a line needs its per-line column parser.
    """

    def __init__(self, data, report):
        head = data[:1 << 17].decode('utf-8', 'replace').splitlines(True)[:_HEADER_LINES]
        self._head = head
        self.version, self.start_time, self.columns, self.num_columns = 'UNKNOWN', 0.0, {}, -1
        consumed = 0
        for consumed, raw in enumerate(head, 1):
            line = raw.strip()
            value = line.split('=')[1] if '=' in line else None
            if line.startswith(';$FILEVERSION'):
                if value is not None:
                    self.version = _VERSIONS.get(value, 'UNKNOWN')
            elif line.startswith(';$STARTTIME'):
                if value is not None:
                    try:
                        self.start_time = (_EPOCH_1899 + timedelta(days=float(value))).timestamp()
                    except (ValueError, OverflowError) as exc:
                        raise LogDamaged(f'{report.path}: TRC header: {exc}') from None
            elif line.startswith(';$COLUMNS'):
                if value is not None:
                    names = value.split(',')
                    self.columns = {name: names.index(name) for name in names}
                    self.num_columns = len(names) - 1
            elif line.startswith(';'):
                continue
            else:
                break
        if self.version in ('V2_0', 'V2_1') and not self.columns:
            raise LogDamaged(f'{report.path}: TRC header: File has no column information')
        if self.version == 'V1_2':
            raise LogDamaged(f'{report.path}: TRC header: File version not fully implemented '
                             'for reading')
        # the header loop also consumed the first data line: parse it like python-can does
        self.header_used = max(consumed - 1, 0)
        self._reader = None

    @property
    def reader(self):
        """python-can's ``TRCReader`` after the same header (created on first use)."""
        if self._reader is None:
            import can
            self._reader = can.TRCReader(io.StringIO(''.join(self._head)))
            self._reader._extract_header()
        return self._reader

    def parse(self, text, index=None):
        """python-can's per-line parsing (comments and blank lines are ignored).

        A version 2.x line whose record type is none of the TRC types is a bad line
        (python-can ignores it as an unsupported type).
        """
        line = text.strip()
        if not line or line.startswith(';'):
            return None
        cols = tuple(line.split(maxsplit=self.reader._num_columns))
        if 'T' in self.columns and len(cols) > self.columns['T'] \
                and cols[self.columns['T']] not in _ALL_TYPES:
            raise ValueError(f'unknown TRC record type {cols[self.columns["T"]]!r}')
        return self.reader._parse_cols(cols)


def _classic_columns(state):
    """Whether the columns allow the numpy paths (``L`` lengths, ``D`` last)."""
    c = state.columns
    return {'O', 'T', 'I', 'L', 'D', 'd'} <= set(c) and 'l' not in c \
        and c['D'] == state.num_columns


def _group(g, state):
    """One layout of version 2.x data lines -> (FastRows, ok) or None."""
    c = state.columns
    if not _classic_columns(state):
        return None
    fields = g.fields()
    d_at = c['D']
    if len(fields) < d_at:
        return None
    ntok = len(fields) - d_at
    if any(b - a != 2 for a, b in fields[d_at:]):
        return None
    (ao, bo), (at, bt), (ai, bi), (al, bl) = (fields[c[k]] for k in 'OTIL')
    if bt - at != 2 or not 1 <= bi - ai <= 8 or bl - al > 2:
        return None
    m = g.mat
    stamp, ok = g.digits(ao, bo)
    kind = np.ascontiguousarray(m[:, at:bt]).view('<u2').ravel()      # two letters as one int
    known = kind == _DT
    if not known.all():
        known |= np.isin(kind, _TYPE_CODES)
    ok &= known
    remote = kind == _RR
    ident, good = g.hex(ai, bi)
    ok &= good
    dlc, good = g.digits(al, bl)
    ok &= good
    if 'B' in c:
        ab, bb = fields[c['B']]
        bus, good = g.digits(ab, bb)
        ok &= good & (bb - ab <= 6)
    else:
        bus = np.ones(len(m))
    data, good = g.hex_tokens(fields[d_at:])
    has = (dlc > 0) & ~remote
    ok &= good | ~has
    nbytes = np.where(has, ntok, 0)
    width = max(8, ntok)
    out = np.zeros((len(m), width), dtype=np.uint8)
    if ntok == 8 == width:                      # one 64-bit word per row
        words = np.ascontiguousarray(data).view(np.uint64)[:, 0]
        out.view(np.uint64)[:, 0] = np.where(has, words, 0)
    else:
        out[:, :ntok] = np.where(has[:, None], data, 0)
    start = state.start_time
    if ok.all():                                # the usual case: no row gathers
        return fast_rows(g.rows, stamp / 1000 + start, ident, np.full(len(m), bi - ai > 4),
                         np.minimum(nbytes, dlc), out, is_remote=remote,
                         channel=int_channels(bus)), ok
    idx = np.flatnonzero(ok)
    chan = int_channels(bus[idx])
    rows = fast_rows(g.rows[idx], stamp[idx] / 1000 + start, ident[idx],
                     np.full(len(idx), bi - ai > 4), np.minimum(nbytes, dlc)[idx],
                     out[idx], is_remote=remote[idx], channel=chan)
    return rows, ok


def _tokens(lines, state):
    """Whitespace-token numpy parse of classic version 2.x data lines -> (FastRows, ok)."""
    c = state.columns
    d_at = c['D']
    k_max = d_at + 8
    buf = lines.buf
    start, length, count = ts.tokens(buf, k_max, lines.start, lines.end)
    col, n = (lambda k: start[:, k]), (lambda k: length[:, k])
    ok = (count >= d_at) & (count <= k_max)
    stamp, good = ts.parse_decimal(buf, col(c['O']), n(c['O']))
    ok &= good
    kind = ts.gather(buf, col(c['T']), 2)
    known = np.zeros(len(count), dtype=bool)
    for t in _TYPES:
        known |= (kind[:, 0] == t[0]) & (kind[:, 1] == t[1])
    ok &= known & (n(c['T']) == 2)
    remote = (kind[:, 0] == ord('R')) & (kind[:, 1] == ord('R'))
    ident, good = ts.parse_hex(buf, col(c['I']), n(c['I']), 8)
    ok &= good
    dlc, good = ts.parse_uint(buf, col(c['L']), n(c['L']), 2)
    ok &= good
    if 'B' in c:
        bus, good = ts.parse_uint(buf, col(c['B']), n(c['B']), 6)
        ok &= good
    else:
        bus = np.ones(len(count), dtype=np.int64)
    ntok = np.clip(count - d_at, 0, 8)
    has = (dlc > 0) & ~remote
    data = np.zeros((len(count), 8), dtype=np.uint8)
    for k in range(8):
        use = has & (k < ntok)
        value, good = ts.parse_hex(buf, col(d_at + k), n(d_at + k), 2)
        ok &= ~use | (good & (n(d_at + k) == 2))
        data[:, k] = np.where(use, value, 0)
    nbytes = np.where(has, ntok, 0)
    idx = np.flatnonzero(ok)
    chan = int_channels(bus[idx])
    rows = fast_rows(idx, stamp[idx] / 1000 + state.start_time, ident[idx],
                     n(c['I'])[idx] > 4, np.minimum(nbytes, dlc)[idx], data[idx],
                     is_remote=remote[idx], channel=chan)
    return rows, ok


def read_blocks(data, report):
    """Yield :class:`~nodes.can.textlog.Block` of a TRC log given as bytes."""
    state = _State(data, report)
    report.format = 'trc'
    report.variant = f'TRC {state.version.replace("V", "").replace("_", ".")}'
    fast = state.version in ('V2_0', 'V2_1')

    def parse(k, lines):
        return _fast(lines, state.header_used if k == 0 else 0, state, fast)

    for first, lines, (rows, ok) in parsed_blocks(data, parse):
        skip = state.header_used if first == 0 else 0
        slow_idx = np.flatnonzero(~ok)
        slow = slow_lines(lines, slow_idx[slow_idx >= skip], state.parse, report, first)
        yield merge(rows, slow)


def _fast(lines, skip, state, fast):
    """numpy parse of the data lines of a block (from line ``skip``) -> (FastRows, ok)."""
    ok = np.zeros(len(lines), dtype=bool)
    parts = []
    if fast:
        for g in fixedcols.groups_from(lines, skip):
            got = _group(g, state)
            if got is not None:
                parts.append(got[0])
                ok[g.rows[got[1]]] = True
        rest = np.flatnonzero(~ok)
        rest = rest[rest >= skip]
        if len(rest) and _classic_columns(state):
            add_leftover_rows(parts, ok, lines, rest, lambda sub: _tokens(sub, state))
    return concat_rows(parts), ok
