"""python-can CSV logs (``.csv``) with numpy, equal to python-can's ``CSVReader``.

``timestamp,arbitration_id,extended,remote,error,dlc,data`` with a header line (always
skipped, as python-can does) and base64 data. Every line of a block is split at the commas
of the block, found once, and each field is parsed for all lines at once whatever their
layout (:func:`_columns`: 64-bit words gathered at the field positions, base64 quads through
a pair table); the few lines in other forms go to a token parser and then to python-can's
own line logic; a line it fails on (wrong number of fields, bad number or base64) is a bad
line.
"""
import base64

import numpy as np

from nodes.can import fixedcols, swar
from nodes.can import wordcols as wc
from nodes.can import textscan as ts
from nodes.can.textscan import exact_quotient
from nodes.can.textlog import (
    add_leftover_rows, concat_rows, fast_rows, FastRows, merge, parsed_blocks, slow_lines)

_B64 = np.full(256, 255, dtype=np.uint8)
for _i, _c in enumerate(b'ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/'):
    _B64[_c] = _i
#: Longest base64 field parsed with numpy (64 bytes of CAN FD data).
_MAX_B64 = 88


def parse_line(text, index=None):
    """python-can's CSV line logic (``CSVReader.__iter__``) for one line."""
    import can
    timestamp, arbitration_id, extended, remote, error, dlc, data = text.split(',')
    return can.Message(timestamp=float(timestamp), is_remote_frame=(remote == '1'),
                       is_extended_id=(extended == '1'), is_error_frame=(error == '1'),
                       arbitration_id=int(arbitration_id, base=16), dlc=int(dlc),
                       data=base64.b64decode(data))


def _sextets_to_bytes(six):
    """uint8[N, 4k] base64 sextets -> uint8[N, 3k] bytes (uint8 shifts, no wider integers)."""
    n = six.shape[0]
    s0, s1, s2, s3 = (six[:, k::4] for k in range(4))
    out = np.empty((n, s0.shape[1], 3), dtype=np.uint8)
    out[:, :, 0] = (s0 << 2) | (s1 >> 4)
    out[:, :, 1] = (s1 << 4) | (s2 >> 2)
    out[:, :, 2] = (s2 << 6) | s3
    return out.reshape(n, -1)


def _decode_b64(chars, length):
    """Base64 fields (uint8[N, W] characters, lengths) -> (bytes[N, 3W/4], nbytes, ok)."""
    n, width = chars.shape
    active = np.arange(width) < length[:, None]
    pad = np.zeros(n, dtype=np.int64)
    last = np.take_along_axis(chars, np.maximum(length - 1, 0)[:, None], axis=1)[:, 0]
    before = np.take_along_axis(chars, np.maximum(length - 2, 0)[:, None], axis=1)[:, 0]
    pad += (length >= 4) & (last == ord('='))
    pad += (pad == 1) & (before == ord('='))
    six = np.take(_B64, chars)
    body = np.arange(width) < (length - pad)[:, None]
    ok = (length % 4 == 0) & ~fixedcols.row_any(body & (six == 255))
    six = np.where(body, six, 0).astype(np.uint8)
    del active
    return _sextets_to_bytes(six), length // 4 * 3 - pad, ok


def _tokens(lines):
    """Comma-split numpy parse of CSV lines of any layout -> (FastRows, ok)."""
    buf = lines.buf
    n = len(lines)
    commas = np.flatnonzero(buf == 44)
    first = np.searchsorted(commas, lines.start)
    count = np.searchsorted(commas, lines.end) - first
    ok = count == 6
    idx = np.where(ok, first, 0)[:, None] + np.arange(6)
    c = commas[np.minimum(idx, max(len(commas) - 1, 0))] if len(commas) else \
        np.zeros((n, 6), dtype=np.int64)
    starts = np.concatenate([lines.start[:, None], c + 1], axis=1)
    ends = np.concatenate([c, lines.end[:, None]], axis=1)
    length = np.where(ok[:, None], ends - starts, 0)
    stamp, good = ts.parse_decimal(buf, starts[:, 0], length[:, 0])
    ok &= good
    prefix = ts.gather(buf, starts[:, 1], 2)
    has0x = (prefix[:, 0] == ord('0')) & ((prefix[:, 1] | 32) == ord('x')) & (length[:, 1] > 2)
    ident, good = ts.parse_hex(buf, starts[:, 1] + 2 * has0x, length[:, 1] - 2 * has0x, 8)
    ok &= good
    flags = [(length[:, k] == 1) & (buf[np.minimum(starts[:, k], len(buf) - 1)] == ord('1'))
             for k in (2, 3, 4)]
    dlc, good = ts.parse_uint(buf, starts[:, 5], length[:, 5], 3)
    ok &= good
    b64_len = np.where(ok, length[:, 6], 0)
    ok &= b64_len <= _MAX_B64
    width = max(4, -(-int(min(b64_len.max() if n else 0, _MAX_B64)) // 4) * 4)
    chars = ts.gather(buf, starts[:, 6], width)
    raw, nbytes, good = _decode_b64(chars, np.minimum(b64_len, width))
    ok &= good
    nbytes = np.where(flags[1], 0, nbytes)                 # can.Message drops remote data
    keep = min(raw.shape[1], max(8, int(nbytes[ok].max()) if ok.any() else 8))
    out = np.zeros((n, max(8, keep)), dtype=np.uint8)
    out[:, :keep] = np.where(np.arange(keep) < nbytes[:, None], raw[:, :keep], 0)
    frame_dlc = np.where(nbytes > 0, np.minimum(nbytes, dlc), 0)
    sel = np.flatnonzero(ok)
    rows = fast_rows(sel, stamp[sel], ident[sel], flags[0][sel], frame_dlc[sel], out[sel],
                     is_error=flags[2][sel], is_remote=flags[1][sel])
    return rows, ok


_U64 = np.uint64
_PAD = wc.PAD


def _columns(lines):
    """CSV lines of any layout parsed field by field at their comma positions -> (rows, ok).

    The commas of the block are found once; every field is read for all lines at once as
    64-bit words gathered at its per-line position (the bytes outside the field replaced by
    ``'0'``), so the Python work per block does not depend on how many layouts it holds.
    A line is ok only where every field is in the plain form python-can writes (the
    others go to :func:`_tokens` and the per-line parser).
    """
    buf, start, end = lines.buf, lines.start, lines.end
    n = len(start)
    commas = np.flatnonzero(buf == 44)
    if len(commas) == 6 * n and n and (commas[0::6] > start).all() \
            and (commas[5::6] < end).all():
        c = commas.reshape(n, 6)
        ok = np.ones(n, dtype=bool)
    else:
        first = np.searchsorted(commas, start)
        ok = (np.searchsorted(commas, end) - first) == 6
        idx = np.where(ok, first, 0)[:, None] + np.arange(6)
        c = commas[np.minimum(idx, len(commas) - 1)] if len(commas) else \
            np.zeros((n, 6), dtype=np.int64)
        c = np.where(ok[:, None], c, start[:, None] + np.arange(1, 7))
    c0, c1, c2, c3, c4, c5 = (np.ascontiguousarray(c[:, k]) for k in range(6))
    words = wc.word_view(buf)
    stamp, ok = wc.decimal(buf, words, start, c0, ok)
    # arbitration id: 1-8 hex digits, with or without 0x
    low2 = words[c0 + 1 + _PAD] & _U64(0xFFFF)
    has0x = ((low2 | _U64(0x2000)) == _U64(0x7830)) & (c1 - c0 - 1 > 2)
    n_hex = c1 - c0 - 1 - 2 * has0x
    ok &= (n_hex >= 1) & (n_hex <= 8)
    ident, good = wc.hex_before(words, c1, n_hex)
    ok &= good
    # flags: '1' or anything else (python-can compares with '1')
    ext, remote, error = _flags(buf, words, c1, c2, c3, c4)
    n_dlc = c5 - c4 - 1
    ok &= (n_dlc >= 1) & (n_dlc <= 2)
    dlc, good = wc.digits_before(words, c5, np.clip(n_dlc, 0, 2))
    ok &= good
    dlc = dlc.astype(np.int64)
    # data: base64, decoded through the table
    b64_len = np.where(ok, end - c5 - 1, 0)
    ok &= (b64_len <= _MAX_B64)
    b64_len = np.where(ok, b64_len, 0)
    width = max(4, -(-int(b64_len.max() if n else 0) // 4) * 4)
    if width <= 12:                             # classic frames: one 64-bit word per row
        first8, nbytes, good = _b64_words(buf, c5 + 1, b64_len, words)
        ok &= good
        nbytes = np.where(remote, 0, nbytes)               # can.Message drops remote data
        out = np.empty((n, 8), dtype=np.uint8)
        out.view(np.uint64)[:, 0] = first8 & wc.LOW_BYTES[np.clip(nbytes, 0, 8)]
        return _rows(ok, stamp, ident, ext, nbytes, dlc, out, error, remote)
    raw, nbytes, good = _b64_fields(buf, c5 + 1, b64_len, width, words)
    ok &= good
    nbytes = np.where(remote, 0, nbytes)                   # can.Message drops remote data
    keep = min(raw.shape[1], max(8, int(nbytes[ok].max()) if ok.any() else 8))
    out = np.zeros((n, max(8, keep)), dtype=np.uint8)
    if keep == 8 and raw.shape[1] >= 8 and raw.flags['C_CONTIGUOUS']:
        # classic rows: the first 8 bytes of each row as one 64-bit word, masked to nbytes
        first8 = np.ndarray((n,), dtype='<u8', buffer=raw, strides=(raw.strides[0],))
        out.view(np.uint64)[:, 0] = first8 & wc.LOW_BYTES[np.clip(nbytes, 0, 8)]
    else:
        out[:, :keep] = np.where(np.arange(keep) < nbytes[:, None], raw[:, :keep], 0)
    return _rows(ok, stamp, ident, ext, nbytes, dlc, out, error, remote)


def _flags(buf, words, c1, c2, c3, c4):
    """The extended, remote and error flags (``'1'`` or anything else) -> three bool arrays.

    Usually each is one character, so the three are bytes 0, 2 and 4 of the word after
    ``c1``; other rows are read field by field.
    """
    w = words[c1 + 1 + _PAD]
    one = np.uint64(49)
    single = (c2 - c1 == 2) & (c3 - c2 == 2) & (c4 - c3 == 2)
    flags = [(w & _U64(0xFF)) == one, ((w >> _U64(16)) & _U64(0xFF)) == one,
             ((w >> _U64(32)) & _U64(0xFF)) == one]
    if single.all():
        return flags
    return [np.where(single, f, (b - a == 2) & (buf[np.minimum(a + 1, len(buf) - 1)] == 49))
            for f, (a, b) in zip(flags, ((c1, c2), (c2, c3), (c3, c4)))]


def _rows(ok, stamp, ident, ext, nbytes, dlc, out, error, remote):
    """The FastRows of the ok rows of :func:`_columns` and ``ok``."""
    n = len(ok)
    frame_dlc = np.where(nbytes > 0, np.minimum(nbytes, dlc), 0)
    if ok.all():
        sel = np.arange(n)
        rows = fast_rows(sel, stamp, ident, ext, frame_dlc, out, is_error=error,
                         is_remote=remote)
    else:
        sel = np.flatnonzero(ok)
        rows = fast_rows(sel, stamp[sel], ident[sel], ext[sel], frame_dlc[sel], out[sel],
                         is_error=error[sel], is_remote=remote[sel])
    return rows, ok


def _pair_table():
    """uint16[65536]: two base64 characters (little-endian) -> 12-bit value and flags.

    Flags: ``_BAD`` a character outside the alphabet (or ``=`` first), ``_EQ`` the second is
    ``=``, ``_EQEQ`` both are ``=`` (the padding of a last quad).
    """
    six = _B64.astype(np.uint16)
    first, second = six[np.arange(65536) & 255], six[np.arange(65536) >> 8]
    eq1 = (np.arange(65536) >> 8) == 61
    eq0 = (np.arange(65536) & 255) == 61
    table = ((first & 63) << 6) | (second & 63)
    table[(first == 255) | (second == 255)] |= _BAD
    table[(first != 255) & eq1] = ((first[(first != 255) & eq1] & 63) << 6) | _EQ
    table[eq0 & eq1] = _EQEQ
    return table.astype(np.uint16)


_BAD, _EQ, _EQEQ = 0x1000, 0x2000, 0x4000
_PAIRS = _pair_table()


def _b64_fields(buf, start, length, width, words=None):
    """Base64 fields at ``start`` of ``length`` (<= width) bytes -> (bytes, nbytes, ok).

    Each quad of characters is one 32-bit word gathered at its position; its two character
    pairs are looked up in a 65 536-entry table (12 bits each), so a quad gives its three
    bytes in a few word operations. ``=`` is accepted only as the padding of the last quad,
    as ``base64.b64decode`` needs; other odd fields are not ok (left to python-can's code).
    """
    n, quads = len(start), width // 4
    words = wc.word_view(buf) if words is None else words
    nq = length // 4
    raw = np.empty((n, quads, 3), dtype=np.uint8)
    bad = length % 4 != 0
    pad = np.zeros(n, dtype=np.int64)
    for k in range(quads):
        q = words[np.minimum(start + 4 * k, len(buf)) + _PAD]
        lo = np.take(_PAIRS, (q & _U64(0xFFFF)).astype(np.uint16))
        hi = np.take(_PAIRS, ((q >> _U64(16)) & _U64(0xFFFF)).astype(np.uint16))
        last = nq == k + 1
        flags = (lo | np.where(last, hi & _BAD, hi)) & (_BAD | _EQ | _EQEQ)
        bad |= (nq > k) & (flags != 0)
        pad += last & ((hi & _EQ) != 0)
        pad += 2 * (last & ((hi & _EQEQ) != 0))
        value = (lo & 0xFFF).astype(np.uint32) << 12 | (hi & 0xFFF)
        raw[:, k, 0] = value >> 16
        raw[:, k, 1] = value >> 8
        raw[:, k, 2] = value
    raw = raw.reshape(n, -1)
    raw[np.arange(3 * quads) >= (3 * nq)[:, None]] = 0
    return raw, 3 * nq - pad, ~bad


def _b64_words(buf, start, length, words):
    """Base64 fields of at most 12 characters -> (uint64 of the bytes, nbytes, ok).

    :func:`_b64_fields` for classic frames: the three bytes of quad ``k`` go straight to
    bytes ``3k`` to ``3k + 2`` of one little-endian word per row (the bytes from ``nbytes``
    on are not defined: mask them).
    """
    n = len(start)
    nq = length >> 2
    bad = (length & 3) != 0
    pad = np.zeros(n, dtype=np.int64)
    out = np.zeros(n, dtype=_U64)
    at = np.minimum(start, len(buf)) + _PAD
    for k in range(3):
        pairs = words[at + 4 * k].view(np.uint16).reshape(n, 4)
        lo = np.take(_PAIRS, pairs[:, 0])
        hi = np.take(_PAIRS, pairs[:, 1])
        last = nq == k + 1
        flags = (lo | np.where(last, hi & _BAD, hi)) & (_BAD | _EQ | _EQEQ)
        bad |= (nq > k) & (flags != 0)
        pad += last & ((hi & _EQ) != 0)
        pad += 2 * (last & ((hi & _EQEQ) != 0))
        v = ((lo & 0xFFF).astype(_U64) << _U64(12)) | (hi & 0xFFF)
        # big-endian 24 bits -> bytes 3k, 3k+1, 3k+2 of the little-endian word
        v = ((v >> _U64(16)) & _U64(0xFF)) | (v & _U64(0xFF00)) | ((v & _U64(0xFF)) << _U64(16))
        out |= v << _U64(24 * k)
    return out, 3 * nq - pad, ~bad


def _tail_tables():
    """uint32[65536] pair tables of :func:`_fixed`: two base64 characters -> data bits, flags.

    The first pair of a quad gives byte 0 and the high nibble of byte 1 of its three bytes,
    the second pair the low nibble of byte 1 and byte 2, each already at its place in a
    little-endian 24-bit value, so a quad is ``FIRST[p0] | SECOND[p1]``. Byte 3 holds the
    flags: ``1`` a character outside the alphabet (or ``=`` where it cannot be), ``2`` the
    quad ends with one ``=``, ``4`` with two.
    """
    pair = np.arange(65536)
    c0, c1 = pair & 255, pair >> 8
    s0, s1 = _B64[c0].astype(np.uint32), _B64[c1].astype(np.uint32)
    good0, good1 = s0 != 255, s1 != 255
    first = ((s0 << 2) | (s1 >> 4)) & 0xFF | ((s1 & 15) << 12)
    first = np.where(good0 & good1, first, 1 << 24)
    second = (((s0 >> 2) & 15) << 8) | ((((s0 & 3) << 6) | (s1 & 63)) << 16)
    one_eq = good0 & (c1 == 61)
    second = np.where(good0 & good1, second,
                      np.where(one_eq, (((s0 >> 2) & 15) << 8) | ((s0 & 3) << 22) | (2 << 24),
                               np.where((c0 == 61) & (c1 == 61), 4 << 24, 1 << 24)))
    return first.astype(np.uint32), second.astype(np.uint32)


_FIRST, _SECOND = _tail_tables()
#: Data characters before the line end by the commas found 1, 5, 9 and 13 bytes before it
#: (bit k: 4k characters; the lowest set bit wins; 0: none, not a plain row).
_DATA_LENGTH = np.array([0] + [4 * ((c & -c).bit_length() - 1) for c in range(1, 16)],
                        dtype=np.uint8)


#: Flags of the quads (byte k of the combined flags: quad k) that make a field of nq quads bad.
_BAD_FLAGS = np.array([0, 0x01, 0x01FF, 0x01FFFF], dtype=np.uint32)
_PAD_SHIFT = np.array([24, 0, 8, 16], dtype=np.uint32)
#: The eight bytes before the data comma: ``,E,R,X,D`` (flags '0' or '1', then one digit).
_MID_MASK, _MID = _U64(0x00FFFEFFFEFFFEFF), _U64(0x002C302C302C302C)
_ZEROS = _U64(0x3030303030303030)


def _template(lines):
    """(integer digits of the timestamp, id characters, id has 0x) of a block's last line.

    None when that line is not a plain python-can row (the block is then read field by
    field at its commas).
    """
    if not len(lines):
        return None
    i = len(lines) - 1
    text = bytes(lines.buf[lines.start[i]:lines.end[i]])
    fields = text.split(b',')
    if len(fields) != 7:
        return None
    n_int = fields[0].find(b'.')
    ident = fields[1]
    has0x = ident[:2].lower() == b'0x' and len(ident) > 2
    if not 1 <= n_int <= _MAX_INT or not 1 <= len(ident) - 2 * has0x <= 8:
        return None
    return n_int, len(ident), has0x


#: Integer digits of a timestamp read by :func:`_fixed` (with its dot and 8 fraction digits,
#: the 24 bytes from the line start).
_MAX_INT = 15
_windows, _col = wc.windows, wc.word_at


def _fixed(lines, template):
    """CSV lines of the block's common layout -> (rows, ok): python-can's writer's rows.

    The fields are found from the line end: the data (0, 4, 8 or 12 base64 characters, the
    last comma among the four places it can be), the eight bytes ``,E,R,X,D`` before it (one
    word: commas, flags ``0``/``1``, a one-digit DLC), the identifier of the block's width
    before that and the timestamp with the block's number of integer digits from the line
    start. No comma is searched, and each line is read with three gathers (16 bytes at its
    end, 40 around the data comma, 24 from its start). A line of another layout is not ok
    (read field by field by :func:`_columns`).
    """
    n_int, id_chars, has0x = template
    start, end = lines.start, lines.end
    n = len(start)
    gather = _windows(lines.buf)
    tail = gather(end - 16, 16).view(np.uint8)
    # bit k: a comma before 4k data characters; the data comma is the last of them
    code = (tail[:, 15] == 44).view(np.uint8) | ((tail[:, 11] == 44).view(np.uint8) << 1) \
        | ((tail[:, 7] == 44).view(np.uint8) << 2) | ((tail[:, 3] == 44).view(np.uint8) << 3)
    length = np.take(_DATA_LENGTH, code).astype(np.int64)
    ok = code != 0
    c5 = end - 1 - length
    win = gather(c5 - 24, 40)        # id and flags before the data comma, the data after it
    mid = win[:, 2]
    ok &= (mid & _MID_MASK) == _MID
    dlc = (mid >> _U64(56)) - _U64(48)
    ok &= dlc <= _U64(9)
    ext = (mid & _U64(1 << 8)) != 0
    remote = (mid & _U64(1 << 24)) != 0
    error = (mid & _U64(1 << 40)) != 0
    # identifier: the comma (and 0x) before it, then id_chars - 2 * has0x hex digits
    head = _col(win, 15 - id_chars)
    if has0x:
        ok &= ((head & _U64(0xFFFFFF)) | _U64(0x200000)) == _U64(0x78302C)
    else:
        ok &= (head & _U64(0xFF)) == _U64(44)
    ident, good = wc.window_hex(win, 16, id_chars - 2 * has0x)   # the digits end at byte 16
    ok &= good
    # timestamp: n_int digits, a dot, 0-8 digits up to the first comma
    first = gather(start, 24)
    ok &= first.view(np.uint8)[:, n_int] == 46
    if n_int <= 8:
        w = swar.left_fill(first[:, 0], n_int)
        ok &= swar.dec_ok(w)
        whole = swar.dec_value(w)
    else:
        w = swar.left_fill(first[:, 0], n_int - 8)
        lo = _col(first, n_int - 8)
        ok &= swar.dec_ok(w) & swar.dec_ok(lo)
        whole = swar.dec_value(w) * _U64(10 ** 8) + swar.dec_value(lo)
    n_frac = c5 - 9 - id_chars - start - n_int - 1
    ok &= (n_frac >= 0) & (n_frac <= min(8, 18 - n_int))
    f = np.clip(n_frac, 0, 8)
    w = ((_col(first, n_int + 1) ^ _ZEROS) & np.take(wc.LOW_BYTES, f)) ^ _ZEROS
    ok &= swar.dec_ok(w)
    frac = swar.dec_value(w)
    frac_w = int(n_frac[ok].max()) if ok.any() else 0
    value = whole * _U64(10 ** frac_w)
    value += frac // _U64(10 ** (8 - frac_w)) if frac_w < 8 else frac
    if (value[ok] >= _U64(2 ** 53)).any():
        stamp, good = exact_quotient(value.astype(np.int64), frac_w)
        ok &= good
    else:
        stamp = value.astype(np.float64) / 10.0 ** frac_w
    # data: the quads from c5 + 1 (bytes 25-36 of the window), two pair lookups each
    pairs = np.empty((6, n), dtype=np.uint16)       # one row per pair: contiguous lookups
    pairs[...] = np.ndarray((6, n), dtype='<u2', buffer=win, offset=25, strides=(2, 40))
    nq = length >> 2
    flags = np.zeros((n, 4), dtype=np.uint8)
    out = np.empty((n, 8), dtype=np.uint8)
    data = out.view(_U64)[:, 0]
    for k in range(3):
        quad = np.take(_FIRST, pairs[2 * k]) | np.take(_SECOND, pairs[2 * k + 1])
        flags[:, k] = quad.view(np.uint8)[3::4]
        if k == 0:
            data[:] = quad & np.uint32(0xFFFFFF)
        elif k == 1:
            data |= (quad & np.uint32(0xFFFFFF)).astype(_U64) << _U64(24)
        else:
            data |= quad.astype(_U64) << _U64(48)
    fl = flags.view(np.uint32).ravel()
    ok &= (fl & _BAD_FLAGS[nq]) == 0
    pad = ((fl >> _PAD_SHIFT[nq]) & np.uint32(6)) >> np.uint32(1)
    nbytes = 3 * nq - pad.astype(np.int64)
    ok &= nbytes <= 8
    nbytes = np.where(remote, 0, nbytes)                   # can.Message drops remote data
    data &= np.take(wc.LOW_BYTES, np.clip(nbytes, 0, 8))
    return _rows(ok, stamp, ident, ext, nbytes, dlc.astype(np.int64), out, error, remote)


def read_blocks(data, report):
    """Yield :class:`~nodes.can.textlog.Block` of a python-can CSV log given as bytes."""
    report.format, report.variant = 'csv', 'python-can CSV'
    for first, lines, (rows, ok) in parsed_blocks(data, _fast):
        slow_idx = np.flatnonzero(~ok)
        slow = slow_lines(lines, slow_idx, parse_line, report, first)
        yield merge(rows, slow)


def _fast(k, lines):
    """numpy parse of block ``k`` (its first line, the header, skipped in block 0)."""
    skip = 1 if k == 0 else 0
    template = _template(lines)
    if template is None:
        rows, ok = _columns(lines)
        then = _tokens
    else:
        rows, ok = _fixed(lines, template)
        then = _by_commas
    parts = [rows]
    if skip:
        ok[:skip] = True
        if len(rows.line) and rows.line[0] < skip:
            parts = [_drop_head(rows, skip)]
    rest = np.flatnonzero(~ok)
    if len(rest):
        add_leftover_rows(parts, ok, lines, rest, then)
    return concat_rows(parts), ok


def _by_commas(lines):
    """:func:`_columns`, then :func:`_tokens` for the lines it leaves -> (rows, ok)."""
    rows, ok = _columns(lines)
    parts = [rows]
    rest = np.flatnonzero(~ok)
    if len(rest):
        add_leftover_rows(parts, ok, lines, rest, _tokens)
    return concat_rows(parts) or rows, ok


def _drop_head(rows, skip):
    """The rows of lines from ``skip`` on (the header line parses when its fields are numbers)."""
    keep = rows.line >= skip
    return FastRows(**{f: getattr(rows, f)[keep] for f in FastRows.__dataclass_fields__})
