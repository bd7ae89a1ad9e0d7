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
from nodes.can import wordcols as wc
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


def _group(g, state, ntok_rows=None):
    """One layout of version 2.x data lines -> (FastRows, ok) or None.

    ``ntok_rows`` (int array, one per row) is the number of data tokens of each row when the
    rows are of several lengths (:func:`_prefix_layouts`: the columns past a row's last data
    token hold ``00`` pairs), else every row has the tokens of the layout.
    """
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
    ok &= ((ntok if ntok_rows is None else ntok_rows) > 0) | ~has   # no data column
    nbytes = np.where(has, ntok if ntok_rows is None else ntok_rows, 0)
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
    ok &= (ntok > 0) | ~has                 # python-can reads a data column that is not there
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
    """numpy parse of the data lines of a block (from line ``skip``) -> (FastRows, ok).

    Classic data lines are first read in the layouts of their fields before the data
    (:func:`_prefix_layouts`, all lengths at once); the lines left are grouped by length and
    layout (:func:`~nodes.can.fixedcols.groups`), and the rest read by whitespace tokens.
    """
    ok = np.zeros(len(lines), dtype=bool)
    parts = []
    if fast and _classic_columns(state):
        rest = _prefix_layouts(lines, skip, state, parts, ok)
        if len(rest) >= fixedcols.MIN_ROWS:
            add_leftover_rows(parts, ok, lines, rest, lambda sub: _by_length(sub, 0, state))
        elif len(rest):
            add_leftover_rows(parts, ok, lines, rest, lambda sub: _tokens(sub, state))
    elif fast:
        return _by_length(lines, skip, state)
    return concat_rows(parts), ok


def _by_length(lines, skip, state):
    """Layout groups of each line length, then whitespace tokens -> (FastRows, ok)."""
    ok = np.zeros(len(lines), dtype=bool)
    parts = []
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


#: Layouts tried per block by :func:`_prefix_layouts` (the first block of a log has one per
#: digit its counters and times gain).
PREFIX_LAYOUTS = 8
#: Data tokens of a classic frame, and the longest data field (``XX XX ... XX``).
_MAX_DATA = 8
_DATA_WIDTH = 3 * _MAX_DATA - 1


def _prefix_template(lines, rows, state):
    """(prefix bytes, data column) of the last of ``rows`` that is a classic data line.

    The prefix is the line up to its first data byte (every field before ``D`` and the
    blanks after them); None when none of the last 64 rows has that form (lines without
    data, which no prefix layout takes, gather at the end of the rows left). The last row:
    counters and times only grow, so the layout of a block's end is its most common one.
    """
    d_at = state.columns['D']
    for i in rows[::-1][:64].tolist():
        text = bytes(lines.buf[lines.start[i]:lines.end[i]])
        spans = [m.span() for m in fixedcols._TOKEN.finditer(text)]
        k = len(spans) - d_at
        if not 1 <= k <= _MAX_DATA:
            continue
        at = spans[d_at][0]
        if any(spans[d_at + j] != (at + 3 * j, at + 3 * j + 2) for j in range(k)) \
                or len(text) != at + 3 * k - 1:
            continue
        return text[:at], at
    return None


def _prefix_layouts(lines, skip, state, parts, ok):
    """Classic data lines of a block read in the layouts of their prefix, any data length.

    python-can's writer pads every field before the data to a fixed width, so lines of one
    layout differ only in their count of data bytes. All lines whose length fits 1 to 8
    data tokens after the prefix of a first line are gathered into one matrix, the columns
    past a row's last token filled with ``00`` pairs (so every row has the layout of an
    8-byte line), checked against that layout and read as one group; the rows that fail
    are tried with the prefix of the last of them (a counter or a time one digit shorter, a
    standard or extended identifier), up to :data:`PREFIX_LAYOUTS` layouts.
    Appends the FastRows to ``parts``, marks their lines in ``ok``, returns the lines left.
    """
    rows = np.arange(skip, len(lines))
    length = (lines.end - lines.start)[skip:]
    for _ in range(PREFIX_LAYOUTS):
        if len(rows) < fixedcols.MIN_ROWS:
            break
        found = _prefix_template(lines, rows, state)
        if found is None:
            break
        prefix, at = found
        # line length -> data tokens (-1: no classic data line of this prefix)
        table = np.full(at + 3 * _MAX_DATA + 1, -1, dtype=np.int64)
        table[at - 1 + 3 * np.arange(1, _MAX_DATA + 1)] = np.arange(1, _MAX_DATA + 1)
        table[at] = 0                           # no data: the prefix and its blanks
        ntok = table[np.minimum(length, len(table) - 1)]
        fits = ntok >= 0
        idx = rows if fits.all() else rows[fits]
        ntok = ntok if len(idx) == len(rows) else ntok[fits]
        if len(idx) < fixedcols.MIN_ROWS:
            break
        layout = _fixed_layout(prefix, state)
        if layout is not None:
            got = tuple(_fixed(lines, idx, ntok, layout, state)) + (idx,)
        else:
            got = _template_group(lines, idx, ntok, prefix, at, state)
        if got is not None:
            frames, good, idx = got
            parts.append(frames)
            if len(idx) == len(rows) and good.all():            # the whole block
                ok[rows] = True
                return rows[:0]
            ok[idx[good]] = True
        left = ~ok[rows]
        rows, length = rows[left], length[left]
    return rows


def _template_group(lines, idx, ntok, prefix, at, state):
    """Lines ``idx`` read as one group in the 8-byte layout of ``prefix``, or None.

    The columns past a line's last data token are filled with ``00`` pairs, the lines that
    then differ from the layout are left out. Returns (FastRows, good, idx of those read).
    """
    mat = ts.gather(lines.buf, lines.start[idx], at + _DATA_WIDTH)
    short = np.flatnonzero(ntok < _MAX_DATA)
    if len(short):
        _fill_pairs(mat, short, at + 3 * ntok[short] - 1)
    template = np.frombuffer(prefix + b' '.join([b'00'] * _MAX_DATA), dtype=np.uint8)
    like = fixedcols.rows_like(mat, template)
    if not like.all():
        mat, idx, ntok = mat[like], idx[like], ntok[like]
    if not len(idx):
        return None
    g = fixedcols.Group(idx, mat)
    g.text = bytes(template)
    got = _group(g, state, ntok)
    return None if got is None else (got[0], got[1], idx)


def _fill_pairs(mat, rows, begin):
    """From column ``begin`` of each of ``rows`` on, the matrix holds `` 00`` pairs."""
    width = mat.shape[1]
    tail = np.frombuffer((b' 00' * (_MAX_DATA + 1))[:width], dtype=np.uint8)
    for b in np.flatnonzero(np.bincount(begin)).tolist():
        sel = rows[begin == b]
        mat[sel, b:] = tail[:width - b]


_U64 = np.uint64
#: Fields of a line read by value in :func:`_fixed` (every byte checked by its parse).
_VALUE_FIELDS = 'OTBIL'


class _Layout(wc.TokenTemplate):
    """A prefix layout of :func:`_fixed`: the template checks and the value columns."""

    def __init__(self, prefix, spans, state, dot):
        """Checks of ``prefix`` (the bytes before the data), its ``spans``, the time's dot."""
        names = {i: name for name, i in state.columns.items()}
        values = [i for i in range(len(spans)) if names.get(i) in _VALUE_FIELDS]
        super().__init__(prefix, spans, values, [dot] if dot >= 0 else [])


def _fixed_layout(prefix, state):
    """:class:`_Layout` of a prefix, or None when its value columns are not plain numbers."""
    c = state.columns
    if not _classic_columns(state):
        return None
    spans = [m.span() for m in fixedcols._TOKEN.finditer(prefix)]
    if len(spans) != c['D']:
        return None
    (ao, bo), (at_, bt), (ai, bi), (al, bl) = (spans[c[k]] for k in 'OTIL')
    time_text = prefix[ao:bo]
    dot = time_text.find(b'.')
    n_int = dot if dot >= 0 else bo - ao
    n_frac = bo - ao - n_int - 1 if dot >= 0 else 0
    if not (time_text.replace(b'.', b'', 1).isdigit() and 1 <= n_int <= 16
            and n_int + n_frac <= 18):
        return None
    if bt - at_ != 2 or not 1 <= bi - ai <= 8 or not 1 <= bl - al <= 2:
        return None
    if 'B' in c:
        ab, bb = spans[c['B']]
        if not 1 <= bb - ab <= 6:
            return None
    layout = _Layout(prefix, spans, state, ao + dot if dot >= 0 else -1)
    layout.time = (ao, n_int, n_frac)
    layout.type, layout.ident, layout.dlc = at_, (ai, bi), (al, bl)
    layout.bus = spans[c['B']] if 'B' in c else None
    return layout


def _fixed(lines, rows, ntok, layout, state):
    """Lines ``rows`` (``ntok`` data tokens each) of one prefix layout -> (FastRows, ok).

    Each line is one gather of its window (the prefix and 8 data tokens) as 64-bit words: the
    bytes the template fixes are compared a word at a time (with the blanks between the data
    tokens inside the line), the other columns checked to be ASCII from ``'0'`` up, and
    the value columns (time, type, bus, identifier, length) read from words at the
    template's positions; the data tokens are two hex digits each, read through a pair
    table. A line that fails any check is not ok (read by the paths after this one).
    """
    n = len(rows)
    win = wc.line_windows(lines.buf, lines.start[rows], layout.width)
    bad = layout.bad(win, ntok)
    ok = bad == 0
    # time offset [ms]: integer digits before the dot, fraction after it
    ao, n_int, n_frac = layout.time
    value, good = wc.window_fixed_point(win, ao + n_int, n_int, n_frac)
    stamp, ok = wc.fixed_point_seconds(value, ok & good, n_frac)
    kind = wc.word_at(win, layout.type).astype(np.uint16)
    known = kind == _DT
    if not known.all():
        known |= np.isin(kind, _TYPE_CODES)
    ok &= known
    remote = kind == _RR
    ai, bi = layout.ident
    ident, good = wc.window_hex(win, bi, bi - ai)
    ok &= good
    al, bl = layout.dlc
    dlc, good = wc.small_number(win, al, bl)
    ok &= good
    if layout.bus is not None:
        ab, bb = layout.bus
        bus, good = wc.small_number(win, ab, bb) if bb - ab <= 2 \
            else wc.window_number(win, bb, bb - ab)
        ok &= good
    else:
        bus = np.ones(n, dtype=_U64)
    # data: 8 tokens of two hex digits, 3 bytes apart from the prefix's end
    out, good = layout.data(win, ntok)
    ok &= good
    data = out.view(_U64)[:, 0]
    has = (dlc > 0) & ~remote
    ok &= (ntok > 0) | ~has                 # python-can reads a data column that is not there
    nbytes = np.where(has, ntok, 0)
    data &= np.take(wc.LOW_BYTES, nbytes)
    ext = np.full(n, bi - ai > 4)
    dlc_out = np.minimum(nbytes, dlc.astype(np.int64))
    start = state.start_time
    if ok.all():
        return fast_rows(rows, stamp / 1000 + start, ident, ext, dlc_out, out,
                         is_remote=remote, channel=int_channels(bus)), ok
    idx = np.flatnonzero(ok)
    return fast_rows(rows[idx], stamp[idx] / 1000 + start, ident[idx], ext[idx], dlc_out[idx],
                     out[idx], is_remote=remote[idx], channel=int_channels(bus[idx])), ok
