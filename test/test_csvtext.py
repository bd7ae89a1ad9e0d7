"""CSV text of float tables (``nodes.common.csvtext``): exact numbers, pyarrow's characters."""
import io

import numpy as np
import pytest

from nodes.common import csvtext

pytest.importorskip('orjson')
pa = pytest.importorskip('pyarrow')
pcsv = pytest.importorskip('pyarrow.csv')


def pyarrow_csv(names, arrays):
    """The reference: pyarrow's CSV writer of the float64 table."""
    buf = io.BytesIO()
    pcsv.write_csv(pa.table({n: np.asarray(a, dtype=float) for n, a in zip(names, arrays)}),
                   buf)
    return buf.getvalue()


def parse(text, k):
    """Doubles of CSV rows by Python's float() (nan/inf spelled as pyarrow does)."""
    lines = text.decode().splitlines()
    vals = [float(v) for line in lines for v in line.split(',')]
    assert all(len(line.split(',')) == k for line in lines)
    return np.array(vals).reshape(-1, k)


def test_every_kind_of_double_parses_back_bit_for_bit(monkeypatch):
    """Random bit patterns (subnormals to 1.8e308), powers of ten, integers, ±0, NaN, ±inf.

    Small blocks (several orjson calls per table) and a column count that does not divide
    the block: every value comes back as the same double, rows and columns in place.
    """
    monkeypatch.setattr(csvtext, 'BLOCK_VALUES', 1000)
    rng = np.random.default_rng(5)
    bits = rng.integers(0, 2**63, 6000, dtype=np.int64).view(np.float64)
    bits = bits[np.isfinite(bits)]
    special = np.array([0.0, -0.0, np.nan, np.inf, -np.inf, 5e-324, -5e-324,
                        2.2250738585072014e-308, 1.7976931348623157e308, 0.1,
                        0.30000000000000004, 1e-5, 9.999999999999999e-6, 1e10,
                        123456789012.0, 2.0**53, 2.0**63, -1.0, 9999999999999998.0, 1e16,
                        1.0000000000000002e16, -9999999999999998.0])
    powers = np.concatenate([10.0 ** np.arange(-320, 309), -2.5 * 10.0 ** np.arange(-300, 300)])
    x = np.concatenate([bits, special, powers, np.arange(-3000.0, 3000.0)])
    k = 7
    x = np.resize(x, (len(x) // k + 1) * k)
    cols = [x[j::k] for j in range(k)]
    text = csvtext.rows(cols)
    got = parse(text, k)
    want = np.column_stack(cols)
    assert got.shape == want.shape
    assert np.array_equal(np.isnan(got), np.isnan(want))
    fin = ~np.isnan(want)
    assert np.array_equal(got[fin].view(np.int64), want[fin].view(np.int64))   # -0.0 kept


def test_text_is_pyarrows_in_the_usual_range(monkeypatch):
    """For 1e-5 <= |x| < 1e10, 0, integers, NaN and ±inf the bytes are pyarrow's CSV writer's.

    Physical outputs (fractions of every magnitude in the range, rounded values, flags,
    zeros, -0.0, NaN and infinities scattered) over several blocks, header included.
    """
    monkeypatch.setattr(csvtext, 'BLOCK_VALUES', 3000)
    rng = np.random.default_rng(9)
    n = 4001
    mag = 10.0 ** rng.uniform(-5, 10, n)
    cols = [np.arange(n) * 0.005 + 10.0,                       # time stamps
            np.where(rng.random(n) < 0.5, -1, 1) * mag,           # every magnitude
            np.round(rng.normal(0, 50, n), 2),                    # rounded
            rng.integers(0, 6, n).astype(float),                  # a gear
            np.zeros(n),
            rng.normal(0, 1e4, n)]
    cols[5][rng.integers(0, n, 40)] = np.nan
    cols[2][[3, 50, 700]] = np.inf, -np.inf, -0.0
    cols[1][[0, 1]] = 1e-5, 9999999999.999998
    names = ['t_s', 'x', 'rounded', 'gear', 'zero', 'p "w"']
    got = csvtext.header(names) + csvtext.rows(cols)
    assert got == pyarrow_csv(names, cols)
    assert b'nan' in got and b'-inf' in got and b',-0,' in got


def test_numbers_outside_that_range_differ_only_in_notation():
    """Below 1e-5 and from 1e10 the two choose exponent/positional form differently only."""
    x = np.array([9.04e-6, 2.5e-7, 1.2e10, 3.348067238544053e15, 1e16, 1e-300])
    got = csvtext.rows([x]).decode().splitlines()
    want = pyarrow_csv(['x'], [x]).decode().splitlines()[1:]
    assert got != want
    assert [float(v) for v in got] == [float(v) for v in want] == x.tolist()


def test_without_orjson_the_caller_falls_back(monkeypatch):
    """``rows`` returns None (callers keep pyarrow's writer); empty tables give no rows."""
    assert csvtext.available()
    assert csvtext.rows([]) == b'' and csvtext.rows([np.empty(0)]) == b''
    monkeypatch.setattr(csvtext, 'orjson', None)
    assert not csvtext.available()
    assert csvtext.rows([np.ones(3)]) is None
