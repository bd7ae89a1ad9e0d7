"""Decimal digits read eight at a time: 64-bit words parsed in the register.

A field of up to 8 characters of a layout matrix (:mod:`nodes.can.fixedcols`) is one
little-endian ``uint64`` per row, first character in the lowest byte (:func:`column_words`).
Its value is then computed for all rows with a few whole-array integer operations ("SIMD
within a register"): subtract ``'0'`` from every byte, then combine neighbouring digits in
three multiply-shift-mask steps (pairs, quadruples, the eight digits). A field shorter than 8
characters is shifted to the top of its word and the bytes below are filled with ``'0'``
(:func:`left_fill`), so the same steps apply. The check that every byte is a digit is two word
operations. Values are exact integers (``uint64``, up to 19 digits).
"""
import numpy as np

_U64 = np.uint64
_ZEROS = _U64(0x3030303030303030)
_HIGH = _U64(0xF0F0F0F0F0F0F0F0)
_SIX = _U64(0x0606060606060606)
_M8 = _U64(0x00FF00FF00FF00FF)
_M16 = _U64(0x0000FFFF0000FFFF)
_M32 = _U64(0x00000000FFFFFFFF)
_S8, _S16, _S32 = _U64(8), _U64(16), _U64(32)


def column_words(mat, col):
    """uint64[N]: bytes ``[col, col + 8)`` of every row of a uint8 matrix (0 past its width)."""
    mat = np.ascontiguousarray(mat)
    n, w = mat.shape
    if n == 0:
        return np.zeros(0, dtype=_U64)
    if col + 8 <= w:
        view = np.ndarray((n,), dtype='<u8', buffer=mat, offset=col, strides=(w,))
        return view.astype(_U64)
    part = np.zeros((n, 8), dtype=np.uint8)
    part[:, :w - col] = mat[:, col:]
    return part.view('<u8').ravel().astype(_U64, copy=False)


def left_fill(words, length):
    """Keep the first ``length`` (1..8) characters of each word, moved to its top bytes.

    The bytes below become ``'0'``: a number of ``length`` digits then reads as the same
    number written with 8 digits.
    """
    if length >= 8:
        return words
    shift = _U64(8 * (8 - length))
    return (words << shift) | (_ZEROS >> _U64(64 - 8 * (8 - length)))


def dec_ok(words):
    """Whether all 8 bytes of each word are ASCII decimal digits.

    A byte is a digit when its high nibble is 3 and adding 6 keeps it 3 (``0x30``-``0x39``);
    a byte that fails the first test fails the row whatever the carries of the second do.
    """
    return ((words & _HIGH) == _ZEROS) & (((words + _SIX) & _HIGH) == _ZEROS)


def dec_value(words):
    """uint64 value of 8 ASCII decimal digits per word (first character most significant)."""
    v = words - _ZEROS
    v = (v * _U64(10) + (v >> _S8)) & _M8
    v = (v * _U64(100) + (v >> _S16)) & _M16
    return (v * _U64(10000) + (v >> _S32)) & _M32


def column_digits(mat, lo, hi):
    """Decimal digits in columns ``[lo, hi)`` (at most 19) of every row -> (uint64, ok)."""
    value, ok = np.zeros(len(mat), dtype=_U64), np.ones(len(mat), dtype=bool)
    at, take = lo, (hi - lo) % 8 or 8
    while at < hi:
        w = left_fill(column_words(mat, at), take)
        ok &= dec_ok(w)
        value = value * _U64(10 ** take) + dec_value(w)
        at, take = at + take, 8
    return value, ok
