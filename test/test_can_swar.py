"""Digits read eight at a time (nodes.can.swar) against Python's int() and float()."""
import numpy as np

from nodes.can import swar
from nodes.can.fixedcols import Group

_DIGITS = b'0123456789'


def _fields(rng, n, alphabet, max_len, junk=0.1):
    """Random fields of 1..max_len characters, some with a byte outside ``alphabet``."""
    out = []
    for _ in range(n):
        k = int(rng.integers(1, max_len + 1))
        chars = bytearray(rng.choice(list(alphabet), k).tolist())
        if rng.random() < junk:
            chars[int(rng.integers(k))] = int(rng.integers(256))
        out.append(bytes(chars))
    return out


def _matrix(fields, width):
    """Fields right-aligned in a uint8 matrix of ``width`` columns (blank-padded on the left)."""
    return np.frombuffer(b''.join(f.rjust(width) for f in fields), np.uint8).reshape(-1, width)


def test_column_digits_equal_int_and_flag_every_bad_byte():
    rng = np.random.default_rng(3)
    for width in (1, 3, 8, 9, 16, 19):
        fields = _fields(rng, 2000, _DIGITS, width)
        fields = [f.ljust(width, b'7') for f in fields]         # all of the columns used
        value, ok = swar.column_digits(_matrix(fields, width + 5), 5, width + 5)
        expect = [int(f) if f.isdigit() and f.isascii() else None for f in fields]
        assert ok.tolist() == [e is not None for e in expect]
        assert [int(v) for v, e in zip(value.tolist(), expect) if e is not None] == \
            [e for e in expect if e is not None]


def test_every_byte_value_in_every_position_is_checked():
    for b in range(256):
        for pos in range(8):
            row = bytes([0x31] * pos + [b] + [0x32] * (7 - pos))
            mat = np.frombuffer(row, np.uint8).reshape(1, 8)
            assert bool(swar.dec_ok(swar.column_words(mat, 0))[0]) == (bytes([b]) in _DIGITS)
            # a field of ``pos`` characters does not look at the byte after it
            if pos:
                assert bool(swar.column_digits(mat, 0, pos)[1][0])


def test_layout_decimals_equal_float_up_to_eighteen_digits():
    """``Group.digits``: 16-18 digits (python-can CSV writes 17) correctly rounded."""
    rng = np.random.default_rng(11)
    for n_int, n_frac in ((10, 6), (10, 7), (10, 8), (4, 3), (1, 15), (9, 9), (16, 0)):
        ints = rng.integers(10 ** (n_int - 1), 10 ** n_int, 2000)
        fracs = rng.integers(0, 10 ** n_frac, 2000) if n_frac else None
        texts = [f'{i}.{f:0{n_frac}d}' if n_frac else f'{i}'
                 for i, f in zip(ints.tolist(), (fracs if n_frac else ints).tolist())]
        mat = np.frombuffer(''.join(texts).encode(), np.uint8).reshape(len(texts), -1)
        g = Group(np.arange(len(texts)), mat.copy())
        value, ok = g.digits(0, mat.shape[1])
        exact = np.flatnonzero(ok)
        assert len(exact) >= 0.9 * len(texts)      # exact halfway cases are left to float()
        assert value[exact].tolist() == [float(texts[i]) for i in exact.tolist()]
