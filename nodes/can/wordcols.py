"""Fields of text lines read at their per-line positions as 64-bit words.

When the fields of a block's lines are found by their separators (commas, blanks) rather
than by fixed columns, each field of every line is read with one gather of the 8 bytes
ending at (or starting at) its per-line position from :func:`word_view`; the bytes outside
the field are replaced by ``'0'`` and the field's value is computed for all lines at once
with the steps of :mod:`nodes.can.swar`. The Python work per block then does not depend on
how many layouts (field widths) its lines have.
"""
import numpy as np

from nodes.can import fixedcols, swar
from nodes.can import textscan as ts
from nodes.can.textscan import exact_quotient

_U64 = np.uint64
_ZEROS = _U64(0x3030303030303030)
#: LOW_BYTES[j]: the low j bytes of a 64-bit word set (j = 0..8).
LOW_BYTES = np.array([(1 << (8 * j)) - 1 for j in range(9)], dtype=_U64)
_LOW = LOW_BYTES
#: Zero bytes before and after the buffer in :func:`word_view` (index = position + PAD).
PAD = 16


def word_view(buf):
    """uint64 of the 8 bytes from every position of ``buf`` (index + ``PAD``), 0 outside."""
    padded = np.zeros(len(buf) + 2 * PAD, dtype=np.uint8)
    padded[PAD:PAD + len(buf)] = buf
    return np.ndarray((len(padded) - 7,), dtype='<u8', buffer=padded, strides=(1,))


def _before(words, end, count):
    """The ``count`` (0..8) bytes before ``end`` at the top of a word, ``'0'`` below them."""
    low = _LOW[8 - np.clip(count, 0, 8)]
    return (words[end - 8 + PAD] & ~low) | (_ZEROS & low)


def digits_before(words, end, count):
    """Decimal value of the ``count`` (0..8) characters before ``end`` -> (uint64, ok)."""
    w = _before(words, end, count)
    return swar.dec_value(w), swar.dec_ok(w)


def hex_before(words, end, count):
    """Value of the ``count`` (0..8) hex digits before ``end`` -> (uint64, ok)."""
    w = _before(words, end, count)
    d, ok = fixedcols.hex_digits(w.view(np.uint8).reshape(len(w), 8))
    v = d.view('<u8').ravel()
    v = (v * _U64(16) + (v >> _U64(8))) & _U64(0x00FF00FF00FF00FF)
    v = (v * _U64(256) + (v >> _U64(16))) & _U64(0x0000FFFF0000FFFF)
    return (v * _U64(65536) + (v >> _U64(32))) & _U64(0xFFFFFFFF), ok


_DOTS = _U64(0x2E2E2E2E2E2E2E2E)
_M7F = _U64(0x7F7F7F7F7F7F7F7F)


def _dot(buf, words, start, end, ok):
    """Position of the dot in each ``[start, end)`` (``end`` without one) -> (int64, ok).

    A dot among the last 8 bytes of the field is found in the 64-bit word ending there (the
    bytes equal to ``'.'`` flagged without carries between bytes, counted, and the flagged
    byte located by the bit count below it); the fields without one there (no dot, or more
    than 7 digits after it) are searched among the dots of ``buf``. Two dots: not ok.
    """
    x = words[end - 8 + PAD] ^ _DOTS
    flags = ~(((x & _M7F) + _M7F) | x | _M7F)      # 0x80 in each byte that is a dot
    flags &= ~_LOW[8 - np.clip(end - start, 0, 8)]    # only the bytes of the field
    count = np.bitwise_count(flags)
    dot = end - 8 + (np.bitwise_count(flags - _U64(1)) >> 3).astype(np.int64)
    ok = ok & (count <= 1)
    far = np.flatnonzero(count == 0)
    if len(far):
        d, good = _dot_search(buf, start[far], end[far])
        dot[far] = d
        ok[far] &= good
    return dot, ok


def _dot_search(buf, start, end):
    """:func:`_dot` by a search among all dots of ``buf`` (any field length)."""
    dots = np.flatnonzero(buf == 46)
    if not len(dots):
        return end, np.ones(len(start), dtype=bool)
    di = np.searchsorted(dots, start)
    d1 = dots[np.minimum(di, len(dots) - 1)]
    d2 = dots[np.minimum(di + 1, len(dots) - 1)]
    has = (di < len(dots)) & (d1 < end) & (d1 >= start)
    good = ~(has & (di + 1 < len(dots)) & (d2 < end))
    return np.where(has, d1, end), good


def decimal(buf, words, start, end, ok):
    """Unsigned decimals ``D``, ``D.F``, ``.F``, ``D.`` in ``[start, end)`` -> (float64, ok).

    Equal to ``float(text)`` where ok: up to 16 integer and 8 fraction digits, 18 in all
    (the fraction aligned to the most fraction digits of the ok rows, so the exact integer
    ``DF`` divided by the power of ten rounds as ``float()``). ``ok`` (the rows to consider)
    is not changed.
    """
    dot, ok = _dot(buf, words, start, end, ok)
    n_int = dot - start
    n_frac = np.maximum(end - dot - 1, 0)
    ok &= (n_int <= 16) & (n_frac <= 8) & (n_int + n_frac >= 1)
    frac_w = int(n_frac[ok].max()) if ok.any() else 0
    lo, good = digits_before(words, dot, n_int)
    ok &= good
    hi, good = digits_before(words, dot - 8, n_int - 8)
    ok &= good
    value = hi * _U64(10 ** 8) + lo
    ok &= n_int + frac_w <= 18
    if frac_w:
        keep = _LOW[np.minimum(n_frac, 8)]
        w = (words[dot + 1 + PAD] & keep) | (_ZEROS & ~keep)
        ok &= swar.dec_ok(w)
        value = value * _U64(10 ** frac_w) + swar.dec_value(w) // _U64(10 ** (8 - frac_w))
    if (value[ok] >= _U64(2 ** 53)).any():
        out, good = exact_quotient(value.astype(np.int64), frac_w)
        return out, ok & good
    return value.astype(np.float64) / 10.0 ** frac_w, ok


def hex_pair_table():
    """uint16[65536]: two characters (little-endian) -> their byte as two hex digits.

    0x100 where either character is not a hex digit.
    """
    digit = ts._HEX.astype(np.uint16)              # the text readers' digit table (255: none)
    digit[digit > 15] = 0x100
    pair = np.arange(65536)
    first, second = digit[pair & 255], digit[pair >> 8]
    return np.where((first | second) & 0x100, 0x100, first * 16 + second).astype(np.uint16)


HEX_PAIRS = hex_pair_table()


#: Bytes before and after the block in the buffer of :func:`windows`.
_BEFORE, _AFTER = 48, 48


def windows(buf, after=_AFTER):
    """The block's bytes with zero padding and a gather of ``width`` bytes from any position.

    Returns ``gather(positions, width)`` -> uint64[N, width / 8] (each row the bytes from
    its position, as little-endian words): one fancy-index gather per call whatever the
    width, so the fields of a row are read from one window (gathers cost about as much per
    row for 8 as for 40 bytes). Positions from ``-48`` to ``len(buf) + after - width``.
    """
    padded = np.empty(len(buf) + _BEFORE + after, dtype=np.uint8)
    padded[:_BEFORE] = 0
    padded[_BEFORE:_BEFORE + len(buf)] = buf
    padded[_BEFORE + len(buf):] = 0
    views = {}

    def gather(pos, width):
        view = views.get(width)
        if view is None:
            view = views[width] = np.ndarray((len(padded) - width + 1,), dtype=f'V{width}',
                                             buffer=padded, strides=(1,))
        return view[pos + _BEFORE].view(_U64).reshape(len(pos), width // 8)
    return gather


def word_at(mat, byte):
    """uint64 of the 8 bytes from byte ``byte`` of every row of a window matrix."""
    if byte % 8 == 0:
        return mat[:, byte // 8]
    raw = mat.view(np.uint8)
    return np.ndarray((len(mat),), dtype='<u8', buffer=raw, offset=byte,
                      strides=(raw.strides[0],)).astype(_U64)


def line_windows(buf, start, width):
    """uint64[N, width / 8]: the ``width`` bytes from each of ``start`` (0 past the buffer).

    One gather from the block's bytes in place; the lines whose window passes the block's
    end (its last line or two) are gathered from a zero-padded copy of the block's tail.
    """
    n, size, words = len(start), len(buf), width // 8
    if size < width:
        buf = np.concatenate([buf, np.zeros(width - size, dtype=np.uint8)])
    view = np.ndarray((len(buf) - width + 1,), dtype=f'V{width}', buffer=buf, strides=(1,))
    late = np.flatnonzero(start > size - width)
    if not len(late):
        return view[start].view(_U64).reshape(n, words)
    out = view[np.minimum(start, len(buf) - width)].view(_U64).reshape(n, words)
    base = int(start[late].min())
    tail = np.zeros(size - base + width, dtype=np.uint8)
    tail[:size - base] = buf[base:size]
    tail_view = np.ndarray((size - base + 1,), dtype=f'V{width}', buffer=tail, strides=(1,))
    out[late] = tail_view[start[late] - base].view(_U64).reshape(len(late), words)
    return out


def small_number(win, lo, hi):
    """Decimal number of one or two digits in bytes [lo, hi) of each window -> (int, ok)."""
    raw = win.view(np.uint8)
    d = raw[:, lo] - np.uint8(48)
    ok = d <= 9
    if hi - lo == 1:
        return d, ok
    d2 = raw[:, lo + 1] - np.uint8(48)
    return d * np.uint8(10) + d2, ok & (d2 <= 9)


def window_number(win, end, count):
    """Decimal digits in the ``count`` (1..8) bytes before byte ``end`` -> (uint64, ok)."""
    if end >= 8:
        w = word_at(win, end - 8)
    else:                                   # a field near the line start: shift it up
        w = win[:, 0] << _U64(8 * (8 - end))
    if count < 8:
        low = LOW_BYTES[8 - count]
        w = (w & ~low) | (_ZEROS & low)
    return swar.dec_value(w), swar.dec_ok(w)


def window_fixed_point(win, int_end, n_int, n_frac):
    """Decimal ``n_int`` digits ending at byte ``int_end``, a dot, ``n_frac`` digits after it.

    ``n_int`` 1..16, ``n_frac`` 0..8 (no dot read when 0). Returns (value, ok): the number
    in units of 10**-n_frac as uint64, and whether every digit was a digit.
    """
    if n_int <= 8:
        value, ok = window_number(win, int_end, n_int)
    else:
        value, ok = window_number(win, int_end - 8, n_int - 8)
        low, good = window_number(win, int_end, 8)
        value = value * _U64(10 ** 8) + low
        ok &= good
    if n_frac:
        frac, good = window_number(win, int_end + 1 + n_frac, n_frac)
        ok &= good
        value = value * _U64(10 ** n_frac) + frac
    return value, ok


def fixed_point_seconds(value, ok, n_frac):
    """Float64 of fixed-point ``value`` / 10**n_frac -> (stamp, ok): exact beyond 2**53 too."""
    if (value[ok] >= _U64(2 ** 53)).any():
        stamp, good = exact_quotient(value.astype(np.int64), n_frac)
        return stamp, ok & good
    return value.astype(np.float64) / 10.0 ** n_frac, ok


#: Data tokens of a classic frame and the width of 8 tokens of two hex digits one blank apart.
MAX_TOKENS = 8
TOKENS_WIDTH = 3 * MAX_TOKENS - 1


class TokenTemplate:
    """Checks of a line layout: a prefix of blank-separated columns, then hex data tokens.

    The window of a line is its prefix and 8 data tokens in 64-bit words (``width`` bytes,
    ``words`` words). ``same[j]`` / ``text[j]`` (``same``: uint64[words, 9], by the line's
    count of data tokens) mark and hold the bytes of word ``j`` that must equal the template:
    the blanks and punctuation of the prefix, the ``keep`` bytes inside value columns (a
    dot), the bytes of the columns not read by value that are not ASCII letters or digits (a
    ``-``), and the blanks between the data tokens inside the line. ``other[j]`` holds the
    high bits of the bytes of the other columns not read by value, which must be ASCII from
    ``'0'`` up (no blank: a split of the line at its blanks then finds the template's
    columns). The value columns (``values``: indices into ``spans``) are checked by whoever
    reads them.
    """

    def __init__(self, prefix, spans, values, keep=()):
        """Masks of ``prefix``, its column ``spans``, the ``values`` columns, ``keep`` bytes."""
        at = len(prefix)
        self.at, self.width = at, -(-(at + TOKENS_WIDTH) // 8) * 8
        self.words = self.width // 8
        fixed = np.zeros(self.width, dtype=bool)      # bytes that must equal the template
        other = np.zeros(self.width, dtype=bool)
        text = np.zeros(self.width, dtype=np.uint8)
        text[:at] = np.frombuffer(prefix, dtype=np.uint8)
        fixed[:at] = True
        for i, (a, b) in enumerate(spans):
            if i in values:
                fixed[a:b] = False
                continue
            tok = text[a:b]
            free = (tok >= 48) & (tok < 128)          # constant where the template has '-'
            fixed[a:b] = ~free
            other[a:b] = free
        fixed[list(keep)] = True
        # data: blanks between the tokens; a line of k tokens has k - 1 of them
        same = np.zeros((MAX_TOKENS + 1, self.width), dtype=bool)
        same[:] = fixed
        text[at + 2:at + TOKENS_WIDTH:3] = 32
        for k in range(2, MAX_TOKENS + 1):
            same[k, at + 2:at + 3 * (k - 1):3] = True
        self.same = np.ascontiguousarray(
            (same * np.uint8(255)).view(_U64).T)            # [words, 9]
        self.text = text.view(_U64).copy()
        self.other = (other * np.uint8(128)).view(_U64).copy()
        self.low = (other * np.uint8(48)).view(_U64).copy()
        self.varies = [j for j in range(self.words)
                       if (self.same[j] != self.same[j][0]).any()]

    def bad(self, win, ntok):
        """uint64 per line, 0 where window ``win`` (``ntok`` data tokens) fits the template.

        The words are transposed once so that every check runs over contiguous rows.
        """
        n = len(win)
        bad = np.zeros(n, dtype=_U64)
        cols = np.ascontiguousarray(win.T)          # one contiguous row per word
        tmp = np.empty(n, dtype=_U64)
        for j in range(self.words):
            w = cols[j]
            same = self.same[j]
            if j in self.varies or same[0]:
                np.bitwise_xor(w, self.text[j], out=tmp)
                tmp &= np.take(same, ntok) if j in self.varies else same[0]
                bad |= tmp
            hi = self.other[j]
            if hi:
                np.bitwise_and(w, hi, out=tmp)
                bad |= tmp
                np.bitwise_or(w, hi, out=tmp)
                tmp -= self.low[j]
                tmp &= hi
                tmp ^= hi
                bad |= tmp
        return bad

    def data(self, win, ntok):
        """The 8 data tokens of each window -> (uint8[N, 8] bytes, ok where the ``ntok`` are hex).

        Each token's two hex digits are one lookup in :data:`HEX_PAIRS`.
        """
        n = len(win)
        pairs = np.empty((MAX_TOKENS, n), dtype=np.intp)
        pairs[...] = np.ndarray((MAX_TOKENS, n), dtype='<u2', buffer=win, offset=self.at,
                                strides=(3, self.width))
        byte = np.take(HEX_PAIRS, pairs)                  # [8, N]: 0x100 where not hex
        ok = ~((byte > 255) & (_TOKEN_AT < ntok)).any(axis=0)
        return np.ascontiguousarray(byte.astype(np.uint8).T), ok


_TOKEN_AT = np.arange(MAX_TOKENS)[:, None]


def window_hex(win, end, count):
    """Hex digits in the ``count`` (1..8) bytes before byte ``end`` -> (uint32, ok).

    The 8 bytes before ``end`` with the ones before the field set to ``'0'``, read as four
    digit pairs through :data:`HEX_PAIRS`.
    """
    n = len(win)
    if end >= 8:
        x = word_at(win, end - 8)
    else:
        x = win[:, 0] << _U64(8 * (8 - end))
    low = LOW_BYTES[8 - count]
    x = (x & ~low) | (_ZEROS & low)
    n_pairs = (count + 1) // 2
    pairs = np.empty((n_pairs, n), dtype=np.intp)
    pairs[...] = x.view(np.uint16).reshape(n, 4)[:, 4 - n_pairs:].T
    value = np.take(HEX_PAIRS, pairs[0]).astype(np.uint32)
    seen = value.copy()
    for k in range(1, n_pairs):
        byte = np.take(HEX_PAIRS, pairs[k])
        seen |= byte
        value = (value << np.uint32(8)) | byte
    return value, (seen & np.uint32(0x100)) == 0
