"""Fields read at per-line positions (nodes.can.wordcols) and the layout check of fixedcols."""
import platform

import numpy as np
import pytest

from nodes.can import fixedcols, textlog
from nodes.can import wordcols as wc
from nodes.can.textscan import Lines


def _fields_lines(fields):
    """Lines ``FIELD,`` -> (buf, words, start, end of the field)."""
    lines = Lines(b''.join(f + b',\n' for f in fields))
    return lines.buf, wc.word_view(lines.buf), lines.start, lines.end - 1


def _as_float(field):
    try:
        return float(field) if field.isascii() else None
    except ValueError:
        return None


def test_decimal_equals_float_for_dots_anywhere_and_flags_the_rest():
    """Dots among the last 8 bytes (word search) and before them (block search), none, two."""
    rng = np.random.default_rng(5)
    fields = []
    for _ in range(6000):
        n_int, n_frac = int(rng.integers(0, 17)), int(rng.integers(0, 12))
        text = ''.join(rng.choice(list('0123456789'), n_int))
        if rng.random() < 0.85:
            text += '.' + ''.join(rng.choice(list('0123456789'), n_frac))
        if text and rng.random() < 0.15:       # a second dot, a blank, a letter, a byte
            k = int(rng.integers(len(text)))
            text = text[:k] + str(rng.choice(['.', ' ', 'x', 'e', '\x00'])) + text[k + 1:]
        fields.append(text.encode())
    fields += [b'1.', b'.5', b'.', b'..', b'1..2', b'1700000000.000125', b'12345678.1234567',
               b'1.12345678', b'123.123456789', b'1.2.3', b'9' * 16, b'9' * 17]
    buf, words, start, end = _fields_lines(fields)
    ok = np.ones(len(fields), dtype=bool)
    value, good = wc.decimal(buf, words, start, end, ok)
    expect = [_as_float(f.decode('latin-1')) for f in fields]
    for f, v, g, e in zip(fields, value.tolist(), good.tolist(), expect):
        if g:                                  # where ok, the value is float()'s
            assert e is not None and v == e, f
    # every field float() takes with up to 8 fraction digits and 18 digits in all, the
    # fraction counted as wide as the widest of the block (8 here), is ok
    for f, g, e in zip(fields, good.tolist(), expect):
        text = f.decode('latin-1')
        if e is not None and '.' in text and text.count('.') == 1:
            i, _, fr = text.partition('.')
            if len(i) <= 16 and len(fr) <= 8 and len(i) + 8 <= 18 \
                    and (i + fr).isdigit():
                assert g, f
    # rows given as not ok stay not ok
    ok[::3] = False
    assert not wc.decimal(buf, words, start, end, ok)[1][::3].any()


def test_dot_in_the_last_word_equals_the_block_search():
    fields = [b'1.5', b'12345678.1234567', b'1.12345678', b'170', b'.', b'5.', b'1.2.3',
              b'123456789', b'1.123456789012', b'', b'x.y', b'0.000001']
    buf, words, start, end = _fields_lines(fields)
    dot, ok = wc._dot(buf, words, start, end, np.ones(len(fields), dtype=bool))
    ref, ref_ok = wc._dot_search(buf, start, end)
    single = np.array([f.count(b'.') <= 1 for f in fields])
    assert (dot[single] == ref[single]).all()
    assert ok[single].all() and ref_ok[single].all()
    assert not ok[fields.index(b'1.2.3')]          # two dots among the last 8 bytes


@pytest.mark.parametrize('n', [1, 5, 63, 64, 65, 130, 1000])
def test_layout_check_over_tiled_rows_equals_the_row_by_row_rule(n):
    """``_template_rows``: same separators as the first row, no byte below '0' elsewhere."""
    rng = np.random.default_rng(n)
    base = np.frombuffer(b'  123.500 DT  1     07F4 Rx -  8    01 AE', np.uint8)
    mat = np.tile(base, (n, 1))
    hit = rng.integers(0, mat.size, max(1, n // 3))
    mat.reshape(-1)[hit] = rng.integers(0, 256, len(hit))
    mat[0] = base
    sep = fixedcols._separators(base[None])[0]
    expect = [all((row[j] == base[j]) if sep[j] else (row[j] >= 48) for j in range(len(base)))
              for row in mat]
    assert fixedcols._template_rows(mat).tolist() == expect


@pytest.mark.skipif(platform.system() != 'Linux' or platform.libc_ver()[0] != 'glibc',
                    reason='mallopt is glibc')
def test_freed_memory_is_kept_once_per_process():
    assert textlog.retain_freed_memory() is True
    assert textlog.retain_freed_memory() is True      # set once, then remembered
    assert textlog._RETAINED == [True]
